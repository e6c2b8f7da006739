"""The sim rig's realism effects (rig file `realism:`): each does what its physical model says."""
from __future__ import annotations

import numpy as np
import pytest
import yaml

from ct_capture.sim_rig import REALISM_DEFAULTS, REALISM_PRESETS, RigError, SimRig, default_rig_file, with_realism
from ct_mesh.objects import make_object

W, H = 320, 180


@pytest.fixture(scope="module")
def config() -> dict:
    return yaml.safe_load(default_rig_file().read_text())


@pytest.fixture(scope="module")
def box():
    return make_object("box", 0.004)


def _rig(config, box, **realism) -> SimRig:
    return SimRig(with_realism(config, "none", **realism), box, width=W, height=H)


def test_no_realism_section_renders_exactly_as_before(config, box):
    plain = SimRig(config, box, width=W, height=H)
    off = _rig(config, box)
    a, b = plain.render(0.4, 3), off.render(0.4, 3)
    assert np.array_equal(a.color, b.color) and np.array_equal(a.depth, b.depth)
    assert off.true_mesh is box


def test_cad_scale_renders_a_bigger_object_with_the_same_vertices(config, box):
    rig = _rig(config, box, cad_scale=[1.03, 1.0, 0.98])
    ext_cad = np.ptp(box.vertices, axis=0)
    ext_true = np.ptp(rig.true_mesh.vertices, axis=0)
    assert np.allclose(ext_true / ext_cad, [1.03, 1.0, 0.98])
    assert np.array_equal(rig.true_mesh.faces, box.faces) and len(rig.true_labels) == box.vertex_count
    # what the camera sees is the true object: hit points lie on it, not on the CAD
    geo = rig.geometry(0.3)
    sel = geo.result.mesh_ids == len(rig.props)
    inv = np.linalg.inv(rig.object_pose(0.3))
    local = geo.result.points[sel].astype(np.float64) @ inv[:3, :3].T + inv[:3, 3]
    hi = rig.true_mesh.vertices.max(axis=0)
    assert local[:, 2].max() == pytest.approx(hi[2], abs=2e-4)  # the top: 2 % lower than the CAD's, 1 mm
    assert local[:, 2].max() < box.vertices[:, 2].max() - 0.0008


def test_dent_pushes_the_surface_in(config, box):
    rig = _rig(config, box, dent_depth=0.002, dent_radius=0.008)
    d = np.einsum("ij,ij->i", rig.true_mesh.vertices - box.vertices, box.vertex_normals)
    assert d.min() == pytest.approx(-0.002, abs=2e-4) and d.max() <= 1e-12
    assert (d < -0.001).sum() < 0.1 * box.vertex_count


def test_view_gains_change_between_views_and_not_within_one(config, box):
    rig = _rig(config, box, exposure_sigma=0.2, white_balance_sigma=0.05)
    g1, g1b, g2 = rig.view_gains(0.5), rig.view_gains(0.5), rig.view_gains(1.0)
    assert np.array_equal(g1, g1b) and not np.allclose(g1, g2)
    ref = _rig(config, box).render(0.5, 0).color.astype(np.float64)
    out = rig.render(0.5, 0).color.astype(np.float64)
    mid = (ref > 30) & (ref < 200)
    ratio = np.median(out[mid[..., 0], 0] / ref[mid[..., 0], 0])
    assert ratio == pytest.approx(g1[0], rel=0.03)


def test_depth_color_shift_moves_depth_against_colour(config, box):
    ref = _rig(config, box).render(0.2, 0).depth
    out = _rig(config, box, depth_color_shift=[8.0, 0.0]).render(0.2, 0).depth  # 2 px at 320 wide
    assert np.array_equal(out[:, 2:], ref[:, :-2]) and not out[:, :2].any()


def test_flying_pixels_fill_depth_edges_with_mixed_depths(config, box):
    ref = _rig(config, box)
    fly = _rig(config, box, flying_pixels=1.0)
    geo = fly.geometry(0.2)
    edge, near, far = geo.mixed
    d_ref = ref.render(0.2, 0).depth[geo.window].astype(float) / 1000
    d_fly = fly.render(0.2, 0).depth[geo.window].astype(float) / 1000
    both = edge & (d_ref > 0) & (d_fly > 0)
    assert both.sum() > 50
    moved = np.abs(d_fly[both] - d_ref[both]) > 0.005
    assert moved.mean() > 0.3  # mixed depths lie between fore- and background, far from either
    assert np.all(d_fly[both] >= near[both] - 0.01) and np.all(d_fly[both] <= far[both] + 0.01)
    rest = ~edge & (d_ref > 0) & (d_fly > 0)
    assert np.array_equal(d_fly[rest], d_ref[rest])  # only the edges move


def test_grazing_noise_is_larger_on_oblique_surfaces(config, box):
    rig = _rig(config, box, grazing_noise=0.2)
    geo = rig.geometry(0.2)
    cos = rig.view_cosines(geo.depth[geo.window], (geo.window[0].start, geo.window[1].start))
    obj = (geo.result.mesh_ids[geo.window] == len(rig.props)) & (geo.depth[geo.window] > 0)
    lo, hi = np.percentile(cos[obj], [10, 90])
    head_on, oblique = obj & (cos >= hi), obj & (cos <= lo)
    assert np.median(geo.noise_gain[oblique]) > 1.5 * np.median(geo.noise_gain[head_on])
    theta = np.arccos(np.median(cos[head_on]))
    assert np.median(geo.noise_gain[head_on]) == pytest.approx(1 + 0.2 * theta ** 2 / (np.pi / 2 - theta) ** 2, rel=0.1)


def test_paint_variation_weakens_the_signature_unevenly(config, box):
    rig = _rig(config, box, paint_variation=0.6)
    paint = rig._paint()[rig.true_labels >= 0]
    red = paint[:, 0] * 255
    assert red.max() <= 236 + 1e-3 and red.max() - red.min() > 0.3 * (236 - 20)


def test_motion_blur_smears_the_object_horizontally(config, box):
    quiet = {**config, "noise": {**config["noise"], "color_sigma": 0.0}}  # sensor noise comes after the blur
    ref = _rig(quiet, box)
    win = ref.geometry(0.2).window
    sharp = ref.render(0.2, 0).color[win].astype(float).mean(axis=2)
    blur = _rig(quiet, box, motion_blur=16).render(0.2, 0).color[win].astype(float).mean(axis=2)  # 4 px here
    gx = lambda g: (np.diff(g, axis=1) ** 2).mean()  # noqa: E731  (energy: a box blur keeps total variation)
    gy = lambda g: (np.diff(g, axis=0) ** 2).mean()  # noqa: E731
    assert gx(blur) < 0.5 * gx(sharp) and gx(blur) / gx(sharp) < 0.8 * gy(blur) / gy(sharp)


def test_realistic_preset_keys_are_known_and_bad_values_are_named(config, box):
    assert set(REALISM_PRESETS["realistic"]) <= set(REALISM_DEFAULTS)
    SimRig(with_realism(config, "realistic"), box, width=W, height=H).render(0.0, 0)
    with pytest.raises(RigError, match="unknown realism keys"):
        with_realism(config, "none", cad_size=1.0)
    with pytest.raises(RigError, match="cad_scale"):
        SimRig({**config, "realism": {"cad_scale": [1.0, 1.0]}}, box, width=W, height=H)
    with pytest.raises(RigError, match="flying_pixels"):
        SimRig({**config, "realism": {"flying_pixels": 2.0}}, box, width=W, height=H)
    with pytest.raises(RigError, match="unknown realism preset"):
        with_realism(config, "lab")
