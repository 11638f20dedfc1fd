"""What a soak run measures of a process, and the verdict on it (pure, no rclpy).

A sample is read from Linux's ``/proc/<pid>``: resident memory (``VmRSS`` and its peak
``VmHWM`` in ``status``), the thread count (``Threads`` in ``status``) and the open file
descriptors (the entries of ``fd/``).

The growth statistic, robust to single spikes and to the allocations of a warm-up:

1. warm-up = the samples taken before ``warmup_scans`` scans had been sent (first 10 % of
   the scans by default); they are shown but never judged. Allocators, caches, DDS
   buffers and lazily started thread pools settle there;
2. of the samples from the end of warm-up on, the first ``window`` share (10 %, at least
   one sample) is the *baseline* window and the last ``window`` share the *end* window;
3. RSS growth % = 100 * (mean RSS of the end window / mean RSS of the baseline window - 1);
   it passes below ``rss_pct`` (5 %). A linear leak of g % over the judged part shows as
   about 0.9 g %;
4. threads and fds are counts: the median of each window (a file open for a moment, a
   short-lived thread, do not move a median); they pass when the end median exceeds the
   baseline median by at most ``threads`` / ``fds`` (0: not growing at all).

Fewer than two samples after warm-up cannot be judged: the verdict is FAIL, with that
reason. :func:`problems` adds what else fails a soak (lost scans, worker errors, an
unclean exit); :func:`bounce` is the order in which a soak loops over a bag;
:func:`latency` sums up the register node's per-scan times (reported, not judged).
"""

from __future__ import annotations

import math
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path
from statistics import mean, median

from integer_ros.errors import IntegerRosError

KIB = 1024


@dataclass
class Sample:
    """One look at the process after ``scans`` scans had been sent."""

    scans: int
    t_s: float  # seconds since the soak started
    rss_kb: int  # VmRSS, KiB
    hwm_kb: int  # VmHWM (peak resident set so far), KiB
    threads: int
    fds: int


def read_sample(pid: int, scans: int, t_s: float, proc: str | Path = "/proc") -> Sample:
    """Sample process ``pid``; IntegerRosError when it is gone or /proc is missing."""
    base = Path(proc) / str(pid)
    try:
        status = (base / "status").read_text()
        fds = len(os.listdir(base / "fd"))
    except OSError as err:
        raise IntegerRosError(f"cannot sample process {pid} in {proc} ({err}); has it exited? "
                              "(the soak needs Linux's /proc)") from err
    values = {}
    for line in status.splitlines():
        key, _, rest = line.partition(":")
        values[key] = rest.split()
    try:
        return Sample(scans, t_s, int(values["VmRSS"][0]), int(values["VmHWM"][0]),
                      int(values["Threads"][0]), fds)
    except (KeyError, IndexError, ValueError) as err:
        raise IntegerRosError(f"{base / 'status'}: no VmRSS/VmHWM/Threads line") from err


@dataclass
class Limits:
    """Pass thresholds: RSS growth (%) and how many threads / fds more are tolerated."""

    rss_pct: float = 5.0
    threads: int = 0
    fds: int = 0


@dataclass
class Verdict:
    """The growth figures over the judged samples, and PASS/FAIL with its reasons."""

    warmup_scans: int
    judged_samples: int
    window_samples: int
    rss_warmup_kb: int  # the first sample at the end of warm-up
    rss_end_kb: int  # the last sample
    rss_max_kb: int  # highest VmRSS sampled, warm-up included
    hwm_end_kb: int  # VmHWM at the last sample: the peak, between samples too
    rss_baseline_kb: float  # mean of the baseline window
    rss_end_window_kb: float  # mean of the end window
    rss_growth_pct: float
    threads_start: int  # median of the baseline window
    threads_end: int  # median of the end window
    fds_start: int
    fds_end: int
    passed: bool
    reasons: list[str] = field(default_factory=list)

    def to_dict(self) -> dict:
        return asdict(self)


def windows(samples: list[Sample], warmup_scans: int, window: float = 0.1
            ) -> tuple[list[Sample], list[Sample], list[Sample]]:
    """(judged, baseline window, end window): see the module docstring."""
    judged = [s for s in samples if s.scans >= warmup_scans]
    k = max(1, math.ceil(window * len(judged)))
    return judged, judged[:k], judged[-k:]


def judge(samples: list[Sample], warmup_scans: int, limits: Limits | None = None,
          window: float = 0.1) -> Verdict:
    """The verdict on ``samples`` (in the order taken) with warm-up ``warmup_scans``."""
    limits = limits or Limits()
    if not samples:
        raise IntegerRosError("no samples to judge")
    if not 0 < window <= 0.5:
        raise IntegerRosError(f"window {window}: must be in (0, 0.5]")
    judged, base, end = windows(samples, warmup_scans, window)
    reasons: list[str] = []
    if len(judged) < 2:
        reasons.append(f"{len(judged)} sample(s) after the warm-up of {warmup_scans} scans; "
                       "need >= 2 (more scans or a smaller --sample-every)")
        base = end = judged or samples[-1:]

    def counts(name: str) -> tuple[int, int]:
        return (round(median(getattr(s, name) for s in base)),
                round(median(getattr(s, name) for s in end)))

    rss_base, rss_end = mean(s.rss_kb for s in base), mean(s.rss_kb for s in end)
    growth = 100.0 * (rss_end / rss_base - 1.0) if rss_base > 0 else float("inf")
    (t0, t1), (f0, f1) = counts("threads"), counts("fds")
    if not growth < limits.rss_pct:
        reasons.append(f"RSS grew {growth:.2f} % after warm-up (limit {limits.rss_pct:g} %)")
    if t1 - t0 > limits.threads:
        reasons.append(f"threads grew {t0} -> {t1} (tolerated +{limits.threads})")
    if f1 - f0 > limits.fds:
        reasons.append(f"open fds grew {f0} -> {f1} (tolerated +{limits.fds})")
    return Verdict(warmup_scans, len(judged), len(base), (judged or samples)[0].rss_kb,
                   samples[-1].rss_kb, max(s.rss_kb for s in samples), samples[-1].hwm_kb,
                   rss_base, rss_end, growth, t0, t1, f0, f1, not reasons, reasons)


# --------------------------------------------------------------------------- the run

def bounce(n_bag: int, i: int) -> int:
    """The bag index of the i-th published scan: 0 .. n-1, n-2 .. 1, 0 .. (period 2n-2)."""
    if n_bag == 1:
        return 0
    k = i % (2 * n_bag - 2)
    return k if k < n_bag else 2 * n_bag - 2 - k


def problems(node: str, c: dict, lockstep: bool) -> list[str]:
    """What else than growth fails a soak: lost scans, worker errors, an unclean exit."""
    missing = [k for k in ("scans_received", "worker_errors") if not isinstance(c.get(k), int)]
    if missing:
        return [f"no final diagnostics from the node (no {', '.join(missing)})"]
    out = []
    if node == "register":
        lost = c["sent"] - c["answered"] - (0 if lockstep else c["dropped_scans"])
        if lost:
            out.append(f"{lost} of {c['sent']} scans got no answer"
                       f"{'' if lockstep else ' and were not counted as dropped'}")
    elif c["scans_received"] != c["sent"]:
        out.append(f"the node received {c['scans_received']} of {c['sent']} scans")
    if c["worker_errors"] != 0:
        out.append(f"worker_errors {c['worker_errors']}")
    if c["node_exit_code"] != 0:
        out.append(f"the node exited with {c['node_exit_code']} on SIGINT")
    return out


# --------------------------------------------------------------------------- printing

LATENCY_STAGES = ("node_total", "queue_wait", "describe", "register")


def latency(end_to_end_ms: list[float], timing: dict[int, dict[str, float]]) -> dict:
    """Median, p95 and max of each answered scan's times (ms): ``end_to_end`` from the
    soak's publish to the pose's arrival, and the node's own ``~/timing`` of each scan
    (``node_total``: callback to publish, and its stages); names without values are left
    out."""
    def summary(values: list[float]) -> dict:
        v = sorted(values)
        p95 = v[min(len(v) - 1, math.ceil(0.95 * len(v)) - 1)]
        return {"scans": len(v), "median_ms": median(v), "p95_ms": p95, "max_ms": v[-1]}

    series = {"end_to_end": list(end_to_end_ms)}
    for name in LATENCY_STAGES:
        series[name] = [t[name] for t in timing.values() if name in t]
    return {name: summary(v) for name, v in series.items() if v}


def format_latency(lat: dict) -> str:
    """One line per series of :func:`latency`."""
    return "\n".join(f"latency {name}: median {s['median_ms']:.1f} ms, p95 {s['p95_ms']:.1f}, "
                     f"max {s['max_ms']:.1f} ({s['scans']} scans)" for name, s in lat.items())


def _mib(kb: float) -> str:
    return f"{kb / KIB:.1f}"


def format_samples(samples: list[Sample], warmup_scans: int, max_rows: int = 40) -> str:
    """The samples as a table (thinned evenly to ``max_rows``, first and last kept)."""
    rows = samples
    if len(samples) > max_rows:
        step = (len(samples) - 1) / (max_rows - 1)
        rows = [samples[round(i * step)] for i in range(max_rows)]
    lines = [f"{'scans':>7} {'t (s)':>8} {'RSS MiB':>9} {'peak MiB':>9} {'threads':>8} "
             f"{'fds':>5}"]
    for s in rows:
        mark = "  warm-up" if s.scans < warmup_scans else ""
        lines.append(f"{s.scans:>7} {s.t_s:>8.1f} {_mib(s.rss_kb):>9} {_mib(s.hwm_kb):>9} "
                     f"{s.threads:>8} {s.fds:>5}{mark}")
    return "\n".join(lines)


def format_verdict(v: Verdict, limits: Limits | None = None,
                   reasons: list[str] | None = None) -> str:
    """The summary lines: RSS, threads, fds, then PASS or FAIL with ``reasons`` (default:
    the verdict's own)."""
    limits = limits or Limits()
    reasons = v.reasons if reasons is None else reasons
    lines = [
        f"RSS: end of warm-up ({v.warmup_scans} scans) {_mib(v.rss_warmup_kb)} MiB, end "
        f"{_mib(v.rss_end_kb)} MiB, max sampled {_mib(v.rss_max_kb)} MiB, peak (VmHWM) "
        f"{_mib(v.hwm_end_kb)} MiB",
        f"RSS growth after warm-up: {v.rss_growth_pct:+.2f} % (mean of the last "
        f"{v.window_samples} of {v.judged_samples} judged samples {_mib(v.rss_end_window_kb)} "
        f"MiB vs the first {v.window_samples} {_mib(v.rss_baseline_kb)} MiB; limit "
        f"{limits.rss_pct:g} %)",
        f"threads: {v.threads_start} -> {v.threads_end}; open fds: {v.fds_start} -> "
        f"{v.fds_end} (window medians)",
        "PASS" if not reasons else "FAIL: " + "; ".join(reasons),
    ]
    return "\n".join(lines)
