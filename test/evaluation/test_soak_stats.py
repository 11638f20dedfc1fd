"""The soak's growth statistic and /proc sampling (integer_ros/evaluation/soak_stats.py)."""

import os
import threading

import numpy as np
import pytest

from integer_ros.errors import IntegerRosError
from integer_ros.evaluation.soak_stats import (
    Limits,
    Sample,
    bounce,
    format_latency,
    format_samples,
    format_verdict,
    judge,
    latency,
    problems,
    read_sample,
    windows,
)

MIB = 1024  # KiB


def series(rss_mb, threads=20, fds=30, scans_per_sample=20) -> list[Sample]:
    """Samples every ``scans_per_sample`` scans from 0 with these RSS values (MiB)."""
    rss = np.asarray(rss_mb, dtype=float)
    th = np.broadcast_to(threads, rss.shape)
    fd = np.broadcast_to(fds, rss.shape)
    peak = np.maximum.accumulate(rss)  # VmHWM
    return [Sample(i * scans_per_sample, float(i), int(r * MIB), int(p * MIB), int(t), int(f))
            for i, (r, p, t, f) in enumerate(zip(rss, peak, th, fd))]


def flat_with_warmup_spike(n=101, seed=0) -> np.ndarray:
    """Import-time ramp and a +40 % spike in warm-up, then 500 MiB +- 0.5 % noise."""
    rng = np.random.default_rng(seed)
    rss = 500.0 * (1 + rng.normal(0, 0.005, n))
    rss[:10] = np.linspace(200, 500, 10)
    rss[6] = 700.0
    return rss


def test_ten_percent_growth_fails():
    rss = flat_with_warmup_spike()
    rss[10:] *= np.linspace(1.0, 1.10, len(rss) - 10)  # a steady leak of 10 % after warm-up
    v = judge(series(rss), warmup_scans=200)
    assert not v.passed and v.rss_growth_pct > 5.0
    assert "RSS grew" in v.reasons[0] and "FAIL" in format_verdict(v)


def test_flat_with_a_warmup_spike_passes():
    samples = series(flat_with_warmup_spike())
    v = judge(samples, warmup_scans=200)  # 2000 scans, 10 % warm-up
    assert v.passed, v.reasons
    assert abs(v.rss_growth_pct) < 1.0 and v.judged_samples == 91 and v.window_samples == 10
    assert v.rss_max_kb == 700 * MIB and v.hwm_end_kb == 700 * MIB  # the spike is reported
    assert v.rss_warmup_kb == samples[10].rss_kb and v.rss_end_kb == samples[-1].rss_kb
    assert format_verdict(v).endswith("PASS")


def test_warmup_growth_is_not_judged_and_a_late_single_spike_is_tolerated():
    rss = np.full(101, 500.0)
    rss[:10] = np.linspace(100, 500, 10)  # 5x in warm-up
    rss[95] = 600.0  # one sample of the 10-sample end window: +20 % / 10 = +2 %
    v = judge(series(rss), warmup_scans=200)
    assert v.passed and v.rss_growth_pct == pytest.approx(2.0)


def test_thread_and_fd_leaks_fail_but_transients_pass():
    n = 101
    fds = np.full(n, 30)
    fds[40] = fds[97] = 31  # a file open for a moment (a checkpoint being written)
    threads = np.full(n, 20)
    threads[:10] = 12  # executor pools start lazily in warm-up
    assert judge(series(np.full(n, 500.0), threads, fds), 200).passed
    leak = 30 + np.arange(n) // 10  # one fd more every 10 samples
    v = judge(series(np.full(n, 500.0), threads, leak), 200)
    assert not v.passed and v.fds_end > v.fds_start and "fds grew" in v.reasons[0]
    v = judge(series(np.full(n, 500.0), 20 + np.arange(n) // 20, fds), 200)
    assert not v.passed and "threads grew" in v.reasons[0]
    assert judge(series(np.full(n, 500.0), 20 + np.arange(n) // 20, fds), 200,
                 Limits(threads=10)).passed


def test_windows_and_too_few_samples():
    samples = series(np.full(5, 500.0))  # scans 0, 20, ..., 80
    judged, base, end = windows(samples, warmup_scans=40)
    assert [s.scans for s in judged] == [40, 60, 80] and base == judged[:1] and end == judged[-1:]
    v = judge(samples, warmup_scans=80)
    assert not v.passed and "need >= 2" in v.reasons[0]
    with pytest.raises(IntegerRosError, match="no samples"):
        judge([], 0)
    assert "warm-up" in format_samples(samples, 40).splitlines()[1]
    assert len(format_samples(series(np.full(300, 1.0)), 0, max_rows=40).splitlines()) == 41


def test_read_sample_of_this_process():
    stop = threading.Event()
    before = read_sample(os.getpid(), 0, 0.0)
    worker = threading.Thread(target=stop.wait)
    worker.start()
    with open(__file__, "rb"):
        during = read_sample(os.getpid(), 1, 0.1)
    stop.set()
    worker.join()
    assert before.rss_kb > 1000 and before.hwm_kb >= before.rss_kb
    assert during.threads == before.threads + 1 and during.fds == before.fds + 1
    with pytest.raises(IntegerRosError, match="has it exited"):
        read_sample(2 ** 22 + 12345, 0, 0.0)


def test_bounce_keeps_consecutive_scans_neighbours():
    assert [bounce(3, i) for i in range(9)] == [0, 1, 2, 1, 0, 1, 2, 1, 0]
    assert [bounce(1, i) for i in range(3)] == [0, 0, 0]


def test_problems_beyond_growth():
    ok = {"sent": 10, "answered": 10, "scans_received": 10, "dropped_scans": 0,
          "worker_errors": 0, "node_exit_code": 0}
    assert problems("register", ok, lockstep=True) == []
    assert problems("register", {**ok, "answered": 7, "dropped_scans": 3}, False) == []
    assert "3 of 10 scans got no answer" in problems("register", {**ok, "answered": 7}, True)[0]
    assert problems("adapt", {**ok, "scans_received": 9}, False) == [
        "the node received 9 of 10 scans"]
    assert problems("adapt", {**ok, "worker_errors": 2, "node_exit_code": -9}, False) == [
        "worker_errors 2", "the node exited with -9 on SIGINT"]
    assert "no final diagnostics" in problems("register", {**ok, "worker_errors": "?"}, True)[0]
    v = judge(series(np.full(30, 500.0)), 60)
    assert format_verdict(v, reasons=["the node exited with 1 on SIGINT"]).endswith(
        "FAIL: the node exited with 1 on SIGINT")


def test_latency_sums_up_each_series_and_leaves_out_empty_ones():
    e2e = [float(v) for v in range(1, 101)]  # 1 .. 100 ms
    timing = {s: {"node_total": 10.0 * s, "describe": 5.0} for s in range(1, 21)}
    timing[99] = {"describe": 7.0}  # a scan without node_total
    lat = latency(e2e, timing)
    assert lat["end_to_end"] == {"scans": 100, "median_ms": 50.5, "p95_ms": 95.0,
                                 "max_ms": 100.0}
    assert lat["node_total"]["scans"] == 20 and lat["node_total"]["max_ms"] == 200.0
    assert lat["node_total"]["p95_ms"] == 190.0 and lat["node_total"]["median_ms"] == 105.0
    assert lat["describe"]["scans"] == 21 and lat["describe"]["max_ms"] == 7.0
    assert "register" not in lat and "queue_wait" not in lat
    text = format_latency(lat)
    assert "latency end_to_end: median 50.5 ms, p95 95.0, max 100.0 (100 scans)" in text
    assert latency([], {}) == {} and format_latency({}) == ""
