<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>pdr_fusion</name>
  <version>0.1.0</version>
  <description>Pedestrian dead reckoning, heading filter and the multi-level fusion filter producing /localization/odom.</description>
  <maintainer email="indoorloc-maintainers@example.com">indoorloc maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>indoorloc_core</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <!-- filterpy: from PyPI into the venv the set-up makes (no rosdep key checked here) -->

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
