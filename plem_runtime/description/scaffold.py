"""Render a complete description package from an arm's kinematics and limits.

One renderer serves ``plem create-description`` and the built-in robots in ``configs/``, so
the package a user scaffolds has exactly the shape of the ones the runtime ships. It returns
file contents (relative path -> text); writing them safely is the caller's job
(:mod:`plem_runtime.cli.create_description`).

The geometry is simple on purpose: each link is one cylinder from its joint to the next
joint's origin (visual and collision alike), with an inertia computed from it. No meshes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from plem_runtime import PROTOCOL_VERSION

DEG = math.pi / 180.0


@dataclass(frozen=True)
class JointSpec:
    """One revolute joint: origin in the parent link (m, rad) and limits."""

    xyz: tuple[float, float, float]
    rpy: tuple[float, float, float]
    lower: float  # rad
    upper: float  # rad
    velocity: float  # rad/s
    effort: float  # Nm
    acceleration: float  # rad/s^2
    jerk: float  # rad/s^3


@dataclass(frozen=True)
class ArmSpec:
    """What a rendered package says about an arm."""

    robot: str  # the robot name: <robot name>, file names, the default robot_name
    package: str  # the package name, usually <robot>_description
    joints: tuple[JointSpec, ...]
    joint_names: tuple[str, ...]
    link_names: tuple[str, ...]  # len(joints) + 1: base first
    home: tuple[float, ...]
    tcp_offset: float = 0.06  # m along the last link's z to the fixed tcp frame
    radius: float = 0.05  # m, link cylinder radius
    description: str = "A robot arm description package for PLEM Runtime"
    #: Where the figures come from, written into joint_limits.yaml.
    limits_source: str = "plem create-description defaults; replace with the data sheet"
    #: True when acceleration and jerk limits are this project's choice, not the vendor's.
    derived_dynamic_limits: bool = True
    with_srdf: bool = True
    with_launch: bool = False
    launch_file: str | None = None  # text of launch/bringup.launch.py when with_launch
    extra_files: dict[str, str] = field(default_factory=dict)

    @property
    def dof(self) -> int:
        return len(self.joints)


def _fmt(v: float) -> str:
    text = f"{v:.6f}".rstrip("0").rstrip(".")
    return "0" if text in ("-0", "") else text


def _vec(values) -> str:
    return " ".join(_fmt(v) for v in values)


def _segment(xyz: tuple[float, float, float]) -> tuple[str, str, float]:
    """(origin xyz, origin rpy, length) of a cylinder from the link origin to ``xyz``."""
    x, y, z = xyz
    length = math.sqrt(x * x + y * y + z * z)
    if length < 1e-6:
        return "0 0 0", "0 0 0", 0.0
    pitch = math.atan2(math.hypot(x, y), z)
    yaw = math.atan2(y, x)
    return _vec((x / 2, y / 2, z / 2)), _vec((0.0, pitch, yaw)), length


def _link(name_expr: str, xyz_next: tuple[float, float, float], radius: float) -> str:
    origin, rpy, length = _segment(xyz_next)
    if length == 0.0:
        length = 2 * radius
    mass = 1.0 + 6.0 * length
    ixx = mass * (3 * radius ** 2 + length ** 2) / 12
    izz = mass * radius ** 2 / 2
    geom = f'<cylinder radius="{_fmt(radius)}" length="{_fmt(length)}"/>'
    return f"""  <link name="{name_expr}">
    <visual>
      <origin xyz="{origin}" rpy="{rpy}"/>
      <geometry>{geom}</geometry>
      <material name="plem_grey"/>
    </visual>
    <collision>
      <origin xyz="{origin}" rpy="{rpy}"/>
      <geometry>{geom}</geometry>
    </collision>
    <inertial>
      <origin xyz="{origin}" rpy="{rpy}"/>
      <mass value="{_fmt(mass)}"/>
      <inertia ixx="{_fmt(ixx)}" ixy="0" ixz="0" iyy="{_fmt(ixx)}" iyz="0" izz="{_fmt(izz)}"/>
    </inertial>
  </link>
"""


def render_urdf(spec: ArmSpec) -> str:
    p = "${prefix}"
    links = spec.link_names
    body = []
    for i, link in enumerate(links):
        nxt = spec.joints[i].xyz if i < spec.dof else (0.0, 0.0, spec.tcp_offset)
        body.append(_link(f"{p}{link}", nxt, spec.radius * (0.8 if i >= spec.dof - 2 else 1)))
    body.append(f'  <link name="{p}tcp"/>\n')
    for i, (name, j) in enumerate(zip(spec.joint_names, spec.joints)):
        body.append(f"""  <joint name="{p}{name}" type="revolute">
    <parent link="{p}{links[i]}"/>
    <child link="{p}{links[i + 1]}"/>
    <origin xyz="{_vec(j.xyz)}" rpy="{_vec(j.rpy)}"/>
    <axis xyz="0 0 1"/>
    <limit lower="{_fmt(j.lower)}" upper="{_fmt(j.upper)}" velocity="{_fmt(j.velocity)}" effort="{_fmt(j.effort)}"/>
  </joint>
""")
    body.append(f"""  <joint name="{p}tcp_joint" type="fixed">
    <parent link="{p}{links[-1]}"/>
    <child link="{p}tcp"/>
    <origin xyz="0 0 {_fmt(spec.tcp_offset)}" rpy="0 0 0"/>
  </joint>
""")
    return f"""<?xml version="1.0"?>
<!--
  {spec.robot}.urdf.xacro: the robot description of {spec.package}.
  Spec rule: exactly one urdf/*.urdf.xacro, runnable with no arguments (`xacro
  {spec.robot}.urdf.xacro`); `prefix` is an optional arg (default "") for multi-robot setups.
  It includes urdf/{spec.robot}.ros2_control.xacro, the hardware interface.
  Typical edits: link geometry (meshes instead of cylinders), joint origins and <limit>s
  (keep them consistent with config/joint_limits.yaml).
-->
<robot name="{spec.robot}" xmlns:xacro="http://www.ros.org/wiki/xacro">
  <xacro:arg name="prefix" default=""/>
  <xacro:property name="prefix" value="$(arg prefix)"/>

  <material name="plem_grey">
    <color rgba="0.75 0.75 0.78 1.0"/>
  </material>

{"".join(body)}
  <xacro:include filename="$(find {spec.package})/urdf/{spec.robot}.ros2_control.xacro"/>
  <xacro:{spec.robot}_ros2_control prefix="$(arg prefix)"/>
</robot>
"""


def render_ros2_control(spec: ArmSpec) -> str:
    joints = []
    for name, home in zip(spec.joint_names, spec.home):
        joints.append(f"""      <joint name="${{prefix}}{name}">
        <command_interface name="position"/>
        <command_interface name="velocity"/>
        <command_interface name="acceleration"/>
        <command_interface name="effort"/>
        <state_interface name="position">
          <param name="initial_value">{_fmt(home)}</param>
        </state_interface>
        <state_interface name="velocity"/>
        <state_interface name="effort"/>
      </joint>
""")
    return f"""<?xml version="1.0"?>
<!--
  {spec.robot}.ros2_control.xacro: the hardware interface of {spec.package}.
  Spec rule: a <ros2_control> tag with the hardware/HardwareInterface plugin (the RT driver),
  every actuated joint declared, and a prefix parameter.
  Typical edits: <plugin> (mock_components/GenericSystem to run without the RT driver, or
  your own plugin registered under the plem.hardware entry-point group); initial_value.
-->
<robot xmlns:xacro="http://www.ros.org/wiki/xacro">
  <xacro:macro name="{spec.robot}_ros2_control" params="prefix:=''">
    <ros2_control name="${{prefix}}{spec.robot}_hardware" type="system">
      <hardware>
        <plugin>hardware/HardwareInterface</plugin>
      </hardware>
{"".join(joints)}    </ros2_control>
  </xacro:macro>
</robot>
"""


def render_joint_limits(spec: ArmSpec) -> str:
    lines = [
        "# joint_limits.yaml: the safety limits of every actuated joint (rad, rad/s, rad/s^2,",
        "# rad/s^3, Nm). Spec rule: an entry per URDF joint, no extras, all limits positive,",
        "# min_position < max_position. The RT driver never lets a command pass these.",
        f"# Source: {spec.limits_source}.",
    ]
    if spec.derived_dynamic_limits:
        lines.append("# max_acceleration and max_jerk are PLEM Runtime's conservative defaults, "
                     "not vendor")
        lines.append("# figures: max_acceleration = 2 x max_velocity, max_jerk = "
                     "10 x max_acceleration.")
    lines.append("# Typical edits: tighten velocities and accelerations for a first bring-up.")
    lines.append("joint_limits:")
    for name, j in zip(spec.joint_names, spec.joints):
        lines += [
            f"  {name}:",
            "    has_position_limits: true",
            f"    min_position: {_fmt(j.lower)}   # {_fmt(j.lower / DEG)} deg",
            f"    max_position: {_fmt(j.upper)}   # {_fmt(j.upper / DEG)} deg",
            "    has_velocity_limits: true",
            f"    max_velocity: {_fmt(j.velocity)}   # {_fmt(j.velocity / DEG)} deg/s",
            "    has_acceleration_limits: true",
            f"    max_acceleration: {_fmt(j.acceleration)}",
            "    has_jerk_limits: true",
            f"    max_jerk: {_fmt(j.jerk)}",
            "    has_effort_limits: true",
            f"    max_effort: {_fmt(j.effort)}",
        ]
    return "\n".join(lines) + "\n"


def render_srdf(spec: ArmSpec) -> str:
    home = "\n".join(f'    <joint name="{n}" value="{_fmt(v)}"/>'
                     for n, v in zip(spec.joint_names, spec.home))
    zero = "\n".join(f'    <joint name="{n}" value="0"/>' for n in spec.joint_names)
    links = list(spec.link_names)
    pairs = "\n".join(f'  <disable_collisions link1="{a}" link2="{b}" reason="Adjacent"/>'
                      for a, b in zip(links, links[1:]))
    return f"""<?xml version="1.0"?>
<!--
  {spec.robot}.srdf: the semantic description for the planner (MoveIt's SRDF).
  Spec rule: optional, at most one srdf/*.srdf; without it the planner does not start.
  Group "arm" is the chain {links[0]} -> tcp; states "home" and "zero".
  Typical edits: more group_states, disable_collisions for pairs that can never touch.
-->
<robot name="{spec.robot}">
  <group name="arm">
    <chain base_link="{links[0]}" tip_link="tcp"/>
  </group>
  <group_state name="home" group="arm">
{home}
  </group_state>
  <group_state name="zero" group="arm">
{zero}
  </group_state>
{pairs}
  <disable_collisions link1="{links[-1]}" link2="tcp" reason="Adjacent"/>
</robot>
"""


def render_kinematics() -> str:
    return """# kinematics.yaml: the IK solver of each SRDF group (MoveIt's format).
# Spec rule: optional; groups match the SRDF groups. KDL maps to the built-in numerical solver.
# Typical edits: kinematics_solver_timeout (s), the restarts' budget, for hard-to-reach poses
# (kinematics_solver_attempts is accepted and not used, as in MoveIt: the first solution wins).
arm:
  kinematics_solver: kdl_kinematics_plugin/KDLKinematicsPlugin
  kinematics_solver_search_resolution: 0.005
  kinematics_solver_timeout: 0.05
  kinematics_solver_attempts: 3
"""


def render_package_xml(spec: ArmSpec) -> str:
    return f"""<?xml version="1.0"?>
<!--
  package.xml: the package manifest (ROS2 format 3). Spec rule: <name> is the package name
  the package path and $(find {spec.package}) resolve.
  Typical edits: version, description, maintainer and license.
-->
<package format="3">
  <name>{spec.package}</name>
  <version>0.1.0</version>
  <description>{spec.description}</description>
  <maintainer email="maintainer@example.com">maintainer</maintainer>
  <license>Apache-2.0</license>

  <buildtool_depend>ament_cmake</buildtool_depend>
  <exec_depend>xacro</exec_depend>

  <export>
    <build_type>ament_cmake</build_type>
  </export>
</package>
"""


def render_cmakelists(spec: ArmSpec) -> str:
    folders = "urdf config" + (" srdf" if spec.with_srdf else "") + \
        (" launch" if spec.with_launch else "")
    return f"""# CMakeLists.txt: lets the package build in a ROS2 workspace (ament_cmake); PLEM Runtime
# itself reads the package folder directly. Spec rule: part of the package structure.
# Typical edits: install extra folders (meshes/) when you add them.
cmake_minimum_required(VERSION 3.8)
project({spec.package})

find_package(ament_cmake REQUIRED)

install(DIRECTORY {folders}
  DESTINATION share/${{PROJECT_NAME}})
install(FILES PLEM_COMPAT_VERSION
  DESTINATION share/${{PROJECT_NAME}})

ament_package()
"""


def render(spec: ArmSpec) -> dict[str, str]:
    """Every file of the package, by path relative to the package folder."""
    files = {
        "package.xml": render_package_xml(spec),
        "CMakeLists.txt": render_cmakelists(spec),
        "PLEM_COMPAT_VERSION": PROTOCOL_VERSION + "\n",
        f"urdf/{spec.robot}.urdf.xacro": render_urdf(spec),
        f"urdf/{spec.robot}.ros2_control.xacro": render_ros2_control(spec),
        "config/joint_limits.yaml": render_joint_limits(spec),
    }
    if spec.with_srdf:
        files[f"srdf/{spec.robot}.srdf"] = render_srdf(spec)
        files["config/kinematics.yaml"] = render_kinematics()
    if spec.with_launch and spec.launch_file is not None:
        files["launch/bringup.launch.py"] = spec.launch_file
    files.update(spec.extra_files)
    return files


# Generic arms for `plem create-description`: the kinematics of the Indy7 v2 (6 DOF) and
# IndyRP2 v2 (7 DOF), a proven non-degenerate serial layout, with generic names and limits.
_H, _PI = math.pi / 2, math.pi
GENERIC_ORIGINS = {
    6: [((0, 0, .0775), (0, 0, 0)), ((0, -.109, .222), (_H, 0, 0)),
        ((0, .45, -.0305), (0, 0, _PI)), ((0, -.267, -.075), (-_H, 0, _PI)),
        ((0, -.114, .0835), (_H, 0, 0)), ((0, .052, .085), (-_H, 0, 0))],
    7: [((0, 0, .0775), (0, 0, 0)), ((0, -.109, .222), (_H, 0, 0)),
        ((0, .361, .0845), (-_H, 0, 0)), ((0, .1153, .0885), (-_H, 0, _PI)),
        ((0, -.267, -.075), (-_H, 0, _PI)), ((0, -.114, .0835), (_H, 0, 0)),
        ((0, .052, .085), (-_H, 0, 0))],
}
GENERIC_HOME = {6: (0.0, 0.0, -1.57, 0.0, -1.57, 0.0), 7: (0.0, 0.0, 0.0, -1.57, 0.0, -1.57, 0.0)}


def generic_arm(name: str, dof: int, *, with_srdf: bool, launch_file: str | None) -> ArmSpec:
    """The arm `plem create-description --name NAME --dof DOF` writes."""
    joints = []
    for i, (xyz, rpy) in enumerate(GENERIC_ORIGINS[dof]):
        wrist = i >= dof - 3
        vel = 2.5 if wrist else 2.0  # rad/s
        joints.append(JointSpec(
            xyz=tuple(float(v) for v in xyz), rpy=tuple(float(v) for v in rpy),
            lower=-170 * DEG, upper=170 * DEG, velocity=vel,
            effort=30.0 if wrist else 150.0, acceleration=2 * vel, jerk=20 * vel))
    return ArmSpec(
        robot=name, package=f"{name}_description", joints=tuple(joints),
        joint_names=tuple(f"joint{i}" for i in range(1, dof + 1)),
        link_names=("base_link", *(f"link{i}" for i in range(1, dof + 1))),
        home=GENERIC_HOME[dof],
        description=f"{name}: a {dof}-DOF arm description package for PLEM Runtime",
        with_srdf=with_srdf, with_launch=launch_file is not None, launch_file=launch_file,
    )
