"""Training logs: one CSV row per step and PNG curves drawn from it."""

from __future__ import annotations

import csv
import math
import os
from pathlib import Path

from integer_ros.train.optim import StepStats

FIELDS = list(StepStats("", 0, 0.0, 0.0).as_dict())
STAGE_ORDER = {"sti": 0, "ts": 1}


class CsvLog:
    """Append-only CSV of :class:`StepStats`; on resume, rows past the checkpoint go.

    Args:
        path: the CSV file.
        keep_until: ``(stage, step)`` of the resumed checkpoint: rows at or after it are
            dropped (those steps are about to be redone); None starts a fresh file.
    """

    def __init__(self, path: str | Path, keep_until: tuple[str, int] | None = None) -> None:
        self.path = Path(path)
        rows = read_log(self.path) if keep_until and self.path.is_file() else []
        if keep_until:
            limit = (STAGE_ORDER[keep_until[0]], keep_until[1])
            rows = [r for r in rows if (STAGE_ORDER[r["stage"]], int(r["step"])) < limit]
        self.path.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.path.with_name(self.path.name + ".tmp")
        with open(tmp, "w", newline="") as f:
            writer = csv.DictWriter(f, FIELDS)
            writer.writeheader()
            writer.writerows({k: r.get(k, "") for k in FIELDS} for r in rows)
        os.replace(tmp, self.path)
        self._file = open(self.path, "a", newline="")
        self._writer = csv.DictWriter(self._file, FIELDS)

    def write(self, stats: StepStats) -> None:
        self._writer.writerow(stats.as_dict())
        self._file.flush()

    def close(self) -> None:
        self._file.close()


class NullLog:
    """What ranks other than 0 log to under torchrun: nothing (rank 0 writes the CSV)."""

    def write(self, stats: StepStats) -> None:
        pass

    def close(self) -> None:
        pass


def read_log(path: str | Path) -> list[dict]:
    """Rows of a training CSV as dicts of strings."""
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def _column(rows: list[dict], key: str) -> tuple[list[int], list[float]]:
    """(row numbers, values) of ``key``; ``"ts:key"`` reads stage-2 rows only."""
    stage, _, key = key.rpartition(":")
    xs, ys = [], []
    for i, r in enumerate(rows):
        if stage and r["stage"] != stage:
            continue
        try:
            v = float(r[key])
        except (KeyError, ValueError):
            continue
        if not math.isnan(v):
            xs.append(i)
            ys.append(v)
    return xs, ys


PANELS = [
    ("losses", ["loss", "loss_reg", "loss_corr", "loss_sparse", "loss_pbsa"]),
    ("tIR (ground truth, metrics only) / labelled pairs", ["ts:tir", "ts:labelled"]),
    ("pseudo-labels per pair", ["ts:num_labels", "ts:num_sparse_labels", "ts:teacher_inliers",
                                "ts:teacher_inliers_pass1", "ts:hard_samples"]),
    ("FGCM iterations per pass", ["ts:fgc_iters_pass1", "ts:fgc_iters_pass2"]),
    ("FGCM time per pass (s)", ["ts:fgc_time_pass1", "ts:fgc_time_pass2"]),
    ("step time (s) / frame gap", ["seconds", "ts:gap"]),
]


def plot_log(csv_path: str | Path, png_path: str | Path) -> Path:
    """Draw the training curves (x: global step over both stages) into one PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = read_log(csv_path)
    fig, axes = plt.subplots(2, 3, figsize=(15, 8))
    switch = next((i for i, r in enumerate(rows) if r["stage"] == "ts"), None)
    for ax, (title, keys) in zip(axes.ravel(), PANELS):
        for key in keys:
            xs, ys = _column(rows, key)
            if xs:
                ax.plot(xs, ys, label=key.rpartition(":")[2], linewidth=0.8)
        if switch:
            ax.axvline(switch, color="grey", linestyle=":", linewidth=0.8)
        ax.set_title(title)
        ax.set_xlabel("step (STI, then teacher-student)")
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7)
    fig.tight_layout()
    png_path = Path(png_path)
    tmp = png_path.with_name(".tmp-" + png_path.name)
    fig.savefig(tmp, dpi=90, format="png")
    plt.close(fig)
    os.replace(tmp, png_path)
    return png_path
