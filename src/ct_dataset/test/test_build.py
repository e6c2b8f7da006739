"""ct-dataset build on Ray: rerun, changed options, bad trials, a killed driver, a 2-node cluster.

One local Ray cluster on loopback (quiet, its own temp folder) serves the module: a 1-CPU head
node, to which the last test adds a second node. Datasets are a few trials of the example trial on
a coarse box. Every Ray process the module starts is stopped and checked.
"""
from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from dataset_helpers import ray_cluster, store_bytes, tiny_dataset  # noqa: E402

from ct_dataset import cli  # noqa: E402
from ct_dataset.build import build  # noqa: E402
from ct_dataset.layout import Dataset, KeyframeSpec, Trial  # noqa: E402

#: Ray workers start and import the stages: the module takes minutes on a loaded machine.
pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def ray_local():
    with ray_cluster() as cluster:
        yield cluster


@pytest.fixture(scope="module")
def template(tmp_path_factory) -> Path:
    """An unbuilt dataset of 6 trials; tests build copies of it."""
    root = tmp_path_factory.mktemp("template") / "ds"
    tiny_dataset(root, copies=2)
    return root


@pytest.fixture(scope="module")
def reference(template, tmp_path_factory, ray_local):
    """The template built once in one go on one node: what every other build must equal byte for byte."""
    root = tmp_path_factory.mktemp("reference") / "ds"
    shutil.copytree(template, root)
    return root, build(root, quiet=True)


def _copy(template: Path, tmp_path: Path) -> Path:
    root = tmp_path / "ds"
    shutil.copytree(template, root)
    return root


def test_build_then_a_rerun_recomputes_nothing(reference):
    root, result = reference
    c = result.report["counts"]
    assert (c["trials"], c["built"], c["failed"]) == (6, 6, 0), result.report["failures"]
    assert (result.report["ray"]["nodes"], result.report["ray"]["cpus"]) == (1, 1)
    before = store_bytes(root)
    mtimes = {p: p.stat().st_mtime_ns for p in (root / "store").rglob("*") if p.is_file()}
    t0 = time.perf_counter()
    again = build(root, quiet=True)
    elapsed = time.perf_counter() - t0
    assert again.report["counts"]["cached"] == 6 and again.report["counts"]["built"] == 0
    assert again.report["ray"]["address"].startswith("not started")  # nothing to do: no tasks at all
    assert store_bytes(root) == before
    assert {p: p.stat().st_mtime_ns for p in mtimes} == mtimes  # not even rewritten
    assert elapsed < 5, elapsed
    md = again.markdown_path.read_text()
    assert "| 6 | 0 | 6 | 0 (0) | 0 | 0 |" in md and "## Failures" not in md


def test_a_changed_input_or_option_recomputes_only_what_depends_on_it(template, tmp_path, ray_local):
    root = _copy(template, tmp_path)
    build(root, quiet=True)
    shards = {p.name for p in (root / "store" / "shards").iterdir()}
    ds = Dataset(root)
    trial = ds.trial("second_half_0")
    trial.events = [{"label": "palm", "kind": "create", "time": 2.5}]  # an input of one trial
    ds.write_trial(trial)
    r = build(root, quiet=True).report
    assert [t for t, row in r["trials"].items() if row["status"] == "built"] == ["second_half_0"]
    assert r["counts"]["cached"] == 5 and r["counts"]["pruned"] == 1  # its old series is removed
    now = {p.name for p in (root / "store" / "shards").iterdir()}
    assert len(now - shards) == 1 and len(shards - now) == 1
    assert cli.main(["set", str(root), "interpolate.fps=4"]) == 0  # an option every series depends on
    r = build(root, quiet=True).report
    assert r["counts"]["built"] == 6 and r["counts"]["cached"] == 0
    frames = {t: row["frames"] for t, row in r["trials"].items()}
    assert frames["example_0"] == 13 and frames["first_half_0"] == 7  # 3.0 s and 1.5 s at 4 fps


def _same(a: np.ndarray, b: np.ndarray) -> bool:
    return a.dtype == b.dtype and np.array_equal(a, b, equal_nan=a.dtype.kind == "f")


def test_the_reader_returns_exactly_what_ct_interpolate_writes(reference, tmp_path):
    import ct_dataset
    from ct_interpolate import cli as interpolate_cli
    from ct_interpolate.export import load_series

    root = reference[0]
    ds = Dataset(root)
    trial = ds.trial("example_0")
    events = tmp_path / "events.json"
    events.write_text(json.dumps(trial.events))
    out = tmp_path / "cli"
    keyframes = [str(trial.folder / str(k.keyframe)) for k in trial.keyframes]
    assert interpolate_cli.main([str(ds.mesh_path("box")), *keyframes, "--out", str(out), "--events", str(events),
                                 "--quiet"]) == 0
    ref = load_series(out)
    a = ref.arrays
    series = ct_dataset.open(root)["example_0"]
    assert series.labels == ref.labels and _same(series.times, ref.times) and series.frame_count == ref.frame_count
    assert series.mesh_hash == ref.metadata["mesh"]["content_hash"]
    vertices = series.mesh().vertices
    for i in range(ref.frame_count):
        frame = series.frame(i)
        for j, label in enumerate(ref.labels):
            assert (label in frame.patches) == bool(a["present"][i, j])
            if label not in frame.patches:
                continue
            p = frame.patches[label]
            assert np.array_equal(p.vertices, ref.vertices(i, label))
            assert np.array_equal(p.boundary_vertices, ref.boundary(i, label))
            assert np.array_equal(p.boundary_points, vertices[p.boundary_vertices])
            assert (p.root_vertex, p.root_only) == (a["root_vertex"][i, j], a["root_only"][i, j])
            assert p.area == a["area"][i, j]
            assert np.array_equal(p.centroid, a["centroid"][i, j]) and np.array_equal(p.normal, a["normal"][i, j])
    palm = series.trajectory("palm")
    j = ref.labels.index("palm")
    assert _same(palm.area, a["area"][:, j]) and _same(palm.centroid, a["centroid"][:, j])
    assert not palm.present[0] and palm.present[-1]  # created at 2.0 s
    assert series.frame_at(1.04).index == 10 and series.frame_at(99).index == ref.frame_count - 1
    # The export is ct-interpolate's own writer: the same arrays, metadata and frame PLYs.
    exported = tmp_path / "export"
    assert cli.main(["export", str(root), "example_0", str(exported)]) == 0
    got = load_series(exported)
    assert set(got.arrays) == set(a) and all(_same(got.arrays[k], a[k]) for k in a)
    for doc in (got.metadata, ref.metadata):
        doc.pop("stage_timings_s")  # run to run
        doc["mesh"].pop("uri")  # the store names the mesh inside the dataset (objects/box/mesh.ply)
    assert got.metadata == ref.metadata
    plys = sorted((out / "frames").iterdir())
    assert len(plys) == ref.frame_count
    assert all((exported / "frames" / p.name).read_bytes() == p.read_bytes() for p in plys)


def _corrupt_bag(folder: Path) -> None:
    folder.mkdir(parents=True)
    (folder / "metadata.yaml").write_text("rosbag2_bagfile_information:\n  version: 9\n  storage_identifier: mcap\n"
                                          "  relative_file_paths: [scan_0.mcap]\n")
    (folder / "scan_0.mcap").write_bytes(os.urandom(4096))


def test_a_corrupt_bag_and_a_missing_keyframe_are_reported_and_skipped(template, tmp_path, ray_local, capsys):
    root = _copy(template, tmp_path)
    ds = Dataset(root)
    good = ds.trial("example_0")
    bad = Trial("corrupt_bag", "box", [KeyframeSpec("initial", 0.0, bag="scans/initial"),
                                       KeyframeSpec("final", 3.0, keyframe=good.keyframes[-1].keyframe)],
                folder=ds.trials_dir / "corrupt_bag")
    _corrupt_bag(bad.folder / "scans" / "initial")
    shutil.copytree(good.folder / "keyframes", bad.folder / "keyframes")
    ds.write_trial(bad)
    missing = ds.trial("first_half_1")
    (missing.folder / str(missing.keyframes[0].keyframe)).unlink()
    code = cli.main(["build", str(root), "--quiet"])
    out = capsys.readouterr().out
    assert code == 1  # some trials failed; the rest are built
    report = json.loads((root / "reports" / "latest.json").read_text())
    assert report["counts"] == {"trials": 7, "built": 5, "cached": 0, "failed": 2, "known_failures": 0,
                                "reconstructions_run": 1, "pruned": 0}
    failures = {f["trial"]: f for f in report["failures"]}
    assert failures["corrupt_bag"]["stage"] == "reconstruct" and "scan bag" in failures["corrupt_bag"]["error"]
    assert failures["first_half_1"]["stage"] == "plan" and "is missing" in failures["first_half_1"]["error"]
    assert "## Failures" in out and "corrupt_bag" in out and "first_half_1" in out
    import ct_dataset

    assert sorted(ct_dataset.open(root).trial_ids) == sorted(t for t in report["trials"] if t not in failures)
    # A rerun reports the bag's failure again without running it (same inputs, same error) and
    # starts no Ray at all; --retry-failed runs it.
    again = build(root, quiet=True).report
    assert again["ray"]["address"].startswith("not started")
    assert {f["trial"]: f["known"] for f in again["failures"]} == {"corrupt_bag": True, "first_half_1": False}
    assert "scan bag" in again["trials"]["corrupt_bag"]["error"]
    retried = build(root, quiet=True, retry_failed=True).report
    assert retried["counts"]["reconstructions_run"] == 1 and retried["counts"]["failed"] == 2


def test_driver_killed_mid_build_resumes_to_the_same_bytes(template, reference, tmp_path, ray_local):
    root = _copy(template, tmp_path)
    shards = root / "store" / "shards"
    # The driver joins the module's cluster, so the test pays for no second cluster start.
    driver = subprocess.Popen([sys.executable, "-m", "ct_dataset.cli", "build", str(root), "--quiet",
                               "--address", ray_local.address], env=ray_local.env,
                              stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True)
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and driver.poll() is None and not any(shards.glob("*.npz")):
            time.sleep(0.02)
        assert driver.poll() is None, f"driver ended before it could be killed: {driver.stderr.read().decode()}"
        os.kill(driver.pid, signal.SIGKILL)
        driver.wait(10)
    finally:
        if driver.poll() is None:
            driver.kill()
            driver.wait()
    done_at_kill = len(list(shards.glob("*.npz")))
    assert 1 <= done_at_kill < 6
    assert not (root / "store" / "index.json").exists()  # the index is written last
    r = build(root, quiet=True).report
    assert r["counts"]["built"] + r["counts"]["cached"] == 6 and r["counts"]["failed"] == 0
    assert r["counts"]["cached"] >= done_at_kill  # only what was in flight (or not started) is redone
    assert store_bytes(root) == store_bytes(reference[0])
    assert not list(shards.glob(".*"))  # no temp file of a killed task left


def test_a_two_node_local_cluster_builds_the_same_bytes_as_one_node(template, reference, tmp_path, ray_local):
    # The module's cluster gets its second node (loopback, 1 CPU); ct-bench-dataset does the same with
    # `ray start --head` and `ray start --address` and a driver of its own, at 1,000 trials.
    ray_local.add_node()
    root = _copy(template, tmp_path)
    r = build(root, quiet=True).report
    assert (r["ray"]["nodes"], r["ray"]["cpus"]) == (2, 2) and r["counts"]["built"] == 6
    assert store_bytes(root) == store_bytes(reference[0])
