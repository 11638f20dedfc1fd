"""`integer-ros demo`: the README's first command on a bundled default.

1. offline evaluation of the sample bag by the paper's protocol (distance bins);
2. live replay of the same bag through a real register node over DDS (loopback), with the
   node's defaults (RegisterNodeConfig: the coarse50 student, 1200 samples, 40 m, pipelined),
   which prints the per-pair table of consecutive scans and the live latency.
Both use bundled weights (the CLI's shipped ones offline; the FPFH fallback when none are
installed) and write timestamped results folders with plots.
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

DEFAULT_BAG = Path(__file__).resolve().parents[2] / "bags" / "sample_hdl64"


def add_verbs(sub) -> None:
    p = sub.add_parser("demo", help="evaluate the bundled sample bag offline and live",
                       description="The README's main command: the paper's table on the "
                                   "bundled sample bag, then a live replay through the "
                                   "register node with its latency.")
    p.add_argument("--bag", type=Path, default=DEFAULT_BAG, help="bag with /points and /gt/pose")
    p.add_argument("--out", default="results", help="results root")
    p.add_argument("--max-pairs-per-bin", type=int, default=10,
                   help="offline pairs per distance bin (0 = all)")
    p.add_argument("--no-live", action="store_true", help="skip the live replay")
    p.set_defaults(func=run_demo)


def run_demo(args: argparse.Namespace) -> int:
    from integer_ros.cli import evaluate
    from integer_ros.cli.common import registrator_config
    from integer_ros.errors import BagError
    from integer_ros.evaluation.replay import EvaluateOptions

    if not Path(args.bag).exists():
        raise BagError(f"{args.bag}: sample bag not found (make sample-bag regenerates it)")
    offline = EvaluateOptions(bags=(Path(args.bag),), out=Path(args.out),
                              max_pairs_per_bin=args.max_pairs_per_bin)
    cfg = registrator_config(None, [])
    print(f"== offline evaluation of {args.bag} (paper protocol, distance bins)")
    rc = evaluate.run(offline, cfg)
    if rc or args.no_live:
        return rc
    print("\n== live replay through the register node with its defaults (consecutive scans, "
          "DDS on loopback)")
    from integer_ros.config import RegisterNodeConfig

    return evaluate.run(dataclasses.replace(offline, max_pairs_per_bin=0), RegisterNodeConfig(),
                        live=True)
