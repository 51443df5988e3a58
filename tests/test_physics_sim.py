"""simulator:=mujoco: the RT driver's arm in MuJoCo physics, made from the package's URDF
(issue 30). The model is checked in process; the bring-up with real processes on loopback."""

from __future__ import annotations

import time

import pytest

from conftest import (Launch, brake, free_port, latest_status, robot_name, trajectory_mode,
                      wait_for)
from plem_runtime.bus import messages as m
from plem_runtime.client import RobotClient
from plem_runtime.description.loader import load
from plem_runtime.description.package_path import PackagePath
from plem_runtime.launch.description_to_plan import joints_from

mujoco = pytest.importorskip("mujoco", reason="the sim extra (mujoco) is not installed")

from plem_runtime.rt.backends.physics_arm import MujocoArm  # noqa: E402
from plem_runtime.sim.physics_model import build  # noqa: E402


def _arm(tmp_path, package="wim_description", scene=None, **build_args):
    description, _ = load(package)
    joints = joints_from(description)
    model = build(description.urdf_xml, joints, PackagePath(), cache_dir=tmp_path / "meshes",
                  scene=scene, **build_args)
    path = tmp_path / "sim_model.xml"
    path.write_text(model.xml)
    arm = MujocoArm(joints, {"model": str(path), "period": 0.001})
    arm.connect()
    return arm, joints, model


def _run(arm, seconds: float, command=None, hold: bool = False, t0: float = 0.0):
    """Step the arm as the driver does, 1 ms a cycle, from ``t0``; returns the last state."""
    state = None
    n = int(round(seconds * 1000))
    for k in range(n):
        now = t0 + (k + 1) * 0.001
        state = arm.read_state(now)
        arm.write_command(command(now) if command else state.position, hold)
    return state, t0 + n * 0.001


def test_the_arm_tracks_a_move_and_its_efforts_carry_gravity(tmp_path):
    arm, joints, _ = _arm(tmp_path)
    start = [j.initial for j in joints]
    arm.read_state(0.0)
    state, t = _run(arm, 0.2, lambda now: start)
    assert any(abs(e) > 0.5 for e in state.effort), state.effort  # gravity, at rest
    worst = 0.0

    def smooth(now):  # joint 1 by 0.4 rad in 1 s, a quintic
        x = min(max((now - t) / 1.0, 0.0), 1.0)
        return [p + (0.4 * (10 * x**3 - 15 * x**4 + 6 * x**5) if i == 1 else 0.0)
                for i, p in enumerate(start)]
    for k in range(1500):
        now = t + (k + 1) * 0.001
        state = arm.read_state(now)
        worst = max(worst, abs(state.position[1] - smooth(now - 0.001)[1]))
        arm.write_command(smooth(now), False)
    assert abs(state.position[1] - (start[1] + 0.4)) < 2e-3, state.position
    assert worst < 0.05, worst  # well inside the driver's following-error tolerance


def test_the_brakes_hold_the_arm_whatever_pushes_it(tmp_path):
    arm, joints, _ = _arm(tmp_path)
    arm.read_state(0.0)
    state, t = _run(arm, 0.05, hold=True)
    held = list(state.position)
    arm.inject("push", 1, 500.0)  # far beyond what gravity compensation carries
    state, t = _run(arm, 0.3, hold=True, t0=t)
    assert state.position == held
    arm.inject("clear")
    # without the brakes and with the same push, the servo gives way by kp's share
    arm.inject("push", 1, 50.0)
    state, t = _run(arm, 0.3, lambda now: held, t0=t)
    assert abs(state.position[1] - held[1]) > 1e-4


def test_freedrive_is_compliant_gravity_compensated_and_moved_by_contact(tmp_path):
    arm, joints, _ = _arm(tmp_path)
    arm.read_state(0.0)
    state, t = _run(arm, 0.05)
    arm.set_compliant(True)
    before = list(state.position)
    state, t = _run(arm, 0.5, t0=t)  # nothing pushes: it floats where it was
    assert max(abs(a - b) for a, b in zip(state.position, before)) < 2e-3, \
        (state.position, before)
    arm.inject("push", 0, 2.0)  # a hand on joint 0
    state, t = _run(arm, 0.3, t0=t)
    assert abs(state.position[0] - before[0]) > 0.01
    arm.inject("clear")
    arm.set_compliant(False)
    where = list(state.position)
    state, t = _run(arm, 0.3, lambda now: where, t0=t)
    assert max(abs(a - b) for a, b in zip(state.position, where)) < 5e-3


def test_effort_saturates_at_the_urdf_effort_limit(tmp_path):
    arm, joints, _ = _arm(tmp_path)
    arm.read_state(0.0)
    start = [j.initial for j in joints]
    far = [p + (1.0 if i == 1 else 0.0) for i, p in enumerate(start)]
    worst = 0.0
    t = 0.0
    for k in range(200):  # a step of 1 rad: the servo asks for far more than the limit
        t += 0.001
        state = arm.read_state(t)
        worst = max(worst, abs(state.effort[1]))
        arm.write_command(far, False)
    limit = joints[1].max_effort
    assert limit and worst <= limit * (1 + 1e-6), (worst, limit)
    assert worst > 0.9 * limit, (worst, limit)


def test_a_restarted_arm_resumes_the_state_it_kept(tmp_path):
    arm, joints, _ = _arm(tmp_path)
    arm.read_state(0.0)
    target = [j.initial + 0.2 for j in joints]
    _run(arm, 1.0, lambda now: target)
    kept = arm.state()
    positions = arm.positions()
    again, _, _ = _arm(tmp_path)
    assert again.resume_state(kept)
    assert again.positions() == pytest.approx(positions)
    assert not again.resume_state({**kept, "nq": kept["nq"] + 1})


def test_a_mimic_joint_follows_its_leader(tmp_path, make_pkg):
    pkg = make_pkg()
    urdf = next((pkg / "urdf").glob("*.urdf.xacro"))
    text = urdf.read_text()
    # a finger on the last link that mimics joint 5 at half its angle
    finger = ('<link name="finger"><inertial><mass value="0.1"/><inertia ixx="1e-4" ixy="0" '
              'ixz="0" iyy="1e-4" iyz="0" izz="1e-4"/></inertial></link>'
              '<joint name="finger_joint" type="revolute"><parent link="link6"/>'
              '<child link="finger"/><axis xyz="0 0 1"/><limit lower="-3" upper="3" '
              'effort="10" velocity="1"/><mimic joint="joint5" multiplier="0.5" '
              'offset="0.1"/></joint>')
    urdf.write_text(text.replace("</robot>", finger + "</robot>"))
    description, _ = load(str(pkg))
    assert "finger_joint" not in [j.name for j in joints_from(description)]
    joints = joints_from(description)
    model = build(description.urdf_xml, joints, PackagePath(), cache_dir=tmp_path / "c")
    assert any("finger_joint follows joint5" in n for n in model.notes)
    path = tmp_path / "m.xml"
    path.write_text(model.xml)
    arm = MujocoArm(joints, {"model": str(path)})
    arm.read_state(0.0)
    target = [j.initial + (0.6 if j.name == "joint5" else 0.0) for j in joints]
    _run(arm, 1.5, lambda now: target)
    finger_q = arm.data.qpos[arm.model.joint("finger_joint").qposadr[0]]
    assert finger_q == pytest.approx(0.5 * arm.positions()[-1] + 0.1, abs=5e-3)


def test_a_step_behind_the_clock_drops_time_rather_than_stall(tmp_path):
    arm, joints, _ = _arm(tmp_path)
    arm.read_state(0.0)
    before = arm._steps
    arm.read_state(1.0)  # the loop stalled for a second
    assert arm._steps - before == 20
    assert arm.behind_s == pytest.approx(1.0 - 0.02, abs=1e-6)


# the bring-up -----------------------------------------------------------------------------

def test_plem_launch_simulator_mujoco_moves_the_arm_in_physics(tmp_path, request):
    robot = robot_name(request)
    with Launch(tmp_path, f"robot_name:={robot}", "simulator:=mujoco", "scene:=table_cube",
                f"bridge_port:={free_port()}", "planner:=false") as launch:
        launch.ready(90)
        assert "simulator: mujoco" in launch.text, launch.text
        status = latest_status(robot, launch.endpoint)
        assert any(s.startswith("simulator: mujoco") for s in status.simulated), status
        model = launch.launch_dir() / "sim_model.xml"
        assert model.is_file() and "cube" in model.read_text()
        with RobotClient(robot, connect=[launch.endpoint]) as client:
            start = client.joint_state()
            assert any(abs(e) > 0.5 for e in start.effort), start  # gravity, at rest
            from plem_runtime.bus import keys
            stats = client._latest_of(keys.RT_DIAGNOSTICS, m.LoopStats, 10, 0)
            assert stats.realtime["physics_step"].endswith(" us"), stats.realtime
            trajectory_mode(client)
            target = [p + (0.3 if i == 0 else 0.0) for i, p in enumerate(start.position)]
            assert client.move_to(target).result(timeout=30).error_code == 0
            wait_for(lambda: max(abs(a - b) for a, b in zip(
                client.joint_state(newer_than=time.time()).position, target)) < 2e-3,
                what="the arm at its target, in joint_states")
            brake(client, "braked after the move")
            # plem eval's reset: the arm (and the cube) back at the start, no fault
            from plem_runtime.bus import keys
            reply = client.bus.request(keys.SIM_RESET, m.EmptyRequest(), timeout=10)
            assert reply.ok, reply.reason
            wait_for(lambda: max(abs(a - b) for a, b in zip(
                client.joint_state(newer_than=time.time()).position, start.position)) < 1e-6,
                what="the arm back at its start")
            state = client.robot_state(newer_than=time.time())
            assert state.fault is m.FaultCode.NONE and state.mode is m.RobotMode.BRAKED, state
    assert launch.proc.returncode == 0, launch.text


def _launch_print(*args: str, env=None):
    import subprocess
    import sys

    from conftest import clean_env
    return subprocess.run([sys.executable, "-m", "plem_runtime.cli.launch_command", *args],
                          capture_output=True, text=True, env=env or clean_env(), timeout=120)


def test_kinematic_is_the_default_and_says_so(tmp_path):
    result = _launch_print("--print")
    assert "simulation:   simulator: kinematic" in result.stdout, result.stdout


def test_a_reset_is_refused_unless_braked(tmp_path, request):
    robot = robot_name(request)
    with Launch(tmp_path, f"robot_name:={robot}", "simulator:=mujoco", "planner:=false",
                "bridge:=false", "ai_server:=false") as launch:
        launch.ready(90)
        with RobotClient(robot, connect=[launch.endpoint]) as client:
            from plem_runtime.bus import keys
            trajectory_mode(client)
            reply = client.bus.request(keys.SIM_RESET, m.EmptyRequest(), timeout=10)
            assert not reply.ok and "BRAKED" in reply.reason, reply


def test_without_mujoco_simulator_mujoco_says_how_to_install_it(tmp_path):
    fake = tmp_path / "nomujoco" / "mujoco"
    fake.mkdir(parents=True)
    (fake / "__init__.py").write_text("raise ImportError('No module named mujoco')\n")
    from conftest import clean_env
    result = _launch_print("simulator:=mujoco", "--print",
                           env=clean_env(PYTHONPATH=str(fake.parent)))
    assert result.returncode != 0
    assert "pip install 'plem-runtime[sim]'" in result.stderr, result.stderr
    assert "WHAT:" in result.stderr and "Traceback" not in result.stderr, result.stderr


def test_simulator_mujoco_never_replaces_a_real_robots_backend(tmp_path):
    """A launch whose RT driver drives a real robot (a backend of a vendor's) is never
    switched into simulation by simulator:=mujoco: refused before anything starts."""
    real = tmp_path / "real_robot.launch.py"
    real.write_text("from plem_runtime.launch import Bringup\n\n\n"
                    "def generate_bringup():\n"
                    "    return Bringup(parameters={'rt_driver': {'backend': 'acme_ethercat'}})\n")
    result = _launch_print("--print", str(real), "simulator:=mujoco")
    assert result.returncode != 0, result.stdout
    assert "acme_ethercat" in result.stderr and "use_mock_hardware:=true" in result.stderr, \
        result.stderr
    assert "Traceback" not in result.stderr
    result = _launch_print("--print", str(real))
    assert result.returncode == 0, result.stderr
    assert "simulator:" not in result.stdout  # a real backend: no simulator runs


def test_a_restarted_driver_resumes_the_arm_and_the_scene_where_they_were(tmp_path, request):
    from plem_runtime.bus import keys

    robot = robot_name(request)
    with Launch(tmp_path, f"robot_name:={robot}", "simulator:=mujoco", "scene:=table_cube",
                "planner:=false", "bridge:=false", "ai_server:=false") as launch:
        launch.ready(90)
        with RobotClient(robot, connect=[launch.endpoint]) as client:
            start = client.joint_state()
            trajectory_mode(client)
            target = [p + (0.25 if i == 0 else 0.0) for i, p in enumerate(start.position)]
            assert client.move_to(target).result(timeout=30).error_code == 0
            brake(client, "braked after the move")
            ack = client.bus.request(keys.SUPERVISOR_RESTART,
                                     m.RestartRequest(component="rt_driver"), timeout=30)
            assert ack.ok, ack.reason
            launch.wait_line("the simulated scene resumes where it was", 60)
            after = client.joint_state(newer_than=time.time(), timeout=30)
            assert max(abs(a - b) for a, b in zip(after.position, target)) < 2e-3, \
                (after.position, target)
            kept = (launch.launch_dir() / "sim_state.json").read_text()
            assert '"state"' in kept and '"qpos"' in kept
