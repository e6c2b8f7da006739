"""ct_robot core on tiny scenes: env state and reward by hand, the tracker reaching a target, bad input."""
from __future__ import annotations

import mujoco
import numpy as np
import pytest
from robot_test_helpers import hand_series, sphere, write_hand

from ct_robot.env import ContactTraceEnv
from ct_robot.reach import ReachError, check_reach
from ct_robot.scene import ObjectPose, SceneError, build_scene, load_hand_spec
from ct_robot.series import SeriesError
from ct_robot.tracker import DlsTracker, track

POSE = {"position": [0.0, -0.05, 0.06]}


@pytest.fixture(scope="module")
def mesh():
    return sphere()


def one_label_series(mesh, frames: int = 2):
    c = np.tile([0.03, 0.0, 0.0], (frames, 1, 1))
    n = np.tile([1.0, 0.0, 0.0], (frames, 1, 1))
    return hand_series(mesh, ["thumb"], c, n)


def test_env_state_and_reward_match_hand_computed_values(tmp_path, mesh):
    hand = write_hand(tmp_path, POSE)
    series = one_label_series(mesh)
    env = ContactTraceEnv(build_scene(hand, series, mesh), series, steps_per_frame=1, settle_steps=0)
    obs, info = env.reset()
    # o = pose; x = tip a at q = 0: (0, 0, 0.09); d = -actuator lengths = -q = 0;
    # target c = pose(centroid + 5 mm * normal) = (0.035, -0.05, 0.06); g = c - x.
    assert env.observation_space.shape == (7 + 3 + 4 + 3,)
    np.testing.assert_allclose(obs[:7], [0, -0.05, 0.06, 1, 0, 0, 0], atol=1e-12)
    np.testing.assert_allclose(obs[7:10], [0, 0, 0.09], atol=1e-12)
    np.testing.assert_allclose(obs[10:14], 0.0, atol=1e-12)
    np.testing.assert_allclose(obs[14:17], [0.035, -0.05, -0.03], atol=1e-12)
    # The hold action (0: the middle of the symmetric control ranges = q 0) keeps the finger still
    # (no gravity), so the reward is -(0.035^2 + 0.05^2 + 0.03^2).
    obs, r, term, trunc, info = env.step(np.zeros(4, np.float32))
    assert r == pytest.approx(-0.004625, abs=1e-7)
    assert not term and not trunc and info["frame"] == 0
    obs, r, term, trunc, info = env.step(np.zeros(4, np.float32))
    assert trunc and info["frame"] == 1  # two frames, one step each
    # Actions scale onto the control ranges [-1.5, 1.5].
    np.testing.assert_allclose(env.action_to_ctrl(np.array([1, -1, 0.5, 0])), [1.5, -1.5, 0.75, 0])


def test_env_label_missing_in_a_frame_has_no_reward_term(tmp_path, mesh):
    hand = write_hand(tmp_path, POSE)
    c = np.tile([[0.03, 0.0, 0.0], [0.0, 0.03, 0.0]], (2, 1, 1))
    n = np.tile([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]], (2, 1, 1))
    present = np.array([[True, False], [True, True]])
    series = hand_series(mesh, ["thumb", "index"], c, n, present)
    env = ContactTraceEnv(build_scene(hand, series, mesh), series, steps_per_frame=1, settle_steps=0)
    obs, _ = env.reset()
    np.testing.assert_allclose(obs[-3:], 0.0)  # g of the absent index patch
    _, r, *_ = env.step(np.zeros(4, np.float32))
    assert r == pytest.approx(-0.004625, abs=1e-7)  # the thumb's term only


def test_tracker_reaches_a_fixed_target(tmp_path, mesh):
    hand = write_hand(tmp_path, {"position": [1.0, 1.0, 1.0]})  # object out of the way
    series = one_label_series(mesh)
    scene = build_scene(hand, series, mesh)
    # A reachable target: tip a at q = (0.6, 0.5).
    d = mujoco.MjData(scene.model)
    d.qpos[:2] = (0.6, 0.5)
    mujoco.mj_kinematics(scene.model, d)
    target = d.site_xpos[scene.site["thumb"]].copy()
    assert np.linalg.norm(target - scene.fingertips()["thumb"]) > 0.03
    tracker = DlsTracker(scene)
    for _ in range(500):  # 1 s
        tracker.step({"thumb": target})
        mujoco.mj_step(scene.model, scene.data)
    assert np.linalg.norm(scene.fingertips()["thumb"] - target) < 1e-3
    # The finger it does not follow holds still.
    np.testing.assert_allclose(scene.data.qpos[2:4], 0.0, atol=1e-3)


def test_tracker_follows_a_series_in_contact(tmp_path, mesh):
    # Thumb pad on the sphere, moving 1 cm over 1 s; the object placed by the workspace fit.
    hand = write_hand(tmp_path)
    ang = np.linspace(0.0, 0.35, 11)
    c = 0.03 * np.stack([np.zeros_like(ang), -np.cos(ang), np.sin(ang)], -1)[:, None]
    series = hand_series(mesh, ["thumb"], c, c / 0.03)
    scene = build_scene(hand, series, mesh)
    assert check_reach(scene, series)["thumb"] > 0.9
    result = track(scene, series)
    assert len(result.frames) == 11
    assert result.mean_distance()["thumb"] < 0.003
    assert result.mean_iou()["thumb"] > 0.0  # it touched the served vertex
    assert np.median(result.step_seconds) < 1e-3


def test_mesh_identity_mismatch_is_refused(tmp_path, mesh):
    series = one_label_series(mesh)
    series.mesh_hash = "sha256:" + "0" * 64
    with pytest.raises(SeriesError, match=r"refers to mesh sha256:0+, but the scene's mesh .* is sha256:"):
        build_scene(write_hand(tmp_path, POSE), series, mesh)


def test_unmapped_label_is_refused_unless_ignored(tmp_path, mesh):
    c = np.tile([[0.03, 0.0, 0.0], [0.0, 0.03, 0.0]], (2, 1, 1))
    series = hand_series(mesh, ["thumb", "tail"], c, c / 0.03)
    hand = write_hand(tmp_path, POSE)
    with pytest.raises(SceneError, match=r"label\(s\) tail that hand two_finger does not map"):
        build_scene(hand, series, mesh)
    scene = build_scene(hand, series, mesh, ignore_labels=("tail",))
    assert list(scene.targets(series, 0)) == ["thumb"]


def test_hand_that_cannot_reach_is_refused(tmp_path, mesh):
    series = one_label_series(mesh)
    scene = build_scene(write_hand(tmp_path), series, mesh, pose=ObjectPose((1.0, 1.0, 1.0)))
    with pytest.raises(ReachError, match="cannot reach any target of series 'hand_made'"):
        check_reach(scene, series)


def test_bad_mapping_files_name_the_problem(tmp_path):
    with pytest.raises(SceneError, match="neither a known hand"):
        load_hand_spec(tmp_path / "nope.yaml")
    bad = write_hand(tmp_path / "h")
    bad.write_text(bad.read_text().replace("b_tip", "b_nail"))
    spec = load_hand_spec(bad)
    with pytest.raises(SceneError, match="label 'index' maps to site 'b_nail'"):
        build_scene(spec, one_label_series(sphere()), sphere(), pose=ObjectPose((1.0, 1.0, 1.0)))


def test_shipped_hands_load_and_map_every_hand_label():
    for name in ("foam", "shadow"):
        spec = load_hand_spec(name)
        assert {"thumb", "index", "middle", "ring", "palm"} <= set(spec.fingertips), name
    assert "gymnasium_robotics" in str(load_hand_spec("shadow").model_path)
