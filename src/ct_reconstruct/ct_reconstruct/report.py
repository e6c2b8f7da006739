"""Report images: selected views, registration overlay, coloured mesh, numbered patches (no GL).

Composed as image mosaics with Pillow: the Reconstruct action's 5 s budget includes the report,
and matplotlib (import, 30 axes, tight layout) took 6-8 s CPU of it at 720p.
"""
from __future__ import annotations

import os
import textwrap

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


def _text(draw: ImageDraw.ImageDraw, xy: tuple[float, float], text: str, size: int, fill: str = "black") -> None:
    draw.text(xy, text, fill=fill, font=_font(size))


def _labels(draw: ImageDraw.ImageDraw, items: list[tuple[str, float, float]], size: int, width: int) -> None:
    """Names (text, u, v) beside their points with a leader line, moved down until they do not overlap:
    on the patches' centres they covered the small patches and each other (the box's three pads)."""
    font = _font(size)
    placed: list[tuple[float, float, float, float]] = []
    for text, u, v in sorted(items, key=lambda t: t[2]):
        tw = draw.textlength(text, font=font)
        x = u + 10 if u + 10 + tw + 4 <= width else u - 10 - tw  # to the right, else to the left
        y = v - size / 2
        for _ in range(20):
            box = (x - 2, y - 1, x + tw + 2, y + size + 1)
            if not any(box[0] < b[2] and b[0] < box[2] and box[1] < b[3] and b[1] < box[3] for b in placed):
                break
            y += size + 3
        placed.append(box)
        draw.line((u, v, x if x > u else x + tw, y + size / 2), fill="black", width=1)
        draw.ellipse((u - 2, v - 2, u + 2, v + 2), fill="black")
        draw.rectangle(box, fill=(0, 0, 0))
        draw.text((x, y), text, fill="white", font=font)


def _mosaic(tiles: list[tuple[Image.Image, str]], cols: int, title: list[tuple[str, str]], gap: int = 4
            ) -> Image.Image:
    """Tiles (image, caption) in rows of `cols`, under title lines (text, colour)."""
    w = max(t.width for t, _ in tiles)
    row_h = []
    for r in range(0, len(tiles), cols):
        row_h.append(max(t.height for t, _ in tiles[r:r + cols]) + _CAPTION + gap)
    width = cols * (w + gap) + gap
    # long lines (the warnings) wrapped to the image's width: cut off they lost their advice
    per_line = max(20, int((width - 2 * gap) / _font(13).getlength("n")))
    title = [(part, colour) for line, colour in title
             for part in textwrap.wrap(line, per_line, subsequent_indent="    ") or [""]]
    top = 8 + 16 * len(title)
    out = Image.new("RGB", (width, top + sum(row_h)), "white")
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
        _labels(draw, [(f"{i}:{names[i]}" if names[i] != f"patch_{i}" else str(i), u, v)
                       for i, u, v in patch_labels_2d(mesh, components, cam)], 12, im.width)
        tiles.append((im, ""))
    _mosaic(tiles, 4, [("patches (number: patch_<n> in the keyframe; name them with a labels file)", "black")]
            ).save(path, format="png", compress_level=1)


def _overlay(image: np.ndarray, mesh: ObjectMesh, intr, camera_from_object: np.ndarray,
             width: int) -> np.ndarray:
    """The colour image with the registered mesh's silhouette tinted green and its outline drawn, about
    `width` pixels wide (raycast at the tile's resolution: at half the image it was 40 % of the report's time)."""
    step = max(1, image.shape[1] // width)
    cam = scaled_camera(intr, invert(camera_from_object), 1.0 / step)
    hit = np.asarray(raycast(mesh, cam).hit)
    img = image[::step, ::step][: hit.shape[0], : hit.shape[1]].astype(np.float64)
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
        tiles += [(_tile(_overlay(v.frame.color, mesh, result.intrinsics, v.registration.camera_from_object, tile),
                          tile),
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
        _labels(draw, [(result.patches.names[i], u, v) for i, u, v in patch_labels_2d(
            mesh, [np.flatnonzero(labels == j) for j in range(len(result.patches.names))], cam)], 11, im.width)
        tiles.append((im, "patches" if k == 0 else ""))
    q = result.quality()
    title = [(f"{result.trial_id} {result.keyframe_name}: {len(views)} views, coloured "
              f"{q['colored_vertex_fraction']:.0%} ({q['color_method']}), activated {q['activated_fraction']:.1%}, "
              f"{q['patch_count']} patches, {result.timings.get('total', 0):.1f} s", "black")]
    title += [(f"WARNING: {w}", "darkred") for w in q["warnings"]]
    _mosaic(tiles, cols, title).save(path, format="png", compress_level=1)  # zlib level 6 took 0.3 s
