<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>dmdsm_tof</name>
  <version>0.1.0</version>
  <description>Time-of-flight estimation for the OA and US echoes of a DMDSM pulse (paper eq. 1-3) and per-modality surface points with covariance (eq. 2, 4).</description>
  <maintainer email="maintainers@dmdsm.dev">dmdsm maintainers</maintainer>
  <license>Apache-2.0</license>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>dmdsm_msgs</exec_depend>
  <exec_depend>dmdsm_common</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>dmdsm_driver</exec_depend>
  <test_depend>python3-pytest</test_depend>
  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
