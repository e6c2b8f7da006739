"""Keyframe patches: exterior-fill repair, boundary cycle PB (closed, CCW), root PR, bad patches."""
from __future__ import annotations

import numpy as np
import pytest

from ct_interpolate.interpolation_boundary import best_offset, correspondence, orient_cycle, sample_cycle
from ct_interpolate.patches import PatchError, cycle_length, extract_patch, extract_patches, patch_boundary
from ct_mesh.graph import connected_components, neighbours, vertex_adjacency
from ct_mesh.keyframe import Keyframe
from ct_mesh.objects import make_object


@pytest.fixture(scope="module")
def sphere():
    return make_object("sphere", edge_length=0.002)


@pytest.fixture(scope="module")
def box():
    return make_object("box", edge_length=0.003)


def surface_disk(mesh, direction, radius):
    """Vertices within `radius` (Euclidean) of the surface point in `direction` from the centre."""
    d = np.asarray(direction, float)
    c = mesh.bounds.mean(axis=0)
    far = c + d / np.linalg.norm(d)
    centre = mesh.vertices[int(np.argmin(np.linalg.norm(mesh.vertices - far, axis=1)))]
    return np.linalg.norm(mesh.vertices - centre, axis=1) < radius


def assert_closed_cycle(mesh, cycle):
    adj = vertex_adjacency(mesh)
    nxt = np.roll(cycle, -1)
    assert all(adj[int(a), int(b)] > 0 for a, b in zip(cycle, nxt)), "consecutive PB vertices must share an edge"


def ccw_about_normal(mesh, cycle) -> float:
    """Signed area of the cycle about the patch's mean outward normal (> 0: counter-clockwise)."""
    p = mesh.vertices[cycle]
    c = p.mean(axis=0)
    n = mesh.vertex_normals[cycle].sum(axis=0)
    return float(np.cross(p - c, np.roll(p, -1, axis=0) - c).sum(axis=0) @ n)


def test_disk_patch_boundary_is_a_closed_ccw_cycle_around_the_root(sphere):
    mask = surface_disk(sphere, [1, 0.2, 0.1], 0.01)
    p = extract_patch(sphere, "index", mask)
    assert np.array_equal(p.vertices, np.flatnonzero(mask))
    assert len(np.unique(p.boundary)) == len(p.boundary)  # a disk's boundary is a simple cycle
    assert_closed_cycle(sphere, p.boundary)
    assert ccw_about_normal(sphere, p.boundary) > 0
    assert set(p.boundary.tolist()) <= set(p.vertices.tolist())
    # Every PB vertex touches the exterior; the root does not and sits near the disk centre.
    outside = ~mask
    assert all(outside[neighbours(sphere, int(v))].any() for v in p.boundary)
    assert not outside[neighbours(sphere, p.root)].any()
    centre = sphere.vertices[mask].mean(axis=0)
    assert np.linalg.norm(sphere.vertices[p.root] - centre) < 2.5 * sphere.mean_edge_length
    # The perimeter of a 10 mm-radius disk on a 30 mm sphere is about 2*pi*r*sqrt(1-(r/2R)^2).
    assert cycle_length(sphere, p.boundary) == pytest.approx(2 * np.pi * 0.01 * 0.986, rel=0.12)


def test_annotation_holes_and_spurs_are_repaired_by_exterior_fill(sphere):
    mask = surface_disk(sphere, [0, 1, 0.3], 0.012)
    clean = extract_patch(sphere, "palm", mask)
    holey = mask.copy()
    holes = [clean.root] + neighbours(sphere, clean.root)[:3].tolist()
    holey[holes] = False  # an unpainted pocket inside the patch
    # A spur: a one-vertex-wide line of labelled vertices sticking out of the patch.
    spur = [int(clean.boundary[0])]
    for _ in range(3):
        nb = [v for v in neighbours(sphere, spur[-1]) if not mask[v] and v not in spur
              and not any(u in spur[:-1] for u in neighbours(sphere, v))]
        spur.append(int(nb[0]))
    holey[spur] = True
    p = extract_patch(sphere, "palm", holey)
    assert set(holes) <= set(p.vertices.tolist()), "the hole becomes part of the patch"
    assert set(spur) <= set(p.vertices.tolist())
    assert_closed_cycle(sphere, p.boundary)
    assert ccw_about_normal(sphere, p.boundary) > 0
    # No boundary vertex has three or more boundary neighbours along the cycle: it is a simple cycle.
    assert len(np.unique(p.boundary)) == len(p.boundary)
    assert not set(spur[1:]) & set(p.boundary.tolist())
    assert p.root not in p.boundary


def test_patch_over_a_box_edge_and_root_override(box):
    # A disk centred on a box edge wraps over two faces.
    lo, hi = box.bounds
    corner_edge = np.array([hi[0], hi[1], 0.5 * (lo[2] + hi[2])])
    mask = np.linalg.norm(box.vertices - corner_edge, axis=1) < 0.012
    p = extract_patch(box, "thumb", mask)
    assert_closed_cycle(box, p.boundary)
    assert ccw_about_normal(box, p.boundary) > 0
    other = int(p.vertices[len(p.vertices) // 3])
    assert extract_patch(box, "thumb", mask, root=other).root == other
    with pytest.raises(PatchError, match="thumb.*root override vertex 0 is not in the patch"):
        extract_patch(box, "thumb", mask, root=0)


def test_extract_patches_reads_every_label_and_roots(sphere):
    a = surface_disk(sphere, [1, 0, 0], 0.008)
    b = surface_disk(sphere, [-1, 0, 0], 0.008)
    kf = Keyframe.from_masks({"index": a, "thumb": b}, 0.0)
    root = int(np.flatnonzero(b)[0])
    kf.roots = {"thumb": root}
    out = extract_patches(sphere, kf)
    assert list(out) == ["index", "thumb"]
    assert out["thumb"].root == root


def test_bad_patches_name_the_label_and_the_problem(sphere):
    a = surface_disk(sphere, [1, 0, 0], 0.008)
    b = surface_disk(sphere, [-1, 0, 0], 0.008)
    with pytest.raises(PatchError, match=r"'ring' is empty"):
        extract_patch(sphere, "ring", np.zeros(len(sphere.vertices), bool))
    with pytest.raises(PatchError, match=r"'pinky' covers 2 separate components"):
        extract_patch(sphere, "pinky", a | b)
    with pytest.raises(PatchError, match="whole mesh"):
        extract_patch(sphere, "palm", np.ones(len(sphere.vertices), bool))
    single = np.zeros(len(sphere.vertices), bool)
    single[5] = True
    with pytest.raises(PatchError, match="'middle'.*too thin"):
        extract_patch(sphere, "middle", single)
    kf = Keyframe(np.full(len(sphere.vertices), -1, np.int32), ["palm"], 0.0)
    kf.labels[a] = 0
    kf.names = ["palm", "ring"]  # a name nobody painted: absent, not an error
    assert list(extract_patches(sphere, kf)) == ["palm"]
    short = Keyframe(np.zeros(10, np.int32), ["palm"], 0.0)
    with pytest.raises(PatchError, match="10 labels for a mesh of"):
        extract_patches(sphere, short)


def test_patch_boundary_picks_the_largest_loop(sphere):
    a = surface_disk(sphere, [1, 0, 0], 0.006)
    b = surface_disk(sphere, [0, 1, 0], 0.012)
    loop = patch_boundary(sphere, a | b)
    assert set(loop.tolist()) <= set(np.flatnonzero(b).tolist())


def test_ib_sampling_is_equal_arc_length_and_correspondence_is_rotation_free(sphere):
    mask = surface_disk(sphere, [0.2, 0.1, 1], 0.012)
    p = extract_patch(sphere, "index", mask)
    ib = sample_cycle(sphere, p.boundary, 16)
    assert set(ib.tolist()) <= set(p.boundary.tolist())
    steps = np.linalg.norm(np.diff(sphere.vertices[np.r_[ib, ib[:1]]], axis=0), axis=1)
    perimeter = cycle_length(sphere, p.boundary)
    assert steps.max() < 1.6 * perimeter / 16 and steps.min() > 0.4 * perimeter / 16
    # The same cycle started elsewhere: the best correspondence maps each IB point (nearly) onto itself.
    shifted = np.roll(p.boundary, len(p.boundary) // 3)
    ib_i, ib_f = correspondence(sphere, p.boundary, shifted, 16)
    d = np.linalg.norm(sphere.vertices[ib_i] - sphere.vertices[ib_f], axis=1)
    assert d.max() < 1.5 * sphere.mean_edge_length
    assert best_offset(sphere, ib_i, p.boundary) < perimeter / 16


def test_manual_start_and_direction(sphere):
    mask = surface_disk(sphere, [0, 0, -1], 0.01)
    p = extract_patch(sphere, "index", mask)
    s, d = int(p.boundary[5]), int(p.boundary[3])  # start at 5, go backwards (towards 3)
    cyc = orient_cycle(sphere, p.boundary, s, d)
    assert cyc[0] == s and cyc[1] == p.boundary[4]
    ib_i, ib_f = correspondence(sphere, p.boundary, p.boundary, 16, start_i=(s, d))
    assert ib_i[0] == s
    # Aligned to the reversed manual cycle, IB_f still pairs each point with itself.
    assert np.linalg.norm(sphere.vertices[ib_i] - sphere.vertices[ib_f], axis=1).max() < 1.5 * sphere.mean_edge_length
    assert len(connected_components(sphere, mask)) == 1


def test_boundary_loops_by_lookup_equal_the_turning_walk_and_defer_to_it_at_pinch_vertices(sphere):
    """The fast boundary walk (issue 11 speed) gives the turning walk's loops, starts and order."""
    from ct_interpolate.patches import _loops_by_lookup, _loops_by_turning, boundary_half_edges
    from ct_mesh.topology import half_edges

    he = half_edges(sphere)
    rng = np.random.default_rng(3)
    regions = [surface_disk(sphere, [1, 0, 0], 0.008),
               surface_disk(sphere, [0, 1, 0], 0.012) & ~surface_disk(sphere, [0, 1, 0], 0.005),  # annulus
               surface_disk(sphere, [0, 0, 1], 0.006) | surface_disk(sphere, [0, 0.3, 1], 0.006)]
    for _ in range(4):  # ragged blobs with pockets and islands
        blob = surface_disk(sphere, rng.normal(size=3), 0.01) & (rng.random(len(sphere.vertices)) > 0.15)
        regions.append(blob)
    compared = 0
    for region in regions:
        inside, a, b = boundary_half_edges(sphere, region)
        fast = _loops_by_lookup(a, b)
        slow = _loops_by_turning(he, inside, a, b)
        assert sum(len(lp) for lp in slow) == len(a)
        if fast is not None:
            assert fast == slow
            compared += 1
    assert compared >= 3
    # Two triangles of one vertex's fan that share only that vertex: a pinch, left to the turning walk.
    def pinched(v):
        fan = np.flatnonzero((sphere.faces == v).any(axis=1))
        for f in fan[1:]:
            if len(set(sphere.faces[fan[0]].tolist()) & set(sphere.faces[f].tolist())) == 1:
                mask = np.zeros(len(sphere.vertices), dtype=bool)
                mask[sphere.faces[[fan[0], f]].ravel()] = True
                if boundary_half_edges(sphere, mask)[0].sum() == 2:  # no third face among the five
                    return mask
        return None

    pinch = next(m for m in map(pinched, range(100, 200)) if m is not None)
    inside, a, b = boundary_half_edges(sphere, pinch)
    assert _loops_by_lookup(a, b) is None
    assert sorted(len(lp) for lp in _loops_by_turning(he, inside, a, b)) == [3, 3]
    assert len(patch_boundary(sphere, pinch)) == 3
