"""The scan bag's own metadata (metadata.yaml custom_data): every key encoded and parsed here.

docs/scan-bag.md lists the keys. Values are strings (rosbag2's custom_data is str -> str);
numbers are decimal text and the per-view timings JSON.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field

TRIAL_ID = "ct.trial_id"
KEYFRAME_NAME = "ct.keyframe_name"
VIEW_COUNT = "ct.view_count"
FRAMES_PER_VIEW = "ct.frames_per_view"
VIEW_TIMINGS = "ct.view_timings"
RIG_TIME = "ct.rig_time"
STATUS = "ct.status"
MESSAGE = "ct.message"

# How a scan ended; a reader tells a complete scan from one that stopped early by it.
STATUSES = ("complete", "cancelled", "aborted", "interrupted", "failed")


class MetadataError(ValueError):
    """A scan bag's custom_data value cannot be parsed; the message names the key."""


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


@dataclass
class ScanPlanRecord:
    """The plan of the scan, written when the bag opens."""

    trial_id: str
    keyframe_name: str
    view_count: int
    frames_per_view: int

    def encode(self) -> dict[str, str]:
        """custom_data entries."""
        return {TRIAL_ID: self.trial_id, KEYFRAME_NAME: self.keyframe_name,
                VIEW_COUNT: str(self.view_count), FRAMES_PER_VIEW: str(self.frames_per_view)}


@dataclass
class ScanEndRecord:
    """How the scan ended, written when the bag closes."""

    status: str
    message: str
    rig_time: float
    view_timings: list[ViewTiming] = field(default_factory=list)

    def encode(self) -> dict[str, str]:
        """custom_data entries."""
        if self.status not in STATUSES:
            raise MetadataError(f"{STATUS}: {self.status!r} is not one of {', '.join(STATUSES)}")
        timings = [{"view": t.view_index, "rotate": round(t.rotate, 4), "settle": round(t.settle, 4),
                    "capture": round(t.capture, 4)} for t in self.view_timings]
        return {VIEW_TIMINGS: json.dumps(timings), RIG_TIME: f"{self.rig_time:.3f}",
                STATUS: self.status, MESSAGE: self.message}


def parse_view_timings(custom_data: dict[str, str]) -> list[ViewTiming]:
    """The per-view timings of a bag's custom_data ([] when absent)."""
    try:
        rows = json.loads(custom_data.get(VIEW_TIMINGS, "[]"))
        return [ViewTiming(int(r["view"]), float(r["rotate"]), float(r["settle"]), float(r["capture"]))
                for r in rows]
    except (ValueError, TypeError, KeyError) as exc:
        raise MetadataError(f"{VIEW_TIMINGS} is not a JSON list of view timings: {exc}") from exc


def parse_rig_time(custom_data: dict[str, str]) -> float:
    """The scan's rig time in seconds (NaN when absent)."""
    try:
        return float(custom_data.get(RIG_TIME, "nan"))
    except ValueError as exc:
        raise MetadataError(f"{RIG_TIME} is not a number: {custom_data.get(RIG_TIME)!r}") from exc
