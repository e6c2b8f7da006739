"""Colour mapping puts pink where the true patches are; patch segmentation, labels and overrides."""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from recon_helpers import depth_m, true_camera_from_object  # noqa: E402

from ct_mesh.graph import vertex_adjacency  # noqa: E402
from ct_mesh.keyframe import Keyframe, save_keyframe  # noqa: E402

from ct_reconstruct.colormap import ColorOptions, color_mesh  # noqa: E402
from ct_reconstruct.patches import (PatchOptions, activation_score, otsu_threshold,  # noqa: E402
                                    segment_patches)
from ct_reconstruct.segment import ReconstructionError  # noqa: E402


def iou(a: np.ndarray, b: np.ndarray, w: np.ndarray) -> float:
    return float(w[a & b].sum() / w[a | b].sum())


@pytest.fixture(scope="module")
def views(rig):
    """12 rendered views with the sim's true extrinsics (colouring tested apart from ICP)."""
    out = []
    for k in range(12):
        angle = 2 * np.pi * k / 12
        fr = rig.render(angle, k)
        out.append((fr.color, depth_m(fr), true_camera_from_object(rig, angle)))
    return out


@pytest.mark.parametrize("method", ["projection", "rigid"])
def test_colouring_gives_pink_where_the_true_patches_are(rig, box, views, method):
    cm = color_mesh(box, [v[0] for v in views], [v[1] for v in views], rig.intrinsics, [v[2] for v in views],
                    ColorOptions(method=method))
    assert cm.method == ("projection" if method == "projection" else "open3d_rigid"), cm.notes
    assert 0.75 < cm.colored_fraction < 0.98  # the bottom stands on the turntable: never seen
    v = box.vertices
    bottom = (v[:, 2] < v[:, 2].min() + 1e-6) & np.all(np.abs(v[:, :2]) < np.abs(v[:, :2]).max(0) - 0.005, axis=1)
    assert bottom.sum() > 10
    assert not cm.colored[bottom].any()
    truth = rig.true_labels >= 0
    score = activation_score(cm.colors)
    # patch interiors (away from the boundary, where colours blend) are pink, the rest is not
    A = vertex_adjacency(box)
    inner = truth & ~((A @ (~truth).astype(float)) > 0) & cm.colored
    outer = ~truth & ~((A @ truth.astype(float)) > 0) & cm.colored
    assert np.median(score[inner]) > 0.2
    assert np.percentile(score[outer], 99) < 0.08


def _clean_colors(box, truth: np.ndarray, seed: int = 0, fade: float = 1.0) -> np.ndarray:
    """Pink on the patches, black elsewhere, times a smooth illumination field, plus noise."""
    rng = np.random.default_rng(seed)
    black, pink = np.array([20, 20, 22]) / 255, np.array([236, 92, 158]) / 255
    pink = black + fade * (pink - black)
    base = np.where(truth[:, None], pink, black)
    light = 0.45 + 0.55 * (0.5 + 0.5 * np.sin(box.vertices @ np.array([40.0, 25.0, 15.0])))
    return np.clip(base * light[:, None] + rng.normal(0, 0.01, base.shape), 0, 1)


@pytest.mark.parametrize("fade", [1.0, 0.5])
def test_patch_segmentation_matches_the_truth_on_clean_colours(rig, box, fade):
    truth = rig.true_labels >= 0
    seen = np.ones(len(box.vertices), bool)
    ps = segment_patches(box, _clean_colors(box, truth, fade=fade), seen)
    assert len(ps.components) == len(rig.patch_names)
    assert iou(ps.activated, truth, box.vertex_areas) > 0.95
    for i in range(len(rig.patch_names)):  # each true patch is one found patch
        found = np.unique(ps.labels[rig.true_labels == i])
        assert len(found[found >= 0]) == 1


def test_small_islands_are_removed_and_holes_filled(rig, box):
    truth = rig.true_labels >= 0
    cols = _clean_colors(box, truth)
    A = vertex_adjacency(box)
    in0 = rig.true_labels == 0
    ring_in = (A @ (~in0).astype(float)) == 0            # vertices whose whole ring is in patch 0
    centre = int(np.flatnonzero(in0 & ring_in)[0])
    hole = np.array([centre])                            # a dark vertex enclosed by patch 0
    cols[hole] = [0.08, 0.08, 0.09]
    far = np.flatnonzero(~truth & ((A @ truth.astype(float)) == 0))
    speck = far[len(far) // 2]
    cols[speck] = [0.9, 0.35, 0.6]                    # a lone pink vertex far from every patch
    ps = segment_patches(box, cols, np.ones(len(box.vertices), bool), opts=PatchOptions(smooth_iterations=0, max_hole_area=2e-4))
    assert ps.activated[hole].all(), "the hole inside patch 0 is filled"
    assert not ps.activated[speck], "the speck is removed"
    assert any("filled" in n for n in ps.notes) and any("removed" in n for n in ps.notes)


def test_otsu_separates_two_classes():
    rng = np.random.default_rng(1)
    v = np.concatenate([rng.normal(0.0, 0.01, 900), rng.normal(0.25, 0.02, 100)])
    t, lo, hi = otsu_threshold(v)
    assert 0.05 < t < 0.2 and lo < 0.02 and hi > 0.2


def test_no_activated_vertices_is_a_clear_error(box):
    black = np.tile([0.08, 0.08, 0.085], (len(box.vertices), 1))
    black += np.random.default_rng(0).normal(0, 0.01, black.shape)
    with pytest.raises(ReconstructionError, match="no activated vertices"):
        segment_patches(box, np.clip(black, 0, 1), np.ones(len(box.vertices), bool))


def _centroid(box, mask):
    p = box.vertices[mask]
    return p[np.argmin(np.linalg.norm(p - p.mean(0), axis=1))]


def test_labels_file_names_the_nearest_patch(rig, box, tmp_path):
    truth = rig.true_labels
    c0, c2 = _centroid(box, truth == 0), _centroid(box, truth == 2)
    v1 = int(np.flatnonzero(truth == 1)[0])
    (tmp_path / "labels.yaml").write_text(
        f"labels:\n  thumb: [{c0[0] + 0.002}, {c0[1]}, {c0[2]}]\n  index: {v1}\n")
    ps = segment_patches(box, _clean_colors(box, truth >= 0), np.ones(len(box.vertices), bool),
                         labels_file=tmp_path / "labels.yaml")
    name_of = {i: ps.names[np.bincount(ps.labels[truth == i][ps.labels[truth == i] >= 0]).argmax()]
               for i in range(3)}
    assert name_of[0] == "thumb" and name_of[1] == "index"
    assert name_of[2].startswith("patch_")  # not named: keeps its number from the patch image
    k = int(name_of[2].split("_")[1])
    assert np.isin(np.flatnonzero(truth == 2), ps.components[k]).mean() > 0.9
    kf = ps.keyframe(box, 1.5)
    assert kf.time == 1.5 and kf.mesh_hash == box.content_hash and set(kf.names) == set(ps.names)
    # top-level mapping form, a point too far from every patch
    far = box.vertices[:, 2].argmin()
    (tmp_path / "far.yaml").write_text(f"palm: {{vertex: {int(far)}}}\n")
    far_ok = np.linalg.norm(box.vertices[truth >= 0] - box.vertices[far], axis=1).min() > 0.02
    if far_ok:
        with pytest.raises(ReconstructionError, match=r"label 'palm' at .* mm from the nearest patch"):
            segment_patches(box, _clean_colors(box, truth >= 0), np.ones(len(box.vertices), bool),
                            labels_file=tmp_path / "far.yaml")
    (tmp_path / "two.yaml").write_text(f"a: [{c2[0]}, {c2[1]}, {c2[2]}]\nb: [{c2[0]}, {c2[1]}, {c2[2]}]\n")
    with pytest.raises(ReconstructionError, match="both name patch"):
        segment_patches(box, _clean_colors(box, truth >= 0), np.ones(len(box.vertices), bool),
                        labels_file=tmp_path / "two.yaml")


@pytest.mark.parametrize("text, match", [("thumb: [1, 2]\n", "needs a point"), ("- a\n- b\n", "expected a mapping"),
                                         ("a: [1, 2\n", "not valid YAML")])
def test_bad_labels_files_are_clear_errors(box, tmp_path, text, match):
    (tmp_path / "bad.yaml").write_text(text)
    with pytest.raises(ReconstructionError, match=match):
        segment_patches(box, np.zeros((len(box.vertices), 3)), np.ones(len(box.vertices), bool),
                        labels_file=tmp_path / "bad.yaml")
    with pytest.raises(ReconstructionError, match="does not exist"):
        segment_patches(box, np.zeros((len(box.vertices), 3)), np.ones(len(box.vertices), bool),
                        labels_file=tmp_path / "missing.yaml")


def test_override_file_wins(rig, box, tmp_path):
    truth = rig.true_labels
    labels = np.full(len(box.vertices), -1, np.int32)
    extra = np.flatnonzero(box.vertices[:, 2] > box.vertices[:, 2].max() - 1e-6)[:5]  # top face corner bits
    labels[extra] = 0
    labels[truth == 1] = 1  # erase patch 1
    save_keyframe(Keyframe(labels, ["palm", "none"], 0.0, box.content_hash), tmp_path / "ov.npz", mesh=box)
    ps = segment_patches(box, _clean_colors(box, truth >= 0), np.ones(len(box.vertices), bool),
                         override_file=tmp_path / "ov.npz")
    assert (ps.labels[truth == 1] == -1).all()
    assert [ps.names[i] for i in np.unique(ps.labels[extra])] == ["palm"]
    assert "none" not in ps.names and len(ps.names) == 3
    bad = Keyframe(np.zeros(10, np.int32), ["x"], 0.0)
    save_keyframe(bad, tmp_path / "bad.npz")
    with pytest.raises(ReconstructionError, match="labels 10 vertices"):
        segment_patches(box, _clean_colors(box, truth >= 0), np.ones(len(box.vertices), bool),
                        override_file=tmp_path / "bad.npz")
