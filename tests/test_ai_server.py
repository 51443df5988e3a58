"""The AI server end to end: real plem-launch processes on loopback, a simulated arm, and
policies in the server, in this test process (over Zenoh) and behind the openpi protocol."""

import contextlib
import math
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from conftest import Launch, free_port, node_pids, wait_for
from plem_runtime.bus import keys
from plem_runtime.bus import messages as m
from plem_runtime.ai.openpi import OpenpiClient, OpenpiError, OpenpiServer
from plem_runtime.client import RobotClient

DT = 1 / 30


class Robot:
    def __init__(self, launch: Launch, name: str = "testbot") -> None:
        self.launch = launch
        self.client = RobotClient(name, connect=[launch.endpoint])
        self.bus = self.client.bus
        self.statuses: list[m.AiStatus] = []
        self.states: list[m.JointState] = []
        self.bus.subscribe(keys.AI_STATUS, self.statuses.append)
        self.bus.subscribe(keys.JOINT_STATES, self.states.append)
        wait_for(lambda: self.states, 10, what="joint_states")
        self.names = list(self.states[-1].name)
        info = self.bus.request(keys.LIST_CONTROLLERS, m.EmptyRequest()).controllers
        assert info and info[0].state == "active"
        self.limits = {j.name: j for j in launch_plan(launch).joints}

    def start(self, policy: str, **kw) -> m.Ack:
        return self.bus.request(keys.AI_START, m.AiStartRequest(policy=policy, **kw),
                                timeout=10.0)

    def stop(self) -> m.Ack:
        return self.bus.request(keys.AI_STOP, m.EmptyRequest(), timeout=10.0)

    def status(self, cond, timeout=15.0, what="an AI status"):
        return wait_for(lambda: next((s for s in reversed(self.statuses[-5:]) if cond(s)),
                                     None), timeout,
                        what=f"{what}; last: {self.statuses[-1] if self.statuses else None}")

    def wait(self, cond, timeout: float, what: str):
        """wait_for, naming the last AI status on a timeout."""
        try:
            return wait_for(cond, timeout, what=what)
        except AssertionError as exc:
            raise AssertionError(f"{exc}; position {self.position()}; last status "
                                 f"{self.statuses[-1] if self.statuses else None}") from None

    def wait_at_rest(self, timeout: float = 10.0) -> None:
        # ten joint states in a row (0.1 s) standing: one alone can be a stop's overshoot
        # turning back through zero
        self.wait(lambda: len(self.states) >= 10 and all(
            abs(v) < 1e-4 for s in self.states[-10:] for v in s.velocity), timeout,
            what="the arm at rest")

    def position(self) -> list[float]:
        return list(self.states[-1].position)

    def assert_motion_within_limits(self, since: int = 0) -> None:
        """Every joint state from ``since`` on: finite, in range, and as fast as allowed."""
        seq = self.states[since:]
        for a, b in zip(seq, seq[1:]):
            dt = b.stamp - a.stamp
            for j, name in enumerate(b.name):
                lim = self.limits[name]
                x = b.position[j]
                assert math.isfinite(x)
                assert lim.min_position - 1e-6 <= x <= lim.max_position + 1e-6
                assert abs(b.velocity[j]) <= lim.max_velocity * 1.02
                if dt > 0:
                    assert abs(b.position[j] - a.position[j]) <= \
                        lim.max_velocity * 1.05 * dt + 1e-6

    def close(self) -> None:
        self.client.close()


def launch_plan(launch: Launch):
    """The plan the launch wrote (the joints' limits)."""
    import msgspec

    from plem_runtime.plan import LaunchPlan

    return msgspec.json.decode((launch.launch_dir() / "plan.json").read_bytes(),
                               type=LaunchPlan)


@pytest.fixture
def robot(tmp_path, make_pkg):
    pkg = make_pkg(srdf=False)
    with Launch(tmp_path, f"description_package:={pkg}", "bridge:=false") as launch:
        launch.ready()
        r = Robot(launch)
        assert r.client.set_mode("TRAJECTORY").accepted
        yield r
        r.close()


def ramp_rows(obs: m.Observation, goal: list[float], speed=0.3, accel=2.0, n=10):
    """A closed-loop test policy: accelerate from the observed state toward ``goal``."""
    q, v = list(obs.positions), list(obs.velocities)
    rows = []
    for _ in range(n):
        for j in range(len(q)):
            dist = goal[j] - q[j]
            want = math.copysign(min(speed, math.sqrt(2 * accel * abs(dist)) * 0.9), dist)
            v[j] += max(-accel * DT, min(accel * DT, want - v[j]))
            q[j] += v[j] * DT
        rows.append(list(q))
    return rows


def serve_policy(bus, name: str, infer):
    """A remote policy in this process, answering plem/<robot>/ai/policy/<name>/infer."""
    return bus.serve(keys.AI_POLICY_INFER, lambda req: infer(req.observation),
                     threaded=True, name=name)


# --- built-in policies ---------------------------------------------------------------------
def test_hold_runs_stops_and_keeps_the_arm_still(robot):
    home = robot.position()
    assert robot.start("hold").ok
    robot.status(lambda s: s.state == "running" and s.chunks >= 3, what="running hold")
    since = len(robot.states)
    time.sleep(0.5)  # let it run; the check below is on what happened meanwhile
    assert max(abs(a - b) for a, b in zip(robot.position(), home)) < 1e-3
    robot.assert_motion_within_limits(since)
    # a second start replaces the running policy
    assert robot.start("hold", fps=20.0).ok
    ack = robot.stop()
    assert ack.ok and not ack.reason
    st = robot.status(lambda s: s.state == "stopped", what="stopped")
    assert st.policy == "hold" and st.rejected == {}
    assert robot.stop().reason == "no policy was running"
    # the controller is free again for anyone
    goal = robot.client.move_to([h + 0.05 for h in home])
    assert goal.result(timeout=15).status is m.GoalStatus.SUCCEEDED


def wave_csv(path: Path, names, home, *, seconds: float, reach: float) -> Path:
    """A recording at 50 Hz: joint 0 eases out by ``reach`` rad, joint 1 out 0.1 and back."""
    lines = ["time," + ",".join(names)]
    for k in range(int(round(seconds / 0.02)) + 1):
        t = 0.02 * k
        q = list(home)
        q[0] += reach * (1 - math.cos(math.pi * t / seconds)) / 2
        q[1] += 0.1 * (1 - math.cos(2 * math.pi * t / seconds)) / 2
        lines.append(f"{t}," + ",".join(f"{x:.6f}" for x in q))
    path.write_text("\n".join(lines) + "\n")
    return path


def test_replay_plays_a_recording_on_the_arm(robot, tmp_path):
    home = robot.position()
    csv = wave_csv(tmp_path / "wave.csv", robot.names, home, seconds=2.0, reach=0.2)
    since = len(robot.states)
    assert robot.start("replay", params={"file": str(csv)}).ok
    robot.wait(lambda: abs(robot.position()[0] - (home[0] + 0.2)) < 2e-3 and
               abs(robot.position()[1] - home[1]) < 2e-3, 15, what="the end of the recording")
    st = robot.status(lambda s: s.chunks > 5, what="chunks")
    assert st.rejected == {} and st.policy_errors == 0, st
    robot.assert_motion_within_limits(since)
    assert robot.stop().ok


def stalls(pids: list[int], stop: threading.Event, pause: float = 0.25, run: float = 0.3):
    """A busy machine, for the processes ``pids``: stopped for ``pause`` s every
    ``pause + run`` s (SIGSTOP, SIGCONT), until ``stop``."""
    try:
        while not stop.is_set():
            for pid in pids:
                os.kill(pid, signal.SIGSTOP)
            stop.wait(pause)
            for pid in pids:
                os.kill(pid, signal.SIGCONT)
            stop.wait(run)
    finally:
        for pid in pids:
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGCONT)


def test_replay_under_load_is_late_not_lost(robot, tmp_path):
    """Slow cycles cost smoothness, not the run: the AI server stalled again and again mid
    replay (its chunks and goals late), the recording still plays to its end, within the
    limits, with late chunks re-timed instead of rejected."""
    home = robot.position()
    csv = wave_csv(tmp_path / "wave.csv", robot.names, home, seconds=3.0, reach=0.3)
    pids = [p for p in node_pids(str(robot.launch.root)) if
            "ai_server" in Path(f"/proc/{p}/cmdline").read_bytes().decode(errors="replace")]
    assert len(pids) == 1, pids
    since = len(robot.states)
    hog = subprocess.Popen([sys.executable, "-c", "while True: pass"])  # and a busy CPU
    try:
        assert robot.start("replay", params={"file": str(csv)}).ok
        done = threading.Event()
        load = threading.Thread(target=stalls, args=(pids, done), daemon=True)
        load.start()
        try:
            robot.wait(lambda: robot.statuses and robot.statuses[-1].actions_executed > 60,
                       20, what="the replay under load")
        finally:
            done.set()
            load.join()
    finally:
        hog.kill()
        hog.wait()
    robot.wait(lambda: abs(robot.position()[0] - (home[0] + 0.3)) < 2e-3 and
               abs(robot.position()[1] - home[1]) < 2e-3, 20, what="the end of the recording")
    st = robot.status(lambda s: s.chunks > 5, what="chunks")
    assert st.policy_errors == 0, st
    for reason in ("velocity_limit", "acceleration_limit", "truncated", "controller"):
        assert st.rejected.get(reason, 0) == 0, st
    robot.assert_motion_within_limits(since)
    assert robot.stop().ok


def test_hostile_policy_is_filtered_and_counted(robot):
    home = robot.position()
    lim0 = robot.limits[robot.names[0]]
    calls = {"n": 0}

    def hostile(obs: m.Observation) -> m.ActionChunk:
        calls["n"] += 1
        k = calls["n"] % 7
        rows = [list(obs.positions)] * 10
        names, stamp = list(obs.joint_names), obs.stamp
        if k == 1:
            rows = [[math.nan] * len(home)] * 10
        elif k == 2:
            rows = [[x + 1.0 for x in obs.positions]] * 10  # a jump
        elif k == 3:
            rows = [[lim0.max_position + 0.5] + list(obs.positions[1:])] * 10
        elif k == 4:
            names = names[:-1] + ["no_such_joint"]
        elif k == 5:
            stamp -= 5.0
        elif k == 6:
            rows = [list(obs.positions) + [0.0]] * 10
        return m.ActionChunk(joint_names=names, positions=rows, dt=DT,
                             observation_stamp=stamp)

    serve_policy(robot.bus, "hostile", hostile)
    since = len(robot.states)
    assert robot.start("remote_zenoh", params={"name": "hostile"}).ok
    st = robot.status(lambda s: len(s.rejected) >= 5 and s.chunks >= 2, what="rejections")
    for reason in ("not_finite", "max_relative_target", "joint_names", "stale", "size"):
        assert st.rejected.get(reason, 0) > 0, st.rejected
    assert robot.stop().ok
    robot.assert_motion_within_limits(since)
    assert max(abs(a - b) for a, b in zip(robot.position(), home)) < 1e-3


def test_starved_stream_brakes_holds_and_resumes_without_a_jump(robot):
    home = robot.position()
    goal = list(home)
    goal[0] += 0.4
    paused = threading.Event()

    def mover(obs):
        if paused.is_set():
            time.sleep(0.5)  # longer than the policy's timeout: the remote is "gone"
        return m.ActionChunk(joint_names=list(obs.joint_names), positions=ramp_rows(obs, goal),
                             dt=DT, observation_stamp=obs.stamp)

    serve_policy(robot.bus, "mover", mover)
    since = len(robot.states)
    assert robot.start("remote_zenoh", params={"name": "mover", "timeout": 0.3}).ok
    robot.wait(lambda: robot.position()[0] > home[0] + 0.08, 15, what="moving")
    paused.set()
    robot.status(lambda s: s.state == "starved" and s.policy_errors > 0, what="starved")
    robot.wait_at_rest()
    held = robot.position()
    assert held[0] < goal[0] - 0.02  # it stopped on the way, not at the goal
    time.sleep(0.3)
    assert max(abs(a - b) for a, b in zip(robot.position(), held)) < 1e-4  # holding
    paused.clear()
    robot.status(lambda s: s.state == "running", what="running again")
    robot.wait(lambda: abs(robot.position()[0] - goal[0]) < 5e-3, 20, what="the goal")
    robot.assert_motion_within_limits(since)
    # no jump anywhere: the velocity changes no faster than the acceleration limit
    seq = robot.states[since:]
    amax = robot.limits[robot.names[0]].max_acceleration
    for a, b in zip(seq, seq[1:]):
        if b.stamp > a.stamp:
            assert abs(b.velocity[0] - a.velocity[0]) <= amax * 1.05 * (b.stamp - a.stamp) \
                + 1e-3
    assert robot.stop().ok


def test_mode_change_mid_run_waits_then_resumes(robot):
    home = robot.position()
    goal = [h + 0.3 for h in home[:1]] + home[1:]
    serve_policy(robot.bus, "mover", lambda obs: m.ActionChunk(
        joint_names=list(obs.joint_names), positions=ramp_rows(obs, goal), dt=DT,
        observation_stamp=obs.stamp))
    assert robot.start("remote_zenoh", params={"name": "mover"}).ok
    robot.wait(lambda: robot.position()[0] > home[0] + 0.05, 15, what="moving")
    # an emergency stop mid-run (the one mode change allowed while moving)
    assert robot.client.set_mode("ESTOP").accepted
    robot.status(lambda s: s.state == "waiting_mode", what="waiting for TRAJECTORY")
    robot.wait_at_rest()
    stopped_at = robot.position()[0]
    time.sleep(0.3)
    assert abs(robot.position()[0] - stopped_at) < 1e-4  # nothing moves in ESTOP
    assert robot.client.set_mode("BRAKED", reset=True).accepted
    assert robot.client.set_mode("TRAJECTORY").accepted
    robot.status(lambda s: s.state == "running", what="running again")
    robot.wait(lambda: abs(robot.position()[0] - goal[0]) < 5e-3, 20, what="the goal")
    assert robot.stop().ok


# --- serving -------------------------------------------------------------------------------
def test_zenoh_infer_and_two_openpi_clients_at_once(robot):
    uri = f"ws://127.0.0.1:{robot.launch.ai_port}"
    state = robot.position()
    obs = m.Observation(stamp=time.time(), joint_names=robot.names, positions=state,
                        velocities=[0.0] * len(state), efforts=[0.0] * len(state))
    chunk = robot.bus.request(keys.AI_INFER, m.InferRequest(observation=obs))
    assert chunk.positions == [state] * 10 and "infer_ms" in chunk.server_timing
    named = robot.bus.request(keys.AI_POLICY_INFER, m.InferRequest(observation=obs),
                              name="hold")
    assert named.positions == chunk.positions
    results, errors = [], []

    def client(n):
        try:
            c = OpenpiClient(uri)
            for k in range(20):
                s = np.asarray(state, dtype=np.float32) + np.float32(0.001 * n)
                reply = c.infer({"observation/state": s, "prompt": f"client {n}"})
                assert reply["actions"].shape == (10, len(state))
                assert np.allclose(reply["actions"][0], s)
                assert "infer_ms" in reply["server_timing"]
                results.append(n)
            assert c.metadata["policy"] == "hold" and c.metadata["joint_names"] == robot.names
            c.close()
        except Exception as exc:  # reported below
            errors.append(exc)

    threads = [threading.Thread(target=client, args=(n,)) for n in range(2)]
    for t in threads:
        t.start()
    for _ in range(10):  # Zenoh clients at the same time
        assert robot.bus.request(keys.AI_INFER, m.InferRequest(observation=obs)).positions
    for t in threads:
        t.join(30)
    assert not errors, errors
    assert sorted(results) == [0] * 20 + [1] * 20
    bad = OpenpiClient(uri)
    with pytest.raises(OpenpiError) as info:
        bad.infer({"observation/state": np.zeros(2, dtype=np.float32)})
    assert "Traceback" not in str(info.value) and "this robot has" in str(info.value)


def test_remote_openpi_policy_against_a_test_server(robot):
    port = free_port()
    seen = []

    def infer(obs):
        seen.append(obs)
        state = np.asarray(obs["observation/state"], dtype=np.float32)
        return {"actions": np.tile(state, (8, 1))}

    server = OpenpiServer(infer, {"name": "test"}, port=port, api_key="s3cret")
    import asyncio

    loop = asyncio.new_event_loop()
    stop = asyncio.Event()
    started = threading.Event()
    thread = threading.Thread(target=lambda: loop.run_until_complete(
        server.serve(stop, started.set)), daemon=True)
    thread.start()
    assert started.wait(10)
    try:
        assert robot.start("remote_openpi", params={"port": port, "api_key": "wrong"}).ok
        st = robot.status(lambda s: s.policy_errors > 0, what="a refused key")
        assert "401" in st.last_error
        assert robot.start("remote_openpi", params={"port": port, "api_key": "s3cret"},
                           prompt="stay").ok
        robot.status(lambda s: s.state == "running" and s.chunks >= 3, what="running")
        assert seen[-1]["prompt"] == "stay"
        assert seen[-1]["observation/state"].dtype == np.float32
        assert robot.stop().ok
    finally:
        loop.call_soon_threadsafe(stop.set)
        thread.join(10)
        loop.close()


def test_policy_on_a_second_host_over_zenoh(tmp_path, make_pkg):
    """The "outgrow one machine" case: a second supervisor (another loopback port) runs
    only an AI server hosting the policy; the robot's AI server runs it with remote_zenoh."""
    home_csv = tmp_path / "far.csv"
    launch_file = (
        "from plem_runtime.launch import Bringup\n\n\n"
        "def generate_bringup():\n"
        "    return Bringup(description_package='testbot_description', rt_driver=False,\n"
        "                   controller_manager=False, planner=False, bridge=False,\n"
        "                   parameters={'ai_server': {'policies': {'gpu': {'type': 'replay',\n"
        f"                   'params': {{'file': {str(home_csv)!r}}}}}}},\n"
        "                   'default_policy': 'gpu'}})\n")
    pkg = make_pkg(srdf=False, files={"launch/policy_host.launch.py": launch_file})
    with Launch(tmp_path, f"description_package:={pkg}", "bridge:=false") as first:
        first.ready()
        robot = Robot(first)
        try:
            home = robot.position()
            lines = ["time," + ",".join(robot.names)]
            for k in range(76):
                t = 0.02 * k
                q = list(home)
                q[2] += 0.15 * (1 - math.cos(math.pi * t / 1.5)) / 2
                lines.append(f"{t}," + ",".join(f"{x:.6f}" for x in q))
            home_csv.write_text("\n".join(lines) + "\n")
            with Launch(tmp_path, str(pkg), "policy_host.launch.py",
                        f"zenoh_connect:={first.endpoint}",
                        env={"PLEM_PACKAGE_PATH": str(pkg.parent)}) as second:
                second.wait_line("hosting only")
                second.ready()
                assert robot.client.set_mode("TRAJECTORY").accepted
                assert robot.start("remote_zenoh", params={"name": "gpu"}).ok
                robot.wait(lambda: abs(robot.position()[2] - home[2] - 0.15) < 2e-3, 20,
                         what="the arm at the end of the remote recording")
                st = robot.status(lambda s: s.chunks > 3, what="chunks")
                assert st.rejected == {} and st.policy_errors == 0
                assert robot.stop().ok
                # two AI servers hold tokens for this robot; the robot's supervisor still
                # sees its own child hang (the other host's token does not mask it)
                import os
                import re
                import signal

                pid = int(re.search(r"ai_server: started, pid (\d+)", first.text).group(1))
                os.kill(pid, signal.SIGSTOP)
                first.wait_line("ai_server: running -> backoff (its liveliness token vanished")
                wait_for(lambda: first.text.count("ai_server: starting -> running") >= 2,
                         timeout=30, what="the robot's AI server restarted")
        finally:
            robot.close()


# --- an unchanged openpi client ------------------------------------------------------------
ARTIFACTS = __import__("pathlib").Path(__file__).parent / "artifacts"


@pytest.fixture(scope="session")
def openpi_python():
    """A venv of its own with openpi-client from PyPI (it pins numpy < 2), kept in
    tests/artifacts between local runs."""
    import subprocess
    import venv

    root = ARTIFACTS / "openpi-client-venv"
    python = root / "bin" / "python"
    ok = root / ".installed"
    if not ok.exists():
        venv.EnvBuilder(with_pip=True, clear=True).create(root)
        # openpi-client 0.1.2 imports typing_extensions without declaring it
        subprocess.run([str(python), "-m", "pip", "install", "-q", "openpi-client",
                        "typing_extensions"],
                       check=True, timeout=600)
        ok.write_text("openpi-client\n")
    return python


def test_openpi_client_unchanged_against_the_ai_server(tmp_path, make_pkg, openpi_python):
    import json
    import subprocess

    pkg = make_pkg(srdf=False)
    with Launch(tmp_path, f"description_package:={pkg}", "bridge:=false",
                env={"PLEM_AI_API_KEY": "k3y"}) as launch:
        launch.ready()
        run = subprocess.run([str(openpi_python), str(ARTIFACTS.parent / "openpi_client_check.py"),
                              "127.0.0.1", str(launch.ai_port), "6", "k3y"],
                             capture_output=True, text=True, timeout=120)
        assert run.returncode == 0, run.stderr
        seen = json.loads(run.stdout.strip().splitlines()[-1])
    assert "401" in seen["without_key"]
    meta = seen["metadata"]
    assert meta["policy"] == "hold" and meta["robot"] == "testbot" and meta["action_dim"] == 6
    assert seen["shape"] == [10, 6] and seen["dtype"] == "float32"
    assert seen["first"] == pytest.approx([0.1] * 6)
    assert "infer_ms" in seen["timing"]
    # openpi's way (a text frame, then close 1011), with the reason and not our traceback
    assert "Traceback" not in seen["error"] and "this robot has 6 joints" in seen["error"]
    assert seen["close_code"] == 1011
    assert seen["healthz"] == "OK\n"


# --- a cut link ----------------------------------------------------------------------------
class CuttableLink:
    """A TCP relay on loopback between a remote party and the robot's router: ``cut()``
    silences it (bytes are swallowed, as on a pulled cable: no FIN, no RST), ``restore()``
    lets new connections through again."""

    def __init__(self, target_port: int) -> None:
        import socket

        self.target = ("127.0.0.1", target_port)
        self.server = socket.socket()
        self.server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.server.bind(("127.0.0.1", 0))
        self.server.listen(16)
        self.port = self.server.getsockname()[1]
        self.up = threading.Event()
        self.up.set()
        self.generation = 0
        self.closed = False
        self.sockets: list = []
        threading.Thread(target=self._accept, daemon=True).start()

    def _accept(self) -> None:
        import socket

        while not self.closed:
            try:
                client, _ = self.server.accept()
            except OSError:
                return
            upstream = socket.create_connection(self.target)
            self.sockets += [client, upstream]
            gen = self.generation
            for a, b in ((client, upstream), (upstream, client)):
                threading.Thread(target=self._pump, args=(a, b, gen), daemon=True).start()

    def _pump(self, src, dst, gen: int) -> None:
        while not self.closed:
            try:
                data = src.recv(65536)
            except OSError:
                return
            if not data:
                return
            if self.up.is_set() and gen == self.generation:
                try:
                    dst.sendall(data)
                except OSError:
                    return
            # cut, or a connection from before the cut: swallowed

    def cut(self) -> None:
        self.up.clear()
        self.generation += 1  # connections from before stay silent for good

    def restore(self) -> None:
        self.up.set()

    def close(self) -> None:
        self.closed = True
        self.server.close()
        for s in self.sockets:
            try:
                s.close()
            except OSError:
                pass


REMOTE_POLICY = """
import math, sys, time
from plem_runtime.bus import keys, messages as m
from plem_runtime.bus.session import Bus
robot, endpoint, goal = sys.argv[1], sys.argv[2], float(sys.argv[3])
DT = 1 / 30
def infer(req):
    obs = req.observation
    q, v = list(obs.positions), obs.velocities[0]
    rows = []
    for _ in range(10):  # accelerate at 2 rad/s^2 toward 0.3 rad/s, brake into the goal
        dist = goal - q[0]
        want = math.copysign(min(0.3, math.sqrt(2 * 2.0 * abs(dist)) * 0.9), dist)
        v += max(-2.0 * DT, min(2.0 * DT, want - v))
        q[0] += v * DT
        rows.append(list(q))
    return m.ActionChunk(joint_names=list(obs.joint_names), positions=rows, dt=DT,
                         observation_stamp=obs.stamp)
with Bus.open(robot, connect=[endpoint]) as bus:
    bus.serve(keys.AI_POLICY_INFER, infer, threaded=True, name="far")
    print("serving", flush=True)
    sys.stdin.read()
"""


def test_a_cut_link_to_a_remote_policy_holds_the_arm_and_resumes(robot):
    import subprocess
    import sys

    link = CuttableLink(robot.launch.port)
    home = robot.position()
    goal = home[0] + 0.5
    remote = subprocess.Popen([sys.executable, "-c", REMOTE_POLICY, "testbot",
                               f"tcp/127.0.0.1:{link.port}", str(goal)],
                              stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert remote.stdout.readline().strip() == "serving"
        since = len(robot.states)
        assert robot.start("remote_zenoh", params={"name": "far", "timeout": 0.3}).ok
        robot.wait(lambda: robot.position()[0] > home[0] + 0.08, 15, what="moving")
        link.cut()
        robot.status(lambda s: s.state == "starved" and s.policy_errors > 0, what="starved")
        robot.wait_at_rest()
        held = robot.position()
        assert held[0] < goal - 0.02  # stopped on the way
        cut_stamp = robot.states[-1].stamp
        robot.wait(lambda: robot.states[-1].stamp > cut_stamp + 0.25, 5,
                   what="a quarter second of joint states while cut")
        assert max(abs(a - b) for a, b in zip(robot.position(), held)) < 1e-4  # holding
        link.restore()  # the remote's Zenoh session reconnects by itself
        robot.status(lambda s: s.state == "running", timeout=30, what="running again")
        robot.wait(lambda: abs(robot.position()[0] - goal) < 5e-3, 30, what="the goal")
        robot.assert_motion_within_limits(since)
        assert robot.stop().ok
    finally:
        remote.stdin.close()
        remote.wait(15)
        link.close()


def test_sensor_readings_reach_the_policy_and_a_stale_sensor_holds_the_arm(robot):
    """A camera (here a thread publishing 3x4 float32 frames) feeds every observation; when
    it goes quiet no chunk is asked for and the arm comes to rest."""
    publishing = threading.Event()
    publishing.set()
    done = threading.Event()
    frame = np.arange(12, dtype="<f4").reshape(3, 4)

    def camera() -> None:
        while not done.is_set():
            if publishing.is_set():
                robot.bus.publish(keys.SENSOR, m.SensorSample(
                    stamp=time.time(), data=m.Array(dtype="<f4", shape=[3, 4],
                                                    data=frame.tobytes())), name="wrist")
            time.sleep(1 / 30)

    seen: list[m.Observation] = []
    home = robot.position()
    goal = list(home)
    goal[0] += 0.5

    def looker(obs):
        seen.append(obs)
        return m.ActionChunk(joint_names=list(obs.joint_names), positions=ramp_rows(obs, goal),
                             dt=DT, observation_stamp=obs.stamp)

    threading.Thread(target=camera, daemon=True).start()
    try:
        serve_policy(robot.bus, "looker", looker)
        assert robot.start("remote_zenoh", params={"name": "looker"}, sensors=["wrist"]).ok
        robot.wait(lambda: robot.position()[0] > home[0] + 0.08, 15, what="moving")
        extra = seen[-1].extras["wrist"]
        got = np.frombuffer(extra.data, dtype=extra.dtype).reshape(extra.shape)
        assert extra.shape == [3, 4] and np.array_equal(got, frame)
        publishing.clear()
        st = robot.status(lambda s: "sensor(s) wrist" in s.last_error, what="the stale sensor")
        assert "plem/testbot/sensors/wrist" in st.last_error
        robot.wait_at_rest()
        asked, since_stamp = len(seen), robot.states[-1].stamp
        robot.wait(lambda: robot.states[-1].stamp > since_stamp + 0.3, 5,
                   what="a while without the camera")
        assert len(seen) == asked  # nothing was asked for without a fresh frame
        assert robot.position()[0] < goal[0] - 0.02
        publishing.set()
        robot.wait(lambda: abs(robot.position()[0] - goal[0]) < 5e-3, 20, what="the goal")
        assert robot.stop().ok
    finally:
        done.set()
