"""ROS 2 node `camera`: publishes colour, aligned depth, camera info (and optionally a point cloud).

Topic names are realsense-ros 4.x's, from ct_capture.topics.camera_topics(camera_namespace, camera_name)
(default `/camera/camera/color/image_raw`, ...). The camera itself is a backend from
ct_capture.camera: `realsense` (live D415), `playback` (a RealSense recording) or `sim` (the
simulated rig, rendered at the angle `/turntable/joint_states` reports). Every file the playback
and sim backends read (recording, rig file, object mesh and keyframe, also those the rig file
names) must lie under the node's `data_roots` (ct_ros.paths), like every other node's files.
"""
from __future__ import annotations

import math
import sys
import threading
import time

import rclpy
from rcl_interfaces.msg import ParameterDescriptor, ParameterType
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.time import Time
from sensor_msgs.msg import CameraInfo, Image, JointState, PointCloud2

from ct_capture import images
from ct_capture.camera import (
    VISUAL_PRESETS,
    CameraBackend,
    CameraError,
    CameraTimeout,
    EndOfRecording,
    PlaybackBackend,
    RealSenseBackend,
    SimBackend,
)
from ct_capture.topics import CAMERA_FRAME_ID, JOINT_STATES_TOPIC, TURNTABLE_JOINT, camera_topics
from ct_ros.params import ParameterError, ParameterTable
from ct_ros.paths import DATA_ROOTS, PathRefused, data_roots_param, resolve_under
from ct_ros.runtime import CtNode, run_node

BACKENDS = ("realsense", "playback", "sim")


def _descriptor(text: str, kind: int) -> ParameterDescriptor:
    # Read-only: the backend is configured once at start; a later change would silently not apply.
    return ParameterDescriptor(description=text, type=kind, read_only=True)


class CameraNode(CtNode):
    """Streams one camera backend to the realsense-ros style topics."""

    def __init__(self) -> None:
        super().__init__("camera")
        STR, INT, DBL, BOOL = (ParameterType.PARAMETER_STRING, ParameterType.PARAMETER_INTEGER,
                               ParameterType.PARAMETER_DOUBLE, ParameterType.PARAMETER_BOOL)
        params = {
            "backend": ("sim", STR,
                        "realsense (live D415) | playback (RealSense recording file) | sim (simulated rig)"),
            "serial_number": ("", STR, "RealSense serial number; empty = the only connected device"),
            "playback_file": ("", STR, "RealSense recording (.db3/.bag) for backend=playback"),
            "playback_real_time": (True, BOOL,
                                   "playback: publish at the recorded frame rate (False: as fast as possible)"),
            "width": (1280, INT, "image width, pixels"),
            "height": (720, INT, "image height, pixels"),
            "fps": (30, INT, "frame rate, frames per second"),
            "visual_preset": ("high_accuracy", STR, f"D415 visual preset: one of {list(VISUAL_PRESETS)}"),
            "emitter_enabled": (True, BOOL, "IR projector on (better depth on the black paint)"),
            "camera_namespace": ("camera", STR, "realsense-ros camera_namespace: topics are /<namespace>/<name>/..."),
            "camera_name": ("camera", STR, "realsense-ros camera_name: topics are /<namespace>/<name>/..."),
            "publish_pointcloud": (False, BOOL, "also publish /<namespace>/<name>/depth/color/points (xyz + rgb)"),
            "pointcloud_stride": (1, INT, "use every n-th pixel row and column for the point cloud"),
            "frame_id": (CAMERA_FRAME_ID, STR, "frame of colour, aligned depth and points"),
            "wait_for_device": (False, BOOL, "keep retrying when the camera is missing instead of exiting"),
            "retry_period": (2.0, DBL, "seconds between attempts to open a missing camera"),
            "rig_file": ("", STR, "sim: rig yaml; empty = the packaged launch/config/rig_sim.yaml"),
            "object_mesh": ("", STR, "sim: object name (box, lemon, flashlight, ...) or mesh path; empty = rig file's"),
            "object_keyframe": ("", STR,
                                "sim: keyframe (.npz/.ply) whose labels paint the patches; empty = rig file's"),
            "color_fade": (-1.0, DBL, "sim: pink signature decay rate, 1/s; negative = the rig file's value"),
        }
        for name, (default, kind, text) in params.items():
            descriptor = _descriptor(text, kind)
            if name == "serial_number":
                # Serials are digits: `-p serial_number:=817612070123` and yaml both give an integer.
                descriptor = ParameterDescriptor(description=text + " (integer values are accepted)",
                                                 dynamic_typing=True, read_only=True)
            self.declare_parameter(name, default, descriptor)
        self._roots = ParameterTable(self, [data_roots_param()])  # read-only; checked like every node's
        p = {name: self.get_parameter(name).value for name in params}
        p["serial_number"] = "" if p["serial_number"] is None else str(p["serial_number"])
        self._params = p
        if p["backend"] not in BACKENDS:
            raise CameraError(f"parameter backend={p['backend']!r} is not one of {list(BACKENDS)}")
        if p["width"] <= 0 or p["height"] <= 0 or p["fps"] <= 0 or p["pointcloud_stride"] <= 0:
            raise CameraError(f"width/height/fps/pointcloud_stride must be positive, got {p['width']}x{p['height']} "
                              f"@ {p['fps']}, stride {p['pointcloud_stride']}")
        self._frame_id = p["frame_id"]
        self._angle = 0.0  # radians, the turntable's last reported position (sim)

        try:
            topics = camera_topics(p["camera_namespace"], p["camera_name"])
        except ValueError as exc:
            raise CameraError(f"parameter {exc}") from exc
        # Reliable + volatile, as realsense-ros offers (images SYSTEM_DEFAULT, infos and points DEFAULT).
        qos = QoSProfile(depth=5, reliability=ReliabilityPolicy.RELIABLE)
        self._color_pub = self.create_publisher(Image, topics.color, qos)
        self._depth_pub = self.create_publisher(Image, topics.depth, qos)
        self._color_info_pub = self.create_publisher(CameraInfo, topics.color_info, qos)
        self._depth_info_pub = self.create_publisher(CameraInfo, topics.depth_info, qos)
        self._points_pub = self.create_publisher(PointCloud2, topics.points, qos) if p["publish_pointcloud"] else None
        if p["backend"] == "sim":
            self.create_subscription(JointState, JOINT_STATES_TOPIC, self._on_joint_states, 10)

        self._backend = self._make_backend(p)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._retry_timer = None
        self._published = 0
        try:
            self._open()
        except CameraError as exc:
            if not p["wait_for_device"]:
                raise
            self.get_logger().warning(f"{exc}; retrying every {p['retry_period']} s (wait_for_device)")
            self._retry_timer = self.create_timer(max(0.1, p["retry_period"]), self._retry)

    def _make_backend(self, p: dict) -> CameraBackend:
        if p["backend"] == "realsense":
            return RealSenseBackend(p["serial_number"], p["width"], p["height"], p["fps"], p["visual_preset"],
                                    p["emitter_enabled"])
        if p["backend"] == "playback":
            if not p["playback_file"]:
                raise CameraError("backend=playback needs the playback_file parameter")
            try:
                recording = resolve_under(p["playback_file"], self._roots[DATA_ROOTS], "playback_file")
            except PathRefused as exc:
                raise ParameterError(f"parameter {exc}") from None
            return PlaybackBackend(recording, real_time=p["playback_real_time"])
        from ct_capture.sim_rig import SimRig  # the sim pulls in ct_mesh/open3d: only when used

        try:
            rig = SimRig.from_yaml(p["rig_file"] or None, object_mesh=p["object_mesh"] or None,
                                   keyframe=p["object_keyframe"] or None, width=p["width"], height=p["height"],
                                   color_fade=p["color_fade"] if p["color_fade"] >= 0 else None,
                                   roots=self._roots[DATA_ROOTS])
        except PathRefused as exc:  # a file parameter (or a file the rig file names) outside the roots
            raise ParameterError(f"parameter {exc}") from None
        except (ValueError, OSError) as exc:  # RigError, MeshError, KeyframeError name the file and problem
            raise CameraError(f"sim camera: {exc}") from exc
        # The sim's frame times are ROS clock seconds: frames are stamped with when their angle was read.
        return SimBackend(rig, lambda: self._angle, fps=p["fps"],
                          clock=lambda: self.get_clock().now().nanoseconds * 1e-9)

    def _open(self) -> None:
        self._backend.start()
        for warning in getattr(self._backend, "warnings", []):
            self.get_logger().warning(warning)
        intr = self._backend.intrinsics()
        self._info = images.camera_info_message(intr, frame_id=self._frame_id)
        self._intrinsics = intr
        self.get_logger().info(
            f"camera {self._params['backend']} started: {intr.width}x{intr.height} fx={intr.fx:.1f} fy={intr.fy:.1f} "
            f"cx={intr.cx:.1f} cy={intr.cy:.1f} {intr.distortion_model}")
        self._thread = threading.Thread(target=self._capture_loop, name="camera-capture", daemon=True)
        self._thread.start()

    def _retry(self) -> None:
        try:
            self._open()
        except CameraError as exc:
            self.get_logger().warning(f"{exc}; retrying")
            return
        self._retry_timer.cancel()

    def _on_joint_states(self, msg: JointState) -> None:
        if TURNTABLE_JOINT in msg.name:
            position = msg.position[msg.name.index(TURNTABLE_JOINT)]
            if math.isfinite(position):
                self._angle = float(position)

    def _capture_loop(self) -> None:
        log = self.get_logger()
        t_report, n_report = time.monotonic(), 0
        while not self._stop.is_set():
            try:
                frame = self._backend.wait_for_frame(timeout=1.0)
            except CameraTimeout as exc:
                log.warning(str(exc))
                continue
            except EndOfRecording as exc:
                log.info(f"{exc}: published {self._published} frames; no more frames will come")
                return
            except CameraError as exc:
                log.error(f"camera failed: {exc}")
                return
            try:
                self._publish(frame)
            except Exception:  # context shut down under us: stop quietly
                if self._stop.is_set() or not rclpy.ok(context=self.context):
                    return
                raise
            self._published += 1
            now = time.monotonic()
            if now - t_report >= 10.0:
                log.info(f"publishing at {(self._published - n_report) / (now - t_report):.1f} fps")
                t_report, n_report = now, self._published

    def _publish(self, frame) -> None:
        if isinstance(self._backend, SimBackend):
            stamp = Time(nanoseconds=int(round(frame.timestamp * 1e9))).to_msg()
        else:  # device/recording clocks differ from ROS time: stamp on arrival, like ROS time in realsense-ros
            stamp = self.get_clock().now().to_msg()
        self._info.header.stamp = stamp
        self._color_pub.publish(images.color_message(frame.color, stamp, self._frame_id))
        self._depth_pub.publish(images.depth_message(frame.depth, stamp, self._frame_id))
        self._color_info_pub.publish(self._info)
        self._depth_info_pub.publish(self._info)
        if self._points_pub is not None:
            self._points_pub.publish(images.pointcloud_message(frame.depth, frame.color, self._intrinsics, stamp,
                                                               self._frame_id, self._params["pointcloud_stride"]))

    def destroy_node(self) -> None:
        """Stop capturing and release the camera, then destroy the node."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        self._backend.stop()
        super().destroy_node()


def main(args: list[str] | None = None) -> int:
    """Run the camera node; exits 1 with the reason when the camera cannot be opened (ct_ros.runtime)."""
    return run_node(CameraNode, "camera", args, threads=1)


if __name__ == "__main__":
    sys.exit(main())
