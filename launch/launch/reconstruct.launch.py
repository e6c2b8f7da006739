"""Start the reconstructor (reconstruct_node): the Reconstruct action from a scan bag to an annotated keyframe.

    ros2 launch ct reconstruct.launch.py output_dir:=~/ct_reconstructions
    ros2 launch ct reconstruct.launch.py rig_file:=$(ros2 pkg prefix ct)/share/ct/config/rig_sim.yaml
    ros2 action send_goal --feedback /reconstructor/reconstruct ct_interfaces/action/Reconstruct \
        "{scan_bag_path: /data/t1_initial_20261212T090000, cad_mesh_path: /data/box.ply}"

Parameters come from params_file (config/reconstruct.yaml or a copy; section `reconstructor`: depth
culling, ICP limits, colour method, patch sizes); an argument overrides its parameter only when
given. Without ROS 2 launch,
`ros2 run ct_reconstruct reconstruct_node --ros-args --params-file .../reconstruct.yaml` starts the same node,
and `ct-reconstruct BAG MESH` does the same work offline.
"""
from ct import launch_args
from ct.launch_description import given_only_overrides
from launch import LaunchDescription


def generate_launch_description() -> LaunchDescription:
    """The reconstructor node with params_file; arguments override it only when given."""
    return given_only_overrides("reconstruct.yaml", "parameter file with a `reconstructor` section",
                                launch_args.RECONSTRUCT_ARGUMENTS,
                                lambda context, params_file, given: launch_args.reconstruct_nodes(params_file, given))
