# coneslam_msgs: a ROS 2 interface package (colcon build in a ROS 2 workspace). Not part of the coneslam
# CMake build: the node needs no ROS; it carries the same types as C generated from firmware/dds/idl/.
cmake_minimum_required(VERSION 3.8)
project(coneslam_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/ConeUpdate.msg"
  "msg/ConeUpdateArray.msg"
  "msg/Status.msg"
  DEPENDENCIES std_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
