"""Vendor packages as integrators bring them, and the thin wrapper that makes them pass.

The first half uses fixtures written here that reproduce what real vendor packages do (a
parametric top xacro that needs arguments, $(arg) in the root element, configs in per-type
folders, ROS2 flag-form limits with !degrees, a legacy fake_components plugin, an unprefixed
fixed joint). The second half runs the real packages of ../shared/corpus when present."""

import json
import time

import pytest

from conftest import Launch, clean_env, run_plem, trajectory_mode, write_package
from plem_runtime.bus import messages as m
from plem_runtime.client import RobotClient
from wrappers import WRAPPERS, block, write_wrapper

VENDOR_MACRO = """<?xml version="1.0"?>
<robot xmlns:xacro="http://wiki.ros.org/xacro">
  <xacro:macro name="acme_arm" params="arm_type prefix parent">
    <xacro:property name="lim" value="${xacro.load_yaml('$(find acme_description)/config/' + arm_type + '/joint_limits.yaml')['joint_limits']}"/>
    <joint name="mount" type="fixed"><parent link="${parent}"/><child link="${prefix}base"/></joint>
    <link name="${prefix}base"/>
    <xacro:macro name="j" params="i parent_link">
      <link name="${prefix}l${i}"/>
      <joint name="${prefix}j${i}" type="revolute">
        <parent link="${parent_link}"/><child link="${prefix}l${i}"/>
        <origin xyz="0 0 0.2" rpy="${(i % 2) * pi / 2} 0 0"/><axis xyz="0 0 1"/>
        <limit lower="${lim['j' + str(i)]['min_position']}" upper="${lim['j' + str(i)]['max_position']}"
               velocity="${lim['j' + str(i)]['max_velocity']}" effort="50"/>
      </joint>
    </xacro:macro>
    <xacro:j i="1" parent_link="${prefix}base"/>
    <xacro:j i="2" parent_link="${prefix}l1"/>
    <xacro:j i="3" parent_link="${prefix}l2"/>
    <xacro:j i="4" parent_link="${prefix}l3"/>
    <xacro:j i="5" parent_link="${prefix}l4"/>
    <xacro:j i="6" parent_link="${prefix}l5"/>
    <ros2_control name="acme" type="system">
      <hardware><plugin>fake_components/GenericSystem</plugin></hardware>
      <xacro:macro name="cj" params="i"><joint name="${prefix}j${i}">
        <command_interface name="position"/><state_interface name="position"/></joint></xacro:macro>
      <xacro:cj i="1"/><xacro:cj i="2"/><xacro:cj i="3"/><xacro:cj i="4"/><xacro:cj i="5"/><xacro:cj i="6"/>
    </ros2_control>
  </xacro:macro>
</robot>
"""
VENDOR_TOP = """<?xml version="1.0"?>
<robot xmlns:xacro="http://wiki.ros.org/xacro" name="$(arg name)">
  <xacro:arg name="name" default="acme"/>
  <xacro:arg name="arm_type" default="pick_one"/>
  <xacro:include filename="$(find acme_description)/urdf/acme_macro.xacro"/>
  <link name="world"/>
  <xacro:acme_arm arm_type="$(arg arm_type)" prefix="" parent="world"/>
</robot>
"""
VENDOR_LIMITS = "joint_limits:\n" + "".join(
    f"  j{i}:\n    has_position_limits: true\n    has_velocity_limits: true\n"
    f"    has_acceleration_limits: false\n    min_position: !degrees -170\n"
    f"    max_position: !degrees 170\n    max_velocity: !degrees 90\n" for i in range(1, 7))


@pytest.fixture
def vendor(tmp_path):
    root = tmp_path / "vendor"
    write_package(root / "acme_description", {
        "package.xml": "<package format='3'><name>acme_description</name></package>",
        "urdf/acme.urdf.xacro": VENDOR_TOP,
        "urdf/acme_macro.xacro": VENDOR_MACRO,
        "config/a6/joint_limits.yaml": VENDOR_LIMITS,
    })
    return root


def findings(proc):
    return json.loads(proc.stdout)["findings"]


def test_vendor_package_as_is_gets_a_precise_report(vendor):
    env = clean_env(PLEM_PACKAGE_PATH=str(vendor))
    proc = run_plem("validate-description", "acme_description", "--json", env=env)
    assert proc.returncode == 1 and "Traceback" not in proc.stderr
    got = {f["code"]: f for f in findings(proc)}
    assert set(got) >= {"PLEM104", "PLEM106", "PLEM109", "PLEM202", "PLEM201"}
    assert "root <robot> element" in got["PLEM202"]["why"]
    assert "config/a6/joint_limits.yaml" in got["PLEM109"]["why"]
    assert "'arm_type' ('pick_one')" in got["PLEM201"]["how"]


ACME_JOINTS = [f"j{i}" for i in range(1, 7)]


def test_thin_wrapper_keeps_the_vendor_block_or_collides_with_its_own(vendor, tmp_path):
    body = """  <xacro:include filename="$(find acme_description)/urdf/acme_macro.xacro"/>
  <link name="world"/>
  <xacro:acme_arm arm_type="a6" prefix="$(arg prefix)" parent="world"/>"""
    lim = {j: (-2.9, 2.9, 1.5) for j in ACME_JOINTS}
    # four files, keeping the vendor's (legacy mock) block: passes, with warnings only
    write_wrapper(tmp_path / "keep", "acme_plem_description", "acme", body, lim)
    env = clean_env(PLEM_PACKAGE_PATH=f"{tmp_path / 'keep'}:{vendor}")
    proc = run_plem("validate-description", "acme_plem_description", "--json", env=env)
    assert proc.returncode == 0, findings(proc)
    assert {f["code"] for f in findings(proc)} <= {"PLEM104", "PLEM207", "PLEM210"}
    # a block of its own as well: the joints are declared twice, and the finding says how
    write_wrapper(tmp_path / "both", "acme_plem_description", "acme",
                  body + "\n" + block("acme_hw", ["$(arg prefix)" + j for j in ACME_JOINTS]),
                  lim)
    env = clean_env(PLEM_PACKAGE_PATH=f"{tmp_path / 'both'}:{vendor}")
    proc = run_plem("validate-description", "acme_plem_description", "--json", env=env)
    got = {f["code"]: f for f in findings(proc)}
    assert proc.returncode == 1 and "PLEM214" in got, got
    assert "leaves its block out" in got["PLEM214"]["how"]


def test_wrapper_of_a_macro_with_ros2_control_switch_passes(tmp_path):
    root = tmp_path / "vendor"
    macro = VENDOR_MACRO.replace('params="arm_type prefix parent"',
                                 'params="arm_type prefix parent ros2_control:=true"')
    macro = macro.replace('<ros2_control name="acme"', '<xacro:if value="${ros2_control}">'
                          '<ros2_control name="acme"').replace(
        "</ros2_control>", "</ros2_control></xacro:if>")
    write_package(root / "acme_description", {
        "package.xml": "<package format='3'><name>acme_description</name></package>",
        "urdf/acme_macro.xacro": macro, "config/a6/joint_limits.yaml": VENDOR_LIMITS})
    body = """  <xacro:include filename="$(find acme_description)/urdf/acme_macro.xacro"/>
  <link name="world"/>
  <xacro:acme_arm arm_type="a6" prefix="$(arg prefix)" parent="world" ros2_control="false"/>
""" + block("$(arg prefix)acme_hw", ["$(arg prefix)" + j for j in ACME_JOINTS])
    write_wrapper(tmp_path / "ws", "acme_plem_description", "acme", body,
                  {j: (-2.9, 2.9, 1.5) for j in ACME_JOINTS})
    env = clean_env(PLEM_PACKAGE_PATH=f"{tmp_path / 'ws'}:{root}")
    proc = run_plem("validate-description", "acme_plem_description", "--json", env=env)
    got = [(f["code"], f["why"]) for f in findings(proc)]
    # passes; the fixed 'mount' joint of the vendor macro does not take the prefix, and
    # the block is inline rather than in urdf/*.ros2_control.xacro (warnings)
    assert proc.returncode == 0, got
    assert sorted(c for c, _ in got) == ["PLEM104", "PLEM210"]
    assert "mount" in dict(got)["PLEM210"]


# A vendor that includes its ros2_control file inside a macro body --------------------------
ZETA_RC = """<?xml version="1.0"?>
<robot xmlns:xacro="http://www.ros.org/wiki/xacro">
  <xacro:macro name="zeta_ros2_control" params="name prefix">
    <ros2_control name="${name}" type="system">
      <hardware><plugin>zeta_driver/ZetaHardwareInterface</plugin></hardware>
      <xacro:macro name="zj" params="i"><joint name="${prefix}a${i}">
        <command_interface name="position"/><state_interface name="position"/>
        <state_interface name="velocity"/></joint></xacro:macro>
      <xacro:zj i="1"/><xacro:zj i="2"/><xacro:zj i="3"/><xacro:zj i="4"/><xacro:zj i="5"/><xacro:zj i="6"/>
    </ros2_control>
  </xacro:macro>
</robot>
"""
ZETA_MACRO = """<?xml version="1.0"?>
<robot xmlns:xacro="http://www.ros.org/wiki/xacro">
  <xacro:macro name="zeta_robot" params="name prefix zeta_type">
    <xacro:include filename="$(find zeta_description)/urdf/zeta.ros2_control.xacro"/>
    <link name="${prefix}base"/>
    <xacro:macro name="seg" params="i parent">
      <link name="${prefix}l${i}"/>
      <joint name="${prefix}a${i}" type="revolute">
        <parent link="${parent}"/><child link="${prefix}l${i}"/>
        <origin xyz="0 0 0.15" rpy="${(i % 2) * pi / 2} 0 0"/><axis xyz="0 0 1"/>
        <limit lower="-2.8" upper="2.8" velocity="1.5" effort="40"/>
      </joint>
    </xacro:macro>
    <xacro:seg i="1" parent="${prefix}base"/><xacro:seg i="2" parent="${prefix}l1"/>
    <xacro:seg i="3" parent="${prefix}l2"/><xacro:seg i="4" parent="${prefix}l3"/>
    <xacro:seg i="5" parent="${prefix}l4"/><xacro:seg i="6" parent="${prefix}l5"/>
    <xacro:zeta_ros2_control name="${name}" prefix="${prefix}"/>
  </xacro:macro>
</robot>
"""
# the top-level file needs arguments: zeta_type has no default
ZETA_TOP = """<?xml version="1.0"?>
<robot name="zeta" xmlns:xacro="http://www.ros.org/wiki/xacro">
  <xacro:include filename="$(find zeta_description)/urdf/zeta_macro.xacro"/>
  <xacro:zeta_robot name="zeta" prefix="" zeta_type="$(arg zeta_type)"/>
</robot>
"""
ZETA_LIMITS = {f"a{i}": (-2.8, 2.8, 1.5) for i in range(1, 7)}
ZETA_CALL = """  <xacro:include filename="$(find zeta_description)/urdf/zeta_macro.xacro"/>
  <xacro:zeta_robot name="$(arg prefix)zeta_hw" prefix="$(arg prefix)" zeta_type="z6"/>"""
# the README's old method: redefine the vendor's ros2_control macro in the wrapper
ZETA_REDEFINED = """  <xacro:macro name="zeta_ros2_control" params="name prefix">
""" + block("${name}", ["${prefix}a" + str(i) for i in range(1, 7)]).replace("\n", "\n  ") + """
  </xacro:macro>"""


@pytest.fixture
def zeta(tmp_path):
    root = tmp_path / "vendor"
    write_package(root / "zeta_description", {
        "package.xml": "<package format='3'><name>zeta_description</name></package>",
        "urdf/zeta.urdf.xacro": ZETA_TOP, "urdf/zeta_macro.xacro": ZETA_MACRO,
        "urdf/zeta.ros2_control.xacro": ZETA_RC})
    return root


def test_vendor_that_needs_arguments_gets_a_precise_report(zeta):
    env = clean_env(PLEM_PACKAGE_PATH=str(zeta))
    got = _by_code(run_plem("validate-description", "zeta_description", "--json", env=env))
    assert {"PLEM106", "PLEM109", "PLEM202"} <= set(got)
    assert "no <xacro:arg name=\"zeta_type\"> declaration came before it" in \
        got["PLEM202"]["why"]


def test_a_redefinition_shadowed_by_a_macro_body_include_is_explained(zeta, tmp_path):
    """The README's old "redefine the vendor macro" method fails for this pattern: PLEM206
    says which definition won, where, and why the wrapper's lost."""
    write_wrapper(tmp_path / "ws", "zeta_plem_description", "zeta",
                  ZETA_REDEFINED + "\n" + ZETA_CALL, ZETA_LIMITS)
    env = clean_env(PLEM_PACKAGE_PATH=f"{tmp_path / 'ws'}:{zeta}")
    got = _by_code(run_plem("validate-description", "zeta_plem_description", "--json",
                            env=env))
    f = got["PLEM206"]
    assert "macro 'zeta_ros2_control' as defined at " \
           "zeta_description/urdf/zeta.ros2_control.xacro:3" in f["why"]
    assert "included inside the body of macro 'zeta_robot' " \
           "(zeta_description/urdf/zeta_macro.xacro:4)" in f["why"]
    assert "shadows the definition at urdf/zeta.urdf.xacro:4" in f["why"]
    assert "use_mock_hardware:=true" in f["how"]
    assert f["file"] == "zeta_description/urdf/zeta.ros2_control.xacro" and f["line"] == 5


def test_four_file_wrapper_of_the_pattern_launches_and_moves(zeta, tmp_path):
    """The method that works: keep the vendor's block and simulate it with
    use_mock_hardware:=true; four files, nothing shadowed, nothing copied."""
    pkg = write_wrapper(tmp_path / "ws", "zeta_plem_description", "zeta", ZETA_CALL,
                        ZETA_LIMITS)
    assert len([p for p in pkg.rglob("*") if p.is_file()]) == 4
    env = clean_env(PLEM_PACKAGE_PATH=str(zeta))
    plain = _by_code(run_plem("validate-description", str(pkg), "--json", env=env))
    assert set(plain) == {"PLEM104", "PLEM206"}  # the vendor plugin is not installed
    proc = run_plem("validate-description", str(pkg), "--json", "use_mock_hardware:=true",
                    env=env)
    assert proc.returncode == 0 and {f["code"] for f in findings(proc)} == {"PLEM104"}
    with Launch(tmp_path, f"description_package:={pkg}", "use_mock_hardware:=true",
                "planner:=false", "bridge:=false", "ai_server:=false",
                env={"PLEM_PACKAGE_PATH": str(zeta)}) as launch:
        launch.ready(timeout=60)
        with RobotClient("zeta_plem", connect=[launch.endpoint]) as client:
            trajectory_mode(client)
            handle = client.move_to({"a2": 0.5})
            assert handle.accepted, handle.reason
            assert handle.result(timeout=60).status is m.GoalStatus.SUCCEEDED
            moved = client.joint_state(newer_than=time.time())
            assert abs(moved.position[moved.name.index("a2")] - 0.5) < 0.01
    assert launch.proc.returncode == 0, launch.text


# The real vendor packages -------------------------------------------------------------------
VENDOR_EXPECTED = {
    "ur_description": {"PLEM109", "PLEM106", "PLEM202"},
    "indy_description": {"PLEM109", "PLEM106", "PLEM202"},
    "franka_description": {"PLEM101", "PLEM109", "PLEM106"},
    "ros2_control_demo_example_7": {"PLEM101", "PLEM109", "PLEM106"},
    "ros2_control_demo_description": {"PLEM101", "PLEM109", "PLEM106"},
    "indy_moveit": {"PLEM101", "PLEM103", "PLEM109", "PLEM106"},
    "kuka_lbr_iiwa_support": {"PLEM104", "PLEM109", "PLEM106", "PLEM206"},
    "dsr_description2": {"PLEM101", "PLEM109", "PLEM106"},
    "abb_irb1200_support": {"PLEM101", "PLEM109", "PLEM106"},
}


@pytest.mark.parametrize("package", sorted(VENDOR_EXPECTED))
def test_real_vendor_packages_get_a_precise_report(corpus, package):
    env = clean_env(PLEM_PACKAGE_PATH=str(corpus))
    proc = run_plem("validate-description", package, "--json", env=env)
    assert proc.returncode == 1 and "Traceback" not in proc.stderr
    got = {f["code"] for f in findings(proc)}
    assert VENDOR_EXPECTED[package] <= got, got


@pytest.mark.parametrize("vendor_pkg", sorted(WRAPPERS))
def test_real_vendor_wrappers_of_four_files_validate(corpus, tmp_path, vendor_pkg):
    write, args = WRAPPERS[vendor_pkg]
    pkg = write(tmp_path)
    assert sorted(str(p.relative_to(pkg)) for p in pkg.rglob("*") if p.is_file()) == [
        "PLEM_COMPAT_VERSION", "config/joint_limits.yaml", "package.xml",
        next(str(p.relative_to(pkg)) for p in (pkg / "urdf").iterdir())]
    env = clean_env(PLEM_PACKAGE_PATH=str(corpus))
    proc = run_plem("validate-description", str(pkg), "--json", *args, env=env)
    doc = json.loads(proc.stdout)
    assert proc.returncode == 0, doc["findings"]
    # what is left are warnings: the Recommended Pattern (no separate ros2_control file),
    # prefix support, Indy's legacy fake_components name
    assert {f["code"] for f in doc["findings"]} <= {"PLEM104", "PLEM207", "PLEM210"}
    assert doc["model"]["dof"] in (6, 7)


@pytest.mark.parametrize("vendor_pkg", sorted(WRAPPERS))
def test_real_vendor_wrappers_launch_and_move_in_simulation(corpus, tmp_path, vendor_pkg):
    """Each corpus robot, through its four-file wrapper, launches and moves; the move is
    checked against joint_states, the measured state."""
    write, args = WRAPPERS[vendor_pkg]
    pkg = write(tmp_path)
    robot = pkg.name.removesuffix("_description")
    env = {"PLEM_PACKAGE_PATH": str(corpus)}
    with Launch(tmp_path, f"description_package:={pkg}", *args, "planner:=false",
                "bridge:=false", "ai_server:=false", env=env) as launch:
        launch.ready(timeout=60)
        with RobotClient(robot, connect=[launch.endpoint]) as client:
            state = client.joint_state()
            if "rt_driver           start" in launch.text:
                trajectory_mode(client)
            name = state.name[0]
            goal = state.position[0] + 0.3
            handle = client.move_to({name: goal})
            assert handle.accepted, handle.reason
            result = handle.result(timeout=60)
            assert result.status is m.GoalStatus.SUCCEEDED, (result, launch.text)
            after = client.joint_state(newer_than=time.time())
            assert abs(after.position[0] - goal) < 0.01, after
    assert launch.proc.returncode == 0, launch.text


def _by_code(proc):
    return {f["code"]: f for f in findings(proc)}


def test_vendor_findings_suggest_only_what_the_files_support(corpus):
    env = clean_env(PLEM_PACKAGE_PATH=str(corpus))
    # franka: the top xacro defines no macro, so the advice is to declare its arguments
    # first and include it (xacro keeps an argument's first declaration); its joint_limits
    # files are in Franka's own format, so copying one is not suggested
    fr = _by_code(run_plem("validate-description", "franka_description", "--json", env=env))
    assert "defines no macro" in fr["PLEM101"]["how"] and "calls its macro" not in \
        fr["PLEM101"]["how"]
    assert '<xacro:arg name="hand"' in fr["PLEM101"]["how"]
    assert "copying it will not do" in fr["PLEM109"]["why"]
    assert "joint_limits:\n" in fr["PLEM109"]["how"] and "max_jerk" in fr["PLEM109"]["how"]
    # r6bot: a file that defines a macro -> include it and call that macro, by name
    r6 = _by_code(run_plem("validate-description", "ros2_control_demo_description", "--json",
                           env=env))
    assert "calls its macro 'r6bot_description'" in r6["PLEM101"]["how"]
    # ABB: the one urdf/*.xacro that builds a robot (the other only defines a macro)
    abb = _by_code(run_plem("validate-description", "abb_irb1200_support", "--json", env=env))
    assert "Rename it to urdf/irb1200_5_90.urdf.xacro" in abb["PLEM101"]["how"]
    # KUKA: a ROS2-form limits file under another name is readable: copy it; and its
    # ros2_control block, emitted by a vendor macro, is checked as it is (PLEM104 a warning)
    kuka = _by_code(run_plem("validate-description", "kuka_lbr_iiwa_support", "--json",
                             env=env))
    assert "Copy config/lbr_iiwa14_r820_joint_limits.yaml" in kuka["PLEM109"]["how"]
    assert kuka["PLEM104"]["severity"] == "warning"
    assert "urdf/lbr_iiwa_ros2_control_macro.xacro:" in kuka["PLEM104"]["why"]
    # Indy: of four readable files, the one the URDF's xacro reads comes first
    indy = _by_code(run_plem("validate-description", "indy_description", "--json", env=env))
    assert "the URDF's xacro reads it" in indy["PLEM109"]["why"]


def test_doosan_joint_list_group_plans_ik_and_fk(corpus, tmp_path, monkeypatch):
    """Doosan's SRDF gives group 'arm' as a list of joints: its chain is derived, so IK and
    FK work (they failed with "group 'arm' has no chain")."""
    from plem_runtime.description.loader import load
    from plem_runtime.launch.description_to_plan import joints_from
    from plem_runtime.motion.planning import Planner

    write, _ = WRAPPERS["dsr_description2"]
    pkg = write(tmp_path)
    srdf = corpus / "doosan-robot2" / "moveit_config_m0609" / "config" / "m0609.srdf"
    monkeypatch.setenv("PLEM_PACKAGE_PATH", str(corpus))
    d, warnings = load(str(pkg), srdf_file=str(srdf))
    assert d.srdf.group("arm").joints and not d.srdf.group("arm").chains
    assert "PLEM507" not in {w.code for w in warnings}
    planner = Planner(d.model, d.srdf, joints_from(d), d.kinematics)
    q = {f"joint{i}": 0.2 * i - 0.5 for i in range(1, 7)}
    pos, quat = planner.fk("arm", q)
    solved = planner.ik("arm", pos, quat, {n: 0.0 for n in q}, timeout=5.0)
    assert planner.fk("arm", solved)[0] == pytest.approx(pos, abs=2e-4)
