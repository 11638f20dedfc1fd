"""Per pair of a bag without poses: what ``auto`` sees and what it chooses.

    python scripts/auto_pairs.py BAG [WEIGHTS] [--per-bin 12] [--set KEY=VALUE] [--reference chained]

The pairs and FPFH + SC2-PCR + ICP references of ``scripts/posefree_compare.py`` (the
bag's derived settings); per pair the learned result (inliers, keypoint overlap, the
overlap of the scans' points at ``registration.auto_score_voxel``), the FPFH result's
overlaps, whether each agrees with the reference (2 m / 5 deg) and which pose ``auto``
keeps. The last lines give the overlaps of the right and the wrong learned poses, and
the agreement (RR per time bin, mRR) that ``auto`` would reach with other
``auto_min_overlap`` values and each choice of auto.CHOICES (the points, the points
confirmed by the keypoints, the keypoints alone), from the same results (the choice is a
pure function of them; registration/auto.py).
``--reference chained``: the references through the consecutive scans between the two
(posefree_compare.py's option).
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

import numpy as np


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("bag")
    p.add_argument("weights", nargs="?", default="coarse50")
    p.add_argument("--per-bin", type=int, default=12)
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--reference", choices=("direct", "chained"), default="direct")
    args = p.parse_args()

    from integer_ros.bench.common import voxel_override
    from integer_ros.geometry import transform_errors
    from integer_ros.model.checkpoint import checkpoint_voxel_size, resolve_checkpoint
    from integer_ros.registration.auto import is_weak
    from integer_ros.ros.tools.adapt_experiment import _registrator, posefree_references
    from integer_ros.train.adapt.posefree import RR_ROT_DEG, RR_TRANS_M
    from integer_ros.train.adapt.settings import bag_settings

    bag = Path(args.bag)
    keys = ("data", "sc2pcr", "matching", "registration", "fpfh")
    overrides = [o for o in bag_settings(bag).overrides() if o.split(".")[0] in keys]
    overrides.append("model.num_threads=2")
    ref, chained = posefree_references(bag, args.per_bin, overrides, "time",
                                       args.reference == "chained")
    ref = ref if chained is None else chained.reference
    overrides += args.set + voxel_override(checkpoint_voxel_size(args.weights))
    auto = _registrator(resolve_checkpoint(args.weights), overrides + [
        "registration.method=auto"])
    r = auto.cfg.registration
    scans = {k: auto.describe(c) for k, c in ref.clouds.items()}
    print("bin pair      learned: ok inliers kp-ovl pts-ovl | fpfh: ok kp-ovl pts-ovl | auto")
    rows = []
    for (i, j), T_ref, b in zip(ref.pairs, ref.T_ref, ref.bins):
        s, t = scans[i], scans[j]
        kept = auto.register_features(s, t)
        auto.method = "learned"
        learned = auto.register_features(s, t)
        auto.method = "auto"
        fpfh = auto.register_classical(s, t)
        kp = auto.keypoint_overlap(s, t)
        pts = auto.choice_overlap(s, t, kp)
        for res in (learned, fpfh):
            res.overlap, res.choice_overlap = kp(res.T_target_source), pts(res.T_target_source)

        def ok(res):
            rre, rte = transform_errors(np.asarray(res.T_target_source), T_ref)
            return bool(rre < RR_ROT_DEG and rte < RR_TRANS_M)

        row = dict(learned=learned, fpfh=fpfh, bin=b, ok=ok(learned), inliers=learned.num_inliers,
                   weak=is_weak(learned, r), kp=learned.overlap, pts=learned.choice_overlap,
                   f_ok=ok(fpfh), f_kp=fpfh.overlap, f_pts=fpfh.choice_overlap,
                   a_ok=ok(kept), path=kept.path)
        rows.append(row)
        mark = {True: "+", False: "-"}
        print(f"{b:3d} {i:3d}->{j:<3d}          {mark[row['ok']]} {row['inliers']:7d} "
              f"{row['kp']:6.3f} {row['pts']:7.3f} |       {mark[row['f_ok']]} "
              f"{row['f_kp']:6.3f} {row['f_pts']:7.3f} | {mark[row['a_ok']]} {row['path']}",
              flush=True)
    for name, sel in (("right", [x for x in rows if x["ok"]]),
                      ("wrong", [x for x in rows if not x["ok"]])):
        if sel:
            print(f"learned poses {name} ({len(sel)}): keypoint overlap "
                  f"{min(x['kp'] for x in sel):.3f}-{max(x['kp'] for x in sel):.3f}, "
                  f"points {min(x['pts'] for x in sel):.3f}-{max(x['pts'] for x in sel):.3f}")
    missed = [x for x in rows if not x["ok"] and not x["weak"]]
    print(f"wrong learned poses not weak: {len(missed)}, keypoint overlap "
          + ", ".join(f"{x['kp']:.3f}" for x in missed))
    print(f"auto agrees on {sum(x['a_ok'] for x in rows)} of {len(rows)} pairs; "
          f"FPFH ran on {sum(x['weak'] for x in rows)}")
    sweep(rows, r)
    return 0


SWEEP = (0.4, 0.5, 0.55, 0.6, 0.65)


def sweep(rows, r) -> None:
    """Agreement of ``auto`` for other weakness thresholds and each choice."""
    from integer_ros.registration.auto import CHOICES, is_weak, keeps_fpfh

    n_bins = max(x["bin"] for x in rows) + 1
    for thr in SWEEP:
        cfg = dataclasses.replace(r, auto_min_overlap=thr)
        ran = sum(is_weak(x["learned"], cfg) for x in rows)
        for choice in CHOICES:
            ok = [x["f_ok"] if keeps_fpfh(x["learned"], x["fpfh"], cfg, choice)
                  else x["ok"] for x in rows]
            rr = [100.0 * np.mean([o for x, o in zip(rows, ok) if x["bin"] == b])
                  for b in range(n_bins)]
            print(f"auto_min_overlap {thr:.2f}, choice by {choice:16s}: RR "
                  + " / ".join(f"{v:.1f}" for v in rr)
                  + f" | mRR {np.mean(rr):.1f} | FPFH on {ran} of {len(rows)}")


if __name__ == "__main__":
    raise SystemExit(main())
