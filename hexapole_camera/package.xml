<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>hexapole_camera</name>
  <version>0.1.0</version>
  <description>Hexapole camera: image sources (OpenCV camera or stream, video file, TIFF stack, GenICam through harvesters) publishing the tracker's images.</description>
  <maintainer email="dev@hexapole.org">hexapole developers</maintainer>
  <license>Apache-2.0</license>

  <buildtool_depend>ament_python</buildtool_depend>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>hexapole_common</exec_depend>
  <exec_depend>hexapole_msgs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>hexapole_tracker</exec_depend>
  <exec_depend>python3-opencv</exec_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
