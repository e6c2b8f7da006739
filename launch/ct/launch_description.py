"""The launch-file side of ct.launch_args: declare the override arguments, note which the user gave, start the nodes.

Needs ROS 2 `launch` / `launch_ros` (imported here, not by the rest of the `ct` package). Launch
fills every declared argument with its default before anything reads it, so "given by the user"
is only visible before the declarations run: the description's first action records which
override arguments are already set (from the command line or an including launch file), and the
nodes are made afterwards, in an OpaqueFunction, from that record.
"""
from __future__ import annotations

import os
from collections.abc import Callable, Iterable, Sequence

from launch.actions import DeclareLaunchArgument, OpaqueFunction, SetEnvironmentVariable
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import Node
from launch_ros.substitutions import FindPackageShare

from ct import launch_args
from ct.launch_args import Argument, NodeSpec
from launch import LaunchContext, LaunchDescription, LaunchDescriptionEntity

# specs(context, params_file, given) -> the nodes to start; `given` maps argument name -> text.
MakeSpecs = Callable[[LaunchContext, str, dict], list[NodeSpec]]
INSTALL_HINTS = {launch_args.REALSENSE_PACKAGE: "apt install ros-${ROS_DISTRO}-realsense2-camera"}


def given_only_overrides(config_name: str, params_description: str, arguments: Sequence[Argument],
                         specs: MakeSpecs, extra_arguments: Iterable[DeclareLaunchArgument] = ()) -> LaunchDescription:
    """A launch description whose `arguments` override the params_file only when given."""
    seen: dict[str, str] = {}

    def note_given(context: LaunchContext) -> list[LaunchDescriptionEntity]:
        seen.clear()
        seen.update(launch_args.given(arguments, context.launch_configurations))
        return []

    def nodes(context: LaunchContext) -> list[LaunchDescriptionEntity]:
        params_file = os.path.expanduser(LaunchConfiguration("params_file").perform(context))
        if not os.path.isfile(params_file):
            raise RuntimeError(f"launch argument params_file:={params_file!r}: no such file")
        security: list[LaunchDescriptionEntity] = []
        keystore = LaunchConfiguration("keystore").perform(context)
        if keystore:  # SROS2 enforced: every node runs in its enclave of this keystore (docs/security.md)
            from ct.keystore import security_environment

            environment = security_environment(os.path.expanduser(keystore))
            security = [SetEnvironmentVariable(k, v) for k, v in environment.items()]
        return security + [_node(spec) for spec in specs(context, params_file, dict(seen))]

    declared = [
        DeclareLaunchArgument(
            "params_file", default_value=PathJoinSubstitution([FindPackageShare("ct"), "config", config_name]),
            description=params_description),
        DeclareLaunchArgument("keystore", default_value="", description="SROS2 keystore (ct-keystore create DIR): "
                              "run every node enforced in its enclave; empty: no DDS security"),
        *extra_arguments,
        # Choices are checked by launch_args.parse: launch would check the empty default against them too.
        *(DeclareLaunchArgument(a.name, default_value="", description=launch_args.description(a))
          for a in arguments),
    ]
    return LaunchDescription([OpaqueFunction(function=note_given), *declared, OpaqueFunction(function=nodes)])


def _node(spec: NodeSpec) -> Node:
    """The launch_ros Node of a spec; a missing package is named with how to install it."""
    from ament_index_python.packages import PackageNotFoundError, get_package_prefix

    try:
        get_package_prefix(spec.package)
    except PackageNotFoundError:
        hint = INSTALL_HINTS.get(spec.package, "build and source the workspace that holds it")
        raise RuntimeError(f"package {spec.package!r} (executable {spec.executable}) is not installed: {hint}") \
            from None
    from ct.keystore import NODE_ENCLAVES

    enclave = NODE_ENCLAVES.get(spec.name)  # the vendor camera driver has none of ours
    return Node(package=spec.package, executable=spec.executable, name=spec.name, namespace=spec.namespace or None,
                parameters=list(spec.parameters), output="screen",
                ros_arguments=["--enclave", enclave] if enclave else None)
