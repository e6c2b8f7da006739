"""`ct-bench-dataset`: a synthetic dataset of N keyframe-only trials built end to end with ct-dataset.

Tables (Markdown, for docs/benchmarks.md): the build on a local Ray cluster with 1 and 2 worker CPUs
and on a 2-node local cluster (`ray start --head` and a second node on loopback, 1 CPU each), the
rerun of a finished build, a build killed (SIGKILL of the driver) half-way and restarted, and the
store (size per trial, time to read one random frame of one random trial) beside the storage
candidates it was chosen from (NPZ shards deflated or stored; HDF5 and Zarr when installed).
Every build runs `ct-dataset build` in its own process, as a user would.

    ct-bench-dataset [--trials 1000] [--quick] [--work DIR] [--skip-cluster] [--skip-kill]
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from ct_dataset.local_cluster import LocalCluster, session_processes, stop_session

from .bench_interpolate import machine_line

#: Targets of issue 13.
TARGET_SCALING = 1.8
TARGET_RERUN_S = 5.0
TARGET_FRAME_MS = 10.0


def _ct_dataset() -> list[str]:
    return [sys.executable, "-m", "ct_dataset.cli"]


def _env() -> dict[str, str]:
    """This environment without RAY_ADDRESS: the build starts its own local cluster."""
    env = dict(os.environ)
    env.pop("RAY_ADDRESS", None)
    return env


def run_build(root: Path, cpus: int | None = None, env: dict[str, str] | None = None,
              temp_dir: str | None = None) -> dict:
    """`ct-dataset build` in a process of its own; its wall time and report."""
    cmd = [*_ct_dataset(), "build", str(root), "--quiet"]
    if cpus is not None:
        cmd += ["--cpus", str(cpus)]
    if temp_dir is not None:
        cmd += ["--temp-dir", temp_dir]
    report_path = root / "reports" / "latest.json"
    report_path.unlink(missing_ok=True)  # the run's own report, not an earlier build's (each has a stamped copy)
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, env=env or _env(), capture_output=True, text=True)
    wall = time.perf_counter() - t0
    # exit 1 is "some trial failed" (a report is written); anything else, or no report, is the build failing
    if proc.returncode not in (0, 1) or not report_path.exists():
        raise RuntimeError(f"ct-dataset build {root} failed ({proc.returncode}): {proc.stderr[-2000:]}")
    report = json.loads(report_path.read_text())
    return {"wall_s": wall, "report": report}


def _store_files(root: Path) -> dict[str, bytes]:
    store = root / "store"
    return {p.relative_to(store).as_posix(): p.read_bytes() for p in sorted(store.rglob("*")) if p.is_file()}


def _row(name: str, n: int, run: dict) -> dict:
    c = run["report"]["counts"]
    ray_info = run["report"]["ray"]
    # the tasks' share: the build less planning and starting (or joining) the Ray cluster
    tasks_s = run["report"]["wall_s"] - run["report"]["plan_s"] - ray_info.get("start_s", 0.0)
    return {"build": name, "trials": n, "built": c["built"], "cached": c["cached"], "failed": c["failed"],
            "wall_s": round(run["wall_s"], 2), "ray_start_s": ray_info.get("start_s", 0.0),
            "trials_per_s": round(c["built"] / run["wall_s"], 2) if c["built"] else 0,
            "task_trials_per_s": round(c["built"] / tasks_s, 2) if c["built"] else 0,
            "nodes": ray_info.get("nodes", 0), "cpus": ray_info.get("cpus", 0)}


def bench_builds(template: Path, work: Path, n: int, cluster: bool) -> tuple[list[dict], dict]:
    """Builds with 1 and 2 local CPUs and on a 2-node loopback cluster; the rerun; byte identity."""
    rows = []
    runs = {}
    for cpus in (1, 2):
        root = work / f"local{cpus}"
        shutil.copytree(template, root)
        temp = tempfile.mkdtemp(prefix="ctrayb-")
        try:
            runs[cpus] = run_build(root, cpus=cpus, temp_dir=temp)
        finally:
            left = stop_session(temp, wait=5)
            shutil.rmtree(temp, ignore_errors=True)
        rows.append(_row(f"local Ray, {cpus} CPU", n, runs[cpus]))
        print(f"[dataset] local {cpus} CPU: {rows[-1]} (Ray processes left after the driver: {len(left)})",
              file=sys.stderr, flush=True)
    rerun = run_build(work / "local2")
    rows.append(_row("rerun of the finished build", n, rerun))
    extra = {"rerun_wall_s": rerun["wall_s"], "rerun_report_s": rerun["report"]["wall_s"],
             "rerun_recomputed": rerun["report"]["counts"]["built"],
             "scaling_2_over_1": rows[1]["trials_per_s"] / max(rows[0]["trials_per_s"], 1e-9),
             "task_scaling_2_over_1": rows[1]["task_trials_per_s"] / max(rows[0]["task_trials_per_s"], 1e-9)}
    if cluster:
        root = work / "cluster"
        shutil.copytree(template, root)
        run, identical = bench_cluster(root)
        rows.append(_row("2-node loopback cluster, 1 CPU each", n, run))
        extra["cluster_identical_to_local"] = identical and _store_files(root) == _store_files(work / "local2")
        extra["cluster_scaling_over_1"] = rows[-1]["trials_per_s"] / max(rows[0]["trials_per_s"], 1e-9)
        extra["cluster_task_scaling_over_1"] = (rows[-1]["task_trials_per_s"]
                                                / max(rows[0]["task_trials_per_s"], 1e-9))
    return rows, extra


def bench_cluster(root: Path) -> tuple[dict, bool]:
    """Start `ray start --head` and a second node on loopback (1 CPU each), build on it, stop it."""
    t0 = time.perf_counter()
    with LocalCluster(cpus_per_node=1) as cluster:
        cluster.add_node()
        print(f"[dataset] 2-node cluster up in {time.perf_counter() - t0:.1f} s", file=sys.stderr, flush=True)
        run = run_build(root, env=cluster.driver_env())
    return run, run["report"]["ray"].get("nodes") == 2


def bench_kill(template: Path, work: Path, n: int) -> dict:
    """SIGKILL the driver when half the series exist, restart, count what was redone."""
    root = work / "killed"
    shutil.copytree(template, root)
    shards = root / "store" / "shards"
    temp = tempfile.mkdtemp(prefix="ctrayk-")
    driver = subprocess.Popen([*_ct_dataset(), "build", str(root), "--quiet", "--cpus", "2", "--temp-dir", temp],
                              env=_env(), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    while driver.poll() is None and len(list(shards.glob("*.npz"))) < n // 2:
        time.sleep(0.05)
    os.kill(driver.pid, signal.SIGKILL)
    driver.wait()
    at_kill = len(list(shards.glob("*.npz")))
    time.sleep(3)
    after = len(list(shards.glob("*.npz")))
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline and session_processes(temp):
        time.sleep(0.2)
    left = len(stop_session(temp, wait=2))
    shutil.rmtree(temp, ignore_errors=True)
    restart = run_build(root, cpus=2)
    c = restart["report"]["counts"]
    return {"series_at_kill": at_kill, "series_3s_after_kill": after, "restart_built": c["built"],
            "restart_cached": c["cached"], "restart_failed": c["failed"], "restart_wall_s": round(restart["wall_s"], 2),
            "ray_processes_left_20s_after_kill": left,
            "identical_to_uninterrupted": _store_files(root) == _store_files(work / "local2")}


# ---------------------------------------------------------------------------------------------
# The store, and the candidates it was chosen from
# ---------------------------------------------------------------------------------------------
def _disk_bytes(paths: list[Path]) -> tuple[int, int]:
    files = [f for p in paths for f in ([p] if p.is_file() else p.rglob("*")) if f.is_file()]
    return sum(f.stat().st_size for f in files), sum(f.stat().st_blocks * 512 for f in files)


def bench_store(root: Path, reads: int = 300, seed: int = 0) -> dict:
    """Size per trial and cold / warm random frame reads through ct_dataset.open."""
    import ct_dataset

    store = ct_dataset.open(root)
    ids = store.trial_ids
    size, disk = _disk_bytes([root / "store"])
    rng = np.random.default_rng(seed)
    cold, warm = [], []
    series = {}
    for _ in range(reads):
        tid = ids[int(rng.integers(len(ids)))]
        s = store[tid]
        i = int(rng.integers(s.frame_count))
        t0 = time.perf_counter()
        s.frame(i)  # a new TrialSeries: opens the shard
        cold.append(time.perf_counter() - t0)
        s.close()
        w = series.setdefault(tid, store[tid])
        w.frame(0)
        t0 = time.perf_counter()
        w.frame(i)
        warm.append(time.perf_counter() - t0)
    cold_ms, warm_ms = np.array(cold) * 1e3, np.array(warm) * 1e3
    return {"trials": len(ids), "bytes_per_trial": size / len(ids), "disk_bytes_per_trial": disk / len(ids),
            "cold_ms_median": float(np.median(cold_ms)), "cold_ms_p99": float(np.percentile(cold_ms, 99)),
            "warm_ms_median": float(np.median(warm_ms)), "warm_ms_p99": float(np.percentile(warm_ms, 99))}


def _shard_arrays(path: Path) -> dict[str, np.ndarray]:
    with np.load(path, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def bench_formats(root: Path, work: Path, count: int, reads: int = 200, seed: int = 0) -> list[dict]:
    """The same series in each candidate storage: size per trial, cold random-frame read time."""
    import ct_dataset
    from ct_dataset.store import npz_bytes

    store = ct_dataset.open(root)
    ids = store.trial_ids[:count]
    data = {t: _shard_arrays(store[t].path) for t in ids}
    rng = np.random.default_rng(seed)
    picks = [(t, int(rng.integers(len(data[t]["times"])))) for t in (ids[int(rng.integers(len(ids)))]
                                                                   for _ in range(reads))]
    rows = []

    def frame_from(get, nl: int, i: int) -> None:
        mo, bo = get("member_offsets"), get("boundary_offsets")
        for j in range(nl):
            r = i * nl + j
            get("member_vertices", mo[r], mo[r + 1])
            get("boundary_vertices", bo[r], bo[r + 1])
        for k in ("present", "root_only", "root_vertex", "centroid", "normal", "area"):
            get(k, i, i + 1)

    def measure(name: str, paths: list[Path], read_one) -> None:
        size, disk = _disk_bytes(paths)
        times = []
        for t, i in picks:
            t0 = time.perf_counter()
            read_one(t, i)
            times.append(time.perf_counter() - t0)
        ms = np.array(times) * 1e3
        rows.append({"format": name, "bytes_per_trial": size / len(ids), "disk_bytes_per_trial": disk / len(ids),
                     "read_ms_median": float(np.median(ms)), "read_ms_p99": float(np.percentile(ms, 99))})

    for compress, name in ((True, "NPZ shard per trial, members deflated (chosen)"),
                           (False, "NPZ shard per trial, stored (mmap)")):
        folder = work / f"fmt_npz_{int(compress)}"
        folder.mkdir(parents=True, exist_ok=True)
        for t, arrays in data.items():
            (folder / f"{t}.npz").write_bytes(npz_bytes(arrays, compress=compress))

        def read_npz(t: str, i: int, folder: Path = folder, compress: bool = compress) -> None:
            with np.load(folder / f"{t}.npz", allow_pickle=False, mmap_mode=None if compress else "r") as z:
                cache: dict[str, np.ndarray] = {}

                def get(k: str, a: int = 0, b: int | None = None) -> np.ndarray:
                    if k not in cache:
                        cache[k] = z[k]
                    return cache[k] if b is None else cache[k][a:b]
                frame_from(get, len(z["labels"]), i)

        measure(name, [folder], read_npz)
    try:
        import h5py
    except ImportError:
        rows.append({"format": "HDF5 (h5py not installed: skipped)"})
    else:
        path = work / "fmt.h5"
        with h5py.File(path, "w", track_order=False) as f:
            for t, arrays in data.items():
                g = f.create_group(t)
                for k, v in arrays.items():
                    if v.dtype.kind == "U":
                        g.attrs[k] = str(v)
                    elif v.ndim == 0:
                        g.attrs[k] = v
                    else:
                        g.create_dataset(k, data=v, compression="gzip", chunks=True)

        def read_h5(t: str, i: int) -> None:
            with h5py.File(path, "r") as f:
                g = f[t]
                nl = int(g["present"].shape[1])
                frame_from(lambda k, a=0, b=None: g[k][a:b] if b is not None else g[k][()], nl, i)

        measure(f"HDF5 one file, gzip chunks (h5py {h5py.__version__})", [path], read_h5)
    try:
        import zarr
    except ImportError:
        rows.append({"format": "Zarr (zarr not installed: skipped)"})
    else:
        zpath = work / "fmt.zarr"
        root_group = zarr.open_group(str(zpath), mode="w")
        for t, arrays in data.items():
            g = root_group.create_group(t)
            for k, v in arrays.items():
                if v.dtype.kind == "U" or v.ndim == 0:
                    g.attrs[k] = str(v) if v.dtype.kind == "U" else v.item()
                else:
                    g.create_array(k, data=v)

        def read_zarr(t: str, i: int) -> None:
            g = zarr.open_group(str(zpath), mode="r")[t]
            nl = int(g["present"].shape[1])
            frame_from(lambda k, a=0, b=None: g[k][a:b] if b is not None else g[k][:], nl, i)

        measure(f"Zarr directory store, default codec (zarr {zarr.__version__})", [zpath], read_zarr)
    return rows


# ---------------------------------------------------------------------------------------------
def _md_table(rows: list[dict], columns: list[tuple[str, str]]) -> str:
    head = "| " + " | ".join(c[1] for c in columns) + " |"
    sep = "|" + "|".join("---" for _ in columns) + "|"
    body = []
    for r in rows:
        cells = []
        for key, _ in columns:
            v = r.get(key, "")
            cells.append(f"{v:.3g}" if isinstance(v, float) else str(v))
        body.append("| " + " | ".join(cells) + " |")
    return "\n".join([head, sep, *body])


def main(argv: list[str] | None = None) -> int:
    """Run the dataset benchmark and print its tables."""
    p = argparse.ArgumentParser(prog="ct-bench-dataset", description=__doc__.split("\n")[0])
    p.add_argument("--trials", type=int, default=1000, help="keyframe-only trials (default 1000)")
    p.add_argument("--quick", action="store_true", help="40 trials, no cluster, no kill: a minute or two")
    p.add_argument("--work", type=Path, help="working folder (default: a temp folder, removed)")
    p.add_argument("--skip-cluster", action="store_true", help="no 2-node cluster build")
    p.add_argument("--skip-kill", action="store_true", help="no killed-and-restarted build")
    p.add_argument("--format-trials", type=int, default=100, help="trials written in each candidate format")
    p.add_argument("--real-meshes", type=Path, help="real-mesh cache to add to the objects (ct_eval.real_meshes)")
    p.add_argument("--json", type=Path, help="also write the figures as JSON")
    a = p.parse_args(argv)
    n = 40 if a.quick else a.trials
    if n < 2:
        p.error("--trials must be 2 or more")
    from .synthetic_dataset import write_synthetic_dataset

    work = a.work or Path(tempfile.mkdtemp(prefix="ct-bench-dataset-"))
    work.mkdir(parents=True, exist_ok=True)
    print(machine_line(), flush=True)
    t0 = time.perf_counter()
    _, note = write_synthetic_dataset(work / "template", n, real_cache=a.real_meshes)
    gen_s = time.perf_counter() - t0
    print(f"generated {n} keyframe-only trials in {gen_s:.1f} s; {note}", flush=True)
    rows, extra = bench_builds(work / "template", work, n, cluster=not (a.quick or a.skip_cluster))
    print("\n" + _md_table(rows, [("build", "build"), ("trials", "trials"), ("built", "built"), ("cached", "cached"),
                                  ("failed", "failed"), ("nodes", "nodes"), ("cpus", "CPUs"),
                                  ("wall_s", "wall s"), ("ray_start_s", "Ray start s"), ("trials_per_s", "trials/s"),
                                  ("task_trials_per_s", "trials/s after Ray start")]))
    print(f"\nscaling 2 CPUs / 1 CPU: {extra['scaling_2_over_1']:.2f}x whole command, "
          f"{extra['task_scaling_2_over_1']:.2f}x after Ray start (target >= {TARGET_SCALING})"
          + (f"; 2-node cluster / 1 CPU: {extra['cluster_scaling_over_1']:.2f}x, "
             f"{extra['cluster_task_scaling_over_1']:.2f}x after start; same bytes as one node: "
             f"{extra['cluster_identical_to_local']}" if "cluster_scaling_over_1" in extra else ""))
    print(f"rerun: {extra['rerun_wall_s']:.2f} s wall for the command ({extra['rerun_report_s']:.2f} s in the build), "
          f"{extra['rerun_recomputed']} recomputed (target <= {TARGET_RERUN_S:g} s, nothing recomputed)")
    figures: dict = {"machine": machine_line(), "trials": n, "generate_s": gen_s, "builds": rows, **extra}
    if not (a.quick or a.skip_kill):
        k = bench_kill(work / "template", work, n)
        figures["kill"] = k
        print(f"\nkilled at {k['series_at_kill']}/{n} series ({k['series_3s_after_kill']} 3 s later); restart built "
              f"{k['restart_built']}, kept {k['restart_cached']}, failed {k['restart_failed']} in "
              f"{k['restart_wall_s']} s; "
              f"same bytes as uninterrupted: {k['identical_to_uninterrupted']}; Ray processes still up 20 s after "
              f"the kill: {k['ray_processes_left_20s_after_kill']}")
    s = bench_store(work / "local2")
    figures["store"] = s
    print(f"\nstore: {s['trials']} trials, {s['bytes_per_trial'] / 1024:.1f} KiB per trial "
          f"({s['disk_bytes_per_trial'] / 1024:.1f} KiB on disk); one random frame of one random trial: "
          f"{s['cold_ms_median']:.2f} ms median, {s['cold_ms_p99']:.2f} ms p99 opening the shard "
          f"(target <= {TARGET_FRAME_MS:g} ms); {s['warm_ms_median']:.2f} ms median from an open trial")
    fmts = bench_formats(work / "local2", work, min(a.format_trials, n))
    figures["formats"] = fmts
    print("\n" + _md_table([{**r, "kib": r.get("bytes_per_trial", 0) / 1024 if "bytes_per_trial" in r else "",
                             "disk_kib": r["disk_bytes_per_trial"] / 1024 if "disk_bytes_per_trial" in r else ""}
                            for r in fmts],
                           [("format", "storage"), ("kib", "KiB/trial"), ("disk_kib", "KiB/trial on disk"),
                            ("read_ms_median", "random frame ms (median)"), ("read_ms_p99", "p99 ms")]))
    print("\n" + machine_line(), flush=True)
    if a.json:
        a.json.write_text(json.dumps(figures, indent=1, default=float) + "\n")
    if a.work is None:
        shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
