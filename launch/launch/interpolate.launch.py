"""Start the interpolator (interpolation_node): Interpolate/GetContactFrame services and the ContactFrame stream.

    ros2 launch ct interpolate.launch.py series_bag_dir:=~/ct_series loop:=true
    ros2 service call /interpolator/interpolate ct_interfaces/srv/Interpolate \
        "{mesh_path: /data/box.ply, keyframe_paths: [/data/kf0.ply, /data/kf1.ply], frame_rate: 10.0}"
    ros2 topic echo /contact_frames --no-arr

Parameters come from params_file (config/interpolate.yaml or a copy; section `interpolator`); an
argument overrides its parameter only when given (`--show-args` lists them). A startup series
(mesh_path, keyframe_paths, keyframe_times) can be set in a copy of the parameter file passed as
params_file:=...
Replay a recorded series bag with `ros2 run ct_interpolate ct-replay BAG [--loop] [--rate X]`.
"""
from ct import launch_args
from ct.launch_description import given_only_overrides
from launch import LaunchDescription


def generate_launch_description() -> LaunchDescription:
    """The interpolator node with params_file; arguments override it only when given."""
    return given_only_overrides("interpolate.yaml", "parameter file with an `interpolator` section",
                                launch_args.INTERPOLATE_ARGUMENTS,
                                lambda context, params_file, given: launch_args.interpolate_nodes(params_file, given))
