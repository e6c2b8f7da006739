"""Start the scan rig: turntable_node, a camera driver and scan_node from one parameter file.

    ros2 launch ct scan.launch.py sim:=true
    ros2 launch ct scan.launch.py port:=/dev/ttyUSB0 camera_serial:=123456789012 output_dir:=~/ct_scans
    ros2 launch ct scan.launch.py sim:=true camera_backend:=playback playback_file:=/data/t1.db3
    ros2 launch ct scan.launch.py camera_driver:=realsense2_camera   # realsense-ros's own node
    ros2 action send_goal --feedback /scanner/scan ct_interfaces/action/Scan "{trial_id: t1, keyframe_name: initial}"

Every value comes from params_file (the packaged config/scan.yaml or a copy); an argument overrides
its parameter only when given (`--show-args` lists them). camera_driver picks what publishes the
camera topics: `ct` (camera_node, any backend), `realsense2_camera` (realsense-ros's
realsense2_camera_node, given the parameters the scan needs; docs/camera.md) or `none` (a driver
started elsewhere). The nodes and overrides are ct.launch_args.scan_nodes; without ROS 2 launch,
`ct-scan-rig` (ct.run.scan_rig) starts the same nodes from it.
"""
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration

from ct import launch_args
from ct.launch_description import given_only_overrides
from launch import LaunchDescription


def generate_launch_description() -> LaunchDescription:
    """Turntable, camera and scanner nodes; arguments override the params_file only when given."""
    return given_only_overrides(
        "scan.yaml", "parameter file with turntable, camera and scanner sections", launch_args.SCAN_ARGUMENTS,
        lambda context, params_file, given: launch_args.scan_nodes(
            params_file, given, LaunchConfiguration("camera_driver").perform(context)),
        [DeclareLaunchArgument("camera_driver", default_value="ct", choices=list(launch_args.CAMERA_DRIVERS),
                               description="ct: camera_node (backends realsense, playback, sim); realsense2_camera: "
                                           "realsense-ros's realsense2_camera_node (live camera); none: the camera "
                                           "topics come from a driver started elsewhere")])
