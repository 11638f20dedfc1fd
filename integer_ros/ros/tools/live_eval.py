"""``integer-ros evaluate BAG --live``: the offline protocol, scored through the live graph.

1. the register node starts as a real process (``python -m integer_ros register``) with
   the effective config as its params file, reliable QoS and a deep queue;
2. the player publishes the bag's scans into it in lock-step (the next scan leaves when
   the node has answered the previous one, or after a timeout), so nothing is dropped and
   each latency is one scan's, without queueing;
3. every ``~/relative_pose`` and ``~/odometry`` message is recorded into an MCAP bag in
   the results folder;
4. a sequential node registers consecutive scans, so the live evaluation scores exactly
   those pairs (target = the previous answered scan): the paper's per-bin table over
   their distances (a [0, first edge) bin is added: consecutive scans are close), RRE,
   RTE, and the latency from the player's publish to the pose's arrival.

:func:`live_evaluate` runs it and writes the results folder. The offline evaluate restricted
to the same pairs (:func:`offline_outcomes`) gives the same numbers; a test checks it.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import numpy as np

from integer_ros.config import RegisterNodeConfig, RegisterNodeSection, RegistratorConfig, to_dict
from integer_ros.errors import BagError, ConfigError
from integer_ros.evaluation.metrics import PairOutcome, TestPair, score_pair
from integer_ros.evaluation.replay import EvaluateOptions
from integer_ros.ros.tools.harness import (
    ANSWER_TIMEOUT_S,
    NODE_NAME,
    READY_TIMEOUT_S,
    Answer,
    LiveRun,
    NodeProcess,
    Recorder,
    RosGraph,
    ros_environment,
    wait_until,
)

LIVE_QUEUE = 1000  # lock-step never queues more than one scan; this only guards the policy


def node_config(cfg: RegistratorConfig) -> RegisterNodeConfig:
    """The node config for an evaluation: ``cfg``'s registration, reliable, sequential."""
    section = cfg.node if isinstance(cfg, RegisterNodeConfig) else RegisterNodeSection()
    section = dataclasses.replace(section, mode="sequential", qos="reliable",
                                  keyframe_distance=0.0, keyframe_time=0.0,
                                  queue_size=max(section.queue_size, LIVE_QUEUE),
                                  watch_weights=False)
    base = {f.name: getattr(cfg, f.name) for f in dataclasses.fields(RegistratorConfig)}
    return RegisterNodeConfig(**base, node=section)


def write_params_file(path: Path, cfg: RegisterNodeConfig) -> Path:
    """``register: ros__parameters: {...}``: the form ``--params-file`` reads."""
    import yaml

    path.write_text(yaml.safe_dump({NODE_NAME: {"ros__parameters": to_dict(cfg)}},
                                   sort_keys=False))
    return path


def replay(bag: Path, node_cfg: RegisterNodeConfig, out_dir: Path, points_topic: str = "/points",
           progress: bool = True, lockstep: bool = True, rate: float = 1000.0,
           env: dict[str, str] | None = None, node_args: tuple[str, ...] = ()) -> LiveRun:
    """Start the node, play ``points_topic`` of ``bag`` into it, record its answers.

    ``node_args`` are extra ``--ros-args`` of the node (e.g. ``--log-level debug``).
    """
    from integer_ros.ros.player import Player, PlayOptions

    env = ros_environment(env)
    params = write_params_file(out_dir / "register_params.yaml", node_cfg)
    graph = RosGraph("integer_ros_live_eval", env)
    node_proc = None
    try:
        recorder = Recorder(graph.node, lockstep=lockstep, points_topic=points_topic)
        player = Player(graph.node, bag, PlayOptions(rate=rate, topics=[points_topic],
                                                     qos="reliable", progress=progress),
                        before_publish=recorder.before_publish)
        node_proc = NodeProcess(params, out_dir / "register_node.log",
                                ["-r", f"points:={points_topic}", *node_args], env=env)
        pub = player.publishers[points_topic]
        wait_until(lambda: pub.get_subscription_count() > 0 and recorder.outputs_matched(),
                   READY_TIMEOUT_S, "the node to subscribe and advertise", node_proc)
        time.sleep(0.5)  # let reliable endpoints finish matching both ways
        player.play()
        run = recorder.run
        if run.sent:
            recorder.wait_answer(run.sent[-1], ANSWER_TIMEOUT_S)
        seen = recorder.diagnostics_count
        recorder.wait_diagnostics(seen, 3 * node_cfg.node.diagnostics_period + 2.0)
        run.node_exit_code = node_proc.stop()
        node_proc = None
        return run
    finally:
        if node_proc is not None:
            node_proc.stop()
        graph.close()


def write_results_bag(path: Path, run: LiveRun, node_name: str = NODE_NAME) -> Path:
    """The recorded answers as a rosbag2 MCAP bag (log time = header.stamp)."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_JAZZY)
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        for topic, msgtype, store in (
                (f"/{node_name}/relative_pose", "geometry_msgs/msg/PoseWithCovarianceStamped",
                 run.relative),
                (f"/{node_name}/odometry", "nav_msgs/msg/Odometry", run.odometry)):
            conn = w.add_connection(topic, msgtype, typestore=ts)
            for stamp in sorted(store):
                w.write(conn, stamp, store[stamp].raw)
    return path


# --------------------------------------------------------------------------- scoring

def live_edges(edges: tuple[float, ...]) -> tuple[float, ...]:
    """Consecutive scans are ~1 m apart: add a [0, first edge) bin."""
    return edges if edges[0] <= 0 else (0.0, *edges)


def consecutive_pairs(run: LiveRun, gt_stamps: np.ndarray, T_world: np.ndarray,
                      edges: tuple[float, ...]) -> list[tuple[TestPair, Answer | None]]:
    """The pairs the node registered: each answered scan onto the previous answered one."""
    from integer_ros.geometry import invert

    index = {int(s): i for i, s in enumerate(gt_stamps)}
    missing = [s for s in run.sent if s not in index]
    if missing:
        raise BagError(f"{len(missing)} played scans have no ground-truth pose at their stamp "
                       f"(first {missing[0]} ns)")
    answered = run.answered()
    out = []
    for prev, cur in zip(answered, answered[1:]):
        i, j = index[prev], index[cur]
        d = float(np.linalg.norm(T_world[j, :3, 3] - T_world[i, :3, 3]))
        b = int(np.searchsorted(edges, d, side="right")) - 1
        if not 0 <= b < len(edges) - 1:
            continue  # beyond the last edge: outside the table, as offline
        out.append((TestPair(i, j, b, d, invert(T_world[i]) @ T_world[j]),
                    run.relative.get(cur)))
    return out


def score_live(pairs: list[tuple[TestPair, Answer | None]], run: LiveRun,
               inlier_threshold: float) -> list[PairOutcome]:
    """Score each pair; a scan without a pose counts as a failed registration."""
    from integer_ros.registration.odometry import inliers_from_covariance
    from integer_ros.ros.msgs import covariance_from_msg, matrix_from_pose

    outcomes = []
    for pair, ans in pairs:
        if ans is None:
            outcomes.append(score_pair(pair, np.eye(4), False, 0, float("nan")))
            continue
        converged, inliers = inliers_from_covariance(covariance_from_msg(ans.msg),
                                                     inlier_threshold)
        latency = (ans.t_recv - run.t_sent[ans.stamp_ns]) * 1e3
        outcomes.append(score_pair(pair, matrix_from_pose(ans.msg.pose.pose), converged,
                                   inliers, latency))
    return outcomes


def offline_outcomes(bag: Path, cfg: RegistratorConfig, pairs: list[TestPair],
                     points_topic: str = "/points") -> list[PairOutcome]:
    """The offline evaluate (same Registrator, same bag decoding) on the given pairs."""
    from integer_ros.evaluation.replay import evaluate_pairs
    from integer_ros.io.bag import iter_scans
    from integer_ros.registration.registrator import Registrator

    clouds = list(iter_scans(bag, topic=points_topic))
    return evaluate_pairs(Registrator(cfg), clouds, pairs)


def _stats(values) -> tuple[float, float]:
    v = np.asarray([x for x in values if np.isfinite(x)], dtype=np.float64)
    return (float(np.median(v)), float(np.percentile(v, 95))) if len(v) else (np.nan, np.nan)


def latency_summary(run: LiveRun) -> dict[str, float]:
    """Per-scan latencies (ms), median and p95 of each.

    ``end_to_end``: the player's publish -> ``~/relative_pose`` received here;
    ``node_total`` and its stages: the node's own ``~/timing`` of the same scan (callback
    entry -> publish); ``graph_overhead``: their difference per scan (the cloud's and the
    pose's trips through DDS and the executors' hand-offs); ``transfer``: publish -> the
    raw cloud at a probe subscriber here (the cloud's trip alone).
    """
    stamps = [s for s in run.sent if s in run.relative]
    e2e = {s: (run.relative[s].t_recv - run.t_sent[s]) * 1e3 for s in stamps}
    out: dict[str, float] = {"scans": len(stamps)}
    series = {"end_to_end": list(e2e.values()),
              "graph_overhead": [e2e[s] - run.timing[s]["node_total"] for s in stamps
                                 if "node_total" in run.timing.get(s, {})],
              "transfer": list(run.transfer_ms())}
    for stage in ("node_total", "decode", "queue_wait", "describe", "register"):
        series[stage] = [run.timing[s].get(stage, np.nan) for s in stamps if s in run.timing]
    for name, values in series.items():
        out[f"{name}_ms_median"], out[f"{name}_ms_p95"] = _stats(values)
    return out


def format_latency(lat: dict[str, float]) -> str:
    def ms(name: str) -> str:
        return f"median {lat[name + '_ms_median']:.0f} ms, p95 {lat[name + '_ms_p95']:.0f} ms"

    return (f"live latency over {lat['scans']} scans, player publish -> relative pose "
            f"received: {ms('end_to_end')}\n"
            f"  in the node (callback -> publish, ~/timing): {ms('node_total')} "
            f"(describe {lat['describe_ms_median']:.0f}, register "
            f"{lat['register_ms_median']:.0f}, decode {lat['decode_ms_median']:.1f} ms)\n"
            f"  graph (end-to-end minus node, per scan): median "
            f"{lat['graph_overhead_ms_median']:.1f} ms, p95 {lat['graph_overhead_ms_p95']:.1f} ms"
            f"; of it the cloud's DDS transfer: median {lat['transfer_ms_median']:.1f} ms, "
            f"p95 {lat['transfer_ms_p95']:.1f} ms")


@dataclasses.dataclass(frozen=True)
class LiveEvaluation:
    """A live evaluation: its table row, latencies, answers and results folder."""

    name: str
    summary: dict
    latency: dict[str, float]
    sent: int
    unanswered: int
    timeouts: int
    node_exit_code: int | None
    out: Path


def live_evaluate(opts: EvaluateOptions, cfg: RegistratorConfig) -> LiveEvaluation:
    """The offline protocol's table through a live register node fed by the player.

    Replays the single bag of ``opts`` and writes the config, the recorded poses,
    ``pairs.csv``, ``summary.json`` and ``latency.json`` into a new folder under ``opts.out``.
    """
    from integer_ros.evaluation.metrics import summarize, write_outcomes_csv, write_summary_json
    from integer_ros.io.bag import read_gt_poses
    from integer_ros.io.results import make_results_dir, save_config, save_json

    if len(opts.bags) != 1:
        raise ConfigError("--live replays one bag at a time")
    bag = Path(opts.bags[0])
    gt_stamps, T_world = read_gt_poses(bag, topic=opts.pose_topic)
    if len(gt_stamps) == 0:
        raise BagError(f"{bag}: no ground truth on {opts.pose_topic}; evaluate needs poses")
    node_cfg = node_config(cfg)
    out = make_results_dir(opts.out, "evaluate_live")
    save_config(out, to_dict(node_cfg))
    run = replay(bag, node_cfg, out, points_topic=opts.points_topic, progress=opts.progress)
    write_results_bag(out / "poses", run)
    edges = live_edges(tuple(opts.edges))
    thr = (cfg.ransac.distance_threshold if cfg.registration.method == "fpfh-ransac"
           else cfg.sc2pcr.inlier_threshold)
    outcomes = score_live(consecutive_pairs(run, gt_stamps, T_world, edges), run, thr)
    summary = summarize(outcomes, edges)
    method = run.diagnostics.get("method", cfg.registration.method)
    name = f"{method if method != 'learned' else 'learned+sc2pcr'} live"
    lat = latency_summary(run)
    write_outcomes_csv(out / "pairs.csv", outcomes)
    write_summary_json(out / "summary.json", summary,
                       {"bag": str(bag), "method": name, "mode": "live consecutive pairs",
                        "model_id": run.diagnostics.get("model_id", ""),
                        "node_exit_code": run.node_exit_code})
    save_json(out, "latency.json", lat)
    return LiveEvaluation(name, summary, lat, len(run.sent), len(run.sent) - len(run.answered()),
                          run.timeouts, run.node_exit_code, out)
