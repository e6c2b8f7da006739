"""ct_ros: the ROS layer every Contact Tracing node shares.

- `ct_ros.runtime`: `run_node()`, the one main (signals, shutdown drain, exit codes) and `CtNode`.
- `ct_ros.goals`: `SingleGoalServer`, one goal at a time with cancel and shutdown.
- `ct_ros.action_client`: rclpy's ActionClient without the response race of rclpy 7.1.
- `ct_ros.answering`: waiting until a server has answered a client once (ros2/rmw_fastrtps#842).
- `ct_ros.params`: parameter tables validated at start and at set time.
- `ct_ros.resources`: package files on every install route, the rosbags typestore (ROS-free).
- `ct_ros.logs`: logging whose severity depends on an outcome.
- `ct_ros.rosbag2_format`: bags written as rosbag2 Jazzy writes them (channel QoS, type hashes, distro; ROS-free).

Import the submodules; this package imports nothing itself, so ROS-free cores can use
`ct_ros.resources` without loading rclpy.
"""
