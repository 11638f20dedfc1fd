"""LiDAR simulator writing KITTI-format sequences (for demos, tests and training data).

Importing this package is cheap; the public functions are loaded on first use because
most of them need Open3D::

    from integer_ros.sim import SimConfig, load_sim_config, simulate_sequence
    cfg = load_sim_config("config/sim_hdl64.yaml", ["trajectory.frames=50"])
    simulate_sequence(cfg, "out/sim00")

Modules: ``config`` (schema), ``sensors`` (beam tables), ``trajectory`` (KITTI or
procedural drives), ``centerline``/``ground``/``objects``/``layout``/``scene`` (the
world), ``moving`` (cars, pedestrians), ``lidar`` (one scan), ``sequence`` / ``split``
(KITTI folders), ``bench``, ``realism`` (sim vs real statistics), ``realism_plot`` (its JSON and figure).
"""

from __future__ import annotations

from importlib import import_module

from integer_ros.sim.config import (
    SceneConfig,
    SensorConfig,
    SimConfig,
    SplitConfig,
    TrajectoryConfig,
    load_sim_config,
)

_LAZY = {
    "simulate_sequence": "sequence", "iter_scans": "sequence", "make_split": "split",
    "bench_scan": "bench", "build_scene": "scene", "build_trajectory": "trajectory",
    "resolve_sensor": "sensors", "simulate_scan": "lidar", "scan_statistics": "realism",
    "compare": "realism", "write_realism_report": "realism_plot",
}

__all__ = ["SceneConfig", "SensorConfig", "SimConfig", "SplitConfig", "TrajectoryConfig",
           "load_sim_config", *_LAZY]


def __getattr__(name: str):
    if name in _LAZY:
        return getattr(import_module(f".{_LAZY[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
