"""The pair schedule in seconds: a curriculum whose top gap grows while the teacher's
pseudo-labels stay healthy and shrinks when they degrade.

Why seconds: a frame gap means 3 s at 10 Hz and 15 s at 2 Hz; scan stamps mean the same
motion on every sensor. Why health-gated: a fixed ramp keeps widening the gap while the
teacher's labels on far pairs thin out, and the student then learns from bad labels.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from integer_ros.train.adapt.config import ScheduleConfig


@dataclass
class Health:
    """An interval's pseudo-label health: means over its steps."""

    labelled: float
    teacher_inliers: float

    def healthy(self, cfg: ScheduleConfig) -> bool:
        return bool(self.labelled >= cfg.healthy_labelled
                    and self.teacher_inliers >= cfg.healthy_inliers)  # NaN: unhealthy


class GapSchedule:
    """Draws each step's pair gap (s) from ``[gap_min_s, top_s]``; :meth:`update` moves
    ``top_s`` once per interval. ``top_s`` is saved with checkpoints (resume)."""

    def __init__(self, cfg: ScheduleConfig, top_s: float | None = None) -> None:
        self.cfg = cfg
        start = cfg.start_s if top_s is None else top_s
        self.top_s = float(np.clip(start, cfg.gap_min_s, cfg.gap_max_s))
        self.history: list[tuple[float, bool]] = []  # (top_s after, healthy) per update

    def draw(self, rng: np.random.Generator) -> float:
        """One step's gap in seconds, uniform in ``[gap_min_s, top_s]``."""
        return float(rng.uniform(self.cfg.gap_min_s, self.top_s))

    def update(self, health: Health) -> bool:
        """Grow after a healthy interval, shrink after an unhealthy one; returns healthy."""
        c, ok = self.cfg, health.healthy(self.cfg)
        if ok:
            self.top_s = min(c.gap_max_s, self.top_s + c.grow_s)
        else:
            self.top_s = c.gap_min_s + c.shrink * (self.top_s - c.gap_min_s)
        self.history.append((self.top_s, ok))
        return ok


def interval_health(stats: list) -> Health:
    """Means of the interval's :class:`~integer_ros.train.optim.StepStats`."""
    return Health(float(np.mean([s.labelled for s in stats])),
                  float(np.mean([s.teacher_inliers for s in stats])))
