"""`bench --sections pipeline`: the register node's work per scan, in turn and pipelined.

The register node's own loop without DDS: consecutive scans (real KITTI when present,
there and back through the sequence so that neighbours stay neighbours), each described
once and registered onto the one before, with the node's settings (``RegisterNodeConfig``:
the coarse50 student, 1200 samples, the 40 m crop, ``auto``) and the network of ``--weights``
(first entry, at the voxel size its checkpoint records) when given. Three ways, one after the other in each of ``--repeats`` rounds:

  in turn, 1 thread    ``node.pipeline: false``: one thread describes, then registers
  in turn, 2 threads   the same loop with two torch threads
  pipelined            ``node.pipeline: true``: a second thread describes scan t+1 while
                       the first registers scan t (one torch thread each)

and the same with the CLI's 100 m range. ``ms/scan`` is the run's wall time over its
scans: the steady period a replay at a higher rate would see (10 Hz needs 100 ms).
``latency`` is per scan, from the start of its description to its registration.
The node starts with ``OMP_WAIT_POLICY=PASSIVE`` when pipelined; this process keeps the
policy it was started with (printed).
"""

from __future__ import annotations

import os
import queue
import threading
import time

import numpy as np

from integer_ros.bench.common import load_scans, resize, stats_ms
from integer_ros.bench.options import BenchOptions

WAYS = (("in turn, 1 thread", 1, False), ("in turn, 2 threads", 2, False),
        ("pipelined, 1 + 1 threads", 1, True))
RANGES = (40.0, 100.0)  # the node's crop, the CLI's
SCANS = 30  # per run (--scans): there and back through the sequence


def _bounce(n: int, count: int) -> list[int]:
    """Frame indices 0 .. n-1, n-2 .. 1, 0 .. for ``count`` scans (the soak's order)."""
    from integer_ros.evaluation.soak_stats import bounce

    return [bounce(n, i) for i in range(count)]


def _in_turn(reg, clouds) -> tuple[float, list[float]]:
    latency, prev = [], None
    t0 = time.perf_counter()
    for c in clouds:
        t1 = time.perf_counter()
        f = reg.describe(c)
        if prev is not None:
            reg.register_features(f, prev)
        latency.append(time.perf_counter() - t1)
        prev = f
    return time.perf_counter() - t0, latency


def _pipelined(reg, clouds, threads: int) -> tuple[float, list[float]]:
    import torch

    described: queue.Queue = queue.Queue(maxsize=1)  # the node's hand-over: one waits

    def describe_loop() -> None:
        torch.set_num_threads(threads)
        for c in clouds:
            t1 = time.perf_counter()
            described.put((t1, reg.describe(c)))
        described.put(None)

    latency, prev = [], None
    t0 = time.perf_counter()
    worker = threading.Thread(target=describe_loop, name="bench-describe")
    worker.start()
    while (item := described.get()) is not None:
        t1, f = item
        if prev is not None:
            reg.register_features(f, prev)
        latency.append(time.perf_counter() - t1)
        prev = f
    worker.join()
    return time.perf_counter() - t0, latency


def _registrator(weights: str, max_range: float):
    """The node's registrator at ``max_range``; each run sets its own torch threads."""
    from integer_ros.bench.common import node_registrator, voxel_override
    from integer_ros.model.checkpoint import checkpoint_voxel_size

    overrides = [f"data.max_range={max_range}"]
    if weights:
        overrides += [f"model.checkpoint={weights}", *voxel_override(checkpoint_voxel_size(weights))]
    return node_registrator(overrides=overrides)


def run(args: BenchOptions) -> dict:
    import torch

    from integer_ros.bench.common import frame_count

    available = frame_count(args.scan_source) or 12
    data = load_scans(args.scan_source, list(range(available)))
    order = _bounce(len(data.clouds), args.scans or SCANS)
    clouds = [resize(data.clouds[i], args.points) for i in order]
    weights = args.weights.split(",")[0].strip() if args.weights else ""
    saved = torch.get_num_threads()
    regs = {r: _registrator(weights, r) for r in RANGES}
    runs: dict = {}
    try:
        for _ in range(args.repeats + 1):  # the first round warms every way up, untimed
            for max_range in RANGES:
                for name, threads, piped in WAYS:
                    torch.set_num_threads(threads)
                    reg = regs[max_range]
                    wall, lat = (_pipelined(reg, clouds, threads) if piped
                                 else _in_turn(reg, clouds))
                    runs.setdefault((name, max_range), []).append((wall / len(clouds), lat))
    finally:
        torch.set_num_threads(saved)
    rows = []
    for (name, max_range), got in runs.items():
        timed = got[1:]
        rows.append({"way": name, "max_range": max_range,
                     "ms_per_scan": float(np.median([w for w, _ in timed]) * 1e3),
                     "ms_per_scan_runs": [round(w * 1e3, 1) for w, _ in timed],
                     "latency": stats_ms([x for _, lat in timed for x in lat])})
    model = regs[RANGES[0]].cfg.model.checkpoint
    return {"rows": rows, "scans": data.source, "weights": model, "scans_per_run": len(clouds),
            "omp_wait_policy": os.environ.get("OMP_WAIT_POLICY", "(unset)")}


def format_lines(res: dict) -> list[str]:
    lines = [f"pipeline: the register node's loop on {res['scans']}, {res['scans_per_run']} "
             f"scans a run, network {res['weights']}; OMP_WAIT_POLICY {res['omp_wait_policy']}",
             f"{'way':>26} {'range m':>8} {'ms/scan':>8} {'scans/s':>8} {'latency med':>12} "
             f"{'p95':>7} {'vs 1 thread':>12}"]
    base = {r["max_range"]: r["ms_per_scan"] for r in res["rows"] if r["way"] == WAYS[0][0]}
    for r in res["rows"]:
        ms, lat = r["ms_per_scan"], r["latency"]
        lines.append(f"{r['way']:>26} {r['max_range']:>8.0f} {ms:>8.1f} {1e3 / ms:>8.2f} "
                     f"{lat['median_ms']:>12.1f} {lat['p95_ms']:>7.1f} "
                     f"{ms / base[r['max_range']]:>11.2f}x")
    return lines
