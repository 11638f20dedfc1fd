"""adapt-experiment --score-only: what it knows of a run whose folder has no run.json."""

import os
import time

import pytest

from integer_ros.errors import ConfigError
from integer_ros.ros.tools.adapt_experiment import recorded_run


def test_a_run_without_run_json_is_timed_by_its_checkpoints(tmp_path):
    ckpts = tmp_path / "checkpoints"
    ckpts.mkdir()
    for step, t in ((0, 1000.0), (25, 1100.0), (50, 1900.0)):
        p = ckpts / f"adapt-{step:08d}.pt"
        p.write_bytes(b"x")
        os.utime(p, (t, t))
    (tmp_path / "register.log").write_text("reload_weights: a\nother\nreload_weights: b\n")
    run = recorded_run(tmp_path)
    assert run["t0"] == 1000.0 and run["wall_s"] == 900.0 and run["register_swaps"] == 2
    assert "reconstructed" in run


def test_a_folder_without_checkpoints_is_a_clear_error(tmp_path):
    (tmp_path / "checkpoints").mkdir()
    with pytest.raises(ConfigError, match="no checkpoints"):
        recorded_run(tmp_path)


@pytest.mark.parametrize("limit, steps", [(0, []), (1, [100]), (2, [25, 100]),
                                          (3, [25, 75, 100]), (9, [25, 50, 75, 100])])
def test_the_checkpoints_scored_are_thinned_evenly_and_keep_the_last(tmp_path, limit, steps):
    from integer_ros.ros.tools.adapt_experiment import _checkpoints

    for step in (0, 25, 50, 75, 100):
        (tmp_path / f"adapt-{step:08d}.pt").write_bytes(b"x")
    assert [int(p.stem.split("-")[1]) for p in _checkpoints(tmp_path, limit)] == steps


@pytest.mark.parametrize("nice", ["idle", "7"])
def test_the_register_node_can_be_lowered_to_idle_or_a_niceness(nice):
    import subprocess
    import sys

    from integer_ros.ros.tools.adapt_experiment import lower_priority

    child = subprocess.Popen([sys.executable, "-c", "import threading, time; "
                              "threading.Thread(target=time.sleep, args=(30,)).start()"])
    try:
        time.sleep(0.5)  # its second thread runs
        lower_priority(child.pid, nice)
        tids = [int(t) for t in os.listdir(f"/proc/{child.pid}/task")]
        assert len(tids) == 2
        for tid in tids:
            if nice == "idle":
                assert os.sched_getscheduler(tid) == os.SCHED_IDLE
            else:
                assert os.getpriority(os.PRIO_PROCESS, tid) == 7
    finally:
        child.kill()
        child.wait()


def test_a_bad_priority_is_refused_by_the_parser():
    import argparse

    from integer_ros.cli.adapt_experiment import _nice

    assert _nice("idle") == "idle" and _nice("19") == "19"
    with pytest.raises(argparse.ArgumentTypeError):
        _nice("high")
