"""integer_ros.ros.heap: freed heap pages go back to the OS (glibc), no-op elsewhere."""

import sys

import pytest

from integer_ros.ros.heap import trim_heap


def _rss_kb() -> int:
    with open("/proc/self/status") as f:
        return next(int(line.split()[1]) for line in f if line.startswith("VmRSS:"))


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_trim_returns_fragmented_free_pages():
    blocks = [bytearray(60_000) for _ in range(4000)]  # ~240 MB of heap (below mmap size)
    del blocks[::2]  # free every other block: holes the allocator keeps
    before = _rss_kb()
    assert trim_heap() is True
    assert _rss_kb() < before - 50_000  # > 50 MB handed back
    del blocks
    assert isinstance(trim_heap(), bool)
