<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>ct_dataset</name>
  <version>0.1.0</version>
  <description>Contact-series datasets: a layout of objects, trials and outputs, an incremental build of every trial (reconstruct, interpolate) as Ray tasks on one machine or a cluster, and a store with a reader for training loops. Sits on top of the stages; no stage depends on it.</description>
  <maintainer email="maintainers@contact-tracing.invalid">Contact Tracing maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>ct_mesh</exec_depend>
  <exec_depend>ct_capture</exec_depend>
  <exec_depend>ct_reconstruct</exec_depend>
  <exec_depend>ct_interpolate</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>

  <!-- ray comes from PyPI: requirements.txt installs it (README). -->
  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
