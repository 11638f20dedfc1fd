"""``integer-ros play BAG`` and the ``play`` console script: the bag player's command line
(:mod:`integer_ros.ros.player` plays)."""

from __future__ import annotations

import argparse
import sys

from integer_ros.errors import IntegerRosError
from integer_ros.ros.player import QOS_CHOICES, PlayOptions


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("bag", help="rosbag2 folder or .mcap file")
    p.add_argument("--rate", type=float, default=1.0, help="playback speed factor")
    p.add_argument("--clock", type=float, nargs="?", const=100.0, default=0.0, metavar="HZ",
                   help="publish rosgraph_msgs/Clock on /clock (default 100 Hz when given)")
    p.add_argument("--loop", action="store_true", help="start again at the end")
    p.add_argument("--topics", nargs="+", metavar="TOPIC", help="only these topics")
    p.add_argument("--start", type=float, default=0.0, help="seconds from the bag start")
    p.add_argument("--duration", type=float, default=None, help="seconds to play")
    p.add_argument("--qos", choices=QOS_CHOICES, default="recorded",
                   help="publisher QoS: the recorded offer (reliable when none), reliable "
                        "(depth 100) or sensor_data (best effort, depth 5)")
    p.add_argument("--wait-for-subscribers", type=int, default=0, metavar="N",
                   help="wait until N subscribers match on the points topic before playing")
    p.add_argument("--wait-topic", default=None, help="topic for --wait-for-subscribers "
                   "(default: the first PointCloud2 topic)")
    p.add_argument("--wait-timeout", type=float, default=30.0, metavar="S")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--ros-args", dest="ros_args", nargs=argparse.REMAINDER, default=[],
                   help="everything after it goes to rclpy (e.g. -r /points:=/velodyne)")


def options_from_args(args: argparse.Namespace) -> PlayOptions:
    return PlayOptions(rate=args.rate, clock_hz=args.clock or 0.0, loop=args.loop,
                       topics=args.topics, start=args.start, duration=args.duration,
                       qos=args.qos, wait_for_subscribers=args.wait_for_subscribers,
                       wait_topic=args.wait_topic, wait_timeout=args.wait_timeout,
                       progress=not args.quiet)


def run_play(args: argparse.Namespace) -> int:
    """The ``play`` verb: errors are IntegerRosError (the CLI prints one line, exit 2)."""
    from integer_ros.ros.player import play_bag

    options = options_from_args(args)
    n = play_bag(args.bag, options, args.ros_args)
    if options.progress:
        print(f"published {n} messages", file=sys.stderr)
    return 0


def add_verbs(sub) -> None:
    p = sub.add_parser("play", help="publish a bag's topics over DDS (ros2 bag play)",
                       description="Publish a rosbag2 folder or .mcap file with its recorded "
                                   "timing times --rate.")
    add_arguments(p)
    p.set_defaults(func=run_play)


def main(argv: list[str] | None = None) -> int:
    """Console script ``play``."""
    from integer_ros.ros import player

    parser = argparse.ArgumentParser(prog="play", description=player.__doc__.splitlines()[0])
    add_arguments(parser)
    args = parser.parse_args(argv)
    try:
        return run_play(args)
    except IntegerRosError as err:
        print(f"play: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
