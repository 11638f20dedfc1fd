"""`bench --sections sc2pcr`: SC2-PCR alone against the number of correspondences.

Synthetic correspondences with a known pose (fixed seed): source points spread over a
KITTI-like 80 x 80 x 6 m scene, 30 % inliers (target = T source + 2 cm noise), outliers
anywhere in the scene.  The estimator runs with the KITTI defaults of
:class:`~integer_ros.config.SC2PCRConfig` (``max_correspondences`` 8000: no subsampling
up to 8000).  Targets: 2000 correspondences <= 30 ms, 8000 <= 150 ms; ``ok``
says whether the pose was recovered (the evaluation's RTE < 2 m, RRE < 5 deg).
With ``--baseline`` a ``cpu-baseline`` column runs the SC2 product as the float GEMM instead of
the packed-bit kernel (:mod:`~integer_ros.bench.kernels`).
"""

from __future__ import annotations

import numpy as np

from integer_ros.bench import kernels
from integer_ros.bench.common import devices, parse_sizes, time_runs
from integer_ros.bench.options import BenchOptions

SIZES = (500, 1000, 2000, 4000, 8000)
TARGETS_MS = {2000: 30.0, 8000: 150.0}
INLIER_RATIO = 0.3
NOISE_M = 0.02
SEED = 7


def make_correspondences(n: int, seed: int = SEED, inlier_ratio: float = INLIER_RATIO):
    """``(src (n, 3), tgt (n, 3)) float32`` and ``T_target_source`` (yaw <= 30 deg, t <= 5 m)."""
    from integer_ros.geometry import make_transform, transform_points, yaw_rotation

    rng = np.random.default_rng([seed, n])
    lo, hi = np.array([-40.0, -40.0, -2.0]), np.array([40.0, 40.0, 4.0])
    T = make_transform(yaw_rotation(rng.uniform(-np.pi / 6, np.pi / 6)),
                       np.r_[rng.uniform(-5, 5, 2), rng.uniform(-0.2, 0.2)])
    src = rng.uniform(lo, hi, (n, 3))
    tgt = transform_points(T, src) + rng.normal(0.0, NOISE_M, (n, 3))
    outlier = rng.permutation(n)[int(round(n * inlier_ratio)):]
    tgt[outlier] = rng.uniform(lo, hi, (len(outlier), 3))
    return src.astype(np.float32), tgt.astype(np.float32), T


def bench_size(n: int, repeats: int, device: str, warmup: int = 1) -> dict:
    """Statistics of ``sc2pcr`` on ``n`` correspondences, and whether it found the pose."""
    import torch

    from integer_ros.config import SC2PCRConfig
    from integer_ros.evaluation.metrics import MAX_RRE_DEG, MAX_RTE_M
    from integer_ros.geometry import transform_errors
    from integer_ros.registration.sc2pcr.estimator import sc2pcr

    src, tgt, T = make_correspondences(n)
    a, b = torch.as_tensor(src, device=device), torch.as_tensor(tgt, device=device)
    cfg = SC2PCRConfig()
    stats, outs = time_runs(lambda _k: sc2pcr(a, b, cfg), repeats, device, warmup)
    res = outs[-1]
    rre, rte = transform_errors(res.T_target_source, T)
    # median of each stage over the timed runs (SC2PCRResult.timings: the estimator's
    # own clock, so they sum to a little less than the call)
    stages = {k: float(np.median([o.timings.get(k, 0.0) for o in outs]))
              for k in res.timings if k != "total"}
    return {**stats, "ok": bool(rte < MAX_RTE_M and rre < MAX_RRE_DEG),
            "inliers": int(res.num_inliers), "true_inliers": int(round(n * INLIER_RATIO)),
            "stages_ms": stages}


def run(args: BenchOptions) -> dict:
    sizes = parse_sizes(getattr(args, "correspondences", None), SIZES, "correspondences")
    columns = [(dev, dev, "new") for dev in devices()]
    if getattr(args, "baseline", False):
        columns.insert(1, ("cpu-baseline", "cpu", "baseline"))
    devs = [c for c, _, _ in columns]
    rows = []
    for n in sizes:
        row = {"correspondences": n, "target_ms": TARGETS_MS.get(n)}
        for col, dev, variant in columns:
            with kernels.variant(variant):
                row[col] = bench_size(n, args.repeats, dev)
            if row["target_ms"] is not None:
                row[col]["meets_target"] = row[col]["median_ms"] <= row["target_ms"]
        rows.append(row)
    return {"rows": rows, "devices": devs, "inlier_ratio": INLIER_RATIO, "seed": SEED}


def format_lines(res: dict) -> list[str]:
    devs = res["devices"]
    lines = [f"sc2pcr: synthetic correspondences, {res['inlier_ratio']:.0%} inliers, "
             f"seed {res['seed']}; targets 2000 <= 30 ms, 8000 <= 150 ms",
             f"{'corr':>6}" + "".join(f" {d + ' med ms':>13} {d + ' p95 ms':>13} {'ok':>3}"
                                      for d in devs) + f" {'target ms':>10} {'meets':>6}"]
    for r in res["rows"]:
        line = f"{r['correspondences']:>6d}" + "".join(
            f" {r[d]['median_ms']:>13.1f} {r[d]['p95_ms']:>13.1f} "
            f"{'yes' if r[d]['ok'] else 'NO':>3}" for d in devs)
        if r["target_ms"] is not None:
            meets = "/".join("yes" if r[d]["meets_target"] else "no" for d in devs)
            line += f" {r['target_ms']:>10.0f} {meets:>6}"
        lines.append(line)
    for d in devs:  # where the time goes, per size
        for r in res["rows"]:
            stages = r[d].get("stages_ms") or {}
            lines.append(f"  {d} {r['correspondences']:>5d} stages ms: " + ", ".join(
                f"{k} {v:.1f}" for k, v in stages.items()))
    return lines
