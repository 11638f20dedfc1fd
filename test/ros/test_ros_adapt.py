"""The adapt node over loopback DDS: a simulated bag played into it trains a tiny network,
accepted checkpoints reach a running register node, a corrupt announcement is refused,
pause / resume / save_now, kill -9 and resume, the guard, the probe guard (the register
node ends on the best checkpoint), and the exit codes."""

import signal
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from ros_helpers import FAST, call_service, merge, read_clouds, reliable, ros2_run, wait_until

from integer_ros.errors import IntegerRosError
from integer_ros.model.checkpoint import BUNDLED
from integer_ros.ros.msgs import cloud_to_msg
from integer_ros.ros.tools.harness import NodeProcess, Recorder
from integer_ros.train.adapt import CheckpointRotation

pytestmark = pytest.mark.ros
ROOT = Path(__file__).resolve().parents[2]
NS = 1_000_000_000
READY_S = 90.0
# config/train_smoke.yaml's sizes: a step takes ~0.3 s on one core
TINY = {"data": {"min_range": 1.0, "max_range": 40.0, "max_points": 4000},
        "model": {"channels": [8, 8, 16, 16], "tr_channels": [16, 16, 16, 16],
                  "out_channels": 16, "num_threads": 1},
        "pairs": {"pair_stride": 2, "gap_min": 1, "gap_max": 4},
        "teacher_student": {"steps": 20, "ema_momentum": 0.9},
        "loss": {"num_pos": 128, "num_hn": 64},
        "fgc": {"num_samples": 256, "min_seeds": 16, "num_labels": 128, "max_iters": 10},
        "pbsa": {"num_pos": 64, "max_hard": 64}, "abcont": {"num_pos": 64, "num_neg": 128},
        "adapt": {"min_scans": 3, "keep_last": 3},
        # the probe guard has its own test below; here every accepted interval is published
        "probe": {"pairs": 0},
        "node": {"diagnostics_period": 0.3}}
OPEN_GUARD = {"guard": {"min_teacher_inliers": 0.0, "min_labelled": 0.0,
                        "min_inliers_vs_first": 0.0}}  # a random tiny teacher labels nothing


class AdaptProcess(NodeProcess):
    """``python -m integer_ros adapt`` with NodeProcess's log and SIGINT stop."""

    def __init__(self, params: dict, log_path: Path, env: dict):
        params_file = log_path.with_suffix(".yaml")
        params_file.write_text(yaml.safe_dump({"adapt": {"ros__parameters": params}}))
        super().__init__(params_file, log_path, env=env, verb="adapt")

    def kill9(self) -> None:
        self.proc.send_signal(signal.SIGKILL)
        self.proc.wait(30)
        self._log.close()


@pytest.fixture
def start_adapt(tmp_path, ros_env):
    procs = []

    def start(params: dict) -> AdaptProcess:
        proc = AdaptProcess(params, tmp_path / f"adapt_{len(procs)}.log", ros_env)
        procs.append(proc)
        return proc

    yield start
    for p in procs:
        if p.alive():
            p.stop()


@pytest.fixture(scope="module")
def start_weights(tmp_path_factory) -> Path:
    """A tiny network's weights, what the shipped ones are to the real node."""
    import torch

    from integer_ros.config import flatten
    from integer_ros.model.checkpoint import save_checkpoint
    from integer_ros.train.adapt import load_adapt_config
    from integer_ros.train.step import build_model

    cfg = load_adapt_config(None, [f"{k}={v}" for k, v in flatten(TINY).items()])
    path = tmp_path_factory.mktemp("weights") / "start.pt"
    return save_checkpoint(path, build_model(cfg.model, 0, torch.device("cpu")), cfg.model)


@pytest.fixture(scope="module")
def unfitted_weights(tmp_path_factory) -> Path:
    """The bundled coarse50 weights with their batch-norm statistics reset: a network whose
    normalisation fits no sensor yet. The statistics its first intervals gather lift its
    probe score (a new best, published); later intervals scatter around it (rolled back).
    A random network cannot serve: its teacher labels nothing, so only the statistics
    move, and its probe score falls from the start's."""
    import torch

    from integer_ros.model.checkpoint import (
        bundled_checkpoint_path,
        model_from_checkpoint,
        save_checkpoint,
    )

    path = bundled_checkpoint_path("coarse50")
    if not path.is_file():
        pytest.skip(f"no bundled coarse50 weights at {path}")
    model, meta = model_from_checkpoint(path)
    for m in model.modules():
        if isinstance(m, torch.nn.modules.batchnorm._BatchNorm):
            m.reset_running_stats()
    return save_checkpoint(tmp_path_factory.mktemp("unfitted") / "start.pt", model,
                           meta["model_cfg"])


def _play(graph, bag: Path) -> None:
    """The bag's /points into the graph (the player, in this process), reliable offer."""
    from integer_ros.ros.player import Player, PlayOptions

    Player(graph.node, bag, PlayOptions(topics=["/points"], qos="reliable", progress=False,
                                        rate=2.0, wait_for_subscribers=1)).play()


def _announcements(graph) -> list[str]:
    """Every checkpoint path announced on the weights topic, in arrival order."""
    from std_msgs.msg import String

    announced: list[str] = []
    graph.node.create_subscription(String, "/integer_ros/weights",
                                   lambda m: announced.append(m.data), reliable(10))
    return announced


def _side_register(start_node):
    """A register node that listens elsewhere: only the adapt node trains on the bag."""
    return start_node(merge(FAST, {"model": {"num_threads": 1},
                                   "node": {"qos": "reliable", "diagnostics_period": 0.3,
                                            "queue_size": 10}}),  # two scans at once
                      "-r", "points:=/register_points")


class Diag:
    """The adapt node's /diagnostics values, read through the harness' Recorder."""

    def __init__(self, graph, node: NodeProcess):
        self.rec, self.node = Recorder(graph.node, node_name="adapt", lockstep=False,
                                       probe=False), node

    def fresh(self, timeout: float = 30.0) -> dict:
        seen = self.rec.diagnostics_count
        wait_until(lambda: self.rec.diagnostics_count > seen + 1, timeout,
                   "fresh adapt diagnostics", self.node)
        return dict(self.rec.run.diagnostics)

    def until(self, cond, what: str, timeout: float = 60.0) -> dict:
        try:
            wait_until(lambda: self.rec.diagnostics_count > 0 and cond(self.rec.run.diagnostics),
                       timeout, what, self.node)
        except IntegerRosError as e:  # the last values say where the node stood
            raise IntegerRosError(f"{e}\nlast diagnostics: {dict(self.rec.run.diagnostics)}") from e
        return dict(self.rec.run.diagnostics)


def _trigger(graph, name: str):
    from std_srvs.srv import Trigger

    return call_service(graph, Trigger, f"/adapt/{name}", timeout=60.0)


def test_adaptation_hot_swap_services_and_resume_after_kill_9(sim_bag, sim_sequence, graph,
                                                               start_node, start_adapt,
                                                               start_weights, tmp_path):
    from sensor_msgs.msg import PointCloud2
    from std_msgs.msg import String

    from integer_ros.model.checkpoint import checkpoint_id

    out = tmp_path / "adapt_out"
    params = merge(merge(TINY, OPEN_GUARD), {"model": {"checkpoint": str(start_weights)},
                                              "adapt": {"out_dir": str(out),
                                                        "checkpoint_every": 3}})
    register = _side_register(start_node)
    adapt = start_adapt(params)
    announced = _announcements(graph)
    reg = Recorder(graph.node, lockstep=False, probe=False)
    diag = Diag(graph, adapt)
    d = diag.until(lambda v: True, "the adapt node", READY_S)
    assert d["steps"] == "0" and d["state"] == "waiting for scans" and d["resumed_from"] == ""
    wait_until(lambda: graph.node.count_subscribers("/integer_ros/weights") >= 2
               and reg.diagnostics_count > 0, READY_S, "the register node", register)

    # a short adaptation run: checkpoints are announced and hot-swapped by the register node
    _play(graph, sim_bag)
    wait_until(lambda: len(announced) >= 1, 60, "an announced checkpoint", adapt)
    assert _trigger(graph, "pause").success
    d = diag.until(lambda v: v["state"] == "paused", "the pause")
    steps = d["steps"]
    assert diag.fresh()["steps"] == steps and int(steps) >= 3  # paused: no step
    wait_until(lambda: announced[-1] == d["last_checkpoint"], 10, "the last announcement")
    last = Path(announced[-1])
    assert last.parent == out.resolve()
    wait_until(lambda: reg.run.diagnostics.get("model_id") == checkpoint_id(last), 30,
               "the register node to load the announced weights", register)
    assert reg.run.diagnostics["method"] == "auto"
    # best effort: scans sent before the node's reader has matched the player's writer are
    # lost (CI once saw 6 of 21 arrive); every scan that arrived is in the buffer
    assert int(d["scans_received"]) >= 3 and d["buffer_scans"] == d["scans_received"]
    assert float(d["steps_per_minute"]) > 0 and d["teacher_inlier_ratio"] != "nan"
    assert d["worker_errors"] == "0" and d["bad_messages"] == "0"

    # a corrupt announcement is refused; the register node keeps the adapted weights
    corrupt = tmp_path / "corrupt.pt"
    corrupt.write_bytes(last.read_bytes()[:3000])
    graph.node.create_publisher(String, "/integer_ros/weights", reliable(1)).publish(
        String(data=str(corrupt)))
    wait_until(lambda: reg.run.diagnostics.get("weights_reload_failures") == "1", 30,
               "the corrupt checkpoint to be refused", register)
    assert reg.run.diagnostics["model_id"] == checkpoint_id(last)
    pub = graph.node.create_publisher(PointCloud2, "/register_points", reliable())
    clouds, _ = read_clouds(sim_sequence)
    wait_until(lambda: pub.get_subscription_count() > 0, 30, "register input", register)
    for k in (0, 1):
        pub.publish(cloud_to_msg(clouds[k], stamp_ns=(50 + k) * NS))
    wait_until(lambda: 51 * NS in reg.run.relative, 60, "a pose with the adapted weights",
               register)
    assert register.alive() and reg.run.diagnostics["worker_errors"] == "0"

    # save_now keeps the steps of a partial interval (resume until there is one)
    for _ in range(5):
        if diag.fresh()["interval_steps"] != "0":
            break
        assert _trigger(graph, "resume").success
        diag.until(lambda v, s=diag.rec.run.diagnostics["steps"]: v["steps"] != s, "a step")
        assert _trigger(graph, "pause").success
        diag.until(lambda v: v["state"] == "paused", "the pause")
    d = diag.fresh()
    assert d["interval_steps"] != "0"
    n_before = len(announced)
    res = _trigger(graph, "save_now")
    assert res.success and "saved and announced" in res.message, res.message
    saved = CheckpointRotation(out, 3).checkpoints()[0]
    assert CheckpointRotation.step_of(saved) == int(d["steps"]) and str(saved) in res.message
    wait_until(lambda: len(announced) > n_before, 10, "the save_now announcement", adapt)
    res = _trigger(graph, "save_now")
    assert res.success and "no step since the last checkpoint" in res.message
    assert _trigger(graph, "resume").success
    diag.until(lambda v: int(v["steps"]) > int(d["steps"]), "training after resume")

    # kill -9, then a restart resumes from the newest checkpoint: the step count goes on
    adapt.kill9()
    newest = CheckpointRotation(out, 3).checkpoints()[0]
    assert len(CheckpointRotation(out, 3).checkpoints()) <= 3  # keep_last
    adapt = start_adapt(params)
    diag = Diag(graph, adapt)
    d = diag.until(lambda v: v["resumed_from"] != "", "the restarted adapt node", READY_S)
    assert d["resumed_from"] == str(newest)
    assert d["steps"] == str(CheckpointRotation.step_of(newest)) and d["steps_this_run"] == "0"
    wait_until(lambda: graph.node.count_subscribers("/points") >= 1, 30, "its subscription")
    for _ in range(3):  # a stale match of the killed node may take the first replay's scans
        _play(graph, sim_bag)
        if int(diag.fresh()["scans_received"]) >= 3:
            break
    d = diag.until(lambda v: int(v["steps_this_run"]) >= 1, "a step after the restart")
    assert int(d["steps"]) > CheckpointRotation.step_of(newest)
    assert adapt.stop() == 0  # Ctrl-C: exit 0, after keeping the steps since the checkpoint
    assert CheckpointRotation.step_of(CheckpointRotation(out, 3).checkpoints()[0]) >= int(
        d["steps"])
    assert register.stop() == 0
    assert "Traceback" not in adapt.log_path.read_text()


def test_guard_refuses_a_collapsed_update(sim_bag, graph, start_adapt, start_weights,
                                          tmp_path):

    out = tmp_path / "adapt_out"
    params = merge(TINY, {"model": {"checkpoint": str(start_weights)},
                          "adapt": {"out_dir": str(out), "checkpoint_every": 1},
                          "guard": {"min_teacher_inliers": 1e9}})  # nothing can pass
    adapt = start_adapt(params)
    announced = _announcements(graph)
    diag = Diag(graph, adapt)
    diag.until(lambda v: True, "the adapt node", READY_S)
    _play(graph, sim_bag)
    d = diag.until(lambda v: int(v["rejections"]) >= 2, "two refused updates")
    assert "guard.min_teacher_inliers" in d["last_rejection"]
    assert d["last_checkpoint"] == str(out / "adapt-00000000.pt")  # the start weights stay
    assert d["checkpoints_written"] == "0" and announced == [] and d["worker_errors"] == "0"
    assert [p.name for p in CheckpointRotation(out, 3).checkpoints()] == ["adapt-00000000.pt"]
    assert "update refused" in d["state"] or "update refused" in diag.fresh()["state"]
    assert adapt.stop() == 0


def test_the_register_node_only_ever_receives_the_best_checkpoint(
        sim_bag, graph, start_node, start_adapt, unfitted_weights, tmp_path):
    """The probe on: a checkpoint is announced only when its probe score beats the best
    (margin 0 here: the gains of single steps are small), the rest roll back; the register
    node ends on the best, the score history is in the folder."""
    import json

    from integer_ros.model.checkpoint import checkpoint_id

    out = tmp_path / "adapt_out"
    params = merge(merge(TINY, OPEN_GUARD), {
        "model": {"checkpoint": str(unfitted_weights)},
        "adapt": {"out_dir": str(out), "checkpoint_every": 1, "keep_last": 100},
        "schedule": {"gap_max_s": 1.0, "start_s": 0.5},
        "probe": {"pairs": 3, "min_span_s": 1.0, "min_reference_inliers": 20, "margin": 0.0,
                  "num_samples": 1000}})
    register = _side_register(start_node)
    adapt = start_adapt(params)
    announced = _announcements(graph)
    reg = Recorder(graph.node, lockstep=False, probe=False)
    diag = Diag(graph, adapt)
    diag.until(lambda v: True, "the adapt node", READY_S)
    wait_until(lambda: graph.node.count_subscribers("/integer_ros/weights") >= 2
               and reg.diagnostics_count > 0, READY_S, "the register node", register)
    _play(graph, sim_bag)
    d = diag.until(lambda v: int(v["checkpoints_written"]) >= 1 and int(v["rollbacks"]) >= 1,
                   "a published and a rolled-back interval", 240)
    assert int(d["probe_pairs"]) >= 1 and d["probe_best"] != "nan"
    assert _trigger(graph, "pause").success
    d = diag.until(lambda v: v["state"].startswith("paused"), "the pause")  # + a WARN
    wait_until(lambda: announced and announced[-1] == d["last_checkpoint"], 10,
               "the best's announcement")
    history = json.loads((out / "scores.json").read_text())
    published = [r for r in history if r["decision"] == "published"]
    assert [str(Path(r["checkpoint"]).resolve()) for r in published] == announced
    best = history[0]["best_score"]
    assert history[0]["decision"] == "start"
    for r in history[1:]:  # every announcement a new best; everything else not announced
        if r["decision"] == "published":
            assert r["probe_score"] >= best
            best = r["probe_score"]
        else:
            assert r["decision"] in ("rolled back", "kept training", "refused") and (
                r["checkpoint"] == "")
        assert r["best_score"] == best
    assert f"{best:.4f}" == d["probe_best"]
    assert (out / "scores.csv").read_text().count("\n") == len(history) + 1
    newest = CheckpointRotation(out, 100).checkpoints()[0]
    assert str(newest) == d["last_checkpoint"] == announced[-1]
    wait_until(lambda: reg.run.diagnostics.get("model_id") == checkpoint_id(newest), 30,
               "the register node on the best", register)
    assert adapt.stop() == 0 and register.stop() == 0
    # the shutdown closes the open interval: still only bests in the folder
    final = json.loads((out / "scores.json").read_text())
    assert all(r["decision"] != "published" or r["probe_score"] >= best for r in final[
        len(history):])


MODULE = [sys.executable, "-m", "integer_ros", "adapt"]
SCRIPT = ros2_run("adapt")


@pytest.mark.parametrize("cmd, args, line", [
    (SCRIPT, ["-p", "adapt.keep_last:=0"],
     "adapt: error: adapt.checkpoint_every and adapt.keep_last must be >= 1"),
    (MODULE, ["-p", "sti.steps:=3"],  # stage 1 is not the node's
     "adapt: error: unknown config key(s): sti; valid: abcont, adapt, data, deterministic, "
     "fgc, guard, loss, matching, mds, model, motion_gate, node, pairs, pbsa, probe, sc2pcr, "
     "schedule, seed, teacher_student"),
    (SCRIPT, ["-p", "model.checkpoint:=/nonexistent/w.pt"],
     "adapt: error: checkpoint '/nonexistent/w.pt' does not exist (model.checkpoint); use "
     + ", ".join(map(repr, BUNDLED)) + ", 'none' or the path of a trained checkpoint"),
])
def test_bad_parameters_exit_2_with_one_line(cmd, args, line, ros_env, tmp_path):
    proc = subprocess.run(cmd + ["--ros-args", "--params-file", str(ROOT / "config" / "adapt.yaml"),
                                 "-p", f"adapt.out_dir:={tmp_path / 'out'}", *args],
                          env=ros_env, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert [ln for ln in proc.stderr.strip().splitlines() if ln] == [line], proc.stderr
    assert not (tmp_path / "out").exists()
