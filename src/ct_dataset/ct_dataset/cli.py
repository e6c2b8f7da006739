"""`ct-dataset`: lay out a dataset, file recordings into it, build it (Ray), read and export it.

    ct-dataset init DATASET
    ct-dataset add DATASET SOURCE... --object NAME [--mesh FILE] [--trial ID] [--times T,...]
    ct-dataset set DATASET STAGE.KEY=VALUE...
    ct-dataset build DATASET [--address ray://HOST:10001] [--cpus N] [--quiet]
    ct-dataset info DATASET
    ct-dataset export DATASET TRIAL OUT [--no-frame-ply]

Layout and formats: docs/dataset.md. Bad input prints one `error:` line and exits with code 2.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from ct_mesh.commands import run_command

from .files import atomic_write_json
from .layout import DATASET_FILE, DEFAULT_OPTIONS, Dataset, DatasetError, bag_folders, init_dataset

PROG = "ct-dataset"


def parse_setting(text: str) -> tuple[str, str, Any]:
    """'stage.key=value' -> (stage, key, value parsed as JSON, else the string)."""
    name, sep, raw = text.partition("=")
    stage, dot, key = name.partition(".")
    if not sep or not dot or stage not in DEFAULT_OPTIONS or key not in DEFAULT_OPTIONS[stage]:
        known = ", ".join(f"{s}.{k}" for s, d in DEFAULT_OPTIONS.items() for k in d)
        raise DatasetError(f"setting {text!r}: expected STAGE.KEY=VALUE with one of {known}")
    try:
        value = json.loads(raw)
    except ValueError:
        value = raw
    return stage, key, value


def _read_events(path: str | None) -> list[dict] | None:
    if path is None:
        return None
    from ct_interpolate.cli import read_events

    return [{"label": e.label, "kind": e.kind, "time": e.time} for e in read_events(path)]


def _times(text: str | None, count: int) -> list[float] | None:
    if text is None:
        return None
    try:
        times = [float(x) for x in text.split(",")]
    except ValueError:
        raise DatasetError(f"--times {text!r}: expected comma-separated seconds") from None
    if len(times) != count:
        raise DatasetError(f"--times gives {len(times)} times for {count} scan bag(s)")
    return times


def cmd_init(a: argparse.Namespace) -> int:
    """Lay out a new dataset."""
    ds = init_dataset(a.dataset)
    print(f"dataset {ds.root}: objects/, trials/, outputs/, store/, reports/ and {DATASET_FILE}")
    return 0


def cmd_add(a: argparse.Namespace) -> int:
    """File scan bags (or a folder of them) or annotated keyframe files into a trial."""
    ds = Dataset(a.dataset)
    if a.mesh:
        ds.add_object(a.object, a.mesh)
    elif a.object not in ds.object_names():
        raise DatasetError(f"object {a.object!r} is not in the dataset; give its CAD mesh with --mesh")
    sources = [Path(s) for s in a.sources]
    for s in sources:
        if not s.exists():
            raise DatasetError(f"{s}: no such file or folder")
    files = [s for s in sources if s.is_file()]
    if files:
        if not a.trial:
            raise DatasetError("annotated keyframe files need --trial")
        bad = [str(f) for f in files if f.suffix.lower() not in (".npz", ".ply")]
        if bad:
            raise DatasetError(f"not a keyframe file (.npz/.ply) nor a scan bag folder: {', '.join(bad)}")
        trial = ds.add_keyframes(a.trial, a.object, files, _read_events(a.events))
        print(f"trial {trial.id}: {len(trial.keyframes)} keyframe(s) "
              f"({', '.join(f'{k.name}@{k.time:g}s' for k in trial.keyframes)})")
    bags = [b for s in sources if s.is_dir() for b in bag_folders(s)]
    if any(s.is_dir() for s in sources) and not bags:
        raise DatasetError(f"no scan bags (folders with metadata.yaml) in {', '.join(map(str, sources))}")
    times = _times(a.times, len(bags))
    filed: dict[str, Any] = {}
    for i, bag in enumerate(bags):
        trial = ds.add_bag(bag, a.object, time=times[i] if times else None, trial_id=a.trial,
                           keyframe_name=a.keyframe if len(bags) == 1 else None,
                           labels=Path(a.labels) if a.labels else None, time_step=a.time_step)
        filed[trial.id] = trial
    for trial in filed.values():
        if a.events:
            trial.events = _read_events(a.events) or []
            ds.write_trial(trial)
        print(f"trial {trial.id}: {len(trial.keyframes)} keyframe(s) "
              f"({', '.join(f'{k.name}@{k.time:g}s' for k in trial.keyframes)})")
    return 0


def cmd_set(a: argparse.Namespace) -> int:
    """Change build options in dataset.json (what depends on them is rebuilt next time)."""
    ds = Dataset(a.dataset)
    for text in a.settings:
        stage, key, value = parse_setting(text)
        ds.options[stage][key] = value
        print(f"{stage}.{key} = {json.dumps(value)}")
    doc = json.loads((ds.root / DATASET_FILE).read_text())
    doc["options"] = ds.options
    atomic_write_json(ds.root / DATASET_FILE, doc)
    return 0


def cmd_build(a: argparse.Namespace) -> int:
    """Build the dataset; exit 1 if any trial failed (the rest are built)."""
    from .build import build

    def session() -> bool:  # without importing ray (a second or two) when nothing needs it
        ray = sys.modules.get("ray")
        return ray is not None and ray.is_initialized()

    ours = not session()  # a caller's session (tests, notebooks) is left running
    try:
        result = build(a.dataset, address=a.address, num_cpus=a.cpus, quiet=a.quiet, ray_temp_dir=a.temp_dir,
                       retry_failed=a.retry_failed)
    finally:
        if ours and session():
            sys.modules["ray"].shutdown()
    print(open_report_text(result.markdown_path, a.quiet))
    print(f"report: {result.json_path} and {result.markdown_path}")
    return 1 if result.failed else 0


def open_report_text(path: Path, quiet: bool) -> str:
    """The printed summary: the Markdown report up to its per-trial table (all of it unless quiet)."""
    text = path.read_text()
    return text.split("\n## Trials")[0].rstrip() if quiet or text.count("\n") > 80 else text.rstrip()


def cmd_info(a: argparse.Namespace) -> int:
    """Print the store's trials (object, frames, patches)."""
    from .store import open as open_store

    store = open_store(a.dataset)
    print(f"{store.root}: {len(store)} trial(s)")
    for s in store:
        e = s.entry
        print(f"  {s.id:24s} {e['object']:14s} {e['frames']:5d} frames  {len(e['labels'])} patches "
              f"({', '.join(e['labels'])})")
    return 0


def cmd_export(a: argparse.Namespace) -> int:
    """Write one trial as ct-interpolate's series.npz, series.json and frame PLYs."""
    from .store import open as open_store

    out = Path(a.out)
    if (out / "series.json").exists() and not a.overwrite:
        raise DatasetError(f"{out}: already holds a series; choose another folder or pass --overwrite")
    written = open_store(a.dataset)[a.trial].export(out, frame_ply=not a.no_frame_ply)
    for k, v in written.items():
        print(f"  {k:7s} {v}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The ct-dataset argument parser."""
    p = argparse.ArgumentParser(prog=PROG, description="Contact-series datasets: lay out, file, build, read.")
    sub = p.add_subparsers(dest="command", required=True)
    s = sub.add_parser("init", help="lay out a new dataset folder")
    s.add_argument("dataset")
    s.set_defaults(func=cmd_init)
    s = sub.add_parser("add", help="file scan bags, a folder of them, or annotated keyframe files")
    s.add_argument("dataset")
    s.add_argument("sources", nargs="+", metavar="SOURCE",
                   help="scan bag folder, folder of scan bags (a day's scan.launch.py recordings), "
                        "or .npz/.ply keyframes")
    s.add_argument("--object", required=True, help="the object's name in the dataset")
    s.add_argument("--mesh", help="the object's CAD mesh (PLY/OBJ/STL, metres), filed if the object is new")
    s.add_argument("--trial", help="trial id (default: the bag's trial_id; required for keyframe files)")
    s.add_argument("--keyframe", help="keyframe name of a single bag (default: the bag's keyframe_name)")
    s.add_argument("--times", metavar="T0,T1,...", help="keyframe time (s) of each scan bag, in order")
    s.add_argument("--time-step", type=float, default=1.0,
                   help="without --times: a trial's bags at this spacing (s) in recording order (default 1)")
    s.add_argument("--labels", help="labels file for the reconstruction (YAML label -> point or vertex)")
    s.add_argument("--events", help='JSON list of {"label", "kind", "time"} (creation/deletion events)')
    s.set_defaults(func=cmd_add)
    s = sub.add_parser("set", help="change build options (dataset.json)")
    s.add_argument("dataset")
    s.add_argument("settings", nargs="+", metavar="STAGE.KEY=VALUE")
    s.set_defaults(func=cmd_set)
    s = sub.add_parser("build", help="build every trial not built yet (Ray: local, or --address / RAY_ADDRESS)")
    s.add_argument("dataset")
    s.add_argument("--address", help="an existing Ray cluster (e.g. ray://HOST:10001; default RAY_ADDRESS, "
                                     "else a local one); the dataset must be at the same path on every node")
    s.add_argument("--cpus", type=int, help="CPUs of the local Ray cluster (default: all)")
    s.add_argument("--retry-failed", action="store_true",
                   help="run again trials that failed before with the same inputs (default: report them)")
    s.add_argument("--temp-dir", help="the local Ray cluster's session folder (default Ray's, /tmp/ray)")
    s.add_argument("--quiet", action="store_true", help="no progress bar, summary only")
    s.set_defaults(func=cmd_build)
    s = sub.add_parser("info", help="list the store's trials")
    s.add_argument("dataset")
    s.set_defaults(func=cmd_info)
    s = sub.add_parser("export", help="one trial as ct-interpolate's series.npz/json and frame PLYs")
    s.add_argument("dataset")
    s.add_argument("trial")
    s.add_argument("out")
    s.add_argument("--no-frame-ply", action="store_true", help="skip the per-frame PLY files")
    s.add_argument("--overwrite", action="store_true", help="replace a series already in OUT")
    s.set_defaults(func=cmd_export)
    return p


def main(argv: list[str] | None = None) -> int:
    """Console entry point; 2 with one error line for bad input, 1 if a build had failures."""
    args = build_parser().parse_args(argv)
    return run_command(PROG, lambda: args.func(args))


if __name__ == "__main__":
    sys.exit(main())
