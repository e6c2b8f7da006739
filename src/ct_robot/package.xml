<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>ct_robot</name>
  <version>0.1.0</version>
  <description>Simulated robot hands (a tendon-driven foam hand and the Shadow hand, MuJoCo) that follow the contact series: a damped-least-squares tracker, a PPO-trained policy and a hand_controller_node.</description>
  <maintainer email="maintainers@contact-tracing.invalid">Contact Tracing maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>ct_ros</exec_depend>
  <exec_depend>ct_interfaces</exec_depend>
  <exec_depend>ct_mesh</exec_depend>
  <exec_depend>ct_interpolate</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <exec_depend>python3-pil</exec_depend>

  <!-- mujoco, gymnasium, gymnasium-robotics, stable-baselines3 and torch (CPU) come from PyPI:
       requirements.txt installs them (README). -->
  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
