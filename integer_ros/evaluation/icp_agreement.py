"""Scoring without ground truth: agreement with an ICP chain over close scans (pure).

Real scans without poses (../shared/data/kitti_real_11: 11 consecutive HDL-64 scans,
~0.75 m apart) still say whether a model registers well: point-to-plane ICP between
*consecutive* scans, started at identity, converges reliably at that spacing, and chaining
it gives a reference ``T_i_j`` for every pair ``i < j`` within ``max_gap`` frames (drift
over a few links is centimetres).  A registration "agrees" when it is within
``trans_thr`` / ``rot_thr`` of that reference, the RR thresholds of the paper (2 m / 5 deg)
being far too loose at these distances.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from integer_ros.geometry import transform_errors


@dataclass(frozen=True)
class IcpReference:
    """Chained ICP poses ``T_target_source`` for pairs (target i, source j), i < j."""

    pairs: list[tuple[int, int]]
    T: dict[tuple[int, int], np.ndarray]


def icp_chain(clouds: list[np.ndarray], max_gap: int, voxel: float = 0.3,
              max_distance: float = 1.0) -> IcpReference:
    """ICP between consecutive scans (identity start), chained to every gap <= max_gap."""
    from integer_ros.registration.icp import refine_point_to_plane

    links = [refine_point_to_plane(clouds[k + 1], clouds[k], np.eye(4), max_distance, voxel)
             for k in range(len(clouds) - 1)]  # links[k] = T_k_(k+1)
    T, pairs = {}, []
    for i in range(len(clouds)):
        acc = np.eye(4)
        for j in range(i + 1, min(len(clouds), i + max_gap + 1)):
            acc = acc @ links[j - 1]
            T[(i, j)] = acc.copy()
            pairs.append((i, j))
    return IcpReference(pairs, T)


def agreement(registrator, clouds: list[np.ndarray], ref: IcpReference,
              trans_thr: float = 0.3, rot_thr: float = 2.0) -> dict:
    """Register every reference pair; the share within the thresholds of ICP's pose."""
    feats = [registrator.describe(c) for c in clouds]
    rows = []
    for i, j in ref.pairs:
        res = registrator.register_features(feats[j], feats[i])
        rre, rte = transform_errors(res.T_target_source, ref.T[(i, j)])
        rows.append((rre, rte, bool(res.converged), int(res.num_inliers)))
    rre, rte = np.array([r[0] for r in rows]), np.array([r[1] for r in rows])
    ok = (rre < rot_thr) & (rte < trans_thr)
    return {"pairs": len(rows), "agree_pct": 100.0 * float(ok.mean()) if rows else float("nan"),
            "median_rre_deg": float(np.median(rre)) if rows else float("nan"),
            "median_rte_m": float(np.median(rte)) if rows else float("nan"),
            "converged_pct": 100.0 * float(np.mean([r[2] for r in rows])) if rows else
            float("nan"),
            "median_inliers": float(np.median([r[3] for r in rows])) if rows else float("nan"),
            "thresholds": {"trans_m": trans_thr, "rot_deg": rot_thr}}


def format_agreement(rows: list[tuple[str, dict]]) -> str:
    """One line per (name, agreement dict)."""
    width = max(10, *(len(n) for n, _ in rows))
    head = (f"{'weights':<{width}} | agree % | med RTE cm | med RRE deg | converged % | "
            f"med inliers | pairs")
    lines = [head, "-" * len(head)]
    for name, a in rows:
        lines.append(f"{name:<{width}} | {a['agree_pct']:>7.1f} | {100 * a['median_rte_m']:>10.1f}"
                     f" | {a['median_rre_deg']:>11.3f} | {a['converged_pct']:>11.1f} | "
                     f"{a['median_inliers']:>11.0f} | {a['pairs']}")
    return "\n".join(lines)
