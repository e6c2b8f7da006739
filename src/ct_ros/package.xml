<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>ct_ros</name>
  <version>0.1.0</version>
  <description>The ROS layer every Contact Tracing node shares: node runtime (main, shutdown, exit codes), single-goal action servers, a race-free action client, parameter tables, package resources and the bag typestore.</description>
  <maintainer email="maintainers@contact-tracing.invalid">Contact Tracing maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>ct_interfaces</exec_depend>
  <exec_depend>ament_index_python</exec_depend>

  <!-- rosbags comes from PyPI: requirements.txt installs it (README). -->
  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
