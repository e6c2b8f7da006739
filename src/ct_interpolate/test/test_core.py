"""Interpolation properties: keyframes exact, patches connected and closed, growth, sliding, events."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from ct_interpolate.core import (
    ContactFrame,
    InterpolationError,
    InterpolationOptions,
    PatchEvent,
    flood_fill,
    interpolate,
    reconstruct_patch,
)
from ct_interpolate.patches import extract_patch
from ct_mesh.graph import connected_components, vertex_adjacency
from ct_mesh.keyframe import Keyframe
from ct_mesh.objects import make_object


@pytest.fixture(scope="module")
def sphere():
    return make_object("sphere", edge_length=0.002)


def surface_point(mesh, direction):
    d = np.asarray(direction, float)
    far = mesh.bounds.mean(axis=0) + d / np.linalg.norm(d)
    return mesh.vertices[int(np.argmin(np.linalg.norm(mesh.vertices - far, axis=1)))]


def disk(mesh, direction, radius):
    return np.linalg.norm(mesh.vertices - surface_point(mesh, direction), axis=1) < radius


def keyframe(mesh, time, **masks):
    return Keyframe.from_masks(masks, time, mesh_hash=mesh.content_hash)


def angle(a, b):
    a, b = np.asarray(a, float), np.asarray(b, float)
    return float(np.arccos(np.clip(a @ b / np.linalg.norm(a) / np.linalg.norm(b), -1, 1)))


def check_frame(mesh, frame: ContactFrame):
    adj = vertex_adjacency(mesh)
    for p in frame.patches:
        if p.root_only:
            assert len(p.vertices) == 0 and p.area == 0.0 and len(p.boundary_vertices) == 0
            continue
        assert len(connected_components(mesh, p.vertices)) == 1, f"{p.label} at frame {frame.index}"
        b = p.boundary_vertices
        if len(b) > 1:
            assert all(adj[int(u), int(v)] > 0 for u, v in zip(b, np.roll(b, -1))), "PB(t) is closed"
        assert set(b.tolist()) <= set(p.vertices.tolist())
        assert np.allclose(p.boundary_points, mesh.vertices[b])
        assert p.area == pytest.approx(mesh.vertex_areas[p.vertices].sum())
        assert np.linalg.norm(p.normal) == pytest.approx(1.0)
        # The centroid lies on the surface, on the patch.
        assert np.min(np.linalg.norm(mesh.vertices[p.vertices] - p.centroid, axis=1)) < mesh.mean_edge_length


@pytest.mark.parametrize("motion", ["carried", "paper"])
def test_three_keyframes_come_back_exactly_and_every_frame_is_valid(sphere, motion):
    k0 = keyframe(sphere, 0.0, index=disk(sphere, [1, 0, 0], 0.008), thumb=disk(sphere, [-1, 0, 0], 0.009))
    k1 = keyframe(sphere, 1.0, index=disk(sphere, [1, 1, 0], 0.010), thumb=disk(sphere, [-1, 0, 1], 0.008))
    k2 = keyframe(sphere, 2.5, index=disk(sphere, [0, 1, 0.3], 0.007), thumb=disk(sphere, [-1, -0.5, 1], 0.011))
    it = interpolate(sphere, [k0, k1, k2], InterpolationOptions(frame_rate=10, boundary_point_count=24,
                                                                boundary_motion=motion))
    assert it.frame_count == 26 and it.keyframe_frames == [0, 10, 25]
    assert np.allclose(it.times, np.arange(26) / 10)
    assert it.labels == ["index", "thumb"]
    for k, kf in enumerate([k0, k1, k2]):
        frame = it.frame(it.keyframe_frames[k])
        assert frame.time == pytest.approx(kf.time)
        for p in frame.patches:
            expected = extract_patch(sphere, p.label, kf.mask(p.label))
            assert np.array_equal(p.vertices, expected.vertices)
            assert np.array_equal(p.boundary_vertices, expected.boundary)
            assert p.root_vertex == expected.root
        assert it.frame_at(kf.time).index == it.keyframe_frames[k]
    for i in range(it.frame_count):
        f = it.frame(i)
        assert [p.label for p in f.patches] == ["index", "thumb"]
        check_frame(sphere, f)
    m = it.membership(5)
    assert set(m) == {"index", "thumb"} and m["index"].shape == (len(sphere.vertices),)
    assert np.array_equal(np.flatnonzero(m["index"]), it.frame(5).patch("index").vertices)
    assert it.frame_at(-3.0).index == 0 and it.frame_at(99).index == 25
    assert it.frame_at(1.04).index == 10
    assert set(it.stage_timings) >= {"patches", "solver", "correspondence", "paths", "total"}
    assert [f.index for f in it.frames()] == list(range(26))
    # Frames are cached and share arrays with the keyframe patches: they are read-only.
    with pytest.raises(ValueError):
        it.frame(0).patches[0].vertices[0] = 1
    assert it.path_stats["dijkstra_fallbacks"] == 0
    if motion == "paper":  # one geodesic per IB pair and one for the root, per patch and interval
        assert it.path_stats["paths"] == 2 * 2 * (24 + 1) and it.path_stats["exp_traces"] == 0
    else:  # root path + one path from the root to every PB vertex of both keyframes, then exp maps
        pb = sum(1 + len(it.patches[k][n].boundary) + len(it.patches[k + 1][n].boundary)
                 for k in range(2) for n in it.labels)
        assert it.path_stats["paths"] == pb
        assert it.path_stats["exp_traces"] == 2 * 24 * ((11 - 2) + (16 - 2))


def test_pure_growth_of_a_disk_never_shrinks(sphere):
    small = disk(sphere, [0, 0, 1], 0.006)
    big = disk(sphere, [0, 0, 1], 0.014)
    it = interpolate(sphere, [keyframe(sphere, 0.0, palm=small), keyframe(sphere, 2.0, palm=big)])
    areas = [it.frame(i).patch("palm").area for i in range(it.frame_count)]
    assert areas[0] < areas[-1]
    # Monotone up to the area of a few vertices of snapping noise.
    tol = 3 * float(np.median(sphere.vertex_areas))
    assert all(b >= a - tol for a, b in zip(areas, areas[1:])), areas
    first = set(it.frame(0).patch("palm").vertices.tolist())
    for i in range(1, it.frame_count):
        now = set(it.frame(i).patch("palm").vertices.tolist())
        assert len(first - now) <= 0.02 * len(first), f"frame {i} lost part of the initial disk"
        check_frame(sphere, it.frame(i))


def test_a_translated_disk_moves_monotonically_along_the_great_circle(sphere):
    a, b = [1, 0, 0], [1, 1, 0]
    it = interpolate(sphere, [keyframe(sphere, 0.0, index=disk(sphere, a, 0.008)),
                              keyframe(sphere, 3.0, index=disk(sphere, b, 0.008))])
    travelled = [angle(it.frame(i).patch("index").centroid, a) for i in range(it.frame_count)]
    # Monotone up to vertex snapping: frames ~0.8 mm apart on a 2 mm mesh may snap to the same or
    # slightly shifted vertex sets, so allow a quarter edge length backwards, never more.
    slack = 0.25 * sphere.mean_edge_length / 0.03
    assert all(y >= x - slack for x, y in zip(travelled, travelled[1:])), travelled
    assert all(y > x for x, y in zip(travelled, travelled[4:])), travelled
    assert travelled[-1] == pytest.approx(np.pi / 4, abs=0.05)
    # Geodesic motion: the centroid stays on the great circle z = 0. Great circles between the two
    # rims bulge apart mid-way (by 1/cos(22.5 deg) ~ 1.08 here), so the size stays about constant.
    heights = [abs(it.frame(i).patch("index").centroid[2]) for i in range(it.frame_count)]
    assert max(heights) < 2 * sphere.mean_edge_length
    areas = np.array([it.frame(i).patch("index").area for i in range(it.frame_count)])
    assert areas.min() > 0.8 * areas[0] and areas.max() < 1.2 * areas[0]


def test_creation_grows_from_the_root_at_the_event_time(sphere):
    idx = disk(sphere, [1, 0, 0], 0.008)
    palm = disk(sphere, [-1, 0, 0], 0.012)
    k0 = keyframe(sphere, 0.0, index=idx)
    k1 = keyframe(sphere, 2.0, index=idx, palm=palm)
    it = interpolate(sphere, [k0, k1], InterpolationOptions(events=[PatchEvent("palm", "create", 0.6)]))
    assert it.events == [PatchEvent("palm", "create", pytest.approx(0.6))]
    labels = [[p.label for p in it.frame(i).patches] for i in range(it.frame_count)]
    assert all("palm" not in ls for ls in labels[:6])
    born = it.frame(6).patch("palm")
    assert born.root_only and born.area == 0.0
    root = extract_patch(sphere, "palm", palm).root
    assert born.root_vertex == root and np.allclose(born.centroid, sphere.vertices[root])
    areas = [it.frame(i).patch("palm").area for i in range(6, it.frame_count)]
    tol = 3 * float(np.median(sphere.vertex_areas))
    assert all(b >= a - tol for a, b in zip(areas, areas[1:])) and areas[-1] > 10 * areas[1] > 0
    for i in range(6, it.frame_count):
        check_frame(sphere, it.frame(i))
    # Default event time: the midpoint of the interval.
    mid = interpolate(sphere, [k0, k1])
    assert mid.frame(10).patch("palm").root_only and mid.frame(9).patch("palm") is None


def test_deletion_collapses_into_the_root(sphere):
    idx = disk(sphere, [1, 0, 0], 0.008)
    thumb = disk(sphere, [0, 0, -1], 0.012)
    k0 = keyframe(sphere, 0.0, index=idx, thumb=thumb)
    k1 = keyframe(sphere, 2.0, index=idx)
    it = interpolate(sphere, [k0, k1], InterpolationOptions(events=[PatchEvent("thumb", "delete", 1.5)]))
    areas = [it.frame(i).patch("thumb").area for i in range(15)]
    tol = 3 * float(np.median(sphere.vertex_areas))
    assert all(b <= a + tol for a, b in zip(areas, areas[1:])) and areas[-1] < 0.1 * areas[0]
    gone = it.frame(15).patch("thumb")
    assert gone.root_only and gone.root_vertex == extract_patch(sphere, "thumb", thumb).root
    assert all(it.frame(i).patch("thumb") is None for i in range(16, it.frame_count))
    # The index patch did not move: every frame shows the keyframe's patch.
    assert all(np.array_equal(it.frame(i).patch("index").vertices, np.flatnonzero(idx))
               for i in range(it.frame_count))


def test_baseline_path_methods_and_spacing_option(sphere):
    k0 = keyframe(sphere, 0.0, index=disk(sphere, [1, 0, 0], 0.008))
    k1 = keyframe(sphere, 1.0, index=disk(sphere, [0, 0, 1], 0.008))
    counts = {}
    for method in ("dijkstra", "euclidean", "flip"):
        it = interpolate(sphere, [k0, k1], InterpolationOptions(path_method=method, boundary_point_spacing=0.004))
        counts[method] = it.tracks[0].ib.shape[0]
        for i in range(it.frame_count):
            check_frame(sphere, it.frame(i))
    perimeter = max(extract_patch(sphere, "index", k.mask("index")).boundary_length(sphere) for k in (k0, k1))
    assert counts["flip"] == counts["dijkstra"] == round(perimeter / 0.004)
    # Straight chords cut through the sphere; snapped back to the surface they still arrive.
    eu = interpolate(sphere, [k0, k1], InterpolationOptions(path_method="euclidean"))
    fl = interpolate(sphere, [k0, k1])
    assert np.array_equal(eu.tracks[0].ib[:, -1], fl.tracks[0].ib[:, -1])
    default_count = fl.tracks[0].ib.shape[0]
    assert 16 <= default_count <= 128


def test_manual_start_override_fixes_the_first_ib_point(sphere):
    m0 = disk(sphere, [1, 0, 0], 0.008)
    m1 = disk(sphere, [1, 1, 0], 0.008)
    k0 = keyframe(sphere, 0.0, index=m0)
    k1 = keyframe(sphere, 1.0, index=m1)
    b0 = extract_patch(sphere, "index", m0).boundary
    k0.starts = {"index": (int(b0[4]), int(b0[5]))}
    it = interpolate(sphere, [k0, k1], InterpolationOptions(boundary_point_count=20))
    assert it.tracks[0].ib[0, 0] == b0[4]


def test_fill_from_a_root_outside_the_boundary_and_reversed_boundary_do_not_leak(sphere):
    mask = disk(sphere, [0, 1, 0], 0.01)
    p = extract_patch(sphere, "index", mask)
    far = int(np.argmin(sphere.vertices[:, 1]))  # the opposite pole: outside PB
    inside = flood_fill(sphere, p.boundary, far)
    member = inside.copy()
    member[p.boundary] = True
    assert np.array_equal(np.flatnonzero(member), p.vertices)
    area = float(sphere.vertex_areas[mask].sum())
    verts, walk = reconstruct_patch(sphere, p.boundary[::-1], far, area)  # clockwise IB(t)
    assert set(verts.tolist()) == set(p.vertices.tolist())
    verts, walk = reconstruct_patch(sphere, p.boundary[::3], int(p.boundary[0]), area)  # root on PB
    assert 0.7 * len(p.vertices) < len(verts) < 1.3 * len(p.vertices)


def _base(sphere):
    return (keyframe(sphere, 0.0, index=disk(sphere, [1, 0, 0], 0.008)),
            keyframe(sphere, 1.0, index=disk(sphere, [0, 1, 0], 0.008)))


@pytest.mark.parametrize("case, message", [
    ("one keyframe", "at least two keyframes"),
    ("times", r"keyframe times must increase: keyframe 1 is at t=0 s"),
    ("fps zero", "frame_rate 0.*zero frames"),
    ("too close", "less than one frame apart.*zero frames"),
    ("hash", r"keyframe 1 \(t=1 s\): annotated on mesh sha256:0000"),
    ("vertex count", r"keyframe 0 \(t=0 s\): has 7 labels but mesh"),
    ("two components", r"keyframe 0 \(t=0 s\): patch 'index' covers 2 separate components"),
    ("count and spacing", "not both"),
    ("count", "boundary_point_count 2: need at least 3"),
    ("spacing", "boundary_point_spacing -1"),
    ("method", "path_method 'straight'"),
    ("event label", "create event for 'palm': no keyframe has that patch"),
    ("event kind", "kind 'grow'"),
    ("event outside", "delete event for 'thumb' at t=5 s: no keyframe interval"),
    ("event on moving patch", "create event for 'index' at t=0.5 s: no keyframe interval"),
    ("frame index", "frame index 11 is outside"),
])
def test_bad_input_raises_clear_errors(sphere, case, message):
    k0, k1 = _base(sphere)
    opts = InterpolationOptions()
    kfs = [k0, k1]
    if case == "one keyframe":
        kfs = [k0]
    elif case == "times":
        kfs = [k0, dataclasses.replace(k1, time=0.0)]
    elif case == "fps zero":
        opts.frame_rate = 0
    elif case == "too close":
        kfs = [k0, dataclasses.replace(k1, time=0.04)]
    elif case == "hash":
        kfs = [k0, dataclasses.replace(k1, mesh_hash="sha256:" + "0" * 64)]
    elif case == "vertex count":
        kfs = [Keyframe(np.zeros(7, np.int32), ["index"], 0.0), k1]
    elif case == "two components":
        kfs = [keyframe(sphere, 0.0, index=disk(sphere, [1, 0, 0], 0.006) | disk(sphere, [-1, 0, 0], 0.006)), k1]
    elif case == "count and spacing":
        opts = InterpolationOptions(boundary_point_count=10, boundary_point_spacing=0.01)
    elif case == "count":
        opts = InterpolationOptions(boundary_point_count=2)
    elif case == "spacing":
        opts = InterpolationOptions(boundary_point_spacing=-1)
    elif case == "method":
        opts = InterpolationOptions(path_method="straight")
    elif case == "event label":
        opts = InterpolationOptions(events=[PatchEvent("palm", "create", 0.5)])
    elif case == "event kind":
        opts = InterpolationOptions(events=[PatchEvent("index", "grow", 0.5)])
    elif case == "event outside":
        thumb = disk(sphere, [0, 0, 1], 0.008)
        kfs = [keyframe(sphere, 0.0, index=disk(sphere, [1, 0, 0], 0.008), thumb=thumb), k1]
        opts = InterpolationOptions(events=[PatchEvent("thumb", "delete", 5.0)])
    elif case == "event on moving patch":
        opts = InterpolationOptions(events=[PatchEvent("index", "create", 0.5)])
    with pytest.raises(InterpolationError, match=message):
        it = interpolate(sphere, kfs, opts)
        if case == "frame index":
            it.frame(11)


def test_an_empty_named_patch_is_absent(sphere):
    """A keyframe naming a patch no vertex carries (the palm before it touches) means 'absent'."""
    k0, k1 = _base(sphere)
    palm = disk(sphere, [0, 0, 1], 0.01)
    k1 = keyframe(sphere, 1.0, index=k1.labels == 0, palm=palm)
    named = Keyframe(k0.labels, ["index", "palm"], 0.0)  # palm named, painted nowhere
    listed = interpolate(sphere, [named, k1])
    unlisted = interpolate(sphere, [k0, k1])
    assert [e.kind for e in listed.events] == ["create"]
    for i in range(listed.frame_count):
        a, b = listed.membership(i), unlisted.membership(i)
        assert set(a) == set(b)
        assert all(np.array_equal(a[n], b[n]) for n in a)
    assert listed.frame(0).patch("palm") is None
    with pytest.raises(InterpolationError, match="root override for patch 'palm', which no vertex"):
        interpolate(sphere, [dataclasses.replace(named, roots={"palm": 0}), k1])


def test_the_default_motion_carries_a_sliding_disk_without_changing_its_size():
    """A 12 mm disk sliding 115 deg round a 3 cm sphere: the paper's IB geodesics spread apart and the
    patch swells, the carried patch keeps its area (issue 11: patches bunch/swell mid-slide)."""
    m = make_object("sphere", edge_length=0.003)
    turn = np.radians(115)
    kfs = [keyframe(m, 0.0, index=disk(m, [1, 0, 0], 0.012)),
           keyframe(m, 2.0, index=disk(m, [np.cos(turn), np.sin(turn), 0], 0.012))]
    assert InterpolationOptions().boundary_motion == "carried"
    ratios = {}
    for motion in ("carried", "paper"):
        it = interpolate(m, kfs, InterpolationOptions(boundary_motion=motion))
        area = np.array([it.frame(i).patch("index").area for i in range(it.frame_count)])
        ratios[motion] = area / area[0]
    assert np.all(np.abs(ratios["carried"] - 1) < 0.1), ratios["carried"]
    assert ratios["paper"].max() > 1.3  # the case really is one where the paper's method fails


@pytest.mark.parametrize("motion", ["carried", "paper"])
def test_a_twisted_correspondence_and_a_collapsing_patch_are_noted(sphere, motion):
    a = disk(sphere, [1, 0, 0], 0.009)
    b = disk(sphere, [1, 0.6, 0], 0.009)
    k0, k1 = keyframe(sphere, 0.0, index=a), keyframe(sphere, 1.0, index=b)
    plain = interpolate(sphere, [k0, k1], InterpolationOptions(boundary_motion=motion))
    for i in range(plain.frame_count):
        plain.frame(i)
    assert plain.notes == []
    # Starts on opposite sides of the two disks, both given: taken as given, a half turn.
    pa, pb = extract_patch(sphere, "index", a), extract_patch(sphere, "index", b)
    far_a = pa.boundary[len(pa.boundary) // 2]
    k0.starts = {"index": (int(pa.boundary[0]), int(pa.boundary[1]))}
    far_b = _moved_with_the_patch(sphere, far_a, pa, pb)
    k1.starts = {"index": (far_b, int(pb.boundary[(list(pb.boundary).index(far_b) + 1) % len(pb.boundary)]))}
    twisted = interpolate(sphere, [k0, k1], InterpolationOptions(boundary_motion=motion))
    assert any("turns about" in n and "'index'" in n and "Keyframe.starts" in n for n in twisted.notes), twisted.notes
    if motion == "paper":  # crossing IB paths pinch the patch in the middle
        for i in range(twisted.frame_count):
            twisted.frame(i)
        assert any("the area interpolated" in n for n in twisted.notes), twisted.notes


def _moved_with_the_patch(mesh, v, pa, pb):
    """The PB vertex of `pb` where PB vertex `v` of `pa` goes when the patch is translated."""
    shift = mesh.vertices[pb.vertices].mean(axis=0) - mesh.vertices[pa.vertices].mean(axis=0)
    c = pb.boundary
    return int(c[int(np.argmin(np.linalg.norm(mesh.vertices[c] - (mesh.vertices[v] + shift), axis=1)))])


def test_frame_reconstruction_allocates_in_proportion_to_the_patch_not_the_mesh():
    """Issue 11: no O(V) array per patch per frame; same vertices as the (V,)-mask flood fill."""
    import tracemalloc

    from ct_interpolate.core import enclosed_vertices, reconstruct_patch
    from ct_mesh import graph

    big = make_object("sphere", edge_length=0.0006)  # ~ 36k vertices
    p = extract_patch(big, "index", disk(big, [1, 0, 0], 0.004))
    ib, root, area = p.boundary[::2], p.root, float(big.vertex_areas[p.vertices].sum())
    verts, walk = reconstruct_patch(big, ib, root, area)  # warm the per-mesh caches
    # The reference: the same rule with (V,) masks (ct_mesh.graph.flood_fill), as before.
    blocked = np.zeros(len(big.vertices), bool)
    blocked[walk] = True
    reference = graph.flood_fill(big, root, blocked)
    assert np.array_equal(enclosed_vertices(big, walk, root), reference)
    assert np.array_equal(verts, np.union1d(reference, walk))
    tracemalloc.start()
    reconstruct_patch(big, ib, root, area)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    assert len(big.vertices) > 30_000
    assert peak < len(big.vertices), peak  # less than one (V,) bool mask (the old fill took 5 V bytes)


def test_a_frame_rebuilt_in_one_pass_matches_each_patch_rebuilt_alone(sphere):
    """reconstruct_patches (all patches of a frame at once) gives what reconstruct_patch gives."""
    from ct_interpolate.core import reconstruct_patches

    pa = extract_patch(sphere, "a", disk(sphere, [1, 0, 0], 0.008))
    pb = extract_patch(sphere, "b", disk(sphere, [1, 0.3, 0], 0.008))  # overlaps a
    pc = extract_patch(sphere, "c", disk(sphere, [0, 0, 1], 0.005))
    far = int(np.argmin(sphere.vertices @ sphere.vertices[pc.root]))
    ibs = [pa.boundary[::2], pb.boundary[::3], pc.boundary[::-1], np.array([pc.root] * 3)]
    roots = [pa.root, pb.root, far, pc.root]
    areas = [float(sphere.vertex_areas[p.vertices].sum()) for p in (pa, pb, pc, pc)]
    together = reconstruct_patches(sphere, ibs, roots, areas)
    for (v, w), ib, root, area in zip(together, ibs, roots, areas):
        alone_v, alone_w = reconstruct_patch(sphere, ib, root, area)
        assert np.array_equal(v, alone_v) and np.array_equal(w, alone_w)


def test_the_carried_motion_on_its_local_surface_traces_what_the_whole_mesh_traces(sphere, monkeypatch):
    """Issue 11 speed: the submesh around a patch's motion gives the same tracks as the whole mesh."""
    from ct_interpolate import carried
    from ct_mesh.mesh import is_known_valid, validate_mesh

    assert not validate_mesh(sphere) and is_known_valid(sphere)
    kfs = [keyframe(sphere, 0.0, index=disk(sphere, [1, 0, 0.2], 0.007), thumb=disk(sphere, [-1, 0, 0], 0.006)),
           keyframe(sphere, 1.5, index=disk(sphere, [0.6, 0.8, 0.3], 0.007), thumb=disk(sphere, [-1, 0, -0.5], 0.006))]
    built = []
    real = carried.LocalSurface.build

    def spy(*args, **kwargs):
        built.append(real(*args, **kwargs))
        return built[-1]

    monkeypatch.setattr(carried.LocalSurface, "build", spy)
    local = interpolate(sphere, kfs)
    assert built and all(b is not None and len(b.vertices) < len(sphere.vertices) for b in built)
    monkeypatch.setattr(carried.LocalSurface, "build", lambda *a, **k: None)
    whole = interpolate(sphere, kfs)
    for a, b in zip(local.tracks, whole.tracks):
        assert np.array_equal(a.ib, b.ib) and np.array_equal(a.root, b.root)


def test_whole_mesh_solvers_are_built_up_front_only_for_meshes_not_known_valid():
    """A mesh validate_mesh found clean gets no whole-mesh solver it does not need (O(V) at 1M)."""
    from ct_mesh.mesh import is_known_valid, validate_mesh
    from ct_mesh.topology import mesh_cache

    fresh, checked = (make_object("sphere", edge_length=0.003) for _ in range(2))
    assert not validate_mesh(checked) and is_known_valid(checked) and not is_known_valid(fresh)
    tracks = {}
    for name, m in (("fresh", fresh), ("checked", checked)):
        kfs = [keyframe(m, 0.0, index=disk(m, [1, 0, 0], 0.008)),
               keyframe(m, 1.0, index=disk(m, [0.8, 0.6, 0], 0.008))]
        tracks[name] = interpolate(m, kfs).tracks[0]
    assert {"flip_solver", "geodesic_tracer"} <= set(mesh_cache(fresh))  # tried at once: refused by name
    assert "flip_solver" not in mesh_cache(checked)  # every path traced on the local surface
    assert np.array_equal(tracks["fresh"].ib, tracks["checked"].ib)


def _ellipse(mesh, centre_direction, semi_y, semi_z):
    """Vertices inside the ellipse of semi-axes (y, z) about the surface point on +x (tangent-plane coordinates)."""
    p = surface_point(mesh, centre_direction)
    d = mesh.vertices - p
    return (d[:, 0] > -0.01) & ((d[:, 1] / semi_y) ** 2 + (d[:, 2] / semi_z) ** 2 < 1.0)


@pytest.mark.parametrize("weight, turned", [(0.05, True), (None, False)])
def test_an_ellipse_stretching_one_axis_and_shrinking_the_other_is_not_read_as_a_turn(sphere, monkeypatch,
                                                                                    weight, turned):
    """Issue 11 (non-uniform deformation): at the default TURN_WEIGHT the axes swap lengths in place,
    no 90 deg turn; at the old 0.05 the correspondence took it for one (this pins why it changed)."""
    from ct_interpolate import carried

    if weight is not None:
        monkeypatch.setattr(carried, "TURN_WEIGHT", weight)
    kfs = [keyframe(sphere, 0.0, index=_ellipse(sphere, [1, 0, 0], 0.012, 0.005)),
           keyframe(sphere, 1.0, index=_ellipse(sphere, [1, 0, 0], 0.006, 0.010))]
    twist = interpolate(sphere, kfs).tracks[0].twist_deg
    assert (twist > 60) if turned else (twist < 30), twist


@pytest.mark.parametrize("minor", [0.010, 0.005])
def test_the_carried_centre_is_found_from_a_start_off_centre(minor):
    """Issue 11: the vertex nearest the 3-D centroid (or PR) sat 2-5 mm off a curved pad's centre and
    the carried patch followed a geodesic up to 5 mm off the truth's; the refinement finds the
    centre of a disk and of an ellipse (10 x `minor` mm) from a start 4 mm off along its long axis."""
    from ct_interpolate import carried
    from ct_interpolate.geodesics import PathTracer
    from ct_interpolate.interpolation_boundary import orient_cycle

    m = make_object("sphere", edge_length=0.002)
    x = m.vertices
    c = surface_point(m, [1, 0, 0])
    local = x - c  # near the pole (1, 0, 0) the y and z axes span the tangent plane
    mask = (local[:, 1] / 0.010) ** 2 + (local[:, 2] / minor) ** 2 <= 1.0
    mask &= local[:, 0] > -0.01
    patch = extract_patch(m, "index", mask)
    cycle = orient_cycle(m, patch.boundary, None, None)
    centre = int(np.argmin(np.linalg.norm(x - c, axis=1)))
    start = int(np.argmin(np.linalg.norm(x - surface_point(m, [1, 0.15, 0]), axis=1)))
    assert np.linalg.norm(x[start] - c) > 0.004
    found, r, phi, ref = carried.geodesic_centre(m, PathTracer(m), [start], cycle)
    assert np.linalg.norm(x[found] - x[centre]) <= 1.01 * m.mean_edge_length
    assert len(r) == len(cycle) and abs(float(ref @ m.vertex_normals[found])) < 1e-9
    # The polar coordinates returned are those about the vertex found.
    again, _ = carried.polar_coordinates(m, PathTracer(m), found, cycle, ref)
    assert np.allclose(again, r)


@pytest.mark.parametrize("kind", ["create", "delete"])
def test_created_and_deleted_patches_grow_from_the_refined_centre_not_an_off_centre_root(sphere, kind):
    """Issue 11: a created palm grew from PR, 1-3 mm off a curved pad's centre (the camel: 0.000 IoU
    frames); the carried motion grows it from the centre `geodesic_centre` finds, the paper's from PR."""
    x = sphere.vertices
    palm = disk(sphere, [-1, 0, 0], 0.012)
    centre = int(np.argmin(np.linalg.norm(x - surface_point(sphere, [-1, 0, 0]), axis=1)))
    off = int(np.argmin(np.linalg.norm(x - surface_point(sphere, [-1, 0.15, 0]), axis=1)))
    assert palm[off] and np.linalg.norm(x[off] - x[centre]) > 0.004
    with_palm = dataclasses.replace(keyframe(sphere, 0.0 if kind == "delete" else 2.0, palm=palm,
                                             index=disk(sphere, [1, 0, 0], 0.008)), roots={"palm": off})
    without = keyframe(sphere, 2.0 if kind == "delete" else 0.0, index=disk(sphere, [1, 0, 0], 0.008))
    kfs = [with_palm, without] if kind == "delete" else [without, with_palm]
    for motion, expected in (("carried", centre), ("paper", off)):
        it = interpolate(sphere, kfs, InterpolationOptions(boundary_motion=motion))
        event = next(p for i in range(it.frame_count) if (p := it.frame(i).patch("palm")) is not None
                     and p.root_only)
        assert np.linalg.norm(x[event.root_vertex] - x[expected]) <= 1.01 * sphere.mean_edge_length, motion
