"""A hand and the trial's object mesh as one MuJoCo scene, and the contact targets in its world frame.

Hands are declared by a mapping file (ct_robot/hands/<name>.yaml, documented in docs/robot.md):
the MJCF model, which fingertip site serves which patch label, the fingertip pad radius and,
optionally, a fixed object pose. The object is the series' own mesh (checked by its content hash),
a static body at the object pose: the series gives contacts in the object frame, and a held object
keeps that frame where the hand can follow it. Without a fixed pose the object is placed where the
series' targets lie closest to the fingertip workspaces (reach.place_object).

Target c_t,i: the patch centroid (ContactPatch.centroid, already on the surface), not the root:
the centroid is where the patch's contact force acts on average and moves smoothly as the patch
grows or slides, while the root is a vertex chosen for filling (it jumps between vertices and
can sit anywhere inside the patch). The fingertip site follows c + tip_radius * n, the point
where a pad of that radius touches the surface at c.
"""
from __future__ import annotations

import importlib.util
from dataclasses import dataclass, field
from pathlib import Path

import mujoco
import numpy as np
import yaml

from ct_mesh.mesh import ObjectMesh

from .series import RobotSeries, SeriesError

HANDS_DIR = Path(__file__).with_name("hands")
HAND_NAMES = ("foam", "shadow")
OBJECT_BODY = "ct_object"
OBJECT_FRICTION = 0.05  # sliding friction of fingertip-object contacts
OBJECT_COLLISION_BIT = 1 << 4  # contype/conaffinity bit shared by the object and the fingertip geoms only
CONVEX_TOLERANCE = 2e-4  # m: a mesh whose vertices all lie this close to its convex hull collides as that hull
PIECE_SIZE = 0.02  # m: side of the surface pieces a non-convex mesh collides as
PIECE_THICKNESS = 0.004  # m: how far each piece reaches inward from the surface


class SceneError(ValueError):
    """A hand, mapping file or scene that cannot be built (the message names the input)."""


@dataclass(frozen=True)
class ObjectPose:
    """Pose of the object frame in the world: position (m) and unit quaternion (w, x, y, z)."""

    position: tuple[float, float, float]
    quaternion: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)

    def rotation(self) -> np.ndarray:
        """(3,3) rotation matrix of the quaternion."""
        m = np.zeros(9)
        mujoco.mju_quat2Mat(m, np.asarray(self.quaternion, float))
        return m.reshape(3, 3)

    def apply(self, points: np.ndarray) -> np.ndarray:
        """Object-frame points (..., 3) to world-frame points."""
        return np.asarray(points, float) @ self.rotation().T + np.asarray(self.position)

    def inverse_apply(self, points: np.ndarray) -> np.ndarray:
        """World-frame points (..., 3) to object-frame points."""
        return (np.asarray(points, float) - np.asarray(self.position)) @ self.rotation()


@dataclass
class HandSpec:
    """One hand: its MJCF and its label -> fingertip site mapping (from its mapping file)."""

    name: str
    model_path: Path
    fingertips: dict[str, str]
    tip_radius: float
    object_pose: ObjectPose | None = None
    tip_radii: dict[str, float] = field(default_factory=dict)  # label -> its own pad radius (m)
    mapping_file: Path | None = None
    extra_sites: dict[str, tuple[str, np.ndarray]] = field(default_factory=dict)  # site -> (body, position)

    def radius(self, label: str) -> float:
        """Pad radius (m) of a label's fingertip: its own (tip_radii) or the hand's tip_radius."""
        return self.tip_radii.get(label, self.tip_radius)


def _model_path(ref: str, base: Path, mapping: Path) -> Path:
    if ref.startswith("gymnasium_robotics:"):
        # The Shadow hand is loaded from the installed gymnasium-robotics wheel, never copied.
        spec = importlib.util.find_spec("gymnasium_robotics")
        if spec is None or not spec.origin:
            raise SceneError(f"{mapping}: model {ref!r} needs the gymnasium-robotics package (pip install "
                             "gymnasium-robotics, see requirements.txt)")
        path = Path(spec.origin).parent / ref.split(":", 1)[1]
    else:
        path = base / ref
    if not path.is_file():
        raise SceneError(f"{mapping}: model file {str(path)!r} not found")
    return path


def _pose(value: object, where: str) -> ObjectPose:
    try:
        pos = tuple(float(x) for x in value["position"])  # type: ignore[index]
        quat = np.asarray([float(x) for x in value.get("quaternion", (1, 0, 0, 0))])  # type: ignore[union-attr]
    except (TypeError, KeyError, ValueError) as e:
        raise SceneError(f"{where}: object_pose must be {{position: [x, y, z], quaternion: [w, x, y, z]}} "
                         f"({e})") from None
    if len(pos) != 3 or quat.shape != (4,) or not np.isfinite(quat).all() or np.linalg.norm(quat) < 1e-9:
        raise SceneError(f"{where}: object_pose needs 3 position values and a non-zero 4-value quaternion")
    return ObjectPose(pos, tuple(quat / np.linalg.norm(quat)))  # type: ignore[arg-type]


def load_hand_spec(name_or_path: str | Path) -> HandSpec:
    """A hand by name ('foam', 'shadow') or by the path of its mapping file."""
    path = Path(name_or_path)
    if str(name_or_path) in HAND_NAMES:
        path = HANDS_DIR / f"{name_or_path}_hand.yaml"
    if not path.is_file():
        raise SceneError(f"hand {str(name_or_path)!r}: neither a known hand ({', '.join(HAND_NAMES)}) "
                         "nor a mapping file")
    try:
        doc = yaml.safe_load(path.read_text())
    except yaml.YAMLError as e:
        raise SceneError(f"{path}: not YAML ({e})") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("fingertips"), dict) or "model" not in doc:
        raise SceneError(f"{path}: needs `model` and a `fingertips` mapping (label: site)")
    tip_radius = float(doc.get("tip_radius", 0.0))
    if not tip_radius >= 0.0:
        raise SceneError(f"{path}: tip_radius {tip_radius!r} must be >= 0")
    try:
        radii = {str(k): float(v) for k, v in (doc.get("tip_radii") or {}).items()}
    except (AttributeError, TypeError, ValueError):
        raise SceneError(f"{path}: tip_radii must map labels to radii in m") from None
    if not all(r >= 0.0 for r in radii.values()):
        raise SceneError(f"{path}: tip_radii {radii} must be >= 0")
    pose = _pose(doc["object_pose"], str(path)) if doc.get("object_pose") else None
    extra = {}
    for site, value in (doc.get("extra_sites") or {}).items():
        try:
            extra[str(site)] = (str(value["body"]), np.asarray(value["pos"], float).reshape(3))
        except (TypeError, KeyError, ValueError):
            raise SceneError(f"{path}: extra site {site!r} must be {{body: NAME, pos: [x, y, z]}}") from None
    return HandSpec(extra_sites=extra, name=str(doc.get("name", path.stem)),
                    model_path=_model_path(str(doc["model"]), path.parent, path),
                    fingertips={str(k): str(v) for k, v in doc["fingertips"].items()},
                    tip_radius=tip_radius, tip_radii=radii, object_pose=pose, mapping_file=path)


def check_series_mesh(series: RobotSeries, mesh: ObjectMesh) -> None:
    """Refuse a series whose mesh identity is not the scene's mesh."""
    if series.mesh_hash and series.mesh_hash != mesh.content_hash:
        raise SeriesError(f"series {series.series_id!r} ({series.source}) refers to mesh {series.mesh_hash}, "
                          f"but the scene's mesh {mesh.uri or '(in memory)'} is {mesh.content_hash}")


def load_series_mesh(series: RobotSeries, mesh_path: str | Path | None = None) -> ObjectMesh:
    """The series' object mesh: mesh_path or the series' mesh URI, checked against its identity."""
    from ct_mesh.mesh import load_mesh

    uri = str(mesh_path) if mesh_path else series.mesh_uri
    if uri.startswith("file://"):
        uri = uri[len("file://"):]
    path = Path(uri).expanduser()
    if not uri or not path.is_file():
        raise SeriesError(f"series {series.series_id!r}: its mesh {uri!r} is not a file; pass the mesh path")
    mesh = load_mesh(path)
    check_series_mesh(series, mesh)
    return mesh


def hand_spec_model(hand: HandSpec) -> mujoco.MjSpec:
    """The hand's MjSpec with its mapping file's extra sites added."""
    spec = mujoco.MjSpec.from_file(str(hand.model_path))
    for site, (body_name, pos) in hand.extra_sites.items():
        body = spec.body(body_name)
        if body is None:
            raise SceneError(f"{hand.mapping_file}: extra site {site!r} is on body {body_name!r}, which "
                             f"{hand.model_path.name} does not have")
        body.add_site(name=site, pos=pos.tolist(), size=[0.003, 0.003, 0.003])
    return spec


def _site_ids(model: mujoco.MjModel, hand: HandSpec) -> dict[str, int]:
    out = {}
    for label, site in hand.fingertips.items():
        sid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, site)
        if sid < 0:
            raise SceneError(f"{hand.mapping_file}: label {label!r} maps to site {site!r}, which "
                             f"{hand.model_path.name} does not have")
        out[label] = sid
    return out


def hull_depth(vertices: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Distance (m) of each point below the convex hull of `vertices` (0 on it, negative outside)."""
    from scipy.spatial import ConvexHull

    eq = ConvexHull(vertices).equations
    return -np.max(np.asarray(points, float) @ eq[:, :3].T + eq[:, 3], axis=1)


def collision_pieces(mesh: ObjectMesh, size: float = PIECE_SIZE, thickness: float = PIECE_THICKNESS,
                     seed: int = 0) -> list[np.ndarray]:
    """Vertex sets (object frame) whose convex hulls the object collides as.

    MuJoCo collides a mesh as its convex hull. A convex mesh is its hull; any other mesh, whose
    hull would hold a pad off a concave part of the surface (the flashlight's body lies 2 mm below
    the hull its head spans), is cut into surface pieces of about `size` (k-means over the
    vertices; each piece takes every face touching it, so neighbours overlap), each thickened
    `thickness` inward along the vertex normals so its hull is a solid shell under that piece.
    """
    v = np.asarray(mesh.vertices, float)
    if float(hull_depth(v, v).max()) < CONVEX_TOLERANCE:
        return [v]
    from scipy.cluster.vq import kmeans2

    k = int(np.clip(round(mesh.surface_area / size ** 2), 2, 200))
    _, owner = kmeans2(v, k, seed=seed, minit="++")
    faces = np.asarray(mesh.faces)
    inner = v - thickness * np.asarray(mesh.vertex_normals, float)
    pieces = []
    for c in range(k):
        touching = faces[np.any(owner[faces] == c, axis=1)]
        idx = np.unique(touching)
        if len(idx) >= 3:
            pieces.append(np.concatenate([v[idx], inner[idx]]))
    return pieces


def actuator_lengths(model: mujoco.MjModel, qpos_index: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(matrix, offset): actuator length = matrix @ q + offset over these joints (joint and fixed-tendon
    transmissions are linear in q)."""
    d = mujoco.MjData(model)
    mujoco.mj_forward(model, d)
    base = d.actuator_length.copy()
    cols = []
    for k in qpos_index:
        d.qpos[:] = model.qpos0
        d.qpos[k] += 1.0
        mujoco.mj_forward(model, d)
        cols.append(d.actuator_length - base)
    q0 = model.qpos0[qpos_index]
    mat = np.array(cols).T if cols else np.zeros((model.nu, 0))
    return mat, base - mat @ q0


def actuated_postures(model: mujoco.MjModel, joints: np.ndarray, matrix: np.ndarray) -> np.ndarray | None:
    """Orthonormal basis (nq x r) of the postures an under-actuated compliant hand can hold, else None.

    With fewer actuators than joints and a spring on every joint (the foam hand: 2 tendons, 3 hinges
    per finger), a posture is held where the springs balance the tendon tensions f: K (q - q_ref) =
    R^T f (R = matrix: the actuators' moment arms), so the postures lie in the span of K^-1 R^T; a
    posture off it (a free choice over all 3 hinges) is not where the finger stays.
    """
    stiffness = model.jnt_stiffness[joints]
    if not len(matrix) or np.any(stiffness <= 0) or np.linalg.matrix_rank(matrix) >= len(joints):
        return None
    u, sv, _ = np.linalg.svd(matrix.T / stiffness[:, None], full_matrices=False)
    return u[:, sv > 1e-9 * sv.max()]


def pad_axes(model: mujoco.MjModel, sites: dict[str, int]) -> dict[str, np.ndarray]:
    """label -> unit vector (site frame) from the middle of the site body's collision geoms to the site.

    It points out of the pad: along a fingertip capsule toward its end, out of a palm's face
    (snapped to the box face the site lies on). The tracker turns it into the surface."""
    d = mujoco.MjData(model)
    mujoco.mj_kinematics(model, d)
    out = {}
    for label, sid in sites.items():
        geoms = np.flatnonzero(model.geom_bodyid == model.site_bodyid[sid])
        geoms = geoms[(model.geom_contype[geoms] | model.geom_conaffinity[geoms]) > 0]
        axis = d.site_xpos[sid] - d.geom_xpos[geoms].mean(axis=0) if len(geoms) else np.zeros(3)
        near = geoms[np.argmin(np.linalg.norm(d.geom_xpos[geoms] - d.site_xpos[sid], axis=1))] if len(geoms) else -1
        if near >= 0 and int(model.geom_type[near]) == int(mujoco.mjtGeom.mjGEOM_BOX):
            grot = d.geom_xmat[near].reshape(3, 3)
            local = grot.T @ (d.site_xpos[sid] - d.geom_xpos[near]) / model.geom_size[near]
            k = int(np.argmax(np.abs(local)))  # the face the site lies on
            axis = grot[:, k] * np.sign(local[k])
        norm = float(np.linalg.norm(axis))
        out[label] = d.site_xmat[sid].reshape(3, 3).T @ axis / norm if norm > 1e-9 else np.array([0.0, 0.0, 1.0])
    return out


def hand_model(hand: HandSpec) -> tuple[mujoco.MjModel, dict[str, int]]:
    """The bare hand compiled (no object), and its label -> site id mapping."""
    model = hand_spec_model(hand).compile()
    return model, _site_ids(model, hand)


class Scene:
    """The compiled MuJoCo model of a hand holding the object, with the lookups the controllers use."""

    def __init__(self, hand: HandSpec, mesh: ObjectMesh, pose: ObjectPose,
                 follow: list[str] | None = None) -> None:
        self.hand, self.mesh, self.pose = hand, mesh, pose
        spec = hand_spec_model(hand)
        spec.add_mesh(name="ct_object_mesh", uservert=np.asarray(mesh.vertices, np.float32).reshape(-1).tolist(),
                      userface=np.asarray(mesh.faces, np.int32).reshape(-1).tolist())
        body = spec.worldbody.add_body(name=OBJECT_BODY, pos=list(pose.position), quat=list(pose.quaternion))
        # The object is held fixed, so a pad following a moving patch must slide over it (a real roll
        # turns the object instead): its friction, which takes precedence (priority), is low.
        body.add_geom(name="ct_object", type=mujoco.mjtGeom.mjGEOM_MESH, meshname="ct_object_mesh",
                      rgba=[0.55, 0.6, 0.7, 1.0], friction=[OBJECT_FRICTION, 0.005, 0.0001], priority=1)
        pieces = collision_pieces(mesh)
        if len(pieces) > 1:  # the visual mesh stays whole; these invisible pieces collide instead
            for k, verts in enumerate(pieces):
                spec.add_mesh(name=f"ct_object_piece{k}", uservert=verts.astype(np.float32).reshape(-1).tolist())
                body.add_geom(name=f"ct_object_piece{k}", type=mujoco.mjtGeom.mjGEOM_MESH,
                              meshname=f"ct_object_piece{k}", rgba=[0, 0, 0, 0], group=3,
                              friction=[OBJECT_FRICTION, 0.005, 0.0001], priority=1)
        try:
            self.model = spec.compile()
        except Exception as e:  # noqa: BLE001 - MuJoCo's compiler error, re-raised naming the inputs
            raise SceneError(f"hand {hand.name} ({hand.model_path}) with mesh {mesh.uri or '(in memory)'}: "
                             f"MuJoCo cannot compile the scene ({e})") from None
        self.data = mujoco.MjData(self.model)
        self.object_geom = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_GEOM, "ct_object")
        # Geoms the object collides as: the mesh itself if convex, else its pieces (collision_pieces).
        self.object_geoms = np.flatnonzero(self.model.geom_bodyid == self.model.geom_bodyid[self.object_geom])
        if len(self.object_geoms) > 1:
            self.object_geoms = self.object_geoms[self.object_geoms != self.object_geom]
        self.site = _site_ids(self.model, hand)
        # Geoms of each followed fingertip's body (all mapped labels unless `follow` names them):
        # their contacts with the object are the achieved contact. The tracker follows these labels
        # only (one out of its finger's reach is left out by the placement: reach.Placement).
        followed = self.site if follow is None else [lab for lab in follow if lab in self.site]
        self.tip_geoms = {label: np.flatnonzero(self.model.geom_bodyid == self.model.site_bodyid[self.site[label]])
                          for label in followed}
        self.pad_axis = pad_axes(self.model, self.site)
        self.grasp: np.ndarray | None = None  # hand posture at the first frame, if the placement found one
        # The object collides with the followed fingertips only: the series says where the pads
        # touch, not where the rest of the hand is, so other links pass through instead of blocking.
        self.model.geom_contype[self.object_geom] = self.model.geom_conaffinity[self.object_geom] = 0
        self.model.geom_contype[self.object_geoms] = OBJECT_COLLISION_BIT
        self.model.geom_conaffinity[self.object_geoms] = OBJECT_COLLISION_BIT
        for geoms in self.tip_geoms.values():
            self.model.geom_contype[geoms[self.colliding(geoms)]] |= OBJECT_COLLISION_BIT
            self.model.geom_conaffinity[geoms[self.colliding(geoms)]] |= OBJECT_COLLISION_BIT
        # Hand joints: every hinge/slide joint (the object is static, so all of them are the hand's).
        kinds = (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE))
        self.joints = np.array([j for j in range(self.model.njnt) if int(self.model.jnt_type[j]) in kinds], int)
        self.qpos_index = self.model.jnt_qposadr[self.joints]
        self.dof_index = self.model.jnt_dofadr[self.joints]
        self.lower = np.where(self.model.jnt_limited[self.joints], self.model.jnt_range[self.joints, 0], -np.inf)
        self.upper = np.where(self.model.jnt_limited[self.joints], self.model.jnt_range[self.joints, 1], np.inf)
        self.actuator_matrix, self.actuator_offset = actuator_lengths(self.model, self.qpos_index)
        self.ctrl_low = self.model.actuator_ctrlrange[:, 0].copy()
        self.ctrl_high = self.model.actuator_ctrlrange[:, 1].copy()
        self.reset()

    def object_distance(self, geom: int, distmax: float, data: mujoco.MjData | None = None) -> tuple[float, np.ndarray]:
        """(signed distance (m), fromto (6,)) from a geom to the nearest of the object's collision geoms.

        The distance is `distmax` (and fromto zeros) when every geom is farther than that."""
        best, out, fromto = distmax, np.zeros(6), np.zeros(6)
        d = self.data if data is None else data
        for g in self.object_geoms:
            dist = mujoco.mj_geomDistance(self.model, d, int(geom), int(g), distmax, fromto)
            if dist < best:
                best, out = dist, fromto.copy()
        return best, out

    def move_object(self, pose: ObjectPose) -> None:
        """Put the (static) object at another pose; the hand's state is reset."""
        body = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, OBJECT_BODY)
        self.model.body_pos[body] = pose.position
        self.model.body_quat[body] = pose.quaternion
        self.pose = pose
        self.reset()

    def colliding(self, geoms: np.ndarray) -> np.ndarray:
        """Mask of the geoms that collide at all (visual-only geoms have contype = conaffinity = 0)."""
        return (self.model.geom_contype[geoms] | self.model.geom_conaffinity[geoms]) > 0

    @property
    def dt(self) -> float:
        """Physics time step (s)."""
        return float(self.model.opt.timestep)

    def reset(self, qpos: np.ndarray | None = None) -> None:
        """Hand at its rest posture (or at qpos), at rest, controls holding it."""
        mujoco.mj_resetData(self.model, self.data)
        if qpos is not None:
            self.data.qpos[self.qpos_index] = qpos
        mujoco.mj_forward(self.model, self.data)
        self.data.ctrl[:] = self.hold_ctrl(self.data.qpos[self.qpos_index])

    def hold_ctrl(self, q: np.ndarray) -> np.ndarray:
        """Controls whose servos are at rest at joint posture q (position-type actuators), clipped."""
        return self.hold_ctrl_lengths(self.actuator_matrix @ q + self.actuator_offset)

    def hold_ctrl_lengths(self, length: np.ndarray, force: np.ndarray | None = None) -> np.ndarray:
        """Controls whose servos are at rest at these actuator lengths (or, with `force`, exert that
        actuator force there), clipped to the control ranges."""
        m = self.model
        gain = m.actuator_gainprm[:, 0]
        bias0, bias1 = m.actuator_biasprm[:, 0], m.actuator_biasprm[:, 1]
        f = 0.0 if force is None else force
        with np.errstate(divide="ignore", invalid="ignore"):
            ctrl = np.where(np.abs(gain) > 1e-12, (f - bias0 - bias1 * length) / gain, 0.0)
        return np.clip(ctrl, self.ctrl_low, self.ctrl_high)

    def fingertips(self) -> dict[str, np.ndarray]:
        """World position of every mapped fingertip site."""
        return {label: self.data.site_xpos[sid].copy() for label, sid in self.site.items()}

    def targets(self, series: RobotSeries, i: int) -> dict[str, np.ndarray]:
        """World-frame fingertip targets c_t,i of the labels present at frame i (mapped labels only)."""
        out = {}
        for j, label in enumerate(series.labels):
            if series.present[i, j] and label in self.site:
                out[label] = self.pose.apply(series.centroid[i, j] + self.hand.radius(label) * series.normal[i, j])
        return out

    def target_normals(self, series: RobotSeries, i: int) -> dict[str, np.ndarray]:
        """World-frame outward surface normals at the targets of frame i (same labels as targets())."""
        rot = self.pose.rotation()
        return {label: rot @ series.normal[i, j] for j, label in enumerate(series.labels)
                if series.present[i, j] and label in self.site}


def check_labels(series: RobotSeries, hand: HandSpec, ignore: tuple[str, ...] = ()) -> list[str]:
    """The series' labels this hand follows; an unmapped, not ignored label is an error."""
    unmapped = [lab for lab in series.labels if lab not in hand.fingertips and lab not in ignore]
    if unmapped:
        raise SceneError(f"series {series.series_id!r} has label(s) {', '.join(unmapped)} that hand "
                         f"{hand.name} does not map ({hand.mapping_file}: fingertips has "
                         f"{', '.join(sorted(hand.fingertips))}); map them or ignore them")
    return [lab for lab in series.labels if lab in hand.fingertips]


def build_scene(hand: HandSpec | str, series: RobotSeries, mesh: ObjectMesh,
                ignore_labels: tuple[str, ...] = (), pose: ObjectPose | None = None) -> Scene:
    """Check the series against the mesh and hand, place the object, compile the scene."""
    spec = load_hand_spec(hand) if isinstance(hand, (str, Path)) else hand
    check_series_mesh(series, mesh)
    labels = check_labels(series, spec, ignore_labels)
    if pose is None:
        pose = spec.object_pose
    if pose is None:
        from .reach import place_object

        placement = place_object(spec, series, labels, mesh=mesh)
        scene = Scene(spec, mesh, placement.pose,
                      follow=[lab for lab in labels if lab not in placement.unreachable] or labels)
        scene.grasp = placement.grasp
        return scene
    return Scene(spec, mesh, pose, follow=labels)
