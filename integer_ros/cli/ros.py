"""The ROS nodes as verbs of ``integer-ros``: ``register`` and ``adapt``.

Nothing ROS is imported before a verb runs, so ``integer-ros --help`` stays fast.
"""

from __future__ import annotations

import argparse


def _cmd_register(args: argparse.Namespace) -> int:
    from integer_ros.ros.register_node import main

    return main(["register", "--ros-args", *args.ros_args] if args.ros_args else ["register"])


def _cmd_adapt(args: argparse.Namespace) -> int:
    from integer_ros.ros.adapt_node import main

    return main(["adapt", "--ros-args", *args.ros_args] if args.ros_args else ["adapt"])


def add_verbs(sub) -> None:
    p = sub.add_parser(
        "register", help="run the register node (ROS 2)",
        description="Start the register node; the same as `ros2 run integer_ros register`. "
                    "Parameters: --ros-args --params-file config/register.yaml, -p KEY:=VALUE; "
                    "topics, services and QoS: docs/ROS_INTERFACE.md.")
    p.add_argument("--ros-args", dest="ros_args", nargs=argparse.REMAINDER, default=[],
                   help="everything after it goes to rclpy (--params-file, -p, -r)")
    p.set_defaults(func=_cmd_register)

    p = sub.add_parser(
        "adapt", help="run the adapt node: online unsupervised adaptation (ROS 2)",
        description="Start the adapt node; the same as the `adapt` console script. It "
                    "trains on the scans of `points` and announces guarded checkpoints to the "
                    "register node. Parameters: --ros-args --params-file config/adapt.yaml; "
                    "docs/ROS_INTERFACE.md.")
    p.add_argument("--ros-args", dest="ros_args", nargs=argparse.REMAINDER, default=[],
                   help="everything after it goes to rclpy (--params-file, -p, -r)")
    p.set_defaults(func=_cmd_adapt)
