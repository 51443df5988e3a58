<?xml version="1.0"?>
<!--
  package.xml: the package manifest (ROS2 format 3). Spec rule: <name> is the package name
  the package path and $(find indyrp2_description) resolve.
  Typical edits: version, description, maintainer and license.
-->
<package format="3">
  <name>indyrp2_description</name>
  <version>0.1.0</version>
  <description>Neuromeka IndyRP2 (simplified geometry) for PLEM Runtime</description>
  <maintainer email="maintainer@example.com">maintainer</maintainer>
  <license>Apache-2.0</license>

  <buildtool_depend>ament_cmake</buildtool_depend>
  <exec_depend>xacro</exec_depend>

  <export>
    <build_type>ament_cmake</build_type>
  </export>
</package>
