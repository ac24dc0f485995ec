<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>hexapole_common</name>
  <version>0.1.0</version>
  <description>Hexapole common: ROS conventions, node runner, diagnostics, parameter files, lock-step holds, image formats and messages, sensor geometry.</description>
  <maintainer email="dev@hexapole.org">hexapole developers</maintainer>
  <license>Apache-2.0</license>

  <buildtool_depend>ament_python</buildtool_depend>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>hexapole_msgs</exec_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
