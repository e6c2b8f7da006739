"""Run each launch file with the real ROS 2 launch where it is installed (a ROS 2 install with this
workspace built by colcon and sourced), and check the nodes it starts come up on the graph and stop
on Ctrl-C. Where launch is not installed, the other launch tests check the files from their source."""
from __future__ import annotations

import importlib.util
import os
import signal
import sys
import time

import pytest

LAUNCH_RUNNER = """
import sys
from launch import LaunchService
from launch.actions import IncludeLaunchDescription
from launch.launch_description_sources import PythonLaunchDescriptionSource
from ament_index_python.packages import get_package_share_directory

name, *args = sys.argv[1:]
service = LaunchService(argv=[])
service.include_launch_description(IncludeLaunchDescription(
    PythonLaunchDescriptionSource(f"{get_package_share_directory('ct')}/launch/{name}"),
    launch_arguments=[tuple(a.split(":=", 1)) for a in args]))
sys.exit(service.run())
"""

CASES = {
    "scan.launch.py": (["sim:=true"], ["/scanner/scan/_action/send_goal", "/turntable/rotate/_action/send_goal",
                                        "/camera/color/image_raw", "/turntable/joint_states"]),
    "interpolate.launch.py": ([], ["/interpolator/interpolate", "/interpolator/get_contact_frame", "/contact_frames"]),
    "reconstruct.launch.py": ([], ["/reconstructor/reconstruct/_action/send_goal"]),
}


def installed_launch_file(name: str) -> str | None:
    """Path of the installed launch file if real launch and a colcon install of `ct` are present."""
    spec = importlib.util.find_spec("launch")
    if spec is None or importlib.util.find_spec("launch_ros") is None:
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


@pytest.mark.parametrize("name", sorted(CASES))
def test_launch_file_starts_its_nodes_and_stops_on_ctrl_c(name, tmp_path, processes, ros) -> None:
    if installed_launch_file(name) is None:
        pytest.skip("needs ROS 2 `launch`/`launch_ros` and this workspace colcon-built and sourced (neither is "
                    "installable here; PyPI has no ros2 launch): the launch file is checked from its source")
    args, wanted = CASES[name]
    if name == "scan.launch.py":
        args = args + [f"output_dir:={tmp_path}"]
    proc = processes.start([sys.executable, "-c", LAUNCH_RUNNER, name, *args], name=name)

    def graph() -> set[str]:
        node = ros.node
        return ({n for n, _ in node.get_topic_names_and_types()} | {n for n, _ in node.get_service_names_and_types()})

    ros.wait_until(lambda: set(wanted) <= graph() or proc.poll() is not None, timeout=60,
                   what=f"{wanted} from {name}")
    assert proc.poll() is None, processes.output(proc)
    assert set(wanted) <= graph(), f"missing {set(wanted) - graph()}:\n{processes.output(proc)}"
    os.killpg(proc.pid, signal.SIGINT)  # Ctrl-C in a terminal reaches launch and every node
    deadline = time.monotonic() + 30
    while proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.1)
    out = processes.output(proc)
    assert proc.returncode == 0, out
    assert "escalating to 'SIGTERM'" not in out, out
