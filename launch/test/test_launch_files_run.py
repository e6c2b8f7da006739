"""Run each launch file with the real ROS 2 launch where it is installed (a ROS 2 install with this
workspace built by colcon and sourced): the nodes come up with a user's params_file (an argument
overrides it only when given), and a terminal's Ctrl-C stops every node cleanly. Where launch is not
installed, test_launch_args.py and the other launch tests check the same from the source."""
from __future__ import annotations

import importlib.util
import os
import re
import signal
import sys
import time
from pathlib import Path

import pytest
import yaml

# What `ros2 launch ct NAME ARGS...` runs (ros2launch.api), with or without `--noninteractive`.
LAUNCH_RUNNER = """
import sys
from ament_index_python.packages import get_package_share_directory
from ros2launch.api import launch_a_launch_file

mode, name, *args = sys.argv[1:]
sys.exit(launch_a_launch_file(launch_file_path=f"{get_package_share_directory('ct')}/launch/{name}",
                              launch_file_arguments=args, noninteractive=mode == "noninteractive"))
"""
# How Ctrl-C reaches the nodes (launch 3.4.3, ExecuteLocal.__on_shutdown): the terminal sends SIGINT to
# the whole foreground process group, launch and every node. An interactive launch (`ros2 launch` with
# a tty on stdin) leaves the nodes to it; a noninteractive one (stdin not a tty, as from a script,
# CI or a service, or `ros2 launch -n`) forwards a second SIGINT to each node at once.
CTRL_C_MODES = ("interactive", "noninteractive")


def scan_case(tmp_path: Path) -> tuple[dict, list[str], dict]:
    """A user's scan.yaml (sim rig, own port and output folder) and a given output_dir."""
    from ct.paths import config_file

    data = yaml.safe_load(config_file("scan.yaml").read_text())
    data["turntable"]["ros__parameters"].update(sim=True, port="/dev/ttyCT_user")
    data["camera"]["ros__parameters"].update(backend="sim", width=128, height=72)
    data["scanner"]["ros__parameters"]["output_dir"] = str(tmp_path / "from_file")
    expect = {"/turntable": {"sim": True, "port": "/dev/ttyCT_user"}, "/camera": {"backend": "sim", "width": 128},
              "/scanner": {"output_dir": str(tmp_path / "given"), "view_count": 12}}
    return data, [f"output_dir:={tmp_path / 'given'}"], expect


def interpolate_case(tmp_path: Path) -> tuple[dict, list[str], dict]:
    """A user's interpolate.yaml (own frame, looping) and a given publish_rate_scale."""
    from ct.paths import config_file

    data = yaml.safe_load(config_file("interpolate.yaml").read_text())
    data["interpolator"]["ros__parameters"].update(frame_id="table", loop=True, series_bag_dir=str(tmp_path))
    return data, ["publish_rate_scale:=3.0"], {"/interpolator": {"frame_id": "table", "loop": True,
                                                                 "series_bag_dir": str(tmp_path),
                                                                 "publish_rate_scale": 3.0, "autostart": True}}


def reconstruct_case(tmp_path: Path) -> tuple[dict, list[str], dict]:
    """A user's reconstruct.yaml (own view count and output folder) and a given color_method."""
    from ct.paths import config_file

    data = yaml.safe_load(config_file("reconstruct.yaml").read_text())
    data["reconstructor"]["ros__parameters"].update(view_count=5, output_dir=str(tmp_path))
    return data, ["color_method:=rigid"], {"/reconstructor": {"view_count": 5, "output_dir": str(tmp_path),
                                                              "color.method": "rigid", "rig_file": ""}}


def wanted_names(name: str) -> list[str]:
    """Topics, services and actions each launch file's nodes must put on the graph."""
    from ct_capture.topics import JOINT_STATES_TOPIC, ROTATE_ACTION, SCAN_ACTION, camera_topics

    return {"scan.launch.py": [f"{SCAN_ACTION}/_action/send_goal", f"{ROTATE_ACTION}/_action/send_goal",
                               camera_topics().color, JOINT_STATES_TOPIC],
            "interpolate.launch.py": ["/interpolator/interpolate", "/interpolator/get_contact_frame",
                                      "/contact_frames"],
            "reconstruct.launch.py": ["/reconstructor/reconstruct/_action/send_goal"]}[name]


CASES = {"scan.launch.py": scan_case, "interpolate.launch.py": interpolate_case,
         "reconstruct.launch.py": reconstruct_case}


def node_parameters(ros, node_name: str, names: list[str]) -> dict:
    """Current values of some parameters of a node (named: a node's uninitialised parameters fail a full get)."""
    from rclpy.parameter import parameter_value_to_python
    client = ros.parameter_client(node_name)
    future = client.get_parameters(names)
    ros.wait_until(future.done, 10.0, f"{node_name} parameters {names}")
    values = future.result().values
    assert len(values) == len(names), f"{node_name} does not declare all of {names}"
    return {n: parameter_value_to_python(v) for n, v in zip(names, values)}


def installed_launch_file(name: str) -> str | None:
    """Path of the installed launch file if real launch and a colcon install of `ct` are present."""
    if any(importlib.util.find_spec(m) is None for m in ("launch", "launch_ros", "ros2launch")):
        return None
    import launch

    if not hasattr(launch, "LaunchService"):  # the repo's launch/ folder as a namespace package
        return None
    try:
        from ament_index_python.packages import get_package_share_directory

        path = os.path.join(get_package_share_directory("ct"), "launch", name)
    except Exception:
        return None
    return path if os.path.exists(path) else None


def needs_installed_launch(name: str) -> None:
    """Skip unless ROS 2 launch and a colcon install of `ct` are present (PyPI has no ROS 2 launch)."""
    if installed_launch_file(name) is None:
        pytest.skip("needs ROS 2 launch (launch, launch_ros, ros2launch) and this workspace colcon-built and "
                    "sourced; without it test_launch_args.py checks the same from the source")


def shutdown_problems(out: str) -> list[str]:
    """What in launch's output shows an unclean stop: tracebacks, a node that died or did not report, escalation."""
    started = re.findall(r"\[(\S+)\]: process started with pid \[\d+\]", out)
    clean = set(re.findall(r"\[(\S+)\]: process has finished cleanly", out))
    tracebacks = out.count("Traceback (most recent call last)")
    problems = [f"traceback in the output ({tracebacks}x)"] if tracebacks else []
    problems += [f"{m.group(1)} exited with code {m.group(2)}"
                 for m in re.finditer(r"\[(\S+)\]: process has died \[pid \d+, exit code (-?\d+)", out)]
    problems += [f"{p} never reported a clean finish" for p in started if p not in clean]
    problems += [m.group(0) for m in re.finditer(r"process\[\S+\] failed to terminate .*escalating to '\w+'", out)]
    if not started:
        problems.append("no process started")
    return problems


def test_shutdown_problems_reads_launch_s_log_lines() -> None:
    """The judge itself, on launch 3.4.3's own messages (execute_local.py)."""
    clean = ("[INFO] [scan_node-3]: process started with pid [41]\n"
             "[INFO] [scan_node-3]: process has finished cleanly [pid 41]\n")
    assert shutdown_problems(clean) == []
    dirty = ("[INFO] [turntable_node-1]: process started with pid [40]\n"
             "[INFO] [camera_node-2]: process started with pid [42]\n"
             "[turntable_node-1] Traceback (most recent call last):\n[turntable_node-1] KeyboardInterrupt\n"
             "[ERROR] [turntable_node-1]: process has died [pid 40, exit code -2, cmd 'x'].\n"
             "[ERROR] [camera_node-2]: process[camera_node-2] failed to terminate '5.0' seconds after receiving "
             "'SIGINT', escalating to 'SIGTERM'\n"
             "[INFO] [camera_node-2]: process has finished cleanly [pid 42]\n")
    assert shutdown_problems(dirty) == [
        "traceback in the output (1x)", "turntable_node-1 exited with code -2",
        "turntable_node-1 never reported a clean finish",
        "process[camera_node-2] failed to terminate '5.0' seconds after receiving 'SIGINT', escalating to 'SIGTERM'"]


@pytest.mark.ros
@pytest.mark.slow
@pytest.mark.parametrize("mode", CTRL_C_MODES)
@pytest.mark.parametrize("name", sorted(CASES))
def test_launch_file_takes_a_user_params_file_and_stops_cleanly_on_ctrl_c(name, mode, tmp_path, processes,
                                                                          ros) -> None:
    needs_installed_launch(name)
    data, args, expect = CASES[name](tmp_path)
    params = tmp_path / f"my_{name.split('.')[0]}.yaml"
    params.write_text(yaml.safe_dump(data))
    proc = processes.start([sys.executable, "-c", LAUNCH_RUNNER, mode, name, f"params_file:={params}", *args],
                           name=name)
    wanted = wanted_names(name)

    def graph() -> set[str]:
        node = ros.node
        return ({n for n, _ in node.get_topic_names_and_types()} | {n for n, _ in node.get_service_names_and_types()})

    ros.wait_until(lambda: set(wanted) <= graph() or proc.poll() is not None, timeout=90,
                   what=f"{wanted} from {name}")
    assert proc.poll() is None, processes.output(proc)
    assert set(wanted) <= graph(), f"missing {set(wanted) - graph()}:\n{processes.output(proc)}"
    for node_name, values in expect.items():  # the user's file, and the given argument over it
        assert node_parameters(ros, node_name, list(values)) == values, f"{node_name}:\n{processes.output(proc)}"

    os.killpg(proc.pid, signal.SIGINT)  # Ctrl-C: the whole process group (CTRL_C_MODES)
    deadline = time.monotonic() + 40
    while proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.1)
    out = processes.output(proc)
    assert proc.returncode == 0, out
    problems = shutdown_problems(out)
    assert not problems, "\n".join(problems) + "\n" + out


@pytest.mark.parametrize("name", sorted(CASES))
def test_show_args_lists_every_override_and_what_leaving_it_out_means(name) -> None:
    """`ros2 launch ct NAME --show-args` (ros2launch's print_arguments_of_launch_file)."""
    needs_installed_launch(name)
    import contextlib
    import io

    from ros2launch.api import print_arguments_of_launch_file

    from ct import launch_args

    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        print_arguments_of_launch_file(launch_file_path=installed_launch_file(name))
    arguments = {"scan.launch.py": launch_args.SCAN_ARGUMENTS,
                 "interpolate.launch.py": launch_args.INTERPOLATE_ARGUMENTS,
                 "reconstruct.launch.py": launch_args.RECONSTRUCT_ARGUMENTS}[name]
    text = out.getvalue()
    assert "'params_file':" in text, text
    for a in arguments:
        assert f"'{a.name}':" in text, text
    assert text.count(f"Not given: {launch_args.NOT_GIVEN}") == len(arguments), text


@pytest.mark.ros
def test_the_vendor_driver_is_named_with_how_to_install_it_where_it_is_missing(tmp_path, processes) -> None:
    needs_installed_launch("scan.launch.py")
    from ament_index_python.packages import PackageNotFoundError, get_package_prefix

    try:
        get_package_prefix("realsense2_camera")
        pytest.skip("realsense2_camera is installed here")
    except PackageNotFoundError:
        pass
    proc = processes.start([sys.executable, "-c", LAUNCH_RUNNER, "noninteractive", "scan.launch.py",
                            "camera_driver:=realsense2_camera", f"output_dir:={tmp_path}"], name="scan.launch.py")
    assert proc.wait(120) != 0
    out = processes.output(proc)
    assert "package 'realsense2_camera' (executable realsense2_camera_node) is not installed: apt install" in out, out
    assert "process started" not in out, out  # nothing half-started
