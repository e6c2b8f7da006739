"""What the launch files start: nodes, parameter file and the overrides of the arguments the user gave.

One table of arguments per launch file (scan, interpolate, reconstruct) and one function per launch
file that turns (params_file, given arguments) into node specs; the launch files make launch_ros
Nodes of them and `ct-scan-rig` command lines, so both start the same nodes the same way. An
argument the user leaves out changes nothing: the node takes the value of the parameter file
(`params_file:=` a user's copy, or the packaged one). ROS-free (no `launch` import): the launch files
feed it `context.launch_configurations`, tests feed it plain dicts.
"""
from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass

import yaml

ParameterValue = bool | int | float | str


@dataclass(frozen=True)
class Argument:
    """A launch argument that sets one parameter of one node when given."""

    name: str  # launch argument, e.g. `sim` in `sim:=true`
    node: str  # node name = section of the parameter file
    parameter: str  # ROS parameter name (dotted for nested yaml keys)
    kind: type  # bool, int, float or str
    description: str
    choices: tuple[str, ...] = ()


SCAN_ARGUMENTS = (
    Argument("sim", "turntable", "sim", bool,
             "true: XM430 emulator turntable and simulated camera (no hardware); false: hardware "
             "(turntable on `port`, camera backend realsense)"),
    Argument("port", "turntable", "port", str,
             "serial port of the turntable's U2D2 / USB2Dynamixel (hardware only)"),
    Argument("camera_backend", "camera", "backend", str,
             "camera_node backend: realsense (live D415) | playback (a RealSense recording, see "
             "playback_file) | sim (simulated rig); wins over the one `sim` implies",
             ("realsense", "playback", "sim")),
    Argument("playback_file", "camera", "playback_file", str,
             "RealSense recording (.db3/.bag) played by camera_backend:=playback"),
    Argument("camera_serial", "camera", "serial_number", str,
             "RealSense serial number; empty: the only connected camera"),
    Argument("output_dir", "scanner", "output_dir", str, "folder the scan bags are written into"),
)

INTERPOLATE_ARGUMENTS = (
    Argument("frame_id", "interpolator", "frame_id", str,
             "TF frame of the object (header.frame_id of frames and markers)"),
    Argument("series_bag_dir", "interpolator", "series_bag_dir", str,
             "folder where each prepared series is recorded as an MCAP bag; empty: off"),
    Argument("loop", "interpolator", "loop", bool, "true: stream the series on contact_frames over and over"),
    Argument("autostart", "interpolator", "autostart", bool, "stream a series as soon as Interpolate prepared it"),
    Argument("publish_rate_scale", "interpolator", "publish_rate_scale", float,
             "stream speed: 1.0 = real time, 2.0 = twice as fast"),
)

RECONSTRUCT_ARGUMENTS = (
    Argument("output_dir", "reconstructor", "output_dir", str,
             "outputs folder when a goal names none; empty: beside the scan bag"),
    Argument("rig_file", "reconstructor", "rig_file", str,
             "rig yaml used as the registration prior (camera pose, object placement, turntable height); "
             "empty: none"),
    Argument("view_count", "reconstructor", "view_count", int,
             "views used when a goal asks for 0 (0: every usable view)"),
    Argument("color_method", "reconstructor", "color.method", str,
             "projection | rigid | non_rigid (Open3D Color Map Optimization)", ("projection", "rigid", "non_rigid")),
)

NOT_GIVEN = "the params_file's value"  # what the description says an argument left out means


def description(argument: Argument) -> str:
    """The launch argument's help text, saying what leaving it out means."""
    return f"{argument.description}. Not given: {NOT_GIVEN} ({argument.node}.{argument.parameter})"


def parse(argument: Argument, text: str) -> ParameterValue:
    """The parameter value of a launch argument's text; ValueError naming the argument if it does not fit."""
    if argument.kind is bool:
        # The spellings launch's own conditions accept (IfCondition: true/false/1/0, any case).
        lowered = text.strip().lower()
        if lowered in ("true", "1"):
            return True
        if lowered in ("false", "0"):
            return False
        raise ValueError(f"launch argument {argument.name}:={text!r} is not a boolean (true or false)")
    if argument.kind is int:
        try:
            return int(text)
        except ValueError:
            raise ValueError(f"launch argument {argument.name}:={text!r} is not an integer") from None
    if argument.kind is float:
        try:
            return float(text)
        except ValueError:
            raise ValueError(f"launch argument {argument.name}:={text!r} is not a number") from None
    if argument.choices and text not in argument.choices:
        raise ValueError(f"launch argument {argument.name}:={text!r} is not one of {list(argument.choices)}")
    return text


def given(arguments: Iterable[Argument], configurations: Mapping[str, str]) -> dict[str, str]:
    """The arguments present in `configurations` (what the user gave), by name."""
    return {a.name: configurations[a.name] for a in arguments if a.name in configurations}


def overrides(arguments: Iterable[Argument], given_values: Mapping[str, str]) -> dict[str, dict[str, ParameterValue]]:
    """node -> {parameter: value} for the given arguments only; nodes with none are absent."""
    out: dict[str, dict[str, ParameterValue]] = {}
    for argument in arguments:
        if argument.name in given_values:
            out.setdefault(argument.node, {})[argument.parameter] = parse(argument, given_values[argument.name])
    return out


def scan_overrides(given_values: Mapping[str, str]) -> dict[str, dict[str, ParameterValue]]:
    """The scan rig's overrides: as `overrides`, and a given `sim` also picks the camera backend.

    `sim:=true` means the whole simulated rig (camera backend sim), `sim:=false` the hardware
    (backend realsense), unless `camera_backend` is given too (e.g. sim:=true camera_backend:=playback).
    """
    out = overrides(SCAN_ARGUMENTS, given_values)
    sim = out.get("turntable", {}).get("sim")
    if sim is not None and "camera_backend" not in given_values:
        out.setdefault("camera", {})["backend"] = "sim" if sim else "realsense"
    return out


def ros_args(values: Mapping[str, ParameterValue]) -> list[str]:
    """`-p name:=value` pairs for a node's command line, typed as the launch file types them."""
    argv: list[str] = []
    for name, value in values.items():
        if isinstance(value, bool):
            text = "true" if value else "false"
        elif isinstance(value, str):
            # rcl reads the value as yaml: quote what yaml would not read back as this string (digits, '', true).
            text = value if _reads_back(value) else "'" + value.replace("'", "''") + "'"
        else:
            text = repr(value)
        argv += ["-p", f"{name}:={text}"]
    return argv


def _reads_back(text: str) -> bool:
    try:
        return yaml.safe_load(text) == text
    except yaml.YAMLError:
        return False


def params_file_section(data: Mapping, node: str) -> dict[str, ParameterValue]:
    """A node's flattened parameters from a loaded ROS 2 parameter file (`/**` first, then the node's own)."""
    def flatten(section: Mapping, prefix: str = "") -> dict[str, ParameterValue]:
        flat: dict[str, ParameterValue] = {}
        for key, value in section.items():
            if isinstance(value, Mapping):
                flat.update(flatten(value, f"{prefix}{key}."))
            else:
                flat[f"{prefix}{key}"] = value
        return flat

    values: dict[str, ParameterValue] = {}
    for key in ("/**", node, f"/{node}"):
        section = (data or {}).get(key)
        if isinstance(section, Mapping):
            values.update(flatten(section.get("ros__parameters") or {}))
    return values


@dataclass(frozen=True)
class NodeSpec:
    """One node to start: launch_ros Node(package, executable, name, namespace, parameters)."""

    package: str
    executable: str
    name: str
    parameters: tuple[str | dict[str, ParameterValue], ...]  # parameter files and dicts; later ones win
    namespace: str = ""


def _spec(package: str, executable: str, name: str, params_file: str,
          node_overrides: Mapping[str, dict[str, ParameterValue]]) -> NodeSpec:
    extra = (dict(node_overrides[name]),) if node_overrides.get(name) else ()
    return NodeSpec(package, executable, name, (params_file, *extra))


def interpolate_nodes(params_file: str, given_values: Mapping[str, str]) -> list[NodeSpec]:
    """interpolate.launch.py: the interpolator."""
    found = overrides(INTERPOLATE_ARGUMENTS, given_values)
    return [_spec("ct_interpolate", "interpolation_node", "interpolator", params_file, found)]


def reconstruct_nodes(params_file: str, given_values: Mapping[str, str]) -> list[NodeSpec]:
    """reconstruct.launch.py: the reconstructor."""
    found = overrides(RECONSTRUCT_ARGUMENTS, given_values)
    return [_spec("ct_reconstruct", "reconstruct_node", "reconstructor", params_file, found)]


def scan_nodes(params_file: str, given_values: Mapping[str, str], camera_driver: str = "ct") -> list[NodeSpec]:
    """scan.launch.py: turntable, the camera driver `camera_driver` (see CAMERA_DRIVERS) and scanner."""
    if camera_driver not in CAMERA_DRIVERS:
        raise ValueError(f"launch argument camera_driver:={camera_driver!r} is not one of {list(CAMERA_DRIVERS)}")
    found = scan_overrides(given_values)
    camera = [_spec("ct_capture", "camera_node", "camera", params_file, found)] if camera_driver == "ct" else []
    if camera_driver == "realsense2_camera":
        section = params_file_section(load_params_file(params_file), "camera") | found.get("camera", {})
        if section.get("backend", "realsense") != "realsense":
            raise ValueError(f"camera_driver:=realsense2_camera drives a live camera, but the camera backend is "
                             f"{section['backend']!r} (from sim, camera_backend or params_file): use "
                             f"camera_driver:=ct for it")
        camera = [NodeSpec(REALSENSE_PACKAGE, REALSENSE_EXECUTABLE, REALSENSE_NAME,
                           (realsense_driver_parameters(section),), REALSENSE_NAMESPACE)]
    return [_spec("ct_capture", "turntable_node", "turntable", params_file, found), *camera,
            _spec("ct_capture", "scan_node", "scanner", params_file, found)]


def load_params_file(path: str) -> dict:
    """A ROS 2 parameter file as a dict; ValueError naming the file if it is missing or not yaml."""
    try:
        with open(path, encoding="utf-8") as stream:
            data = yaml.safe_load(stream)
    except OSError as exc:
        raise ValueError(f"params_file {path!r}: {exc.strerror}") from exc
    except yaml.YAMLError as exc:
        raise ValueError(f"params_file {path!r} is not a yaml parameter file: {exc}") from exc
    if not isinstance(data, dict):
        raise ValueError(f"params_file {path!r} holds no node sections")
    return data


# --- The vendor RealSense driver (realsense-ros 4.x `realsense2_camera_node`) in place of camera_node.
CAMERA_DRIVERS = ("ct", "realsense2_camera", "none")  # ours | the vendor's | started elsewhere
REALSENSE_PACKAGE, REALSENSE_EXECUTABLE = "realsense2_camera", "realsense2_camera_node"
# rs_launch.py's defaults (camera_namespace, camera_name): the node is /camera/camera and publishes
# /camera/camera/color/image_raw, /camera/camera/aligned_depth_to_color/image_raw, ...
REALSENSE_NAMESPACE, REALSENSE_NAME = "camera", "camera"
# librealsense rs2_rs400_visual_preset values: the driver takes the preset as an integer option.
RS400_VISUAL_PRESETS = {"custom": 0, "default": 1, "hand": 2, "high_accuracy": 3, "high_density": 4,
                        "medium_density": 5, "remove_ir_pattern": 6, "edge_enhancement": 7}


def realsense_driver_parameters(camera: Mapping[str, ParameterValue]) -> dict[str, ParameterValue]:
    """realsense2_camera_node parameters that give the scanner what camera_node would, from camera_node's.

    `camera` holds camera_node parameters (the params_file's `camera` section plus the given
    overrides). Depth aligned to colour is what the scan records, so align_depth.enable is always on
    (it also makes the driver publish colour and aligned depth of one frameset with one stamp).
    Parameters the section leaves out keep the driver's defaults.
    """
    params: dict[str, ParameterValue] = {"enable_color": True, "enable_depth": True, "align_depth.enable": True,
                                         "rgb_camera.color_format": "RGB8", "depth_module.depth_format": "Z16"}
    if all(k in camera for k in ("width", "height", "fps")):
        profile = f"{camera['width']}x{camera['height']}x{camera['fps']}"
        params["rgb_camera.color_profile"] = profile
        params["depth_module.depth_profile"] = profile
    if camera.get("serial_number") not in (None, ""):
        params["serial_no"] = str(camera["serial_number"])
    if camera.get("visual_preset"):
        preset = str(camera["visual_preset"])
        if preset not in RS400_VISUAL_PRESETS:
            raise ValueError(f"camera visual_preset {preset!r} is not one of {list(RS400_VISUAL_PRESETS)}")
        params["depth_module.visual_preset"] = RS400_VISUAL_PRESETS[preset]
    if "emitter_enabled" in camera:
        params["depth_module.emitter_enabled"] = 1 if camera["emitter_enabled"] else 0
    if "publish_pointcloud" in camera:
        params["pointcloud.enable"] = bool(camera["publish_pointcloud"])
    return params
