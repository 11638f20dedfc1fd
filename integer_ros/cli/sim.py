"""Command-line verbs of the simulator: ``integer-ros simulate`` and ``integer-ros realism``.

The main CLI wires these in; arguments are checked here before anything heavy (Open3D)
is imported, and library errors become a message and exit status 2.
"""

from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path

from integer_ros.errors import IntegerRosError
from integer_ros.sim.config import SENSOR_PRESETS

_TRAJ = re.compile(r"^(kitti:(\d{1,2})|procedural)$")


def add_simulate_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``integer-ros simulate``."""
    parser.add_argument("out_dir", metavar="OUT_DIR",
                        help="sequence folder to write (with --split: the dataset root)")
    parser.add_argument("--config", help="simulator YAML (e.g. config/sim_hdl64.yaml)")
    parser.add_argument("--set", dest="overrides", action="append", default=[],
                        metavar="KEY=VALUE", help="override a config value (repeatable)")
    parser.add_argument("--trajectory", metavar="kitti:NN|procedural",
                        help="drive a real KITTI trajectory or a procedural road")
    parser.add_argument("--kitti-poses", metavar="DIR",
                        help="folder with KITTI ground truth poses/NN.txt and calib_00-02.txt "
                             "(default: $INTEGER_ROS_KITTI_POSES, else ../shared/data/"
                             "kitti_gt_poses beside the clone; without them the simulator "
                             "drives procedural trajectories)")
    parser.add_argument("--frames", type=int, help="number of scans (per sequence)")
    parser.add_argument("--sensor", choices=SENSOR_PRESETS)
    parser.add_argument("--seed", type=int, help="seed of scene, noise and procedural drive")
    parser.add_argument("--split", action="store_true",
                        help="write the whole train/val/test split under OUT_DIR/sequences")
    parser.add_argument("--force", action="store_true",
                        help="overwrite output folders a previous run wrote")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def _flag_overrides(args: argparse.Namespace) -> list[str]:
    """The dedicated flags as ``key=value`` overrides (they win over --set)."""
    out = []
    if args.trajectory:
        m = _TRAJ.match(args.trajectory)
        if not m:
            raise ValueError(f"--trajectory '{args.trajectory}': use kitti:NN or procedural")
        if m.group(2) is not None:
            out += ["trajectory.source=kitti", f"trajectory.sequence={int(m.group(2))}"]
        else:
            out.append("trajectory.source=procedural")
    if args.kitti_poses:
        out.append(f"trajectory.poses_dir={args.kitti_poses}")
    if args.frames is not None:
        if args.frames <= 0:
            raise ValueError("--frames must be > 0")
        out += [f"trajectory.frames={args.frames}",
                f"split.frames_per_sequence={args.frames}"]
    if args.sensor:
        out.append(f"sensor.preset={args.sensor}")
    if args.seed is not None:
        out.append(f"seed={args.seed}")
    return out


def run_simulate(args: argparse.Namespace) -> int:
    """Run ``integer-ros simulate``; returns the exit status."""
    from integer_ros.sim.config import load_sim_config

    try:
        overrides = list(args.overrides) + _flag_overrides(args)
        cfg = load_sim_config(args.config, overrides)
    except (ValueError, IntegerRosError) as err:
        print(f"simulate: {err}", file=sys.stderr)
        return 2
    _fall_back_to_procedural(cfg, args)
    try:
        if args.split:
            from integer_ros.sim.split import make_split

            result = make_split(args.out_dir, cfg, progress=not args.quiet, force=args.force)
            for seq, info in result["sequences"].items():
                print(f"sequence {seq}: {info['frames']} scans, "
                      f"{info['points_mean']:.0f} points/scan -> {info['out_dir']}")
            print(f"split written to {result['root']} (split.yaml lists the sets)")
        else:
            from integer_ros.sim.sequence import simulate_sequence

            info = simulate_sequence(cfg, args.out_dir, progress=not args.quiet,
                                     force=args.force)
            print(f"{info['frames']} scans, {info['points_mean']:.0f} points/scan, "
                  f"scene of {info['triangles']} triangles -> {info['out_dir']}")
    except IntegerRosError as err:
        print(f"simulate: {err}", file=sys.stderr)
        return 2
    return 0


def _fall_back_to_procedural(cfg, args: argparse.Namespace) -> None:
    """KITTI trajectories by default, procedural ones where their poses are not at hand.

    A trajectory the user named (``--trajectory kitti:NN``, ``--kitti-poses``,
    ``trajectory.poses_dir``) is never replaced: its absence stays an error.
    """
    from integer_ros.sim.trajectory import kitti_poses_missing

    traj = cfg.trajectory
    named = bool(traj.poses_dir) or (args.trajectory or "").startswith("kitti:")
    if traj.source != "kitti" or named:
        return
    seqs = cfg.split.train + cfg.split.val + cfg.split.test if args.split else ()
    missing = kitti_poses_missing(traj, seqs)
    if missing is None:
        return
    traj.source = "procedural"
    print(f"simulate: no KITTI ground truth at {missing}: driving procedural trajectories "
          "instead (give real ones with --kitti-poses DIR)", file=sys.stderr)


def default_real_dir() -> Path:
    return Path(__file__).resolve().parents[2].parent / "shared" / "data" / "kitti_real_11"


def add_realism_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``integer-ros realism``."""
    parser.add_argument("sim_dir", metavar="SIM_DIR", help="simulated KITTI sequence folder")
    parser.add_argument("--real", dest="real_dir", default=None,
                        help="real KITTI scans (folder of .bin or a sequence folder; "
                             "default: shared/data/kitti_real_11)")
    parser.add_argument("--out", dest="out_dir", default=None,
                        help="folder for realism.png and realism.json (default: SIM_DIR)")
    parser.add_argument("--max-scans", type=int, default=10,
                        help="scans compared from each side, evenly spread")


def run_realism(args: argparse.Namespace) -> int:
    """Run ``integer-ros realism``: print the table, write PNG and JSON."""
    real_dir = Path(args.real_dir) if args.real_dir else default_real_dir()
    if not Path(args.sim_dir).is_dir():
        print(f"realism: no folder {args.sim_dir}", file=sys.stderr)
        return 2
    if not real_dir.is_dir():
        print(f"realism: no real scans at {real_dir}; pass --real DIR", file=sys.stderr)
        return 2
    if args.max_scans <= 0:
        print("realism: --max-scans must be > 0", file=sys.stderr)
        return 2
    out_dir = Path(args.out_dir) if args.out_dir else Path(args.sim_dir)
    from integer_ros.sim.realism import format_rows
    from integer_ros.sim.realism_plot import write_realism_report

    try:
        rows = write_realism_report(args.sim_dir, real_dir, out_dir / "realism.png",
                                    out_dir / "realism.json", max_scans=args.max_scans)
    except IntegerRosError as err:
        print(f"realism: {err}", file=sys.stderr)
        return 2
    print("\n".join(format_rows(rows)))
    print(f"wrote {out_dir / 'realism.png'} and {out_dir / 'realism.json'}")
    return 0


def add_verbs(sub) -> None:
    """Register ``simulate`` and ``realism`` on the ``integer-ros`` subparsers."""
    p = sub.add_parser("simulate", help="write a simulated KITTI-format sequence",
                       description="Ray-cast a procedural scene along a trajectory.")
    add_simulate_arguments(p)
    p.set_defaults(func=run_simulate)
    p = sub.add_parser("realism", help="compare simulated and real scan statistics")
    add_realism_arguments(p)
    p.set_defaults(func=run_realism)


def main(argv: list[str] | None = None) -> int:
    """Stand-alone entry (``python -m integer_ros.cli.sim simulate|realism ...``)."""
    parser = argparse.ArgumentParser(prog="integer_ros.sim")
    sub = parser.add_subparsers(dest="verb", required=True)
    add_simulate_arguments(sub.add_parser("simulate", help="write simulated sequences"))
    add_realism_arguments(sub.add_parser("realism", help="compare sim and real scans"))
    args = parser.parse_args(argv)
    return run_simulate(args) if args.verb == "simulate" else run_realism(args)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
