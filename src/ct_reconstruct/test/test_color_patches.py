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
from ct_reconstruct.patches import PatchOptions, activation_score, otsu_threshold, segment_patches  # noqa: E402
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
    ps = segment_patches(box, cols, np.ones(len(box.vertices), bool),
                         opts=PatchOptions(smooth_iterations=0, max_hole_area=2e-4))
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
    with pytest.raises(ReconstructionError, match="point at the same vertex"):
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
    # an override that gives one label to two separate regions: refused, naming the label
    split = np.full(len(box.vertices), -1, np.int32)
    split[truth == 0] = 0
    split[truth == 2] = 0
    save_keyframe(Keyframe(split, ["thumb"], 0.0, box.content_hash), tmp_path / "split.npz", mesh=box)
    with pytest.raises(ReconstructionError, match="label 'thumb' covers 2 separate regions"):
        segment_patches(box, _clean_colors(box, truth >= 0), np.ones(len(box.vertices), bool),
                        override_file=tmp_path / "split.npz")
    bad = Keyframe(np.zeros(10, np.int32), ["x"], 0.0)
    save_keyframe(bad, tmp_path / "bad.npz")
    with pytest.raises(ReconstructionError, match="labels 10 vertices"):
        segment_patches(box, _clean_colors(box, truth >= 0), np.ones(len(box.vertices), bool),
                        override_file=tmp_path / "bad.npz")


def _two_pads(mesh, gap: float):
    """Two 9 mm pads on the box's +y face, centres 18 mm + gap apart, joined by a 3 mm wide bridge."""
    hi = mesh.vertices.max(0)
    on_face = mesh.vertices[:, 1] > hi[1] - 1e-6
    a = np.array([-(9e-3 + gap / 2), hi[1], 0.0])
    b = np.array([+(9e-3 + gap / 2), hi[1], 0.0])
    v = mesh.vertices
    pad_a = np.linalg.norm(v - a, axis=1) <= 9e-3
    pad_b = np.linalg.norm(v - b, axis=1) <= 9e-3
    bridge = on_face & (np.abs(v[:, 2]) <= 1.5e-3) & (np.abs(v[:, 0]) <= gap / 2 + 2e-3)
    return pad_a & on_face, pad_b & on_face, (pad_a | pad_b | bridge) & on_face


def test_touching_pads_are_split_at_the_neck():
    from ct_mesh.objects import make_object

    fine = make_object("box", 0.0015)
    pad_a, pad_b, joined = _two_pads(fine, 0.004)
    cols = _clean_colors(fine, joined)
    ps = segment_patches(fine, cols, np.ones(len(fine.vertices), bool), opts=PatchOptions(smooth_iterations=0))
    assert len(ps.components) == 2, ps.notes
    la = np.bincount(ps.labels[pad_a][ps.labels[pad_a] >= 0]).argmax()
    lb = np.bincount(ps.labels[pad_b][ps.labels[pad_b] >= 0]).argmax()
    assert la != lb
    assert (ps.labels[pad_a] == la).mean() > 0.9 and (ps.labels[pad_b] == lb).mean() > 0.9
    # without splitting it is one patch; a labels file with a point per pad splits it too
    one = segment_patches(fine, cols, np.ones(len(fine.vertices), bool),
                          opts=PatchOptions(smooth_iterations=0, split_touching=False))
    assert len(one.components) == 1
    ca, cb = fine.vertices[pad_a].mean(0), fine.vertices[pad_b].mean(0)
    import tempfile

    import yaml
    with tempfile.NamedTemporaryFile("w", suffix=".yaml", delete=False) as fh:
        yaml.safe_dump({"index": ca.tolist(), "middle": cb.tolist()}, fh)
    two = segment_patches(fine, cols, np.ones(len(fine.vertices), bool), labels_file=fh.name,
                          opts=PatchOptions(smooth_iterations=0, split_touching=False))
    Path(fh.name).unlink()
    assert sorted(two.names) == ["index", "middle"]
    assert (np.array(two.names)[two.labels[pad_a]] == "index").mean() > 0.9
    assert (np.array(two.names)[two.labels[pad_b]] == "middle").mean() > 0.9


def test_one_elongated_patch_is_not_split():
    from ct_mesh.objects import make_object

    fine = make_object("box", 0.0015)
    v = fine.vertices
    hi = v.max(0)
    # an ellipse 40 x 12 mm on the +y face: no neck, one pad
    on_face = v[:, 1] > hi[1] - 1e-6
    ell = on_face & ((v[:, 0] / 0.02) ** 2 + (v[:, 2] / 0.006) ** 2 <= 1)
    ps = segment_patches(fine, _clean_colors(fine, ell), np.ones(len(v), bool))
    assert len(ps.components) == 1


def test_optimizer_failure_falls_back_with_a_note(rig, box, views, monkeypatch):
    from ct_reconstruct import colormap

    def broken(*a, **k):
        raise RuntimeError("simulated optimizer fault")

    monkeypatch.setattr(colormap, "_run_optimizer", broken)
    cm = color_mesh(box, [v[0] for v in views[:4]], [v[1] for v in views[:4]], rig.intrinsics,
                    [v[2] for v in views[:4]], ColorOptions(method="rigid"))
    assert cm.method == "projection"
    assert any("simulated optimizer fault" in n and "projection average" in n for n in cm.notes)


def test_non_rigid_optimizer_runs_or_falls_back_with_a_note(rig, box, views):
    cm = color_mesh(box, [v[0] for v in views[::4]], [v[1] for v in views[::4]], rig.intrinsics,
                    [v[2] for v in views[::4]], ColorOptions(method="non_rigid", iterations=3))
    assert cm.method == "open3d_non_rigid" or (cm.method == "projection" and cm.notes)
    truth = rig.true_labels >= 0
    score = activation_score(cm.colors)
    assert np.median(score[truth & cm.colored]) > 0.15 > np.median(score[~truth & cm.colored])
