"""The synthetic manipulation generator: its truth is consistent and its files load."""
from __future__ import annotations

import numpy as np
import pytest

from ct_eval import synthetic as S
from ct_mesh.graph import connected_components
from ct_mesh.keyframe import load_keyframe, save_keyframe

EDGE = S.QUICK_EDGE_LENGTH  # coarse meshes keep these tests fast


def area(scenario: S.Scenario, mask: np.ndarray) -> float:
    return float(scenario.mesh.vertex_areas[mask].sum())


@pytest.fixture(scope="module")
def sphere():
    return S.scenario_mesh("sphere", EDGE)


def test_disk_area_grows_with_radius_and_matches_pi_r2(sphere):
    f = S.surface_fields(sphere)
    v = f.vertex_at((1.0, 0.0, 0.0))
    pad = S.PadTrajectory("index", [S.PadWaypoint(0.0, v, 0.004), S.PadWaypoint(1.0, v, 0.012)])
    sc = S.Scenario("grow", sphere, [pad], 1.0, [0.0, 1.0])
    areas = [area(sc, sc.truth_labels(t) == 0) for t in sc.frame_times()]
    assert all(b >= a for a, b in zip(areas, areas[1:])), areas
    assert areas[-1] > 4 * areas[0]
    # A 12 mm geodesic disk on a 30 mm sphere: cap area 2 pi R^2 (1 - cos(r / R)).
    radius = 0.03
    cap = 2 * np.pi * radius**2 * (1 - np.cos(0.012 / radius))
    assert areas[-1] == pytest.approx(cap, rel=0.25)


@pytest.mark.parametrize("name", S.scenario_names())
def test_every_pad_is_one_connected_patch_at_every_frame(name):
    sc = S.make_scenario(name, EDGE)
    for t in sc.frame_times():
        labels = sc.truth_labels(t)
        assert labels.dtype == np.int32 and labels.shape == (len(sc.mesh.vertices),)
        for i, label in enumerate(sc.names):
            mask = labels == i
            if mask.any():
                assert len(connected_components(sc.mesh, mask)) == 1, (name, label, t)


def test_sliding_pad_moves_and_keeps_its_size():
    sc = S.make_scenario("sliding_disks/sphere", EDGE)
    first, last = sc.truth_membership(0.0)["index"], sc.truth_membership(sc.duration)["index"]
    assert not (first & last).any()  # slid 25 mm: more than its 18 mm diameter
    areas = [area(sc, sc.truth_membership(t)["index"]) for t in sc.frame_times()]
    assert max(areas) < 1.35 * min(areas)


def test_created_patch_is_absent_until_its_event_then_grows():
    sc = S.make_scenario("created_patch/cylinder", EDGE)
    assert sc.events() == [("palm", "create", 1.0)]
    for t in sc.frame_times():
        palm = sc.truth_membership(t).get("palm")
        if t <= 1.0 + 1e-9:
            assert palm is None, t  # absent before, and only a root-only source (no area) at 1.0 s
        else:
            assert palm is not None and palm.any(), t
    areas = [area(sc, sc.truth_membership(t)["palm"]) for t in sc.frame_times() if t > 1.0 + 1e-9]
    assert all(b >= a for a, b in zip(areas, areas[1:]))
    k0, k1 = sc.keyframes()
    assert k0.names == ["index"] and k1.names == ["index", "palm"]


def test_deleted_patch_collapses_and_is_gone_after_its_event():
    sc = S.make_scenario("deleted_patch/sphere", EDGE)
    assert sc.events() == [("thumb", "delete", 1.0)]
    present = [("thumb" in sc.truth_membership(t)) for t in sc.frame_times()]
    assert present[:10] == [True] * 10 and not any(present[10:])
    assert [k.names for k in sc.keyframes()] == [["index", "thumb"], ["index"]]


def test_ellipse_is_elongated_along_its_axis(sphere):
    f = S.surface_fields(sphere)
    v = f.vertex_at((1.0, 0.0, 0.0))  # on the +x side: tangent plane spanned by y and z
    pad = S.PadTrajectory("index", [S.PadWaypoint(0.0, v, 0.012, 0.006, (0.0, 0.0, 1.0))])
    sc = S.Scenario("ellipse", sphere, [pad], 0.0, [0.0])
    p = sphere.vertices[sc.truth_labels(0.0) == 0]
    spread_y, spread_z = np.ptp(p[:, 1]), np.ptp(p[:, 2])
    assert 1.5 < spread_z / spread_y < 2.6, (spread_y, spread_z)


def test_crossing_edge_pads_straddle_the_edge_mid_way():
    sc = S.make_scenario("crossing_edge/box", EDGE)
    hi = sc.mesh.vertices.max(axis=0)
    tol = 1e-9
    for t, both in ((0.0, False), (1.0, True)):
        p = sc.mesh.vertices[sc.truth_membership(t)["index"]]
        on_side = np.isclose(p[:, 0], hi[0], atol=tol).any()
        on_top = np.isclose(p[:, 2], hi[2], atol=tol).any()
        assert (on_side and on_top) == both, t


def test_keyframes_round_trip_through_ct_mesh(tmp_path):
    sc = S.make_scenario("multi_keyframe/lemon", EDGE)
    kfs = sc.keyframes()
    assert [k.time for k in kfs] == [0.0, 1.5, 3.0]
    for k in kfs:
        for suffix in ("npz", "ply"):
            path = tmp_path / f"k{k.time}.{suffix}"
            save_keyframe(k, path, mesh=sc.mesh)
            back = load_keyframe(path)
            assert back.names == k.names and back.time == pytest.approx(k.time)
            assert np.array_equal(back.labels, k.labels)
            assert back.mesh_hash == sc.mesh.content_hash
        back.check_mesh(sc.mesh)


def test_truth_is_deterministic_and_not_aliased():
    a = S.make_scenario("ellipses/ellipsoid", EDGE)
    b = S.make_scenario("ellipses/ellipsoid", EDGE)
    la = a.truth_labels(0.7)
    assert np.array_equal(la, b.truth_labels(0.7))
    la[:] = 99  # a caller's edits must not reach the cache
    assert not np.any(a.truth_labels(0.7) == 99)


def test_bad_trajectories_and_names_are_rejected(sphere):
    with pytest.raises(ValueError, match="increasing"):
        S.PadTrajectory("x", [S.PadWaypoint(1.0, 0, 0.01), S.PadWaypoint(1.0, 1, 0.01)])
    with pytest.raises(ValueError, match="create_time"):
        S.PadTrajectory("x", [S.PadWaypoint(1.0, 0, 0.01)], create_time=2.0)
    with pytest.raises(ValueError, match="unknown scenario 'nope'"):
        S.make_scenario("nope")
    pad = S.PadTrajectory("x", [S.PadWaypoint(0.0, 0, 0.01)])
    with pytest.raises(ValueError, match="duplicate"):
        S.Scenario("dup", sphere, [pad, pad], 1.0, [0.0, 1.0])


def test_annotation_errors_keep_patches_connected_and_are_repaired():
    from ct_interpolate.patches import extract_patches

    sc = S.make_scenario("annotation_noise/sphere", EDGE)
    clean = S.make_scenario("sliding_disks/sphere", EDGE)
    noisy_kf, clean_kf = sc.keyframes()[0], clean.keyframes()[0]
    assert noisy_kf.names == clean_kf.names
    assert noisy_kf.labels.tolist() == sc.keyframes()[0].labels.tolist()  # seeded
    for name in noisy_kf.names:
        noisy, exact = noisy_kf.mask(name), clean_kf.mask(name)
        holes, spurs = exact & ~noisy, noisy & ~exact
        assert holes.any() and spurs.sum() == 4
        assert len(connected_components(sc.mesh, noisy)) == 1
    # The truth is clean, and the core's exterior-fill repair closes the holes again.
    assert np.array_equal(sc.truth_labels(0.0), clean.truth_labels(0.0))
    for name, patch in extract_patches(sc.mesh, noisy_kf).items():
        exact = np.flatnonzero(clean_kf.mask(name))
        assert np.isin(exact, patch.vertices).all()


def test_truth_disk_is_the_analytic_geodesic_disk_on_a_sphere():
    # On a sphere the geodesic distance is R * angle: the heat-method truth must agree with it,
    # also for a centre inside a face between vertices (the barycentric blend) mid-slide.
    sc = S.make_scenario("sliding_disks/sphere", 0.0025)
    mesh = sc.mesh
    radius = np.linalg.norm(mesh.vertices, axis=1).mean()  # the sphere is centred at the origin
    pad = sc.pads[0]
    state = S._pad_state(sc.fields, pad, 1.3)
    centre = state.point / np.linalg.norm(state.point)
    unit = mesh.vertices / np.linalg.norm(mesh.vertices, axis=1)[:, None]
    arc = radius * np.arccos(np.clip(unit @ centre, -1, 1))
    truth = sc.truth_labels(1.3) == 0
    # Every vertex clear of the true circle by more than 0.1 mm is on the right side of it (the
    # blend of the corners' exact distances is first-order accurate for a centre inside a face).
    clear = np.abs(arc - state.radius) > 1e-4
    assert np.array_equal(truth[clear], (arc <= state.radius)[clear])
    assert truth.sum() > 20


def test_truth_disk_folds_over_the_box_edge_like_the_unfolded_plane():
    # Across the sharp edge between the +x side and the top, the geodesic distance is the planar
    # distance with the two faces unfolded into one plane.
    sc = S.make_scenario("crossing_edge/box", 0.0025)
    mesh, t = sc.mesh, 1.0
    hi = mesh.vertices.max(axis=0)
    state = S._pad_state(sc.fields, sc.pads[0], t)
    p, v = state.point, mesh.vertices

    def unfold(q):  # (u, y): u = signed distance to the edge, negative on the side, positive on top
        on_side = np.isclose(q[..., 0], hi[0], atol=1e-7)
        return np.where(on_side, -(hi[2] - q[..., 2]), hi[0] - q[..., 0]), q[..., 1]

    pu, py = unfold(p)
    vu, vy = unfold(v)
    near_edge = np.isclose(v[:, 0], hi[0], atol=1e-7) | np.isclose(v[:, 2], hi[2], atol=1e-7)
    planar = np.where(near_edge, np.hypot(vu - pu, vy - py), np.inf)
    truth = sc.truth_labels(t) == 0
    assert (v[truth][:, 0] > hi[0] - 1e-7).any() and (v[truth][:, 2] > hi[2] - 1e-7).any()
    clear = np.abs(planar - state.radius) > 1e-4
    assert np.array_equal(truth[clear], (planar <= state.radius)[clear])


@pytest.mark.parametrize("t", [0.0, 1.0, 2.0])
def test_ellipse_major_axis_follows_its_turning_axis(t):
    sc = S.make_scenario("ellipses/ellipsoid", 0.0025)
    pad = sc.pads[0]  # 12 x 6 mm, axis turning from (0, 0, 1) to (0, 1, 1) over 2 s
    state = S._pad_state(sc.fields, pad, t)
    p = sc.mesh.vertices[sc.truth_labels(t) == 0]
    q = p - p.mean(axis=0)
    major = np.linalg.svd(q, full_matrices=False)[2][0]
    normal = sc.mesh.vertex_normals[sc.fields.nearest_vertex(state.point)]
    want = state.axis - (state.axis @ normal) * normal
    want /= np.linalg.norm(want)
    angle = np.degrees(np.arccos(min(1.0, abs(float(major @ want)))))
    assert angle < 10.0, angle
