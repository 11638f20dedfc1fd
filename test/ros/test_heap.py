"""integer_ros.ros.heap: freed heap pages go back to the OS (glibc), no-op elsewhere; the
collector's start-up objects frozen, its pauses measured."""

import gc
import sys
import time

import pytest

from integer_ros.ros.heap import GcPauses, freeze_survivors, trim_heap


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


def _full_collection_ms() -> float:
    t0 = time.perf_counter()
    gc.collect()
    return (time.perf_counter() - t0) * 1e3


def test_frozen_survivors_leave_full_collections_short():
    """A graph of 400k container objects alive at the freeze is not scanned by later full
    collections; GcPauses counts them and their pauses."""
    graph = [[i, {"k": (i,)}] for i in range(400_000)]
    pauses = GcPauses()
    try:
        before = min(_full_collection_ms() for _ in range(3))
        assert pauses.full_collections == 3 and pauses.collections >= 3
        assert pauses.max_ms >= before > 0 and pauses.total_ms >= 3 * before
        frozen = freeze_survivors()
        assert frozen >= len(graph)  # each list (dicts and tuples of atoms go untracked)
        after = min(_full_collection_ms() for _ in range(3))
        assert after < before / 4, (before, after)
        assert pauses.full_collections == 7  # freeze_survivors collects once too
        pauses.reset()
        assert (pauses.full_collections, pauses.collections, pauses.max_ms) == (0, 0, 0.0)
    finally:
        pauses.close()
        pauses.close()  # idempotent
        gc.unfreeze()
    count = pauses.collections
    gc.collect()
    assert pauses.collections == count  # closed: no longer measuring
    del graph
