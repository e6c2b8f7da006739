"""ct.launch_args, what the three launch files and ct-scan-rig start: a user's params_file is what the
nodes get, and a launch argument overrides it only when given. Needs no ROS 2 launch (the launch
files themselves run under real launch in test_launch_files_run.py)."""
from __future__ import annotations

import sys
from pathlib import Path

import pytest
import yaml

sys.path.insert(0, str(Path(__file__).parent))
import test_scan_launch as checks  # noqa: E402

from ct import launch_args, run  # noqa: E402
from ct.paths import config_file  # noqa: E402


def user_scan_yaml(tmp_path: Path) -> tuple[Path, dict]:
    """A user's copy of scan.yaml: simulated rig, own port and output folder (the issue's example)."""
    data = yaml.safe_load(config_file("scan.yaml").read_text())
    data["turntable"]["ros__parameters"].update(sim=True, port="/dev/ttyCT_user")
    data["camera"]["ros__parameters"].update(backend="sim", width=128, height=72, serial_number="")
    data["scanner"]["ros__parameters"]["output_dir"] = str(tmp_path / "user_scans")
    path = tmp_path / "my_scan.yaml"
    path.write_text(yaml.safe_dump(data))
    return path, data


def test_nothing_given_leaves_every_node_to_the_params_file(tmp_path) -> None:
    path, _ = user_scan_yaml(tmp_path)
    for specs in (launch_args.scan_nodes(str(path), {}), launch_args.interpolate_nodes(str(path), {}),
                  launch_args.reconstruct_nodes(str(path), {})):
        for spec in specs:
            assert spec.parameters == (str(path),), spec
    for name, argv in run.node_commands(path, None, None, None, None).items():
        assert "-p" not in argv, (name, argv)  # ct-scan-rig without options: the file alone


def test_given_arguments_override_only_their_parameter() -> None:
    specs = {s.name: s for s in launch_args.scan_nodes("f.yaml", {"output_dir": "/data/scans", "port": "/dev/ttyUSB3"})}
    assert specs["turntable"].parameters == ("f.yaml", {"port": "/dev/ttyUSB3"})
    assert specs["camera"].parameters == ("f.yaml",)
    assert specs["scanner"].parameters == ("f.yaml", {"output_dir": "/data/scans"})
    (node,) = launch_args.interpolate_nodes("i.yaml", {"loop": "true", "publish_rate_scale": "2", "series_bag_dir": ""})
    assert node.parameters == ("i.yaml", {"series_bag_dir": "", "loop": True, "publish_rate_scale": 2.0})
    (node,) = launch_args.reconstruct_nodes("r.yaml", {"view_count": "8", "color_method": "rigid", "rig_file": ""})
    assert node.parameters == ("r.yaml", {"rig_file": "", "view_count": 8, "color.method": "rigid"})


def test_sim_picks_the_camera_backend_unless_camera_backend_is_given() -> None:
    assert launch_args.scan_overrides({"sim": "true"}) == {"turntable": {"sim": True}, "camera": {"backend": "sim"}}
    assert launch_args.scan_overrides({"sim": "False"}) == {"turntable": {"sim": False},
                                                             "camera": {"backend": "realsense"}}
    assert launch_args.scan_overrides({"sim": "true", "camera_backend": "playback", "playback_file": "/d/t.db3"}) == {
        "turntable": {"sim": True}, "camera": {"backend": "playback", "playback_file": "/d/t.db3"}}
    # Every camera_node backend is reachable.
    for backend in ("realsense", "playback", "sim"):
        assert launch_args.scan_overrides({"camera_backend": backend}) == {"camera": {"backend": backend}}


@pytest.mark.parametrize("given, message", [
    ({"sim": "yes"}, "sim:='yes' is not a boolean"),
    ({"camera_backend": "kinect"}, "camera_backend:='kinect' is not one of"),
])
def test_bad_scan_arguments_are_named(given, message) -> None:
    with pytest.raises(ValueError, match=message):
        launch_args.scan_overrides(given)


def test_bad_typed_arguments_are_named() -> None:
    with pytest.raises(ValueError, match="view_count:='many' is not an integer"):
        launch_args.reconstruct_nodes("r.yaml", {"view_count": "many"})
    with pytest.raises(ValueError, match="publish_rate_scale:='fast' is not a number"):
        launch_args.interpolate_nodes("i.yaml", {"publish_rate_scale": "fast"})
    with pytest.raises(ValueError, match="camera_driver:='openni' is not one of"):
        launch_args.scan_nodes("s.yaml", {}, "openni")


def test_ros_args_read_back_as_the_typed_values() -> None:
    values = {"serial_number": "012345678901", "port": "/dev/ttyUSB0", "empty": "", "word": "true",
              "quote": "it's", "sim": True, "view_count": 3, "scale": 0.5}
    argv = launch_args.ros_args(values)
    assert argv[::2] == ["-p"] * len(values)
    read = {a.split(":=", 1)[0]: yaml.safe_load(a.split(":=", 1)[1]) for a in argv[1::2]}  # rcl reads -p values as yaml
    assert read == values and all(type(read[k]) is type(v) for k, v in values.items())


def test_the_vendor_driver_gets_what_the_scan_needs_from_the_camera_section(tmp_path) -> None:
    specs = launch_args.scan_nodes(str(config_file("scan.yaml")), {"camera_serial": "012345678901"},
                                   "realsense2_camera")
    assert [s.name for s in specs] == ["turntable", "camera", "scanner"]
    camera = specs[1]
    # rs_launch.py's names: node /camera/camera, topics /camera/camera/color/image_raw, ...
    assert (camera.package, camera.executable, camera.namespace, camera.name) == (
        "realsense2_camera", "realsense2_camera_node", "camera", "camera")
    (params,) = camera.parameters  # not our params file: its camera section is camera_node's
    assert params == {"enable_color": True, "enable_depth": True, "align_depth.enable": True,
                      "rgb_camera.color_format": "RGB8", "depth_module.depth_format": "Z16",
                      "rgb_camera.color_profile": "1280x720x30", "depth_module.depth_profile": "1280x720x30",
                      "serial_no": "012345678901", "depth_module.visual_preset": 3,
                      "depth_module.emitter_enabled": 1, "pointcloud.enable": False}
    with pytest.raises(ValueError, match="camera backend is 'sim'"):
        launch_args.scan_nodes(str(config_file("scan.yaml")), {"sim": "true"}, "realsense2_camera")
    assert [s.name for s in launch_args.scan_nodes(str(config_file("scan.yaml")), {}, "none")] == [
        "turntable", "scanner"]


def test_visual_preset_numbers_are_librealsense_s() -> None:
    rs = pytest.importorskip("pyrealsense2")
    for name, value in launch_args.RS400_VISUAL_PRESETS.items():
        assert int(getattr(rs.rs400_visual_preset, name)) == value, name
    from ct_capture.camera import VISUAL_PRESETS  # every preset camera_node accepts maps to the driver's
    assert set(VISUAL_PRESETS) <= set(launch_args.RS400_VISUAL_PRESETS)


def test_a_missing_or_broken_params_file_is_named(tmp_path) -> None:
    with pytest.raises(ValueError, match="params_file .*nope.yaml"):
        launch_args.scan_nodes(str(tmp_path / "nope.yaml"), {}, "realsense2_camera")
    bad = tmp_path / "bad.yaml"
    bad.write_text("camera: [unclosed\n")
    with pytest.raises(ValueError, match="is not a yaml parameter file"):
        launch_args.scan_nodes(str(bad), {}, "realsense2_camera")


def test_every_argument_names_a_parameter_of_the_packaged_file() -> None:
    for arguments, name in ((launch_args.SCAN_ARGUMENTS, "scan.yaml"), (launch_args.INTERPOLATE_ARGUMENTS,
                            "interpolate.yaml"), (launch_args.RECONSTRUCT_ARGUMENTS, "reconstruct.yaml")):
        data = launch_args.load_params_file(str(config_file(name)))
        for a in arguments:
            section = launch_args.params_file_section(data, a.node)
            if a.parameter != "playback_file":  # camera_node's default "" is not in scan.yaml
                assert a.parameter in section, (name, a)
                assert isinstance(section[a.parameter], a.kind), (name, a, section[a.parameter])


def _parameters(ros, node_name: str) -> dict:
    return checks._declared_parameters(ros, node_name)


@pytest.mark.ros
@pytest.mark.slow
def test_the_rig_nodes_take_a_user_params_file(tmp_path, processes, ros) -> None:
    """ct-scan-rig's commands (scan.launch.py's specs) with a user's scan.yaml: the nodes run what it says."""
    path, data = user_scan_yaml(tmp_path)
    commands = run.node_commands(path, None, None, None, None)
    for name, argv in commands.items():
        processes.start(argv, name=name)
    for name in ("turntable", "camera", "scanner"):
        declared = _parameters(ros, f"/{name}")
        for key in {"turntable": ("sim", "port"), "camera": ("backend", "width"), "scanner": ("output_dir",)}[name]:
            assert declared[key] == data[name]["ros__parameters"][key], (name, key)


def test_the_launch_files_use_the_tables() -> None:
    for name in checks.LAUNCH_TABLES:
        checks.LAUNCH_FILE, saved = checks.ROOT / "launch" / "launch" / name, checks.LAUNCH_FILE
        try:
            assert checks.launch_nodes() and len(checks.launch_params_files()) == 1
        finally:
            checks.LAUNCH_FILE = saved
