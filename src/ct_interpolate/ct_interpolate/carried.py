"""The "carried" boundary motion: the patch rides on its root along the surface (beyond the paper).

The paper moves every IB point on its own geodesic IB_i[j] -> IB_f[j]. On a curved surface those
geodesics converge and diverge (they bunch a patch in the middle of a long slide) and the
Euclidean correspondence can twist. Here the root PR moves on its geodesic PR_i -> PR_f and the
boundary is carried with it in the root's geodesic polar coordinates (a discrete log map):
each IB point is (r_j, phi_j), r_j the geodesic distance from PR and phi_j the angle of the
geodesic's first direction measured from the root path's direction of travel. Parallel transport
along a geodesic keeps the angle to its tangent, so this angle is the transported one and is
compared directly between the keyframes. The correspondence IB_i -> IB_f is the cyclic offset that
minimises the distance of the two polar point sets, r and phi are interpolated linearly (phi the
short way round), and at frame t each point is mapped back with the exponential map: a straightest
geodesic of length r_j(t) traced from PR(t) in direction phi_j(t) from the travel direction
(potpourri3d's GeodesicTracer), then snapped to the nearest vertex. A rigidly sliding patch so keeps
its shape and size on any surface; growth, shrinkage and turning are interpolated as such.
"""
from __future__ import annotations

import time

import numpy as np

from ct_mesh.mesh import ObjectMesh
from ct_mesh.topology import closest_points_on_triangle_groups, geodesic_tracer, vertex_faces

from .geodesics import PathTracer, resample_polyline
from .interpolation_boundary import OFFSET_SUBSTEPS, _is_reversed, orient_cycle, sample_cycle
from .patches import Patch

#: potpourri3d's own default: no iteration limit on a traced geodesic.
_MAX_ITER = 2**63 - 1
#: A root path shorter than this many mean edges counts as "in place" (no direction of travel).
STILL_EDGES = 0.5


def _unit(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.where(n > 1e-15, n, 1.0)


def _tangent(mesh: ObjectMesh, vertex: int, direction: np.ndarray) -> np.ndarray:
    """`direction` projected into the tangent plane at `vertex` (vertex normal), unit length."""
    n = mesh.vertex_normals[vertex]
    d = direction - np.dot(direction, n) * n
    if np.linalg.norm(d) < 1e-15:  # along the normal: any tangent will do
        d = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
    return _unit(d)


#: The local surface around a patch's motion reaches this factor beyond every path it must hold
#: (edge-graph distances exceed geodesic ones by up to ~15 % on regular triangulations).
LOCAL_SLACK = 1.3
#: ... plus this many mean edge lengths (the triangles a path crosses, the flips beside it).
LOCAL_MARGIN_EDGES = 4.0


class LocalSurface:
    """The part of the mesh a carried patch can reach in one keyframe interval, with its own solvers.

    The carried motion traces geodesics from the patch centres to their boundaries, the centre
    path and the exp-map geodesics of every frame; all stay within the patch's reach of the centre
    path. On the whole mesh each flip geodesic costs O(V) set-up and both solvers O(V) to build
    (issue 11: 1 ms per short path at 50k vertices); on this submesh (vertices whose edge-graph
    distances to the two centres sum to at most LOCAL_SLACK x (centre distance + 2 x reach) plus a
    margin, faces in the mesh's order, so the solvers see the same triangles the same way round)
    they cost the patch's size. An exp-map geodesic that ends near the submesh's rim may have been
    stopped by it and is traced again on the whole mesh (`rim`); `None` from `build` means use the
    whole mesh (the submesh was not a manifold potpourri3d accepts).
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, sub_v: np.ndarray, sub_f: np.ndarray,
                 rim: np.ndarray) -> None:
        import potpourri3d as pp3d

        self.vertices = vertices  # (n,) sorted global vertex ids
        self.faces = faces  # (m,) sorted global face ids
        self.rim = rim  # (k,) sorted global ids of the rim vertices and their neighbours
        self.solver = pp3d.EdgeFlipGeodesicSolver(sub_v, sub_f)
        self.tracer = pp3d.GeodesicTracer(sub_v, sub_f)

    @classmethod
    def build(cls, mesh: ObjectMesh, ca: int, cb: int, reach_a: np.ndarray, reach_b: np.ndarray) -> LocalSurface | None:
        """The submesh around centres ca -> cb holding the vertices `reach_a` / `reach_b` (their PB)."""
        from scipy.sparse.csgraph import dijkstra

        from ct_mesh.graph import vertex_adjacency

        adj = vertex_adjacency(mesh)
        x = mesh.vertices
        edge = float(mesh.mean_edge_length)
        radius = max(float(np.linalg.norm(x[reach_a] - x[ca], axis=1).max(initial=0.0)),
                     float(np.linalg.norm(x[reach_b] - x[cb], axis=1).max(initial=0.0)))
        # First guess at the bound below (edge-graph distances run ~10-20 % over straight ones);
        # doubled until it holds.
        limit = LOCAL_SLACK * 1.25 * (float(np.linalg.norm(x[cb] - x[ca])) + 2.0 * radius) \
            + (LOCAL_MARGIN_EDGES + 2.0) * edge
        for _ in range(8):
            da = dijkstra(adj, directed=False, indices=ca, limit=limit)
            span = float(da[cb])
            ra = float(da[reach_a].max(initial=0.0))
            if np.isfinite(span) and np.isfinite(ra):
                bound = LOCAL_SLACK * (span + 2.0 * max(ra, radius)) + LOCAL_MARGIN_EDGES * edge
                if bound <= limit:
                    break
            limit *= 2.0
        else:
            return None
        db = dijkstra(adj, directed=False, indices=cb, limit=limit)
        rb = float(db[reach_b].max(initial=0.0))
        if not np.isfinite(rb):
            return None
        bound = LOCAL_SLACK * (span + 2.0 * max(ra, rb, radius)) + LOCAL_MARGIN_EDGES * edge
        if bound > limit:
            return None
        inside = np.flatnonzero(da + db <= bound)
        keep_v = np.zeros(len(x), dtype=bool)  # precompute only, once per patch and interval
        keep_v[inside] = True
        fmask = keep_v[mesh.faces].all(axis=1)
        faces = np.flatnonzero(fmask)
        if len(faces) == len(mesh.faces):
            return None  # the whole mesh: nothing to gain
        used = np.unique(mesh.faces[faces])
        if not (np.isin([ca, cb], used).all() and np.isin(reach_a, used).all() and np.isin(reach_b, used).all()):
            return None
        remap = np.full(len(x), -1, dtype=np.int64)
        remap[used] = np.arange(len(used))
        sub_f = remap[mesh.faces[faces]]
        # Rim: vertices on a boundary edge of the submesh, and their neighbours.
        e = np.sort(np.concatenate([sub_f[:, [0, 1]], sub_f[:, [1, 2]], sub_f[:, [2, 0]]]), axis=1)
        key, count = np.unique(e[:, 0] * len(used) + e[:, 1], return_counts=True)
        edge_v = np.unique(np.stack([key // len(used), key % len(used)], axis=1)[count == 1])
        rim_g = used[edge_v]
        ring = adj[rim_g].indices if len(rim_g) else np.zeros(0, dtype=np.int64)
        rim = np.union1d(rim_g, ring)
        try:
            return cls(used, faces, np.ascontiguousarray(x[used]), sub_f, rim)
        except (RuntimeError, ValueError):
            return None

    def local_vertex(self, v: int) -> int:
        """Submesh index of global vertex v."""
        return int(np.searchsorted(self.vertices, v))

    def local_face(self, f: int) -> int:
        """Submesh index of global face f, or -1 if it is not in the submesh."""
        i = int(np.searchsorted(self.faces, f))
        return i if i < len(self.faces) and self.faces[i] == f else -1

    def polyline(self, tracer: PathTracer, a: int, b: int) -> np.ndarray:
        """The flip geodesic a -> b (global vertices) traced on the submesh; the whole mesh's if that fails."""
        if a != b:
            try:
                p = np.asarray(self.solver.find_geodesic_path(self.local_vertex(a), self.local_vertex(b),
                                                              max_iterations=100000))
                if len(p) >= 2 and np.isfinite(p).all():
                    return p
            except RuntimeError:
                pass
        return tracer.polyline(a, b)


def centre_vertex(mesh: ObjectMesh, patch: Patch) -> int:
    """The patch vertex nearest the patch's area-weighted centroid (its centre on the surface)."""
    v = patch.vertices
    w = mesh.vertex_areas[v]
    c = (w[:, None] * mesh.vertices[v]).sum(axis=0) / max(float(w.sum()), 1e-300)
    return int(v[int(np.argmin(np.linalg.norm(mesh.vertices[v] - c, axis=1)))])


#: Rounds of the centre's refinement (`geodesic_centre`); 0 keeps the vertex nearest the centroid.
CENTRE_ROUNDS = 2


def _centre_offset(r: np.ndarray, phi: np.ndarray) -> np.ndarray:
    """Offset (2,) of the centre, in the polar frame, of a loop of polar points (r_j, phi_j).

    (1/pi) x the integral of r(phi) u(phi) dphi, each point weighted by its share of the angle:
    0 about a geodesic disk's centre (r constant) and an ellipse's (r(phi) = r(phi + pi)) however
    curved the surface (the directions at the centre cover the circle whatever the boundary's
    arc lengths; weights by arc length put a cap over a horn tip 6 mm off), and the offset of a
    flat circle's centre to first order.
    """
    order = np.argsort(phi)
    a = phi[order]
    gap = np.diff(np.concatenate([a, a[:1] + 2 * np.pi]))
    share = np.empty(len(a))
    share[order] = 0.5 * (gap + np.roll(gap, 1))
    return (share[:, None] * _polar_xy(r, phi)).sum(axis=0) / np.pi


def geodesic_centre(mesh: ObjectMesh, tracer: PathTracer, starts: list[int], cycle: np.ndarray,
                    local: LocalSurface | None = None) -> tuple[int, np.ndarray, np.ndarray, np.ndarray]:
    """(centre vertex, r, phi, reference) of a patch bounded by `cycle`: the vertex its boundary surrounds evenly.

    Neither the patch root PR (deepest by edge-graph distance) nor the vertex nearest the 3-D
    centroid (which lies below a curved patch) is reliably the pad's geodesic centre: 2-5 mm off
    on the armadillo, the duck and the bull (issue 11), and two geodesics a few mm apart at their
    ends part further in between, which carried whole patches 5 mm off. From each of `starts`
    the centre steps CENTRE_ROUNDS times to the exp map of `_centre_offset` (zero at a geodesic
    disk's or ellipse's centre), stopping when the step is under half an edge or returns to a
    vertex seen; of every vertex visited the one whose boundary distances r spread least (standard
    deviation) is taken, which rejects the steps a thin part's sparse boundary directions bias.
    Returns the polar coordinates of `cycle` about it against the unit tangent `reference` too,
    so they are not traced twice.
    """
    x = mesh.vertices
    found: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}

    def visit(v: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if v not in found:
            ref = _tangent(mesh, v, x[int(cycle[0])] - x[v])
            found[v] = (*polar_coordinates(mesh, tracer, v, cycle, ref, local), ref)
        return found[v]

    for start in dict.fromkeys(int(s) for s in starts):
        centre = start
        for _ in range(CENTRE_ROUNDS + 1):
            r, phi, ref = visit(centre)
            shift = _centre_offset(r, phi)
            if float(np.linalg.norm(shift)) < 0.5 * mesh.mean_edge_length:
                break
            step = shift[0] * ref + shift[1] * np.cross(mesh.vertex_normals[centre], ref)
            if local is not None:
                end = np.asarray(local.tracer.trace_geodesic_from_vertex(local.local_vertex(centre), step))[-1]
            else:
                end = np.asarray(geodesic_tracer(mesh).trace_geodesic_from_vertex(centre, step))[-1]
            moved = int(mesh.kdtree.query(end)[1])
            if moved in found or (local is not None and not np.isin(moved, local.vertices)):
                break
            centre = moved
        else:
            visit(centre)
    best = min(found, key=lambda v: float(np.std(found[v][0])))
    r, phi, ref = found[best]
    return best, r, phi, ref


def _turned(mesh: ObjectMesh, vertex: int, phi: np.ndarray, ref: np.ndarray, new_ref: np.ndarray) -> np.ndarray:
    """Angles `phi` measured from tangent `ref` at `vertex`, re-measured from tangent `new_ref`."""
    side = np.cross(mesh.vertex_normals[vertex], ref)
    delta = float(np.arctan2(np.dot(new_ref, side), np.dot(new_ref, ref)))
    return (phi - delta + np.pi) % (2 * np.pi) - np.pi


def polar_coordinates(mesh: ObjectMesh, tracer: PathTracer, root: int, vertices: np.ndarray,
                      reference: np.ndarray, local: LocalSurface | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(r, phi) of each vertex about `root`: geodesic length and first direction's angle from `reference`.

    `reference` is a unit tangent at the root; phi is counter-clockwise about the outward normal.
    Paths are traced on `local` when given (same geodesics, cost of the patch's size).
    """
    n = mesh.vertex_normals[root]
    side = np.cross(n, reference)
    r = np.zeros(len(vertices))
    phi = np.zeros(len(vertices))
    for j, v in enumerate(np.asarray(vertices, dtype=np.int64).tolist()):
        if v == root:
            continue
        line = local.polyline(tracer, root, v) if local is not None else tracer.polyline(root, v)
        tracer.paths += 1
        seg = np.diff(line, axis=0)
        lengths = np.linalg.norm(seg, axis=1)
        r[j] = float(lengths.sum())
        first = seg[int(np.argmax(lengths > 1e-12 * max(r[j], 1e-12)))]
        d = first - np.dot(first, n) * n
        phi[j] = float(np.arctan2(np.dot(d, side), np.dot(d, reference)))
    return r, phi


def _barycentric(p: np.ndarray, tri: np.ndarray) -> np.ndarray:
    """Barycentric coordinates (3,) of a point on triangle `tri` (3, 3), clipped and normalised."""
    a, b, c = tri
    m = np.stack([b - a, c - a], axis=1)
    uv = np.linalg.lstsq(m, p - a, rcond=None)[0]
    w = np.clip(np.array([1.0 - uv.sum(), uv[0], uv[1]]), 0.0, None)
    return w / w.sum()


def _polar_xy(r: np.ndarray, phi: np.ndarray) -> np.ndarray:
    return np.stack([r * np.cos(phi), r * np.sin(phi)], axis=-1)


#: Weight of the turn in the correspondence cost (relative to the shapes' squared size): a turn is
#: read into a shape change only where it explains the change clearly better than none, so a
#: turning ellipse matches its turned self, a round patch (any turn fits) does not turn, and an
#: ellipse stretching along one axis while shrinking along the other is not taken for a 90 deg
#: turn (at 0.05, `deforming/ellipsoid`'s in-place pad scored 0.73 IoU against the paper's 0.92).
TURN_WEIGHT = 0.5


def _shape_costs(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Per candidate k: residual of the best rotation of polar points a (B,2) onto b[k] (B,2), plus a turn penalty.

    2-D Procrustes in closed form; the penalty (1 - cos of the best rotation, times TURN_WEIGHT and
    the shapes' squared size) keeps a round patch from turning while a turning ellipse still matches.
    """
    dot = np.einsum("jd,kjd->k", a, b)
    cross = np.einsum("j,kj->k", a[:, 0], b[:, :, 1]) - np.einsum("j,kj->k", a[:, 1], b[:, :, 0])
    size = float(np.sum(a * a)) + np.einsum("kjd,kjd->k", b, b)
    norm = np.hypot(dot, cross)
    turn = 1.0 - dot / np.maximum(norm, 1e-300)
    return size - 2.0 * norm + TURN_WEIGHT * size * turn


def _best_cyclic_offset(mesh: ObjectMesh, cycle: np.ndarray, xy: np.ndarray, fixed_xy: np.ndarray,
                        count: int) -> np.ndarray:
    """IB samples of `cycle` (sample_cycle's rule) at the arc offset whose polar points `xy` (one per
    cycle vertex) fit `fixed_xy` best (_shape_costs); all OFFSET_SUBSTEPS x count offsets at once."""
    pts = mesh.vertices[cycle]
    seg = np.linalg.norm(np.roll(pts, -1, axis=0) - pts, axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    total = float(cum[-1])
    offsets = np.arange(count * OFFSET_SUBSTEPS) * total / (count * OFFSET_SUBSTEPS)
    targets = (offsets[:, None] + np.arange(count)[None, :] * total / count) % total
    k = np.clip(np.searchsorted(cum, targets), 1, len(cum) - 1)
    pick = np.where(targets - cum[k - 1] <= cum[k] - targets, k - 1, k) % len(cycle)
    best = int(np.argmin(_shape_costs(fixed_xy, xy[pick])))
    return cycle[pick[best]]


def carry_patch(mesh: ObjectMesh, tracer: PathTracer, pa: Patch, pb: Patch, count: int,
                start_a: tuple[int, int] | None, start_b: tuple[int, int] | None,
                frames: int) -> tuple[np.ndarray, np.ndarray, dict]:
    """(M (B, frames), root track (frames,), diagnostics) of a patch carried from `pa` to `pb`.

    Columns 0 and frames - 1 are IB_i and IB_f exactly. Diagnostics: `twist_deg`, the mean absolute
    change of phi between the keyframes after the best offset (a rigid slide gives about 0), the
    seconds of the polar coordinates + correspondence and of the exp-map traces, and their count.
    """
    x = mesh.vertices
    t_start = time.perf_counter()
    # The carried frame sits at the patch's centre, not at PR: PR (the deepest vertex) is ill-defined
    # along an ellipse's major axis and may sit off-centre differently in the two keyframes.
    ca, cb = centre_vertex(mesh, pa), centre_vertex(mesh, pb)
    local = LocalSurface.build(mesh, ca, cb, pa.boundary, pb.boundary) if tracer.method == "flip" else None
    ci = orient_cycle(mesh, pa.boundary, *(start_a or (None, None)))
    cf = orient_cycle(mesh, pb.boundary, *(start_b or (None, None)))
    ca, ra, pha, ref0_a = geodesic_centre(mesh, tracer, [pa.root, ca], ci, local)
    cb, rb, phb, ref0_b = geodesic_centre(mesh, tracer, [pb.root, cb], cf, local)
    line = local.polyline(tracer, ca, cb) if local is not None else tracer.polyline(ca, cb)
    tracer.paths += 1
    samples = resample_polyline(line, frames)
    root_track = np.asarray(mesh.kdtree.query(samples)[1], dtype=np.int64)
    root_track[0], root_track[-1] = pa.root, pb.root  # the keyframes' own PR at their frames
    length = float(np.linalg.norm(np.diff(line, axis=0), axis=1).sum())
    still = length < STILL_EDGES * mesh.mean_edge_length
    if still:
        # Same place: one fixed world direction at the shared centre serves both keyframes.
        ref = ref0_a
        travel = np.repeat(ref[None], frames, axis=0)
        ref_a, ref_b = ref, _tangent(mesh, cb, ref)
    else:
        travel = np.gradient(samples, axis=0)
        ref_a = _tangent(mesh, ca, travel[0])
        ref_b = _tangent(mesh, cb, travel[-1])
    # Polar coordinates of every PB vertex of both keyframes (the IB samples are PB vertices),
    # re-measured from the directions of travel.
    pha = _turned(mesh, ca, pha, ref0_a, ref_a)
    phb = _turned(mesh, cb, phb, ref0_b, ref_b)
    polar_a = {int(v): (r, p) for v, r, p in zip(ci.tolist(), ra, pha)}
    polar_b = {int(v): (r, p) for v, r, p in zip(cf.tolist(), rb, phb)}
    if start_a is not None and start_b is not None:
        ib_a, ib_b = sample_cycle(mesh, ci, count), sample_cycle(mesh, cf, count)
    elif start_b is not None:
        if _is_reversed(pb.boundary, cf):
            ci, ra, pha = ci[::-1], ra[::-1], pha[::-1]
        ib_b = sample_cycle(mesh, cf, count)
        fixed = _polar_xy(*np.array([polar_b[int(v)] for v in ib_b.tolist()]).T)
        ib_a = _best_cyclic_offset(mesh, ci, _polar_xy(ra, pha), fixed, count)
    else:
        if start_a is not None and _is_reversed(pa.boundary, ci):
            cf, rb, phb = cf[::-1], rb[::-1], phb[::-1]
        ib_a = sample_cycle(mesh, ci, count)
        fixed = _polar_xy(*np.array([polar_a[int(v)] for v in ib_a.tolist()]).T)
        ib_b = _best_cyclic_offset(mesh, cf, _polar_xy(rb, phb), fixed, count)
    r0 = np.array([polar_a[int(v)][0] for v in ib_a.tolist()])
    p0 = np.array([polar_a[int(v)][1] for v in ib_a.tolist()])
    r1 = np.array([polar_b[int(v)][0] for v in ib_b.tolist()])
    dp = np.array([polar_b[int(v)][1] for v in ib_b.tolist()]) - p0
    dp = (dp + np.pi) % (2 * np.pi) - np.pi  # the short way round
    t_mid = time.perf_counter()
    steps = np.arange(1, frames - 1) / (frames - 1)
    r_all = (1 - steps)[:, None] * r0[None, :] + steps[:, None] * r1[None, :]  # (inner frames, B)
    # The exact point on the root's geodesic at every inner frame (not its nearest vertex, which
    # would shift the whole patch by up to half an edge): its face, barycentrics and face normal.
    inner = np.arange(1, frames - 1)
    indptr, vf = vertex_faces(mesh)
    fans = [vf[indptr[v]:indptr[v + 1]] for v in root_track[inner].tolist()]
    if len(inner):
        fids_all = np.concatenate(fans)
        group = np.repeat(np.arange(len(inner)), [len(f) for f in fans])
        points, which = closest_points_on_triangle_groups(samples[inner], x[mesh.faces[fids_all]], group)
    # Each (frame, IB point) exp-map geodesic: on the local surface when there is one; those ending
    # near its rim (maybe stopped by it) and every one without it on the whole mesh.
    ends = np.empty((len(inner), count, 3))
    starts: list[tuple[int, np.ndarray, np.ndarray]] = []
    for row, c in enumerate(inner.tolist()):
        s = c / (frames - 1)
        point = points[row]
        face = int(fans[row][which[row]])
        bary = _barycentric(point, x[mesh.faces[face]])
        n = mesh.face_normals[face]
        t = travel[c] - np.dot(travel[c], n) * n
        t = _unit(t) if np.linalg.norm(t) > 1e-15 else _tangent(mesh, int(root_track[c]), travel[c])
        side = np.cross(n, t)
        r = (1 - s) * r0 + s * r1
        phi = p0 + s * dp
        d = r[:, None] * (np.cos(phi)[:, None] * t + np.sin(phi)[:, None] * side)
        starts.append((face, bary, d))
        ends[row] = point
    retrace = np.ones((len(inner), count), dtype=bool)
    if local is not None:
        trace = local.tracer.bound_tracer.trace_geodesic_from_face
        for row, (face, bary, d) in enumerate(starts):
            lf = local.local_face(face)
            if lf < 0:
                continue
            for j in np.flatnonzero(r_all[row] > 0).tolist():
                ends[row, j] = trace(lf, bary, d[j], _MAX_ITER)[-1]
            retrace[row] = False
        snapped = np.asarray(mesh.kdtree.query(ends.reshape(-1, 3))[1], dtype=np.int64).reshape(len(inner), count)
        retrace |= np.isin(snapped, local.rim) & (r_all > 0)
    if retrace.any():
        trace = geodesic_tracer(mesh).bound_tracer.trace_geodesic_from_face
        for row, (face, bary, d) in enumerate(starts):
            for j in np.flatnonzero(retrace[row] & (r_all[row] > 0)).tolist():
                ends[row, j] = trace(face, bary, d[j], _MAX_ITER)[-1]
    ib = np.empty((count, frames), dtype=np.int64)
    ib[:, 0], ib[:, -1] = ib_a, ib_b
    if len(inner):
        ib[:, 1:-1] = np.asarray(mesh.kdtree.query(ends.reshape(-1, 3))[1], dtype=np.int64).reshape(
            len(inner), count).T
    twist = float(np.degrees(np.mean(np.abs(dp))))
    return ib, root_track, {"twist_deg": twist, "root_path_m": length, "exp_traces": count * max(frames - 2, 0),
                            "correspondence_s": t_mid - t_start, "paths_s": time.perf_counter() - t_mid}
