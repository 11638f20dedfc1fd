"""Candidate weights against the shipped ones on every validation set, one table.

    python scripts/validate_weights.py RUN/student.pt[,RUN2/student.pt...] \
        [--sets val,sim06,sim06_turned,os128,wide,robot,real] [--max-pairs-per-bin N] \
        [--set KEY=VALUE ...] [--data DIR]

The sets are the validation sets of docs/RESULTS.md (`bash scripts/make_eval_data.sh`
makes them under DIR, default data/): the drives 06 + 07 (``val``), the auto table's
simulated sets and the real wide-FOV scans scored pose-free against chained references
(``real``). The test split and the held-out sets are not among them: weights are chosen
here, then scored there. A set whose bag is missing is skipped with the command that makes
it. Each weights file is scored as ``learned@W`` (one description per scan, the command
line's defaults plus ``--set``), the shipped weights as ``learned``; per set the RR per bin
and mRR of each, and the mRR difference to the shipped weights.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BINS_WIDE = ["--bins", "0.5,1.5,3,5,8"]
# name -> (bags relative to the data root, evaluate arguments, pairs per bin: None, all);
# "real" is scored pose-free
SETS = {
    "val": (["bags/sim06", "bags/sim07"], ["--pair-stride", "5"], None),
    "sim06": (["eval/bag_sim06"], ["--pair-stride", "3"], 12),
    "sim06_turned": (["eval/bag_sim06_turned"], ["--pair-stride", "3"], 12),
    "os128": (["eval/bag_os128"], ["--pair-stride", "3"], 12),
    "wide": (["eval/bag_wide"], [*BINS_WIDE, "--pair-stride", "2"], 12),
    "robot": (["eval/bag_robot"], [*BINS_WIDE, "--pair-stride", "2"], 12),
    "real": (["bags/balm_all"], [], 12),
}
MAKES = {"val": "split", "real": "real"}  # make_eval_data.sh WHAT of each set, else eval


def _run(cmd: list[str]) -> None:
    """Runs ``cmd``; on failure its output and the command go to stderr, and it raises."""
    done = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
    if done.returncode != 0:
        sys.stderr.write(done.stdout + done.stderr)
        raise SystemExit(f"failed ({done.returncode}): {' '.join(cmd)}")


def _posed(bags: list[Path], args: list[str], weights: list[str], sets: list[str],
           python: str) -> list[tuple[list[float], float]]:
    """(RR per bin, mRR) of the shipped weights, then of each of ``weights``."""
    compare = ",".join(["learned", *(f"learned@{w}" for w in weights)])
    with tempfile.TemporaryDirectory() as out:
        cmd = [python, "-m", "integer_ros", "evaluate", *map(str, bags), *args,
               "--compare", compare, "--out", out, "--quiet"]
        for kv in sets:
            cmd += ["--set", kv]
        _run(cmd)
        summary = json.loads((Path(out) / "latest" / "summary.json").read_text())
    rows = list(summary["rows"].values()) if "rows" in summary else [summary]
    return [([b["rr"] for b in r["bins"]], r["mrr"]) for r in rows]


def _posefree(bag: Path, weights: list[str], sets: list[str],
              per_bin: int) -> list[tuple[list[float], float]]:
    """The same from posefree_compare.py's scores against chained references."""
    sys.path.insert(0, str(ROOT / "scripts"))
    from posefree_compare import posefree_scores

    names = ["default", *weights]
    scores = posefree_scores(bag, list(dict.fromkeys(names)), per_bin, sets=sets,
                             chained=True, log=lambda *_: None)
    # one row per name given, in order: a name given twice is scored once, shown twice
    return [([b["rr"] for b in scores[n]["bins"].values()], scores[n]["mrr"]) for n in names]


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("weights", help="comma list of checkpoint paths (or bundled names)")
    p.add_argument("--sets", default=",".join(SETS), help=f"comma list of {', '.join(SETS)}")
    p.add_argument("--max-pairs-per-bin", type=int, default=None,
                   help="fewer pairs per bin than each set's own (a quick look)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="a config override of every scored registration (repeatable)")
    p.add_argument("--data", type=Path, default=ROOT / "data", help="data root")
    args = p.parse_args()
    weights = [w for w in args.weights.split(",") if w]
    names = [s for s in args.sets.split(",") if s]
    unknown = [s for s in names if s not in SETS]
    if not weights or unknown:
        p.error("no weights given" if not weights else f"unknown sets {unknown}")
    python = sys.executable
    print("| set | shipped | " + " | ".join(weights) + " |")
    print("|---|---|" + "---|" * len(weights))
    scored = 0
    for name in names:
        rel, ev, cap = SETS[name]
        cap = args.max_pairs_per_bin or cap
        bags = [args.data / r for r in rel]
        missing = [b for b in bags if not b.exists()]
        if missing:
            print(f"skipped {name}: no {missing[0]} (bash scripts/make_eval_data.sh "
                  f"{MAKES.get(name, 'eval')})", file=sys.stderr)
            continue
        if name == "real":
            rows = _posefree(bags[0], weights, args.set, cap)
        else:
            per_bin = [] if cap is None else ["--max-pairs-per-bin", str(cap)]
            rows = _posed(bags, [*ev, *per_bin], weights, args.set, python)
        base = rows[0][1]
        cells = [" / ".join(f"{v:.1f}" for v in rr) + f": {m:.1f}" for rr, m in rows]
        cells[1:] = [f"{c} ({m - base:+.1f})" for c, (_, m) in zip(cells[1:], rows[1:])]
        print(f"| {name} | " + " | ".join(cells) + " |", flush=True)
        scored += 1
    if scored == 0:
        print("no set scored: make them with bash scripts/make_eval_data.sh", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
