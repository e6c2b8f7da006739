"""Synthetic manipulations with known truth at every frame, for measuring interpolation accuracy.

A scenario is a mesh plus, per hand part (label), a truth trajectory of a finger pad: a geodesic
disk or ellipse whose centre slides along a surface geodesic between waypoints while its radii
change linearly in time. Pads may be created mid-way (absent before the event time, then growing
from a root-only source at the centre of their first waypoint, the paper's creation case) or
deleted (collapsing to a sink at the centre of their last waypoint). Keyframes are the truth
sampled at chosen times; every other frame is ground truth for the interpolation in between.

The truth field of a pad at time t is a normalised distance rho(x) (rho <= 1 inside): the exact
polyhedral geodesic distance from the centre (MMP, pygeodesic, computed locally) divided by the
radius; for ellipses the
distance is stretched by the direction of x in the centre's tangent plane (vector heat log map),
so rho = d * sqrt((cos(phi)/a)^2 + (sin(phi)/b)^2) with phi the angle (radians) from the major
axis. The centre is a point inside a face; rho is the barycentric blend of the fields of that
face's three corners, which keeps the truth moving smoothly rather than jumping vertex to vertex.
"""
from __future__ import annotations

import json
import weakref
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from ct_mesh.graph import vertex_adjacency
from ct_mesh.keyframe import Keyframe, save_keyframe
from ct_mesh.mesh import ObjectMesh, save_mesh
from ct_mesh.objects import make_object

from .geodesics import flip_solver
from .topology import mesh_cache

#: Default frame rate of the scenarios (frames per second), the paper's 10 fps.
DEFAULT_FRAME_RATE = 10.0


# --------------------------------------------------------------------------------------------
# Geometry fields on one mesh (cached solvers and per-vertex fields)
# --------------------------------------------------------------------------------------------
class SurfaceFields:
    """Cached geodesic distance, log-map angle and geodesic path queries on one mesh."""

    def __init__(self, mesh: ObjectMesh) -> None:
        # A weak reference: the fields live in the mesh's own cache, which must not keep it alive.
        self._mesh = weakref.ref(mesh)
        self._distance: dict[int, tuple[float, np.ndarray]] = {}  # v -> (reach, distances)
        self._angle: dict[int, np.ndarray] = {}
        self._paths: dict[tuple[int, int], np.ndarray] = {}

    @property
    def mesh(self) -> ObjectMesh:
        """The mesh these fields belong to."""
        mesh = self._mesh()
        if mesh is None:
            raise RuntimeError("the mesh of these SurfaceFields was garbage collected")
        return mesh

    @cached_property
    def _vector_heat(self):
        import potpourri3d as pp3d

        return pp3d.MeshVectorHeatSolver(self.mesh.vertices, self.mesh.faces)

    @cached_property
    def _flip(self):
        return flip_solver(self.mesh)

    @cached_property
    def _tracer(self):
        import potpourri3d as pp3d

        return pp3d.GeodesicTracer(self.mesh.vertices, self.mesh.faces)

    @cached_property
    def _tangent_frames(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        bx, by, bn = self._vector_heat.get_tangent_frames()
        return np.asarray(bx), np.asarray(by), np.asarray(bn)

    @cached_property
    def _scene(self):
        import open3d as o3d

        scene = o3d.t.geometry.RaycastingScene()
        scene.add_triangles(
            self.mesh.vertices.astype(np.float32), self.mesh.faces.astype(np.uint32)
        )
        return scene

    def distance(self, v: int, reach: float) -> np.ndarray:
        """Exact polyhedral geodesic distance (metres) from vertex v, inf beyond `reach` metres.

        MMP (pygeodesic) on the patch of faces around v: a shortest path no longer than `reach`
        stays inside the ball of that radius round v, so cutting the mesh to that ball (plus two
        edge lengths, so that every face such a path crosses is kept) changes no distance up to
        `reach` and keeps the exact computation local and fast.
        """
        v = int(v)
        cached = self._distance.get(v)
        if cached is not None and cached[0] >= reach:
            return cached[1]
        mesh = self.mesh
        margin = 2.0 * float(mesh.edge_lengths.max())
        inside = np.zeros(len(mesh.vertices), dtype=bool)
        inside[mesh.kdtree.query_ball_point(mesh.vertices[v], reach + margin)] = True
        faces = mesh.faces[inside[mesh.faces].all(axis=1)]
        used = np.unique(faces)
        local = np.full(len(mesh.vertices), -1, dtype=np.int64)
        local[used] = np.arange(len(used))
        import pygeodesic.geodesic as geodesic

        solver = geodesic.PyGeodesicAlgorithmExact(mesh.vertices[used], local[faces])
        d_local, _ = solver.geodesicDistances(np.array([local[v]]), None)
        d = np.full(len(mesh.vertices), np.inf)
        d[used] = np.asarray(d_local, dtype=np.float64)
        d[d > reach] = np.inf
        self._distance[v] = (float(reach), d)
        return d

    def log_angle(self, v: int) -> np.ndarray:
        """Angle (radians) of every vertex in the tangent frame at v (vector heat log map)."""
        v = int(v)
        if v not in self._angle:
            log = np.asarray(self._vector_heat.compute_log_map(v, "VectorHeat"))
            self._angle[v] = np.arctan2(log[:, 1], log[:, 0])
        return self._angle[v]

    def axis_angle(self, v: int, axis: np.ndarray) -> float:
        """Angle (radians) of a world direction projected into the tangent frame at v."""
        bx, by, _ = self._tangent_frames
        return float(np.arctan2(np.dot(axis, by[v]), np.dot(axis, bx[v])))

    def geodesic_path(self, a: int, b: int) -> np.ndarray:
        """Edge-flip geodesic polyline (K, 3) from vertex a to vertex b."""
        key = (int(a), int(b))
        if key not in self._paths:
            if key[0] == key[1]:
                path = self.mesh.vertices[[key[0]]].copy()
            else:
                path = np.asarray(
                    self._flip.find_geodesic_path(key[0], key[1], max_iterations=100000))
            self._paths[key] = path
        return self._paths[key]

    def trace(self, v: int, displacement: Sequence[float]) -> int:
        """Vertex nearest the end of a geodesic traced from v along a world displacement (metres)."""
        path = np.asarray(self._tracer.trace_geodesic_from_vertex(int(v), np.asarray(displacement, float)))
        return self.nearest_vertex(path[-1])

    def nearest_vertex(self, point: Sequence[float]) -> int:
        """Index of the mesh vertex nearest a point (metres)."""
        return int(self.mesh.kdtree.query(np.asarray(point, float))[1])

    def surface_point(self, point: Sequence[float]) -> tuple[int, np.ndarray, np.ndarray]:
        """Closest surface point to `point`: (face index, barycentric weights (3,), position (3,))."""
        import open3d as o3d

        query = o3d.core.Tensor(np.asarray(point, np.float32).reshape(1, 3))
        hit = self._scene.compute_closest_points(query)
        face = int(hit["primitive_ids"].numpy()[0])
        u, w = (float(x) for x in hit["primitive_uvs"].numpy()[0])
        bary = np.array([1.0 - u - w, u, w])
        return face, bary, bary @ self.mesh.vertices[self.mesh.faces[face]]

    def vertex_at(self, s: Sequence[float]) -> int:
        """Vertex nearest the surface point closest to bbox centre + s * bbox half-size."""
        lo, hi = self.mesh.vertices.min(axis=0), self.mesh.vertices.max(axis=0)
        target = (lo + hi) / 2 + np.asarray(s, float) * (hi - lo) / 2
        return self.nearest_vertex(self.surface_point(target)[2])


def surface_fields(mesh: ObjectMesh) -> SurfaceFields:
    """The SurfaceFields of a mesh, cached with the mesh (solvers build once per mesh object)."""
    store = mesh_cache(mesh)
    if "synthetic_fields" not in store:
        store["synthetic_fields"] = SurfaceFields(mesh)
    return store["synthetic_fields"]


# --------------------------------------------------------------------------------------------
# Truth trajectories
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class PadWaypoint:
    """A pad's state at one time: centre vertex, radii (metres) and, for ellipses, major axis."""

    time: float
    vertex: int
    radius: float
    minor_radius: float | None = None  # None: a disk of `radius`
    axis: tuple[float, float, float] | None = None  # world direction of the major axis


@dataclass
class PadTrajectory:
    """Truth motion of one patch: waypoints in time order, optional creation/deletion times (s).

    Before the first waypoint the pad holds still, or, if `create_time` is set, is absent until
    it and grows linearly from zero radius at `create_time` (a root-only source with no area, as
    in the paper and the core) to the first waypoint. After the last waypoint it holds still, or,
    if `delete_time` is set, shrinks to zero radius at `delete_time` and is absent afterwards.
    Between waypoints the centre moves at constant speed along the edge-flip geodesic between the
    waypoint centres and the radii (and the major axis direction) change linearly.
    """

    label: str
    waypoints: list[PadWaypoint]
    create_time: float | None = None
    delete_time: float | None = None

    def __post_init__(self) -> None:
        times = [w.time for w in self.waypoints]
        if not times or any(b <= a for a, b in zip(times, times[1:])):
            raise ValueError(f"pad {self.label!r}: waypoint times must be non-empty and increasing")
        if self.create_time is not None and self.create_time >= times[0]:
            raise ValueError(f"pad {self.label!r}: create_time must precede the first waypoint")
        if self.delete_time is not None and self.delete_time <= times[-1]:
            raise ValueError(f"pad {self.label!r}: delete_time must follow the last waypoint")

    def present(self, t: float) -> bool:
        """Whether the pad touches the surface at time t (seconds); not at its event times."""
        if self.create_time is not None and t <= self.create_time:
            return False
        if self.delete_time is not None and t >= self.delete_time:
            return False
        return True


@dataclass
class _PadState:
    point: np.ndarray
    radius: float
    minor_radius: float
    axis: np.ndarray | None


def _point_along(path: np.ndarray, fraction: float) -> np.ndarray:
    """Point at a fraction of the arc length of a polyline."""
    if len(path) == 1:
        return path[0]
    seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    return np.array([np.interp(fraction * cum[-1], cum, path[:, k]) for k in range(3)])


def _pad_state(fields: SurfaceFields, pad: PadTrajectory, t: float) -> _PadState | None:
    """Centre point, radii and axis of a pad at time t, or None if absent."""
    if not pad.present(t):
        return None
    w = pad.waypoints
    verts = fields.mesh.vertices

    def axis_of(wp: PadWaypoint) -> np.ndarray | None:
        return None if wp.axis is None else np.asarray(wp.axis, float) / np.linalg.norm(wp.axis)

    def minor(wp: PadWaypoint) -> float:
        return wp.radius if wp.minor_radius is None else wp.minor_radius

    # At its event time a created/deleted pad is only its root-only source/sink: no contact,
    # which present() already said.
    if t <= w[0].time:
        scale = 1.0
        if pad.create_time is not None:
            scale = (t - pad.create_time) / (w[0].time - pad.create_time)
        return _PadState(verts[w[0].vertex], w[0].radius * scale, minor(w[0]) * scale, axis_of(w[0]))
    if t >= w[-1].time:
        scale = 1.0
        if pad.delete_time is not None:
            scale = (pad.delete_time - t) / (pad.delete_time - w[-1].time)
        return _PadState(verts[w[-1].vertex], w[-1].radius * scale, minor(w[-1]) * scale, axis_of(w[-1]))
    k = int(np.searchsorted([x.time for x in w], t, side="right")) - 1
    a, b = w[k], w[k + 1]
    s = (t - a.time) / (b.time - a.time)
    point = _point_along(fields.geodesic_path(a.vertex, b.vertex), s)
    axis = None
    if a.axis is not None or b.axis is not None:
        axa = axis_of(a) if a.axis is not None else axis_of(b)
        axb = axis_of(b) if b.axis is not None else axis_of(a)
        axis = (1 - s) * axa + s * axb
        axis = axis / np.linalg.norm(axis)
    return _PadState(
        point, (1 - s) * a.radius + s * b.radius, (1 - s) * minor(a) + s * minor(b), axis
    )


def _normalised_distance(fields: SurfaceFields, state: _PadState) -> tuple[np.ndarray, int]:
    """rho (V,) of a pad state (<= 1 inside) and the vertex nearest its centre."""
    face, bary, point = fields.surface_point(state.point)
    corners = fields.mesh.faces[face]
    rho = np.zeros(len(fields.mesh.vertices))
    total = 0.0
    a = max(state.radius, 1e-12)
    b = max(state.minor_radius, 1e-12)
    # Inside needs d <= max(a, b) from the centre, so at most one edge more from each corner;
    # reach rounds up so that a growing pad does not recompute the same corner every frame.
    needed = max(a, b) + float(fields.mesh.edge_lengths.max())
    reach = float(np.ceil(needed / 0.005) * 0.005)
    for c, wc in zip(corners, bary):
        if wc < 1e-6:
            continue
        d = fields.distance(int(c), reach)
        if state.axis is None or abs(a - b) < 1e-12:
            rc = d / a
        else:
            phi = fields.log_angle(int(c)) - fields.axis_angle(int(c), state.axis)
            rc = d * np.sqrt((np.cos(phi) / a) ** 2 + (np.sin(phi) / b) ** 2)
        rho += wc * rc
        total += wc
    return rho / total, fields.nearest_vertex(point)


# --------------------------------------------------------------------------------------------
# Scenario
# --------------------------------------------------------------------------------------------
@dataclass
class Scenario:
    """A synthetic manipulation: mesh, per-label truth trajectory, timing and keyframe times."""

    name: str
    mesh: ObjectMesh
    pads: list[PadTrajectory]
    duration: float  # seconds; frames run from 0 to duration inclusive
    keyframe_times: list[float]
    frame_rate: float = DEFAULT_FRAME_RATE
    description: str = ""
    # Annotation errors put into the keyframes (not the truth), like a hand annotation's (IV.C):
    # this fraction of each patch's interior vertices left unlabelled (holes), and this many
    # stray labelled vertices just outside each patch (spurs). Seeded: deterministic.
    hole_fraction: float = 0.0
    spurs_per_patch: int = 0
    seed: int = 0

    def __post_init__(self) -> None:
        labels = [p.label for p in self.pads]
        if len(set(labels)) != len(labels):
            raise ValueError(f"scenario {self.name!r}: duplicate pad labels {labels}")
        self._truth_cache: dict[float, np.ndarray] = {}

    @property
    def names(self) -> list[str]:
        """All labels of the scenario, in a fixed order (truth_labels indexes into this)."""
        return [p.label for p in self.pads]

    @property
    def fields(self) -> SurfaceFields:
        """The cached geometry fields of the scenario's mesh."""
        return surface_fields(self.mesh)

    def frame_times(self) -> np.ndarray:
        """Frame times (seconds) at `frame_rate` from 0 to `duration` inclusive."""
        n = int(round(self.duration * self.frame_rate)) + 1
        return np.arange(n) / self.frame_rate

    def truth_labels(self, t: float) -> np.ndarray:
        """(V,) int32 truth label per vertex at time t (seconds): -1 none, else index into names."""
        key = round(float(t), 9)
        if key in self._truth_cache:
            return self._truth_cache[key].copy()
        n = len(self.mesh.vertices)
        best = np.full(n, np.inf)
        labels = np.full(n, -1, dtype=np.int32)
        centres = []
        for i, pad in enumerate(self.pads):
            state = _pad_state(self.fields, pad, float(t))
            if state is None:
                continue
            rho, centre = _normalised_distance(self.fields, state)
            inside = (rho <= 1.0) & (rho < best)
            labels[inside] = i
            best[inside] = rho[inside]
            centres.append((i, centre))
        # A pad in contact always holds at least the vertex at its centre, however small.
        for i, centre in centres:
            labels[centre] = i
        if len(self._truth_cache) > 256:
            self._truth_cache.clear()
        self._truth_cache[key] = labels
        return labels.copy()

    def truth_membership(self, t: float) -> dict[str, np.ndarray]:
        """Truth at time t as {label: (V,) bool} for the pads in contact at t."""
        labels = self.truth_labels(t)
        out = {name: labels == i for i, name in enumerate(self.names)}
        return {k: m for k, m in out.items() if m.any()}

    def keyframes(self, times: Sequence[float] | None = None) -> list[Keyframe]:
        """Keyframes sampled from the truth at `times` (default keyframe_times).

        Each keyframe names only the labels present at its time (in scenario order), so created
        and deleted patches appear in one neighbouring keyframe only, as in an annotated scan.
        """
        out = []
        for t in self.keyframe_times if times is None else times:
            truth = self.truth_labels(t)
            present = [i for i in range(len(self.pads)) if (truth == i).any()]
            remap = np.full(len(self.pads) + 1, -1, dtype=np.int32)
            remap[np.array(present, dtype=np.int64)] = np.arange(len(present), dtype=np.int32)
            labels = np.where(truth >= 0, remap[np.maximum(truth, 0)], -1).astype(np.int32)
            if self.hole_fraction > 0 or self.spurs_per_patch > 0:
                rng = np.random.default_rng([self.seed, int(round(t * 1e6))])
                labels = annotation_errors(self.mesh, labels, rng, self.hole_fraction,
                                           self.spurs_per_patch)
            out.append(
                Keyframe(
                    labels=labels,
                    names=[self.names[i] for i in present],
                    time=float(t),
                    mesh_hash=self.mesh.content_hash,
                )
            )
        return out

    def events(self) -> list[tuple[str, str, float]]:
        """Creation/deletion events as (label, "create"|"delete", time in seconds)."""
        out = []
        for p in self.pads:
            if p.create_time is not None:
                out.append((p.label, "create", float(p.create_time)))
            if p.delete_time is not None:
                out.append((p.label, "delete", float(p.delete_time)))
        return out

    def patch_events(self) -> list:
        """The events as ct_interpolate.core.PatchEvent objects, for InterpolationOptions."""
        from ct_interpolate.core import PatchEvent

        return [PatchEvent(label=l, kind=k, time=t) for l, k, t in self.events()]


def annotation_errors(
    mesh: ObjectMesh, labels: np.ndarray, rng: np.random.Generator, hole_fraction: float,
    spurs_per_patch: int,
) -> np.ndarray:
    """Labels with hand-annotation errors: interior holes and stray vertices outside each patch.

    Holes are interior vertices (all neighbours in the patch), no two adjacent, so the ring of
    neighbours round each hole stays labelled; spurs are unlabelled vertices touching the patch.
    Every patch therefore stays one connected region, as extract_patches requires.
    """
    from .metrics import boundary_mask

    out = labels.copy()
    adjacency = vertex_adjacency(mesh)
    for i in np.unique(labels[labels >= 0]).tolist():
        mask = labels == i
        interior = np.flatnonzero(mask & ~boundary_mask(mesh, mask))
        n_holes = int(round(hole_fraction * len(interior)))
        taken = np.zeros(len(labels), dtype=bool)
        holes: list[int] = []
        for v in rng.permutation(interior).tolist():
            if len(holes) >= n_holes:
                break
            neighbours = adjacency.indices[adjacency.indptr[v]:adjacency.indptr[v + 1]]
            if not taken[neighbours].any():
                taken[v] = True
                holes.append(v)
        out[np.array(holes, dtype=np.int64)] = -1
        ring = np.flatnonzero((adjacency @ mask.astype(np.int32) > 0) & (labels == -1))
        n_spurs = min(spurs_per_patch, len(ring))
        if n_spurs:
            out[rng.choice(ring, size=n_spurs, replace=False)] = i
    return out


# --------------------------------------------------------------------------------------------
# Scenario library
# --------------------------------------------------------------------------------------------
#: Edge lengths (metres) of the scenario meshes: full (about the examples' 1.5 mm) and quick.
FULL_EDGE_LENGTH = 0.0015
QUICK_EDGE_LENGTH = 0.004

_MESHES: dict[tuple[str, float], ObjectMesh] = {}


def scenario_mesh(name: str, edge_length: float) -> ObjectMesh:
    """make_object(name, edge_length), cached per process."""
    key = (name, round(edge_length, 6))
    if key not in _MESHES:
        _MESHES[key] = make_object(name, edge_length=edge_length)
    return _MESHES[key]


def _wp(t: float, v: int, r: float, minor: float | None = None, axis=None) -> PadWaypoint:
    return PadWaypoint(time=t, vertex=int(v), radius=r, minor_radius=minor,
                       axis=None if axis is None else tuple(float(x) for x in axis))


def sliding_disks(mesh: ObjectMesh, name: str = "sliding_disks") -> Scenario:
    """Two constant-size disks (9 and 10 mm) each sliding 25 mm along a geodesic, 3 s."""
    f = surface_fields(mesh)
    a0 = f.vertex_at((1.0, 0.0, 0.2))
    b0 = f.vertex_at((-1.0, 0.2, 0.0))
    a1 = f.trace(a0, (0.0, 0.0, 0.025))
    b1 = f.trace(b0, (0.0, 0.025, 0.0))
    pads = [
        PadTrajectory("index", [_wp(0.0, a0, 0.009), _wp(3.0, a1, 0.009)]),
        PadTrajectory("thumb", [_wp(0.0, b0, 0.010), _wp(3.0, b1, 0.010)]),
    ]
    return Scenario(name, mesh, pads, 3.0, [0.0, 3.0],
                    description="two disks sliding 25 mm, constant radius")


def growing_shrinking(mesh: ObjectMesh, name: str = "growing_shrinking") -> Scenario:
    """One disk growing 5 -> 11 mm while sliding 10 mm, one shrinking 11 -> 5 mm in place, 2 s."""
    f = surface_fields(mesh)
    a0 = f.vertex_at((1.0, 0.0, 0.0))
    a1 = f.trace(a0, (0.0, 0.0, 0.010))
    b0 = f.vertex_at((-1.0, 0.0, 0.1))
    pads = [
        PadTrajectory("index", [_wp(0.0, a0, 0.005), _wp(2.0, a1, 0.011)]),
        PadTrajectory("thumb", [_wp(0.0, b0, 0.011), _wp(2.0, b0, 0.005)]),
    ]
    return Scenario(name, mesh, pads, 2.0, [0.0, 2.0],
                    description="disk growing 5->11 mm while sliding; disk shrinking 11->5 mm")


def crossing_edge(mesh: ObjectMesh, name: str = "crossing_edge") -> Scenario:
    """Two 8 mm disks sliding over the box's sharp edges (a top edge and a vertical edge), 2 s."""
    f = surface_fields(mesh)
    lo, hi = mesh.vertices.min(axis=0), mesh.vertices.max(axis=0)
    c = (lo + hi) / 2
    inset = 0.012
    a0 = f.nearest_vertex((hi[0], c[1], hi[2] - inset))
    a1 = f.nearest_vertex((hi[0] - inset, c[1], hi[2]))
    b0 = f.nearest_vertex((c[0] + 0.2 * (hi[0] - c[0]), hi[1], c[2]))
    b1 = f.nearest_vertex((hi[0], hi[1] - inset - 0.004, c[2]))
    pads = [
        PadTrajectory("index", [_wp(0.0, a0, 0.008), _wp(2.0, a1, 0.008)]),
        PadTrajectory("thumb", [_wp(0.0, b0, 0.008), _wp(2.0, b1, 0.008)]),
    ]
    return Scenario(name, mesh, pads, 2.0, [0.0, 2.0],
                    description="disks sliding across a top edge and a vertical edge of the box")


def ellipses(mesh: ObjectMesh, name: str = "ellipses") -> Scenario:
    """A 12 x 6 mm ellipse sliding 20 mm and turning 45 degrees; a 10 x 5 mm one sliding sideways."""
    f = surface_fields(mesh)
    a0 = f.vertex_at((1.0, 0.0, 0.0))
    a1 = f.trace(a0, (0.0, 0.020, 0.0))
    b0 = f.vertex_at((-1.0, 0.0, 0.0))
    b1 = f.trace(b0, (0.0, 0.015, 0.0))
    pads = [
        PadTrajectory("index", [_wp(0.0, a0, 0.012, 0.006, (0, 0, 1)),
                                _wp(2.0, a1, 0.012, 0.006, (0, 1, 1))]),
        PadTrajectory("thumb", [_wp(0.0, b0, 0.010, 0.005, (0, 0, 1)),
                                _wp(2.0, b1, 0.010, 0.005, (0, 0, 1))]),
    ]
    return Scenario(name, mesh, pads, 2.0, [0.0, 2.0],
                    description="ellipses sliding, one turning 45 deg")


def created_patch(mesh: ObjectMesh, name: str = "created_patch") -> Scenario:
    """A finger sliding 20 mm while a 14 mm palm pad is created at 1.0 s and grows until 2 s."""
    f = surface_fields(mesh)
    a0 = f.vertex_at((1.0, 0.0, 0.3))
    a1 = f.trace(a0, (0.0, 0.020, 0.0))
    p0 = f.vertex_at((-1.0, 0.0, 0.0))
    pads = [
        PadTrajectory("index", [_wp(0.0, a0, 0.008), _wp(2.0, a1, 0.008)]),
        PadTrajectory("palm", [_wp(2.0, p0, 0.014)], create_time=1.0),
    ]
    return Scenario(name, mesh, pads, 2.0, [0.0, 2.0],
                    description="palm created mid-way from a root-only source (event 1.0 s)")


def deleted_patch(mesh: ObjectMesh, name: str = "deleted_patch") -> Scenario:
    """A finger sliding 20 mm while a 10 mm thumb pad collapses to a sink by 1.0 s."""
    f = surface_fields(mesh)
    a0 = f.vertex_at((1.0, 0.0, 0.0))
    a1 = f.trace(a0, (0.0, 0.0, 0.020))
    t0 = f.vertex_at((-1.0, 0.0, 0.0))
    pads = [
        PadTrajectory("index", [_wp(0.0, a0, 0.008), _wp(2.0, a1, 0.008)]),
        PadTrajectory("thumb", [_wp(0.0, t0, 0.010)], delete_time=1.0),
    ]
    return Scenario(name, mesh, pads, 2.0, [0.0, 2.0],
                    description="thumb deleted mid-way into a root-only sink (event 1.0 s)")


def rolling(mesh: ObjectMesh, name: str = "rolling") -> Scenario:
    """Two-finger roll (paper V.B): opposite 9 mm pads each rolling 31 mm around the body, 3 s."""
    f = surface_fields(mesh)
    a0 = f.vertex_at((1.0, 0.0, -0.3))
    b0 = f.vertex_at((-1.0, 0.0, -0.3))
    a1 = f.trace(a0, (0.0, 0.031, 0.0))
    b1 = f.trace(b0, (0.0, -0.031, 0.0))
    pads = [
        PadTrajectory("index", [_wp(0.0, a0, 0.009), _wp(3.0, a1, 0.009)]),
        PadTrajectory("thumb", [_wp(0.0, b0, 0.009), _wp(3.0, b1, 0.009)]),
    ]
    return Scenario(name, mesh, pads, 3.0, [0.0, 3.0],
                    description="two-finger roll: opposite pads rolling about 120 deg round the body")


def annotation_noise(mesh: ObjectMesh, name: str = "annotation_noise") -> Scenario:
    """sliding_disks with annotation errors in the keyframes: 10 % interior holes, 4 spurs each."""
    base = sliding_disks(mesh, name)
    base.hole_fraction, base.spurs_per_patch, base.seed = 0.10, 4, 7
    base.description = "sliding disks; keyframes with holes and stray vertices (truth is clean)"
    return base


def multi_keyframe(mesh: ObjectMesh, name: str = "multi_keyframe") -> Scenario:
    """Three keyframes: a disk on a bent path (8 -> 11 -> 7 mm), another sliding out and back, 3 s."""
    f = surface_fields(mesh)
    a0 = f.vertex_at((1.0, 0.0, 0.0))
    a1 = f.trace(a0, (0.0, 0.018, 0.0))
    a2 = f.trace(a1, (0.0, 0.0, 0.018))
    b0 = f.vertex_at((-1.0, 0.0, 0.0))
    b1 = f.trace(b0, (0.0, 0.0, -0.015))
    pads = [
        PadTrajectory("index", [_wp(0.0, a0, 0.008), _wp(1.5, a1, 0.011), _wp(3.0, a2, 0.007)]),
        PadTrajectory("thumb", [_wp(0.0, b0, 0.009), _wp(1.5, b1, 0.009), _wp(3.0, b0, 0.009)]),
    ]
    return Scenario(name, mesh, pads, 3.0, [0.0, 1.5, 3.0],
                    description="3 keyframes: bent path with size change; out-and-back slide")


# --------------------------------------------------------------------------------------------
# Example trial (the paper's Fig. 5 case) and the speed reference trial
# --------------------------------------------------------------------------------------------
def example_trial(edge_length: float = FULL_EDGE_LENGTH) -> Scenario:
    """The example trial: precision_to_extension on the example box (paper Fig. 5)."""
    return precision_to_extension(scenario_mesh("box", edge_length), "example_trial/box")


def precision_to_extension(mesh: ObjectMesh, name: str = "precision_to_extension") -> Scenario:
    """Box, keyframes at 0, 1.5, 3.0 s: precision grasp -> parallel extension (paper Fig. 5).

    The thumb is on the -y face opposite the index, middle and ring fingers on the +y face. The
    index finger is the pivot (it barely moves but flattens into an ellipse), middle and ring slide
    up and over the top edge onto the top face, the thumb slides down, and the palm is created on
    the +y face at 2.0 s, growing to full size by the last keyframe.
    """
    f = surface_fields(mesh)
    lo, hi = mesh.vertices.min(axis=0), mesh.vertices.max(axis=0)
    c, h = (lo + hi) / 2, (hi - lo) / 2

    def on_face_y(sign: float, sx: float, z: float) -> int:
        """Vertex on the +-y face at x = c + sx * half-width, z metres below the top."""
        return f.nearest_vertex((c[0] + sx * h[0], c[1] + sign * h[1], hi[2] - z))

    def on_top(sx: float, y_in: float) -> int:
        """Vertex on the top face at x = c + sx * half-width, y_in metres in from the +y edge."""
        return f.nearest_vertex((c[0] + sx * h[0], hi[1] - y_in, hi[2]))

    up = (0.0, 0.0, 1.0)
    toward_y = (0.0, 1.0, 0.0)
    pads = [
        PadTrajectory("thumb", [
            _wp(0.0, on_face_y(-1, 0.0, 0.030), 0.010),
            _wp(1.5, on_face_y(-1, 0.05, 0.042), 0.011, 0.009, up),
            _wp(3.0, on_face_y(-1, 0.1, 0.055), 0.013, 0.009, up),
        ]),
        PadTrajectory("index", [
            _wp(0.0, on_face_y(+1, -0.6, 0.020), 0.008),
            _wp(1.5, on_face_y(+1, -0.6, 0.016), 0.010, 0.007, up),
            _wp(3.0, on_face_y(+1, -0.6, 0.014), 0.013, 0.007, up),
        ]),
        PadTrajectory("middle", [
            _wp(0.0, on_face_y(+1, 0.0, 0.018), 0.008),
            _wp(1.5, on_face_y(+1, 0.0, 0.004), 0.009),
            _wp(3.0, on_top(0.0, 0.012), 0.012, 0.008, toward_y),
        ]),
        PadTrajectory("ring", [
            _wp(0.0, on_face_y(+1, 0.6, 0.020), 0.007),
            _wp(1.5, on_face_y(+1, 0.6, 0.006), 0.008),
            _wp(3.0, on_top(0.6, 0.011), 0.011, 0.007, toward_y),
        ]),
        PadTrajectory("palm", [
            _wp(3.0, on_face_y(+1, 0.0, 0.070), 0.022, 0.016, (1.0, 0.0, 0.0)),
        ], create_time=2.0),
    ]
    return Scenario(name, mesh, pads, 3.0, [0.0, 1.5, 3.0],
                    description="paper Fig. 5: precision grasp -> parallel extension over an edge")


#: (scenario builder, object) pairs of the accuracy benchmark, in table order.
SCENARIO_SPECS: list[tuple[Callable[[ObjectMesh, str], Scenario], str]] = [
    (sliding_disks, "sphere"),
    (sliding_disks, "lemon"),
    (sliding_disks, "flashlight"),
    (growing_shrinking, "ellipsoid"),
    (crossing_edge, "box"),
    (ellipses, "ellipsoid"),
    (ellipses, "cylinder"),
    (created_patch, "cylinder"),
    (deleted_patch, "sphere"),
    (multi_keyframe, "lemon"),
    (rolling, "flashlight"),
    (annotation_noise, "sphere"),
    (precision_to_extension, "box"),
]


def scenario_names() -> list[str]:
    """Names of the standard scenarios, `builder/object`."""
    return [f"{b.__name__}/{obj}" for b, obj in SCENARIO_SPECS]


def make_scenario(name: str, edge_length: float = FULL_EDGE_LENGTH) -> Scenario:
    """Build one standard scenario by name (`builder/object`, e.g. `crossing_edge/box`)."""
    for builder, obj in SCENARIO_SPECS:
        if f"{builder.__name__}/{obj}" == name:
            return builder(scenario_mesh(obj, edge_length), name)
    raise ValueError(f"unknown scenario {name!r}; known: {', '.join(scenario_names())}")


def standard_scenarios(quick: bool = False) -> list[Scenario]:
    """Every standard scenario, on coarse (quick) or example-resolution meshes."""
    edge = QUICK_EDGE_LENGTH if quick else FULL_EDGE_LENGTH
    return [make_scenario(n, edge) for n in scenario_names()]


def write_example_trial(
    out_dir: str | Path, edge_length: float = FULL_EDGE_LENGTH, keyframe_format: str = "ply",
    overwrite: bool = False,
) -> tuple[Path, list[Path], list]:
    """Write the example trial's mesh PLY, keyframes and truth into out_dir.

    Returns (mesh_path, keyframe_paths, events) with events as ct_interpolate.core.PatchEvent.
    Also writes `events.json` (the events as plain data) and `truth.npz` (frame times, labels
    (N, V) int8 indexing `names`, the truth at every 10 fps frame). Deterministic. Existing
    files of those names raise FileExistsError (a user's edited keyframes are never replaced)
    unless overwrite=True.
    """
    if keyframe_format not in ("ply", "npz"):
        raise ValueError(f"keyframe_format must be 'ply' or 'npz', not {keyframe_format!r}")
    scenario = example_trial(edge_length)  # first: a bad edge length must not leave a folder
    keyframes = scenario.keyframes()
    out = Path(out_dir)
    mesh_path = out / "box.ply"
    paths = [out / f"keyframe_{i}_t{kf.time:.1f}s.{keyframe_format}" for i, kf in enumerate(keyframes)]
    targets = [mesh_path, *paths, out / "events.json", out / "truth.npz"]
    existing = [str(p) for p in targets if p.exists()]
    if existing and not overwrite:
        raise FileExistsError(f"example trial: would overwrite {', '.join(existing)} "
                              "(choose an empty folder or pass overwrite=True)")
    out.mkdir(parents=True, exist_ok=True)
    save_mesh(scenario.mesh, mesh_path)
    for kf, path in zip(keyframes, paths):
        save_keyframe(kf, path, mesh=scenario.mesh)
    events = scenario.events()
    (out / "events.json").write_text(
        json.dumps([{"label": l, "kind": k, "time": t} for l, k, t in events], indent=2) + "\n"
    )
    times = scenario.frame_times()
    np.savez_compressed(
        out / "truth.npz",
        times=times,
        names=np.array(scenario.names),
        labels=np.stack([scenario.truth_labels(t) for t in times]).astype(np.int8),
        mesh_hash=np.array(scenario.mesh.content_hash),
    )
    return mesh_path, paths, scenario.patch_events()


def reference_trial(mesh: ObjectMesh, duration: float = 4.9) -> Scenario:
    """The speed reference: 5 pads (12 mm) sliding 15-25 mm, two keyframes, 50 frames at 10 fps."""
    f = surface_fields(mesh)
    starts = [(1.0, 0.0, 0.3), (1.0, 0.5, -0.3), (-1.0, 0.0, 0.3), (-1.0, -0.5, -0.3), (0.0, 1.0, 0.5)]
    moves = [(0, 0, 0.025), (0, 0.02, 0), (0, 0, -0.02), (0, -0.015, -0.015), (0.02, 0, 0)]
    labels = ["thumb", "index", "middle", "ring", "palm"]
    pads = []
    for label, s, m in zip(labels, starts, moves):
        v0 = f.vertex_at(s)
        pads.append(PadTrajectory(label, [_wp(0.0, v0, 0.012), _wp(duration, f.trace(v0, m), 0.012)]))
    return Scenario("reference_trial", mesh, pads, duration, [0.0, duration],
                    description="speed reference: 5 pads, 2 keyframes, 50 frames")


def main(argv: list[str] | None = None) -> int:
    """`python -m ct_interpolate.synthetic OUT_DIR`: write the example trial and print its files."""
    import argparse

    parser = argparse.ArgumentParser(
        prog="python -m ct_interpolate.synthetic",
        description="Write the example trial (box, 3 keyframes, palm created at 2.0 s) with its truth.")
    parser.add_argument("out_dir", type=Path, help="folder to write into (created if missing)")
    parser.add_argument("--format", choices=("ply", "npz"), default="ply", help="keyframe file format")
    parser.add_argument("--edge-length", type=float, default=FULL_EDGE_LENGTH,
                        help="mesh edge length in metres (default: %(default)s)")
    parser.add_argument("--overwrite", action="store_true", help="replace existing trial files")
    args = parser.parse_args(argv)
    try:
        mesh_path, keyframe_paths, events = write_example_trial(args.out_dir, args.edge_length,
                                                                args.format, args.overwrite)
    except (ValueError, FileExistsError) as e:  # a refused edge length, files already there
        parser.error(str(e))
    print(f"mesh:      {mesh_path}")
    for p in keyframe_paths:
        print(f"keyframe:  {p}")
    for e in events:
        print(f"event:     {e.kind} {e.label} at {e.time:g} s")
    print(f"truth:     {Path(args.out_dir) / 'truth.npz'}")
    return 0


if __name__ == "__main__":
    import sys

    sys.exit(main())
