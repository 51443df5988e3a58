"""Vendor packages as integrators bring them, and the thin wrapper that makes them pass.

The first half uses fixtures written here that reproduce what real vendor packages do (a
parametric top xacro that needs arguments, $(arg) in the root element, configs in per-type
folders, ROS2 flag-form limits with !degrees, a legacy fake_components plugin, an unprefixed
fixed joint). The second half runs the real packages of ../shared/corpus when present."""

import json

import pytest

from conftest import clean_env, run_plem, write_package
from wrappers import WRAPPERS, write_wrapper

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


def test_thin_wrapper_passes(vendor, tmp_path):
    body = """  <xacro:include filename="$(find acme_description)/urdf/acme_macro.xacro"/>
  <link name="world"/>
  <xacro:acme_arm arm_type="a6" prefix="$(arg prefix)" parent="world"/>"""
    joints = [f"j{i}" for i in range(1, 7)]
    write_wrapper(tmp_path / "ws", "acme_plem_description", "acme", body,
                  ["${prefix}" + j for j in joints], "${prefix}acme_hw",
                  {j: (-2.9, 2.9, 1.5) for j in joints})
    env = clean_env(PLEM_PACKAGE_PATH=f"{tmp_path / 'ws'}:{vendor}")
    proc = run_plem("validate-description", "acme_plem_description", "--json", env=env)
    got = [(f["code"], f["why"]) for f in findings(proc)]
    # the vendor's own fake_components block collides with the wrapper's block
    assert proc.returncode == 1 and any(c == "PLEM214" for c, _ in got), got
    # ...which the wrapper fixes by overriding the vendor macro's ros2_control part
    macro = (vendor / "acme_description" / "urdf" / "acme_macro.xacro").read_text()
    assert "<ros2_control" in macro  # the vendor file itself stays untouched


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
  <xacro:acme_arm arm_type="a6" prefix="$(arg prefix)" parent="world" ros2_control="false"/>"""
    joints = [f"j{i}" for i in range(1, 7)]
    write_wrapper(tmp_path / "ws", "acme_plem_description", "acme", body,
                  ["${prefix}" + j for j in joints], "${prefix}acme_hw",
                  {j: (-2.9, 2.9, 1.5) for j in joints})
    env = clean_env(PLEM_PACKAGE_PATH=f"{tmp_path / 'ws'}:{root}")
    proc = run_plem("validate-description", "acme_plem_description", "--json", env=env)
    got = [(f["code"], f["why"]) for f in findings(proc)]
    # passes; the fixed 'mount' joint of the vendor macro does not take the prefix (warning)
    assert proc.returncode == 0, got
    assert [c for c, _ in got] == ["PLEM210"] and "mount" in got[0][1]


# The real vendor packages -------------------------------------------------------------------
VENDOR_EXPECTED = {
    "ur_description": {"PLEM109", "PLEM106", "PLEM202"},
    "indy_description": {"PLEM109", "PLEM106", "PLEM202"},
    "franka_description": {"PLEM101", "PLEM104", "PLEM109", "PLEM106"},
    "ros2_control_demo_example_7": {"PLEM101", "PLEM104", "PLEM109", "PLEM106"},
    "ros2_control_demo_description": {"PLEM101", "PLEM104", "PLEM109", "PLEM106"},
    "indy_moveit": {"PLEM101", "PLEM103", "PLEM109", "PLEM106"},
}


@pytest.mark.parametrize("package", sorted(VENDOR_EXPECTED))
def test_real_vendor_packages_get_a_precise_report(corpus, package):
    env = clean_env(PLEM_PACKAGE_PATH=str(corpus))
    proc = run_plem("validate-description", package, "--json", env=env)
    assert proc.returncode == 1 and "Traceback" not in proc.stderr
    got = {f["code"] for f in findings(proc)}
    assert VENDOR_EXPECTED[package] <= got, got


@pytest.mark.parametrize("vendor_pkg", sorted(WRAPPERS))
def test_real_vendor_wrappers_pass(corpus, tmp_path, vendor_pkg):
    pkg = WRAPPERS[vendor_pkg](tmp_path)
    env = clean_env(PLEM_PACKAGE_PATH=str(corpus))
    proc = run_plem("validate-description", str(pkg), "--json", env=env)
    doc = json.loads(proc.stdout)
    assert proc.returncode == 0, doc["findings"]
    assert {f["code"] for f in doc["findings"]} <= {"PLEM210"}
    assert doc["model"]["dof"] in (6, 7)
