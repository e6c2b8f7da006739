<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>ct_eval</name>
  <version>0.1.0</version>
  <description>Evaluation of Contact Tracing: synthetic manipulations with known truth, accuracy metrics and every stage's benchmark. Depends on the stages; no stage depends on it.</description>
  <maintainer email="maintainers@contact-tracing.invalid">Contact Tracing maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>ct_mesh</exec_depend>
  <exec_depend>ct_capture</exec_depend>
  <exec_depend>ct_reconstruct</exec_depend>
  <exec_depend>ct_interpolate</exec_depend>
  <exec_depend>ct_robot</exec_depend>
  <exec_depend>ct_dataset</exec_depend>
  <exec_depend>ct_ros</exec_depend>
  <exec_depend>ct_interfaces</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>

  <!-- pygeodesic, potpourri3d and rosbags come from PyPI: requirements.txt installs them (README). -->
  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
