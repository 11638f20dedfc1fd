"""``integer-ros soak``: thousands of scans through a node; its memory, threads and fds.

1. the bag's scans (default: the bundled sample bag) are decoded, thinned when asked
   (``--voxel``, ``--max-points``: 2000 small scans fit a CPU's quarter hour), serialised;
2. the node (``register``, or ``adapt`` with a tiny network that checkpoints often into
   the results folder) starts as a child process with a reliable input;
3. N scans go out bouncing through the bag (0 .. n-1, n-2 .. 1, 0 ..: consecutive scans
   stay neighbours) with fresh stamps one bag period apart: to the register node in
   lock-step (the next scan once the previous one is answered) or at ``--rate``; to the
   adapt node, which answers nothing per scan, at ``--rate``;
4. every ``--sample-every`` scans the child's ``/proc`` is read (in lock-step between two
   scans, the node idle): VmRSS, VmHWM, threads, open fds;
5. the verdict: :func:`integer_ros.evaluation.soak_stats.judge` (its docstring defines the growth
   statistic, after a warm-up of ``--warmup`` of the scans) and
   :func:`~integer_ros.evaluation.soak_stats.problems` (lost scans, worker errors, unclean exit).

The result: the table, the summary and PASS/FAIL as text (the verb prints them and exits
0 / 1); ``report.json`` in the results folder (and ``--json``) holds every sample. On the
sample bag the register node's RSS settles over the first ~90 scans: judge runs of 1000+
scans (or raise ``--warmup``).
"""

from __future__ import annotations

import json
import math
import struct
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from integer_ros.errors import IntegerRosError
from integer_ros.ros.tools.harness import (
    READY_TIMEOUT_S,
    NodeProcess,
    Recorder,
    RosGraph,
    ros_environment,
    wait_until,
)

Progress = Callable[[str], None]
SETTLE_S = 0.3  # lock-step: wait this long after an answer so the node is idle when sampled
SAMPLE_BAG = Path(__file__).resolve().parents[3] / "bags" / "sample_hdl64"
NS = 1_000_000_000
WEIGHTS = "/integer_ros_soak/weights"
# adapt defaults under --config / --set: test_ros_adapt.py's tiny network (~0.3 s a step), an
# open guard (a random start labels nothing: all refused, nothing written), many checkpoints
ADAPT_PRESET = {
    "data": {"min_range": 1.0, "max_range": 40.0, "max_points": 4000},
    "model": {"checkpoint": "none", "channels": [8, 8, 16, 16], "tr_channels": [16, 16, 16, 16],
              "out_channels": 16, "num_threads": 1},
    "pairs": {"pair_stride": 2, "gap_min": 1, "gap_max": 4},
    "teacher_student": {"steps": 20, "ema_momentum": 0.9},
    "loss": {"num_pos": 128, "num_hn": 64},
    "fgc": {"num_samples": 256, "min_seeds": 16, "num_labels": 128, "max_iters": 10},
    "pbsa": {"num_pos": 64, "max_hard": 64}, "abcont": {"num_pos": 64, "num_neg": 128},
    "adapt": {"min_scans": 3, "keep_last": 3, "checkpoint_every": 10, "buffer_max_scans": 50},
    "guard": {"min_teacher_inliers": 0.0, "min_labelled": 0.0, "min_inliers_vs_first": 0.0},
}


@dataclass(frozen=True)
class SoakOptions:
    """One soak (the ``soak`` verb's options; :mod:`integer_ros.cli.soak` checks them)."""

    bag: Path = SAMPLE_BAG
    node: str = "register"  # or "adapt"
    scans: int = 2000  # scans to publish (bag looped)
    voxel: float = 0.0  # thin each scan to one point per voxel (m); 0 keeps all
    max_points: int = 0  # then keep at most this many (0: all)
    rate: float = 0.0  # scans per second; 0 = lock-step (register only)
    sample_every: int = 20  # sample the node every K scans
    warmup: float = 0.1  # share of the scans not judged
    max_growth: float = 5.0  # RSS growth limit in %
    answer_timeout: float = 60.0  # s
    points_topic: str = "/points"
    config: Path | None = None  # the node's YAML
    overrides: tuple[str, ...] = ()  # KEY=VALUE node parameters


@dataclass(frozen=True)
class SoakResult:
    """The soak's report (``report.json``), its printable summary and results folder."""

    report: dict
    text: str
    out: Path


def load_scans(bag: Path, topic: str, voxel: float, max_points: int
               ) -> tuple[list[bytes], int, int, int]:
    """(serialised clouds, first stamp ns, period ns, median points) of the bag's scans."""
    import numpy as np
    from rclpy.serialization import serialize_message

    from integer_ros.io.bag import iter_scans
    from integer_ros.registration.preprocess import cap_points, voxel_downsample
    from integer_ros.ros.msgs import cloud_to_msg

    raws, stamps, sizes = [], [], []
    for k, cloud in enumerate(iter_scans(bag, topic=topic)):
        if voxel > 0:
            cloud = cloud.select(voxel_downsample(cloud.points, voxel)[1])
        if max_points:
            cloud = cloud.select(np.sort(cap_points(len(cloud), max_points, seed=k)))
        raws.append(serialize_message(cloud_to_msg(cloud)))
        stamps.append(cloud.stamp_ns)
        sizes.append(len(cloud))
    if not raws or min(sizes) == 0:
        raise IntegerRosError(f"{bag}: no scans on {topic}, or one is empty after thinning")
    period = int(np.median(np.diff(stamps))) if len(stamps) > 1 else NS // 10
    return raws, stamps[0], period if period > 0 else NS // 10, int(np.median(sizes))


def with_stamp(raw: bytes, stamp_ns: int) -> bytes:
    """``raw`` (CDR, std_msgs/Header first) with ``header.stamp`` replaced."""
    out = bytearray(raw)
    struct.pack_into("<iI" if raw[1] == 1 else ">iI", out, 4, stamp_ns // NS, stamp_ns % NS)
    return bytes(out)


def node_params(opts: SoakOptions, out: Path) -> dict:
    """The node's config: defaults <- adapt preset <- --config <- the soak's needs <- --set.

    Needs: a reliable input; register: sequential, deaf to weight announcements; adapt: a
    fresh out_dir, announcements on a topic of its own (no register node hot-swaps them).
    """
    from integer_ros.config import from_dict, merge, parse_override, read_yaml, to_dict, unflatten

    if opts.node == "register":
        from integer_ros.config import RegisterNodeConfig as schema
        base, needs = {}, {"node": {"qos": "reliable", "mode": "sequential",
                                    "watch_weights": False}}  # no foreign hot-swap mid-run
    else:  # the adapt module imports the trainer's modules: only when asked for
        from integer_ros.train.adapt import AdaptNodeConfig as schema
        base, needs = ADAPT_PRESET, {"node": {"qos": "reliable", "weights_topic": WEIGHTS},
                                     "adapt": {"out_dir": str(out / "adapt_checkpoints")}}
    data = merge(merge(base, read_yaml(opts.config, opts.node) if opts.config else {}), needs)
    for text in opts.overrides:
        key, value = parse_override(text)
        data = merge(data, unflatten({key: value}))
    return to_dict(from_dict(schema, data))  # validated: ConfigError before the node starts


def soak(opts: SoakOptions, out: Path, progress: Progress | None = None) -> tuple[str, dict]:
    """Run the soak (see the module docstring); its printable summary and the report."""
    import yaml

    from integer_ros.evaluation.soak_stats import (
        Limits,
        format_latency,
        format_samples,
        format_verdict,
        judge,
        latency,
        problems,
    )

    params_file = out / f"{opts.node}_params.yaml"
    params_file.write_text(yaml.safe_dump(
        {opts.node: {"ros__parameters": node_params(opts, out)}}, sort_keys=False))
    scans = load_scans(opts.bag, opts.points_topic, opts.voxel, opts.max_points)
    warmup, lockstep = math.ceil(opts.warmup * opts.scans), opts.rate == 0
    env = ros_environment()
    graph, node = RosGraph(f"integer_ros_soak_{opts.node}", env), None
    try:
        rec, pub = endpoints(graph.node, opts, lockstep)
        node = NodeProcess(params_file, out / f"{opts.node}_node.log",
                           ["-r", f"points:={opts.points_topic}"], env, verb=opts.node)
        ready = (rec.outputs_matched if opts.node == "register"
                 else lambda: rec.diagnostics_count > 0)
        wait_until(lambda: pub.get_subscription_count() > 0 and ready(), READY_TIMEOUT_S,
                   f"the {opts.node} node to subscribe and report", node)
        time.sleep(0.5)  # let reliable endpoints finish matching both ways
        samples, counts, wall = publish(opts, rec, pub, node.proc.pid, scans, lockstep,
                                        progress)
        counts["node_exit_code"], node = node.stop(), None
    finally:
        if node is not None:
            node.stop()
        graph.close()
    limits = Limits(rss_pct=opts.max_growth)
    verdict = judge(samples, warmup, limits)
    reasons = verdict.reasons + problems(opts.node, counts, lockstep)
    lat = (latency(rec.run.latencies_ms().tolist(), rec.run.timing)
           if opts.node == "register" else {})
    text = "\n".join(part for part in (format_samples(samples, warmup),
                                       ", ".join(f"{k} {v}" for k, v in counts.items()),
                                       format_latency(lat),
                                       format_verdict(verdict, limits, reasons)) if part)
    report = {"node": opts.node, "bag": str(opts.bag), "scans": opts.scans, "bag_scans":
              len(scans[0]), "points_per_scan_median": scans[3], "voxel": opts.voxel,
              "max_points": opts.max_points, "mode": "lock-step" if lockstep else
              f"{opts.rate:g} Hz", "sample_every": opts.sample_every, "warmup_scans": warmup,
              "wall_s": round(wall, 1), "counts": counts, "latency": lat, "verdict": verdict.to_dict(),
              "passed": not reasons, "reasons": reasons,
              "samples": [vars(s) for s in samples], "results": str(out)}
    return text, report


def endpoints(ros_node, opts: SoakOptions, lockstep: bool):
    """The Recorder of the node's answers and diagnostics, and the reliable scan publisher."""
    from sensor_msgs.msg import PointCloud2

    from integer_ros.ros.player import qos_profile

    rec = Recorder(ros_node, node_name=opts.node, lockstep=lockstep,
                   points_topic=opts.points_topic, timeout_s=opts.answer_timeout, probe=False)
    pub = ros_node.create_publisher(PointCloud2, opts.points_topic, qos_profile("reliable", []))
    return rec, pub


def publish(opts: SoakOptions, rec, pub, pid: int, scans, lockstep: bool,
            progress: Progress | None = None):
    """Publish ``opts.scans`` scans, sampling ``pid``; (samples, counts, wall seconds).

    ``progress`` receives a line per sample.
    """
    from integer_ros.evaluation.soak_stats import bounce, read_sample

    raws, stamp0, period, _ = scans
    n, every = opts.scans, opts.sample_every
    samples, run, t0 = [], rec.run, time.monotonic()

    def sample(done: int) -> None:
        s = read_sample(pid, done, time.monotonic() - t0)
        samples.append(s)
        if progress is not None:
            progress(f"soak: {done}/{n} scans, RSS {s.rss_kb / 1024:.1f} MiB, threads "
                     f"{s.threads}, fds {s.fds}, answered {len(run.answered())}")

    for i in range(n):
        if lockstep and i:  # sampled between two scans: the node is idle
            rec.wait_answer(run.sent[-1], opts.answer_timeout)
        if i % every == 0:
            if lockstep and i:
                time.sleep(SETTLE_S)  # the pose is out; odometry, path and frees follow it
            sample(i)
        stamp = stamp0 + i * period
        run.sent.append(stamp)
        run.t_sent[stamp] = time.perf_counter()
        pub.publish(with_stamp(raws[bounce(len(raws), i)], stamp))
        if not lockstep:
            time.sleep(max(0.0, t0 + (i + 1) / opts.rate - time.monotonic()))
    counts = finish(opts, rec, n)
    sample(n)
    return samples, counts, time.monotonic() - t0


def finish(opts: SoakOptions, rec, n: int) -> dict:
    """Wait for the last answers and fresh diagnostics; the counts of the run."""
    run = rec.run
    if opts.node == "register":
        rec.wait_answer(run.sent[-1], opts.answer_timeout)
    deadline = time.monotonic() + max(opts.answer_timeout, 10.0)
    while time.monotonic() < deadline:  # until the diagnostics have seen every scan
        seen = rec.diagnostics_count
        rec.wait_diagnostics(seen, 5.0)
        if int(run.diagnostics.get("scans_received", -1)) >= n:
            break
    rec.wait_diagnostics(rec.diagnostics_count, 5.0)  # one more: counted after processing
    d = run.diagnostics
    keys = (("scans_received", "dropped_scans", "bad_messages", "registrations", "converged",
             "not_converged", "worker_errors", "gc_full_collections", "gc_pause_max_ms")
            if opts.node == "register" else
            ("scans_received", "bad_messages", "steps", "checkpoints_written", "rejections",
             "announcements", "buffer_scans", "evicted_scans", "worker_errors"))
    counts = ({"sent": len(run.sent), "answered": len(run.answered()), "timeouts": run.timeouts}
              if opts.node == "register" else {"sent": len(run.sent)})
    return {**counts, **{k: int(d[k]) if str(d.get(k, "")).isdigit() else d.get(k, "?")
                         for k in keys}}


def run_soak(opts: SoakOptions, out_root: Path, progress: Progress | None = None
             ) -> SoakResult:
    """A soak into a new results folder under ``out_root``; ``report.json`` written there.

    ``opts`` are checked ones (:func:`integer_ros.cli.soak.options_from_args`); the node's
    config is validated before the folder exists. ``progress`` receives a line per sample.
    """
    node_params(opts, Path(out_root))  # a ConfigError before a results folder exists
    from integer_ros.io.results import make_results_dir

    out = make_results_dir(out_root, f"soak_{opts.node}")
    text, report = soak(opts, out, progress)
    (out / "report.json").write_text(json.dumps(report, indent=2, default=float))
    return SoakResult(report, text, out)
