"""Report images: selected views, registration overlay, coloured mesh, numbered patches (no GL)."""
from __future__ import annotations

import os

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ct_mesh.keyframe import label_colors  # noqa: E402
from ct_mesh.mesh import ObjectMesh  # noqa: E402
from ct_mesh.render import PinholeCamera, orbit_camera, raycast, shade  # noqa: E402

from .register import invert, scaled_camera  # noqa: E402


def orbit_cameras(mesh: ObjectMesh, count: int = 4, size: int = 320, elevation: float = 0.5) -> list[PinholeCamera]:
    """Cameras around the mesh (object frame, +z up) at equal azimuths."""
    return [orbit_camera(mesh, azimuth=0.4 + 2 * np.pi * k / count, elevation=elevation, size=size)
            for k in range(count)]


def render_colored(mesh: ObjectMesh, colors: np.ndarray, camera: PinholeCamera, flat: bool = False) -> np.ndarray:
    """A shaded (or flat, for patch colours) image (H,W,3) uint8 of the vertex-coloured mesh."""
    res = raycast(mesh, camera)
    cols = np.asarray(colors)
    if cols.dtype != np.uint8:
        cols = np.clip(np.round(cols * 255), 0, 255).astype(np.uint8)
    return shade(res, [cols], ambient=0.85 if flat else 0.35)


def patch_labels_2d(mesh: ObjectMesh, components: list[np.ndarray],
                    camera: PinholeCamera) -> list[tuple[int, float, float]]:
    """(component number, u, v) for components whose most central vertex is visible from the camera."""
    res = raycast(mesh, camera)
    depth = np.asarray(res.depth)
    T = invert(np.asarray(camera.world_from_camera))
    out = []
    for i, c in enumerate(components):
        p = mesh.vertices[c]
        centre = p[np.argmin(np.linalg.norm(p - p.mean(axis=0), axis=1))]
        q = T[:3, :3] @ centre + T[:3, 3]
        if q[2] <= 0:
            continue
        u = camera.fx * q[0] / q[2] + camera.cx
        v = camera.fy * q[1] / q[2] + camera.cy
        iu, iv = int(round(u)), int(round(v))
        if 0 <= iu < camera.width and 0 <= iv < camera.height and depth[iv, iu] > 0 \
                and q[2] <= depth[iv, iu] + 0.004:
            out.append((i, u, v))
    return out


def draw_patch_image(mesh: ObjectMesh, components: list[np.ndarray], names: list[str],
                     path: str | os.PathLike, size: int = 360) -> None:
    """An image of the patches from four sides with their numbers (to help write a labels file)."""
    labels = np.full(len(mesh.vertices), -1)
    for i, c in enumerate(components):
        labels[c] = i
    cams = orbit_cameras(mesh, 4, size)
    fig, axes = plt.subplots(1, 4, figsize=(16, 4.4))
    for ax, cam in zip(axes, cams):
        ax.imshow(render_colored(mesh, label_colors(labels, names), cam, flat=True))
        for i, u, v in patch_labels_2d(mesh, components, cam):
            ax.text(u, v, f"{i}:{names[i]}" if names[i] != f"patch_{i}" else str(i), color="white",
                    fontsize=9, ha="center", va="center", weight="bold",
                    bbox=dict(facecolor="black", alpha=0.6, pad=1.5, edgecolor="none"))
        ax.axis("off")
    fig.suptitle("patches (number: patch_<n> in the keyframe; name them with a labels file)")
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)


def _overlay(image: np.ndarray, mesh: ObjectMesh, intr, camera_from_object: np.ndarray) -> np.ndarray:
    """The colour image with the registered mesh's silhouette tinted green and its outline drawn."""
    cam = scaled_camera(intr, invert(camera_from_object), 0.5)
    hit = np.asarray(raycast(mesh, cam).hit)
    img = image[::2, ::2][: hit.shape[0], : hit.shape[1]].astype(np.float64)
    h, w = min(img.shape[0], hit.shape[0]), min(img.shape[1], hit.shape[1])
    img, hit = img[:h, :w], hit[:h, :w]
    edge = hit & ~(np.roll(hit, 1, 0) & np.roll(hit, -1, 0) & np.roll(hit, 1, 1) & np.roll(hit, -1, 1))
    img[hit] = 0.65 * img[hit] + 0.35 * np.array([0, 255, 0])
    img[edge] = [0, 255, 0]
    return img.astype(np.uint8)


def draw_report(result, path: str | os.PathLike, max_views: int = 12) -> None:
    """One PNG: views used, registration overlays, coloured mesh renders, segmented patches, figures."""
    views = result.views[:max_views]
    mesh = result.mesh
    cols = 6
    view_rows = int(np.ceil(len(views) / cols))
    rows = 2 * view_rows + 2
    fig = plt.figure(figsize=(cols * 3.0, rows * 2.0 + 0.6))
    gs = fig.add_gridspec(rows, cols)
    for k, v in enumerate(views):
        ax = fig.add_subplot(gs[k // cols, k % cols])
        ax.imshow(v.frame.color[::2, ::2])
        ax.set_title(f"view {v.index}  {np.degrees(v.frame.record.angle):.0f} deg", fontsize=8)
        ax.axis("off")
        ax = fig.add_subplot(gs[view_rows + k // cols, k % cols])
        ax.imshow(_overlay(v.frame.color, mesh, result.intrinsics, v.registration.camera_from_object))
        ax.set_title(f"ICP fit {v.registration.fitness:.2f} rmse {v.registration.inlier_rmse * 1000:.1f} mm",
                     fontsize=8)
        ax.axis("off")
    cams = orbit_cameras(mesh, 3, 300)
    colors = result.colored.colors.copy()
    colors[~result.colored.colored] = [0.2, 0.35, 0.8]  # never seen: blue
    for k, cam in enumerate(cams):
        ax = fig.add_subplot(gs[rows - 2:, k])
        ax.imshow(render_colored(mesh, colors, cam))
        ax.set_title("coloured mesh (blue: unseen)" if k == 0 else "", fontsize=8)
        ax.axis("off")
    labels = result.patches.labels
    for k, cam in enumerate(cams):
        ax = fig.add_subplot(gs[rows - 2:, 3 + k])
        ax.imshow(render_colored(mesh, label_colors(labels, result.patches.names), cam, flat=True))
        for i, u, v in patch_labels_2d(mesh, [np.flatnonzero(labels == j) for j in range(len(result.patches.names))],
                                       cam):
            ax.text(u, v, result.patches.names[i], color="white", fontsize=7, ha="center", va="center",
                    bbox=dict(facecolor="black", alpha=0.6, pad=1, edgecolor="none"))
        ax.set_title("patches" if k == 0 else "", fontsize=8)
        ax.axis("off")
    q = result.quality()
    fig.suptitle(f"{result.trial_id} {result.keyframe_name}: {len(views)} views, coloured "
                 f"{q['colored_vertex_fraction']:.0%} ({q['color_method']}), activated {q['activated_fraction']:.1%}, "
                 f"{q['patch_count']} patches, {result.timings.get('total', 0):.1f} s"
                 + "".join(f"\nWARNING: {w}" for w in q["warnings"]),
                 fontsize=10, color="darkred" if q["warnings"] else "black")
    fig.tight_layout()
    fig.savefig(path, dpi=70, format="png")
    plt.close(fig)
