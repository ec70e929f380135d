<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>dmdsm_fusion</name>
  <version>0.1.0</version>
  <description>Maximum-likelihood fusion of OA and US surface points (paper eq. 5-6) and Gaussian-process implicit-surface contour with a thin-plate kernel.</description>
  <maintainer email="maintainers@dmdsm.dev">dmdsm maintainers</maintainer>
  <license>Apache-2.0</license>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>dmdsm_common</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <test_depend>python3-pytest</test_depend>
  <test_depend>dmdsm_driver</test_depend>
  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
