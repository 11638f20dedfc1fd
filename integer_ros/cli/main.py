"""`integer-ros` command line.

Every verb lives in a module with ``add_verbs(sub)`` (:data:`VERB_MODULES`, in the order
of ``--help``). Each verb validates its arguments before importing heavy modules (torch,
open3d, rclpy), so ``--help`` and user mistakes answer fast. User mistakes (an
:class:`~integer_ros.errors.IntegerRosError`) print one line and exit 2; no traceback.
Ctrl-C exits 130, also when it lands inside a heavy import (:mod:`.interrupt`).
"""

from __future__ import annotations

import argparse
import sys
from typing import Sequence

from integer_ros.cli import (
    ablate,
    adapt_experiment,
    align,
    bench,
    convert,
    demo,
    evaluate,
    interrupt,
    play,
    ros,
    sim,
    soak,
    train,
)
from integer_ros.errors import IntegerRosError

VERB_MODULES = (demo, align, convert, evaluate, sim, ros, play, adapt_experiment, soak, train,
                ablate, bench)


def _fail(msg: str) -> int:
    print(f"integer-ros: error: {msg}", file=sys.stderr)
    return 2


def build_parser() -> argparse.ArgumentParser:
    from integer_ros import __version__

    parser = argparse.ArgumentParser(
        prog="integer-ros",
        description="Unsupervised learned LiDAR registration (INTEGER) for ROS 2.")
    parser.add_argument("--version", action="version", version=f"integer-ros {__version__}")
    sub = parser.add_subparsers(dest="verb", metavar="VERB")
    for module in VERB_MODULES:
        module.add_verbs(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        with interrupt.deferred_sigint():
            return int(args.func(args) or 0)
    except IntegerRosError as err:
        return _fail(str(err))
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
