"""Contact series as a robot reads them: per frame and label the target point and the patch vertices.

ROS-free apart from reading a series bag (which needs the ct_interfaces message classes). Two
sources, one dataclass: a ct-interpolate export folder (series.json + series.npz, see
ct_interpolate/export.py) or a series bag folder (ct_interpolate/series_bag.py). Points are in the
object frame, metres, as the interpolator serves them.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np


class SeriesError(ValueError):
    """A series that cannot be used by the robot (the message names the series and the problem)."""


@dataclass
class RobotSeries:
    """A contact time series: times, labels, per frame and label the centroid, normal and vertices."""

    series_id: str
    mesh_hash: str
    mesh_uri: str
    frame_rate: float
    times: np.ndarray  # (N,) s from the start
    labels: list[str]
    centroid: np.ndarray  # (N, L, 3) object frame; NaN where the label is absent
    normal: np.ndarray  # (N, L, 3) unit outward normal at the centroid; NaN where absent
    present: np.ndarray  # (N, L) bool
    vertices: list[list[np.ndarray]] = field(default_factory=list)  # [frame][label] vertex indices
    source: str = ""

    @property
    def frame_count(self) -> int:
        """Number of frames N."""
        return len(self.times)

    def frame_vertices(self, i: int, label: str) -> np.ndarray:
        """Mesh vertex indices of `label`'s patch at frame i (empty when absent or root-only)."""
        return self.vertices[i][self.labels.index(label)]


def _patch_arrays(n: int, nl: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return np.full((n, nl, 3), np.nan), np.full((n, nl, 3), np.nan), np.zeros((n, nl), dtype=bool)


def series_from_export(folder: Path) -> RobotSeries:
    """Read a ct-interpolate export folder (series.json + series.npz)."""
    from ct_interpolate.export import SeriesFileError, load_series

    try:
        sf = load_series(folder)
    except SeriesFileError as e:
        raise SeriesError(str(e)) from None
    meta, arr = sf.metadata, sf.arrays
    labels = sf.labels
    verts = [[sf.vertices(i, lab) for lab in labels] for i in range(sf.frame_count)]
    present = np.asarray(arr["present"], dtype=bool)
    return RobotSeries(series_id=str(meta.get("series_id") or folder.name),
                       mesh_hash=str(meta["mesh"]["content_hash"]), mesh_uri=str(meta["mesh"].get("uri", "")),
                       frame_rate=float(meta["frame_rate"]), times=np.asarray(sf.times, float) - float(sf.times[0]),
                       labels=labels, centroid=np.asarray(arr["centroid"], float),
                       normal=np.asarray(arr["normal"], float), present=present, vertices=verts,
                       source=str(folder))


def series_from_frames(series_id: str, mesh_hash: str, mesh_uri: str, frame_rate: float, labels: list[str],
                       frames: list, source: str = "") -> RobotSeries:
    """Build a series from ct_interfaces ContactFrame messages (in order); labels fix the columns."""
    from ct_interpolate.convert import duration_to_seconds, uint32_to_numpy

    n, nl = len(frames), len(labels)
    centroid, normal, present = _patch_arrays(n, nl)
    verts = [[np.zeros(0, np.int64) for _ in labels] for _ in frames]
    times = np.zeros(n)
    for i, msg in enumerate(frames):
        times[i] = duration_to_seconds(msg.time_from_start)
        for p in msg.patches:
            if p.label not in labels:
                continue
            j = labels.index(p.label)
            present[i, j] = True
            centroid[i, j] = (p.centroid.x, p.centroid.y, p.centroid.z)
            normal[i, j] = (p.normal.x, p.normal.y, p.normal.z)
            verts[i][j] = uint32_to_numpy(p.vertex_indices).astype(np.int64)
    return RobotSeries(series_id=series_id, mesh_hash=mesh_hash, mesh_uri=mesh_uri, frame_rate=frame_rate,
                       times=times - (times[0] if n else 0.0), labels=list(labels), centroid=centroid,
                       normal=normal, present=present, vertices=verts, source=source)


def series_from_bag(folder: Path) -> RobotSeries:
    """Read a series bag folder (rosbag replay offline)."""
    from ct_interpolate.series_bag import SeriesBagError, read_series_bag

    try:
        bag = read_series_bag(folder)
    except SeriesBagError as e:
        raise SeriesError(str(e)) from None
    s = bag.series
    frames = [f for _, f in bag.frames] or list(s.frames)
    return series_from_frames(bag.series_id, s.mesh.content_hash, s.mesh.uri, float(s.frame_rate),
                              list(s.labels), frames, source=str(bag.path))


def load_robot_series(path: str | Path) -> RobotSeries:
    """A series from an export folder (or its series.json/.npz) or a series bag folder (or its .mcap)."""
    p = Path(path).expanduser()
    if p.is_file():
        p = p.parent
    if (p / "series.json").is_file():
        series = series_from_export(p)
    elif (p / "metadata.yaml").is_file():
        series = series_from_bag(p)
    else:
        raise SeriesError(f"series {str(path)!r}: neither a ct-interpolate export folder (series.json) "
                          "nor a series bag folder (metadata.yaml)")
    if series.frame_count == 0:
        raise SeriesError(f"series {str(path)!r}: has no frames")
    return series
