"""Ctrl-C during an import or inside numba's dispatcher waits until they are done."""

from __future__ import annotations

import signal
import subprocess
import sys
import textwrap

import pytest

from integer_ros.cli import interrupt

# The module signals its own process while it is being imported, then goes on importing.
SLOW_MODULE = """
import os, signal, time
os.kill(os.getpid(), signal.SIGINT)
deadline = time.monotonic() + 0.5
while time.monotonic() < deadline:
    pass
COMPLETE = True
"""

DRIVER = """
import sys, time
from integer_ros.cli import interrupt
if sys.argv[1] == "install":
    assert interrupt.install()
try:
    import slow_module
    print("imported", slow_module.COMPLETE, flush=True)
    time.sleep(10)
    print("no interrupt", flush=True)
except KeyboardInterrupt:
    print("interrupted, module complete:", "slow_module" in sys.modules, flush=True)
    sys.exit(130)
"""


def _run(tmp_path, mode: str) -> subprocess.CompletedProcess:
    (tmp_path / "slow_module.py").write_text(SLOW_MODULE)
    (tmp_path / "driver.py").write_text(DRIVER)
    # SIGINT back to its default in the child: Python installs its handler only then
    return subprocess.run([sys.executable, "driver.py", mode], cwd=tmp_path, timeout=60,
                          capture_output=True, text=True,
                          preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))


def test_a_sigint_inside_an_import_is_raised_after_it(tmp_path):
    proc = _run(tmp_path, "install")
    assert proc.returncode == 130, proc.stderr
    assert proc.stdout.splitlines() == ["imported True", "interrupted, module complete: True"]


def test_without_the_handler_the_import_is_cut_short(tmp_path):
    # the failure the handler exists for: the module never finishes importing
    proc = _run(tmp_path, "plain")
    assert proc.returncode == 130, proc.stderr
    assert proc.stdout.splitlines() == ["interrupted, module complete: False"]


def test_python_code_run_by_numba_must_wait():
    numba = pytest.importorskip("numba")
    from numba.core.typing.typeof import typeof

    seen = []

    class Probe:
        @property
        def _numba_type_(self):
            # numba's typing asks for this while it types a dispatcher's argument
            seen.append(interrupt.must_wait(sys._getframe()))
            return numba.types.float64

    assert typeof(Probe()) == numba.types.float64
    assert seen == [True]
    assert not interrupt.must_wait(sys._getframe())


def test_an_ignored_sigint_stays_ignored(tmp_path):
    code = textwrap.dedent("""
        import signal
        from integer_ros.cli import interrupt
        print(interrupt.install(), signal.getsignal(signal.SIGINT) is signal.SIG_IGN)
    """)
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=60,
                          preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN))
    assert proc.stdout.split() == ["False", "True"], proc.stderr
