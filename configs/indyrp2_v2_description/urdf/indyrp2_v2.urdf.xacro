<?xml version="1.0"?>
<!--
  indyrp2_v2.urdf.xacro: the robot description of indyrp2_v2_description.
  Spec rule: exactly one urdf/*.urdf.xacro, runnable with no arguments (`xacro
  indyrp2_v2.urdf.xacro`); `prefix` is an optional arg (default "") for multi-robot setups.
  It includes urdf/indyrp2_v2.ros2_control.xacro, the hardware interface.
  Typical edits: link geometry (meshes instead of cylinders), joint origins and <limit>s
  (keep them consistent with config/joint_limits.yaml).
-->
<robot name="indyrp2_v2" xmlns:xacro="http://www.ros.org/wiki/xacro">
  <xacro:arg name="prefix" default=""/>
  <xacro:property name="prefix" value="$(arg prefix)"/>

  <material name="plem_grey">
    <color rgba="0.75 0.75 0.78 1.0"/>
  </material>

  <link name="${prefix}link0">
    <visual>
      <origin xyz="0 0 0.03875" rpy="0 0 0"/>
      <geometry><cylinder radius="0.05" length="0.0775"/></geometry>
      <material name="plem_grey"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.03875" rpy="0 0 0"/>
      <geometry><cylinder radius="0.05" length="0.0775"/></geometry>
    </collision>
    <inertial>
      <origin xyz="0 0 0.03875" rpy="0 0 0"/>
      <mass value="1.465"/>
      <inertia ixx="0.001649" ixy="0" ixz="0" iyy="0.001649" iyz="0" izz="0.001831"/>
    </inertial>
  </link>
  <link name="${prefix}link1">
    <visual>
      <origin xyz="0 -0.0545 0.111" rpy="0 0.456414 -1.570796"/>
      <geometry><cylinder radius="0.05" length="0.247316"/></geometry>
      <material name="plem_grey"/>
    </visual>
    <collision>
      <origin xyz="0 -0.0545 0.111" rpy="0 0.456414 -1.570796"/>
      <geometry><cylinder radius="0.05" length="0.247316"/></geometry>
    </collision>
    <inertial>
      <origin xyz="0 -0.0545 0.111" rpy="0 0.456414 -1.570796"/>
      <mass value="2.483894"/>
      <inertia ixx="0.014213" ixy="0" ixz="0" iyy="0.014213" iyz="0" izz="0.003105"/>
    </inertial>
  </link>
  <link name="${prefix}link2">
    <visual>
      <origin xyz="0 0.1805 0.04225" rpy="0 1.340864 1.570796"/>
      <geometry><cylinder radius="0.05" length="0.370758"/></geometry>
      <material name="plem_grey"/>
    </visual>
    <collision>
      <origin xyz="0 0.1805 0.04225" rpy="0 1.340864 1.570796"/>
      <geometry><cylinder radius="0.05" length="0.370758"/></geometry>
    </collision>
    <inertial>
      <origin xyz="0 0.1805 0.04225" rpy="0 1.340864 1.570796"/>
      <mass value="3.224546"/>
      <inertia ixx="0.038953" ixy="0" ixz="0" iyy="0.038953" iyz="0" izz="0.004031"/>
    </inertial>
  </link>
  <link name="${prefix}link3">
    <visual>
      <origin xyz="0 0.05765 0.04425" rpy="0 0.916149 1.570796"/>
      <geometry><cylinder radius="0.05" length="0.145349"/></geometry>
      <material name="plem_grey"/>
    </visual>
    <collision>
      <origin xyz="0 0.05765 0.04425" rpy="0 0.916149 1.570796"/>
      <geometry><cylinder radius="0.05" length="0.145349"/></geometry>
    </collision>
    <inertial>
      <origin xyz="0 0.05765 0.04425" rpy="0 0.916149 1.570796"/>
      <mass value="1.872094"/>
      <inertia ixx="0.004466" ixy="0" ixz="0" iyy="0.004466" iyz="0" izz="0.00234"/>
    </inertial>
  </link>
  <link name="${prefix}link4">
    <visual>
      <origin xyz="0 -0.1335 -0.0375" rpy="0 1.844638 -1.570796"/>
      <geometry><cylinder radius="0.05" length="0.277334"/></geometry>
      <material name="plem_grey"/>
    </visual>
    <collision>
      <origin xyz="0 -0.1335 -0.0375" rpy="0 1.844638 -1.570796"/>
      <geometry><cylinder radius="0.05" length="0.277334"/></geometry>
    </collision>
    <inertial>
      <origin xyz="0 -0.1335 -0.0375" rpy="0 1.844638 -1.570796"/>
      <mass value="2.664002"/>
      <inertia ixx="0.01874" ixy="0" ixz="0" iyy="0.01874" iyz="0" izz="0.00333"/>
    </inertial>
  </link>
  <link name="${prefix}link5">
    <visual>
      <origin xyz="0 -0.057 0.04175" rpy="0 0.938618 -1.570796"/>
      <geometry><cylinder radius="0.04" length="0.141309"/></geometry>
      <material name="plem_grey"/>
    </visual>
    <collision>
      <origin xyz="0 -0.057 0.04175" rpy="0 0.938618 -1.570796"/>
      <geometry><cylinder radius="0.04" length="0.141309"/></geometry>
    </collision>
    <inertial>
      <origin xyz="0 -0.057 0.04175" rpy="0 0.938618 -1.570796"/>
      <mass value="1.847854"/>
      <inertia ixx="0.003814" ixy="0" ixz="0" iyy="0.003814" iyz="0" izz="0.001478"/>
    </inertial>
  </link>
  <link name="${prefix}link6">
    <visual>
      <origin xyz="0 0.026 0.0425" rpy="0 0.549025 1.570796"/>
      <geometry><cylinder radius="0.04" length="0.099644"/></geometry>
      <material name="plem_grey"/>
    </visual>
    <collision>
      <origin xyz="0 0.026 0.0425" rpy="0 0.549025 1.570796"/>
      <geometry><cylinder radius="0.04" length="0.099644"/></geometry>
    </collision>
    <inertial>
      <origin xyz="0 0.026 0.0425" rpy="0 0.549025 1.570796"/>
      <mass value="1.597866"/>
      <inertia ixx="0.001961" ixy="0" ixz="0" iyy="0.001961" iyz="0" izz="0.001278"/>
    </inertial>
  </link>
  <link name="${prefix}link7">
    <visual>
      <origin xyz="0 0 0.03" rpy="0 0 0"/>
      <geometry><cylinder radius="0.04" length="0.06"/></geometry>
      <material name="plem_grey"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.03" rpy="0 0 0"/>
      <geometry><cylinder radius="0.04" length="0.06"/></geometry>
    </collision>
    <inertial>
      <origin xyz="0 0 0.03" rpy="0 0 0"/>
      <mass value="1.36"/>
      <inertia ixx="0.000952" ixy="0" ixz="0" iyy="0.000952" iyz="0" izz="0.001088"/>
    </inertial>
  </link>
  <link name="${prefix}tcp"/>
  <joint name="${prefix}joint0" type="revolute">
    <parent link="${prefix}link0"/>
    <child link="${prefix}link1"/>
    <origin xyz="0 0 0.0775" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.054326" upper="3.054326" velocity="2.617994" effort="431.97"/>
  </joint>
  <joint name="${prefix}joint1" type="revolute">
    <parent link="${prefix}link1"/>
    <child link="${prefix}link2"/>
    <origin xyz="0 -0.109 0.222" rpy="1.570796 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.054326" upper="3.054326" velocity="2.617994" effort="431.97"/>
  </joint>
  <joint name="${prefix}joint2" type="revolute">
    <parent link="${prefix}link2"/>
    <child link="${prefix}link3"/>
    <origin xyz="0 0.361 0.0845" rpy="-1.570796 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.054326" upper="3.054326" velocity="2.617994" effort="197.23"/>
  </joint>
  <joint name="${prefix}joint3" type="revolute">
    <parent link="${prefix}link3"/>
    <child link="${prefix}link4"/>
    <origin xyz="0 0.1153 0.0885" rpy="-1.570796 0 3.141593"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.054326" upper="3.054326" velocity="2.617994" effort="79.79"/>
  </joint>
  <joint name="${prefix}joint4" type="revolute">
    <parent link="${prefix}link4"/>
    <child link="${prefix}link5"/>
    <origin xyz="0 -0.267 -0.075" rpy="-1.570796 0 3.141593"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.054326" upper="3.054326" velocity="3.141593" effort="79.79"/>
  </joint>
  <joint name="${prefix}joint5" type="revolute">
    <parent link="${prefix}link5"/>
    <child link="${prefix}link6"/>
    <origin xyz="0 -0.114 0.0835" rpy="1.570796 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.054326" upper="3.054326" velocity="3.141593" effort="79.79"/>
  </joint>
  <joint name="${prefix}joint6" type="revolute">
    <parent link="${prefix}link6"/>
    <child link="${prefix}link7"/>
    <origin xyz="0 0.052 0.085" rpy="-1.570796 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.054326" upper="3.054326" velocity="3.141593" effort="79.79"/>
  </joint>
  <joint name="${prefix}tcp_joint" type="fixed">
    <parent link="${prefix}link7"/>
    <child link="${prefix}tcp"/>
    <origin xyz="0 0 0.06" rpy="0 0 0"/>
  </joint>

  <xacro:include filename="$(find indyrp2_v2_description)/urdf/indyrp2_v2.ros2_control.xacro"/>
  <xacro:indyrp2_v2_ros2_control prefix="$(arg prefix)"/>
</robot>
