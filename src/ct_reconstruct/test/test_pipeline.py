"""The whole reconstruction from a scan bag, the CLI, view selection, and every bad input."""
from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from recon_helpers import true_camera_from_object  # noqa: E402

from ct_capture.sim_rig import SimRig, default_rig_file  # noqa: E402
from ct_capture.sim_scan import write_sim_scan  # noqa: E402
from ct_capture.topics import COLOR_INFO_TOPIC, COLOR_TOPIC, DEPTH_TOPIC, JOINT_STATES_TOPIC, VIEWS_TOPIC  # noqa: E402
from ct_mesh.keyframe import Keyframe, load_keyframe  # noqa: E402
from ct_mesh.mesh import load_mesh, load_vertex_colors, save_mesh  # noqa: E402
from ct_mesh.objects import make_object  # noqa: E402
from ct_reconstruct import cli  # noqa: E402
from ct_reconstruct.pipeline import ReconstructOptions, read_scan, reconstruct, select_views, write_outputs  # noqa: E402
from ct_reconstruct.register import RegisterOptions, pose_error  # noqa: E402
from ct_reconstruct.segment import ReconstructionError  # noqa: E402


def _opts(prior, **kw) -> ReconstructOptions:
    o = ReconstructOptions(rig=prior, **kw)
    o.color.method = "projection"  # the optimizer has its own test; keep these quick
    return o


@pytest.fixture(scope="module")
def result(scan_bag, box, prior):
    stages = []
    res = reconstruct(scan_bag, box, options=_opts(prior, keyframe_time=2.5),
                      progress=lambda s, f, d: stages.append((s, f, d)))
    return res, stages


def test_reconstruction_matches_the_sim_truth(result, rig, box):
    res, stages = result
    assert [v.index for v in res.views] == list(range(12))
    for v in res.views:
        t, r = pose_error(v.registration.camera_from_object, true_camera_from_object(rig, v.frame.record.angle),
                          box.vertices)
        assert t < 0.004 and np.degrees(r) < 1.5, (v.index, t, np.degrees(r))
        assert v.frame.velocity == 0.0  # the frame taken while turning was skipped
    truth = rig.true_labels >= 0
    a = res.patches.activated
    w = box.vertex_areas
    assert w[a & truth].sum() / w[a | truth].sum() > 0.8
    assert len(res.patches.names) == len(rig.patch_names)
    q = res.quality()
    assert q["patch_count"] == 3 and 0.75 < q["colored_vertex_fraction"] < 1.0
    assert len(q["icp_fitness"]) == 12 and min(q["icp_fitness"]) > 0.5
    assert res.keyframe.time == 2.5 and res.keyframe.mesh_hash == box.content_hash
    assert res.keyframe_name == "initial" and res.trial_id == "sim"
    # progress: every stage, fractions never decreasing, ending at 1
    names = [s for s, _, _ in stages]
    for stage in ("reading", "segmenting", "registering", "coloring", "labelling", "done"):
        assert stage in names
    fr = [f for _, f, _ in stages]
    assert all(b >= a - 1e-9 for a, b in zip(fr, fr[1:])) and fr[-1] == 1.0


def test_outputs_are_written_and_never_overwritten(result, box, tmp_path):
    res, _ = result
    tmp_path = tmp_path / "out"
    first = write_outputs(res, tmp_path, report=False)
    assert first.keyframe.name == "sim_initial_keyframe.npz"
    kf = load_keyframe(first.keyframe)
    assert kf.names == res.keyframe.names and np.array_equal(kf.labels, res.keyframe.labels)
    assert load_keyframe(first.keyframe_ply).names == kf.names
    assert load_mesh(first.colored_mesh).content_hash == box.content_hash  # the CAD mesh, unchanged
    assert load_vertex_colors(first.colored_mesh) is not None
    q = json.loads(first.quality.read_text())
    assert q["patch_count"] == 3 and len(q["icp_rmse"]) == 12
    before = {p: p.read_bytes() for p in tmp_path.iterdir()}
    second = write_outputs(res, tmp_path, report=False)
    assert second.keyframe.name == "sim_initial_1_keyframe.npz"
    for p, data in before.items():
        assert p.read_bytes() == data
    assert not [p for p in tmp_path.iterdir() if ".tmp" in p.name]


def test_a_failure_while_publishing_the_outputs_leaves_none_behind(result, tmp_path, monkeypatch):
    import ct_reconstruct.pipeline as pipeline

    res, _ = result
    real, calls = pipeline._publish, []

    def publish(tmp, final):
        calls.append(final)
        if len(calls) == 3:
            raise OSError(28, "No space left on device")
        real(tmp, final)

    monkeypatch.setattr(pipeline, "_publish", publish)
    with pytest.raises(OSError):
        write_outputs(res, tmp_path / "out", report=False)
    assert len(calls) == 3 and list((tmp_path / "out").iterdir()) == []


def test_view_selection_takes_equal_increments(scan_bag, prior):
    intr, frames, records, skipped = read_scan(scan_bag, _opts(prior))
    assert len(frames) == 12 and not skipped
    for f in frames.values():  # still, sharp frame chosen: not the moving or the blurred one
        assert f.velocity == 0.0
    chosen = select_views(records, 6)
    assert [r.view_index for r in chosen] == [0, 2, 4, 6, 8, 10]
    assert len(select_views(records, 0)) == 12


def test_cli_end_to_end(scan_bag, box, tmp_path, capsys):
    mesh_path = tmp_path / "box.ply"
    save_mesh(box, mesh_path)
    out = tmp_path / "out"
    argv = [str(scan_bag), str(mesh_path), "--out", str(out), "--rig", str(default_rig_file()), "--views", "4",
            "--color-method", "projection", "--quiet", "--time", "1.0"]
    assert cli.main(argv) == 0
    text = capsys.readouterr().out
    assert "patches" in text and "keyframe" in text
    assert (out / "sim_initial_report.png").exists() and (out / "sim_initial_keyframe.npz").exists()
    from PIL import Image

    assert Image.open(out / "sim_initial_report.png").size[0] > 600
    assert Image.open(out / "sim_initial_patches.png").size[0] > 600
    q = json.loads((out / "sim_initial_quality.json").read_text())
    assert len(q["view_indices"]) == 4
    # (never overwriting is tested on write_outputs, which the CLI calls)


def test_cli_entry_point_is_installed():
    # the console scripts setup.py declares exist in the venv and call our main functions
    # (ct-bench-reconstruct moved to ct_eval: src/ct_eval/test/test_layering.py checks it)
    for exe, target in (("ct-reconstruct", "ct_reconstruct.cli"),):
        path = Path(sys.executable).parent / exe
        assert path.exists(), f"{exe} not installed: pip install --no-deps -e src/ct_reconstruct"
        assert target in path.read_text()


# ------------------------------------------------------------------------------- bad input

def _fails(argv, capsys, match: str, out: Path) -> None:
    before = sorted(out.rglob("*")) if out.exists() else []
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert "error:" in err and match in err, err
    after = sorted(out.rglob("*")) if out.exists() else []
    assert after == before  # nothing written


def test_bag_without_the_needed_topics(rig, box, tmp_path, capsys):
    bag = write_sim_scan(rig, tmp_path / "nodepth", 2, 1, topics=(COLOR_TOPIC, COLOR_INFO_TOPIC,
                                                                 JOINT_STATES_TOPIC, VIEWS_TOPIC))
    mesh = tmp_path / "box.ply"
    save_mesh(box, mesh)
    _fails([str(bag), str(mesh), "--out", str(tmp_path / "o"), "--quiet"], capsys,
           f"lacks the topics {DEPTH_TOPIC}", tmp_path / "o")
    _fails([str(tmp_path / "nothing"), str(mesh), "--out", str(tmp_path / "o"), "--quiet"], capsys,
           "no scan bag folder", tmp_path / "o")


def test_mesh_that_is_not_the_scanned_object(scan_bag, tmp_path, capsys):
    wrong = tmp_path / "cyl.ply"
    save_mesh(make_object("cylinder", 0.005), wrong)
    out = tmp_path / "o"
    out.mkdir()
    (out / "sim_initial_keyframe.npz").write_bytes(b"earlier result")
    _fails([str(scan_bag), str(wrong), "--out", str(out), "--rig", str(default_rig_file()), "--quiet",
            "--views", "4"], capsys, "the mesh does not match the scanned object", out)
    assert (out / "sim_initial_keyframe.npz").read_bytes() == b"earlier result"
    bad = tmp_path / "broken.ply"
    bad.write_text("not a mesh")
    _fails([str(scan_bag), str(bad), "--out", str(out), "--quiet"], capsys, "CAD mesh", out)


def test_a_mesh_of_the_same_size_but_another_shape(scan_bag, prior):
    # a box of the same height but a different footprint: the size check passes, ICP must refuse it
    from ct_mesh.objects import box as make_box

    other = make_box((0.09, 0.015, 0.10), edge_length=0.004)
    with pytest.raises(ReconstructionError, match="the mesh does not match the scanned object|ICP did not converge"):
        reconstruct(scan_bag, other, options=_opts(prior, view_count=4))


def test_icp_not_converging(scan_bag, box, prior):
    opts = _opts(prior, view_count=2)
    opts.register = RegisterOptions(min_fitness=0.999)  # no view can satisfy this
    with pytest.raises(ReconstructionError, match=r"ICP did not converge in view \d+ \(fitness 0\.\d+ < 0\.999\)"):
        reconstruct(scan_bag, box, options=opts)


def test_object_not_in_view(tmp_path, box, prior):
    # the camera looks over the object: the rig file with the look-at point high above it
    import yaml

    cfg = yaml.safe_load(default_rig_file().read_text())
    cfg["camera"]["target_height"] = 0.30
    cfg["camera"]["tilt_deg"] = 10.0
    cfg["wall"] = None
    rig = SimRig(cfg, box, width=320, height=180)
    bag = write_sim_scan(rig, tmp_path / "away", 2, 1)
    p = (tmp_path / "rig.yaml")
    p.write_text(yaml.safe_dump(cfg))
    from ct_reconstruct.rig import load_rig_prior

    with pytest.raises(ReconstructionError, match=r"object not in view: \d+ points above the table in view 0"):
        reconstruct(bag, box, options=_opts(load_rig_prior(p)))


def test_no_activated_vertices(tmp_path, box, prior):
    cfg_rig = SimRig.from_yaml(None, object_mesh=box, keyframe=Keyframe(np.full(len(box.vertices), -1, np.int32),
                                                                         [], 0.0, box.content_hash),
                               width=320, height=180)
    bag = write_sim_scan(cfg_rig, tmp_path / "untouched", 3, 1)
    with pytest.raises(ReconstructionError, match="no activated vertices"):
        reconstruct(bag, box, options=_opts(prior, view_count=3, extra_views=0))


def test_extra_views_where_colouring_is_poor(scan_bag, box, prior):
    opts = _opts(prior, view_count=3, min_colored_fraction=0.95, extra_views=3)
    res = reconstruct(scan_bag, box, options=opts)
    assert 3 < len(res.views) <= 6
    note = next(n for n in res.notes if "added views" in n)
    added = [v.index for v in res.views if v.index not in (0, 4, 8)]  # 0, 4, 8: the three equal increments
    assert added and all(str(i) in note for i in added)


def test_without_a_rig_file(scan_bag, box, rig):
    # identity placement is wrong for the rig's 20 deg placement, but the azimuth search absorbs a
    # rotation about the table normal; the turntable disk is found by the second plane fit
    opts = ReconstructOptions(view_count=2, extra_views=0)
    opts.color.method = "projection"
    res = reconstruct(scan_bag, box, options=opts)
    assert any("no rig file" in n for n in res.notes) and len(res.views) == 2
    for v in res.views:
        est = box.transformed(v.registration.camera_from_object)
        true = box.transformed(true_camera_from_object(rig, v.frame.record.angle))
        assert true.kdtree.query(est.vertices)[0].mean() < 0.003, v.index
        assert v.segmented.disk_height == pytest.approx(rig.turntable_height, abs=0.003)


def test_failed_views_can_be_dropped(scan_bag, box, prior, monkeypatch):
    # one view's ICP fails (forced): an error by default, dropped with a note when allowed
    import dataclasses

    from ct_reconstruct import pipeline

    real = pipeline.register_view

    def fail_view_2(mesh, seg, *args, **kw):
        reg = real(mesh, seg, *args, **kw)
        if seg.view_index == 3:
            reg = dataclasses.replace(reg, fitness=0.12, converged=False)
        return reg

    monkeypatch.setattr(pipeline, "register_view", fail_view_2)
    with pytest.raises(ReconstructionError, match=r"^ICP did not converge in view 3 \(fitness 0.12 < 0.5\)$"):
        reconstruct(scan_bag, box, options=_opts(prior, view_count=4))
    res = reconstruct(scan_bag, box, options=_opts(prior, view_count=4, max_failed_views=1, extra_views=0))
    assert [v.index for v in res.views] == [0, 6, 9]
    assert any(n.startswith("dropped 1 views: ICP did not converge in view 3") for n in res.notes)
    assert "view 3" in res.skipped[3] or "ICP" in res.skipped[3]


def test_select_views_on_irregular_angles():
    from ct_capture.bag import ScanViewRecord

    rng = np.random.default_rng(3)
    angles = np.sort(np.mod(np.arange(24) * 2 * np.pi / 24 + rng.normal(0, 0.02, 24), 2 * np.pi))
    recs = [ScanViewRecord(0, "t", "k", i, 24, a, a, True, 1) for i, a in enumerate(angles)]
    chosen = select_views(recs, 12)
    assert len(chosen) == 12 and len({r.view_index for r in chosen}) == 12
    steps = np.diff([r.angle for r in chosen])
    assert np.allclose(steps, 2 * np.pi / 12, atol=0.1)


def test_frames_taken_while_turning_are_never_used(rig, tmp_path, prior):
    # every frame of every view was taken while the turntable moved: no usable view, and why
    bag = write_sim_scan(rig, tmp_path / "moving", 2, 0, moving_frame=True)
    moved = "no usable view .*view 0: every frame taken while the turntable moved"
    with pytest.raises(ReconstructionError, match=moved):
        read_scan(bag, _opts(prior))


def test_blur_lowers_the_sharpness_measure(rig):
    from ct_capture.sim_scan import box_blur
    from ct_reconstruct.pipeline import laplacian_variance

    fr = rig.render(0.0, 0)
    assert laplacian_variance(box_blur(fr.color)) < 0.5 * laplacian_variance(fr.color)


def test_a_blurred_view_is_skipped(rig, tmp_path, prior):
    bag = write_sim_scan(rig, tmp_path / "shaken", 4, 1, blurred_views=(2,))
    intr, frames, records, skipped = read_scan(bag, _opts(prior))
    assert sorted(frames) == [0, 1, 3]
    assert skipped[2].startswith("blurred (Laplacian variance")
