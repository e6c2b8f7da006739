"""Which labels' targets a hand can reach: its fingertip workspaces sampled over the joint ranges."""
from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np
from scipy.spatial import cKDTree

from ct_mesh.mesh import ObjectMesh

from .scene import OBJECT_BODY, HandSpec, ObjectPose, Scene, actuated_postures, actuator_lengths, hand_model, pad_axes
from .series import RobotSeries

REACH_TOLERANCE = 0.01  # m: a target this close to a sampled fingertip position counts as reachable
APPROACH_COST = 0.02  # m per unit of a . n above -APPROACH: a posture reaching a target from inside costs this
NEIGHBOURS = 8  # sampled postures per target among which the placement picks the one approaching best
CANDIDATES = 12  # best placements (by sampled workspace) re-ranked by the IK on the whole hand
REFINED = 8  # best re-ranked placements refined by the joint hand-object fit (fit_object_pose; 3 left the
# Shadow hand 3.6-6.1 mm off on the example trial, 8 brought it to 0.9-2.1 mm)
FIT_ITERATIONS = 60  # DLS iterations of that fit
MAX_FIT_MOVE = 0.003  # m: largest object translation per fit iteration
MAX_FIT_TURN = 0.05  # rad: largest object rotation per fit iteration


REACHABLE = 0.9  # a label with fewer of its frames in reach (reach_fractions) counts as one its finger cannot reach


@dataclass
class Placement:
    """Where the object goes, the hand's posture at the first frame there (None: the tracker's own IK
    finds it) and the labels no finger can reach there (not followed)."""

    pose: ObjectPose
    grasp: np.ndarray | None = None
    unreachable: tuple[str, ...] = ()


class ReachError(ValueError):
    """No label of a series is within the hand's reach (the message names the hand, series and pose)."""


def sample_workspace(model: mujoco.MjModel, sites: dict[str, int], samples: int = 4000,
                     seed: int = 0) -> dict[str, np.ndarray]:
    """label -> (samples, 3) world site positions at random postures within the hinge/slide joint ranges."""
    return sample_postures(model, sites, samples, seed)[0]


def sample_postures(model: mujoco.MjModel, sites: dict[str, int], samples: int = 4000,
                    seed: int = 0) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """(label -> (samples, 3) world site positions, label -> (samples, 3) world pad axes) at random postures."""
    d = mujoco.MjData(model)
    rng = np.random.default_rng(seed)
    kinds = (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE))
    joints = [j for j in range(model.njnt) if int(model.jnt_type[j]) in kinds]
    adr = model.jnt_qposadr[joints]
    limited = model.jnt_limited[joints].astype(bool)
    lo = np.where(limited, model.jnt_range[joints, 0], -np.pi)
    hi = np.where(limited, model.jnt_range[joints, 1], np.pi)
    out = {label: np.zeros((samples, 3)) for label in sites}
    axes = {label: np.zeros((samples, 3)) for label in sites}
    pad = pad_axes(model, sites)
    # An under-actuated compliant hand holds only some postures (scene.actuated_postures): samples
    # are projected onto them.
    held = actuated_postures(model, np.asarray(joints), actuator_lengths(model, adr)[0])
    for k in range(samples):
        d.qpos[:] = model.qpos0
        q = rng.uniform(lo, hi)
        d.qpos[adr] = q if held is None else np.clip(held @ (held.T @ q), lo, hi)
        mujoco.mj_kinematics(model, d)
        for label, sid in sites.items():
            out[label][k] = d.site_xpos[sid]
            axes[label][k] = d.site_xmat[sid].reshape(3, 3) @ pad[label]
    return out, axes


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
                 iterations: int = 6, seed: int = 0, mesh: ObjectMesh | None = None) -> Placement:
    """The object pose that brings the series' targets (every frame) within reach of the fingertips.

    Best of `rotations` seeded random rotations (and the identity); for each, the translation is
    refined by closest-point iterations (t = mean of workspace point - rotated target) against the
    fingertip workspaces sampled at 3000 postures. A target's cost is its squared distance to the
    best of its NEIGHBOURS nearest sampled postures, where a posture whose pad axis points out of
    the surface (reaching the target from inside the object) costs APPROACH_COST per unit of
    a . n above -APPROACH. The sampled workspaces are per finger, but the fingers share the wrist
    and must reach at once: with `mesh`, the CANDIDATES best placements are re-ranked by the
    tracker's IK on the whole hand over every third frame (ik_placement_cost), and the REFINED best
    are refined together with the hand's postures (fit_object_pose); labels out of their finger's
    reach are left out of both (Placement.unreachable).
    """
    from .tracker import APPROACH

    model, sites = hand_model(hand)
    space, axes = sample_postures(model, {lab: sites[lab] for lab in labels if lab in sites}, samples=3000,
                                  seed=seed)
    pts, nrm, owner = [], [], []
    for j, label in enumerate(series.labels):
        if label not in space:
            continue
        rows = np.flatnonzero(series.present[:, j])
        pts.append(series.centroid[rows, j] + hand.radius(label) * series.normal[rows, j])
        nrm.append(series.normal[rows, j])
        owner += [label] * len(rows)
    if not pts:
        raise ReachError(f"series {series.series_id!r}: no label hand {hand.name} maps has a patch")
    p, n = np.concatenate(pts), np.concatenate(nrm)
    owner_arr = np.array(owner)
    trees = {lab: cKDTree(space[lab]) for lab in space}
    groups = {lab: idx for lab in space if len(idx := np.flatnonzero(owner_arr == lab))}  # labels with targets
    centre = np.mean(np.concatenate(list(space.values())), axis=0)
    k = min(NEIGHBOURS, min(len(v) for v in space.values()))

    def nearest(q: np.ndarray, nq: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, float]:
        near, cost = np.zeros_like(q), 0.0
        for lab, idx in groups.items():
            dist, ks = trees[lab].query(q[idx] + t, k=k)
            dist, ks = dist.reshape(len(idx), -1), ks.reshape(len(idx), -1)
            over = np.maximum(0.0, np.einsum("tkc,tc->tk", axes[lab][ks], nq[idx]) + APPROACH)
            c = dist ** 2 + (APPROACH_COST * over) ** 2
            best = np.argmin(c, axis=1)
            near[idx] = space[lab][ks[np.arange(len(idx)), best]]
            cost += float(c[np.arange(len(idx)), best].sum())
        return near, cost / len(q)

    scored = []
    for rot in np.concatenate([np.eye(3)[None], _random_rotations(rotations, seed)]):
        q, nq = p @ rot.T, n @ rot.T
        t = centre - q.mean(axis=0)
        for _ in range(iterations):
            t = (nearest(q, nq, t)[0] - q).mean(axis=0)
        scored.append((nearest(q, nq, t)[1], rot, t))
    scored.sort(key=lambda x: x[0])
    poses = [_pose_of(rot, t) for _, rot, t in scored[:CANDIDATES if mesh is not None else 1]]
    if mesh is None:
        return Placement(poses[0])
    scene = Scene(hand, mesh, poses[0], follow=labels)
    costs = [ik_placement_cost(scene, series, pose) for pose in poses]
    order = np.argsort(costs)[:REFINED]
    # A label whose targets its own finger cannot reach at the best of these (under REACHABLE of
    # its frames within REACH_TOLERANCE of the sampled workspace: the Shadow palm moves with the
    # wrist only) would pull the shared wrist, and every other finger, toward it: it is left out
    # of the fit and not followed.
    scene.move_object(poses[int(order[0])])
    fractions = reach_fractions(scene, series)
    unreachable = tuple(lab for lab in labels if fractions.get(lab, 1.0) < REACHABLE)  # with targets only
    if unreachable and len(unreachable) < len(labels):
        scene = Scene(hand, mesh, poses[0], follow=[lab for lab in labels if lab not in unreachable])
        costs = [ik_placement_cost(scene, series, pose) for pose in poses]
        order = np.argsort(costs)[:REFINED]
    else:
        unreachable = ()
    best = Placement(poses[int(order[0])], None, unreachable)
    best_cost = float(costs[int(order[0])])
    for k in order:
        pose, frames, postures = fit_object_pose(scene, series, poses[int(k)])
        cost = posture_cost(scene, series, frames, postures)
        # A refined pose replaces the candidate only where it measures better (same cost).
        if cost < best_cost:
            best, best_cost = Placement(pose, postures[0], unreachable), cost
    return best


def _rotate(rot: np.ndarray, w: np.ndarray) -> np.ndarray:
    """exp([w]x) @ rot (Rodrigues)."""
    angle = float(np.linalg.norm(w))
    if angle < 1e-12:
        return rot
    k = w / angle
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return (np.eye(3) + np.sin(angle) * kx + (1 - np.cos(angle)) * kx @ kx) @ rot


def fit_object_pose(scene: Scene, series: RobotSeries, pose: ObjectPose, every: int = 3,
                    iterations: int = FIT_ITERATIONS,
                    penetration: bool = True) -> tuple[ObjectPose, list[int], list[np.ndarray]]:
    """The object pose refined together with the hand's posture at every `every`-th frame (one DLS).

    The per-finger workspaces cannot tell that the fingers share the wrist; this fit can: the
    unknowns are one hand posture per sampled frame (in the tracker's free joint coordinates) and
    the object's pose (a world twist about its origin), the rows every target's position error and
    every approach bound of those frames (tracker.DlsTracker._approach_row, with the normal turning
    with the object) and, with `penetration`, every followed pad geom's depth inside the object
    (tracker.penetration_row: the pad moves with the hand, the surface with the object), solved by
    damped least squares (lambda 5 mm) from the tracker's postures at
    `pose`. A joint at a limit that a step pushes further is held (as in the tracker), and each
    object step is bounded (MAX_FIT_MOVE, MAX_FIT_TURN). Returns the pose, the sampled frames and
    the hand's posture at each (the first is where the tracker starts: start_in_grasp)."""
    from .tracker import APPROACH, APPROACH_WEIGHT, DEFAULT_DAMPING, DlsTracker, pad_penetrations, penetration_row

    scene.move_object(pose)
    tracker = DlsTracker(scene, penetration=penetration)
    m, d, basis = scene.model, tracker._scratch, tracker.basis
    frames = sorted(set(range(0, series.frame_count, every)) | {series.frame_count - 1})
    local_c, local_n = [], []
    for i in frames:  # object-frame targets and normals of each sampled frame
        tg = {lab: c for lab, c in scene.targets(series, i).items() if lab in scene.tip_geoms}
        nm = scene.target_normals(series, i)
        local_c.append({lab: pose.inverse_apply(c) for lab, c in tg.items()})
        local_n.append({lab: pose.rotation().T @ nm[lab] for lab in tg})
    postures = []
    for i in frames:  # warm start: the tracker's IK frame to frame at the candidate pose
        tracker.solve_ik(scene.targets(series, i), iterations=40, normals=scene.target_normals(series, i))
        postures.append(tracker.q_cmd.copy())
    rot, pos = pose.rotation(), np.asarray(pose.position, float)
    jac, jacr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
    body = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, OBJECT_BODY)
    quat = np.zeros(4)
    for _ in range(iterations):
        blocks: list[tuple[int, np.ndarray, np.ndarray, float]] = []  # (frame slot, q row, pose row, rhs)
        # The object's geoms where the fit has it now (the penetration rows measure against them).
        mujoco.mju_mat2Quat(quat, rot.reshape(-1))
        m.body_pos[body], m.body_quat[body] = pos, quat
        for f, q in enumerate(postures):
            d.qpos[:] = scene.data.qpos
            d.qpos[scene.qpos_index] = q
            mujoco.mj_kinematics(m, d)
            mujoco.mj_comPos(m, d)
            for lab, c_local in local_c[f].items():
                sid = scene.site[lab]
                c = rot @ c_local + pos
                mujoco.mj_jacSite(m, d, jac, jacr, sid)
                jq = jac[:, scene.dof_index] @ basis
                lever = c - pos  # target moves by dv + dw x lever: pose row -[I, -[lever]x]
                skew = np.array([[0, -lever[2], lever[1]], [lever[2], 0, -lever[0]], [-lever[1], lever[0], 0]])
                jp = -np.hstack([np.eye(3), -skew])
                err = c - d.site_xpos[sid]
                for k in range(3):
                    blocks.append((f, jq[k], jp[k], float(err[k])))
                n = rot @ local_n[f][lab]
                a = d.site_xmat[sid].reshape(3, 3) @ scene.pad_axis[lab]
                dot = float(a @ n)
                if dot > -APPROACH:  # d(a . n) = (a x n) . omega_finger + (n x a) . omega_object
                    row_q = np.cross(a, n) @ jacr[:, scene.dof_index] @ basis
                    row_p = np.concatenate([np.zeros(3), np.cross(n, a)])
                    blocks.append((f, APPROACH_WEIGHT * row_q, APPROACH_WEIGHT * row_p,
                                   APPROACH_WEIGHT * (-APPROACH - dot)))
            if penetration:
                # Every followed pad collides, with a target in this frame or not: a pad inside the
                # object at the fitted posture is where the simulated box would stop the finger.
                for lab in scene.tip_geoms:
                    for hit in pad_penetrations(scene, d, lab):
                        row_q, row_p, rhs = penetration_row(scene, d, pos, *hit)
                        blocks.append((f, row_q @ basis, row_p, rhs))
        if not blocks:
            break
        rhs = np.array([b[3] for b in blocks])
        rows_q = np.array([b[1] for b in blocks])
        rows_p = np.array([b[2] for b in blocks])
        slot = np.array([b[0] for b in blocks])
        held = [np.zeros(len(q), bool) for q in postures]
        for _ in range(3):  # joints at a limit that the step pushes further are held (tracker._held_basis)
            bases = [basis if not h.any() else tracker._held_basis(h) for h in held]
            bases = [np.zeros((len(basis), 0)) if b is None else b for b in bases]
            widths = [b.shape[1] for b in bases]
            starts = np.concatenate([[0], np.cumsum(widths)])
            big = np.zeros((len(rhs), int(starts[-1]) + 6))
            for f, b in enumerate(bases):
                sel = slot == f
                big[np.ix_(sel, np.arange(starts[f], starts[f + 1]))] = rows_q[sel] @ (basis.T @ b)
            big[:, -6:] = rows_p
            step = big.T @ np.linalg.solve(big @ big.T + DEFAULT_DAMPING ** 2 * np.eye(len(rhs)), rhs)
            dqs = [b @ step[starts[f]:starts[f + 1]] for f, b in enumerate(bases)]
            stuck = [~h & (((q <= scene.lower + 1e-6) & (dq < 0)) | ((q >= scene.upper - 1e-6) & (dq > 0)))
                     for h, q, dq in zip(held, postures, dqs)]
            if not any(s.any() for s in stuck):
                break
            held = [h | s for h, s in zip(held, stuck)]
        # A bounded object step keeps the linearisation (and the approach rows' active set) valid.
        scale = min(1.0, MAX_FIT_MOVE / max(float(np.linalg.norm(step[-6:-3])), 1e-12),
                    MAX_FIT_TURN / max(float(np.linalg.norm(step[-3:])), 1e-12))
        for f in range(len(postures)):
            postures[f] = np.clip(postures[f] + scale * dqs[f], scene.lower, scene.upper)
        pos = pos + scale * step[-6:-3]
        rot = _rotate(rot, scale * step[-3:])
    fitted = _pose_of(rot, pos)
    scene.move_object(fitted)
    return fitted, frames, postures


def _pose_of(rot: np.ndarray, t: np.ndarray) -> ObjectPose:
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, np.asarray(rot, float).reshape(-1))
    return ObjectPose(tuple(np.asarray(t, float)), tuple(quat))  # type: ignore[arg-type]


def ik_placement_cost(scene: Scene, series: RobotSeries, pose: ObjectPose, every: int = 3,
                      iterations: int = 40) -> float:
    """Mean over every `every`-th frame and label of (IK residual^2 + penetration^2) (m^2), object at `pose`.

    The tracker's IK (approach rows included) on the whole hand, warm-started frame to frame from
    the hand's initial posture; penetration: how far each followed pad's geoms lie inside the
    object (also a pad without a target then: it collides all the same), and, per frame, the
    deepest overlap of two hand links (a finger the IK sends through its neighbour is stopped by
    it: the Shadow hand's index against the middle finger).
    """
    from .tracker import DlsTracker

    scene.move_object(pose)
    tracker = DlsTracker(scene)
    frames = list(range(0, series.frame_count, every))
    postures = []
    for i in frames:
        tracker.solve_ik(scene.targets(series, i), iterations=iterations, normals=scene.target_normals(series, i))
        postures.append(tracker.q_cmd.copy())
    return posture_cost(scene, series, frames, postures)


def posture_cost(scene: Scene, series: RobotSeries, frames: list[int], postures: list[np.ndarray]) -> float:
    """Mean over the frames and followed labels of (residual^2 + pad penetration^2), plus each frame's
    deepest hand-link overlap^2 (m^2), the hand at `postures` and the object where the scene has it."""
    m, d = scene.model, mujoco.MjData(scene.model)
    total, count = 0.0, 0
    for i, q in zip(frames, postures):
        targets = {lab: c for lab, c in scene.targets(series, i).items() if lab in scene.tip_geoms}
        d.qpos[:] = scene.data.qpos
        d.qpos[scene.qpos_index] = q
        mujoco.mj_kinematics(m, d)
        for label, geoms in scene.tip_geoms.items():  # every followed pad, with a target now or not
            res = float(np.sum((d.site_xpos[scene.site[label]] - targets[label]) ** 2)) if label in targets else 0.0
            depth = max([0.0] + [-scene.object_distance(int(g), 0.01, d)[0] for g in geoms[scene.colliding(geoms)]])
            total += res + depth ** 2
            count += label in targets
        mujoco.mj_collision(m, d)
        obj = set(scene.object_geoms.tolist())
        hand = [-c.dist for c in d.contact[:d.ncon] if c.geom1 not in obj and c.geom2 not in obj]
        total += max([0.0] + hand) ** 2 * len(targets)
    return total / max(count, 1)


def reach_fractions(scene: Scene, series: RobotSeries, tolerance: float = REACH_TOLERANCE,
                    samples: int = 20000) -> dict[str, float]:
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
