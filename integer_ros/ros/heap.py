"""The heaps of long-running nodes: the C heap's free pages and Python's collector (no rclpy).

A node registers thousands of scans of varying size; glibc keeps the freed blocks of its
arenas, so the resident size wanders by tens of MiB with no live allocation behind it
(measured by `integer-ros soak`). ``malloc_trim(0)`` returns those pages; it costs about a
millisecond, so the workers call :func:`trim_heap` every few scans or steps. A no-op where
the C library has no malloc_trim (musl, macOS).

Python's cyclic collector scans every tracked object in a full (generation 2) collection:
with torch, numba, Open3D and rclpy loaded that is ~270k objects and a 120-130 ms pause
of whichever thread triggers it, a scan's whole latency budget. The nodes'
``main()`` (ros/spin.py) calls :func:`freeze_survivors` once the node is built, so later
full collections scan only what the node made since; :class:`GcPauses` measures the
pauses for the node's diagnostics.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import gc
import time

_TRIM = None


def _malloc_trim():
    global _TRIM
    if _TRIM is None:
        try:
            libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
            _TRIM = libc.malloc_trim
            _TRIM.argtypes, _TRIM.restype = [ctypes.c_size_t], ctypes.c_int
        except (OSError, AttributeError):
            _TRIM = False
    return _TRIM


def trim_heap() -> bool:
    """Release free heap memory to the OS; True when something was released."""
    trim = _malloc_trim()
    return bool(trim(0)) if trim else False


def freeze_survivors() -> int:
    """Collect, then move every object alive now into the collector's permanent
    generation (``gc.freeze``); returns how many objects are frozen.

    Frozen objects are never scanned again, nor freed if they later become unreachable
    cycles: call it once, after start-up, over objects that live as long as the process.
    """
    gc.collect()
    gc.freeze()
    return gc.get_freeze_count()


class GcPauses:
    """The collector's pauses while installed: full (generation 2) collections, the
    longest pause of any generation and the time paused in all (ms)."""

    def __init__(self) -> None:
        self.full_collections = 0
        self.collections = 0
        self.max_ms = 0.0
        self.total_ms = 0.0
        self._t0 = 0.0
        gc.callbacks.append(self._callback)

    def _callback(self, phase: str, info: dict) -> None:
        if phase == "start":
            self._t0 = time.perf_counter()
            return
        ms = (time.perf_counter() - self._t0) * 1e3
        self.collections += 1
        self.full_collections += info.get("generation") == 2
        self.total_ms += ms
        self.max_ms = max(self.max_ms, ms)

    def reset(self) -> None:
        """Count from now on (e.g. past the start-up's own collections)."""
        self.full_collections = self.collections = 0
        self.max_ms = self.total_ms = 0.0

    def close(self) -> None:
        """Stop measuring (idempotent)."""
        if self._callback in gc.callbacks:
            gc.callbacks.remove(self._callback)
