<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>coneslam_msgs</name>
  <version>0.1.0</version>
  <description>
    coneslam's own messages: ConeUpdate and ConeUpdateArray (/slam/map_updates) and Status (/slam/status).
    The .msg files are generated from the node's IDL (firmware/dds/idl/coneslam_msgs.idl in the coneslam
    repository), so a ROS 2 subscriber and the node agree on the wire layout.
  </description>
  <maintainer email="coneslam@localhost">coneslam maintainers</maintainer>
  <license>TODO: License declaration</license>

  <buildtool_depend>ament_cmake</buildtool_depend>
  <buildtool_depend>rosidl_default_generators</buildtool_depend>

  <depend>std_msgs</depend>

  <exec_depend>rosidl_default_runtime</exec_depend>

  <member_of_group>rosidl_interface_packages</member_of_group>

  <export>
    <build_type>ament_cmake</build_type>
  </export>
</package>
