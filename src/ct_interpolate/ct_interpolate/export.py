"""Time-series export of an Interpolation: series.npz + series.json + one coloured PLY per frame.

Formats (specified in docs/interpolation.md):
- `series.npz` (numpy, compressed): membership bit-packed per frame and patch, plus per frame and
  patch the root, centroid, normal, area, flags and the boundary vertex cycles (ragged, with offsets).
- `series.json`: metadata (mesh identity, frame rate, keyframe times, labels, events, options,
  timings) and a per-frame summary of every patch (root, centroid, normal, area).
- `frames/frame_NNNNN.ply`: the object mesh coloured by patch, viewable in any mesh viewer.
"""
from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ct_mesh.keyframe import NO_CONTACT_COLOR, label_color, label_rgb8
from ct_mesh.mesh import ObjectMesh, save_mesh

from .core import ContactFrame, Interpolation

FORMAT_NAME = "ct-contact-series"
FORMAT_VERSION = 1
NPZ_NAME = "series.npz"
JSON_NAME = "series.json"
FRAMES_DIR = "frames"


class SeriesFileError(ValueError):
    """A series directory that cannot be read (the message names the file)."""


def frame_colors(mesh: ObjectMesh, frame: ContactFrame, labels: list[str]) -> np.ndarray:
    """(V,3) uint8 vertex colours: grey off-contact, the label colour on each patch, dark on PB."""
    colors = np.tile(NO_CONTACT_COLOR, (len(mesh.vertices), 1))
    for p in frame.patches:
        c = label_rgb8(p.label)
        if p.root_only:
            colors[p.root_vertex] = c
            continue
        colors[p.vertices] = c
        colors[p.boundary_vertices] = (0.55 * c).astype(np.uint8)
    return colors


def series_arrays(interp: Interpolation) -> dict[str, np.ndarray]:
    """The arrays stored in series.npz (see docs/interpolation.md for every key)."""
    n, labels, v = interp.frame_count, interp.labels, len(interp.mesh.vertices)
    nl = len(labels)
    packed = np.zeros((n, nl, (v + 7) // 8), dtype=np.uint8)  # packed per frame: memory stays O(L*V)
    present = np.zeros((n, nl), dtype=bool)
    root_only = np.zeros((n, nl), dtype=bool)
    root = np.full((n, nl), -1, dtype=np.int64)
    centroid = np.full((n, nl, 3), np.nan)
    normal = np.full((n, nl, 3), np.nan)
    area = np.zeros((n, nl))
    cycles: list[np.ndarray] = []
    for i in range(n):
        frame = interp.frame(i)
        row = [np.zeros(0, dtype=np.int64)] * nl
        member = np.zeros((nl, v), dtype=bool)
        for p in frame.patches:
            j = labels.index(p.label)
            present[i, j] = True
            root_only[i, j] = p.root_only
            member[j, p.vertices] = True
            root[i, j] = p.root_vertex
            centroid[i, j] = p.centroid
            normal[i, j] = p.normal
            area[i, j] = p.area
            row[j] = np.asarray(p.boundary_vertices, dtype=np.int64)
        packed[i] = np.packbits(member, axis=-1, bitorder="little")
        cycles.extend(row)
    offsets = np.concatenate([[0], np.cumsum([len(c) for c in cycles])]).astype(np.int64)
    return {
        "format": np.array(FORMAT_NAME),
        "version": np.array(FORMAT_VERSION, dtype=np.int32),
        "vertex_count": np.array(v, dtype=np.int64),
        "times": np.asarray(interp.times, dtype=np.float64),
        "labels": np.array(labels, dtype=np.str_).reshape(nl),
        "keyframe_times": np.asarray(interp.keyframe_times, dtype=np.float64),
        "keyframe_frames": np.asarray(interp.keyframe_frames, dtype=np.int64),
        "membership": packed,
        "present": present,
        "root_only": root_only,
        "root_vertex": root,
        "centroid": centroid,
        "normal": normal,
        "area": area,
        "boundary_offsets": offsets,
        "boundary_vertices": np.concatenate(cycles).astype(np.int64) if cycles else np.zeros(0, np.int64),
    }


def series_metadata(interp: Interpolation, files: dict[str, str] | None = None) -> dict:
    """The JSON metadata document (mesh identity, timing, labels, per-frame patch summaries)."""
    mesh = interp.mesh
    opts = interp.options
    frames = []
    for i in range(interp.frame_count):
        f = interp.frame(i)
        frames.append({
            "index": f.index, "time": f.time,
            "patches": [{
                "label": p.label, "root_only": p.root_only, "root_vertex": int(p.root_vertex),
                "centroid": [float(x) for x in p.centroid], "normal": [float(x) for x in p.normal],
                "area": float(p.area), "vertex_count": int(len(p.vertices)),
                "boundary_vertex_count": int(len(p.boundary_vertices)),
            } for p in f.patches],
        })
    return {
        "format": FORMAT_NAME, "version": FORMAT_VERSION,
        "mesh": {"uri": mesh.uri, "vertex_count": int(len(mesh.vertices)), "face_count": int(len(mesh.faces)),
                 "content_hash": mesh.content_hash},
        "frame_rate": interp.frame_rate, "frame_count": interp.frame_count,
        "start_time": float(interp.times[0]),
        "keyframe_times": interp.keyframe_times, "keyframe_frames": list(interp.keyframe_frames),
        "labels": list(interp.labels),
        "events": [{"label": e.label, "kind": e.kind, "time": e.time} for e in interp.events],
        "options": {"boundary_point_count": opts.boundary_point_count,
                    "boundary_point_spacing": opts.boundary_point_spacing,
                    "path_method": opts.path_method},
        "boundary_point_counts": {t.label: int(t.ib.shape[0]) for t in interp.tracks},
        "stage_timings_s": {k: round(float(v), 6) for k, v in interp.stage_timings.items()},
        "files": files or {},
        "frames": frames,
    }


def export_series(interp: Interpolation, out_dir: str | Path, frame_ply: bool = True,
                  progress: Callable[[int, int], None] | None = None) -> dict[str, Path]:
    """Write series.npz, series.json and (optionally) frames/frame_NNNNN.ply into out_dir."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written: dict[str, Path] = {}
    if frame_ply:
        (out / FRAMES_DIR).mkdir(exist_ok=True)
        for i in range(interp.frame_count):
            path = out / FRAMES_DIR / f"frame_{i:05d}.ply"
            save_mesh(interp.mesh, path, vertex_colors=frame_colors(interp.mesh, interp.frame(i), interp.labels))
            if progress is not None:
                progress(i + 1, interp.frame_count)
        written["frames"] = out / FRAMES_DIR
    with open(out / NPZ_NAME, "wb") as fh:
        np.savez_compressed(fh, **series_arrays(interp))
    written["npz"] = out / NPZ_NAME
    files = {"npz": NPZ_NAME}
    if frame_ply:
        files["frames"] = f"{FRAMES_DIR}/frame_NNNNN.ply"
    (out / JSON_NAME).write_text(json.dumps(series_metadata(interp, files), indent=1) + "\n")
    written["json"] = out / JSON_NAME
    return written


@dataclass
class SeriesFile:
    """A series read back from disk (series.json metadata + series.npz arrays)."""

    metadata: dict
    arrays: dict[str, np.ndarray]

    @property
    def labels(self) -> list[str]:
        """Patch labels, in column order."""
        return [str(x) for x in self.arrays["labels"]]

    @property
    def times(self) -> np.ndarray:
        """(N,) frame times in seconds."""
        return self.arrays["times"]

    @property
    def frame_count(self) -> int:
        """Number of frames N."""
        return len(self.arrays["times"])

    def membership(self, i: int) -> dict[str, np.ndarray]:
        """(V,) bool membership of each patch present at frame i (root-only patches all False)."""
        v = int(self.arrays["vertex_count"])
        bits = np.unpackbits(self.arrays["membership"][i], axis=-1, count=v, bitorder="little").astype(bool)
        return {lab: bits[j] for j, lab in enumerate(self.labels) if self.arrays["present"][i, j]}

    def vertices(self, i: int, label: str) -> np.ndarray:
        """Sorted vertex indices of `label` at frame i (empty if absent or root-only)."""
        m = self.membership(i).get(label)
        return np.zeros(0, dtype=np.int64) if m is None else np.flatnonzero(m).astype(np.int64)

    def boundary(self, i: int, label: str) -> np.ndarray:
        """Boundary vertex cycle of `label` at frame i (empty if absent or root-only)."""
        r = i * len(self.labels) + self.labels.index(label)
        off = self.arrays["boundary_offsets"]
        return self.arrays["boundary_vertices"][off[r]:off[r + 1]]


def load_series(out_dir: str | Path) -> SeriesFile:
    """Read a directory written by export_series (raises SeriesFileError naming the file)."""
    out = Path(out_dir)
    jp, npzp = out / JSON_NAME, out / NPZ_NAME
    try:
        meta = json.loads(jp.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise SeriesFileError(f"{jp}: cannot read series metadata ({e})") from None
    if meta.get("format") != FORMAT_NAME:
        raise SeriesFileError(f"{jp}: not a {FORMAT_NAME} file (format {meta.get('format')!r})")
    try:
        with np.load(npzp, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except (OSError, ValueError) as e:
        raise SeriesFileError(f"{npzp}: cannot read series arrays ({e})") from None
    if str(arrays.get("format")) != FORMAT_NAME:
        raise SeriesFileError(f"{npzp}: not a {FORMAT_NAME} file")
    return SeriesFile(meta, arrays)


def sheet_frames(interp: Interpolation, count: int = 8) -> list[int]:
    """Up to `count` frame indices spread over the series, every keyframe frame included."""
    n = interp.frame_count
    picks = set(int(round(x)) for x in np.linspace(0, n - 1, min(count, n)))
    picks |= set(interp.keyframe_frames)
    while len(picks) > max(count, len(interp.keyframe_frames)):
        # Drop the non-keyframe pick closest to a neighbour.
        srt = sorted(picks)
        gaps = [(srt[k + 1] - srt[k - 1], srt[k]) for k in range(1, len(srt) - 1)
                if srt[k] not in interp.keyframe_frames]
        if not gaps:
            break
        picks.discard(min(gaps)[1])
    return sorted(picks)


def view_direction(interp: Interpolation) -> np.ndarray:
    """Unit direction d such that the views from d and -d together see most keyframe patch area."""
    mesh = interp.mesh
    verts = [p.vertices for kp in interp.patches for p in kp.values()]
    if not verts:
        return np.array([0.8, 0.5, 0.35]) / np.linalg.norm([0.8, 0.5, 0.35])
    v = np.concatenate(verts)
    an = mesh.vertex_areas[v][:, None] * mesh.vertex_normals[v]
    # Oblique candidates only (every axis non-zero) so that each view shows three faces of a box.
    grid = np.array([[x, y, z] for x in (-1, 1) for y in (-1, -0.5, 0.5, 1) for z in (-0.5, 0.5)]
                    + [[x, y, z] for x in (-0.5, 0.5) for y in (-1, 1) for z in (-0.5, 0.5)], float)
    grid /= np.linalg.norm(grid, axis=1, keepdims=True)
    score = np.abs(an @ grid.T).sum(axis=0)
    return grid[int(np.argmax(score))]


def render_contact_sheet(interp: Interpolation, frames: list[int] | None = None, size: int = 220) -> np.ndarray:
    """(H,W,3) uint8 sheet: each chosen frame from two opposite views (GL-free ray casting)."""
    from ct_mesh.render import contact_sheet, orbit_camera, raycast, shade

    frames = sheet_frames(interp) if frames is None else frames
    mesh = interp.mesh
    d = view_direction(interp)
    az = float(np.arctan2(d[1], d[0]))
    el = float(np.arctan2(d[2], np.hypot(d[0], d[1])))
    views = [orbit_camera(mesh, az, el, size=size), orbit_camera(mesh, az + np.pi, -el, size=size)]
    rays = [raycast(mesh, cam) for cam in views]
    images, captions = [], []
    for i in frames:
        colors = frame_colors(mesh, interp.frame(i), interp.labels)
        for v, r in enumerate(rays):
            images.append(shade(r, [colors]))
            key = " key" if i in interp.keyframe_frames else ""
            captions.append(f"#{i} t={interp.times[i]:.1f}s {'front' if v == 0 else 'back'}{key}")
    return contact_sheet(images, cols=4, labels=captions)


def plot_areas(interp: Interpolation, path: str | Path) -> Path:
    """PNG plot of each patch's area (cm^2) over time, keyframes and events marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 3.6), dpi=110)
    for label in interp.labels:
        area = np.full(interp.frame_count, np.nan)
        for i in range(interp.frame_count):
            p = interp.frame(i).patch(label)
            if p is not None:
                area[i] = p.area * 1e4
        ax.plot(interp.times, area, label=label, color=label_color(label), lw=1.8)
    for t in interp.keyframe_times:
        ax.axvline(t, color="0.5", ls="--", lw=0.8)
    for e in interp.events:
        ax.axvline(e.time, color="0.2", ls=":", lw=0.8)
        ax.annotate(f"{e.label} {e.kind}", (e.time, ax.get_ylim()[1]), fontsize=7, rotation=90,
                    va="top", ha="right")
    ax.set_xlabel("time (s)  [dashed: keyframes, dotted: events]")
    ax.set_ylabel("patch area (cm²)")
    ax.set_title("Contact patch areas")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="best")
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path)
    plt.close(fig)
    return path
