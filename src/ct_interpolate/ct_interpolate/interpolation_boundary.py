"""Interpolation boundary IB: equal arc-length samples of PB and the correspondence IB_i -> IB_f (paper IV.D).

IB points are vertices of PB (the paper's IB is a vertex subset of PB), picked at equal arc-length
steps along the cycle. The paper annotated a start point and direction by hand; here both cycles are
already counter-clockwise about the outward normal, so only the start is free: IB_f is sampled at
the arc-length offset (searched in 1/8 sample steps) that minimises the total Euclidean
displacement sum_j |IB_i[j] - IB_f[j]|. A keyframe's `starts` entry fixes the start vertex and the
direction (towards the second vertex) by hand instead.
"""
from __future__ import annotations

import numpy as np

from ct_mesh.mesh import ObjectMesh

MIN_POINTS = 16
MAX_POINTS = 128
# Default spacing: one IB point per this many mean edge lengths of perimeter (1 beat 2 in 11 of
# the 13 ct-bench-interpolate scenarios, by up to +0.026 IoU).
DEFAULT_SPACING_EDGES = 1.0
OFFSET_SUBSTEPS = 8


def boundary_point_count(perimeter: float, mean_edge_length: float, count: int | None = None,
                         spacing: float | None = None) -> int:
    """Number of IB points for a PB of `perimeter` metres (explicit count, spacing, or default)."""
    if count is not None:
        return int(count)
    if spacing is not None:
        return max(3, int(round(perimeter / spacing)))
    n = int(round(perimeter / (DEFAULT_SPACING_EDGES * max(mean_edge_length, 1e-12))))
    return int(np.clip(n, MIN_POINTS, MAX_POINTS))


def _arc(points: np.ndarray) -> tuple[np.ndarray, float]:
    """Cumulative arc length at each cycle vertex (starting at 0) and the total perimeter."""
    seg = np.linalg.norm(np.roll(points, -1, axis=0) - points, axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    return cum[:-1], float(cum[-1])


def orient_cycle(mesh: ObjectMesh, cycle: np.ndarray, start: int | None = None,
                 towards: int | None = None) -> np.ndarray:
    """The cycle rotated to begin at the PB vertex nearest `start`, reversed if `towards` lies behind."""
    cycle = np.asarray(cycle, dtype=np.int64)
    if start is None:
        return cycle
    pts = mesh.vertices[cycle]
    i = int(np.argmin(np.linalg.norm(pts - mesh.vertices[int(start)], axis=1)))
    out = np.roll(cycle, -i)
    if towards is not None:
        j = int(np.argmin(np.linalg.norm(mesh.vertices[out] - mesh.vertices[int(towards)], axis=1)))
        n = len(out)
        # Go the short way round from the start to the direction vertex.
        if j > n - j:
            out = np.concatenate([out[:1], out[1:][::-1]])
    return out


def sample_cycle(mesh: ObjectMesh, cycle: np.ndarray, count: int, offset: float = 0.0) -> np.ndarray:
    """`count` PB vertices at equal arc-length steps from arc position `offset` (metres)."""
    cycle = np.asarray(cycle, dtype=np.int64)
    if len(cycle) == 1:
        return np.repeat(cycle, count)
    cum, total = _arc(mesh.vertices[cycle])
    targets = (offset + np.arange(count) * total / count) % total
    # Nearest cycle vertex by arc position (cyclic), so IB stays a vertex subset of PB.
    ext = np.concatenate([cum, [total]])
    k = np.searchsorted(ext, targets)
    k = np.clip(k, 1, len(ext) - 1)
    pick = np.where(targets - ext[k - 1] <= ext[k] - targets, k - 1, k) % len(cycle)
    return cycle[pick]


def _points_at(points: np.ndarray, targets: np.ndarray) -> np.ndarray:
    """Positions on the closed polyline at arc positions `targets` (any shape, metres)."""
    closed = np.vstack([points, points[:1]])
    cum, total = _arc(points)
    ext = np.concatenate([cum, [total]])
    t = np.mod(targets, total)
    return np.stack([np.interp(t, ext, closed[:, d]) for d in range(3)], axis=-1)


def best_offset(mesh: ObjectMesh, fixed: np.ndarray, cycle: np.ndarray) -> float:
    """Arc offset along `cycle` whose equal-step samples lie nearest the `fixed` IB (total distance)."""
    b = len(fixed)
    pts = mesh.vertices[np.asarray(cycle, dtype=np.int64)]
    if len(pts) < 2:
        return 0.0
    _, total = _arc(pts)
    step = total / b
    offsets = np.arange(b * OFFSET_SUBSTEPS) * step / OFFSET_SUBSTEPS
    targets = offsets[:, None] + np.arange(b)[None, :] * step
    cand = _points_at(pts, targets)  # (offsets, b, 3)
    cost = np.linalg.norm(cand - mesh.vertices[fixed][None], axis=2).sum(axis=1)
    return float(offsets[int(np.argmin(cost))])


def interpolation_boundary(mesh: ObjectMesh, pb: np.ndarray, count: int,
                           start: tuple[int, int] | None = None) -> np.ndarray:
    """IB of one PB on its own (a patch created or deleted in an interval): `count` PB vertices.

    Sampled at equal arc length from the annotated (start, direction) if given, else from PB's own
    first vertex counter-clockwise.
    """
    return sample_cycle(mesh, orient_cycle(mesh, pb, *(start or (None, None))), count)


def correspondence(mesh: ObjectMesh, cycle_i: np.ndarray, cycle_f: np.ndarray, count: int,
                   start_i: tuple[int, int] | None = None,
                   start_f: tuple[int, int] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The mapping IB_i -> IB_f: count vertices each, index j of one matching index j of the other.

    A manual (start, direction) on one side only fixes that side; the other side is then traversed
    in the same sense (reversed too if the manual direction runs clockwise) and aligned to it.
    """
    ci = orient_cycle(mesh, cycle_i, *(start_i or (None, None)))
    cf = orient_cycle(mesh, cycle_f, *(start_f or (None, None)))
    if start_i is not None and start_f is not None:
        return sample_cycle(mesh, ci, count), sample_cycle(mesh, cf, count)
    if start_f is not None:
        if _is_reversed(cycle_f, cf):
            ci = ci[::-1]
        ib_f = sample_cycle(mesh, cf, count)
        return sample_cycle(mesh, ci, count, best_offset(mesh, ib_f, ci)), ib_f
    if start_i is not None and _is_reversed(cycle_i, ci):
        cf = cf[::-1]
    ib_i = sample_cycle(mesh, ci, count)
    return ib_i, sample_cycle(mesh, cf, count, best_offset(mesh, ib_i, cf))


def _is_reversed(original: np.ndarray, oriented: np.ndarray) -> bool:
    """True if `oriented` runs the cycle `original` backwards."""
    if len(original) < 3:
        return False
    k = int(np.flatnonzero(np.asarray(original) == oriented[0])[0])
    return int(original[(k + 1) % len(original)]) != int(oriented[1])
