"""Rolling latency statistics for the node's diagnostics (pure, no rclpy)."""

from __future__ import annotations

import threading
from collections import deque

import numpy as np


class RollingStats:
    """The last ``window`` samples of a few named quantities (e.g. stage latencies in ms)."""

    def __init__(self, window: int = 200):
        self.window = window
        self._data: dict[str, deque[float]] = {}
        self._lock = threading.Lock()

    def add(self, name: str, value: float) -> None:
        with self._lock:
            self._data.setdefault(name, deque(maxlen=self.window)).append(float(value))

    def add_all(self, values: dict[str, float], prefix: str = "") -> None:
        for k, v in values.items():
            self.add(prefix + k, v)

    def summary(self, name: str) -> dict[str, float]:
        """count, last, median and p95 of one quantity (NaN when it has no samples)."""
        with self._lock:
            vals = np.array(self._data.get(name, ()), dtype=np.float64)
        if len(vals) == 0:
            return {"count": 0, "last": float("nan"), "median": float("nan"),
                    "p95": float("nan")}
        return {"count": len(vals), "last": float(vals[-1]),
                "median": float(np.median(vals)), "p95": float(np.percentile(vals, 95))}

    def names(self) -> list[str]:
        with self._lock:
            return list(self._data)

    def clear(self) -> None:
        with self._lock:
            self._data.clear()


def period_alarms(period, level: int, parts: list[str], failing: str,
                  warn: int, error: int) -> int:
    """The alarms both nodes raise for a diagnostics period; appends to ``parts``.

    Args:
        period: counts since the last status (``bad_messages``, ``worker_errors``).
        level: the level so far.  warn, error: DiagnosticStatus.WARN / ERROR (bytes values
            are passed in so this module needs no rclpy).
        failing: what the worker does, e.g. "registrations" or "training steps".

    Returns:
        the raised level (never lowered).
    """
    if period["bad_messages"]:
        level = max(level, warn)
        parts.append(f"{period['bad_messages']} bad messages skipped")
    if period["worker_errors"]:
        level = max(level, error)
        parts.append(f"{period['worker_errors']} {failing} raised errors")
    return level
