"""Accuracy of predicted contact patches against known truth: area-weighted IoU, boundary error.

A patch is a vertex set on an ObjectMesh (a (V,) bool mask). Its boundary is the set of member
vertices with at least one mesh neighbour outside the set (the paper's PB condition of touching
the exterior). Boundary error is symmetric: the Euclidean distance (metres) from every predicted
boundary vertex to the nearest true boundary vertex, pooled with the distances from every true
boundary vertex to the nearest predicted one; we report the mean and the 95th percentile. Patches
are a few millimetres to centimetres across, so straight-line and surface distance agree closely.

The centroid error is the distance between the area-weighted centroids of the two vertex sets:
how far off the contact target (the paper's c_t,i in r_t = -sum ||x_t,i - c_t,i||^2) would be.

Scores are per patch and frame (PatchScore) and aggregated per scenario and method (MethodScore).
Frames at keyframe times are left out of the aggregates: every method reproduces them exactly.
"""
from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from ct_mesh.graph import vertex_adjacency
from ct_mesh.keyframe import Keyframe
from ct_mesh.mesh import ObjectMesh

Membership = Mapping[str, np.ndarray]


def area_iou(mesh: ObjectMesh, predicted: np.ndarray, truth: np.ndarray) -> float:
    """Area-weighted intersection over union of two (V,) bool vertex masks (1.0 if both empty)."""
    predicted, truth = _mask(mesh, predicted, "predicted"), _mask(mesh, truth, "truth")
    areas = mesh.vertex_areas
    union = float(areas[predicted | truth].sum())
    if union == 0.0:
        return 1.0
    return float(areas[predicted & truth].sum()) / union


def boundary_mask(mesh: ObjectMesh, mask: np.ndarray) -> np.ndarray:
    """(V,) bool: members of `mask` with at least one mesh neighbour outside it."""
    mask = _mask(mesh, mask, "mask")
    outside_neighbours = vertex_adjacency(mesh).astype(bool) @ (~mask).astype(np.int32)
    return mask & (np.asarray(outside_neighbours).ravel() > 0)


def boundary_distances(mesh: ObjectMesh, predicted: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """Symmetric boundary distances (metres), predicted->truth then truth->predicted.

    Empty if both sets are empty; raises ValueError if exactly one is (the error is undefined).
    """
    pb = mesh.vertices[boundary_mask(mesh, predicted)]
    tb = mesh.vertices[boundary_mask(mesh, truth)]
    if len(pb) == 0 and len(tb) == 0:
        return np.zeros(0)
    if len(pb) == 0 or len(tb) == 0:
        raise ValueError("boundary error is undefined when only one of the two patches is empty")
    d_pt = cKDTree(tb).query(pb)[0]
    d_tp = cKDTree(pb).query(tb)[0]
    return np.concatenate([d_pt, d_tp])


@dataclass
class PatchScore:
    """Accuracy of one patch in one frame. Boundary figures are NaN when a patch is missing."""

    label: str
    time: float
    iou: float
    boundary_mean_m: float
    boundary_p95_m: float
    predicted_area_m2: float
    true_area_m2: float
    distances: np.ndarray = field(repr=False, default_factory=lambda: np.zeros(0))
    centroid_error_m: float = float("nan")  # distance between area-weighted centroids


def score_patch(
    mesh: ObjectMesh, label: str, time: float, predicted: np.ndarray | None, truth: np.ndarray | None
) -> PatchScore:
    """Score one patch; a None or empty mask means the patch is absent on that side."""
    n = len(mesh.vertices)
    p = np.zeros(n, bool) if predicted is None else _mask(mesh, predicted, f"predicted {label!r}")
    t = np.zeros(n, bool) if truth is None else _mask(mesh, truth, f"truth {label!r}")
    areas = mesh.vertex_areas
    if p.any() and t.any():
        d = boundary_distances(mesh, p, t)
        mean, p95 = float(d.mean()), float(np.percentile(d, 95))
        centroid = float(np.linalg.norm(area_centroid(mesh, p) - area_centroid(mesh, t)))
    else:
        d, mean, p95, centroid = np.zeros(0), float("nan"), float("nan"), float("nan")
    return PatchScore(label, float(time), area_iou(mesh, p, t), mean, p95,
                      float(areas[p].sum()), float(areas[t].sum()), d, centroid)


def area_centroid(mesh: ObjectMesh, mask: np.ndarray) -> np.ndarray:
    """Area-weighted mean position (3,) of a non-empty vertex set, metres."""
    mask = _mask(mesh, mask, "mask")
    w = mesh.vertex_areas[mask]
    if w.sum() <= 0:
        raise ValueError("area_centroid of an empty vertex set")
    return (w[:, None] * mesh.vertices[mask]).sum(axis=0) / w.sum()


def score_frame(
    mesh: ObjectMesh, time: float, predicted: Membership, truth: Membership
) -> list[PatchScore]:
    """Scores of every label that is non-empty in the prediction or the truth at this frame."""
    scores = []
    for label in sorted(set(predicted) | set(truth)):
        p, t = predicted.get(label), truth.get(label)
        if (p is None or not np.any(p)) and (t is None or not np.any(t)):
            continue
        scores.append(score_patch(mesh, label, time, p, t))
    return scores


@dataclass
class MethodScore:
    """Aggregate accuracy of one method on one scenario over its in-between frames.

    mean_iou / min_iou over all scored (frame, patch) pairs; boundary mean and p95 over the pooled
    symmetric distances of all of them (millimetres); centroid mean and p95 over the pairs present
    on both sides (millimetres: the contact target c_t of the paper's reward); missed = pairs where
    one side was empty.
    """

    scenario: str
    method: str
    frames: int
    patches_scored: int
    mean_iou: float
    min_iou: float
    boundary_mean_mm: float
    boundary_p95_mm: float
    centroid_mean_mm: float
    centroid_p95_mm: float
    missed: int
    per_label_iou: dict[str, float]
    per_frame_iou: list[float]
    # Every (frame, patch) score: time s, label, iou, boundary mean/p95 mm, centroid mm, areas mm^2.
    patches: list[dict] = field(default_factory=list)

    def as_dict(self) -> dict:
        """Plain-data form for JSON."""
        return asdict(self)


def aggregate(scenario: str, method: str, frames: Sequence[list[PatchScore]]) -> MethodScore:
    """Combine per-frame patch scores into one MethodScore."""
    scores = [s for frame in frames for s in frame]
    ious = np.array([s.iou for s in scores]) if scores else np.zeros(0)
    dists = [s.distances for s in scores if len(s.distances)]
    pooled = np.concatenate(dists) if dists else np.zeros(0)
    centroids = np.array([s.centroid_error_m for s in scores if not np.isnan(s.centroid_error_m)])
    per_label: dict[str, list[float]] = {}
    for s in scores:
        per_label.setdefault(s.label, []).append(s.iou)
    return MethodScore(
        scenario=scenario,
        method=method,
        frames=len(frames),
        patches_scored=len(scores),
        mean_iou=float(ious.mean()) if len(ious) else float("nan"),
        min_iou=float(ious.min()) if len(ious) else float("nan"),
        boundary_mean_mm=float(pooled.mean() * 1e3) if len(pooled) else float("nan"),
        boundary_p95_mm=float(np.percentile(pooled, 95) * 1e3) if len(pooled) else float("nan"),
        centroid_mean_mm=float(centroids.mean() * 1e3) if len(centroids) else float("nan"),
        centroid_p95_mm=float(np.percentile(centroids, 95) * 1e3) if len(centroids) else float("nan"),
        missed=sum(1 for s in scores if np.isnan(s.boundary_mean_m)),
        per_label_iou={k: float(np.mean(v)) for k, v in sorted(per_label.items())},
        per_frame_iou=[float(np.mean([s.iou for s in f])) if f else float("nan") for f in frames],
        patches=[{"time": s.time, "label": s.label, "iou": s.iou,
                  "boundary_mean_mm": s.boundary_mean_m * 1e3, "boundary_p95_mm": s.boundary_p95_m * 1e3,
                  "centroid_mm": s.centroid_error_m * 1e3, "predicted_area_mm2": s.predicted_area_m2 * 1e6,
                  "true_area_mm2": s.true_area_m2 * 1e6} for s in scores],
    )


def evaluate(
    mesh: ObjectMesh,
    scenario: str,
    method: str,
    times: Sequence[float],
    predict: Callable[[int, float], Membership],
    truth: Callable[[float], Membership],
    keyframe_times: Sequence[float] = (),
) -> MethodScore:
    """Score `predict(frame_index, time)` against `truth(time)` at every time not a keyframe's."""
    frames = []
    kt = np.asarray(list(keyframe_times), float)
    for i, t in enumerate(times):
        if len(kt) and np.min(np.abs(kt - t)) < 1e-6:
            continue
        frames.append(score_frame(mesh, float(t), predict(i, float(t)), truth(float(t))))
    return aggregate(scenario, method, frames)


def keyframe_membership(keyframe: Keyframe) -> dict[str, np.ndarray]:
    """{label: (V,) bool} of a keyframe's non-empty labels."""
    labels = np.asarray(keyframe.labels)
    out = {}
    for i, name in enumerate(keyframe.names):
        m = labels == i
        if m.any():
            out[name] = m
    return out


def nearest_keyframe_membership(keyframes: Sequence[Keyframe], time: float) -> dict[str, np.ndarray]:
    """Nearest-keyframe baseline: the patches of the keyframe closest in time (earlier on ties)."""
    if not keyframes:
        raise ValueError("nearest_keyframe_membership needs at least one keyframe")
    times = np.array([k.time for k in keyframes], float)
    return keyframe_membership(keyframes[int(np.argmin(np.abs(times - time)))])


def _mask(mesh: ObjectMesh, mask: np.ndarray, name: str) -> np.ndarray:
    """Check a vertex mask's shape and make it bool."""
    mask = np.asarray(mask)
    if mask.shape != (len(mesh.vertices),):
        raise ValueError(
            f"{name} mask has shape {mask.shape}, expected ({len(mesh.vertices)},) (one per vertex)"
        )
    return mask.astype(bool)
