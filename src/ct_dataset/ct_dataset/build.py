"""`ct-dataset build`: every trial of a dataset to its series, incrementally, as Ray tasks.

Planning (in the driver) hashes each trial's inputs and options into the names of its outputs:
a reconstruction of a scan bag is `outputs/reconstruct/ID/KEYFRAME-HASH/`, a series is
`store/shards/ID-HASH.npz`. An output that exists is done (it was moved into place whole), so a
rerun does nothing, a changed option redoes what depends on it, and a killed build resumes where
it stopped. What remains runs as Ray tasks with declared CPUs and memory (reconstruct a keyframe;
interpolate a trial, depending on its reconstructions through their object refs); each object mesh
is put in the object store once. A failing task is reported and its trial skipped; Ray retries a
task whose worker died. The store index and the build report are written at the end.
"""
from __future__ import annotations

import json
import os
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from ct_mesh.mesh import ObjectMesh

from . import store as st
from .files import HashCache, atomic_folder, atomic_write_bytes, atomic_write_json, digest, short
from .layout import MESH_FILE, OBJECT_FILE, Dataset, DatasetError, Trial

#: Bumped when a stage's output for the same inputs changes, so old outputs are not taken as done.
RECONSTRUCT_VERSION = 1

#: Declared per task: Ray places a task where this much is free (a logical reservation, bytes).
RECONSTRUCT_CPUS, RECONSTRUCT_MEMORY = 1, 2 * 2**30
INTERPOLATE_CPUS, INTERPOLATE_MEMORY = 1, 512 * 2**20
#: Ray re-runs a task whose worker process died (killed, out of memory) up to this many times;
#: an exception from the stage itself (bad input) is deterministic and is not retried.
MAX_RETRIES = 2


# ---------------------------------------------------------------------------------------------
# The tasks (plain functions; the driver wraps them with ray.remote)
# ---------------------------------------------------------------------------------------------
_WORKER_MESHES: dict[str, ObjectMesh] = {}


def _worker_mesh(mesh: ObjectMesh, key: str) -> ObjectMesh:
    """One ObjectMesh per mesh per worker process, so the stages' per-mesh caches carry across tasks."""
    return _WORKER_MESHES.setdefault(key, mesh)


def reconstruct_keyframe(mesh: ObjectMesh, job: dict) -> dict:
    """Reconstruct one scan bag into job['out'] (a folder, moved into place whole); returns its summary."""
    from ct_reconstruct.pipeline import ReconstructOptions, reconstruct, write_outputs
    from ct_reconstruct.rig import load_rig_prior

    out = Path(job["out"])
    quality_path = out / f"{job['keyframe']}_quality.json"
    t0 = time.perf_counter()
    if not quality_path.exists():  # a retried task whose first try finished is not redone
        o = job["options"]
        opts = ReconstructOptions(view_count=int(o["views"]), keyframe_time=float(job["time"]),
                                  labels_file=job["labels"])
        opts.color.method = o["color_method"]
        if o.get("min_patch_area") is not None:
            opts.patches.min_patch_area = float(o["min_patch_area"])
        if o.get("rig"):
            opts.rig = load_rig_prior(o["rig"])
        result = reconstruct(job["bag"], _worker_mesh(mesh, job["mesh_key"]), options=opts)
        with atomic_folder(out) as tmp:
            write_outputs(result, tmp, stem=job["keyframe"], report=False)
            # write_outputs records the paths it wrote (the temp folder): name the final ones
            q = json.loads((tmp / quality_path.name).read_text())
            q["files"] = {k: str(out / Path(v).name) for k, v in q.get("files", {}).items()}
            atomic_write_json(tmp / quality_path.name, q)
    q = json.loads(quality_path.read_text())
    return {"keyframe": str(out / f"{job['keyframe']}_keyframe.npz"), "seconds": time.perf_counter() - t0,
            "quality": {"keyframe": job["keyframe"], "views": len(q["view_indices"]),
                        "icp_fitness_min": min(q["icp_fitness"]), "icp_rmse_max_mm": max(q["icp_rmse"]) * 1e3,
                        "colored_fraction": q["colored_vertex_fraction"], "patch_count": q["patch_count"],
                        "warnings": q.get("warnings", [])}}


def interpolate_trial(mesh: ObjectMesh, job: dict, *keyframes: str | dict) -> dict:
    """Interpolate one trial's keyframes and write its shard (atomically); returns its summary."""
    from ct_interpolate.core import InterpolationOptions, interpolate
    from ct_mesh.keyframe import PatchEvent, load_keyframe

    t0 = time.perf_counter()
    paths = [k["keyframe"] if isinstance(k, dict) else k for k in keyframes]
    kfs = [load_keyframe(p) for p in paths]
    kfs = [_with_time(k, t) for k, t in zip(kfs, job["times"])]
    o = job["options"]
    options = InterpolationOptions(frame_rate=float(o["fps"]), boundary_point_count=o["boundary_points"],
                                   boundary_point_spacing=o["boundary_spacing"], path_method=o["path_method"],
                                   boundary_motion=o["boundary_motion"],
                                   events=[PatchEvent(str(e["label"]), str(e["kind"]), float(e["time"]))
                                           for e in job["events"]])
    interp = interpolate(_worker_mesh(mesh, job["mesh_key"]), kfs, options)
    arrays = st.shard_arrays(interp, job["trial"], job["object"])
    st.write_shard(job["out"], arrays)
    present = arrays["present"]
    return {"frames": int(interp.frame_count), "labels": list(interp.labels),
            "patch_frames": int(present.sum()), "seconds": time.perf_counter() - t0,
            "stage_timings_s": {k: round(float(v), 4) for k, v in interp.stage_timings.items()}}


def _with_time(keyframe: Any, t: float) -> Any:
    import dataclasses

    return keyframe if float(keyframe.time) == float(t) else dataclasses.replace(keyframe, time=float(t))


# ---------------------------------------------------------------------------------------------
# Planning
# ---------------------------------------------------------------------------------------------
@dataclass
class TrialPlan:
    """What one trial needs: its reconstruction jobs, its interpolation job, or why it cannot run."""

    trial: str
    object: str = ""
    mesh_hash: str = ""      # content hash (object.json)
    mesh_key: str = ""       # hash of the mesh file's bytes (part of every output name)
    reconstruct: list[dict] = field(default_factory=list)   # jobs (existing outputs have done=True)
    keyframes: list[str | int] = field(default_factory=list)  # keyframe file, or index into reconstruct
    interpolate: dict = field(default_factory=dict)
    error: str = ""          # planning failed (missing keyframe, malformed trial, ...) or a known failure
    stage: str = ""          # where it failed
    known_failure: bool = False  # these inputs failed before (a failure record): not run again

    @property
    def done(self) -> bool:
        """The trial's series exists."""
        return bool(self.interpolate) and Path(self.interpolate["out"]).exists()


def _reconstruct_options(ds: Dataset, hashes: HashCache) -> dict:
    o = dict(ds.options["reconstruct"])
    if o.get("rig"):
        rig = Path(o["rig"]) if Path(o["rig"]).is_absolute() else ds.root / o["rig"]
        o["rig"] = str(rig)
        o["rig_hash"] = hashes.file(rig)
    return o


def failure_record(ds: Dataset, trial_id: str, key: str) -> Path:
    """outputs/failed/ID-HASH.json: these inputs failed with a deterministic error (stage, message)."""
    return ds.outputs_dir / "failed" / f"{trial_id}-{short(key)}.json"


def plan_trial(ds: Dataset, trial_id: str, hashes: HashCache, recon_opts: dict,
               retry_failed: bool = False) -> TrialPlan:
    """Hash one trial's inputs and options into its jobs and output names (no stage runs).

    Inputs that failed before with an error of the input (a failure record) are not run again
    unless `retry_failed`: they would fail the same way.
    """
    plan = TrialPlan(trial_id)
    try:
        trial: Trial = ds.trial(trial_id)
        plan.object = trial.object
        mesh_path = ds.mesh_path(trial.object)
        if not mesh_path.exists():
            raise DatasetError(f"object {trial.object!r} has no mesh ({mesh_path})")
        plan.mesh_key = hashes.file(mesh_path)
        plan.mesh_hash = json.loads((mesh_path.parent / OBJECT_FILE).read_text())["content_hash"]
        if len(trial.keyframes) < 2:
            raise DatasetError(f"trial {trial_id} has {len(trial.keyframes)} keyframe(s); a series needs 2 or more")
        labels = str(trial.folder / trial.labels) if trial.labels else None
        labels_hash = hashes.file(labels) if labels else None
        inputs = []
        for k in trial.keyframes:
            if k.keyframe is not None:
                path = trial.folder / k.keyframe
                if not path.is_file():
                    raise DatasetError(f"keyframe {k.name!r} is missing: {path}")
                inputs.append({"name": k.name, "time": k.time, "file": hashes.file(path)})
                plan.keyframes.append(str(path))
                continue
            bag = trial.folder / str(k.bag)
            if not bag.is_dir():
                raise DatasetError(f"scan bag of keyframe {k.name!r} is missing: {bag}")
            key = digest({"stage": "reconstruct", "version": RECONSTRUCT_VERSION, "bag": hashes.folder(bag),
                          "mesh": plan.mesh_key, "labels": labels_hash, "time": k.time, "trial": trial_id,
                          "keyframe": k.name, "options": recon_opts})
            out = ds.outputs_dir / "reconstruct" / trial_id / f"{k.name}-{short(key)}"
            plan.keyframes.append(len(plan.reconstruct))
            plan.reconstruct.append({"trial": trial_id, "keyframe": k.name, "bag": str(bag), "labels": labels,
                                     "time": k.time, "options": recon_opts, "out": str(out),
                                     "mesh_key": plan.mesh_key, "done": out.is_dir()})
            inputs.append({"name": k.name, "time": k.time, "reconstruct": key})
        iopts = ds.options["interpolate"]
        key = digest({"stage": "interpolate", "version": st.SHARD_VERSION, "mesh": plan.mesh_key,
                      "keyframes": inputs, "events": trial.events, "options": iopts, "trial": trial_id,
                      "object": trial.object})
        plan.interpolate = {"trial": trial_id, "object": trial.object, "times": [k.time for k in trial.keyframes],
                            "events": trial.events, "options": iopts, "mesh_key": plan.mesh_key,
                            "out": str(ds.store_dir / "shards" / f"{trial_id}-{short(key)}.npz"), "key": key}
        record = failure_record(ds, trial_id, key)
        if not retry_failed and record.exists() and not plan.done:
            failed = json.loads(record.read_text())
            plan.error, plan.stage, plan.known_failure = failed["error"], failed["stage"], True
    except (DatasetError, OSError, ValueError, KeyError) as exc:
        from ct_mesh.commands import describe

        plan.error, plan.stage = describe(exc), "plan"
    return plan


# ---------------------------------------------------------------------------------------------
# Ray
# ---------------------------------------------------------------------------------------------
def init_ray(address: str | None = None, num_cpus: int | None = None, temp_dir: str | None = None) -> dict:
    """Connect to a cluster (`address`, else RAY_ADDRESS) or start a quiet local one; returns what it has."""
    import logging

    import ray

    if not ray.is_initialized():
        # Ray says at every start that token authentication is on (its default, kept): not news to a user.
        logging.getLogger("ray._private.authentication.authentication_token_setup").setLevel(logging.ERROR)
        kwargs: dict[str, Any] = {"include_dashboard": False, "logging_level": logging.WARNING,
                                  "configure_logging": True, "log_to_driver": False}
        if address or os.environ.get("RAY_ADDRESS"):
            ray.init(address=address, **kwargs)
        else:
            try:
                ray.init(num_cpus=num_cpus, _temp_dir=temp_dir, **kwargs)
            except Exception as exc:  # Ray raises a bare Exception when its node misses its fixed 30 s
                if "timed out during startup" not in str(exc):
                    raise
                load = os.getloadavg()[0]
                raise RuntimeError(f"the local Ray cluster did not start within Ray's 30 s (load average "
                                   f"{load:.1f} on {os.cpu_count()} cores); try again when the machine is "
                                   f"less loaded, or start one with `ray start --head` and pass --address") from None
    nodes = [n for n in ray.nodes() if n.get("Alive")]
    return {"address": address or os.environ.get("RAY_ADDRESS") or "local", "nodes": len(nodes),
            "cpus": float(ray.cluster_resources().get("CPU", 0))}


# ---------------------------------------------------------------------------------------------
# The build
# ---------------------------------------------------------------------------------------------
@dataclass
class BuildResult:
    """What a build did: per trial status, counts, the report's paths."""

    report: dict
    json_path: Path
    markdown_path: Path

    @property
    def failed(self) -> list[dict]:
        """The failure list."""
        return list(self.report["failures"])


def _progress_bar(total: int, quiet: bool) -> Any:
    from tqdm import tqdm

    return tqdm(total=total, desc="build", unit="task", disable=quiet or total == 0, file=sys.stderr,
                dynamic_ncols=True, bar_format="{desc} {bar} {n_fmt}/{total_fmt} [{elapsed}<{remaining}{postfix}]")


def build(root: str | Path, address: str | None = None, num_cpus: int | None = None, quiet: bool = False,
          ray_temp_dir: str | None = None, on_submitted: Callable[[int], None] | None = None,
          retry_failed: bool = False) -> BuildResult:
    """Build every trial of the dataset at `root` that is not built yet; returns the report.

    A trial whose unchanged inputs failed before is reported again, not rerun, unless `retry_failed`.
    """
    started = datetime.now(UTC)
    t_start = time.perf_counter()
    ds = Dataset(root)
    hashes = HashCache(ds.root / ".cache" / "hashes.json")
    recon_opts = _reconstruct_options(ds, hashes)
    plans = [plan_trial(ds, tid, hashes, recon_opts, retry_failed) for tid in ds.trial_ids()]
    hashes.save()
    t_plan = time.perf_counter() - t_start
    todo = [p for p in plans if not p.error and not p.done]
    counts = {"reconstruct": [0, sum(1 for p in todo for j in p.reconstruct if not j["done"])],
              "interpolate": [0, len(todo)], "failed": 0}
    summaries: dict[str, dict] = {}
    ray_info: dict = {"address": "not started (nothing to build)"}
    if todo:
        summaries = _run(ds, todo, counts, address, num_cpus, quiet, ray_temp_dir, on_submitted)
        ray_info = summaries.pop("__ray__")
    return _finish(ds, plans, summaries, started, time.perf_counter() - t_start, t_plan, ray_info, counts)


def _run(ds: Dataset, todo: list[TrialPlan], counts: dict, address: str | None, num_cpus: int | None,
         quiet: bool, ray_temp_dir: str | None, on_submitted: Callable[[int], None] | None) -> dict[str, dict]:
    import ray
    from ray.exceptions import RayError, RayTaskError

    from ct_mesh.commands import EXPECTED_FAILURES, describe
    from ct_mesh.mesh import load_mesh

    t0 = time.perf_counter()
    info = init_ray(address, num_cpus, ray_temp_dir)
    info["start_s"] = round(time.perf_counter() - t0, 3)  # starting or joining the cluster
    recon_task = ray.remote(num_cpus=RECONSTRUCT_CPUS, memory=RECONSTRUCT_MEMORY,
                            max_retries=MAX_RETRIES)(reconstruct_keyframe)
    interp_task = ray.remote(num_cpus=INTERPOLATE_CPUS, memory=INTERPOLATE_MEMORY,
                             max_retries=MAX_RETRIES)(interpolate_trial)
    meshes: dict[str, Any] = {}  # object name -> ObjectRef: each mesh goes to the object store once
    out: dict[str, dict] = {}
    refs: dict[Any, tuple[str, str, int]] = {}  # ref -> (trial, stage, reconstruct index)
    for p in todo:
        try:
            if p.object not in meshes:
                # uri relative to the dataset: a copy or another node's mount gives the same series bytes
                mesh = replace(load_mesh(ds.mesh_path(p.object)), uri=f"objects/{p.object}/{MESH_FILE}")
                st.write_mesh(ds.store_dir, mesh)
                meshes[p.object] = ray.put(mesh)
        except (OSError, ValueError) as exc:
            out[p.trial] = {"status": "failed", "stage": "plan", "error": f"object {p.object}: {describe(exc)}"}
            continue
        mref = meshes[p.object]
        args: list[Any] = []
        recon: list[Any] = []
        for i, job in enumerate(p.reconstruct):
            ref = recon_task.options(name=f"reconstruct:{p.trial}/{job['keyframe']}").remote(mref, job)
            refs[ref] = (p.trial, "reconstruct", i)
            recon.append(ref)
        for k in p.keyframes:
            args.append(recon[k] if isinstance(k, int) else k)
        ref = interp_task.options(name=f"interpolate:{p.trial}").remote(mref, p.interpolate, *args)
        refs[ref] = (p.trial, "interpolate", -1)
        out[p.trial] = {"status": "running", "reconstruct": [None] * len(p.reconstruct)}
    if on_submitted is not None:
        on_submitted(len(refs))
    bar = _progress_bar(len(refs), quiet)

    def postfix() -> str:
        r, i = counts["reconstruct"], counts["interpolate"]
        return f"reconstruct {r[0]}/{r[1]}  interpolate {i[0]}/{i[1]}  failed {counts['failed']}"

    bar.set_postfix_str(postfix())
    pending = list(refs)
    while pending:
        ready, pending = ray.wait(pending, num_returns=1)
        for ref in ready:
            trial, stage, index = refs[ref]
            entry = out[trial]
            try:
                value = ray.get(ref)
            except (RayTaskError, RayError) as exc:
                cause = getattr(exc, "cause", None) or exc
                if entry["status"] != "failed":  # the first failure is the cause; dependants repeat it
                    # an error of the input fails again with the same input; a dead worker may not
                    entry.update(status="failed", stage=stage, error=describe(cause),
                                 deterministic=isinstance(cause, EXPECTED_FAILURES))
                    counts["failed"] += 1
                if stage == "reconstruct":
                    counts["reconstruct"][0] += 1
            else:
                if stage == "reconstruct":
                    entry["reconstruct"][index] = value
                    counts["reconstruct"][0] += 1
                else:
                    entry.update(status="built", **value)
                    counts["interpolate"][0] += 1
            bar.update(1)
            bar.set_postfix_str(postfix())
    bar.close()
    out["__ray__"] = info
    return out


def _quality_of(out_dir: str, keyframe: str) -> dict | None:
    """The summary of an existing reconstruction (from its quality JSON), None if unreadable."""
    try:
        q = json.loads((Path(out_dir) / f"{keyframe}_quality.json").read_text())
    except (OSError, ValueError):
        return None
    return {"keyframe": keyframe, "views": len(q["view_indices"]), "icp_fitness_min": min(q["icp_fitness"]),
            "icp_rmse_max_mm": max(q["icp_rmse"]) * 1e3, "colored_fraction": q["colored_vertex_fraction"],
            "patch_count": q["patch_count"], "warnings": q.get("warnings", [])}


def _finish(ds: Dataset, plans: list[TrialPlan], summaries: dict[str, dict], started: datetime, wall: float,
            t_plan: float, ray_info: dict, counts: dict) -> BuildResult:
    """Write the store index (the built trials), prune stale outputs, write the report."""
    index_path = ds.store_dir / st.INDEX_NAME
    try:
        previous = json.loads(index_path.read_text()).get("trials", {})
    except (OSError, ValueError):
        previous = {}
    index: dict[str, dict] = {}
    trials: dict[str, dict] = {}
    for p in plans:
        s = summaries.get(p.trial)
        row: dict[str, Any] = {"object": p.object}
        if p.error:
            row.update(status="failed", stage=p.stage, error=p.error)
            if p.known_failure:
                row["known"] = True  # failed before with these inputs; not run again
        elif s is not None and s["status"] == "failed":
            row.update(status="failed", stage=s["stage"], error=s["error"])
            if s.get("deterministic"):
                atomic_write_json(failure_record(ds, p.trial, p.interpolate["key"]),
                                  {"stage": s["stage"], "error": s["error"], "key": p.interpolate["key"]})
        elif p.done:
            shard = str(Path(p.interpolate["out"]).relative_to(ds.store_dir))
            old = previous.get(p.trial, {})
            if s is None and old.get("shard") == shard:
                row.update(status="cached", frames=old["frames"], labels=old["labels"],
                           patch_frames=old["patch_frames"])
            elif s is None:  # built by an earlier (killed) run: read its figures from the shard
                row.update(status="cached", **_shard_summary(Path(p.interpolate["out"])))
            else:
                row.update(status="built", frames=s["frames"], labels=s["labels"], patch_frames=s["patch_frames"],
                           interpolate_s=round(s["seconds"], 3))
                recon = [r for r in s.get("reconstruct", []) if r]
                if recon:
                    row["reconstruct_s"] = [round(r["seconds"], 3) for r in recon]
            index[p.trial] = {"shard": shard, "object": p.object, "mesh_hash": p.mesh_hash, "frames": row["frames"],
                              "labels": row["labels"], "patch_frames": row["patch_frames"],
                              "key": p.interpolate["key"]}
        else:
            row.update(status="failed", stage="interpolate", error="no output (the build was interrupted)")
        if p.reconstruct:
            row["reconstruction"] = [q for q in (_quality_of(j["out"], j["keyframe"]) for j in p.reconstruct) if q]
        trials[p.trial] = row
    st.write_index(ds.store_dir, index)
    pruned = _prune(ds, plans)
    status = [r["status"] for r in trials.values()]
    failures = [{"trial": t, "stage": r["stage"], "error": r["error"], "known": bool(r.get("known"))}
                for t, r in trials.items() if r["status"] == "failed"]
    report = {
        "dataset": str(ds.root), "started_utc": started.isoformat(timespec="seconds"),
        "wall_s": round(wall, 3), "plan_s": round(t_plan, 3), "ray": ray_info, "options": ds.options,
        "counts": {"trials": len(trials), "built": status.count("built"), "cached": status.count("cached"),
                   "failed": status.count("failed"), "known_failures": sum(f["known"] for f in failures),
                   "reconstructions_run": counts["reconstruct"][0], "pruned": pruned},
        "trials": trials, "failures": failures}
    stamp = started.strftime("%Y%m%dT%H%M%S")
    json_path = atomic_write_json(ds.reports_dir / f"build-{stamp}.json", report)
    atomic_write_json(ds.reports_dir / "latest.json", report)
    markdown = summary_markdown(report)
    md_path = atomic_write_bytes(ds.reports_dir / f"build-{stamp}.md", markdown.encode())
    atomic_write_bytes(ds.reports_dir / "latest.md", markdown.encode())
    return BuildResult(report, json_path, md_path)


def _shard_summary(path: Path) -> dict:
    import numpy as np

    with np.load(path, allow_pickle=False) as z:
        present = z["present"]
        return {"frames": int(present.shape[0]), "labels": [str(x) for x in z["labels"]],
                "patch_frames": int(present.sum())}


def _prune(ds: Dataset, plans: list[TrialPlan]) -> int:
    """Remove series and reconstructions no trial's current inputs name (stale after a change)."""
    import shutil

    keep = {Path(p.interpolate["out"]).name for p in plans if p.interpolate}
    records = {failure_record(ds, p.trial, p.interpolate["key"]).name for p in plans if p.interpolate and not p.done}
    keep_recon = {Path(j["out"]) for p in plans for j in p.reconstruct}
    planned = {p.trial for p in plans if not p.error}  # a trial that failed to plan keeps its outputs
    removed = 0
    for tmp in (ds.store_dir / "shards").glob(".*.tmp-*"):  # left by a task killed while writing
        tmp.unlink(missing_ok=True)
    for shard in (ds.store_dir / "shards").glob("*.npz"):
        trial = shard.stem.rsplit("-", 1)[0]
        if shard.name not in keep and (trial in planned or trial not in {p.trial for p in plans}):
            shard.unlink(missing_ok=True)
            removed += 1
    for record in (ds.outputs_dir / "failed").glob("*.json"):  # inputs changed since, or now built
        trial = record.stem.rsplit("-", 1)[0]
        if record.name not in records and (trial in planned or trial not in {p.trial for p in plans}):
            record.unlink(missing_ok=True)
    for folder in (ds.outputs_dir / "reconstruct").glob("*/*"):
        if folder.name.startswith("."):
            if ".tmp-" in folder.name:  # a reconstruction killed while writing
                shutil.rmtree(folder, ignore_errors=True)
            continue
        if folder not in keep_recon and folder.parent.name in planned:
            shutil.rmtree(folder, ignore_errors=True)
            removed += 1
    return removed


def summary_markdown(report: dict) -> str:
    """The build report as Markdown: counts, stage timings, the failure list, per-trial rows."""
    c = report["counts"]
    lines = [f"# Build of {report['dataset']}", "",
             f"started {report['started_utc']}, {report['wall_s']:.1f} s wall (planning {report['plan_s']:.1f} s); "
             f"Ray: {report['ray'].get('address')} ({report['ray'].get('nodes', 0)} node(s), "
             f"{report['ray'].get('cpus', 0):g} CPUs)", "",
             "| trials | built | cached | failed (known before) | reconstructions run | stale outputs pruned |",
             "|---:|---:|---:|---:|---:|---:|",
             f"| {c['trials']} | {c['built']} | {c['cached']} | {c['failed']} ({c['known_failures']}) | "
             f"{c['reconstructions_run']} | {c['pruned']} |", ""]
    built = [r for r in report["trials"].values() if r["status"] == "built"]
    if built:
        import numpy as np

        t = np.array([r["interpolate_s"] for r in built])
        lines += [f"interpolation per trial: median {np.median(t):.2f} s, max {t.max():.2f} s over {len(t)} trials", ""]
    if report["failures"]:
        lines += ["## Failures", "", "known: failed before with the same inputs and options, not run again "
                  "(`ct-dataset build --retry-failed` runs them)", "",
                  "| trial | stage | error | known |", "|---|---|---|---|"]
        lines += [f"| {f['trial']} | {f['stage']} | {f['error'].replace('|', '/')} | {'yes' if f['known'] else ''} |"
                  for f in report["failures"]]
        lines.append("")
    lines += ["## Trials", "", "| trial | object | status | frames | patches | patch-frames | reconstruction |",
              "|---|---|---|---:|---:|---:|---|"]
    for tid, r in report["trials"].items():
        recon = "; ".join(f"{q['keyframe']}: {q['views']} views, ICP >= {q['icp_fitness_min']:.2f}, "
                          f"{q['colored_fraction']:.0%} coloured, {q['patch_count']} patches"
                          for q in r.get("reconstruction", []))
        lines.append(f"| {tid} | {r['object']} | {r['status']} | {r.get('frames', '')} | "
                     f"{len(r.get('labels', []))} | {r.get('patch_frames', '')} | {recon} |")
    return "\n".join(lines) + "\n"


def default_ray_temp_dir() -> str:
    """A short temp folder for a local Ray session (its socket paths must stay under 107 bytes)."""
    return tempfile.mkdtemp(prefix="ctray-")
