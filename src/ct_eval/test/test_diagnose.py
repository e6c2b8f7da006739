"""ct_eval.diagnose_interpolate on a coarse generated sphere (no real-mesh cache needed)."""
from __future__ import annotations

import numpy as np

from ct_eval import diagnose_interpolate as diag
from ct_eval import synthetic


def test_diagnose_records_every_in_between_patch_frame_with_sane_figures():
    sc = synthetic.sliding_disks(synthetic.scenario_mesh("sphere", 0.004), "sliding_disks/sphere")
    records = diag.diagnose(sc, "carried")
    inner = len(sc.frame_times()) - 2
    assert len(records) == 2 * inner  # two pads, every frame strictly between the keyframes
    ious = np.array([r["iou"] for r in records])
    assert np.all((0 <= ious) & (ious <= 1)) and np.median(ious) > 0.7
    assert 0.7 < np.median([r["area_ratio"] for r in records]) < 1.3
    assert 0.7 < np.median([r["spread_ratio"] for r in records]) < 1.3
    # The carried centre follows the truth pad's centre on a sphere to within about an edge.
    assert np.median([r["centre_path_mm"] for r in records]) < 4.0
    cells = diag.summary(records)
    assert len(cells) == len(diag.HEADER) - 1 and cells[0] == str(len(records))
    worst = diag._worst_per_patch(records, 5)
    assert len(worst) == 2 and worst[0]["iou"] == ious.min()  # one per patch, lowest first


def test_a_rendered_case_shows_truth_prediction_and_both_centre_paths():
    sc = synthetic.sliding_disks(synthetic.scenario_mesh("sphere", 0.004), "sliding_disks/sphere")
    image = diag.render_case(sc, "carried", "index", 15, size=120)
    assert image.dtype == np.uint8 and image.shape[1] > 2 * 120
    pixels = image.reshape(-1, 3).astype(int)
    # yellow (both) and the magenta centre path are drawn (on a sphere the truth's blue path
    # lies under the magenta one)
    assert np.any((pixels[:, 0] > 150) & (pixels[:, 1] > 130) & (pixels[:, 2] < 80))
    assert np.any((pixels[:, 0] > 120) & (pixels[:, 2] > 120) & (pixels[:, 1] < 60))
