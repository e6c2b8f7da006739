"""Oriented half-edge lookups, vertex-face incidence and fewest-hop paths on an ObjectMesh, cached per mesh.

Patch boundaries are walked along half-edges: because faces are counter-clockwise seen from
outside, the face owning half-edge a->b lies on the left of a->b, and a boundary traversed with
the patch on its left is counter-clockwise about the outward normal. The graph helpers (adjacency,
BFS, flood fill) live in ct_mesh.graph; this module adds the face orientation, a per-mesh cache of
derived data (solvers, lookups) and the cached edge-flip geodesic solver.
"""
from __future__ import annotations

import weakref
from typing import TYPE_CHECKING, Any

import numpy as np

from .mesh import ObjectMesh

if TYPE_CHECKING:
    from potpourri3d import EdgeFlipGeodesicSolver, GeodesicTracer

_CACHE: dict[int, tuple[weakref.ref[ObjectMesh], dict[str, Any]]] = {}


def mesh_cache(mesh: ObjectMesh) -> dict[str, Any]:
    """A per-mesh dict for derived data, dropped when the mesh is garbage collected."""
    key = id(mesh)
    entry = _CACHE.get(key)
    if entry is not None and entry[0]() is mesh:
        return entry[1]
    store: dict[str, Any] = {}

    def forget(_ref: weakref.ref[ObjectMesh]) -> None:
        _CACHE.pop(key, None)

    _CACHE[key] = (weakref.ref(mesh, forget), store)
    return store


def flip_solver(mesh: ObjectMesh) -> EdgeFlipGeodesicSolver:
    """The mesh's cached potpourri3d EdgeFlipGeodesicSolver (built on first use)."""
    store = mesh_cache(mesh)
    if "flip_solver" not in store:
        import potpourri3d as pp3d

        store["flip_solver"] = pp3d.EdgeFlipGeodesicSolver(
            np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces, dtype=np.int64))
    return store["flip_solver"]


def geodesic_tracer(mesh: ObjectMesh) -> GeodesicTracer:
    """The mesh's cached potpourri3d GeodesicTracer (straightest-geodesic exp map; built on first use)."""
    store = mesh_cache(mesh)
    if "geodesic_tracer" not in store:
        import potpourri3d as pp3d

        store["geodesic_tracer"] = pp3d.GeodesicTracer(
            np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces, dtype=np.int64))
    return store["geodesic_tracer"]


class HalfEdges:
    """Directed edge a->b -> (owning face, third vertex of that face), by sorted-key search."""

    def __init__(self, mesh: ObjectMesh) -> None:
        f = np.asarray(mesh.faces, dtype=np.int64)
        n = len(mesh.vertices)
        self._n = n
        a = np.concatenate([f[:, 0], f[:, 1], f[:, 2]])
        b = np.concatenate([f[:, 1], f[:, 2], f[:, 0]])
        c = np.concatenate([f[:, 2], f[:, 0], f[:, 1]])
        face = np.tile(np.arange(len(f), dtype=np.int64), 3)
        keys = a * n + b
        order = np.argsort(keys, kind="stable")
        self._keys = keys[order]
        self._face = face[order]
        self._third = c[order]

    def lookup(self, a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Face owning each half-edge a->b and its third vertex (-1 where no such half-edge)."""
        a = np.asarray(a, dtype=np.int64)
        b = np.asarray(b, dtype=np.int64)
        q = a * self._n + b
        idx = np.searchsorted(self._keys, q)
        idx = np.minimum(idx, len(self._keys) - 1)
        ok = self._keys[idx] == q
        face = np.where(ok, self._face[idx], -1)
        third = np.where(ok, self._third[idx], -1)
        return face, third

    def third(self, a: int, b: int) -> int:
        """Third vertex of the face left of half-edge a->b (-1 if a->b is not a half-edge)."""
        q = int(a) * self._n + int(b)
        i = int(np.searchsorted(self._keys, q))
        if i < len(self._keys) and self._keys[i] == q:
            return int(self._third[i])
        return -1

    def face(self, a: int, b: int) -> int:
        """Face left of half-edge a->b (-1 if a->b is not a half-edge)."""
        q = int(a) * self._n + int(b)
        i = int(np.searchsorted(self._keys, q))
        if i < len(self._keys) and self._keys[i] == q:
            return int(self._face[i])
        return -1


def half_edges(mesh: ObjectMesh) -> HalfEdges:
    """The cached HalfEdges of `mesh`."""
    store = mesh_cache(mesh)
    if "half_edges" not in store:
        store["half_edges"] = HalfEdges(mesh)
    return store["half_edges"]


def vertex_faces(mesh: ObjectMesh) -> tuple[np.ndarray, np.ndarray]:
    """CSR-style (indptr, face ids) of the faces around each vertex, cached."""
    store = mesh_cache(mesh)
    if "vertex_faces" not in store:
        f = np.asarray(mesh.faces, dtype=np.int64)
        owner = f.ravel()
        face = np.repeat(np.arange(len(f), dtype=np.int64), 3)
        order = np.argsort(owner, kind="stable")
        counts = np.bincount(owner, minlength=len(mesh.vertices))
        indptr = np.concatenate([[0], np.cumsum(counts)])
        store["vertex_faces"] = (indptr, face[order])
    return store["vertex_faces"]


def closest_point_on_triangles(p: np.ndarray, tri: np.ndarray) -> tuple[np.ndarray, int]:
    """Closest point to p on a stack of triangles (K,3,3); returns (point, triangle index)."""
    tri = np.asarray(tri, dtype=np.float64)
    points, index = closest_points_on_triangle_groups(
        np.asarray(p, dtype=np.float64)[None], tri, np.zeros(len(tri), dtype=np.int64))
    return points[0], int(index[0])


def _cross(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Row-wise cross product of (K,3) arrays, the same arithmetic as np.cross without its overhead."""
    out = np.empty_like(u)
    out[:, 0] = u[:, 1] * v[:, 2] - u[:, 2] * v[:, 1]
    out[:, 1] = u[:, 2] * v[:, 0] - u[:, 0] * v[:, 2]
    out[:, 2] = u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0]
    return out


def closest_points_on_triangle_groups(points: np.ndarray, tri: np.ndarray,
                                      group: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For each point g (G,3), the closest point on its triangles tri[group == g] (K,3,3), all at once.

    `group` (K,) is sorted and names every g at least once. Returns (closest points (G,3), index of
    the triangle within its group (G,)); ties go to the first triangle and candidate, as one
    closest_point_on_triangles call per group would.
    """
    group = np.asarray(group, dtype=np.int64)
    p = points[group]
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    ab, ac = b - a, c - a
    n = _cross(ab, ac)
    nn = np.einsum("ij,ij->i", n, n)
    safe = np.where(nn > 0, nn, 1.0)
    # Candidate 1: the projection into each plane, valid where its barycentrics are inside.
    q = p - (np.einsum("ij,ij->i", p - a, n) / safe)[:, None] * n
    v = np.einsum("ij,ij->i", _cross(q - a, ac), n) / safe
    w = np.einsum("ij,ij->i", _cross(ab, q - a), n) / safe
    inside = (nn > 0) & (v >= 0) & (w >= 0) & (v + w <= 1)
    cands = [np.where(inside[:, None], q, np.inf)]
    # Candidates 2-4: the nearest point of each edge.
    for s0, e0 in ((a, b), (b, c), (c, a)):
        se = e0 - s0
        ll = np.einsum("ij,ij->i", se, se)
        t = np.clip(np.einsum("ij,ij->i", p - s0, se) / np.where(ll > 0, ll, 1.0), 0.0, 1.0)
        cands.append(s0 + t[:, None] * se)
    allc = np.stack(cands, axis=1)  # (K, 4, 3)
    d = np.linalg.norm(allc - p[:, None, :], axis=2).ravel()
    # First minimum of each group in row-major (triangle, candidate) order.
    flat = np.arange(len(d))
    order = np.lexsort((flat, d, np.repeat(group, 4)))
    starts = np.searchsorted(np.repeat(group, 4)[order], np.arange(len(points)))
    best = order[starts]
    k = best // 4
    first = np.searchsorted(group, np.arange(len(points)))
    return allc[k, best % 4].copy(), k - first


def hop_paths(mesh: ObjectMesh, a: np.ndarray, b: np.ndarray, max_levels: int = 24) -> list[np.ndarray]:
    """Fewest-hop vertex paths a[j]..b[j] for many short pairs at once (one vectorised BFS per level).

    Frame reconstruction needs a path between every pair of cyclic IB(t) neighbours, a few hops
    apart; one ct_mesh.graph.shortest_vertex_path call each costs O(V) set-up, this costs O(path
    neighbourhood). Pairs not joined within `max_levels` hops fall back to shortest_vertex_path.
    """
    a = np.asarray(a, dtype=np.int64)
    b = np.asarray(b, dtype=np.int64)
    if not len(a):
        return _hop_search(mesh, a, b, max_levels)
    hops, mid, far = _short_hops(mesh, a, b, max_levels)
    out: list[np.ndarray] = [np.zeros(0, dtype=np.int64)] * len(a)
    for j in np.flatnonzero(hops == 0).tolist():
        out[j] = np.array([a[j]], dtype=np.int64)
    for j in np.flatnonzero(hops == 1).tolist():
        out[j] = np.array([a[j], b[j]], dtype=np.int64)
    for j in np.flatnonzero(hops == 2).tolist():
        out[j] = np.array([a[j], mid[j], b[j]], dtype=np.int64)
    for j, p in far.items():
        out[j] = p
    return out


def hop_walk(mesh: ObjectMesh, a: np.ndarray, b: np.ndarray, max_levels: int = 24) -> tuple[np.ndarray, np.ndarray]:
    """hop_paths joined head to tail without each path's last vertex: (walk, where each pair's piece starts).

    The same vertices as np.concatenate([p[:-1] for p in hop_paths(mesh, a, b)]), built without a
    Python step per pair (frame reconstruction joins a few hundred pairs per frame). The second
    array (len(a) + 1,) holds the offsets of the pieces.
    """
    a = np.asarray(a, dtype=np.int64)
    b = np.asarray(b, dtype=np.int64)
    if not len(a):
        return np.zeros(0, dtype=np.int64), np.zeros(1, dtype=np.int64)
    hops, mid, far = _short_hops(mesh, a, b, max_levels)
    lengths = hops.copy()
    for j, p in far.items():
        lengths[j] = max(len(p) - 1, 0)
    offsets = np.concatenate([[0], np.cumsum(lengths)])
    walk = np.empty(int(offsets[-1]), dtype=np.int64)
    starts = offsets[:-1]
    short = (hops == 1) | (hops == 2)
    walk[starts[short]] = a[short]
    two = hops == 2
    walk[starts[two] + 1] = mid[two]
    for j, p in far.items():
        walk[offsets[j]:offsets[j + 1]] = p[:-1]
    return walk, offsets


def _short_hops(mesh: ObjectMesh, a: np.ndarray, b: np.ndarray,
                max_levels: int) -> tuple[np.ndarray, np.ndarray, dict[int, np.ndarray]]:
    """Per pair: hops (0 same, 1 an edge, 2 one common neighbour, -1 farther), that neighbour, far paths.

    Dense IB points are mostly one or two hops apart: those are answered directly (an edge lookup,
    the common neighbour nearest the chord's midpoint) and only the rest is searched (halves the cost).
    """
    from .graph import vertex_adjacency

    he = half_edges(mesh)
    hops = np.full(len(a), -1, dtype=np.int64)
    mid_of = np.full(len(a), -1, dtype=np.int64)
    same = a == b
    adjacent = (he.lookup(a, b)[0] >= 0) & ~same
    hops[same] = 0
    hops[adjacent] = 1
    far: dict[int, np.ndarray] = {}
    rest = np.flatnonzero(~same & ~adjacent)
    if rest.size:
        adj = vertex_adjacency(mesh)
        ra, rb = a[rest], b[rest]
        starts = adj.indptr[ra]
        counts = adj.indptr[ra + 1] - starts
        offs = np.repeat(starts - (np.cumsum(counts) - counts), counts) + np.arange(int(counts.sum()))
        mid = adj.indices[offs].astype(np.int64)
        owner = np.repeat(np.arange(len(rest)), counts)
        ok = he.lookup(mid, rb[owner])[0] >= 0
        # Among common neighbours keep the one nearest the chord's midpoint.
        x = mesh.vertices
        dist = np.linalg.norm(x[mid] - 0.5 * (x[ra[owner]] + x[rb[owner]]), axis=1)
        dist[~ok] = np.inf
        order = np.lexsort((dist, owner))
        first = order[np.concatenate([[True], owner[order][1:] != owner[order][:-1]])]
        two = np.zeros(len(rest), dtype=bool)
        best = np.full(len(rest), -1, dtype=np.int64)
        hit = np.isfinite(dist[first])
        two[owner[first][hit]] = True
        best[owner[first][hit]] = mid[first][hit]
        hops[rest[two]] = 2
        mid_of[rest[two]] = best[two]
        far_idx = rest[~two]
        if far_idx.size:
            for j, p in zip(far_idx.tolist(), _hop_search(mesh, a[far_idx], b[far_idx], max_levels)):
                far[j] = p
    return hops, mid_of, far


def _hop_search(mesh: ObjectMesh, a: np.ndarray, b: np.ndarray, max_levels: int) -> list[np.ndarray]:
    """Level-synchronous BFS for all pairs at once (see hop_paths)."""
    from .graph import shortest_vertex_path, vertex_adjacency

    n = len(mesh.vertices)
    adj = vertex_adjacency(mesh)
    indptr, indices = adj.indptr, adj.indices
    pairs = np.arange(len(a), dtype=np.int64)
    seen_keys = [pairs * n + a]
    seen_parent = [a.copy()]
    done = a == b
    visited = np.sort(seen_keys[0])
    fp, fv = pairs[~done], a[~done]
    for _ in range(max_levels):
        if fp.size == 0:
            break
        starts = indptr[fv]
        counts = indptr[fv + 1] - starts
        total = int(counts.sum())
        offs = np.repeat(starts - (np.cumsum(counts) - counts), counts) + np.arange(total)
        nb = indices[offs].astype(np.int64)
        npair = np.repeat(fp, counts)
        npar = np.repeat(fv, counts)
        key = npair * n + nb
        # Among equal-hop parents prefer the one nearest the chord a-b: on regular grids many
        # fewest-hop paths exist and the first one found zigzags away from the straight line.
        pa, pb = mesh.vertices[a[npair]], mesh.vertices[b[npair]]
        ab = pb - pa
        ap = mesh.vertices[npar] - pa
        t = np.clip(np.einsum("ij,ij->i", ap, ab) / np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-30), 0, 1)
        off = np.linalg.norm(ap - t[:, None] * ab, axis=1)
        order = np.lexsort((off, key))
        key, nb, npair, npar = key[order], nb[order], npair[order], npar[order]
        key_u, first = np.unique(key, return_index=True)
        pos = np.searchsorted(visited, key_u)
        pos = np.minimum(pos, len(visited) - 1)
        new = visited[pos] != key_u
        key_u, first = key_u[new], first[new]
        if key_u.size == 0:
            break
        seen_keys.append(key_u)
        seen_parent.append(npar[first])
        visited = np.sort(np.concatenate([visited, key_u]))
        vp, vv = npair[first], nb[first]
        done[vp[vv == b[vp]]] = True
        keep = ~done[vp]
        fp, fv = vp[keep], vv[keep]
    keys = np.concatenate(seen_keys)
    parent = np.concatenate(seen_parent)
    order = np.argsort(keys)
    keys, parent = keys[order], parent[order]
    # Walk back from every reached b to its a, all pairs in step.
    reached = np.flatnonzero(done)
    steps = [b[reached]]
    cur = b[reached].copy()
    active = cur != a[reached]
    while active.any():
        q = reached[active] * n + cur[active]
        cur = cur.copy()
        cur[active] = parent[np.searchsorted(keys, q)]
        steps.append(cur.copy())
        active = cur != a[reached]
    back = np.stack(steps, axis=1)  # (pairs, S): b back to a, then padded with a
    lengths = np.argmax(back == a[reached][:, None], axis=1) + 1
    out: list[np.ndarray] = [np.zeros(0, dtype=np.int64)] * len(a)
    for row, j in enumerate(reached.tolist()):
        out[j] = back[row, :lengths[row]][::-1]
    for j in np.flatnonzero(~done).tolist():
        out[j] = shortest_vertex_path(mesh, int(a[j]), int(b[j]))
    return out
