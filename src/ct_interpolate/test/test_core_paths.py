"""Building blocks of the interpolation: PB(t) from IB(t), path tracks;
and series-level cases: large patches, delete-then-create over three keyframes, off-grid keyframes."""
from __future__ import annotations

import numpy as np
import pytest
from interp_test_helpers import disk

from ct_interpolate.core import InterpolationOptions, PatchEvent, boundary_bfs, interpolate
from ct_interpolate.geodesics import PathTracer, resample_polyline
from ct_interpolate.patches import extract_patch
from ct_mesh.graph import connected_components, vertex_adjacency
from ct_mesh.keyframe import Keyframe
from ct_mesh.objects import make_object


@pytest.fixture(scope="module")
def sphere():
    return make_object("sphere", edge_length=0.0025)


@pytest.fixture(scope="module")
def box():
    return make_object("box", edge_length=0.004)


def test_boundary_bfs_closes_the_cycle_and_drops_spurs(sphere):
    p = extract_patch(sphere, "x", disk(sphere, [0, 1, 0], 0.01))
    assert np.array_equal(boundary_bfs(sphere, p.boundary), p.boundary)
    ib = p.boundary[::3]
    walk = boundary_bfs(sphere, ib)
    adj = vertex_adjacency(sphere)
    assert all(adj[int(u), int(v)] > 0 for u, v in zip(walk, np.roll(walk, -1)))
    assert set(ib.tolist()) <= set(walk.tolist())
    # A spur out and back (a -> b -> a) is removed; repeated and single points collapse.
    v0 = int(p.boundary[0])
    out = int([v for v in adj.indices[adj.indptr[v0]:adj.indptr[v0 + 1]] if v not in p.vertices][0])
    spiked = np.concatenate([[v0, out], p.boundary])
    assert np.array_equal(boundary_bfs(sphere, spiked), p.boundary)
    assert np.array_equal(boundary_bfs(sphere, np.array([7, 7, 7])), np.array([7]))


def test_flip_tracks_follow_geodesics_and_hit_their_ends(sphere):
    tracer = PathTracer(sphere, "flip")
    a, b = int(np.argmax(sphere.vertices[:, 0])), int(np.argmax(sphere.vertices[:, 1]))
    line = tracer.polyline(a, b)
    length = np.linalg.norm(np.diff(line, axis=0), axis=1).sum()
    r = np.linalg.norm(sphere.vertices, axis=1).mean()
    assert length == pytest.approx(r * np.pi / 2, rel=0.02)  # a quarter great circle
    m = tracer.geodesic_matrix(np.array([a, a]), np.array([b, a]), 11)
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
    from ct_interpolate.interpolation_boundary import correspondence

    ia, ib = correspondence(sphere, a.boundary, b.boundary, 24)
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
    from ct_interpolate.core import InterpolationError
    from ct_mesh.mesh import ObjectMesh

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
    with pytest.raises(InterpolationError, match="boundary_motion='carried' rejected it.*not manifold"):
        interpolate(bad, kfs, InterpolationOptions(path_method="dijkstra"))
    paper = InterpolationOptions(path_method="dijkstra", boundary_motion="paper")
    assert interpolate(bad, kfs, paper).frame_count == 11


def test_the_example_trial_interpolates_and_the_palm_appears_after_its_event(tmp_path):
    from ct_mesh.example_trial import write_example_trial
    from ct_mesh.keyframe import load_keyframe
    from ct_mesh.mesh import load_mesh

    mesh_path, kf_paths, events = write_example_trial(tmp_path, edge_length=0.004)
    mesh = load_mesh(mesh_path)
    keyframes = [load_keyframe(p) for p in kf_paths]
    # The trial runs through the core, and the palm first appears after its event.
    result = interpolate(mesh, keyframes, InterpolationOptions(events=events))
    assert result.frame_count == 31
    assert "palm" not in result.membership(19)
    assert result.membership(25)["palm"].any()
