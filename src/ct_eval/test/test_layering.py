"""Evaluation stays out of the product: no stage holds or imports benchmarks, truth or metrics, and
every `ct-bench*` command is ct_eval's. The dataset package sits on the stages and under ct_eval."""
from __future__ import annotations

import ast
import sys
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[2]
STAGES = ["ct_mesh", "ct_capture", "ct_reconstruct", "ct_interpolate"]
BENCH_SCRIPTS = {
    "ct-bench": "ct_eval.bench", "ct-bench-mesh": "ct_eval.bench_mesh",
    "ct-bench-interpolate": "ct_eval.bench_interpolate",
    "ct-bench-interpolation-node": "ct_eval.bench_interpolation_node",
    "ct-bench-capture": "ct_eval.bench_capture", "ct-bench-reconstruct": "ct_eval.bench_reconstruct",
    "ct-bench-dataset": "ct_eval.bench_dataset",
    "ct-bench-soak": "ct_eval.bench_soak",
}


def modules(package: str) -> list[Path]:
    """The package's own modules (not its tests)."""
    return sorted((SRC / package / package).rglob("*.py"))


def imported(path: Path) -> set[str]:
    """Top-level package names a module imports (absolute imports only)."""
    out = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            out.add(node.module.split(".")[0])
    return out


@pytest.mark.parametrize("package", STAGES)
def test_no_stage_holds_benchmarks_truth_or_metrics(package):
    for path in modules(package):
        assert not path.stem.startswith("bench") and path.stem not in ("synthetic", "metrics"), path
        names = [n.name for n in ast.walk(ast.parse(path.read_text())) if isinstance(n, ast.FunctionDef)]
        assert not [n for n in names if n.startswith("benchmark")], (path, names)
        assert "ct_eval" not in imported(path), f"{path} imports ct_eval: stages never depend on it"


def test_ct_mesh_is_the_bottom_layer():
    for path in modules("ct_mesh"):
        assert not imported(path) & {"ct_capture", "ct_reconstruct", "ct_interpolate", "ct_eval", "rclpy"}, path


def test_every_bench_command_is_ct_evals_and_installed():
    setup = (SRC / "ct_eval" / "setup.py").read_text()
    for exe, target in BENCH_SCRIPTS.items():
        assert f"{exe} = {target}:main" in setup, exe
        path = Path(sys.executable).parent / exe
        assert path.exists(), f"{exe} not installed: pip install --no-deps -e src/ct_eval"
        assert target in path.read_text(), (exe, path.read_text())
    for package in STAGES:
        assert "ct-bench" not in (SRC / package / "setup.py").read_text(), package


@pytest.mark.parametrize("package", [*STAGES, "ct_ros", "ct_robot"])
def test_nothing_below_the_dataset_package_imports_it(package):
    for path in modules(package):
        assert "ct_dataset" not in imported(path), f"{path} imports ct_dataset: it sits on top of the stages"


def test_the_dataset_package_uses_the_stages_not_evaluation_or_ros():
    for path in modules("ct_dataset"):
        assert not imported(path) & {"ct_eval", "ct_robot", "ct", "rclpy"}, path
        assert not path.stem.startswith("bench") and path.stem not in ("synthetic", "metrics"), path
