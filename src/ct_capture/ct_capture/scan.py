"""The Scan action's ROS-free core: the view plan, bag folder naming, colour/depth pairing and the scan itself.

`run_scan()` is the whole scan sequence (preflight, then per view: rotate, settle, capture, record;
then the bag's metadata and close) with every status decision and timing. The ROS side
(`ct_capture.scan_node`) only supplies a `ScanRig`: the turntable goal, the camera's frames and
the waits that honour cancel and shutdown. Tests drive it in one process with plain fakes.
"""
from __future__ import annotations

import math
import re
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from ct_capture import bag_metadata
from ct_capture.bag import ScanBagError
from ct_capture.bag_metadata import ScanEndRecord, ScanPlanRecord, ViewTiming
from ct_capture.topics import COLOR_TOPIC

TWO_PI = 2.0 * math.pi
_SAFE_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]*$")
# The bag folder <trial>_<keyframe>_<UTC time> must fit a file name (255 bytes): 100 + 1 + 100 + 1 + 15.
MAX_NAME_CHARS = 100
MAX_SETTLE_TIME = 60.0  # seconds: a turntable rests in well under a second; more is a typo


class ScanError(ValueError):
    """A scan request that cannot be carried out; the message names the input and the problem."""


def view_angles(view_count: int, start_angle: float = 0.0) -> np.ndarray:
    """Turntable targets (radians, in [0, 2 pi)) of `view_count` equal views starting at `start_angle`."""
    if view_count < 1:
        raise ScanError(f"view_count must be at least 1, got {view_count}")
    return np.mod(start_angle + TWO_PI * np.arange(view_count) / view_count, TWO_PI)


def angle_error(measured: float, target: float) -> float:
    """Signed difference measured - target (radians) wrapped to [-pi, pi)."""
    return (measured - target + math.pi) % TWO_PI - math.pi


@dataclass(frozen=True)
class ScanPlan:
    """What one Scan goal will do; angles in radians, times in seconds."""

    trial_id: str
    keyframe_name: str
    view_count: int
    frames_per_view: int
    settle_time: float
    start_angle: float = 0.0

    @property
    def targets(self) -> np.ndarray:
        """Turntable angle of each view (radians)."""
        return view_angles(self.view_count, self.start_angle)


def make_plan(trial_id: str, keyframe_name: str, view_count: int, frames_per_view: int, settle_time: float,
              start_angle: float = 0.0) -> ScanPlan:
    """A validated ScanPlan (names safe as a folder name, at most MAX_NAME_CHARS; counts and settle_time bounded)."""
    for what, value in (("trial_id", trial_id), ("keyframe_name", keyframe_name)):
        if len(value or "") > MAX_NAME_CHARS:
            raise ScanError(f"{what}: {len(value)} characters, limit {MAX_NAME_CHARS} (it names the bag folder)")
        if not _SAFE_NAME.match(value or ""):
            raise ScanError(f"{what} {value!r} must be non-empty letters, digits, '.', '_' or '-' (it names the "
                            "bag folder)")
    if view_count < 1 or view_count > 3600:
        raise ScanError(f"view_count must be 1..3600, got {view_count}")
    if frames_per_view < 1 or frames_per_view > 1000:
        raise ScanError(f"frames_per_view must be 1..1000, got {frames_per_view}")
    if not math.isfinite(settle_time) or not 0 <= settle_time <= MAX_SETTLE_TIME:
        raise ScanError(f"settle_time must be 0..{MAX_SETTLE_TIME:g} seconds, got {settle_time}")
    if not math.isfinite(start_angle):
        raise ScanError(f"start_angle must be finite radians, got {start_angle}")
    return ScanPlan(trial_id, keyframe_name, int(view_count), int(frames_per_view), float(settle_time),
                    float(start_angle))


def bag_folder(output_dir: str | Path, trial_id: str, keyframe_name: str, when: datetime | None = None) -> Path:
    """`<output_dir>/<trial_id>_<keyframe_name>_<UTC YYYYmmddTHHMMSS>` (the ROS graph contract)."""
    when = (when or datetime.now(UTC)).astimezone(UTC)
    return Path(output_dir).expanduser() / f"{trial_id}_{keyframe_name}_{when:%Y%m%dT%H%M%S}"


@dataclass
class FramePair:
    """A colour and a depth message whose header stamps match; payloads are opaque to the core."""

    stamp_ns: int
    color: Any
    depth: Any


@dataclass
class FramePairer:
    """Collects `needed` colour/depth pairs with matching stamps, none stamped before `not_before_ns`.

    Unmatched messages wait (a few of each) for their partner: the camera publishes colour and
    aligned depth with the same stamp, in either order. A camera that stamps frames when it publishes
    them rather than when it exposed them can deliver, just after `not_before_ns`, a frame exposed
    before it: `discard` drops that many complete pairs first.
    """

    needed: int
    not_before_ns: int
    tolerance_ns: int = 5_000_000
    keep: int = 8
    discard: int = 0  # complete pairs to throw away first (frames possibly exposed before not_before_ns)
    discarded: int = 0
    pairs: list[FramePair] = field(default_factory=list)
    colors_seen: int = 0
    depths_seen: int = 0
    _colors: dict[int, Any] = field(default_factory=dict)
    _depths: dict[int, Any] = field(default_factory=dict)

    @property
    def done(self) -> bool:
        """True once `needed` pairs are collected."""
        return len(self.pairs) >= self.needed

    def offer(self, kind: str, stamp_ns: int, payload: Any) -> FramePair | None:
        """Offer a 'color' or 'depth' message; returns the pair it completes, if any."""
        if kind == "color":
            self.colors_seen += 1
            mine, other = self._colors, self._depths
        elif kind == "depth":
            self.depths_seen += 1
            mine, other = self._depths, self._colors
        else:
            raise ValueError(f"kind must be 'color' or 'depth', got {kind!r}")
        if self.done or stamp_ns < self.not_before_ns:
            return None
        match = min(other, key=lambda s: abs(s - stamp_ns), default=None)
        if match is None or abs(match - stamp_ns) > self.tolerance_ns:
            mine[stamp_ns] = payload
            while len(mine) > self.keep:  # the partner never came: forget the oldest
                del mine[min(mine)]
            return None
        partner = other.pop(match)
        # Older unmatched messages can no longer pair in order: drop them.
        for s in [s for s in other if s < match]:
            del other[s]
        if self.discarded < self.discard:
            self.discarded += 1
            return None
        color, depth = (payload, partner) if kind == "color" else (partner, payload)
        pair = FramePair(stamp_ns if kind == "color" else match, color, depth)  # the colour frame's stamp
        self.pairs.append(pair)
        return pair


# A view counts as settled if the turntable, measured after the rotation, is this slow (rad/s).
SETTLED_MAX_VELOCITY = 0.05


class ScanStopped(Exception):
    """The scan ends early; `status` is cancelled, aborted or interrupted (bag_metadata.STATUSES)."""

    def __init__(self, status: str, message: str) -> None:
        super().__init__(message)
        self.status = status


@dataclass
class ViewCapture:
    """What the rig measured while capturing one view."""

    frames: int  # colour+depth pairs recorded for the view
    first_stamp_ns: int  # header stamp of the view's first pair
    joint_after_rotation: tuple[float, float] | None  # (angle rad, velocity rad/s) first seen after the rotation
    angles_during_capture: list[float] = field(default_factory=list)  # radians


@dataclass
class ViewRecord:
    """One completed view as the bag's ScanView message records it."""

    view_index: int
    target_angle: float  # radians
    angle: float  # radians, measured (NaN if the turntable reported nothing)
    settled: bool
    frames: int
    stamp_ns: int


class ScanRig(Protocol):
    """What a scan needs from the rig; every wait raises ScanStopped on cancel or shutdown."""

    def preflight(self) -> None:
        """Raise ScanStopped('aborted', ...) when the camera or the turntable is missing."""

    def start_recording(self, writer: Any) -> None:
        """Record joint states (and the camera's frames during captures) into `writer` from now on."""

    def stop_recording(self) -> None:
        """Stop writing into the bag (before it is closed)."""

    def rotate(self, view_index: int, target: float) -> None:
        """Turn to `target` radians; raise ScanStopped('aborted', ...) if the turntable fails."""

    def sleep(self, seconds: float) -> None:
        """Wait, raising ScanStopped on cancel or shutdown."""

    def capture(self, view_index: int, target: float, frames: int) -> ViewCapture:
        """Record `frames` colour+depth pairs; raise ScanStopped('aborted', ...) if the camera stalls."""

    def frames_written(self) -> int:
        """Colour+depth pairs written to the bag so far."""


@dataclass
class ScanReport:
    """How a scan ended: what the Scan result and the log say."""

    status: str  # bag_metadata.STATUSES
    message: str
    bag_path: Path | None  # None: the scan never started, no folder was created
    views_done: int = 0
    frame_count: int = 0
    timings: list[ViewTiming] = field(default_factory=list)
    views: list[ViewRecord] = field(default_factory=list)

    @property
    def success(self) -> bool:
        """The scan completed every view."""
        return self.status == "complete"


def is_settled(joint: tuple[float, float] | None, target: float, tolerance: float) -> bool:
    """The turntable rests within `tolerance` radians of `target` (and turns slower than SETTLED_MAX_VELOCITY)."""
    if joint is None:
        return False
    angle, velocity = joint
    return abs(angle_error(angle, target)) <= tolerance and abs(velocity) <= SETTLED_MAX_VELOCITY


def measured_angle(capture: ViewCapture, target: float) -> float:
    """Mean turntable angle during the capture, unwrapped about the target, in [0, 2 pi); NaN if unknown."""
    samples = capture.angles_during_capture or ([capture.joint_after_rotation[0]]
                                                if capture.joint_after_rotation else [])
    if not samples:
        return float("nan")
    return (target + sum(angle_error(a, target) for a in samples) / len(samples)) % TWO_PI


def run_scan(plan: ScanPlan, rig: ScanRig, open_writer: Callable[[], Any], angle_tolerance: float,
             write_view: Callable[[Any, ScanPlan, ViewRecord], None],
             feedback: Callable[[ViewRecord, int], None] | None = None,
             log: Callable[[str], None] | None = None, clock: Callable[[], float] | None = None) -> ScanReport:
    """Run one scan: preflight, open the bag, every view, close the bag with its status. Never raises.

    `open_writer()` returns an opened ScanBagWriter (or raises ScanBagError); `write_view` records a
    completed view in it. A scan whose preflight fails or whose bag cannot be created creates no folder.
    """
    now = clock or time.monotonic
    say = log or (lambda text: None)
    try:
        rig.preflight()
    except ScanStopped as exc:
        return ScanReport(exc.status, f"scan not started: {exc}", None)
    try:
        writer = open_writer()
    except (ScanBagError, OSError) as exc:
        return ScanReport("aborted", f"scan not started: {exc}", None)
    folder = Path(writer.folder)
    for key, value in ScanPlanRecord(plan.trial_id, plan.keyframe_name, plan.view_count,
                                     plan.frames_per_view).encode().items():
        writer.set_custom_data(key, value)
    say(f"scan {plan.trial_id}/{plan.keyframe_name}: {plan.view_count} views x {plan.frames_per_view} frames "
        f"-> {folder}")
    report = ScanReport("complete", "", folder)
    message = ""
    t_scan = now()
    rig.start_recording(writer)
    try:
        for k, target in enumerate(float(t) for t in plan.targets):
            timing = ViewTiming(k)
            report.timings.append(timing)
            t0 = now()
            rig.rotate(k, target)
            t1 = now()
            timing.rotate = t1 - t0
            if plan.settle_time > 0:
                rig.sleep(plan.settle_time)
            t2 = now()
            timing.settle = t2 - t1
            capture = rig.capture(k, target, plan.frames_per_view)
            timing.capture = now() - t2
            view = ViewRecord(k, target, measured_angle(capture, target),
                              is_settled(capture.joint_after_rotation, target, angle_tolerance),
                              capture.frames, capture.first_stamp_ns)
            write_view(writer, plan, view)
            report.views.append(view)
            report.views_done += 1
            if feedback is not None:
                feedback(view, rig.frames_written())
            say(f"view {k + 1}/{plan.view_count} at {math.degrees(view.angle):.2f} deg"
                f"{'' if view.settled else ' (NOT settled)'}: rotate {timing.rotate:.2f} s, "
                f"settle {timing.settle:.2f} s, capture {timing.capture:.2f} s")
    except ScanStopped as exc:
        report.status, message = exc.status, str(exc)
    except Exception as exc:  # noqa: BLE001 - a bug or a ROS failure must still close the bag
        report.status, message = "aborted", f"{type(exc).__name__}: {exc}"
    finally:
        rig.stop_recording()
    rig_time = now() - t_scan
    pairs = writer.stats.per_topic.get(COLOR_TOPIC, [0, 0, 0])[0]
    dropped = writer.stats.dropped  # final: nothing is written any more, the queue only drains
    if dropped and report.status == "complete":
        report.status, message = "aborted", f"the recorder dropped {dropped} messages (queue full: disk too slow?)"
    text = f"scan {report.status}: {report.views_done}/{plan.view_count} views, {pairs} frame pairs in " \
           f"{rig_time:.1f} s" + (f"; {message}" if message else "")
    if report.status != "complete":
        text += f"; the bag {folder} is closed and readable with every complete frame"
    for key, value in ScanEndRecord(report.status, text, rig_time, report.timings).encode().items():
        if key not in (bag_metadata.STATUS, bag_metadata.MESSAGE):
            writer.set_custom_data(key, value)
    writer.set_status(report.status, text)
    try:
        stats = writer.close()
        text += f" (recorder: {stats.written}/{stats.delivered} messages written, {stats.dropped} dropped)"
    except ScanBagError as exc:
        report.status, text = "aborted", f"{text}; {exc}"
    report.frame_count = writer.stats.per_topic.get(COLOR_TOPIC, [0, 0, 0])[1]
    report.message = text
    return report

