"""The register node and the adapt node on the same LiDAR, in one namespace.

    ros2 launch integer_ros register_adapt.launch.py points:=/velodyne_points

The adapt node fine-tunes the weights on the incoming scans and announces each accepted
checkpoint on ``integer_ros/weights`` (relative: inside the namespace), where the
register node hot-swaps it.  Arguments: those of register.launch.py plus adapt_params_file
(the shipped config/adapt.yaml by default).
"""

import importlib.util
from pathlib import Path

from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import Node
from launch_ros.substitutions import FindPackageShare

from launch import LaunchDescription


def _register_launch():
    """register.launch.py beside this file (launch files are not importable modules)."""
    spec = importlib.util.spec_from_file_location(
        "integer_ros_register_launch", Path(__file__).with_name("register.launch.py"))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


REGISTER = _register_launch()
PACKAGE = REGISTER.PACKAGE


def adapt_node() -> Node:
    return Node(package=PACKAGE, executable="adapt", name="adapt",
                namespace=LaunchConfiguration("namespace"), output="screen",
                parameters=[LaunchConfiguration("adapt_params_file"),
                            {"use_sim_time": LaunchConfiguration("use_sim_time"),
                             "node.weights_topic": "integer_ros/weights"}],
                remappings=[("points", LaunchConfiguration("points"))])


def generate_launch_description() -> LaunchDescription:
    adapt_params = DeclareLaunchArgument(
        "adapt_params_file",
        default_value=PathJoinSubstitution([FindPackageShare(PACKAGE), "config", "adapt.yaml"]),
        description="parameters of the adapt node")
    return LaunchDescription(REGISTER.arguments() + [adapt_params, REGISTER.register_node(),
                                                     adapt_node(), REGISTER.rviz_node()])
