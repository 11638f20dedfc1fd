"""integer_ros.ros.spin: the stop signal's handling in a node's process."""

import os
import subprocess
import sys
import textwrap

import pytest

pytest.importorskip("rclpy", reason="spin.py imports rclpy's executors (ROS 2 Jazzy wheels)")


def _run(script: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", textwrap.dedent(script)], capture_output=True,
                          text=True, timeout=60, env={**os.environ, "PYTHONFAULTHANDLER": ""})


def test_a_stop_that_hangs_prints_every_threads_stack():
    """The first SIGINT calls stop and arms the watchdog; past EXIT_WATCHDOG_S the stacks
    of all threads (the stuck one by its function's name) go to stderr."""
    out = _run("""
        import os, signal, threading, time
        from integer_ros.ros import spin
        spin.EXIT_WATCHDOG_S = 0.5
        stopped = []

        def stuck_in_the_stop():
            time.sleep(3.0)

        with spin._stop_on_signals(lambda: stopped.append(1), enabled=True):
            os.kill(os.getpid(), signal.SIGINT)
            stuck_in_the_stop()
        print("stop called", len(stopped))
    """)
    assert out.returncode == 0, out.stderr
    assert "stop called 1" in out.stdout
    assert "Timeout (0:00:00.5" in out.stderr  # faulthandler: "Timeout (0:00:00.500000)!"
    assert "stuck_in_the_stop" in out.stderr


def test_a_prompt_stop_prints_nothing():
    """A process that ends before the watchdog's time prints no stacks."""
    out = _run("""
        import os, signal
        from integer_ros.ros import spin
        spin.EXIT_WATCHDOG_S = 2.0
        with spin._stop_on_signals(lambda: None, enabled=True):
            os.kill(os.getpid(), signal.SIGINT)
        print("done")
    """)
    assert out.returncode == 0 and "done" in out.stdout
    assert "Timeout" not in out.stderr and "most recent call first" not in out.stderr
