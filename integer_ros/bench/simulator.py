"""`bench --sections sim`: ray-casting time per scan of the simulator's sensor presets.

The scene build is excluded (timed apart); ``--scans`` scans per sensor
(:func:`integer_ros.sim.bench.bench_scan`).
"""

from __future__ import annotations

from integer_ros.bench.options import BenchOptions

PRESETS = ("hdl64", "hdl32", "vlp16")


def run(args: BenchOptions) -> dict:
    from integer_ros.sim import load_sim_config
    from integer_ros.sim.bench import bench_scan

    rows = []
    for preset in PRESETS:
        cfg = load_sim_config(None, ["trajectory.source=procedural", "trajectory.frames=50",
                                     f"sensor.preset={preset}"])
        r = bench_scan(cfg, scans=args.scans or 10)
        r["sensor"] = preset
        rows.append(r)
    return {"rows": rows}


def format_lines(res: dict) -> list[str]:
    lines = [f"{'sensor':<8} {'rays':>8} {'points':>8} {'median s':>9} {'max s':>7} "
             f"{'scene build s':>14}"]
    for r in res["rows"]:
        lines.append(f"{r['sensor']:<8} {r['rays']:>8d} {r['points_mean']:>8.0f} "
                     f"{r['median_s']:>9.3f} {r['max_s']:>7.3f} {r['scene_build_s']:>14.2f}")
    return lines
