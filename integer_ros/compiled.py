"""numba, where importable: the thread budget that every compiled parallel loop shares.

The compiled kernels (sparse maps and convolutions, neighbourhoods, SC2-PCR) run their
parallel loops on the caller's torch thread count, so one ``model.num_threads`` budgets
a process's cores; OpenMP is the first threading layer asked for (thread safe for calls
from several threads, as the register node's pipeline makes them).
"""

from __future__ import annotations

import os
import sys
from contextlib import contextmanager

try:  # every caller keeps a PyTorch or Open3D path without numba
    import numba

    AVAILABLE = True
    if "NUMBA_THREADING_LAYER" not in os.environ:
        numba.config.THREADING_LAYER_PRIORITY = ["omp", "tbb", "workqueue"]
except ImportError:  # pragma: no cover - numba is a pinned dependency
    numba = None
    AVAILABLE = False


@contextmanager
def threads(num: int | None = None):
    """numba's parallel loops on ``num`` threads meanwhile; ``None``: torch's thread
    count where torch is loaded, else numba's default (all cores). Yields the count
    in effect (1 without numba)."""
    torch = sys.modules.get("torch")
    torch_threads = torch.get_num_threads() if torch is not None else None
    if num is None:
        num = torch_threads
    if not AVAILABLE:
        yield 1
        return
    if num is None:
        yield numba.get_num_threads()
        return
    saved = numba.get_num_threads()
    numba.set_num_threads(max(1, min(num, numba.config.NUMBA_NUM_THREADS)))
    try:
        yield numba.get_num_threads()
    finally:
        numba.set_num_threads(saved)
        if torch_threads is not None and torch.get_num_threads() != torch_threads:
            # numba's OpenMP pool shares torch's libgomp: starting it sets the OpenMP
            # thread count that torch reads to all cores
            torch.set_num_threads(torch_threads)
