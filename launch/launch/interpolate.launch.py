"""Start the interpolator (interpolation_node): Interpolate/GetContactFrame services and the ContactFrame stream.

    ros2 launch ct interpolate.launch.py series_bag_dir:=~/ct_series loop:=true
    ros2 service call /interpolator/interpolate ct_interfaces/srv/Interpolate \
        "{mesh_path: /data/box.ply, keyframe_paths: [/data/kf0.ply, /data/kf1.ply], frame_rate: 10.0}"
    ros2 topic echo /contact_frames --no-arr

Parameters come from config/interpolate.yaml (section `interpolator`); the launch arguments
below override single values. A startup series (mesh_path, keyframe_paths, keyframe_times) can be
set in a copy of the parameter file passed as params_file:=...
Replay a recorded series bag with `ros2 run ct_interpolate ct-replay BAG [--loop] [--rate X]`.
"""
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import Node
from launch_ros.parameter_descriptions import ParameterValue
from launch_ros.substitutions import FindPackageShare


def generate_launch_description() -> LaunchDescription:
    """The interpolator node with the bringup's parameter file and a few overrides."""
    arguments = [
        DeclareLaunchArgument(
            "params_file",
            default_value=PathJoinSubstitution([FindPackageShare("ct"), "config", "interpolate.yaml"]),
            description="parameter file with an `interpolator` section"),
        DeclareLaunchArgument("frame_id", default_value="object",
                              description="TF frame of the object (header.frame_id of frames and markers)"),
        DeclareLaunchArgument("series_bag_dir", default_value="",
                              description="folder where each prepared series is recorded as an MCAP bag; empty: off"),
        DeclareLaunchArgument("loop", default_value="false",
                              description="true: stream the series on contact_frames over and over"),
        DeclareLaunchArgument("autostart", default_value="true",
                              description="stream a series as soon as Interpolate prepared it"),
        DeclareLaunchArgument("publish_rate_scale", default_value="1.0",
                              description="stream speed: 1.0 = real time, 2.0 = twice as fast"),
    ]
    interpolator = Node(
        package="ct_interpolate", executable="interpolation_node", name="interpolator", output="screen",
        parameters=[
            LaunchConfiguration("params_file"),
            {
                "frame_id": ParameterValue(LaunchConfiguration("frame_id"), value_type=str),
                "series_bag_dir": ParameterValue(LaunchConfiguration("series_bag_dir"), value_type=str),
                "loop": ParameterValue(LaunchConfiguration("loop"), value_type=bool),
                "autostart": ParameterValue(LaunchConfiguration("autostart"), value_type=bool),
                "publish_rate_scale": ParameterValue(LaunchConfiguration("publish_rate_scale"), value_type=float),
            },
        ])
    return LaunchDescription(arguments + [interpolator])
