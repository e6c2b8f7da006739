"""The ROS-free sim scan writer: a scan bag of the simulated rig that ScanBagReader reads like a recorded one."""
from __future__ import annotations

import math

import numpy as np
import pytest

from ct_capture.bag import ScanBagError, ScanBagReader
from ct_capture.sim_rig import SimRig
from ct_capture.sim_scan import box_blur, write_sim_scan
from ct_capture.topics import CAMERA_FRAME_ID, COLOR_INFO_TOPIC, COLOR_TOPIC, DEPTH_TOPIC, VIEWS_TOPIC

W, H = 160, 90  # small and quick; the writer does not depend on the resolution


@pytest.fixture(scope="module")
def rig() -> SimRig:
    return SimRig.from_yaml(None, width=W, height=H)


def test_views_frames_and_joint_states_read_back(rig, tmp_path) -> None:
    folder = write_sim_scan(rig, tmp_path / "bag", view_count=3, frames_per_view=2, trial_id="t7",
                            keyframe_name="grasp", moving_frame=True, blurred_frame=True)
    with ScanBagReader(folder) as reader:
        assert reader.status == "complete"
        views = reader.views()
        assert [v.view_index for v in views] == [0, 1, 2]
        assert all(v.trial_id == "t7" and v.keyframe_name == "grasp" and v.view_count == 3 for v in views)
        np.testing.assert_allclose([v.target_angle for v in views], [0.0, 2 * math.pi / 3, 4 * math.pi / 3])
        # per view: the moving decoy, two still frames and one blurred copy of the first
        assert [v.frames_recorded for v in views] == [4, 4, 4]
        frames = list(reader.frames())
        assert len(frames) == 12 and [f.view_index for f in frames] == [k for k in range(3) for _ in range(4)]
        assert all(f.color.shape == (H, W, 3) and f.depth.shape == (H, W) for f in frames)
        assert frames[0].color_frame_id == CAMERA_FRAME_ID and frames[0].intrinsics.width == W
        joints = reader.joint_states()
        # the moving decoy is recorded while the turntable still turns; the still frames are not
        assert joints.velocities.max() == pytest.approx(0.5) and joints.velocities[-1] == 0.0
        assert joints.position_at(frames[1].stamp_ns) == pytest.approx(0.0)
        assert joints.position_at(frames[5].stamp_ns) == pytest.approx(2 * math.pi / 3)


def test_topics_restrict_what_is_written(rig, tmp_path) -> None:
    folder = write_sim_scan(rig, tmp_path / "bag", 2, 1, topics=(COLOR_TOPIC, COLOR_INFO_TOPIC, VIEWS_TOPIC))
    with ScanBagReader(folder) as reader:
        topics = reader.topics()
    assert {t for t, (_, n) in topics.items() if n} == {COLOR_TOPIC, COLOR_INFO_TOPIC, VIEWS_TOPIC}
    assert topics.get(DEPTH_TOPIC, ("", 0))[1] == 0


def test_write_never_overwrites_a_bag(rig, tmp_path) -> None:
    folder = write_sim_scan(rig, tmp_path / "bag", 1, 1)
    before = sorted(p.name for p in folder.iterdir())
    with pytest.raises(ScanBagError, match="never overwritten"):
        write_sim_scan(rig, folder, 1, 1)
    assert sorted(p.name for p in folder.iterdir()) == before


def test_box_blur_keeps_the_mean_and_lowers_the_detail() -> None:
    rng = np.random.default_rng(0)
    image = rng.integers(0, 256, (40, 60, 3), dtype=np.uint8)
    blurred = box_blur(image)
    assert blurred.shape == image.shape and blurred.dtype == np.uint8
    assert abs(float(blurred.mean()) - float(image.mean())) < 1.0
    assert np.abs(np.diff(blurred.astype(int), axis=1)).mean() < 0.5 * np.abs(np.diff(image.astype(int), axis=1)).mean()
