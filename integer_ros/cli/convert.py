"""`integer-ros convert-kitti`: a KITTI odometry sequence folder as an MCAP bag."""

from __future__ import annotations

import argparse

from integer_ros.cli.common import existing


def add_verbs(sub) -> None:
    p = sub.add_parser("convert-kitti", help="KITTI odometry sequence folder -> MCAP bag",
                       description="Convert velodyne/*.bin + times.txt + calib.txt "
                                   "(+ poses.txt) into a rosbag2 MCAP bag.")
    p.add_argument("sequence", type=existing, help="KITTI sequence folder")
    p.add_argument("out", help="output bag folder")
    p.add_argument("--force", action="store_true", help="overwrite an existing output")
    p.add_argument("--stride", type=int, default=1, help="keep every N-th scan")
    p.add_argument("--first", type=int, default=0,
                   help="first scan to write (e.g. 60: a held-out tail); stamps keep times.txt")
    p.add_argument("--max-frames", type=int, default=None)
    p.add_argument("--voxel", type=float, default=0.0,
                   help="keep one point per voxel of this size (m); 0 keeps all")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_convert)


def _cmd_convert(args: argparse.Namespace) -> int:
    from integer_ros.io.bag import convert_kitti

    summary = convert_kitti(args.sequence, args.out, force=args.force, progress=not args.quiet,
                            stride=args.stride, max_frames=args.max_frames, voxel=args.voxel,
                            first=args.first)
    print(summary.describe() if hasattr(summary, "describe") else summary)
    return 0
