"""Finger pads on a surface: geodesic disks and ellipses moving along surface geodesics, ROS-free.

The example trial (ct_mesh.example_trial) and the evaluation's synthetic manipulations
(ct_eval.synthetic) describe their contact patches this way. Per hand part (label) a pad follows a
trajectory: its centre slides along a surface geodesic between waypoints while its radii change
linearly in time. Pads may be created mid-way (absent before the event time, then growing from a
root-only source at the centre of their first waypoint, the paper's creation case) or deleted
(collapsing to a sink at the centre of their last waypoint). Keyframes are the pads sampled at
chosen times.

The field of a pad at time t is a normalised distance rho(x) (rho <= 1 inside): the exact
polyhedral geodesic distance from the centre (MMP, pygeodesic, computed locally) divided by the
radius; for ellipses the distance is stretched by the direction of x in the centre's tangent plane
(vector heat log map), so rho = d * sqrt((cos(phi)/a)^2 + (sin(phi)/b)^2) with phi the angle
(radians) from the major axis. The centre is a point inside a face; rho is the barycentric blend of
the fields of that face's three corners, which keeps a pad moving smoothly rather than jumping
vertex to vertex.
"""
from __future__ import annotations

import weakref
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property

import numpy as np
import numpy.typing as npt

from .graph import connected_components
from .keyframe import Keyframe, PatchEvent
from .mesh import ObjectMesh
from .render import o3d_tensor
from .topology import flip_solver, geodesic_tracer, mesh_cache

#: Default frame rate of pad motions (frames per second), the paper's 10 fps.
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
        return geodesic_tracer(self.mesh)

    @cached_property
    def _tangent_frames(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        bx, by, bn = self._vector_heat.get_tangent_frames()
        return np.asarray(bx), np.asarray(by), np.asarray(bn)

    @cached_property
    def _scene(self):
        import open3d as o3d

        scene = o3d.t.geometry.RaycastingScene()
        scene.add_triangles(
            o3d_tensor(self.mesh.vertices.astype(np.float32)), o3d_tensor(self.mesh.faces.astype(np.uint32))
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

    def nearest_vertex(self, point: npt.ArrayLike) -> int:
        """Index of the mesh vertex nearest a point (metres)."""
        return int(self.mesh.kdtree.query(np.asarray(point, float))[1])

    def surface_point(self, point: npt.ArrayLike) -> tuple[int, np.ndarray, np.ndarray]:
        """Closest surface point to `point`: (face index, barycentric weights (3,), position (3,))."""

        query = o3d_tensor(np.asarray(point, np.float32).reshape(1, 3))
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
    if "pad_fields" not in store:
        store["pad_fields"] = SurfaceFields(mesh)
    return store["pad_fields"]


# --------------------------------------------------------------------------------------------
# Pad trajectories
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

    def unit(axis: tuple[float, float, float]) -> np.ndarray:
        return np.asarray(axis, float) / np.linalg.norm(axis)

    def axis_of(wp: PadWaypoint) -> np.ndarray | None:
        return None if wp.axis is None else unit(wp.axis)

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
    # A waypoint without an axis takes its neighbour's, so the axis blends only when one is given.
    ax_a = a.axis if a.axis is not None else b.axis
    ax_b = b.axis if b.axis is not None else a.axis
    if ax_a is not None and ax_b is not None:
        blend = (1 - s) * unit(ax_a) + s * unit(ax_b)
        axis = blend / np.linalg.norm(blend)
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


def _keep_centre_piece(mesh: ObjectMesh, labels: np.ndarray, i: int, centre: int) -> None:
    """Unlabel (in place) every piece of label i but the one holding its centre vertex."""
    parts = connected_components(mesh, labels == i)
    for part in parts if len(parts) > 1 else ():
        if not np.isin(centre, part):
            labels[part] = -1


def _one_disk(mesh: ObjectMesh, labels: np.ndarray, i: int, centre: int) -> None:
    """Make pad i's vertices (in place) one disk round its centre, as a finger pad's contact is.

    The blended distance field can dip below 1 on a stray vertex beyond a fold (ellipses on the
    bull: a one-vertex second component, which every method's keyframe check refuses): only the
    piece holding the centre is in contact. And a geodesic disk wider than a thin part (a leg, a
    blade) rings it into a band no fingertip makes: there the pad touches only the side facing it
    (vertex normals within 90 deg of the centre's). A ring round a protrusion that sticks out
    along the centre's normal (three keyframes on the bull: an 11 mm pad round the base of a
    horn) faces the finger all round and stays a band; such a keyframe's patch takes the horn in.
    """
    _keep_centre_piece(mesh, labels, i, centre)
    mask = labels == i
    if len(connected_components(mesh, ~mask)) > 1:
        away = mask & (mesh.vertex_normals @ mesh.vertex_normals[centre] <= 0.0)
        labels[away] = -1
        _keep_centre_piece(mesh, labels, i, centre)


def waypoint(t: float, v: int, r: float, minor: float | None = None,
             axis: Sequence[float] | None = None) -> PadWaypoint:
    """PadWaypoint at time t (s) on vertex v, radius r (m), optional minor radius and major axis."""
    major: tuple[float, float, float] | None = None
    if axis is not None:
        xyz = [float(x) for x in axis]
        if len(xyz) != 3:
            raise ValueError(f"waypoint: axis must be a 3-vector (x, y, z), got {len(xyz)} components")
        major = (xyz[0], xyz[1], xyz[2])
    return PadWaypoint(time=t, vertex=int(v), radius=r, minor_radius=minor, axis=major)


# --------------------------------------------------------------------------------------------
# Pads sampled in time: the label of every vertex, keyframes, events
# --------------------------------------------------------------------------------------------
class PadTruth:
    """Labels of pads at any time; for classes with mesh, pads, duration, keyframe_times, frame_rate."""

    mesh: ObjectMesh
    pads: list[PadTrajectory]
    duration: float  # seconds; frames run from 0 to duration inclusive
    keyframe_times: list[float]
    frame_rate: float

    def _check_pads(self, what: str) -> None:
        labels = [p.label for p in self.pads]
        if len(set(labels)) != len(labels):
            raise ValueError(f"{what}: duplicate pad labels {labels}")
        self._truth_cache: dict[float, np.ndarray] = {}

    @property
    def names(self) -> list[str]:
        """All labels, in a fixed order (truth_labels indexes into this)."""
        return [p.label for p in self.pads]

    @property
    def fields(self) -> SurfaceFields:
        """The cached geometry fields of the mesh."""
        return surface_fields(self.mesh)

    def frame_times(self) -> np.ndarray:
        """Frame times (seconds) at `frame_rate` from 0 to `duration` inclusive."""
        n = int(round(self.duration * self.frame_rate)) + 1
        return np.arange(n) / self.frame_rate

    def truth_labels(self, t: float) -> np.ndarray:
        """(V,) int32 label per vertex at time t (seconds): -1 none, else index into names."""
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
        # A pad in contact always holds at least the vertex at its centre, however small, and is
        # one disk round it.
        for i, centre in centres:
            labels[centre] = i
        for i, centre in centres:
            _one_disk(self.mesh, labels, i, centre)
        if len(self._truth_cache) > 256:
            self._truth_cache.clear()
        self._truth_cache[key] = labels
        return labels.copy()

    def truth_membership(self, t: float) -> dict[str, np.ndarray]:
        """Labels at time t as {label: (V,) bool} for the pads in contact at t."""
        labels = self.truth_labels(t)
        out = {name: labels == i for i, name in enumerate(self.names)}
        return {k: m for k, m in out.items() if m.any()}

    def _annotate(self, labels: np.ndarray, t: float) -> np.ndarray:
        """Keyframe labels as annotated at time t: here exactly the pads (no annotation errors)."""
        return labels

    def keyframes(self, times: Sequence[float] | None = None) -> list[Keyframe]:
        """Keyframes sampled from the pads at `times` (default keyframe_times).

        Each keyframe names only the labels present at its time (in pad order), so created
        and deleted patches appear in one neighbouring keyframe only, as in an annotated scan.
        """
        out = []
        for t in self.keyframe_times if times is None else times:
            truth = self.truth_labels(t)
            present = [i for i in range(len(self.pads)) if (truth == i).any()]
            remap = np.full(len(self.pads) + 1, -1, dtype=np.int32)
            remap[np.array(present, dtype=np.int64)] = np.arange(len(present), dtype=np.int32)
            labels = np.where(truth >= 0, remap[np.maximum(truth, 0)], -1).astype(np.int32)
            out.append(
                Keyframe(
                    labels=self._annotate(labels, float(t)),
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

    def patch_events(self) -> list[PatchEvent]:
        """The events as PatchEvent objects (what ct_interpolate's InterpolationOptions take)."""
        return [PatchEvent(label=label, kind=kind, time=t) for label, kind, t in self.events()]


@dataclass
class PadMotion(PadTruth):
    """Pads moving on a mesh for `duration` seconds, sampled as keyframes at `keyframe_times`."""

    mesh: ObjectMesh
    pads: list[PadTrajectory]
    duration: float  # seconds; frames run from 0 to duration inclusive
    keyframe_times: list[float]
    frame_rate: float = DEFAULT_FRAME_RATE

    def __post_init__(self) -> None:
        self._check_pads("pad motion")
