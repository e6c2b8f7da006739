"""ROS-free RGB-D camera interface and its backends (RealSense D415, RealSense recording, simulated rig).

Every backend delivers `Frame`s: an RGB colour image and a depth image aligned to it (same pixel
grid and intrinsics), depth as uint16 millimetres (0 = no depth). The node (`camera_node`) only
converts these to messages.
"""
from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np

#: Metres per depth unit that every backend delivers (millimetres).
DEPTH_SCALE_M = 0.001
#: Seconds a playback waits for frames still in the pipeline after its file reader stopped.
_END_GRACE = 0.3

#: librealsense distortion model names -> ROS CameraInfo distortion_model (as realsense-ros maps them).
_ROS_DISTORTION = {
    "none": "plumb_bob",
    "brown_conrady": "plumb_bob",
    "modified_brown_conrady": "plumb_bob",
    "inverse_brown_conrady": "plumb_bob",
    "kannala_brandt4": "equidistant",
    "ftheta": "equidistant",
}


class CameraError(RuntimeError):
    """A camera could not be opened or stopped delivering frames; the message says why."""


class CameraTimeout(CameraError):
    """No frame arrived within the timeout."""


class EndOfRecording(CameraError):
    """A playback backend has delivered every frame of its recording."""


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics of the colour camera (depth is aligned to it); pixels, OpenCV convention."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    distortion_model: str = "none"  # librealsense name: none, brown_conrady, inverse_brown_conrady, ...
    distortion_coeffs: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0)
    depth_scale: float = DEPTH_SCALE_M  # metres per depth unit

    def __post_init__(self) -> None:
        if self.width <= 0 or self.height <= 0:
            raise ValueError(f"intrinsics: image size must be positive, got {self.width}x{self.height}")
        if self.fx <= 0 or self.fy <= 0:
            raise ValueError(f"intrinsics: focal lengths must be positive, got fx={self.fx} fy={self.fy}")
        if self.distortion_model not in _ROS_DISTORTION:
            raise ValueError(f"intrinsics: unknown distortion model {self.distortion_model!r}; "
                             f"known: {sorted(_ROS_DISTORTION)}")
        object.__setattr__(self, "distortion_coeffs", tuple(float(c) for c in self.distortion_coeffs))

    @property
    def K(self) -> np.ndarray:
        """The 3x3 camera matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def ros_distortion_model(self) -> str:
        """The CameraInfo distortion_model name for this model ("plumb_bob" or "equidistant")."""
        return _ROS_DISTORTION[self.distortion_model]

    def resized(self, width: int, height: int) -> Intrinsics:
        """The same camera sampled at another resolution (focal lengths and centre scale with it)."""
        sx, sy = width / self.width, height / self.height
        # Pixel centres sit at integer coordinates: scale the continuous image plane, not the indices.
        return Intrinsics(width, height, self.fx * sx, self.fy * sy, (self.cx + 0.5) * sx - 0.5,
                          (self.cy + 0.5) * sy - 0.5, self.distortion_model, self.distortion_coeffs,
                          self.depth_scale)


@dataclass
class Frame:
    """One colour + aligned depth pair from a camera."""

    color: np.ndarray  # (H, W, 3) uint8 RGB
    depth: np.ndarray  # (H, W) uint16 millimetres aligned to colour, 0 = invalid
    timestamp: float  # seconds (camera clock)
    frame_number: int
    metadata: dict[str, Any] = field(default_factory=dict)  # backend extras, e.g. the sim's angle

    def __post_init__(self) -> None:
        if self.color.ndim != 3 or self.color.shape[2] != 3 or self.color.dtype != np.uint8:
            raise ValueError(f"frame colour must be (H, W, 3) uint8, got {self.color.shape} {self.color.dtype}")
        if self.depth.shape != self.color.shape[:2] or self.depth.dtype != np.uint16:
            raise ValueError(f"frame depth must be {self.color.shape[:2]} uint16, got {self.depth.shape} "
                             f"{self.depth.dtype}")


class CameraBackend(Protocol):
    """What the camera node needs from a camera."""

    def start(self) -> None:
        """Open the device and start streaming; raises CameraError."""

    def intrinsics(self) -> Intrinsics:
        """Intrinsics of the colour stream (valid after start)."""

    def wait_for_frame(self, timeout: float = 1.0) -> Frame:
        """The next frame; timeout in seconds; raises CameraTimeout / EndOfRecording / CameraError."""

    def stop(self) -> None:
        """Stop streaming and release the device (safe to call twice)."""


def deproject(depth: np.ndarray, intrinsics: Intrinsics, stride: int = 1,
              dtype: type = np.float64) -> tuple[np.ndarray, np.ndarray]:
    """Camera-frame points (N,3) metres of the valid depth pixels, and their (N,2) (row, col) indices."""
    d = depth[::stride, ::stride]
    flat = np.flatnonzero(d)
    rows, cols = np.divmod(flat, d.shape[1])
    rows *= stride
    cols *= stride
    # Per-column / per-row ray slopes: two small tables instead of per-pixel arithmetic.
    a = ((np.arange(depth.shape[1]) - intrinsics.cx) / intrinsics.fx).astype(dtype)
    b = ((np.arange(depth.shape[0]) - intrinsics.cy) / intrinsics.fy).astype(dtype)
    points = np.empty((len(flat), 3), dtype=dtype)
    points[:, 2] = d.ravel()[flat]
    points[:, 2] *= dtype(intrinsics.depth_scale)
    np.multiply(a[cols], points[:, 2], out=points[:, 0])
    np.multiply(b[rows], points[:, 2], out=points[:, 1])
    return points, np.stack([rows, cols], axis=1)


# --------------------------------------------------------------------------------------------------
# librealsense backends


def _rs():
    """pyrealsense2, imported late so the ROS-free core imports without it."""
    try:
        import pyrealsense2 as rs
    except ImportError as exc:  # pragma: no cover - the venv has it
        raise CameraError(f"pyrealsense2 is not importable: {exc}") from exc
    return rs


VISUAL_PRESETS = ("custom", "default", "hand", "high_accuracy", "high_density", "medium_density",
                  "remove_ir_pattern", "edge_enhancement")


def _intrinsics_from_rs(intr: Any, depth_scale: float = DEPTH_SCALE_M) -> Intrinsics:
    """Intrinsics from a pyrealsense2.intrinsics."""
    return Intrinsics(intr.width, intr.height, intr.fx, intr.fy, intr.ppx, intr.ppy, intr.model.name,
                      tuple(intr.coeffs), depth_scale)


def _same_pixel_grid(depth_profile: Any, color_profile: Any) -> bool:
    """True if depth is already in the colour camera's pixel grid (same intrinsics, identity extrinsics).

    rs.align resamples with pixel footprints, which is not the identity even then; skipping it keeps
    recordings of already-aligned depth bit-exact.
    """
    di = depth_profile.as_video_stream_profile().get_intrinsics()
    ci = color_profile.as_video_stream_profile().get_intrinsics()
    same = (di.width, di.height, di.fx, di.fy, di.ppx, di.ppy) == (ci.width, ci.height, ci.fx, ci.fy, ci.ppx, ci.ppy)
    if not same:
        return False
    try:
        ext = depth_profile.get_extrinsics_to(color_profile)
    except RuntimeError:
        return False
    return np.allclose(np.reshape(ext.rotation, (3, 3)), np.eye(3)) and np.allclose(ext.translation, 0.0)


#: librealsense colour formats the backends deliver as RGB, with bytes per pixel (yuyv: after librealsense decodes it).
COLOR_FORMATS = {"rgb8": 3, "bgr8": 3, "rgba8": 4, "bgra8": 4, "yuyv": 2}


def _frame_bytes(frame: Any) -> np.ndarray:
    """The (H, stride) uint8 view of an rs video frame's buffer (no copy)."""
    raw = np.frombuffer(memoryview(frame.get_data()).cast("B"), dtype=np.uint8)
    return raw.reshape(frame.get_height(), frame.get_stride_in_bytes())


def color_to_rgb(rows: np.ndarray, fmt: str, width: int, height: int, source: str = "colour") -> np.ndarray:
    """(H, W, 3) uint8 RGB (a copy) from a colour image's (H, >= W * bpp) uint8 rows in rgb8/bgr8/rgba8/bgra8."""
    if fmt not in COLOR_FORMATS or fmt == "yuyv":
        raise CameraError(f"{source}: colour stream format {fmt} is not supported here; one of "
                          f"{[f for f in COLOR_FORMATS if f != 'yuyv']} (yuyv is decoded by librealsense first)")
    bpp = COLOR_FORMATS[fmt]
    if rows.shape[0] != height or rows.shape[1] < width * bpp:
        raise CameraError(f"{source}: {fmt} image {width}x{height} needs {height} rows of {width * bpp} bytes, "
                          f"got {rows.shape}")
    pixels = rows[:, : width * bpp].reshape(height, width, bpp)
    if fmt in ("bgr8", "bgra8"):
        return np.ascontiguousarray(pixels[:, :, 2::-1])
    return np.ascontiguousarray(pixels[:, :, :3])


class _PipelineBackend:
    """Shared librealsense pipeline code: start, align depth to colour, convert framesets to Frames."""

    def __init__(self) -> None:
        self._pipeline = None
        self._align = None
        self._intrinsics: Intrinsics | None = None
        self._depth_to_mm = 1.0
        self._playback = None
        self._yuyv_decoder: Any = None  # rs.yuy_decoder, made on the first yuyv frame
        self._resumer: threading.Thread | None = None  # playback: resumes the paused file reader
        self.device_info: dict[str, str] = {}
        self.warnings: list[str] = []  # settings the device could not take (the node logs them)

    def _configure(self, rs: Any, config: Any) -> None:
        raise NotImplementedError

    def _configure_device(self, rs: Any, device: Any) -> None:
        """Hook for device options, before streaming starts (append to self.warnings what was skipped)."""

    def start(self) -> None:
        """Open the device and start the pipeline; raises CameraError."""
        if self._pipeline is not None:
            return
        rs = _rs()
        pipeline = rs.pipeline()
        config = rs.config()
        self._configure(rs, config)
        try:
            resolved = config.resolve(rs.pipeline_wrapper(pipeline))
        except RuntimeError as exc:
            raise CameraError(f"{self._describe()}: cannot configure streams: {exc}") from exc
        device = resolved.get_device()
        if device.is_playback():
            # Before start, or real-time playback races ahead and drops the first frames. Paused too:
            # the file reader starts with the first sensor the pipeline starts and drops what belongs
            # to a sensor not started yet (measured: depth 1-3 of 4 lost in 4 of 25 plays; 0 of 90 paused).
            device.as_playback().set_real_time(False)
            device.as_playback().pause()
        self._configure_device(rs, device)
        try:
            profile = pipeline.start(config)
        except RuntimeError as exc:
            raise CameraError(f"{self._describe()}: cannot start streaming: {exc}") from exc
        device = profile.get_device()
        self._playback = device.as_playback() if device.is_playback() else None
        if self._playback is not None:
            # resume() returns only once librealsense's reader thread is idle, and that thread waits for
            # us to take frames (non-real-time playback never drops one): seen blocking 10 s (its flush
            # timeout) in 3 of 10 starts. So resume on a helper thread while this one consumes.
            self._resumer = threading.Thread(target=self._playback.resume, name="playback-resume", daemon=True)
            self._resumer.start()
        for key in ("name", "serial_number", "firmware_version", "product_line"):
            try:
                self.device_info[key] = device.get_info(getattr(rs.camera_info, key))
            except RuntimeError:
                pass
        try:
            color = profile.get_stream(rs.stream.color)
            depth = profile.get_stream(rs.stream.depth)
            scale = device.first_depth_sensor().get_depth_scale()
        except RuntimeError as exc:
            pipeline.stop()
            raise CameraError(f"{self._describe()}: needs a colour and a depth stream: {exc}") from exc
        ratio = scale / DEPTH_SCALE_M
        # The option is a float32: 0.001 reads back as 0.0010000000475, which is millimetres still.
        self._depth_to_mm = 1.0 if abs(ratio - 1.0) < 1e-6 else ratio
        self._align = None if _same_pixel_grid(depth, color) else rs.align(rs.stream.color)
        self._intrinsics = _intrinsics_from_rs(color.as_video_stream_profile().get_intrinsics())
        self._pipeline = pipeline

    def intrinsics(self) -> Intrinsics:
        """Factory intrinsics of the colour stream."""
        if self._intrinsics is None:
            raise CameraError(f"{self._describe()}: not started")
        return self._intrinsics

    def wait_for_frame(self, timeout: float = 1.0) -> Frame:
        """The next colour + aligned depth frame."""
        if self._pipeline is None:
            raise CameraError(f"{self._describe()}: not started")
        rs = _rs()
        color_frame, depth_frame = self._next_pair(rs, timeout)
        return self._to_frame(color_frame, depth_frame)

    def _next_pair(self, rs: Any, timeout: float) -> tuple[Any, Any]:
        """The next (colour, depth aligned to colour) rs frames of the live pipeline's syncer."""
        frames = self._next_frameset(rs, timeout)
        if self._align is not None:
            frames = self._align.process(frames)
        color_frame = frames.get_color_frame()
        depth_frame = frames.get_depth_frame()
        if not color_frame or not depth_frame:
            raise CameraError(f"{self._describe()}: frameset without colour or depth")
        return color_frame, depth_frame

    def _to_frame(self, color_frame: Any, depth_frame: Any) -> Frame:
        """Copy an rs colour + aligned depth pair out of librealsense's buffers into a Frame (RGB, mm)."""
        color_frame, depth_frame = color_frame.as_video_frame(), depth_frame.as_video_frame()
        color_format = color_frame.get_profile().format().name
        if color_format not in COLOR_FORMATS:
            raise CameraError(f"{self._describe()}: colour stream format {color_format} is not supported; "
                              f"one of {list(COLOR_FORMATS)}")
        if color_format == "yuyv":
            # librealsense's own YUY2 -> rgb8 (what a live rgb8 stream of the YUY2 colour sensor gets).
            if self._yuyv_decoder is None:
                self._yuyv_decoder = _rs().yuy_decoder()
            color_frame = self._yuyv_decoder.process(color_frame).as_video_frame()
            color_format = color_frame.get_profile().format().name
        color = color_to_rgb(_frame_bytes(color_frame), color_format, color_frame.get_width(),
                             color_frame.get_height(), self._describe())
        depth_format = depth_frame.get_profile().format().name
        if depth_format != "z16":
            raise CameraError(f"{self._describe()}: depth stream format {depth_format} is not supported (only z16)")
        depth = np.asanyarray(depth_frame.get_data())
        if self._depth_to_mm == 1.0:
            depth = np.array(depth, dtype=np.uint16, copy=True)
        else:
            depth = np.clip(np.rint(depth * self._depth_to_mm), 0, 65535).astype(np.uint16)
        return Frame(color, depth, color_frame.get_timestamp() / 1000.0, int(color_frame.get_frame_number()))

    def _next_frameset(self, rs: Any, timeout: float) -> Any:
        """Wait for a frameset; a playback whose reader has stopped ends after a short grace period."""
        if self._playback is None:
            try:
                return self._pipeline.wait_for_frames(max(1, int(timeout * 1000)))
            except RuntimeError as exc:
                raise CameraTimeout(f"{self._describe()}: no frame within {timeout:.2f} s ({exc})") from exc
        # The file reader stops at the end of the file while its last frames may still be in the
        # pipeline: end only when it has been stopped and nothing came for _END_GRACE seconds.
        deadline = time.monotonic() + timeout
        stopped_since = None
        while True:
            ok, frames = self._pipeline.try_wait_for_frames(100)
            if ok:
                return frames
            now = time.monotonic()
            if self._playback.current_status() == rs.playback_status.stopped:
                stopped_since = stopped_since or now
                if now - stopped_since >= _END_GRACE:
                    raise EndOfRecording(f"{self._describe()}: end of recording")
            if now >= deadline:
                raise CameraTimeout(f"{self._describe()}: no frame within {timeout:.2f} s")

    def stop(self) -> None:
        """Stop the pipeline (idempotent)."""
        if self._pipeline is not None:
            try:
                self._pipeline.stop()
            except RuntimeError:
                pass
        if self._resumer is not None:
            # After the pipeline stopped: a resume still waiting for a consumer then returns too.
            self._resumer.join(timeout=15.0)  # librealsense's own flush gives up after 10 s
            self._resumer = None
        self._pipeline = None
        self._playback = None
        self._align = None

    def _describe(self) -> str:
        return type(self).__name__


class RealSenseBackend(_PipelineBackend):
    """A live RealSense (D415) through a pyrealsense2 pipeline: colour rgb8 + depth z16, aligned."""

    def __init__(self, serial_number: str = "", width: int = 1280, height: int = 720, fps: int = 30,
                 visual_preset: str = "high_accuracy", emitter_enabled: bool = True,
                 context: Any = None) -> None:
        super().__init__()
        if visual_preset and visual_preset not in VISUAL_PRESETS:
            raise CameraError(f"unknown visual_preset {visual_preset!r}; one of {list(VISUAL_PRESETS)}")
        self.serial_number = str(serial_number or "")
        self.width, self.height, self.fps = int(width), int(height), int(fps)
        self.visual_preset = visual_preset
        self.emitter_enabled = bool(emitter_enabled)
        self._context = context  # a pyrealsense2.context (tests may pass a stand-in)

    def _describe(self) -> str:
        return f"RealSense {self.serial_number}" if self.serial_number else "RealSense"

    def connected_serials(self) -> list[str]:
        """Serial numbers of the connected RealSense devices."""
        rs = _rs()
        ctx = self._context if self._context is not None else rs.context()
        return [dev.get_info(rs.camera_info.serial_number) for dev in ctx.query_devices()]

    def _configure(self, rs: Any, config: Any) -> None:
        serials = self.connected_serials()
        if not serials:
            raise CameraError("no RealSense connected")
        if self.serial_number and self.serial_number not in serials:
            raise CameraError(f"serial {self.serial_number} not found; connected: {serials}")
        config.enable_device(self.serial_number or serials[0])
        config.enable_stream(rs.stream.color, self.width, self.height, rs.format.rgb8, self.fps)
        config.enable_stream(rs.stream.depth, self.width, self.height, rs.format.z16, self.fps)

    def _configure_device(self, rs: Any, device: Any) -> None:
        try:
            sensor = device.first_depth_sensor()
        except RuntimeError as exc:
            raise CameraError(f"{self._describe()}: has no depth sensor: {exc}") from exc
        name = device.get_info(rs.camera_info.name) if device.supports(rs.camera_info.name) else "device"
        settings = [(rs.option.emitter_enabled, 1.0 if self.emitter_enabled else 0.0, "emitter_enabled")]
        if self.visual_preset:
            # Before the emitter: a preset sets the emitter too.
            preset = float(int(getattr(rs.rs400_visual_preset, self.visual_preset)))
            settings.insert(0, (rs.option.visual_preset, preset, f"visual_preset {self.visual_preset}"))
        for option, value, what in settings:
            if not sensor.supports(option):
                self.warnings.append(f"{name} has no {what} option; ignored")
                continue
            try:
                sensor.set_option(option, value)
            except RuntimeError as exc:
                raise CameraError(f"{self._describe()}: cannot set {what}: {exc}") from exc
        if sensor.supports(rs.option.depth_units):
            try:  # deliver millimetres without rescaling where the device allows it
                sensor.set_option(rs.option.depth_units, DEPTH_SCALE_M)
            except RuntimeError:
                pass  # the depth scale read after start converts to millimetres instead


@dataclass
class _StreamFrame:
    """One colour or depth frame as the playback's pairing sees it (payload: the kept rs frame)."""

    number: int
    timestamp_ms: float
    payload: Any


class RecordingPairer:
    """Pairs colour and depth frames that arrive any number of times each (librealsense's syncer repeats them).

    A frame is identified by (stream, frame number, timestamp): repeats are ignored. A colour frame
    pairs with the depth frame nearest in timestamp within `tolerance_ms` (equal frame numbers win a
    tie), so pairing does not depend on the first frame number nor on both streams sharing one
    counter. Frames arrive in recorded order, so a frame older than the other stream's newest by more
    than the tolerance can no longer pair: it is counted as dropped, never paired with a neighbour.
    """

    STREAMS = ("color", "depth")

    def __init__(self, tolerance_ms: float) -> None:
        if not tolerance_ms > 0:
            raise ValueError(f"pairing tolerance must be positive milliseconds, got {tolerance_ms}")
        self.tolerance_ms = float(tolerance_ms)
        self.ready: deque[tuple[Any, Any]] = deque()  # (colour payload, depth payload), in recorded order
        self.pairs = 0
        self.unpaired: dict[str, list[int]] = {s: [] for s in self.STREAMS}  # frame numbers left without a partner
        self.gaps: dict[str, int] = {s: 0 for s in self.STREAMS}  # frame numbers missing from a stream's count
        self._seen: dict[str, set[tuple[int, float]]] = {s: set() for s in self.STREAMS}
        self._pending: dict[str, list[_StreamFrame]] = {s: [] for s in self.STREAMS}
        self._last_number: dict[str, int | None] = {s: None for s in self.STREAMS}

    def is_new(self, stream: str, number: int, timestamp_ms: float) -> bool:
        """True if this frame of `stream` ("color" or "depth") has not been offered before."""
        if stream not in self.STREAMS:
            raise ValueError(f"stream must be one of {self.STREAMS}, got {stream!r}")
        return (int(number), float(timestamp_ms)) not in self._seen[stream]

    def add(self, stream: str, number: int, timestamp_ms: float, payload: Any) -> bool:
        """Offer a frame of `stream` ("color" or "depth"); False if it was seen before (a repeat)."""
        if not self.is_new(stream, number, timestamp_ms):
            return False
        key = (int(number), float(timestamp_ms))
        self._seen[stream].add(key)
        last = self._last_number[stream]
        if last is not None and number > last + 1:
            self.gaps[stream] += number - last - 1
        self._last_number[stream] = number if last is None else max(last, number)
        frame = _StreamFrame(int(number), float(timestamp_ms), payload)
        other = "depth" if stream == "color" else "color"
        candidates = [f for f in self._pending[other] if abs(f.timestamp_ms - frame.timestamp_ms) <= self.tolerance_ms]
        if candidates:
            match = min(candidates, key=lambda f: (abs(f.timestamp_ms - frame.timestamp_ms), f.number != frame.number))
            self._pending[other].remove(match)
            self.ready.append((frame.payload, match.payload) if stream == "color" else (match.payload, frame.payload))
            self.pairs += 1
        else:
            self._pending[stream].append(frame)
        stale = [f for f in self._pending[other] if f.timestamp_ms < frame.timestamp_ms - self.tolerance_ms]
        for f in stale:
            self._pending[other].remove(f)
            self.unpaired[other].append(f.number)
        return True

    def finish(self) -> None:
        """The recording ended: what is still waiting for a partner is dropped."""
        for stream in self.STREAMS:
            self.unpaired[stream].extend(f.number for f in self._pending[stream])
            self._pending[stream].clear()

    def report(self) -> str:
        """What was paired and what was dropped, for logs."""
        parts = [f"{self.pairs} colour+depth pairs"]
        for stream, name in (("color", "colour"), ("depth", "depth")):
            if self.unpaired[stream]:
                numbers = self.unpaired[stream]
                shown = ", ".join(map(str, numbers[:10])) + (", ..." if len(numbers) > 10 else "")
                parts.append(f"{len(numbers)} {name} frame(s) without a partner dropped (frame numbers {shown})")
            if self.gaps[stream]:
                parts.append(f"{self.gaps[stream]} {name} frame number(s) missing from the recording")
        return "; ".join(parts)


class PlaybackBackend(_PipelineBackend):
    """A RealSense recording (.db3 from librealsense 2.58+, .bag from older) played through a pipeline.

    Delivers every recorded colour + depth pair once, then raises EndOfRecording (its message says how
    many pairs were delivered and which frames were dropped for lack of a partner). librealsense's
    syncer hands out each frame in several framesets and mixes neighbours (colour k with depth k+1), so
    frames are taken out of the framesets one by one and paired by RecordingPairer; other streams
    (infrared) are not played. librealsense reads the file as fast as the consumer asks (its own
    real-time mode drops frames a slow consumer misses); with `real_time` frames are additionally held
    back to the recorded frame spacing, still never dropped.
    """

    def __init__(self, path: str | Path, real_time: bool = False, clock: Callable[[], float] = time.monotonic) -> None:
        super().__init__()
        self.path = Path(path)
        self.real_time = bool(real_time)
        self._clock = clock
        self._origin: tuple[float, float] | None = None  # (recording time, clock time) of the first frame
        self.pairer: RecordingPairer | None = None  # after start: what was paired and dropped so far
        self._ended = False
        self._composer: Any = None  # (processing block, its queue, partner slot): a colour+depth frameset for rs.align

    def start(self) -> None:
        """Open the recording and start playing it from its first frame."""
        if self._pipeline is not None:
            return
        super().start()
        profile = self._pipeline.get_active_profile()
        rs = _rs()
        fps = min(profile.get_stream(s).fps() for s in (rs.stream.color, rs.stream.depth))
        # Half a frame period: the nearest depth of a colour frame, never its neighbour's.
        self.pairer = RecordingPairer(500.0 / fps if fps > 0 else 1.0)
        self._ended = False

    def wait_for_frame(self, timeout: float = 1.0) -> Frame:
        """The next recorded frame (held back to recorded timing when real_time)."""
        frame = super().wait_for_frame(timeout)
        if self.real_time:
            now = self._clock()
            if self._origin is None or frame.timestamp < self._origin[0]:
                self._origin = (frame.timestamp, now)
            delay = (frame.timestamp - self._origin[0]) - (now - self._origin[1])
            if delay > 0:
                time.sleep(min(delay, 10.0))
        return frame

    def _next_pair(self, rs: Any, timeout: float) -> tuple[Any, Any]:
        """The next recorded pair, each frame once, depth aligned to colour."""
        pairer = self.pairer
        deadline = time.monotonic() + timeout
        while not pairer.ready:
            if self._ended:
                raise EndOfRecording(f"{self._describe()}: end of recording ({pairer.report()})")
            try:
                frames = self._next_frameset(rs, max(0.0, deadline - time.monotonic()))
            except EndOfRecording:
                self._ended = True
                pairer.finish()
                continue
            for f in frames:
                kind = f.get_profile().stream_type()
                stream = "color" if kind == rs.stream.color else "depth" if kind == rs.stream.depth else None
                if stream is not None and pairer.is_new(stream, f.get_frame_number(), f.get_timestamp()):
                    f.keep()  # held past its frameset until its partner arrives
                    pairer.add(stream, int(f.get_frame_number()), float(f.get_timestamp()), f)
        color, depth = pairer.ready.popleft()
        if self._align is None:
            return color, depth
        frames = self._align.process(self._compose(rs, color, depth))
        return frames.get_color_frame(), frames.get_depth_frame()

    def _compose(self, rs: Any, color: Any, depth: Any) -> Any:
        """A frameset of exactly this colour and depth frame (what rs.align takes)."""
        if self._composer is None:
            slot: list[Any] = [None]
            block = rs.processing_block(lambda f, source: source.frame_ready(
                source.allocate_composite_frame([slot[0], f])))
            queue = rs.frame_queue(1)
            block.start(queue)
            self._composer = (block, queue, slot)
        block, queue, slot = self._composer
        slot[0] = color
        block.invoke(depth)
        slot[0] = None
        return queue.wait_for_frame(1000).as_frameset()

    def stop(self) -> None:
        """Stop playing and release the recording (idempotent)."""
        self._composer = None
        super().stop()

    def _describe(self) -> str:
        return f"playback {self.path}"

    def _configure(self, rs: Any, config: Any) -> None:
        if not self.path.is_file():
            raise CameraError(f"playback file {self.path} does not exist")
        config.enable_device_from_file(str(self.path), repeat_playback=False)
        # Only colour and depth, in whatever format they were recorded: other streams are not played.
        config.enable_stream(rs.stream.color)
        config.enable_stream(rs.stream.depth)


class SimBackend:
    """Frames rendered by a simulated rig (ct_capture.sim_rig.SimRig) at the angle `angle_source()` gives.

    `angle_source` returns the turntable angle in radians. Frames are paced to `fps` (rendering
    slower than that simply lowers the rate). Frame.timestamp is `clock()` when the angle was
    sampled (seconds), so a node can pass its ROS clock and stamp frames with it.
    """

    def __init__(self, rig: Any, angle_source: Callable[[], float], fps: float = 30.0,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.rig = rig
        self.angle_source = angle_source
        self.fps = float(fps)
        self._clock = clock
        self._started = False
        self._count = 0
        self._next_time = 0.0
        self._t0 = 0.0

    def start(self) -> None:
        """Start the simulated stream."""
        self._started = True
        self._t0 = self._next_time = self._clock()

    def intrinsics(self) -> Intrinsics:
        """The rig camera's intrinsics."""
        return self.rig.intrinsics

    def wait_for_frame(self, timeout: float = 1.0) -> Frame:
        """Render the next frame at the current turntable angle."""
        if not self._started:
            raise CameraError("sim camera: not started")
        delay = self._next_time - self._clock()
        if delay > timeout:
            time.sleep(timeout)
            raise CameraTimeout(f"sim camera: no frame within {timeout:.2f} s")
        if delay > 0:
            time.sleep(delay)
        now = self._clock()
        # Catch up without bursting when rendering is slower than the frame period.
        self._next_time = max(self._next_time + 1.0 / self.fps, now)
        angle = float(self.angle_source())
        frame = self.rig.render(angle, self._count, time_s=now - self._t0)
        # The image shows the world when the angle was sampled, not when rendering finished.
        frame.timestamp = now
        self._count += 1
        return frame

    def stop(self) -> None:
        """Stop the simulated stream."""
        self._started = False


# --------------------------------------------------------------------------------------------------
# Writing RealSense recordings (from any frames, e.g. the simulated rig's)


def write_realsense_recording(path: str | Path, frames: Sequence[Frame], intrinsics: Intrinsics,
                              fps: int = 30, depth_intrinsics: Intrinsics | None = None,
                              color_from_depth: np.ndarray | None = None) -> Path:
    """Record frames into a librealsense recording file (2.59 writes .db3) via a software_device.

    By default depth is stored as already aligned to colour (same intrinsics, identity extrinsics),
    so PlaybackBackend returns it bit-exactly. With `depth_intrinsics` (and `color_from_depth`, a 4x4
    rigid transform in metres) Frame.depth is the depth camera's own image, which playback then aligns
    to colour like a live D415's. Refuses to overwrite an existing file.
    """
    rs = _rs()
    path = Path(path)
    if path.exists():
        raise CameraError(f"recording {path} already exists; not overwriting it")
    if not frames:
        raise CameraError(f"recording {path}: no frames to write")
    depth_intrinsics = depth_intrinsics or intrinsics
    for f in frames:
        for name, img, intr in (("colour", f.color, intrinsics), ("depth", f.depth, depth_intrinsics)):
            if img.shape[:2] != (intr.height, intr.width):
                raise CameraError(f"recording {path}: frame {f.frame_number} {name} is {img.shape[1]}x{img.shape[0]}, "
                                  f"its intrinsics say {intr.width}x{intr.height}")
    transform = np.eye(4) if color_from_depth is None else np.asarray(color_from_depth, dtype=np.float64)
    if transform.shape != (4, 4) or not np.allclose(transform[:3, :3] @ transform[:3, :3].T, np.eye(3), atol=1e-6):
        raise CameraError(f"recording {path}: color_from_depth must be a 4x4 rigid transform")
    path.parent.mkdir(parents=True, exist_ok=True)
    _write_with_software_device(rs, path, frames, intrinsics, depth_intrinsics, transform, fps)
    import gc

    gc.collect()  # the recorder finalises the file when its last reference is gone
    if not path.exists():
        raise CameraError(f"recording {path}: librealsense wrote no file")
    return path


def _rs_intrinsics(rs: Any, intrinsics: Intrinsics) -> Any:
    intr = rs.intrinsics()
    intr.width, intr.height = intrinsics.width, intrinsics.height
    intr.fx, intr.fy, intr.ppx, intr.ppy = intrinsics.fx, intrinsics.fy, intrinsics.cx, intrinsics.cy
    intr.model = getattr(rs.distortion, intrinsics.distortion_model)
    intr.coeffs = list(intrinsics.distortion_coeffs) + [0.0] * (5 - len(intrinsics.distortion_coeffs))
    return intr


def _write_with_software_device(rs: Any, path: Path, frames: Sequence[Frame], intrinsics: Intrinsics,
                                depth_intrinsics: Intrinsics, color_from_depth: np.ndarray, fps: int) -> None:
    """Push frames through a software_device wrapped in a recorder; every rs object dies on return."""
    device = rs.software_device()
    device.register_info(rs.camera_info.name, "ct_capture software device (simulated D415)")
    device.register_info(rs.camera_info.serial_number, "sim")
    depth_sensor = device.add_sensor("Depth")
    color_sensor = device.add_sensor("Color")
    streams = []
    for uid, (stype, fmt, bpp, intr) in enumerate(((rs.stream.depth, rs.format.z16, 2, depth_intrinsics),
                                                   (rs.stream.color, rs.format.rgb8, 3, intrinsics))):
        vs = rs.video_stream()
        vs.type, vs.index, vs.uid = stype, 0, uid
        vs.width, vs.height, vs.fps, vs.bpp, vs.fmt = intr.width, intr.height, fps, bpp, fmt
        vs.intrinsics = _rs_intrinsics(rs, intr)
        streams.append(vs)
    depth_profile = depth_sensor.add_video_stream(streams[0])
    color_profile = color_sensor.add_video_stream(streams[1])
    depth_sensor.add_read_only_option(rs.option.depth_units, DEPTH_SCALE_M)
    extrinsics = rs.extrinsics()  # the default has a zero rotation matrix, not the identity
    extrinsics.rotation = [float(v) for v in color_from_depth[:3, :3].ravel(order="F")]  # column-major
    extrinsics.translation = [float(v) for v in color_from_depth[:3, 3]]
    depth_profile.register_extrinsics_to(color_profile, extrinsics)
    device.create_matcher(rs.matchers.default)
    recorder = rs.recorder(str(path), device)
    queue = rs.frame_queue(2 * len(frames) + 2)
    depth_sensor.open(depth_profile)
    color_sensor.open(color_profile)
    depth_sensor.start(queue)
    color_sensor.start(queue)
    for f in frames:
        stamp_ms = f.timestamp * 1000.0
        for sensor, profile, pixels, bpp in ((depth_sensor, depth_profile, f.depth, 2),
                                             (color_sensor, color_profile, f.color, 3)):
            sf = rs.software_video_frame()
            sf.pixels = np.ascontiguousarray(pixels)
            sf.bpp, sf.stride = bpp, pixels.shape[1] * bpp
            sf.timestamp, sf.frame_number = stamp_ms, int(f.frame_number)
            sf.domain = rs.timestamp_domain.hardware_clock
            sf.profile = profile.as_video_stream_profile()
            if bpp == 2:
                sf.depth_units = DEPTH_SCALE_M
            sensor.on_video_frame(sf)
    # Drain what the sensors delivered so the recorder has seen every frame.
    deadline = time.monotonic() + 5.0
    seen = 0
    while seen < 2 * len(frames) and time.monotonic() < deadline:
        got = queue.poll_for_frame()
        if got:
            seen += 1
        else:
            time.sleep(0.005)
    depth_sensor.stop()
    color_sensor.stop()
    depth_sensor.close()
    color_sensor.close()
    del recorder, queue, depth_profile, color_profile, depth_sensor, color_sensor, device
