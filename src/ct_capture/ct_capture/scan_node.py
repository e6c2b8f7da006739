"""Scan node `scanner`: the `/scanner/scan` action turns the object through equal views and records a bag.

For each view it rotates the turntable (`/turntable/rotate`), waits until it has settled, captures K
colour + aligned depth pairs with matching stamps and the camera infos, and writes one
`ct_interfaces/msg/ScanView`; turntable joint states are recorded throughout. Messages arrive as raw
CDR bytes (`raw=True`) and go straight to the bag's writer thread (ct_capture.bag). Cancel, servo
fault, missing camera and Ctrl-C all close the bag, readable, with every complete frame so far.

    ros2 run ct_capture scan_node --ros-args -p output_dir:=~/ct_scans
    ros2 action send_goal /scanner/scan ct_interfaces/action/Scan "{trial_id: t1, keyframe_name: initial}"
"""
from __future__ import annotations

import json
import math
import threading
import time
from pathlib import Path

import rclpy
from rclpy.action import ActionServer, CancelResponse, GoalResponse
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message, serialize_message
from rcl_interfaces.msg import ParameterDescriptor, ParameterType
from sensor_msgs.msg import CameraInfo, Image, JointState, PointCloud2

from ct_capture.action_client import ActionClient
from ct_capture import bag as scanbag
from ct_capture.bag import ScanBagError, ScanBagWriter, cdr_header_stamp
from ct_capture.rosbag2_format import qos_profile
from ct_capture.topics import (COLOR_INFO_TOPIC, COLOR_TOPIC, DEPTH_INFO_TOPIC, DEPTH_TOPIC, JOINT_STATES_TOPIC,
                               POINTS_TOPIC, ROTATE_ACTION, TURNTABLE_JOINT, VIEWS_TOPIC)
from ct_capture.scan import FramePairer, ScanError, ViewTiming, angle_error, bag_folder, make_plan
from ct_interfaces.action import Rotate, Scan
from ct_interfaces.msg import ScanView


class ScanStopped(Exception):
    """The scan ends early; `status` is cancelled, aborted or interrupted."""

    def __init__(self, status: str, message: str) -> None:
        super().__init__(message)
        self.status = status


def _desc(text: str, kind: int) -> ParameterDescriptor:
    return ParameterDescriptor(description=text, type=kind)


class ScanNode(Node):
    """Serves `/scanner/scan`: rotate, settle, capture, record (one goal at a time)."""

    def __init__(self) -> None:
        super().__init__("scanner")
        P = ParameterType
        self.declare_parameter("output_dir", "~/ct_scans", _desc(
            "folder the scan bags go in (a new <trial>_<keyframe>_<UTC time> folder per scan)", P.PARAMETER_STRING))
        self.declare_parameter("view_count", 12, _desc("views per scan when the goal asks for 0", P.PARAMETER_INTEGER))
        self.declare_parameter("frames_per_view", 3, _desc(
            "colour+depth pairs per view when the goal asks for 0", P.PARAMETER_INTEGER))
        self.declare_parameter("settle_time", 0.1, _desc(
            "seconds to wait after the turntable reports the motion done (goal value < 0)", P.PARAMETER_DOUBLE))
        self.declare_parameter("rotate_timeout", 10.0, _desc(
            "seconds one rotation may take before the scan aborts", P.PARAMETER_DOUBLE))
        self.declare_parameter("start_angle", 0.0, _desc("turntable angle of view 0, radians", P.PARAMETER_DOUBLE))
        self.declare_parameter("record_pointcloud", False, _desc(
            "also record /camera/depth/color/points during captures", P.PARAMETER_BOOL))
        self.declare_parameter("capture_timeout", 5.0, _desc(
            "seconds without a new frame pair (or, at the start, without any image) before the scan aborts",
            P.PARAMETER_DOUBLE))
        self.declare_parameter("angle_tolerance", 0.01, _desc(
            "radians: a view counts as settled if the measured angle is this close to the target",
            P.PARAMETER_DOUBLE))
        self.declare_parameter("discard_pairs", 0, _desc(
            "colour+depth pairs thrown away after settling, for cameras that stamp frames when published, not "
            "when exposed (camera_node and realsense-ros stamp exposure time: 0)", P.PARAMETER_INTEGER))
        self.declare_parameter("sync_tolerance", 0.005, _desc(
            "seconds: colour and depth stamps this close form a pair", P.PARAMETER_DOUBLE))
        self.declare_parameter("compression_level", scanbag.DEFAULT_COMPRESSION_LEVEL, _desc(
            "zstd level of the bag's MCAP chunks (1 keeps up with 1280x720 at 30 fps)", P.PARAMETER_INTEGER))
        self.declare_parameter("reliable", True, _desc(
            "subscribe to camera and joint states RELIABLE (no frame lost in transport; needs reliable "
            "publishers, as camera_node and realsense-ros are); false: best effort", P.PARAMETER_BOOL))
        self.declare_parameter("adaptive_compression", True, _desc(
            "store chunks uncompressed while the recorder queue is deep instead of dropping frames",
            P.PARAMETER_BOOL))
        self.declare_parameter("queue_size_mb", scanbag.DEFAULT_QUEUE_BYTES // 2**20, _desc(
            "recorder queue bound, MiB; beyond it messages are dropped and counted", P.PARAMETER_INTEGER))

        self._lock = threading.Lock()
        self._busy = False
        self._stop_reason: str | None = None  # set on shutdown: the running scan ends as 'interrupted'
        self._idle = threading.Event()
        self._idle.set()
        self._writer: ScanBagWriter | None = None
        self._pairer: FramePairer | None = None
        self._pair_event = threading.Event()
        self._infos: dict[str, tuple[int, bytes]] = {}
        self._joint: tuple[int, float, float] | None = None  # (receive ns, position rad, velocity rad/s)
        self._joint_during_capture: list[float] = []
        self._camera_seen = {"color": 0, "depth": 0}

        group = ReentrantCallbackGroup()
        # Reliable by default: best effort loses large (fragmented) images under load, which is what
        # makes recorders drop frames; best effort remains for best-effort-only publishers.
        reliability = ReliabilityPolicy.RELIABLE if self.get_parameter("reliable").value \
            else ReliabilityPolicy.BEST_EFFORT
        sensor = QoSProfile(depth=10, reliability=reliability, history=HistoryPolicy.KEEP_LAST)
        sub = self.create_subscription
        sub(Image, COLOR_TOPIC, lambda m: self._on_image("color", m), sensor, raw=True, callback_group=group)
        sub(Image, DEPTH_TOPIC, lambda m: self._on_image("depth", m), sensor, raw=True, callback_group=group)
        for topic in (COLOR_INFO_TOPIC, DEPTH_INFO_TOPIC):
            sub(CameraInfo, topic, lambda m, t=topic: self._on_info(t, m), sensor, raw=True, callback_group=group)
        sub(JointState, JOINT_STATES_TOPIC, self._on_joint_state, sensor, raw=True, callback_group=group)
        if self.get_parameter("record_pointcloud").value:
            sub(PointCloud2, POINTS_TOPIC, self._on_points, sensor, raw=True, callback_group=group)
        self._rotate = ActionClient(self, Rotate, ROTATE_ACTION, callback_group=group)
        self._server = ActionServer(self, Scan, "~/scan", execute_callback=self._execute,
                                    goal_callback=self._on_goal, cancel_callback=self._on_cancel,
                                    callback_group=group)
        self.get_logger().info(f"scan action ready on {self.get_fully_qualified_name()}/scan")

    # -- subscriptions (hot path: no deserialisation of images) ----------------------------------
    def _on_image(self, kind: str, raw: bytes) -> None:
        recv = time.time_ns()
        self._camera_seen[kind] += 1
        with self._lock:
            pairer, writer = self._pairer, self._writer
            if pairer is None or writer is None:
                return
            try:
                stamp = cdr_header_stamp(raw)
            except ScanBagError as exc:  # a malformed message must not take the node down
                self.get_logger().warn(f"ignoring a {kind} image: {exc}", throttle_duration_sec=5.0)
                return
            pair = pairer.offer(kind, stamp, (recv, raw))
            if pair is None:
                return
            (c_recv, c_raw), (_, d_raw) = pair.color, pair.depth
            if len(pairer.pairs) == 1:  # intrinsics once per view, just before its frames
                if COLOR_INFO_TOPIC not in self._infos:
                    self.get_logger().warn(f"no {COLOR_INFO_TOPIC} received yet: this view's frames are "
                                           "recorded without intrinsics", throttle_duration_sec=5.0)
                for topic, (_, info) in self._infos.items():
                    writer.write(topic, scanbag.CAMERA_INFO_TYPE, c_recv, info)
            writer.write(COLOR_TOPIC, scanbag.IMAGE_TYPE, c_recv, c_raw)
            writer.write(DEPTH_TOPIC, scanbag.IMAGE_TYPE, c_recv, d_raw)
            if pairer.done:
                self._pairer = None
                self._pair_event.set()

    def _offered_qos(self, topic: str) -> list:
        """The QoS the publishers of `topic` offer, as the bag records it (like `ros2 bag record`)."""
        return [qos_profile(info.qos_profile) for info in self.get_publishers_info_by_topic(topic)]

    def _on_info(self, topic: str, raw: bytes) -> None:
        self._infos[topic] = (time.time_ns(), raw)

    def _on_joint_state(self, raw: bytes) -> None:
        recv = time.time_ns()
        msg = deserialize_message(raw, JointState)  # small: needed for the measured angle
        i = msg.name.index(TURNTABLE_JOINT) if TURNTABLE_JOINT in msg.name else 0
        if len(msg.position) > i:
            vel = msg.velocity[i] if len(msg.velocity) > i else 0.0
            self._joint = (recv, float(msg.position[i]), float(vel))
            if self._pairer is not None:
                self._joint_during_capture.append(float(msg.position[i]))
        writer = self._writer
        if writer is not None:
            writer.write(JOINT_STATES_TOPIC, scanbag.JOINT_STATE_TYPE, recv, raw)

    def _on_points(self, raw: bytes) -> None:
        writer = self._writer
        if writer is not None and self._pairer is not None:
            writer.write(POINTS_TOPIC, scanbag.POINTS_TYPE, time.time_ns(), raw)

    # -- action server --------------------------------------------------------------------------
    def _on_goal(self, request) -> GoalResponse:
        with self._lock:
            if self._busy or self._stop_reason:
                self.get_logger().warn("scan goal rejected: a scan is already running")
                return GoalResponse.REJECT
            self._busy = True
            self._idle.clear()
        return GoalResponse.ACCEPT

    def _on_cancel(self, goal_handle) -> CancelResponse:
        return CancelResponse.ACCEPT

    def _param(self, name: str):
        return self.get_parameter(name).value

    def _check(self, goal_handle) -> None:
        """Raise ScanStopped if the goal was cancelled or the node is shutting down."""
        if self._stop_reason:
            raise ScanStopped("interrupted", self._stop_reason)
        if goal_handle.is_cancel_requested:
            raise ScanStopped("cancelled", "scan cancelled")

    def _wait(self, goal_handle, done, timeout: float) -> bool:
        """Wait for `done()` up to `timeout` s, checking cancel/shutdown every 20 ms."""
        deadline = time.monotonic() + timeout
        while not done():
            self._check(goal_handle)
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.02)
        return True

    def _execute(self, goal_handle) -> Scan.Result:
        try:
            return self._run_scan(goal_handle)
        finally:
            with self._lock:
                self._busy = False
            self._idle.set()

    def _run_scan(self, goal_handle) -> Scan.Result:
        req = goal_handle.request
        result = Scan.Result(success=False)
        log = self.get_logger()
        try:
            plan = make_plan(req.trial_id, req.keyframe_name,
                             int(req.view_count) or int(self._param("view_count")),
                             int(req.frames_per_view) or int(self._param("frames_per_view")),
                             float(req.settle_time) if req.settle_time >= 0 else float(self._param("settle_time")),
                             float(self._param("start_angle")))
            folder = bag_folder(self._param("output_dir"), plan.trial_id, plan.keyframe_name)
            writer = ScanBagWriter(folder, compression_level=int(self._param("compression_level")),
                                   queue_bytes=int(self._param("queue_size_mb")) * 2**20,
                                   adaptive=bool(self._param("adaptive_compression")),
                                   offered_qos=self._offered_qos)
            writer.open()
        except (ScanError, ScanBagError) as exc:
            result.message = f"scan not started: {exc}"
            log.error(result.message)
            goal_handle.abort()
            return result
        result.bag_path = str(folder)
        for key, value in (("ct.trial_id", plan.trial_id), ("ct.keyframe_name", plan.keyframe_name),
                           ("ct.view_count", plan.view_count), ("ct.frames_per_view", plan.frames_per_view)):
            writer.set_custom_data(key, str(value))
        log.info(f"scan {plan.trial_id}/{plan.keyframe_name}: {plan.view_count} views x {plan.frames_per_view} "
                 f"frames -> {folder}")
        self._writer = writer
        views_done = 0
        timings: list[ViewTiming] = []
        status, message = "complete", ""
        t_scan = time.monotonic()
        try:
            self._preflight(goal_handle)
            targets = plan.targets
            for k, target in enumerate(targets):
                timing = ViewTiming(k)
                timings.append(timing)
                t0 = time.monotonic()
                rotated = self._rotate_to(goal_handle, k, float(target))
                t1 = time.monotonic()
                timing.rotate = t1 - t0
                if plan.settle_time > 0:
                    self._wait(goal_handle, lambda: False, plan.settle_time)
                t2 = time.monotonic()
                timing.settle = t2 - t1
                view = self._capture(goal_handle, plan, k, float(target), rotated)
                timing.capture = time.monotonic() - t2
                writer.write(VIEWS_TOPIC, scanbag.SCAN_VIEW_TYPE, time.time_ns(), serialize_message(view))
                views_done += 1
                result.frame_count = self._frames_written()
                goal_handle.publish_feedback(Scan.Feedback(view_index=k, turntable_angle=view.angle,
                                                           frames_recorded=result.frame_count))
                log.info(f"view {k + 1}/{plan.view_count} at {math.degrees(view.angle):.2f} deg"
                         f"{'' if view.settled else ' (NOT settled)'}: rotate {timing.rotate:.2f} s, "
                         f"settle {timing.settle:.2f} s, capture {timing.capture:.2f} s")
        except ScanStopped as exc:
            status, message = exc.status, str(exc)
        except Exception as exc:  # a bug or a ROS failure must still close the bag
            status, message = "aborted", f"{type(exc).__name__}: {exc}"
        finally:
            with self._lock:
                self._pairer = None
                self._writer = None
            rig_time = time.monotonic() - t_scan
            writer.set_custom_data("ct.view_timings", json.dumps(
                [{"view": t.view_index, "rotate": round(t.rotate, 4), "settle": round(t.settle, 4),
                  "capture": round(t.capture, 4)} for t in timings]))
            writer.set_custom_data("ct.rig_time", f"{rig_time:.3f}")
            pairs = writer.stats.per_topic.get(COLOR_TOPIC, [0, 0, 0])[0]
            summary = f"{views_done}/{plan.view_count} views, {pairs} frame pairs"
            dropped = writer.stats.dropped  # final: nothing is written any more, the queue only drains
            if dropped and status == "complete":
                status, message = "aborted", f"the recorder dropped {dropped} messages (queue full: disk too slow?)"
            text = f"scan {status}: {summary} in {rig_time:.1f} s" + (f"; {message}" if message else "")
            if status != "complete":
                text += f"; the bag {folder} is closed and readable with every complete frame"
            writer.set_status(status, text)
            try:
                stats = writer.close()
                text += f" (recorder: {stats.written}/{stats.delivered} messages written, {stats.dropped} dropped)"
            except ScanBagError as exc:
                status, text = "aborted", f"{text}; {exc}"
        result.view_count = views_done
        result.frame_count = writer.stats.per_topic.get(COLOR_TOPIC, [0, 0, 0])[1]
        result.message = text
        result.success = status == "complete"
        (log.info if result.success else log.error)(text)
        try:
            if status == "complete":
                goal_handle.succeed()
            elif status == "cancelled":
                goal_handle.canceled()
            else:
                goal_handle.abort()
        except Exception as exc:  # the context may be gone when the node was interrupted
            log.warn(f"could not report the scan result: {exc}")
        return result

    def _frames_written(self) -> int:
        writer = self._writer
        if writer is None:
            return 0
        return writer.stats.per_topic.get(COLOR_TOPIC, [0, 0, 0])[0]

    def _preflight(self, goal_handle) -> None:
        """Fail fast when the camera or the turntable is missing, before anything moves."""
        timeout = float(self._param("capture_timeout"))
        seen = dict(self._camera_seen)
        if not self._wait(goal_handle, lambda: all(self._camera_seen[k] > seen[k] for k in seen), timeout):
            missing = [t for k, t in (("color", COLOR_TOPIC), ("depth", DEPTH_TOPIC))
                       if self._camera_seen[k] == seen[k]]
            raise ScanStopped("aborted", f"camera missing: no images on {', '.join(missing)} for {timeout:.1f} s "
                                         "(is camera_node running?)")
        if not self._rotate.wait_for_server(timeout_sec=min(timeout, 5.0)):
            raise ScanStopped("aborted", f"turntable missing: no {ROTATE_ACTION} action server "
                                         "(is turntable_node running?)")

    def _rotate_to(self, goal_handle, k: int, target: float) -> bool:
        """Rotate to `target` (radians); True if the turntable reported success. Raises on failure."""
        timeout = float(self._param("rotate_timeout"))
        future = self._rotate.send_goal_async(Rotate.Goal(angle=target, timeout=timeout))
        if not self._wait(goal_handle, future.done, 5.0):
            raise ScanStopped("aborted", f"view {k}: the turntable did not answer the rotate goal within 5 s")
        handle = future.result()
        if handle is None or not handle.accepted:
            raise ScanStopped("aborted", f"view {k}: the turntable rejected rotating to "
                                         f"{math.degrees(target):.1f} deg")
        result_future = handle.get_result_async()
        try:
            finished = self._wait(goal_handle, result_future.done, timeout + 5.0)
        except ScanStopped:
            handle.cancel_goal_async()  # do not leave the turntable turning
            raise
        if not finished:
            handle.cancel_goal_async()
            raise ScanStopped("aborted", f"view {k}: rotating to {math.degrees(target):.1f} deg took longer than "
                                         f"{timeout + 5.0:.1f} s")
        res = result_future.result().result
        if not res.success:
            raise ScanStopped("aborted", f"view {k}: turntable fault while rotating to "
                                         f"{math.degrees(target):.1f} deg: {res.message}")
        return True

    def _capture(self, goal_handle, plan, k: int, target: float, rotated: bool) -> ScanView:
        """Collect the view's frame pairs (stamped after now) and build its ScanView."""
        # Judge "settled" on a joint state received after the rotation ended: the one in hand may
        # still be from the motion (the Rotate result can overtake the next joint state).
        since = time.time_ns()
        self._wait(goal_handle, lambda: self._joint is not None and self._joint[0] >= since, 0.5)
        joint = self._joint
        tol = float(self._param("angle_tolerance"))
        settled = rotated and joint is not None and abs(angle_error(joint[1], target)) <= tol \
            and abs(joint[2]) <= 0.05
        pairer = FramePairer(plan.frames_per_view, time.time_ns(), int(float(self._param("sync_tolerance")) * 1e9),
                             discard=max(0, int(self._param("discard_pairs"))))
        self._pair_event.clear()
        self._joint_during_capture = []
        with self._lock:
            self._pairer = pairer
        timeout = float(self._param("capture_timeout"))
        # The timeout restarts with every pair: a slow camera (the sim renders ~1 fps at 1280x720 on a
        # small machine) is fine, a stopped one is not.
        progress = [0, time.monotonic()]

        def done_or_stalled() -> bool:
            if self._pair_event.is_set():
                return True
            if len(pairer.pairs) != progress[0]:
                progress[:] = [len(pairer.pairs), time.monotonic()]
            return time.monotonic() - progress[1] > timeout

        self._wait(goal_handle, done_or_stalled, float("inf"))
        if not self._pair_event.is_set():
            with self._lock:
                self._pairer = None
            raise ScanStopped("aborted", f"view {k}: {len(pairer.pairs)}/{plan.frames_per_view} colour+depth pairs, "
                                         f"then none for {timeout:.1f} s (received {pairer.colors_seen} colour on "
                                         f"{COLOR_TOPIC}, {pairer.depths_seen} depth on {DEPTH_TOPIC}"
                                         "); camera stopped?")
        samples = self._joint_during_capture or ([self._joint[1]] if self._joint else [])
        if samples:
            # Mean of the angles seen during capture, unwrapped about the target.
            angle = target + sum(angle_error(a, target) for a in samples) / len(samples)
            angle %= 2 * math.pi
        else:
            angle = float("nan")
        view = ScanView(trial_id=plan.trial_id, keyframe_name=plan.keyframe_name, view_index=k,
                        view_count=plan.view_count, target_angle=target, angle=angle, settled=bool(settled),
                        frames_recorded=len(pairer.pairs))
        first = pairer.pairs[0].stamp_ns
        view.header.stamp.sec, view.header.stamp.nanosec = divmod(first, 1_000_000_000)
        return view

    # -- shutdown -------------------------------------------------------------------------------
    def interrupt(self, reason: str, timeout: float = 10.0) -> bool:
        """End a running scan as 'interrupted' and wait until its bag is closed; True if idle."""
        with self._lock:
            self._stop_reason = reason
        return self._idle.wait(timeout)


def main(args: list[str] | None = None) -> None:
    """Run the scan node until Ctrl-C; a running scan's bag is closed readable first."""
    rclpy.init(args=args)
    node = ScanNode()
    executor = MultiThreadedExecutor(num_threads=4)  # one thread is taken by a running scan
    executor.add_node(node)
    try:
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if not node.interrupt("interrupted: the scan node was shut down (Ctrl-C)"):
            node.get_logger().error("the running scan did not stop within 10 s")
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    main()
