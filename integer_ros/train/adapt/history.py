"""The run's score history: one row per closed interval, in ``scores.json`` and
``scores.csv`` of the run folder (what a user plots, and what a restart continues)."""

from __future__ import annotations

import csv
import json
import math
from dataclasses import asdict, dataclass, fields
from pathlib import Path

HISTORY_JSON, HISTORY_CSV = "scores.json", "scores.csv"


@dataclass
class IntervalRecord:
    """What one interval did: the guard, the probe and the decision."""

    step: int
    time_s: float  # wall clock (Unix time) of the decision
    decision: str  # "published" | "kept training" | "rolled back" | "refused" | "start"
    reason: str
    probe_score: float
    probe_agree: float
    probe_inlier_ratio: float
    best_score: float  # after the decision
    teacher_inliers: float
    labelled: float
    loss: float
    healthy: bool
    schedule_top_s: float  # after the decision
    mean_gap_s: float
    checkpoint: str  # the published checkpoint, else ""


class ScoreHistory:
    """Appends :class:`IntervalRecord` rows to the run folder's JSON and CSV."""

    def __init__(self, folder: str | Path) -> None:
        self.folder = Path(folder)
        self.rows: list[dict] = []
        path = self.folder / HISTORY_JSON
        if path.is_file():  # a restart goes on with the same history
            try:
                self.rows = json.loads(path.read_text())
            except (OSError, ValueError):
                self.rows = []

    def add(self, rec: IntervalRecord) -> None:
        row = {k: (None if isinstance(v, float) and not math.isfinite(v) else v)
               for k, v in asdict(rec).items()}
        self.rows.append(row)
        self.folder.mkdir(parents=True, exist_ok=True)
        tmp = self.folder / f".{HISTORY_JSON}.tmp"
        tmp.write_text(json.dumps(self.rows, indent=1))
        tmp.replace(self.folder / HISTORY_JSON)
        path = self.folder / HISTORY_CSV
        new = not path.is_file()
        with path.open("a", newline="") as f:
            w = csv.DictWriter(f, fieldnames=[x.name for x in fields(IntervalRecord)])
            if new:
                w.writeheader()
            w.writerow(row)

    def tail(self, n: int) -> str:
        """The last ``n`` decisions, compact (diagnostics)."""
        return "; ".join(f"{r['step']}:{r['decision']}:"
                         f"{'-' if r['probe_score'] is None else format(r['probe_score'], '.3f')}"
                         for r in self.rows[-n:])
