"""The capture ROS graph's names, defined once: nodes, tests, scan bags and reconstruction use these.

They are the graph contract (docs/scan-bag.md): a scan bag records its topics under these names even if
a node's subscriptions are remapped, so every scan bag reads the same way.
"""
from __future__ import annotations

COLOR_TOPIC = "/camera/color/image_raw"  # sensor_msgs/Image rgb8, published by camera_node
DEPTH_TOPIC = "/camera/aligned_depth_to_color/image_raw"  # sensor_msgs/Image 16UC1 millimetres, aligned to colour
COLOR_INFO_TOPIC = "/camera/color/camera_info"  # sensor_msgs/CameraInfo of the colour stream
DEPTH_INFO_TOPIC = "/camera/aligned_depth_to_color/camera_info"  # sensor_msgs/CameraInfo of the aligned depth
POINTS_TOPIC = "/camera/depth/color/points"  # sensor_msgs/PointCloud2 xyz + rgb (optional)
JOINT_STATES_TOPIC = "/turntable/joint_states"  # sensor_msgs/JointState of the turntable, radians, rad/s
VIEWS_TOPIC = "/scan/views"  # ct_interfaces/ScanView, one per completed view (recorded in the bag only)

ROTATE_ACTION = "/turntable/rotate"  # ct_interfaces/action/Rotate, served by turntable_node
SCAN_ACTION = "/scanner/scan"  # ct_interfaces/action/Scan, served by scan_node (node `scanner`, `~/scan`)

TURNTABLE_JOINT = "turntable"  # the joint name in JOINT_STATES_TOPIC messages
CAMERA_FRAME_ID = "camera_color_optical_frame"  # default frame_id of the colour, aligned depth and points
