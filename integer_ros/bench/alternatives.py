"""`bench --sections alternatives`: the learned path against classical registration.

Methods (all through :class:`~integer_ros.registration.registrator.Registrator`, so each one is what
``integer-ros evaluate --compare`` scores):

  fpfh+ransac     FPFH + Open3D's feature RANSAC (100k iterations, the reference baseline)
  fpfh+sc2pcr     FPFH + SC2-PCR
  learned+sc2pcr  the student network (shipped weights, else random: see ``weights``)
  register node   the register node's registrator (``RegisterNodeConfig``: the coarse50
                  student, 1200 samples, the 40 m crop, ``auto``) at its own torch thread
                  count (``model.num_threads``, one per stage; the pair's two scans
                  described at once, ``model.parallel_pair``); the bench's is restored
  node, in turn   the same with ``model.parallel_pair: false``: the scans one after the other

Pairs 5-10 m apart: real KITTI frames ``REAL_GAP`` apart (~0.75 m per frame, no ground
truth, so no success column), or simulated pairs picked by
:func:`~integer_ros.evaluation.metrics.make_pairs` in the [5, 10) m bin, scored with
:func:`~integer_ros.evaluation.metrics.score_pair` (RTE < 2 m, RRE < 5 deg).  Time per pair is
``register(source, target)`` from raw scans (both scans described); ``x learned`` is the
ratio of a method's median time to the learned path's on the same device (Open3D's RANSAC
runs on the CPU only: in the cuda column its CPU time is set against the learned path's
cuda time); the last line says how many times the node's time per pair RANSAC takes.
"""

from __future__ import annotations

import time

import numpy as np

from integer_ros.bench.common import (
    bench_registrator,
    consecutive,
    devices,
    frame_count,
    load_scans,
    node_registrator,
    resize,
    resolve_source,
    sim_config,
    stats_ms,
    synchronize,
)
from integer_ros.bench.options import BenchOptions

METHODS = ("fpfh-ransac", "fpfh", "learned")  # rows named as evaluate --compare names them
NODE_ROW = "register node"
NODE_IN_TURN = "node, in turn"  # model.parallel_pair off: the baseline of the row above
NODE_ROWS = {NODE_ROW: [], NODE_IN_TURN: ["model.parallel_pair=false"]}
REAL_GAP = 8  # ~6 m between real KITTI frames
SIM_STRIDE = 8  # simulated pairs start every 8th frame (~8 m): distinct places


def pick_pairs(source: str, count: int, points: int):
    """``(scans by frame, [(target frame, source frame, TestPair or None)], description)``."""
    kind, _ = resolve_source(source)
    if kind == "real":
        available = frame_count(kind)
        n = max(1, min(count, available - REAL_GAP))
        picks = [(*consecutive(k, REAL_GAP, available), None) for k in range(n)]
    else:
        from integer_ros.evaluation.metrics import make_pairs
        from integer_ros.sim import build_trajectory

        poses = build_trajectory(sim_config()).poses  # the drive load_scans simulates
        found = make_pairs(poses, (5.0, 10.0), stride=SIM_STRIDE)[:max(1, count)]
        picks = [(p.target, p.source, p) for p in found]
    frames = sorted({f for t, s, _ in picks for f in (t, s)})
    scans = load_scans(kind, frames)
    clouds = {f: resize(c, points, seed=f) for f, c in zip(scans.frames, scans.clouds)}
    return clouds, picks, scans.source


def bench_method(method: str, device: str, clouds, picks, repeats: int) -> dict:
    """Time per pair (every pair ``repeats`` times) and success where the truth is known."""
    import torch

    from integer_ros.evaluation.metrics import score_pair

    saved = torch.get_num_threads()  # the node's registrator sets its own: restored after
    if method in NODE_ROWS:
        reg = node_registrator(device, NODE_ROWS[method])
        weights = reg.cfg.model.checkpoint
    else:
        reg, weights = bench_registrator(device, method)
    threads = torch.get_num_threads()
    times, scored = [], []
    reg.register(clouds[picks[0][1]], clouds[picks[0][0]])  # warm-up (imports, allocations)
    for _ in range(max(1, repeats)):
        for tgt, src, pair in picks:
            synchronize(device)
            t0 = time.perf_counter()
            res = reg.register(clouds[src], clouds[tgt])
            synchronize(device)
            times.append(time.perf_counter() - t0)
            if pair is not None and len(scored) < len(picks):
                scored.append(score_pair(pair, res.T_target_source, res.converged,
                                         res.num_inliers, res.timings_ms.get("total", 0.0)))
    torch.set_num_threads(saved)
    out = {**stats_ms(times), "weights": weights, "method_used": res.method,
           "torch_threads": threads}
    if scored:
        ok = [o for o in scored if o.success]
        out.update(success=len(ok), scored=len(scored),
                   rre_deg=float(np.mean([o.rre_deg for o in ok])) if ok else float("nan"),
                   rte_m=float(np.mean([o.rte_m for o in ok])) if ok else float("nan"))
    return out


def run(args: BenchOptions) -> dict:
    from integer_ros.evaluation.replay import ROW_NAMES

    clouds, picks, scans = pick_pairs(args.scan_source, getattr(args, "pairs", 3), args.points)
    devs = devices()
    rows = []
    for method in (*METHODS, *NODE_ROWS):
        # FPFH and Open3D's RANSAC run on the CPU whatever the torch device
        row_devs = devs if method != "fpfh-ransac" else ["cpu"]
        rows.append({"method": ROW_NAMES.get(method, method),
                     **{d: bench_method(method, d, clouds, picks, args.repeats)
                        for d in row_devs}})
    named = {r["method"]: r for r in rows}
    learned, ransac, node = (named[ROW_NAMES["learned"]], named[ROW_NAMES["fpfh-ransac"]],
                             named[NODE_ROW])
    for r in rows:
        for d in devs:  # a CPU-only method is compared with the learned path on each device
            own = r[d] if d in r else r["cpu"]
            key = "x_learned" if d in r else f"x_learned_{d}"
            own[key] = own["median_ms"] / learned[d]["median_ms"]
    return {"rows": rows, "devices": devs, "scans": scans,
            "pairs": [{"target": t, "source": s,
                       "distance_m": None if p is None else p.distance} for t, s, p in picks],
            "weights": learned["cpu"]["weights"], "node_weights": node["cpu"]["weights"],
            "node_threads": node["cpu"]["torch_threads"],
            "ransac_over_node": ransac["cpu"]["median_ms"] / node["cpu"]["median_ms"],
            "ransac_over_node_in_turn": (ransac["cpu"]["median_ms"]
                                         / named[NODE_IN_TURN]["cpu"]["median_ms"]),
            "points_mean": float(np.mean([len(c) for c in clouds.values()]))}


def format_lines(res: dict) -> list[str]:
    devs = res["devices"]
    dist = [p["distance_m"] for p in res["pairs"]]
    where = (f"{min(dist):.1f}-{max(dist):.1f} m apart" if None not in dist
             else f"{REAL_GAP} frames apart (~{0.75 * REAL_GAP:.0f} m), no ground truth")
    lines = [f"alternatives: {len(res['pairs'])} pairs of {res['scans']}, {where}, "
             f"{res['points_mean']:.0f} points per scan; learned weights: {res['weights']}",
             f"{'method':<16}" + "".join(f" {d + ' med ms':>13} {d + ' p95 ms':>13} "
                                         f"{'x learned':>9}" for d in devs)
             + f" {'success':>8} {'RRE deg':>8} {'RTE m':>7}"]
    for r in res["rows"]:
        line = f"{r['method']:<16}"
        for d in devs:
            line += (f" {r[d]['median_ms']:>13.1f} {r[d]['p95_ms']:>13.1f} "
                     f"{r[d]['x_learned']:>9.2f}" if d in r else
                     f" {'(cpu)':>13} {'':>13} {r['cpu'][f'x_learned_{d}']:>9.2f}")
        c = r["cpu"]
        line += (f" {c['success']:>4d}/{c['scored']:<3d} {c['rre_deg']:>8.2f} {c['rte_m']:>7.2f}"
                 if "scored" in c else f" {'n/a':>8} {'-':>8} {'-':>7}")
        lines.append(line)
    lines.append(f"FPFH + RANSAC takes {res['ransac_over_node']:.1f}x the register node's time "
                 f"per pair (CPU; the node's network {res['node_weights']}, "
                 f"{res['node_threads']} torch thread(s)); "
                 f"{res['ransac_over_node_in_turn']:.1f}x with the scans described in turn")
    return lines
