"""Report images: selected views, registration overlay, coloured mesh, numbered patches (no GL).

Composed as image mosaics with Pillow: the Reconstruct action's 5 s budget includes the report,
and matplotlib (import, 30 axes, tight layout) took 6-8 s CPU of it at 720p.
"""
from __future__ import annotations

import os

import numpy as np
from PIL import Image, ImageDraw, ImageFont

from ct_mesh.keyframe import label_colors
from ct_mesh.mesh import ObjectMesh
from ct_mesh.render import PinholeCamera, orbit_camera, raycast, shade

from .register import invert, scaled_camera

_CAPTION = 14  # pixels of caption above each tile


def _font(size: int) -> ImageFont.FreeTypeFont | ImageFont.ImageFont:
    return ImageFont.load_default(size=size)


def _tile(image: np.ndarray, width: int) -> Image.Image:
    """The image (H,W,3 uint8) scaled to `width` pixels wide."""
    im = Image.fromarray(np.ascontiguousarray(image))
    return im.resize((width, max(1, round(im.height * width / im.width))), Image.Resampling.BILINEAR)


def _text(draw: ImageDraw.ImageDraw, xy: tuple[float, float], text: str, size: int, fill: str = "black",
          anchor: str = "la", box: bool = False) -> None:
    font = _font(size)
    if box:
        x0, y0, x1, y1 = draw.textbbox(xy, text, font=font, anchor=anchor)
        draw.rectangle((x0 - 2, y0 - 1, x1 + 2, y1 + 1), fill=(0, 0, 0))
    draw.text(xy, text, fill=fill, font=font, anchor=anchor)


def _mosaic(tiles: list[tuple[Image.Image, str]], cols: int, title: list[tuple[str, str]], gap: int = 4
            ) -> Image.Image:
    """Tiles (image, caption) in rows of `cols`, under title lines (text, colour)."""
    w = max(t.width for t, _ in tiles)
    row_h = []
    for r in range(0, len(tiles), cols):
        row_h.append(max(t.height for t, _ in tiles[r:r + cols]) + _CAPTION + gap)
    top = 8 + 16 * len(title)
    out = Image.new("RGB", (cols * (w + gap) + gap, top + sum(row_h)), "white")
    draw = ImageDraw.Draw(out)
    for k, (line, colour) in enumerate(title):
        _text(draw, (gap, 4 + 16 * k), line, 13, colour)
    y = top
    for r, h in enumerate(row_h):
        for c, (t, caption) in enumerate(tiles[r * cols:(r + 1) * cols]):
            x = gap + c * (w + gap)
            _text(draw, (x, y), caption, 11)
            out.paste(t, (x, y + _CAPTION))
        y += h
    return out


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
    tiles = []
    for cam in orbit_cameras(mesh, 4, size):
        im = _tile(render_colored(mesh, label_colors(labels, names), cam, flat=True), size)
        draw = ImageDraw.Draw(im)
        for i, u, v in patch_labels_2d(mesh, components, cam):
            _text(draw, (u, v), f"{i}:{names[i]}" if names[i] != f"patch_{i}" else str(i), 12, "white", "mm",
                  box=True)
        tiles.append((im, ""))
    _mosaic(tiles, 4, [("patches (number: patch_<n> in the keyframe; name them with a labels file)", "black")]
            ).save(path, format="png", compress_level=1)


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


def draw_report(result, path: str | os.PathLike, max_views: int = 12, tile: int = 240) -> None:
    """One PNG: views used, registration overlays, coloured mesh renders, segmented patches, figures."""
    views = result.views[:max_views]
    mesh = result.mesh
    cols = 6
    blank = Image.new("RGB", (1, 1), "white")  # fills a short last row of views
    tiles: list[tuple[Image.Image, str]] = []
    for k in range(0, len(views), cols):  # a row of views, then the same views' registration overlays
        row = views[k:k + cols]
        tiles += [(_tile(v.frame.color[::2, ::2], tile), f"view {v.index}  {np.degrees(v.frame.record.angle):.0f} deg")
                  for v in row]
        tiles += [(blank, "")] * (cols - len(row))
        tiles += [(_tile(_overlay(v.frame.color, mesh, result.intrinsics, v.registration.camera_from_object), tile),
                   f"ICP fit {v.registration.fitness:.2f} rmse {v.registration.inlier_rmse * 1000:.1f} mm")
                  for v in row]
        tiles += [(blank, "")] * (cols - len(row))
    cams = orbit_cameras(mesh, 3, tile)
    colors = result.colored.colors.copy()
    colors[~result.colored.colored] = [0.2, 0.35, 0.8]  # never seen: blue
    tiles += [(_tile(render_colored(mesh, colors, cam), tile), "coloured mesh (blue: unseen)" if k == 0 else "")
              for k, cam in enumerate(cams)]
    labels = result.patches.labels
    for k, cam in enumerate(cams):
        im = _tile(render_colored(mesh, label_colors(labels, result.patches.names), cam, flat=True), tile)
        draw = ImageDraw.Draw(im)
        for i, u, v in patch_labels_2d(mesh, [np.flatnonzero(labels == j) for j in range(len(result.patches.names))],
                                       cam):
            _text(draw, (u, v), result.patches.names[i], 11, "white", "mm", box=True)
        tiles.append((im, "patches" if k == 0 else ""))
    q = result.quality()
    title = [(f"{result.trial_id} {result.keyframe_name}: {len(views)} views, coloured "
              f"{q['colored_vertex_fraction']:.0%} ({q['color_method']}), activated {q['activated_fraction']:.1%}, "
              f"{q['patch_count']} patches, {result.timings.get('total', 0):.1f} s", "black")]
    title += [(f"WARNING: {w}", "darkred") for w in q["warnings"]]
    _mosaic(tiles, cols, title).save(path, format="png", compress_level=1)  # zlib level 6 took 0.3 s
