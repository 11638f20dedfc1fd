"""The ``integer-ros train`` verb.

Arguments and the config are validated before torch is imported.  The same verb runs
under torchrun (``torchrun --nproc_per_node=N -m integer_ros train ...``): data-parallel
over N processes, see docs/DISTRIBUTED.md.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from integer_ros.cli.common import existing


def _run_arguments(p, verb: str, example_config: str, example_set: str) -> None:
    """The arguments ``train`` and ``distill`` share: config, overrides, data, results."""
    p.add_argument("--config", type=existing, help=f"training YAML, e.g. {example_config}")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help=f"override a config value, e.g. --set {example_set}")
    p.add_argument("--source", action="append", default=[], metavar="PATH",
                   help="add a KITTI sequence folder or bag (replaces frames.sources)")
    p.add_argument("--out", help=f"results folder (default: results/{verb}-<config name>)")
    p.add_argument("--resume", action="store_true", help="continue from OUT/last.pt")
    p.add_argument("--device", help="model.device override: cpu, cuda, cuda:N or auto")
    p.add_argument("--quiet", action="store_true", help="no progress output")


def add_verbs(sub) -> None:
    """Register ``train`` and ``distill`` on the ``integer-ros`` subparsers."""
    p = sub.add_parser(
        "train", help="train the student without pose labels (STI + teacher-student)",
        description="Stage 1 synthetic teacher initialisation, then teacher-student training "
                    "with FGCM (PBSA + FGC), ABCont and MDS on real pairs. Poses in the data "
                    "are used for the tIR metric only.")
    _run_arguments(p, "train", "config/train_kitti.yaml", "pbsa.enabled=false")
    p.set_defaults(func=run_train)

    d = sub.add_parser(
        "distill", help="teach a narrower student a trained one's descriptors (no poses)",
        description="Frozen teacher (distill.teacher) and a student of the config's model widths "
                    "run on the same voxels of scan pairs; the student learns the teacher's "
                    "descriptors and its matching (integer_ros/train/distill.py).")
    _run_arguments(d, "distill", "config/distill_narrow.yaml", "distill.steps=100")
    d.set_defaults(func=run_distill)


def train_config(args: argparse.Namespace):
    """The TrainConfig from --config, --set and the shortcut flags (no torch import)."""
    from integer_ros.train.config import load_train_config

    overrides = list(args.overrides)
    if args.source:
        overrides.append("frames.sources=[" + ", ".join(repr(str(s)) for s in args.source) + "]")
    if args.device:
        overrides.append(f"model.device={args.device}")
    if args.quiet:
        overrides.append("log.progress=false")
    return load_train_config(args.config, overrides)


def _out_dir(args: argparse.Namespace, verb: str) -> Path:
    """--out, else results/<verb>-<config name>."""
    if args.out:
        return Path(args.out)
    return Path("results") / f"{verb}-{Path(args.config).stem if args.config else 'default'}"


def run_train(args: argparse.Namespace) -> int:
    cfg = train_config(args)
    out = _out_dir(args, "train")
    from integer_ros.train import distributed
    from integer_ros.train.trainer import train

    result = train(cfg, out, resume=args.resume)
    if not distributed.is_main():  # DDP: under torchrun rank 0 reports
        return 0
    print(f"student: {result.student}")
    if result.teacher_sti:
        print(f"STI teacher: {result.teacher_sti}")
    print(f"log: {result.log}  curves: {result.curves}")
    return 0


def run_distill(args: argparse.Namespace) -> int:
    cfg = train_config(args)
    out = _out_dir(args, "distill")
    from integer_ros.train.distill import distill

    result = distill(cfg, out, resume=args.resume, progress=cfg.log.progress)
    print(f"student: {result.student} ({result.steps} steps)")
    print(f"log: {result.log}")
    return 0
