"""Start the scan rig: turntable_node, camera_node and scan_node from one parameter file.

    ros2 launch ct scan.launch.py sim:=true
    ros2 launch ct scan.launch.py port:=/dev/ttyUSB0 camera_serial:=123456789012 output_dir:=~/ct_scans
    ros2 action send_goal --feedback /scanner/scan ct_interfaces/action/Scan "{trial_id: t1, keyframe_name: initial}"

Without ROS 2 launch, `ct-scan-rig` (ct.run.scan_rig) starts the same three executables with the
same parameter file and overrides.
"""
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.conditions import IfCondition, UnlessCondition
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import Node
from launch_ros.parameter_descriptions import ParameterValue
from launch_ros.substitutions import FindPackageShare


def _text(name: str) -> ParameterValue:
    """A launch argument as a string parameter (a numeric serial number or an empty value stays a string)."""
    return ParameterValue(LaunchConfiguration(name), value_type=str)


def generate_launch_description() -> LaunchDescription:
    """Turntable, camera and scanner nodes; `sim:=true` swaps hardware for the simulated rig."""
    sim = LaunchConfiguration("sim")
    params_file = LaunchConfiguration("params_file")
    arguments = [
        DeclareLaunchArgument("sim", default_value="false",
                              description="true: XM430 emulator turntable and simulated camera (no hardware)"),
        DeclareLaunchArgument("port", default_value="/dev/ttyUSB0",
                              description="serial port of the turntable's U2D2 / USB2Dynamixel (hardware only)"),
        DeclareLaunchArgument("camera_serial", default_value="",
                              description="RealSense serial number; empty: the only connected camera"),
        DeclareLaunchArgument("output_dir", default_value="~/ct_scans",
                              description="folder the scan bags are written into"),
        DeclareLaunchArgument("params_file",
                              default_value=PathJoinSubstitution([FindPackageShare("ct"), "config", "scan.yaml"]),
                              description="parameter file with turntable, camera and scanner sections"),
    ]
    turntable = Node(
        package="ct_capture", executable="turntable_node", name="turntable", output="screen",
        parameters=[params_file, {"sim": ParameterValue(sim, value_type=bool), "port": _text("port")}])
    camera_sim = Node(
        package="ct_capture", executable="camera_node", name="camera", output="screen",
        parameters=[params_file, {"backend": "sim"}], condition=IfCondition(sim))
    camera_hw = Node(
        package="ct_capture", executable="camera_node", name="camera", output="screen",
        parameters=[params_file, {"backend": "realsense", "serial_number": _text("camera_serial")}],
        condition=UnlessCondition(sim))
    scanner = Node(
        package="ct_capture", executable="scan_node", name="scanner", output="screen",
        parameters=[params_file, {"output_dir": _text("output_dir")}])
    return LaunchDescription(arguments + [turntable, camera_sim, camera_hw, scanner])
