"""An object that is not exactly its CAD: the scale fit, the patches on the scaled CAD, the warnings."""
from __future__ import annotations

import json
import re

import numpy as np
import pytest
import yaml

from ct_capture.sim_rig import SimRig, default_rig_file, with_realism
from ct_capture.sim_scan import write_sim_scan
from ct_reconstruct.pipeline import ReconstructOptions, reconstruct, write_outputs

W, H = 320, 180


def _scan(box, tmp_path, name, **realism):
    cfg = with_realism(yaml.safe_load(default_rig_file().read_text()), "none", **realism)
    rig = SimRig(cfg, box, width=W, height=H, source=name)
    return rig, write_sim_scan(rig, tmp_path / name, 12, 1)


def _opts(prior, estimate_scale="per_axis") -> ReconstructOptions:
    o = ReconstructOptions(rig=prior)
    o.color.method = "projection"
    o.register.estimate_scale = estimate_scale
    return o


def _iou(box, rig, res) -> float:
    w = box.vertex_areas
    t, a = rig.true_labels >= 0, res.patches.activated
    return float(w[t & a].sum() / w[t | a].sum())


@pytest.fixture(scope="module")
def larger(box, tmp_path_factory):
    return _scan(box, tmp_path_factory.mktemp("cad"), "larger", cad_scale=[1.03, 1.03, 1.03])


def test_a_cad_3_percent_small_is_found_and_warned_about(larger, box, prior, tmp_path):
    rig, bag = larger
    res = reconstruct(bag, box, options=_opts(prior))
    assert res.shape is not None
    assert np.allclose(res.shape.scale, 1.03, atol=0.006), res.shape.scale
    assert _iou(box, rig, res) > 0.85
    assert any("does not match the object" in w for w in res.warnings), res.warnings
    q = res.quality()
    assert q["cad_mismatch"] == pytest.approx(0.03, abs=0.006) and q["warnings"] == res.warnings
    assert q["residuals_to_scaled_cad"]["rms_mm"] < q["residuals_to_cad"]["rms_mm"]
    paths = write_outputs(res, tmp_path / "out", report=False)
    assert json.loads(paths.quality.read_text())["warnings"] == res.warnings
    # the keyframe stays on the CAD mesh the user gave (labels by vertex index)
    assert res.keyframe.mesh_hash == box.content_hash


def test_the_scale_fit_is_what_recovers_the_patches(larger, box, prior):
    rig, bag = larger
    without = reconstruct(bag, box, options=_opts(prior, "none"))
    with_fit = reconstruct(bag, box, options=_opts(prior))
    assert without.shape is None and not [w for w in without.warnings if "CAD" in w], without.warnings
    assert _iou(box, rig, with_fit) > _iou(box, rig, without) + 0.05
    # without the fit the registration is off by the scale: the views disagree about the patches' colour
    assert any("disagrees across views" in w for w in without.warnings), without.warnings
    assert not any("disagrees across views" in w for w in with_fit.warnings), with_fit.warnings


def test_a_matched_cad_gets_no_warning(scan_bag, box, prior):
    res = reconstruct(scan_bag, box, options=_opts(prior))
    assert res.shape is not None and res.shape.mismatch < 0.005, res.shape.scale
    assert not [w for w in res.warnings if "CAD" in w], res.warnings


def test_view_gains_undo_per_view_exposure_and_white_balance():
    from ct_reconstruct.colormap import view_gains

    rng = np.random.default_rng(3)
    V = 2000
    true = rng.uniform(0.05, 0.9, (V, 3))
    gains = np.exp(rng.normal(0, 0.2, (6, 3)))
    gains /= np.exp(np.mean(np.log(gains), axis=0))
    samples = []
    for g in gains:
        idx = np.sort(rng.choice(V, 900, replace=False))
        samples.append((idx, np.ones(len(idx)), true[idx] * g + rng.normal(0, 0.005, (len(idx), 3))))
    est = view_gains(samples, V)
    assert np.allclose(est, gains, rtol=0.02), (est, gains)


def test_exposure_changes_between_views_leave_the_patches(box, prior, tmp_path):
    rig, bag = _scan(box, tmp_path, "exposure", exposure_sigma=0.3, white_balance_sigma=0.12)
    res = reconstruct(bag, box, options=_opts(prior))
    assert _iou(box, rig, res) > 0.85


def test_keyframe_stores_per_vertex_confidence_and_old_files_still_read(scan_bag, box, prior, tmp_path):
    from ct_mesh.keyframe import Keyframe, load_keyframe, save_keyframe

    res = reconstruct(scan_bag, box, options=_opts(prior))
    c = res.keyframe.confidence
    assert c is not None and c.shape == (box.vertex_count,) and 0 <= c.min() and c.max() <= 1
    unseen = res.colored.view_counts == 0
    assert np.all(c[unseen] == 0) and np.median(c[~unseen]) > 0.5
    paths = write_outputs(res, tmp_path / "out", report=False)
    for f in (paths.keyframe, paths.keyframe_ply):
        back = load_keyframe(f)
        assert np.allclose(back.confidence, c, atol=5e-4)
    old = Keyframe(res.keyframe.labels, res.keyframe.names, 0.0, box.content_hash)  # written without confidence
    save_keyframe(old, tmp_path / "old.npz")
    save_keyframe(old, tmp_path / "old.ply", mesh=box)
    assert load_keyframe(tmp_path / "old.npz").confidence is None
    assert load_keyframe(tmp_path / "old.ply").confidence is None


def test_colour_depth_misalignment_is_found_from_the_outline(box, prior, tmp_path):
    rig, bag = _scan(box, tmp_path, "shift", depth_color_shift=[12.0, 0.0])  # 3 px at 320 wide
    iou = {}
    for radius in (0, 4):
        o = _opts(prior)
        o.color.max_pixel_shift = radius
        res = reconstruct(bag, box, options=o)
        iou[radius] = _iou(box, rig, res)
    assert iou[4] > 0.85 and iou[4] > iou[0] + 0.15, iou
    found = [n for n in res.notes if "colour-depth misalignment" in n]
    assert found, res.notes
    du, dv = (float(x) for x in re.findall(r"([+-][0-9.]+) / ([+-][0-9.]+) px", found[0])[0])
    assert abs(du + 3) < 0.6 and abs(dv) < 0.6, found  # the depth moved +3 px: colour is 3 px left of it


def _recolour(res, images):
    from ct_reconstruct.colormap import ColorOptions, color_mesh

    return color_mesh(res.mesh, images, [v.frame.depth_m for v in res.views], res.intrinsics,
                      [v.registration.camera_from_object for v in res.views], ColorOptions(max_pixel_shift=0))


def test_an_outlier_view_is_left_out_and_a_patch_seen_otherwise_by_one_view_is_warned_about(box, prior, scan_bag):
    from ct_reconstruct.pipeline import patch_view_agreement, quality_warnings

    res = reconstruct(scan_bag, box, options=_opts(prior))
    assert not res.colored.rejected_views and not any("disagrees" in w for w in res.warnings), res.warnings
    images = [v.frame.color.copy() for v in res.views]
    # a view with a wrong colour everywhere (as from a wrong registration or a lamp switched on): left out
    images[2] = 255 - images[2]
    out = _recolour(res, images)
    assert list(out.rejected_views) == [2], out.rejected_views
    assert np.median(np.abs(out.colors - res.colored.colors)[out.colored]) < 0.02
    # one view that sees patch 0 shows it black there (a shadow, an occluder): the patch disagrees
    images = [v.frame.color.copy() for v in res.views]
    patch = res.patches.labels == 0
    agree = patch_view_agreement(patch, res.patches.threshold, res.colored)
    k = max(agree, key=lambda j: len(np.intersect1d(np.flatnonzero(patch), res.colored.view_colors[j][0])))
    T, i = res.views[k].registration.camera_from_object, res.intrinsics
    p = box.vertices[patch] @ T[:3, :3].T + T[:3, 3]
    u = np.rint(i.fx * p[:, 0] / p[:, 2] + i.cx).astype(int)
    v = np.rint(i.fy * p[:, 1] / p[:, 2] + i.cy).astype(int)
    for du in (-1, 0, 1):
        for dv in (-1, 0, 1):
            images[k][v + dv, u + du] = (20, 20, 22)
    out = _recolour(res, images)
    warned = quality_warnings(None, res.patches, out, _opts(prior), [v.index for v in res.views])
    assert any(f"patch {res.patches.names[0]}'s colour disagrees" in w and f"view {res.views[k].index} " in w
               for w in warned), warned
