"""simulator:=mujoco with what vendor packages bring (issue 30, section 4): links without
<inertial>, mimic joints MuJoCo cannot follow, DAE meshes converted once; then every corpus
vendor's four-file wrapper launched in physics. The fixtures are this file's own small
URDFs; the corpus runs when present."""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

import pytest

from conftest import Launch, robot_name, trajectory_mode, wait_for
from wrappers import PHYSICS_ARGS, WRAPPERS
from plem_runtime.client import RobotClient
from plem_runtime.description.package_path import PackagePath

mujoco = pytest.importorskip("mujoco", reason="the sim extra (mujoco) is not installed")

from plem_runtime.rt.backends.physics_arm import MujocoArm  # noqa: E402
from plem_runtime.sim.physics_model import build  # noqa: E402


@dataclass
class _Joint:
    name: str
    initial: float = 0.0
    max_effort: float | None = 50.0


INERTIAL = ('<inertial><origin xyz="{x} 0 {z}"/><mass value="{mass}"/><inertia ixx="0.01" '
            'ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>')


def _urdf(inertial: bool = True, extra: str = "", visual: str = "") -> str:
    """A two-joint arm on a ``world`` link (as Indy and KUKA have): link1 turns about z
    (a cylinder from z=0.1 to 0.3), link2 about y (a box 0.3 m long); ``visual``: link1's
    <visual>, ``extra``: more links and joints."""
    def inert(x, z, mass):
        return INERTIAL.format(x=x, z=z, mass=mass) if inertial else ""
    return f"""<robot name="two">
  <link name="world"/>
  <link name="base"><collision><origin xyz="0 0 0.05"/><geometry><box size=".2 .2 .1"/>
    </geometry></collision>{inert(0, 0.05, 2.0)}</link>
  <joint name="mount" type="fixed"><parent link="world"/><child link="base"/></joint>
  <link name="link1">{visual}<collision><origin xyz="0 0 0.1"/><geometry>
    <cylinder radius="0.06" length="0.2"/></geometry></collision>
    {inert(0, 0.1, 1.5)}</link>
  <joint name="joint1" type="revolute"><parent link="base"/><child link="link1"/>
    <origin xyz="0 0 0.1"/><axis xyz="0 0 1"/>
    <limit lower="-3" upper="3" effort="50" velocity="2"/></joint>
  <link name="link2"><collision><origin xyz="0.15 0 0"/><geometry><box size=".3 .05 .05"/>
    </geometry></collision>{inert(0.15, 0, 1.0)}</link>
  <joint name="joint2" type="revolute"><parent link="link1"/><child link="link2"/>
    <origin xyz="0 0 0.3"/><axis xyz="0 1 0"/>
    <limit lower="-3" upper="3" effort="50" velocity="2"/></joint>
  {extra}
</robot>"""


JOINTS = [_Joint("joint1"), _Joint("joint2", initial=0.3)]


def _arm(tmp_path: Path, urdf: str, joints=JOINTS):
    model = build(urdf, joints, PackagePath(), cache_dir=tmp_path / "sim_meshes")
    path = tmp_path / "sim_model.xml"
    path.write_text(model.xml)
    arm = MujocoArm(joints, {"model": str(path), "period": 0.001})
    arm.connect()
    return arm, model


def _move(arm, joint: int, delta: float, seconds: float = 1.5):
    """Joint ``joint`` by ``delta`` in 1 s (a quintic), held ``seconds`` in all; the state."""
    start = arm.positions()
    arm.read_state(0.0)
    state = None
    for k in range(int(seconds * 1000)):
        now = (k + 1) * 0.001
        x = min(now, 1.0)
        state = arm.read_state(now)
        arm.write_command([p + (delta * (10 * x**3 - 15 * x**4 + 6 * x**5) if i == joint
                                else 0.0) for i, p in enumerate(start)], False)
    return start, state


TIP = """
  <link name="tip"/>
  <joint name="tip_joint" type="revolute"><parent link="link2"/><child link="tip"/>
    <origin xyz="0.3 0 0"/><axis xyz="1 0 0"/>
    <limit lower="-1" upper="1" effort="5" velocity="1"/></joint>
"""


def test_links_without_inertial_are_weighed_and_the_driver_loads_them(tmp_path):
    """KUKA's URDF has no <inertial> at all, and its meshes are not shipped: a moving link
    with nothing to weigh it by gets a token mass, in the saved MJCF the driver loads too
    (build's own compile had the URDF's <compiler> bounds; the saved file has the scene's)."""
    arm, model = _arm(tmp_path, _urdf(inertial=False, extra=TIP))
    notes = "\n".join(model.notes)
    assert "no <inertial> on link1, link2: weighed from the collision geometry" in notes, notes
    assert "no <inertial> and no collision geometry on tip: each weighs 1 g" in notes, notes
    assert arm.model.body_mass[arm.model.body("tip").id] == pytest.approx(1e-3)
    start, state = _move(arm, 1, 0.2)
    assert abs(state.position[1] - (start[1] + 0.2)) < 2e-3, state.position
    assert abs(state.effort[1]) > 0.1, state.effort  # link2's box carries its weight


FINGERS = """
  <link name="finger_a"><inertial><mass value="0.05"/><inertia ixx="1e-5" ixy="0" ixz="0"
    iyy="1e-5" iyz="0" izz="1e-5"/></inertial></link>
  <joint name="finger_a_joint" type="prismatic"><parent link="link2"/><child link="finger_a"/>
    <origin xyz="0.3 0 0"/><axis xyz="0 1 0"/>
    <limit lower="0" upper="0.04" effort="20" velocity="0.2"/></joint>
  <link name="finger_b"><inertial><mass value="0.05"/><inertia ixx="1e-5" ixy="0" ixz="0"
    iyy="1e-5" iyz="0" izz="1e-5"/></inertial></link>
  <joint name="finger_b_joint" type="prismatic"><parent link="link2"/><child link="finger_b"/>
    <origin xyz="0.3 0 0"/><axis xyz="0 -1 0"/>
    <limit lower="0" upper="0.04" effort="20" velocity="0.2"/>
    <mimic joint="finger_a_joint"/></joint>
  <link name="pointer"/>
  <joint name="pointer_joint" type="revolute"><parent link="link2"/><child link="pointer"/>
    <axis xyz="1 0 0"/><limit lower="-1" upper="1" effort="1" velocity="1"/>
    <mimic joint="mount" multiplier="2"/></joint>
  <link name="dial"/>
  <joint name="dial_joint" type="continuous"><parent link="link2"/><child link="dial"/>
    <axis xyz="1 0 0"/><mimic joint="no_such_joint"/></joint>
"""


def test_mimic_joints_follow_a_passive_leader_and_skip_one_that_is_not_there(tmp_path):
    """Franka's finger mimics a joint the arm does not actuate: the equality holds it to
    its passive leader. A mimic of a fixed joint (which MuJoCo's model lacks) or of a joint
    the URDF does not have is left out and named, where MuJoCo refused the whole model."""
    arm, model = _arm(tmp_path, _urdf(extra=FINGERS))
    notes = "\n".join(model.notes)
    assert "finger_b_joint follows finger_a_joint" in notes, notes
    assert "pointer_joint left free of mount" in notes, notes
    assert "dial_joint left free of no_such_joint" in notes, notes
    arm.inject("push", 0, 0.0)
    a, b = (arm.model.joint(n).qposadr[0] for n in ("finger_a_joint", "finger_b_joint"))
    arm.data.qpos[a] = 0.02  # a hand opens the passive finger
    _move(arm, 0, 0.1)
    assert arm.data.qpos[b] == pytest.approx(arm.data.qpos[a], abs=1e-3)


# the corpus vendors, launched ------------------------------------------------------------

@pytest.mark.parametrize("vendor_pkg", sorted(WRAPPERS))
def test_real_vendor_wrappers_move_in_physics(corpus, tmp_path, request, vendor_pkg):
    """Each corpus robot, through its four-file wrapper, under simulator:=mujoco: its second
    joint (a shoulder, which carries the arm's weight) moves 0.2 rad up to within 2e-3 rad
    in joint_states, and at rest there its efforts carry gravity."""
    write, args = WRAPPERS[vendor_pkg]
    args = tuple(dict.fromkeys((*args, *PHYSICS_ARGS.get(vendor_pkg, ()))))
    pkg = write(tmp_path)
    robot = robot_name(request)
    with Launch(tmp_path, f"description_package:={pkg}", f"robot_name:={robot}", *args,
                "simulator:=mujoco", "planner:=false", "bridge:=false", "ai_server:=false",
                env={"PLEM_PACKAGE_PATH": str(corpus)}) as launch:
        launch.ready(timeout=90)
        assert "simulator: mujoco" in launch.text, launch.text
        with RobotClient(robot, connect=[launch.endpoint]) as client:
            start = client.joint_state()
            trajectory_mode(client)
            # -0.2 rad lifts every corpus arm from its start pose (UR5e's +0.2 goes into
            # the floor, as the real one would)
            target = [p - (0.2 if i == 1 else 0.0) for i, p in enumerate(start.position)]
            result = client.move_to(target).result(timeout=60)
            assert result.error_code == 0, (result, launch.text)
            wait_for(lambda: max(abs(a - b) for a, b in zip(
                client.joint_state(newer_than=time.time()).position, target)) < 2e-3,
                timeout=10, what="the arm at its target, in joint_states")
            rest = client.joint_state(newer_than=time.time())
            assert max(abs(e) for e in rest.effort) > 1e-3, rest  # KUKA's 1 g links: 0.01
    assert launch.proc.returncode == 0, launch.text


# DAE meshes: converted once, cached by content ---------------------------------------------

def _dae(path: Path, size: float = 0.1) -> Path:
    """A box as COLLADA (trimesh writes it with pycollada, the sim extra's)."""
    import trimesh

    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(trimesh.creation.box(extents=(size, size, size)).export(file_type="dae"))
    return path


def _visual(uri: str) -> str:
    return f'<visual><geometry><mesh filename="{uri}"/></geometry></visual>'


def test_dae_meshes_are_converted_once_and_a_later_launch_converts_nothing(tmp_path,
                                                                           monkeypatch):
    """Two links show the same DAE bytes under two names: one conversion, one OBJ. A second
    launch folder under the same root (this user's) takes the OBJ from the first."""
    from plem_runtime.sim import mesh_convert

    one = _dae(tmp_path / "meshes" / "a.dae")
    two = tmp_path / "meshes" / "b.dae"
    two.write_bytes(one.read_bytes())
    extra = f'''<link name="deco">{_visual(two.as_uri())}</link>
      <joint name="deco_joint" type="fixed"><parent link="link2"/><child link="deco"/></joint>'''
    urdf = _urdf(visual=_visual(one.as_uri()), extra=extra)
    root = tmp_path / "launches"
    conversions = []
    real = mesh_convert._convert
    monkeypatch.setattr(mesh_convert, "_convert",
                        lambda data, suffix: conversions.append(suffix) or real(data, suffix))
    first_dir = root / "first" / mesh_convert.CACHE_FOLDER
    root.joinpath("first").mkdir(parents=True, mode=0o700)
    first = build(urdf, JOINTS, PackagePath(), cache_dir=first_dir)
    assert conversions == [".dae"], conversions
    objs = sorted(first_dir.glob("*.obj"))
    assert len(objs) == 1 and str(objs[0]) in first.xml, first.xml
    assert "a.dae" not in first.xml and "b.dae" not in first.xml
    assert sum("converted to OBJ" in n for n in first.notes) == 1, first.notes
    model = mujoco.MjModel.from_xml_string(first.xml)
    assert model.nmesh >= 1 and set(model.mesh_vertnum) == {8}  # the box's corners
    # the next launch: a new folder beside the first, nothing converted
    monkeypatch.setattr(mesh_convert, "_convert", lambda data, suffix: pytest.fail(
        "a previous launch's conversion was not reused"))
    root.joinpath("second").mkdir(mode=0o700)
    second = build(urdf, JOINTS, PackagePath(),
                   cache_dir=root / "second" / mesh_convert.CACHE_FOLDER)
    assert not any("converted" in n for n in second.notes), second.notes
    again = root / "second" / mesh_convert.CACHE_FOLDER / objs[0].name
    assert again.read_bytes() == objs[0].read_bytes() and str(again) in second.xml


# plem validate-description simulator:=mujoco ---------------------------------------------

def _decorated(make_pkg, tmp_path, visuals: dict[str, str]) -> Path:
    """The scaffold's package with a fixed link per visual mesh (file name -> URI) on link6."""
    pkg = make_pkg()
    urdf = next((pkg / "urdf").glob("*.urdf.xacro"))
    extra = "".join(
        f'<link name="${{prefix}}deco{i}">{_visual(uri)}</link><joint '
        f'name="${{prefix}}deco{i}_joint" type="fixed"><parent link="${{prefix}}link6"/>'
        f'<child link="${{prefix}}deco{i}"/></joint>' for i, uri in enumerate(visuals.values()))
    urdf.write_text(urdf.read_text().replace("</robot>", extra + "</robot>"))
    return pkg


def test_validate_description_simulator_mujoco_builds_the_model(make_pkg, tmp_path):
    from conftest import clean_env, run_plem

    pkg = _decorated(make_pkg, tmp_path, {
        "shell.dae": "package://testbot_description/meshes/shell.dae",
        "gone.stl": "package://testbot_description/meshes/gone.stl"})
    _dae(pkg / "meshes" / "shell.dae")
    env = clean_env(PLEM_PACKAGE_PATH=str(tmp_path))
    plain = run_plem("validate-description", str(pkg), env=env)
    assert plain.returncode == 0 and "PLEM70" not in plain.stdout, plain.stdout
    proc = run_plem("validate-description", str(pkg), "simulator:=mujoco", env=env)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "PLEM702" in proc.stdout and "gone.stl left out" in proc.stdout, proc.stdout
    assert "WHAT:" in proc.stdout and "HOW: Put the mesh where its URI points" in proc.stdout
    assert "simulator:=mujoco: MuJoCo model of 6 joints, cameras scene" in proc.stdout
    assert "shell.dae converted to OBJ" in proc.stdout, proc.stdout
    doc = json.loads(run_plem("validate-description", str(pkg), "simulator:=mujoco", "--json",
                              env=env).stdout)
    assert [f["code"] for f in doc["findings"]] == ["PLEM702"], doc["findings"]
    assert any("converted to OBJ" in line for line in doc["simulator"]), doc
    assert not list(pkg.rglob("*.obj"))  # the conversion went into a temporary folder


def test_validate_description_reports_a_model_mujoco_refuses(make_pkg, tmp_path):
    from conftest import clean_env, run_plem

    pkg = _decorated(make_pkg, tmp_path, {
        "bad.stl": "package://testbot_description/meshes/bad.stl"})
    (pkg / "meshes").mkdir()
    (pkg / "meshes" / "bad.stl").write_bytes(b"solid nothing\nthis is not an STL\n")
    env = clean_env(PLEM_PACKAGE_PATH=str(tmp_path))
    proc = run_plem("validate-description", str(pkg), "simulator:=mujoco", env=env)
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert "ERROR: MuJoCo cannot" in proc.stdout and "PLEM701" in proc.stdout, proc.stdout
    assert "WHY:" in proc.stdout and "HOW:" in proc.stdout and "Traceback" not in proc.stderr


def test_validate_description_without_mujoco_says_how_to_install_it(tmp_path):
    from conftest import clean_env, run_plem

    fake = tmp_path / "nomujoco" / "mujoco"
    fake.mkdir(parents=True)
    (fake / "__init__.py").write_text("raise ImportError('No module named mujoco')\n")
    proc = run_plem("validate-description", "wim_description", "simulator:=mujoco",
                    env=clean_env(PYTHONPATH=str(fake.parent)))
    assert proc.returncode == 1 and "PLEM701" in proc.stdout, proc.stdout + proc.stderr
    assert "pip install 'plem-runtime[sim]'" in proc.stdout and "Traceback" not in proc.stderr


# contact with the scene ------------------------------------------------------------------

def test_an_arm_driven_into_the_table_stops_there_and_trips_the_following_error(
        tmp_path, request):
    """scene:=table_cube, the default robot: joint1 to -1.0 rad would put the tool 26 cm
    below the table top (z=0.45). The arm stops on the table (the simulated state, put
    through the launch's own model, has every link above it), the servo's effort rises to
    hold the command it cannot reach, and the RT driver's following-error fault trips, as
    on hardware."""
    from plem_runtime.bus import keys
    from plem_runtime.bus import messages as m
    from conftest import Collector, free_port

    robot = robot_name(request)
    with Launch(tmp_path, f"robot_name:={robot}", "simulator:=mujoco", "scene:=table_cube",
                f"bridge_port:={free_port()}", "planner:=false", "bridge:=false",
                "ai_server:=false") as launch:
        launch.ready(90)
        with RobotClient(robot, connect=[launch.endpoint]) as client:
            rest = client.joint_state()
            trajectory_mode(client)
            target = [p if i != 1 else -1.0 for i, p in enumerate(rest.position)]
            handle = client.move_to(target)
            assert handle.accepted, handle.reason
            pressing: list[float] = []

            def faulted():
                state = client.joint_state(newer_than=time.time() - 0.005)
                pressing.append(abs(state.effort[1]))
                return client.robot_state().fault is m.FaultCode.FOLLOWING_ERROR
            wait_for(faulted, timeout=30, interval=0.01, what="the following-error fault")
            # the joint that leaves its command first: joint1, or a wrist joint the table twists
            assert "rad from its command" in client.robot_state().fault_text
            assert max(pressing) > 3 * abs(rest.effort[1]) + 10, (pressing, rest.effort)
            stopped = client.joint_state(newer_than=time.time())
            assert stopped.position[1] > -0.9, stopped  # short of its command by far
            key = keys.key(keys.SIM_STATE, robot)
            col = Collector(client.bus.session, key)
            try:
                sim = wait_for(lambda: col.latest(key, m.SimState), what="the sim state")
            finally:
                col.close()
        model = mujoco.MjModel.from_xml_path(str(launch.launch_dir() / "sim_model.xml"))
        data = mujoco.MjData(model)
        data.qpos[:] = sim.qpos
        mujoco.mj_kinematics(model, data)
        lowest = min(float(data.xpos[model.body(f"link{i}").id][2]) for i in (4, 5, 6))
        assert lowest > 0.45, lowest  # the wrist on the table top, not through it
    assert launch.proc.returncode == 0, launch.text
