<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>dmdsm_bringup</name>
  <version>0.1.0</version>
  <description>The dmdsm command line (simulate, process, run, record, play, train, plot), the offline pipeline and the live graph runner with default parameter files.</description>
  <maintainer email="maintainers@dmdsm.dev">dmdsm maintainers</maintainer>
  <license>Apache-2.0</license>
  <exec_depend>dmdsm_common</exec_depend>
  <exec_depend>dmdsm_driver</exec_depend>
  <exec_depend>dmdsm_tof</exec_depend>
  <exec_depend>dmdsm_fusion</exec_depend>
  <exec_depend>dmdsm_msm</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>dmdsm_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <test_depend>python3-pytest</test_depend>
  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
