"""`bench --sections memory`: peak resident memory of the register and the adapt node.

Each node runs as a child process (the register node through
:class:`~integer_ros.ros.tools.harness.NodeProcess`, the adapt node as ``python -m integer_ros
adapt``) with its shipped parameters (``config/register.yaml``, ``config/adapt.yaml``),
reliable QoS and the bench network (:func:`~.common.save_bench_weights`).  Over loopback
DDS this process publishes ``--scans`` scans to it:

- register: in lock-step, each scan after the answer to the previous one;
- adapt: all of them, then it waits until ``--adapt-steps`` training steps are done
  (``adapt.min_scans`` = the scans fed, so training starts at once).

Then ``VmHWM`` (peak RSS) is read from ``/proc/<pid>/status`` before the node is stopped.
The nodes run one after the other, never side by side.  Targets: register
1.5 GB, adapt 6 GB (decimal, 1e9 bytes).  rclpy is imported only inside this module's
functions; without it the section reports itself skipped.
"""

from __future__ import annotations

import importlib
import os
import random
import tempfile
import time
from pathlib import Path

from integer_ros.bench.common import BenchError
from integer_ros.bench.options import BenchOptions

TARGETS_MB = {"register": 1500.0, "adapt": 6000.0}
DEFAULT_SCANS = 4  # fed to each node (at least 2: one pair); seconds on small scans
TOPIC = "/bench/points"  # and nodes named bench_<node>_<pid>_<n>: no crosstalk on a domain
STEP_TIMEOUT_S = 900.0  # one full-size teacher-student step on a busy 2-core CPU: minutes
STAMP0_NS = 1_000_000_000_000  # scans 0.1 s apart from here (adapt.max_scan_interval is 1 s)


def proc_status_mb(pid: int) -> dict[str, float]:
    """``VmHWM`` (peak) and ``VmRSS`` (now) of a live process in MB (1e6 bytes)."""
    out = {}
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        key, _, value = line.partition(":")
        if key in ("VmHWM", "VmRSS"):
            out[key] = int(value.split()[0]) * 1024 / 1e6  # kB -> MB
    return out


def _environment() -> dict[str, str]:
    from integer_ros.ros.tools.harness import ros_environment

    env = ros_environment()
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"  # whatever the shell says: loopback
    return env


def _unique(node: str) -> str:
    """A node name no other graph on the domain uses: its outputs are the bench's alone."""
    return f"bench_{node}_{os.getpid()}_{random.randrange(10**6)}"


def _adapt_process(params_file: Path, log_path: Path, env: dict, name: str):
    """The adapt node as a child, with NodeProcess's log, ``alive`` and SIGINT ``stop``."""
    from integer_ros.ros.tools.harness import NodeProcess

    return NodeProcess(params_file, log_path, ["-r", f"points:={TOPIC}", "-r",
                                               f"__node:={name}"], env, verb="adapt")


def _params_file(path: Path, cfg) -> Path:
    """The parameters for any node name (``/**``): the bench renames its nodes."""
    import yaml

    from integer_ros.config import to_dict

    path.write_text(yaml.safe_dump({"/**": {"ros__parameters": to_dict(cfg)}},
                                   sort_keys=False))
    return path


def _publisher(graph):
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import PointCloud2

    qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100,
                     reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.VOLATILE)
    return graph.node.create_publisher(PointCloud2, TOPIC, qos)


def _message(points, k: int):
    from integer_ros.io.cloud import Cloud
    from integer_ros.ros.msgs import cloud_to_msg

    return cloud_to_msg(Cloud(points, frame_id="velodyne"), stamp_ns=STAMP0_NS + k * 10**8)


def run_register(graph, env, clouds, tmp: Path, overrides: list[str]) -> dict:
    """Peak RSS of the register node after registering ``clouds`` in lock-step."""
    from integer_ros.bench.common import repo_file
    from integer_ros.config import RegisterNodeConfig, load_config
    from integer_ros.ros.tools.harness import (
        ANSWER_TIMEOUT_S,
        READY_TIMEOUT_S,
        NodeProcess,
        Recorder,
        wait_until,
    )
    from integer_ros.ros.tools.live_eval import node_config

    cfg = node_config(load_config(RegisterNodeConfig, repo_file("config", "register.yaml"),
                                  overrides, node_name="register"))
    params = _params_file(tmp / "register_params.yaml", cfg)
    name = _unique("register")
    rec = Recorder(graph.node, node_name=name, lockstep=False, points_topic=TOPIC, probe=False)
    pub = _publisher(graph)
    node = NodeProcess(params, tmp / "register.log",
                       ["-r", f"points:={TOPIC}", "-r", f"__node:={name}"], env=env)
    try:
        wait_until(lambda: pub.get_subscription_count() > 0 and rec.outputs_matched(),
                   READY_TIMEOUT_S, "the register node", node)
        time.sleep(0.5)  # reliable endpoints finish matching both ways
        for k, pts in enumerate(clouds):
            stamp = STAMP0_NS + k * 10**8
            pub.publish(_message(pts, k))
            wait_until(lambda: stamp in rec.run.relative or stamp in rec.run.odometry,
                       ANSWER_TIMEOUT_S, f"the answer to scan {k}", node)
        mem = proc_status_mb(node.proc.pid)
        answered = len(set(rec.run.relative) | set(rec.run.odometry))
    finally:
        node.stop()
    return {"peak_rss_mb": mem["VmHWM"], "rss_end_mb": mem["VmRSS"], "scans_fed": len(clouds),
            "answered": int(answered)}


def run_adapt(graph, env, clouds, tmp: Path, overrides: list[str], steps: int) -> dict:
    """Peak RSS of the adapt node after ``steps`` training steps on ``clouds``."""
    from integer_ros.bench.common import repo_file
    from integer_ros.ros.tools.harness import READY_TIMEOUT_S, Recorder, wait_until
    from integer_ros.train.adapt import load_adapt_config

    cfg = load_adapt_config(repo_file("config", "adapt.yaml"), [
        f"adapt.out_dir={tmp / 'adapt_out'}", f"adapt.min_scans={max(2, len(clouds))}",
        f"adapt.max_steps={steps}", "node.qos=reliable", "node.diagnostics_period=0.5",
        *overrides])
    params = _params_file(tmp / "adapt_params.yaml", cfg)
    name = _unique("adapt")
    rec = Recorder(graph.node, node_name=name, lockstep=False, probe=False)
    pub = _publisher(graph)
    node = _adapt_process(params, tmp / "adapt.log", env, name)
    try:
        wait_until(lambda: pub.get_subscription_count() > 0 and rec.diagnostics_count > 0,
                   READY_TIMEOUT_S, "the adapt node", node)
        time.sleep(0.5)
        for k, pts in enumerate(clouds):
            pub.publish(_message(pts, k))
        wait_until(lambda: int(rec.run.diagnostics.get("steps", 0)) >= steps
                   or int(rec.run.diagnostics.get("worker_errors", 0)) > 0, STEP_TIMEOUT_S,
                   f"{steps} adaptation step(s)", node)
        mem = proc_status_mb(node.proc.pid)
        diag = dict(rec.run.diagnostics)
        if int(diag.get("worker_errors", 0)):
            raise BenchError(f"the adapt node's training step failed:\n{node.log_tail()}")
    finally:
        node.stop()
    return {"peak_rss_mb": mem["VmHWM"], "rss_end_mb": mem["VmRSS"], "scans_fed": len(clouds),
            "steps": int(diag.get("steps", 0)), "worker_errors": int(diag.get(
                "worker_errors", 0)), "scans_received": int(diag.get("scans_received", 0))}


def run(args: BenchOptions) -> dict:
    try:
        importlib.import_module("rclpy")
    except ImportError as err:
        return {"skipped": f"rclpy is not importable ({err})", "rows": []}
    from integer_ros.bench.common import load_scans, resize, save_bench_weights
    from integer_ros.ros.tools.harness import RosGraph

    n, steps = max(2, args.scans or DEFAULT_SCANS), max(1, getattr(args, "adapt_steps", 1))
    scans = load_scans(args.scan_source, list(range(n)))
    clouds = [resize(c, args.points, seed=k) for k, c in enumerate(scans.clouds)]
    env = _environment()
    graph = RosGraph(f"integer_ros_bench_{random.randrange(10**6)}", env)
    rows = []
    try:
        with tempfile.TemporaryDirectory(prefix="integer_bench_mem_") as tmp:
            tmp = Path(tmp)
            weights_file, weights = save_bench_weights(tmp)
            common = [f"model.checkpoint={weights_file}"]
            if args.threads:
                common.append(f"model.num_threads={args.threads}")
            for name, fn in (("register", lambda: run_register(graph, env, clouds, tmp, common)),
                             ("adapt", lambda: run_adapt(graph, env, clouds, tmp, common,
                                                         steps))):
                r = {"node": name, **fn(), "target_mb": TARGETS_MB[name]}
                r["within_target"] = r["peak_rss_mb"] <= r["target_mb"]
                rows.append(r)
    finally:
        graph.close()
    return {"rows": rows, "weights": weights, "scans": scans.source,
            "points_mean": float(sum(len(c) for c in clouds) / len(clouds)),
            "domain_id": env["ROS_DOMAIN_ID"]}


def format_lines(res: dict) -> list[str]:
    if res.get("skipped"):
        return [f"memory: skipped: {res['skipped']}"]
    lines = [f"memory: {res['rows'][0]['scans_fed']} scans of {res['scans']} "
             f"({res['points_mean']:.0f} points) over loopback DDS (domain "
             f"{res['domain_id']}); weights: {res['weights']}",
             f"{'node':<9} {'peak RSS MB':>12} {'end RSS MB':>11} {'target MB':>10} "
             f"{'within':>7}  work done"]
    for r in res["rows"]:
        done = (f"{r['answered']}/{r['scans_fed']} scans answered" if r["node"] == "register"
                else f"{r['steps']} step(s), {r['worker_errors']} worker errors")
        lines.append(f"{r['node']:<9} {r['peak_rss_mb']:>12.0f} {r['rss_end_mb']:>11.0f} "
                     f"{r['target_mb']:>10.0f} {'yes' if r['within_target'] else 'NO':>7}  "
                     f"{done}")
    return lines
