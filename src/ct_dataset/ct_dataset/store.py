"""The dataset store: every trial's contact series in one folder a training loop reads piecewise.

    store/index.json             trials -> shard, object, mesh identity, frame count (written last)
    store/meshes/HASH.npz        each object mesh once (vertices m, faces), by content hash
    store/shards/ID-HASH.npz     one trial's series; HASH is the hash of its inputs and options

A shard is an uncompressed-container NPZ (zip) whose members are each deflated: per frame i and patch
j (row r = i * L + j) the member vertex indices as CSR (`member_offsets`, `member_vertices`, int32,
sorted), the boundary vertex cycle PB as CSR (`boundary_offsets`, `boundary_vertices`), the root
vertex, centroid and normal (object frame, m), area (m^2), presence and root-only flags, the frame
times (s) and the series metadata (`metadata`, JSON: mesh identity, frame rate, keyframes, events,
options). The values are exactly `ct_interpolate.export.series_arrays`'s; membership is sparse
instead of bit-packed. Shards are written with fixed zip timestamps, so equal inputs give equal
bytes. Why this format (measured against HDF5 and Zarr): docs/dataset.md.

Reader: `ct_dataset.open(path)` -> Store; `store[trial_id]` or iteration -> TrialSeries;
`series.frame(i)`, `series.frame_at(t)`, `series.trajectory(label)`, `series.export(out_dir)`.
"""
from __future__ import annotations

import io
import json
import os
import zipfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace
from typing import Any, cast

import numpy as np

from ct_mesh.mesh import ObjectMesh

from .files import atomic_write_bytes, atomic_write_json, read_format_json, short

SHARD_FORMAT = "ct-dataset-series"
SHARD_VERSION = 1
STORE_FORMAT = "ct-dataset-store"
INDEX_NAME = "index.json"
_ZIP_TIME = (1980, 1, 1, 0, 0, 0)  # fixed member timestamps: equal arrays give equal bytes


class StoreError(ValueError):
    """A store, shard or request that cannot be served (the message names it)."""


# ---------------------------------------------------------------------------------------------
# Writing
# ---------------------------------------------------------------------------------------------
def _csr(rows: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    offsets = np.zeros(len(rows) + 1, dtype=np.int64)
    offsets[1:] = np.cumsum([len(r) for r in rows])
    flat = np.concatenate(rows).astype(np.int32) if rows else np.zeros(0, np.int32)
    return offsets, flat


def shard_arrays(interp: Any, trial_id: str, object_name: str) -> dict[str, np.ndarray]:
    """A shard's arrays from an Interpolation: ct-interpolate's series arrays, membership as CSR."""
    from ct_interpolate.export import series_arrays, series_metadata

    arrays = series_arrays(interp)
    n, nl = arrays["present"].shape
    v = int(arrays["vertex_count"])
    bits = arrays.pop("membership")
    rows = [np.flatnonzero(np.unpackbits(bits[i, j], count=v, bitorder="little"))
            for i in range(n) for j in range(nl)]
    member_offsets, member_vertices = _csr(rows)
    meta = series_metadata(interp)
    for derived in ("frames", "files", "stage_timings_s"):  # per-frame summaries rebuild from the arrays;
        meta.pop(derived, None)                                # timings vary run to run (build report)
    meta.update(trial=trial_id, object=object_name)
    arrays.update(
        format=np.array(SHARD_FORMAT), version=np.array(SHARD_VERSION, dtype=np.int32),
        series_format=arrays["format"], series_version=arrays["version"],
        member_offsets=member_offsets, member_vertices=member_vertices,
        boundary_vertices=arrays["boundary_vertices"].astype(np.int32),
        root_vertex=arrays["root_vertex"].astype(np.int32),
        metadata=np.array(json.dumps(meta, sort_keys=True)))
    return arrays


def npz_bytes(arrays: dict[str, np.ndarray], compress: bool = True) -> bytes:
    """An NPZ archive of `arrays` with fixed member timestamps (deterministic bytes)."""
    buf = io.BytesIO()
    method = zipfile.ZIP_DEFLATED if compress else zipfile.ZIP_STORED
    with zipfile.ZipFile(buf, "w", compression=method, compresslevel=6 if compress else None) as zf:
        for key in sorted(arrays):
            member = io.BytesIO()
            np.lib.format.write_array(member, np.asanyarray(arrays[key]), allow_pickle=False)
            info = zipfile.ZipInfo(f"{key}.npy", date_time=_ZIP_TIME)
            info.compress_type = method
            zf.writestr(info, member.getvalue())
    return buf.getvalue()


def write_shard(path: str | os.PathLike, arrays: dict[str, np.ndarray]) -> Path:
    """Write a shard atomically."""
    return atomic_write_bytes(path, npz_bytes(arrays))


def mesh_file_name(content_hash: str) -> str:
    """store/meshes/ name of a mesh with this content hash."""
    return f"{short(content_hash)}.npz"


def write_mesh(store_dir: str | os.PathLike, mesh: ObjectMesh) -> Path:
    """Put a mesh in store/meshes/ (once: an existing file of its hash is kept)."""
    path = Path(store_dir) / "meshes" / mesh_file_name(mesh.content_hash)
    if not path.exists():
        atomic_write_bytes(path, npz_bytes({"vertices": mesh.vertices, "faces": mesh.faces,
                                            "uri": np.array(mesh.uri), "content_hash": np.array(mesh.content_hash)}))
    return path


def write_index(store_dir: str | os.PathLike, trials: dict[str, dict]) -> bool:
    """Write store/index.json (atomically) unless it already says exactly this; True if written."""
    path = Path(store_dir) / INDEX_NAME
    doc = {"format": STORE_FORMAT, "version": SHARD_VERSION, "trials": trials}
    if path.exists():
        try:
            if json.loads(path.read_text()) == doc:
                return False
        except ValueError:
            pass
    atomic_write_json(path, doc)
    return True


# ---------------------------------------------------------------------------------------------
# Reading
# ---------------------------------------------------------------------------------------------
@dataclass
class PatchFrame:
    """One patch at one frame as stored (object frame, metres; area m^2)."""

    label: str
    root_only: bool
    vertices: np.ndarray          # (n,) sorted member vertex indices
    boundary_vertices: np.ndarray  # (b,) the boundary cycle PB
    boundary_points: np.ndarray   # (b, 3) PB's points (the vertices' positions)
    root_vertex: int
    centroid: np.ndarray          # (3,)
    normal: np.ndarray            # (3,)
    area: float


@dataclass
class Frame:
    """Every patch present at one frame."""

    index: int
    time: float  # seconds
    patches: dict[str, PatchFrame]


@dataclass
class Trajectory:
    """One patch over a whole trial: per frame root, centroid, normal, area (NaN / -1 where absent)."""

    label: str
    times: np.ndarray     # (N,) s
    present: np.ndarray   # (N,) bool
    root_only: np.ndarray  # (N,) bool
    root_vertex: np.ndarray  # (N,) int
    centroid: np.ndarray  # (N, 3) m
    normal: np.ndarray    # (N, 3)
    area: np.ndarray      # (N,) m^2


class TrialSeries:
    """One trial's series from its shard; arrays are read from the file on first use."""

    def __init__(self, store: Store, trial_id: str, entry: dict) -> None:
        self.store = store
        self.id = trial_id
        self.entry = entry
        self.path = store.root / entry["shard"]
        self._npz: Any = None
        self._cache: dict[str, np.ndarray] = {}
        self._meta: dict | None = None

    def __repr__(self) -> str:
        return f"TrialSeries({self.id!r}, object={self.object!r}, frames={self.frame_count})"

    def _array(self, key: str) -> np.ndarray:
        hit = self._cache.get(key)
        if hit is None:
            if self._npz is None:
                try:
                    self._npz = np.load(self.path, allow_pickle=False)
                except (OSError, ValueError) as exc:
                    raise StoreError(f"{self.path}: cannot read shard of trial {self.id} ({exc})") from None
            try:
                hit = self._cache[key] = self._npz[key]
            except KeyError:
                raise StoreError(f"{self.path}: shard has no {key!r}") from None
        return hit

    def close(self) -> None:
        """Close the shard file (reopened on the next read)."""
        if self._npz is not None:
            self._npz.close()
            self._npz = None

    # -- what the trial is ----------------------------------------------------------------------
    @property
    def object(self) -> str:
        """The object's name in the dataset."""
        return str(self.entry["object"])

    @property
    def mesh_hash(self) -> str:
        """The object mesh's content hash (ct_mesh ObjectMesh.content_hash)."""
        return str(self.entry["mesh_hash"])

    @property
    def metadata(self) -> dict:
        """Series metadata: mesh identity, frame rate, keyframe times and frames, events, options."""
        if self._meta is None:
            self._meta = json.loads(str(self._array("metadata")))
        return self._meta

    @property
    def labels(self) -> list[str]:
        """Patch labels in column order."""
        return [str(x) for x in self._array("labels")]

    @property
    def times(self) -> np.ndarray:
        """(N,) frame times, seconds."""
        return self._array("times")

    @property
    def frame_count(self) -> int:
        """Number of frames N."""
        return int(self.entry["frames"])

    def mesh(self) -> ObjectMesh:
        """The object mesh (from store/meshes/)."""
        return self.store.mesh(self.mesh_hash)

    # -- frames ---------------------------------------------------------------------------------
    def _index(self, i: int) -> int:
        i = int(i)
        if not 0 <= i < self.frame_count:
            raise StoreError(f"trial {self.id}: frame {i} is outside [0, {self.frame_count})")
        return i

    def _row(self, offsets: str, values: str, r: int) -> np.ndarray:
        off = self._array(offsets)
        return self._array(values)[off[r]:off[r + 1]].astype(np.int64)

    def vertices(self, i: int, label: str) -> np.ndarray:
        """Sorted member vertex indices of `label` at frame i (empty if absent or root-only)."""
        r = self._index(i) * len(self.labels) + self._label(label)
        return self._row("member_offsets", "member_vertices", r)

    def boundary(self, i: int, label: str) -> np.ndarray:
        """The boundary vertex cycle PB of `label` at frame i (empty if absent or root-only)."""
        r = self._index(i) * len(self.labels) + self._label(label)
        return self._row("boundary_offsets", "boundary_vertices", r)

    def _label(self, label: str) -> int:
        try:
            return self.labels.index(label)
        except ValueError:
            raise StoreError(f"trial {self.id}: no patch {label!r} (labels {self.labels})") from None

    def frame(self, i: int) -> Frame:
        """Frame i: every patch present, with members, boundary, root, centroid, normal, area."""
        i = self._index(i)
        present, root_only = self._array("present"), self._array("root_only")
        root, centroid = self._array("root_vertex"), self._array("centroid")
        normal, area = self._array("normal"), self._array("area")
        verts = self.mesh().vertices
        patches = {}
        for j, label in enumerate(self.labels):
            if not present[i, j]:
                continue
            b = self.boundary(i, label)
            patches[label] = PatchFrame(label, bool(root_only[i, j]), self.vertices(i, label), b, verts[b],
                                        int(root[i, j]), centroid[i, j].copy(), normal[i, j].copy(),
                                        float(area[i, j]))
        return Frame(i, float(self.times[i]), patches)

    def frame_at(self, t: float) -> Frame:
        """The frame nearest to time t (seconds; clamped to the series)."""
        rate = float(self.metadata["frame_rate"])
        i = int(round((float(t) - float(self.times[0])) * rate))
        return self.frame(min(max(i, 0), self.frame_count - 1))

    def frames(self) -> Iterator[Frame]:
        """Every frame in order."""
        for i in range(self.frame_count):
            yield self.frame(i)

    def trajectory(self, label: str) -> Trajectory:
        """One patch's root, centroid, normal and area over the whole trial."""
        j = self._label(label)
        return Trajectory(label, self.times.copy(), self._array("present")[:, j].copy(),
                          self._array("root_only")[:, j].copy(), self._array("root_vertex")[:, j].astype(np.int64),
                          self._array("centroid")[:, j].copy(), self._array("normal")[:, j].copy(),
                          self._array("area")[:, j].copy())

    # -- export ---------------------------------------------------------------------------------
    def export(self, out_dir: str | os.PathLike, frame_ply: bool = True) -> dict[str, Path]:
        """Write this trial as ct-interpolate's series.npz, series.json and frame PLYs (same writer)."""
        from ct_interpolate.core import ContactFrame, ContactPatch, Interpolation
        from ct_interpolate.export import export_series
        from ct_mesh.keyframe import PatchEvent

        mesh = self.mesh()
        meta = self.metadata
        mesh = ObjectMesh(mesh.vertices, mesh.faces, str(meta["mesh"]["uri"]))

        def contact_frame(i: int) -> ContactFrame:
            f = self.frame(i)
            patches = [ContactPatch(p.label, p.root_only, p.vertices, p.boundary_points, p.boundary_vertices,
                                    p.root_vertex, mesh.vertices[p.root_vertex].copy(), p.centroid, p.normal,
                                    p.area) for p in f.patches.values()]
            return ContactFrame(f.index, f.time, patches)

        opts = meta["options"]
        # export_series reads these attributes of an Interpolation; the stored series provides them.
        series = SimpleNamespace(
            mesh=mesh, frame_count=self.frame_count, labels=self.labels, times=self.times.copy(),
            frame=contact_frame, frame_rate=float(meta["frame_rate"]),
            keyframe_times=[float(t) for t in meta["keyframe_times"]],
            keyframe_frames=[int(k) for k in meta["keyframe_frames"]],
            options=SimpleNamespace(boundary_point_count=opts["boundary_point_count"],
                                    boundary_point_spacing=opts["boundary_point_spacing"],
                                    path_method=opts["path_method"]),
            events=[PatchEvent(e["label"], e["kind"], float(e["time"])) for e in meta["events"]],
            tracks=[SimpleNamespace(label=k, ib=np.zeros((int(n), 0)))
                    for k, n in meta["boundary_point_counts"].items()],
            stage_timings={})
        return export_series(cast(Interpolation, series), Path(out_dir), frame_ply=frame_ply)


class Store:
    """A dataset store (store/ folder): its index, meshes and shards."""

    def __init__(self, root: str | os.PathLike) -> None:
        self.root = Path(root).resolve()
        doc = read_format_json(self.root / INDEX_NAME, STORE_FORMAT, StoreError,
                               f"{self.root}: no {INDEX_NAME} (not a store, or no build has finished)", kind="index")
        self.entries: dict[str, dict] = dict(doc["trials"])
        self._meshes: dict[str, ObjectMesh] = {}

    def __repr__(self) -> str:
        return f"Store({str(self.root)!r}, trials={len(self)})"

    def __len__(self) -> int:
        return len(self.entries)

    @property
    def trial_ids(self) -> list[str]:
        """Every trial in the store, sorted."""
        return sorted(self.entries)

    def __getitem__(self, trial_id: str) -> TrialSeries:
        entry = self.entries.get(trial_id)
        if entry is None:
            raise StoreError(f"{self.root}: no trial {trial_id!r} ({len(self)} trials)")
        return TrialSeries(self, trial_id, entry)

    def __iter__(self) -> Iterator[TrialSeries]:
        for trial_id in self.trial_ids:
            yield self[trial_id]

    def mesh(self, content_hash: str) -> ObjectMesh:
        """The mesh with this content hash (loaded once per store)."""
        hit = self._meshes.get(content_hash)
        if hit is None:
            path = self.root / "meshes" / mesh_file_name(content_hash)
            try:
                with np.load(path, allow_pickle=False) as z:
                    hit = ObjectMesh(z["vertices"], z["faces"], str(z["uri"]))
            except (OSError, ValueError, KeyError) as exc:
                raise StoreError(f"{path}: cannot read mesh {content_hash} ({exc})") from None
            self._meshes[content_hash] = hit
        return hit


def open(path: str | os.PathLike) -> Store:  # noqa: A001  # the reader's documented name: ct_dataset.open
    """Open a store: a dataset folder (its store/) or a store folder itself."""
    p = Path(path)
    if not (p / INDEX_NAME).exists() and (p / "store" / INDEX_NAME).exists():
        p = p / "store"
    return Store(p)
