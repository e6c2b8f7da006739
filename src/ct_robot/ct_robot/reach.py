"""Which labels' targets a hand can reach: its fingertip workspaces sampled over the joint ranges."""
from __future__ import annotations

import mujoco
import numpy as np
from scipy.spatial import cKDTree

from .scene import HandSpec, ObjectPose, Scene, hand_model
from .series import RobotSeries

REACH_TOLERANCE = 0.01  # m: a target this close to a sampled fingertip position counts as reachable


class ReachError(ValueError):
    """No label of a series is within the hand's reach (the message names the hand, series and pose)."""


def sample_workspace(model: mujoco.MjModel, sites: dict[str, int], samples: int = 4000,
                     seed: int = 0) -> dict[str, np.ndarray]:
    """label -> (samples, 3) world site positions at random postures within the hinge/slide joint ranges."""
    d = mujoco.MjData(model)
    rng = np.random.default_rng(seed)
    kinds = (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE))
    joints = [j for j in range(model.njnt) if int(model.jnt_type[j]) in kinds]
    adr = model.jnt_qposadr[joints]
    limited = model.jnt_limited[joints].astype(bool)
    lo = np.where(limited, model.jnt_range[joints, 0], -np.pi)
    hi = np.where(limited, model.jnt_range[joints, 1], np.pi)
    out = {label: np.zeros((samples, 3)) for label in sites}
    for k in range(samples):
        d.qpos[:] = model.qpos0
        d.qpos[adr] = rng.uniform(lo, hi)
        mujoco.mj_kinematics(model, d)
        for label, sid in sites.items():
            out[label][k] = d.site_xpos[sid]
    return out


def workspace(scene: Scene, samples: int = 4000, seed: int = 0) -> dict[str, np.ndarray]:
    """label -> (samples, 3) world fingertip positions of a scene's hand."""
    return sample_workspace(scene.model, scene.site, samples, seed)


def _random_rotations(n: int, seed: int) -> np.ndarray:
    q = np.random.default_rng(seed).normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q.T
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
        np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
        np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1)], 1)


def place_object(hand: HandSpec, series: RobotSeries, labels: list[str], rotations: int = 256,
                 iterations: int = 6, seed: int = 0) -> ObjectPose:
    """The object pose that brings the series' targets (every frame) closest to the fingertip workspaces.

    Best of `rotations` seeded random rotations (and the identity); for each, the translation is
    refined by closest-point iterations (t = mean of workspace point - rotated target). Score: the
    mean squared distance of every target to its finger's sampled workspace.
    """
    model, sites = hand_model(hand)
    space = sample_workspace(model, {lab: sites[lab] for lab in labels if lab in sites}, samples=3000, seed=seed)
    pts, owner = [], []
    for j, label in enumerate(series.labels):
        if label not in space:
            continue
        rows = np.flatnonzero(series.present[:, j])
        pts.append(series.centroid[rows, j] + hand.tip_radius * series.normal[rows, j])
        owner += [label] * len(rows)
    if not pts:
        raise ReachError(f"series {series.series_id!r}: no label hand {hand.name} maps has a patch")
    p = np.concatenate(pts)
    owner_arr = np.array(owner)
    trees = {lab: cKDTree(space[lab]) for lab in space}
    groups = {lab: np.flatnonzero(owner_arr == lab) for lab in space}
    centre = np.mean(np.concatenate(list(space.values())), axis=0)
    best = (np.inf, np.eye(3), np.zeros(3))
    for rot in np.concatenate([np.eye(3)[None], _random_rotations(rotations, seed)]):
        q = p @ rot.T
        t = centre - q.mean(axis=0)
        for _ in range(iterations):
            near = np.zeros_like(q)
            for lab, idx in groups.items():
                _, k = trees[lab].query(q[idx] + t)
                near[idx] = space[lab][k]
            t = (near - q).mean(axis=0)
        err = sum(float(np.sum(trees[lab].query(q[idx] + t)[0] ** 2)) for lab, idx in groups.items()) / len(q)
        if err < best[0]:
            best = (err, rot, t)
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, best[1].reshape(-1))
    return ObjectPose(tuple(best[2]), tuple(quat))  # type: ignore[arg-type]


def reach_fractions(scene: Scene, series: RobotSeries, tolerance: float = REACH_TOLERANCE,
                    samples: int = 4000) -> dict[str, float]:
    """label -> fraction of its frames whose target lies within `tolerance` of the sampled workspace."""
    space = workspace(scene, samples)
    out = {}
    for j, label in enumerate(series.labels):
        if label not in scene.site:
            continue
        rows = np.flatnonzero(series.present[:, j])
        if not len(rows):
            continue
        targets = np.array([scene.targets(series, i)[label] for i in rows])
        dist, _ = cKDTree(space[label]).query(targets)
        out[label] = float(np.mean(dist <= tolerance))
    return out


def check_reach(scene: Scene, series: RobotSeries, tolerance: float = REACH_TOLERANCE) -> dict[str, float]:
    """reach_fractions, raising ReachError when the hand reaches no label's targets at any frame."""
    fractions = reach_fractions(scene, series, tolerance)
    if not fractions or max(fractions.values()) == 0.0:
        raise ReachError(f"hand {scene.hand.name} cannot reach any target of series {series.series_id!r} "
                         f"with the object at {np.round(scene.pose.position, 3).tolist()} m: no target is within "
                         f"{tolerance * 1e3:.0f} mm of a fingertip workspace ({', '.join(scene.site)}); "
                         "check the object pose")
    return fractions
