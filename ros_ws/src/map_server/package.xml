<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>map_server</name>
  <version>0.1.0</version>
  <description>Serves the lightweight indoor map (wall-segment plane model, fiducial table, occupancy grid) to the indoorloc graph.</description>
  <maintainer email="indoorloc-maintainers@example.com">indoorloc maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>indoorloc_core</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
