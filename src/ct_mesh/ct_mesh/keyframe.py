"""Annotated keyframes: per-vertex hand-part labels at a time stamp, stored as .npz or labelled .ply.

File formats are specified in docs/meshes-and-keyframes.md.
"""

from __future__ import annotations

import colorsys
import json
import math
import zlib
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from . import fileio
from .mesh import ObjectMesh

NO_CONTACT = -1
FORMAT_NAME = "ct-keyframe"
FORMAT_VERSION = 1
# The paper's hand parts; any other names are allowed too.
HAND_PARTS = ("palm", "thumb", "index", "middle", "ring", "pinky")
# The one label palette of every output (keyframe PLY, series frame PLY, contact sheets, RViz
# markers, reports): a colour per label *name*, so a patch looks the same everywhere, whatever
# its index in a keyframe or series. Hand parts have fixed colours (RGB, 0..1); any other name
# gets a stable hue from its CRC-32. NO_CONTACT is light grey.
HAND_PART_COLORS: dict[str, tuple[float, float, float]] = {
    "palm": (0.90, 0.60, 0.10),
    "thumb": (0.85, 0.15, 0.15),
    "index": (0.15, 0.45, 0.90),
    "middle": (0.20, 0.75, 0.25),
    "ring": (0.65, 0.25, 0.80),
    "pinky": (0.10, 0.75, 0.80),
}
NO_CONTACT_COLOR = np.array([200, 200, 200], dtype=np.uint8)


class KeyframeError(ValueError):
    """A keyframe that is malformed or does not fit its mesh (the message names the file)."""


@dataclass
class PatchEvent:
    """A patch created (grown from its root) or deleted (collapsed into its root) at `time` seconds.

    Events annotate a keyframe series (the keyframes say only that a label appears or disappears
    between two of them); ct_interpolate takes them in InterpolationOptions.events.
    """

    label: str
    kind: str  # "create" | "delete"
    time: float  # seconds, within the keyframe interval where the label appears / disappears


@dataclass(eq=False)
class Keyframe:
    """Per-vertex labels (-1 = no contact, else an index into names) at `time` seconds."""

    labels: np.ndarray  # (V,) int32
    names: list[str]
    time: float  # seconds
    mesh_hash: str = ""  # ObjectMesh.content_hash of the mesh the labels index
    roots: dict[str, int] = field(default_factory=dict)  # manual patch-root vertex per label name
    starts: dict[str, tuple[int, int]] = field(default_factory=dict)  # manual IB (start, direction) vertices
    # (V,) float32 in 0..1: how sure the reconstruction is of each vertex's label (None: not given;
    # older files have none). The interpolation may use or ignore it.
    confidence: np.ndarray | None = None

    def __post_init__(self) -> None:
        self.validate()

    def validate(self, source: str = "keyframe") -> None:
        """Coerce types and raise KeyframeError (prefixed with `source`) if anything is inconsistent."""
        lab = np.asarray(self.labels)
        if lab.ndim != 1:
            raise KeyframeError(f"{source}: labels must be 1-D (one per vertex), got shape {lab.shape}")
        if lab.size and not np.issubdtype(lab.dtype, np.integer):
            if not np.all(np.mod(lab, 1) == 0):
                raise KeyframeError(f"{source}: labels must be integers")
        self.labels = lab.astype(np.int32)
        self.names = [str(n) for n in self.names]
        for n in self.names:
            if not n or n != n.strip() or "\n" in n:
                raise KeyframeError(f"{source}: invalid label name number {self.names.index(n)} (non-empty, "
                                    "no surrounding spaces or newlines)")
        if len(set(self.names)) != len(self.names):
            dup = next(i for i, n in enumerate(self.names) if n in self.names[:i])
            raise KeyframeError(f"{source}: label names must be unique; name {dup} repeats an earlier one")
        if self.labels.size:
            lo, hi = int(self.labels.min()), int(self.labels.max())
            if lo < NO_CONTACT or hi >= len(self.names):
                raise KeyframeError(f"{source}: labels must be -1 or in [0, {len(self.names)}) "
                                    f"({len(self.names)} names), found range [{lo}, {hi}]")
        try:
            self.time = float(self.time)
        except (TypeError, ValueError):
            raise KeyframeError(f"{source}: time must be a number of seconds, got a "
                                f"{type(self.time).__name__}") from None
        if not math.isfinite(self.time):
            raise KeyframeError(f"{source}: time must be finite, got {self.time}")
        self.mesh_hash = str(self.mesh_hash or "")
        nv = len(self.labels)
        roots: dict[str, int] = {}
        # Overrides are named by position, not quoted: a file the caller did not write may hold anything.
        for j, (k, value) in enumerate(dict(self.roots).items()):
            if k not in self.names:
                raise KeyframeError(f"{source}: root override {j} is for a label not in the label names")
            try:
                root = int(value)
            except (TypeError, ValueError):
                raise KeyframeError(f"{source}: root override {j} is not a vertex index") from None
            if not 0 <= root < nv:
                raise KeyframeError(f"{source}: root override {j} ({root}) is not a vertex index in [0, {nv})")
            roots[str(k)] = root
        self.roots = roots
        starts: dict[str, tuple[int, int]] = {}
        for j, (k, v) in enumerate(dict(self.starts).items()):
            if k not in self.names:
                raise KeyframeError(f"{source}: start override {j} is for a label not in the label names")
            try:
                s, d = (int(x) for x in v)
            except (TypeError, ValueError):
                raise KeyframeError(f"{source}: start override {j} must be a pair (start vertex, "
                                    "direction vertex)") from None
            if not (0 <= s < nv and 0 <= d < nv):
                raise KeyframeError(f"{source}: start override {j} has a vertex outside [0, {nv})")
            starts[str(k)] = (s, d)
        self.starts = starts
        if self.confidence is not None:
            conf = np.asarray(self.confidence, dtype=np.float32)
            if conf.shape != (nv,):
                raise KeyframeError(f"{source}: confidence must have one value per vertex ({nv}), got shape "
                                    f"{conf.shape}")
            if conf.size and not (np.all(np.isfinite(conf)) and conf.min() >= 0 and conf.max() <= 1):
                raise KeyframeError(f"{source}: confidence values must be in 0..1")
            self.confidence = conf

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Keyframe):
            return NotImplemented
        return (np.array_equal(self.labels, other.labels) and self.names == other.names
                and self.time == other.time and self.mesh_hash == other.mesh_hash
                and self.roots == other.roots and self.starts == other.starts
                and _same_confidence(self.confidence, other.confidence))

    # No __hash__: defining __eq__ leaves it None, so a (mutable) Keyframe is unhashable.

    @property
    def vertex_count(self) -> int:
        """Number of vertices the labels cover."""
        return len(self.labels)

    def label_index(self, name: str) -> int:
        """Index of a label name (KeyframeError if absent)."""
        try:
            return self.names.index(name)
        except ValueError:
            raise KeyframeError(f"keyframe at t={self.time}: no label {name!r} (names {self.names})") from None

    def mask(self, name: str) -> np.ndarray:
        """(V,) bool: vertices carrying label `name`."""
        return self.labels == self.label_index(name)

    def vertices_of(self, name: str) -> np.ndarray:
        """Sorted vertex indices carrying label `name`."""
        return np.flatnonzero(self.mask(name)).astype(np.int64)

    def present_names(self) -> list[str]:
        """Names that label at least one vertex, in names order."""
        used = set(np.unique(self.labels[self.labels >= 0]).tolist())
        return [n for i, n in enumerate(self.names) if i in used]

    def colors(self) -> np.ndarray:
        """(V,3) uint8 display colours of the labels (see label_colors)."""
        return label_colors(self.labels, self.names)

    def check_mesh(self, mesh: ObjectMesh, source: str = "keyframe") -> None:
        """Raise KeyframeError if this keyframe does not belong to `mesh` (vertex count or hash)."""
        if mesh.vertex_count != self.vertex_count:
            raise KeyframeError(f"{source}: has {self.vertex_count} labels but mesh {mesh.uri or ''} has "
                                f"{mesh.vertex_count} vertices")
        if self.mesh_hash and self.mesh_hash != mesh.content_hash:
            raise KeyframeError(f"{source}: annotated on mesh {self.mesh_hash}, not on {mesh.uri or 'this mesh'} "
                                f"({mesh.content_hash})")

    @staticmethod
    def from_masks(masks: dict[str, np.ndarray], time: float, vertex_count: int | None = None,
                   mesh_hash: str = "") -> Keyframe:
        """Build from {name: (V,) bool mask or index array}; overlapping masks raise KeyframeError."""
        if vertex_count is None:
            bools = [np.asarray(m) for m in masks.values() if np.asarray(m).dtype == bool]
            if not bools:
                raise KeyframeError("from_masks: give vertex_count when masks are index arrays")
            vertex_count = len(bools[0])
        labels = np.full(vertex_count, NO_CONTACT, dtype=np.int32)
        for i, (name, m) in enumerate(masks.items()):
            m = np.asarray(m)
            idx = np.flatnonzero(m) if m.dtype == bool else m.astype(np.int64)
            clash = idx[labels[idx] != NO_CONTACT]
            if clash.size:
                raise KeyframeError(f"from_masks: label {name!r} overlaps an earlier label at vertices "
                                    f"{clash[:5].tolist()}")
            labels[idx] = i
        return Keyframe(labels, list(masks), time, mesh_hash)


def label_color(label: str) -> tuple[float, float, float]:
    """Display colour (RGB, 0..1) of a patch label: fixed for hand parts, from the name otherwise."""
    if label in HAND_PART_COLORS:
        return HAND_PART_COLORS[label]
    hue = (zlib.crc32(label.encode("utf-8")) % 360) / 360.0
    return colorsys.hsv_to_rgb(hue, 0.75, 0.9)


def label_rgb8(label: str) -> np.ndarray:
    """(3,) uint8 display colour of a patch label (label_color in 0..255)."""
    return np.round(np.asarray(label_color(label)) * 255.0).astype(np.uint8)


def label_colors(labels: np.ndarray, names: Sequence[str]) -> np.ndarray:
    """(V,3) uint8 colours: label_rgb8(names[label]), NO_CONTACT_COLOR for -1."""
    labels = np.asarray(labels)
    palette = np.array([label_rgb8(str(n)) for n in names] + [NO_CONTACT_COLOR], dtype=np.uint8).reshape(-1, 3)
    if labels.size and int(labels.max(initial=-1)) >= len(names):
        raise KeyframeError(f"label_colors: label {int(labels.max())} but only {len(names)} names")
    return palette[np.where(labels < 0, len(names), labels)]


# ---------------------------------------------------------------- files


def _prepare(keyframe: Keyframe, mesh: ObjectMesh | None, path: Path) -> str:
    keyframe.validate(str(path))
    mesh_hash = keyframe.mesh_hash
    if mesh is not None:
        keyframe.check_mesh(mesh, str(path))
        mesh_hash = mesh_hash or mesh.content_hash
    return mesh_hash


def save_keyframe(keyframe: Keyframe, path: str | Path, mesh: ObjectMesh | None = None) -> None:
    """Write a keyframe as .npz (mesh optional) or as a labelled, coloured .ply of `mesh` (required)."""
    path = Path(path)
    ext = path.suffix.lower()
    if ext not in (".npz", ".ply"):
        raise KeyframeError(f"{path}: unsupported keyframe format {ext!r} (use .npz or .ply)")
    mesh_hash = _prepare(keyframe, mesh, path)
    roots = json.dumps(keyframe.roots, sort_keys=True)
    starts = json.dumps({k: list(v) for k, v in keyframe.starts.items()}, sort_keys=True)
    if ext == ".npz":
        arrays: dict[str, np.ndarray] = {
            "format": np.array(FORMAT_NAME), "version": np.array(FORMAT_VERSION, dtype=np.int32),
            "labels": keyframe.labels.astype(np.int32),
            "names": np.array(keyframe.names, dtype=np.str_).reshape(len(keyframe.names)),
            "time": np.array(keyframe.time, dtype=np.float64),
            "mesh_hash": np.array(mesh_hash), "roots": np.array(roots), "starts": np.array(starts)}
        if keyframe.confidence is not None:
            arrays["confidence"] = keyframe.confidence
        with open(path, "wb") as fh:  # file handle: np.savez would append ".npz" to other names
            np.savez(fh, **arrays)  # type: ignore[arg-type]  # numpy's stub types **kwds as allow_pickle
        return
    if mesh is None:
        raise KeyframeError(f"{path}: a .ply keyframe stores the mesh too; pass mesh=")
    comments = [
        f"{FORMAT_NAME} {FORMAT_VERSION}",
        f"ct_time {keyframe.time!r}",
        f"ct_names {json.dumps(keyframe.names)}",
        f"ct_mesh_hash {mesh_hash}",
        f"ct_roots {roots}",
        f"ct_starts {starts}",
    ]
    extra = {"label": keyframe.labels}
    if keyframe.confidence is not None:  # integer PLY property: per mille
        extra["confidence_permille"] = np.rint(keyframe.confidence * 1000).astype(np.int32)
    fileio.write_ply(path, mesh.vertices, mesh.faces, label_colors(keyframe.labels, keyframe.names),
                     extra, comments)


def load_keyframe(path: str | Path) -> Keyframe:
    """Read a keyframe from .npz or labelled .ply (KeyframeError naming the file if malformed)."""
    return load_keyframe_with_mesh(path)[0]


def load_keyframe_with_mesh(path: str | Path) -> tuple[Keyframe, ObjectMesh | None]:
    """Read a keyframe and, for .ply files, the mesh stored alongside the labels (None for .npz)."""
    path = Path(path)
    if not path.exists():
        raise KeyframeError(f"{path}: keyframe file does not exist")
    ext = path.suffix.lower()
    if ext == ".npz":
        return _load_npz(path), None
    if ext == ".ply":
        return _load_ply(path)
    raise KeyframeError(f"{path}: unsupported keyframe format {ext!r} (use .npz or .ply)")


def _json(text: str, what: str, path: Path) -> object:
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise KeyframeError(f"{path}: {what} is not valid JSON: {exc}") from None


def _load_npz(path: Path) -> Keyframe:
    try:
        z = np.load(path, allow_pickle=False)
    except Exception as exc:  # zipfile/numpy raise several unrelated types for corrupt files
        raise KeyframeError(f"{path}: not a readable .npz file ({type(exc).__name__})") from None
    try:
        with z:
            return _read_npz(z, path)
    except KeyframeError:
        raise
    except Exception as exc:  # noqa: BLE001 - numpy/zipfile messages may quote the data: name the type only
        raise KeyframeError(f"{path}: malformed .npz keyframe ({type(exc).__name__})") from None


def _read_npz(z: Any, path: Path) -> Keyframe:
    missing = [k for k in ("labels", "names", "time") if k not in z.files]
    if missing:
        raise KeyframeError(f"{path}: missing array(s) {missing}")
    if "format" in z.files and str(z["format"]) != FORMAT_NAME:
        raise KeyframeError(f"{path}: not a {FORMAT_NAME!r} file (its 'format' array differs)")
    if "version" in z.files and int(z["version"]) > FORMAT_VERSION:
        raise KeyframeError(f"{path}: keyframe format version {int(z['version'])} is newer than "
                            f"supported ({FORMAT_VERSION})")
    try:
        time = float(np.asarray(z["time"]).reshape(()))
    except (TypeError, ValueError):
        raise KeyframeError(f"{path}: 'time' must be a single number (seconds)") from None
    names = [str(n) for n in np.atleast_1d(z["names"]).tolist()]
    labels = z["labels"]
    mesh_hash = str(z["mesh_hash"]) if "mesh_hash" in z.files else ""
    roots = _json(str(z["roots"]), "roots", path) if "roots" in z.files else {}
    starts = _json(str(z["starts"]), "starts", path) if "starts" in z.files else {}
    confidence = z["confidence"] if "confidence" in z.files else None
    if labels.size and not np.issubdtype(labels.dtype, np.integer):
        raise KeyframeError(f"{path}: 'labels' must be an integer array, got {labels.dtype}")
    return _build(path, labels, names, time, mesh_hash, roots, starts, confidence)


def _same_confidence(a: np.ndarray | None, b: np.ndarray | None) -> bool:
    """Both keyframes lack per-vertex confidence, or both have the same."""
    if a is None or b is None:
        return a is None and b is None
    return bool(np.array_equal(a, b))


def _build(path: Path, labels: np.ndarray, names: list[str], time: float, mesh_hash: str,
           roots: object, starts: object, confidence: np.ndarray | None = None) -> Keyframe:
    """A validated Keyframe from loaded fields; roots and starts are parsed JSON, checked here."""
    if not isinstance(roots, dict) or not isinstance(starts, dict):
        raise KeyframeError(f"{path}: roots and starts must be JSON objects keyed by label name")
    kf = Keyframe.__new__(Keyframe)
    kf.labels, kf.names, kf.time, kf.mesh_hash, kf.roots, kf.starts, kf.confidence = (
        labels, names, time, mesh_hash, roots, starts, confidence)
    kf.validate(str(path))
    return kf


def _load_ply(path: Path) -> tuple[Keyframe, ObjectMesh]:
    try:
        ply = fileio.read_ply(path)
    except (fileio.MeshFormatError, ValueError) as exc:
        raise KeyframeError(str(exc)) from None
    if "label" not in ply.vertex:
        raise KeyframeError(f"{path}: PLY has no per-vertex 'label' property")
    meta: dict[str, str] = {}
    for c in ply.comments:
        key, _, rest = c.partition(" ")
        meta[key] = rest.strip()
    for key in ("ct_time", "ct_names"):
        if key not in meta:
            raise KeyframeError(f"{path}: missing header comment '{key} ...' (see "
                                f"docs/meshes-and-keyframes.md)")
    try:
        time = float(meta["ct_time"])
    except ValueError:
        raise KeyframeError(f"{path}: header comment 'ct_time' is not a number of seconds") from None
    names = _json(meta["ct_names"], "ct_names", path)
    if not isinstance(names, list):
        raise KeyframeError(f"{path}: ct_names must be a JSON list of strings")
    v = np.stack([ply.vertex["x"], ply.vertex["y"], ply.vertex["z"]], axis=1).astype(np.float64)
    mesh = ObjectMesh(v, ply.faces, str(path.resolve()))
    roots = _json(meta.get("ct_roots", "{}"), "ct_roots", path)
    starts = _json(meta.get("ct_starts", "{}"), "ct_starts", path)
    mesh_hash = meta.get("ct_mesh_hash", "") or mesh.content_hash
    conf = ply.vertex.get("confidence_permille")
    conf = None if conf is None else np.asarray(conf, dtype=np.float32) / 1000
    return _build(path, ply.vertex["label"], names, time, mesh_hash, roots, starts, conf), mesh
