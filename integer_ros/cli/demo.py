"""`integer-ros demo`: the README's first command on a bundled default.

1. offline evaluation of the sample bag by the paper's protocol (distance bins);
2. live replay of the same bag through a real register node over DDS (loopback), which
   prints the per-pair table of consecutive scans and the live latency.
Both use the bundled weights (or the FPFH fallback when none are installed) and write
timestamped results folders with plots.
"""

from __future__ import annotations

import argparse
from pathlib import Path

DEFAULT_BAG = Path(__file__).resolve().parents[2] / "bags" / "sample_hdl64"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--bag", type=Path, default=DEFAULT_BAG, help="bag with /points and /gt/pose")
    p.add_argument("--out", default="results", help="results root")
    p.add_argument("--max-pairs-per-bin", type=int, default=10,
                   help="offline pairs per distance bin (0 = all)")
    p.add_argument("--no-live", action="store_true", help="skip the live replay")


def run_demo(args: argparse.Namespace, make_config) -> int:
    from integer_ros.errors import BagError
    from integer_ros.cli.evaluate import run_evaluate

    if not Path(args.bag).exists():
        raise BagError(f"{args.bag}: sample bag not found (make sample-bag regenerates it)")
    common = dict(bag=Path(args.bag), out=args.out, pair_stride=1, bins="5,10,20,30,40,50",
                  points_topic="/points", pose_topic="/gt/pose", quiet=False, config=None,
                  overrides=[], method=None, weights=None, device=None)
    offline = argparse.Namespace(**common, live=False, max_pairs_per_bin=args.max_pairs_per_bin)
    cfg = make_config(offline)
    print(f"== offline evaluation of {args.bag} (paper protocol, distance bins)")
    rc = run_evaluate(offline, cfg)
    if rc or args.no_live:
        return rc
    print("\n== live replay through the register node (consecutive scans, DDS on loopback)")
    live = argparse.Namespace(**common, live=True, max_pairs_per_bin=0)
    return run_evaluate(live, cfg)
