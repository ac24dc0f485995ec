<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>hexapole_experiments</name>
  <version>0.1.0</version>
  <description>Hexapole experiments: the paper's Sec. IV through the ROS graph (scripts/reproduce-paper), recorded to bags, and their analysis (PSD of the controlled Brownian motion, force-gain calibration by eq. 15 and the exact discrete model).</description>
  <maintainer email="dev@hexapole.org">hexapole developers</maintainer>
  <license>Apache-2.0</license>

  <buildtool_depend>ament_python</buildtool_depend>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>hexapole_common</exec_depend>
  <exec_depend>hexapole_msgs</exec_depend>
  <exec_depend>hexapole_control</exec_depend>
  <exec_depend>hexapole_sim</exec_depend>
  <exec_depend>hexapole_bag</exec_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
