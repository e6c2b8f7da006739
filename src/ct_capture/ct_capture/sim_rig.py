"""The simulated rig: a thermochromic-painted object on a turntable, seen by a synthetic D415.

World frame: turntable axis = +z, table top at z = 0; the object stands with its lowest point on
the turntable top and turns with it (positive angle = counter-clockwise seen from above, radians).
Geometry, colours, light and sensor noise come from one yaml (launch/config/rig_sim.yaml).

Rendering ray casts the scene with ct_mesh.render (Open3D RaycastingScene, no GL) and shades it
with Lambert + ambient. The props (table, turntable, wall) are cast once; each new turntable angle
casts only the object's rays inside its projected window; frames of a settled view only pay for the
per-frame appearance (lighting drift, colour fade, colour and depth noise, depth dropouts). Depth
has D415-like z^2 noise, dropouts at depth edges and grazing angles, and the stereo shadow.

The optional `realism:` section of the rig file (REALISM_DEFAULTS, all off; REALISM_PRESETS
["realistic"] combines plausible levels) adds what a real scan has and the ideal rig does not; each
effect's physical basis is in REALISM_DEFAULTS and docs/reconstruction.md.
"""
from __future__ import annotations

import math
import sys
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from scipy.ndimage import binary_dilation
from scipy.spatial.transform import Rotation

from ct_capture.camera import DEPTH_SCALE_M, Frame, Intrinsics, write_realsense_recording
from ct_mesh import objects
from ct_mesh.keyframe import NO_CONTACT, Keyframe, load_keyframe
from ct_mesh.mesh import ObjectMesh, load_mesh

# Names, not the module: ct_mesh/__init__ exports a function `render` that shadows the submodule.
from ct_mesh.render import PinholeCamera, camera_rays, look_at, occluded, raycast, shade
from ct_ros.paths import resolve_under
from ct_ros.resources import ResourceError, share_file

RIG_FILE_NAME = "rig_sim.yaml"
# Coarse triangles suffice for the flat/round props; the object keeps its own resolution.
_PROP_EDGE_LENGTH = 0.03
_NOISE_MARGIN = 64  # pixels: the noise bank is this much larger than the image each way
_PATCH_NAMES = ("thumb", "index", "middle", "ring", "pinky", "palm")


# The realism effects (rig file section `realism:`); every one is off at these values.
REALISM_DEFAULTS: dict[str, Any] = {
    # The scanned object is not its CAD: per-axis scale of the true object about the CAD's bounding-box
    # centre (FDM prints shrink 0.3-2 % per axis, stock parts differ from catalogue CAD by ~1 %).
    "cad_scale": [1.0, 1.0, 1.0],
    # A dent (Gaussian bump pushed inward along the normal): depth (m), radius (m), where (seed).
    "dent_depth": 0.0, "dent_radius": 0.01, "dent_seed": 1,
    # Depth noise at grazing angles: the axial noise model of Nguyen, Izadi & Lovell (3DIMPVT 2012),
    # sigma(theta) = sigma(z) * (1 + k theta^2 / (pi/2 - theta)^2), theta = angle to the normal; k here.
    "grazing_noise": 0.0,
    # Flying pixels (mixed depth) at depth edges: the stereo correlation window straddles the edge and
    # reports a depth between fore- and background (Intel D400 post-processing whitepaper): probability
    # that an edge-band pixel that kept its depth gets a random mix instead.
    "flying_pixels": 0.0,
    # Colour-depth misalignment: depth shifted by (du, dv) colour pixels at camera.width (an error of
    # the depth-to-colour extrinsic; Intel's D400 datasheet allows re-calibration for this).
    "depth_color_shift": [0.0, 0.0],
    # Auto exposure and auto white balance re-converging between views: per view, a log-normal overall
    # gain (std dev of log gain) and per-channel gains (std dev of the relative gain).
    "exposure_sigma": 0.0, "white_balance_sigma": 0.0,
    # Paint that is not uniform: per-vertex relative loss of the pink signature (a smooth random field
    # in 0..1 times this; thermochromic pigment thickness and the non-uniform fade the paper notes).
    "paint_variation": 0.0,
    # Motion blur: horizontal box blur (pixels at camera.width) of the object window, as from a turntable
    # still settling during the exposure (blur = image velocity x exposure time).
    "motion_blur": 0,
    # Rounded edges: the true object's edges and corners along its bounding box rounded to this radius (m);
    # a printed or milled part's edge is a fillet of about the nozzle width or the tool radius, its CAD sharp.
    "edge_radius": 0.0,
    # Lens distortion of the colour camera, Brown-Conrady [k1, k2, p1, p2, k3] (normalised image
    # coordinates, OpenCV's plumb_bob order). The D415 reports zero colour coefficients (librealsense
    # issue #1430: "projection without coefficients is the most accurate", the residual "about 1 pixel at
    # extremes"), so the reconstruction gets no coefficients and the aligned depth, projected with the
    # reported pinhole, does not follow the colour image's distortion.
    "lens_distortion": [0.0, 0.0, 0.0, 0.0, 0.0],
    # Glossy paint: a Blinn-Phong highlight (Blinn, SIGGRAPH 1977) in the light's colour, as the
    # dichromatic reflection model has it (Shafer, Color Res. Appl. 1985: the interface reflection
    # carries the illuminant's colour, not the pigment's); peak strength (fraction of white), exponent.
    "specular": 0.0, "shininess": 40.0,
    # The room's ambient light changing between views (daylight, people moving, other lamps): per view, a
    # log-normal gain of the ambient part of the shading (std dev of log gain); the lamp's part is unchanged.
    "ambient_sigma": 0.0,
    # Cast shadows of the lamp: where the object (or the clamp) blocks the ray to the lamp, this fraction of
    # the direct light is missing (1 = a point lamp's hard shadow, less for a large diffuse lamp).
    "shadow": 0.0,
    # A holder jaw (clamp) on the turntable pressed against the object's side, turning with it, this tall
    # (m; 2 cm wide, 1 cm thick, grey): it occludes part of the object and touches its point cloud.
    "clamp_height": 0.0,
    # Background clutter: this many random boxes and cylinders (2-6 cm, random colours) on the table around
    # the turntable, off the camera's line of sight to it.
    "clutter": 0,
}
# Realism keys whose value is a list of numbers, with their length.
_REALISM_VECTORS = {"cad_scale": 3, "depth_color_shift": 2, "lens_distortion": 5}
_CLAMP_SIZE = (0.01, 0.02)  # m: thickness (radial), width (tangential)
_CLAMP_COLOR = np.array([128, 128, 132], np.uint8)

REALISM_PRESETS: dict[str, dict[str, Any]] = {
    "none": {},
    # Plausible levels for a D415 scan of a printed, hand-painted object under lab light.
    "realistic": {"cad_scale": [1.02, 0.985, 1.01], "dent_depth": 0.0015, "dent_radius": 0.008,
                  "grazing_noise": 0.05, "flying_pixels": 0.5, "depth_color_shift": [1.5, 1.0],
                  "exposure_sigma": 0.10, "white_balance_sigma": 0.04, "paint_variation": 0.3,
                  "motion_blur": 2, "edge_radius": 0.001, "lens_distortion": [0.002, 0.0, 0.0, 0.0, 0.0],
                  "specular": 0.2, "shadow": 0.8, "ambient_sigma": 0.1, "clamp_height": 0.02, "clutter": 4},
}


def with_realism(config: dict, preset: str = "realistic", **overrides: Any) -> dict:
    """A copy of a rig config with the `realism:` section set to a preset plus overrides."""
    import copy

    if preset not in REALISM_PRESETS:
        raise RigError(f"unknown realism preset {preset!r}; known: {', '.join(REALISM_PRESETS)}")
    unknown = [k for k in overrides if k not in REALISM_DEFAULTS]
    if unknown:
        raise RigError(f"unknown realism keys {unknown}; known: {', '.join(REALISM_DEFAULTS)}")
    out = copy.deepcopy(config)
    out["realism"] = {**REALISM_PRESETS[preset], **overrides}
    return out


class RigError(ValueError):
    """A rig file or object that cannot be simulated (the message names the file and key)."""


def default_rig_file() -> Path:
    """The packaged rig_sim.yaml (a file of the bringup package `ct`, on every install route)."""
    try:
        return share_file("ct", Path("config") / RIG_FILE_NAME)
    except ResourceError as exc:
        raise RigError(str(exc)) from None


def _rotation_z(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    out = np.eye(4)
    out[:2, :2] = [[c, -s], [s, c]]
    return out


def _transformed(mesh: ObjectMesh, pose: np.ndarray, uri: str = "") -> ObjectMesh:
    """The mesh with its vertices mapped by a 4x4 pose."""
    return ObjectMesh(mesh.vertices @ pose[:3, :3].T + pose[:3, 3], mesh.faces, uri or mesh.uri)


def _translated(mesh: ObjectMesh, offset: Sequence[float], uri: str) -> ObjectMesh:
    pose = np.eye(4)
    pose[:3, 3] = offset
    return _transformed(mesh, pose, uri)


def synthetic_keyframe(mesh: ObjectMesh, count: int = 3, radius: float = 0.012, seed: int = 0) -> Keyframe:
    """Contact patches as discs (Euclidean radius, metres) around `count` random, well separated vertices."""
    if count < 0 or count > len(_PATCH_NAMES):
        raise RigError(f"synthetic_patches.count must be 0..{len(_PATCH_NAMES)}, got {count}")
    rng = np.random.default_rng(seed)
    labels = np.full(mesh.vertex_count, NO_CONTACT, dtype=np.int32)
    centres: list[np.ndarray] = []
    for _attempt in range(200 * max(count, 1)):
        if len(centres) == count:
            break
        c = mesh.vertices[rng.integers(mesh.vertex_count)]
        if all(np.linalg.norm(c - o) > 2.5 * radius for o in centres):
            centres.append(c)
    if len(centres) < count:
        raise RigError(f"cannot place {count} separate patches of radius {radius} m on {mesh.uri or 'the mesh'}")
    for i, c in enumerate(centres):
        labels[mesh.kdtree.query_ball_point(c, radius)] = i
    return Keyframe(labels, list(_PATCH_NAMES[:count]), 0.0, mesh.content_hash)


def _get(cfg: dict, path: str, source: str) -> Any:
    node: Any = cfg
    for key in path.split("."):
        if not isinstance(node, dict) or key not in node:
            raise RigError(f"{source}: missing key {path!r}")
        node = node[key]
    return node


def _color(value: Any, key: str, source: str) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != (3,) or arr.min() < 0 or arr.max() > 255:
        raise RigError(f"{source}: {key} must be an RGB triple in 0..255, got {value!r}")
    return np.round(arr).astype(np.uint8)  # uint8: ct_mesh.render.shade reads floats <= 1 as 0..1


def _clutter(count: int, seed: int, table_size: Sequence[float], keep_out: float,
             camera_azimuth: float) -> list[tuple[ObjectMesh, np.ndarray]]:
    """`count` random boxes and cylinders on the table top, outside `keep_out` (m) of the axis and off the
    camera's side (within 40 deg of its azimuth they would hide the turntable), with random colours."""
    rng = np.random.default_rng([seed, 0xC1077E])
    out: list[tuple[ObjectMesh, np.ndarray]] = []
    half = np.asarray(table_size[:2], dtype=np.float64) / 2 - 0.04
    placed: list[tuple[np.ndarray, float]] = []
    for _attempt in range(400):
        if len(out) == count:
            break
        size = rng.uniform([0.02, 0.02, 0.03], [0.06, 0.06, 0.10])
        radius = float(np.hypot(size[0], size[1]) / 2)
        xy = rng.uniform(-half, half)
        az = math.atan2(xy[1], xy[0])
        off_camera = abs((az - camera_azimuth + math.pi) % (2 * math.pi) - math.pi) > math.radians(40)
        clear = np.linalg.norm(xy) > keep_out + radius + 0.01 and all(
            np.linalg.norm(xy - c) > r + radius + 0.005 for c, r in placed)
        if not (off_camera and clear):
            continue
        if rng.random() < 0.5:
            shape = objects.box(tuple(size), edge_length=0.01)
        else:
            shape = objects.cylinder(float(min(size[:2]) / 2), float(size[2]), edge_length=0.01)
        pose = _rotation_z(float(rng.uniform(0, math.pi)))
        pose[:3, 3] = [xy[0], xy[1], -shape.vertices[:, 2].min()]
        out.append((_transformed(shape, pose, f"clutter_{len(out)}"), rng.integers(0, 256, 3).astype(np.uint8)))
        placed.append((xy, radius))
    if len(out) < count:
        raise RigError(f"cannot place {count} clutter objects on the table")
    return out


def lens_source_pixels(intr: Intrinsics, coeffs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per pixel of the distorted image, (H,W) float32 u and v of the pinhole image it sees.

    Brown-Conrady maps an undistorted normalised point x to x (1 + k1 r^2 + k2 r^4 + k3 r^6) + tangential
    terms; a distorted pixel's undistorted point is found by fixed-point iteration (as librealsense's
    rs2_deproject_pixel_to_point does, 10 rounds).
    """
    k1, k2, p1, p2, k3 = (float(c) for c in coeffs)
    xd = ((np.arange(intr.width, dtype=np.float64) - intr.cx) / intr.fx)[None, :].repeat(intr.height, axis=0)
    yd = ((np.arange(intr.height, dtype=np.float64) - intr.cy) / intr.fy)[:, None].repeat(intr.width, axis=1)
    x, y = xd.copy(), yd.copy()
    for _ in range(10):
        r2 = x * x + y * y
        radial = 1 + ((k3 * r2 + k2) * r2 + k1) * r2
        dx = 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
        dy = p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
        x, y = (xd - dx) / radial, (yd - dy) / radial
    return (x * intr.fx + intr.cx).astype(np.float32), (y * intr.fy + intr.cy).astype(np.float32)


def _sample_bilinear(image: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """(H,W,C) float32 `image` sampled at float pixel coordinates (edge pixels repeat outside)."""
    h, w = image.shape[:2]
    u = np.clip(u, 0, w - 1.001)
    v = np.clip(v, 0, h - 1.001)
    u0, v0 = u.astype(np.int64), v.astype(np.int64)
    fu, fv = (u - u0)[..., None], (v - v0)[..., None]
    top = image[v0, u0] * (1 - fu) + image[v0, u0 + 1] * fu
    bottom = image[v0 + 1, u0] * (1 - fu) + image[v0 + 1, u0 + 1] * fu
    return (top * (1 - fv) + bottom * fv).astype(np.float32)


@dataclass
class _Geometry:
    """What one turntable angle costs to compute once: the ray cast and the per-pixel terms derived from it."""

    angle: float
    result: Any  # ct_mesh.render.RaycastResult of the whole image (props + object)
    depth: np.ndarray  # (H,W) float32 metres, 0 = no hit or out of range
    dropout_probability: np.ndarray  # (H,W) float32, edges and grazing angles
    base: np.ndarray  # (H,W,3) float32 shaded colour with no signature (all paint black)
    signature: np.ndarray  # (h,w,3) float32 colour a full-strength pink signature adds inside `window`
    window: tuple[slice, slice]  # rows, cols of the image that the object can cover
    noise_gain: np.ndarray | None = None  # (h,w) depth noise factor at grazing angles inside `window`
    mixed: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None  # (h,w) edge mask, near and far depth
    ambient_share: np.ndarray | None = None  # (H,W) float32 part of each pixel's light that is ambient


class SimRig:
    """The simulated rig world and its synthetic RealSense (colour + aligned depth)."""

    def __init__(self, config: dict, object_mesh: ObjectMesh, keyframe: Keyframe | None = None,
                 width: int | None = None, height: int | None = None, color_fade: float | None = None,
                 source: str = "rig") -> None:
        self.source = source
        self.config = config
        g = lambda key: _get(config, key, source)  # noqa: E731

        full = Intrinsics(int(g("camera.width")), int(g("camera.height")), float(g("camera.fx")),
                          float(g("camera.fy")), float(g("camera.cx")), float(g("camera.cy")),
                          str(g("camera.distortion_model")))
        if (width is None) != (height is None):
            raise RigError(f"{source}: give both width and height or neither")
        self.intrinsics = full if width is None or (width, height) == (full.width, full.height) \
            else full.resized(int(width), int(height))
        self.fps = float(g("camera.fps"))

        # Camera pose: on a circle about the axis, looking at the target point, tilted down.
        distance, tilt = float(g("camera.distance")), math.radians(float(g("camera.tilt_deg")))
        azimuth = math.radians(float(g("camera.azimuth_deg")))
        target = np.array([0.0, 0.0, float(g("camera.target_height"))])
        eye = target + distance * np.array([math.cos(tilt) * math.cos(azimuth), math.cos(tilt) * math.sin(azimuth),
                                            math.sin(tilt)])
        self.world_from_camera = look_at(eye, target, np.array([0.0, 0.0, 1.0]))
        i = self.intrinsics
        self.camera = PinholeCamera(i.width, i.height, i.fx, i.fy, i.cx, i.cy, self.world_from_camera)

        # Props in the world frame.
        table_size = [float(v) for v in g("table.size")]
        tt_radius, tt_height = float(g("turntable.radius")), float(g("turntable.height"))
        self.turntable_height = tt_height
        table = objects.box(tuple(table_size), edge_length=max(_PROP_EDGE_LENGTH, min(table_size) / 2))
        props = [_translated(table, (0.0, 0.0, -table_size[2] / 2), "table")]
        colors = [_color(g("table.color"), "table.color", source)]
        disk = objects.cylinder(tt_radius, tt_height, edge_length=min(_PROP_EDGE_LENGTH, tt_height / 2))
        props.append(_translated(disk, (0.0, 0.0, -disk.vertices[:, 2].min()), "turntable"))  # on the table
        colors.append(_color(g("turntable.color"), "turntable.color", source))
        wall = config.get("wall")
        if wall:
            w_size = [float(v) for v in _get(config, "wall.size", source)]
            w_dist = float(_get(config, "wall.distance", source))
            slab = objects.box((w_size[0], 0.02, w_size[1]), edge_length=max(_PROP_EDGE_LENGTH, 0.01))
            # Opposite the camera's azimuth, facing the axis.
            pose = _rotation_z(azimuth + math.pi / 2)
            pose[:3, 3] = [-w_dist * math.cos(azimuth), -w_dist * math.sin(azimuth), w_size[1] / 2]
            props.append(_transformed(slab, pose, "wall"))
            colors.append(_color(_get(config, "wall.color", source), "wall.color", source))
        self.props = props
        self._prop_colors = colors
        self.background = _color(g("background_color"), "background_color", source)

        # The object: placement rotation, then lowest point on the turntable top, bbox centre on the axis.
        self.object_mesh = object_mesh
        self._read_realism(config.get("realism") or {}, full.width)
        if self.clutter:
            for mesh, color in _clutter(self.clutter, int(g("noise.seed")), table_size, tt_radius, azimuth):
                self.props.append(mesh)
                self._prop_colors.append(color)
        # What the camera sees: the true object (CAD scaled / dented), same vertices and faces as the CAD.
        self.true_mesh = self._true_object(object_mesh)
        rot = Rotation.from_euler("xyz", [float(v) for v in g("object.rotation_deg")], degrees=True).as_matrix()
        rotated = self.true_mesh.vertices @ rot.T
        lo, hi = rotated.min(axis=0), rotated.max(axis=0)
        self.placement = np.eye(4)
        self.placement[:3, :3] = rot
        self.placement[:3, 3] = [-(lo[0] + hi[0]) / 2, -(lo[1] + hi[1]) / 2, tt_height - lo[2]]
        # The clamp turns with the turntable: its mesh is in the turntable's frame (the world at angle 0).
        self.clamp: ObjectMesh | None = None
        if self.clamp_height > 0:
            t, w = _CLAMP_SIZE
            jaw = objects.box((t, w, self.clamp_height), edge_length=min(0.004, t / 2))
            self.clamp = _translated(jaw, ((hi[0] - lo[0]) / 2 + t / 2, 0.0, tt_height + self.clamp_height / 2),
                                     "clamp")

        if keyframe is None:
            sp = g("object.synthetic_patches")
            keyframe = synthetic_keyframe(object_mesh, int(sp["count"]), float(sp["radius"]), int(sp["seed"]))
        keyframe.check_mesh(object_mesh, f"{source}: object keyframe")
        self.keyframe = keyframe
        self._contact = keyframe.labels >= 0
        self._black = _color(g("object.black"), "object.black", source)
        self._pink = _color(g("object.pink"), "object.pink", source)
        self.color_fade = float(g("object.color_fade") if color_fade is None else color_fade)
        if self.color_fade < 0:
            raise RigError(f"{source}: color_fade must be >= 0 (1/s), got {self.color_fade}")

        light = np.asarray(g("light.direction"), dtype=np.float64)
        if light.shape != (3,) or not np.linalg.norm(light) > 0:
            raise RigError(f"{source}: light.direction must be a non-zero 3-vector, got {light.tolist()}")
        self.light_direction = light / np.linalg.norm(light)
        self.ambient = float(g("light.ambient"))
        self.light_variation = float(g("light.variation"))
        self.light_period = float(g("light.variation_period"))
        self.light_flicker = float(g("light.flicker"))

        n = lambda key: float(g("noise." + key))  # noqa: E731
        self.seed = int(g("noise.seed"))
        self.color_sigma = n("color_sigma")
        self.depth_sigma_ref, self.ref_distance = n("depth_sigma_ref"), n("ref_distance")
        self.min_depth, self.max_depth = n("min_depth"), n("max_depth")
        # The band is in full-resolution pixels; a smaller test image gets a proportionally narrower band.
        self.edge_jump = n("edge_jump")
        self.edge_band = max(1, int(round(int(g("noise.edge_band")) * self.intrinsics.width / full.width)))
        self.edge_dropout, self.random_dropout = n("edge_dropout"), n("random_dropout")
        self.grazing_cos = math.cos(math.radians(n("grazing_deg")))
        self.grazing_dropout = n("grazing_dropout")
        self.baseline = n("baseline")
        self._cache: _Geometry | None = None
        self._static_cache: _Geometry | None = None
        self._noise_bank: tuple[np.ndarray, np.ndarray] | None = None
        self._lens_map: tuple[np.ndarray, np.ndarray] | None = None

    def _read_realism(self, section: dict, full_width: int) -> None:
        """The `realism:` section (REALISM_DEFAULTS for what is missing), checked."""
        if not isinstance(section, dict):
            raise RigError(f"{self.source}: realism must be a mapping, got {section!r}")
        unknown = [k for k in section if k not in REALISM_DEFAULTS]
        if unknown:
            raise RigError(f"{self.source}: unknown realism keys {unknown}; known: {', '.join(REALISM_DEFAULTS)}")
        r = {**REALISM_DEFAULTS, **section}
        try:
            scale = np.asarray(r["cad_scale"], dtype=np.float64).reshape(-1)
            shift = np.asarray(r["depth_color_shift"], dtype=np.float64).reshape(-1)
            lens = np.asarray(r["lens_distortion"], dtype=np.float64).reshape(-1)
            numbers = {k: float(r[k]) for k in REALISM_DEFAULTS if k not in _REALISM_VECTORS}
        except (TypeError, ValueError) as exc:
            raise RigError(f"{self.source}: realism values must be numbers ({exc})") from None
        if scale.shape == (1,):
            scale = np.repeat(scale, 3)
        if scale.shape != (3,) or not np.all((scale > 0.5) & (scale < 2.0)):
            raise RigError(f"{self.source}: realism.cad_scale must be 1 or 3 factors in 0.5..2, got {r['cad_scale']!r}")
        if shift.shape != (2,):
            raise RigError(f"{self.source}: realism.depth_color_shift must be [du, dv] pixels, got {shift.tolist()}")
        negative = [k for k, v in numbers.items() if v < 0]
        if negative:
            raise RigError(f"{self.source}: realism {negative} must be >= 0")
        fractions = ("flying_pixels", "paint_variation", "specular", "shadow")
        if any(numbers[k] > 1 for k in fractions):
            raise RigError(f"{self.source}: realism.{', '.join(fractions)} are fractions in 0..1")
        if lens.shape != (5,) or np.abs(lens).max() > 1:
            raise RigError(f"{self.source}: realism.lens_distortion must be [k1, k2, p1, p2, k3] within +-1, "
                           f"got {lens.tolist()}")
        if numbers["shininess"] < 1 or numbers["edge_radius"] > 0.02 or numbers["clamp_height"] > 0.3 \
                or not float(numbers["clutter"]).is_integer() or numbers["clutter"] > 12:
            raise RigError(f"{self.source}: realism needs shininess >= 1, edge_radius <= 0.02 m, clamp_height "
                           f"<= 0.3 m and clutter a count 0..12")
        self.realism = {**numbers, "cad_scale": scale.tolist(), "depth_color_shift": shift.tolist(),
                        "lens_distortion": lens.tolist()}
        self.cad_scale = scale
        self.dent_depth, self.dent_radius = numbers["dent_depth"], numbers["dent_radius"]
        self.dent_seed = int(numbers["dent_seed"])
        self.grazing_noise, self.flying_pixels = numbers["grazing_noise"], numbers["flying_pixels"]
        px = self.intrinsics.width / full_width  # pixel figures are at camera.width: scale to this image
        self.depth_color_shift = np.rint(shift * px).astype(int)
        self.exposure_sigma, self.white_balance_sigma = numbers["exposure_sigma"], numbers["white_balance_sigma"]
        self.paint_variation = numbers["paint_variation"]
        self.motion_blur = int(round(numbers["motion_blur"] * px))
        self.edge_radius = numbers["edge_radius"]
        self.lens_distortion = lens
        self.specular, self.shininess = numbers["specular"], numbers["shininess"]
        self.ambient_sigma, self.shadow = numbers["ambient_sigma"], numbers["shadow"]
        self.clamp_height, self.clutter = numbers["clamp_height"], int(numbers["clutter"])

    def _true_object(self, cad: ObjectMesh) -> ObjectMesh:
        """The object the camera sees: the CAD's edges rounded, dented, then scaled per axis about its bbox centre."""
        v = cad.vertices.copy()
        if self.edge_radius > 0:
            # A vertex within the radius of two or three bounding-box faces lies on an edge or corner: it moves
            # onto the fillet, a quarter circle (sphere) about the inset box; nothing moves outward.
            lo, hi = v.min(axis=0) + self.edge_radius, v.max(axis=0) - self.edge_radius
            q = np.clip(v, lo, hi)
            off = v - q
            dist = np.linalg.norm(off, axis=1)
            edge = np.count_nonzero(np.abs(off) > 1e-12, axis=1) >= 2
            v[edge] = q[edge] + off[edge] * (np.minimum(dist[edge], self.edge_radius) / dist[edge])[:, None]
        if self.dent_depth > 0:
            centre = cad.vertices[np.random.default_rng(self.dent_seed).integers(cad.vertex_count)]
            d2 = np.sum((cad.vertices - centre) ** 2, axis=1)
            v -= cad.vertex_normals * (self.dent_depth * np.exp(-d2 / (2 * self.dent_radius ** 2)))[:, None]
        if np.any(self.cad_scale != 1.0):
            c = (cad.vertices.min(axis=0) + cad.vertices.max(axis=0)) / 2
            v = c + (v - c) * self.cad_scale
        if self.dent_depth <= 0 and np.all(self.cad_scale == 1.0) and self.edge_radius <= 0:
            return cad
        return ObjectMesh(v, cad.faces, cad.uri)

    def _paint(self) -> np.ndarray:
        """(V,3) paint colour at full signature: pink on the patches (less where the paint is uneven), else black."""
        pink = np.tile(self._pink.astype(np.float64), (self.object_mesh.vertex_count, 1))
        if self.paint_variation > 0:
            # A smooth random field in 0..1 (three plane waves of ~3 cm wavelength) of lost signature.
            rng = np.random.default_rng([self.seed, 0xFADE])
            x = self.object_mesh.vertices
            u = np.zeros(len(x))
            for _ in range(3):
                k = rng.normal(size=3)
                u += np.sin(x @ (k / np.linalg.norm(k)) * (2 * np.pi / 0.03) + rng.uniform(0, 2 * np.pi))
            u = (u - u.min()) / max(float(np.ptp(u)), 1e-12)
            pink = self._black + (pink - self._black) * (1 - self.paint_variation * u)[:, None]
        return np.where(self._contact[:, None], pink, self._black.astype(np.float64)).astype(np.float32) / 255.0

    # ---------------------------------------------------------------------------------------------
    @classmethod
    def from_yaml(cls, path: str | Path | None = None, object_mesh: ObjectMesh | str | Path | None = None,
                  keyframe: Keyframe | str | Path | None = None, width: int | None = None,
                  height: int | None = None, color_fade: float | None = None,
                  roots: Sequence[str] | None = None) -> SimRig:
        """A rig from a yaml file (None = the packaged rig_sim.yaml); mesh/keyframe override the file's.

        With `roots` (a node's data roots) the rig file and every mesh or keyframe file it or the
        arguments name must lie under them (ct_ros.paths.resolve_under: PathRefused names which).
        """
        def checked(p: Path, what: str) -> Path:
            return p if roots is None else resolve_under(p, roots, what)

        path = checked(Path(path) if path else default_rig_file(), "rig_file")
        try:
            config = yaml.safe_load(path.read_text())
        except OSError as exc:
            raise RigError(f"cannot read rig file {path}: {exc}") from exc
        except yaml.YAMLError as exc:
            raise RigError(f"rig file {path} is not valid yaml: {exc}") from exc
        if not isinstance(config, dict):
            raise RigError(f"rig file {path}: expected a mapping at the top level")
        source = str(path)
        mesh_spec = object_mesh if object_mesh is not None else _get(config, "object.mesh", source)
        mesh_what = "object_mesh" if object_mesh is not None else f"rig file {path}: object.mesh"
        mesh = _resolve_mesh(mesh_spec, path, lambda p: checked(p, mesh_what))
        kf_spec = keyframe if keyframe is not None else _get(config, "object", source).get("keyframe")
        if isinstance(kf_spec, (str, Path)) and str(kf_spec):
            kf_path = Path(kf_spec)
            if not kf_path.is_absolute() and not kf_path.exists():
                kf_path = path.parent / kf_path
            kf_what = "object_keyframe" if keyframe is not None else f"rig file {path}: object.keyframe"
            kf = load_keyframe(checked(kf_path, kf_what))
        else:
            kf = kf_spec if isinstance(kf_spec, Keyframe) else None
        return cls(config, mesh, kf, width, height, color_fade, source)

    # ---------------------------------------------------------------------------------------------
    @property
    def true_labels(self) -> np.ndarray:
        """(V,) int32 ground-truth patch label per object vertex (-1 = no contact)."""
        return self.keyframe.labels

    @property
    def patch_names(self) -> list[str]:
        """Names indexed by true_labels."""
        return self.keyframe.names

    def object_pose(self, angle: float) -> np.ndarray:
        """4x4 world_from_object at turntable angle `angle` (radians)."""
        return _rotation_z(angle) @ self.placement

    def object_in_world(self, angle: float) -> ObjectMesh:
        """The (true) object placed in the world at turntable angle `angle` (radians)."""
        return _transformed(self.true_mesh, self.object_pose(angle), "object")

    def signature_strength(self, time_s: float) -> float:
        """Remaining fraction of the pink signature after `time_s` seconds (exp decay)."""
        return math.exp(-self.color_fade * max(0.0, time_s))

    def _static(self) -> _Geometry:
        """The props alone (table, turntable, wall) seen by the fixed camera: cast and shaded once."""
        if self._static_cache is None:
            result = raycast(self.props, self.camera)
            depth = self._in_range(result.depth)
            base = shade(result, self._prop_colors, self.light_direction, self.ambient,
                         self.background).astype(np.float32)
            share = self._ambient_share(result) if self.ambient_sigma > 0 or self.shadow > 0 else None
            self._static_cache = _Geometry(math.nan, result, depth, self._dropout_probability(depth), base,
                                           np.zeros((0, 0, 3), np.float32), (slice(0, 0), slice(0, 0)),
                                           ambient_share=share)
        return self._static_cache

    def _ambient_share(self, result: Any, shadowed: np.ndarray | None = None) -> np.ndarray:
        """(H,W) float32 part of each pixel's Lambert + ambient light that is ambient (1 where no hit).

        shade() lights a face by ambient + (1 - ambient) * max(0, n . l); a shadowed pixel (`shadowed`:
        its fraction of the lamp blocked) keeps the ambient part only.
        """
        lam = np.clip(result.normals @ self.light_direction.astype(np.float32), 0, 1)
        direct = np.float32(1 - self.ambient) * lam
        if shadowed is not None:
            direct = direct * (1 - shadowed)
        share = np.float32(self.ambient) / (np.float32(self.ambient) + direct)
        return np.where(result.hit, share, np.float32(1)).astype(np.float32)

    def _highlight(self, result: Any, object_id: int) -> np.ndarray:
        """(h,w,3) float32 Blinn-Phong highlight (0-255, the lamp's white) on the object's pixels of `result`."""
        out = np.zeros(result.hit.shape + (3,), np.float32)
        sel = result.mesh_ids == object_id
        if not sel.any():
            return out
        n = result.normals[sel]
        view = -result.world_rays()[sel][:, 3:]
        view /= np.linalg.norm(view, axis=1, keepdims=True)
        light = self.light_direction.astype(np.float32)
        half = view + light
        half /= np.maximum(np.linalg.norm(half, axis=1, keepdims=True), 1e-9)
        lobe = np.clip(np.sum(n * half, axis=1), 0, 1) ** np.float32(self.shininess)
        out[sel] = (np.float32(255 * self.specular) * np.where(n @ light > 0, lobe, 0))[:, None]
        return out

    def _lamp_and_shadow(self, result: Any, angle: float, margin: int, base: np.ndarray, signature: np.ndarray,
                         win: tuple[slice, slice], share: np.ndarray | None) -> np.ndarray:
        """Darken, in place, what the turning meshes shadow from the lamp; the new (H,W) ambient share.

        Shadow rays from every surface point in the window of the object and its shadow on the table
        towards the lamp (a directional light, as shade() has it), cast against the object and clamp.
        """
        share = np.ones(result.hit.shape, np.float32) if share is None else share.copy()
        rows, cols = sw = self._object_window(angle, margin, with_shadow=True)
        h, w = rows.stop - rows.start, cols.stop - cols.start
        if h <= 0 or w <= 0:
            return share
        crop = PinholeCamera(w, h, self.camera.fx, self.camera.fy, self.camera.cx - cols.start,
                             self.camera.cy - rows.start, self.camera.world_from_camera)
        local = replace(result, depth=result.depth[sw], hit=result.hit[sw], mesh_ids=result.mesh_ids[sw],
                        triangle_ids=result.triangle_ids[sw], barycentrics=result.barycentrics[sw], camera=crop,
                        rays=camera_rays(crop))
        blocked = np.zeros((h, w), np.float32)
        if self.shadow > 0:
            idx = np.flatnonzero(local.hit)
            normals = local.normals.reshape(-1, 3)[idx]
            origins = local.points.reshape(-1, 3)[idx] + 2e-4 * normals  # off the surface: no self-hit
            rays = np.hstack([origins, np.broadcast_to(self.light_direction.astype(np.float32), origins.shape)])
            lit_side = normals @ self.light_direction.astype(np.float32) > 0  # the far side is dark anyway
            hits = occluded(*self._movers(angle), rays)  # the scene the view's raycast built, cached
            blocked.reshape(-1)[idx] = np.where(hits & lit_side, np.float32(self.shadow), 0)
        new_share = self._ambient_share(local, blocked)
        # The shaded colour scales by (ambient + direct left) / (ambient + direct) = share_before / share_after.
        factor = (self._ambient_share(local) / new_share)[..., None]
        base[sw] *= factor
        if signature.size:
            r0, c0 = win[0].start - rows.start, win[1].start - cols.start
            signature *= factor[r0:r0 + signature.shape[0], c0:c0 + signature.shape[1]]
        share[sw] = new_share
        return share

    def _in_range(self, depth: np.ndarray) -> np.ndarray:
        out = depth.astype(np.float32, copy=True)
        out[(out < self.min_depth) | (out > self.max_depth)] = 0.0
        return out

    def _movers(self, angle: float) -> tuple[list[ObjectMesh], list[np.ndarray]]:
        """The meshes that turn with the turntable (the object, then the clamp if any) and their world poses."""
        meshes, poses = [self.true_mesh], [self.object_pose(angle)]
        if self.clamp is not None:
            meshes.append(self.clamp)
            poses.append(_rotation_z(angle))
        return meshes, poses

    def _object_window(self, angle: float, margin: int, with_shadow: bool = False) -> tuple[slice, slice]:
        """Image rows/cols covering the turning meshes' projection at `angle` (and their shadows on the
        table plane), grown by `margin` pixels."""
        meshes, poses = self._movers(angle)
        pts = np.vstack([m.vertices @ p[:3, :3].T + p[:3, 3] for m, p in zip(meshes, poses)])
        if with_shadow and self.light_direction[2] > 0.05:
            pts = np.vstack([pts, pts - np.outer(pts[:, 2] / self.light_direction[2], self.light_direction)])
        uv, z = self.camera.project(pts)
        i = self.intrinsics
        if not np.all(z > 1e-6):  # the object reaches behind the camera: cast everything
            return slice(0, i.height), slice(0, i.width)
        u0, v0 = np.floor(uv.min(axis=0)).astype(int) - margin
        u1, v1 = np.ceil(uv.max(axis=0)).astype(int) + margin + 1
        u0, u1 = max(0, u0), min(i.width, u1)
        v0, v1 = max(0, v0), min(i.height, v1)
        if u1 <= u0 or v1 <= v0:
            return slice(0, 0), slice(0, 0)
        return slice(v0, v1), slice(u0, u1)

    def geometry(self, angle: float) -> _Geometry:
        """Noise-free ray cast of the scene at turntable angle `angle` (radians), cached for the last angle.

        The props never move: they are cast once. Each angle only casts the object's rays inside
        its projected bounding box and composites them over the props by depth.
        """
        if self._cache is not None and self._cache.angle == angle:
            return self._cache
        static = self._static()
        movers, mover_poses = self._movers(angle)
        n_props = len(self.props)
        margin = self.edge_band + 2  # the edge band and gradients reach this far outside the object
        rows, cols = win = self._object_window(angle, margin)
        s = static.result
        depth_ray = s.depth.copy()
        hit, mesh_ids, tri, bary = s.hit.copy(), s.mesh_ids.copy(), s.triangle_ids.copy(), s.barycentrics.copy()
        h, w = rows.stop - rows.start, cols.stop - cols.start
        if h > 0 and w > 0:
            crop = PinholeCamera(w, h, self.camera.fx, self.camera.fy, self.camera.cx - cols.start,
                                 self.camera.cy - rows.start, self.camera.world_from_camera)
            obj = raycast(movers, crop, poses=mover_poses)
            wins = obj.hit & (~s.hit[win] | (obj.depth < s.depth[win]))
            depth_ray[win] = np.where(wins, obj.depth, s.depth[win])
            hit[win] |= obj.hit
            mesh_ids[win] = np.where(wins, n_props + obj.mesh_ids, s.mesh_ids[win])
            tri[win] = np.where(wins, obj.triangle_ids, s.triangle_ids[win])
            bary[win] = np.where(wins[..., None], obj.barycentrics, s.barycentrics[win])
        result = replace(s, depth=depth_ray, hit=hit, mesh_ids=mesh_ids, triangle_ids=tri, barycentrics=bary,
                         meshes=tuple(self.props) + tuple(movers), poses=tuple(s.poses) + tuple(mover_poses))
        depth = self._in_range(depth_ray)
        base = static.base.copy()
        dropout = static.dropout_probability.copy()
        signature = np.zeros((h, w, 3), np.float32)
        if h > 0 and w > 0:
            # Lambert shading is linear in the vertex colours: shade the window with black paint and
            # with the full pink signature once per angle; every frame mixes them (fade) and scales
            # them (light drift).
            window_result = replace(result, depth=depth_ray[win], hit=hit[win], mesh_ids=mesh_ids[win],
                                    triangle_ids=tri[win], barycentrics=bary[win], camera=crop,
                                    rays=camera_rays(crop))
            clamp_color = [_CLAMP_COLOR] if self.clamp is not None else []
            shaded = lambda obj_colors: shade(window_result, self._prop_colors + [obj_colors] + clamp_color,  # noqa: E731
                                              self.light_direction, self.ambient, self.background).astype(np.float32)
            black = shaded(np.tile(self._black, (self.true_mesh.vertex_count, 1)))
            signature = shaded(self._paint()) - black
            base[win] = black
            if self.specular > 0:  # the interface reflection: on top of the pigment's colour, faded or not
                base[win] += self._highlight(window_result, n_props)
            # Dropouts near the object from a slightly larger window, so edge bands and gradients see
            # the neighbours; pasted back without that border (unless it is the image border).
            # The stereo shadow of the object falls up to `reach` pixels left of it and depends on
            # what lies up to `reach` pixels right of a pixel.
            near = depth[win][depth[win] > 0]
            reach = int(math.ceil(self.intrinsics.fx * self.baseline / near.min())) if near.size else 0
            H, W = depth.shape
            paste = (rows, slice(max(0, cols.start - reach), cols.stop))
            big = (slice(max(0, rows.start - margin), min(H, rows.stop + margin)),
                   slice(max(0, paste[1].start - margin), min(W, cols.stop + reach + margin)))
            local = self._dropout_probability(depth[big], (big[0].start, big[1].start))
            r0, c0 = paste[0].start - big[0].start, paste[1].start - big[1].start
            dropout[paste] = local[r0:r0 + h, c0:c0 + (paste[1].stop - paste[1].start)]
        gain = mixed = None
        if h > 0 and w > 0 and self.grazing_noise > 0:
            theta = np.arccos(np.clip(self.view_cosines(depth[win], (rows.start, cols.start)), 0.0, 1.0))
            gain = 1 + np.float32(self.grazing_noise) * theta ** 2 / np.maximum(np.pi / 2 - theta, 0.05) ** 2
            gain = np.minimum(gain, np.float32(20.0)).astype(np.float32)
        if h > 0 and w > 0 and self.flying_pixels > 0:
            from scipy.ndimage import maximum_filter, minimum_filter

            d = depth[win]
            size = 2 * self.edge_band + 1
            near = minimum_filter(np.where(d > 0, d, np.inf), size=size)
            far = maximum_filter(d, size=size)
            edge = (d > 0) & np.isfinite(near) & (far - near > self.edge_jump)
            mixed = (edge, np.where(edge, near, 0).astype(np.float32), far.astype(np.float32))
        share = static.ambient_share
        if self.shadow > 0 or self.ambient_sigma > 0:
            share = self._lamp_and_shadow(result, angle, margin, base, signature, win, share)
        self._cache = _Geometry(angle, result, depth, dropout, base, signature, win, gain, mixed, share)
        return self._cache

    def _dropout_probability(self, depth: np.ndarray, origin: tuple[int, int] = (0, 0)) -> np.ndarray:
        """Per-pixel probability of no depth: depth edges (stereo matching fails) and grazing surfaces."""
        valid = depth > 0
        jump = np.zeros(depth.shape, dtype=bool)
        dx = np.abs(np.diff(depth, axis=1)) > self.edge_jump
        dy = np.abs(np.diff(depth, axis=0)) > self.edge_jump
        jump[:, 1:] |= dx
        jump[:, :-1] |= dx
        jump[1:, :] |= dy
        jump[:-1, :] |= dy
        if self.edge_band > 1:
            jump = binary_dilation(jump, iterations=self.edge_band - 1)
        p = np.where(jump, self.edge_dropout, 0.0).astype(np.float32)
        cos = self.view_cosines(depth, origin)
        graze = valid & (cos < self.grazing_cos)
        ramp = (self.grazing_cos - cos) / max(self.grazing_cos, 1e-9)
        p = np.maximum(p, np.where(graze, self.grazing_dropout * ramp, 0.0).astype(np.float32))
        p = np.maximum(p, np.float32(self.random_dropout))
        p[~valid | self.stereo_shadow(depth)] = 1.0
        return p

    def stereo_shadow(self, depth: np.ndarray) -> np.ndarray:
        """Pixels the second IR imager (`baseline` to the right) cannot see: no stereo match, no depth.

        A pixel at column u and depth z appears in the right imager at u - fx * baseline / z; it is
        hidden when some pixel to its right (in the same row) lands at or left of that. This makes the
        D4xx's invalid band on the left of near objects, fx * baseline * (1/z_near - 1/z_far) wide.
        """
        if self.baseline <= 0:
            return np.zeros(depth.shape, dtype=bool)
        cols = np.arange(depth.shape[1], dtype=np.float32)[None, :]
        with np.errstate(divide="ignore"):
            shifted = np.where(depth > 0, cols - np.float32(self.intrinsics.fx * self.baseline) / depth, np.inf)
        # Minimum over the pixels strictly to the right: a reversed running minimum, shifted by one.
        right_min = np.full(depth.shape, np.inf, dtype=np.float32)
        right_min[:, :-1] = np.minimum.accumulate(shifted[:, :0:-1], axis=1)[:, ::-1]
        return (depth > 0) & (right_min < shifted - 0.5)

    def view_cosines(self, depth: np.ndarray, origin: tuple[int, int] = (0, 0)) -> np.ndarray:
        """|cos| of the angle between surface normal and viewing ray per pixel, from a depth map (metres).

        `depth` may be a window of the image whose first pixel is (row, col) = `origin`. Normals come
        from the depth map itself (like the stereo matcher sees the surface), which is also far
        cheaper than looking up mesh normals; unreliable only across depth edges.
        """
        i = self.intrinsics
        a = ((np.arange(depth.shape[1], dtype=np.float32) + origin[1] - i.cx) / i.fx)[None, :]
        b = ((np.arange(depth.shape[0], dtype=np.float32) + origin[0] - i.cy) / i.fy)[:, None]
        z_v, z_u = np.gradient(depth.astype(np.float32))
        # dP/du and dP/dv of the camera-frame point P = (a z, b z, z); the normal is their cross product.
        pu = (a * z_u + depth / i.fx, b * z_u, z_u)
        pv = (a * z_v, b * z_v + depth / i.fy, z_v)
        n = (pu[1] * pv[2] - pu[2] * pv[1], pu[2] * pv[0] - pu[0] * pv[2], pu[0] * pv[1] - pu[1] * pv[0])
        n_norm = np.sqrt(n[0] ** 2 + n[1] ** 2 + n[2] ** 2)
        ray_norm = np.sqrt(a * a + b * b + 1.0)
        return np.abs(n[0] * a + n[1] * b + n[2]) / np.maximum(n_norm * ray_norm, 1e-20)

    def _noise(self, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """Per-frame colour noise (H,W,3) and unit depth noise (H,W): random windows of a fixed noise bank.

        Drawing 3.7 M normals per frame costs ~60 ms at 1280x720; a window at a random offset into a
        slightly larger bank costs nothing and is as white within the frame.
        """
        h, w = self.intrinsics.height, self.intrinsics.width
        if self._noise_bank is None:
            bank_rng = np.random.default_rng([self.seed, 0x5EED])
            shape = (h + _NOISE_MARGIN, w + _NOISE_MARGIN)
            color = bank_rng.standard_normal(shape + (3,), dtype=np.float32) * np.float32(self.color_sigma)
            self._noise_bank = (color, bank_rng.standard_normal(shape, dtype=np.float32))
        r, c = rng.integers(0, _NOISE_MARGIN + 1, size=2)
        (r2, c2) = rng.integers(0, _NOISE_MARGIN + 1, size=2)
        return self._noise_bank[0][r:r + h, c:c + w], self._noise_bank[1][r2:r2 + h, c2:c2 + w]

    def render(self, angle: float, frame_index: int = 0, time_s: float | None = None) -> Frame:
        """Colour + aligned depth (mm) at turntable angle `angle` (radians); time_s defaults to frame_index / fps."""
        t = frame_index / self.fps if time_s is None else float(time_s)
        geo = self.geometry(angle)
        rng = np.random.default_rng([self.seed, int(frame_index)])
        strength = self.signature_strength(t)
        brightness = 1.0 + self.light_variation * math.sin(2 * math.pi * t / self.light_period) \
            + self.light_flicker * float(rng.standard_normal())
        color = geo.base.copy()
        if geo.signature.size:
            color[geo.window] += np.float32(strength) * geo.signature
        if self.motion_blur > 1 and geo.signature.size:
            from scipy.ndimage import uniform_filter1d

            color[geo.window] = uniform_filter1d(color[geo.window], self.motion_blur, axis=1)
        ambient = self.view_ambient(angle)
        if ambient != 1.0 and geo.ambient_share is not None:
            color *= (1 + np.float32(ambient - 1) * geo.ambient_share)[..., None]
        if np.any(self.lens_distortion):
            # The lens bends the colour image only: the aligned depth is projected into it with the reported
            # (pinhole) intrinsics, so it stays where the pinhole puts it.
            if self._lens_map is None:
                self._lens_map = lens_source_pixels(self.intrinsics, self.lens_distortion)
            color = _sample_bilinear(color, *self._lens_map)
        color_noise, depth_noise = self._noise(rng)
        if self.color_sigma > 0:
            color += color_noise
        gains = self.view_gains(angle)
        color *= np.float32(brightness) * gains
        color = np.clip(color, 0, 255, out=color).astype(np.uint8)

        # Stereo depth error grows with z^2; quantised to millimetres like the z16 stream.
        z = geo.depth
        sigma = np.float32(self.depth_sigma_ref / self.ref_distance ** 2) * z * z
        if geo.noise_gain is not None:
            sigma[geo.window] *= geo.noise_gain
        noisy = z + sigma * depth_noise
        if geo.mixed is not None:
            edge, near, far = geo.mixed
            fly = edge & (rng.random(edge.shape, dtype=np.float32) < np.float32(self.flying_pixels))
            mix = rng.random(edge.shape, dtype=np.float32)
            noisy[geo.window] = np.where(fly, near + mix * (far - near), noisy[geo.window])
        keep = rng.random(z.shape, dtype=np.float32) >= geo.dropout_probability
        depth = np.where(keep & (noisy > 0), np.rint(noisy / DEPTH_SCALE_M), 0).astype(np.uint16)
        du, dv = self.depth_color_shift
        if du or dv:  # depth registered to colour with an extrinsic error: shifted, the uncovered border empty
            shifted = np.zeros_like(depth)
            H, W = depth.shape
            shifted[max(0, dv):H + min(0, dv), max(0, du):W + min(0, du)] = \
                depth[max(0, -dv):H + min(0, -dv), max(0, -du):W + min(0, -du)]
            depth = shifted
        return Frame(color, depth, t, int(frame_index),
                     {"angle": float(angle), "signature_strength": strength, "brightness": brightness,
                      "view_gains": gains.tolist(), "ambient_gain": ambient})

    def view_gains(self, angle: float) -> np.ndarray:
        """(3,) float32 colour gains of the view at `angle`: auto exposure times auto white balance."""
        if self.exposure_sigma <= 0 and self.white_balance_sigma <= 0:
            return np.ones(3, np.float32)
        rng = np.random.default_rng([self.seed, 0xAE, int(round(math.degrees(angle) * 1000)) % (2 ** 32)])
        exposure = math.exp(self.exposure_sigma * float(rng.standard_normal()))
        wb = np.clip(1 + self.white_balance_sigma * rng.standard_normal(3), 0.5, 1.5)
        return (exposure * wb).astype(np.float32)

    def view_ambient(self, angle: float) -> float:
        """The ambient light's gain in the view at `angle` (1 without `ambient_sigma`)."""
        if self.ambient_sigma <= 0:
            return 1.0
        rng = np.random.default_rng([self.seed, 0xA3B, int(round(math.degrees(angle) * 1000)) % (2 ** 32)])
        return math.exp(self.ambient_sigma * float(rng.standard_normal()))

    def render_views(self, angles: Iterable[float], frames_per_view: int = 1, first_index: int = 0) -> list[Frame]:
        """Frames at each angle (radians), `frames_per_view` consecutive frame indices per angle."""
        frames = []
        index = first_index
        for angle in angles:
            for _ in range(frames_per_view):
                frames.append(self.render(float(angle), index))
                index += 1
        return frames


def _resolve_mesh(spec: ObjectMesh | str | Path, rig_path: Path,
                  check: Callable[[Path], Path] = lambda p: p) -> ObjectMesh:
    """An ObjectMesh from a mesh, a ct_mesh object name or a mesh file path (relative to the rig file; `check`ed)."""
    if isinstance(spec, ObjectMesh):
        return spec
    text = str(spec)
    if text in objects.OBJECT_NAMES:
        return objects.make_object(text)
    path = Path(text)
    if not path.is_absolute() and not path.exists():
        path = rig_path.parent / path
    path = check(path)  # before it is looked at: a refusal must not tell whether it exists
    if not path.exists():
        raise RigError(f"object mesh {text!r} is neither a ct_mesh object ({list(objects.OBJECT_NAMES)}) nor a file")
    return load_mesh(path)


def record_sim_to_realsense_file(rig: SimRig, path: str | Path, angles: Sequence[float],
                                 frames_per_view: int = 1) -> list[Frame]:
    """Render views at `angles` (radians) and write them as a RealSense recording; returns the frames written."""
    frames = rig.render_views(angles, frames_per_view)
    write_realsense_recording(path, frames, rig.intrinsics, fps=max(1, int(round(rig.fps))))
    return frames


def main(argv: Sequence[str] | None = None) -> int:
    """`python -m ct_capture.sim_rig record PATH`: a RealSense recording of a sim scan.

    Its render timings are a benchmark: `python -m ct_eval.bench_sim_rig`.
    """
    import argparse

    parser = argparse.ArgumentParser(prog="python -m ct_capture.sim_rig", description=main.__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    rec = sub.add_parser("record", help="write a RealSense recording (.db3) of views at equal turntable increments")
    rec.add_argument("path", type=Path)
    rec.add_argument("--views", type=int, default=12)
    rec.add_argument("--frames-per-view", type=int, default=1)
    rec.add_argument("--width", type=int, default=1280)
    rec.add_argument("--height", type=int, default=720)
    args = parser.parse_args(argv)
    rig = SimRig.from_yaml(None, width=args.width, height=args.height)
    angles = [2 * math.pi * k / args.views for k in range(args.views)]
    try:
        frames = record_sim_to_realsense_file(rig, args.path, angles, args.frames_per_view)
    except Exception as exc:  # CameraError / RigError: say why, no traceback
        print(f"error: {exc}", file=sys.stderr)
        return 1
    print(f"wrote {len(frames)} frames ({args.views} views) to {args.path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
