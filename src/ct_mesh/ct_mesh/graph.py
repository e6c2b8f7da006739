"""The mesh's vertex-edge graph: adjacency, components, hop and length shortest paths, flood fill."""

from __future__ import annotations

from typing import SupportsInt

import numpy as np
import numpy.typing as npt
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components as _cc
from scipy.sparse.csgraph import dijkstra

from .mesh import ObjectMesh

_CACHE_KEY = "_ct_vertex_adjacency"


class GraphError(ValueError):
    """A graph query that has no answer (no path, vertex out of range)."""


def vertex_adjacency(mesh: ObjectMesh) -> sp.csr_matrix:
    """Symmetric V x V CSR matrix with edge lengths (metres) as data; cached on the mesh."""
    cached = mesh.__dict__.get(_CACHE_KEY)
    if cached is not None:
        return cached
    e = mesh.edges
    n = mesh.vertex_count
    # Zero-length edges (coincident vertices) would read as "no edge" to csgraph.
    w = np.maximum(mesh.edge_lengths, 1e-12)
    adj = sp.coo_matrix((np.concatenate([w, w]), (np.concatenate([e[:, 0], e[:, 1]]),
                                                  np.concatenate([e[:, 1], e[:, 0]]))),
                        shape=(n, n)).tocsr()
    adj.sort_indices()
    mesh.__dict__[_CACHE_KEY] = adj  # frozen dataclass: cache like functools.cached_property does
    return adj


def _check_vertex(mesh: ObjectMesh, v: SupportsInt, what: str) -> int:
    index = int(v)
    if not 0 <= index < mesh.vertex_count:
        raise GraphError(f"{what} vertex {index} is out of range [0, {mesh.vertex_count})")
    return index


def _as_mask(mesh: ObjectMesh, sel: npt.ArrayLike, what: str) -> np.ndarray:
    """A (V,) bool mask from a bool mask or an index array."""
    arr = np.asarray(sel)
    if arr.dtype == bool:
        if arr.shape != (mesh.vertex_count,):
            raise GraphError(f"{what} mask must have shape ({mesh.vertex_count},), got {arr.shape}")
        return arr
    mask = np.zeros(mesh.vertex_count, dtype=bool)
    idx = arr.astype(np.int64).ravel()
    if idx.size and (idx.min() < 0 or idx.max() >= mesh.vertex_count):
        raise GraphError(f"{what} contains vertex indices outside [0, {mesh.vertex_count})")
    mask[idx] = True
    return mask


def neighbours(mesh: ObjectMesh, v: int) -> np.ndarray:
    """Sorted indices of the vertices sharing an edge with vertex v."""
    v = _check_vertex(mesh, v, "neighbours of")
    adj = vertex_adjacency(mesh)
    return adj.indices[adj.indptr[v]:adj.indptr[v + 1]].astype(np.int64)


def connected_components(mesh: ObjectMesh, vertex_mask: npt.ArrayLike) -> list[np.ndarray]:
    """Edge-connected groups of the selected vertices (bool mask or indices), largest first, each sorted."""
    mask = _as_mask(mesh, vertex_mask, "vertex_mask")
    idx = np.flatnonzero(mask)
    if idx.size == 0:
        return []
    if idx.size * 8 > mask.size:
        # A large selection (the unlabelled rest of a mesh, for the exterior fill): slicing the
        # adjacency sorts its column indices (30 ms at 41k vertices); the graph of the mesh edges
        # with both ends selected, built in O(V + E), gives the same groups in a few ms.
        e = mesh.edges
        keep = mask[e[:, 0]] & mask[e[:, 1]]
        graph = sp.csr_matrix((np.ones(int(keep.sum()), dtype=np.int8), (e[keep, 0], e[keep, 1])),
                              shape=(mask.size, mask.size))
        _, full = _cc(graph, directed=False)
        _, lab = np.unique(full[idx], return_inverse=True)
        n = int(lab.max()) + 1
    else:
        sub = vertex_adjacency(mesh)[idx][:, idx]
        n, lab = _cc(sub, directed=False)
    order = np.argsort(lab, kind="stable")
    groups = np.split(idx[order], np.cumsum(np.bincount(lab, minlength=n))[:-1])
    groups.sort(key=lambda g: (-len(g), int(g[0])))
    return [g.astype(np.int64) for g in groups]


def _expand(indptr: np.ndarray, indices: np.ndarray, frontier: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """All (neighbour, parent) pairs of the frontier vertices, vectorised over CSR rows."""
    starts = indptr[frontier]
    counts = indptr[frontier + 1] - starts
    total = int(counts.sum())
    parents = np.repeat(frontier, counts)
    offs = np.repeat(starts - (np.cumsum(counts) - counts), counts) + np.arange(total)
    return indices[offs], parents


def shortest_vertex_path(mesh: ObjectMesh, a: int, b: int, allowed: npt.ArrayLike | None = None) -> np.ndarray:
    """Fewest-hops vertex path a..b (inclusive) by bidirectional BFS over mesh edges.

    `allowed` (bool mask or indices) restricts the vertices the path may pass through; a and b
    themselves are always permitted. Raises GraphError if b cannot be reached.
    """
    a = _check_vertex(mesh, a, "start")
    b = _check_vertex(mesh, b, "end")
    if a == b:
        return np.array([a], dtype=np.int64)
    adj = vertex_adjacency(mesh)
    indptr, indices = adj.indptr, adj.indices
    n = mesh.vertex_count
    ok = np.ones(n, dtype=bool) if allowed is None else _as_mask(mesh, allowed, "allowed").copy()
    ok[a] = ok[b] = True
    par = [np.full(n, -1, dtype=np.int64), np.full(n, -1, dtype=np.int64)]
    par[0][a], par[1][b] = a, b
    front = [np.array([a], dtype=np.int64), np.array([b], dtype=np.int64)]
    while len(front[0]) and len(front[1]):
        # Grow the smaller frontier by one full level; the first level that touches the other
        # side's visited set yields a shortest path through any touching vertex.
        s = 0 if len(front[0]) <= len(front[1]) else 1
        nb, pa = _expand(indptr, indices, front[s])
        keep = ok[nb] & (par[s][nb] < 0)
        nb, pa = nb[keep], pa[keep]
        uniq, first = np.unique(nb, return_index=True)
        par[s][uniq] = pa[first]
        meet = uniq[par[1 - s][uniq] >= 0]
        if meet.size:
            x = int(meet[0])
            left = [x]
            while left[-1] != a:
                left.append(int(par[0][left[-1]]))
            right = []
            y = x
            while y != b:
                y = int(par[1][y])
                right.append(y)
            return np.array(left[::-1] + right, dtype=np.int64)
        front[s] = uniq
    raise GraphError(f"no vertex path from {a} to {b} through the allowed vertices")


def dijkstra_path(mesh: ObjectMesh, a: int, b: int, allowed: npt.ArrayLike | None = None) -> np.ndarray:
    """Shortest edge-length-weighted vertex path a..b (inclusive); `allowed` as in shortest_vertex_path."""
    a = _check_vertex(mesh, a, "start")
    b = _check_vertex(mesh, b, "end")
    if a == b:
        return np.array([a], dtype=np.int64)
    adj = vertex_adjacency(mesh)
    if allowed is not None:
        ok = _as_mask(mesh, allowed, "allowed").copy()
        ok[a] = ok[b] = True
        d = sp.diags(ok.astype(np.float64))
        adj = (d @ adj @ d).tocsr()
        adj.eliminate_zeros()
    _, pred = dijkstra(adj, directed=False, indices=a, return_predecessors=True)
    if pred[b] < 0:
        raise GraphError(f"no vertex path from {a} to {b} through the allowed vertices")
    path = [b]
    while path[-1] != a:
        path.append(int(pred[path[-1]]))
    return np.array(path[::-1], dtype=np.int64)


def path_length(mesh: ObjectMesh, path: np.ndarray) -> float:
    """Sum of the straight segment lengths (metres) along a vertex path."""
    p = mesh.vertices[np.asarray(path, dtype=np.int64)]
    return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum())


def flood_fill(mesh: ObjectMesh, seed: npt.ArrayLike, blocked_mask: npt.ArrayLike, as_mask: bool = False) -> np.ndarray:
    """Sorted vertex indices reachable from seed(s) along edges without entering blocked vertices.

    `seed` is one vertex or several; blocked seeds are themselves excluded (so an all-blocked seed
    gives an empty result). `blocked_mask` is a (V,) bool mask or an index array. With
    as_mask=True a (V,) bool mask is returned instead of indices.
    """
    blocked = _as_mask(mesh, blocked_mask, "blocked_mask")
    seeds = np.atleast_1d(np.asarray(seed, dtype=np.int64)).ravel()
    for s in seeds:
        _check_vertex(mesh, s, "seed")
    adj = vertex_adjacency(mesh)
    reached = blocked.copy()  # blocked vertices act as already visited
    front = np.unique(seeds[~blocked[seeds]])
    out = np.zeros(mesh.vertex_count, dtype=bool)
    out[front] = True
    reached[front] = True
    while front.size:
        nb, _ = _expand(adj.indptr, adj.indices, front)
        nb = np.unique(nb[~reached[nb]])
        reached[nb] = True
        out[nb] = True
        front = nb
    return out if as_mask else np.flatnonzero(out).astype(np.int64)
