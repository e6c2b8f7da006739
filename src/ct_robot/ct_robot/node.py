"""hand_controller_node: a simulated robot hand that follows the served contact series.

Subscribes to contact_frames (ct_interfaces/ContactFrame) and contact_series (latched: the mesh
URI, labels and rate of each series), runs the model-based tracker (or a PPO policy) in the MuJoCo
hand in real time, and publishes joint_states (sensor_msgs/JointState), hand_markers (fingertips and
targets, visualization_msgs/MarkerArray) and tracking_error (ct_interfaces/TrackingError, once per
frame: distances, achieved-contact IoU and reward measured at the end of that frame).

Frames are consumed in order: a frame of the current series whose index is not above the last one
is dropped (counted in the log), except frame 0, which starts the series over (a looped stream).
A label missing from a frame leaves its finger holding its posture. A frame of another series
starts that series: the scene is rebuilt when its mesh identity differs (the mesh comes from
mesh_path when that file has the series' content hash, else from the series' recorded URI), and
the object is placed from that series' first frame.

Every file the node reads must lie under its `data_roots` (ct_ros.paths): the hand mapping file,
policy_path and mesh_path at start (exit 2 otherwise), and the mesh URI a series message names
(a peer can publish any series): a series whose mesh is outside the roots is not followed.
"""
from __future__ import annotations

import time

import mujoco
import numpy as np
from rclpy.qos import QoSProfile
from sensor_msgs.msg import JointState
from std_msgs.msg import ColorRGBA
from visualization_msgs.msg import Marker, MarkerArray

from ct_interfaces.msg import ContactFrame as ContactFrameMsg
from ct_interfaces.msg import ContactTimeSeries as ContactTimeSeriesMsg
from ct_interfaces.msg import TrackingError as TrackingErrorMsg
from ct_interpolate import convert
from ct_ros.params import Param, ParameterError, ParameterTable, in_range, not_empty, one_of
from ct_ros.paths import DATA_ROOTS, PathRefused, data_roots_param, resolve_under
from ct_ros.runtime import CtNode, run_node

from .contact import achieved_contacts, patch_iou
from .reach import ReachError, check_reach
from .scene import HAND_NAMES, Scene, SceneError, build_scene, load_hand_spec, load_series_mesh
from .series import RobotSeries, SeriesError, series_from_frames
from .tracker import DlsTracker, control_substeps, reward, start_in_grasp

NODE_NAME = "hand_controller"
JOINT_STATES_TOPIC = "joint_states"
MARKERS_TOPIC = "hand_markers"
ERROR_TOPIC = "tracking_error"
WORLD_FRAME = "hand_world"

PARAMETERS = [
    Param("hand", "shadow", f"hand: {' or '.join(HAND_NAMES)}, or the path of a hand mapping file", not_empty,
          read_only=True),
    Param("controller", "tracker", "tracker (damped-least-squares IK) or policy (a PPO checkpoint, policy_path)",
          one_of(("tracker", "policy")), read_only=True),
    Param("policy_path", "", "PPO checkpoint (.zip or training folder) for controller:=policy", read_only=True),
    Param("mesh_path", "", "object mesh file; empty: the mesh URI each series records", read_only=True),
    Param("control_rate", 500.0, "controller steps per second of simulated time (Hz)", in_range(10.0, 2000.0),
          read_only=True),
    Param("sim_period", 0.01, "wall-clock period (s) of the timer that advances the simulation to real time",
          in_range(0.001, 0.1), read_only=True),
    Param("joint_state_rate", 50.0, "joint_states and hand_markers publications per second (Hz)",
          in_range(1.0, 500.0)),
    data_roots_param(),
]


def _policy_check(values: dict) -> list[str]:
    if values["controller"] == "policy" and not values["policy_path"]:
        return ["parameter policy_path '': controller:=policy needs a PPO checkpoint"]
    return []


class _Run:
    """The series being followed: its scene, controller and the frame being tracked."""

    def __init__(self, scene: Scene, series: RobotSeries, controller, per_ctrl: int) -> None:
        self.scene, self.series, self.controller, self.per_ctrl = scene, series, controller, per_ctrl
        self.frame: ContactFrameMsg | None = None
        self.frame_series: RobotSeries | None = None  # the frame being followed, as a one-frame series
        self.frame_started = 0.0  # monotonic time the frame arrived
        self.period = 0.1  # s between the series' frames
        self.targets: dict[str, np.ndarray] = {}
        self.normals: dict[str, np.ndarray] = {}  # world outward surface normals at the targets
        self.last_index = -1


class HandControllerNode(CtNode):
    """Follows contact_frames with a simulated hand; publishes joint states, markers, tracking error."""

    def __init__(self, **kwargs) -> None:
        super().__init__(NODE_NAME, **kwargs)
        self.params = ParameterTable(self, PARAMETERS, _policy_check)
        p = self.params
        self.roots = tuple(p[DATA_ROOTS])
        try:  # the file parameters, before any is read
            for name in ("hand", "policy_path", "mesh_path"):
                if p[name] and not (name == "hand" and p[name] in HAND_NAMES):
                    resolve_under(p[name], self.roots, name)
        except PathRefused as exc:
            raise ParameterError(f"parameter {exc}") from None
        self.hand = load_hand_spec(p["hand"])
        self.policy = None
        if p["controller"] == "policy":
            from .train import load_policy

            self.policy = load_policy(p["policy_path"])
        self.series_info: dict[str, ContactTimeSeriesMsg] = {}
        self.run: _Run | None = None
        self.pending: ContactFrameMsg | None = None
        self.dropped = 0
        self.frames_done = 0
        self._sim_wall = time.monotonic()
        self._last_pub = 0.0
        self.create_subscription(ContactFrameMsg, convert.FRAMES_TOPIC, self._on_frame, QoSProfile(depth=100))
        self.create_subscription(ContactTimeSeriesMsg, convert.SERIES_TOPIC, self._on_series, convert.LATCHED_QOS)
        self.joint_pub = self.create_publisher(JointState, JOINT_STATES_TOPIC, 10)
        self.marker_pub = self.create_publisher(MarkerArray, MARKERS_TOPIC, 10)
        self.error_pub = self.create_publisher(TrackingErrorMsg, ERROR_TOPIC, QoSProfile(depth=100))
        self.create_timer(p["sim_period"], self._advance)
        self.get_logger().info(f"hand {p['hand']} with the {p['controller']} controller, waiting for "
                               f"{convert.FRAMES_TOPIC}")

    # --- inputs
    def _on_series(self, msg: ContactTimeSeriesMsg) -> None:
        self.series_info[msg.series_id] = msg
        if self.pending is not None and self._info_for(self.pending) is msg:
            frame, self.pending = self.pending, None
            self._on_frame(frame)

    def _info_for(self, frame: ContactFrameMsg) -> ContactTimeSeriesMsg | None:
        """The series message of a frame: by series id, else the latest one on the frame's mesh."""
        info = self.series_info.get(frame.series_id)
        if info is None:
            # A series recorded before series carried their id ('' in the message) is matched by mesh.
            same_mesh = [m for m in self.series_info.values() if m.mesh.content_hash == frame.mesh_hash]
            info = same_mesh[-1] if same_mesh else None
        return info

    def _on_frame(self, msg: ContactFrameMsg) -> None:
        if self.stopping:
            return
        run = self.run
        if run is None or msg.series_id != run.series.series_id:
            if not self._start_series(msg):
                return
            run = self.run
        elif int(msg.frame_index) == 0 and run.last_index > 0:
            self.get_logger().info(f"series {msg.series_id!r} starts over (looped)")
        elif int(msg.frame_index) <= run.last_index:
            self.dropped += 1
            self.get_logger().warning(f"series {msg.series_id!r}: frame {msg.frame_index} after frame "
                                      f"{run.last_index}: dropped (frames are followed in order)")
            return
        self._finish_frame()
        run.frame = msg
        run.frame_started = time.monotonic()
        run.last_index = int(msg.frame_index)
        single = series_from_frames(run.series.series_id, msg.mesh_hash, run.series.mesh_uri,
                                    run.series.frame_rate, run.series.labels, [msg])
        run.targets = run.scene.targets(single, 0)
        run.normals = run.scene.target_normals(single, 0)
        run.frame_series = single

    def _start_series(self, msg: ContactFrameMsg) -> bool:
        """Build the scene for the series of `msg`; False (frame kept pending or refused) if it cannot."""
        info = self._info_for(msg)
        if info is None:
            if self.pending is None:
                self.get_logger().info(f"series {msg.series_id!r}: waiting for its {convert.SERIES_TOPIC} message")
            self.pending = msg  # the latched series message normally arrives first; wait for it
            return False
        self._finish_frame()
        labels = list(info.labels)
        series = series_from_frames(msg.series_id, msg.mesh_hash or info.mesh.content_hash, info.mesh.uri,
                                    float(info.frame_rate), labels, [msg])
        old = self.run
        try:
            if old is not None and old.scene.mesh.content_hash == series.mesh_hash:
                mesh = old.scene.mesh
            else:
                mesh = self._mesh_for(series)
            unmapped = tuple(lab for lab in labels if lab not in self.hand.fingertips)
            if unmapped:
                self.get_logger().warning(f"series {msg.series_id!r}: hand {self.hand.name} does not map "
                                          f"{', '.join(unmapped)}; not following them")
            scene = build_scene(self.hand, series, mesh, ignore_labels=unmapped)
            check_reach(scene, series)
        except (SeriesError, SceneError, ReachError, OSError) as e:
            self.get_logger().error(f"series {msg.series_id!r}: cannot follow it: {e}")
            self.run = None
            return False
        period = 1.0 / info.frame_rate if info.frame_rate > 0 else 0.1
        _, per_ctrl = control_substeps(scene, period, 1.0 / self.params["control_rate"])
        controller = DlsTracker(scene) if self.policy is None else self.policy
        if self.policy is None:
            start_in_grasp(scene, series, controller)  # the tracker does not plan its way round the object
        self.run = _Run(scene, series, controller, per_ctrl)
        self.run.period = period
        self._sim_wall = time.monotonic()
        self.get_logger().info(f"following series {msg.series_id!r} ({len(labels)} labels, mesh "
                               f"{series.mesh_hash[:19]}) with hand {scene.hand.name}")
        return True

    def _mesh_for(self, series: RobotSeries):
        path = self.params["mesh_path"]
        if path:
            try:
                return load_series_mesh(series, path)
            except SeriesError as e:
                self.get_logger().warning(f"mesh_path {path!r}: {e}; trying the series' mesh URI")
        uri = series.mesh_uri[len("file://"):] if series.mesh_uri.startswith("file://") else series.mesh_uri
        try:  # the URI comes from a message anyone on the domain can publish
            resolve_under(uri, self.roots, f"series {series.series_id!r}: its mesh URI")
        except PathRefused as exc:
            raise SeriesError(str(exc)) from None
        return load_series_mesh(series)

    # --- simulation
    def _advance(self) -> None:
        """Advance the simulation to wall-clock time (bounded), control at control_rate."""
        run = self.run
        now = time.monotonic()
        if run is None or run.frame is None or self.stopping:
            self._sim_wall = now
            return
        sc = run.scene
        step_wall = run.per_ctrl * sc.dt
        steps = min(int((now - self._sim_wall) / step_wall), int(0.1 / step_wall) + 1)
        for _ in range(steps):
            self._control(run)
            mujoco.mj_step(sc.model, sc.data, nstep=run.per_ctrl)
        self._sim_wall = now if steps else self._sim_wall
        if now - run.frame_started > 2.0 * run.period:
            self._finish_frame()  # the series ended (or stalled): that frame is measured now
        if now - self._last_pub >= 1.0 / self.params["joint_state_rate"]:
            self._last_pub = now
            self._publish_state(run)

    def _control(self, run: _Run) -> None:
        if self.policy is None:
            run.controller.step(run.targets, run.normals)
            return
        from .env import observe

        labels = [lab for lab in run.series.labels if lab in run.scene.site]
        action, _ = self.policy.predict(observe(run.scene, labels, run.targets), deterministic=True)
        mid = (run.scene.ctrl_high + run.scene.ctrl_low) / 2
        half = (run.scene.ctrl_high - run.scene.ctrl_low) / 2
        run.scene.data.ctrl[:] = mid + half * np.clip(action, -1, 1)

    def _finish_frame(self) -> None:
        """Publish the tracking error of the frame being followed (called when the next one starts)."""
        run = self.run
        if run is None or run.frame is None:
            return
        sc = run.scene
        tips = sc.fingertips()
        touched = achieved_contacts(sc)
        msg = TrackingErrorMsg(series_id=run.series.series_id, frame_index=run.frame.frame_index,
                               hand=sc.hand.name)
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.header.frame_id = WORLD_FRAME
        single = run.frame_series
        for j, label in enumerate(single.labels):
            if label not in run.targets:
                continue
            msg.labels.append(label)
            msg.distance.append(float(np.linalg.norm(tips[label] - run.targets[label])))
            got = touched.get(label)
            msg.contact_iou.append(patch_iou(single.vertices[0][j], got.vertices if got else np.zeros(0, np.int64)))
        msg.reward = reward(tips, run.targets)
        self.error_pub.publish(msg)
        self.frames_done += 1
        run.frame = None

    def _publish_state(self, run: _Run) -> None:
        sc = run.scene
        m, d = sc.model, sc.data
        js = JointState()
        js.header.stamp = self.get_clock().now().to_msg()
        js.header.frame_id = WORLD_FRAME
        js.name = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, int(j)) or f"joint{j}" for j in sc.joints]
        js.position = [float(x) for x in d.qpos[sc.qpos_index]]
        js.velocity = [float(x) for x in d.qvel[sc.dof_index]]
        self.joint_pub.publish(js)
        markers = MarkerArray()
        for k, (label, p) in enumerate(sorted(sc.fingertips().items())):
            markers.markers.append(self._sphere("fingertips", k, p, label, 0.012, 0.6, js.header.stamp))
        for k, (label, p) in enumerate(sorted(run.targets.items())):
            markers.markers.append(self._sphere("targets", k, p, label, 0.008, 1.0, js.header.stamp))
        self.marker_pub.publish(markers)

    @staticmethod
    def _sphere(ns: str, idx: int, p: np.ndarray, label: str, size: float, alpha: float, stamp) -> Marker:
        mk = Marker(ns=ns, id=idx, type=Marker.SPHERE, action=Marker.ADD)
        mk.header.frame_id = WORLD_FRAME
        mk.header.stamp = stamp
        mk.pose.position.x, mk.pose.position.y, mk.pose.position.z = (float(x) for x in p)
        mk.pose.orientation.w = 1.0
        mk.scale.x = mk.scale.y = mk.scale.z = size
        r, g, b = convert.label_color(label)
        mk.color = ColorRGBA(r=float(r), g=float(g), b=float(b), a=alpha)
        mk.text = label
        return mk

    def begin_shutdown(self, reason: str) -> None:
        """Publish the error of the frame in progress, then stop as every node does."""
        try:
            self._finish_frame()
        except Exception:  # noqa: BLE001 - the context may already be going down
            pass
        if self.dropped:
            self.get_logger().info(f"{self.dropped} out-of-order frame(s) dropped")
        super().begin_shutdown(reason)


def main(args: list[str] | None = None) -> int:
    """Run hand_controller_node."""
    return run_node(HandControllerNode, NODE_NAME, args)


if __name__ == "__main__":
    raise SystemExit(main())
