"""URDF, ros2_control, DOF and prefix checks, and the cross-file checks (controllers, SRDF,
kinematics), each on a rendered package with one thing broken."""

import os
import shutil
from pathlib import Path

import pytest

from conftest import run_plem
from plem_runtime.description.loader import load, validate
from plem_runtime.description.package_path import PackagePath, builtin_root
from plem_runtime.errors import DescriptionError


def codes(rep):
    return [f.code for f in rep.findings]


def edit(pkg, rel, old, new, count=1):
    path = pkg / rel
    text = path.read_text()
    assert old in text, f"{old!r} not in {rel}"
    path.write_text(text.replace(old, new, count))


RC = "urdf/testbot.ros2_control.xacro"
URDF = "urdf/testbot.urdf.xacro"


def test_model_has_chain_order_dof_and_ros2_control(make_pkg):
    d, warnings = load(str(make_pkg(robot_type="indyrp2_v2")))
    assert d.model.actuated == tuple(f"joint{i}" for i in range(7)) and d.model.dof == 7
    block, = d.model.ros2_control
    assert block.plugin == "hardware/HardwareInterface"
    j = block.joints[0]
    assert j.command_names() == ["position", "velocity", "acceleration", "effort"]
    assert j.state_names() == ["position", "velocity", "effort"]
    assert d.robot_name == "testbot" and warnings == []


def test_missing_ros2_control_tag(make_pkg):
    pkg = make_pkg()
    edit(pkg, URDF, '<xacro:testbot_ros2_control prefix="$(arg prefix)"/>', "")
    assert "PLEM205" in codes(validate(str(pkg)))


def test_unknown_plugin_names_both(make_pkg):
    pkg = make_pkg()
    edit(pkg, RC, "<plugin>hardware/HardwareInterface", "<plugin>acme/Driver")
    f = next(f for f in validate(str(pkg)).findings if f.code == "PLEM206")
    assert "acme/Driver" in f.title and "hardware/HardwareInterface" in f.why


def test_legacy_fake_components_is_a_warning(make_pkg):
    pkg = make_pkg()
    edit(pkg, RC, "<plugin>hardware/HardwareInterface", "<plugin>fake_components/GenericSystem")
    rep = validate(str(pkg))
    assert codes(rep) == ["PLEM207"] and rep.ok


def test_undeclared_and_unknown_joints(make_pkg):
    pkg = make_pkg()
    edit(pkg, RC, '<joint name="${prefix}joint5">', '<joint name="${prefix}joint9">')
    rep = validate(str(pkg))
    assert "PLEM208" in codes(rep) and "PLEM209" in codes(rep)
    unknown = next(f for f in rep.findings if f.code == "PLEM209")
    lines = (pkg / RC).read_text().splitlines()
    assert unknown.file == RC and "joint9" in lines[unknown.line - 1]
    undeclared = next(f for f in rep.findings if f.code == "PLEM208")
    assert undeclared.file == URDF and "joint5" in \
        (pkg / URDF).read_text().splitlines()[undeclared.line - 1]


def test_joint_in_two_blocks(make_pkg):
    pkg = make_pkg()
    edit(pkg, URDF, '<xacro:testbot_ros2_control prefix="$(arg prefix)"/>',
         '<xacro:testbot_ros2_control prefix="$(arg prefix)"/>'
         '<xacro:testbot_ros2_control prefix="$(arg prefix)"/>')
    assert "PLEM214" in codes(validate(str(pkg)))


def test_dof_8_needs_a_custom_build(make_pkg):
    pkg = make_pkg()
    extra = ('<link name="${prefix}extra"/><joint name="${prefix}joint_x" type="prismatic">'
             '<parent link="${prefix}tcp"/><child link="${prefix}extra"/>'
             '<limit lower="0" upper="0.1" velocity="0.1" effort="10"/></joint>'
             '<link name="${prefix}extra2"/><joint name="${prefix}joint_y" type="continuous">'
             '<parent link="${prefix}extra"/><child link="${prefix}extra2"/>'
             '<limit velocity="1" effort="1"/></joint>')
    edit(pkg, URDF, '  <xacro:include', extra + '\n  <xacro:include')
    rep = validate(str(pkg))
    f = next(f for f in rep.findings if f.code == "PLEM211")
    assert "8 DOF" in f.title and "custom build" in f.how


def test_mimic_joints_are_not_counted(make_pkg):
    pkg = make_pkg()
    extra = ('<link name="${prefix}finger"/><joint name="${prefix}finger_joint" '
             'type="prismatic"><parent link="${prefix}tcp"/><child link="${prefix}finger"/>'
             '<mimic joint="${prefix}joint5"/>'
             '<limit lower="0" upper="0.04" velocity="0.1" effort="10"/></joint>')
    edit(pkg, URDF, '  <xacro:include', extra + '\n  <xacro:include')
    rep = validate(str(pkg))
    assert rep.ok, codes(rep)
    assert rep.description.model.dof == 6


def test_no_prefix_support_is_a_warning(make_pkg):
    pkg = make_pkg()
    edit(pkg, URDF, '<xacro:property name="prefix" value="$(arg prefix)"/>',
         '<xacro:property name="prefix" value=""/>')
    rep = validate(str(pkg))
    assert rep.ok and "PLEM210" in codes(rep)


def test_partially_prefixed_names(make_pkg):
    pkg = make_pkg()
    edit(pkg, URDF, '<joint name="${prefix}tcp_joint"', '<joint name="tcp_joint"')
    edit(pkg, RC, '<ros2_control name="${prefix}testbot_hardware"',
         '<ros2_control name="testbot_hardware"')
    found = [f for f in validate(str(pkg)).findings if f.code == "PLEM210"]
    assert any("tcp_joint" in f.why for f in found)
    assert any("testbot_hardware" in f.why for f in found)


def test_load_raises_with_every_error(make_pkg):
    pkg = make_pkg(drop=("PLEM_COMPAT_VERSION", "config/joint_limits.yaml"))
    with pytest.raises(DescriptionError) as info:
        load(str(pkg))
    assert {f.code for f in info.value.findings} == {"PLEM106", "PLEM109"}
    text = info.value.render()
    assert text.count("ERROR:") == 2


# controllers.yaml -------------------------------------------------------------------------
CONTROLLERS = """controller_manager:
  ros__parameters:
    update_rate: 500
arm_controller:
  ros__parameters:
    type: joint_trajectory_controller/JointTrajectoryController
    joints: [joint0, joint1, joint2, joint3, joint4, joint5]
    command_interfaces: [position]
    state_interfaces: [position, velocity]
    constraints:
      stopped_velocity_tolerance: 0.02
      goal_time: 0.5
      joint0: {trajectory: 0.2, goal: 0.05}
"""


def test_controllers_yaml_is_read(make_pkg):
    rep = validate(str(make_pkg(files={"config/controllers.yaml": CONTROLLERS})))
    assert rep.ok and not rep.findings
    cfg = rep.description.controllers
    assert cfg.update_rate == 500
    arm = cfg.controllers["arm_controller"]
    assert arm.constraints.goal_time == 0.5
    assert arm.constraints.joints["joint0"].goal == 0.05


def test_humble_layout_with_type_under_controller_manager(make_pkg):
    text = CONTROLLERS.replace(
        "    update_rate: 500\n",
        "    update_rate: 500\n    arm_controller:\n      type: "
        "joint_trajectory_controller/JointTrajectoryController\n    jsb:\n      type: "
        "joint_state_broadcaster/JointStateBroadcaster\n").replace(
        "    type: joint_trajectory_controller/JointTrajectoryController\n    joints", "    joints")
    rep = validate(str(make_pkg(files={"config/controllers.yaml": text})))
    assert rep.ok and not rep.findings, [f.title for f in rep.findings]
    assert list(rep.description.controllers.controllers) == ["arm_controller"]


def test_controller_joint_and_interface_errors(make_pkg):
    text = CONTROLLERS.replace("joint5]", "joint7]").replace("[position, velocity]",
                                                           "[position, temperature]")
    rep = validate(str(make_pkg(files={"config/controllers.yaml": text})))
    assert "PLEM402" in codes(rep)
    f = next(f for f in rep.findings if f.code == "PLEM403")
    assert "temperature" in f.title and f.line == 9


def test_unknown_controller_type_is_a_warning(make_pkg):
    text = CONTROLLERS + "gripper:\n  ros__parameters:\n    type: acme/Gripper\n"
    rep = validate(str(make_pkg(files={"config/controllers.yaml": text})))
    assert rep.ok and codes(rep) == ["PLEM404"]


def test_controller_manager_realtime_parameters(make_pkg):
    """ros2_control_node's thread_priority (50 by default), lock_memory and cpu_affinity."""
    rep = validate(str(make_pkg(files={"config/controllers.yaml": CONTROLLERS})))
    cfg = rep.description.controllers
    assert (cfg.thread_priority, cfg.lock_memory, cfg.cpu_affinity) == (50, False, ())
    text = CONTROLLERS.replace("    update_rate: 500\n", "    update_rate: 500\n"
                               "    thread_priority: 0\n    lock_memory: true\n"
                               "    cpu_affinity: [0, 1]\n")
    cfg = validate(str(make_pkg(files={"config/controllers.yaml": text}))).description.controllers
    assert (cfg.thread_priority, cfg.lock_memory, cfg.cpu_affinity) == (0, True, (0, 1))
    for i, bad in enumerate(("thread_priority: 120", "lock_memory: maybe",
                             "cpu_affinity: [a]")):
        text = CONTROLLERS.replace("    update_rate: 500\n", f"    update_rate: 500\n    {bad}\n")
        rep = validate(str(make_pkg(name=f"rt{i}", files={"config/controllers.yaml": text})))
        f = next(f for f in rep.findings if f.code == "PLEM401")
        assert bad.split(":")[0] in f.title and f.line == 4 and not rep.ok


@pytest.mark.parametrize("text", ["[1, 2]", "arm: {}", "controller_manager: {ros__parameters: "
                                  "{update_rate: -1}}", "x: [unclosed"])
def test_broken_controllers_yaml(make_pkg, text):
    rep = validate(str(make_pkg(files={"config/controllers.yaml": text})))
    assert "PLEM401" in codes(rep) and not rep.ok


# SRDF --------------------------------------------------------------------------------------
SRDF = "srdf/testbot.srdf"


@pytest.mark.parametrize("old,new,code", [
    ('tip_link="tcp"', 'tip_link="flange"', "PLEM502"),
    ('<chain base_link="link0" tip_link="tcp"/>', '<chain base_link="tcp" tip_link="link0"/>',
     "PLEM502"),
    ('<joint name="joint2" value="-1.57"/>', '<joint name="joint2" value="4.0"/>', "PLEM503"),
    ('<joint name="joint2" value="-1.57"/>', '<joint name="jointX" value="0"/>', "PLEM503"),
    ('group="arm"', 'group="manipulator"', "PLEM503"),
    ('link1="link0" link2="link1"', 'link1="link0" link2="base"', "PLEM504"),
    ('<robot name="testbot">', '<robot name="other">', "PLEM506"),
    ('</robot>', '<sensor_frame name="x"/></robot>', "PLEM505"),
])
def test_srdf_checks(make_pkg, old, new, code):
    pkg = make_pkg()
    edit(pkg, SRDF, old, new)
    rep = validate(str(pkg))
    f = next((f for f in rep.findings if f.code == code), None)
    assert f is not None, codes(rep)
    if f.severity.value == "error":
        assert f.line is not None and f.file == SRDF


def test_srdf_not_xml(make_pkg):
    rep = validate(str(make_pkg(files={SRDF: "<robot><group></robot>"})))
    f = next(f for f in rep.findings if f.code == "PLEM501")
    assert f.line == 1


def test_kinematics_groups_must_match_srdf(make_pkg):
    rep = validate(str(make_pkg(files={"config/kinematics.yaml": "manipulator:\n"
                                      "  kinematics_solver: kdl_kinematics_plugin/"
                                      "KDLKinematicsPlugin\n"})))
    f = next(f for f in rep.findings if f.code == "PLEM602")
    assert "manipulator" in f.title and f.line == 1


def test_kinematics_without_srdf_is_a_warning(make_pkg):
    pkg = make_pkg(srdf=False, files={"config/kinematics.yaml": "arm: {}\n"})
    rep = validate(str(pkg))
    assert rep.ok and codes(rep) == ["PLEM603"]


def test_kinematics_bad_values_and_moveit2_wrapper(make_pkg):
    text = ("/**:\n  ros__parameters:\n    robot_description_kinematics:\n      arm:\n"
            "        kinematics_solver_timeout: -1\n")
    rep = validate(str(make_pkg(files={"config/kinematics.yaml": text})))
    f = next(f for f in rep.findings if f.code == "PLEM604")
    assert f.line == 5


def test_generated_controllers_use_only_the_offered_state_interfaces(make_pkg):
    """A block whose joints offer no velocity state (KUKA's) gets a generated JTC reading
    position alone, as ros2_controllers allows, not a controller that cannot start."""
    from plem_runtime.description.controllers_config import generated_state_interfaces

    pkg = make_pkg()
    assert generated_state_interfaces(validate(str(pkg)).description.model) == \
        ["position", "velocity"]
    rc = pkg / RC
    rc.write_text(rc.read_text().replace('<state_interface name="velocity"/>', ""))
    assert generated_state_interfaces(validate(str(pkg)).description.model) == ["position"]


def test_a_controller_parameter_not_implemented_is_a_finding(make_pkg):
    """angle_wraparound was accepted silently and ignored: now every parameter the runtime
    does not implement is named, with what happens instead."""
    text = CONTROLLERS.replace("    constraints:\n", "    angle_wraparound: true\n"
                               "    interpolation_method: splines\n    constraints:\n")
    rep = validate(str(make_pkg(files={"config/controllers.yaml": text})))
    assert rep.ok  # warnings
    got = {f.title: f for f in rep.findings if f.code == "PLEM405"}
    wrap = got["Controller 'arm_controller': parameter 'angle_wraparound' is ignored"]
    assert "from the URDF joint type" in wrap.why and wrap.line == 10
    assert "Controller 'arm_controller': parameter 'interpolation_method' is ignored" in got


def test_continuous_joint_position_range_is_ignored_with_a_warning(make_pkg):
    from conftest import make_continuous

    pkg = make_pkg()
    urdf = pkg / "urdf" / "testbot.urdf.xacro"
    urdf.write_text(urdf.read_text().replace('<joint name="${prefix}joint5" type="revolute">',
                                             '<joint name="${prefix}joint5" type="continuous">'))
    rep = validate(str(pkg))  # joint_limits.yaml still gives joint5 a range
    assert rep.ok and "PLEM311" in codes(rep)
    lim = rep.description.limits["joint5"]
    assert lim.min_position is None and lim.max_position is None
    assert not validate(str(make_continuous(make_pkg(name="two")))).findings


def test_the_locator_index_finds_what_the_scan_found(tmp_path):
    """The file:line of a finding comes from an index of the sources (issue 28, item 9: a
    scan per finding made 10,000 joints take 40 s); it answers as the scan did."""
    from plem_runtime.description.loader import _Locator

    src = tmp_path / "robot.urdf.xacro"
    src.write_text('<robot name="r">\n'
                   '  <joint name="${prefix}j1" type="revolute"/> <link name="a"/>\n'
                   '  <joint name="j2" type="fixed"><x>j3</x></joint>\n'
                   '  <link name="${prefix}j1"/>\n'
                   '  <plugin>hardware/Hw</plugin> "odd\n'
                   '  <param name="a}b">x</param>\n</robot>\n')

    class Files:
        def display(self, path):
            return path.name

    locate = _Locator(Files(), [src])
    scan = _Locator(Files(), [src])
    scan._SPECIAL = frozenset(map(chr, range(32, 127)))  # every name by the scan
    for needle in ("j1", "j2", "j3", "a", "r", "revolute", "hardware/Hw", "a}b", "x",
                   "odd", "nothing", "prefix", "${prefix}j1", ""):
        assert locate(needle, "default") == scan(needle, "default"), needle
    assert locate("j1", None) == ("robot.urdf.xacro", 2)
    assert locate("j3", None) == ("robot.urdf.xacro", 3)
    assert locate("nothing", "default") == ("default", None)

# --- files a package names, bounded (issue 28, item 6) -------------------------------------
@pytest.mark.parametrize("kind,make_file,code", [
    ("FIFO", os.mkfifo, "PLEM004"),
    ("character device", lambda p: p.symlink_to("/dev/zero"), "PLEM004"),
    ("bytes, over the cap of 256 bytes", lambda p: p.write_text("1.0.0\n" + " " * 300), "PLEM107"),
])
def test_plem_compat_version_is_a_small_regular_file(make_pkg, kind, make_file, code):
    """As a link to /dev/zero it took 3.7 GB; as a FIFO it hung validation and launch."""
    pkg = make_pkg()
    (pkg / "PLEM_COMPAT_VERSION").unlink()
    make_file(pkg / "PLEM_COMPAT_VERSION")
    proc = run_plem("validate-description", str(pkg), timeout=60)
    out = proc.stdout + proc.stderr
    assert proc.returncode == 1 and "Traceback" not in out, out
    assert "PLEM_COMPAT_VERSION: it is" in out and kind in out and code in out, out
    assert "WHERE: PLEM_COMPAT_VERSION" in out


# --- $(find) of another package (issue 28, item 16) ----------------------------------------
def renamed_copy(root: Path, name: str = "acme_description") -> Path:
    """The built-in wim_description copied and renamed in package.xml only, its xacro still
    saying $(find wim_description); its ros2_control xacro edited (a fault the copy has and
    the built-in has not)."""
    pkg = root / "acme"
    shutil.copytree(builtin_root() / "wim_description", pkg)
    xml = pkg / "package.xml"
    xml.write_text(xml.read_text().replace("<name>wim_description</name>", f"<name>{name}</name>"))
    rc = pkg / "urdf" / "wim.ros2_control.xacro"
    rc.write_text(rc.read_text().replace('<joint name="${prefix}joint5">',
                                         '<joint name="${prefix}joint_gone">'))
    return pkg


def test_a_renamed_package_whose_xacro_finds_the_built_in_says_so(tmp_path):
    """It expanded the built-in wim_description's ros2_control xacro, not its own copy: the
    copy's fault (an unknown joint) went unseen, and only a misleading PLEM105 was left."""
    pkg = renamed_copy(tmp_path)
    rep = validate(str(pkg), package_path=PackagePath(environ={}))
    found = [f for f in rep.findings if f.code == "PLEM218"]
    assert len(found) == 1 and found[0].severity.value == "error", rep.findings
    f = found[0]
    assert f.title == ("$(find wim_description) resolves to the built-in package "
                       "'wim_description', not to this package 'acme_description'")
    assert str(builtin_root() / "wim_description") in f.why
    assert "urdf/wim.ros2_control.xacro too" in f.why and "renamed" in f.why
    assert (f.file, f.line) == ("urdf/wim.urdf.xacro", 179)
    assert "$(find acme_description)" in f.how
    assert not rep.ok


def test_a_find_of_a_package_on_the_users_path_with_the_same_file_is_a_warning(tmp_path):
    """ROS2 reads that package too (it is installed): said, not refused."""
    pkg = renamed_copy(tmp_path)
    vendor = tmp_path / "ws" / "wim_description"
    shutil.copytree(builtin_root() / "wim_description", vendor)
    rep = validate(str(pkg), package_path=PackagePath(environ={"PLEM_PACKAGE_PATH":
                                                              str(tmp_path / "ws")}))
    found, = [f for f in rep.findings if f.code == "PLEM218"]
    assert found.severity.value == "warning" and "PLEM_PACKAGE_PATH" in found.title
    # and the package itself, saying its own name, has no such finding
    rep = validate("wim_description", package_path=PackagePath(environ={}))
    assert "PLEM218" not in codes(rep)
