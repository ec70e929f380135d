<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>dmdsm_common</name>
  <version>0.1.0</version>
  <description>Shared plumbing of the dmdsm graph: PointCloud2 to numpy structured arrays, QoS profiles, diagnostics counters, parameter descriptors and the multi-process test harness.</description>
  <maintainer email="maintainers@dmdsm.dev">dmdsm maintainers</maintainer>
  <license>Apache-2.0</license>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>dmdsm_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <test_depend>python3-pytest</test_depend>
  <test_depend>std_msgs</test_depend>
  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
