"""Pure helpers of the register node: the drop-oldest work queue and stamp pairing.

No rclpy here (a test checks it): the node's callbacks only decode and hand items to
these classes, and the policies are unit-tested without a ROS graph.
"""

from __future__ import annotations

import threading
from collections import deque
from typing import Any, Generic, TypeVar

T = TypeVar("T")


class DropOldestQueue(Generic[T]):
    """A bounded FIFO between the subscription callbacks and the worker thread.

    When full, :meth:`put` drops the OLDEST item (a late scan is worth less than a
    fresh one) and counts it in ``dropped``.
    """

    def __init__(self, maxsize: int):
        if maxsize < 1:
            raise ValueError("maxsize must be >= 1")
        self.maxsize = maxsize
        self.dropped = 0
        self._items: deque[T] = deque()
        self._cond = threading.Condition()
        self._closed = False

    def put(self, item: T) -> T | None:
        """Append ``item``; returns the item dropped to make room, or None."""
        with self._cond:
            dropped = None
            if len(self._items) >= self.maxsize:
                dropped = self._items.popleft()
                self.dropped += 1
            self._items.append(item)
            self._cond.notify()
            return dropped

    def get(self, timeout: float | None = None) -> T | None:
        """The oldest item; None after ``timeout`` seconds or once closed."""
        with self._cond:
            if not self._items and not self._closed:
                self._cond.wait(timeout)
            return self._items.popleft() if self._items else None

    def clear(self) -> int:
        """Remove every waiting item (not counted as dropped); returns how many."""
        with self._cond:
            n = len(self._items)
            self._items.clear()
            return n

    def close(self) -> None:
        """Wake every waiting :meth:`get`; later gets return what is left, then None."""
        with self._cond:
            self._closed = True
            self._cond.notify_all()

    @property
    def closed(self) -> bool:
        return self._closed

    def __len__(self) -> int:
        with self._cond:
            return len(self._items)


class StampPairer:
    """Pairs source and target messages whose stamps differ by at most ``slop_ns``.

    Messages of each topic are assumed to arrive in stamp order (what a driver and the
    player do). A message that can no longer find a partner is discarded and counted in
    ``unpaired``: one older than the newest message of the other topic minus the slop,
    or the oldest of a side holding more than ``max_pending`` messages.
    """

    SIDES = ("source", "target")

    def __init__(self, slop_ns: int, max_pending: int = 10):
        self.slop_ns = int(slop_ns)
        self.max_pending = max_pending
        self.unpaired = 0
        self._pending: dict[str, deque[tuple[int, Any]]] = {s: deque() for s in self.SIDES}
        self._lock = threading.Lock()

    def add(self, side: str, stamp_ns: int, item: Any) -> tuple[Any, Any] | None:
        """Offer one message; returns ``(source_item, target_item)`` when it completes a pair."""
        if side not in self._pending:
            raise ValueError(f"side must be one of {self.SIDES}, got {side!r}")
        other = "target" if side == "source" else "source"
        stamp_ns = int(stamp_ns)
        with self._lock:
            mine, theirs = self._pending[side], self._pending[other]
            self._discard_older(theirs, stamp_ns - self.slop_ns)
            best = min(theirs, key=lambda e: abs(e[0] - stamp_ns), default=None)
            if best is not None and abs(best[0] - stamp_ns) <= self.slop_ns:
                theirs.remove(best)
                self._discard_older(mine, best[0] - self.slop_ns)
                return (item, best[1]) if side == "source" else (best[1], item)
            mine.append((stamp_ns, item))
            while len(mine) > self.max_pending:
                mine.popleft()
                self.unpaired += 1
            return None

    def pending(self) -> int:
        with self._lock:
            return sum(len(q) for q in self._pending.values())

    def clear(self) -> None:
        with self._lock:
            for q in self._pending.values():
                q.clear()

    def _discard_older(self, queue: deque[tuple[int, Any]], limit_ns: int) -> None:
        while queue and queue[0][0] < limit_ns:
            queue.popleft()
            self.unpaired += 1
