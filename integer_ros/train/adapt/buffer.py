"""The scans the adapt node trains on: the most recent ones, bounded by count and MiB,
split into segments of consecutive stamps; pairs are picked by their gap in seconds."""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from itertools import groupby
from threading import Lock

import numpy as np

from integer_ros.config import DataConfig
from integer_ros.train.data import crop_scan, thin_cropped

MIB = 1 << 20
NS = 1_000_000_000


def thin_scan(points: np.ndarray, data: DataConfig, voxel_size: float) -> np.ndarray:
    """What the offline frame store keeps of a scan: range crop, one point per voxel."""
    return thin_cropped(crop_scan(points, data.min_range, data.max_range), voxel_size)


@dataclass
class BufferedScan:
    stamp_ns: int
    points: np.ndarray  # (N, 3) float32, range-cropped; thinned once ``thinned``
    segment: int  # scans of one segment are consecutive in time; pairs never span two
    thinned: bool = True


@dataclass
class ScanPick:
    """One training pair from the buffer: ``target`` is ``frames`` scans after ``source``."""

    source: BufferedScan
    target: BufferedScan
    frames: int

    @property
    def seconds(self) -> float:
        return (self.target.stamp_ns - self.source.stamp_ns) / NS


class ScanBuffer:
    """The most recent scans, bounded by count and by MiB; the oldest leave first.

    Thread-safe: the subscription adds while the worker picks pairs.
    """

    def __init__(self, max_scans: int, max_mb: float, max_interval_s: float) -> None:
        self.max_scans, self.max_bytes = max_scans, int(max_mb * MIB)
        self.max_interval_ns = int(max_interval_s * 1e9)
        self.evicted = 0
        self._scans: deque[BufferedScan] = deque()
        self._bytes = 0
        self._segment = 0
        self._lock = Lock()

    def add(self, stamp_ns: int, points: np.ndarray, thinned: bool = True) -> None:
        """Append a scan; evicts the oldest beyond the caps (the newest always stays).

        ``thinned=False``: :meth:`thin` thins it the first time a pair uses it.
        """
        with self._lock:
            last = self._scans[-1].stamp_ns if self._scans else None
            if last is not None and not 0 < stamp_ns - last <= self.max_interval_ns:
                self._segment += 1
            self._scans.append(BufferedScan(int(stamp_ns), points, self._segment, thinned))
            self._bytes += points.nbytes
            while len(self._scans) > 1 and (len(self._scans) > self.max_scans
                                            or self._bytes > self.max_bytes):
                self._bytes -= self._scans.popleft().points.nbytes
                self.evicted += 1

    def thin(self, scan: BufferedScan, fn) -> np.ndarray:
        """``scan``'s thinned points: ``fn(points)`` the first time (outside the lock; the
        buffer's byte count follows while the scan is still in it)."""
        if scan.thinned:
            return scan.points
        pts = fn(scan.points)
        with self._lock:
            if not scan.thinned:
                if any(s is scan for s in self._scans):
                    self._bytes += pts.nbytes - scan.points.nbytes
                scan.points, scan.thinned = pts, True
        return scan.points

    def __len__(self) -> int:
        with self._lock:
            return len(self._scans)

    @property
    def megabytes(self) -> float:
        with self._lock:
            return self._bytes / MIB

    @property
    def fill(self) -> float:
        """How full the buffer is: the larger of its two caps' shares."""
        with self._lock:
            return max(len(self._scans) / self.max_scans, self._bytes / self.max_bytes)

    def snapshot(self) -> list[BufferedScan]:
        with self._lock:
            return list(self._scans)

    def segments(self) -> list[int]:
        """Lengths of the buffered segments, oldest first."""
        with self._lock:
            segs = [s.segment for s in self._scans]
        return _run_lengths(segs)

    def max_gap(self) -> int:
        """The largest frame gap a pair can have now (0: no pair possible)."""
        return max((n - 1 for n in self.segments()), default=0)

    def span_s(self) -> float:
        """The longest time a buffered segment spans (s; 0: no pair possible)."""
        segs = split_segments(self.snapshot())
        return max((_seconds(seg[0], seg[-1]) for seg in segs), default=0.0)

    def pick(self, gap_s: float, batch_size: int,
             rng: np.random.Generator) -> list[ScanPick]:
        """``batch_size`` pairs about ``gap_s`` seconds apart, target newer, one segment.

        Every buffered scan with a scan at least ``gap_s`` later in its segment can be a
        source; its target is the scan whose stamp is nearest to ``source + gap_s`` (at
        least one scan later). When no segment spans ``gap_s``, the longest gap there is.
        [] when no segment holds two scans.
        """
        segs = [s for s in split_segments(self.snapshot()) if len(s) >= 2]
        if not segs:
            return []
        gap_s = min(gap_s, max(_seconds(s[0], s[-1]) for s in segs))
        cand = []
        for seg in segs:
            stamps = np.array([s.stamp_ns for s in seg], dtype=np.int64)
            for i in range(len(seg) - 1):
                want = stamps[i] + int(gap_s * NS)
                if want > stamps[-1] + NS // 1000:  # 1 ms slack for the min() above
                    break
                j = int(np.argmin(np.abs(stamps[i + 1:] - want))) + i + 1
                cand.append(ScanPick(seg[i], seg[j], j - i))
        pick = rng.choice(len(cand), size=batch_size, replace=len(cand) < batch_size)
        return [cand[k] for k in pick]

    def after(self, scan: BufferedScan, frames: int) -> BufferedScan | None:
        """The scan ``frames`` after ``scan`` in its segment (None: gone or not there)."""
        scans = self.snapshot()
        for i, s in enumerate(scans):
            if s is scan:
                j = i + frames
                ok = j < len(scans) and scans[j].segment == scan.segment
                return scans[j] if ok else None
        return None


def _seconds(a: BufferedScan, b: BufferedScan) -> float:
    return (b.stamp_ns - a.stamp_ns) / NS


def split_segments(scans: list[BufferedScan]) -> list[list[BufferedScan]]:
    """The scans grouped into their segments, oldest first."""
    return [list(g) for _, g in groupby(scans, key=lambda s: s.segment)]


def _run_lengths(values: list[int]) -> list[int]:
    """Lengths of the runs of equal consecutive values: [0, 0, 1] -> [2, 1]."""
    return [len(list(g)) for _, g in groupby(values)]
