"""What is not the object: a clamp touching it (trimmed from registration) and a view ICP got wrong."""
from __future__ import annotations

import re
from dataclasses import replace

import numpy as np
import pytest
import yaml

from ct_capture.sim_rig import SimRig, default_rig_file, with_realism
from ct_capture.sim_scan import write_sim_scan
from ct_reconstruct.pipeline import ProcessedView, ReconstructOptions, _reconcile_views, reconstruct
from ct_reconstruct.register import invert, pose_error

W, H = 320, 180


def _true_pose(rig: SimRig, view: ProcessedView) -> np.ndarray:
    return invert(np.asarray(rig.world_from_camera)) @ rig.object_pose(view.frame.record.angle)


@pytest.mark.slow  # two 640x360 reconstructions: ~17 s at load 6
def test_a_clamp_touching_the_object_neither_pulls_nor_derails_registration(box, prior, tmp_path):
    # 640x360: at 320x180 the jaw is a few dozen points and the views' errors are within the fit's noise
    cfg = with_realism(yaml.safe_load(default_rig_file().read_text()), "none", clamp_height=0.02)
    rig = SimRig(cfg, box, width=2 * W, height=2 * H, source="clamp")
    bag = write_sim_scan(rig, tmp_path / "clamp", 12, 1)
    res = reconstruct(bag, box, options=ReconstructOptions(rig=prior))
    errs = [pose_error(v.registration.camera_from_object, _true_pose(rig, v), box.vertices)[0] for v in res.views]
    assert max(errs) < 0.001, np.round(np.asarray(errs) * 1000, 2)
    trimmed = [v.registration.trimmed / len(v.segmented.object_cloud.points) for v in res.views]
    assert max(trimmed) > 0.05  # the jaw's points, in the views that see it
    # Without the check against the joint fit one view converges in a wrong minimum (the jaw's points
    # moved its start), and its colours smear the patches.
    unchecked = ReconstructOptions(rig=prior)
    unchecked.max_view_disagreement = 1.0
    worse = reconstruct(bag, box, options=unchecked)
    errs0 = [pose_error(v.registration.camera_from_object, _true_pose(rig, v), box.vertices)[0] for v in worse.views]
    assert max(errs0) > 0.003
    assert any("off the joint fit" in n for n in res.notes) and not any("off the joint fit" in n for n in worse.notes)


def test_a_view_off_the_joint_turntable_fit_is_registered_again(scan_bag, box, prior):
    res = reconstruct(scan_bag, box, options=ReconstructOptions(rig=prior))
    assert res.shape is not None
    views = list(res.views)
    good = views[3].registration.camera_from_object
    off = good.copy()
    off[:3, 3] += [0.01, 0.0, 0.0]  # a wrong minimum 10 mm away
    views[3] = ProcessedView(views[3].frame, views[3].segmented, replace(views[3].registration, camera_from_object=off))
    notes: list[str] = []
    out = _reconcile_views(box, views, res.shape, res.intrinsics, ReconstructOptions(rig=prior), notes)
    assert pose_error(out[3].registration.camera_from_object, good, box.vertices)[0] < 0.0005
    assert [v is w for v, w in zip(out, views)] == [k != 3 for k in range(len(views))]
    assert len(notes) == 1
    assert re.match(rf"view {views[3].index}: its ICP pose was (9\.[5-9]|10\.[0-4]) mm off", notes[0]), notes
