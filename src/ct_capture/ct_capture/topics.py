"""The capture ROS graph's names, defined once: nodes, tests, scan bags and reconstruction use these.

The *_TOPIC camera constants are the names RECORDED IN SCAN BAGS (the bag contract, docs/scan-bag.md): a
scan bag records its topics under these names whatever the live camera publishes on, so every scan bag
reads the same way. The live camera's names come from `camera_topics()` (realsense-ros 4.x layout).
"""
from __future__ import annotations

import re
from dataclasses import dataclass

COLOR_TOPIC = "/camera/color/image_raw"  # sensor_msgs/Image rgb8 in a scan bag
DEPTH_TOPIC = "/camera/aligned_depth_to_color/image_raw"  # sensor_msgs/Image 16UC1 millimetres, aligned to colour
COLOR_INFO_TOPIC = "/camera/color/camera_info"  # sensor_msgs/CameraInfo of the colour stream
DEPTH_INFO_TOPIC = "/camera/aligned_depth_to_color/camera_info"  # sensor_msgs/CameraInfo of the aligned depth
POINTS_TOPIC = "/camera/depth/color/points"  # sensor_msgs/PointCloud2 xyz + rgb (optional)
JOINT_STATES_TOPIC = "/turntable/joint_states"  # sensor_msgs/JointState of the turntable, radians, rad/s
VIEWS_TOPIC = "/scan/views"  # ct_interfaces/ScanView, one per completed view (recorded in the bag only)

REBOOT_SERVICE = "/turntable/reboot"  # std_srvs/Trigger, served by turntable_node: clears a hardware error
ROTATE_ACTION = "/turntable/rotate"  # ct_interfaces/action/Rotate, served by turntable_node
SCAN_ACTION = "/scanner/scan"  # ct_interfaces/action/Scan, served by scan_node (node `scanner`, `~/scan`)

TURNTABLE_JOINT = "turntable"  # the joint name in JOINT_STATES_TOPIC messages
CAMERA_FRAME_ID = "camera_color_optical_frame"  # default frame_id of the colour, aligned depth and points

_NAME_TOKEN = re.compile(r"[A-Za-z_][A-Za-z0-9_]*\Z")  # a ROS 2 name token (design.ros2.org topic names)


@dataclass(frozen=True)
class CameraTopics:
    """Live topic names of one RealSense-style camera (realsense-ros 4.x: `/<namespace>/<name>/...`)."""

    color: str  # sensor_msgs/Image rgb8
    depth: str  # sensor_msgs/Image 16UC1 millimetres, aligned to colour
    color_info: str  # sensor_msgs/CameraInfo of the colour stream
    depth_info: str  # sensor_msgs/CameraInfo of the aligned depth
    points: str  # sensor_msgs/PointCloud2 xyz + rgb (optional)


def camera_topics(camera_namespace: str = "camera", camera_name: str = "camera") -> CameraTopics:
    """The live camera topic names, as realsense-ros 4.x's node `/<camera_namespace>/<camera_name>` publishes them.

    realsense-ros names its topics `~/color/image_raw`, `~/aligned_depth_to_color/image_raw`, ... (private
    names: node namespace + node name); its rs_launch.py defaults are camera_namespace:=camera and
    camera_name:=camera, hence `/camera/camera/color/image_raw`. An empty namespace is the root one.
    """
    namespace = camera_namespace.strip("/")
    tokens = namespace.split("/") if namespace else []
    for what, value, parts in (("camera_namespace", camera_namespace, tokens),
                               ("camera_name", camera_name, [camera_name])):
        if not all(_NAME_TOKEN.match(p) for p in parts):
            separated = " (separated by /)" if what == "camera_namespace" else ""
            raise ValueError(f"{what} {value!r} is not a valid ROS name: tokens of letters, digits and "
                             f"underscores, not starting with a digit{separated}")
    base = "/" + "/".join(tokens + [camera_name])
    return CameraTopics(color=f"{base}/color/image_raw", depth=f"{base}/aligned_depth_to_color/image_raw",
                        color_info=f"{base}/color/camera_info", depth_info=f"{base}/aligned_depth_to_color/camera_info",
                        points=f"{base}/depth/color/points")
