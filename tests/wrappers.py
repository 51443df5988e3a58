"""Thin wrapper packages around vendor description packages (the README's migration path).

Each wrapper is what an integrator writes: an argument-free urdf/*.urdf.xacro that includes the
vendor macro with its arguments, a ros2_control xacro, config/joint_limits.yaml in the spec's
form, PLEM_COMPAT_VERSION and package.xml. The vendor package itself is found through
PLEM_PACKAGE_PATH and left untouched.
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

ROS2_CONTROL = """<?xml version="1.0"?>
<robot xmlns:xacro="http://www.ros.org/wiki/xacro">
  <xacro:macro name="{macro}" params="prefix:=''">
    <ros2_control name="{name_expr}" type="system">
      <hardware><plugin>hardware/HardwareInterface</plugin></hardware>
{joints}
    </ros2_control>
  </xacro:macro>
</robot>
"""

JOINT = """      <joint name="{expr}">
        <command_interface name="position"/>
        <command_interface name="velocity"/>
        <state_interface name="position"/>
        <state_interface name="velocity"/>
        <state_interface name="effort"/>
      </joint>"""


def limits_yaml(joints: dict[str, tuple[float, float, float]]) -> str:
    """joints: name -> (min, max, max_velocity); acceleration and jerk from the velocity."""
    out = ["joint_limits:"]
    for name, (lo, hi, vel) in joints.items():
        out += [f"  {name}:", "    has_position_limits: true", f"    min_position: {lo}",
                f"    max_position: {hi}", f"    max_velocity: {vel}",
                f"    max_acceleration: {2 * vel}", f"    max_jerk: {20 * vel}"]
    return "\n".join(out) + "\n"


def write_wrapper(root: Path, name: str, robot: str, urdf_body: str,
                  joint_exprs: list[str], ros2_control_name: str,
                  limits: dict[str, tuple[float, float, float]]) -> Path:
    pkg = root / name
    (pkg / "urdf").mkdir(parents=True)
    (pkg / "config").mkdir()
    (pkg / "package.xml").write_text(PACKAGE_XML.format(name=name))
    (pkg / "PLEM_COMPAT_VERSION").write_text("1.0.0\n")
    (pkg / "urdf" / f"{robot}.urdf.xacro").write_text(
        f'<?xml version="1.0"?>\n<robot name="{robot}" '
        f'xmlns:xacro="http://www.ros.org/wiki/xacro">\n'
        f'  <xacro:arg name="prefix" default=""/>\n{urdf_body}\n'
        f'  <xacro:include filename="$(find {name})/urdf/{robot}.ros2_control.xacro"/>\n'
        f'  <xacro:{robot}_ros2_control prefix="$(arg prefix)"/>\n</robot>\n')
    (pkg / "urdf" / f"{robot}.ros2_control.xacro").write_text(ROS2_CONTROL.format(
        macro=f"{robot}_ros2_control", name_expr=ros2_control_name,
        joints="\n".join(JOINT.format(expr=e) for e in joint_exprs)))
    (pkg / "config" / "joint_limits.yaml").write_text(limits_yaml(limits))
    return pkg


UR_JOINTS = ["shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint",
             "wrist_2_joint", "wrist_3_joint"]


def ur5e_wrapper(root: Path) -> Path:
    """The README's migration example: UR5e from ur_description."""
    body = """  <xacro:include filename="$(find ur_description)/urdf/ur_macro.xacro"/>
  <link name="$(arg prefix)world"/>
  <xacro:ur_robot name="ur5e" tf_prefix="$(arg prefix)" parent="$(arg prefix)world"
      joint_limits_parameters_file="$(find ur_description)/config/ur5e/joint_limits.yaml"
      kinematics_parameters_file="$(find ur_description)/config/ur5e/default_kinematics.yaml"
      physical_parameters_file="$(find ur_description)/config/ur5e/physical_parameters.yaml"
      visual_parameters_file="$(find ur_description)/config/ur5e/visual_parameters.yaml"
      generate_ros2_control_tag="false">
    <origin xyz="0 0 0" rpy="0 0 0"/>
  </xacro:ur_robot>"""
    lim = {j: (-6.283, 6.283, 3.14) for j in UR_JOINTS}
    lim["elbow_joint"] = (-3.141, 3.141, 3.14)
    return write_wrapper(root, "ur5e_plem_description", "ur5e", body,
                         ["${prefix}" + j for j in UR_JOINTS], "${prefix}ur5e_hardware", lim)


def indy7_wrapper(root: Path) -> Path:
    """indy_macro always instantiates its own ros2_control block (fake_components). The
    wrapper's ros2_control xacro redefines that macro (same name and parameters), so the
    vendor macro emits the wrapper's block instead: no vendor file is edited."""
    body = """  <xacro:include filename="$(find indy_description)/urdf/indy_macro.xacro"/>
  <link name="$(arg prefix)world"/>"""
    call = """  <xacro:indy_robot name="$(arg prefix)indy7_hardware" indy_type="indy7_v2" indy_eye="false"
      prefix="$(arg prefix)" parent="$(arg prefix)world"
      joint_limits_parameters_file="$(find indy_description)/urdf/config/indy7_v2/joint_limits.yaml"
      kinematics_parameters_file="$(find indy_description)/urdf/config/indy7_v2/kinematics.yaml"
      physical_parameters_file="$(find indy_description)/urdf/config/indy7_v2/physical_parameters.yaml"
      visual_parameters_file="$(find indy_description)/urdf/config/indy7_v2/visual_parameters.yaml"
      initial_positions_file="$(find indy_description)/urdf/config/initial_positions.yaml">
    <origin xyz="0 0 0" rpy="0 0 0"/>
  </xacro:indy_robot>"""
    joints = [f"joint{i}" for i in range(6)]
    lim = {j: (-3.0543, 3.0543, 2.618) for j in joints}
    lim["joint5"] = (-3.7524, 3.7524, 3.1416)
    for j in ("joint3", "joint4"):
        lim[j] = (-3.0543, 3.0543, 3.1416)
    pkg = write_wrapper(root, "indy7_plem_description", "indy7", body, [], "", lim)
    urdf = pkg / "urdf" / "indy7.urdf.xacro"
    text = urdf.read_text()
    # include the override after the vendor macro, then call the vendor macro
    text = text.replace(
        '  <xacro:indy7_ros2_control prefix="$(arg prefix)"/>\n', call + "\n")
    urdf.write_text(text)
    (pkg / "urdf" / "indy7.ros2_control.xacro").write_text(
        """<?xml version="1.0"?>
<robot xmlns:xacro="http://www.ros.org/wiki/xacro">
  <xacro:macro name="indy_ros2_control" params="name indy_type prefix initial_positions sim_gazebo:=false">
    <ros2_control name="${name}" type="system">
      <hardware><plugin>hardware/HardwareInterface</plugin></hardware>
""" + "\n".join(JOINT.format(expr="${prefix}" + j) for j in joints) + """
    </ros2_control>
  </xacro:macro>
</robot>
""")
    return pkg


def fr3_wrapper(root: Path) -> Path:
    body = """  <xacro:include filename="$(find franka_description)/robots/common/franka_robot.xacro"/>
  <xacro:franka_robot arm_id="fr3"
      joint_limits="${xacro.load_yaml('$(find franka_description)/robots/fr3/joint_limits.yaml')}"
      inertials="${xacro.load_yaml('$(find franka_description)/robots/fr3/inertials.yaml')}"
      kinematics="${xacro.load_yaml('$(find franka_description)/robots/fr3/kinematics.yaml')}"
      dynamics="${xacro.load_yaml('$(find franka_description)/robots/fr3/dynamics.yaml')}"
      hand="false" ros2_control="false" arm_prefix="$(arg prefix)" connected_to="base"/>"""
    joints = [f"fr3_joint{i}" for i in range(1, 8)]
    pre = "${prefix + '_' if prefix else ''}"
    ranges = [(-2.7437, 2.7437, 2.62), (-1.7837, 1.7837, 2.62), (-2.9007, 2.9007, 2.62),
              (-3.0421, -0.1518, 2.62), (-2.8065, 2.8065, 5.26), (0.5445, 4.5169, 4.18),
              (-3.0159, 3.0159, 5.26)]
    lim = dict(zip(joints, ranges))
    return write_wrapper(root, "fr3_plem_description", "fr3", body,
                         [pre + j for j in joints], pre + "fr3_hardware", lim)


def r6bot_wrapper(root: Path) -> Path:
    body = """  <xacro:include filename="$(find ros2_control_demo_description)/r6bot/urdf/r6bot_description.urdf.xacro"/>
  <link name="world"/>
  <xacro:r6bot_description/>"""
    joints = [f"joint_{i}" for i in range(1, 7)]
    lim = {j: (-3.14, 3.14, 3.0) for j in joints}
    return write_wrapper(root, "r6bot_plem_description", "r6bot", body,
                         ["${prefix}" + j for j in joints], "${prefix}r6bot_hardware", lim)


WRAPPERS = {"ur_description": ur5e_wrapper, "indy_description": indy7_wrapper,
            "franka_description": fr3_wrapper, "ros2_control_demo_description": r6bot_wrapper}
