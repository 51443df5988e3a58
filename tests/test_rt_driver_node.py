"""The RT driver as a real process on a loopback Zenoh router."""

import contextlib
import math
import signal
import time

import pytest

from plem_runtime.bus import keys
from plem_runtime.bus import messages as m
from plem_runtime.bus.session import Bus
from plem_runtime.errors import IpcError
from plem_runtime.rt.shm import IF_POSITION, SHM_DIR, Segment, segment_name
from conftest import Collector, Node, robot_name, wait_for


@pytest.fixture
def robot(request):
    name = robot_name(request)
    yield name
    assert not (SHM_DIR / segment_name(name)).exists(), "segment left behind"


def driver(robot, router, *extra):
    return Node("rt_driver", "--package", "indy7_v2_description", "--robot", robot,
                "--connect", router, *extra)


def alive(bus, robot, component="rt_driver"):
    key = f"plem/{robot}/alive/{component}/*"
    return any(r.ok is not None for r in bus.session.liveliness().get(key, timeout=0.5))


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_segment_lifecycle_and_clean_exit(robot, router, sig):
    with Bus.open(robot, connect=[router]) as bus:
        with driver(robot, router) as node:
            node.wait_line("RT driver running")
            assert (SHM_DIR / segment_name(robot)).exists()
            wait_for(lambda: alive(bus, robot), what="the liveliness token")
            assert node.stop(sig) == 0
        assert "RT driver stopped" in node.text
        wait_for(lambda: not alive(bus, robot), what="the token to go")


def test_keys_arrive_with_their_encoding(robot, router):
    with Bus.open(robot, connect=[router]) as bus, driver(robot, router) as node:
        col = Collector(bus.session, f"plem/{robot}/**")
        node.wait_line("RT driver running")
        js_key = keys.key(keys.JOINT_STATES, robot)
        wait_for(lambda: len(col.of(js_key)) > 20, what="joint_states")
        diag_key = keys.key(keys.RT_DIAGNOSTICS, robot)
        # the first at once (a new subscriber's), the next a second on
        wait_for(lambda: len(col.of(diag_key)) >= 2, timeout=5, what="diagnostics")
        for key_spec in (keys.JOINT_STATES, keys.ROBOT_STATE, keys.RT_DIAGNOSTICS):
            items = col.of(keys.key(key_spec, robot))
            assert items and all(enc == "application/json" for _, enc, _ in items)
        js = col.latest(js_key, m.JointState)
        assert js.name == [f"joint{i}" for i in range(6)]
        assert js.position == pytest.approx([0, 0, -1.57, 0, -1.57, 0])
        rs = col.latest(keys.key(keys.ROBOT_STATE, robot), m.RobotState)
        assert rs.mode is m.RobotMode.BRAKED and not rs.accepting_commands
        diag = col.latest(diag_key, m.LoopStats)
        assert diag.rate_hz == 1000 and diag.cycles > 500
        base = {"sched", "mlock", "timer_slack", "cpu", "timing"}
        assert base <= set(diag.realtime) <= base | {"spin"}  # spin: when it spins
        assert diag.realtime["timing"].split()[0] in ("sleep", "adaptive")  # auto
        # 100 Hz by default: the median gap between the samples' own stamps, as a ratio of
        # 10 ms (a stall of a busy machine moves a mean, not the median; 1 kHz or 10 Hz fail)
        stamps = [m.decode(b, m.JointState).stamp for _, _, b in col.of(js_key)]
        gaps = sorted(b - a for a, b in zip(stamps, stamps[1:]))
        assert len(gaps) >= 10 and 0.5 < gaps[len(gaps) // 2] / 0.01 < 2, gaps
        col.close()


def test_modes_over_zenoh(robot, router):
    with Bus.open(robot, connect=[router]) as bus, driver(robot, router) as node:
        node.wait_line("RT driver running")
        col = Collector(bus.session, keys.key(keys.ROBOT_STATE, robot))
        reply = bus.request(keys.SET_MODE, m.SetModeRequest(mode=m.RobotMode.TRAJECTORY))
        assert reply.accepted and reply.mode is m.RobotMode.TRAJECTORY
        wait_for(lambda: (s := col.latest(keys.key(keys.ROBOT_STATE, robot), m.RobotState))
                 and s.mode is m.RobotMode.TRAJECTORY, what="TRAJECTORY in robot_state")
        reply = bus.request(keys.SET_MODE, m.SetModeRequest(mode=m.RobotMode.FAULT))
        assert not reply.accepted and "cannot be requested" in reply.reason
        reply = bus.request(keys.SET_MODE, m.SetModeRequest(mode=m.RobotMode.ESTOP))
        assert reply.accepted
        reply = bus.request(keys.SET_MODE, m.SetModeRequest(mode=m.RobotMode.TRAJECTORY))
        assert not reply.accepted and "reset" in reply.reason
        col.close()


def test_a_second_driver_is_refused(robot, router):
    with driver(robot, router) as first:
        first.wait_line("RT driver running")
        with driver(robot, router) as second:
            assert second.proc.wait(30) == 78  # a configuration error: not restarted
            second.wait_line("already has a running RT driver")
            assert "WHAT:" in second.text and "HOW:" in second.text
            assert "Traceback" not in second.text
        assert first.proc.poll() is None


def test_a_killed_drivers_segment_is_reclaimed(robot, router):
    with driver(robot, router) as first:
        first.wait_line("RT driver running")
        first.stop(signal.SIGKILL)
    assert (SHM_DIR / segment_name(robot)).exists()
    with driver(robot, router) as second:
        second.wait_line("RT driver running")
        assert "reclaiming stale shared-memory segment" in second.text


def test_dof_mismatch_is_refused(robot, router):
    with driver(robot, router) as node:
        node.wait_line("RT driver running")
        with pytest.raises(IpcError) as info:
            Segment.attach(robot, 7)
        assert "DOF mismatch" in info.value.title


def test_bad_parameter_is_a_user_error(robot, router):
    with driver(robot, router, "--param", "rate=0") as node:
        assert node.proc.wait(30) == 78  # ExitCode.CONFIG: a restart cannot fix it
        node.wait_line("Invalid parameter for rt_driver")
        assert "Traceback" not in node.text


class Controller:
    """The test as the controller: attaches to the segment and writes commands."""

    def __init__(self, robot):
        self.seg = Segment.attach(robot, 6)
        self.seq = 0

    def send(self, position):
        self.seq += 1
        now = time.monotonic_ns()
        self.seg.command.write(now, self.seq, IF_POSITION, position, [0.0] * 6, [0.0] * 6,
                               [0.0] * 6)
        self.seg.beat_controller(now)

    def close(self):
        self.seg.close()


def test_watchdog_holds_across_processes(robot, router):
    with Bus.open(robot, connect=[router]) as bus, driver(robot, router) as node:
        node.wait_line("RT driver running")
        col = Collector(bus.session, f"plem/{robot}/**")
        assert bus.request(keys.SET_MODE, m.SetModeRequest(mode=m.RobotMode.TRAJECTORY)).accepted
        ctl = Controller(robot)
        home = [0, 0, -1.57, 0, -1.57, 0]
        t0 = time.monotonic()
        while time.monotonic() - t0 < 0.6:  # move joint0 at 0.3 rad/s
            ctl.send([home[0] + 0.3 * (time.monotonic() - t0)] + home[1:])
            time.sleep(0.001)
        rs_key, js_key = keys.key(keys.ROBOT_STATE, robot), keys.key(keys.JOINT_STATES, robot)
        # commands stopped: within the watchdog time and a braking distance, it holds
        wait_for(lambda: (s := col.latest(rs_key, m.RobotState)) and s.watchdog_holding,
                 timeout=5, what="watchdog_holding")
        wait_for(lambda: (j := col.latest(js_key, m.JointState)) and
                 max(map(abs, j.velocity)) < 1e-4, timeout=5, what="the arm at rest")
        ctl.close()
        assert "watchdog: no fresh command" in node.text
        col.close()


def test_nan_command_faults_over_processes(robot, router):
    with Bus.open(robot, connect=[router]) as bus, driver(robot, router) as node:
        node.wait_line("RT driver running")
        col = Collector(bus.session, keys.key(keys.ROBOT_STATE, robot))
        assert bus.request(keys.SET_MODE, m.SetModeRequest(mode=m.RobotMode.TRAJECTORY)).accepted
        ctl = Controller(robot)
        for _ in range(20):
            ctl.send([0, 0, -1.57, math.nan, -1.57, 0])
            time.sleep(0.001)
        wait_for(lambda: (s := col.latest(keys.key(keys.ROBOT_STATE, robot), m.RobotState))
                 and s.mode is m.RobotMode.FAULT and s.fault is m.FaultCode.INVALID_COMMAND,
                 what="FAULT INVALID_COMMAND")
        ctl.close()
        col.close()


def test_injected_sim_fault(robot, router):
    with Bus.open(robot, connect=[router]) as bus, driver(robot, router) as node:
        node.wait_line("RT driver running")
        assert bus.request(keys.SIM_FAULT, m.FaultRequest(kind="encoder_jump", joint=1)).ok
        assert not bus.request(keys.SIM_FAULT, m.FaultRequest(kind="bogus")).ok
        node.wait_line("FAULT ENCODER_JUMP")


def test_sigterm_mid_move_is_a_category_1_stop(robot, router):
    """SIGTERM during a fast move: the arm decelerates within the acceleration limit to rest
    before the brakes go on (they went on at once: a category-0 stop)."""
    from plem_runtime.description.loader import load
    from plem_runtime.launch.description_to_plan import joints_from
    from plem_runtime.rt.shm import StateSample

    lim = joints_from(load("indy7_v2_description")[0])[0]
    with Bus.open(robot, connect=[router]) as bus, driver(robot, router) as node:
        node.wait_line("RT driver running")
        assert bus.request(keys.SET_MODE,
                           m.SetModeRequest(mode=m.RobotMode.TRAJECTORY)).accepted
        ctl = Controller(robot)
        home = [0, 0, -1.57, 0, -1.57, 0]
        speed = 0.6 * lim.max_velocity
        s = StateSample(6)
        t0 = time.monotonic()
        samples = []
        stopped_at = None
        while node.proc.poll() is None and time.monotonic() - t0 < 20:
            t = time.monotonic() - t0
            ctl.send([home[0] + speed * t] + home[1:])
            if stopped_at is None and t > 1.5:
                node.proc.send_signal(signal.SIGTERM)
                stopped_at = t
            if ctl.seg.state.read(s) and (not samples or s.cycle != samples[-1][0]):
                samples.append((s.cycle, s.stamp_ns / 1e9, s.velocity[0]))
            time.sleep(0.0005)
        ctl.close()
        assert node.proc.wait(10) == 0, node.text
    after = [x for x in samples if x[1] - samples[0][1] > stopped_at - 0.2]
    fast = max(abs(v) for _, _, v in after)
    assert fast > 0.5 * speed, "not moving fast when stopped"
    # the measured velocity never drops faster than the acceleration limit allows (the
    # simulated arm's brakes stop it dead: a jump to 0 in one sample)
    for (c0, t0_, v0), (c1, t1, v1) in zip(after, after[1:]):
        assert abs(v1 - v0) <= lim.max_acceleration * (t1 - t0_) * 1.5 + 0.02, \
            (c0, v0, c1, v1)
    assert abs(after[-1][2]) < 0.05, after[-5:]
    assert "RT driver stopped" in node.text


def _policies(pid: int) -> dict[int, int]:
    """{thread id: scheduling policy} (0 SCHED_OTHER, 1 SCHED_FIFO), from /proc."""
    from pathlib import Path

    out = {}
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            stat = (task / "stat").read_text()
        except OSError:
            continue
        fields = stat.rsplit(")", 1)[1].split()
        out[int(task.name)] = int(fields[38])  # field 41: policy
    return out


def test_only_the_loop_thread_runs_at_real_time_priority(robot, router):
    """The publisher thread was started after the loop got SCHED_FIFO 80 and inherited it."""
    with driver(robot, router) as node:
        line = node.wait_line("loop 1000 Hz")
        if "SCHED_FIFO" not in line:
            pytest.skip(f"SCHED_FIFO not granted here: {line}")
        node.wait_line("RT driver running")
        policies = _policies(node.proc.pid)
        fifo = [tid for tid, policy in policies.items() if policy == 1]
        assert len(fifo) == 1, policies
        assert len(policies) > 2  # the publisher, zenoh's threads, the log writer


def test_a_stopped_log_reader_never_stops_the_loop(robot, router):
    """The loop logged synchronously to stderr, a pipe: with its reader stopped, the pipe
    filled and the loop blocked on its next mode or watchdog line. Records now go through a
    queue that drops when full; the loop keeps its period."""
    import fcntl
    import struct
    import subprocess
    import sys
    import termios

    from conftest import clean_env
    from plem_runtime.rt.shm import StateSample

    proc = subprocess.Popen([sys.executable, "-m", "nodes.rt_driver", "--package",
                             "indy7_v2_description", "--robot", robot, "--connect", router],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=clean_env())
    try:
        fcntl.fcntl(proc.stdout.fileno(), 1031, 4096)  # F_SETPIPE_SZ: a small pipe, never read
        seg = wait_for(lambda: _attach(robot), timeout=20, what="the segment")
        with Bus.open(robot, connect=[router]) as bus:
            wait_for(lambda: alive(bus, robot), timeout=20, what="the driver's token")
            answered = 0
            for toggles in range(1, 400):  # each one logs a line: the pipe fills early
                mode = m.RobotMode.TRAJECTORY if toggles % 2 else m.RobotMode.BRAKED
                bus.request(keys.SET_MODE, m.SetModeRequest(mode=mode), timeout=10.0)
                answered += 1
            # the pipe is full (4096 bytes unread, less than one line short): the loop's
            # lines had nowhere to go, and every toggle was answered all the same
            unread = struct.unpack("i", fcntl.ioctl(proc.stdout.fileno(), termios.FIONREAD,
                                                    b"\0\0\0\0"))[0]
            assert unread > 4096 - 200 and answered == 399, (unread, answered)
            s = StateSample(6)
            assert seg.state.read(s)
            first = s.cycle

            def advanced():
                assert seg.state.read(s)
                return s.cycle - first > 250
            wait_for(advanced, timeout=20, what="the loop cycling with its pipe full")
        seg.close()
        # and with its log reader stalled it still exits when asked: at worst the shutdown
        # guard forces it out after SHUTDOWN_GRACE (exit code 1), its last words written
        # without blocking (they blocked on the full pipe before)
        proc.terminate()
        assert proc.wait(15) in (0, 1)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(5)
        proc.stdout.close()


def _attach(robot):
    try:
        return Segment.attach(robot, 6)
    except IpcError:
        return None


def test_freedrive_on_a_fresh_driver_leaves_the_arm_where_it_is(robot, router):
    """On a fresh driver, set_mode FREEDRIVE from BRAKED drove joints 2 and 4 from -1.57 rad
    to 0 within 1.5 s (the limiter started at zero). Over processes: the arm stays put while
    the driver runs 1.5 s of FREEDRIVE, then BRAKED again."""
    with Bus.open(robot, connect=[router]) as bus, driver(robot, router) as node:
        node.wait_line("RT driver running")
        col = Collector(bus.session, keys.key(keys.JOINT_STATES, robot))
        js_key = keys.key(keys.JOINT_STATES, robot)
        wait_for(lambda: col.of(js_key), what="joint_states")
        start = col.latest(js_key, m.JointState)
        reply = bus.request(keys.SET_MODE, m.SetModeRequest(mode=m.RobotMode.FREEDRIVE))
        assert reply.accepted, reply.reason
        after = len(col.of(js_key))
        first = start.cycle
        wait_for(lambda: (s := col.latest(js_key, m.JointState)) and s.cycle > first + 1500,
                 what="1.5 s of FREEDRIVE")
        samples = [m.decode(b, m.JointState) for _, _, b in col.of(js_key)[after:]]
        worst = max(abs(p - q) for s in samples for p, q in zip(s.position, start.position))
        assert worst < 1e-3, f"the arm moved {worst:.4f} rad in FREEDRIVE"
        reply = bus.request(keys.SET_MODE, m.SetModeRequest(mode=m.RobotMode.BRAKED))
        assert reply.accepted, reply.reason
        col.close()


# --- the machine around the driver (issue 28, items 10 and 13) --------------------------------
#: A full /dev/shm of its own (a private mount namespace: the real one is untouched), the
#: command, and what it left there.
FULL_SHM = r"""
mount -t tmpfs -o size=64k,mode=1777 tmpfs /dev/shm || exit 99
dd if=/dev/zero of=/dev/shm/filler bs=4k 2>/dev/null
"$@"
echo "exit code $?"
echo "left in /dev/shm: $(ls -A /dev/shm | tr '\n' ' ')"
"""


def test_a_full_dev_shm_is_a_user_error_naming_the_space_and_leaves_nothing(robot, router):
    """A full /dev/shm gave the driver a SIGBUS at its first store into the mapping, with no
    message, and left its .plem_<robot>.tmp-<pid> file; the pages are now reserved first."""
    import shutil
    import subprocess
    import sys

    from conftest import clean_env
    from plem_runtime.rt.shm import Layout

    if shutil.which("unshare") is None:
        pytest.skip("unshare is not installed")
    proc = subprocess.run(
        ["unshare", "--mount", "--propagation", "private", "sh", "-c", FULL_SHM, "sh",
         sys.executable, "-m", "nodes.rt_driver", "--package", "indy7_v2_description",
         "--robot", robot, "--connect", router],
        capture_output=True, text=True, timeout=60, env=clean_env())
    if proc.returncode != 0:
        pytest.skip(f"no private mount namespace here: {proc.stderr.strip()}")
    out = proc.stdout + proc.stderr
    assert "exit code 78" in out, out  # a user error, not restarted (was 135: SIGBUS)
    assert f"No room for the shared-memory segment of robot '{robot}'" in out, out
    assert f"{Layout(6).size} bytes" in out and "WHAT:" in out and "HOW:" in out, out
    assert "Traceback" not in out
    assert "left in /dev/shm: filler \n" in proc.stdout, out  # no .plem_<robot>.tmp-<pid>


def _dead_pid() -> int:
    import subprocess

    child = subprocess.Popen(["true"])
    child.wait()
    return child.pid


def _planted(robot: str, kind: str) -> bytes:
    """A segment file as another user could leave it: garbage, or a dead driver's segment
    whose last state puts the arm somewhere else (a simulated arm resumed from it)."""
    if kind == "garbage":
        return b"not a segment\n" * 10
    with Segment.create(robot + "_src", 6, 1000.0) as seg:
        seg.state.write(1, 0.0, 1, 0, 0, 0, [2.5] * 6, [0.0] * 6, [0.0] * 6)
        raw = bytearray(seg.buf)
    raw[16:24] = _dead_pid().to_bytes(8, "little")  # owner_pid: gone
    return bytes(raw)


@pytest.mark.skipif(__import__("os").geteuid() != 0, reason="chown to another user needs root")
@pytest.mark.parametrize("kind", ["garbage", "a dead driver's"])
def test_another_users_stale_segment_is_named_never_used_or_removed(robot, router, kind):
    """It read "left by pid 0 (no longer running)", which it cannot know, then (not root)
    crashed with a PermissionError on every restart; as root it removed another user's file,
    and a simulated arm resumed at the planted positions."""
    import os
    import pwd

    path = SHM_DIR / segment_name(robot)
    data = _planted(robot, kind)
    path.write_bytes(data)
    os.chown(path, 65534, 65534)
    try:
        with driver(robot, router) as node:
            assert node.proc.wait(30) == 78, node.text
            node.wait_line("is not this user's")
            assert f"belongs to {pwd.getpwuid(65534).pw_name} (uid 65534)" in node.text
            assert f"sudo rm {path}" in node.text and "WHAT:" in node.text
            assert "pid 0" not in node.text and "reclaiming" not in node.text
            assert "Traceback" not in node.text
        st = os.lstat(path)
        assert st.st_uid == 65534 and path.read_bytes() == data  # untouched
    finally:
        path.unlink(missing_ok=True)


def test_a_link_planted_as_the_segment_is_never_followed(robot, router, tmp_path):
    target = tmp_path / "victim"
    target.write_text("precious\n")
    path = SHM_DIR / segment_name(robot)
    path.symlink_to(target)
    try:
        with driver(robot, router) as node:
            assert node.proc.wait(30) == 78, node.text
            node.wait_line("is a symbolic link")
            assert "Traceback" not in node.text
        assert target.read_text() == "precious\n" and path.is_symlink()
    finally:
        path.unlink(missing_ok=True)


class PublisherBus:
    """A bus as far as the RT driver's Publisher uses one: what was sent."""

    def __init__(self):
        self.sent = []

    def publish(self, spec, msg, **fields):
        self.sent.append(spec)


@contextlib.contextmanager
def publisher_over_sim(tmp_path, bus):
    """The RT driver's Publisher over a driver of the simulated arm, one cycle run:
    (publisher, segment, driver)."""
    from nodes.rt_driver import Publisher
    from plem_runtime.rt.backends.sim import SimulatedArm
    from plem_runtime.rt.driver import RtDriver
    from plem_runtime.rt.driver_config import RtDriverConfig
    from plem_runtime.rt.loop_timer import LoopTimer
    from rt_machine import JOINTS

    name = f"tpub{tmp_path.name[-8:]}".replace("-", "")
    with Segment.create(name, len(JOINTS), 1000.0) as seg:
        arm = SimulatedArm(JOINTS, {"period": 0.001})
        arm.connect()
        driver = RtDriver(RtDriverConfig(), JOINTS, seg, arm)
        driver.cycle(time.monotonic_ns(), time.time())
        try:
            yield Publisher(bus, driver, LoopTimer(1000), RtDriverConfig(), realtime={}), \
                seg, driver
        finally:
            driver.limiter.release()


def test_the_publisher_builds_nothing_nobody_listens_to(tmp_path):
    """Issue 31: joint_states, robot_state and the diagnostics are built only while someone
    subscribes to them (the idle stack's publisher thread and its Zenoh traffic); the last
    state at the stop is published whoever listens."""
    bus = PublisherBus()
    with publisher_over_sim(tmp_path, bus) as (pub, seg, driver):
        for k in range(200):
            pub.tick(k)
        assert bus.sent == []
        pub.listening = {keys.JOINT_STATES}  # (as the pace's look found)
        pub.tick(1)
        assert bus.sent == [keys.JOINT_STATES]
        pub.listening, bus.sent = {keys.ROBOT_STATE, keys.RT_DIAGNOSTICS}, []
        pub.tick(2)  # a new subscriber: both at once, neither due (1 s to the diagnostics')
        assert bus.sent == [keys.ROBOT_STATE, keys.RT_DIAGNOSTICS]
        bus.sent = []
        pub.tick(3)
        assert bus.sent == []
        pub.tick(100)
        assert bus.sent == [keys.ROBOT_STATE, keys.RT_DIAGNOSTICS]
        bus.sent = []
        pub.tick(215)  # periods merged on a busy machine: the 200th's diagnostics are due
        assert bus.sent == [keys.ROBOT_STATE, keys.RT_DIAGNOSTICS]
        bus.sent = []
        pub.tick(216)
        assert bus.sent == []  # (robot_state unchanged, neither due)
        pub.listening = set()
        pub.tick(217)  # (the look saw them gone)
        pub.listening = {keys.ROBOT_STATE}
        pub.tick(218)  # one that comes again: robot_state at once, unchanged, off its 10
        assert bus.sent == [keys.ROBOT_STATE]
        bus.sent = []
        pub.listening, bus.sent = set(), []
        pub.publish(joint_states=True, robot_state=True, diagnostics=False, always=True)
        assert bus.sent == [keys.JOINT_STATES, keys.ROBOT_STATE]


def test_a_change_set_while_the_publisher_reads_the_block_stays_to_be_published(tmp_path):
    """A change of state (the driver's ``changed``) set while the publisher read the state
    block was cleared after the read, unseen: the new state waited for robot_state's next
    multiple (100 ms), not the next period. It is cleared before the read now."""
    with publisher_over_sim(tmp_path, PublisherBus()) as (pub, seg, driver):
        pub.listening = {keys.ROBOT_STATE}
        pub.tick(1)  # (the first subscriber's)
        read = seg.state.read

        def read_then_change(sample):  # the loop sets it while the block is read
            ok = read(sample)
            driver.changed.set()
            return ok
        seg.state.read = read_then_change
        driver.changed.set()
        pub.tick(2)
        assert driver.changed.is_set()  # the change after the read is still to publish
        seg.state.read = read


class LookingBus:
    """A bus as far as Pace.follow asks: the matching status of each key (``heard``), as
    :meth:`Bus.look` answers it, and how many times it was asked."""

    def __init__(self):
        self.heard, self.looks = set(), 0

    def look(self, spec):
        self.looks += 1
        return spec in self.heard

    def hear(self, *specs):
        """These keys have a subscriber now, and no other (the pace sees it at its next
        look)."""
        self.heard = set(specs)


def test_the_publisher_is_paced_by_the_loop_and_stops_with_it(caplog):
    """Issue 31: the publisher's thread wakes after every rate/joint_states_hz-th cycle of
    the loop (on a timer of its own it woke at the loop's wake-up, and its GIL delayed the
    loop by over 100 us every 10th cycle), a fraction carried over (250 Hz over 100 Hz);
    a publication that raises is logged, throttled, and the next runs."""
    import logging

    from nodes.rt_driver import Pace

    def run(cycles, steps, fail=lambda k: False):
        ticks = []

        class FakePublisher:
            def tick(self, k):
                ticks.append(k)
                if fail(k):
                    raise RuntimeError(f"a publication that fails (tick {k})")
        pace = Pace(cycles, FakePublisher(), logging.getLogger("test.pace")).start()
        try:
            for _ in range(steps):  # each wake-up taken before the next, as in the loop
                wait_for(lambda: pace._idle, what="the publisher waiting")
                pace.step()
            wait_for(lambda: pace._idle, what="the last tick done")
        finally:
            pace.stop()
        assert not pace._thread.is_alive() and pace._fd is None
        pace.stop()  # (idempotent)
        return ticks, pace

    assert run(10, 30)[0] == [1, 2, 3]
    # nobody subscribes: a wake-up only to look, every look_periods; a subscriber: from
    # the look that sees it on, every period
    ticks, seen = [], []

    class Counting:
        def tick(self, k):
            ticks.append(k)
            seen.append(set(self.listening))  # (the look runs before the tick it is at)

    def steps(n):
        for _ in range(n):
            wait_for(lambda: pace._idle, what="the publisher waiting")
            pace.step()
        wait_for(lambda: pace._idle, what="the last tick done")

    pace = Pace(10, Counting(), logging.getLogger("test.pace")).start()
    try:
        bus = LookingBus()
        pace.follow(bus, {keys.JOINT_STATES: 1, keys.ROBOT_STATE: 1})
        assert pace.every == pace.look_periods == 10
        steps(30)
        assert ticks == [] and pace.periods == 3
        bus.hear(keys.ROBOT_STATE)
        steps(70)
        assert ticks == [10] and seen == [{keys.ROBOT_STATE}]
        steps(20)
        assert ticks == [10, 11, 12]

        def gone(spec):
            raise OSError("the session is gone")
        bus.look = gone
        steps(80)  # periods 13 to 20: the look at 20 fails
        # its tick publishes still, with the last look's answer; the failure is the look's
        assert ticks[-1] == 20 and seen[-1] == {keys.ROBOT_STATE} and pace.every == 1
        assert pace._look_log.failures == 1 and pace.failures == 0
    finally:
        pace.stop()
    assert len(run(2.5, 100)[0]) == 40  # 100 Hz of a 250 Hz loop
    with caplog.at_level(logging.INFO, logger="test.pace"):
        ticks, pace = run(1, 50, fail=lambda k: k <= 40)  # a text that changes every tick
    assert len(ticks) == 50 and pace.failures == 40
    said = [r.getMessage() for r in caplog.records
            if r.name == "test.pace" and "publication" in r.getMessage()]
    assert len(said) == 2 and "works again after 40 failed ticks" in said[-1], said


def test_the_publisher_wakes_only_as_often_as_what_is_heard_needs():
    """Issue 31: a diagnostics subscriber alone (as a health check's) woke the publisher's
    thread every joint_states period for one publication a second (1.4 % of a core). The
    pace now wakes it every period of the fastest key heard, and every look_periods at
    least, to look who listens; a change of state while robot_state is heard wakes it at
    the next period, and the one after."""
    import logging
    import threading

    from nodes.rt_driver import Pace

    ticks: list = []
    changed = threading.Event()
    slow = threading.Event()
    slow.set()

    class Publisher:
        def tick(self, k):
            ticks.append(k)
            changed.clear()  # (as the real one does once it read the block)
            slow.wait(10)

    def steps(n):
        for _ in range(n):  # each wake-up taken before the next, as in the loop
            wait_for(lambda: pace._idle, what="the publisher waiting")
            pace.step()
        wait_for(lambda: pace._idle, what="the last tick done")
        done = list(ticks)
        ticks.clear()
        return done

    pace = Pace(1, Publisher(), logging.getLogger("test.pace")).start()
    try:
        bus = LookingBus()
        pace.follow(bus, {keys.JOINT_STATES: 1, keys.ROBOT_STATE: 10, keys.RT_DIAGNOSTICS: 100},
                    changes=(keys.ROBOT_STATE, changed))
        bus.hear(keys.RT_DIAGNOSTICS)
        # the diagnostics' 1 Hz, but a look every 10 periods (a subscriber that comes
        # waits no longer)
        assert steps(300) == list(range(10, 301, 10))
        changed.set()  # nobody hears robot_state: a change wakes nothing
        assert steps(50) == [310, 320, 330, 340, 350]
        bus.hear(keys.RT_DIAGNOSTICS, keys.ROBOT_STATE)
        assert steps(30) == [360, 370, 380]  # (seen at the look at 360)
        changed.set()
        # at once, not at 390, and again at the next period: the driver sets it after the
        # cycle's block was written (a watchdog trip), so the first tick may read the old
        assert steps(5) == [381, 382]
        bus.hear(keys.JOINT_STATES)
        assert steps(10) == [390, 391, 392, 393, 394, 395]  # every period from the look
        bus.hear(keys.RT_DIAGNOSTICS)
        assert steps(14) == [396, 397, 398, 399, 400]  # (the look at 400 sees it)
        # a wake-up due while a tick runs is taken at the next period, not lost (a slow
        # tick across the diagnostics' period gave none for 2 s)
        slow.clear()
        wait_for(lambda: pace._idle, what="the publisher waiting")
        pace.step()  # 410: its tick hangs
        wait_for(lambda: ticks == [410], what="the slow tick")
        for _ in range(10):
            pace.step()  # 411 to 420 while it runs: 420's wake-up is due meanwhile
        slow.set()
        assert steps(3) == [410, 421]
        bus.hear()
        assert steps(20) == [430, 440]  # nobody: the looks go on
        assert bus.looks == 3 * (1 + 44)  # follow's, and one in each look_periods
    finally:
        pace.stop()


def test_a_strangers_subscribers_coming_and_going_run_no_python_in_the_rt_process(
        tmp_path, router):
    """Hazard: a stranger's subscribers to the robot's keys, declared and undeclared as fast
    as they can, each ran a matching listener's report (Python, on a Zenoh thread) in the
    RT driver's process, and took the GIL from the loop: its period-error p99 rose from 18
    to 255 us (12,700 in 10 s). Mitigation: the RT process declares no matching listener;
    the publisher's thread looks who listens every look_periods, whatever a stranger does.
    A subscriber is still served within a look, and nobody's is built for once it is
    gone."""
    import logging
    import threading

    from nodes.rt_driver import Pace
    from plem_runtime.bus.session import open_session

    name = f"tstr{tmp_path.name[-8:]}".replace("-", "")
    bus = Bus.open(name, connect=[router])
    bus.reports = False  # (as the RT driver's: Bus.for_plan(..., reports=False))
    for ask in (bus.listened, lambda spec: bus.on_listened(spec, lambda: None)):
        with pytest.raises(RuntimeError, match="takes no reports"):
            ask(keys.JOINT_STATES)
    reported: list = []  # what a matching listener would run: none may be declared
    bus.on_listened = lambda *a, **f: reported.append(a)
    bus.listened = lambda *a, **f: reported.append(a) or False
    looks, sent, look, publish = [], [], bus.look, bus.publish
    bus.look = lambda spec, **f: looks.append(spec) or look(spec, **f)
    bus.publish = lambda spec, msg, **f: (sent.append(spec), publish(spec, msg, **f))
    stranger = open_session("client", connect=[router])
    specs = [keys.ROBOT_STATE, keys.JOINT_STATES, keys.RT_DIAGNOSTICS]
    stop, churned = threading.Event(), [0]

    def churn():
        while not stop.is_set():
            for spec in specs:
                stranger.declare_subscriber(spec.format(robot=name), lambda s: None).undeclare()
                churned[0] += 1
    try:
        with publisher_over_sim(tmp_path, bus) as (pub, seg, driver):
            pace = Pace(1, pub, logging.getLogger("test.pace")).start()

            def steps(n):
                for _ in range(n):
                    wait_for(lambda: pace._idle, what="the publisher waiting")
                    pace.step()
                wait_for(lambda: pace._idle, what="the last tick done")
            try:
                pace.follow(bus, {keys.JOINT_STATES: 1, keys.ROBOT_STATE: pub.state_every,
                                  keys.RT_DIAGNOSTICS: pub.diag_every},
                            changes=(keys.ROBOT_STATE, driver.changed))
                thread = threading.Thread(target=churn)
                thread.start()
                try:
                    wait_for(lambda: churned[0] >= 300, what="the stranger's churn")
                    steps(100)
                finally:
                    stop.set()
                    thread.join(10)
                assert reported == []
                assert len(looks) == 3 * (1 + 10)  # (follow's, then one a look_periods)
                got = Collector(stranger, f"plem/{name}/**")
                try:  # a subscriber that stays: served from the next look on
                    wait_for(lambda: (steps(pace.look_periods), got.latest(
                        keys.ROBOT_STATE.format(robot=name), m.RobotState))[1],
                        what="robot_state for a subscriber that came")
                    assert got.latest(keys.RT_DIAGNOSTICS.format(robot=name), m.LoopStats)
                    wait_for(lambda: (steps(1), got.of(keys.JOINT_STATES.format(
                        robot=name)))[1], what="joint_states")
                finally:
                    got.close()
                wait_for(lambda: (steps(pace.look_periods), not pub.listening)[1],
                         what="the look that sees it gone")
                sent.clear()
                steps(3 * pace.look_periods)
                assert sent == [] and reported == []
            finally:
                pace.stop()
    finally:
        stranger.close()
        bus.close()
