"""interpolate.launch.py and config/interpolate.yaml agree with the node (checked from source).

`launch` / `launch_ros` cannot be installed here, so the launch file is parsed, not run; the
parameter file itself is loaded by a real node in test_interpolation_node.py (startup series test).
"""
from __future__ import annotations

import ast
from pathlib import Path

import yaml

from ct_interpolate import node as node_module

ROOT = Path(__file__).resolve().parents[3]
LAUNCH_FILE = ROOT / "launch" / "launch" / "interpolate.launch.py"
CONFIG = ROOT / "launch" / "config" / "interpolate.yaml"
SETUP = ROOT / "src" / "ct_interpolate" / "setup.py"


def declared_parameters() -> set[str]:
    """Names of the node's parameter table (node.py's PARAMETERS, declared by ct_ros.params)."""
    return {row.name for row in node_module.PARAMETERS}


def launch_tree() -> ast.AST:
    return ast.parse(LAUNCH_FILE.read_text())


def calls(tree: ast.AST, name: str) -> list[ast.Call]:
    return [c for c in ast.walk(tree) if isinstance(c, ast.Call) and getattr(c.func, "id", None) == name]


def test_launch_node_matches_the_console_script_and_node_name():
    (node_call,) = calls(launch_tree(), "Node")
    kw = {k.arg: k.value for k in node_call.keywords}
    assert kw["package"].value == "ct_interpolate"
    assert kw["executable"].value == "interpolation_node"
    assert kw["name"].value == node_module.NODE_NAME == "interpolator"
    assert "interpolation_node = ct_interpolate.node:main" in SETUP.read_text()


def test_launch_overrides_are_declared_parameters_and_arguments_are_declared():
    tree = launch_tree()
    (node_call,) = calls(tree, "Node")
    params = next(k.value for k in node_call.keywords if k.arg == "parameters")
    overrides = [item for item in params.elts if isinstance(item, ast.Dict)]
    keys = {k.value for d in overrides for k in d.keys}
    assert keys and keys <= declared_parameters(), keys - declared_parameters()
    declared_args = {c.args[0].value for c in calls(tree, "DeclareLaunchArgument")}
    used_args = {c.args[0].value for c in calls(tree, "LaunchConfiguration")}
    assert used_args == declared_args
    # The default parameter file is the bringup's interpolate.yaml.
    (join,) = calls(tree, "PathJoinSubstitution")
    parts = join.args[0].elts
    assert parts[0].func.id == "FindPackageShare" and parts[0].args[0].value == "ct"
    assert [p.value for p in parts[1:]] == ["config", "interpolate.yaml"]


def test_parameter_file_has_an_interpolator_section_of_declared_parameters():
    data = yaml.safe_load(CONFIG.read_text())
    assert list(data) == ["interpolator"]
    params = data["interpolator"]["ros__parameters"]
    assert set(params) <= declared_parameters(), set(params) - declared_parameters()
    assert params["frame_id"] == "object" and params["default_frame_rate"] == 10.0
    assert params["path_method"] in ("flip", "dijkstra", "euclidean")
