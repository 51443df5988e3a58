# CMakeLists.txt: lets the package build in a ROS2 workspace (ament_cmake); PLEM Runtime
# itself reads the package folder directly. Spec rule: part of the package structure.
# Typical edits: install extra folders (meshes/) when you add them.
cmake_minimum_required(VERSION 3.8)
project(indyrp2_v2_description)

find_package(ament_cmake REQUIRED)

install(DIRECTORY urdf config srdf
  DESTINATION share/${PROJECT_NAME})
install(FILES PLEM_COMPAT_VERSION
  DESTINATION share/${PROJECT_NAME})

ament_package()
