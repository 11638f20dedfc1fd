"""`bench --sections gil`: how long each per-scan step keeps other Python threads waiting.

A node's executor takes clouds off DDS in Python; while its worker holds the GIL, a
cloud waits in the DDS reader however idle the second core is.  A ticker thread that
wakes every millisecond runs beside each step: the longest gap between its ticks is the
longest time the step kept Python threads out.  Open3D's KD-tree calls hold the GIL
throughout; the compiled kernels of :mod:`integer_ros.registration.neighbourhood`
release it.  Rows: normals and FPFH of one scan's keypoints, the above-ground overlap
score of one pose, in Open3D and compiled, one after the other on the same inputs, then the
register node's whole describe and register of consecutive scans (``auto``).
"""

from __future__ import annotations

import threading
import time
from typing import Callable

import numpy as np

from integer_ros.bench.common import (
    bench_registrator,
    consecutive,
    frame_count,
    load_scans,
    resize,
)
from integer_ros.bench.options import BenchOptions

TICK_S = 0.001


def longest_pause(call: Callable[[], object]) -> tuple[float, float]:
    """``(seconds call took, longest gap between a 1 ms ticker's ticks meanwhile)``."""
    ticks: list[float] = []
    done = threading.Event()

    def tick() -> None:
        while not done.is_set():
            ticks.append(time.perf_counter())
            time.sleep(TICK_S)

    thread = threading.Thread(target=tick, name="gil-ticker", daemon=True)
    thread.start()
    time.sleep(0.01)  # ticking before the call starts
    t0 = time.perf_counter()
    call()
    t1 = time.perf_counter()
    done.set()
    thread.join()
    edges = [t0, *(t for t in ticks if t0 <= t <= t1), t1]
    return t1 - t0, float(np.max(np.diff(edges)))


def _row(name: str, call: Callable[[], object], repeats: int) -> dict:
    call()  # untimed: compilation, allocations
    runs = [longest_pause(call) for _ in range(repeats)]
    took, gap = np.asarray(runs).T * 1e3
    return {"step": name, "median_ms": float(np.median(took)),
            "longest_pause_ms": float(np.median(gap)), "worst_pause_ms": float(gap.max())}


def _open3d_normals(points: np.ndarray, radius: float, max_nn: int) -> np.ndarray:
    import open3d as o3d

    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    pc.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=radius, max_nn=max_nn))
    return np.asarray(pc.normals)


def _open3d_overlap(source: np.ndarray, target: np.ndarray, radius: float) -> float:
    import open3d as o3d

    ref = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(target))
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(source))
    return float((np.asarray(cloud.compute_point_cloud_distance(ref)) < radius).mean())


def run(args: BenchOptions) -> dict:
    from integer_ros.config import FPFHConfig
    from integer_ros.registration import neighbourhood as nb
    from integer_ros.registration.fpfh import compute_fpfh, open3d_fpfh
    from integer_ros.registration.overlap import above_ground, overlap_scorer
    from integer_ros.registration.preprocess import voxel_downsample

    # one consecutive pair: every row repeats the same step on it
    data = load_scans(args.scan_source, list(consecutive(0, 1, frame_count(args.scan_source))))
    clouds = [resize(c, args.points) for c in data.clouds]
    reg, weights = bench_registrator("cpu", method="auto",
                                     overrides=[f"model.num_threads={args.threads}"]
                                     if args.threads else [])
    cfg, radius = FPFHConfig(), reg.cfg.sc2pcr.inlier_threshold
    src = voxel_downsample(clouds[0], cfg.voxel_size)[0]
    tgt = voxel_downsample(clouds[1], cfg.voxel_size)[0]
    src64, tgt64 = src.astype(np.float64), tgt.astype(np.float64)
    ground = src64[above_ground(src64, reg.cfg.registration.overlap_height)]
    r_norm = 3.0 * reg.cfg.data.voxel_size  # the degeneracy check's normals
    rows = [  # each row's first call is untimed: compilation, allocations
        _row("normals, Open3D", lambda: _open3d_normals(src64, r_norm, 30), args.repeats),
        _row("normals, compiled", lambda: nb.normals(src64, r_norm, 30), args.repeats),
        _row("FPFH, Open3D", lambda: open3d_fpfh(src, cfg), args.repeats),
        _row("FPFH, compiled", lambda: compute_fpfh(src, cfg), args.repeats),
        _row("overlap score, Open3D", lambda: _open3d_overlap(ground, tgt64, radius),
             args.repeats),
        _row("overlap score, compiled",
             lambda: overlap_scorer(src64, tgt64, radius)(np.eye(4)), args.repeats),
    ]
    described = [reg.describe(c) for c in clouds]
    rows.append(_row("describe (learned), one scan", lambda: reg.describe(clouds[0]),
                     args.repeats))
    rows.append(_row("register_features (auto), one pair",
                     lambda: reg.register_features(described[1], described[0]), args.repeats))
    return {"rows": rows, "keypoints": len(src), "weights": weights, "scans": data.source}


def format_lines(res: dict) -> list[str]:
    lines = [f"gil: {res['scans']}; {res['keypoints']} keypoints per scan (0.3 m); longest "
             "gap between the ticks of a 1 ms ticker thread during each step (the time "
             f"other Python threads waited); weights: {res['weights']}",
             f"{'step':<36} {'median ms':>10} {'pause ms (median)':>18} {'worst':>7}"]
    for r in res["rows"]:
        lines.append(f"{r['step']:<36} {r['median_ms']:>10.1f} {r['longest_pause_ms']:>18.1f} "
                     f"{r['worst_pause_ms']:>7.1f}")
    return lines
