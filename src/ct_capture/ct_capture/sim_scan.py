"""Scan bags of the simulated rig without running the ROS graph (for tests and benchmarks).

The simulated rig's ROS-free counterpart of a scan_node recording: renders the rig
(ct_capture.sim_rig.SimRig) at equal turntable increments and writes the frames, camera info,
joint states and ScanView records through ct_capture.bag.ScanBagWriter under the ct_capture.topics
names, in the same format the scan node records. Optional faults for the view-selection tests: a frame taken while
the turntable still moves, and a blurred frame, per view.
"""
from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np

from ct_capture import bag as scanbag
from ct_capture.bag import ScanBagWriter
from ct_capture.images import camera_info_message, color_message, depth_message
from ct_capture.topics import (
    CAMERA_FRAME_ID,
    COLOR_INFO_TOPIC,
    COLOR_TOPIC,
    DEPTH_INFO_TOPIC,
    DEPTH_TOPIC,
    JOINT_STATES_TOPIC,
    TURNTABLE_JOINT,
    VIEWS_TOPIC,
)


def _stamp(ns: int):
    from builtin_interfaces.msg import Time

    sec, nanosec = divmod(int(ns), 1_000_000_000)
    return Time(sec=sec, nanosec=nanosec)


def box_blur(color: np.ndarray, radius: int = 3) -> np.ndarray:
    """A separable box blur of an RGB image (a shaken camera)."""
    out = color.astype(np.float32)
    for axis in (0, 1):
        acc = np.zeros_like(out)
        for k in range(-radius, radius + 1):
            acc += np.roll(out, k, axis=axis)
        out = acc / (2 * radius + 1)
    return np.clip(out, 0, 255).astype(np.uint8)


def write_sim_scan(rig, folder: str | os.PathLike, view_count: int = 12, frames_per_view: int = 1,
                   trial_id: str = "sim", keyframe_name: str = "initial", moving_frame: bool = False,
                   blurred_frame: bool = False, view_time_s: float = 2.0, topics: tuple[str, ...] | None = None,
                   angle_noise: float = 0.0, seed: int = 0, blurred_views: tuple[int, ...] = ()) -> Path:
    """Render a turntable scan of `rig` into a new bag folder; returns the folder.

    moving_frame: each view starts with an extra frame rendered 0.1 rad short of the target and
    recorded while the joint velocity is 0.5 rad/s (the reader must skip it). blurred_frame: each view
    gets an extra blurred copy of its frame. topics: restrict what is written (bad-input tests).
    angle_noise: std dev (radians) of the measured angle around the true one. blurred_views: views
    whose every frame is blurred (a camera shaken for the whole view).
    """
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState

    from ct_interfaces.msg import ScanView

    folder = Path(folder)
    rng = np.random.default_rng(seed)
    keep = set(topics) if topics is not None else None
    t0 = 1_700_000_000_000_000_000
    info = camera_info_message(rig.intrinsics)
    frame_id = CAMERA_FRAME_ID
    frame_index = 0

    with ScanBagWriter(folder) as writer:
        def put(topic: str, msgtype: str, ns: int, msg) -> None:
            if keep is None or topic in keep:
                writer.write(topic, msgtype, ns, serialize_message(msg))

        def joint(ns: int, pos: float, vel: float) -> None:
            js = JointState(name=[TURNTABLE_JOINT], position=[pos], velocity=[vel], effort=[])
            js.header.stamp = _stamp(ns)
            put(JOINT_STATES_TOPIC, scanbag.JOINT_STATE_TYPE, ns, js)

        def frame(ns: int, color: np.ndarray, depth: np.ndarray) -> None:
            st = _stamp(ns)
            info.header.stamp = st
            info.header.frame_id = frame_id
            put(COLOR_INFO_TOPIC, scanbag.CAMERA_INFO_TYPE, ns, info)
            put(DEPTH_INFO_TOPIC, scanbag.CAMERA_INFO_TYPE, ns, info)
            put(COLOR_TOPIC, scanbag.IMAGE_TYPE, ns, color_message(color, st, frame_id))
            put(DEPTH_TOPIC, scanbag.IMAGE_TYPE, ns, depth_message(depth, st, frame_id))

        for k in range(view_count):
            target = 2 * math.pi * k / view_count
            t_view = t0 + int(k * view_time_s * 1e9)
            measured = target + (float(rng.normal(0, angle_noise)) if angle_noise else 0.0)
            joint(t_view - 200_000_000, target - 0.1, 0.5)
            first = t_view
            n = 0
            if moving_frame:
                # a frame captured just before the turntable settled: joint velocity high around it
                t = first + n * 33_000_000
                joint(t, target - 0.1, 0.5)
                fr = rig.render(target - 0.1, frame_index, time_s=(t - t0) / 1e9)
                frame_index += 1
                frame(t, fr.color, fr.depth)
                n += 1
            for j in range(frames_per_view):
                t = first + n * 33_000_000 + 100_000_000
                joint(t - 50_000_000, target, 0.0)
                joint(t, target, 0.0)
                fr = rig.render(target, frame_index, time_s=(t - t0) / 1e9)
                frame_index += 1
                frame(t, box_blur(fr.color) if k in blurred_views else fr.color, fr.depth)
                n += 1
                if blurred_frame and j == 0:
                    t = first + n * 33_000_000 + 100_000_000
                    joint(t, target, 0.0)
                    frame(t, box_blur(fr.color), fr.depth)
                    n += 1
            v = ScanView(trial_id=trial_id, keyframe_name=keyframe_name, view_index=k, view_count=view_count,
                         target_angle=target, angle=measured, settled=True, frames_recorded=n)
            v.header.stamp = _stamp(first)
            put(VIEWS_TOPIC, scanbag.SCAN_VIEW_TYPE, first + n * 33_000_000 + 200_000_000, v)
        writer.set_status("complete", f"{view_count} views (simulated)")
    return folder
