"""``plem eval`` (issue 30, section 3): episodes of a policy against a robot launched with
simulator:=mujoco scene:=table_cube, through the real stack, with real processes on
loopback. The policies are this test's own, answering over Zenoh (remote_zenoh)."""

from __future__ import annotations

import json

import pytest

from conftest import Launch, robot_name, run_plem
from plem_runtime.bus import keys
from plem_runtime.bus import messages as m
from plem_runtime.bus.session import Bus

mujoco = pytest.importorskip("mujoco", reason="the sim extra (mujoco) is not installed")

from scripted_policies import Pusher, greedy  # noqa: E402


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
    used = tmp_path / "used"
    used.mkdir()
    (used / "episode_001").mkdir()
    for args, what in ((["-n", "100000"], "episodes is out of range"),
                       (["--time", "86400"], "out of range"),
                       (["--params", "[1]"], "not a JSON object"),
                       (["--out", str(used)], "is not an empty folder")):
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


class _FakeBus:
    def subscribe(self, *a, **k):
        return None


class _FakeClient:
    """The RT driver's side of a robot in ``mode``: records each set_mode."""

    def __init__(self, mode):
        self.bus, self.mode, self.asked = _FakeBus(), mode, []

    def robot_state(self):
        return m.RobotState(stamp=0.0, mode=self.mode, fault=m.FaultCode.FOLLOWING_ERROR)

    def set_mode(self, mode, reset=False):
        self.asked.append((mode, reset))
        return m.SetModeReply(accepted=True, mode=mode)


@pytest.mark.parametrize("mode", [m.RobotMode.ESTOP, m.RobotMode.FAULT])
def test_eval_never_clears_a_fault_or_an_estop_it_has_not_proven_simulated(mode):
    """sim/state is anyone's to publish: before this run's own reset was answered, a FAULT is
    the operator's to acknowledge, and an ESTOP always is."""
    from plem_runtime.ai.evaluation import EvalConfig, Evaluator
    from plem_runtime.errors import PlemError

    client = _FakeClient(mode)
    ev = Evaluator(client, EvalConfig(robot="r", policy="hold"), log=lambda *a: None)
    with pytest.raises(PlemError) as err:
        ev.brake(timeout=1.0)
    assert mode.value in err.value.title and not client.asked
    ev.proven = True  # after a reset this run made: an episode's fault is cleared, not an ESTOP
    if mode is m.RobotMode.FAULT:
        ev.brake(timeout=1.0)
        assert client.asked == [(m.RobotMode.BRAKED, True)]
    else:
        with pytest.raises(PlemError):
            ev.brake(timeout=1.0)
        assert not client.asked
