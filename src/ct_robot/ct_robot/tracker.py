"""Model-based tracker: damped-least-squares IK on the fingertip sites, then joint or tendon servos.

The IK is iterated on the hand's kinematics (a scratch MjData, warm-started from the last
solution) until it converges for the current targets, IK_ITERATIONS_PER_STEP iterations per control
step so that a step stays under 1 ms (a new frame's targets take a few steps). Each iteration
stacks the position Jacobians of the fingertips that have a target and solves dz = J_z^T (J_z J_z^T + lambda^2 I)^-1
(c - x) in the hand's free joint coordinates z (q = N z: N spans the motions that keep every
joint-coupling tendon, a narrow-range fixed tendon such as the Shadow hand's distal J0/J1
coupling, at its length); joints at a limit that the step would push further are frozen. Every
control step then commands the posture q*: the control that puts each position-type servo at rest
at q* (a joint angle, a fixed tendon's length, or the foam hand's tendon contraction), plus a
slowly integrated length offset that works off the servos' steady sag under gravity, springs and
contact, clipped to the control ranges. Fingers without a target hold their posture.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import mujoco
import numpy as np

from .contact import achieved_contacts, patch_iou
from .scene import Scene, actuated_postures
from .series import RobotSeries

DEFAULT_DAMPING = 0.005  # m: lambda; steps through singular postures stay bounded
IK_ITERATIONS_PER_STEP = 1  # IK iterations per control step, until converged (~0.1-0.4 ms each)
IK_TOLERANCE = 2e-4  # m: stop iterating when every fingertip is this close (kinematically)
SAG_GAIN = 0.02  # fraction of the length error added to the offset per control step (~50 steps)
MAX_SAG = 0.3  # rad (or m of tendon): bound of the sag offset
COUPLING_RANGE = 0.005  # m: a limited fixed tendon whose range is narrower than this couples joints
START_ITERATIONS = 300  # IK iterations from the rest posture to the first frame's grasp
RELEASE_EVERY = 8  # IK solves between the ones that start with no joint held at its limit
IK_STALL = 2e-6  # m: an IK iteration that changes the norm of all its rows' errors less than this has stalled
COUPLING_FOLLOW = 5e-5  # m of coupling tendon: a measured slack beyond this is taken into the posture
APPROACH = 0.26  # sin 15 deg: the pad axis must point at least this much into the surface (a . n <= -APPROACH)
APPROACH_WEIGHT = 0.01  # m per unit of a . n: the approach row's weight next to the position rows (m)
# m per m: a pad geom's depth inside the object weighs twice a position error. The simulated object
# lets no pad in, so an IK posture with its pad inside is one the finger cannot take; on the example
# trial (Shadow, 3 refined placements) weights 1 / 2 / 3 left the worst finger at 6.9 / 6.1 / 7.2 mm (docs/robot.md).
PENETRATION_WEIGHT = 2.0
PENETRATION_MARGIN = 0.005  # m: pad geoms farther out than this give no penetration row (not evaluated)


def pad_penetrations(scene: Scene, data: mujoco.MjData, label: str) -> list[tuple[float, np.ndarray, np.ndarray, int]]:
    """(signed distance (m), outward normal, pad point, geom) of each colliding pad geom of `label` inside the object.

    Only geoms with a negative signed distance to the object's collision geoms are listed; the
    outward normal points from the object toward the pad (from mj_geomDistance's fromto: from - to
    is dist times it, both inside and outside), the pad point is the geom's deepest point."""
    geoms = scene.tip_geoms[label]
    out = []
    for g in geoms[scene.colliding(geoms)]:
        dist, fromto = scene.object_distance(int(g), PENETRATION_MARGIN, data)
        if dist >= 0.0:
            continue
        gap = fromto[:3] - fromto[3:]
        if abs(dist) < 1e-7 or not np.linalg.norm(gap) > 0:
            continue  # touching: no direction to push along, and no depth to remove
        out.append((float(dist), gap / dist, fromto[:3].copy(), int(g)))
    return out


def penetration_row(scene: Scene, data: mujoco.MjData, pos: np.ndarray, dist: float, outward: np.ndarray,
                    point: np.ndarray, geom: int) -> tuple[np.ndarray, np.ndarray, float]:
    """(row in the hand's joint velocities, row in the object twist, rhs) that pushes a pad point out to the surface.

    d(dist) = outward . (J_point dq) - outward . (dv + dw x (point - pos)): the pad point moves with
    its body, the surface with the object (a twist about the object origin `pos`)."""
    jac = np.zeros((3, scene.model.nv))
    mujoco.mj_jac(scene.model, data, jac, None, point, int(scene.model.geom_bodyid[geom]))
    row_q = outward @ jac[:, scene.dof_index]
    row_p = -np.concatenate([outward, np.cross(point - pos, outward)])
    return PENETRATION_WEIGHT * row_q, PENETRATION_WEIGHT * row_p, PENETRATION_WEIGHT * -dist


def coupling_rows(scene: Scene) -> np.ndarray:
    """(k, nq) rows c with c . q held constant: the model's joint-coupling fixed tendons."""
    m = scene.model
    rows = []
    col = {int(j): k for k, j in enumerate(scene.joints)}
    for t in range(m.ntendon):
        width = m.tendon_range[t, 1] - m.tendon_range[t, 0]
        if not m.tendon_limited[t] or width >= COUPLING_RANGE:
            continue
        row = np.zeros(len(scene.joints))
        for w in range(m.tendon_adr[t], m.tendon_adr[t] + m.tendon_num[t]):
            if int(m.wrap_type[w]) != int(mujoco.mjtWrap.mjWRAP_JOINT) or int(m.wrap_objid[w]) not in col:
                break
            row[col[int(m.wrap_objid[w])]] = m.wrap_prm[w]
        else:
            rows.append(row)
    return np.array(rows).reshape(-1, len(scene.joints))


def free_basis(scene: Scene) -> np.ndarray:
    """N (nq x r): an orthonormal basis of the joint motions that keep the coupling tendons' lengths."""
    c = coupling_rows(scene)
    n = len(scene.joints)
    held = actuated_postures(scene.model, scene.joints, scene.actuator_matrix)
    if held is not None:
        return held
    if not len(c):
        return np.eye(n)
    _, sv, vt = np.linalg.svd(c)
    rank = int(np.sum(sv > 1e-9 * sv.max()))
    return vt[rank:].T


class DlsTracker:
    """Damped-least-squares fingertip tracker for one scene."""

    def __init__(self, scene: Scene, damping: float = DEFAULT_DAMPING,
                 iterations: int = IK_ITERATIONS_PER_STEP, penetration: bool = True) -> None:
        if not damping > 0 or iterations < 1:
            raise ValueError(f"tracker: damping {damping} must be > 0 and iterations {iterations} >= 1")
        self.scene, self.damping, self.iterations = scene, damping, iterations
        self.penetration = penetration  # pads pushed out of the object (penetration_row)
        self._origin = np.zeros(3)  # the object twist rows are not used here (the object is fixed)
        self.basis = free_basis(scene)
        self.coupling = coupling_rows(scene)
        self._moment_pinv = np.linalg.pinv(scene.actuator_matrix.T)  # least-squares actuator forces of joint torques
        self._held_cache: dict[bytes, np.ndarray | None] = {}
        self._held = np.zeros(len(scene.joints), bool)
        self._solves = 0
        self._jacr = np.zeros((3, scene.model.nv))
        self._coupling_pinv = np.linalg.pinv(self.coupling) if len(self.coupling) else None
        self._scratch = mujoco.MjData(scene.model)
        self._jac = np.zeros((3, scene.model.nv))
        self.reset()

    def reset(self) -> None:
        """Start from the hand's current posture."""
        sc = self.scene
        self.q_cmd = sc.data.qpos[sc.qpos_index].copy()
        self.sag = np.zeros(sc.model.nu)
        self._force, self._force_key = np.zeros(sc.model.nu), None
        self._key: tuple | None = None
        self._converged = False
        self.ik_error = 0.0
        self.ik_residual = np.inf  # norm of every row's error (positions and approach bounds) at the last iterate
        self.settled = False  # the last IK iterate met the tolerance and every approach bound

    def holding_force(self, q: np.ndarray) -> np.ndarray:
        """Actuator forces (nu,) that hold posture q at rest: they balance the joint springs and gravity.

        Feed-forward for the servos: a tendon of the compliant foam hand must pull against its
        joints' springs to hold a bent finger (at zero force it would be straight), and a position
        servo must carry its links' weight. Least squares R^T F = K (q - q_ref) + gravity torques
        (R: actuator moment arms), then each force clipped to its actuator's force range.
        """
        sc = self.scene
        m, d = sc.model, self._scratch
        d.qpos[:] = sc.data.qpos
        d.qpos[sc.qpos_index] = q
        d.qvel[:] = 0.0
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        mujoco.mj_comVel(m, d)
        bias = np.zeros(m.nv)
        mujoco.mj_rne(m, d, 0, bias)
        springs = m.jnt_stiffness[sc.joints] * (q - m.qpos_spring[sc.qpos_index])
        torque = springs + bias[sc.dof_index]
        force = self._moment_pinv @ torque
        limited = m.actuator_forcelimited.astype(bool)
        lo = np.where(limited, m.actuator_forcerange[:, 0], -np.inf)
        hi = np.where(limited, m.actuator_forcerange[:, 1], np.inf)
        return np.clip(force, lo, hi)

    def _approach_row(self, label: str, normal: np.ndarray) -> tuple[np.ndarray, float] | None:
        """The IK row that turns the pad axis a toward -n while a . n > -APPROACH, else None.

        Position alone leaves the finger free to reach the target from inside the object (the pad
        capsule then lies in it and the fixed object stops the finger short of its target); a pad
        axis pointing into the surface keeps the capsule outside a convex surface. d(a . n) =
        (a x n) . omega, omega = J_rot dq.
        """
        sc = self.scene
        sid = sc.site[label]
        a = self._scratch.site_xmat[sid].reshape(3, 3) @ sc.pad_axis[label]
        dot = float(a @ normal)
        if dot <= -APPROACH:
            return None
        mujoco.mj_jacSite(sc.model, self._scratch, None, self._jacr, sid)
        axn = np.array([a[1] * normal[2] - a[2] * normal[1], a[2] * normal[0] - a[0] * normal[2],
                        a[0] * normal[1] - a[1] * normal[0]])  # a x n (np.cross costs ~10x more)
        row = axn @ self._jacr[:, sc.dof_index]
        return APPROACH_WEIGHT * row, APPROACH_WEIGHT * (-APPROACH - dot)

    def _solve(self, jac: np.ndarray, err: np.ndarray, q: np.ndarray) -> np.ndarray:
        sc = self.scene
        lam2 = self.damping ** 2 * np.eye(len(err))
        basis = self.basis
        dq = np.zeros(len(q))
        # Joints held at a limit by the last solve start held (one solve instead of two, mostly);
        # every RELEASE_EVERY-th solve starts free, so that a joint the solution pulls back off its
        # limit is let go.
        at_limit = (q <= sc.lower + 1e-6) | (q >= sc.upper - 1e-6)
        self._solves += 1
        held = self._held & at_limit & (self._solves % RELEASE_EVERY != 0)
        if held.any():
            basis = self._held_basis(held)
            if basis is None:
                held, basis = np.zeros(len(q), bool), self.basis
        for _ in range(3):
            jz = jac @ basis
            dq = basis @ (jz.T @ np.linalg.solve(jz @ jz.T + lam2, err))
            stuck = ~held & (((q <= sc.lower + 1e-6) & (dq < 0)) | ((q >= sc.upper - 1e-6) & (dq > 0)))
            if not stuck.any():
                break
            held |= stuck
            basis = self._held_basis(held)
            if basis is None:
                return np.zeros(len(q))
        self._held = held
        return dq

    def _held_basis(self, held: np.ndarray) -> np.ndarray | None:
        """The basis combinations that leave the `held` joints where they are (None: no motion left).

        Zeroing their rows instead would break the coupling tendons the basis keeps, and the
        simulated hand cannot follow a posture that violates them. Cached per set of held joints."""
        key = held.tobytes()
        if key not in self._held_cache:
            _, sv, vt = np.linalg.svd(self.basis[held])
            rank = int(np.sum(sv > 1e-9))
            self._held_cache[key] = None if rank >= self.basis.shape[1] else self.basis @ vt[rank:].T
        return self._held_cache[key]

    def solve_ik(self, targets: dict[str, np.ndarray], iterations: int | None = None,
                 normals: dict[str, np.ndarray] | None = None) -> float:
        """Iterate the DLS IK from the last posture; the largest remaining fingertip error (m).

        With `normals` (world outward surface normal per target) each pad also approaches its target
        from outside the surface (_approach_row)."""
        sc = self.scene
        m, d = sc.model, self._scratch
        labels = [lab for lab in targets if lab in sc.tip_geoms]  # followed labels only (Scene follow)
        q = self.q_cmd.copy()
        worst, self.settled = 0.0, True
        for _ in range(self.iterations if iterations is None else iterations):
            d.qpos[:] = sc.data.qpos
            d.qpos[sc.qpos_index] = q
            mujoco.mj_kinematics(m, d)
            mujoco.mj_comPos(m, d)
            rows, errs = [], []
            for label in labels:
                sid = sc.site[label]
                mujoco.mj_jacSite(m, d, self._jac, None, sid)
                rows.append(self._jac[:, sc.dof_index].copy())
                errs.append(np.asarray(targets[label]) - d.site_xpos[sid])
            if not rows:
                break
            err = np.concatenate(errs)
            worst = float(np.max(np.linalg.norm(err.reshape(-1, 3), axis=1)))
            extra = [r for r in (self._approach_row(lab, normals[lab]) for lab in labels if lab in normals)
                     if r is not None] if normals else []
            if self.penetration:
                # A pad inside the object is where the simulated object stops the finger short of
                # its target: every followed pad (a target now or not: it collides all the same)
                # is pushed out to the surface, weighed like a position error.
                for lab in sc.tip_geoms:
                    for hit in pad_penetrations(sc, d, lab):
                        row, _, rhs = penetration_row(sc, d, self._origin, *hit)
                        extra.append((row, rhs))
            self.settled = worst < IK_TOLERANCE and not extra
            if self.settled:
                break
            jac = np.vstack(rows + [r for r, _ in extra])
            err = np.concatenate([err, [e for _, e in extra]])
            self.ik_residual = float(np.linalg.norm(err))
            q = np.clip(q + self._solve(jac, err, q), sc.lower, sc.upper)
        self.q_cmd = q
        return worst

    def step(self, targets: dict[str, np.ndarray], normals: dict[str, np.ndarray] | None = None) -> np.ndarray:
        """One control step: the actuator commands (also written to data.ctrl) for these targets (and normals)."""
        sc = self.scene
        key = tuple(sorted((lab, tuple(np.round(p, 9))) for lab, p in targets.items()))
        if key != self._key:
            self._key, self._converged, self.ik_residual = key, False, np.inf
        if self._coupling_pinv is not None:
            # A coupling tendon has slack (the Shadow hand's J0/J1: +-1 mm, about +-0.14 rad of J0)
            # that no servo drives: the split the simulation settles at is taken as it is, and
            # the IK moves the driven joints to put the fingertip on target from there.
            slack = self.coupling @ (sc.data.qpos[sc.qpos_index] - self.q_cmd)
            if np.max(np.abs(slack)) > COUPLING_FOLLOW:
                self.q_cmd = np.clip(self.q_cmd + self._coupling_pinv @ slack, sc.lower, sc.upper)
                self._converged = False
        if not self._converged:
            before = self.ik_residual
            self.ik_error = self.solve_ik(targets, normals=normals)
            # Converged, or stalled: targets the hand cannot meet together (a pad whose position and
            # approach bound conflict) would otherwise cost an IK iteration every step for nothing.
            self._converged = self.settled or abs(before - self.ik_residual) < IK_STALL
        q = sc.data.qpos[sc.qpos_index]
        want = sc.actuator_matrix @ self.q_cmd
        self.sag = np.clip(self.sag + SAG_GAIN * (want - sc.actuator_matrix @ q), -MAX_SAG, MAX_SAG)
        if self._force_key is not self.q_cmd:
            self._force, self._force_key = self.holding_force(self.q_cmd), self.q_cmd
        ctrl = sc.hold_ctrl_lengths(want + sc.actuator_offset + self.sag, self._force)
        sc.data.ctrl[:] = ctrl
        return ctrl


@dataclass
class FrameRecord:
    """What happened at one series frame: per label distance, achieved contact, and the reward."""

    index: int
    time: float
    distance: dict[str, float]  # fingertip-to-target (m), labels with a target
    reward: float  # -sum_i ||x_i - c_i||^2 (m^2)
    iou: dict[str, float]  # achieved contact vs served patch, labels with a served patch
    centroid_distance: dict[str, float]  # achieved contact centroid to served centroid (m)
    qpos: np.ndarray = field(repr=False, default_factory=lambda: np.zeros(0))
    tips: dict[str, np.ndarray] = field(repr=False, default_factory=dict)
    targets: dict[str, np.ndarray] = field(repr=False, default_factory=dict)


@dataclass
class TrackResult:
    """A whole tracking run."""

    hand: str
    series_id: str
    frames: list[FrameRecord]
    step_seconds: np.ndarray  # CPU time of each controller step (DLS + commands)
    sim_seconds: float  # wall time of the whole run (simulation included)
    frame_period: float
    late_frames: int = 0  # frames whose control + simulation took longer than the frame period
    late_frames_cpu: int = 0  # frames whose control + simulation took more CPU time than the frame period
    not_followed: tuple[str, ...] = ()  # labels with targets that the placement found out of reach (they hold)

    @property
    def labels(self) -> list[str]:
        """Labels that had a target at some frame."""
        seen: dict[str, None] = {}
        for f in self.frames:
            seen.update(dict.fromkeys(f.distance))
        return list(seen)

    def mean_distance(self) -> dict[str, float]:
        """Mean fingertip-to-target distance (m) per label over the frames it has a target."""
        return {lab: float(np.mean([f.distance[lab] for f in self.frames if lab in f.distance]))
                for lab in self.labels}

    def mean_iou(self) -> dict[str, float]:
        """Mean achieved-contact IoU per label over frames with a served patch."""
        labs = {lab for f in self.frames for lab in f.iou}
        return {lab: float(np.mean([f.iou[lab] for f in self.frames if lab in f.iou])) for lab in sorted(labs)}

    def mean_centroid_distance(self) -> dict[str, float]:
        """Mean achieved-to-served centroid distance (m) per label over frames where it touched."""
        labs = {lab for f in self.frames for lab in f.centroid_distance}
        return {lab: float(np.mean([f.centroid_distance[lab] for f in self.frames if lab in f.centroid_distance]))
                for lab in sorted(labs)}

    def total_reward(self) -> float:
        """Sum of the per-frame rewards (the episode reward)."""
        return float(sum(f.reward for f in self.frames))

    def frames_lost(self) -> int:
        """Frames whose control + simulation took longer than the series' frame period (would be dropped live)."""
        return int(self.late_frames)


def reward(tips: dict[str, np.ndarray], targets: dict[str, np.ndarray]) -> float:
    """The paper's reward r_t = -sum_i ||x_t,i - c_t,i||^2 over labels with a target."""
    return -float(sum(np.sum((tips[lab] - c) ** 2) for lab, c in targets.items() if lab in tips))


def record_frame(scene: Scene, series: RobotSeries, i: int, targets: dict[str, np.ndarray]) -> FrameRecord:
    """Distances, reward and achieved contact of the scene's current state at frame i."""
    tips = scene.fingertips()
    dist = {lab: float(np.linalg.norm(tips[lab] - c)) for lab, c in targets.items()}
    touched = achieved_contacts(scene)
    iou, cdist = {}, {}
    for j, label in enumerate(series.labels):
        if label not in scene.site or not series.present[i, j]:
            continue
        served = series.vertices[i][j]
        got = touched.get(label)
        iou[label] = patch_iou(served, got.vertices if got else np.zeros(0, np.int64))
        if got is not None:
            cdist[label] = float(np.linalg.norm(got.centroid - series.centroid[i, j]))
    return FrameRecord(index=i, time=float(series.times[i]), distance=dist, reward=reward(tips, targets),
                       iou=iou, centroid_distance=cdist, qpos=scene.data.qpos.copy(), tips=tips, targets=targets)


def control_substeps(scene: Scene, frame_period: float, control_period: float) -> tuple[int, int]:
    """(control steps per frame, physics steps per control step) for a frame period and a control period."""
    per_ctrl = max(1, int(round(control_period / scene.dt)))
    per_frame = max(1, int(round(frame_period / (per_ctrl * scene.dt))))
    return per_frame, per_ctrl


def start_in_grasp(scene: Scene, series: RobotSeries, tracker: DlsTracker, iterations: int = START_ITERATIONS) -> None:
    """Put the hand at the IK posture of the series' first frame (the tracker then starts from there).

    The tracker follows targets on the surface, it does not plan a way to them: from the rest
    posture a fingertip moving straight at its first target meets the object on the wrong face
    and is held there (on the example trial the Shadow hand stayed 36-58 mm off). How the hand
    gets into the first grasp around the object is reach planning, outside this tracker.
    """
    scene.reset()
    tracker.reset()
    if scene.grasp is not None:  # the placement's own posture for the first frame (reach.fit_object_pose)
        tracker.q_cmd = scene.grasp.copy()
    tracker.solve_ik(scene.targets(series, 0), iterations=iterations, normals=scene.target_normals(series, 0))
    scene.reset(tracker.q_cmd)
    tracker.reset()


def track(scene: Scene, series: RobotSeries, tracker: DlsTracker | None = None,
          control_period: float = 0.002, settle: float = 0.5) -> TrackResult:
    """Follow the series frame by frame from the first frame's grasp (start_in_grasp, then `settle` s
    holding the first targets); every frame recorded."""
    tracker = tracker or DlsTracker(scene)
    m, d = scene.model, scene.data
    start_in_grasp(scene, series, tracker)
    period = 1.0 / series.frame_rate if series.frame_rate > 0 else 0.1
    per_frame, per_ctrl = control_substeps(scene, period, control_period)
    steps: list[float] = []
    first, first_n = scene.targets(series, 0), scene.target_normals(series, 0)
    for _ in range(int(round(settle / (per_ctrl * scene.dt)))):
        tracker.step(first, first_n)
        mujoco.mj_step(m, d, nstep=per_ctrl)
    frames, late, late_cpu = [], 0, 0
    t_run = time.perf_counter()
    for i in range(series.frame_count):
        t_frame, c_frame = time.perf_counter(), time.process_time()
        targets, normals = scene.targets(series, i), scene.target_normals(series, i)
        for _ in range(per_frame):
            t0 = time.process_time()
            tracker.step(targets, normals)
            steps.append(time.process_time() - t0)
            mujoco.mj_step(m, d, nstep=per_ctrl)
        if time.perf_counter() - t_frame > period:
            late += 1
        if time.process_time() - c_frame > period:
            late_cpu += 1
        frames.append(record_frame(scene, series, i, targets))
    return TrackResult(hand=scene.hand.name, series_id=series.series_id, frames=frames,
                       step_seconds=np.array(steps), sim_seconds=time.perf_counter() - t_run, frame_period=period,
                       late_frames=late, late_frames_cpu=late_cpu,
                       not_followed=tuple(lab for lab in series.labels
                                          if lab in scene.site and lab not in scene.tip_geoms))
