"""`integer-ros evaluate BAG`: deterministic offline replay of a bag with ground truth;
``--live`` scores the same protocol through a running register node."""

from __future__ import annotations

import argparse
from pathlib import Path

from integer_ros.cli.common import add_config_args, config_from_args, existing


def add_verbs(sub) -> None:
    p = sub.add_parser("evaluate", help="replay a bag with ground truth; the paper's table",
                       description="Build EYOC test pairs by distance bins from the bag's "
                                   "ground truth, register them and print RR per bin, mRR, "
                                   "RRE and RTE.")
    p.add_argument("bag", type=existing, nargs="+",
                   help="rosbag2 folder(s) or .mcap with /points and /gt/pose; the pairs of "
                        "several bags are pooled (e.g. the test split 08 09 10)")
    p.add_argument("--out", default="results", help="results root (a timestamped folder)")
    p.add_argument("--pair-stride", type=int, default=1, help="source frames step per bin")
    p.add_argument("--bins", default="5,10,20,30,40,50", help="distance bin edges in metres")
    p.add_argument("--max-pairs-per-bin", type=int, default=0, help="0 = all")
    p.add_argument("--points-topic", default="/points")
    p.add_argument("--pose-topic", default="/gt/pose")
    p.add_argument("--compare", metavar="M1,M2", default="",
                   help="score several methods on the same pairs, e.g. learned,fpfh,fpfh-ransac;"
                        " learned@PATH adds a row for the weights in PATH (or a bundled name), at the"
                        " voxel size their checkpoint records; learned+yaw (or"
                        " learned+yaw@PATH) a row with yaw priors (registration.yaw_priors_deg,"
                        " 60..300 deg when unset)")
    p.add_argument("--live", action="store_true",
                   help="score through a running register node fed by the player")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    add_config_args(p)
    p.set_defaults(func=_cmd_evaluate)


def _cmd_evaluate(args: argparse.Namespace) -> int:
    from integer_ros.evaluation.metrics import parse_edges
    from integer_ros.evaluation.replay import EvaluateOptions

    cfg = config_from_args(args)
    edges = parse_edges(args.bins)
    opts = EvaluateOptions(bags=tuple(Path(b) for b in args.bag), out=Path(args.out),
                           edges=edges, pair_stride=args.pair_stride,
                           max_pairs_per_bin=args.max_pairs_per_bin,
                           points_topic=args.points_topic, pose_topic=args.pose_topic,
                           compare=args.compare, progress=not args.quiet)
    return run(opts, cfg, live=args.live)


def run(opts, cfg, live: bool = False) -> int:
    """Evaluate with ``opts`` (an EvaluateOptions) offline or live; print the table."""
    if live:
        return _print_live(opts, cfg)
    from integer_ros.evaluation.metrics import format_table
    from integer_ros.evaluation.replay import evaluate_offline

    result = evaluate_offline(opts, cfg)
    print(format_table(result.rows))
    print(f"results: {result.out}")
    return 0


def _print_live(opts, cfg) -> int:
    from integer_ros.evaluation.metrics import format_table
    from integer_ros.ros.tools.live_eval import format_latency, live_evaluate

    res = live_evaluate(opts, cfg)
    print(format_table([(res.name, res.summary)]))
    print(format_latency(res.latency))
    if res.unanswered or res.timeouts:
        print(f"{res.unanswered} of {res.sent} scans got no answer ({res.timeouts} timeouts); "
              "see register_node.log")
    print(f"results: {res.out}")
    return 0 if res.node_exit_code == 0 else 1
