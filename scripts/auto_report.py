"""Registration method ``auto`` against ``learned`` and FPFH on the pairs of one bag.

    python scripts/auto_report.py BAG [BINS] [MAX_PAIRS_PER_BIN] [PAIR_STRIDE] [--cli] [--set KEY=VALUE ...]
    python scripts/auto_report.py BAG --stream [--cli] [--set KEY=VALUE ...]

Each pair runs ``learned`` and ``auto`` back to back, every scan described afresh, so
their times share the machine's load; the ratio of median times is the cost of ``auto``.
FPFH + SC2-PCR also runs on every pair (untimed), which gives the sweep: RR of ``auto``
and the share of pairs that run FPFH for other ``auto_min_overlap`` /
``auto_min_inliers`` values, from the same numbers (the choice is a pure function of
them; registration/auto.py).  The config is the register node's, or with ``--cli`` the
command line's (the shipped weights at 0.3 m, 5000 samples, 64 runner-up poses);
``--set`` overrides its keys as on the command line (``--set fpfh.voxel_size=0.5``).

``--stream`` times the bag as the register node sees it instead: every scan in bag order
described once on arrival and registered to the one before (its description kept), by
``learned`` and by ``auto`` in turn on each scan; the time of a pair is that scan's
description and registration.  Bags without poses (``/gt/pose``) give the times only.
"""

import argparse
import dataclasses
import time
from pathlib import Path

import numpy as np

from integer_ros.cli.common import registrator_config
from integer_ros.config import RegisterNodeConfig, load_config
from integer_ros.evaluation.metrics import make_pairs, parse_edges, score_pair
from integer_ros.evaluation.replay import load_sequence, method_config
from integer_ros.registration.auto import CHOICES, is_weak, keeps_fpfh
from integer_ros.registration.registrator import Registrator

SWEEP = [(0.4, 100), (0.5, 100), (0.55, 100), (0.5, 30), (0.3, 5), (0.4, 5), (0.5, 5),
         (0.55, 5), (0.6, 5), (0.65, 5)]  # (auto_min_overlap, auto_min_inliers); the node's: 0.5, 5


def config(sets: list[str], cli: bool):
    """``auto``'s config: the register node's, or the command line's with ``cli``."""
    sets = ["registration.method=auto", *sets]
    return registrator_config(None, sets) if cli else load_config(RegisterNodeConfig, None, sets)


def stream(bag: Path, sets: list[str], cli: bool = False) -> None:
    """Consecutive pairs, each scan described once, learned and auto in turn."""
    from integer_ros.errors import BagError
    from integer_ros.evaluation.metrics import MAX_RRE_DEG, MAX_RTE_M
    from integer_ros.geometry import transform_errors
    from integer_ros.io.bag import iter_scans, read_gt_poses

    clouds = list(iter_scans(bag, topic="/points"))
    try:
        stamps, poses = read_gt_poses(bag, topic="/gt/pose")
    except BagError:  # a bag without poses: times only
        stamps, poses = [], []
    by_stamp = {int(s): T for s, T in zip(stamps, poses)}
    T = [by_stamp.get(int(c.stamp_ns)) for c in clouds]
    cfg = config(sets, cli)
    regs = {m: Registrator(method_config(cfg, m, None, False)) for m in ("learned", "auto")}
    for reg in regs.values():
        reg.warm_up()
    prev = dict.fromkeys(regs)
    times = {m: [] for m in regs}
    ok = {m: [] for m in regs}
    ran = []
    for k, cloud in enumerate(clouds):
        for m, reg in regs.items():
            t0 = time.perf_counter()
            cur = reg.describe(cloud.points)
            if prev[m] is not None:
                r = reg.register_features(cur, prev[m])
                times[m].append(time.perf_counter() - t0)
                if m == "auto":
                    ran.append("auto_fallback" in r.timings_ms)
                if T[k] is not None and T[k - 1] is not None:
                    rre, rte = transform_errors(r.T_target_source,
                                                np.linalg.inv(T[k - 1]) @ T[k])
                    ok[m].append(rre < MAX_RRE_DEG and rte < MAX_RTE_M)
            prev[m] = cur
    t_l, t_a = np.median(times["learned"]), np.median(times["auto"])
    print(f"{bag}: {len(times['auto'])} consecutive pairs")
    for m in regs:
        rr = f", RR {100 * np.mean(ok[m]):.1f} %" if ok[m] else ""
        print(f"{m:8s} median {1e3 * np.median(times[m]):.0f} ms/pair, p95 "
              f"{1e3 * np.percentile(times[m], 95):.0f} ms{rr}")
    print(f"median s/pair: learned {t_l:.3f}, auto {t_a:.3f}, ratio {t_a / t_l:.2f}; "
          f"FPFH ran on {100 * np.mean(ran):.0f} % of pairs")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("bag", type=Path)
    p.add_argument("bins", nargs="?", default="5,10,20,30,40,50")
    p.add_argument("per_bin", nargs="?", type=int, default=6, metavar="MAX_PAIRS_PER_BIN")
    p.add_argument("stride", nargs="?", type=int, default=3, metavar="PAIR_STRIDE")
    p.add_argument("--stream", action="store_true", help="consecutive pairs, as the node")
    p.add_argument("--cli", action="store_true",
                   help="the command line's config instead of the register node's")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    args = p.parse_args()
    if args.stream:
        return stream(args.bag, args.set, args.cli)
    edges = parse_edges(args.bins)
    clouds, T, _ = load_sequence(args.bag, "/points", "/gt/pose")
    pairs = make_pairs(T, edges, args.stride, args.per_bin)
    cfg = config(args.set, args.cli)
    auto = Registrator(cfg)
    learned = Registrator(method_config(cfg, "learned", None, False))
    rows = []
    for k, p in enumerate(pairs):
        src, tgt = clouds[p.source].points, clouds[p.target].points
        t0 = time.perf_counter()
        r_l = learned.register(src, tgt)
        t_l = time.perf_counter() - t0
        t0 = time.perf_counter()
        s, t = auto.describe(src), auto.describe(tgt)
        r_a = auto.register_features(s, t)
        t_a = time.perf_counter() - t0
        r_f = auto.register_classical(s, t)
        kp = auto.keypoint_overlap(s, t)
        choice = auto.choice_overlap(s, t, kp)
        for r in (r_f, r_l):
            r.overlap, r.choice_overlap = kp(r.T_target_source), choice(r.T_target_source)
        ok = [score_pair(p, r.T_target_source, r.converged, r.num_inliers, 0.0).success
              for r in (r_l, r_a, r_f)]
        rows.append((p.bin, r_l, r_f, ok, t_l, t_a, r_a.path))
        print(f"pair {k + 1}/{len(pairs)} bin {p.bin}: learned {ok[0]} auto {ok[1]} "
              f"({r_a.path}) fpfh {ok[2]}  {t_l:.2f} s / {t_a:.2f} s", flush=True)
    report(rows, edges, cfg)


def _rr(bins, ok, n_bins):
    return [100.0 * np.mean([o for b, o in zip(bins, ok) if b == i]) for i in range(n_bins)]


def report(rows, edges, cfg):
    n = len(edges) - 1
    bins = [r[0] for r in rows]
    for name, col in (("learned", 0), ("auto", 1), ("fpfh", 2)):
        rr = _rr(bins, [r[3][col] for r in rows], n)
        print(f"{name:8s} RR per bin " + " ".join(f"{x:5.1f}" for x in rr)
              + f" | mRR {np.mean(rr):5.1f}")
    t_l = np.median([r[4] for r in rows])
    t_a = np.median([r[5] for r in rows])
    ran = np.mean([is_weak(r[1], cfg.registration) for r in rows])
    print(f"median s/pair: learned {t_l:.2f}, auto {t_a:.2f}, ratio {t_a / t_l:.2f}; "
          f"FPFH ran on {100 * ran:.0f} % of pairs")
    for thr_o, thr_i in SWEEP:
        r = dataclasses.replace(cfg.registration, auto_min_overlap=thr_o,
                                auto_min_inliers=thr_i)
        runs = sum(is_weak(r_l, r) for _b, r_l, *_ in rows)
        for choice in CHOICES:
            ok = [o[2] if keeps_fpfh(r_l, r_f, r, choice) else o[0]
                  for _b, r_l, r_f, o, *_ in rows]
            rr = _rr(bins, ok, n)
            print(f"auto_min_overlap {thr_o:.2f} auto_min_inliers {thr_i:3d}, choice by "
                  f"{choice:16s}: RR " + " ".join(f"{x:5.1f}" for x in rr)
                  + f" | mRR {np.mean(rr):5.1f} | FPFH on {100 * runs / len(rows):.0f} %")


if __name__ == "__main__":
    main()
