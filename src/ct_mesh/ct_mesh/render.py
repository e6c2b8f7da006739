"""GL-free rendering: pinhole cameras, Open3D RaycastingScene ray casting, Lambert shading, contact sheets."""

from __future__ import annotations

import threading
from collections import OrderedDict
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from .mesh import ObjectMesh

if TYPE_CHECKING:
    import open3d as o3d


@dataclass
class PinholeCamera:
    """Pinhole camera; OpenCV convention (x right, y down, z forward, pixel centres at integers)."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    world_from_camera: np.ndarray = field(default_factory=lambda: np.eye(4))  # 4x4, metres

    def __post_init__(self) -> None:
        self.width, self.height = int(self.width), int(self.height)
        self.world_from_camera = np.asarray(self.world_from_camera, dtype=np.float64).reshape(4, 4)

    @property
    def K(self) -> np.ndarray:
        """3x3 intrinsic matrix."""
        return np.array([[self.fx, 0, self.cx], [0, self.fy, self.cy], [0, 0, 1.0]])

    @property
    def camera_from_world(self) -> np.ndarray:
        """4x4 inverse of world_from_camera."""
        r, t = self.world_from_camera[:3, :3], self.world_from_camera[:3, 3]
        out = np.eye(4)
        out[:3, :3] = r.T
        out[:3, 3] = -r.T @ t
        return out

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World points (N,3) -> pixel coordinates (N,2) and depth along the camera z axis (N,)."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        c = p @ self.camera_from_world[:3, :3].T + self.camera_from_world[:3, 3]
        z = c[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            uv = np.stack([self.fx * c[:, 0] / z + self.cx, self.fy * c[:, 1] / z + self.cy], axis=1)
        return uv, z

    def scaled(self, factor: float) -> PinholeCamera:
        """The same camera at `factor` times the resolution (pixel-centre convention kept)."""
        w, h = max(1, int(round(self.width * factor))), max(1, int(round(self.height * factor)))
        sx, sy = w / self.width, h / self.height
        return PinholeCamera(w, h, self.fx * sx, self.fy * sy, (self.cx + 0.5) * sx - 0.5,
                             (self.cy + 0.5) * sy - 0.5, self.world_from_camera.copy())


def look_at(eye: Sequence[float], target: Sequence[float], up: Sequence[float] = (0.0, 0.0, 1.0)) -> np.ndarray:
    """4x4 world_from_camera for a camera at `eye` looking at `target`, image 'up' towards `up`."""
    eye_w, target_w, up_w = (np.asarray(x, dtype=np.float64) for x in (eye, target, up))
    z = target_w - eye_w
    if np.linalg.norm(z) == 0:
        raise ValueError("look_at: eye and target coincide")
    z /= np.linalg.norm(z)
    x = np.cross(z, up_w)
    if np.linalg.norm(x) < 1e-9:
        raise ValueError("look_at: viewing direction is parallel to `up`")
    x /= np.linalg.norm(x)
    y = np.cross(z, x)  # image y points down
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = x, y, z, eye_w
    return m


@dataclass
class RaycastResult:
    """Per-pixel ray cast results (H,W); pixels without a hit have depth 0, ids -1, zeros elsewhere.

    barycentrics are Open3D's (u, v): the hit point is (1-u-v)*v0 + u*v1 + v*v2 of the triangle.
    `normals` (outward unit face normals) and `points` (hit points), both (H,W,3) float32 in the
    world frame, are computed on first access.
    """

    depth: np.ndarray  # (H,W) float32 metres along the camera z axis
    hit: np.ndarray  # (H,W) bool
    mesh_ids: np.ndarray  # (H,W) int32 index into `meshes`
    triangle_ids: np.ndarray  # (H,W) int64
    barycentrics: np.ndarray  # (H,W,2) float32
    meshes: tuple = ()  # the ObjectMeshes cast against (for colour lookup)
    poses: tuple = ()  # 4x4 world_from_mesh per mesh
    camera: PinholeCamera | None = None
    rays: np.ndarray | None = field(default=None, repr=False)  # (H,W,6) world rays

    @cached_property
    def hit_index(self) -> np.ndarray:
        """Flat indices of the hit pixels."""
        return np.flatnonzero(self.hit)

    def world_rays(self) -> np.ndarray:
        """The (H,W,6) world rays cast; a result built without them cannot give points or headlight shading."""
        if self.rays is None:
            raise ValueError("RaycastResult has no rays (build it with raycast())")
        return self.rays

    @cached_property
    def points(self) -> np.ndarray:
        """(H,W,3) float32 world hit points (zero where no hit)."""
        out = np.zeros(self.hit.shape + (3,), dtype=np.float32)
        idx = self.hit_index
        r = self.world_rays().reshape(-1, 6)[idx]
        out.reshape(-1, 3)[idx] = r[:, :3] + r[:, 3:] * self.depth.reshape(-1)[idx, None]
        return out

    @cached_property
    def normals(self) -> np.ndarray:
        """(H,W,3) float32 world outward face normals of the hit triangles (zero where no hit)."""
        out = np.zeros(self.hit.shape + (3,), dtype=np.float32)
        flat = out.reshape(-1, 3)
        idx = self.hit_index
        mid, tri = self.mesh_ids.reshape(-1)[idx], self.triangle_ids.reshape(-1)[idx]
        for k, (m, p) in enumerate(zip(self.meshes, self.poses)):
            sel = mid == k
            flat[idx[sel]] = m.face_normals[tri[sel]] @ p[:3, :3].T
        return out


_SCENES: OrderedDict[tuple, tuple] = OrderedDict()
_LOCK = threading.Lock()  # camera nodes render from executor threads
_SCENE_CACHE_SIZE = 6


def o3d_tensor(array: np.ndarray) -> o3d.core.Tensor:
    """An Open3D tensor over a C-contiguous copy-or-view of `array` (dtype kept)."""
    import open3d as o3d

    return o3d.core.Tensor.from_numpy(np.ascontiguousarray(array))


def _scene_for(meshes: tuple[ObjectMesh, ...],
               poses: tuple[np.ndarray, ...]) -> tuple[o3d.t.geometry.RaycastingScene, np.ndarray]:
    """The (cached) Open3D scene of the posed meshes and its geometry-id -> mesh-index table."""
    import open3d as o3d

    # Meshes are immutable, so (identity, pose) keys are safe; the cache holds the meshes alive.
    key = tuple((id(m), p.tobytes()) for m, p in zip(meshes, poses))
    with _LOCK:
        hit = _SCENES.get(key)
        if hit is not None:
            _SCENES.move_to_end(key)
            return hit[0], hit[1]
    scene = o3d.t.geometry.RaycastingScene()
    gids = []
    for m, p in zip(meshes, poses):
        v = m.vertices @ p[:3, :3].T + p[:3, 3]
        gids.append(scene.add_triangles(o3d_tensor(v.astype(np.float32)), o3d_tensor(m.faces.astype(np.uint32))))
    lut = np.full(max(gids) + 1, -1, dtype=np.int32)
    lut[np.asarray(gids)] = np.arange(len(gids), dtype=np.int32)
    with _LOCK:
        _SCENES[key] = (scene, lut, meshes)
        while len(_SCENES) > _SCENE_CACHE_SIZE:
            _SCENES.popitem(last=False)
    return scene, lut


_RAYS: OrderedDict[tuple, np.ndarray] = OrderedDict()


def camera_rays(camera: PinholeCamera) -> np.ndarray:
    """(H,W,6) float32 world-frame rays (origin, direction) with camera-z component 1 per pixel.

    With unnormalised directions Open3D's t_hit is exactly the depth along the camera z axis.
    The last few results are cached (read-only): a fixed camera reuses its rays every frame.
    """
    key = (camera.width, camera.height, camera.fx, camera.fy, camera.cx, camera.cy,
           camera.world_from_camera.tobytes())
    with _LOCK:
        cached = _RAYS.get(key)
        if cached is not None:
            _RAYS.move_to_end(key)
            return cached
    h, w = camera.height, camera.width
    r = camera.world_from_camera[:3, :3].astype(np.float32)
    u = ((np.arange(w, dtype=np.float64) - camera.cx) / camera.fx).astype(np.float32)
    v = ((np.arange(h, dtype=np.float64) - camera.cy) / camera.fy).astype(np.float32)
    rays = np.empty((h, w, 6), dtype=np.float32)
    rays[..., :3] = camera.world_from_camera[:3, 3].astype(np.float32)
    # direction = R @ (u, v, 1), separable in u and v: one broadcast add per component.
    for k in range(3):
        np.add((r[k, 0] * u)[None, :], (r[k, 1] * v + r[k, 2])[:, None], out=rays[..., 3 + k])
    rays.setflags(write=False)
    with _LOCK:
        _RAYS[key] = rays
        while len(_RAYS) > 3:
            _RAYS.popitem(last=False)
    return rays


def raycast(mesh_or_meshes: ObjectMesh | Sequence[ObjectMesh], camera: PinholeCamera,
            poses: Sequence[np.ndarray | None] | None = None, nthreads: int = 0) -> RaycastResult:
    """Cast one ray per pixel against one or several meshes (each optionally placed by a 4x4 pose)."""
    import open3d as o3d

    meshes = (mesh_or_meshes,) if isinstance(mesh_or_meshes, ObjectMesh) else tuple(mesh_or_meshes)
    if not meshes:
        raise ValueError("raycast: no meshes given")
    if poses is None:
        poses = [None] * len(meshes)
    if len(poses) != len(meshes):
        raise ValueError(f"raycast: {len(poses)} poses for {len(meshes)} meshes")
    placed = tuple(np.eye(4) if p is None else np.asarray(p, dtype=np.float64).reshape(4, 4) for p in poses)
    scene, lut = _scene_for(meshes, placed)
    rays = camera_rays(camera)
    ans = scene.cast_rays(o3d.core.Tensor.from_numpy(rays), nthreads=nthreads)
    t_hit = ans["t_hit"].numpy()
    hit = np.isfinite(t_hit)
    if len(meshes) == 1:
        mesh_ids = np.where(hit, 0, -1).astype(np.int32)
    else:
        gid = ans["geometry_ids"].numpy()
        mesh_ids = np.where(hit, lut[np.where(hit, gid, 0).astype(np.int64)], -1).astype(np.int32)
    tri = np.where(hit, ans["primitive_ids"].numpy().astype(np.int64), -1)
    bary = ans["primitive_uvs"].numpy() * hit[..., None]  # a copy: never write into Open3D memory
    depth = np.where(hit, t_hit, np.float32(0))
    return RaycastResult(depth, hit, mesh_ids, tri, bary, meshes, placed, camera, rays)


def occluded(meshes: Sequence[ObjectMesh], poses: Sequence[np.ndarray], rays: np.ndarray) -> np.ndarray:
    """(N,) bool: whether each ray (N,6 origin, direction) meets one of the posed meshes (raycast's cached scene)."""
    placed = tuple(np.asarray(p, dtype=np.float64).reshape(4, 4) for p in poses)
    scene, _ = _scene_for(tuple(meshes), placed)
    return scene.test_occlusions(o3d_tensor(np.ascontiguousarray(rays, np.float32))).numpy()


def _as_colors(c: npt.ArrayLike | None, n: int) -> np.ndarray:
    """float32 colours in 0..1: (3,) for None (grey) or one colour, else (n,3) per-vertex colours."""
    if c is None:
        return np.full(3, 0.7, dtype=np.float32)
    a = np.asarray(c)
    if a.dtype == np.uint8 or a.max(initial=0) > 1.0:
        f = a.astype(np.float32) / np.float32(255.0)
    else:
        f = a.astype(np.float32)
    if f.shape != (3,) and f.shape != (n, 3):
        raise ValueError(f"vertex colours must be (3,) or ({n}, 3), got {a.shape}")
    return f


def shade(result: RaycastResult, vertex_colors_per_mesh: Sequence | None = None,
          light_dir: Sequence[float] | None = None, ambient: float = 0.3,
          background: Sequence[int] = (255, 255, 255), smooth: bool = False) -> np.ndarray:
    """(H,W,3) uint8 Lambert + ambient image; colours interpolated from vertices by barycentrics.

    `vertex_colors_per_mesh`: one entry per mesh: (V,3) uint8/0..1 colours, one (3,) colour, or None.
    `light_dir`: world-frame direction towards the light; None is a headlight at the camera.
    `smooth`: interpolate vertex normals instead of flat face normals.
    """
    h, w = result.hit.shape
    img = np.empty((h, w, 3), dtype=np.uint8)
    img[:] = np.asarray(background, dtype=np.uint8)
    flat = img.reshape(-1, 3)
    if vertex_colors_per_mesh is None:
        vertex_colors_per_mesh = [None] * len(result.meshes)
    if len(vertex_colors_per_mesh) != len(result.meshes):
        raise ValueError(f"shade: {len(vertex_colors_per_mesh)} colour sets for {len(result.meshes)} meshes")
    ldir = None
    if light_dir is not None:
        ldir = np.asarray(light_dir, dtype=np.float64)
        ldir = ldir / np.linalg.norm(ldir)
    amb, dif = np.float32(ambient), np.float32(1.0 - ambient)
    idx_all = result.hit_index
    mid_all = result.mesh_ids.reshape(-1)[idx_all]
    tri_all = result.triangle_ids.reshape(-1)[idx_all]
    for k, (m, p) in enumerate(zip(result.meshes, result.poses)):
        sel = mid_all == k
        idx = idx_all[sel]  # only hit pixels are shaded: cost scales with the covered area
        if not idx.size:
            continue
        t = tri_all[sel]
        cols = _as_colors(vertex_colors_per_mesh[k], m.vertex_count)
        need_w = cols.ndim == 2 or smooth
        if need_w:
            uv = result.barycentrics.reshape(-1, 2)[idx]
            fv = m.faces[t]
            w1, w2 = uv[:, 0:1], uv[:, 1:2]
            w0 = 1 - w1 - w2
        base = cols if cols.ndim == 1 else w0 * cols[fv[:, 0]] + w1 * cols[fv[:, 1]] + w2 * cols[fv[:, 2]]
        if smooth:
            vn = m.vertex_normals.astype(np.float32)
            n = (w0 * vn[fv[:, 0]] + w1 * vn[fv[:, 1]] + w2 * vn[fv[:, 2]]) @ p[:3, :3].T.astype(np.float32)
            n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
        if ldir is not None and not smooth:
            # A directional light on flat faces: one Lambert term per face, looked up per pixel.
            lam = np.clip(m.face_normals @ (p[:3, :3].T @ ldir), 0, 1).astype(np.float32)[t]
        else:
            if not smooth:
                n = (m.face_normals[t] @ p[:3, :3].T).astype(np.float32)
            if ldir is not None:
                lam = np.clip(n @ ldir.astype(np.float32), 0, 1)
            else:  # headlight: light along each ray
                d = result.world_rays().reshape(-1, 6)[idx, 3:]
                lam = np.clip(-np.sum(n * d, axis=1) / np.linalg.norm(d, axis=1), 0, 1)
        val = base * (amb + dif * lam)[:, None]
        flat[idx] = np.clip(val * np.float32(255.0) + np.float32(0.5), 0, 255).astype(np.uint8)
    return img


def render(mesh_or_meshes: ObjectMesh | Sequence[ObjectMesh], camera: PinholeCamera,
           vertex_colors_per_mesh: Sequence | None = None, poses: Sequence[np.ndarray | None] | None = None, *,
           light_dir: Sequence[float] | None = None, ambient: float = 0.3,
           background: Sequence[int] = (255, 255, 255), smooth: bool = False) -> np.ndarray:
    """raycast + shade in one call: an (H,W,3) uint8 image (shade's keyword arguments)."""
    return shade(raycast(mesh_or_meshes, camera, poses), vertex_colors_per_mesh,
                 light_dir=light_dir, ambient=ambient, background=background, smooth=smooth)


def orbit_camera(mesh: ObjectMesh, azimuth: float = 0.6, elevation: float = 0.45, size: int = 320,
                 fov: float = 0.7, up: Sequence[float] = (0.0, 0.0, 1.0)) -> PinholeCamera:
    """Square camera framing the whole mesh from azimuth/elevation (radians) about its bbox centre."""
    centre = mesh.bounds.mean(axis=0)
    radius = 0.5 * mesh.bbox_diagonal
    dist = radius / np.sin(fov / 2) * 1.05
    d = np.array([np.cos(elevation) * np.cos(azimuth), np.cos(elevation) * np.sin(azimuth), np.sin(elevation)])
    f = 0.5 * size / np.tan(fov / 2)
    c = (size - 1) / 2
    return PinholeCamera(size, size, f, f, c, c, look_at(centre + dist * d, centre, up))


def contact_sheet(images: Sequence[np.ndarray], cols: int = 4, labels: Sequence[str] | None = None,
                  pad: int = 4, background: Sequence[int] = (255, 255, 255)) -> np.ndarray:
    """Tile (H,W,3) uint8 images into a grid (row-major), each optionally captioned; returns uint8."""
    from PIL import Image, ImageDraw

    if not len(images):
        raise ValueError("contact_sheet: no images")
    if labels is not None and len(labels) != len(images):
        raise ValueError(f"contact_sheet: {len(labels)} labels for {len(images)} images")
    cols = max(1, min(int(cols), len(images)))
    rows = -(-len(images) // cols)
    th = max(im.shape[0] for im in images)
    tw = max(im.shape[1] for im in images)
    cap = 14 if labels is not None else 0
    sheet = Image.new("RGB", (cols * (tw + pad) + pad, rows * (th + cap + pad) + pad), tuple(background))
    draw = ImageDraw.Draw(sheet)
    for i, im in enumerate(images):
        r, c = divmod(i, cols)
        x, y = pad + c * (tw + pad), pad + r * (th + cap + pad)
        arr = np.asarray(im)
        if arr.ndim == 2:
            arr = np.repeat(arr[..., None], 3, axis=2)
        sheet.paste(Image.fromarray(arr[..., :3].astype(np.uint8)), (x, y + cap))
        if labels is not None:
            draw.text((x + 2, y), str(labels[i]), fill=(0, 0, 0))
    return np.asarray(sheet)


def save_png(image: np.ndarray, path: str | Path) -> None:
    """Write an (H,W,3) or (H,W) uint8 array as PNG."""
    from PIL import Image

    Image.fromarray(np.asarray(image, dtype=np.uint8)).save(Path(path))
