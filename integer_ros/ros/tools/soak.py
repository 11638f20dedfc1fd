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

Printed: the table, the summary, PASS/FAIL (exit 0 / 1); ``report.json`` in the results
folder (and ``--json``) holds every sample. On the sample bag the register node's RSS
settles over the first ~90 scans: judge runs of 1000+ scans (or raise ``--warmup``).
"""

from __future__ import annotations

import argparse
import json
import math
import struct
import sys
import time
from pathlib import Path

from integer_ros.errors import IntegerRosError
from integer_ros.ros.tools.harness import (READY_TIMEOUT_S, NodeProcess, Recorder, RosGraph, ros_environment,
                      wait_until)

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


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("bag", nargs="?", default=None,
                   help=f"rosbag2 folder or .mcap with PointCloud2 scans (default {SAMPLE_BAG})")
    p.add_argument("--node", choices=("register", "adapt"), default="register")
    p.add_argument("--scans", type=int, default=2000, help="scans to publish (bag looped)")
    p.add_argument("--voxel", type=float, default=0.0,
                   help="thin each scan to one point per voxel of this size (m); 0 keeps all")
    p.add_argument("--max-points", type=int, default=0, help="then keep at most this many")
    p.add_argument("--rate", type=float, default=0.0,
                   help="scans per second; 0 = lock-step (register only; adapt default 10)")
    p.add_argument("--sample-every", type=int, default=0, metavar="K",
                   help="sample the node every K scans (default scans/100)")
    p.add_argument("--warmup", type=float, default=0.1, help="share of the scans not judged")
    p.add_argument("--max-growth", type=float, default=5.0, help="RSS growth limit in %%")
    p.add_argument("--answer-timeout", type=float, default=60.0, metavar="S")
    p.add_argument("--points-topic", default="/points")
    p.add_argument("--config", help="the node's YAML (config/register.yaml or adapt.yaml form)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a node parameter, e.g. --set matching.num_samples=1000")
    p.add_argument("--out", default="results", help="results root (a timestamped folder)")
    p.add_argument("--json", help="also write the report here")
    p.add_argument("--quiet", action="store_true", help="no line per sample while running")


def check_args(args: argparse.Namespace) -> None:
    """Guard clauses before anything heavy is imported."""
    if args.node == "adapt" and args.rate == 0:
        args.rate = 10.0
    bad = [msg for cond, msg in (
        (args.scans < 1, "--scans must be >= 1"), (args.voxel < 0, "--voxel must be >= 0"),
        (args.max_points < 0, "--max-points must be >= 0"), (args.rate < 0, "--rate must be >= 0"),
        (args.sample_every < 0, "--sample-every must be >= 0"),
        (not 0 <= args.warmup < 1, "--warmup must be in [0, 1)"),
        (args.answer_timeout <= 0, "--answer-timeout must be > 0")) if cond]
    args.bag = Path(args.bag) if args.bag else SAMPLE_BAG
    bad += [f"{args.bag}: no such bag"] if not args.bag.exists() else []
    bad += [f"--config {args.config}: no such file"] if args.config and not Path(
        args.config).is_file() else []
    if bad:
        raise IntegerRosError("; ".join(bad))
    args.sample_every = args.sample_every or max(1, args.scans // 100)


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


def node_params(args: argparse.Namespace, out: Path) -> dict:
    """The node's config: defaults <- adapt preset <- --config <- the soak's needs <- --set.

    Needs: a reliable input; register: sequential, deaf to weight announcements; adapt: a
    fresh out_dir, announcements on a topic of its own (no register node hot-swaps them).
    """
    from integer_ros.config import from_dict, merge, parse_override, read_yaml, to_dict, unflatten

    if args.node == "register":
        from integer_ros.config import RegisterNodeConfig as schema
        base, needs = {}, {"node": {"qos": "reliable", "mode": "sequential",
                                    "watch_weights": False}}  # no foreign hot-swap mid-run
    else:  # the adapt module imports the trainer's modules: only when asked for
        from integer_ros.train.adapt import AdaptNodeConfig as schema
        base, needs = ADAPT_PRESET, {"node": {"qos": "reliable", "weights_topic": WEIGHTS},
                                     "adapt": {"out_dir": str(out / "adapt_checkpoints")}}
    data = merge(merge(base, read_yaml(args.config, args.node) if args.config else {}), needs)
    for text in args.overrides:
        key, value = parse_override(text)
        data = merge(data, unflatten({key: value}))
    return to_dict(from_dict(schema, data))  # validated: ConfigError before the node starts


def soak(args: argparse.Namespace, out: Path) -> dict:
    """Run the soak (see the module docstring); the report as a dict."""
    import yaml

    from integer_ros.evaluation.soak_stats import Limits, format_samples, format_verdict, judge, problems

    params_file = out / f"{args.node}_params.yaml"
    params_file.write_text(yaml.safe_dump(
        {args.node: {"ros__parameters": node_params(args, out)}}, sort_keys=False))
    scans = load_scans(args.bag, args.points_topic, args.voxel, args.max_points)
    warmup, lockstep = math.ceil(args.warmup * args.scans), args.rate == 0
    env = ros_environment()
    graph, node = RosGraph(f"integer_ros_soak_{args.node}", env), None
    try:
        rec, pub = endpoints(graph.node, args, lockstep)
        node = NodeProcess(params_file, out / f"{args.node}_node.log",
                           ["-r", f"points:={args.points_topic}"], env, verb=args.node)
        ready = (rec.outputs_matched if args.node == "register"
                 else lambda: rec.diagnostics_count > 0)
        wait_until(lambda: pub.get_subscription_count() > 0 and ready(), READY_TIMEOUT_S,
                   f"the {args.node} node to subscribe and report", node)
        time.sleep(0.5)  # let reliable endpoints finish matching both ways
        samples, counts, wall = publish(args, rec, pub, node.proc.pid, scans, lockstep)
        counts["node_exit_code"], node = node.stop(), None
    finally:
        if node is not None:
            node.stop()
        graph.close()
    limits = Limits(rss_pct=args.max_growth)
    verdict = judge(samples, warmup, limits)
    reasons = verdict.reasons + problems(args.node, counts, lockstep)
    print(format_samples(samples, warmup))
    print(", ".join(f"{k} {v}" for k, v in counts.items()))
    print(format_verdict(verdict, limits, reasons))
    return {"node": args.node, "bag": str(args.bag), "scans": args.scans, "bag_scans":
            len(scans[0]), "points_per_scan_median": scans[3], "voxel": args.voxel,
            "max_points": args.max_points, "mode": "lock-step" if lockstep else
            f"{args.rate:g} Hz", "sample_every": args.sample_every, "warmup_scans": warmup,
            "wall_s": round(wall, 1), "counts": counts, "verdict": verdict.to_dict(),
            "passed": not reasons, "reasons": reasons, "samples": [vars(s) for s in samples],
            "results": str(out)}


def endpoints(ros_node, args: argparse.Namespace, lockstep: bool):
    """The Recorder of the node's answers and diagnostics, and the reliable scan publisher."""
    from sensor_msgs.msg import PointCloud2

    from integer_ros.ros.player import qos_profile

    rec = Recorder(ros_node, node_name=args.node, lockstep=lockstep,
                   points_topic=args.points_topic, timeout_s=args.answer_timeout, probe=False)
    pub = ros_node.create_publisher(PointCloud2, args.points_topic, qos_profile("reliable", []))
    return rec, pub


def publish(args: argparse.Namespace, rec, pub, pid: int, scans, lockstep: bool):
    """Publish ``args.scans`` scans, sampling ``pid``; (samples, counts, wall seconds)."""
    from integer_ros.evaluation.soak_stats import bounce, read_sample

    raws, stamp0, period, _ = scans
    n, every = args.scans, args.sample_every
    samples, run, t0 = [], rec.run, time.monotonic()

    def sample(done: int) -> None:
        s = read_sample(pid, done, time.monotonic() - t0)
        samples.append(s)
        if not args.quiet:
            print(f"soak: {done}/{n} scans, RSS {s.rss_kb / 1024:.1f} MiB, threads {s.threads}"
                  f", fds {s.fds}, answered {len(run.answered())}", file=sys.stderr, flush=True)

    for i in range(n):
        if lockstep and i:  # sampled between two scans: the node is idle
            rec.wait_answer(run.sent[-1], args.answer_timeout)
        if i % every == 0:
            if lockstep and i:
                time.sleep(SETTLE_S)  # the pose is out; odometry, path and frees follow it
            sample(i)
        stamp = stamp0 + i * period
        run.sent.append(stamp)
        run.t_sent[stamp] = time.perf_counter()
        pub.publish(with_stamp(raws[bounce(len(raws), i)], stamp))
        if not lockstep:
            time.sleep(max(0.0, t0 + (i + 1) / args.rate - time.monotonic()))
    counts = finish(args, rec, n)
    sample(n)
    return samples, counts, time.monotonic() - t0


def finish(args: argparse.Namespace, rec, n: int) -> dict:
    """Wait for the last answers and fresh diagnostics; the counts of the run."""
    run = rec.run
    if args.node == "register":
        rec.wait_answer(run.sent[-1], args.answer_timeout)
    deadline = time.monotonic() + max(args.answer_timeout, 10.0)
    while time.monotonic() < deadline:  # until the diagnostics have seen every scan
        seen = rec.diagnostics_count
        rec.wait_diagnostics(seen, 5.0)
        if int(run.diagnostics.get("scans_received", -1)) >= n:
            break
    rec.wait_diagnostics(rec.diagnostics_count, 5.0)  # one more: counted after processing
    d = run.diagnostics
    keys = (("scans_received", "dropped_scans", "bad_messages", "registrations", "converged",
             "not_converged", "worker_errors") if args.node == "register" else
            ("scans_received", "bad_messages", "steps", "checkpoints_written", "rejections",
             "announcements", "buffer_scans", "evicted_scans", "worker_errors"))
    counts = ({"sent": len(run.sent), "answered": len(run.answered()), "timeouts": run.timeouts}
              if args.node == "register" else {"sent": len(run.sent)})
    return {**counts, **{k: int(d[k]) if str(d.get(k, "")).isdigit() else d.get(k, "?")
                         for k in keys}}


def run_soak(args: argparse.Namespace) -> int:
    """The ``soak`` verb."""
    check_args(args)
    node_params(args, Path(args.out))  # a ConfigError before a results folder exists
    from integer_ros.io.results import make_results_dir

    out = make_results_dir(args.out, f"soak_{args.node}")
    report = soak(args, out)
    text = json.dumps(report, indent=2, default=float)
    (out / "report.json").write_text(text)
    if args.json:
        Path(args.json).write_text(text)
    print(f"results: {out}")
    return 0 if report["passed"] else 1


def add_verbs(sub) -> None:
    p = sub.add_parser("soak", help="thousands of scans through a node: RSS, threads, fds",
                       description="Publish N scans (a bag, looped) into the register or adapt "
                                   "node and judge its resident memory, threads and open fds "
                                   "after a warm-up (PASS: RSS growth < --max-growth percent, no "
                                   "thread or fd growth).")
    add_arguments(p)
    p.set_defaults(func=run_soak)
