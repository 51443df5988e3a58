<?xml version="1.0"?>
<!--
  indy12_v2.urdf.xacro: the robot description of indy12_v2_description.
  Spec rule: exactly one urdf/*.urdf.xacro, runnable with no arguments (`xacro
  indy12_v2.urdf.xacro`); `prefix` is an optional arg (default "") for multi-robot setups.
  It includes urdf/indy12_v2.ros2_control.xacro, the hardware interface.
  Typical edits: link geometry (meshes instead of cylinders), joint origins and <limit>s
  (keep them consistent with config/joint_limits.yaml).
-->
<robot name="indy12_v2" xmlns:xacro="http://www.ros.org/wiki/xacro">
  <xacro:arg name="prefix" default=""/>
  <xacro:property name="prefix" value="$(arg prefix)"/>

  <material name="plem_grey">
    <color rgba="0.75 0.75 0.78 1.0"/>
  </material>

  <link name="${prefix}link0">
    <visual>
      <origin xyz="0 0 0.0415" rpy="0 0 0"/>
      <geometry><cylinder radius="0.06" length="0.083"/></geometry>
      <material name="plem_grey"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.0415" rpy="0 0 0"/>
      <geometry><cylinder radius="0.06" length="0.083"/></geometry>
    </collision>
    <inertial>
      <origin xyz="0 0 0.0415" rpy="0 0 0"/>
      <mass value="1.498"/>
      <inertia ixx="0.002208" ixy="0" ixz="0" iyy="0.002208" iyz="0" izz="0.002696"/>
    </inertial>
  </link>
  <link name="${prefix}link1">
    <visual>
      <origin xyz="0 -0.0685 0.13375" rpy="0 0.47332 -1.570796"/>
      <geometry><cylinder radius="0.06" length="0.300542"/></geometry>
      <material name="plem_grey"/>
    </visual>
    <collision>
      <origin xyz="0 -0.0685 0.13375" rpy="0 0.47332 -1.570796"/>
      <geometry><cylinder radius="0.06" length="0.300542"/></geometry>
    </collision>
    <inertial>
      <origin xyz="0 -0.0685 0.13375" rpy="0 0.47332 -1.570796"/>
      <mass value="2.80325"/>
      <inertia ixx="0.023623" ixy="0" ixz="0" iyy="0.023623" iyz="0" izz="0.005046"/>
    </inertial>
  </link>
  <link name="${prefix}link2">
    <visual>
      <origin xyz="0.326 0 -0.01025" rpy="0 1.602228 0"/>
      <geometry><cylinder radius="0.06" length="0.652322"/></geometry>
      <material name="plem_grey"/>
    </visual>
    <collision>
      <origin xyz="0.326 0 -0.01025" rpy="0 1.602228 0"/>
      <geometry><cylinder radius="0.06" length="0.652322"/></geometry>
    </collision>
    <inertial>
      <origin xyz="0.326 0 -0.01025" rpy="0 1.602228 0"/>
      <mass value="4.913933"/>
      <inertia ixx="0.178672" ixy="0" ixz="0" iyy="0.178672" iyz="0" izz="0.008845"/>
    </inertial>
  </link>
  <link name="${prefix}link3">
    <visual>
      <origin xyz="0 -0.105 -0.052975" rpy="0 2.038056 -1.570796"/>
      <geometry><cylinder radius="0.06" length="0.235214"/></geometry>
      <material name="plem_grey"/>
    </visual>
    <collision>
      <origin xyz="0 -0.105 -0.052975" rpy="0 2.038056 -1.570796"/>
      <geometry><cylinder radius="0.06" length="0.235214"/></geometry>
    </collision>
    <inertial>
      <origin xyz="0 -0.105 -0.052975" rpy="0 2.038056 -1.570796"/>
      <mass value="2.411281"/>
      <inertia ixx="0.013287" ixy="0" ixz="0" iyy="0.013287" iyz="0" izz="0.00434"/>
    </inertial>
  </link>
  <link name="${prefix}link4">
    <visual>
      <origin xyz="0 -0.06525 0.1814" rpy="0 0.345292 -1.570796"/>
      <geometry><cylinder radius="0.048" length="0.385557"/></geometry>
      <material name="plem_grey"/>
    </visual>
    <collision>
      <origin xyz="0 -0.06525 0.1814" rpy="0 0.345292 -1.570796"/>
      <geometry><cylinder radius="0.048" length="0.385557"/></geometry>
    </collision>
    <inertial>
      <origin xyz="0 -0.06525 0.1814" rpy="0 0.345292 -1.570796"/>
      <mass value="3.313341"/>
      <inertia ixx="0.042954" ixy="0" ixz="0" iyy="0.042954" iyz="0" izz="0.003817"/>
    </inertial>
  </link>
  <link name="${prefix}link5">
    <visual>
      <origin xyz="0 -0.0375 0.04" rpy="0 0.753151 -1.570796"/>
      <geometry><cylinder radius="0.048" length="0.109659"/></geometry>
      <material name="plem_grey"/>
    </visual>
    <collision>
      <origin xyz="0 -0.0375 0.04" rpy="0 0.753151 -1.570796"/>
      <geometry><cylinder radius="0.048" length="0.109659"/></geometry>
    </collision>
    <inertial>
      <origin xyz="0 -0.0375 0.04" rpy="0 0.753151 -1.570796"/>
      <mass value="1.657951"/>
      <inertia ixx="0.002616" ixy="0" ixz="0" iyy="0.002616" iyz="0" izz="0.00191"/>
    </inertial>
  </link>
  <link name="${prefix}link6">
    <visual>
      <origin xyz="0 0 0.03" rpy="0 0 0"/>
      <geometry><cylinder radius="0.048" length="0.06"/></geometry>
      <material name="plem_grey"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.03" rpy="0 0 0"/>
      <geometry><cylinder radius="0.048" length="0.06"/></geometry>
    </collision>
    <inertial>
      <origin xyz="0 0 0.03" rpy="0 0 0"/>
      <mass value="1.36"/>
      <inertia ixx="0.001191" ixy="0" ixz="0" iyy="0.001191" iyz="0" izz="0.001567"/>
    </inertial>
  </link>
  <link name="${prefix}tcp"/>
  <joint name="${prefix}joint0" type="revolute">
    <parent link="${prefix}link0"/>
    <child link="${prefix}link1"/>
    <origin xyz="0 0 0.083" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.054326" upper="3.054326" velocity="2.094395" effort="431.97"/>
  </joint>
  <joint name="${prefix}joint1" type="revolute">
    <parent link="${prefix}link1"/>
    <child link="${prefix}link2"/>
    <origin xyz="0 -0.137 0.2675" rpy="1.570796 -1.570796 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.054326" upper="3.054326" velocity="2.094395" effort="431.97"/>
  </joint>
  <joint name="${prefix}joint2" type="revolute">
    <parent link="${prefix}link2"/>
    <child link="${prefix}link3"/>
    <origin xyz="0.652 0 -0.0205" rpy="0 0 1.570796"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.054326" upper="3.054326" velocity="2.094395" effort="197.23"/>
  </joint>
  <joint name="${prefix}joint3" type="revolute">
    <parent link="${prefix}link3"/>
    <child link="${prefix}link4"/>
    <origin xyz="0 -0.21 -0.10595" rpy="-1.570796 0 3.141593"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.054326" upper="3.054326" velocity="2.617994" effort="79.79"/>
  </joint>
  <joint name="${prefix}joint4" type="revolute">
    <parent link="${prefix}link4"/>
    <child link="${prefix}link5"/>
    <origin xyz="0 -0.1305 0.3628" rpy="-1.570796 0 3.141593"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.054326" upper="3.054326" velocity="2.617994" effort="79.79"/>
  </joint>
  <joint name="${prefix}joint5" type="revolute">
    <parent link="${prefix}link5"/>
    <child link="${prefix}link6"/>
    <origin xyz="0 -0.075 0.08" rpy="-1.570796 0 3.141593"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.752458" upper="3.752458" velocity="2.617994" effort="79.79"/>
  </joint>
  <joint name="${prefix}tcp_joint" type="fixed">
    <parent link="${prefix}link6"/>
    <child link="${prefix}tcp"/>
    <origin xyz="0 0 0.06" rpy="0 0 0"/>
  </joint>

  <xacro:include filename="$(find indy12_v2_description)/urdf/indy12_v2.ros2_control.xacro"/>
  <xacro:indy12_v2_ros2_control prefix="$(arg prefix)"/>
</robot>
