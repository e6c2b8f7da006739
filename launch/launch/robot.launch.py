"""Start the interpolator and a simulated robot hand that follows its contact series (ct_robot).

    ros2 launch ct robot.launch.py hand:=shadow
    ros2 service call /interpolator/interpolate ct_interfaces/srv/Interpolate \
        "{mesh_path: /data/box.ply, keyframe_paths: [/data/kf0.ply, /data/kf1.ply], frame_rate: 10.0}"
    ros2 topic echo /tracking_error

The interpolator takes its parameters from config/interpolate.yaml (section `interpolator`);
hand_controller_node follows /contact_frames with the model-based tracker (controller:=tracker)
or a PPO policy (controller:=policy policy_path:=...). `ct-robot` does the same without ROS 2 launch.
"""
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import Node
from launch_ros.parameter_descriptions import ParameterValue
from launch_ros.substitutions import FindPackageShare

from launch import LaunchDescription


def generate_launch_description() -> LaunchDescription:
    """The interpolator and hand_controller_node."""
    arguments = [
        DeclareLaunchArgument(
            "params_file",
            default_value=PathJoinSubstitution([FindPackageShare("ct"), "config", "interpolate.yaml"]),
            description="parameter file with an `interpolator` section"),
        DeclareLaunchArgument("loop", default_value="false",
                              description="true: stream the series on contact_frames over and over"),
        DeclareLaunchArgument("hand", default_value="shadow",
                              description="foam, shadow, or the path of a hand mapping file"),
        DeclareLaunchArgument("controller", default_value="tracker", description="tracker or policy"),
        DeclareLaunchArgument("policy_path", default_value="", description="PPO checkpoint for controller:=policy"),
        DeclareLaunchArgument("mesh_path", default_value="",
                              description="object mesh file; empty: the mesh URI each series records"),
    ]
    interpolator = Node(
        package="ct_interpolate", executable="interpolation_node", name="interpolator", output="screen",
        parameters=[LaunchConfiguration("params_file"),
                    {"loop": ParameterValue(LaunchConfiguration("loop"), value_type=bool)}])
    controller = Node(
        package="ct_robot", executable="hand_controller_node", name="hand_controller", output="screen",
        parameters=[{
            "hand": ParameterValue(LaunchConfiguration("hand"), value_type=str),
            "controller": ParameterValue(LaunchConfiguration("controller"), value_type=str),
            "policy_path": ParameterValue(LaunchConfiguration("policy_path"), value_type=str),
            "mesh_path": ParameterValue(LaunchConfiguration("mesh_path"), value_type=str),
        }])
    return LaunchDescription(arguments + [interpolator, controller])
