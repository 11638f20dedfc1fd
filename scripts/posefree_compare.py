"""Several weights scored pose-free on one bag without poses: agreement with FPFH +
SC2-PCR + ICP references, RR per time-gap bin and mRR (the scoring of
`integer-ros adapt-experiment`), with the range crop derived from the bag; each network
at the voxel size its checkpoint records (else the one derived from the bag).

    python scripts/posefree_compare.py BAG default,narrow,turned [--per-bin 12] [--threads 2] \
        [--set data.level=false] [--reference chained]

``--reference chained``: the references of the same pairs go through the consecutive
scans between them (each link FPFH + SC2-PCR + ICP, composed, then ICP of the pair;
integer_ros/train/adapt/posefree.py), so they do not rest on any method's far pairs, and
``fpfh`` (FPFH + SC2-PCR, no ICP) can be one of the scored rows.
"""

from __future__ import annotations

import argparse
from pathlib import Path


def posefree_scores(bag: Path, weights: list[str], per_bin: int = 12, threads: int = 2,
                    sets: list[str] = (), chained: bool = False, log=print) -> dict:
    """``{weights: score}`` (``score["bins"][bin]["rr"]``, ``score["mrr"]``) of each of
    ``weights`` (bundled names, checkpoint paths or ``fpfh``) on ``bag``, against FPFH +
    SC2-PCR + ICP references (``chained``: through the consecutive scans); what it
    derives and scores goes to ``log``."""
    from integer_ros.bench.common import voxel_override
    from integer_ros.model.checkpoint import checkpoint_voxel_size, resolve_checkpoint
    from integer_ros.ros.tools.adapt_experiment import (
        _registrator,
        posefree_references,
        score_posefree,
    )
    from integer_ros.train.adapt.posefree import score_reference
    from integer_ros.train.adapt.settings import bag_settings

    settings = bag_settings(bag)
    log(settings.describe())
    registration = ("data", "sc2pcr", "matching", "registration", "fpfh")
    overrides = [o for o in settings.overrides() if o.split(".")[0] in registration]
    overrides.append(f"model.num_threads={threads}")
    ref, through = posefree_references(bag, per_bin, overrides, "time", chained)
    if through is not None:
        log(through.summary())
        ref = through.reference
    overrides += list(sets)  # the references stay FPFH + SC2-PCR + ICP of the bag's settings
    scores = {}
    for w in weights:
        if w == "fpfh":
            fpfh = _registrator(Path(), [*overrides, "registration.method=fpfh"], "fpfh")
            scores[w] = score_reference(fpfh, ref)  # FPFH whatever --set says of the method
            log(f"scored fpfh: mRR {scores[w]['mrr']:.1f}")
            continue
        # a network is scored on the voxels it was trained at, where its checkpoint says
        edge = voxel_override(checkpoint_voxel_size(w))
        scores.update(score_posefree({w: resolve_checkpoint(w)}, ref, overrides + edge, log))
    return scores


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("bag")
    p.add_argument("weights", help="comma list: bundled names or checkpoint paths")
    p.add_argument("--per-bin", type=int, default=12, help="pairs per time-gap bin")
    p.add_argument("--threads", type=int, default=2, help="torch threads")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="a config override of the scored registrations (repeatable)")
    p.add_argument("--reference", choices=("direct", "chained"), default="direct",
                   help="references registered directly, or through the scans between")
    args = p.parse_args()
    scores = posefree_scores(Path(args.bag), [w for w in args.weights.split(",") if w],
                             args.per_bin, args.threads, args.set,
                             args.reference == "chained")
    bins = list(next(iter(scores.values()))["bins"])
    print("| weights | " + " | ".join(bins) + " | mRR |")
    for name, s in scores.items():
        print(f"| {name} | " + " | ".join(f"{s['bins'][b]['rr']:.1f}" for b in bins)
              + f" | {s['mrr']:.1f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
