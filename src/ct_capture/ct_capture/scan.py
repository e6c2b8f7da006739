"""The Scan action's ROS-free core: the view plan, bag folder naming and colour/depth pairing."""
from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np

TWO_PI = 2.0 * math.pi
_SAFE_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]*$")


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
    """A validated ScanPlan (names must be safe as a folder name; counts positive; settle_time >= 0)."""
    for what, value in (("trial_id", trial_id), ("keyframe_name", keyframe_name)):
        if not _SAFE_NAME.match(value or ""):
            raise ScanError(f"{what} {value!r} must be non-empty letters, digits, '.', '_' or '-' (it names the "
                            "bag folder)")
    if view_count < 1 or view_count > 3600:
        raise ScanError(f"view_count must be 1..3600, got {view_count}")
    if frames_per_view < 1 or frames_per_view > 1000:
        raise ScanError(f"frames_per_view must be 1..1000, got {frames_per_view}")
    if not math.isfinite(settle_time) or settle_time < 0:
        raise ScanError(f"settle_time must be a non-negative number of seconds, got {settle_time}")
    if not math.isfinite(start_angle):
        raise ScanError(f"start_angle must be finite radians, got {start_angle}")
    return ScanPlan(trial_id, keyframe_name, int(view_count), int(frames_per_view), float(settle_time),
                    float(start_angle))


def bag_folder(output_dir: str | Path, trial_id: str, keyframe_name: str, when: datetime | None = None) -> Path:
    """`<output_dir>/<trial_id>_<keyframe_name>_<UTC YYYYmmddTHHMMSS>` (the ROS graph contract)."""
    when = (when or datetime.now(timezone.utc)).astimezone(timezone.utc)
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


@dataclass
class ViewTiming:
    """Seconds one view spent rotating, settling and capturing."""

    view_index: int
    rotate: float = 0.0
    settle: float = 0.0
    capture: float = 0.0

    @property
    def total(self) -> float:
        """Rig time of the view."""
        return self.rotate + self.settle + self.capture
