"""``integer-ros ablate``: the command line of :mod:`integer_ros.train.ablation`."""

from __future__ import annotations

import argparse
from pathlib import Path

from integer_ros.train import ablation  # no torch: the runs are child processes


def add_verbs(sub) -> None:
    """Register ``ablate`` on the ``integer-ros`` subparsers."""
    p = sub.add_parser("ablate", help="Table 3: train and score each component switched off",
                       description=ablation.__doc__.split("\n\n")[0])
    p.add_argument("--config", type=Path, required=True, help="training YAML")
    p.add_argument("--teacher", type=Path, required=True, help="shared STI teacher checkpoint")
    p.add_argument("--steps", type=int, default=100, help="stage-2 steps per variant")
    p.add_argument("--variants", default=",".join(ablation.VARIANTS))
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--jobs", type=int, default=2, help="runs at a time (one thread each)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="training override for every variant")
    p.add_argument("--eval", type=Path, nargs="*", default=[], help="bags with ground truth")
    p.add_argument("--eval-set", action="append", default=[], metavar="KEY=VALUE",
                   help="registrator override for the evaluation")
    p.add_argument("--max-pairs-per-bin", type=int, default=10)
    p.add_argument("--tir-fraction", type=float, default=0.2,
                   help="the 'first epoch' of tIR, as a fraction of stage 2")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    opts = ablation.AblationOptions(
        config=args.config, teacher=args.teacher, out=Path(args.out), steps=args.steps,
        variants=tuple(n.strip() for n in args.variants.split(",") if n.strip()),
        jobs=args.jobs, overrides=tuple(args.overrides), eval_bags=tuple(args.eval),
        eval_overrides=tuple(args.eval_set), max_pairs_per_bin=args.max_pairs_per_bin,
        tir_fraction=args.tir_fraction)
    table = ablation.run_ablation(opts, report=lambda line: print(line, flush=True))
    if table is None:
        print("ablate: trained; no --eval bags, no table")
        return 0
    print(table)
    print(f"table: {opts.out / 'table3.txt'}")
    return 0
