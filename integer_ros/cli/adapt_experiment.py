"""``integer-ros adapt-experiment``: the command line of ros/tools/adapt_experiment.py."""

from __future__ import annotations

import argparse
from pathlib import Path


def _nice(text: str) -> str:
    if text == "idle" or (text.isdigit() and int(text) <= 19):
        return text
    raise argparse.ArgumentTypeError(f"{text!r}: 'idle' or a niceness 0-19")


def options(args: argparse.Namespace):
    """The parsed flags as the library's :class:`ExperimentOptions`."""
    from dataclasses import fields

    from integer_ros.ros.tools.adapt_experiment import ExperimentOptions

    return ExperimentOptions(**{f.name: getattr(args, f.name) for f in fields(ExperimentOptions)})


def _run(args: argparse.Namespace) -> int:
    from integer_ros.ros.tools.adapt_experiment import run_adapt_experiment

    return run_adapt_experiment(options(args), log=lambda line: print(line, flush=True))


def add_verbs(sub) -> None:
    p = sub.add_parser(
        "adapt-experiment", help="adapt to a new sensor from a bag; before/after",
        description="Adapt to a new LiDAR from bag playback (adapt + register nodes), then "
                    "score the start weights and every published checkpoint on a held-out "
                    "bag: with /gt/pose by KITTI's distance bins, without it pose-free "
                    "against FPFH + SC2-PCR + ICP references, binned by time gap.")
    p.add_argument("--start", type=Path, required=True, help="weights to adapt (e.g. shipped)")
    p.add_argument("--adapt-bag", type=Path, required=True, help="bag played (looping)")
    p.add_argument("--test-bag", type=Path, required=True,
                   help="held-out bag; with /gt/pose or without (scored pose-free)")
    p.add_argument("--minutes", type=float, default=15.0, help="wall time of adaptation")
    p.add_argument("--rate", type=float, default=1.0, help="playback speed factor")
    p.add_argument("--checkpoint-every", type=int, default=20, help="steps per interval")
    p.add_argument("--config", type=Path, default=None, help="adapt params YAML")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="adapt node parameter (wins over the derived settings)")
    p.add_argument("--no-derive", dest="derive", action="store_false",
                   help="do not derive voxel size, range crop and schedule from --adapt-bag")
    p.add_argument("--no-register", dest="register", action="store_false",
                   help="no register node beside the adapt node")
    p.add_argument("--register-set", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--register-nice", default="idle", type=_nice,
                   help="priority of the register node: it shows the hand-over, the CPU is "
                        "the adapt node's. 'idle' (SCHED_IDLE: only CPU the rest leaves "
                        "idle), or a niceness 1-19 (0: as this process)")
    p.add_argument("--eval-set", action="append", default=[], metavar="KEY=VALUE",
                   help="registrator override for scoring")
    p.add_argument("--eval-checkpoints", type=int, default=6, help="points of the curve")
    p.add_argument("--max-pairs-per-bin", type=int, default=10)
    p.add_argument("--pair-stride", type=int, default=1,
                   help="test bag with poses: one target frame every N (as evaluate)")
    p.add_argument("--bin-by", choices=("time", "distance"), default="time",
                   help="test bag without poses: bins of 2 s up to 10 s, or of 2 m up to "
                        "10 m of the reference translation")
    p.add_argument("--reference", choices=("direct", "chained"), default="direct",
                   help="test bag without poses: references registered directly (FPFH + "
                        "SC2-PCR + ICP), or through the consecutive scans between the two")
    p.add_argument("--ready-timeout", type=float, default=300.0, help="s for the adapt node")
    p.add_argument("--out", default="results")
    p.add_argument("--score-only", type=Path, default=None, metavar="RUN_DIR",
                   help="no adaptation: score the checkpoints of an earlier run's folder "
                        "(e.g. after its scoring was interrupted) and write its results there")
    p.set_defaults(func=_run)
