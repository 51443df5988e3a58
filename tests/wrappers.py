"""Thin wrapper packages around vendor description packages (the README's migration path).

Each wrapper is what an integrator writes, and no more than four files: ``package.xml``,
``PLEM_COMPAT_VERSION``, one argument-free ``urdf/<robot>.urdf.xacro`` that gives every vendor
argument a value, and ``config/joint_limits.yaml`` in the spec's form. No Python package, no
stub file and no copy of a vendor file. The vendor package is found through PLEM_PACKAGE_PATH
and left untouched.

Two ways to get a <ros2_control> block, both in the one xacro:
- the vendor macro has an argument that leaves its block out (UR's
  ``generate_ros2_control_tag``, Franka's ``ros2_control``): the wrapper writes its own block
  with ``hardware/HardwareInterface``, and the robot runs on the RT driver as it is;
- the vendor always emits its block (Indy, KUKA, ABB): the wrapper keeps it. A mock plugin
  runs in the controller manager as it is; a vendor plugin runs with use_mock_hardware:=true.

``WRAPPERS`` maps each corpus vendor package to (its wrapper writer, the launch arguments that
bring it up in simulation).
"""

from __future__ import annotations

from pathlib import Path

PACKAGE_XML = """<?xml version="1.0"?>
<package format="3">
  <name>{name}</name>
  <version>0.1.0</version>
  <description>PLEM wrapper</description>
  <maintainer email="a@example.com">a</maintainer>
  <license>Apache-2.0</license>
  <export><build_type>ament_cmake</build_type></export>
</package>
"""

BLOCK = """  <ros2_control name="{name}" type="system">
    <hardware><plugin>hardware/HardwareInterface</plugin></hardware>
{joints}
  </ros2_control>"""

JOINT = """    <joint name="{expr}">
      <command_interface name="position"/>
      <command_interface name="velocity"/>
      <state_interface name="position"/>
      <state_interface name="velocity"/>
    </joint>"""


def block(name: str, joint_exprs: list[str]) -> str:
    """An inline <ros2_control> block driving the RT driver."""
    return BLOCK.format(name=name, joints="\n".join(JOINT.format(expr=e) for e in joint_exprs))


def limits_yaml(joints: dict[str, tuple[float | None, float | None, float]]) -> str:
    """joints: name -> (min, max, max_velocity), None for a continuous joint's range;
    acceleration and jerk from the velocity."""
    out = ["joint_limits:"]
    for name, (lo, hi, vel) in joints.items():
        out.append(f"  {name}:")
        if lo is None:
            out.append("    has_position_limits: false")
        else:
            out += [f"    min_position: {lo}", f"    max_position: {hi}"]
        out += [f"    max_velocity: {vel}", f"    max_acceleration: {2 * vel}",
                f"    max_jerk: {20 * vel}"]
    return "\n".join(out) + "\n"


def write_wrapper(root: Path, name: str, robot: str, urdf_body: str,
                  limits: dict[str, tuple[float | None, float | None, float]]) -> Path:
    """The four files. ``urdf_body`` is everything inside <robot> after the prefix arg."""
    pkg = root / name
    (pkg / "urdf").mkdir(parents=True)
    (pkg / "config").mkdir()
    (pkg / "package.xml").write_text(PACKAGE_XML.format(name=name))
    (pkg / "PLEM_COMPAT_VERSION").write_text("1.0.0\n")
    (pkg / "urdf" / f"{robot}.urdf.xacro").write_text(
        f'<?xml version="1.0"?>\n<robot name="{robot}" '
        f'xmlns:xacro="http://www.ros.org/wiki/xacro">\n'
        f'  <xacro:arg name="prefix" default=""/>\n{urdf_body}\n</robot>\n')
    (pkg / "config" / "joint_limits.yaml").write_text(limits_yaml(limits))
    return pkg


UR_JOINTS = ["shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint",
             "wrist_2_joint", "wrist_3_joint"]


def ur5e_wrapper(root: Path) -> Path:
    """The README's migration example: UR5e from ur_description, with its own block."""
    body = """  <xacro:include filename="$(find ur_description)/urdf/ur_macro.xacro"/>
  <link name="$(arg prefix)world"/>
  <xacro:ur_robot name="ur5e" tf_prefix="$(arg prefix)" parent="$(arg prefix)world"
      joint_limits_parameters_file="$(find ur_description)/config/ur5e/joint_limits.yaml"
      kinematics_parameters_file="$(find ur_description)/config/ur5e/default_kinematics.yaml"
      physical_parameters_file="$(find ur_description)/config/ur5e/physical_parameters.yaml"
      visual_parameters_file="$(find ur_description)/config/ur5e/visual_parameters.yaml"
      generate_ros2_control_tag="false">
    <origin xyz="0 0 0" rpy="0 0 0"/>
  </xacro:ur_robot>
""" + block("$(arg prefix)ur5e_hardware", ["$(arg prefix)" + j for j in UR_JOINTS])
    lim = {j: (-6.283, 6.283, 3.14) for j in UR_JOINTS}
    lim["elbow_joint"] = (-3.141, 3.141, 3.14)
    return write_wrapper(root, "ur5e_plem_description", "ur5e", body, lim)


def indy7_wrapper(root: Path) -> Path:
    """indy_macro always emits its own block (the legacy fake_components/GenericSystem, a
    mock): the wrapper keeps it, so the controller manager runs the mock (PLEM207 warns about
    the legacy name)."""
    body = """  <xacro:include filename="$(find indy_description)/urdf/indy_macro.xacro"/>
  <link name="$(arg prefix)world"/>
  <xacro:indy_robot name="$(arg prefix)indy7_hardware" indy_type="indy7_v2" indy_eye="false"
      prefix="$(arg prefix)" parent="$(arg prefix)world"
      joint_limits_parameters_file="$(find indy_description)/urdf/config/indy7_v2/joint_limits.yaml"
      kinematics_parameters_file="$(find indy_description)/urdf/config/indy7_v2/kinematics.yaml"
      physical_parameters_file="$(find indy_description)/urdf/config/indy7_v2/physical_parameters.yaml"
      visual_parameters_file="$(find indy_description)/urdf/config/indy7_v2/visual_parameters.yaml"
      initial_positions_file="$(find indy_description)/urdf/config/initial_positions.yaml">
    <origin xyz="0 0 0" rpy="0 0 0"/>
  </xacro:indy_robot>"""
    lim = {f"joint{i}": (-3.0543, 3.0543, 2.618) for i in range(6)}
    lim["joint5"] = (-3.7524, 3.7524, 3.1416)
    for j in ("joint3", "joint4"):
        lim[j] = (-3.0543, 3.0543, 3.1416)
    return write_wrapper(root, "indy7_plem_description", "indy7", body, lim)


def fr3_wrapper(root: Path) -> Path:
    body = """  <xacro:include filename="$(find franka_description)/robots/common/franka_robot.xacro"/>
  <xacro:franka_robot arm_id="fr3"
      joint_limits="${xacro.load_yaml('$(find franka_description)/robots/fr3/joint_limits.yaml')}"
      inertials="${xacro.load_yaml('$(find franka_description)/robots/fr3/inertials.yaml')}"
      kinematics="${xacro.load_yaml('$(find franka_description)/robots/fr3/kinematics.yaml')}"
      dynamics="${xacro.load_yaml('$(find franka_description)/robots/fr3/dynamics.yaml')}"
      hand="false" ros2_control="false" arm_prefix="$(arg prefix)" connected_to="base"/>
  <xacro:property name="p" value="${'$(arg prefix)' + '_' if '$(arg prefix)' else ''}"/>
""" + block("${p}fr3_hardware", [f"${{p}}fr3_joint{i}" for i in range(1, 8)])
    joints = [f"fr3_joint{i}" for i in range(1, 8)]
    ranges = [(-2.7437, 2.7437, 2.62), (-1.7837, 1.7837, 2.62), (-2.9007, 2.9007, 2.62),
              (-3.0421, -0.1518, 2.62), (-2.8065, 2.8065, 5.26), (0.5445, 4.5169, 4.18),
              (-3.0159, 3.0159, 5.26)]
    return write_wrapper(root, "fr3_plem_description", "fr3", body, dict(zip(joints, ranges)))


def r6bot_wrapper(root: Path) -> Path:
    joints = [f"joint_{i}" for i in range(1, 7)]
    body = """  <xacro:include filename="$(find ros2_control_demo_description)/r6bot/urdf/r6bot_description.urdf.xacro"/>
  <link name="world"/>
  <xacro:r6bot_description/>
""" + block("$(arg prefix)r6bot_hardware", joints)
    return write_wrapper(root, "r6bot_plem_description", "r6bot", body,
                         {j: (-3.14, 3.14, 2.5) for j in joints})


def iiwa_wrapper(root: Path) -> Path:
    """KUKA's top xacro defines no macro and expands as it is: the wrapper declares the
    argument it sets (mode: KUKA's own mock) before including it. The block names a KUKA
    plugin either way, so it runs with use_mock_hardware:=true."""
    body = """  <xacro:arg name="mode" default="mock"/>
  <xacro:include filename="$(find kuka_lbr_iiwa_support)/urdf/lbr_iiwa14_r820.urdf.xacro"/>"""
    vel = [1.483, 1.483, 1.745, 1.309, 2.268, 2.356, 2.356]  # the URDF's (PLEM312)
    rng = [2.967, 2.094, 2.967, 2.094, 2.967, 2.094, 3.054]
    lim = {f"joint_{i + 1}": (-rng[i], rng[i], vel[i]) for i in range(7)}
    return write_wrapper(root, "iiwa14_plem_description", "iiwa14", body, lim)


def m0609_wrapper(root: Path) -> Path:
    """Doosan: a top xacro with no macro and no <ros2_control> at all; the wrapper includes
    it and writes the block."""
    joints = [f"joint{i}" for i in range(1, 7)]
    body = """  <xacro:arg name="color" default="white"/>
  <xacro:arg name="gripper" default="none"/>
  <xacro:include filename="$(find dsr_description2)/xacro/m0609.urdf.xacro"/>
""" + block("m0609_hardware", joints)
    lim = {j: (-6.2832, 6.2832, 2.0) for j in joints}
    lim["joint3"] = (-2.618, 2.618, 2.0)
    return write_wrapper(root, "m0609_plem_description", "m0609", body, lim)


def irb1200_wrapper(root: Path) -> Path:
    """ABB: the top xacro gives mock_components/GenericSystem by default; kept as it is."""
    body = """  <xacro:arg name="use_fake_hardware" default="true"/>
  <xacro:include filename="$(find abb_irb1200_support)/urdf/irb1200_5_90.xacro"/>"""
    ranges = [2.967, (-1.745, 2.269), (-3.491, 1.222), 4.712, 2.269, 6.283]
    vel = [5.027, 4.189, 5.236, 6.981, 7.069, 10.472]
    lim = {}
    for i, r in enumerate(ranges):
        lo, hi = r if isinstance(r, tuple) else (-r, r)
        lim[f"joint_{i + 1}"] = (lo, hi, vel[i])
    return write_wrapper(root, "irb1200_plem_description", "irb1200", body, lim)


MOCK = ("use_mock_hardware:=true",)
WRAPPERS = {
    "ur_description": (ur5e_wrapper, ()),
    "indy_description": (indy7_wrapper, ()),
    "franka_description": (fr3_wrapper, ()),
    "ros2_control_demo_description": (r6bot_wrapper, ()),
    "kuka_lbr_iiwa_support": (iiwa_wrapper, MOCK),
    "dsr_description2": (m0609_wrapper, ()),
    "abb_irb1200_support": (irb1200_wrapper, ()),
}
#: What a vendor needs beyond its simulation arguments under simulator:=mujoco, which runs on
#: the RT driver's arm: Indy's and ABB's blocks name a mock plugin that runs in the controller
#: manager unless use_mock_hardware:=true puts it on the driver.
PHYSICS_ARGS = {"indy_description": MOCK, "abb_irb1200_support": MOCK}
