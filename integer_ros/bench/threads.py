"""`bench --sections threads`: one registration from the main thread and from a worker.

Why the nodes run their loop in the main thread (integer_ros/ros/spin.py): on the 2-core
CPU of this project, torch's two-thread kernels called from a Python worker thread ran
~3x slower than the same calls from the main thread, and one thread ran alike in both.
This section repeats that measurement for each thread count: ``describe`` of one scan
and ``register`` (describe the other scan, match, SC2-PCR) of consecutive real pairs,
called from the main thread, then from a ``threading.Thread``.
"""

from __future__ import annotations

import threading
import time

from integer_ros.bench.common import (
    bench_registrator,
    consecutive,
    frame_count,
    load_scans,
    resize,
    stats_ms,
)
from integer_ros.bench.options import BenchOptions

CALLERS = ("main", "worker")


def _times(reg, scans, repeats: int) -> dict:
    """describe and register seconds of ``repeats`` pairs (one untimed first)."""
    describe, register = [], []
    for k in range(repeats + 1):
        src, tgt = scans[2 * k], scans[2 * k + 1]
        t0 = time.perf_counter()
        a = reg.describe(src)
        t1 = time.perf_counter()
        reg.register_features(a, reg.describe(tgt))
        t2 = time.perf_counter()
        if k:
            describe.append(t1 - t0)
            register.append(t2 - t1)
    return {"describe": stats_ms(describe), "register": stats_ms(register)}


def _in_worker(fn):
    out: list = []
    th = threading.Thread(target=lambda: out.append(fn()), name="bench-worker")
    th.start()
    th.join()
    return out[0]


def run(args: BenchOptions) -> dict:
    import torch

    saved = torch.get_num_threads()
    counts = sorted({1, max(1, args.threads or saved)})
    available = frame_count(args.scan_source)
    frames = [f for k in range(args.repeats + 1) for f in consecutive(k, 1, available)]
    data = load_scans(args.scan_source, frames)
    clouds = [resize(c, args.points) for c in data.clouds]
    rows = []
    try:
        for n in counts:
            torch.set_num_threads(n)
            reg, weights = bench_registrator("cpu", overrides=[f"model.num_threads={n}"])
            row = {"threads": n, "main": _times(reg, clouds, args.repeats)}
            row["worker"] = _in_worker(lambda: _times(reg, clouds, args.repeats))
            rows.append(row)
    finally:
        torch.set_num_threads(saved)
    return {"rows": rows, "weights": weights, "scans": data.source}


def format_lines(res: dict) -> list[str]:
    lines = [f"threads: {res['scans']}; Registrator.describe / describe+match+SC2-PCR per "
             f"pair, from the main thread and from a worker thread; weights: {res['weights']}",
             f"{'threads':>7} {'caller':>7} {'describe med':>13} {'p95':>7} "
             f"{'register med':>13} {'p95':>7} {'describe vs main':>17}"]
    for r in res["rows"]:
        base = r["main"]["describe"]["median_ms"]
        for c in CALLERS:
            d, g = r[c]["describe"], r[c]["register"]
            lines.append(f"{r['threads']:>7d} {c:>7} {d['median_ms']:>13.1f} {d['p95_ms']:>7.1f} "
                         f"{g['median_ms']:>13.1f} {g['p95_ms']:>7.1f} "
                         f"{d['median_ms'] / base:>16.2f}x")
    return lines
