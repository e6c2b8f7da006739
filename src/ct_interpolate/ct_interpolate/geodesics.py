"""Surface paths between corresponding points, resampled into vertex tracks (paper IV.E-F).

`flip` traces edge-flip geodesics (Sharp & Crane, potpourri3d's EdgeFlipGeodesicSolver, built once
per mesh); `dijkstra` follows the edge-graph shortest path; `euclidean` is the straight segment
between the endpoints (a baseline that ignores the surface). Each path is resampled by arc length
to the segment's frame count and every sample is snapped to the nearest mesh vertex (KD-tree), which
gives one row of the paper's B x T vertex matrix M.
"""
from __future__ import annotations

import numpy as np

from ct_mesh.graph import dijkstra_path
from ct_mesh.mesh import ObjectMesh

from .topology import mesh_cache

PATH_METHODS = ("flip", "dijkstra", "euclidean")


def flip_solver(mesh: ObjectMesh):
    """The mesh's cached potpourri3d EdgeFlipGeodesicSolver (built on first use)."""
    store = mesh_cache(mesh)
    if "flip_solver" not in store:
        import potpourri3d as pp3d

        store["flip_solver"] = pp3d.EdgeFlipGeodesicSolver(
            np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces, dtype=np.int64))
    return store["flip_solver"]


class PathTracer:
    """Traces polylines between mesh vertices with one of PATH_METHODS."""

    def __init__(self, mesh: ObjectMesh, method: str = "flip") -> None:
        if method not in PATH_METHODS:
            raise ValueError(f"path_method {method!r}: expected one of {', '.join(PATH_METHODS)}")
        self.mesh = mesh
        self.method = method
        self.fallbacks = 0  # flip paths that failed and were replaced by Dijkstra paths
        self._solver = flip_solver(mesh) if method == "flip" else None

    def polyline(self, a: int, b: int) -> np.ndarray:
        """(K,3) path from vertex a to vertex b, K >= 2 (a == b gives the point twice)."""
        va, vb = self.mesh.vertices[a], self.mesh.vertices[b]
        if a == b or self.method == "euclidean":
            return np.stack([va, vb])
        if self.method == "flip":
            try:
                p = np.asarray(self._solver.find_geodesic_path(int(a), int(b), max_iterations=100000))
                if len(p) >= 2 and np.isfinite(p).all():
                    return p
            except RuntimeError:
                pass
            self.fallbacks += 1
        return self.mesh.vertices[np.asarray(dijkstra_path(self.mesh, int(a), int(b)), dtype=np.int64)]

    def samples(self, sources: np.ndarray, targets: np.ndarray, frames: int) -> np.ndarray:
        """(B, frames, 3) points: row j at equal arc-length steps along the path sources[j] -> targets[j]."""
        sources = np.asarray(sources, dtype=np.int64)
        targets = np.asarray(targets, dtype=np.int64)
        out = np.empty((len(sources), frames, 3))
        for j, (a, b) in enumerate(zip(sources.tolist(), targets.tolist())):
            out[j] = resample_polyline(self.polyline(a, b), frames)
        return out

    def snap(self, points: np.ndarray, sources: np.ndarray, targets: np.ndarray) -> np.ndarray:
        """(B, T) nearest mesh vertices of (B, T, 3) samples; the first/last column are the endpoints exactly."""
        b, t = points.shape[:2]
        _, nearest = self.mesh.kdtree.query(points.reshape(-1, 3))
        out = np.asarray(nearest, dtype=np.int64).reshape(b, t)
        # The ends are the corresponding IB vertices exactly, whatever the snapping says.
        out[:, 0] = sources
        out[:, -1] = targets
        return out

    def tracks(self, sources: np.ndarray, targets: np.ndarray, frames: int) -> np.ndarray:
        """(B, frames) vertex matrix M: row j walks from sources[j] to targets[j] at equal arc steps."""
        return self.snap(self.samples(sources, targets, frames), sources, targets)


def resample_polyline(points: np.ndarray, count: int) -> np.ndarray:
    """`count` points at equal arc-length steps along a polyline, ends included."""
    points = np.asarray(points, dtype=np.float64)
    if count == 1:
        return points[:1].copy()
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    if cum[-1] <= 0:
        return np.repeat(points[:1], count, axis=0)
    t = np.linspace(0.0, cum[-1], count)
    return np.stack([np.interp(t, cum, points[:, d]) for d in range(3)], axis=1)
