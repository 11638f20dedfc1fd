"""The options every benchmark section reads (``run(options) -> dict``)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class BenchOptions:
    repeats: int = 5  # timed runs per figure (median and p95 over them)
    threads: int = 0  # torch intra-op threads; 0: torch's default
    scan_source: str = "auto"  # auto (real KITTI scans when present), real or sim
    points: int = 0  # resize every scan to this many points; 0: as read
    scans: int | None = None  # sim: timed scans per sensor; memory: scans fed to each node;
    # pipeline: scans per run
    correspondences: str | None = None  # sc2pcr: comma list of sizes
    sizes: str | None = None  # scaling: comma list of points per scan
    pairs: int = 3  # alternatives: pairs
    gap: int = 1  # train: frame gap of the pairs
    adapt_steps: int = 1  # memory: adaptation steps before the adapt node is measured
    ddp_steps: int = 4  # ddp: steps of each stage per run (first one untimed)
    ddp_configs: str = "smoke,kitti"  # ddp: smoke (tiny) and/or kitti (shipped widths)
    ddp_device: str = "cpu"
    baseline: bool = False  # stages, sc2pcr: add a cpu-baseline column (pure-PyTorch kernels)
    weights: str = ""  # stages: comma list of checkpoints timed side by side; "": the bench network
    samples: int = 0  # stages: matched samples per scan; 0: the CLI's (5000); the node takes 2000
