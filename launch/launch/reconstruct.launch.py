"""Start the reconstructor (reconstruct_node): the Reconstruct action from a scan bag to an annotated keyframe.

    ros2 launch ct reconstruct.launch.py output_dir:=~/ct_reconstructions
    ros2 launch ct reconstruct.launch.py rig_file:=$(ros2 pkg prefix ct)/share/ct/config/rig_sim.yaml
    ros2 action send_goal --feedback /reconstructor/reconstruct ct_interfaces/action/Reconstruct \
        "{scan_bag_path: /data/t1_initial_20261212T090000, cad_mesh_path: /data/box.ply}"

Parameters come from config/reconstruct.yaml (section `reconstructor`: depth culling, ICP limits,
colour method, patch sizes); the launch arguments below override single values. Without ROS 2
launch, `ros2 run ct_reconstruct reconstruct_node --ros-args --params-file .../reconstruct.yaml`
starts the same node, and `ct-reconstruct BAG MESH` does the same work offline.
"""
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import Node
from launch_ros.parameter_descriptions import ParameterValue
from launch_ros.substitutions import FindPackageShare


def generate_launch_description() -> LaunchDescription:
    """The reconstructor node with the bringup's parameter file and a few overrides."""
    arguments = [
        DeclareLaunchArgument("params_file",
                              default_value=PathJoinSubstitution([FindPackageShare("ct"), "config",
                                                                  "reconstruct.yaml"]),
                              description="parameter file with a `reconstructor` section"),
        DeclareLaunchArgument("output_dir", default_value="",
                              description="outputs folder when a goal names none; empty: beside the scan bag"),
        DeclareLaunchArgument("rig_file", default_value="",
                              description="rig yaml used as the registration prior (camera pose, object "
                                          "placement, turntable height); empty: none"),
        DeclareLaunchArgument("view_count", default_value="12",
                              description="views used when a goal asks for 0 (0: every usable view)"),
        DeclareLaunchArgument("color_method", default_value="projection",
                              description="projection | rigid | non_rigid (Open3D Color Map Optimization)"),
    ]
    reconstructor = Node(
        package="ct_reconstruct", executable="reconstruct_node", name="reconstructor", output="screen",
        parameters=[
            LaunchConfiguration("params_file"),
            {
                "output_dir": ParameterValue(LaunchConfiguration("output_dir"), value_type=str),
                "rig_file": ParameterValue(LaunchConfiguration("rig_file"), value_type=str),
                "view_count": ParameterValue(LaunchConfiguration("view_count"), value_type=int),
                "color.method": ParameterValue(LaunchConfiguration("color_method"), value_type=str),
            },
        ])
    return LaunchDescription(arguments + [reconstructor])
