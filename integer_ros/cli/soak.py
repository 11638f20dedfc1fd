"""``integer-ros soak``: the command line of :mod:`integer_ros.ros.tools.soak`."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from integer_ros.errors import IntegerRosError
from integer_ros.ros.tools.soak import SAMPLE_BAG, SoakOptions  # no rclpy before a run


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("bag", nargs="?", default=None,
                   help=f"rosbag2 folder or .mcap with PointCloud2 scans (default {SAMPLE_BAG})")
    p.add_argument("--node", choices=("register", "adapt"), default="register")
    p.add_argument("--scans", type=int, default=2000, help="scans to publish (bag looped)")
    p.add_argument("--voxel", type=float, default=0.0,
                   help="thin each scan to one point per voxel of this size (m); 0 keeps all")
    p.add_argument("--max-points", type=int, default=0, help="then keep at most this many")
    p.add_argument("--rate", type=float, default=0.0,
                   help="scans per second; 0 = lock-step (register only; adapt default 10)")
    p.add_argument("--sample-every", type=int, default=0, metavar="K",
                   help="sample the node every K scans (default scans/100)")
    p.add_argument("--warmup", type=float, default=0.1, help="share of the scans not judged")
    p.add_argument("--max-growth", type=float, default=5.0, help="RSS growth limit in %%")
    p.add_argument("--answer-timeout", type=float, default=60.0, metavar="S")
    p.add_argument("--points-topic", default="/points")
    p.add_argument("--config", help="the node's YAML (config/register.yaml or adapt.yaml form)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a node parameter, e.g. --set matching.num_samples=1000")
    p.add_argument("--out", default="results", help="results root (a timestamped folder)")
    p.add_argument("--json", help="also write the report here")
    p.add_argument("--quiet", action="store_true", help="no line per sample while running")


def options_from_args(args: argparse.Namespace) -> SoakOptions:
    """The checked SoakOptions of the arguments: guard clauses before anything heavy."""
    rate = 10.0 if args.node == "adapt" and args.rate == 0 else args.rate
    bad = [msg for cond, msg in (
        (args.scans < 1, "--scans must be >= 1"), (args.voxel < 0, "--voxel must be >= 0"),
        (args.max_points < 0, "--max-points must be >= 0"), (rate < 0, "--rate must be >= 0"),
        (args.sample_every < 0, "--sample-every must be >= 0"),
        (not 0 <= args.warmup < 1, "--warmup must be in [0, 1)"),
        (args.answer_timeout <= 0, "--answer-timeout must be > 0")) if cond]
    bag = Path(args.bag) if args.bag else SAMPLE_BAG
    bad += [f"{bag}: no such bag"] if not bag.exists() else []
    bad += [f"--config {args.config}: no such file"] if args.config and not Path(
        args.config).is_file() else []
    if bad:
        raise IntegerRosError("; ".join(bad))
    return SoakOptions(
        bag=bag, node=args.node, scans=args.scans, voxel=args.voxel, max_points=args.max_points,
        rate=rate, sample_every=args.sample_every or max(1, args.scans // 100),
        warmup=args.warmup, max_growth=args.max_growth, answer_timeout=args.answer_timeout,
        points_topic=args.points_topic, config=Path(args.config) if args.config else None,
        overrides=tuple(args.overrides))


def run(args: argparse.Namespace) -> int:
    """The ``soak`` verb: prints the table, the summary, PASS/FAIL (exit 0 / 1)."""
    opts = options_from_args(args)
    from integer_ros.ros.tools.soak import run_soak

    result = run_soak(opts, Path(args.out), None if args.quiet else _stderr)
    print(result.text)
    if args.json:
        Path(args.json).write_text(json.dumps(result.report, indent=2, default=float))
    print(f"results: {result.out}")
    return 0 if result.report["passed"] else 1


def _stderr(line: str) -> None:
    print(line, file=sys.stderr, flush=True)


def add_verbs(sub) -> None:
    p = sub.add_parser("soak", help="thousands of scans through a node: RSS, threads, fds",
                       description="Publish N scans (a bag, looped) into the register or adapt "
                                   "node and judge its resident memory, threads and open fds "
                                   "after a warm-up (PASS: RSS growth < --max-growth percent, no "
                                   "thread or fd growth).")
    add_arguments(p)
    p.set_defaults(func=run)
