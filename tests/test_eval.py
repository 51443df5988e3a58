"""``plem eval`` (issue 30, section 3): episodes of a policy against a robot launched with
simulator:=mujoco scene:=table_cube, through the real stack, with real processes on
loopback. The policies are this test's own, answering over Zenoh (remote_zenoh)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from conftest import Launch, robot_name, run_plem
from plem_runtime.bus import keys
from plem_runtime.bus import messages as m
from plem_runtime.bus.session import Bus

mujoco = pytest.importorskip("mujoco", reason="the sim extra (mujoco) is not installed")

DT = 1 / 30
JOINTS = [f"joint{i}" for i in range(6)]
#: m: the tool's path through the cube (tcp, pointing down as at the start): above and
#: behind the cube (0.50, -0.20, 0.47; 4 cm), down beside it, then 24 cm along +x, which
#: pushes the cube past x = 0.60 (the scene's success region)
Y, Z = -0.2025, 0.47
ABOVE = [(0.42, Y, 0.53), (0.42, Y, Z)]
PUSH = [(0.42 + 0.02 * k, Y, Z) for k in range(1, 13)]
#: rad/s along the path (the joints' limits are 2.6 rad/s): slow enough to start from rest
#: again within the acceleration limit after a starved stream
SPEED = 0.2


def ik(model_path: str, initial: list[float], points) -> list[np.ndarray]:
    """Joint positions putting the tcp at each point with the start's orientation (damped
    least squares on MuJoCo's Jacobian of the launch's own sim_model.xml)."""
    model = mujoco.MjModel.from_xml_path(model_path)
    data = mujoco.MjData(model)
    qa = [int(model.joint(n).qposadr[0]) for n in JOINTS]
    da = [int(model.joint(n).dofadr[0]) for n in JOINTS]
    tcp = model.body("tcp").id

    def fk(q):
        data.qpos[qa] = q
        mujoco.mj_kinematics(model, data)
        mujoco.mj_comPos(model, data)
        return data.xpos[tcp].copy(), data.xmat[tcp].reshape(3, 3).copy()
    _, r0 = fk(np.array(initial))
    out, q = [], np.array(initial, float)
    for target in points:
        for _ in range(100):
            p, r = fk(q)
            err = np.concatenate([np.asarray(target) - p,
                                  0.5 * sum(np.cross(r[:, i], r0[:, i]) for i in range(3))])
            if np.linalg.norm(err) < 1e-8:
                break
            jp, jr = np.zeros((3, model.nv)), np.zeros((3, model.nv))
            mujoco.mj_jacBody(model, data, jp, jr, tcp)
            jac = np.vstack([jp[:, da], jr[:, da]])
            q = q + jac.T @ np.linalg.solve(jac @ jac.T + 1e-6 * np.eye(6), err)
        out.append(q.copy())
    return out


def timed(segments: list[list[np.ndarray]], step: float = 0.01):
    """The segments' joint paths, each with a quintic time scaling from rest to rest at about
    :data:`SPEED`: (times, rows)."""
    times, rows, t = [0.0], [np.asarray(segments[0][0], float)], 0.0
    for seg in segments:
        seg = np.asarray(seg, float)
        d = np.concatenate([[0], np.cumsum(np.linalg.norm(np.diff(seg, axis=0), axis=1))])
        n = int(max(d[-1] / SPEED * 1.875, 0.5) / step)
        for k in range(1, n + 1):
            x = k / n
            s = (10 * x**3 - 15 * x**4 + 6 * x**5) * d[-1]
            rows.append(np.array([np.interp(s, d, seg[:, j]) for j in range(seg.shape[1])]))
            times.append(t + k * step)
        t += n * step
    return np.array(times), np.array(rows)


class Pusher:
    """A scripted policy: the timed path from the start pose through the cube. Its clock
    runs with the wall clock but never more than :data:`LEAD` s ahead of where the arm is
    seen on the path (a starved stream or a busy machine does not let it run away from the
    arm), and starts again when the arm is back at the start pose (the next episode)."""

    LEAD = 0.3

    def __init__(self, model_path: str, initial: list[float]) -> None:
        above = ik(model_path, initial, ABOVE)
        push = ik(model_path, list(above[-1]), PUSH)
        self.initial = np.array(initial, float)
        self.times, self.rows = timed([[self.initial, *above], [above[-1], *push]])
        self.tau, self.last = 0.0, None
        self.episodes = 0

    def infer(self, obs: m.Observation) -> m.ActionChunk:
        q = np.array(obs.positions)
        if self.last is None or (np.max(np.abs(q - self.initial)) < 1e-3 and self.tau > 1.0):
            self.tau, self.last = 0.0, obs.stamp  # a new episode
            self.episodes += 1
        self.tau += max(obs.stamp - self.last, 0.0)
        self.last = obs.stamp
        window = (self.times >= self.tau - 1.0) & (self.times <= self.tau)
        near = self.times[window][np.argmin(np.linalg.norm(self.rows[window] - q, axis=1))]
        self.tau = min(self.tau, near + self.LEAD)
        ts = self.tau + DT * np.arange(1, 11)
        acts = [[float(np.interp(t, self.times, self.rows[:, j])) for j in range(6)]
                for t in ts]
        return m.ActionChunk(joint_names=list(JOINTS), positions=acts, dt=DT,
                             observation_stamp=obs.stamp)


def greedy():
    """A policy that asks for too much, one way a call in turn: joint1 a whole radian in one
    action (far beyond its velocity limit), then joint0 past its position limit."""
    calls = {"n": 0}

    def infer(obs: m.Observation) -> m.ActionChunk:
        calls["n"] += 1
        here = list(obs.positions)
        rows = [list(here) for _ in range(10)]
        for r in rows[1:] if calls["n"] % 2 else rows:
            if calls["n"] % 2:
                r[1] = here[1] - 1.0
            else:
                r[0] = 4.0
        return m.ActionChunk(joint_names=list(obs.joint_names), positions=rows, dt=DT,
                             observation_stamp=obs.stamp)
    return infer


def test_the_success_check_comes_from_the_scene_and_goes_out_in_the_sim_state(tmp_path):
    from pathlib import Path

    from plem_runtime.ai.evaluation import Summary, inside
    from plem_runtime.description.loader import load
    from plem_runtime.description.package_path import PackagePath
    from plem_runtime.launch.description_to_plan import joints_from
    from plem_runtime.rt.backends.physics_arm import MujocoArm
    from plem_runtime.sim.physics_model import build

    description, _ = load("wim_description")
    joints = joints_from(description)
    scene = Path(__file__).resolve().parents[1] / "configs" / "scenes" / "table_cube.xml"
    model = build(description.urdf_xml, joints, PackagePath(), cache_dir=tmp_path / "m",
                  scene=scene)
    path = tmp_path / "sim_model.xml"
    path.write_text(model.xml)
    arm = MujocoArm(joints, {"model": str(path)})
    assert arm.success == {"cube": [0.60, -0.35, 0.44, 0.85, -0.05, 0.60]}
    stamp, sim_time, qpos = arm.snapshot
    state = m.SimState(stamp=stamp, sim_time=sim_time, nq=len(qpos), qpos=qpos,
                       objects={b: qpos[a:a + 7] for b, a in arm.free_bodies.items()},
                       success=arm.success)
    back = m.decode(m.encode(state), m.SimState)  # plain numbers, as the driver sends them
    assert back.success == arm.success
    assert not inside(back.objects, back.success)  # the cube starts outside its region
    assert inside({"cube": [0.7, -0.2, 0.47, 1, 0, 0, 0]}, back.success)
    assert not inside({"cube": [0.7, -0.2, 0.47]}, {})  # no check: never a success
    assert Summary("r", "p", [], {}).as_dict()["success_rate"] is None


def _eval(launch: Launch, robot: str, *args: str, timeout: float = 240):
    return run_plem("eval", robot, "--connect", launch.endpoint, *args, timeout=timeout)


@pytest.fixture
def cube_robot(tmp_path, request):
    robot = robot_name(request)
    with Launch(tmp_path, f"robot_name:={robot}", "simulator:=mujoco", "scene:=table_cube",
                "planner:=false", "bridge:=false") as launch:
        launch.ready(90)
        yield robot, launch
    assert launch.proc.returncode == 0, launch.text


def _initial(launch: Launch, robot: str) -> list[float]:
    with Bus.open(robot, connect=[launch.endpoint]) as bus:
        limits = bus.request(keys.JOINT_LIMITS, m.EmptyRequest(), timeout=10)
    return [j.initial for j in limits.joints]


def test_a_scripted_push_succeeds_twice_from_the_reset(cube_robot, tmp_path):
    robot, launch = cube_robot
    pusher = Pusher(str(launch.launch_dir() / "sim_model.xml"), _initial(launch, robot))
    out = tmp_path / "runs"
    with Bus.open(robot, connect=[launch.endpoint]) as bus:
        bus.serve(keys.AI_POLICY_INFER, lambda req: pusher.infer(req.observation),
                  threaded=True, name="pusher")
        result = _eval(launch, robot, "--policy", "remote_zenoh", "--params",
                       '{"name": "pusher"}', "-n", "2", "--time", "40", "--out", str(out),
                       "--json")
    assert result.returncode == 0, result.stderr
    s = json.loads(result.stdout)
    assert s["success_check"] == {"cube": [0.60, -0.35, 0.44, 0.85, -0.05, 0.60]}, s
    assert s["episodes"] == 2 and s["successes"] == 2 and s["success_rate"] == 1.0, s
    first, second = s["per_episode"]
    for e in (first, second):
        assert e["result"] == "success", e
        assert 0.60 <= e["end_objects"]["cube"][0] <= 0.85, e  # judged from the simulation
        assert e["chunks"] > 0 and e["actions"] > 0, e
        # a bag per episode, with the arm's joint states in it
        from plem_runtime.recordings.recording import load_recording
        rec = load_recording(out / f"episode_{e['index']:03d}")
        assert len(rec["joint_states"]) > 50, e
    # both start from the reset: the cube back where it started, pushed again
    for a, b in zip(first["start_objects"]["cube"][:3], second["start_objects"]["cube"][:3]):
        assert abs(a - b) < 2e-3, (first["start_objects"], second["start_objects"])
    assert abs(second["start_objects"]["cube"][0] - 0.5) < 2e-3, second
    assert pusher.episodes == 2
    assert sorted(p.name for p in out.iterdir()) == ["episode_001", "episode_002"]


def test_a_policy_asking_too_much_is_filtered_and_counted(cube_robot, tmp_path):
    robot, launch = cube_robot
    initial = _initial(launch, robot)
    with Bus.open(robot, connect=[launch.endpoint]) as bus:
        states: list[m.JointState] = []
        bus.subscribe(keys.JOINT_STATES, states.append)
        policy = greedy()
        bus.serve(keys.AI_POLICY_INFER, lambda req: policy(req.observation), threaded=True,
                  name="greedy")
        result = _eval(launch, robot, "--policy", "remote_zenoh", "--params",
                       '{"name": "greedy"}', "-n", "1", "--time", "3")
        assert result.returncode == 0, result.stderr
        # the table: one episode, no success, the filter's rejections by reason
        out = result.stdout
        assert "time_limit" in out and "0/1 (0%)" in out, out
        for reason in ("velocity_limit", "position_limit", "truncated"):
            assert reason in out, out
        # the arm never went where the policy asked: it held at its start
        assert states and all(max(abs(a - b) for a, b in zip(s.position, initial)) < 0.01
                              for s in states), states[-1]


def test_eval_user_errors_say_what_why_how(cube_robot, tmp_path):
    robot, launch = cube_robot
    result = _eval(launch, robot, "--policy", "no_such_policy", "-n", "1", "--time", "2",
                   "--out", str(tmp_path / "none"))
    assert result.returncode != 0
    assert "refused policy 'no_such_policy'" in result.stderr, result.stderr
    assert "WHAT:" in result.stderr and "Traceback" not in result.stderr, result.stderr
    assert not (tmp_path / "none").exists()  # no folder left behind
    for args, what in ((["-n", "100000"], "episodes is out of range"),
                       (["--time", "86400"], "out of range"),
                       (["--params", "[1]"], "not a JSON object")):
        result = _eval(launch, robot, "--policy", "hold", *args)
        assert result.returncode == 2 and what in result.stderr, result.stderr
        assert "HOW:" in result.stderr, result.stderr


def test_eval_against_a_robot_not_simulated_in_physics_says_so(tmp_path, request):
    robot = robot_name(request)
    with Launch(tmp_path, f"robot_name:={robot}", "planner:=false", "bridge:=false") as launch:
        launch.ready(60)
        result = _eval(launch, robot, "--policy", "hold", "-n", "1", "--time", "2")
        assert result.returncode != 0
        assert "is not simulated in physics" in result.stderr, result.stderr
        assert "simulator:=mujoco" in result.stderr and "HOW:" in result.stderr
        assert "Traceback" not in result.stderr
        # a robot that is not up
        result = _eval(launch, robot + "x", "--policy", "hold", "-n", "1", "--time", "2")
        assert result.returncode != 0
        assert f"Robot '{robot}x' is not up" in result.stderr, result.stderr
        assert "HOW:" in result.stderr and "Traceback" not in result.stderr
