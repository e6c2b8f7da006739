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

import math
import sys
import threading
import time

from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import CameraInfo, Image, JointState, PointCloud2

from ct_capture import bag as scanbag
from ct_capture.bag import ScanBagError, ScanBagWriter, cdr_header_stamp
from ct_capture.scan import (
    MAX_SETTLE_TIME,
    FramePairer,
    ScanError,
    ScanPlan,
    ScanStopped,
    ViewCapture,
    ViewRecord,
    bag_folder,
    make_plan,
    run_scan,
)
from ct_capture.topics import (
    COLOR_INFO_TOPIC,
    COLOR_TOPIC,
    DEPTH_INFO_TOPIC,
    DEPTH_TOPIC,
    JOINT_STATES_TOPIC,
    POINTS_TOPIC,
    ROTATE_ACTION,
    TURNTABLE_JOINT,
    VIEWS_TOPIC,
    camera_topics,
)
from ct_interfaces.action import Rotate, Scan
from ct_interfaces.msg import ScanView
from ct_ros.action_client import ActionClient
from ct_ros.goals import Finished, GoalContext, GoalStopped, Outcome
from ct_ros.params import Param, ParameterError, ParameterTable, at_least, in_range, positive
from ct_ros.paths import DATA_ROOTS, PathRefused, data_roots_param, resolve_under
from ct_ros.rosbag2_format import qos_profile
from ct_ros.runtime import CtNode, run_node

# How long a failed rotation waits for a stop of the scanner's own before it is reported as a fault (s).
TURNTABLE_FAULT_GRACE_S = 1.0
# How a scan's status maps onto the action's terminal state.
_OUTCOMES = {"complete": Outcome.SUCCEEDED, "cancelled": Outcome.CANCELED}

PARAMETERS = [
    Param("output_dir", "~/ct_scans", "folder (under data_roots) the scan bags go in (a new "
          "<trial>_<keyframe>_<UTC time> folder per scan)", read_only=True),
    data_roots_param(),
    Param("view_count", 12, "views per scan when the goal asks for 0", in_range(1, 3600)),
    Param("frames_per_view", 3, "colour+depth pairs per view when the goal asks for 0", in_range(1, 1000)),
    Param("settle_time", 0.1, "seconds to wait after the turntable reports the motion done (goal value < 0)",
          in_range(0.0, MAX_SETTLE_TIME)),
    Param("rotate_timeout", 10.0, "seconds one rotation may take before the scan aborts (the turntable takes up to "
          "600)", in_range(0.01, 600.0)),
    Param("start_angle", 0.0, "turntable angle of view 0, radians", in_range(-2 * math.pi, 2 * math.pi)),
    Param("record_pointcloud", False, f"also record {POINTS_TOPIC} during captures", read_only=True),
    Param("capture_timeout", 5.0, "seconds without a new frame pair (or, at the start, without any image) before "
          "the scan aborts", positive),
    Param("angle_tolerance", 0.01, "radians: a view counts as settled if the measured angle is this close to the "
          "target", positive),
    Param("discard_pairs", 0, "colour+depth pairs thrown away after settling, for cameras that stamp frames when "
          "published, not when exposed (camera_node and realsense-ros stamp exposure time: 0)", in_range(0, 100)),
    Param("sync_tolerance", 0.005, "seconds: colour and depth stamps this close form a pair", positive),
    Param("compression_level", scanbag.DEFAULT_COMPRESSION_LEVEL,
          "zstd level of the bag's MCAP chunks (1 keeps up with 1280x720 at 30 fps)", in_range(1, 22)),
    Param("reliable", True, "subscribe to camera and joint states RELIABLE (no frame lost in transport; needs "
          "reliable publishers, as camera_node and realsense-ros are); false: best effort", read_only=True),
    Param("adaptive_compression", True, "store chunks uncompressed while the recorder queue is deep instead of "
          "dropping frames"),
    Param("camera_namespace", "camera", "namespace of the camera node (realsense-ros: camera_namespace); the live "
          "topics are ct_capture.topics.camera_topics(camera_namespace, camera_name)", read_only=True),
    Param("camera_name", "camera", "name of the camera node (realsense-ros: camera_name)", read_only=True),
    Param("queue_size_mb", scanbag.DEFAULT_QUEUE_BYTES // 2**20,
          "recorder queue bound, MiB; beyond it messages are dropped and counted", at_least(16)),
]


class ScanNode(CtNode):
    """Serves `/scanner/scan`: the ROS side of ct_capture.scan.run_scan (one goal at a time)."""

    def __init__(self) -> None:
        super().__init__("scanner")
        self._params = ParameterTable(self, PARAMETERS)
        self._lock = threading.Lock()
        self._writer: ScanBagWriter | None = None
        self._pairer: FramePairer | None = None
        self._pair_event = threading.Event()
        self._infos: dict[str, tuple[int, bytes]] = {}
        self._joint: tuple[int, float, float] | None = None  # (receive ns, position rad, velocity rad/s)
        self._joint_during_capture: list[float] = []
        self._camera_stamp = {"color": 0, "depth": 0}  # newest image stamp (ns) of each kind
        self._capture_windows: list[list[int]] = []  # [first, last] stamps (ns) of each view's recorded pairs

        group = ReentrantCallbackGroup()
        # Reliable by default: best effort loses large (fragmented) images under load, which is what
        # makes recorders drop frames; best effort remains for best-effort-only publishers.
        reliability = ReliabilityPolicy.RELIABLE if self._params["reliable"] else ReliabilityPolicy.BEST_EFFORT
        sensor = QoSProfile(depth=10, reliability=reliability, history=HistoryPolicy.KEEP_LAST)
        try:
            self.camera = camera_topics(self._params["camera_namespace"], self._params["camera_name"])
        except ValueError as exc:
            raise ParameterError(str(exc)) from None
        # Live names from the camera's namespace; the bag records every topic under its canonical name.
        sub = self.create_subscription
        sub(Image, self.camera.color, lambda m: self._on_image("color", m), sensor, raw=True, callback_group=group)
        sub(Image, self.camera.depth, lambda m: self._on_image("depth", m), sensor, raw=True, callback_group=group)
        for live, topic in ((self.camera.color_info, COLOR_INFO_TOPIC), (self.camera.depth_info, DEPTH_INFO_TOPIC)):
            sub(CameraInfo, live, lambda m, t=topic: self._on_info(t, m), sensor, raw=True, callback_group=group)
        sub(JointState, JOINT_STATES_TOPIC, self._on_joint_state, sensor, raw=True, callback_group=group)
        if self._params["record_pointcloud"]:
            sub(PointCloud2, self.camera.points, self._on_points, sensor, raw=True, callback_group=group)
        self._rotate = ActionClient(self, Rotate, ROTATE_ACTION, callback_group=group)
        self._server = self.single_goal_server(Scan, "~/scan", self._scan, "scan", callback_group=group)
        self.get_logger().info(f"scan action ready on {self.get_fully_qualified_name()}/scan")

    # -- subscriptions (hot path: no deserialisation of images) ----------------------------------
    def _on_image(self, kind: str, raw: bytes) -> None:
        recv = time.time_ns()
        try:
            stamp = cdr_header_stamp(raw)
        except ScanBagError as exc:  # a malformed message must not take the node down
            self.get_logger().warn(f"ignoring a {kind} image: {exc}", throttle_duration_sec=5.0)
            return
        self._camera_stamp[kind] = max(self._camera_stamp[kind], stamp)
        with self._lock:
            pairer, writer = self._pairer, self._writer
            if pairer is None or writer is None:
                return
            pair = pairer.offer(kind, stamp, (recv, raw))
            if pair is None:
                return
            (c_recv, c_raw), (_, d_raw) = pair.color, pair.depth
            if len(pairer.pairs) == 1:  # intrinsics once per view, just before its frames
                if COLOR_INFO_TOPIC not in self._infos:
                    self.get_logger().warn(f"no {self.camera.color_info} received yet: this view's frames are "
                                           "recorded without intrinsics", throttle_duration_sec=5.0)
                for topic, (_, info) in self._infos.items():
                    writer.write(topic, scanbag.CAMERA_INFO_TYPE, c_recv, info)
            writer.write(COLOR_TOPIC, scanbag.IMAGE_TYPE, c_recv, c_raw)
            writer.write(DEPTH_TOPIC, scanbag.IMAGE_TYPE, c_recv, d_raw)
            self._capture_windows[-1][1] = pair.stamp_ns
            if pairer.done:
                self._pairer = None
                self._pair_event.set()

    def _offered_qos(self, topic: str) -> list:
        """The QoS the publishers of bag topic `topic` offer (looked up on its live name), as `ros2 bag record` does."""
        live = {COLOR_TOPIC: self.camera.color, DEPTH_TOPIC: self.camera.depth,
                COLOR_INFO_TOPIC: self.camera.color_info, DEPTH_INFO_TOPIC: self.camera.depth_info,
                POINTS_TOPIC: self.camera.points}.get(topic, topic)
        return [qos_profile(info.qos_profile) for info in self.get_publishers_info_by_topic(live)]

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
        # Judged by stamp, not arrival: a cloud is published with its frame's stamp and, being large,
        # can arrive after the view's last image pair completed the capture.
        writer = self._writer
        if writer is None:
            return
        try:
            stamp = cdr_header_stamp(raw)
        except ScanBagError:
            return
        if any(start <= stamp <= end for start, end in self._capture_windows):
            writer.write(POINTS_TOPIC, scanbag.POINTS_TYPE, time.time_ns(), raw)

    # -- the action: run_scan with this node as its rig ---------------------------------------
    def _scan(self, ctx: GoalContext) -> Finished:
        """One Scan goal: plan from the goal and the node's defaults, run the core, answer."""
        req = ctx.request
        p = self._params.values()
        log = self.get_logger()
        settle = float(req.settle_time)
        try:
            plan = make_plan(req.trial_id, req.keyframe_name, int(req.view_count) or int(p["view_count"]),
                             int(req.frames_per_view) or int(p["frames_per_view"]),
                             float(p["settle_time"]) if settle < 0 else settle, float(p["start_angle"]))
            folder = bag_folder(resolve_under(p["output_dir"], p[DATA_ROOTS], "parameter output_dir"),
                                plan.trial_id, plan.keyframe_name)
        except (ScanError, PathRefused) as exc:
            return Finished(Outcome.ABORTED, Scan.Result(success=False, message=f"scan not started: {exc}"))

        def open_writer() -> ScanBagWriter:
            writer = ScanBagWriter(folder, compression_level=int(p["compression_level"]),
                                   queue_bytes=int(p["queue_size_mb"]) * 2**20,
                                   adaptive=bool(p["adaptive_compression"]), offered_qos=self._offered_qos)
            writer.open()
            return writer

        def feedback(view: ViewRecord, frames: int) -> None:
            ctx.publish_feedback(Scan.Feedback(view_index=view.view_index, turntable_angle=view.angle,
                                               frames_recorded=frames))

        report = run_scan(plan, _NodeRig(self, ctx, p), open_writer, float(p["angle_tolerance"]), _write_view,
                          feedback, log.info)
        result = Scan.Result(success=report.success, message=report.message,
                             bag_path=str(report.bag_path or ""), frame_count=report.frame_count,
                             view_count=report.views_done)
        return Finished(_OUTCOMES.get(report.status, Outcome.ABORTED), result)

    def _frames_written(self) -> int:
        writer = self._writer
        if writer is None:
            return 0
        return writer.stats.per_topic.get(COLOR_TOPIC, [0, 0, 0])[0]


def _write_view(writer: ScanBagWriter, plan: ScanPlan, view: ViewRecord) -> None:
    """Record one completed view as a ct_interfaces/ScanView message."""
    msg = ScanView(trial_id=plan.trial_id, keyframe_name=plan.keyframe_name, view_index=view.view_index,
                   view_count=plan.view_count, target_angle=view.target_angle, angle=view.angle,
                   settled=view.settled, frames_recorded=view.frames)
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(view.stamp_ns, 1_000_000_000)
    writer.write(VIEWS_TOPIC, scanbag.SCAN_VIEW_TYPE, time.time_ns(), serialize_message(msg))


class _NodeRig:
    """The scan core's rig: the Rotate action, the camera subscriptions and goal-aware waits."""

    def __init__(self, node: ScanNode, ctx: GoalContext, params: dict) -> None:
        self._node = node
        self._ctx = ctx
        self._p = params

    def _wait(self, done, timeout: float) -> bool:
        try:
            return self._ctx.wait(done, timeout)
        except GoalStopped as exc:
            raise ScanStopped("interrupted" if exc.interrupted else "cancelled",
                              str(exc) if exc.interrupted else "scan cancelled") from None

    def sleep(self, seconds: float) -> None:
        """Wait, honouring cancel and shutdown."""
        self._wait(lambda: False, seconds)

    def start_recording(self, writer: ScanBagWriter) -> None:
        """Joint states (and frames during captures) go into `writer` from now on."""
        self._node._capture_windows = []
        self._node._writer = writer

    def stop_recording(self) -> None:
        """Nothing more is written into the bag."""
        with self._node._lock:
            self._node._pairer = None
            self._node._writer = None

    def frames_written(self) -> int:
        """Colour+depth pairs written so far."""
        return self._node._frames_written()

    def preflight(self) -> None:
        """Fail fast when the camera or the turntable is missing, before anything moves or is created."""
        node, timeout = self._node, float(self._p["capture_timeout"])
        # Images stamped from now on, as captures take them: ones still queued in our reader from a
        # camera that has since stopped arrive after the goal but are not proof of a live camera.
        since = time.time_ns()
        if not self._wait(lambda: all(s >= since for s in node._camera_stamp.values()), timeout):
            missing = [t for k, t in (("color", node.camera.color), ("depth", node.camera.depth))
                       if node._camera_stamp[k] < since]
            raise ScanStopped("aborted", f"camera missing: no images on {', '.join(missing)} for {timeout:.1f} s "
                                         "(is camera_node running?)")
        # Answered once, not only discovered: a first goal sent too early can lose its response
        # (ros2/rmw_fastrtps#842) and the scan would abort at view 0.
        if not node._rotate.wait_until_answering(min(timeout, 5.0), wait=self._wait):
            raise ScanStopped("aborted", f"turntable missing: no {ROTATE_ACTION} action server "
                                         "(is turntable_node running?)")

    def rotate(self, k: int, target: float) -> None:
        """Rotate to `target` (radians) through the Rotate action; raises ScanStopped on failure."""
        timeout = float(self._p["rotate_timeout"])
        future = self._node._rotate.send_goal_async(Rotate.Goal(angle=target, timeout=timeout))
        if not self._wait(future.done, 5.0):
            raise self._turntable_fault(f"view {k}: the turntable did not answer the rotate goal within 5 s")
        handle = future.result()
        if handle is None or not handle.accepted:
            raise self._turntable_fault(f"view {k}: the turntable rejected rotating to {math.degrees(target):.1f} deg")
        result_future = handle.get_result_async()
        try:
            finished = self._wait(result_future.done, timeout + 5.0)
        except ScanStopped:
            handle.cancel_goal_async()  # do not leave the turntable turning
            raise
        if not finished:
            handle.cancel_goal_async()
            raise ScanStopped("aborted", f"view {k}: rotating to {math.degrees(target):.1f} deg took longer than "
                                         f"{timeout + 5.0:.1f} s")
        res = result_future.result().result
        if not res.success:
            raise self._turntable_fault(f"view {k}: turntable fault while rotating to "
                                        f"{math.degrees(target):.1f} deg: {res.message}")

    def _turntable_fault(self, text: str) -> ScanStopped:
        """The scan's stop for a failed rotation, unless a stop of our own lands meanwhile (that one is raised)."""
        # Under ros2 launch every node gets Ctrl-C at once, and the turntable, shutting down, can reject
        # the next goal before this process has noticed its own signal: the scan was interrupted then.
        self._wait(lambda: False, TURNTABLE_FAULT_GRACE_S)
        return ScanStopped("aborted", text)

    def capture(self, k: int, target: float, frames: int) -> ViewCapture:
        """Collect the view's frame pairs (stamped after now) and the turntable's angles meanwhile."""
        node = self._node
        # Judge "settled" on a joint state received after the rotation ended: the one in hand may
        # still be from the motion (the Rotate result can overtake the next joint state).
        since = time.time_ns()
        self._wait(lambda: node._joint is not None and node._joint[0] >= since, 0.5)
        joint = node._joint
        pairer = FramePairer(frames, time.time_ns(), int(float(self._p["sync_tolerance"]) * 1e9),
                             discard=max(0, int(self._p["discard_pairs"])))
        node._pair_event.clear()
        node._joint_during_capture = []
        with node._lock:
            node._capture_windows.append([pairer.not_before_ns, -1])
            node._pairer = pairer
        timeout = float(self._p["capture_timeout"])
        # The timeout restarts with every pair: a slow camera (the sim renders ~1 fps at 1280x720 on a
        # small machine) is fine, a stopped one is not.
        progress = [0, time.monotonic()]

        def done_or_stalled() -> bool:
            if node._pair_event.is_set():
                return True
            if len(pairer.pairs) != progress[0]:
                progress[:] = [len(pairer.pairs), time.monotonic()]
            return time.monotonic() - progress[1] > timeout

        self._wait(done_or_stalled, float("inf"))
        if not node._pair_event.is_set():
            with node._lock:
                node._pairer = None
            raise ScanStopped("aborted", f"view {k}: {len(pairer.pairs)}/{frames} colour+depth pairs, "
                                         f"then none for {timeout:.1f} s (received {pairer.colors_seen} colour on "
                                         f"{node.camera.color}, {pairer.depths_seen} depth on {node.camera.depth}"
                                         "); camera stopped?")
        return ViewCapture(len(pairer.pairs), pairer.pairs[0].stamp_ns,
                           (joint[1], joint[2]) if joint is not None else None, list(node._joint_during_capture))


def main(args: list[str] | None = None) -> int:
    """Run the scan node until Ctrl-C; a running scan's bag is closed readable first (ct_ros.runtime)."""
    return run_node(ScanNode, "scan", args)


if __name__ == "__main__":
    sys.exit(main())
