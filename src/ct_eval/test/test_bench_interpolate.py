"""`ct-bench-interpolate` runs as a command and prints its tables (figures are not asserted)."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np

from ct_eval import bench_interpolate as bench
from ct_eval import metrics, synthetic


def bench_command() -> list[str]:
    """The installed console script if present, else the module (same main())."""
    script = Path(sys.executable).parent / "ct-bench-interpolate"
    return [str(script)] if script.exists() else [sys.executable, "-m", "ct_eval.bench_interpolate"]


def test_quick_benchmark_prints_tables_and_writes_json(tmp_path):
    out = tmp_path / "figures.json"
    # A subset of the quick run keeps the test in seconds; the full --quick run is the same code.
    proc = subprocess.run(
        bench_command() + ["--quick", "--scenarios", "sliding_disks/sphere,created_patch/cylinder",
                           "--sizes", "3000", "--ib-counts", "0,8", "--json", str(out)],
        capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stderr
    text = proc.stdout
    for heading in ("ACCURACY", "CONTACT TARGETS", "IB POINT COUNT", "SPEED", "TARGETS", "precompute stage",
                    "frame mean ms", "sliding_disks/sphere", "created_patch/cylinder", "ours IoU", "nearest IoU",
                    "euclidean IoU", "dijkstra IoU", "paper IoU"):
        assert heading in text, heading
    assert "MET" in text
    def no_constants(name):
        raise AssertionError(f"{name} in the JSON file: not strict JSON")

    figures = json.loads(out.read_text(), parse_constant=no_constants)
    rows = {r["scenario"]: r for r in figures["accuracy"]}
    assert set(rows["sliding_disks/sphere"]["scores"]) == {"ours", "paper", "dijkstra", "euclidean", "nearest"}
    assert not rows["sliding_disks/sphere"]["errors"]
    # An accuracy property, not a timing: ours follows a sliding disk closely even on a coarse mesh.
    assert rows["sliding_disks/sphere"]["scores"]["ours"]["mean_iou"] >= 0.8
    # Nearest-keyframe jumps half-way, so it must be clearly worse on a 25 mm slide.
    assert rows["sliding_disks/sphere"]["scores"]["nearest"]["mean_iou"] < 0.7
    speed = figures["speed"][0]
    assert speed["patches"] == 5 and speed["frames"] == 50 and speed["boundary_points"] == 64
    assert speed["precompute_s"] > 0 and set(speed["stages_s"]) >= {"paths", "patches"}
    # 3 accuracy, 4 speed targets, issue 11's 3 at ~40k (no 1M row here); yardstick in every worker.
    assert len(figures["targets"]) == 10
    assert [t["target"].startswith("issue 11:") for t in figures["targets"]].count(True) == 3
    assert speed["yardstick_cpu_s"] > 0 and "potpourri3d yardstick" in text
    example = figures["example_trial_speed"]
    assert example["keyframes"] == 3 and example["patches"] == 5 and example["frames"] == 31
    assert "Example trial" in text and "Precompute stages by mesh size" in text
    sweep = [r for r in figures["ib_sweep"] if r["scenario"] == "sliding_disks/sphere"]
    assert [r["boundary_points"] for r in sweep][1:] == [8]
    assert str(sweep[0]["boundary_points"]).startswith("auto")


def test_unknown_scenario_is_a_clear_usage_error():
    proc = subprocess.run(bench_command() + ["--scenarios", "nope/box"], capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 2
    assert "unknown scenario" in proc.stderr and "nope/box" in proc.stderr


def _score(iou: float, method: str) -> metrics.MethodScore:
    return metrics.MethodScore(
        scenario="s", method=method, frames=1, patches_scored=1, mean_iou=iou, min_iou=iou,
        boundary_mean_mm=0.1, boundary_p95_mm=0.2, centroid_mean_mm=0.3, centroid_p95_mm=0.4,
        missed=0, per_label_iou={}, per_frame_iou=[iou])


def test_worse_than_and_margin_flag_baselines_that_beat_ours():
    row = bench.AccuracyRow("s", 10, 3)
    row.scores = {"ours": _score(0.90, "ours"), "dijkstra": _score(0.92, "dijkstra"),
                  "euclidean": _score(0.80, "euclidean"), "nearest": _score(0.5, "nearest")}
    assert row.worse_than() == ["dijkstra"]
    margin, best = row.margin()
    assert best == "dijkstra" and np.isclose(margin, -0.02)
    targets = bench.accuracy_targets([row])
    assert targets[0][3] is False  # ours >= every baseline: NOT MET
    # A method that failed counts as worse than every baseline that ran.
    failed = bench.AccuracyRow("s", 10, 3, scores={"nearest": _score(0.5, "nearest")},
                               errors={"ours": "InterpolationError: x"})
    assert failed.worse_than() == ["nearest"]
    assert "ERROR" in bench.accuracy_table([failed], list(bench.METHODS))


def test_table_columns_are_aligned():
    text = bench._table(["a", "bb"], [["x", "1"], ["longer", "22"]])
    lines = text.splitlines()
    assert len({len(line) for line in lines}) == 1
    assert lines[2].startswith("x ") and lines[3].endswith("22")


def test_json_has_no_nan():
    assert bench._no_nan({"a": [float("nan"), 1.0], "b": np.float64("nan")}) == {"a": [None, 1.0], "b": None}


def test_geodesic_paths_beat_straight_lines_over_a_sharp_edge():
    # The paper's reason for geodesics, as an accuracy property (coarse mesh, wide margins).
    sc = synthetic.make_scenario("crossing_edge/box", synthetic.QUICK_EDGE_LENGTH)
    row = bench.evaluate_scenario(sc, ["ours", "euclidean", "nearest"])
    assert not row.errors
    ours = row.scores["ours"]
    assert ours.mean_iou > row.scores["euclidean"].mean_iou + 0.1
    assert ours.mean_iou > row.scores["nearest"].mean_iou + 0.3
    assert ours.centroid_mean_mm < row.scores["euclidean"].centroid_mean_mm


def test_speed_meshes_beyond_the_finest_edge_are_midpoint_subdivided(monkeypatch):
    """The 1M-vertex row: below make_object's finest edge the mesh is a subdivided coarser one."""
    from ct_mesh.mesh import validate_mesh

    direct = bench.mesh_with_vertices(bench.SPEED_OBJECT, 4000)
    monkeypatch.setattr(bench, "_FINEST_EDGE", 0.008)  # so that 4000 vertices lie beyond it
    fine = bench.mesh_with_vertices(bench.SPEED_OBJECT, 4000)
    assert not validate_mesh(fine)
    assert abs(len(fine.vertices) - 4000) < 0.3 * 4000
    assert fine.mean_edge_length < 0.6 * 0.008  # subdivided at least once
    assert np.allclose(fine.bounds, direct.bounds, atol=1e-3)


def _speed_row(vertices, frame_ms, frame_max_ms, precompute_s, memory_mb, yardstick_s=0.2):
    return {"vertices": vertices, "frame_cpu_mean_s": frame_ms / 1e3, "frame_cpu_max_s": frame_max_ms / 1e3,
            "precompute_cpu_s": precompute_s, "peak_rss_delta_bytes": int(memory_mb * 2**20),
            "yardstick_cpu_s": yardstick_s}


def test_issue11_speed_targets_judge_cpu_time_and_give_it_in_yardsticks():
    rows = [_speed_row(41_000, 1.5, 6.0, 0.9, 100), _speed_row(10_000, 9.0, 9.0, 9.0, 10)]
    lines = bench.issue11_speed_targets(rows)
    assert [ok for *_, ok in lines] == [True, False, True]  # the row nearest 40k is judged
    assert "(V=41000)" in lines[0][0] and "1.5 ms = 0.0075 yardsticks" in lines[0][1]
    assert "<= 2 ms = 0.01 yardsticks" in lines[0][2]
    big = bench.issue11_speed_targets(rows + [_speed_row(1_000_000, 5, 9, 12.0, 900, 0.4)])
    assert [(t.split("(")[1], ok) for t, _, _, ok in big[3:]] == [("V=1000000)", False), ("V=1000000)", True)]
    assert "30 yardsticks" in big[3][1] and "25 yardsticks" in big[3][2]
    no_yardstick = {k: v for k, v in rows[0].items() if k != "yardstick_cpu_s"}
    assert bench.issue11_speed_targets([no_yardstick])[0][1] == "1.5 ms"


def test_pp3d_yardstick_times_a_fixed_potpourri3d_job():
    wall, cpu = bench.pp3d_yardstick()
    assert 0 < cpu < 30 and wall > 0
