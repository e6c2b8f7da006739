"""The project's habits, checked by the test command: ruff over the whole tree, mypy over the listed modules.

The configuration is in the repository root: ruff.toml (rules) and mypy.ini (rules and `files`, the
modules type-checked so far). Each test fails with the tool's own report, so the fix is in the output.
"""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _run(tool: str, *args: str) -> subprocess.CompletedProcess[str]:
    """Run a tool installed beside this interpreter (the venv's pinned ruff or mypy) in the repository root."""
    return subprocess.run([sys.executable, "-m", tool, *args], cwd=ROOT, capture_output=True, text=True,
                          timeout=300)


@pytest.mark.slow
def test_ruff_check_passes_on_the_whole_tree() -> None:
    result = _run("ruff", "check", "--no-fix", "--output-format", "concise", ".")
    assert result.returncode == 0, f"ruff check . found problems:\n{result.stdout}{result.stderr}"


@pytest.mark.slow
def test_mypy_passes_on_the_listed_modules() -> None:
    # No paths given: mypy checks the `files` listed in mypy.ini (the first run in a clone builds .mypy_cache).
    result = _run("mypy")
    assert result.returncode == 0, f"mypy (files from mypy.ini) found problems:\n{result.stdout}{result.stderr}"
