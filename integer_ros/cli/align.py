"""`integer-ros align`: register two cloud files and print the result."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from integer_ros.cli.common import add_config_args, config_from_args, existing


def add_verbs(sub) -> None:
    p = sub.add_parser("align", help="register two clouds (.bin/.pcd/.ply/.npy)",
                       description="Register SOURCE onto TARGET; prints T_target_source.")
    p.add_argument("source", type=existing)
    p.add_argument("target", type=existing)
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    add_config_args(p)
    p.set_defaults(func=_cmd_align)


def _cmd_align(args: argparse.Namespace) -> int:
    return run_align(args.source, args.target, config_from_args(args), as_json=args.json)


def run_align(source: Path, target: Path, cfg, as_json: bool = False) -> int:
    """Register SOURCE onto TARGET; prints T_target_source, inliers and timings."""
    import numpy as np

    from integer_ros.io.cloud_files import read_cloud
    from integer_ros.registration.registrator import Registrator

    src, tgt = read_cloud(source), read_cloud(target)
    reg = Registrator(cfg)
    result = reg.register(src.points, tgt.points)
    out = result.to_dict()
    out.update(source=str(source), target=str(target))
    if as_json:
        print(json.dumps(out, indent=2))
        return 0
    T = result.T_target_source
    with np.printoptions(precision=5, suppress=True):
        print(f"T_target_source ({source.name} -> {target.name}), method {result.method}:")
        print(T)
    print(f"translation {np.linalg.norm(T[:3, 3]):.3f} m, "
          f"converged {result.converged}, inliers {result.num_inliers}/"
          f"{result.num_correspondences} ({100 * result.inlier_ratio:.1f}%)")
    print("timings ms: " + ", ".join(f"{k} {v:.1f}" for k, v in result.timings_ms.items()))
    return 0
