"""Object meshes: the immutable ObjectMesh, file loading/saving, validation and explicit repair."""

from __future__ import annotations

import argparse
import hashlib
import sys
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import breadth_first_order, connected_components
from scipy.spatial import cKDTree

from . import fileio
from .commands import run_command

# Bounding-box diagonals outside this range suggest the file is not in metres.
MAX_DIAGONAL_M = 2.0
MIN_DIAGONAL_M = 0.005
_EXAMPLES = 5  # how many offending indices a message lists


class MeshError(ValueError):
    """A mesh that cannot be used as is (the message names the file and every problem)."""


@dataclass(frozen=True, eq=False)
class ObjectMesh:
    """A triangle mesh in metres; faces counter-clockwise seen from outside. Arrays are read-only.

    Equality and hashing are by identity (caches key on it); compare `content_hash` for content.
    """

    vertices: np.ndarray  # (V,3) float64 metres
    faces: np.ndarray  # (F,3) int64
    uri: str = ""

    def __post_init__(self) -> None:
        v = np.array(self.vertices, dtype=np.float64, copy=True, order="C")
        f = np.array(self.faces, dtype=np.int64, copy=True, order="C")
        if f.size == 0:
            f = f.reshape(0, 3)
        if v.ndim != 2 or v.shape[1] != 3:
            raise MeshError(f"{self.uri or 'mesh'}: vertices must have shape (V, 3), got {v.shape}")
        if f.ndim != 2 or f.shape[1] != 3:
            raise MeshError(f"{self.uri or 'mesh'}: faces must have shape (F, 3), got {f.shape}")
        if f.size and (f.min() < 0 or f.max() >= len(v)):
            raise MeshError(
                f"{self.uri or 'mesh'}: face indices must lie in [0, {len(v)}), "
                f"found range [{f.min()}, {f.max()}]")
        v.setflags(write=False)
        f.setflags(write=False)
        object.__setattr__(self, "vertices", v)
        object.__setattr__(self, "faces", f)

    def __repr__(self) -> str:
        return f"ObjectMesh(V={len(self.vertices)}, F={len(self.faces)}, uri={self.uri!r})"

    @property
    def vertex_count(self) -> int:
        """Number of vertices V."""
        return len(self.vertices)

    @property
    def face_count(self) -> int:
        """Number of faces F."""
        return len(self.faces)

    @cached_property
    def _face_cross(self) -> np.ndarray:
        t = self.vertices[self.faces]
        return np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])

    @cached_property
    def face_normals(self) -> np.ndarray:
        """(F,3) unit face normals (zero for degenerate faces)."""
        c = self._face_cross
        n = np.linalg.norm(c, axis=1, keepdims=True)
        out = np.divide(c, n, out=np.zeros_like(c), where=n > 0)
        out.setflags(write=False)
        return out

    @cached_property
    def face_areas(self) -> np.ndarray:
        """(F,) face areas in m^2."""
        out = 0.5 * np.linalg.norm(self._face_cross, axis=1)
        out.setflags(write=False)
        return out

    @cached_property
    def vertex_normals(self) -> np.ndarray:
        """(V,3) unit vertex normals, area-weighted mean of adjacent face normals."""
        acc = np.zeros_like(self.vertices)
        for k in range(3):
            np.add.at(acc, self.faces[:, k], self._face_cross)
        n = np.linalg.norm(acc, axis=1, keepdims=True)
        out = np.divide(acc, n, out=np.zeros_like(acc), where=n > 0)
        out.setflags(write=False)
        return out

    @cached_property
    def vertex_areas(self) -> np.ndarray:
        """(V,) one third of the area of the faces around each vertex (m^2)."""
        a = np.repeat(self.face_areas / 3.0, 3)
        out = np.bincount(self.faces.ravel(), weights=a, minlength=len(self.vertices))
        out.setflags(write=False)
        return out

    @cached_property
    def edges(self) -> np.ndarray:
        """(E,2) unique undirected edges, each row sorted (low index first), rows sorted."""
        e = np.concatenate([self.faces[:, [0, 1]], self.faces[:, [1, 2]], self.faces[:, [2, 0]]])
        e = np.unique(np.sort(e, axis=1), axis=0)
        out = e.reshape(-1, 2).astype(np.int64)
        out.setflags(write=False)
        return out

    @cached_property
    def edge_lengths(self) -> np.ndarray:
        """(E,) lengths of `edges` in metres."""
        out = np.linalg.norm(self.vertices[self.edges[:, 0]] - self.vertices[self.edges[:, 1]], axis=1)
        out.setflags(write=False)
        return out

    @cached_property
    def mean_edge_length(self) -> float:
        """Mean edge length in metres."""
        return float(self.edge_lengths.mean()) if len(self.edge_lengths) else 0.0

    @cached_property
    def content_hash(self) -> str:
        """'sha256:' + hex digest of vertices (float64 LE bytes) then faces (int64 LE bytes)."""
        h = hashlib.sha256()
        h.update(np.ascontiguousarray(self.vertices, dtype="<f8").tobytes())
        h.update(np.ascontiguousarray(self.faces, dtype="<i8").tobytes())
        return "sha256:" + h.hexdigest()

    @cached_property
    def kdtree(self) -> cKDTree:
        """scipy cKDTree over the vertices (for nearest-vertex snapping)."""
        return cKDTree(self.vertices)

    @cached_property
    def bounds(self) -> np.ndarray:
        """(2,3) axis-aligned bounding box: [min, max] in metres."""
        if len(self.vertices) == 0:
            return np.zeros((2, 3))
        return np.stack([self.vertices.min(axis=0), self.vertices.max(axis=0)])

    @property
    def bbox_diagonal(self) -> float:
        """Length of the bounding-box diagonal in metres."""
        return float(np.linalg.norm(self.bounds[1] - self.bounds[0]))

    @property
    def surface_area(self) -> float:
        """Total surface area in m^2."""
        return float(self.face_areas.sum())

    @cached_property
    def signed_volume(self) -> float:
        """Signed enclosed volume in m^3 (positive when faces are oriented outward)."""
        t = self.vertices[self.faces]
        return float(np.einsum("ij,ij->i", t[:, 0], np.cross(t[:, 1], t[:, 2])).sum() / 6.0)

    def closest_vertices(self, points: np.ndarray) -> np.ndarray:
        """Indices of the nearest vertex to each point ((N,3) -> (N,), or (3,) -> scalar)."""
        _, idx = self.kdtree.query(np.asarray(points, dtype=np.float64))
        return np.asarray(idx, dtype=np.int64)

    def transformed(self, matrix: np.ndarray) -> ObjectMesh:
        """A new mesh with vertices mapped by a 4x4 rigid/affine transform (faces flipped if mirrored)."""
        m = np.asarray(matrix, dtype=np.float64)
        v = self.vertices @ m[:3, :3].T + m[:3, 3]
        f = self.faces if np.linalg.det(m[:3, :3]) >= 0 else self.faces[:, ::-1]
        return ObjectMesh(v, f, self.uri)

    def to_open3d(self):
        """An open3d.geometry.TriangleMesh copy (for Open3D algorithms)."""
        import open3d as o3d

        # Copies: Open3D refuses read-only buffers and must not alias this mesh's arrays.
        return o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(np.array(self.vertices)),
                                         o3d.utility.Vector3iVector(self.faces.astype(np.int32)))

    @staticmethod
    def from_open3d(mesh, uri: str = "") -> ObjectMesh:
        """An ObjectMesh from an open3d.geometry.TriangleMesh."""
        return ObjectMesh(np.asarray(mesh.vertices), np.asarray(mesh.triangles), uri)


# ---------------------------------------------------------------- files


def _path_of(path: str | Path) -> Path:
    s = str(path)
    if s.startswith("file://"):
        s = s[len("file://"):]
    return Path(s).expanduser()


def _read_any(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    if not path.exists():
        raise MeshError(f"{path}: mesh file does not exist")
    ext = path.suffix.lower()
    try:
        if ext == ".ply":
            ply = fileio.read_ply(path)
            v = np.stack([ply.vertex["x"], ply.vertex["y"], ply.vertex["z"]], axis=1).astype(np.float64)
            colors = None
            if all(c in ply.vertex for c in ("red", "green", "blue")):
                colors = np.stack([ply.vertex[c] for c in ("red", "green", "blue")], axis=1)
                colors = colors.astype(np.uint8) if colors.dtype == np.uint8 else \
                    np.clip(np.round(colors * (255.0 if colors.max() <= 1.0 else 1.0)), 0, 255).astype(np.uint8)
            return v, ply.faces, colors
        if ext == ".obj":
            v, f, colors = fileio.read_obj(path)
            if colors is not None:
                colors = np.clip(np.round(colors * 255.0), 0, 255).astype(np.uint8)
            return v, f, colors
        if ext == ".stl":
            v, f = fileio.read_stl(path)
            return v, f, None
    except fileio.MeshFormatError as exc:
        raise MeshError(str(exc)) from None
    except OSError as exc:
        raise MeshError(f"{path}: cannot read mesh file ({exc.strerror or type(exc).__name__})") from None
    except (ValueError, IndexError) as exc:  # their messages may quote the file: the type only
        raise MeshError(f"{path}: cannot parse mesh file ({type(exc).__name__})") from None
    raise MeshError(f"{path}: unsupported mesh format {ext!r} (use .ply, .obj or .stl)")


def load_mesh(path: str | Path, validate: bool = True) -> ObjectMesh:
    """Load a PLY/OBJ/STL mesh (metres) exactly as stored; with validate=True raise MeshError on problems."""
    p = _path_of(path)
    v, f, _ = _read_any(p)
    if len(f) == 0:
        raise MeshError(f"{p}: mesh file has no faces (a point cloud is not an object mesh)")
    mesh = ObjectMesh(v, f, str(p.resolve()))
    if validate:
        check_mesh(mesh)
    return mesh


def load_vertex_colors(path: str | Path) -> np.ndarray | None:
    """Per-vertex colours (V,3) uint8 stored in a PLY/OBJ mesh file, or None if it has none."""
    return _read_any(_path_of(path))[2]


def save_mesh(mesh: ObjectMesh, path: str | Path, vertex_colors: np.ndarray | None = None) -> None:
    """Write a mesh as PLY (binary, float64), OBJ (exact decimal) or STL (float32); colours: (V,3) uint8 or 0..1."""
    p = _path_of(path)
    ext = p.suffix.lower()
    if ext == ".ply":
        fileio.write_ply(p, mesh.vertices, mesh.faces, vertex_colors)
    elif ext == ".obj":
        fileio.write_obj(p, mesh.vertices, mesh.faces, vertex_colors)
    elif ext == ".stl":
        if vertex_colors is not None:
            raise MeshError(f"{p}: STL cannot store vertex colours; use .ply or .obj")
        fileio.write_stl(p, mesh.vertices, mesh.faces)
    else:
        raise MeshError(f"{p}: unsupported mesh format {ext!r} (use .ply, .obj or .stl)")


# ---------------------------------------------------------------- topology helpers


def _examples(items) -> str:
    items = list(items)
    shown = ", ".join(str(tuple(int(x) for x in i) if np.ndim(i) else int(i)) for i in items[:_EXAMPLES])
    return shown + (", ..." if len(items) > _EXAMPLES else "")


@dataclass
class _EdgeTopology:
    keys: np.ndarray  # (H,2) sorted vertex pair per half-edge
    half_from: np.ndarray  # (H,) start vertex of each half-edge
    face_of: np.ndarray  # (H,) face of each half-edge
    order: np.ndarray  # half-edges sorted by key
    group_start: np.ndarray  # start index (into order) of each unique edge
    group_count: np.ndarray  # number of half-edges per unique edge
    unique_keys: np.ndarray  # (E,2)


def _edge_topology(faces: np.ndarray) -> _EdgeTopology:
    f = faces
    a = np.concatenate([f[:, 0], f[:, 1], f[:, 2]])
    b = np.concatenate([f[:, 1], f[:, 2], f[:, 0]])
    face_of = np.tile(np.arange(len(f)), 3)
    keys = np.stack([np.minimum(a, b), np.maximum(a, b)], axis=1)
    order = np.lexsort((keys[:, 1], keys[:, 0]))
    sk = keys[order]
    if len(sk):
        new = np.ones(len(sk), dtype=bool)
        new[1:] = np.any(sk[1:] != sk[:-1], axis=1)
        starts = np.flatnonzero(new)
    else:
        starts = np.zeros(0, dtype=np.int64)
    counts = np.diff(np.append(starts, len(sk)))
    return _EdgeTopology(keys, a, face_of, order, starts, counts, sk[starts])


def _corner_fans(faces: np.ndarray, topo: _EdgeTopology) -> np.ndarray:
    """Fan label of every corner (corner c = local_index * F + face): corners around one vertex
    joined across manifold edges share a label."""
    nf = len(faces)
    two = topo.group_count == 2
    h1 = topo.order[topo.group_start[two]]
    h2 = topo.order[topo.group_start[two] + 1]

    def end_corner(h):
        return ((h // nf + 1) % 3) * nf + h % nf

    # Half-edge h = local_index * F + face starts at corner h; join the two corners that sit on
    # the same vertex at each end of the shared edge.
    same_start = topo.half_from[h1] == topo.half_from[h2]
    rows = np.concatenate([h1, end_corner(h1)])
    cols = np.concatenate([np.where(same_start, h2, end_corner(h2)),
                           np.where(same_start, end_corner(h2), h2)])
    g = sp.coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(3 * nf, 3 * nf))
    return connected_components(g, directed=False)[1]


def _nonmanifold_vertices(faces: np.ndarray, topo: _EdgeTopology, n_vertices: int) -> np.ndarray:
    """Vertices whose faces do not form one fan (two cones touching at a vertex, etc.)."""
    if len(faces) == 0:
        return np.zeros(0, dtype=np.int64)
    lab = _corner_fans(faces, topo)
    pairs = np.unique(np.stack([faces.T.ravel(), lab], axis=1), axis=0)
    fans = np.bincount(pairs[:, 0], minlength=n_vertices)
    bad = np.flatnonzero(fans > 1)
    # Vertices on edges with more than two faces are reported as non-manifold edges instead.
    over = topo.unique_keys[topo.group_count > 2].ravel()
    return np.setdiff1d(bad, over)


def _vertex_components(n_vertices: int, faces: np.ndarray) -> tuple[int, np.ndarray]:
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]]])
    g = sp.coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n_vertices, n_vertices))
    return connected_components(g, directed=False)


def _degenerate_faces(mesh: ObjectMesh) -> np.ndarray:
    f = mesh.faces
    repeated = (f[:, 0] == f[:, 1]) | (f[:, 1] == f[:, 2]) | (f[:, 2] == f[:, 0])
    # Relative to the median edge, not the bounding box: one far-away vertex (1e30) must not make
    # every face "degenerate".
    v = mesh.vertices
    edges = np.linalg.norm(v[f[:, [1, 2, 0]]] - v[f], axis=2) if len(f) else np.zeros((0, 3))
    scale = float(np.median(edges)) if edges.size and np.isfinite(edges).all() else mesh.bbox_diagonal
    tol = 1e-12 * max(scale, 1e-9) ** 2
    return np.flatnonzero(repeated | (mesh.face_areas <= tol))


def _duplicate_faces(faces: np.ndarray) -> np.ndarray:
    if len(faces) == 0:
        return np.zeros(0, dtype=np.int64)
    _, first = np.unique(np.sort(faces, axis=1), axis=0, return_index=True)
    keep = np.zeros(len(faces), dtype=bool)
    keep[first] = True
    return np.flatnonzero(~keep)


# ---------------------------------------------------------------- validation


_VALID_KEY = "_ct_validated_clean"


def is_known_valid(mesh: ObjectMesh) -> bool:
    """True if validate_mesh (or load_mesh, check_mesh) found this mesh closed, manifold and oriented."""
    return bool(mesh.__dict__.get(_VALID_KEY, False))


def validate_mesh(mesh: ObjectMesh) -> list[str]:
    """Every problem that makes the mesh unusable as a closed, oriented, metric object surface."""
    problems: list[str] = []
    v, f = mesh.vertices, mesh.faces
    if len(v) == 0 or len(f) == 0:
        return [f"empty mesh ({len(v)} vertices, {len(f)} faces)"]
    bad_coord = np.flatnonzero(~np.all(np.isfinite(v), axis=1))
    if len(bad_coord):
        problems.append(f"{len(bad_coord)} vertices with NaN/inf coordinates, e.g. vertices "
                        f"{_examples(bad_coord)}")
        return problems  # nothing geometric below is meaningful
    unref = np.setdiff1d(np.arange(len(v)), f.ravel())
    if len(unref):
        problems.append(f"{len(unref)} unreferenced vertices (used by no face), e.g. vertices "
                        f"{_examples(unref)}")
    degen = _degenerate_faces(mesh)
    if len(degen):
        problems.append(f"{len(degen)} degenerate faces (zero area or repeated vertex), e.g. faces "
                        f"{_examples(degen)}")
    dup = _duplicate_faces(f)
    if len(dup):
        problems.append(f"{len(dup)} duplicate faces (same three vertices as an earlier face), e.g. faces "
                        f"{_examples(dup)}")
    # Faces with a repeated vertex are already reported; their self-loop edges would only add noise.
    f = f[(f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 2] != f[:, 0])]
    topo = _edge_topology(f)
    over = topo.unique_keys[topo.group_count > 2]
    if len(over):
        problems.append(f"{len(over)} non-manifold edges (shared by more than 2 faces), e.g. edges "
                        f"{_examples(over)}")
    boundary = topo.unique_keys[topo.group_count == 1]
    if len(boundary):
        problems.append(f"mesh is not closed: {len(boundary)} boundary edges (used by only 1 face), "
                        f"e.g. edges {_examples(boundary)}")
    nmv = _nonmanifold_vertices(f, topo, len(v))
    if len(nmv):
        problems.append(f"{len(nmv)} non-manifold vertices (faces around them form more than one fan), "
                        f"e.g. vertices {_examples(nmv)}")
    two = topo.group_count == 2
    h1 = topo.order[topo.group_start[two]]
    h2 = topo.order[topo.group_start[two] + 1]
    flipped = topo.unique_keys[two][topo.half_from[h1] == topo.half_from[h2]]
    if len(flipped):
        problems.append(f"inconsistent orientation: {len(flipped)} edges where neighbouring faces "
                        f"disagree on direction, e.g. edges {_examples(flipped)}")
    ncomp, lab = _vertex_components(len(v), f)
    used = np.zeros(len(v), dtype=bool)
    used[f.ravel()] = True
    comps = np.unique(lab[used])
    if len(comps) > 1:
        sizes = np.sort(np.bincount(lab[used]))[::-1]
        sizes = sizes[sizes > 0]
        problems.append(f"{len(comps)} connected components (need exactly 1); vertex counts "
                        f"{', '.join(str(int(s)) for s in sizes[:_EXAMPLES])}"
                        f"{', ...' if len(sizes) > _EXAMPLES else ''}")
    if not len(flipped) and not len(boundary) and mesh.signed_volume < 0:
        problems.append(f"faces are oriented inward (signed volume {mesh.signed_volume:.3e} m^3 < 0); "
                        f"faces must be counter-clockwise seen from outside")
    diag = mesh.bbox_diagonal
    if diag > MAX_DIAGONAL_M:
        problems.append(f"scale: bounding-box diagonal is {diag:.4g} (> {MAX_DIAGONAL_M} m); "
                        f"looks like millimetres, scale by 0.001?")
    elif diag < MIN_DIAGONAL_M:
        problems.append(f"scale: bounding-box diagonal is {diag:.4g} m (< {MIN_DIAGONAL_M} m); "
                        f"coordinates must be in metres")
    # Read-only arrays: a clean result stays true, so solvers may trust it (is_known_valid).
    mesh.__dict__[_VALID_KEY] = not problems
    return problems


def check_mesh(mesh: ObjectMesh) -> None:
    """Raise MeshError naming the file and every validation problem (no-op for a valid mesh)."""
    problems = validate_mesh(mesh)
    if problems:
        name = mesh.uri or "<in-memory mesh>"
        raise MeshError(
            f"{name}: mesh is not usable ({len(problems)} problem{'s' if len(problems) > 1 else ''}):\n  - "
            + "\n  - ".join(problems)
            + "\nRepair explicitly (a new mesh; the input is never changed): "
              "ct_mesh.mesh.repair_mesh(mesh) in Python, or `ct-repair-mesh IN OUT "
              "[--scale 0.001] [--target-edge-length 0.0015]` on the command line.")


# ---------------------------------------------------------------- repair


def _drop_fins(faces: np.ndarray) -> np.ndarray:
    """Remove dangling fins: faces on an edge shared by more than two faces that also have an open edge."""
    for _ in range(len(faces)):  # a fin strip goes one face per pass
        topo = _edge_topology(faces)
        edge_of = np.empty(len(topo.keys), dtype=np.int64)
        edge_of[topo.order] = np.repeat(np.arange(len(topo.group_start)), topo.group_count)
        count = topo.group_count[edge_of].reshape(3, -1)  # per face: faces sharing each of its edges
        fin = np.any(count > 2, axis=0) & np.any(count == 1, axis=0)
        if not fin.any():
            return faces
        faces = faces[~fin]
    return faces


def _orient_faces(faces: np.ndarray) -> np.ndarray:
    """Flip faces so that every two faces sharing a manifold edge traverse it in opposite directions."""
    nf = len(faces)
    topo = _edge_topology(faces)
    two = topo.group_count == 2
    h1 = topo.order[topo.group_start[two]]
    h2 = topo.order[topo.group_start[two] + 1]
    f1, f2 = topo.face_of[h1], topo.face_of[h2]
    same = (topo.half_from[h1] == topo.half_from[h2]).astype(np.int8)
    g = sp.coo_matrix((same.astype(np.float64) + 1.0, (f1, f2)), shape=(nf, nf)).tocsr()
    g = g + g.T  # symmetric; data 1 = consistent, 2 = needs a relative flip
    flip = np.zeros(nf, dtype=bool)
    seen = np.zeros(nf, dtype=bool)
    for root in range(nf):
        if seen[root]:
            continue
        order, pred = breadth_first_order(g, root, directed=False, return_predecessors=True)
        seen[order] = True
        if len(order) < 2:  # a face joined to no other by a manifold edge (e.g. a fin): nothing to propagate
            continue
        pair = g[order[1:], pred[order[1:]]]  # np.matrix, or a sparse matrix on some scipy versions
        rel = np.asarray(pair.todense() if sp.issparse(pair) else pair).ravel() > 1.5
        # Parent before child in BFS order, so one pass propagates the flips.
        for k, fidx in enumerate(order[1:]):
            flip[fidx] = flip[pred[fidx]] ^ rel[k]
    out = faces.copy()
    out[flip] = out[flip][:, ::-1]
    return out


def _compact(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    used = np.unique(faces.ravel())
    remap = np.full(len(vertices), -1, dtype=np.int64)
    remap[used] = np.arange(len(used))
    return vertices[used], remap[faces]


def subdivide_midpoint(mesh: ObjectMesh) -> ObjectMesh:
    """Split every triangle into four at its edge midpoints (keeps orientation and sharp edges)."""
    v, f = mesh.vertices, mesh.faces
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    key = np.sort(e, axis=1)
    uniq, inv = np.unique(key, axis=0, return_inverse=True)
    inv = inv.reshape(3, -1)
    mid = len(v) + inv  # index of the midpoint of edges (0-1), (1-2), (2-0)
    nv = np.concatenate([v, 0.5 * (v[uniq[:, 0]] + v[uniq[:, 1]])])
    a, b, c = f[:, 0], f[:, 1], f[:, 2]
    ab, bc, ca = mid[0], mid[1], mid[2]
    nf = np.concatenate([np.stack([a, ab, ca], 1), np.stack([ab, b, bc], 1),
                         np.stack([ca, bc, c], 1), np.stack([ab, bc, ca], 1)])
    return ObjectMesh(nv, nf, mesh.uri)


def split_long_edges(mesh: ObjectMesh, max_edge_length: float, max_rounds: int = 64) -> ObjectMesh:
    """A new mesh whose edges are all at most `max_edge_length` metres, by longest-edge bisection.

    Each round splits every too-long edge at its midpoint. A face is first halved across its
    longest edge (always among the split ones), then each half is halved again across its other
    split edge, so no short edge is ever split and triangle shapes stay bounded (Rivara).
    Orientation and sharp edges are preserved.
    """
    if max_edge_length <= 0:
        raise MeshError(f"max_edge_length must be positive metres, got {max_edge_length}")
    v, f = np.array(mesh.vertices), np.array(mesh.faces)
    for _ in range(max_rounds):
        e = np.stack([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]], axis=1)  # (F,3,2), edge k = (k, k+1)
        uniq, eid = np.unique(np.sort(e, axis=2).reshape(-1, 2), axis=0, return_inverse=True)
        eid = eid.reshape(-1, 3)
        length = np.linalg.norm(v[uniq[:, 0]] - v[uniq[:, 1]], axis=1)
        marked = length > max_edge_length
        if not marked.any():
            break
        mid = np.full(len(uniq), -1, dtype=np.int64)
        mid[marked] = len(v) + np.arange(marked.sum())
        v = np.concatenate([v, 0.5 * (v[uniq[marked, 0]] + v[uniq[marked, 1]])])
        # Rotate each face so its longest edge is local edge 0: (p0, p1), opposite p2.
        k = np.argmax(length[eid], axis=1)
        rows = np.arange(len(f))
        p0, p1, p2 = f[rows, k], f[rows, (k + 1) % 3], f[rows, (k + 2) % 3]
        m0, m1, m2 = mid[eid[rows, k]], mid[eid[rows, (k + 1) % 3]], mid[eid[rows, (k + 2) % 3]]
        keep = m0 < 0  # the longest edge is unmarked, so no edge of this face is marked
        out = [f[keep]]
        s_ = ~keep
        # Halves across the longest edge: A = (p0, m0, p2) holds edge 2, B = (m0, p1, p2) holds edge 1.
        a_split, b_split = s_ & (m2 >= 0), s_ & (m1 >= 0)
        a_keep, b_keep = s_ & (m2 < 0), s_ & (m1 < 0)
        out += [np.stack([p0[a_keep], m0[a_keep], p2[a_keep]], 1),
                np.stack([m0[b_keep], p1[b_keep], p2[b_keep]], 1),
                np.stack([p0[a_split], m0[a_split], m2[a_split]], 1),
                np.stack([m0[a_split], p2[a_split], m2[a_split]], 1),
                np.stack([m0[b_split], p1[b_split], m1[b_split]], 1),
                np.stack([m0[b_split], m1[b_split], p2[b_split]], 1)]
        f = np.concatenate(out)
    return ObjectMesh(v, f, mesh.uri)


def flip_to_delaunay(mesh: ObjectMesh, max_dihedral_deg: float = 0.1, max_passes: int = 100) -> ObjectMesh:
    """A new mesh with edges flipped towards a Delaunay triangulation inside flat regions.

    Only edges whose two faces are within `max_dihedral_deg` of coplanar are flipped, so the
    surface shape and its sharp edges do not change; slivers inside flat facets (typical of CAD
    exports) become well-shaped triangles. Requires consistent orientation.
    """
    v = mesh.vertices
    f = np.array(mesh.faces)
    cos_thr = np.cos(np.radians(max_dihedral_deg))
    nf = len(f)
    for _ in range(max_passes):
        topo = _edge_topology(f)
        two = topo.group_count == 2
        h1 = topo.order[topo.group_start[two]]
        h2 = topo.order[topo.group_start[two] + 1]
        ok = topo.half_from[h1] != topo.half_from[h2]  # consistently oriented pairs only
        h1, h2 = h1[ok], h2[ok]
        f1, f2 = h1 % nf, h2 % nf
        i1, i2 = h1 // nf, h2 // nf
        a, b = f[f1, i1], f[f1, (i1 + 1) % 3]
        c, d = f[f1, (i1 + 2) % 3], f[f2, (i2 + 2) % 3]

        def angle(p, q, r):  # angle at p in triangle p, q, r
            x, y = v[q] - v[p], v[r] - v[p]
            cosv = np.sum(x * y, 1) / np.maximum(np.linalg.norm(x, axis=1) * np.linalg.norm(y, axis=1), 1e-300)
            return np.arccos(np.clip(cosv, -1, 1))

        bad = angle(c, a, b) + angle(d, b, a) - np.pi
        n1 = np.cross(v[b] - v[a], v[c] - v[a])
        n2 = np.cross(v[a] - v[b], v[d] - v[b])
        ln1, ln2 = np.linalg.norm(n1, axis=1), np.linalg.norm(n2, axis=1)
        flat = np.sum(n1 * n2, 1) > cos_thr * ln1 * ln2
        cand = (bad > 1e-9) & flat & (c != d)
        if cand.any():
            # New triangles (a, d, c) and (d, b, c) must face the same way as the old pair.
            m1 = np.cross(v[d] - v[a], v[c] - v[a])
            m2 = np.cross(v[b] - v[d], v[c] - v[d])
            nsum = n1 / np.maximum(ln1, 1e-300)[:, None] + n2 / np.maximum(ln2, 1e-300)[:, None]
            cand &= (np.sum(m1 * nsum, 1) > 0) & (np.sum(m2 * nsum, 1) > 0)
        if cand.any():
            n_v = len(v)
            existing = topo.unique_keys[:, 0] * n_v + topo.unique_keys[:, 1]
            new_key = np.minimum(c, d) * n_v + np.maximum(c, d)
            cand &= ~np.isin(new_key, existing)
        idx = np.flatnonzero(cand)
        if not idx.size:
            break
        # Independent set: an edge flips only if it is the worst candidate of both its faces.
        score = bad[idx] + 1e-12 * np.arange(len(idx)) / len(idx)
        best = np.full(nf, -np.inf)
        np.maximum.at(best, f1[idx], score)
        np.maximum.at(best, f2[idx], score)
        win = idx[(best[f1[idx]] == score) & (best[f2[idx]] == score)]
        keys = np.minimum(c[win], d[win]) * len(v) + np.maximum(c[win], d[win])
        _, first = np.unique(keys, return_index=True)
        win = win[np.sort(first)]
        f[f1[win]] = np.stack([a[win], d[win], c[win]], 1)
        f[f2[win]] = np.stack([d[win], b[win], c[win]], 1)
    return ObjectMesh(v, f, mesh.uri)


def _smooth_flat_vertices(mesh: ObjectMesh, iterations: int, max_dihedral_deg: float) -> ObjectMesh:
    """Tangential Laplacian smoothing of vertices whose faces are all coplanar (within the angle).

    Vertices on sharp or curved edges stay put, so the shape does not change; a move that
    would flip or collapse a face is undone for that face's vertices.
    """
    v = np.array(mesh.vertices)
    f = mesh.faces
    cos_thr = np.cos(np.radians(max_dihedral_deg))
    vn = mesh.vertex_normals
    flat = np.ones(len(v), dtype=bool)
    for k in range(3):
        np.logical_and.at(flat, f[:, k], np.sum(mesh.face_normals * vn[f[:, k]], axis=1) > cos_thr)
    e = mesh.edges
    n = len(v)
    adj = sp.coo_matrix((np.ones(2 * len(e)), (np.r_[e[:, 0], e[:, 1]], np.r_[e[:, 1], e[:, 0]])),
                        shape=(n, n)).tocsr()
    degree = np.maximum(np.asarray(adj.sum(axis=1)).ravel(), 1)

    def cross(vv):
        t = vv[f]
        return np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])

    for _ in range(iterations):
        before = cross(v)
        d = adj @ v / degree[:, None] - v
        d -= np.sum(d * vn, axis=1)[:, None] * vn  # stay in the tangent plane
        new = v.copy()
        new[flat] += d[flat]
        after = cross(new)
        bad = np.sum(after * before, axis=1) <= 0.1 * np.sum(before * before, axis=1)
        for _ in range(10):  # undo moves around faces that would flip or shrink to a sliver
            if not bad.any():
                break
            undo = np.unique(f[bad])
            new[undo] = v[undo]
            after = cross(new)
            bad = np.sum(after * before, axis=1) <= 0.1 * np.sum(before * before, axis=1)
        v = new
    return ObjectMesh(v, f, mesh.uri)


def remesh(mesh: ObjectMesh, target_edge_length: float, max_dihedral_deg: float = 0.1) -> ObjectMesh:
    """A new, refined mesh with mean edge near `target_edge_length` metres and better-shaped triangles.

    Longest-edge bisection down to 4/3 of the target, then rounds of edge flips and tangential
    smoothing restricted to flat regions (faces within `max_dihedral_deg` of coplanar), so the
    surface, its sharp edges and its curved parts keep their shape. Never coarsens.
    """
    if target_edge_length <= 0:
        raise MeshError(f"target_edge_length must be positive metres, got {target_edge_length}")
    cap = target_edge_length * 4.0 / 3.0
    out = flip_to_delaunay(split_long_edges(mesh, cap), max_dihedral_deg)
    for _ in range(3):
        out = flip_to_delaunay(_smooth_flat_vertices(out, 5, max_dihedral_deg), max_dihedral_deg)
    if out.edge_lengths.max() > cap:  # smoothing can stretch a few edges again
        out = flip_to_delaunay(split_long_edges(out, cap), max_dihedral_deg)
    return out


def _split_nonmanifold_vertices(v: np.ndarray, f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Give each extra fan of a non-manifold vertex its own copy of the vertex."""
    nf = len(f)
    topo = _edge_topology(f)
    bad = _nonmanifold_vertices(f, topo, len(v))
    if not len(bad):
        return v, f
    lab = _corner_fans(f, topo)
    corner_vertex = f.T.ravel().copy()
    extra = []
    for vb in bad:
        corners = np.flatnonzero(corner_vertex == vb)
        fans = np.unique(lab[corners])
        for fan in fans[1:]:
            corner_vertex[corners[lab[corners] == fan]] = len(v) + len(extra)
            extra.append(v[vb])
    v = np.concatenate([v, np.asarray(extra).reshape(-1, 3)])
    return v, corner_vertex.reshape(3, nf).T.copy()


def _fill_holes(v: np.ndarray, f: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    """Close each simple boundary loop with a fan around its centroid (faces must be oriented)."""
    a = np.concatenate([f[:, 0], f[:, 1], f[:, 2]])
    b = np.concatenate([f[:, 1], f[:, 2], f[:, 0]])
    directed = set(zip(a.tolist(), b.tolist()))
    boundary = [(x, y) for x, y in directed if (y, x) not in directed]
    nxt: dict[int, int] = {}
    ambiguous = set()
    for x, y in boundary:
        if x in nxt:
            ambiguous.add(x)
        nxt[x] = y
    new_v, new_f = [], []
    seen: set[int] = set()
    filled = 0
    for start in list(nxt):
        if start in seen:
            continue
        loop, x, ok = [], start, True
        while x not in seen:
            seen.add(x)
            loop.append(x)
            if x in ambiguous or x not in nxt:
                ok = False
                break
            x = nxt[x]
        if not ok or x != start or len(loop) < 3:
            continue
        c = len(v) + len(new_v)
        new_v.append(v[loop].mean(axis=0))
        # Boundary half-edge x->y belongs to an existing face, so the new face runs y->x.
        new_f += [(loop[(k + 1) % len(loop)], loop[k], c) for k in range(len(loop))]
        filled += 1
    if not filled:
        return v, f, 0
    return (np.concatenate([v, np.asarray(new_v)]),
            np.concatenate([f, np.asarray(new_f, dtype=np.int64)]), filled)


def repair_mesh(mesh: ObjectMesh, target_edge_length: float | None = None,
                scale: float | None = None, fill_holes: bool = True) -> ObjectMesh:
    """A NEW mesh: scaled (optional), cleaned, largest component, holes closed, oriented outward.

    Steps: multiply coordinates by `scale` (e.g. 0.001 for millimetres); drop non-finite vertices;
    merge vertices with identical coordinates; drop degenerate and duplicate faces; drop dangling fins
    (faces on an edge of more than two faces with an open edge of their own); split
    non-manifold vertices into one copy per fan; keep the largest connected component; orient
    faces consistently; close simple boundary loops with a centroid fan (`fill_holes`); flip
    everything if the volume is negative; drop unreferenced vertices; finally, if `target_edge_length`
    (metres) is given, refine with `remesh` (edge bisection, flips and smoothing inside flat
    regions) so the mean edge ends up close to it. Edges shared by
    more than two faces are not cut apart: validate the result. The input mesh is not modified.
    """
    v = np.array(mesh.vertices, dtype=np.float64)
    f = np.array(mesh.faces, dtype=np.int64)
    if scale is not None:
        v = v * float(scale)
    finite = np.all(np.isfinite(v), axis=1)
    f = f[np.all(finite[f], axis=1)]
    v = np.where(finite[:, None], v, 0.0)  # unreferenced now; removed by _compact
    # Merge exact duplicate positions.
    uniq, inv = np.unique(v, axis=0, return_inverse=True)
    v, f = uniq, inv.reshape(-1)[f]
    keep = np.ones(len(f), dtype=bool)
    keep[_degenerate_faces(ObjectMesh(v, f))] = False
    f = f[keep]
    f = np.delete(f, _duplicate_faces(f), axis=0)
    if len(f) == 0:
        raise MeshError(f"{mesh.uri or 'mesh'}: nothing left after removing degenerate faces")
    f = _drop_fins(f)
    if len(f) == 0:
        raise MeshError(f"{mesh.uri or 'mesh'}: nothing left after removing dangling fins")
    v, f = _split_nonmanifold_vertices(v, f)
    ncomp, lab = _vertex_components(len(v), f)
    if ncomp > 1:
        face_lab = lab[f[:, 0]]
        f = f[face_lab == np.argmax(np.bincount(face_lab))]
    f = _orient_faces(f)
    if fill_holes:
        v, f, _ = _fill_holes(v, f)
    v, f = _compact(v, f)
    out = ObjectMesh(v, f, mesh.uri)
    if out.signed_volume < 0:
        out = ObjectMesh(v, f[:, ::-1], mesh.uri)
    if target_edge_length is not None:
        if target_edge_length <= 0:
            raise MeshError(f"target_edge_length must be positive metres, got {target_edge_length}")
        out = remesh(out, target_edge_length)
    return out


def main(argv: list[str] | None = None) -> int:
    """ct-repair-mesh IN OUT: validate, repair into a new file, and report what changed."""
    ap = argparse.ArgumentParser(prog="ct-repair-mesh", description=main.__doc__)
    ap.add_argument("input", help="mesh file (.ply/.obj/.stl)")
    ap.add_argument("output", help="new mesh file to write (never the input)")
    ap.add_argument("--scale", type=float, default=None, help="multiply coordinates (0.001: mm -> m)")
    ap.add_argument("--target-edge-length", type=float, default=None,
                    help="refine (remesh) to about this mean edge length in metres")
    ap.add_argument("--keep-holes", action="store_true", help="do not close boundary loops")
    ap.add_argument("--overwrite", action="store_true", help="allow replacing an existing OUTPUT")
    a = ap.parse_args(argv)
    return run_command("ct-repair-mesh", lambda: _repair_command(a))


def _repair_command(a: argparse.Namespace) -> int:
    src, dst = Path(a.input), Path(a.output)
    if dst.exists() and (dst.resolve() == src.resolve() or not a.overwrite):
        raise MeshError(f"refusing to overwrite {dst} (choose a new file"
                        f"{'' if dst.resolve() == src.resolve() else ' or pass --overwrite'})")
    mesh = load_mesh(src, validate=False)
    before = validate_mesh(mesh)
    print(f"{src}: {mesh.vertex_count} vertices, {mesh.face_count} faces, "
          f"{len(before)} problem(s)" + "".join(f"\n  - {p}" for p in before))
    fixed = repair_mesh(mesh, a.target_edge_length, a.scale, fill_holes=not a.keep_holes)
    after = validate_mesh(fixed)
    save_mesh(fixed, dst)
    print(f"{dst}: {fixed.vertex_count} vertices, {fixed.face_count} faces, "
          f"mean edge {fixed.mean_edge_length * 1000:.3f} mm, {len(after)} problem(s) remaining"
          + "".join(f"\n  - {p}" for p in after))
    return 0 if not after else 1


if __name__ == "__main__":
    sys.exit(main())
