"""Surface paths between corresponding points, resampled into vertex tracks (paper IV.E-F).

`flip` traces edge-flip geodesics (Sharp & Crane, potpourri3d's EdgeFlipGeodesicSolver, built once
per mesh); `dijkstra` follows the edge-graph shortest path; `euclidean` is the straight segment
between the endpoints (a baseline that ignores the surface). Each path is resampled by arc length
to the segment's frame count and every sample is snapped to the nearest mesh vertex (KD-tree), which
gives one row of the paper's B x T vertex matrix M.

Speed: the cost of a flip path is mostly its start, a Dijkstra path grown over a ball of the path's
length, then flipped straight: ~1 ms for a 20 mm path on a 40k-vertex box, ~20 ms for 70 mm. The
IB paths of one patch run side by side, so each one after the first is started from waypoints on
its neighbour's geodesic (find_geodesic_path_poly; the waypoints are not pinned and the path
shortens freely to the geodesic between its own ends), which costs ~0.5 ms for 70 mm. A warm start
that fails or comes out longer than the neighbour bound allows is traced from scratch.
"""
from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from ct_mesh.graph import dijkstra_path
from ct_mesh.mesh import ObjectMesh
from ct_mesh.topology import flip_solver

if TYPE_CHECKING:
    from potpourri3d import EdgeFlipGeodesicSolver

PATH_METHODS = ("flip", "dijkstra", "euclidean")
# Warm starts only pay off for paths longer than this many mean edge lengths.
WARM_MIN_EDGES = 12.0
# Waypoints every this many mean edge lengths along the neighbour's geodesic.
WARM_SPACING_EDGES = 5.0


class PathTracer:
    """Traces polylines between mesh vertices with one of PATH_METHODS."""

    def __init__(self, mesh: ObjectMesh, method: str = "flip") -> None:
        if method not in PATH_METHODS:
            raise ValueError(f"path_method {method!r}: expected one of {', '.join(PATH_METHODS)}")
        self.mesh = mesh
        self.method = method
        self.fallbacks = 0  # flip paths that failed and were replaced by Dijkstra paths
        self.paths = 0  # polylines traced
        self.warm_paths = 0  # flip paths started from their neighbour's geodesic
        self.warm_rejected = 0  # warm starts that failed their checks and were traced from scratch
        self.exp_traces = 0  # exp-map geodesics traced by the carried boundary motion
        self._solver: EdgeFlipGeodesicSolver | None = None  # built on first use (O(V); cached per mesh)

    @property
    def solver(self) -> EdgeFlipGeodesicSolver | None:
        """The mesh's edge-flip geodesic solver for method "flip" (built on first use), else None."""
        if self._solver is None and self.method == "flip":
            self._solver = flip_solver(self.mesh)
        return self._solver

    def polyline(self, a: int, b: int) -> np.ndarray:
        """(K,3) path from vertex a to vertex b, K >= 2 (a == b gives the point twice)."""
        va, vb = self.mesh.vertices[a], self.mesh.vertices[b]
        if a == b or self.method == "euclidean":
            return np.stack([va, vb])
        if self.method == "flip" and self.solver is not None:
            try:
                p = np.asarray(self.solver.find_geodesic_path(int(a), int(b), max_iterations=100000))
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
        prev = None
        for j, (a, b) in enumerate(zip(sources.tolist(), targets.tolist())):
            self.paths += 1
            line = self._warm(a, b, prev) if prev is not None else None
            if line is None:
                line = self.polyline(a, b)
            prev = line
            out[j] = resample_polyline(line, frames)
        return out

    def _warm(self, a: int, b: int, neighbour: np.ndarray) -> np.ndarray | None:
        """The flip geodesic a -> b started from waypoints on a neighbouring geodesic, or None."""
        if self.method != "flip" or self.solver is None or a == b:
            return None
        edge = float(self.mesh.mean_edge_length)
        length = float(np.linalg.norm(np.diff(neighbour, axis=0), axis=1).sum())
        if length < WARM_MIN_EDGES * edge:
            return None
        x = self.mesh.vertices
        pa, pb = x[a], x[b]
        pts = resample_polyline(neighbour, int(length / (WARM_SPACING_EDGES * edge)) + 1)[1:-1]
        _, wp = self.mesh.kdtree.query(pts)
        # Waypoints close to the new ends would make the first/last Dijkstra legs double back.
        far = (np.linalg.norm(x[wp] - pa, axis=1) > 3 * edge) & (np.linalg.norm(x[wp] - pb, axis=1) > 3 * edge)
        wp = [int(v) for v in np.asarray(wp)[far]]
        verts = [int(a)] + [v for i, v in enumerate(wp) if i == 0 or v != wp[i - 1]] + [int(b)]
        try:
            p = np.asarray(self.solver.find_geodesic_path_poly(verts, max_iterations=100000))
        except RuntimeError:
            self.warm_rejected += 1
            return None
        ok = (len(p) >= 2 and np.isfinite(p).all() and np.allclose(p[0], pa) and np.allclose(p[-1], pb))
        if ok:
            # Triangle inequality through the neighbour's ends (short hops bounded by 1.5 x chord).
            got = float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum())
            bound = length + 1.5 * (np.linalg.norm(pa - neighbour[0]) + np.linalg.norm(pb - neighbour[-1])) + edge
            ok = np.linalg.norm(pb - pa) - 1e-9 <= got <= bound
        if not ok:
            self.warm_rejected += 1
            return None
        self.warm_paths += 1
        return p

    def snap(self, points: np.ndarray, sources: np.ndarray, targets: np.ndarray) -> np.ndarray:
        """(B, T) nearest mesh vertices of (B, T, 3) samples; the first/last column are the endpoints exactly."""
        b, t = points.shape[:2]
        _, nearest = self.mesh.kdtree.query(points.reshape(-1, 3))
        out = np.asarray(nearest, dtype=np.int64).reshape(b, t)
        # The ends are the corresponding IB vertices exactly, whatever the snapping says.
        out[:, 0] = sources
        out[:, -1] = targets
        return out

    def geodesic_matrix(self, sources: np.ndarray, targets: np.ndarray, frames: int) -> np.ndarray:
        """The paper's B x T vertex matrix M (IV.F): row j walks sources[j] -> targets[j] at equal arc steps."""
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
