"""Timing of the simulator: per-scan ray casting and return model, scene build apart."""

from __future__ import annotations

import time

import numpy as np

from integer_ros.sim.config import SimConfig
from integer_ros.sim.lidar import simulate_scan
from integer_ros.sim.scene import build_scene
from integer_ros.sim.sensors import resolve_sensor
from integer_ros.sim.trajectory import build_trajectory


def bench_scan(cfg: SimConfig, scans: int = 10, warmup: int = 1) -> dict:
    """Median time of one scan (static scene, no moving actors), scene build excluded.

    Args:
        cfg: simulator config; its trajectory must have at least one frame.
        scans: timed scans, spread over the trajectory.
        warmup: untimed scans first (lazy allocations, caches).

    Returns:
        ``median_s``, ``mean_s``, ``min_s``, ``max_s`` per scan, ``rays`` per scan,
        ``points_mean``, ``scene_build_s``, ``triangles``, ``scans``.
    """
    traj = build_trajectory(cfg)
    t0 = time.perf_counter()
    scene = build_scene(cfg, traj, use_cache=False)
    build_s = time.perf_counter() - t0
    sensor = resolve_sensor(cfg.sensor)
    frames = np.linspace(0, len(traj.poses) - 1, max(1, scans)).astype(int)
    rng = np.random.default_rng([cfg.seed, 999])
    for i in frames[:warmup]:
        simulate_scan(scene, sensor, traj.poses[i], rng)
    times, counts = [], []
    for i in frames:
        t0 = time.perf_counter()
        pts = simulate_scan(scene, sensor, traj.poses[i], rng)
        times.append(time.perf_counter() - t0)
        counts.append(len(pts))
    return {"median_s": float(np.median(times)), "mean_s": float(np.mean(times)),
            "min_s": float(np.min(times)), "max_s": float(np.max(times)),
            "rays": sensor.num_rays, "points_mean": float(np.mean(counts)),
            "scene_build_s": build_s, "triangles": scene.num_triangles, "scans": len(times)}
