"""Vertex colours on the CAD mesh from the registered RGB-D views (paper IV.B, colour map step).

Two methods over the views' RGB-D images, the ICP extrinsics (camera_from_object) and the colour
intrinsics:
- "projection" (default): the visibility-weighted projection average, each vertex the mean of the
  colours it projects to in the views that see it, weighted by cos^2 of the viewing angle;
- "rigid" / "non_rigid": Open3D's Color Map Optimization (Zhou & Koltun 2014), the paper's method,
  `run_rigid_optimizer` / `run_non_rigid_optimizer`. It also refines the camera poses, which helps
  when registration is off by more than the ICP here achieves; on the sim rig it blurred patch
  boundaries (IoU 0.86-0.99 vs 1.00) and took 7-10 s vs 0.2-0.7 s at 720p (docs/reconstruction.md).
  When it fails, or its colours disagree with the views, the projection average is used and a note says so.

Always computed: per-view vertex visibility (front-facing, first hit of a raycast of the mesh from
the view's camera, and agreeing with the measured depth), which says which vertices got colour.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import open3d as o3d

from ct_mesh.mesh import ObjectMesh
from ct_mesh.render import PinholeCamera, raycast

from .register import invert, scaled_camera
from .segment import Intrinsics, ReconstructionError


@dataclass
class ColorOptions:
    """Colour mapping parameters; lengths in metres."""

    # "projection": visibility-weighted projection average (default: sharper patch boundaries and 10-40x
    # faster on the sim rig, docs/reconstruction.md); "rigid" / "non_rigid": Open3D Color Map Optimization
    method: str = "projection"
    iterations: int = 30                # optimizer iterations (0: Open3D's weighted colour assignment only)
    depth_tolerance: float = 0.006      # a vertex is visible if its depth agrees with the raycast and the image
    min_facing_cos: float = 0.25        # vertices seen more obliquely than ~75 deg take no colour
    image_margin: int = 6               # pixels at the image border are not used
    visibility_scale: float = 0.5       # raycast resolution (fraction of the image)
    max_depth: float = 1.5
    max_disagreement: float = 0.2       # median |optimizer - projection| colour above: fall back
    # Auto exposure and white balance change between views: scale each view's channels so the
    # vertices it shares with the other views agree (gains with geometric mean 1 over the views).
    normalize_views: bool = True
    # Colour-depth misalignment (a depth-to-colour extrinsic error): the colour pixel of each vertex
    # is searched within this many pixels of its projection, one shift for the whole scan, the one
    # that puts the colour images' strongest edges on the registered mesh's outline (0: off).
    max_pixel_shift: int = 4
    # A view whose colours of shared vertices differ from the consensus by more than this many times the
    # views' median difference (and by at least outlier_view_min, colour 0..1) is left out.
    outlier_view_ratio: float = 3.0
    outlier_view_min: float = 0.05
    # ... and so is a view whose brightness gain to agree with the others is beyond this factor either way:
    # auto exposure moves a few tens of percent (exposure_sigma 0.1-0.3), a gain of 3 is a failed frame
    # (and a large gain would hide it: an inverted or washed-out view divided by 10 matches black paint)
    max_view_gain: float = 3.0


@dataclass
class ColoredMesh:
    """Vertex colours (V,3 float 0..1) and which vertices any view saw."""

    colors: np.ndarray
    colored: np.ndarray                  # (V,) bool: visible in at least one view
    view_counts: np.ndarray              # (V,) int: views that saw each vertex
    method: str                          # what produced the colours
    notes: list[str] = field(default_factory=list)
    # per input view: (vertex indices it coloured, their colours after its gains); empty for a rejected view
    view_colors: list[tuple[np.ndarray, np.ndarray]] = field(default_factory=list)
    rejected_views: dict[int, str] = field(default_factory=dict)  # position in the input views -> why

    @property
    def colored_fraction(self) -> float:
        """Fraction of mesh vertices that received colour from some view."""
        return float(self.colored.mean())


def to_open3d(mesh: ObjectMesh, colors: np.ndarray | None = None) -> o3d.geometry.TriangleMesh:
    """Open3D TriangleMesh of an ObjectMesh (with vertex normals and optional colours)."""
    m = mesh.to_open3d()
    m.vertex_normals = o3d.utility.Vector3dVector(np.array(mesh.vertex_normals, dtype=np.float64))
    if colors is not None:
        m.vertex_colors = o3d.utility.Vector3dVector(np.clip(colors, 0, 1))
    return m


def _bilinear(img: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    h, w = img.shape[:2]
    u0 = np.clip(np.floor(u).astype(np.int64), 0, w - 2)
    v0 = np.clip(np.floor(v).astype(np.int64), 0, h - 2)
    a, b = (u - u0)[:, None], (v - v0)[:, None]
    im = img.reshape(h, w, -1)  # gather first, convert the samples only: the colour-shift search calls this ~400 times
    return ((1 - a) * (1 - b) * im[v0, u0] + a * (1 - b) * im[v0, u0 + 1]
            + (1 - a) * b * im[v0 + 1, u0] + a * b * im[v0 + 1, u0 + 1])


def vertex_visibility(mesh: ObjectMesh, depth_m: np.ndarray, intr: Intrinsics, camera_from_object: np.ndarray,
                      opts: ColorOptions) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per vertex: visible (bool), pixel u, v, and the viewing cosine, for one registered view."""
    R, t = camera_from_object[:3, :3], camera_from_object[:3, 3]
    pc = mesh.vertices @ R.T + t
    z = pc[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = intr.fx * pc[:, 0] / z + intr.cx
        v = intr.fy * pc[:, 1] / z + intr.cy
    m = opts.image_margin
    ok = ((z > 0.05) & (z < opts.max_depth) & (u >= m) & (u <= intr.width - 1 - m)
          & (v >= m) & (v <= intr.height - 1 - m))
    n_cam = mesh.vertex_normals @ R.T
    view_dir = -pc / np.linalg.norm(pc, axis=1, keepdims=True)
    cos = np.sum(n_cam * view_dir, axis=1)
    ok &= cos >= opts.min_facing_cos
    # first hit of the mesh itself (self-occlusion), at reduced resolution
    cam = scaled_camera(intr, invert(camera_from_object), opts.visibility_scale)
    rc = raycast(mesh, cam)
    rd = np.asarray(rc.depth)
    s = cam.width / intr.width
    iu = np.clip(np.round((u[ok] + 0.5) * s - 0.5).astype(np.int64), 0, cam.width - 1)
    iv = np.clip(np.round((v[ok] + 0.5) * s - 0.5).astype(np.int64), 0, cam.height - 1)
    idx = np.flatnonzero(ok)
    ray_depth = rd[iv, iu]
    ok[idx] &= (ray_depth > 0) & (z[idx] <= ray_depth + opts.depth_tolerance)
    # and the measured depth agrees (registration error, flying pixels, occluders)
    idx = np.flatnonzero(ok)
    du = np.clip(np.round(u[idx]).astype(np.int64), 0, intr.width - 1)
    dv = np.clip(np.round(v[idx]).astype(np.int64), 0, intr.height - 1)
    meas = depth_m[dv, du]
    ok[idx] &= (meas > 0) & (np.abs(meas - z[idx]) <= opts.depth_tolerance)
    return ok, u, v, cos


def _outline_band(mesh: ObjectMesh, intr: Intrinsics, camera_from_object: np.ndarray, margin: int
                  ) -> tuple[np.ndarray, np.ndarray] | None:
    """Pixels (rows, cols) of a 2 px band straddling the registered mesh's outline in one view (full resolution)."""
    from scipy.ndimage import binary_dilation, binary_erosion

    pc = mesh.vertices @ camera_from_object[:3, :3].T + camera_from_object[:3, 3]
    if not np.all(pc[:, 2] > 0.05):
        return None
    u = intr.fx * pc[:, 0] / pc[:, 2] + intr.cx
    v = intr.fy * pc[:, 1] / pc[:, 2] + intr.cy
    c0, c1 = int(np.floor(u.min())) - margin, int(np.ceil(u.max())) + margin + 1
    r0, r1 = int(np.floor(v.min())) - margin, int(np.ceil(v.max())) + margin + 1
    if c0 < 0 or r0 < 0 or c1 > intr.width or r1 > intr.height:
        return None  # the outline leaves the image: its edge there is the image border, not the object's
    crop = PinholeCamera(c1 - c0, r1 - r0, intr.fx, intr.fy, intr.cx - c0, intr.cy - r0,
                         invert(camera_from_object))
    mask = np.asarray(raycast(mesh, crop).hit)
    band = binary_dilation(mask) & ~binary_erosion(mask)
    rows, cols = np.nonzero(band)
    return rows + r0, cols + c0


def color_shift(mesh: ObjectMesh, colors_rgb: list[np.ndarray], intr: Intrinsics, extrinsics: list[np.ndarray],
                radius: int) -> tuple[float, float]:
    """The colour-depth misalignment (du, dv) in pixels, |du|, |dv| <= radius: colour of a vertex is at its
    depth-registered projection + (du, dv).

    The registered mesh's outline follows the depth; the object's outline in the colour image is where
    the colour changes most (black paint against table, disk or wall). The shift that puts the most
    colour gradient on the outline, summed over the views (integer search, then a parabola per axis
    for the sub-pixel part). The views' colour agreement cannot tell it on a surface of revolution
    about the turntable axis: there a sideways shift looks like a turn, the same in every view.
    """
    from scipy.ndimage import sobel

    k = np.arange(-radius, radius + 1)
    score = np.zeros((len(k), len(k)))  # [dv, du]
    for img, T in zip(colors_rgb, extrinsics):
        band = _outline_band(mesh, intr, T, radius + 2)
        if band is None or len(band[0]) == 0:
            continue
        rows, cols = band
        r0, r1 = rows.min() - radius - 1, rows.max() + radius + 2
        c0, c1 = cols.min() - radius - 1, cols.max() + radius + 2
        grey = img[r0:r1, c0:c1].astype(np.float32).mean(axis=2)
        grad = np.hypot(sobel(grey, axis=0), sobel(grey, axis=1))
        for i, dv in enumerate(k):
            for j, du in enumerate(k):
                score[i, j] += float(grad[rows - r0 + dv, cols - c0 + du].mean())
    if not score.any():
        return 0.0, 0.0
    i, j = np.unravel_index(int(np.argmax(score)), score.shape)

    def vertex(a: float, b: float, c: float) -> float:  # offset of a parabola's peak through 3 samples
        d = a - 2 * b + c
        return float(np.clip(0.5 * (a - c) / d, -0.5, 0.5)) if d < 0 else 0.0

    du = float(k[j]) + (vertex(score[i, j - 1], score[i, j], score[i, j + 1]) if 0 < j < len(k) - 1 else 0.0)
    dv = float(k[i]) + (vertex(score[i - 1, j], score[i, j], score[i + 1, j]) if 0 < i < len(k) - 1 else 0.0)
    return du, dv


def view_gains(samples: list[tuple[np.ndarray, np.ndarray, np.ndarray]], vertex_count: int,
               iterations: int = 3) -> np.ndarray:
    """(views, 3) per-channel gains making each view's vertex colours agree with the others' (median log ratio)."""
    gains = np.ones((len(samples), 3))
    for _ in range(iterations):
        logs = np.full((len(samples), vertex_count, 3), np.nan)
        for k, ((idx, _, c), g) in enumerate(zip(samples, gains)):
            logs[k, idx] = np.log(np.maximum(c / g, 1e-3))
        shared = np.sum(np.isfinite(logs[:, :, 0]), axis=0) >= 2
        ref = np.nanmedian(logs[:, shared], axis=0)
        for k in range(len(samples)):
            d = logs[k, shared] - ref
            ok = np.isfinite(d[:, 0])
            if ok.sum() >= 50:  # too little overlap: leave the view as it is
                gains[k] *= np.exp(np.median(d[ok], axis=0))
        gains /= np.exp(np.mean(np.log(gains), axis=0))
    return gains


def projection_colors(mesh: ObjectMesh, colors_rgb: list[np.ndarray], depths_m: list[np.ndarray],
                      intr: Intrinsics, extrinsics: list[np.ndarray], opts: ColorOptions
                      ) -> tuple[np.ndarray, np.ndarray, tuple[float, float], list[tuple[np.ndarray, np.ndarray]],
                                 dict[int, str]]:
    """Visibility-weighted projection average: colours (V,3) 0..1, per-vertex view counts, colour pixel shift,
    per view (vertex indices, gain-corrected colours) and the views rejected as outliers (position -> why)."""
    V = len(mesh.vertices)
    looks = []
    for img, dep, T in zip(colors_rgb, depths_m, extrinsics):
        ok, u, v, cos = vertex_visibility(mesh, dep, intr, T, opts)
        idx = np.flatnonzero(ok)
        looks.append((img, idx, cos[idx] ** 2, u[idx], v[idx]))
    shift = color_shift(mesh, colors_rgb, intr, extrinsics, opts.max_pixel_shift) if opts.max_pixel_shift > 0 \
        else (0.0, 0.0)
    samples = [(idx, w, _bilinear(img, u + shift[0], v + shift[1]) / 255.0) for img, idx, w, u, v in looks]
    gains = view_gains(samples, V) if opts.normalize_views and len(samples) > 1 else np.ones((len(samples), 3))
    corrected = [(idx, w, c / g) for (idx, w, c), g in zip(samples, gains)]
    cols, counts = _average(corrected, V)
    rejected = _outlier_views(corrected, cols, counts, opts, gains)
    if rejected:
        cols, counts = _average([x for k, x in enumerate(corrected) if k not in rejected], V)
    views = [(idx, c) if k not in rejected else (np.zeros(0, np.int64), np.zeros((0, 3)))
             for k, (idx, _, c) in enumerate(corrected)]
    return cols, counts, shift, views, rejected


def _average(samples: list[tuple[np.ndarray, np.ndarray, np.ndarray]], vertex_count: int
             ) -> tuple[np.ndarray, np.ndarray]:
    """Weighted mean colour per vertex over the views' (indices, weights, colours), and the view counts."""
    acc = np.zeros((vertex_count, 3))
    wsum = np.zeros(vertex_count)
    counts = np.zeros(vertex_count, dtype=np.int64)
    for idx, w, c in samples:
        acc[idx] += w[:, None] * c
        wsum[idx] += w
        counts[idx] += 1
    cols = np.zeros((vertex_count, 3))
    seen = wsum > 0
    cols[seen] = acc[seen] / wsum[seen, None]
    return cols, counts


def _outlier_views(samples: list[tuple[np.ndarray, np.ndarray, np.ndarray]], consensus: np.ndarray,
                   counts: np.ndarray, opts: ColorOptions, gains: np.ndarray | None = None) -> dict[int, str]:
    """Views whose colours of shared vertices differ from the consensus far more than the other views' do,
    or that needed an implausible brightness gain to agree (`gains`: (views, 3) from `view_gains`).

    A view registered wrongly, or with a glare, a shadow or an occluder the others lack, would paint its
    error onto every vertex it sees; it is left out (at most a quarter of the views, worst first).
    """
    if len(samples) < 4:
        return {}
    brightness = np.zeros(len(samples))
    if gains is not None:  # each view's mean log gain against the other views' median
        lg = np.mean(np.log(np.maximum(gains, 1e-9)), axis=1)
        brightness = np.array([lg[k] - np.median(np.delete(lg, k)) for k in range(len(lg))])
    err = np.full(len(samples), np.nan)
    for k, (idx, _, c) in enumerate(samples):
        shared = counts[idx] >= 2
        if shared.sum() >= 50:
            err[k] = float(np.median(np.max(np.abs(c[shared] - consensus[idx[shared]]), axis=1)))
    typical = float(np.nanmedian(err)) if np.isfinite(err).any() else 0.0
    limit = max(opts.outlier_view_ratio * typical, opts.outlier_view_min)
    over_gain = np.abs(brightness) - np.log(opts.max_view_gain)
    badness = np.maximum(np.nan_to_num(err / max(limit, 1e-9), nan=0.0) - 1, over_gain)
    out: dict[int, str] = {}
    for k in np.argsort(-badness)[: len(samples) // 4]:
        if over_gain[k] > 0:
            out[int(k)] = (f"its brightness is {np.exp(brightness[k]):.2g} x the other views' (more than the "
                           f"{opts.max_view_gain:g} x auto exposure could explain: a failed or washed-out frame)")
        elif np.isfinite(err[k]) and err[k] > limit:
            out[int(k)] = (f"its colours differ from the other views' by a median of {err[k]:.3f} "
                           f"({err[k] / max(typical, 1e-9):.1f} x the views' median {typical:.3f})")
    return out


def _run_optimizer(mesh: ObjectMesh, colors_rgb: list[np.ndarray], depths_m: list[np.ndarray], intr: Intrinsics,
                   extrinsics: list[np.ndarray], opts: ColorOptions) -> np.ndarray:
    cm = o3d.pipelines.color_map
    rgbds = []
    for img, dep in zip(colors_rgb, depths_m):
        rgbds.append(o3d.geometry.RGBDImage.create_from_color_and_depth(
            o3d.geometry.Image(np.ascontiguousarray(img, dtype=np.uint8)),
            o3d.geometry.Image(np.ascontiguousarray(dep, dtype=np.float32)),
            depth_scale=1.0, depth_trunc=opts.max_depth, convert_rgb_to_intensity=False))
    traj = o3d.camera.PinholeCameraTrajectory()
    params = []
    for T in extrinsics:
        p = o3d.camera.PinholeCameraParameters()
        p.intrinsic = o3d.camera.PinholeCameraIntrinsic(int(intr.width), int(intr.height), float(intr.fx),
                                                        float(intr.fy), float(intr.cx), float(intr.cy))
        p.extrinsic = np.asarray(T, dtype=np.float64)
        params.append(p)
    traj.parameters = params
    common = dict(maximum_iteration=opts.iterations, maximum_allowable_depth=opts.max_depth,
                  depth_threshold_for_visibility_check=opts.depth_tolerance,
                  image_boundary_margin=opts.image_margin, invisible_vertex_color_knn=0)
    with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
        if opts.method == "non_rigid":
            out, _ = cm.run_non_rigid_optimizer(to_open3d(mesh), rgbds, traj, cm.NonRigidOptimizerOption(**common))
        else:
            out, _ = cm.run_rigid_optimizer(to_open3d(mesh), rgbds, traj, cm.RigidOptimizerOption(**common))
    cols = np.asarray(out.vertex_colors)
    if cols.shape != (len(mesh.vertices), 3):
        raise RuntimeError(f"optimizer returned {cols.shape} colours for {len(mesh.vertices)} vertices")
    return cols


def color_mesh(mesh: ObjectMesh, colors_rgb: list[np.ndarray], depths_m: list[np.ndarray], intr: Intrinsics,
               extrinsics: list[np.ndarray], opts: ColorOptions | None = None) -> ColoredMesh:
    """Colour the mesh's vertices from registered views (RGB uint8 images, depth metres, camera_from_object)."""
    opts = opts or ColorOptions()
    if not colors_rgb:
        raise ReconstructionError("no views to colour the mesh from")
    proj, counts, shift, views, rejected = projection_colors(mesh, colors_rgb, depths_m, intr, extrinsics, opts)
    colored = counts > 0
    if not colored.any():
        raise ReconstructionError("no mesh vertex is visible in any view: the registration is wrong")
    notes: list[str] = []
    if max(abs(shift[0]), abs(shift[1])) >= 0.25:
        notes.append(f"colour taken {shift[0]:+.1f} / {shift[1]:+.1f} px (u / v) from the depth projection: the "
                     "object's outline in the colour images lies there (colour-depth misalignment)")
    if opts.method == "projection":
        return ColoredMesh(proj, colored, counts, "projection", notes, views, rejected)
    try:
        opt = _run_optimizer(mesh, colors_rgb, depths_m, intr, extrinsics, opts)
    except Exception as exc:  # the optimizer is a C++ black box: any failure means use the fallback
        notes.append(f"Open3D colour map optimizer failed ({exc}); used the visibility-weighted projection average")
        return ColoredMesh(proj, colored, counts, "projection", notes, views, rejected)
    if not np.all(np.isfinite(opt)):
        notes.append("Open3D colour map optimizer returned non-finite colours; used the projection average")
        return ColoredMesh(proj, colored, counts, "projection", notes, views, rejected)
    diff = float(np.median(np.abs(opt[colored] - proj[colored])))
    if diff > opts.max_disagreement:
        notes.append(f"Open3D colour map optimizer colours disagree with the views (median difference {diff:.2f});"
                     " used the projection average")
        return ColoredMesh(proj, colored, counts, "projection", notes, views, rejected)
    # the optimizer colours where it saw the vertex; our visibility decides what counts as coloured
    opt_seen = np.any(opt > 0, axis=1)
    cols = np.where((colored & opt_seen)[:, None], opt, proj)
    return ColoredMesh(cols, colored, counts, f"open3d_{opts.method}", notes, views, rejected)
