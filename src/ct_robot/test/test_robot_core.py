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


def _pad_in_sphere(tmp_path, mesh, tip_radius: float, q=(0.3, 0.3)):
    """Scene with the sphere where thumb pad at posture q touches it (tip_radius 5 mm) or, with a smaller
    mapped tip_radius, lies inside it by 5 mm - tip_radius when its site is on target."""
    hand = write_hand(tmp_path, {"position": [1.0, 1.0, 1.0]})
    hand.write_text(hand.read_text().replace("tip_radius: 0.005", f"tip_radius: {tip_radius}"))
    series0 = one_label_series(mesh)
    scene = build_scene(hand, series0, mesh)
    d = mujoco.MjData(scene.model)
    d.qpos[:2] = q
    mujoco.mj_kinematics(scene.model, d)
    tip = d.site_xpos[scene.site["thumb"]].copy()
    axis = d.site_xmat[scene.site["thumb"]].reshape(3, 3)[:, 2]  # the distal link's direction
    local = mesh.vertices[int(mesh.closest_vertices((-0.03 * axis)[None])[0])]
    normal = local / np.linalg.norm(local)
    series = hand_series(mesh, ["thumb"], np.tile(local, (2, 1, 1)), np.tile(normal, (2, 1, 1)))
    pose = ObjectPose(tuple(tip - local - tip_radius * normal))  # the site's target c + r n is at the tip
    scene = build_scene(hand, series, mesh, pose=pose)
    d = mujoco.MjData(scene.model)
    d.qpos[:2] = q
    mujoco.mj_kinematics(scene.model, d)
    return scene, series, d


def test_penetration_rows_match_finite_differences(tmp_path, mesh):
    from ct_robot.tracker import PENETRATION_WEIGHT, pad_penetrations, penetration_row

    scene, _, d = _pad_in_sphere(tmp_path, mesh, 0.003)
    hits = pad_penetrations(scene, d, "thumb")
    assert len(hits) == 1  # the pad sphere; the link capsule stays outside
    dist, outward, point, geom = hits[0]
    assert -0.0025 < dist < -0.0015  # 5 mm pad, site 3 mm off the surface (facets: up to 0.3 mm)
    axis = d.site_xmat[scene.site["thumb"]].reshape(3, 3)[:, 2]
    assert float(outward @ -axis) > 0.95  # from the object toward the pad
    tracker = DlsTracker(scene)
    pos = np.asarray(scene.pose.position)
    row_q, row_p, rhs = penetration_row(scene, d, pos, dist, outward, point, geom)
    row_q = row_q @ tracker.basis
    assert rhs == pytest.approx(-dist * PENETRATION_WEIGHT)

    def depth_after(dz=None, move=None, turn=None):
        e = mujoco.MjData(scene.model)
        e.qpos[:] = d.qpos
        if dz is not None:
            e.qpos[scene.qpos_index] += tracker.basis @ dz
        body = scene.model.geom_bodyid[scene.object_geoms[0]]
        old = scene.model.body_pos[body].copy(), scene.model.body_quat[body].copy()
        if move is not None:
            scene.model.body_pos[body] = pos + move
        if turn is not None:  # about the object origin: the body's position does not move
            quat = np.zeros(4)
            mujoco.mju_axisAngle2Quat(quat, turn / np.linalg.norm(turn), np.linalg.norm(turn))
            mujoco.mju_mulQuat(quat, quat, old[1])
            scene.model.body_quat[body] = quat
        mujoco.mj_kinematics(scene.model, e)
        out = pad_penetrations(scene, e, "thumb")[0][0]
        scene.model.body_pos[body], scene.model.body_quat[body] = old
        return out

    h = 2e-4
    for k in range(tracker.basis.shape[1]):
        dz = np.zeros(tracker.basis.shape[1])
        dz[k] = h
        assert (depth_after(dz=dz) - dist) / h == pytest.approx(row_q[k] / PENETRATION_WEIGHT, abs=0.05)
    for k in range(3):
        step = np.zeros(3)
        step[k] = h
        assert (depth_after(move=step) - dist) / h == pytest.approx(row_p[k] / PENETRATION_WEIGHT, abs=0.05)
        assert (depth_after(turn=step * 0.1) - dist) / (h * 0.1) == pytest.approx(
            row_p[3 + k] / PENETRATION_WEIGHT, abs=0.01)


def test_object_fit_trades_target_error_for_penetration(tmp_path, mesh):
    from ct_robot.reach import fit_object_pose
    from ct_robot.tracker import PENETRATION_WEIGHT, pad_penetrations

    # Mapped 1 mm tip radius on a 5 mm pad: on target, the pad lies 4 mm inside the sphere.
    depths = {}
    for penetration in (False, True):
        scene, series, _ = _pad_in_sphere(tmp_path / str(penetration), mesh, 0.001)
        _, _, postures = fit_object_pose(scene, series, scene.pose, every=1, iterations=40,
                                         penetration=penetration)
        d = mujoco.MjData(scene.model)
        d.qpos[scene.qpos_index] = postures[0]
        mujoco.mj_kinematics(scene.model, d)
        hits = pad_penetrations(scene, d, "thumb")
        depths[penetration] = -min([h[0] for h in hits] + [0.0])
    assert depths[False] > 0.0035
    # Least squares of the target error e and the weighted depth w (4 mm - e): the depth left is
    # 4 mm / (1 + w^2).
    assert depths[True] == pytest.approx(depths[False] / (1 + PENETRATION_WEIGHT ** 2), rel=0.15)
