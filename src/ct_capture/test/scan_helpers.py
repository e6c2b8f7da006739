"""Shared by the scan tests: send Scan goals, and a fake rig (Rotate server + camera) in the test process."""
from __future__ import annotations

import math
import sys
import threading
import time
from pathlib import Path

import numpy as np

from ct_capture.topics import (
    CAMERA_FRAME_ID,
    JOINT_STATES_TOPIC,
    ROTATE_ACTION,
    SCAN_ACTION,
    TURNTABLE_JOINT,
    camera_topics,
)

W, H = 64, 48
FX, FY, CX, CY = 50.0, 51.0, 31.5, 23.5


def scan_node_args(output_dir: Path, *extra: str) -> list[str]:
    """argv of a scan_node child process writing into `output_dir`."""
    return [sys.executable, "-m", "ct_capture.scan_node", "--ros-args", "-p", f"output_dir:={output_dir}",
            "-p", "capture_timeout:=3.0", *extra]


class ScanClient:
    """Send Scan goals from the `ros` fixture's node and wait for results."""

    def __init__(self, ros) -> None:
        from ct_interfaces.action import Scan
        from ct_ros.action_client import ActionClient

        self.ros = ros
        self.Scan = Scan
        self.client = ActionClient(ros.node, Scan, SCAN_ACTION)
        self.feedback: list = []

    def wait_ready(self, timeout: float = 30.0) -> None:
        assert self.client.wait_until_answering(timeout), f"no {SCAN_ACTION} action server answering"

    def send(self, trial_id="t1", keyframe_name="initial", view_count=0, frames_per_view=0, settle_time=-1.0):
        goal = self.Scan.Goal(trial_id=trial_id, keyframe_name=keyframe_name, view_count=view_count,
                              frames_per_view=frames_per_view, settle_time=settle_time)
        future = self.client.send_goal_async(goal, feedback_callback=lambda f: self.feedback.append(f.feedback))
        self.ros.wait_until(future.done, 10.0, "goal response")
        handle = future.result()
        assert handle.accepted, "scan goal rejected"
        return handle

    def wait_views(self, handle, count: int, timeout: float = 60.0) -> None:
        """Wait for `count` views' feedback; fail at once, with its message, if the scan ends first."""
        from action_msgs.msg import GoalStatus

        ended = (GoalStatus.STATUS_SUCCEEDED, GoalStatus.STATUS_ABORTED, GoalStatus.STATUS_CANCELED)
        # The goal's status (from the status topic) rather than a result request, which would stay pending
        # in tests that go on to stop the scanner.
        self.ros.wait_until(lambda: len(self.feedback) >= count or handle.status in ended, timeout,
                            f"{count} views")
        if len(self.feedback) < count:
            r = self.result(handle, 10.0).result
            raise AssertionError(f"the scan ended after {len(self.feedback)} of {count} views: {r.message}")

    def result(self, handle, timeout: float = 60.0):
        future = handle.get_result_async()
        self.ros.wait_until(future.done, timeout, "scan result")
        return future.result()

    def run(self, timeout: float = 60.0, **goal):
        return self.result(self.send(**goal), timeout)


class FakeRig:
    """A Rotate action server and a camera publishing small frames, on the test's node.

    The colour image's red channel encodes the turntable angle at render time (degrees / 2), so the
    test can check that captured frames were taken after the turntable settled.
    """

    def __init__(self, node, rotate_time: float = 0.15, camera_rate: float = 30.0) -> None:
        from rclpy.action import ActionServer, CancelResponse
        from rclpy.callback_groups import ReentrantCallbackGroup
        from sensor_msgs.msg import CameraInfo, Image, JointState

        from ct_interfaces.action import Rotate

        self.node = node
        self.rotate_time = rotate_time
        self.angle = 0.0
        self.moving = False
        self.camera_on = True
        self.fail_at_goal: int | None = None  # 0-based rotate goal index that aborts like an unplugged servo
        self.reject_from_goal: int | None = None  # goals from this 0-based index on are rejected
        self.on_reject = lambda: None  # called (in the executor) when a goal is rejected
        self.goal_requests = 0
        self.goals: list[float] = []
        self.lock = threading.Lock()
        group = ReentrantCallbackGroup()
        self.Rotate = Rotate
        self.server = ActionServer(node, Rotate, ROTATE_ACTION, self._execute, callback_group=group,
                                   goal_callback=self._accept,
                                   cancel_callback=lambda g: CancelResponse.ACCEPT)
        self.js_pub = node.create_publisher(JointState, JOINT_STATES_TOPIC, 10)
        live = camera_topics()  # the names realsense-ros and camera_node publish by default
        self.color_pub = node.create_publisher(Image, live.color, 10)
        self.depth_pub = node.create_publisher(Image, live.depth, 10)
        from sensor_msgs.msg import PointCloud2

        self.points_pub = node.create_publisher(PointCloud2, live.points, 10)
        self.PointCloud2 = PointCloud2
        self.info_pubs = [node.create_publisher(CameraInfo, t, 10) for t in (live.color_info, live.depth_info)]
        self.JointState, self.Image, self.CameraInfo = JointState, Image, CameraInfo
        self.frames_published = 0
        node.create_timer(0.02, self._publish_joint_state, callback_group=group)
        node.create_timer(1.0 / camera_rate, self._publish_frame, callback_group=group)

    def _accept(self, goal):
        from rclpy.action import GoalResponse

        self.goal_requests += 1
        if self.reject_from_goal is not None and self.goal_requests > self.reject_from_goal:
            self.on_reject()
            return GoalResponse.REJECT
        return GoalResponse.ACCEPT

    def _execute(self, handle):
        index = len(self.goals)
        target = float(handle.request.angle)
        self.goals.append(target)
        result = self.Rotate.Result()
        if self.fail_at_goal is not None and index >= self.fail_at_goal:
            time.sleep(0.05)
            result.success, result.message = False, "servo id 1 not answering (unplugged?); torque off"
            handle.abort()
            return result
        start = self.angle
        delta = (target - start + math.pi) % (2 * math.pi) - math.pi
        t0 = time.monotonic()
        self.moving = True
        while True:
            if handle.is_cancel_requested:
                self.moving = False
                handle.canceled()
                result.message = "cancelled"
                result.final_angle = self.angle
                return result
            f = min(1.0, (time.monotonic() - t0) / self.rotate_time)
            with self.lock:
                self.angle = (start + f * delta) % (2 * math.pi)
            if f >= 1.0:
                break
            time.sleep(0.01)
        self.moving = False
        result.success, result.final_angle, result.message = True, self.angle, "reached"
        handle.succeed()
        return result

    def _stamp(self, msg, now) -> None:
        msg.header.stamp = now

    def _publish_joint_state(self) -> None:
        msg = self.JointState(name=[TURNTABLE_JOINT], position=[self.angle], velocity=[0.5 if self.moving else 0.0])
        msg.header.stamp = self.node.get_clock().now().to_msg()
        self.js_pub.publish(msg)

    def _publish_frame(self) -> None:
        if not self.camera_on:
            return
        from ct_capture.images import color_message, depth_message

        now = self.node.get_clock().now().to_msg()
        color = np.zeros((H, W, 3), np.uint8)
        color[..., 0] = int(round(math.degrees(self.angle) / 2))  # 0..180: half degrees
        color[..., 1] = self.frames_published % 256
        depth = np.full((H, W), 400 + self.frames_published % 100, np.uint16)
        self.color_pub.publish(color_message(color, now, CAMERA_FRAME_ID))
        self.depth_pub.publish(depth_message(depth, now, CAMERA_FRAME_ID))
        for pub in self.info_pubs:
            info = self.CameraInfo(width=W, height=H, distortion_model="plumb_bob", d=[0.0] * 5,
                                   k=[FX, 0.0, CX, 0.0, FY, CY, 0.0, 0.0, 1.0])
            info.header.stamp = now
            pub.publish(info)
        points = self.PointCloud2(height=1, width=0, point_step=16, row_step=0, is_dense=True)
        points.header.stamp = now
        self.points_pub.publish(points)
        self.frames_published += 1
