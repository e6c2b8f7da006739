"""The dataset layout (docs/dataset.md): objects, trials and the outputs built from them.

    DATASET/
      dataset.json                  format, version, build options (reconstruct, interpolate)
      objects/NAME/mesh.ply         the CAD mesh (metres); objects/NAME/object.json its identity
      trials/ID/trial.json          object, keyframes (scan bag or annotated keyframe, time s),
                                    labels file, events, notes
      trials/ID/scans/KEYFRAME/     scan bags (rosbag2 folders as the scanner writes them)
      trials/ID/keyframes/*.npz|ply annotated keyframes given directly
      outputs/reconstruct/ID/KEYFRAME-HASH/   coloured mesh, annotated keyframe, quality JSON
      store/                        the series of every trial (ct_dataset.store)
      reports/                      build reports (JSON + Markdown)

Plain files and dataclasses; nothing here runs a stage.
"""
from __future__ import annotations

import json
import re
import shutil
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from ct_mesh.keyframe import load_keyframe
from ct_mesh.mesh import load_mesh

from .files import atomic_write_json, read_format_json

FORMAT_NAME = "ct-dataset"
FORMAT_VERSION = 1
DATASET_FILE = "dataset.json"
TRIAL_FILE = "trial.json"
OBJECT_FILE = "object.json"
MESH_FILE = "mesh.ply"

#: Build options a new dataset starts with; `ct-dataset build --set stage.key=value` overrides one.
DEFAULT_OPTIONS: dict[str, dict[str, Any]] = {
    "reconstruct": {"views": 12, "color_method": "projection", "min_patch_area": None, "rig": None},
    "interpolate": {"fps": 10.0, "boundary_points": None, "boundary_spacing": None, "path_method": "flip",
                    "boundary_motion": "carried"},
}

_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,99}$")


class DatasetError(ValueError):
    """A dataset folder or an entry in it that cannot be used (the message names it)."""


def check_name(name: str, what: str) -> str:
    """A name usable as a folder: letters, digits, '_', '.', '-' (DatasetError naming `what`)."""
    if not _NAME.match(name or ""):
        raise DatasetError(f"{what} {name!r}: use letters, digits, '_', '.' and '-' (at most 100)")
    return name


@dataclass
class KeyframeSpec:
    """One keyframe of a trial: a scan bag to reconstruct or an annotated keyframe file."""

    name: str
    time: float                 # seconds
    bag: str | None = None      # scan bag folder, relative to the trial folder
    keyframe: str | None = None  # annotated keyframe file (.npz/.ply), relative to the trial folder


@dataclass
class Trial:
    """A trial as filed: which object, its keyframes in time order, labels, events, notes."""

    id: str
    object: str
    keyframes: list[KeyframeSpec]
    labels: str | None = None  # labels file for reconstruction, relative to the trial folder
    events: list[dict] = field(default_factory=list)  # [{"label", "kind": create|delete, "time"}]
    notes: str = ""
    folder: Path = Path()

    def to_json(self) -> dict:
        """The trial.json document."""
        return {"object": self.object, "keyframes": [asdict(k) for k in self.keyframes], "labels": self.labels,
                "events": self.events, "notes": self.notes}


class Dataset:
    """A dataset folder: its options, objects and trials (read from their JSON files)."""

    def __init__(self, root: str | Path) -> None:
        self.root = Path(root).resolve()
        doc = read_format_json(self.root / DATASET_FILE, FORMAT_NAME, DatasetError,
                               f"{self.root}: not a dataset (no {DATASET_FILE}; `ct-dataset init {root}`)")
        self.options: dict[str, dict[str, Any]] = {
            stage: {**defaults, **(doc.get("options", {}).get(stage) or {})}
            for stage, defaults in DEFAULT_OPTIONS.items()}

    # -- folders -------------------------------------------------------------------------------
    @property
    def objects_dir(self) -> Path:
        """objects/."""
        return self.root / "objects"

    @property
    def trials_dir(self) -> Path:
        """trials/."""
        return self.root / "trials"

    @property
    def outputs_dir(self) -> Path:
        """outputs/."""
        return self.root / "outputs"

    @property
    def store_dir(self) -> Path:
        """store/: the series of every trial."""
        return self.root / "store"

    @property
    def reports_dir(self) -> Path:
        """reports/."""
        return self.root / "reports"

    def mesh_path(self, name: str) -> Path:
        """objects/NAME/mesh.ply."""
        return self.objects_dir / name / MESH_FILE

    # -- contents ------------------------------------------------------------------------------
    def object_names(self) -> list[str]:
        """Every object with a mesh, sorted."""
        return sorted(p.parent.name for p in self.objects_dir.glob(f"*/{MESH_FILE}"))

    def trial_ids(self) -> list[str]:
        """Every trial folder with a trial.json, sorted."""
        return sorted(p.parent.name for p in self.trials_dir.glob(f"*/{TRIAL_FILE}"))

    def trial(self, trial_id: str) -> Trial:
        """Read trials/ID/trial.json (DatasetError naming the file if malformed)."""
        folder = self.trials_dir / trial_id
        path = folder / TRIAL_FILE
        try:
            doc = json.loads(path.read_text())
            keyframes = [KeyframeSpec(str(k["name"]), float(k["time"]), k.get("bag"), k.get("keyframe"))
                         for k in doc["keyframes"]]
            trial = Trial(trial_id, str(doc["object"]), keyframes, doc.get("labels"), list(doc.get("events") or []),
                          str(doc.get("notes") or ""), folder)
        except OSError as exc:
            raise DatasetError(f"{path}: cannot read ({exc.strerror})") from None
        except (ValueError, TypeError, KeyError) as exc:
            raise DatasetError(f"{path}: malformed trial file ({type(exc).__name__}: {exc})") from None
        for k in trial.keyframes:
            if (k.bag is None) == (k.keyframe is None):
                raise DatasetError(f"{path}: keyframe {k.name!r} needs exactly one of 'bag' and 'keyframe'")
        return trial

    # -- writing -------------------------------------------------------------------------------
    def add_object(self, name: str, mesh_file: str | Path) -> Path:
        """File an object's CAD mesh (validated) as objects/NAME/mesh.ply; an identical one is kept."""
        check_name(name, "object")
        mesh = load_mesh(mesh_file)
        target = self.mesh_path(name)
        if target.exists():
            if load_mesh(target, validate=False).content_hash != mesh.content_hash:
                raise DatasetError(f"object {name!r} exists with another mesh ({target}); choose another name")
            return target
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(mesh_file, target)
        atomic_write_json(target.parent / OBJECT_FILE, {
            "name": name, "content_hash": mesh.content_hash, "vertex_count": int(len(mesh.vertices)),
            "face_count": int(len(mesh.faces)), "source": str(Path(mesh_file).resolve())})
        return target

    def write_trial(self, trial: Trial) -> Path:
        """Write trials/ID/trial.json (atomically); the object must be filed first."""
        check_name(trial.id, "trial")
        if not self.mesh_path(trial.object).exists():
            raise DatasetError(f"trial {trial.id}: object {trial.object!r} is not in {self.objects_dir} "
                               "(add it with --mesh)")
        names = [k.name for k in trial.keyframes]
        if len(set(names)) != len(names):
            raise DatasetError(f"trial {trial.id}: keyframe names repeat ({names})")
        trial.keyframes.sort(key=lambda k: k.time)
        return atomic_write_json(self.trials_dir / trial.id / TRIAL_FILE, trial.to_json())

    def add_keyframes(self, trial_id: str, object_name: str, files: list[Path],
                      events: list[dict] | None = None) -> Trial:
        """File annotated keyframe files as a trial's keyframes (times from the files)."""
        trial = self._trial_or_new(trial_id, object_name)
        for f in files:
            kf = load_keyframe(f)
            check_name(f.stem, "keyframe file name")
            dest = trial.folder / "keyframes" / f.name
            dest.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(f, dest)
            trial.keyframes = [k for k in trial.keyframes if k.name != f.stem]
            trial.keyframes.append(KeyframeSpec(f.stem, float(kf.time), keyframe=f"keyframes/{f.name}"))
        if events is not None:
            trial.events = events
        self.write_trial(trial)
        return trial

    def add_bag(self, bag: Path, object_name: str, time: float | None = None, trial_id: str | None = None,
                keyframe_name: str | None = None, labels: Path | None = None, time_step: float = 1.0) -> Trial:
        """File a scan bag (copied) as a trial's keyframe; trial and keyframe names from the bag by default.

        Without `time` the keyframe comes `time_step` seconds after the trial's last keyframe (0 if first).
        """
        from ct_capture.bag import ScanBagError, ScanBagReader

        try:
            with ScanBagReader(bag) as reader:
                views = reader.views()
        except ScanBagError as exc:
            raise DatasetError(str(exc)) from None
        if not views and (trial_id is None or keyframe_name is None):
            raise DatasetError(f"{bag}: no ScanView records; give --trial and --keyframe")
        tid = check_name(trial_id or views[0].trial_id, "trial")
        kname = check_name(keyframe_name or views[0].keyframe_name, "keyframe")
        trial = self._trial_or_new(tid, object_name)
        dest = trial.folder / "scans" / kname
        if dest.exists():
            raise DatasetError(f"trial {tid} already has a scan of keyframe {kname!r} ({dest})")
        if time is None:
            time = max((k.time for k in trial.keyframes), default=-time_step) + time_step
        shutil.copytree(bag, dest)
        trial.keyframes.append(KeyframeSpec(kname, float(time), bag=f"scans/{kname}"))
        if labels is not None:
            shutil.copyfile(labels, trial.folder / "labels.yaml")
            trial.labels = "labels.yaml"
        self.write_trial(trial)
        return trial

    def _trial_or_new(self, trial_id: str, object_name: str) -> Trial:
        check_name(trial_id, "trial")
        if (self.trials_dir / trial_id / TRIAL_FILE).exists():
            trial = self.trial(trial_id)
            if trial.object != object_name:
                raise DatasetError(f"trial {trial_id} is of object {trial.object!r}, not {object_name!r}")
            return trial
        return Trial(trial_id, object_name, [], folder=self.trials_dir / trial_id)


def init_dataset(root: str | Path, options: dict[str, dict[str, Any]] | None = None) -> Dataset:
    """Lay out a new dataset folder (empty or missing); returns it."""
    root = Path(root)
    if (root / DATASET_FILE).exists():
        raise DatasetError(f"{root}: already a dataset ({DATASET_FILE} exists)")
    if root.exists() and any(root.iterdir()):
        raise DatasetError(f"{root}: exists and is not empty; choose a new folder")
    opts = {stage: {**d, **((options or {}).get(stage) or {})} for stage, d in DEFAULT_OPTIONS.items()}
    for sub in ("objects", "trials", "outputs", "store", "reports"):
        (root / sub).mkdir(parents=True, exist_ok=True)
    atomic_write_json(root / DATASET_FILE, {"format": FORMAT_NAME, "version": FORMAT_VERSION, "options": opts})
    return Dataset(root)


_STAMP = re.compile(r"_(\d{8}T\d{6})$")


def bag_folders(folder: Path) -> list[Path]:
    """The rosbag2 folders at or under `folder` (with metadata.yaml), in recording order.

    The scanner names a bag `<trial>_<keyframe>_<UTC YYYYmmddTHHMMSS>` (ct_capture.scan.bag_folder):
    sorted by that stamp, then by name.
    """
    if (folder / "metadata.yaml").is_file():
        return [folder]

    def order(p: Path) -> tuple[str, str]:
        m = _STAMP.search(p.name)
        return (m.group(1) if m else "", p.name)

    return sorted((p.parent for p in folder.rglob("metadata.yaml")), key=order)
