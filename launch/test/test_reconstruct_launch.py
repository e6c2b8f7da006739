"""reconstruct.launch.py: its executable, parameter file and every parameter name exist and are declared.

The same checks as test_scan_launch.py, through its helpers (they read the launch file named by
their module's LAUNCH_FILE, pointed at this launch file for each test).
"""
from __future__ import annotations

import sys
from pathlib import Path

import pytest
import yaml

sys.path.insert(0, str(Path(__file__).parent))
import test_scan_launch as checks  # noqa: E402

from ct.paths import config_file  # noqa: E402

LAUNCH_FILE = checks.ROOT / "launch" / "launch" / "reconstruct.launch.py"
PARAMS = checks.ROOT / "launch" / "config" / "reconstruct.yaml"


@pytest.fixture(autouse=True)
def this_launch_file(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(checks, "LAUNCH_FILE", LAUNCH_FILE)


def flatten(section: dict, prefix: str = "") -> dict:
    """Nested yaml keys as ROS parameter names (segment: {near: x} -> segment.near)."""
    out = {}
    for key, value in section.items():
        if isinstance(value, dict):
            out.update(flatten(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = value
    return out


def file_parameters() -> dict:
    data = yaml.safe_load(PARAMS.read_text())
    assert set(data) == {"reconstructor"} and set(data["reconstructor"]) == {"ros__parameters"}
    return flatten(data["reconstructor"]["ros__parameters"])


def test_executable_exists_and_runs_the_node_module() -> None:
    nodes = checks.launch_nodes()
    assert [(n["package"], n["executable"], n["name"]) for n in nodes] == [
        ("ct_reconstruct", "reconstruct_node", "reconstructor")]
    scripts = checks.console_scripts("ct_reconstruct")
    assert scripts["reconstruct_node"] == "ct_reconstruct.node:main"
    assert (checks.ROOT / "src" / "ct_reconstruct" / "ct_reconstruct" / "node.py").is_file()
    assert (Path(sys.executable).parent / "reconstruct_node").is_file()


def test_params_file_exists_with_the_node_section() -> None:
    assert checks.launch_params_files() == [PARAMS]
    checks.assert_installed_copy(config_file("reconstruct.yaml"), PARAMS)
    assert file_parameters()  # one `reconstructor` section with parameters


def test_file_values_are_the_core_defaults() -> None:
    from ct_reconstruct.node import CORE_PARAMETERS, core_default

    values = file_parameters()
    for name, section, field_name, _ in CORE_PARAMETERS:
        assert name in values, f"reconstruct.yaml lacks {name}"
        assert values[name] == core_default(section, field_name) and \
            type(values[name]) is type(core_default(section, field_name)), name


def test_every_parameter_in_the_file_and_launch_is_declared_by_the_node(processes, ros) -> None:
    """Start the node with reconstruct.yaml (as the launch file does) and read its declared parameters."""
    proc = processes.start([sys.executable, "-m", "ct_reconstruct.node", "--ros-args", "--params-file", str(PARAMS)],
                           name="reconstruct_node")
    processes.wait_for_output(proc, r"reconstruct action ready", timeout=60.0)
    declared = checks._declared_parameters(ros, "/reconstructor")
    wanted = file_parameters()
    undeclared = sorted(set(wanted) - set(declared))
    assert not undeclared, f"reconstruct.yaml: reconstructor does not declare {undeclared}"
    for key, value in wanted.items():
        assert declared[key] == value, f"{key}: file says {value!r}, node has {declared[key]!r}"
    (node,) = checks.launch_nodes()
    assert set(node["overrides"]) == {"output_dir", "rig_file", "view_count", "color.method"}
    assert set(node["overrides"]) <= set(declared)
