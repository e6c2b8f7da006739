"""`ct-bench` runs the stage benchmarks as the Makefile calls it: `.venv/bin/ct-bench`, venv not on PATH."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path


def test_ct_bench_finds_the_stage_commands_without_the_venv_on_path():
    exe = Path(sys.executable).parent / "ct-bench"
    env = dict(os.environ, PATH="/usr/bin:/bin")
    proc = subprocess.run([str(exe), "--quick", "--only", "mesh"], env=env, capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "=== ct-bench-mesh ===" in proc.stdout and "Rendering 1280x720" in proc.stdout
