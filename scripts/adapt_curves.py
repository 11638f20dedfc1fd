"""The curves of an adapt-experiment run folder, one panel each, against the step:
probe score of every interval (published, kept training, rolled back) and the best so far,
the teacher's mean inliers, the labelled share, and the held-out score of every
published checkpoint.

    python scripts/adapt_curves.py RUN_DIR OUT.png
"""

from __future__ import annotations

import csv
import json
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

MARKS = {"start": ("k", "s"), "published": ("tab:green", "o"),
         "kept training": ("tab:gray", "."), "rolled back": ("tab:red", "x")}


def _float(text: str) -> float | None:
    return float(text) if text not in ("", None) else None


def main(run: Path, out: Path) -> int:
    rows = list(csv.DictReader(open(run / "checkpoints" / "scores.csv", encoding="utf-8")))
    exp = json.loads((run / "experiment.json").read_text())
    fig, axes = plt.subplots(4, 1, figsize=(7, 9), sharex=True)
    steps = [int(r["step"]) for r in rows]
    for decision, (colour, marker) in MARKS.items():
        pts = [(int(r["step"]), float(r["probe_score"])) for r in rows
               if r["decision"].startswith(decision)]
        if pts:
            axes[0].scatter(*zip(*pts), c=colour, marker=marker, label=decision, zorder=3)
    axes[0].step(steps, [float(r["best_score"]) for r in rows], where="post", c="tab:green",
                 lw=1, label="best")
    axes[0].set_ylabel("probe score")
    axes[0].legend(fontsize=7, ncol=3)
    for ax, key, label in ((axes[1], "teacher_inliers", "teacher inliers (mean)"),
                           (axes[2], "labelled", "labelled share")):
        pts = [(int(r["step"]), _float(r[key])) for r in rows if _float(r[key]) is not None]
        ax.plot(*zip(*pts), ".-", c="tab:blue")
        ax.set_ylabel(label)
    published = [(0, exp["scores"]["before"]["mrr"])] + [
        (int(name.split("-")[1]), s["mrr"]) for name, s in exp["scores"].items()
        if name.startswith("adapt-")]
    axes[3].plot(*zip(*sorted(published)), "o-", c="tab:green")
    axes[3].set_ylabel(f"held-out {exp['metric'].split(' ')[0]}")
    axes[3].set_xlabel("adaptation step")
    for ax in axes:
        ax.grid(alpha=0.3)
    fig.suptitle(f"{Path(exp['test_bag']).name}: adaptation from {Path(exp['start']).stem}",
                 fontsize=10)
    fig.tight_layout()
    fig.savefig(out, dpi=100)
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main(Path(sys.argv[1]), Path(sys.argv[2])))
