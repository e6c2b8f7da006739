"""interpolate.launch.py and config/interpolate.yaml agree with the node (checked from source).

`launch` / `launch_ros` cannot be installed here, so the launch file is parsed, not run; the
parameter file itself is loaded by a real node in test_interpolation_node.py (startup series test).
"""
from __future__ import annotations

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


def test_launch_node_matches_the_console_script_and_node_name():
    from ct import launch_args

    (spec,) = launch_args.interpolate_nodes(str(CONFIG), {})
    assert spec.package == "ct_interpolate" and spec.executable == "interpolation_node"
    assert spec.name == node_module.NODE_NAME == "interpolator"
    assert spec.parameters == (str(CONFIG),)  # nothing given: the parameter file alone decides
    assert "interpolation_node = ct_interpolate.node:main" in SETUP.read_text()


def test_launch_overrides_are_declared_parameters_and_arguments_are_declared():
    from ct import launch_args

    keys = {a.parameter for a in launch_args.INTERPOLATE_ARGUMENTS}
    assert keys and keys <= declared_parameters(), keys - declared_parameters()
    assert {a.node for a in launch_args.INTERPOLATE_ARGUMENTS} == {node_module.NODE_NAME}
    # The launch file builds its node from that table and defaults to the bringup's interpolate.yaml.
    text = LAUNCH_FILE.read_text()
    assert "launch_args.INTERPOLATE_ARGUMENTS" in text and '"interpolate.yaml"' in text


def test_parameter_file_has_an_interpolator_section_of_declared_parameters():
    data = yaml.safe_load(CONFIG.read_text())
    assert list(data) == ["interpolator"]
    params = data["interpolator"]["ros__parameters"]
    assert set(params) <= declared_parameters(), set(params) - declared_parameters()
    assert params["frame_id"] == "object" and params["default_frame_rate"] == 10.0
    assert params["path_method"] in ("flip", "dijkstra", "euclidean")
