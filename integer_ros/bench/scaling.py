"""`bench --sections scaling`: total register cost against scan size.

Two consecutive scans (real when present) are resized to each size with
:func:`~.common.resize` (a random subset below the scan's size; above it, the scan plus
jittered copies of its points, so new points lie on the same surfaces).  The table gives
the voxels (0.3 m) each scan keeps, the median / p95 of ``Registrator.register`` and the
median per 1000 voxels of the pair: a flat ``ms/1k vox`` column means linear cost.
Matching and SC2-PCR work on ``matching.num_samples`` samples whatever the size, so they
add a constant, and duplicated points above the native size add few voxels.
"""

from __future__ import annotations

import numpy as np

from integer_ros.bench.common import (
    bench_registrator,
    devices,
    load_scans,
    parse_sizes,
    resize,
    time_runs,
)
from integer_ros.bench.options import BenchOptions

SIZES = (30_000, 60_000, 120_000, 250_000)


def bench_device(device: str, sizes: list[int], repeats: int, source: str) -> dict:
    """Per size: points, voxels per scan, ``stats_ms`` of one registration."""
    from integer_ros.model.sparse.tensor import voxelize_fast
    from integer_ros.registration.preprocess import prepare_points

    reg, weights = bench_registrator(device)
    scans = load_scans(source, [0, 1])
    d = reg.cfg.data
    out = []
    for n in sizes:
        src, tgt = (resize(c, n, seed=k) for k, c in enumerate(scans.clouds[::-1]))
        kept = [prepare_points(p, d.min_range, d.max_range, d.max_points) for p in (src, tgt)]
        voxels = [len(voxelize_fast(p, d.voxel_size)[0]) for p in kept]  # what the net sees
        stats, _ = time_runs(lambda _k: reg.register(src, tgt), repeats, device)
        per_k = stats["median_ms"] / (sum(voxels) / 1000.0)
        out.append({"points": n, "voxels": float(np.mean(voxels)), **stats,
                    "ms_per_1k_voxels": per_k})
    return {"rows": out, "weights": weights, "scans": scans.source}


def run(args: BenchOptions) -> dict:
    sizes = parse_sizes(getattr(args, "sizes", None), SIZES)
    per_dev = {dev: bench_device(dev, sizes, args.repeats, args.scan_source)
               for dev in devices()}
    first = next(iter(per_dev.values()))
    rows = [{"points": r["points"], "voxels": r["voxels"],
             **{dev: {k: v for k, v in res["rows"][i].items() if k not in ("points", "voxels")}
                for dev, res in per_dev.items()}}
            for i, r in enumerate(first["rows"])]
    return {"rows": rows, "devices": list(per_dev), "weights": first["weights"],
            "scans": first["scans"]}


def format_lines(res: dict) -> list[str]:
    devs = res["devices"]
    lines = [f"scaling: {res['scans']} resized; Registrator.register per pair; "
             f"weights: {res['weights']}",
             f"{'points':>8} {'voxels':>8}" + "".join(
                 f" {d + ' med ms':>13} {d + ' p95 ms':>13} {d + ' ms/1k vox':>15}"
                 for d in devs)]
    for r in res["rows"]:
        lines.append(f"{r['points']:>8d} {r['voxels']:>8.0f}" + "".join(
            f" {r[d]['median_ms']:>13.1f} {r[d]['p95_ms']:>13.1f} "
            f"{r[d]['ms_per_1k_voxels']:>15.2f}" for d in devs))
    return lines
