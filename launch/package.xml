<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>ct</name>
  <version>0.1.0</version>
  <description>Bringup for Contact Tracing: launch files, parameter files, and plain entry points that start the same nodes without ROS 2 launch.</description>
  <maintainer email="maintainers@contact-tracing.invalid">Contact Tracing maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>ros2launch</exec_depend>
  <exec_depend>ct_ros</exec_depend>
  <exec_depend>ct_capture</exec_depend>
  <exec_depend>ct_reconstruct</exec_depend>
  <exec_depend>ct_interpolate</exec_depend>
  <exec_depend>ct_robot</exec_depend>
  <exec_depend>ct_eval</exec_depend>
  <exec_depend>python3-cryptography</exec_depend>
  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
