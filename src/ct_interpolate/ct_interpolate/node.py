"""The `interpolator` node: Interpolate and GetContactFrame services, a ContactFrame stream, markers.

A thin layer over the ROS-free core (`ct_interpolate.core.interpolate`): it turns requests and
parameters into core calls, the core's results into ct_interfaces messages, and the core's errors
into `success=false` answers naming the input. Every request is checked before any work
(`check_interpolate_request`: paths under the data roots, `ct_interpolate.limits`), then runs on
the node's one core worker thread; at most `max_queued` requests wait for it, more are answered
"busy". The Interpolate callback is a coroutine that awaits its job's rclpy Future (completed by
the worker), so running and queued requests hold no executor thread: GetContactFrame, play/stop
and the stream (callback groups of their own) keep their latency while series are prepared.
See docs/ros-graph-interpolation.md ("Limits").
"""
from __future__ import annotations

import copy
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
from typing import Any

import numpy as np
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, qos_profile_services_default
from rclpy.task import Future
from std_srvs.srv import Trigger
from visualization_msgs.msg import MarkerArray

from ct_interfaces.msg import ContactFrame as ContactFrameMsg
from ct_interfaces.msg import ContactTimeSeries as ContactTimeSeriesMsg
from ct_interfaces.srv import GetContactFrame, Interpolate
from ct_interpolate import convert
from ct_interpolate.core import InterpolationError, InterpolationOptions, interpolate
from ct_interpolate.geodesics import PATH_METHODS
from ct_interpolate.limits import MAX_SERIES_ID_CHARS, LimitError, Limits, check_budget, check_fields, check_times
from ct_interpolate.patches import PatchError
from ct_interpolate.series_bag import SeriesBagError, write_series_bag
from ct_mesh.keyframe import KeyframeError, load_keyframe
from ct_mesh.mesh import MeshError, load_mesh
from ct_ros.params import Param, ParameterTable, in_range, not_empty, one_of
from ct_ros.paths import DATA_ROOTS, PathRefused, data_roots_param, resolve_under
from ct_ros.runtime import CtNode, run_node

NODE_NAME = "interpolator"
DEFAULT_SERIES_ID = "default"
# Requests the Interpolate service's reader keeps before it takes them (the default, 10, drops
# the oldest of a burst: 16 requests sent at once got 10 answers). Above any max_queued: a burst
# beyond the queue is answered "busy", not lost.
INTERPOLATE_REQUEST_DEPTH = 100


def _deeper(qos: QoSProfile, depth: int) -> QoSProfile:
    """`qos` with a history of `depth` (services: requests kept until the executor takes them)."""
    out = copy.copy(qos)
    out.depth = depth
    return out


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
    Param("series_bag_dir", "", "folder (under data_roots) where each prepared series is recorded as an MCAP bag; "
          "empty: do not record", read_only=True),
    Param("default_frame_rate", 10.0, "frames per second when a request's frame_rate is 0", in_range(0.01, 1000.0)),
    Param("path_method", "flip", "geodesic path method of the core: flip (edge-flip geodesics), dijkstra or "
          "euclidean", one_of(PATH_METHODS)),
    Param("publish_markers", True, "publish a visualization_msgs/MarkerArray of each streamed frame on "
          "contact_markers"),
    Param("max_series", 16, "prepared series kept for GetContactFrame; the oldest is dropped beyond this",
          in_range(1, 1000)),
    Param("mesh_path", "", "startup series: object mesh; empty: prepare nothing at start", read_only=True),
    Param("keyframe_paths", Parameter.Type.STRING_ARRAY, "startup series: annotated keyframe files (two or more)",
          read_only=True),
    Param("keyframe_times", Parameter.Type.DOUBLE_ARRAY, "startup series: keyframe times in seconds; unset: the "
          "times in the files", read_only=True),
    Param("series_id", DEFAULT_SERIES_ID, "startup series: its id", not_empty, read_only=True),
    data_roots_param(),
    Param("max_frames", Limits.max_frames, "an Interpolate giving more frames than this is refused",
          in_range(2, 10_000_000), read_only=True),
    Param("memory_budget_mb", Limits.memory_budget_bytes // 2**20, "an Interpolate whose series is estimated to "
          "take more memory than this (MiB; from frames, patch sizes and boundary points) is refused",
          in_range(1, 1 << 20), read_only=True),
    Param("max_queued", 8, "Interpolate requests that may wait while one runs; more are answered busy (a "
          "waiting request holds no executor thread, only its checked request)", in_range(0, 64),
          read_only=True),
    Param("max_meshes", 8, "meshes kept loaded (least recently used dropped beyond this)", in_range(1, 1000),
          read_only=True),
    Param("mesh_cache_mb", 512, "MiB of mesh arrays kept loaded (least recently used dropped beyond this)",
          in_range(1, 1 << 20), read_only=True),
]


@dataclass(frozen=True)
class RequestSettings:
    """What request checking needs of the node: its data roots, defaults and limits."""

    roots: tuple[str, ...]
    default_frame_rate: float
    path_method: str
    limits: Limits


@dataclass
class CheckedRequest:
    """An Interpolate request that passed every check that needs no file: resolved paths, options."""

    series_id: str
    mesh_path: Path
    keyframe_paths: list[Path]
    keyframe_times: list[float]
    options: InterpolationOptions


def check_interpolate_request(request: Interpolate.Request, settings: RequestSettings) -> CheckedRequest:
    """Check every field of an Interpolate request before any work; RequestError names the field."""
    try:
        series_id = request.series_id or DEFAULT_SERIES_ID
        if len(series_id) > MAX_SERIES_ID_CHARS:
            raise RequestError(f"series_id: {len(series_id)} characters, limit {MAX_SERIES_ID_CHARS}")
        if "/" in series_id or "\x00" in series_id:
            raise RequestError("series_id: must not contain '/' or NUL (it names the series bag)")
        limits = settings.limits
        check_fields(request.frame_rate, int(request.boundary_point_count), request.boundary_point_spacing,
                     len(request.keyframe_paths), len(request.events), limits)
        rate = float(request.frame_rate) or float(settings.default_frame_rate)
        events = []
        for i, ev in enumerate(request.events):
            try:
                events.append(convert.event_from_msg(ev))
            except ValueError as e:
                raise RequestError(f"events[{i}]: {e}") from e
        if not request.mesh_path:
            raise RequestError("mesh_path is empty: give the object mesh file (PLY/OBJ/STL)")
        mesh_path = resolve_under(request.mesh_path, settings.roots, "mesh_path")
        paths = list(request.keyframe_paths)
        if len(paths) < 2:
            raise RequestError(f"keyframe_paths: need two or more keyframes, got {len(paths)}")
        keyframe_paths = [resolve_under(p, settings.roots, f"keyframe_paths[{i}]") for i, p in enumerate(paths)]
        times = [float(t) for t in request.keyframe_times]
        if times and len(times) != len(paths):
            raise RequestError(f"keyframe_times: {len(times)} times for {len(paths)} keyframe_paths")
        check_times(times, rate, limits)
    except (LimitError, PathRefused) as e:
        raise RequestError(str(e)) from None
    options = InterpolationOptions(frame_rate=rate,
                                   boundary_point_count=int(request.boundary_point_count) or None,
                                   boundary_point_spacing=float(request.boundary_point_spacing) or None,
                                   path_method=settings.path_method, events=events)
    return CheckedRequest(series_id, mesh_path, keyframe_paths, times, options)


def frame_index_for(request: GetContactFrame.Request, times: np.ndarray, series_id: str) -> tuple[int, str]:
    """The frame a GetContactFrame request asks for (index, note); RequestError when out of range."""
    n = len(times)
    if request.by_index:
        index = int(request.frame_index)
        if index >= n:
            raise RequestError(f"frame_index {index} out of range: series '{series_id}' has {n} frames (0..{n - 1})")
        return index, ""
    t = float(request.time)
    if not math.isfinite(t):
        raise RequestError(f"time {t}: not a finite number of seconds")
    # Clamped first: far outside the series, times - t rounds to one value and argmin would say frame 0.
    clamped = min(max(t, float(times[0])), float(times[-1]))
    return int(np.argmin(np.abs(times - clamped))), f" (nearest to {t:g} s)"


class _Job:
    """One admitted Interpolate: the checked request, then its outcome in `future` (set once).

    The service callback awaits `future` (an rclpy Future: the executor resumes the coroutine once
    it is done), so a waiting request holds no executor thread. The future's result is the pair
    (prepared series and summary, None) or (None, error): an error stored as a result, because
    rclpy's Future prints exceptions nobody fetched (the startup series has no caller).
    """

    def __init__(self, checked: CheckedRequest | None, request: Interpolate.Request | None = None) -> None:
        self.checked = checked
        self.request = request
        self.future = Future()
        self._finish_lock = threading.Lock()

    def finish(self, result: tuple[PreparedSeries, str] | None = None, error: BaseException | None = None) -> bool:
        """Complete the job once (the worker's outcome or shutdown's interruption); False if already done."""
        with self._finish_lock:
            if self.future.done():
                return False
            self.future.set_result((result, error))
        return True


class _Interrupted(Exception):
    """The node stops: the running core call ends early."""


def mesh_bytes(mesh: Any) -> int:
    """Bytes of the numpy arrays a loaded mesh holds (its attributes and their dict values)."""
    total = 0
    for value in vars(mesh).values():
        items = value.values() if isinstance(value, dict) else (value,)
        total += sum(int(v.nbytes) for v in items if isinstance(v, np.ndarray))
    return total


def evict_lru(cache: OrderedDict, max_count: int, max_bytes: int) -> None:
    """Drop least recently used entries (value[2] = bytes) beyond `max_count` or `max_bytes`; keeps the newest."""
    while len(cache) > 1 and (len(cache) > max_count or sum(v[2] for v in cache.values()) > max_bytes):
        cache.popitem(last=False)


class InterpolatorNode(CtNode):
    """Serves interpolated contact series and streams their frames."""

    def __init__(self, **kwargs) -> None:
        super().__init__(NODE_NAME, **kwargs)
        self._params = ParameterTable(self, PARAMETERS)
        self._lock = threading.RLock()  # guards _series, _latest_id, _playback
        self._mesh_lock = threading.Lock()
        self._series: OrderedDict[str, PreparedSeries] = OrderedDict()
        self._latest_id: str | None = None
        # path -> (mtime ns, size, bytes, mesh), least recently used first
        self._mesh_cache: OrderedDict[str, tuple[int, int, int, object]] = OrderedDict()
        self._playback: dict | None = None
        self._timer = None
        # One core run at a time (two would only share 2 cores), on a worker thread of its own: a
        # request waiting for it holds no lock, and shutdown never waits for the core.
        self._jobs_lock = threading.Lock()
        self._jobs: list[_Job] = []  # admitted, not finished; [0] runs
        self._jobs_ready = threading.Condition(self._jobs_lock)
        self._worker = threading.Thread(target=self._work_loop, name="interpolate-core", daemon=True)

        self._work_group = ReentrantCallbackGroup()  # Interpolate: awaits the core worker (a coroutine)
        self._serve_group = ReentrantCallbackGroup()  # GetContactFrame: quick
        self._control_group = MutuallyExclusiveCallbackGroup()  # play/stop: quick, one at a time
        self._timer_group = MutuallyExclusiveCallbackGroup()  # the stream: one tick at a time

        self._frames_pub = self.create_publisher(ContactFrameMsg, convert.FRAMES_TOPIC, convert.FRAMES_QOS)
        self._markers_pub = self.create_publisher(MarkerArray, convert.MARKERS_TOPIC, convert.LATCHED_QOS)
        self._series_pub = self.create_publisher(ContactTimeSeriesMsg, convert.SERIES_TOPIC, convert.LATCHED_QOS)
        self._markers = convert.MarkerWorker(self._markers_pub, self.get_clock(), self.get_logger())
        self.create_service(Interpolate, "~/interpolate", self._on_interpolate, callback_group=self._work_group,
                            qos_profile=_deeper(qos_profile_services_default, INTERPOLATE_REQUEST_DEPTH))
        self.create_service(GetContactFrame, "~/get_contact_frame", self._on_get_contact_frame,
                            callback_group=self._serve_group)
        self.create_service(Trigger, "~/play", self._on_play, callback_group=self._control_group)
        self.create_service(Trigger, "~/stop", self._on_stop, callback_group=self._control_group)
        self._worker.start()

        if self._param("mesh_path"):
            request = Interpolate.Request()
            request.mesh_path = self._param("mesh_path")
            request.keyframe_paths = list(self._param("keyframe_paths", []) or [])
            request.keyframe_times = [float(t) for t in (self._param("keyframe_times", []) or [])]
            request.series_id = self._param("series_id") or DEFAULT_SERIES_ID
            self._admit(_Job(None, request), startup=True)  # prepared by the worker, off the constructor
        self.get_logger().info(
            f"ready: services {self.resolve_service_name('~/interpolate')}, "
            f"{self.resolve_service_name('~/get_contact_frame')}; frame_id '{self._param('frame_id')}'")

    # -- parameters --------------------------------------------------------------------------

    def _param(self, name: str, default=None):
        """A parameter's value; `default` for an array parameter left unset."""
        value = self._params[name]
        return default if value is None else value

    def request_settings(self) -> RequestSettings:
        """The data roots, defaults and limits requests are checked against."""
        limits = Limits(max_frames=int(self._param("max_frames")),
                        memory_budget_bytes=int(self._param("memory_budget_mb")) * 2**20)
        return RequestSettings(tuple(self._param(DATA_ROOTS)), float(self._param("default_frame_rate")),
                               self._param("path_method"), limits)

    # -- Interpolate -------------------------------------------------------------------------

    def _admit(self, job: _Job, startup: bool = False) -> str | None:
        """Queue a job for the core worker; the reason it is refused (busy, stopping), else None."""
        with self._jobs_lock:
            if self.stopping:
                return "the interpolator is shutting down"
            limit = 1 + int(self._param("max_queued"))
            if len(self._jobs) >= limit and not startup:
                return (f"busy: {len(self._jobs)} Interpolate requests running or queued (limit {limit}: one "
                        "running + parameter max_queued); try again later")
            self._jobs.append(job)
            self._jobs_ready.notify()
        return None

    def _work_loop(self) -> None:
        while True:
            with self._jobs_lock:
                while not self._jobs and not self.stopping:
                    self._jobs_ready.wait(0.5)
                if self.stopping:
                    self._interrupt_jobs()
                    return
                job = self._jobs[0]
            result, error = None, None
            try:
                if job.checked is None:  # the startup series: checked here, like any request
                    job.checked = check_interpolate_request(job.request, self.request_settings())
                result = self._prepare(job.checked)
            except BaseException as e:  # noqa: BLE001 - handed to the waiting request, which answers
                error = e
            with self._jobs_lock:
                if self._jobs and self._jobs[0] is job:
                    self._jobs.pop(0)
            job.finish(result, error)
            self._wake_executor()
            if job.request is not None:  # the startup series: nobody waits for its answer
                self._log_startup(job)

    def _interrupt_jobs(self) -> None:
        """Answer every admitted job as interrupted (the caller holds _jobs_lock)."""
        for job in self._jobs:
            job.finish(error=RequestError("interrupted: the interpolator is shutting down"))
        self._jobs.clear()
        self._wake_executor()

    def _wake_executor(self) -> None:
        # rclpy 7.1 resumes a coroutine whose future is done only when its executor wakes up:
        # without this the answer would wait for the next event or the spin timeout.
        executor = self.executor
        if executor is not None:
            try:
                executor.wake()
            except Exception:  # noqa: BLE001 - the executor is already gone: nobody to answer
                pass

    def _log_startup(self, job: _Job) -> None:
        result, error = job.future.result()
        if error is not None:
            self.get_logger().error(f"startup series '{job.request.series_id}' failed: {error}")
        else:
            self.get_logger().info(f"startup {result[1]}")

    def begin_shutdown(self, reason: str) -> None:
        """Stop taking Interpolates; running and queued ones are answered as interrupted, the core stops."""
        super().begin_shutdown(reason)
        with self._jobs_lock:
            self._interrupt_jobs()
            self._jobs_ready.notify_all()

    async def _on_interpolate(self, request: Interpolate.Request, response: Interpolate.Response):
        started = time.perf_counter()
        series_id = request.series_id or DEFAULT_SERIES_ID
        try:
            job = _Job(check_interpolate_request(request, self.request_settings()))
            refused = self._admit(job)
            if refused:
                raise RequestError(refused)
            result, error = await job.future  # no executor thread held while queued or running
            if error is not None:
                raise error
            prepared, summary = result
        except RequestError as e:
            response.success, response.message = False, str(e)
            self.get_logger().error(f"Interpolate '{series_id[:MAX_SERIES_ID_CHARS]}' refused: {e}")
            return response
        except Exception as e:  # a core bug must not take the node down: answer and keep serving
            response.success = False
            response.message = f"internal error while interpolating series '{series_id}': {type(e).__name__}: {e}"
            self.get_logger().error(response.message + "\n" + "".join(traceback.format_exception(e)))
            return response
        response.success = True
        response.message = summary
        response.series = prepared.msg
        response.series_bag = str(prepared.bag_path or "")
        self.get_logger().info(f"Interpolate '{series_id}': {summary} (service {time.perf_counter() - started:.2f} s)")
        return response

    def _core_progress(self, done: int, total: int) -> None:
        if self.stopping:  # the core calls this between tracks: the cheapest place to stop it
            raise _Interrupted("interrupted: the interpolator is shutting down")

    def _prepare(self, checked: CheckedRequest) -> tuple[PreparedSeries, str]:
        """Load, check the budget, interpolate, convert, store, record and (autostart) play a series."""
        series_id = checked.series_id
        options = checked.options
        settings = self.request_settings()
        keyframes = self._load_keyframes(checked, settings.limits)
        mesh_path = checked.mesh_path
        mesh = self._load_mesh(mesh_path)
        frames = int(round((keyframes[-1].time - keyframes[0].time) * options.frame_rate)) + 1
        try:
            check_budget(mesh.vertices, [k.labels for k in keyframes], [k.names for k in keyframes], frames,
                         int(options.boundary_point_count or 0), float(options.boundary_point_spacing or 0.0),
                         settings.limits)
        except LimitError as e:
            raise RequestError(str(e)) from None
        t0 = time.perf_counter()
        try:
            result = interpolate(mesh, keyframes, options, progress=self._core_progress)
        except _Interrupted as e:
            raise RequestError(str(e)) from None
        except (InterpolationError, PatchError, KeyframeError, MeshError) as e:
            # The core names keyframes by index: say which file each index is.
            legend = ", ".join(f"{i} = '{p}'" for i, p in enumerate(checked.keyframe_paths))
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
                bag_root = resolve_under(bag_dir, settings.roots, "parameter series_bag_dir")
                prepared.bag_path = write_series_bag(msg, bag_root, series_id)
                bag_note = f"; recorded to {prepared.bag_path}"
            except (SeriesBagError, PathRefused) as e:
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

    def _load_mesh(self, path: Path):
        """The mesh at `path`, from the LRU cache when the file is unchanged (path + mtime + size)."""
        if not path.is_file():
            raise RequestError(f"mesh_path '{path}': no such file")
        try:
            st = path.stat()
        except OSError as e:
            raise RequestError(f"mesh_path '{path}': cannot read it ({e.strerror})") from None
        key = str(path)
        with self._mesh_lock:
            hit = self._mesh_cache.get(key)
            if hit is not None and hit[0] == st.st_mtime_ns and hit[1] == st.st_size:
                self._mesh_cache.move_to_end(key)
                return hit[3]
        try:
            mesh = load_mesh(path)
        except MeshError as e:  # the readers quote no file content (line/column at most)
            raise RequestError(f"mesh_path '{path}': {e}") from None
        except (ValueError, OSError) as e:
            raise RequestError(f"mesh_path '{path}': unreadable mesh ({type(e).__name__})") from None
        with self._mesh_lock:
            self._mesh_cache.pop(key, None)
            self._mesh_cache[key] = (st.st_mtime_ns, st.st_size, mesh_bytes(mesh), mesh)
            evict_lru(self._mesh_cache, int(self._param("max_meshes")), int(self._param("mesh_cache_mb")) * 2**20)
        return mesh

    @staticmethod
    def _load_keyframes(checked: CheckedRequest, limits: Limits) -> list:
        keyframes = []
        times = checked.keyframe_times
        for i, p in enumerate(checked.keyframe_paths):
            if not p.is_file():
                raise RequestError(f"keyframe_paths[{i}] '{p}': no such file")
            try:
                kf = load_keyframe(p)
            except KeyframeError as e:  # the reader quotes no file content
                raise RequestError(f"keyframe_paths[{i}] '{p}': unreadable keyframe: {e}") from None
            except (ValueError, OSError) as e:
                raise RequestError(f"keyframe_paths[{i}] '{p}': unreadable keyframe ({type(e).__name__})") from None
            if times:
                kf = dataclasses.replace(kf, time=float(times[i]))
            keyframes.append(kf)
        if not times:  # the files' own times: the same limits as times in the request
            try:
                check_times([k.time for k in keyframes], checked.options.frame_rate, limits,
                            "keyframe times (from the files)", lambda i: f"keyframe_paths[{i}] time")
            except LimitError as e:
                raise RequestError(str(e)) from None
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
            response.frame_count = prepared.frame_count
            index, note = frame_index_for(request, prepared.times, prepared.series_id)
        except RequestError as e:
            response.success, response.message = False, str(e)
            self.get_logger().warning(f"GetContactFrame refused: {e}")
            return response
        response.frame = self._stamped(prepared.msg.frames[index])
        response.success = True
        response.message = (f"series '{prepared.series_id}' frame {index} of {prepared.frame_count} at "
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
