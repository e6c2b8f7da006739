"""The sim rig's realism effects (rig file `realism:`): each does what its physical model says."""
from __future__ import annotations

import numpy as np
import pytest
import yaml

from ct_capture.sim_rig import (
    REALISM_DEFAULTS,
    REALISM_PRESETS,
    RigError,
    SimRig,
    default_rig_file,
    lens_source_pixels,
    with_realism,
)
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


def _quiet(config) -> dict:
    """The rig without colour noise, light drift or flicker: differences are the effect's alone."""
    return {**config, "noise": {**config["noise"], "color_sigma": 0.0},
            "light": {**config["light"], "variation": 0.0, "flicker": 0.0}}


def test_edge_radius_rounds_the_box_edges_and_keeps_its_faces(config, box):
    r = 0.003
    rig = _rig(config, box, edge_radius=r)
    v, v0 = rig.true_mesh.vertices, box.vertices
    moved = np.linalg.norm(v - v0, axis=1)
    lo, hi = v0.min(axis=0), v0.max(axis=0)
    corner = np.argmin(np.linalg.norm(v0 - hi, axis=1))  # a corner moves onto the sphere about the inset corner
    assert np.linalg.norm(v[corner] - (hi - r)) == pytest.approx(r, rel=1e-6)
    assert moved[corner] == pytest.approx(r * (np.sqrt(3) - 1), rel=1e-6)
    inner = np.all((v0 > lo + r + 1e-9) | (v0 < hi - r - 1e-9), axis=1) & (np.count_nonzero(
        (v0 < lo + r) | (v0 > hi - r), axis=1) <= 1)
    assert inner.sum() > 0.5 * box.vertex_count and moved[inner].max() == 0.0  # the faces stay flat
    assert np.all(v >= lo - 1e-12) and np.all(v <= hi + 1e-12)  # nothing moves outward


def test_lens_distortion_bends_the_colour_image_but_not_the_depth(config, box):
    quiet = _quiet(config)
    ref = _rig(quiet, box).render(0.2, 0)
    k1 = 0.2  # a strong barrel: about 1.5 px at the 320x180 image's corner
    out = _rig(quiet, box, lens_distortion=[k1, 0.0, 0.0, 0.0, 0.0]).render(0.2, 0)
    assert np.array_equal(out.depth, ref.depth)
    assert not np.array_equal(out.color, ref.color)
    # Each distorted pixel shows the pinhole image where the Brown-Conrady model sends it from: mapping the
    # source point forward lands on the pixel (OpenCV's plumb_bob equations).
    rig = _rig(quiet, box, lens_distortion=[k1, -0.05, 0.002, -0.001, 0.01])
    i = rig.intrinsics
    su, sv = lens_source_pixels(i, rig.lens_distortion)
    x, y = (su - i.cx) / i.fx, (sv - i.cy) / i.fy
    r2 = x * x + y * y
    k1_, k2, p1, p2, k3 = rig.lens_distortion
    radial = 1 + k1_ * r2 + k2 * r2 ** 2 + k3 * r2 ** 3
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    u, v = np.meshgrid(np.arange(i.width), np.arange(i.height))
    assert np.abs(xd * i.fx + i.cx - u).max() < 0.01 and np.abs(yd * i.fy + i.cy - v).max() < 0.01
    corner = np.hypot(su[0, 0] - 0, sv[0, 0] - 0)
    assert corner > 3  # barrel: the corner pixel sees a point farther out
    with pytest.raises(RigError, match="lens_distortion"):
        _rig(config, box, lens_distortion=[0.1, 0.0])


def test_specular_highlight_is_white_where_the_half_vector_meets_the_normal(config):
    quiet = _quiet(config)
    box = make_object("lemon", 0.004)  # curved: some normal meets the half vector
    ref = _rig(quiet, box).render(0.2, 0).color.astype(float)
    rig = _rig(quiet, box, specular=0.6, shininess=20)
    out = rig.render(0.2, 0).color.astype(float)
    geo = rig.geometry(0.2)
    added = out - ref
    obj = geo.result.mesh_ids == len(rig.props)
    assert np.all(added[~obj] == 0)  # props are matte
    peak = added[obj].sum(axis=1).argmax()
    gain = rig.view_gains(0.2)  # white light: the same in every channel before the view's colour gains
    assert np.ptp(added[obj][peak] / gain) < 3 and added[obj][peak].min() > 20
    assert (added[obj].max(axis=1) > 5).mean() < 0.6  # a lobe, not the whole object


def test_shadow_darkens_what_the_object_hides_from_the_lamp(config, box):
    quiet = _quiet(config)
    ref = _rig(quiet, box).render(0.2, 0).color.astype(float)
    rig = _rig(quiet, box, shadow=1.0)
    out = rig.render(0.2, 0).color.astype(float)
    geo = rig.geometry(0.2)
    darker = out.sum(axis=2) < ref.sum(axis=2) - 3
    assert darker.sum() > 100 and np.all(out <= ref + 1e-9)
    # The shadowed pixels lie on the table or turntable, beyond the object away from the lamp.
    pts = geo.result.points[darker]
    assert np.all(geo.result.mesh_ids[darker] < len(rig.props))
    along = (pts[:, :2] @ -rig.light_direction[:2]) / np.linalg.norm(rig.light_direction[:2])
    assert np.median(along) > 0.01
    # Fully shadowed pixels keep only the ambient part of their light.
    assert np.allclose(geo.ambient_share[darker].max(), 1.0, atol=1e-5)


def test_ambient_changes_scale_the_shaded_part_more_than_the_lit_part(config, box):
    quiet = _quiet(config)
    rig = _rig(quiet, box, ambient_sigma=0.3)
    a1, a2 = rig.view_ambient(0.4), rig.view_ambient(1.3)
    assert a1 == rig.view_ambient(0.4) and a1 != a2
    ref = _rig(quiet, box).render(0.4, 0).color.astype(float)
    out = rig.render(0.4, 0).color.astype(float)
    share = rig.geometry(0.4).ambient_share
    # Lit faces (table top, the object's faces to the lamp) and faces in the shade both in view.
    assert (share < 0.45).sum() > 1000 and ((share > 0.6) & (share < 1)).sum() > 300
    f = np.broadcast_to((1 + (a1 - 1) * share)[..., None], ref.shape)
    ok = np.broadcast_to((ref.max(axis=2) < 180)[..., None], ref.shape)  # not clipped at 255 either way
    assert np.all(np.abs(out - ref * f)[ok] <= f[ok] + 1)  # uint8 truncation of both images
    assert abs(a1 - 1) > 0.05


def test_clamp_turns_with_the_object_and_occludes_it(config, box):
    rig = _rig(config, box, clamp_height=0.03)
    plain = _rig(config, box)
    assert rig.clamp is not None and rig.clamp.vertices[:, 2].min() == pytest.approx(rig.turntable_height)
    obj, clamp = len(rig.props), len(rig.props) + 1
    # At angle 0 the jaw stands on the object's right (+x); turned by -90 deg it is between the camera
    # (on the -y side) and the object and hides the object's lower part.
    side, front = rig.geometry(0.0).result.mesh_ids, rig.geometry(-np.pi / 2).result.mesh_ids
    assert (side == clamp).sum() > 100 and (front == clamp).sum() > (side == clamp).sum()
    hidden = (plain.geometry(-np.pi / 2).result.mesh_ids == obj) & (front == clamp)
    assert hidden.sum() > 100


def test_clutter_stands_on_the_table_off_the_turntable_and_the_line_of_sight(config, box):
    rig = _rig(config, box, clutter=5)
    plain = _rig(config, box)
    extra = rig.props[len(plain.props):]
    assert len(extra) == 5 and len(rig._prop_colors) == len(rig.props)
    for m in extra:
        assert m.vertices[:, 2].min() == pytest.approx(0.0, abs=1e-9)
        assert np.min(np.linalg.norm(m.vertices[:, :2], axis=1)) > config["turntable"]["radius"]
    # The object's pixels are what they were: nothing stands between the camera and the turntable.
    g1, g0 = rig.geometry(0.3), plain.geometry(0.3)
    obj = g0.result.mesh_ids == len(plain.props)
    assert np.array_equal(g1.result.mesh_ids[obj], np.full(obj.sum(), len(rig.props)))
    assert (g1.result.mesh_ids >= len(plain.props)).sum() > obj.sum()  # and the clutter is in view
    with pytest.raises(RigError, match="clutter"):
        _rig(config, box, clutter=2.5)
