<?xml version="1.0"?>
<!--
  indyrp2.urdf.xacro: the robot description of indyrp2_description.
  Spec rule: exactly one urdf/*.urdf.xacro, runnable with no arguments (`xacro
  indyrp2.urdf.xacro`); `prefix` is an optional arg (default "") for multi-robot setups.
  It includes urdf/indyrp2.ros2_control.xacro, the hardware interface.
  Typical edits: link geometry (meshes instead of cylinders), joint origins and <limit>s
  (keep them consistent with config/joint_limits.yaml).
-->
<robot name="indyrp2" xmlns:xacro="http://www.ros.org/wiki/xacro">
  <xacro:arg name="prefix" default=""/>
  <xacro:property name="prefix" value="$(arg prefix)"/>

  <material name="plem_grey">
    <color rgba="0.75 0.75 0.78 1.0"/>
  </material>

  <link name="${prefix}link0">
    <visual>
      <origin xyz="0 0 0.0386" rpy="0 0 0"/>
      <geometry><cylinder radius="0.05" length="0.0772"/></geometry>
      <material name="plem_grey"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.0386" rpy="0 0 0"/>
      <geometry><cylinder radius="0.05" length="0.0772"/></geometry>
    </collision>
    <inertial>
      <origin xyz="0 0 0.0386" rpy="0 0 0"/>
      <mass value="1.4632"/>
      <inertia ixx="0.001641" ixy="0" ixz="0" iyy="0.001641" iyz="0" izz="0.001829"/>
    </inertial>
  </link>
  <link name="${prefix}link1">
    <visual>
      <origin xyz="0 -0.05465 0.1114" rpy="0 0.456079 -1.570796"/>
      <geometry><cylinder radius="0.05" length="0.248166"/></geometry>
      <material name="plem_grey"/>
    </visual>
    <collision>
      <origin xyz="0 -0.05465 0.1114" rpy="0 0.456079 -1.570796"/>
      <geometry><cylinder radius="0.05" length="0.248166"/></geometry>
    </collision>
    <inertial>
      <origin xyz="0 -0.05465 0.1114" rpy="0 0.456079 -1.570796"/>
      <mass value="2.488996"/>
      <inertia ixx="0.01433" ixy="0" ixz="0" iyy="0.01433" iyz="0" izz="0.003111"/>
    </inertial>
  </link>
  <link name="${prefix}link2">
    <visual>
      <origin xyz="-0.192 0 0.04235" rpy="0 1.3537 3.141593"/>
      <geometry><cylinder radius="0.05" length="0.39323"/></geometry>
      <material name="plem_grey"/>
    </visual>
    <collision>
      <origin xyz="-0.192 0 0.04235" rpy="0 1.3537 3.141593"/>
      <geometry><cylinder radius="0.05" length="0.39323"/></geometry>
    </collision>
    <inertial>
      <origin xyz="-0.192 0 0.04235" rpy="0 1.3537 3.141593"/>
      <mass value="3.359382"/>
      <inertia ixx="0.045388" ixy="0" ixz="0" iyy="0.045388" iyz="0" izz="0.004199"/>
    </inertial>
  </link>
  <link name="${prefix}link3">
    <visual>
      <origin xyz="0 0.05765 0.03275" rpy="0 1.054176 1.570796"/>
      <geometry><cylinder radius="0.05" length="0.132606"/></geometry>
      <material name="plem_grey"/>
    </visual>
    <collision>
      <origin xyz="0 0.05765 0.03275" rpy="0 1.054176 1.570796"/>
      <geometry><cylinder radius="0.05" length="0.132606"/></geometry>
    </collision>
    <inertial>
      <origin xyz="0 0.05765 0.03275" rpy="0 1.054176 1.570796"/>
      <mass value="1.795636"/>
      <inertia ixx="0.003754" ixy="0" ixz="0" iyy="0.003754" iyz="0" izz="0.002245"/>
    </inertial>
  </link>
  <link name="${prefix}link4">
    <visual>
      <origin xyz="-0.13325 0 -0.03735" rpy="0 1.844083 3.141593"/>
      <geometry><cylinder radius="0.05" length="0.276771"/></geometry>
      <material name="plem_grey"/>
    </visual>
    <collision>
      <origin xyz="-0.13325 0 -0.03735" rpy="0 1.844083 3.141593"/>
      <geometry><cylinder radius="0.05" length="0.276771"/></geometry>
    </collision>
    <inertial>
      <origin xyz="-0.13325 0 -0.03735" rpy="0 1.844083 3.141593"/>
      <mass value="2.660628"/>
      <inertia ixx="0.018647" ixy="0" ixz="0" iyy="0.018647" iyz="0" izz="0.003326"/>
    </inertial>
  </link>
  <link name="${prefix}link5">
    <visual>
      <origin xyz="0 -0.05715 0.04175" rpy="0 0.939871 -1.570796"/>
      <geometry><cylinder radius="0.04" length="0.141551"/></geometry>
      <material name="plem_grey"/>
    </visual>
    <collision>
      <origin xyz="0 -0.05715 0.04175" rpy="0 0.939871 -1.570796"/>
      <geometry><cylinder radius="0.04" length="0.141551"/></geometry>
    </collision>
    <inertial>
      <origin xyz="0 -0.05715 0.04175" rpy="0 0.939871 -1.570796"/>
      <mass value="1.849307"/>
      <inertia ixx="0.003828" ixy="0" ixz="0" iyy="0.003828" iyz="0" izz="0.001479"/>
    </inertial>
  </link>
  <link name="${prefix}link6">
    <visual>
      <origin xyz="-0.084 0 0.03435" rpy="0 1.182617 3.141593"/>
      <geometry><cylinder radius="0.04" length="0.181504"/></geometry>
      <material name="plem_grey"/>
    </visual>
    <collision>
      <origin xyz="-0.084 0 0.03435" rpy="0 1.182617 3.141593"/>
      <geometry><cylinder radius="0.04" length="0.181504"/></geometry>
    </collision>
    <inertial>
      <origin xyz="-0.084 0 0.03435" rpy="0 1.182617 3.141593"/>
      <mass value="2.089024"/>
      <inertia ixx="0.006571" ixy="0" ixz="0" iyy="0.006571" iyz="0" izz="0.001671"/>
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
    <origin xyz="0 0 0.0772" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.054326" upper="3.054326" velocity="2.617994" effort="431.97"/>
  </joint>
  <joint name="${prefix}joint1" type="revolute">
    <parent link="${prefix}link1"/>
    <child link="${prefix}link2"/>
    <origin xyz="0 -0.1093 0.2228" rpy="1.570796 1.570796 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.054326" upper="3.054326" velocity="2.617994" effort="431.97"/>
  </joint>
  <joint name="${prefix}joint2" type="revolute">
    <parent link="${prefix}link2"/>
    <child link="${prefix}link3"/>
    <origin xyz="-0.384 0 0.0847" rpy="-1.570796 0 1.570796"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.054326" upper="3.054326" velocity="2.617994" effort="197.23"/>
  </joint>
  <joint name="${prefix}joint3" type="revolute">
    <parent link="${prefix}link3"/>
    <child link="${prefix}link4"/>
    <origin xyz="0 0.1153 0.0655" rpy="1.570796 1.570796 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.054326" upper="3.054326" velocity="2.617994" effort="79.79"/>
  </joint>
  <joint name="${prefix}joint4" type="revolute">
    <parent link="${prefix}link4"/>
    <child link="${prefix}link5"/>
    <origin xyz="-0.2665 0 -0.0747" rpy="-1.570796 0 1.570796"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.054326" upper="3.054326" velocity="3.141593" effort="79.79"/>
  </joint>
  <joint name="${prefix}joint5" type="revolute">
    <parent link="${prefix}link5"/>
    <child link="${prefix}link6"/>
    <origin xyz="0 -0.1143 0.0835" rpy="1.570796 1.570796 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.054326" upper="3.054326" velocity="3.141593" effort="79.79"/>
  </joint>
  <joint name="${prefix}joint6" type="revolute">
    <parent link="${prefix}link6"/>
    <child link="${prefix}link7"/>
    <origin xyz="-0.168 0 0.0687" rpy="-1.570796 0 1.570796"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.054326" upper="3.054326" velocity="3.141593" effort="79.79"/>
  </joint>
  <joint name="${prefix}tcp_joint" type="fixed">
    <parent link="${prefix}link7"/>
    <child link="${prefix}tcp"/>
    <origin xyz="0 0 0.06" rpy="0 0 0"/>
  </joint>

  <xacro:include filename="$(find indyrp2_description)/urdf/indyrp2.ros2_control.xacro"/>
  <xacro:indyrp2_ros2_control prefix="$(arg prefix)"/>
</robot>
