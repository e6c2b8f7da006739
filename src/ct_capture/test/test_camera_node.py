"""The camera node across processes: sim and playback backends publish matching colour/depth/info; no camera exits."""
from __future__ import annotations

import math
import sys
import tempfile
import threading
from pathlib import Path

import numpy as np
import pytest
from rclpy.qos import DurabilityPolicy, ReliabilityPolicy
from sensor_msgs.msg import CameraInfo, Image, JointState, PointCloud2

from ct_capture import images
from ct_capture.sim_rig import SimRig, record_sim_to_realsense_file
from ct_capture.topics import JOINT_STATES_TOPIC, TURNTABLE_JOINT, CameraTopics, camera_topics

pytestmark = pytest.mark.ros

W, H = 160, 90
MISSING = Path(tempfile.gettempdir()) / "ct-no-such-folder"  # under the default data roots, never created
T = camera_topics()  # realsense-ros 4.x defaults: /camera/camera/...


class _Collector:
    """Keeps every message of the camera topics, by topic."""

    def __init__(self, node, points: bool = False, names: CameraTopics = T) -> None:
        self.lock = threading.Lock()
        self.msgs: dict[str, list] = {}
        topics = [(names.color, Image), (names.depth, Image), (names.color_info, CameraInfo),
                  (names.depth_info, CameraInfo)]
        if points:
            topics.append((names.points, PointCloud2))
        for topic, kind in topics:
            self.msgs[topic] = []
            node.create_subscription(kind, topic, lambda m, t=topic: self._add(t, m), 10)

    def _add(self, topic, msg) -> None:
        with self.lock:
            self.msgs[topic].append(msg)

    def get(self, topic) -> list:
        with self.lock:
            return list(self.msgs[topic])

    def count(self, topic) -> int:
        with self.lock:
            return len(self.msgs[topic])


def _stamp(msg) -> int:
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


def _common_window(stamps: list[list[int]]) -> list[list[int]]:
    """Each list's stamps from the latest first stamp to the earliest last stamp of all lists."""
    lo, hi = max(min(s) for s in stamps), min(max(s) for s in stamps)
    return [[x for x in s if lo <= x <= hi] for s in stamps]


def _node(processes, *params: str):
    args = [sys.executable, "-m", "ct_capture.camera_node", "--ros-args"]
    for p in params:
        args += ["-p", p]
    return processes.start(args, name="camera_node")


def test_sim_camera_publishes_matching_colour_depth_info_and_points(processes, ros):
    proc = _node(processes, "backend:=sim", f"width:={W}", f"height:={H}", "fps:=15", "publish_pointcloud:=true")
    got = _Collector(ros.node, points=True)
    try:
        ros.wait_until(lambda: min(got.count(t) for t in got.msgs) >= 3, timeout=30.0,
                       what="3 messages on every camera topic")
    except AssertionError as exc:
        raise AssertionError(f"{exc}; counts {[got.count(t) for t in got.msgs]}; node output:\n"
                             f"{processes.output(proc)}") from None
    colors, depths = got.get(T.color), got.get(T.depth)
    c, d = colors[0], depths[0]
    assert (c.encoding, c.width, c.height, c.header.frame_id) == ("rgb8", W, H, "camera_color_optical_frame")
    assert (d.encoding, d.width, d.height, d.header.frame_id) == ("16UC1", W, H, "camera_color_optical_frame")
    # One frame = one stamp on all four topics. Compared where all four were being received: on a loaded
    # machine the subscriptions match the publishers at different moments, so their first stamps differ.
    stamps = [[_stamp(m) for m in got.get(t)] for t in (T.color, T.depth, T.color_info, T.depth_info)]
    window = _common_window(stamps)
    assert window[0], f"no stamp common to every topic: {stamps}"
    assert all(w == window[0] for w in window), window

    want = SimRig.from_yaml(None, width=W, height=H).intrinsics
    for info in (got.get(T.color_info)[0], got.get(T.depth_info)[0]):
        assert (info.width, info.height, info.distortion_model) == (W, H, "plumb_bob")
        assert np.allclose(info.k, [want.fx, 0, want.cx, 0, want.fy, want.cy, 0, 0, 1])
        assert np.allclose(info.p, [want.fx, 0, want.cx, 0, 0, want.fy, want.cy, 0, 0, 0, 1, 0])
        assert np.allclose(info.d, [0, 0, 0, 0, 0])

    depth = images.depth_from_image(d)
    assert np.mean(depth > 0) > 0.8 and 200 < np.median(depth[depth > 0]) < 1000  # mm: the rig is ~0.35 m away
    by_stamp = {_stamp(m): m for m in got.get(T.points)}
    pairs = [(m, by_stamp[_stamp(m)]) for m in depths if _stamp(m) in by_stamp]
    assert pairs, "a point cloud shares a stamp with a depth image"
    dm, pm = pairs[0]
    xyz, rgb = images.pointcloud_to_numpy(pm)
    assert len(xyz) == np.count_nonzero(images.depth_from_image(dm))
    depth = images.depth_from_image(dm)
    assert np.allclose(np.sort(xyz[:, 2]), np.sort(depth[depth > 0] / 1000.0), atol=1e-6)

    # Turning the turntable changes what the camera sees.
    before = images.depth_from_image(got.get(T.depth)[-1]).astype(int)
    pub = ros.node.create_publisher(JointState, JOINT_STATES_TOPIC, 10)
    n0 = got.count(T.depth)

    def turned():
        msg = JointState(name=[TURNTABLE_JOINT], position=[math.pi / 2], velocity=[0.0])
        pub.publish(msg)
        msgs = got.get(T.depth)
        if len(msgs) < n0 + 3:
            return False
        after = images.depth_from_image(msgs[-1]).astype(int)
        return np.mean(np.abs(after - before) > 15) > 0.01

    ros.wait_until(turned, timeout=20.0, what="the depth image to change after the turntable turned")
    assert processes.stop(proc) == 0, processes.output(proc)


def test_playback_backend_publishes_the_recorded_frames(processes, ros, tmp_path):
    rig = SimRig.from_yaml(None, width=W, height=H)
    # 192 frames at 30 fps: 6.4 s of recording, played in real time, so a late discovery still leaves
    # plenty of frames to check (3.2 s once left fewer than 10 on a busy machine).
    written = record_sim_to_realsense_file(rig, tmp_path / "scan.db3", [0.0, 0.8, 1.6, 2.4, 3.2, 4.0, 4.8, 5.6],
                                           frames_per_view=24)
    got = _Collector(ros.node)
    proc = _node(processes, "backend:=playback", f"playback_file:={tmp_path / 'scan.db3'}")
    processes.wait_for_output(proc, r"end of recording", timeout=30.0)
    ros.wait_until(lambda: got.count(T.depth) >= 10, timeout=5.0, what="played-back depth images")
    # Late subscribers can miss the first frames (a different number per topic), so pair colour and
    # depth by stamp; every pair that arrived is one of the recording's frames, unchanged.
    depth_by_stamp = {_stamp(dm): dm for dm in got.get(T.depth)}
    pairs = [(cm, depth_by_stamp[_stamp(cm)]) for cm in got.get(T.color) if _stamp(cm) in depth_by_stamp]
    assert len(pairs) >= 10, "colour and depth images of one frame must share a stamp"
    for cm, dm in pairs:
        color, depth = images.color_from_image(cm), images.depth_from_image(dm)
        assert any(np.array_equal(depth, f.depth) and np.array_equal(color, f.color) for f in written)
    info = got.get(T.color_info)[0]
    assert np.allclose(info.k, rig.intrinsics.K.ravel(), atol=1e-4)
    assert processes.stop(proc) == 0, processes.output(proc)


@pytest.mark.parametrize("params, message", [
    (["backend:=realsense"], r"no RealSense connected"),
    (["backend:=realsense", "serial_number:=123456789012"], r"no RealSense connected"),
    (["backend:=playback", f"playback_file:={MISSING}/rec.db3"],
     rf"playback file {MISSING}/rec.db3 does not exist"),
    (["backend:=kinect"], r"backend='kinect' is not one of \['realsense', 'playback', 'sim'\]"),
    (["backend:=sim", "camera_name:=3d"], r"parameter camera_name '3d' is not a valid ROS name"),
    (["backend:=sim", f"object_mesh:={MISSING}/teapot.ply"], rf"sim camera: object mesh '{MISSING}/teapot.ply'"),
])
def test_missing_camera_is_a_clear_error_and_exit_code(processes, params, message):
    proc = _node(processes, *params)
    assert proc.wait(timeout=30.0) == 1
    processes.wait_for_output(proc, message, timeout=1.0)


def test_wait_for_device_keeps_retrying(processes):
    proc = _node(processes, "backend:=realsense", "wait_for_device:=true", "retry_period:=0.2")
    processes.wait_for_output(proc, r"no RealSense connected; retrying every", timeout=20.0)
    processes.wait_for_output(proc, r"no RealSense connected; retrying\n", timeout=10.0)
    assert proc.poll() is None
    assert processes.stop(proc) == 0, processes.output(proc)


def test_camera_namespace_and_name_set_the_topics_with_realsense_ros_qos(processes, ros):
    """`camera_namespace`/`camera_name` move every topic like realsense-ros's; publishers offer reliable + volatile."""
    names = camera_topics("lab", "d415")
    assert names.color == "/lab/d415/color/image_raw"
    proc = _node(processes, "backend:=sim", f"width:={W}", f"height:={H}", "fps:=15", "camera_namespace:=lab",
                 "camera_name:=d415")
    got = _Collector(ros.node, names=names)
    ros.wait_until(lambda: min(got.count(t) for t in got.msgs) >= 1, timeout=30.0,
                   what="a message on every /lab/d415 camera topic")
    # realsense-ros offers images SYSTEM_DEFAULT and infos DEFAULT: both reliable + volatile; ours the same.
    for topic in (names.color, names.depth, names.color_info, names.depth_info):
        (info,) = ros.node.get_publishers_info_by_topic(topic)
        assert info.qos_profile.reliability == ReliabilityPolicy.RELIABLE, topic
        assert info.qos_profile.durability == DurabilityPolicy.VOLATILE, topic
    assert ros.node.get_publishers_info_by_topic(T.color) == []
    assert processes.stop(proc) == 0, processes.output(proc)


# object_mesh and object_keyframe go through the same check (SimRig.from_yaml's roots): test_sim_rig.py.
@pytest.mark.parametrize("param", ["playback_file", "rig_file"])
def test_file_parameters_outside_the_data_roots_are_refused_without_looking(processes, param):
    # /etc/hostname exists, /etc/ct-no-such-file does not: the refusal must read the same for both.
    backend = "playback" if param == "playback_file" else "sim"
    outputs = []
    for target in ("/etc/hostname", "/etc/ct-no-such-file"):
        proc = _node(processes, f"backend:={backend}", f"{param}:={target}")  # default roots: home, temp, ct share
        assert proc.wait(timeout=30.0) == 2, processes.output(proc)  # invalid parameters
        out = processes.output(proc)
        assert f"parameter {param} '{target}': outside the node's data roots (data_roots: " in out, out
        outputs.append(out.replace(target, "PATH").split("invalid parameters: ")[1].splitlines()[0])
    assert outputs[0] == outputs[1]
