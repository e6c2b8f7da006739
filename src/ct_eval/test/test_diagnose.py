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
    cells = diag.summary(records)
    assert len(cells) == len(diag.HEADER) - 1 and cells[0] == str(len(records))
