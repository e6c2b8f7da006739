"""Building blocks of the interpolation: batched hop paths, half-edges, closest points, path tracks;
and series-level cases: large patches, delete-then-create over three keyframes, off-grid keyframes."""
from __future__ import annotations

import numpy as np
import pytest

from ct_mesh.graph import connected_components, shortest_vertex_path, vertex_adjacency
from ct_mesh.keyframe import Keyframe
from ct_mesh.objects import make_object

from ct_interpolate.core import InterpolationOptions, PatchEvent, boundary_walk, interpolate
from ct_interpolate.geodesics import PathTracer, resample_polyline
from ct_interpolate.patches import extract_patch
from ct_interpolate.topology import closest_point_on_triangles, half_edges, hop_paths
from interp_test_helpers import disk


@pytest.fixture(scope="module")
def sphere():
    return make_object("sphere", edge_length=0.0025)


@pytest.fixture(scope="module")
def box():
    return make_object("box", edge_length=0.004)


def test_hop_paths_are_fewest_hop_edge_paths(sphere):
    rng = np.random.default_rng(3)
    a = rng.integers(0, len(sphere.vertices), 40)
    # Partners 1-6 hops away, plus identical pairs and one pair too far for the batched search.
    b = a.copy()
    adj = vertex_adjacency(sphere)
    for j in range(len(a)):
        for _ in range(int(rng.integers(0, 6))):
            nb = adj.indices[adj.indptr[b[j]]:adj.indptr[b[j] + 1]]
            b[j] = nb[int(rng.integers(0, len(nb)))]
    a = np.append(a, 0)
    b = np.append(b, int(np.argmin(sphere.vertices @ sphere.vertices[0])))  # antipode
    paths = hop_paths(sphere, a, b, max_levels=8)
    for j, p in enumerate(paths):
        assert p[0] == a[j] and p[-1] == b[j]
        assert all(adj[int(u), int(v)] > 0 for u, v in zip(p[:-1], p[1:]))
        assert len(p) == len(shortest_vertex_path(sphere, int(a[j]), int(b[j])))


def test_boundary_walk_closes_the_cycle_and_drops_spurs(sphere):
    p = extract_patch(sphere, "x", disk(sphere, [0, 1, 0], 0.01))
    assert np.array_equal(boundary_walk(sphere, p.boundary), p.boundary)
    ib = p.boundary[::3]
    walk = boundary_walk(sphere, ib)
    adj = vertex_adjacency(sphere)
    assert all(adj[int(u), int(v)] > 0 for u, v in zip(walk, np.roll(walk, -1)))
    assert set(ib.tolist()) <= set(walk.tolist())
    # A spur out and back (a -> b -> a) is removed; repeated and single points collapse.
    v0 = int(p.boundary[0])
    out = int([v for v in adj.indices[adj.indptr[v0]:adj.indptr[v0 + 1]] if v not in p.vertices][0])
    spiked = np.concatenate([[v0, out], p.boundary])
    assert np.array_equal(boundary_walk(sphere, spiked), p.boundary)
    assert np.array_equal(boundary_walk(sphere, np.array([7, 7, 7])), np.array([7]))


def test_half_edges_and_closest_point(sphere):
    he = half_edges(sphere)
    f = sphere.faces[10]
    face, third = he.lookup(f[[0, 1, 2]], f[[1, 2, 0]])
    assert list(face) == [10, 10, 10] and list(third) == [f[2], f[0], f[1]]
    assert he.face(int(f[1]), int(f[0])) != 10 and he.face(0, 0) == -1
    rng = np.random.default_rng(1)
    tri = rng.normal(size=(6, 3, 3))
    for _ in range(20):
        p = rng.normal(size=3) * 2
        q, k = closest_point_on_triangles(p, tri)
        # Brute force over a dense barycentric grid of every triangle.
        u, v = np.meshgrid(np.linspace(0, 1, 81), np.linspace(0, 1, 81))
        ok = u + v <= 1
        u, v = u[ok], v[ok]
        pts = (tri[:, None, 0] * (1 - u - v)[None, :, None] + tri[:, None, 1] * u[None, :, None]
               + tri[:, None, 2] * v[None, :, None]).reshape(-1, 3)
        best = np.min(np.linalg.norm(pts - p, axis=1))
        assert np.linalg.norm(q - p) <= best + 1e-9
        assert np.linalg.norm(q - p) > best - 0.05


def test_flip_tracks_follow_geodesics_and_hit_their_ends(sphere):
    tracer = PathTracer(sphere, "flip")
    a, b = int(np.argmax(sphere.vertices[:, 0])), int(np.argmax(sphere.vertices[:, 1]))
    line = tracer.polyline(a, b)
    length = np.linalg.norm(np.diff(line, axis=0), axis=1).sum()
    r = np.linalg.norm(sphere.vertices, axis=1).mean()
    assert length == pytest.approx(r * np.pi / 2, rel=0.02)  # a quarter great circle
    m = tracer.tracks(np.array([a, a]), np.array([b, a]), 11)
    assert m.shape == (2, 11) and m[0, 0] == a and m[0, -1] == b and (m[1] == a).all()
    assert tracer.fallbacks == 0
    pts = resample_polyline(line, 11)
    steps = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    assert np.allclose(steps, steps.mean(), rtol=0.05)
    dij = PathTracer(sphere, "dijkstra").polyline(a, b)
    assert np.linalg.norm(np.diff(dij, axis=0), axis=1).sum() > length
    with pytest.raises(ValueError, match="path_method 'x'"):
        PathTracer(sphere, "x")


def test_a_patch_larger_than_half_the_object(sphere):
    big0 = disk(sphere, [0, 0, 1], 0.05)  # about 70 % of the sphere
    big1 = disk(sphere, [0, 0.3, 1], 0.05)
    frac = sphere.vertex_areas[big0].sum() / sphere.vertex_areas.sum()
    assert frac > 0.6
    kf = [Keyframe.from_masks({"palm": big0}, 0.0), Keyframe.from_masks({"palm": big1}, 1.0)]
    it = interpolate(sphere, kf, InterpolationOptions(boundary_point_count=48))
    for i in range(it.frame_count):
        p = it.frame(i).patch("palm")
        share = p.area / sphere.vertex_areas.sum()
        assert 0.55 < share < 0.85, (i, share)
        assert len(connected_components(sphere, p.vertices)) == 1


def test_delete_then_create_over_three_keyframes_and_off_grid_times(box):
    thumb = disk(box, [1, 0.2, 0.1], 0.012)
    palm0 = disk(box, [0, 1, 0.3], 0.014)
    palm2 = disk(box, [0, 1, -0.3], 0.016)
    k0 = Keyframe.from_masks({"thumb": thumb, "palm": palm0}, 0.0)
    k1 = Keyframe.from_masks({"thumb": thumb}, 1.0)
    k2 = Keyframe.from_masks({"thumb": thumb, "palm": palm2}, 2.04)  # off the 10 fps grid
    ev = [PatchEvent("palm", "delete", 0.3), PatchEvent("palm", "create", 1.7)]
    it = interpolate(box, [k0, k1, k2], InterpolationOptions(events=ev))
    assert it.keyframe_frames == [0, 10, 20] and it.frame_count == 21
    assert [e.kind for e in it.events] == ["delete", "create"]
    present = [it.frame(i).patch("palm") is not None for i in range(21)]
    assert present == [True] * 4 + [False] * 13 + [True] * 4
    assert it.frame(3).patch("palm").root_only and it.frame(17).patch("palm").root_only
    assert np.array_equal(it.frame(20).patch("palm").vertices, extract_patch(box, "palm", palm2).vertices)
    assert it.frame_at(2.04).index == 20 and it.frame(20).time == pytest.approx(2.0)


def test_warm_started_paths_equal_paths_traced_from_scratch(sphere):
    a = extract_patch(sphere, "x", disk(sphere, [1, 0, 0.1], 0.008))
    b = extract_patch(sphere, "x", disk(sphere, [0, 1, -0.1], 0.008))
    from ct_interpolate.boundary import correspond

    ia, ib = correspond(sphere, a.boundary, b.boundary, 24)
    warm = PathTracer(sphere, "flip")
    got = warm.samples(ia, ib, 9)
    assert warm.warm_paths >= 20 and warm.paths == 24
    cold = PathTracer(sphere, "flip")
    cold._warm = lambda *args: None
    want = cold.samples(ia, ib, 9)
    assert cold.warm_paths == 0
    # The same geodesics (flip shortening from another start can stop a hair apart).
    assert np.abs(got - want).max() < 0.1 * sphere.mean_edge_length


def test_a_non_manifold_mesh_is_refused_by_name_not_by_a_crash():
    from ct_mesh.mesh import ObjectMesh

    from ct_interpolate.core import InterpolationError

    m = make_object("sphere", edge_length=0.004)
    v1, f1 = m.vertices, m.faces
    top, bot = int(np.argmax(v1[:, 2])), int(np.argmin(v1[:, 2]))
    # A second sphere standing on the first, sharing one vertex: an hourglass (non-manifold) vertex.
    v2, f2 = v1 + (v1[top] - v1[bot]), f1 + len(v1)
    f2[f2 == bot + len(v1)] = top
    keep = np.ones(2 * len(v1), bool)
    keep[bot + len(v1)] = False
    remap = np.cumsum(keep) - 1
    bad = ObjectMesh(np.vstack([v1, v2])[keep], remap[np.vstack([f1, f2])])
    a = np.full(len(bad.vertices), -1, np.int32)
    b = a.copy()
    a[np.linalg.norm(bad.vertices - v1[5], axis=1) < 0.008] = 0
    b[np.linalg.norm(bad.vertices - v1[40], axis=1) < 0.008] = 0
    kfs = [Keyframe(a, ["index"], 0.0), Keyframe(b, ["index"], 1.0)]
    with pytest.raises(InterpolationError, match="not manifold.*path_method='dijkstra'"):
        interpolate(bad, kfs)
    assert interpolate(bad, kfs, InterpolationOptions(path_method="dijkstra")).frame_count == 11
