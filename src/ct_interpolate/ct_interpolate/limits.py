"""Limits an Interpolate request is checked against before any work (ROS-free).

One request must not wedge the interpolator: `keyframe_times=[0, 1e6]` at 10 fps is ten million
frames (hours of core time, gigabytes of frames). So the frame count, the boundary points per
patch, the point spacing, the keyframe times and the memory the series will take (estimated up
front from the mesh's vertex count, the frame count and the patches' sizes) are checked first;
a refusal names the field, the value and the limit. The table of limits is in
docs/ros-graph-interpolation.md ("Limits").
"""
from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

MAX_FRAME_RATE = 1000.0  # frames per second (the default_frame_rate parameter's range too)
MAX_BOUNDARY_POINTS = 2048  # per patch; the automatic count stays within 16..128
MIN_SPACING = 1e-6  # metres: finer than any mesh the suite handles
MAX_KEYFRAMES = 1000
MAX_EVENTS = 1000
MAX_SERIES_ID_CHARS = 255  # it names the series bag's folder
MAX_TIME = 1e6  # seconds (11.6 days): times beyond this are typos, not manipulations
# Bytes one frame's patch takes in the served series, besides its vertices and boundary points
# (the ContactPatch message and its Python objects), and per boundary point (a geometry_msgs/Point
# object plus its nearest vertex) and per patch vertex (uint32 in the message, int64 in the core).
PATCH_OVERHEAD_BYTES = 2048
BOUNDARY_POINT_BYTES = 200
PATCH_VERTEX_BYTES = 12


class LimitError(ValueError):
    """A request beyond a limit; the message names the field, the value and the limit."""


@dataclass(frozen=True)
class Limits:
    """The node's limits (max_frames and memory_budget_bytes are node parameters)."""

    max_frames: int = 10_000
    memory_budget_bytes: int = 1 << 30
    max_boundary_points: int = MAX_BOUNDARY_POINTS
    min_spacing: float = MIN_SPACING
    max_frame_rate: float = MAX_FRAME_RATE


def check_fields(frame_rate: float, boundary_point_count: int, boundary_point_spacing: float,
                 keyframe_count: int, event_count: int, limits: Limits) -> None:
    """Check the request's numbers (0 = default for rate, count and spacing) against the limits."""
    if not math.isfinite(frame_rate) or frame_rate < 0.0 or frame_rate > limits.max_frame_rate:
        raise LimitError(f"frame_rate {frame_rate:g}: must be 0 (default) or a positive number of frames per "
                         f"second up to {limits.max_frame_rate:g}")
    if boundary_point_count != 0 and not 3 <= boundary_point_count <= limits.max_boundary_points:
        raise LimitError(f"boundary_point_count {boundary_point_count}: must be 0 (from spacing) or "
                         f"3..{limits.max_boundary_points} points per patch")
    sp = boundary_point_spacing
    if not math.isfinite(sp) or sp < 0.0 or 0.0 < sp < limits.min_spacing:
        raise LimitError(f"boundary_point_spacing {sp:g}: must be 0 (automatic) or a distance of at least "
                         f"{limits.min_spacing:g} m")
    if boundary_point_count and sp:
        raise LimitError("boundary_point_count and boundary_point_spacing: give one of them, not both")
    if keyframe_count > MAX_KEYFRAMES:
        raise LimitError(f"keyframe_paths: {keyframe_count} keyframes, limit {MAX_KEYFRAMES}")
    if event_count > MAX_EVENTS:
        raise LimitError(f"events: {event_count} events, limit {MAX_EVENTS}")


def check_times(times: Sequence[float], frame_rate: float, limits: Limits, field: str = "keyframe_times",
                item: Callable[[int], str] | None = None) -> int:
    """Check keyframe times (finite, 0..MAX_TIME s, increasing) and the frame count; returns the frame count.

    `item(i)` names time i in messages (default `field[i]`; e.g. the keyframe file it came from).
    """
    name = item or (lambda i: f"{field}[{i}]")
    for i, t in enumerate(times):
        if not math.isfinite(t) or not 0.0 <= t <= MAX_TIME:
            raise LimitError(f"{name(i)} {t:g}: must be a finite number of seconds within 0..{MAX_TIME:g}")
        if i and t <= times[i - 1]:
            raise LimitError(f"keyframe times must increase: {name(i)} ({t:g} s) is not later than {name(i - 1)} "
                             f"({times[i - 1]:g} s)")
    if len(times) < 2:
        return len(times)
    frames = int(round((times[-1] - times[0]) * frame_rate)) + 1
    if frames > limits.max_frames:
        raise LimitError(f"{field} {times[0]:g}..{times[-1]:g} s at {frame_rate:g} fps: {frames} frames, limit "
                         f"{limits.max_frames} (parameter max_frames); lower frame_rate or the span")
    return frames


def boundary_points_bound(extent: float, count: int, spacing: float) -> int:
    """Most boundary points per patch a request can give: its count, or a perimeter bound / spacing."""
    if count:
        return int(count)
    if spacing:
        # No patch boundary of an object is longer than a loop around it: pi x its bounding-box diagonal.
        return max(3, int(math.ceil(math.pi * extent / spacing)))
    return 128  # boundary.MAX_POINTS: the automatic count's ceiling


def estimate_bytes(frames: int, patch_vertex_counts: Sequence[int], boundary_points: int) -> int:
    """Memory the series will take: every frame of every patch, at its largest keyframe size."""
    per_frame = sum(PATCH_OVERHEAD_BYTES + PATCH_VERTEX_BYTES * int(n) + BOUNDARY_POINT_BYTES * boundary_points
                    for n in patch_vertex_counts)
    return int(frames) * per_frame


def check_budget(vertices: np.ndarray, label_sets: Sequence[np.ndarray], names: Sequence[str], frames: int,
                 count: int, spacing: float, limits: Limits) -> int:
    """Check boundary points and the memory estimate on the loaded mesh; returns the estimated bytes.

    `label_sets` are the keyframes' per-vertex label arrays, `names` their label names (per keyframe
    a list): each label is counted at its largest size over the keyframes.
    """
    extent = float(np.linalg.norm(np.ptp(vertices, axis=0))) if len(vertices) else 0.0
    b = boundary_points_bound(extent, count, spacing)
    if b > limits.max_boundary_points:
        raise LimitError(f"boundary_point_spacing {spacing:g} m: up to {b} boundary points per patch on this mesh "
                         f"(extent {extent:.3g} m), limit {limits.max_boundary_points}; use at least "
                         f"{math.pi * extent / limits.max_boundary_points:.3g} m")
    largest: dict[str, int] = {}
    for labels, kf_names in zip(label_sets, names):
        counts = np.bincount(np.asarray(labels)[np.asarray(labels) >= 0], minlength=len(kf_names))
        for name, n in zip(kf_names, counts.tolist()):
            largest[name] = max(largest.get(name, 0), int(n))
    need = estimate_bytes(frames, list(largest.values()), b)
    if need > limits.memory_budget_bytes:
        raise LimitError(f"series of {frames} frames x {len(largest)} patches (up to {max(largest.values(), default=0)}"
                         f" vertices, {b} boundary points each): about {need / 2**20:.0f} MiB, limit "
                         f"{limits.memory_budget_bytes / 2**20:.0f} MiB (parameter memory_budget_mb)")
    return need
