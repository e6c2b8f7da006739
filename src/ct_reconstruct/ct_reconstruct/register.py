"""Register each view's object points to the CAD mesh (paper IV.B, ICP step).

Point-to-plane ICP (Open3D) of the segmented cloud (camera frame) onto points sampled on the mesh
faces the view can see (object frame). The initial guess is the rig's prior: the object's placement
rotation, the measured turntable angle about the table normal, and the camera's orientation to the
table (corrected with the measured table normal); the translation matches the cloud centroid to the
centroid of the visible mesh surface. ICP runs coarse to fine over shrinking correspondence
distances. The result is the view's camera extrinsic, camera_from_object.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import open3d as o3d

from ct_mesh.mesh import ObjectMesh
from ct_mesh.render import PinholeCamera, raycast

from .segment import Intrinsics, ReconstructionError, SegmentedView

_reg = o3d.pipelines.registration


def rot_z(angle: float) -> np.ndarray:
    """Rotation about z by `angle` radians (counter-clockwise seen from +z)."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Smallest rotation taking unit vector a onto unit vector b."""
    a = a / np.linalg.norm(a)
    b = b / np.linalg.norm(b)
    v = np.cross(a, b)
    c = float(a @ b)
    if np.linalg.norm(v) < 1e-12:
        if c > 0:
            return np.eye(3)
        axis = np.cross(a, [1.0, 0, 0] if abs(a[0]) < 0.9 else [0, 1.0, 0])
        axis /= np.linalg.norm(axis)
        return 2 * np.outer(axis, axis) - np.eye(3)
    vx = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + vx + vx @ vx * (1.0 / (1.0 + c))


def invert(T: np.ndarray) -> np.ndarray:
    """Inverse of a rigid 4x4 transform."""
    R, t = T[:3, :3], T[:3, 3]
    out = np.eye(4)
    out[:3, :3] = R.T
    out[:3, 3] = -R.T @ t
    return out


def pose_error(T_est: np.ndarray, T_true: np.ndarray, points: np.ndarray | None = None) -> tuple[float, float]:
    """(translation error metres, rotation error radians) between two camera_from_object poses.

    With `points` (object frame), the translation error is the RMS displacement of those points,
    which does not depend on where the object frame's origin is.
    """
    dR = T_est[:3, :3] @ T_true[:3, :3].T
    ang = float(np.arccos(np.clip((np.trace(dR) - 1) / 2, -1.0, 1.0)))
    if points is None:
        return float(np.linalg.norm(T_est[:3, 3] - T_true[:3, 3])), ang
    a = points @ T_est[:3, :3].T + T_est[:3, 3]
    b = points @ T_true[:3, :3].T + T_true[:3, 3]
    return float(np.sqrt(np.mean(np.sum((a - b) ** 2, axis=1)))), ang


@dataclass
class RigPrior:
    """What the rig tells about a view before registration (world: turntable axis = z, table z=0)."""

    placement_rotation: np.ndarray              # (3,3) turntable_from_object at angle 0
    world_from_camera: np.ndarray | None = None  # (4,4) camera pose; None: azimuth searched
    turntable_height: float | None = None       # disk top above the table, metres
    angle_sign: float = 1.0                     # +1 if a positive angle turns the disk counter-clockwise about +z

    def camera_from_world_rotation(self, table_normal: np.ndarray | None) -> np.ndarray:
        """Camera orientation to the world, with its z axis tilted onto the measured table normal."""
        if self.world_from_camera is None:
            base = np.eye(3)
            if table_normal is None:
                return base
            # any camera-from-world with world z = table normal; azimuth is searched by the caller
            return rotation_between(np.array([0, 0, 1.0]), table_normal)
        R_cw = self.world_from_camera[:3, :3].T
        if table_normal is None:
            return R_cw
        return rotation_between(R_cw[:, 2], table_normal) @ R_cw

    def initial_rotation(self, angle: float, table_normal: np.ndarray | None, yaw: float = 0.0) -> np.ndarray:
        """camera_from_object rotation for a view at turntable `angle` radians (plus a yaw offset)."""
        return (self.camera_from_world_rotation(table_normal) @ rot_z(yaw + self.angle_sign * angle)
                @ self.placement_rotation)


@dataclass
class RegisterOptions:
    """ICP parameters; distances in metres."""

    distances: tuple[float, ...] = (0.012, 0.005, 0.0025)  # coarse to fine correspondence distances
    iterations: int = 30                       # per stage
    min_fitness: float = 0.5                   # below: did not converge (fraction of cloud points matched)
    max_rmse: float = 0.004                    # above: did not converge
    # points sampled on the visible faces (the ICP target; point-to-plane needs the planes, not density:
    # 8000 gave the same poses as 20000 within 0.01 mm on the 720p box, at half the registration CPU)
    mesh_samples: int = 8000
    visibility_scale: float = 0.25             # resolution of the visibility raycast (fraction of the image)
    yaw_candidates: int = 12                   # azimuth starts tried when the camera pose is not known
    # a rotation counts as unobservable when the surface's sensitivity to it is below this fraction of
    # its lever arm (surfaces of revolution: lemon, flashlight, upright or lying); it is then kept
    # from the initial guess (the recorded turntable angle and the placement)
    twist_observability: float = 0.08
    seed: int = 0
    # The object is not exactly its CAD: fit a scale per object axis ("per_axis"), one ("uniform") or
    # none ("none") jointly over all views on the turntable (fit_shape); the fitted scale is used for
    # colouring when it differs from 1 by more than `apply_scale_above`.
    estimate_scale: str = "per_axis"
    apply_scale_above: float = 0.0025
    # Points that are not the object's surface: after ICP, a point farther than `trim_distance` from the
    # CAD's visible samples or whose normal is more than `trim_normal_deg` off its match (a clamp or holder
    # touching the object, a flying pixel, a neighbour merged by DBSCAN) is left out and the finest ICP
    # stage re-run, `trim_rounds` times (0 = off). A second round bought nothing measurable (box 640x360
    # with a clamp: IoU 0.969 with two, 0.950 with one, within the spread between runs) for one more
    # finest ICP stage per view.
    trim_distance: float = 0.003
    trim_normal_deg: float = 45.0
    trim_rounds: int = 1


@dataclass
class ViewRegistration:
    """One view's registration: the camera extrinsic camera_from_object and its quality."""

    view_index: int
    camera_from_object: np.ndarray   # (4,4)
    fitness: float                   # fraction of object points with a mesh match at the finest distance
    inlier_rmse: float               # metres
    converged: bool
    initial_camera_from_object: np.ndarray
    visible_faces: int = 0
    stages: list[tuple[float, float, float]] = field(default_factory=list)  # (distance, fitness, rmse)
    twist_locked: bool = False       # a rotation ICP could not see was kept from the initial guess
    locked_axes: list[np.ndarray] = field(default_factory=list)  # those rotation axes (object frame)
    trimmed: int = 0                 # object-cloud points left out as not the object's surface (trim_*)


def scaled_camera(intr: Intrinsics, object_from_camera: np.ndarray, scale: float) -> PinholeCamera:
    """A ct_mesh PinholeCamera for the intrinsics at `scale` x the resolution, posed at object_from_camera."""
    w = max(8, int(round(intr.width * scale)))
    h = max(8, int(round(intr.height * scale)))
    sx, sy = w / intr.width, h / intr.height
    return PinholeCamera(width=w, height=h, fx=intr.fx * sx, fy=intr.fy * sy,
                         cx=(intr.cx + 0.5) * sx - 0.5, cy=(intr.cy + 0.5) * sy - 0.5,
                         world_from_camera=object_from_camera)


def visible_faces(mesh: ObjectMesh, intr: Intrinsics, camera_from_object: np.ndarray, scale: float) -> np.ndarray:
    """Indices of faces seen by a camera at camera_from_object (raycast at `scale` resolution)."""
    res = raycast(mesh, scaled_camera(intr, invert(camera_from_object), scale))
    return np.unique(np.asarray(res.triangle_ids)[np.asarray(res.hit)]).astype(np.int64)


def sample_faces(mesh: ObjectMesh, faces: np.ndarray, count: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Area-weighted random points on the given faces and their face normals (object frame)."""
    rng = np.random.default_rng(seed)
    areas = mesh.face_areas[faces]
    pick = faces[rng.choice(len(faces), size=count, p=areas / areas.sum())]
    r1, r2 = rng.random(count), rng.random(count)
    s = np.sqrt(r1)
    w0, w1, w2 = 1 - s, s * (1 - r2), s * r2
    tri = mesh.vertices[mesh.faces[pick]]
    pts = tri[:, 0] * w0[:, None] + tri[:, 1] * w1[:, None] + tri[:, 2] * w2[:, None]
    return pts, mesh.face_normals[pick]


def _initial_pose(mesh: ObjectMesh, view: SegmentedView, intr: Intrinsics, R: np.ndarray,
                  opts: RegisterOptions) -> tuple[np.ndarray, np.ndarray]:
    """Initial camera_from_object with rotation R: visible-surface centroid onto the cloud centroid."""
    c = view.centroid
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = c - R @ mesh.vertices.mean(axis=0)
    faces = np.arange(len(mesh.faces))
    for _ in range(2):  # visibility depends on the translation: refine twice
        faces = visible_faces(mesh, intr, T, opts.visibility_scale)
        if len(faces) == 0:
            break
        fc = mesh.vertices[mesh.faces[faces]].mean(axis=1)
        w = mesh.face_areas[faces]
        T[:3, 3] = c - R @ (fc * w[:, None]).sum(axis=0) / w.sum()
    return T, faces


def _icp(mesh: ObjectMesh, view: SegmentedView, T0: np.ndarray, pts: np.ndarray, nrm: np.ndarray,
         opts: RegisterOptions, keep: np.ndarray | None = None,
         distances: tuple[float, ...] | None = None) -> tuple[np.ndarray, list[tuple[float, float, float]]]:
    target = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    target.normals = o3d.utility.Vector3dVector(nrm)
    cloud = np.asarray(view.object_cloud.points)
    source = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(cloud if keep is None else cloud[keep]))
    T = invert(T0)  # ICP moves the source (camera frame) onto the target (object frame)
    stages = []
    for dist in opts.distances if distances is None else distances:
        est = _reg.TransformationEstimationPointToPlane(_reg.TukeyLoss(k=dist))
        res = _reg.registration_icp(source, target, dist, T, est,
                                    _reg.ICPConvergenceCriteria(max_iteration=opts.iterations))
        T = np.asarray(res.transformation)
        stages.append((dist, float(res.fitness), float(res.inlier_rmse)))
    return invert(T), stages


def _trimmed_icp(mesh: ObjectMesh, view: SegmentedView, T: np.ndarray, pts: np.ndarray, nrm: np.ndarray,
                 opts: RegisterOptions, stages: list[tuple[float, float, float]]) -> tuple[np.ndarray, int]:
    """The finest ICP stage again without the points that are not the object's surface; (T, points left out).

    Appends its stages; the last is the whole cloud's fitness and RMSE, as without trimming.
    """
    trimmed = 0
    for _round in range(opts.trim_rounds):
        keep = _surface_points(view, T, pts, nrm, opts)
        trimmed = int((~keep).sum())
        if trimmed == 0 or keep.sum() < 0.5 * len(keep):  # nothing to drop, or the pose is too far off
            break
        T, more = _icp(mesh, view, T, pts, nrm, opts, keep=keep, distances=opts.distances[-1:])
        stages += more
    if trimmed:
        stages.append((opts.distances[-1], *_evaluate(view, T, pts, nrm, opts.distances[-1])))
    return T, trimmed


def _surface_points(view: SegmentedView, T: np.ndarray, pts: np.ndarray, nrm: np.ndarray,
                    opts: RegisterOptions) -> np.ndarray:
    """(N,) bool: the object-cloud points that lie on the CAD's visible surface at camera_from_object T.

    Within `trim_distance` of a surface sample, and the cloud's own normal (PCA of 16 neighbours) within
    `trim_normal_deg` of that sample's face normal: a clamp's face ending at the object's face is near
    it in distance but not in direction.
    """
    from scipy.spatial import cKDTree

    cloud = np.asarray(view.object_cloud.points)
    obj = cloud @ invert(T)[:3, :3].T + invert(T)[:3, 3]
    dist, idx = cKDTree(pts).query(obj, k=1)
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(obj))
    pc.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(16))
    cos = np.abs(np.sum(np.asarray(pc.normals) * nrm[idx], axis=1))  # PCA normals have no sign
    return (dist <= opts.trim_distance) & (cos >= np.cos(np.radians(opts.trim_normal_deg)))


def weak_rotation_axes(pts: np.ndarray, nrm: np.ndarray, centre: np.ndarray,
                       threshold: float) -> list[tuple[np.ndarray, float]]:
    """Rotation axes (object frame, through `centre`) the surface does not constrain, with their score.

    Point-to-plane ICP's information about a rotation about axis a, once translation has taken up
    what it can (Schur complement), is a^T S a; the score sqrt(a^T S a / N) / lever arm is 0 for a
    surface of revolution about a and about 0.3-0.6 for a box. Axes scoring below `threshold`.
    """
    q = pts - centre
    lever = float(np.sqrt(np.mean(np.sum(q ** 2, axis=1))))
    if lever <= 0:
        return []
    jr = np.cross(q, nrm) / lever          # rotation columns, scaled to be unitless like the normals
    jt = nrm
    hrr, hrt, htt = jr.T @ jr, jr.T @ jt, jt.T @ jt
    schur = hrr - hrt @ np.linalg.pinv(htt) @ hrt.T
    w, v = np.linalg.eigh(schur / len(pts))
    return [(v[:, k], float(np.sqrt(max(w[k], 0.0)))) for k in range(3) if np.sqrt(max(w[k], 0.0)) < threshold]


def remove_twist(T: np.ndarray, T0: np.ndarray, axis_cam: np.ndarray, centre_obj: np.ndarray) -> np.ndarray:
    """T with its rotation about `axis_cam` (through the object's centre) reset to T0's; the rest kept."""
    from scipy.spatial.transform import Rotation

    a = axis_cam / np.linalg.norm(axis_cam)
    q = Rotation.from_matrix(T[:3, :3] @ T0[:3, :3].T).as_quat()  # x, y, z, w
    proj = (q[:3] @ a) * a
    twist = np.array([*proj, q[3]])
    if np.linalg.norm(twist) < 1e-12:
        return T
    R_twist = Rotation.from_quat(twist / np.linalg.norm(twist)).as_matrix()
    R_new = (T[:3, :3] @ T0[:3, :3].T) @ R_twist.T @ T0[:3, :3]
    out = np.eye(4)
    out[:3, :3] = R_new
    c_cam = T[:3, :3] @ centre_obj + T[:3, 3]
    out[:3, 3] = c_cam - R_new @ centre_obj
    return out


def _evaluate(view: SegmentedView, T: np.ndarray, pts: np.ndarray, nrm: np.ndarray, dist: float) -> tuple[float, float]:
    target = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    target.normals = o3d.utility.Vector3dVector(nrm)
    source = o3d.geometry.PointCloud(view.object_cloud.points)
    ev = _reg.evaluate_registration(source, target, dist, invert(T))
    return float(ev.fitness), float(ev.inlier_rmse)


def register_view(mesh: ObjectMesh, view: SegmentedView, intr: Intrinsics, angle: float, prior: RigPrior,
                  opts: RegisterOptions | None = None, yaw: float | None = None) -> ViewRegistration:
    """Point-to-plane ICP of one segmented view onto the mesh; `angle` is the turntable angle (radians)."""
    opts = opts or RegisterOptions()
    n = view.table.normal
    yaws = [0.0] if yaw is not None or prior.world_from_camera is not None else \
        list(np.arange(opts.yaw_candidates) * 2 * np.pi / opts.yaw_candidates)
    best: ViewRegistration | None = None
    for y in yaws:
        R = prior.initial_rotation(angle, n, yaw=(yaw or 0.0) + y)
        T0, faces = _initial_pose(mesh, view, intr, R, opts)
        if len(faces) == 0:
            continue
        # visibility again from the refined pose would change little; the initial one is the paper's
        pts, nrm = sample_faces(mesh, faces, opts.mesh_samples, opts.seed)
        T, stages = _icp(mesh, view, T0, pts, nrm, opts)
        T, trimmed = _trimmed_icp(mesh, view, T, pts, nrm, opts, stages)
        centre = mesh.vertices.mean(axis=0)
        weak = weak_rotation_axes(pts, nrm, centre, opts.twist_observability)
        for axis_obj, _ in weak:  # keep what the surface cannot tell from the initial guess
            T = remove_twist(T, T0, T[:3, :3] @ axis_obj, centre)
        if weak:
            fit, rmse = _evaluate(view, T, pts, nrm, opts.distances[-1])
            stages.append((opts.distances[-1], fit, rmse))
        locked = bool(weak)
        fit, rmse = stages[-1][1], stages[-1][2]
        reg = ViewRegistration(view_index=view.view_index, camera_from_object=T, fitness=fit, inlier_rmse=rmse,
                               converged=bool(fit >= opts.min_fitness and rmse <= opts.max_rmse),
                               initial_camera_from_object=T0, visible_faces=len(faces), stages=stages,
                               twist_locked=locked, locked_axes=[a for a, _ in weak], trimmed=trimmed)
        if best is None or (reg.fitness, -reg.inlier_rmse) > (best.fitness, -best.inlier_rmse):
            best = reg
    if best is None:
        raise ReconstructionError(f"view {view.view_index}: the mesh is not visible from the initial camera pose")
    return best


def check_mesh_size(mesh: ObjectMesh, views: list[SegmentedView], prior: RigPrior, tolerance: float = 0.25) -> None:
    """Raise if the object's height above the disk differs from the mesh's standing height by > tolerance."""
    up = (prior.placement_rotation @ mesh.vertices.T)[2]
    mesh_h = float(up.max() - up.min())
    seen = []
    for v in views:
        h = v.table.height(np.asarray(v.object_cloud.points))
        seen.append(float(np.percentile(h, 99.5)) - (v.disk_height or 0.0))
    obj_h = float(np.median(seen))
    if mesh_h <= 0 or abs(obj_h - mesh_h) > tolerance * mesh_h:
        ratio = mesh_h / obj_h if obj_h > 0 else 0.0
        hint = ""
        for scale, unit in ((1000.0, "millimetres"), (100.0, "centimetres"), (39.37, "inches")):
            if abs(ratio / scale - 1) < tolerance:
                hint = f"; is the mesh in {unit}? it must be in metres"
        raise ReconstructionError(
            f"the mesh does not match the scanned object: the object stands {obj_h * 1000:.0f} mm tall "
            f"on the turntable, the mesh {mesh_h * 1000:.0f} mm (placed as the rig says){hint}")


# ---------------------------------------------------------------------------------------------
# The object is not its CAD: a joint fit of every view on the turntable, with a per-axis scale
# ---------------------------------------------------------------------------------------------

@dataclass
class ShapeFit:
    """The turntable-constrained fit of all views to the CAD scaled per axis (object frame)."""

    scale: np.ndarray                 # (3,) true object / CAD, per object axis, about `centre`
    centre: np.ndarray                # (3,) CAD bounding-box centre (object frame)
    camera_from_object: list[np.ndarray]  # per view, C Rz(angle) P: one rigid object on the turntable
    residuals_before: np.ndarray      # signed point-to-CAD distances (m) at the per-view ICP poses
    residuals_after: np.ndarray       # the same against the scaled CAD at the fitted poses
    iterations: int

    @property
    def mismatch(self) -> float:
        """Largest relative per-axis difference between the object and its CAD (0.01 = 1 %)."""
        return float(np.max(np.abs(self.scale - 1.0)))

    def scaled(self, mesh: ObjectMesh) -> ObjectMesh:
        """The CAD mesh scaled to the object (same vertices and faces, so labels carry over)."""
        return ObjectMesh(self.centre + (mesh.vertices - self.centre) * self.scale, mesh.faces, mesh.uri)


def _exp_so3(w: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return Rotation.from_rotvec(w).as_matrix()


def residual_stats(r: np.ndarray) -> dict[str, float]:
    """Signed residual distribution in mm (what the quality report prints)."""
    if len(r) == 0:
        return {}
    q = np.percentile(r, [5, 50, 95]) * 1000
    return {"p05_mm": float(q[0]), "median_mm": float(q[1]), "p95_mm": float(q[2]),
            "rms_mm": float(np.sqrt(np.mean(r ** 2)) * 1000), "points": int(len(r))}


def _true_distance(z: np.ndarray, p: np.ndarray, n: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Point-to-plane distance in the scaled object's metres of CAD-frame point z from CAD point p, normal n."""
    return np.einsum("ij,ij->i", z - p, n) / np.linalg.norm(n / s, axis=1)


def fit_shape(mesh: ObjectMesh, clouds: list[np.ndarray], angles: list[float], poses: list[np.ndarray],
              prior: RigPrior, per_axis: bool = True, supports: list[tuple[np.ndarray, float, float]] | None = None,
              points_per_view: int = 2500, iterations: int = 15, inlier_distance: float = 0.004,
              seed: int = 0) -> ShapeFit:
    """Fit one rigid object on the turntable, seen by one camera, to the CAD scaled per axis.

    Each view's pose is camera_from_object = C Rz(angle_sign * angle) P (C: camera_from_turntable,
    P: turntable_from_object), so opposite faces seen in different views fix the object's size;
    a single view cannot (its translation absorbs a scale). Gauss-Newton on point-to-plane residuals
    of every view's cloud (camera frame, metres) against the CAD, each point's correspondence re-found
    on its own pixel ray (`along_rays` below).
    `supports` (per view: table normal, offset in the camera frame, disk height) add that the object
    rests on the turntable: its lowest point is on the disk (the bottom is never seen, so without it
    the height is a scale-translation ambiguity).
    """
    import open3d as o3d

    if len(clouds) < 3:
        raise ReconstructionError(f"a shape fit needs at least 3 registered views, got {len(clouds)}")
    rng = np.random.default_rng(seed)
    pts = [c[rng.choice(len(c), min(points_per_view, len(c)), replace=False)] for c in clouds]
    # Normals of the observed surface (camera frame, toward the camera): a point whose closest CAD
    # point lies on a face it does not resemble (noise just inside a convex edge snaps to the
    # neighbouring face) would pull that face inward and bias the scale low (-0.5 % on the box).
    obs_normals = []
    for p in pts:
        pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p))
        pc.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=0.006, max_nn=16))
        pc.orient_normals_towards_camera_location(np.zeros(3))
        obs_normals.append(np.asarray(pc.normals))
    th = np.asarray(angles, dtype=np.float64) * prior.angle_sign
    centre = (mesh.vertices.min(axis=0) + mesh.vertices.max(axis=0)) / 2
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(mesh.vertices.astype(np.float32)),
                        o3d.core.Tensor(mesh.faces.astype(np.uint32)))

    # Initial C, P from the per-view ICP poses: the turntable axis (camera frame) from the prior's
    # camera or from the relative rotations, then the translations by linear least squares.
    Rs = [T[:3, :3] for T in poses]
    if prior.world_from_camera is not None:
        CR = prior.world_from_camera[:3, :3].T
    else:
        from scipy.spatial.transform import Rotation

        axes = []
        for k in range(1, len(Rs)):
            rv = Rotation.from_matrix(Rs[k] @ Rs[0].T).as_rotvec()
            d = np.angle(np.exp(1j * (th[k] - th[0])))
            if abs(d) > 0.3 and np.linalg.norm(rv) > 1e-6:
                axes.append(rv / np.linalg.norm(rv) * np.sign(d))
        if not axes:
            raise ReconstructionError("a shape fit needs views at turntable angles at least 0.3 rad apart")
        CR = rotation_between(np.array([0, 0, 1.0]), np.mean(axes, axis=0))
    from scipy.spatial.transform import Rotation

    PR = Rotation.from_matrix(np.stack([rot_z(-t) @ CR.T @ R for t, R in zip(th, Rs)])).mean().as_matrix()
    A = np.vstack([np.hstack([CR @ rot_z(t), np.eye(3)]) for t in th])
    b = np.concatenate([T[:3, 3] for T in poses])
    sol = np.linalg.lstsq(A, b, rcond=None)[0]
    Pt, Ct = sol[:3], sol[3:]

    def compose(x: np.ndarray) -> tuple[list[np.ndarray], np.ndarray]:
        C = np.eye(4)
        C[:3, :3] = _exp_so3(x[0:3]) @ CR
        C[:3, 3] = Ct + x[3:6]
        P = np.eye(4)
        P[:3, :3] = PR @ _exp_so3(x[6:9])
        P[:3, 3] = Pt + x[9:12]
        s = 1.0 + (x[12:15] if per_axis else np.repeat(x[12], 3))
        Ts = []
        for t in th:
            Z = np.eye(4)
            Z[:3, :3] = rot_z(t)
            Ts.append(C @ Z @ P)
        return Ts, s

    def object_points(Ts: list[np.ndarray], s: np.ndarray) -> np.ndarray:
        """Every view's points in the CAD frame (undoing the scale)."""
        out = []
        for T, p in zip(Ts, pts):
            y = (p - T[:3, 3]) @ T[:3, :3]
            out.append(centre + (y - centre) / s)
        return np.vstack(out)

    def closest(z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        ans = scene.compute_closest_points(o3d.core.Tensor(z.astype(np.float32)))
        return ans["points"].numpy().astype(np.float64), ans["primitive_normals"].numpy().astype(np.float64)

    unit_rays = [q / np.linalg.norm(q, axis=1)[:, None] for q in pts]  # camera frame, from the optical centre

    def along_rays(Ts: list[np.ndarray], s: np.ndarray, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Each point's correspondence on its own pixel ray (CAD frame): where the ray first hits a CAD face
        turned to the camera, else the closest point.

        Stereo depth error lies along the pixel's ray, so a point's true surface point is on that ray; the
        closest point is not where the surface curves (a point pushed along a grazing ray snaps sideways),
        and on a surface of revolution that error trades the x/y scale against the camera distance
        (lemon, flashlight: 1 % small with the rig's noise, 0.1 % with ray correspondences).
        """
        p, n = closest(z)
        origins, dirs = [], []
        for T, u in zip(Ts, unit_rays):
            eye = centre + (-T[:3, :3].T @ T[:3, 3] - centre) / s  # the camera centre in the CAD frame
            d = (u @ T[:3, :3]) / s                                 # a line stays a line under the scale
            origins.append(np.broadcast_to(eye, d.shape))
            dirs.append(d / np.linalg.norm(d, axis=1)[:, None])
        rays = np.hstack([np.vstack(origins), np.vstack(dirs)]).astype(np.float32)
        ans = scene.cast_rays(o3d.core.Tensor(rays))
        t_hit = ans["t_hit"].numpy()
        nh = ans["primitive_normals"].numpy().astype(np.float64)
        front = np.isfinite(t_hit) & (np.einsum("ij,ij->i", nh, rays[:, 3:]) < 0)
        hit = rays[:, :3] + rays[:, 3:] * np.where(front, t_hit, 0)[:, None]
        return np.where(front[:, None], hit, p), np.where(front[:, None], nh, n)

    n_par = 15 if per_axis else 13
    x = np.zeros(n_par)
    rest_weight = np.sqrt(points_per_view)  # the resting contact counts like a view's worth of points
    anchor = np.zeros(n_par)
    anchor[[0, 1, 2, 6, 7, 8]] = 0.1      # rad: sqrt(weight); data ~ sqrt(N) x lever arm ~ 5
    anchor[[3, 4, 5, 9, 10, 11]] = 3.0    # m: data ~ sqrt(N) ~ 170

    def rest_residuals(x: np.ndarray, lowest: list[int]) -> np.ndarray:
        if not supports:
            return np.zeros(0)
        Ts, s = compose(x)
        out = []
        for T, (normal, offset, disk), k in zip(Ts, supports, lowest):
            q = centre + (mesh.vertices[k] - centre) * s
            out.append((T[:3, :3] @ q + T[:3, 3]) @ normal + offset - disk)
        return rest_weight * np.asarray(out)

    def lowest_vertices(x: np.ndarray) -> list[int]:
        if not supports:
            return []
        Ts, s = compose(x)
        v = centre + (mesh.vertices - centre) * s
        return [int(np.argmin(v @ (T[:3, :3].T @ normal))) for T, (normal, _, _) in zip(Ts, supports)]
    z0 = np.vstack([centre + ((p - T[:3, 3]) @ T[:3, :3] - centre) for T, p in zip(poses, pts)])
    p0, n0 = closest(z0)
    before = np.einsum("ij,ij->i", z0 - p0, n0)
    before = before[np.abs(before) < inlier_distance]
    done = 0  # iterations run, reported in the fit
    for _ in range(iterations):
        done += 1
        Ts, s = compose(x)
        z = object_points(Ts, s)
        p, n = along_rays(Ts, s, z)
        r = _true_distance(z, p, n, s)
        mad = float(np.median(np.abs(r - np.median(r)))) * 1.4826
        seen_n = np.vstack([m @ T[:3, :3] for m, T in zip(obs_normals, Ts)])  # object frame
        use = (np.abs(r) < min(inlier_distance, max(0.0015, 3 * mad))) & (np.einsum("ij,ij->i", seen_n, n) > 0.8)
        low = lowest_vertices(x)
        rr = np.concatenate([r[use], rest_residuals(x, low)])
        J = np.empty((len(rr), n_par))
        for k in range(n_par):
            dx = np.zeros(n_par)
            dx[k] = 1e-6
            Tk, sk = compose(x + dx)
            zk = object_points(Tk, sk)
            rk = np.concatenate([_true_distance(zk[use], p[use], n[use], sk), rest_residuals(x + dx, low)])
            J[:, k] = (rk - rr) / 1e-6
        # Anchor C and P to the per-view ICP start: rotations a surface of revolution cannot show (and the
        # C-P gauge about the axis) stay where ICP, locked to the recorded angle, put them; observable
        # directions carry ~1e3-1e5 x more weight from the points.
        J = np.vstack([J, np.diag(anchor)])
        rr = np.concatenate([rr, anchor * x])
        H = J.T @ J
        step = -np.linalg.solve(H + 1e-9 * np.trace(H) / n_par * np.eye(n_par), J.T @ rr)
        x = x + step
        if np.max(np.abs(step[12:])) < 2e-5:  # the scale settled (C and P keep a gauge freedom)
            break
    Ts, s = compose(x)
    z = object_points(Ts, s)
    p, n = closest(z)
    after = _true_distance(z, p, n, s)
    after = after[np.abs(after) < inlier_distance]
    return ShapeFit(s, centre, Ts, before, after, done)


def refine_view(mesh: ObjectMesh, view: SegmentedView, intr: Intrinsics, T_init: np.ndarray,
                opts: RegisterOptions) -> ViewRegistration:
    """Point-to-plane ICP of one view from a known good pose (only the finest distance of opts)."""
    faces = visible_faces(mesh, intr, T_init, opts.visibility_scale)
    if len(faces) == 0:
        raise ReconstructionError(f"view {view.view_index}: the mesh is not visible from the fitted pose")
    pts, nrm = sample_faces(mesh, faces, opts.mesh_samples, opts.seed)
    fine = RegisterOptions(**{**opts.__dict__, "distances": tuple(opts.distances[-1:])})
    T, stages = _icp(mesh, view, T_init, pts, nrm, fine)
    T, trimmed = _trimmed_icp(mesh, view, T, pts, nrm, fine, stages)
    centre = mesh.vertices.mean(axis=0)
    weak = weak_rotation_axes(pts, nrm, centre, opts.twist_observability)
    for axis_obj, _ in weak:
        T = remove_twist(T, T_init, T[:3, :3] @ axis_obj, centre)
    if weak:
        stages.append((opts.distances[-1], *_evaluate(view, T, pts, nrm, opts.distances[-1])))
    fit, rmse = stages[-1][1], stages[-1][2]
    return ViewRegistration(view_index=view.view_index, camera_from_object=T, fitness=fit, inlier_rmse=rmse,
                            converged=bool(fit >= opts.min_fitness and rmse <= opts.max_rmse),
                            initial_camera_from_object=T_init, visible_faces=len(faces), stages=stages,
                            twist_locked=bool(weak), locked_axes=[a for a, _ in weak], trimmed=trimmed)
