"""Contact patch interpolation between annotated keyframes (paper sections III.C and IV.D-G).

`interpolate(mesh, keyframes, options)` precomputes everything once: patches of every keyframe
(P, PB, PR), interpolation boundaries IB with their correspondence, and the geodesic vertex tracks
(the paper's B x T matrix M per patch and keyframe interval, plus the root's track). Any frame is
then rebuilt on demand: PB(t) by fewest-hop vertex paths between cyclic neighbours of IB(t), P(t)
by a flood fill from PR(t) bounded by PB(t). Frames at keyframe times return the keyframe's own
patches exactly. A patch present on one side of a keyframe interval only is created from (deleted
into) its root, a source (sink) with no area, at an adjustable event time (default: the midpoint).
"""
from __future__ import annotations

import math
import threading
import time as _time
from collections import OrderedDict
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field

import numpy as np

from ct_mesh import graph
from ct_mesh.keyframe import Keyframe, KeyframeError, PatchEvent
from ct_mesh.mesh import ObjectMesh, is_known_valid
from ct_mesh.topology import (
    closest_points_on_triangle_groups,
    geodesic_tracer,
    half_edges,
    hop_walk,
    mesh_cache,
    vertex_faces,
)

from .carried import carry_patch, centre_vertex, geodesic_centre
from .geodesics import PATH_METHODS, PathTracer
from .interpolation_boundary import boundary_point_count, correspondence, interpolation_boundary, orient_cycle
from .patches import Patch, PatchError, extract_patches

EVENT_KINDS = ("create", "delete")
#: How a patch present in both keyframes of an interval moves: "carried" (default; the boundary in
#: the root's geodesic polar coordinates, ct_interpolate.carried) or "paper" (each IB point on its
#: own geodesic IB_i[j] -> IB_f[j], paper IV.E-F).
BOUNDARY_MOTIONS = ("carried", "paper")
#: Notes (Interpolation.notes) are written when a correspondence turns a patch by more than this
#: (degrees) between two keyframes, or when a frame's patch area leaves this band around the
#: keyframes' linearly interpolated area: both are signs of a twisted correspondence or a collapse.
TWIST_NOTE_DEG = 60.0
AREA_NOTE_BAND = (0.5, 2.0)
_FRAME_CACHE_SIZE = 512


class InterpolationError(ValueError):
    """Bad interpolation input (the message names the input and what is wrong)."""


@dataclass
class InterpolationOptions:
    """How to interpolate: frame rate (Hz), IB point count or spacing (metres), path method, events."""

    frame_rate: float = 10.0
    boundary_point_count: int | None = None
    boundary_point_spacing: float | None = None
    path_method: str = "flip"  # "flip" (edge-flip geodesics) | "dijkstra" | "euclidean" (baselines)
    boundary_motion: str = "carried"  # "carried" | "paper" (BOUNDARY_MOTIONS)
    events: list[PatchEvent] = field(default_factory=list)


@dataclass
class ContactPatch:
    """One patch at one frame; mirrors ct_interfaces/msg/ContactPatch."""

    label: str
    root_only: bool  # a patch being created/deleted that is only its root: no vertices, zero area
    vertices: np.ndarray  # (n,) sorted int64, boundary included
    boundary_points: np.ndarray  # (b,3) metres, PB as a closed cycle (CCW about the outward normal)
    boundary_vertices: np.ndarray  # (b,) int64 mesh vertex of each boundary point
    root_vertex: int
    root_point: np.ndarray  # (3,) metres
    centroid: np.ndarray  # (3,) area-weighted centroid moved onto the patch surface (contact target)
    normal: np.ndarray  # (3,) unit outward normal (area-weighted over the patch)
    area: float  # m^2, sum of the patch vertices' areas (one third of each adjacent face)


@dataclass
class ContactFrame:
    """All patches present at one frame; mirrors ct_interfaces/msg/ContactFrame."""

    index: int
    time: float  # seconds (same clock as the keyframe times)
    patches: list[ContactPatch]

    def patch(self, label: str) -> ContactPatch | None:
        """The patch called `label`, or None if it is absent at this frame."""
        for p in self.patches:
            if p.label == label:
                return p
        return None


@dataclass
class PatchTrack:
    """One patch's motion across one keyframe interval: IB vertex tracks M (B x T) and root track."""

    label: str
    kind: str  # "move" | "create" | "delete"
    interval: int  # keyframe interval index k (keyframes k and k+1) of the keyframe subdivision
    first_frame: int  # global frame index of column 0
    ib: np.ndarray  # (B, T) int64 vertex matrix M
    root: np.ndarray  # (T,) int64 root vertex per column
    area_start: float  # m^2 at column 0 (0 for a creation)
    area_end: float  # m^2 at the last column (0 for a deletion)
    twist_deg: float = 0.0  # how far the correspondence turns the patch between the keyframes

    @property
    def last_frame(self) -> int:
        """Global frame index of the last column."""
        return self.first_frame + self.ib.shape[1] - 1


def interpolate(mesh: ObjectMesh, keyframes: list[Keyframe], options: InterpolationOptions | None = None,
                progress: Callable[[int, int], None] | None = None) -> Interpolation:
    """Precompute the interpolation of `keyframes` on `mesh` (raises InterpolationError on bad input)."""
    options = options or InterpolationOptions()
    timings: dict[str, float] = {}
    t_start = _time.perf_counter()
    fps = _check_options(options)
    keyframes = list(keyframes)
    _check_keyframes(mesh, keyframes)
    t0 = keyframes[0].time
    kf_frames = subdivide_keyframes(keyframes, fps)

    t = _time.perf_counter()
    patches: list[dict[str, Patch]] = []
    for k, kf in enumerate(keyframes):
        try:
            patches.append(extract_patches(mesh, kf))
        except PatchError as e:
            raise InterpolationError(f"keyframe {k} (t={kf.time:g} s): {e}") from e
    labels: list[str] = []
    for p in patches:
        labels.extend(n for n in p if n not in labels)
    timings["patches"] = _time.perf_counter() - t

    t = _time.perf_counter()
    counts = _boundary_counts(mesh, patches, labels, options)
    events = _assign_events(keyframes, patches, options.events, labels)
    timings["boundary_counts"] = _time.perf_counter() - t

    t = _time.perf_counter()
    tracer = PathTracer(mesh, options.path_method)
    # A mesh that validate_mesh found clean (load_mesh checks every file) is accepted by both
    # potpourri3d solvers; they are then built only if needed (the carried motion traces on
    # submeshes around each patch). Any other mesh is tried now, so a bad one is refused by name.
    try:
        if not is_known_valid(mesh):
            _ = tracer.solver
    except (RuntimeError, ValueError) as e:
        raise InterpolationError(
            f"mesh {mesh.uri or '(in memory)'}: the edge-flip geodesic solver rejected it ({e}); it needs a "
            "manifold, oriented mesh: repair it (ct_mesh.repair_mesh) or use path_method='dijkstra'") from e
    if options.boundary_motion == "carried" and not is_known_valid(mesh):
        try:
            geodesic_tracer(mesh)  # the exp map of the carried motion: needs a manifold mesh too
        except (RuntimeError, ValueError) as e:
            raise InterpolationError(
                f"mesh {mesh.uri or '(in memory)'}: the geodesic tracer of boundary_motion='carried' rejected it "
                f"({e}); it needs a manifold, oriented mesh: repair it (ct_mesh.repair_mesh) or use "
                "boundary_motion='paper' with path_method='dijkstra'") from e
    timings["solver"] = _time.perf_counter() - t

    # Plan every track first (cheap) so that progress has a total.
    plans: list[tuple[int, str, str, float | None]] = []  # (interval, label, kind, event time)
    for k in range(len(keyframes) - 1):
        a, b = patches[k], patches[k + 1]
        for label in labels:
            if label in a and label in b:
                plans.append((k, label, "move", None))
            elif label in b:
                plans.append((k, label, "create", events.get((k, label))))
            elif label in a:
                plans.append((k, label, "delete", events.get((k, label))))
    tracks: list[PatchTrack] = []
    notes: list[str] = []
    timings["correspondence"] = 0.0
    timings["paths"] = 0.0
    resolved_events: list[PatchEvent] = []
    for n, (k, label, kind, ev_time) in enumerate(plans):
        i0, i1 = kf_frames[k], kf_frames[k + 1]
        ka, kb = keyframes[k], keyframes[k + 1]
        if kind == "move":
            tracks.append(move_patch(mesh, tracer, patches[k][label], patches[k + 1][label], counts[label],
                                     ka.starts.get(label), kb.starts.get(label), k, i0, i1, timings,
                                     options.boundary_motion))
            twist = tracks[-1].twist_deg
            if twist > TWIST_NOTE_DEG:
                notes.append(f"keyframes {k}-{k + 1} (t={ka.time:g}-{kb.time:g} s): patch {label!r} turns about "
                             f"{twist:.0f} deg between them; if it does not, the IB correspondence is twisted: "
                             f"fix it with Keyframe.starts")
        else:
            if ev_time is None:
                ev_time = 0.5 * (ka.time + kb.time)
            ev_frame = int(round((ev_time - t0) * fps))
            if kind == "create":
                # Never root-only on a keyframe's own frame: that frame shows the keyframe exactly.
                ev_frame = min(max(ev_frame, i0 + 1), i1)
                tracks.append(create_patch(mesh, tracer, patches[k + 1][label], counts[label],
                                           kb.starts.get(label), k, ev_frame, i1, timings, options.boundary_motion))
            else:
                ev_frame = min(max(ev_frame, i0), i1 - 1)
                tracks.append(delete_patch(mesh, tracer, patches[k][label], counts[label],
                                           ka.starts.get(label), k, i0, ev_frame, timings, options.boundary_motion))
            resolved_events.append(PatchEvent(label, kind, float(t0 + ev_frame / fps)))
        if progress is not None:
            progress(n + 1, len(plans))
    t = _time.perf_counter()
    # Warm the per-mesh lookups used by frame reconstruction so the first frame is not slower.
    half_edges(mesh)
    vertex_faces(mesh)
    _neighbour_table(mesh)
    _fill_scratch(mesh, max((len(ks) for ks in _tracks_by_interval(tracks).values()), default=1))
    timings["lookups"] = _time.perf_counter() - t
    timings["total"] = _time.perf_counter() - t_start
    return Interpolation(mesh=mesh, keyframes=keyframes, options=options, patches=patches,
                         labels=labels, keyframe_frames=kf_frames, tracks=tracks,
                         events=resolved_events, stage_timings=timings, path_fallbacks=tracer.fallbacks,
                         notes=notes,
                         path_stats={"paths": tracer.paths, "warm_started": tracer.warm_paths,
                                     "warm_rejected": tracer.warm_rejected, "dijkstra_fallbacks": tracer.fallbacks,
                                     "exp_traces": tracer.exp_traces})


def _tracks_by_interval(tracks: list[PatchTrack]) -> dict[int, list[PatchTrack]]:
    """Tracks grouped by keyframe interval (a frame rebuilds at most one group's patches)."""
    out: dict[int, list[PatchTrack]] = {}
    for tr in tracks:
        out.setdefault(tr.interval, []).append(tr)
    return out


def subdivide_keyframes(keyframes: list[Keyframe], frame_rate: float) -> list[int]:
    """Keyframe subdivision (paper III.C): the frame index of each keyframe at `frame_rate` Hz.

    Keyframe k and k+1 bound interval k, interpolated on its own; two keyframes less than one frame
    apart leave no frame between them and raise InterpolationError.
    """
    t0 = keyframes[0].time
    frames = [int(round((k.time - t0) * frame_rate)) for k in keyframes]
    for k in range(len(keyframes) - 1):
        if frames[k + 1] <= frames[k]:
            raise InterpolationError(
                f"keyframes {k} and {k + 1} (t={keyframes[k].time:g} s and t={keyframes[k + 1].time:g} s) "
                f"are less than one frame apart at {frame_rate:g} frames per second: zero frames between them")
    return frames


@contextmanager
def _timed(timings: dict[str, float], stage: str) -> Iterator[None]:
    """Add the seconds the block takes to timings[stage]."""
    t = _time.perf_counter()
    try:
        yield
    finally:
        timings[stage] = timings.get(stage, 0.0) + _time.perf_counter() - t


def move_patch(mesh: ObjectMesh, tracer: PathTracer, pa: Patch, pb: Patch, count: int,
               start_a: tuple[int, int] | None, start_b: tuple[int, int] | None, interval: int,
               first_frame: int, last_frame: int, timings: dict[str, float],
               motion: str = "paper") -> PatchTrack:
    """A patch in both keyframes of an interval: correspondence IB_i -> IB_f, geodesic matrix M, PR's track.

    motion "paper": each IB point on its own geodesic; "carried": ct_interpolate.carried.carry_patch.
    """
    if motion == "carried":
        ib, root, info = carry_patch(mesh, tracer, pa, pb, count, start_a, start_b, last_frame - first_frame + 1)
        timings["correspondence"] = timings.get("correspondence", 0.0) + info["correspondence_s"]
        timings["paths"] = timings.get("paths", 0.0) + info["paths_s"]
        tracer.exp_traces += info["exp_traces"]
        return PatchTrack(pa.label, "move", interval, first_frame, ib, root, _area(mesh, pa.vertices),
                          _area(mesh, pb.vertices), info["twist_deg"])
    with _timed(timings, "correspondence"):
        ib_a, ib_b = correspondence(mesh, pa.boundary, pb.boundary, count, start_a, start_b)
        twist = correspondence_turn(mesh, ib_a, ib_b)
    with _timed(timings, "paths"):
        frames = last_frame - first_frame + 1
        ib = tracer.geodesic_matrix(ib_a, ib_b, frames)
        root = tracer.geodesic_matrix(np.array([pa.root]), np.array([pb.root]), frames)[0]
    return PatchTrack(pa.label, "move", interval, first_frame, ib, root, _area(mesh, pa.vertices),
                      _area(mesh, pb.vertices), twist)


def correspondence_turn(mesh: ObjectMesh, ib_a: np.ndarray, ib_b: np.ndarray) -> float:
    """Degrees a correspondence IB_a[j] -> IB_b[j] turns the patch: rigid part of the displacements.

    Each boundary point's offset from its IB's mean is compared between the two sides (in 3-D;
    the best rotation about the mean normal's axis is not needed for a twist test): the mean angle
    between matching offsets.
    """
    x = mesh.vertices
    oa = x[ib_a] - x[ib_a].mean(axis=0)
    ob = x[ib_b] - x[ib_b].mean(axis=0)
    cos = np.einsum("ij,ij->i", oa, ob) / np.maximum(
        np.linalg.norm(oa, axis=1) * np.linalg.norm(ob, axis=1), 1e-300)
    return float(np.degrees(np.mean(np.arccos(np.clip(cos, -1.0, 1.0)))))


def _event_source(mesh: ObjectMesh, tracer: PathTracer, patch: Patch, motion: str) -> int:
    """Where a created patch grows from (a deleted one shrinks to): PR (paper), its refined centre (carried).

    A geodesic from the centre to a boundary point, cut at a fraction s, ends at the exp map of s
    times its length: growth from the centre is the radial growth of a pad pressed there, while PR
    may sit 1-3 mm off a curved pad's centre (issue 11).
    """
    if motion != "carried" or tracer.method != "flip":
        return int(patch.root)
    cycle = orient_cycle(mesh, patch.boundary, None, None)
    return geodesic_centre(mesh, tracer, [patch.root, centre_vertex(mesh, patch)], cycle)[0]


def create_patch(mesh: ObjectMesh, tracer: PathTracer, pb: Patch, count: int, start_b: tuple[int, int] | None,
                 interval: int, event_frame: int, last_frame: int, timings: dict[str, float],
                 motion: str = "paper") -> PatchTrack:
    """Creation (paper III.C): the patch grows from a source with no area, from `event_frame`.

    Every IB point starts at the source (`_event_source`: PR, or the refined centre for the carried
    motion) and follows the geodesic to its IB_f point; the root stays there (PR at the keyframe).
    """
    with _timed(timings, "correspondence"):
        ib_b = interpolation_boundary(mesh, pb.boundary, count, start_b)
        source = _event_source(mesh, tracer, pb, motion)
    with _timed(timings, "paths"):
        frames = last_frame - event_frame + 1
        ib = tracer.geodesic_matrix(np.full(len(ib_b), source), ib_b, frames)
    root = np.full(frames, source)
    root[-1] = pb.root
    return PatchTrack(pb.label, "create", interval, event_frame, ib, root, 0.0, _area(mesh, pb.vertices))


def delete_patch(mesh: ObjectMesh, tracer: PathTracer, pa: Patch, count: int, start_a: tuple[int, int] | None,
                 interval: int, first_frame: int, event_frame: int, timings: dict[str, float],
                 motion: str = "paper") -> PatchTrack:
    """Deletion (paper III.C): the patch collapses into a sink with no area by `event_frame`.

    Every IB_i point follows the geodesic to the sink (`_event_source`); the root stays there.
    """
    with _timed(timings, "correspondence"):
        ib_a = interpolation_boundary(mesh, pa.boundary, count, start_a)
        sink = _event_source(mesh, tracer, pa, motion)
    with _timed(timings, "paths"):
        frames = event_frame - first_frame + 1
        ib = tracer.geodesic_matrix(ib_a, np.full(len(ib_a), sink), frames)
    root = np.full(frames, sink)
    root[0] = pa.root
    return PatchTrack(pa.label, "delete", interval, first_frame, ib, root, _area(mesh, pa.vertices), 0.0)


class Interpolation:
    """A precomputed interpolation: frames rebuilt on demand (and cached) from the vertex tracks."""

    def __init__(self, *, mesh: ObjectMesh, keyframes: list[Keyframe], options: InterpolationOptions,
                 patches: list[dict[str, Patch]], labels: list[str], keyframe_frames: list[int],
                 tracks: list[PatchTrack], events: list[PatchEvent], stage_timings: dict[str, float],
                 path_fallbacks: int = 0, path_stats: dict[str, int] | None = None,
                 notes: list[str] | None = None) -> None:
        self.mesh = mesh
        self.keyframes = keyframes
        self.options = options
        self.patches = patches  # per keyframe: label -> Patch
        self.labels = labels  # every label in the series, in order of first appearance
        self.keyframe_frames = keyframe_frames  # frame index of each keyframe
        self.tracks = tracks
        self.events = events  # creation/deletion events as applied (times snapped to frames)
        self.stage_timings = stage_timings  # seconds per precompute stage
        self.path_fallbacks = path_fallbacks  # flip paths replaced by Dijkstra paths
        self.path_stats = dict(path_stats or {})  # how the paths were traced (counts)
        # Warnings about the input or the result (twisted correspondences, implausible areas);
        # frame notes are added when a frame is first built.
        self.notes: list[str] = list(notes or [])
        self._noted: set[tuple[str, int]] = set()
        self.frame_rate = float(options.frame_rate)
        self.keyframe_times = [float(k.time) for k in keyframes]
        self.frame_count = keyframe_frames[-1] + 1
        self.times = self.keyframe_times[0] + np.arange(self.frame_count) / self.frame_rate
        self._cache: OrderedDict[int, ContactFrame] = OrderedDict()
        self._lock = threading.Lock()  # frames may be asked for from several executor threads
        self._by_interval = _tracks_by_interval(tracks)

    def __repr__(self) -> str:
        return (f"Interpolation(frames={self.frame_count}, fps={self.frame_rate:g}, "
                f"keyframes={self.keyframe_times}, labels={self.labels})")

    # ------------------------------------------------------------------ frames

    def frame(self, i: int) -> ContactFrame:
        """Frame i (0-based), rebuilt from the tracks on first use."""
        i = int(i)
        if not 0 <= i < self.frame_count:
            raise InterpolationError(f"frame index {i} is outside [0, {self.frame_count})")
        with self._lock:
            hit = self._cache.get(i)
            if hit is not None:
                self._cache.move_to_end(i)
                return hit
        frame = ContactFrame(index=i, time=float(self.times[i]), patches=self._build(i))
        with self._lock:
            self._cache[i] = frame
            if len(self._cache) > _FRAME_CACHE_SIZE:
                self._cache.popitem(last=False)
        return frame

    def frames(self) -> Iterator[ContactFrame]:
        """Every frame in order (a generator; each is built on first use and cached)."""
        for i in range(self.frame_count):
            yield self.frame(i)

    def frame_at(self, t: float) -> ContactFrame:
        """The frame nearest to time t (seconds; clamped to the series)."""
        t = float(t)
        if not math.isfinite(t):
            raise InterpolationError(f"time {t} s is not finite")
        i = int(round((t - self.keyframe_times[0]) * self.frame_rate))
        return self.frame(min(max(i, 0), self.frame_count - 1))

    def membership(self, i: int) -> dict[str, np.ndarray]:
        """(V,) bool membership of every patch present at frame i (root-only patches are all False)."""
        out = {}
        for p in self.frame(i).patches:
            m = np.zeros(len(self.mesh.vertices), dtype=bool)
            m[p.vertices] = True
            out[p.label] = m
        return out

    def interval_of(self, i: int) -> int:
        """Keyframe interval k holding frame i (keyframe frames belong to the interval they start)."""
        k = int(np.searchsorted(self.keyframe_frames, i, side="right")) - 1
        return min(max(k, 0), len(self.keyframe_frames) - 2)

    def _build(self, i: int) -> list[ContactPatch]:
        if i in self.keyframe_frames:
            k = self.keyframe_frames.index(i)
            return [self._from_keyframe(p) for p in self.patches[k].values()]
        k = self.interval_of(i)
        out: list[ContactPatch | None] = []
        todo: list[tuple[int, PatchTrack, np.ndarray, int, float]] = []
        for tr in self._by_interval.get(k, []):
            if not tr.first_frame <= i <= tr.last_frame:
                continue  # created later / already deleted
            c = i - tr.first_frame
            root = int(tr.root[c])
            ib = tr.ib[:, c]
            if (tr.kind == "create" and c == 0) or (tr.kind == "delete" and c == tr.ib.shape[1] - 1):
                out.append(self._root_only(tr.label, root))
                continue
            # Where IB(t) and PR(t) still (or already) sit exactly on a keyframe's, show that
            # keyframe's patch: a patch at rest must not flicker between its PB and the BFS one.
            if tr.kind != "create" and root == tr.root[0] and np.array_equal(ib, tr.ib[:, 0]):
                out.append(self._from_keyframe(self.patches[k][tr.label]))
                continue
            if tr.kind != "delete" and root == tr.root[-1] and np.array_equal(ib, tr.ib[:, -1]):
                out.append(self._from_keyframe(self.patches[k + 1][tr.label]))
                continue
            s = c / max(tr.ib.shape[1] - 1, 1)
            expected = (1.0 - s) * tr.area_start + s * tr.area_end
            todo.append((len(out), tr, ib, root, expected))
            out.append(None)
        # Every reconstructed patch of the frame in one pass (shared vectorised calls).
        built = reconstruct_patches(self.mesh, [t[2] for t in todo], [t[3] for t in todo], [t[4] for t in todo])
        items = []
        for (_slot, tr, _ib, root, _expected), (vertices, walk) in zip(todo, built):
            items.append((tr.label, vertices, walk, int(walk[0]) if len(walk) <= 1 else root))
        for (slot, tr, _ib, _root, expected), patch in zip(todo, self._contact_patches(items)):
            self._check_area(tr, i, patch.area, expected)
            out[slot] = patch
        return [p for p in out if p is not None]

    def _check_area(self, tr: PatchTrack, i: int, area: float, expected: float) -> None:
        """Note (once per patch and interval) a frame whose patch area leaves AREA_NOTE_BAND."""
        lo, hi = AREA_NOTE_BAND
        if expected <= 0 or lo * expected <= area <= hi * expected:
            return
        with self._lock:
            if (tr.label, tr.interval) in self._noted:
                return
            self._noted.add((tr.label, tr.interval))
            self.notes.append(
                f"frame {i} (t={self.times[i]:.3f} s): patch {tr.label!r} has {area / expected:.2f}x the area "
                f"interpolated between its keyframes ({area * 1e6:.0f} mm^2 against {expected * 1e6:.0f} mm^2): "
                f"it may have collapsed or leaked; check its keyframes")

    # ------------------------------------------------------------------ patch construction

    def _from_keyframe(self, p: Patch) -> ContactPatch:
        return self._contact_patch(p.label, p.vertices, p.boundary, p.root)

    def _root_only(self, label: str, root: int) -> ContactPatch:
        m = self.mesh
        patch = ContactPatch(label=label, root_only=True, vertices=np.zeros(0, dtype=np.int64),
                             boundary_points=np.zeros((0, 3)), boundary_vertices=np.zeros(0, dtype=np.int64),
                             root_vertex=root, root_point=m.vertices[root].copy(),
                             centroid=m.vertices[root].copy(), normal=m.vertex_normals[root].copy(), area=0.0)
        _freeze(patch)
        return patch

    def _contact_patch(self, label: str, vertices: np.ndarray, boundary: np.ndarray, root: int) -> ContactPatch:
        return self._contact_patches([(label, vertices, boundary, root)])[0]

    def _contact_patches(self, items: list[tuple[str, np.ndarray, np.ndarray, int]]) -> list[ContactPatch]:
        """ContactPatch of each (label, vertices, boundary, root); the surface lookups of all in one call."""
        m = self.mesh
        indptr, vf = vertex_faces(m)
        raws, fans, stats = [], [], []
        for _label, vertices, _boundary, _root in items:
            x = m.vertices[vertices]
            w = m.vertex_areas[vertices]
            area = float(w.sum())
            raw = (w[:, None] * x).sum(axis=0) / area if area > 0 else x.mean(axis=0)
            # Onto the surface: nearest patch vertex, then the nearest point of its adjacent triangles.
            nearest = int(vertices[int(np.argmin(np.linalg.norm(x - raw, axis=1)))])
            raws.append(raw)
            fans.append(vf[indptr[nearest]:indptr[nearest + 1]])
            stats.append((area, (w[:, None] * m.vertex_normals[vertices]).sum(axis=0)))
        if not items:
            return []
        fids_all = np.concatenate(fans)
        group = np.repeat(np.arange(len(items)), [len(f) for f in fans])
        centroids, which = closest_points_on_triangle_groups(np.array(raws), m.vertices[m.faces[fids_all]], group)
        out = []
        for j, ((label, vertices, boundary, root), (area, n), fids) in enumerate(zip(items, stats, fans)):
            norm = float(np.linalg.norm(n))
            normal = n / norm if norm > 1e-12 else np.asarray(m.face_normals[fids[which[j]]], dtype=np.float64)
            boundary = np.asarray(boundary, dtype=np.int64)
            patch = ContactPatch(label=label, root_only=False, vertices=np.asarray(vertices, dtype=np.int64),
                                 boundary_points=m.vertices[boundary], boundary_vertices=boundary,
                                 root_vertex=int(root), root_point=m.vertices[int(root)].copy(),
                                 centroid=centroids[j].copy(), normal=normal, area=area)
            _freeze(patch)
            out.append(patch)
        return out


def _freeze(patch: ContactPatch) -> None:
    """Make a cached patch's arrays read-only: frames (and keyframe patches) share them."""
    for name in ("vertices", "boundary_points", "boundary_vertices", "root_point", "centroid", "normal"):
        getattr(patch, name).setflags(write=False)


def reconstruct_patch(mesh: ObjectMesh, ib: np.ndarray, root: int,
                      expected_area: float) -> tuple[np.ndarray, np.ndarray]:
    """P(t) and PB(t) from IB(t) and PR(t): (sorted patch vertices, boundary walk).

    PB(t) joins cyclic IB(t) neighbours by fewest-hop vertex paths; the interior is flood filled
    from the root (see flood_fill). A fill larger than half the object while the keyframes say the
    patch is smaller came from the wrong side of PB(t), so the other side is taken: the result never
    leaks over the whole object. The work is proportional to the patch, not to the mesh (no (V,)
    array per call), except in that wrong-side case.
    """
    return reconstruct_patches(mesh, [ib], [root], [expected_area])[0]


def reconstruct_patches(mesh: ObjectMesh, ibs: list[np.ndarray], roots: list[int],
                        expected_areas: list[float]) -> list[tuple[np.ndarray, np.ndarray]]:
    """reconstruct_patch for every patch of a frame at once (same results, one vectorised pass).

    A frame's patches share each numpy call of the boundary search and the flood fill, so the
    per-call overhead is paid once per frame rather than once per patch.
    """
    walks = boundary_walks(mesh, ibs)
    out: list[tuple[np.ndarray, np.ndarray]] = [(np.zeros(0, dtype=np.int64),) * 2] * len(walks)
    full = [j for j, w in enumerate(walks) if len(w) > 1]
    for j, w in enumerate(walks):
        if len(w) <= 1:
            v = np.asarray(w[:1] if len(w) else np.asarray(ibs[j][:1]), dtype=np.int64)
            out[j] = (v, v)
    insides = _enclosed_many(mesh, [walks[j] for j in full], [int(roots[j]) for j in full])
    half = 0.5 * _total_area(mesh)
    for j, inside in zip(full, insides):
        walk = walks[j]
        member = np.union1d(inside, walk)
        area = float(mesh.vertex_areas[member].sum())
        if area > half and expected_areas[j] < half:
            other = np.ones(len(mesh.vertices), dtype=bool)
            other[inside] = False
            member = np.flatnonzero(other)
        out[j] = (member.astype(np.int64), walk)
    return out


def boundary_bfs(mesh: ObjectMesh, ib: np.ndarray) -> np.ndarray:
    """PB(t) from IB(t) (paper IV.G): closed vertex walk by fewest-hop (BFS) paths between cyclic neighbours."""
    return boundary_walks(mesh, [ib])[0]


def boundary_walks(mesh: ObjectMesh, ibs: list[np.ndarray]) -> list[np.ndarray]:
    """boundary_bfs of several IB(t) at once: one hop_paths call for all their neighbour pairs."""
    cleaned = []
    for ib in ibs:
        ib = np.asarray(ib, dtype=np.int64)
        keep = np.concatenate([[True], ib[1:] != ib[:-1]])
        ib = ib[keep]
        if len(ib) > 1 and ib[-1] == ib[0]:
            ib = ib[:-1]
        cleaned.append(ib)
    multi = [j for j, ib in enumerate(cleaned) if len(ib) > 1]
    out = [ib.copy() for ib in cleaned]
    if not multi:
        return out
    a = np.concatenate([cleaned[j] for j in multi])
    joined, offsets = hop_walk(mesh, a, np.concatenate([_next(cleaned[j]) for j in multi]))
    at = 0
    for j in multi:
        n = len(cleaned[j])
        out[j] = _drop_spurs(joined[offsets[at]:offsets[at + n]])
        at += n
    return out


def _next(cycle: np.ndarray) -> np.ndarray:
    """The cycle shifted by one (np.roll(cycle, -1) without its overhead)."""
    return np.concatenate((cycle[1:], cycle[:1]))


def _drop_spurs(walk: np.ndarray) -> np.ndarray:
    """Drop immediate back-and-forth spurs (a -> b -> a), which enclose nothing, and close the walk."""
    if len(walk) >= 3 and not (walk == _next(walk)).any() and not (walk[:-2] == walk[2:]).any() \
            and walk[-2] != walk[0] and walk[-1] != walk[1]:
        return walk.astype(np.int64)  # no repeat and no a -> b -> a, also across the closing join
    out: list[int] = []
    for v in walk.tolist():
        if len(out) >= 2 and out[-2] == v:
            out.pop()
            continue
        if out and out[-1] == v:
            continue
        out.append(v)
    while len(out) >= 3 and out[1] == out[-1]:
        out.pop(0)
        out.pop()
    while len(out) >= 2 and out[0] == out[-1]:
        out.pop()
    return np.asarray(out, dtype=np.int64)


def flood_fill(mesh: ObjectMesh, walk: np.ndarray, root: int) -> np.ndarray:
    """P(t) from PB(t) and PR(t) (paper IV.G): (V,) bool vertices enclosed by the CCW walk, PB(t) excluded.

    Each region reached from the root or from a vertex just left of the walk is kept if it touches
    the walk more on its left (inside, for a counter-clockwise PB) than on its right.
    """
    out = np.zeros(len(mesh.vertices), dtype=bool)
    out[enclosed_vertices(mesh, walk, root)] = True
    return out


def enclosed_vertices(mesh: ObjectMesh, walk: np.ndarray, root: int) -> np.ndarray:
    """flood_fill as sorted vertex indices, in time proportional to the regions filled (not to V).

    Visited marks live in a per-mesh, per-thread scratch array that is reset only where it was
    written, so a frame's patches cost their own size (issue 11: no O(V) array per patch per frame).
    """
    return _enclosed_many(mesh, [walk], [root])[0]


#: Padded neighbour tables are used up to this vertex degree (beyond it, CSR expansion).
_PAD_MAX_DEGREE = 32


def _neighbour_table(mesh: ObjectMesh) -> np.ndarray | None:
    """(V + 1, D) int64 neighbours of each vertex padded with V (a dummy, always blocked), cached; or None."""
    store = mesh_cache(mesh)
    if "neighbour_table" not in store:
        adj = graph.vertex_adjacency(mesh)
        n = len(mesh.vertices)
        deg = np.diff(adj.indptr)
        d = int(deg.max()) if n else 0
        table = None
        if d <= _PAD_MAX_DEGREE:
            table = np.full((n + 1, max(d, 1)), n, dtype=np.int64)
            rows = np.repeat(np.arange(n), deg)
            cols = np.arange(len(adj.indices)) - np.repeat(adj.indptr[:-1], deg)
            table[rows, cols] = adj.indices
        store["neighbour_table"] = table
    return store["neighbour_table"]


def _fill_scratch(mesh: ObjectMesh, slots: int) -> tuple[np.ndarray, np.ndarray]:
    """Per-thread (mark, stamp) scratch of `slots` x (V + 1) entries; mark is 0 except the dummies (-1)."""
    stride = len(mesh.vertices) + 1
    local = mesh_cache(mesh).setdefault("fill_scratch", threading.local())
    mark = getattr(local, "mark", None)
    if mark is None or len(mark) < slots * stride:
        mark = local.mark = np.zeros(slots * stride, dtype=np.int32)  # 0 free, -1 walk, k region
        mark[stride - 1::stride] = -1  # the padding vertex of every slot: never entered
        local.stamp = np.zeros(slots * stride, dtype=np.int32)
    return mark, local.stamp


def _enclosed_many(mesh: ObjectMesh, walks: list[np.ndarray], roots: list[int]) -> list[np.ndarray]:
    """enclosed_vertices of several (walk, root) pairs at once, each in its own scratch slot.

    Same rule as one at a time: the root's region first, then each not yet reached left-of-walk
    vertex in walk order starts a new region; a region is kept if it meets the walk's left side at
    least as often as its right. The root regions of all patches grow in one vectorised BFS; the
    rare left seeds outside them are grown one by one afterwards.
    """
    count = len(walks)
    if count == 0:
        return []
    n = len(mesh.vertices)
    stride = n + 1
    mark, stamp = _fill_scratch(mesh, count)
    table = _neighbour_table(mesh)
    adj = graph.vertex_adjacency(mesh)
    he = half_edges(mesh)
    base = np.arange(count, dtype=np.int64) * stride
    walks = [np.asarray(w, dtype=np.int64) for w in walks]
    sizes = np.array([len(w) for w in walks])
    owner = np.repeat(np.arange(count), sizes)
    walk_all = np.concatenate(walks)
    nxt_all = np.concatenate([_next(w) for w in walks])
    walk_g = walk_all + base[owner]
    touched = [walk_g]

    def expand(front: np.ndarray) -> np.ndarray:
        """Flat neighbour indices of flat vertices `front` (same slot), unvisited, deduplicated."""
        off = (front // stride) * stride
        v = front - off
        if table is not None:
            nb = (table[v] + off[:, None]).ravel()
        else:
            starts = adj.indptr[v]
            cnt = adj.indptr[v + 1] - starts
            offs = np.repeat(starts - (np.cumsum(cnt) - cnt), cnt) + np.arange(int(cnt.sum()))
            nb = adj.indices[offs].astype(np.int64) + np.repeat(off, cnt)
        nb = nb[mark[nb] == 0]
        stamp[nb] = np.arange(len(nb))
        return nb[stamp[nb] == np.arange(len(nb))]

    kept: list[list[np.ndarray]] = [[] for _ in range(count)]
    try:
        mark[walk_g] = -1
        _, left = he.lookup(walk_all, nxt_all)
        _, right = he.lookup(nxt_all, walk_all)
        lo, ro = owner[left >= 0], owner[right >= 0]
        left_g = left[left >= 0] + base[lo]
        right_g = right[right >= 0] + base[ro]
        free_l, free_r = mark[left_g] != -1, mark[right_g] != -1
        left_g, lo = left_g[free_l], lo[free_l]
        right_g, ro = right_g[free_r], ro[free_r]
        # The root regions (id 1) of every patch together.
        root_g = np.asarray(roots, dtype=np.int64) + base
        front = root_g[mark[root_g] != -1]
        mark[front] = 1
        parts = [front]
        while front.size:
            front = expand(front)
            mark[front] = 1
            parts.append(front)
        grown = np.sort(np.concatenate(parts))
        touched.append(grown)
        region_owner = grown // stride
        n_left = np.bincount(lo[mark[left_g] == 1], minlength=count)
        n_right = np.bincount(ro[mark[right_g] == 1], minlength=count)
        bounds = np.searchsorted(region_owner, np.arange(count + 1))
        for j in range(count):
            if bounds[j + 1] > bounds[j] and n_left[j] >= n_right[j]:
                kept[j].append(grown[bounds[j]:bounds[j + 1]] - base[j])
        # Left seeds outside every root region, in walk order, one region each (rare).
        pending = left_g[mark[left_g] == 0]
        region_id = 1
        for s in pending.tolist():
            if mark[s] != 0:
                continue
            j = s // stride
            region_id += 1
            front = np.array([s], dtype=np.int64)
            mark[front] = region_id
            parts = [front]
            while front.size:
                front = expand(front)
                mark[front] = region_id
                parts.append(front)
            region = np.concatenate(parts)
            touched.append(region)
            mine_l, mine_r = left_g[lo == j], right_g[ro == j]
            if int((mark[mine_l] == region_id).sum()) >= int((mark[mine_r] == region_id).sum()):
                kept[j].append(np.sort(region) - base[j])
    finally:
        for t in touched:
            mark[t] = 0
    return [np.sort(np.concatenate(k)) if k else np.zeros(0, dtype=np.int64) for k in kept]


def _total_area(mesh: ObjectMesh) -> float:
    """Surface area as the sum of vertex areas, cached per mesh."""
    store = mesh_cache(mesh)
    if "vertex_area_total" not in store:
        store["vertex_area_total"] = float(mesh.vertex_areas.sum())
    return store["vertex_area_total"]


def _area(mesh: ObjectMesh, vertices: np.ndarray) -> float:
    return float(mesh.vertex_areas[vertices].sum())


def _check_options(options: InterpolationOptions) -> float:
    fps = options.frame_rate
    try:
        fps = float(fps)
    except (TypeError, ValueError):
        raise InterpolationError(f"frame_rate {options.frame_rate!r}: expected a number of frames per second") from None
    if not math.isfinite(fps) or fps <= 0:
        raise InterpolationError(f"frame_rate {options.frame_rate!r}: must be a positive number of frames per "
                                 "second, otherwise there are zero frames")
    if options.boundary_point_count is not None and options.boundary_point_spacing is not None:
        raise InterpolationError("give boundary_point_count or boundary_point_spacing, not both")
    if options.boundary_point_count is not None and int(options.boundary_point_count) < 3:
        raise InterpolationError(f"boundary_point_count {options.boundary_point_count}: need at least 3 points")
    if options.boundary_point_spacing is not None:
        sp = float(options.boundary_point_spacing)
        if not math.isfinite(sp) or sp <= 0:
            raise InterpolationError(f"boundary_point_spacing {options.boundary_point_spacing!r}: must be a "
                                     "positive distance in metres")
    if options.boundary_motion not in BOUNDARY_MOTIONS:
        raise InterpolationError(f"boundary_motion {options.boundary_motion!r}: expected one of "
                                 f"{', '.join(BOUNDARY_MOTIONS)}")
    if options.path_method not in PATH_METHODS:
        raise InterpolationError(f"path_method {options.path_method!r}: expected one of {', '.join(PATH_METHODS)}")
    return fps


def _check_keyframes(mesh: ObjectMesh, keyframes: list[Keyframe]) -> None:
    if len(keyframes) < 2:
        raise InterpolationError(f"need at least two keyframes to interpolate, got {len(keyframes)}")
    for k, kf in enumerate(keyframes):
        try:
            kf.validate(f"keyframe {k} (t={kf.time} s)")
            kf.check_mesh(mesh, f"keyframe {k} (t={kf.time:g} s)")
        except KeyframeError as e:
            raise InterpolationError(str(e)) from e
    for k in range(len(keyframes) - 1):
        if not keyframes[k + 1].time > keyframes[k].time:
            raise InterpolationError(
                f"keyframe times must increase: keyframe {k + 1} is at t={keyframes[k + 1].time:g} s, "
                f"not after keyframe {k} at t={keyframes[k].time:g} s")


def _boundary_counts(mesh: ObjectMesh, patches: list[dict[str, Patch]], labels: list[str],
                     options: InterpolationOptions) -> dict[str, int]:
    """IB point count per label, from the longest PB of that label over all keyframes."""
    out = {}
    for label in labels:
        perimeter = max(p[label].boundary_length(mesh) for p in patches if label in p)
        out[label] = boundary_point_count(perimeter, mesh.mean_edge_length, options.boundary_point_count,
                                          options.boundary_point_spacing)
    return out


def _assign_events(keyframes: list[Keyframe], patches: list[dict[str, Patch]], events: list[PatchEvent],
                   labels: list[str]) -> dict[tuple[int, str], float]:
    """Match each event to the keyframe interval where its label appears (create) or vanishes (delete)."""
    out: dict[tuple[int, str], float] = {}
    for ev in events:
        if ev.kind not in EVENT_KINDS:
            raise InterpolationError(f"event for {ev.label!r}: kind {ev.kind!r} is not 'create' or 'delete'")
        if ev.label not in labels:
            raise InterpolationError(f"{ev.kind} event for {ev.label!r}: no keyframe has that patch "
                                     f"(labels: {labels})")
        t = float(ev.time)
        if not math.isfinite(t):
            raise InterpolationError(f"{ev.kind} event for {ev.label!r}: time {ev.time} is not finite")
        match = None
        for k in range(len(keyframes) - 1):
            before, after = ev.label in patches[k], ev.label in patches[k + 1]
            wanted = (not before and after) if ev.kind == "create" else (before and not after)
            if wanted and keyframes[k].time <= t <= keyframes[k + 1].time:
                match = k
                break
        if match is None:
            where = [f"{kf.time:g}" for kf, p in zip(keyframes, patches) if ev.label in p]
            change = "absent before and present after" if ev.kind == "create" else "present before and absent after"
            raise InterpolationError(
                f"{ev.kind} event for {ev.label!r} at t={t:g} s: no keyframe interval around that time where "
                f"{ev.label!r} is {change}"
                f" (the patch is in the keyframes at t = {', '.join(where)} s)")
        if (match, ev.label) in out:
            raise InterpolationError(f"two {ev.kind} events for {ev.label!r} in the keyframe interval "
                                     f"{keyframes[match].time:g}..{keyframes[match + 1].time:g} s")
        out[(match, ev.label)] = t
    return out
