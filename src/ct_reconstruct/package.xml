<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>ct_reconstruct</name>
  <version>0.1.0</version>
  <description>From a scan bag to a vertex-coloured CAD mesh and automatically labelled contact patches.</description>
  <maintainer email="maintainers@contact-tracing.invalid">Contact Tracing maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>ct_ros</exec_depend>
  <exec_depend>ct_interfaces</exec_depend>
  <exec_depend>ct_mesh</exec_depend>
  <exec_depend>ct_capture</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <!-- open3d comes from pip (README: open3d-cpu): rosdep's python3-open3d has no Ubuntu noble package -->
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>

  <!-- potpourri3d, rosbags and pyrealsense2 come from PyPI: requirements.txt installs them (README). -->
  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
