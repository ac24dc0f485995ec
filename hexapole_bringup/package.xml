<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>hexapole_bringup</name>
  <version>0.1.0</version>
  <description>Hexapole bring-up: graph launcher, sessions, calibration runs, trap-and-move, operator tools, paper experiments, benchmarks.</description>
  <maintainer email="dev@hexapole.org">hexapole developers</maintainer>
  <license>Apache-2.0</license>

  <buildtool_depend>ament_python</buildtool_depend>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>hexapole_msgs</exec_depend>
  <exec_depend>hexapole_common</exec_depend>
  <exec_depend>hexapole_control</exec_depend>
  <exec_depend>hexapole_tracker</exec_depend>
  <exec_depend>hexapole_sim</exec_depend>
  <exec_depend>hexapole_camera</exec_depend>
  <exec_depend>hexapole_bag</exec_depend>
  <exec_depend>hexapole_experiments</exec_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
