"""Ctrl-C that waits for an import or numba's dispatcher to finish.

A SIGINT that lands while a compiled extension initialises (torch, open3d's pybind11
module) does not surface as KeyboardInterrupt: pybind11 turns it into ``ImportError:
initialization failed``, torch's import can swallow it, and code run through
``PyRun_String`` marks the interpreter so that it later kills itself with SIGINT whatever
the command returned. In the Python code numba's dispatcher calls (compiling, loading a
cached kernel, typing an argument) it becomes ``SystemError: ... returned a result with
an exception set``. The handler below therefore raises KeyboardInterrupt only outside
those places; inside one it sends the signal again a little later, until they are done.
"""

from __future__ import annotations

import os
import signal
import threading
from contextlib import contextmanager

RETRY_S = 0.1
_IMPORT_FILES = ("<frozen importlib._bootstrap>", "<frozen importlib._bootstrap_external>")
_NUMBA = os.sep + "numba" + os.sep


def must_wait(frame) -> bool:
    """True while ``frame`` or a caller runs an import or numba's own Python code."""
    while frame is not None:
        name = frame.f_code.co_filename
        if name in _IMPORT_FILES or _NUMBA in name:
            return True
        frame = frame.f_back
    return False


def _handler(signum, frame) -> None:
    if must_wait(frame):
        retry = threading.Timer(RETRY_S, os.kill, (os.getpid(), signum))
        retry.daemon = True
        retry.start()
        return
    raise KeyboardInterrupt


def install() -> bool:
    """Route SIGINT through the import-aware handler; False where SIGINT is not Python's.

    A SIGINT that is ignored (``nohup``, a background job) or owned by someone else stays
    as it is.
    """
    if threading.current_thread() is not threading.main_thread():
        return False
    if signal.getsignal(signal.SIGINT) is not signal.default_int_handler:
        return False
    signal.signal(signal.SIGINT, _handler)
    return True


@contextmanager
def deferred_sigint():
    """:func:`install` for the ``with`` block, the previous handler back after it."""
    previous = signal.getsignal(signal.SIGINT)
    installed = install()
    try:
        yield
    finally:
        if installed:
            signal.signal(signal.SIGINT, previous)
