"""`integer-ros align`: register two cloud files and print the result."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from integer_ros.config import RegistratorConfig


def run_align(source: Path, target: Path, cfg: RegistratorConfig, as_json: bool = False) -> int:
    """Register SOURCE onto TARGET; prints T_target_source, inliers and timings."""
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
