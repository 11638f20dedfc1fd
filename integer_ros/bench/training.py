"""`bench --sections train`: time per teacher-student step and per FGCM pass.

Builds :class:`~integer_ros.train.step.TeacherStudentStep` from
``config/train_kitti.yaml`` (its widths, FGC / PBSA / ABCont / MDS settings) around the
bench network (:func:`~.common.bench_model`: shipped weights, else a seeded random one)
and runs ``--repeats`` steps on consecutive-scan pairs (``--gap`` frames apart), each scan
thinned as the offline frame store keeps it (``frames.store_voxel_size``).  Reported from
:class:`~integer_ros.train.optim.StepStats`: ``seconds`` (the whole step), FGCM pass 1
(teacher) and pass 2 (PBSA-adapted teacher), next to the paper's 0.75 s per FGCM pass on
a GPU.  No warm-up step: the first step is timed too (use ``--repeats`` >= 3).
FGC's iteration count depends on how many inliers the teacher finds, so random weights
make FGCM cheaper than trained ones; ``fgc_iters`` is reported for that reason.
"""

from __future__ import annotations

import numpy as np

from integer_ros.bench.common import (
    bench_model,
    consecutive,
    devices,
    frame_count,
    load_scans,
    repo_file,
    resize,
    stats_ms,
)
from integer_ros.bench.options import BenchOptions

PAPER_FGCM_S = 0.75  # METHOD.md: one FGCM pass on a GPU
MAX_PAIRS = 8  # distinct pairs; later steps reuse them


def _pairs(cfg, source: str, points: int, gap: int, count: int):
    from integer_ros.train.adapt import thin_scan
    from integer_ros.train.data import ScanPair

    available = frame_count(source)
    picks = [consecutive(k, gap, available) for k in range(max(1, min(count, MAX_PAIRS)))]
    frames = sorted({f for p in picks for f in p})
    scans = load_scans(source, frames)
    clouds = {f: thin_scan(resize(c, points, seed=f), cfg.data, cfg.frames.store_voxel_size)
              for f, c in zip(frames, scans.clouds)}
    pairs = [ScanPair(clouds[s], clouds[t]) for t, s in picks]
    return pairs, scans.source, float(np.mean([len(c) for c in clouds.values()]))


def bench_device(device: str, repeats: int, points: int, source: str, gap: int) -> dict:
    """Statistics of ``repeats`` teacher-student steps on ``device``."""
    import torch

    from integer_ros.train.config import load_train_config
    from integer_ros.train.step import TeacherStudentStep

    cfg = load_train_config(repo_file("config", "train_kitti.yaml"))
    model, mcfg, weights = bench_model(device, seed=cfg.seed)
    ts = TeacherStudentStep.from_model(cfg, model, torch.device(device))
    ts.model_cfg = mcfg
    pairs, scans, kept = _pairs(cfg, source, points, gap, repeats)
    stats = [ts.step([pairs[k % len(pairs)]], gap=gap) for k in range(max(1, repeats))]

    def col(name: str) -> list[float]:
        return [getattr(s, name) for s in stats if np.isfinite(getattr(s, name))]

    rows = {"step": stats_ms(col("seconds")), "fgcm pass 1": stats_ms(col("fgc_time_pass1"))}
    if col("fgc_time_pass2"):
        rows["fgcm pass 2"] = stats_ms(col("fgc_time_pass2"))
    extra = {"fgc_iters_pass1": float(np.median(col("fgc_iters_pass1"))),
             "teacher_inliers": float(np.median(col("teacher_inliers")))}
    return {"rows": rows, "extra": extra, "weights": weights, "scans": scans,
            "points_per_scan": kept, "widths": [list(mcfg.channels), list(mcfg.tr_channels)],
            "fgc_num_samples": cfg.fgc.num_samples}


def run(args: BenchOptions) -> dict:
    gap = getattr(args, "gap", 1)
    per_dev = {dev: bench_device(dev, args.repeats, args.points, args.scan_source, gap)
               for dev in devices()}
    first = next(iter(per_dev.values()))
    rows = [{"what": name, "paper_gpu_s": PAPER_FGCM_S if name.startswith("fgcm") else None,
             **{dev: r["rows"].get(name) for dev, r in per_dev.items()}}
            for name in first["rows"]]
    return {"rows": rows, "devices": list(per_dev), "gap": gap,
            **{k: first[k] for k in ("weights", "scans", "points_per_scan", "widths",
                                     "fgc_num_samples")},
            "extra": {dev: r["extra"] for dev, r in per_dev.items()}}


def format_lines(res: dict) -> list[str]:
    devs = res["devices"]
    lines = [f"train: teacher-student steps (config/train_kitti.yaml, widths "
             f"{res['widths'][0]}/{res['widths'][1]}, FGC {res['fgc_num_samples']} samples) "
             f"on {res['scans']}, gap {res['gap']}, {res['points_per_scan']:.0f} points per "
             f"thinned scan; weights: {res['weights']}",
             f"{'':<12}" + "".join(f" {d + ' med s':>11} {d + ' p95 s':>11}" for d in devs)
             + f" {'paper GPU s':>12}"]
    for r in res["rows"]:
        line = f"{r['what']:<12}" + "".join(
            f" {r[d]['median_ms'] / 1e3:>11.2f} {r[d]['p95_ms'] / 1e3:>11.2f}" if r[d] else
            f" {'-':>11} {'-':>11}" for d in devs)
        if r["paper_gpu_s"] is not None:
            line += f" {r['paper_gpu_s']:>12.2f}"
        lines.append(line)
    if not any(r["what"] == "fgcm pass 2" for r in res["rows"]):
        lines.append("fgcm pass 2: not run (PBSA found nothing to adapt on: pass 1 labels)")
    for d in devs:
        e = res["extra"][d]
        lines.append(f"{d}: median FGC iterations (pass 1) {e['fgc_iters_pass1']:.0f}, "
                     f"teacher inliers {e['teacher_inliers']:.0f}")
    return lines
