"""The register node, optionally with RViz.

    ros2 launch integer_ros register.launch.py points:=/velodyne_points \
        params_file:=my_register.yaml namespace:=front rviz:=true

Arguments: points (the input cloud topic), params_file (the node's parameters; the
shipped config/register.yaml by default), use_sim_time, rviz, namespace.  In a params file
for a namespaced node, key the section with the full name (``/front/register:``) or
``/**``.  For the shipped Fast DDS profile (2 MB clouds over shared memory) export
FASTRTPS_DEFAULT_PROFILES_FILE=$(ros2 pkg prefix integer_ros)/share/integer_ros/config/
fastdds_shm.xml before launching.
"""

from launch.actions import DeclareLaunchArgument
from launch.conditions import IfCondition
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import Node
from launch_ros.substitutions import FindPackageShare

from launch import LaunchDescription

PACKAGE = "integer_ros"


def arguments() -> list:
    share = FindPackageShare(PACKAGE)
    return [
        DeclareLaunchArgument("points", default_value="/points",
                              description="PointCloud2 topic of the LiDAR"),
        DeclareLaunchArgument("params_file",
                              default_value=PathJoinSubstitution([share, "config",
                                                                  "register.yaml"]),
                              description="parameters of the register node"),
        DeclareLaunchArgument("use_sim_time", default_value="false",
                              description="follow /clock (bag replay)"),
        DeclareLaunchArgument("rviz", default_value="false", description="start RViz"),
        DeclareLaunchArgument("namespace", default_value="",
                              description="namespace of the node (one per LiDAR)"),
    ]


def register_node() -> Node:
    return Node(package=PACKAGE, executable="register", name="register",
                namespace=LaunchConfiguration("namespace"), output="screen",
                parameters=[LaunchConfiguration("params_file"),
                            {"use_sim_time": LaunchConfiguration("use_sim_time")}],
                remappings=[("points", LaunchConfiguration("points"))])


def rviz_node() -> Node:
    config = PathJoinSubstitution([FindPackageShare(PACKAGE), "rviz", "integer_ros.rviz"])
    return Node(package="rviz2", executable="rviz2", arguments=["-d", config],
                parameters=[{"use_sim_time": LaunchConfiguration("use_sim_time")}],
                condition=IfCondition(LaunchConfiguration("rviz")), output="log")


def generate_launch_description() -> LaunchDescription:
    return LaunchDescription(arguments() + [register_node(), rviz_node()])
