"""`ct-bench-soak` runs end to end for a few seconds: every table and target line, every process stopped."""
from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import psutil
import pytest


@pytest.mark.ros
@pytest.mark.slow
def test_a_short_soak_reports_latencies_stream_rss_and_targets():
    exe = Path(sys.executable).parent / "ct-bench-soak"
    # Short: 4 s of soak, the small case only (the example trial's Interpolate takes seconds under load)
    # and no scan rig (three more nodes, open3d's import and the sim camera: about 12 s more CPU). About 10 s of
    # CPU in all, most of it the start-up of 5 processes that import rclpy.
    proc = subprocess.run([str(exe), "--duration", "4", "--interpolate-period", "1.5", "--no-scan",
                           "--pollers", "2", "--subscribers", "1", "--cases", "sphere",
                           "--rss-period", "1", "--domain", os.environ["ROS_DOMAIN_ID"]],
                          capture_output=True, text=True, timeout=120)
    out = proc.stdout
    assert proc.returncode == 0, proc.stderr[-3000:] + out[-2000:]
    assert re.search(r"^before: machine: .+ cores, load avg [0-9.]+; yardstick \d+ ms wall", out, re.M), out
    assert re.search(r"^wake-up delay of a sleeping process .*: p50 [0-9.]+ ms, p95 [0-9.]+ ms, p99 [0-9.]+ ms", out,
                     re.M), out
    # 2 pollers at (up to) 100 Hz for 4 s: a loaded machine answers fewer, never none
    m = re.search(r"^GetContactFrame +(\d+) +(\d+) +(\d+) +([0-9.]+) +([0-9.]+) +([0-9.]+) +([0-9.]+)$", out, re.M)
    assert m and int(m.group(1)) > 40, out
    assert float(m.group(4)) <= float(m.group(6)) <= float(m.group(7))  # p50 <= p99 <= max
    m = re.search(r"^Interpolate +(\d+) +(\d+) +(\d+) ", out, re.M)
    assert m and m.groups() == ("2", "0", "0"), out  # sent at 1.5 s and 3 s, both answered with a series
    assert not re.search(r"^Scan ", out, re.M) and ", no Scan" in out, out
    assert re.search(r"^GetContactFrame p99 per 1 s window \(\d+ windows\): median [0-9.]+ ms", out, re.M), out
    m = re.search(r"contact_frames: 1 subscribers received (\d+) frames", out)
    assert m and int(m.group(1)) > 10, out  # ~10 fps for 4 s
    assert re.search(r"RSS \(MB\) over time\n +t s +interpolator\n +\d+ +\d+\.\d", out), out
    for target in ("unanswered calls", "lost stream frames", "GetContactFrame p99", "RSS growth after warm-up"):
        assert re.search(rf"^{target} .* (PASS|FAIL)$", out, re.M), (target, out)
    codes = re.search(r"^exit codes at the end \(SIGINT; 0 = clean stop\): (\{.*\})$", out, re.M)
    assert codes and all(f"'{n}': 0" in codes.group(1) for n in ("interpolator", "poller0", "subscriber0")), out
    assert not _soak_processes(os.environ["ROS_DOMAIN_ID"]), "processes left running"


def _soak_processes(domain: str) -> list[list[str]]:
    """Command lines of live processes a soak on `domain` started (its ROS_LOG_DIR is its temp folder)."""
    out = []
    for p in psutil.process_iter(["cmdline"]):
        try:
            env = p.environ()
        except (psutil.Error, OSError):
            continue
        if env.get("ROS_DOMAIN_ID") == domain and "ct-soak-" in env.get("ROS_LOG_DIR", ""):
            out.append(p.info["cmdline"])
    return out


def test_bad_arguments_are_one_error_line():
    exe = Path(sys.executable).parent / "ct-bench-soak"
    proc = subprocess.run([str(exe), "--duration", "-1"], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and proc.stderr.strip() == "error: --duration -1: expected a number > 0", proc.stderr


def test_frame_gaps_count_lost_frames_inside_a_pass_at_its_end_and_before_a_new_series():
    from ct_eval.bench_soak import FrameGaps

    gaps = FrameGaps()
    for index in (5, 6, 7, 8, 9, 10):  # joined mid-pass: frames 0..4 were never due to this subscriber
        gaps.add("a", index)
    assert gaps.summary() == {"received": 6, "lost": 0, "restarts": 0}
    for index in (0, 1, 3, 4):  # the loop wrapped; frame 2 lost
        gaps.add("a", index)
    assert gaps.summary() == {"received": 10, "lost": 1, "restarts": 1}
    gaps.add("a", 0)  # wrapped after frame 4 of a series whose last frame is 10: 5..10 lost
    assert gaps.lost == 1 + 6 and gaps.restarts == 2
    gaps.add("b", 2)  # a new series (its pass replaced a's): its frames 0 and 1 lost, a's tail is not
    gaps.add("b", 3)
    assert gaps.summary() == {"received": 13, "lost": 9, "restarts": 2}


def test_targets_fail_on_any_miss_and_on_nothing_measured():
    from ct_eval.bench_soak import evaluate_targets, rss_growth, window_p99_ms

    # 100 calls in each of 3 windows of 10 s; the second window has two 50 ms answers: its p99 is high.
    stamps = [1000.0 + w * 10 + i * 0.1 for w in range(3) for i in range(100)]
    latencies = [0.004] * 300
    latencies[150] = latencies[160] = 0.05
    windows = window_p99_ms(stamps, latencies, start=1000.0, window=10.0)
    assert [(t, n) for t, _, n in windows] == [(0.0, 100), (10.0, 100), (20.0, 100)]
    assert windows[0][1] == pytest.approx(4.0) and windows[1][1] > 20.0
    assert window_p99_ms(stamps[:10], latencies[:10], 1000.0, 10.0) == []  # too few calls for a p99

    rss = [(0.0, {"n": 100.0}), (60.0, {"n": 180.0}), (130.0, {"n": 150.0}), (200.0, {"n": 170.0})]
    assert rss_growth(rss, ["n"], warmup=120.0) == {"n": 20.0}  # last minus lowest after the warm-up
    assert rss_growth(rss[:2], ["n"], warmup=120.0)["n"] != rss_growth(rss[:2], ["n"], warmup=120.0)["n"]  # nan

    def met(**kw):
        args = {"unanswered": 0, "lost": 0, "received": 100, "p99_ms": 5.0, "worst_window_p99_ms": 8.0,
                "growth": {"n": 10.0}}
        args.update(kw)
        return [ok for *_, ok in evaluate_targets(**args)]

    assert met() == [True, True, True, True]
    assert met(unanswered=1) == [False, True, True, True]
    assert met(lost=1) == [True, False, True, True]
    assert met(received=0) == [True, False, True, True]  # no frame received is no evidence of no loss
    assert met(worst_window_p99_ms=windows[1][1]) == [True, True, False, True]  # one bad minute fails "throughout"
    assert met(p99_ms=float("nan"), worst_window_p99_ms=float("nan")) == [True, True, False, True]
    assert met(growth={"n": 10.0, "m": 51.0}) == [True, True, True, False]
    assert met(growth={"n": float("nan")}) == [True, True, True, False]
