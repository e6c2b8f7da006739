<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>ct_mesh</name>
  <version>0.1.0</version>
  <description>Object meshes and annotated keyframes: loading, validation, identity, surface graphs and GL-free rendering shared by every stage.</description>
  <maintainer email="maintainers@contact-tracing.invalid">Contact Tracing maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <!-- open3d comes from pip (README: open3d-cpu): rosdep's python3-open3d has no Ubuntu noble package -->
  <exec_depend>python3-pil</exec_depend>

  <!-- potpourri3d, rosbags and pyrealsense2 come from PyPI: requirements.txt installs them (README). -->
  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
