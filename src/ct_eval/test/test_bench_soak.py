"""`ct-bench-soak` runs end to end for a few seconds: every table and target line, every process stopped."""
from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import psutil
import pytest

pytestmark = [pytest.mark.ros, pytest.mark.slow]


def test_a_short_soak_reports_latencies_stream_rss_and_targets():
    exe = Path(sys.executable).parent / "ct-bench-soak"
    proc = subprocess.run([str(exe), "--duration", "4", "--interpolate-period", "1.5", "--scan-period", "2",
                           "--scan-views", "2", "--pollers", "2", "--subscribers", "1",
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
    assert float(m.group(3)) <= float(m.group(6)) <= float(m.group(7))  # p50 <= p99 <= max
    m = re.search(r"^Interpolate +(\d+) +(\d+) +(\d+) ", out, re.M)
    assert m and int(m.group(1)) + int(m.group(2)) + int(m.group(3)) == 2, out  # at 1.5 s and 3 s
    m = re.search(r"^Scan +(\d+) +(\d+) +(\d+) ", out, re.M)
    assert m and int(m.group(1)) + int(m.group(2)) + int(m.group(3)) >= 1, out  # the first at 1 s
    m = re.search(r"contact_frames: 1 subscribers received (\d+) frames", out)
    assert m and int(m.group(1)) > 10, out  # ~10 fps for 4 s
    assert re.search(r"RSS \(MB\) over time\n +t s +interpolator +turntable +camera +scanner\n +\d+ +\d+\.\d", out), out
    for target in ("unanswered calls", "lost stream frames", "GetContactFrame p99", "RSS growth after warm-up"):
        assert re.search(rf"^{target} .* (PASS|FAIL)$", out, re.M), (target, out)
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
