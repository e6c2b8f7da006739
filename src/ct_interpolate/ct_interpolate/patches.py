"""Contact patches of an annotated keyframe: patch P, patch boundary PB, patch root PR (paper III.B, IV.C).

A patch is one labelled, connected vertex region. Annotation errors are repaired as the paper does,
by an exterior flood fill: the largest connected region of unlabelled vertices is the exterior
and every other unlabelled pocket (a hole in the annotation) becomes part of P. The boundary PB is
then walked along the oriented half-edges of the triangles lying fully inside P, so it is an ordered
closed vertex cycle, counter-clockwise about the outward normal, with no vertex having three or
more boundary neighbours (the paper's "erroneous candidates" never arise). The root PR is the
interior vertex farthest from PB along mesh edges, unless the keyframe names one.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.sparse.csgraph import dijkstra

from ct_mesh.graph import connected_components, flood_fill, vertex_adjacency
from ct_mesh.keyframe import Keyframe
from ct_mesh.mesh import ObjectMesh
from ct_mesh.topology import HalfEdges, half_edges


class PatchError(ValueError):
    """A keyframe patch that cannot be used (the message names the label and the problem)."""


@dataclass
class Patch:
    """One contact patch P of a keyframe, with its boundary cycle PB and root PR."""

    label: str
    vertices: np.ndarray  # (n,) sorted int64: the labelled vertices plus repaired holes
    boundary: np.ndarray  # (b,) int64 ordered closed cycle PB (first vertex not repeated), CCW
    root: int  # patch root PR (a vertex of `vertices`)

    def boundary_length(self, mesh: ObjectMesh) -> float:
        """Perimeter of PB in metres."""
        return cycle_length(mesh, self.boundary)


def cycle_length(mesh: ObjectMesh, cycle: np.ndarray) -> float:
    """Length in metres of a closed vertex cycle (the last vertex joins the first)."""
    if len(cycle) < 2:
        return 0.0
    p = mesh.vertices[cycle]
    return float(np.linalg.norm(np.roll(p, -1, axis=0) - p, axis=1).sum())


def extract_patches(mesh: ObjectMesh, keyframe: Keyframe) -> dict[str, Patch]:
    """Every patch present in `keyframe` on `mesh`, keyed by label name (raises PatchError).

    A listed name that no vertex carries is absent (left out), not an error.
    """
    labels = np.asarray(keyframe.labels)
    if labels.shape != (len(mesh.vertices),):
        raise PatchError(
            f"keyframe has {labels.size} labels for a mesh of {len(mesh.vertices)} vertices")
    names = list(keyframe.names)
    bad = (labels < -1) | (labels >= len(names))
    if bad.any():
        raise PatchError(
            f"labels must be -1 (no contact) or an index into the {len(names)} names; "
            f"found {int(labels[bad][0])} at vertex {int(np.flatnonzero(bad)[0])}")
    roots = dict(getattr(keyframe, "roots", {}) or {})
    for name in roots:
        if name not in names:
            raise PatchError(f"root override for unknown patch {name!r} (labels: {names})")
    out: dict[str, Patch] = {}
    for index, name in enumerate(names):
        mask = labels == index
        # A named label that no vertex carries is absent at this keyframe (e.g. the palm before it
        # touches; docs/meshes-and-keyframes.md), exactly as if the name were not listed.
        if not mask.any():
            if name in roots:
                raise PatchError(f"root override for patch {name!r}, which no vertex carries (absent)")
            continue
        out[name] = extract_patch(mesh, name, mask, roots.get(name))
    return out


def extract_patch(mesh: ObjectMesh, label: str, mask: np.ndarray, root: int | None = None) -> Patch:
    """The patch of the vertices in `mask`: holes filled, boundary cycle, root (raises PatchError)."""
    mask = np.asarray(mask, dtype=bool)
    count = int(mask.sum())
    if count == 0:
        raise PatchError(f"patch {label!r} is empty: no vertex carries this label")
    parts = connected_components(mesh, mask)
    if len(parts) > 1:
        sizes = sorted((len(p) for p in parts), reverse=True)
        raise PatchError(
            f"patch {label!r} covers {len(parts)} separate components (vertex counts {sizes[:5]}); "
            "a patch must be one connected region: relabel the extra parts")
    filled = fill_holes(mesh, mask)
    if filled.all():
        raise PatchError(f"patch {label!r} covers the whole mesh, so it has no boundary")
    boundary = patch_boundary(mesh, filled)
    if len(boundary) == 0:
        raise PatchError(
            f"patch {label!r} ({count} vertices) is too thin: no triangle has all three vertices "
            "in it, so it has no boundary cycle")
    vertices = np.flatnonzero(filled).astype(np.int64)
    if root is None:
        root = patch_root(mesh, boundary)
    else:
        root = int(root)
        if not (0 <= root < len(mesh.vertices)) or not filled[root]:
            raise PatchError(f"patch {label!r}: root override vertex {root} is not in the patch")
    return Patch(label=label, vertices=vertices, boundary=boundary, root=int(root))


def fill_holes(mesh: ObjectMesh, mask: np.ndarray) -> np.ndarray:
    """`mask` plus every unlabelled pocket except the exterior (the largest-area complement part)."""
    rest = ~mask
    if not rest.any():
        return mask.copy()
    parts = connected_components(mesh, rest)
    if len(parts) <= 1:
        return mask.copy()
    areas = [float(mesh.vertex_areas[p].sum()) for p in parts]
    exterior = parts[int(np.argmax(areas))]
    filled = np.ones(len(mesh.vertices), dtype=bool)
    filled[exterior] = False
    return filled


def patch_boundary(mesh: ObjectMesh, region: np.ndarray) -> np.ndarray:
    """PB: the outer boundary of the triangles fully inside `region`, CCW about the outward normal.

    Among several loops (parts joined only through spurs or single vertices) the longest one is
    returned; empty when no triangle lies fully inside the region.
    """
    he = half_edges(mesh)
    inside, a, b = boundary_half_edges(mesh, region)
    if len(a) == 0:
        return np.zeros(0, dtype=np.int64)
    loops = _loops_by_lookup(a, b)
    if loops is None:
        loops = _loops_by_turning(he, inside, a, b)
    lengths = [cycle_length(mesh, np.asarray(lp)) for lp in loops]
    return np.asarray(loops[int(np.argmax(lengths))], dtype=np.int64)


def boundary_half_edges(mesh: ObjectMesh, region: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(inside face mask, tails, heads) of the half-edges of region's inside triangles on its boundary."""
    he = half_edges(mesh)
    f = np.asarray(mesh.faces)
    inside = region[f].all(axis=1)
    fin = f[inside]
    a = np.concatenate([fin[:, 0], fin[:, 1], fin[:, 2]])
    b = np.concatenate([fin[:, 1], fin[:, 2], fin[:, 0]])
    if len(a) == 0:
        return inside, a, b
    twin_face, _ = he.lookup(b, a)
    on_boundary = (twin_face < 0) | ~inside[np.maximum(twin_face, 0)]
    return inside, a[on_boundary], b[on_boundary]


def _loops_by_lookup(a: np.ndarray, b: np.ndarray) -> list[list[int]] | None:
    """Boundary loops of half-edges a->b when no vertex has two outgoing ones, else None.

    Without a pinch vertex the turn of `_loops_by_turning` always ends at the one boundary
    half-edge leaving b, so the successor is found by lookup (same loops, same starts, same order).
    """
    order = np.argsort(a, kind="stable")
    tails = a[order]
    if len(tails) >= 2 and bool((tails[1:] == tails[:-1]).any()):
        return None
    j = np.minimum(np.searchsorted(tails, b), len(tails) - 1)
    succ = np.where(tails[j] == b, order[j], -1).tolist()
    tail_list = a.tolist()
    done = [False] * len(tail_list)
    loops: list[list[int]] = []
    for i in range(len(tail_list)):
        if done[i]:
            continue
        found: list[int] = []
        k = i
        while k >= 0 and not done[k]:
            done[k] = True
            found.append(tail_list[k])
            k = succ[k]
        loops.append(found)
    return loops


def _loops_by_turning(he: HalfEdges, inside: np.ndarray, a: np.ndarray, b: np.ndarray) -> list[list[int]]:
    """Boundary loops of half-edges a->b, each successor found by turning through the inside faces."""

    def next_vertex(u: int, v: int) -> int:
        # Turn around v through the inside triangles (the wedge left of u->v) until the outgoing
        # half-edge is a boundary one; this pairs edges correctly at pinch vertices.
        w = he.third(u, v)
        for _ in range(64):
            fw = he.face(w, v)
            if fw < 0 or not inside[fw]:
                return w
            w = he.third(w, v)
        return w

    successor: dict[tuple[int, int], tuple[int, int]] = {}
    for u, v in zip(a.tolist(), b.tolist()):
        successor[(u, v)] = (v, next_vertex(u, v))
    loops: list[list[int]] = []
    seen: set[tuple[int, int]] = set()
    for start in successor:
        if start in seen:
            continue
        loop: list[int] = []
        e = start
        while e not in seen and e in successor:
            seen.add(e)
            loop.append(e[0])
            e = successor[e]
        loops.append(loop)
    return loops


def enclosed_vertices(mesh: ObjectMesh, cycle: np.ndarray) -> np.ndarray:
    """Vertices strictly left of (inside) a CCW vertex cycle, found by flood fill; sorted."""
    blocked = np.zeros(len(mesh.vertices), dtype=bool)
    blocked[cycle] = True
    _, left = half_edges(mesh).lookup(cycle, np.roll(cycle, -1))
    seeds = [int(s) for s in left if s >= 0 and not blocked[s]]
    inside = np.zeros(len(mesh.vertices), dtype=bool)
    for s in seeds:
        if inside[s]:
            continue
        inside[np.asarray(flood_fill(mesh, s, blocked), dtype=np.int64)] = True
    return np.flatnonzero(inside).astype(np.int64)


def patch_root(mesh: ObjectMesh, cycle: np.ndarray) -> int:
    """PR: the enclosed vertex farthest (edge-length Dijkstra) from PB; a PB vertex if none is enclosed."""
    interior = enclosed_vertices(mesh, cycle)
    if len(interior) == 0:
        # No interior vertex: the patch is one ring wide, take the boundary vertex nearest its centre.
        p = mesh.vertices[cycle]
        return int(cycle[int(np.argmin(np.linalg.norm(p - p.mean(axis=0), axis=1)))])
    local = np.concatenate([cycle, interior])
    sub = vertex_adjacency(mesh)[local][:, local]
    dist = dijkstra(sub, directed=False, indices=np.arange(len(cycle)), min_only=True)
    d = dist[len(cycle):]
    return int(interior[int(np.argmax(np.where(np.isfinite(d), d, -1.0)))])
