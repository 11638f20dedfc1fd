"""Hand the C heap's free pages back to the OS in long-running nodes (pure, no rclpy).

A node registers thousands of scans of varying size; glibc keeps the freed blocks of its
arenas, so the resident size wanders by tens of MiB with no live allocation behind it
(measured by `integer-ros soak`). ``malloc_trim(0)`` returns those pages; it costs about a
millisecond, so the workers call :func:`trim_heap` every few scans or steps. A no-op where
the C library has no malloc_trim (musl, macOS).
"""

from __future__ import annotations

import ctypes
import ctypes.util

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
