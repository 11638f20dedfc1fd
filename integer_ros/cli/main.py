"""`integer-ros` command line.

Each verb validates its arguments before importing heavy modules (torch, open3d, rclpy),
so ``--help`` and user mistakes answer fast. User mistakes (an
:class:`~integer_ros.errors.IntegerRosError`) print one line and exit 2; no traceback.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Callable, Sequence

from integer_ros.config import METHODS
from integer_ros.errors import IntegerRosError


def _fail(msg: str) -> int:
    print(f"integer-ros: error: {msg}", file=sys.stderr)
    return 2


def _existing(path: str) -> Path:
    p = Path(path)
    if not p.exists():
        raise argparse.ArgumentTypeError(f"{path}: no such file or directory")
    return p


def _add_config_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", type=_existing, help="YAML config (plain or ros__parameters)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config value, e.g. --set sc2pcr.inlier_threshold=0.5")
    p.add_argument("--method", choices=METHODS, help="registration.method override")
    p.add_argument("--weights", help="model.checkpoint override: a .pt file, 'default' or 'none'")
    p.add_argument("--device", help="model.device override: cpu, cuda, cuda:N or auto")


def registrator_config(args: argparse.Namespace):
    """Build the config from --config, --set and the shortcut flags.

    The register node's schema is used so that config/register.yaml serves the CLI too
    (its ``node.*`` section is simply unused here).
    """
    from integer_ros.config import RegisterNodeConfig, load_config

    overrides = list(args.overrides)
    if getattr(args, "method", None):
        overrides.append(f"registration.method={args.method}")
    if getattr(args, "weights", None) is not None:
        overrides.append(f"model.checkpoint='{args.weights}'")
    if getattr(args, "device", None):
        overrides.append(f"model.device={args.device}")
    return load_config(RegisterNodeConfig, args.config, overrides, node_name="register")


# --------------------------------------------------------------------------- verbs

def _cmd_align(args: argparse.Namespace) -> int:
    cfg = registrator_config(args)
    from integer_ros.cli.align import run_align

    return run_align(args.source, args.target, cfg, as_json=args.json)


def _cmd_convert(args: argparse.Namespace) -> int:
    from integer_ros.io.bag import convert_kitti

    summary = convert_kitti(args.sequence, args.out, force=args.force, progress=not args.quiet,
                            stride=args.stride, max_frames=args.max_frames, voxel=args.voxel)
    print(summary.describe() if hasattr(summary, "describe") else summary)
    return 0


def _cmd_evaluate(args: argparse.Namespace) -> int:
    cfg = registrator_config(args)
    from integer_ros.cli.evaluate import run_evaluate

    return run_evaluate(args, cfg)


def _cmd_demo(args: argparse.Namespace) -> int:
    from integer_ros.cli.demo import run_demo

    return run_demo(args, registrator_config)


def _add_demo(sub) -> None:
    from integer_ros.cli import demo
    p = sub.add_parser("demo", help="evaluate the bundled sample bag offline and live",
                       description="The README's main command: the paper's table on the "
                                   "bundled sample bag, then a live replay through the "
                                   "register node with its latency.")
    demo.add_arguments(p)
    p.set_defaults(func=_cmd_demo)


def _add_align(sub) -> None:
    p = sub.add_parser("align", help="register two clouds (.bin/.pcd/.ply/.npy)",
                       description="Register SOURCE onto TARGET; prints T_target_source.")
    p.add_argument("source", type=_existing)
    p.add_argument("target", type=_existing)
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    _add_config_args(p)
    p.set_defaults(func=_cmd_align)


def _add_convert(sub) -> None:
    p = sub.add_parser("convert-kitti", help="KITTI odometry sequence folder -> MCAP bag",
                       description="Convert velodyne/*.bin + times.txt + calib.txt "
                                   "(+ poses.txt) into a rosbag2 MCAP bag.")
    p.add_argument("sequence", type=_existing, help="KITTI sequence folder")
    p.add_argument("out", help="output bag folder")
    p.add_argument("--force", action="store_true", help="overwrite an existing output")
    p.add_argument("--stride", type=int, default=1, help="keep every N-th scan")
    p.add_argument("--max-frames", type=int, default=None)
    p.add_argument("--voxel", type=float, default=0.0,
                   help="keep one point per voxel of this size (m); 0 keeps all")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_convert)


def _add_evaluate(sub) -> None:
    p = sub.add_parser("evaluate", help="replay a bag with ground truth; the paper's table",
                       description="Build EYOC test pairs by distance bins from the bag's "
                                   "ground truth, register them and print RR per bin, mRR, "
                                   "RRE and RTE.")
    p.add_argument("bag", type=_existing, nargs="+",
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
                        " learned@PATH adds a row for the weights in PATH; learned+yaw (or"
                        " learned+yaw@PATH) a row with yaw priors (registration.yaw_priors_deg,"
                        " 60..300 deg when unset)")
    p.add_argument("--live", action="store_true",
                   help="score through a running register node fed by the player")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    _add_config_args(p)
    p.set_defaults(func=_cmd_evaluate)


def _add_sim(sub) -> None:
    from integer_ros.cli import sim as sim_cli
    p = sub.add_parser("simulate", help="write a simulated KITTI-format sequence",
                       description="Ray-cast a procedural scene along a trajectory.")
    sim_cli.add_simulate_arguments(p)
    p.set_defaults(func=sim_cli.run_simulate)
    p = sub.add_parser("realism", help="compare simulated and real scan statistics")
    sim_cli.add_realism_arguments(p)
    p.set_defaults(func=sim_cli.run_realism)


VERBS: list[Callable] = [_add_demo, _add_align, _add_convert, _add_evaluate, _add_sim]


def build_parser() -> argparse.ArgumentParser:
    from integer_ros import __version__

    parser = argparse.ArgumentParser(
        prog="integer-ros",
        description="Unsupervised learned LiDAR registration (INTEGER) for ROS 2.")
    parser.add_argument("--version", action="version", version=f"integer-ros {__version__}")
    sub = parser.add_subparsers(dest="verb", metavar="VERB")
    for add in VERBS:
        add(sub)
    _add_late_verbs(sub)
    return parser


def _add_late_verbs(sub) -> None:
    """Verbs whose modules arrive with later features; absent modules add nothing."""
    import importlib

    for name in ("integer_ros.cli.ros", "integer_ros.ros.tools.soak", "integer_ros.cli.train", "integer_ros.train.ablation",
                 "integer_ros.cli.bench"):
        try:
            mod = importlib.import_module(name)
        except ModuleNotFoundError as err:
            if err.name and err.name.startswith("integer_ros"):
                continue
            raise
        mod.add_verbs(sub)


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except IntegerRosError as err:
        return _fail(str(err))
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
