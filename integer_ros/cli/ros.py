"""ROS verbs of ``integer-ros``: ``register``, ``adapt`` and ``play``.

``integer_ros.cli.main`` adds them when this module imports; nothing ROS is imported before a
verb runs, so ``integer-ros --help`` stays fast.
"""

from __future__ import annotations

import argparse


def _cmd_register(args: argparse.Namespace) -> int:
    from integer_ros.ros.register_node import main

    return main(["register", "--ros-args", *args.ros_args] if args.ros_args else ["register"])


def _cmd_adapt(args: argparse.Namespace) -> int:
    from integer_ros.ros.adapt_node import main

    return main(["adapt", "--ros-args", *args.ros_args] if args.ros_args else ["adapt"])


def _cmd_play(args: argparse.Namespace) -> int:
    from integer_ros.ros.player import run_play

    return run_play(args)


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

    from integer_ros.ros.player import add_arguments

    p = sub.add_parser("play", help="publish a bag's topics over DDS (ros2 bag play)",
                       description="Publish a rosbag2 folder or .mcap file with its recorded "
                                   "timing times --rate.")
    add_arguments(p)
    p.set_defaults(func=_cmd_play)

    from integer_ros.ros.tools.adapt_experiment import add_verbs as add_experiment

    add_experiment(sub)
