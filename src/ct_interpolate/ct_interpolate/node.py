"""The `interpolator` node: Interpolate and GetContactFrame services, a ContactFrame stream, markers.

A thin layer over the ROS-free core (`ct_interpolate.core.interpolate`): it turns requests and
parameters into core calls, the core's results into ct_interfaces messages, and the core's errors
into `success=false` answers naming the input. The core can take seconds, so services run on a
MultiThreadedExecutor in reentrant callback groups: GetContactFrame and the stream keep going
while a series is prepared. See docs/ros-graph-interpolation.md.
"""
from __future__ import annotations

import dataclasses
import math
import os
import sys
import threading
import time
import traceback
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import rclpy
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
from rclpy.exceptions import ParameterException, ParameterUninitializedException
from rclpy.parameter import Parameter
from std_srvs.srv import Trigger
from visualization_msgs.msg import MarkerArray

from ct_interfaces.msg import ContactFrame as ContactFrameMsg
from ct_interfaces.msg import ContactTimeSeries as ContactTimeSeriesMsg
from ct_interfaces.srv import GetContactFrame, Interpolate

from ct_interpolate import convert
from ct_interpolate.core import InterpolationError, InterpolationOptions, interpolate
from ct_interpolate.geodesics import PATH_METHODS
from ct_interpolate.patches import PatchError
from ct_interpolate.series_bag import SeriesBagError, write_series_bag
from ct_mesh.keyframe import KeyframeError, load_keyframe
from ct_mesh.mesh import MeshError, load_mesh
from ct_ros.params import Param, ParameterTable, in_range, not_empty, one_of
from ct_ros.runtime import CtNode, run_node

NODE_NAME = "interpolator"
DEFAULT_SERIES_ID = "default"


class RequestError(ValueError):
    """A request the node refuses; the message names the input and what is wrong with it."""


@dataclass
class PreparedSeries:
    """A series ready to serve: its message (all frames), frame times, mesh and bag."""

    series_id: str
    msg: ContactTimeSeriesMsg
    times: np.ndarray
    mesh: object
    bag_path: Path | None = None

    @property
    def frame_count(self) -> int:
        """Number of frames."""
        return len(self.msg.frames)


PARAMETERS = [
    Param("frame_id", "object", "TF frame of the object: header.frame_id of frames, series and markers", not_empty),
    Param("publish_rate_scale", 1.0, "playback speed of contact_frames: 1.0 = real time, 2.0 = twice as fast "
          "(read at play start)", in_range(0.01, 100.0)),
    Param("loop", False, "true: play the series on contact_frames over and over; false: play it once"),
    Param("autostart", True, "start playing a series on contact_frames as soon as Interpolate prepared it"),
    Param("series_bag_dir", "", "folder where each prepared series is recorded as an MCAP bag; empty: do not record"),
    Param("default_frame_rate", 10.0, "frames per second when a request's frame_rate is 0", in_range(0.01, 1000.0)),
    Param("path_method", "flip", "geodesic path method of the core: flip (edge-flip geodesics), dijkstra or "
          "euclidean", one_of(PATH_METHODS)),
    Param("publish_markers", True, "publish a visualization_msgs/MarkerArray of each streamed frame on "
          "contact_markers"),
    Param("max_series", 16, "prepared series kept for GetContactFrame; the oldest is dropped beyond this",
          in_range(1, 1000)),
    Param("mesh_path", "", "startup series: object mesh; empty: prepare nothing at start"),
    Param("keyframe_paths", Parameter.Type.STRING_ARRAY, "startup series: annotated keyframe files (two or more)"),
    Param("keyframe_times", Parameter.Type.DOUBLE_ARRAY, "startup series: keyframe times in seconds; unset: the "
          "times in the files"),
    Param("series_id", DEFAULT_SERIES_ID, "startup series: its id", not_empty),
]


class InterpolatorNode(CtNode):
    """Serves interpolated contact series and streams their frames."""

    def __init__(self, **kwargs) -> None:
        super().__init__(NODE_NAME, **kwargs)
        self._params = ParameterTable(self, PARAMETERS)
        self._lock = threading.RLock()  # guards _series, _latest_id, _playback
        self._core_lock = threading.Lock()  # one core run at a time: two would only share 2 cores
        self._mesh_lock = threading.Lock()
        self._series: OrderedDict[str, PreparedSeries] = OrderedDict()
        self._latest_id: str | None = None
        self._mesh_cache: dict[str, tuple[int, int, object]] = {}
        self._playback: dict | None = None
        self._timer = None

        self._work_group = ReentrantCallbackGroup()  # Interpolate: long-running
        self._serve_group = ReentrantCallbackGroup()  # GetContactFrame, play/stop: quick
        self._timer_group = MutuallyExclusiveCallbackGroup()  # the stream: one tick at a time

        self._frames_pub = self.create_publisher(ContactFrameMsg, convert.FRAMES_TOPIC, convert.FRAMES_QOS)
        self._markers_pub = self.create_publisher(MarkerArray, convert.MARKERS_TOPIC, convert.LATCHED_QOS)
        self._series_pub = self.create_publisher(ContactTimeSeriesMsg, convert.SERIES_TOPIC, convert.LATCHED_QOS)
        self._markers = convert.MarkerWorker(self._markers_pub, self.get_clock(), self.get_logger())
        self.create_service(Interpolate, "~/interpolate", self._on_interpolate, callback_group=self._work_group)
        self.create_service(GetContactFrame, "~/get_contact_frame", self._on_get_contact_frame,
                            callback_group=self._serve_group)
        self.create_service(Trigger, "~/play", self._on_play, callback_group=self._serve_group)
        self.create_service(Trigger, "~/stop", self._on_stop, callback_group=self._serve_group)

        self._startup_timer = None
        self._startup_done = threading.Event()
        if self._param("mesh_path"):
            # Prepare the startup series off the constructor, in the work group, once.
            self._startup_timer = self.create_timer(0.0, self._prepare_startup_series,
                                                    callback_group=self._work_group)
        self.get_logger().info(
            f"ready: services {self.resolve_service_name('~/interpolate')}, "
            f"{self.resolve_service_name('~/get_contact_frame')}; frame_id '{self._param('frame_id')}'")

    # -- parameters --------------------------------------------------------------------------

    def _param(self, name: str, default=None):
        """A parameter's value; `default` for an array parameter left unset."""
        value = self._params[name]
        return default if value is None else value

    # -- Interpolate -------------------------------------------------------------------------

    def _on_interpolate(self, request: Interpolate.Request, response: Interpolate.Response):
        started = time.perf_counter()
        series_id = request.series_id or DEFAULT_SERIES_ID
        try:
            prepared, summary = self._prepare(request)
        except RequestError as e:
            response.success, response.message = False, str(e)
            self.get_logger().error(f"Interpolate '{series_id}' refused: {e}")
            return response
        except Exception as e:  # a core bug must not take the node down: answer and keep serving
            response.success = False
            response.message = f"internal error while interpolating series '{series_id}': {type(e).__name__}: {e}"
            self.get_logger().error(response.message + "\n" + traceback.format_exc())
            return response
        response.success = True
        response.message = summary
        response.series = prepared.msg
        response.series_bag = str(prepared.bag_path or "")
        self.get_logger().info(f"Interpolate '{series_id}': {summary} (service {time.perf_counter() - started:.2f} s)")
        return response

    def _prepare_startup_series(self) -> None:
        with self._lock:  # the zero-period timer may fire again in another thread before cancel
            if self._startup_done.is_set():
                return
            self._startup_done.set()
            self._startup_timer.cancel()
        request = Interpolate.Request()
        request.mesh_path = self._param("mesh_path")
        request.keyframe_paths = list(self._param("keyframe_paths", []) or [])
        request.keyframe_times = [float(t) for t in (self._param("keyframe_times", []) or [])]
        request.series_id = self._param("series_id") or DEFAULT_SERIES_ID
        try:
            _, summary = self._prepare(request)
            self.get_logger().info(f"startup {summary}")
        except Exception as e:
            self.get_logger().error(f"startup series '{request.series_id}' failed: {e}")

    def _prepare(self, request: Interpolate.Request) -> tuple[PreparedSeries, str]:
        """Validate, interpolate, convert, store, record and (autostart) play a series."""
        series_id = request.series_id or DEFAULT_SERIES_ID
        options = self._options(request)
        mesh_path = self._check_mesh_path(request.mesh_path)
        keyframes = self._load_keyframes(request)
        mesh = self._load_mesh(mesh_path)
        with self._core_lock:
            t0 = time.perf_counter()
            try:
                result = interpolate(mesh, keyframes, options)
            except (InterpolationError, PatchError, KeyframeError, MeshError) as e:
                # The core names keyframes by index: say which file each index is.
                legend = ", ".join(f"{i} = '{p}'" for i, p in enumerate(request.keyframe_paths))
                raise RequestError(f"cannot interpolate series '{series_id}': {e} "
                                   f"[keyframes: {legend}; mesh_path '{mesh_path}']") from e
            t1 = time.perf_counter()
            frame_id = self._param("frame_id")
            msg = convert.series_to_msg(result, frame_id=frame_id, mesh_uri=str(mesh_path),
                                        stamp=self.get_clock().now().to_msg(), series_id=series_id)
            t2 = time.perf_counter()
        stages = ", ".join(f"{k} {v:.3f}" for k, v in getattr(result, "stage_timings", {}).items())
        self.get_logger().info(f"series '{series_id}': core stages (s): {stages}")
        for note in getattr(result, "notes", []):  # every frame is built by now: frame notes too
            self.get_logger().warning(f"series '{series_id}': {note}")
        if not msg.frames:
            raise RequestError(f"series '{series_id}': the interpolation produced zero frames")
        times = np.array([convert.duration_to_seconds(f.time_from_start) for f in msg.frames])
        prepared = PreparedSeries(series_id=series_id, msg=msg, times=times, mesh=mesh)
        bag_note = ""
        bag_dir = self._param("series_bag_dir")
        if bag_dir:
            try:
                prepared.bag_path = write_series_bag(msg, bag_dir, series_id)
                bag_note = f"; recorded to {prepared.bag_path}"
            except SeriesBagError as e:
                # The series itself is fine and served; say loudly that it was not recorded.
                bag_note = f"; WARNING: not recorded: {e}"
                self.get_logger().error(f"series '{series_id}' not recorded: {e}")
        self._store(prepared)
        self._series_pub.publish(msg)
        if self._param("autostart"):
            self._start_playback(prepared)
        elif self._param("publish_markers"):
            self._publish_markers(prepared, 0)
        summary = (f"series '{series_id}': {len(msg.frames)} frames at {msg.frame_rate:g} fps over "
                   f"{times[-1] - times[0]:g} s from {len(keyframes)} keyframes, labels {list(msg.labels)}; "
                   f"interpolate {t1 - t0:.2f} s, frames to messages {t2 - t1:.2f} s" + bag_note)
        return prepared, summary

    def _options(self, request: Interpolate.Request) -> InterpolationOptions:
        rate = request.frame_rate
        if not math.isfinite(rate) or rate < 0.0:
            raise RequestError(f"frame_rate {rate}: must be a positive number of frames per second (0: default)")
        if rate == 0.0:
            rate = float(self._param("default_frame_rate"))
        spacing = request.boundary_point_spacing
        if not math.isfinite(spacing) or spacing < 0.0:
            raise RequestError(f"boundary_point_spacing {spacing}: must be a positive distance in metres (0: auto)")
        events = []
        for i, ev in enumerate(request.events):
            try:
                events.append(convert.event_from_msg(ev))
            except ValueError as e:
                raise RequestError(f"events[{i}]: {e}") from e
        return InterpolationOptions(
            frame_rate=rate,
            boundary_point_count=int(request.boundary_point_count) or None,
            boundary_point_spacing=spacing or None,
            path_method=self._param("path_method"),
            events=events)

    @staticmethod
    def _check_mesh_path(mesh_path: str) -> Path:
        if not mesh_path:
            raise RequestError("mesh_path is empty: give the object mesh file (PLY/OBJ/STL)")
        path = Path(mesh_path).expanduser()
        if not path.is_file():
            raise RequestError(f"mesh_path '{mesh_path}': no such file")
        return path.resolve()

    def _load_mesh(self, path: Path):
        """The mesh at `path`, from the cache when the file is unchanged (path + mtime + size)."""
        try:
            st = path.stat()
        except OSError as e:
            raise RequestError(f"mesh_path '{path}': cannot read it ({e})") from e
        key = str(path)
        with self._mesh_lock:
            hit = self._mesh_cache.get(key)
            if hit is not None and hit[0] == st.st_mtime_ns and hit[1] == st.st_size:
                return hit[2]
        try:
            mesh = load_mesh(path)
        except (MeshError, ValueError, OSError) as e:
            raise RequestError(f"mesh_path '{path}': {e}") from e
        with self._mesh_lock:
            self._mesh_cache[key] = (st.st_mtime_ns, st.st_size, mesh)
        return mesh

    @staticmethod
    def _load_keyframes(request: Interpolate.Request) -> list:
        paths = list(request.keyframe_paths)
        if len(paths) < 2:
            raise RequestError(f"keyframe_paths: need two or more keyframes, got {len(paths)}")
        times = list(request.keyframe_times)
        if times and len(times) != len(paths):
            raise RequestError(f"keyframe_times: {len(times)} times for {len(paths)} keyframe_paths")
        bad = [t for t in times if not math.isfinite(t)]
        if bad:
            raise RequestError(f"keyframe_times {times}: {bad[0]} is not a finite number of seconds")
        keyframes = []
        for i, p in enumerate(paths):
            if not p or not Path(p).expanduser().is_file():
                raise RequestError(f"keyframe_paths[{i}] '{p}': no such file")
            try:
                kf = load_keyframe(Path(p).expanduser())
            except (KeyframeError, ValueError, OSError) as e:
                raise RequestError(f"keyframe_paths[{i}] '{p}': unreadable keyframe: {e}") from e
            if times:
                kf = dataclasses.replace(kf, time=float(times[i]))
            if kf.time < 0.0:  # time_from_start is a non-negative Duration
                source = "keyframe_times" if times else "its file's time"
                raise RequestError(f"keyframe_paths[{i}] '{p}': time {kf.time:g} s ({source}) is negative; "
                                   "times are seconds from the start of the manipulation")
            keyframes.append(kf)
        return keyframes

    def _store(self, prepared: PreparedSeries) -> None:
        with self._lock:
            self._series.pop(prepared.series_id, None)
            self._series[prepared.series_id] = prepared
            self._latest_id = prepared.series_id
            while len(self._series) > int(self._param("max_series")):
                oldest = next(iter(self._series))
                if self._playback and self._playback["series"].series_id == oldest:
                    self._stop_playback()
                del self._series[oldest]

    def _lookup(self, series_id: str) -> PreparedSeries:
        with self._lock:
            if not self._series:
                raise RequestError("no series prepared yet: call the interpolate service first")
            key = series_id or self._latest_id
            if key not in self._series:
                raise RequestError(f"series_id '{series_id}': unknown; prepared series: {list(self._series)}")
            return self._series[key]

    # -- GetContactFrame ---------------------------------------------------------------------

    def _on_get_contact_frame(self, request: GetContactFrame.Request, response: GetContactFrame.Response):
        try:
            prepared = self._lookup(request.series_id)
            n = prepared.frame_count
            response.frame_count = n
            if request.by_index:
                index = int(request.frame_index)
                if index >= n:
                    raise RequestError(f"frame_index {index} out of range: series '{prepared.series_id}' has "
                                       f"{n} frames (0..{n - 1})")
                note = ""
            else:
                t = float(request.time)
                if not math.isfinite(t):
                    raise RequestError(f"time {t}: not a finite number of seconds")
                index = int(np.argmin(np.abs(prepared.times - t)))
                note = f" (nearest to {t:g} s)"
        except RequestError as e:
            response.success, response.message = False, str(e)
            self.get_logger().warning(f"GetContactFrame refused: {e}")
            return response
        response.frame = self._stamped(prepared.msg.frames[index])
        response.success = True
        response.message = (f"series '{prepared.series_id}' frame {index} of {n} at "
                            f"{prepared.times[index]:g} s{note}")
        return response

    def _stamped(self, frame: ContactFrameMsg) -> ContactFrameMsg:
        """A copy of a stored frame stamped now (patches shared, not copied)."""
        out = ContactFrameMsg(series_id=frame.series_id, frame_index=frame.frame_index,
                              time_from_start=frame.time_from_start,
                              mesh_hash=frame.mesh_hash, patches=frame.patches)
        out.header.frame_id = frame.header.frame_id
        out.header.stamp = self.get_clock().now().to_msg()
        return out

    # -- streaming ---------------------------------------------------------------------------

    def _on_play(self, request: Trigger.Request, response: Trigger.Response):
        try:
            prepared = self._lookup("")
        except RequestError as e:
            response.success, response.message = False, str(e)
            return response
        self._start_playback(prepared)
        response.success = True
        response.message = f"playing series '{prepared.series_id}' ({prepared.frame_count} frames)"
        return response

    def _on_stop(self, request: Trigger.Request, response: Trigger.Response):
        with self._lock:
            playing = self._playback is not None
            self._stop_playback()
        response.success = True
        response.message = "stopped" if playing else "nothing was playing"
        return response

    def _start_playback(self, prepared: PreparedSeries) -> None:
        scale = float(self._param("publish_rate_scale"))
        period = 1.0 / (prepared.msg.frame_rate * scale)
        with self._lock:
            self._stop_playback()
            self._playback = {"series": prepared, "index": 0}
            self._timer = self.create_timer(period, self._on_tick, callback_group=self._timer_group)
        self._on_tick()  # frame 0 now, not one period later

    def _stop_playback(self) -> None:
        with self._lock:
            if self._timer is not None:
                self._timer.cancel()
                self.destroy_timer(self._timer)
                self._timer = None
            self._playback = None

    def _on_tick(self) -> None:
        with self._lock:
            play = self._playback
            if play is None:
                return
            prepared, index = play["series"], play["index"]
            if index >= prepared.frame_count:
                if not self._param("loop"):
                    self._stop_playback()
                    return
                index = 0
            play["index"] = index + 1
        try:
            self._frames_pub.publish(self._stamped(prepared.msg.frames[index]))
            if self._param("publish_markers"):
                self._publish_markers(prepared, index)
        except Exception as e:  # publishing during shutdown, or a bad frame: log, keep the node
            self.get_logger().error(f"publishing frame {index} of '{prepared.series_id}' failed: {e}")

    def _publish_markers(self, prepared: PreparedSeries, index: int) -> None:
        # Built on the marker thread: a slow build must not delay the frame stream.
        frame = prepared.msg.frames[index]
        self._markers.submit(frame, prepared.mesh, frame.header.frame_id)  # the series' frame, as its frames

    def destroy_node(self) -> None:
        """Stop the stream and the marker thread, then destroy the node."""
        with self._lock:
            self._stop_playback()
        self._markers.stop()
        super().destroy_node()


def main(args: list[str] | None = None) -> int:
    """Run the interpolator node until Ctrl-C or shutdown (exit codes: ct_ros.runtime; 2: bad parameters)."""
    # Four threads keep GetContactFrame and the stream served during a long Interpolate.
    return run_node(InterpolatorNode, NODE_NAME, args, threads=max(4, os.cpu_count() or 1))


if __name__ == "__main__":
    sys.exit(main())
