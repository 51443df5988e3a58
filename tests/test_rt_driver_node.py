"""The RT driver as a real process on a loopback Zenoh router."""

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
        wait_for(lambda: col.of(keys.key(keys.RT_DIAGNOSTICS, robot)), timeout=5,
                 what="diagnostics")
        for key_spec in (keys.JOINT_STATES, keys.ROBOT_STATE, keys.RT_DIAGNOSTICS):
            items = col.of(keys.key(key_spec, robot))
            assert items and all(enc == "application/json" for _, enc, _ in items)
        js = col.latest(js_key, m.JointState)
        assert js.name == [f"joint{i}" for i in range(6)]
        assert js.position == pytest.approx([0, 0, -1.57, 0, -1.57, 0])
        rs = col.latest(keys.key(keys.ROBOT_STATE, robot), m.RobotState)
        assert rs.mode is m.RobotMode.BRAKED and not rs.accepting_commands
        diag = col.latest(keys.key(keys.RT_DIAGNOSTICS, robot), m.LoopStats)
        assert diag.rate_hz == 1000 and diag.cycles > 500
        assert set(diag.realtime) == {"sched", "mlock", "timer_slack", "cpu"}
        # 100 Hz by default: the stamps of the samples received say about 100 a second
        stamps = [m.decode(b, m.JointState).stamp for _, _, b in col.of(js_key)]
        rate = (len(stamps) - 1) / (stamps[-1] - stamps[0])
        assert 60 < rate < 140, rate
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
            assert second.proc.wait(30) == 1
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
        assert node.proc.wait(30) == 1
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
