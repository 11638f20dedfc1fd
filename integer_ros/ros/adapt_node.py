"""The ``adapt`` node: unsupervised online adaptation to the LiDAR on a PointCloud2 topic.

Thin by design: the subscription only queues each message; an intake thread decodes and
thins the scans, in arrival order, into the buffer of :class:`~integer_ros.train.adapt.Adapter`
(pure, no rclpy); one worker thread (the main thread under ``main()``) trains with the
offline trainer's teacher-student step and closes an interval every
``adapt.checkpoint_every`` steps: the guard and the pose-free probe score decide whether
the interval's weights are published (a new best: atomic checkpoint, announced on
``node.weights_topic``, where the register node hot-swaps them), trained on, or rolled
back to the best. The register node is only ever sent the best checkpoint. Topics,
parameters and services: docs/ROS_INTERFACE.md.
"""

from __future__ import annotations

import sys
import threading
from collections import Counter
from pathlib import Path

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.logging import get_logger
from rclpy.node import Node
from sensor_msgs.msg import PointCloud2
from std_msgs.msg import String
from std_srvs.srv import Trigger

from integer_ros.errors import CloudFormatError
from integer_ros.ros.heap import trim_heap
from integer_ros.ros.msgs import cloud_from_msg, diagnostic_array, diagnostic_status, stamp_to_ns
from integer_ros.ros.pairing import DropOldestQueue
from integer_ros.ros.params import declare_config
from integer_ros.ros.register_node import WEIGHTS_QOS, input_qos
from integer_ros.ros.spin import LoopNode, run_node
from integer_ros.ros.stats import period_alarms
from integer_ros.train.adapt import AdaptNodeConfig

NODE_NAME = "adapt"
LOG_THROTTLE_S = 5.0
IDLE_S = 0.1  # the worker's poll while paused or waiting for scans
SAVE_TIMEOUT_S = 600.0  # ~/save_now waits for the step in progress (minutes on a slow CPU)


class AdaptNode(LoopNode, Node):
    """Buffers the scans of ``points`` and adapts the network to them in a worker thread."""

    def __init__(self, worker_thread: bool = True, **kwargs):
        """``worker_thread=False``: the caller runs :meth:`run_worker` (main() does, in the
        main thread, where torch's kernels run at full speed: ros/spin.py)."""
        super().__init__(NODE_NAME, **kwargs)
        # ConfigError: main() prints it and exits 2; nothing here is writable at run time
        self.cfg: AdaptNodeConfig = declare_config(self, AdaptNodeConfig, writable=())
        # torch: after the parameters
        from integer_ros.config import resolve_device
        from integer_ros.train.adapt import Adapter, apply_torch_settings

        device = resolve_device(self.cfg.model.device)
        apply_torch_settings(self.cfg, device)
        self.adapter = Adapter(self.cfg, device)  # resume or start; CheckpointError: exit 2
        self.counts: Counter[str] = Counter()
        self._period: Counter[str] = Counter()  # since the last diagnostics message
        self._count_lock = threading.Lock()
        self._last_bad = self._last_rejection = ""
        self._paused, self._busy, self._stop = threading.Event(), False, threading.Event()
        self._save_wanted, self._save_done = threading.Event(), threading.Event()
        self._save_result = (False, "")

        n = self.cfg.node
        # Why an intake thread: rclpy's MultiThreadedExecutor busy-waits while a callback
        # of a mutually exclusive group runs and a message of that group is ready; thinning
        # in the callback cost ~18 % of a core in that spin, next to the ~17 % of the thinning
        # itself, on cores the training needs (py-spy of a VLP-16 adaptation).
        self.intake: DropOldestQueue = DropOldestQueue(max(1, n.reliable_depth))
        self._intake_thread = threading.Thread(target=self._intake_loop, name="adapt-intake",
                                               daemon=True)
        self._intake_thread.start()
        inputs, control, diag = (MutuallyExclusiveCallbackGroup() for _ in range(3))
        self.create_subscription(PointCloud2, "points", self._on_points, input_qos(n),
                                 callback_group=inputs)
        self.pub_weights = (self.create_publisher(String, n.weights_topic, WEIGHTS_QOS)
                            if n.weights_topic else None)
        self.pub_diag = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self.create_service(Trigger, "~/pause", self._on_pause, callback_group=control)
        self.create_service(Trigger, "~/resume", self._on_resume, callback_group=control)
        self.create_service(Trigger, "~/save_now", self._on_save_now, callback_group=control)
        self.create_timer(n.diagnostics_period, self._publish_diagnostics, callback_group=diag)

        self._start_worker(worker_thread, "adapt-worker")
        self._log_start()

    def _log_start(self) -> None:
        a, log = self.adapter, self.get_logger()
        for skipped in a.skipped:
            log.warning(f"skipping an unreadable checkpoint: {skipped}")
        origin = (f"resumed from {a.resumed_from}" if a.resumed_from
                  else f"starting from {a.start_weights}")
        log.info(f"{origin} at step {a.step}; checkpoints every "
                 f"{self.cfg.adapt.checkpoint_every} steps in {a.rotation.folder}, announced "
                 f"on {self.cfg.node.weights_topic or '(nothing)'}; listening on "
                 f"{self.resolve_topic_name('points')} ({self.cfg.node.qos})")

    # ------------------------------------------------------------------ callbacks (fast)
    def _on_points(self, msg: PointCloud2) -> None:
        self._count("scans_received")
        if self.intake.put(msg) is not None:
            self.get_logger().warning(
                f"intake falling behind: dropped the oldest waiting scan ({self.intake.dropped} "
                f"so far; node.reliable_depth={self.intake.maxsize})",
                throttle_duration_sec=LOG_THROTTLE_S)

    def _intake_loop(self) -> None:
        """Decode and buffer the queued scans in arrival order, until the node stops."""
        while True:
            msg = self.intake.get(timeout=0.2)
            if msg is None:
                if self.intake.closed:
                    return
                continue
            try:
                self._take(msg)
            except Exception as err:  # noqa: BLE001 - one bad scan must not end the intake
                self._bad_message(f"scan failed in the intake: {type(err).__name__}: {err}")

    def _take(self, msg: PointCloud2) -> None:
        try:
            cloud = cloud_from_msg(msg)
        except (CloudFormatError, ValueError, TypeError) as err:
            self._bad_message(f"undecodable PointCloud2: {err}")
            return
        d = self.cfg.data
        if self.adapter.add_scan(stamp_to_ns(msg.header.stamp), cloud.points) == 0:
            self._bad_message(f"no finite points within [{d.min_range}, {d.max_range}] m")

    def _count(self, key: str, n: int = 1) -> None:
        with self._count_lock:
            self.counts[key] += n
            self._period[key] += n

    def _bad_message(self, reason: str) -> None:
        self._count("bad_messages")
        self._last_bad = reason
        self.get_logger().warning(f"skipping scan: {reason}", throttle_duration_sec=LOG_THROTTLE_S)

    # ------------------------------------------------------------------ worker
    def _work(self) -> None:
        a = self.adapter
        while not self._stop.is_set():
            if self._save_wanted.is_set():
                self._save_wanted.clear()
                self._save_result = self._guarded("~/save_now", self._save) or (
                    False, "the checkpoint failed; see the node's log")
                self._save_done.set()
            if self._paused.is_set() or not a.ready():
                self._stop.wait(IDLE_S)
                continue
            self._busy = True
            stats = self._guarded("a training step", a.train_step)
            if stats is not None and (a.interval_due() or a.done()):
                self._guarded("the checkpoint", self._close_interval)
            trim_heap()  # a step takes seconds; the trim ~1 ms (integer_ros/ros/heap.py)
            self._busy = False

    def _guarded(self, what: str, fn):
        """``fn()``; an exception is logged and counted, never ends the worker."""
        try:
            return fn()
        except Exception as err:  # noqa: BLE001 - a bad batch or a full disk: keep running
            self._count("worker_errors")
            self.get_logger().error(f"{what} failed with {type(err).__name__}: {err}",
                                    throttle_duration_sec=LOG_THROTTLE_S)
            self._stop.wait(1.0)
            return None

    def _close_interval(self, announce: bool = True):
        """Guard and score the steps since the last decision; publish (a new best), train
        on, or roll back to the best."""
        a, log = self.adapter, self._log()
        if a.probe is None and a.cfg.probe.pairs and a.interval:
            a.choose_probe()  # a save before the first step's probe: fix it now
        outcome = a.close_interval()
        if outcome is None:
            return None
        v, d = outcome.verdict, outcome.decision
        labels = (f"mean teacher inliers {v.teacher_inliers:.1f}, labelled {v.labelled:.2f}, "
                  f"loss {v.loss:.3f}, gap top {a.schedule.top_s:.2f} s")
        steps = f"steps {outcome.step - v.steps}-{outcome.step}"
        if d == "published":
            path = str(Path(outcome.path).resolve())
            log.info(f"step {outcome.step}: new best {path} ({a.history.rows[-1]['reason']}; "
                     f"{labels})")
            if announce:
                self._announce(path)
        elif d == "kept training":
            log.info(f"{steps}: not published ({a.history.rows[-1]['reason']}; {labels}); "
                     f"the register node keeps {a.accepted.name}")
        else:
            self._count("rejections" if d == "refused" else "rollbacks")
            reason = a.history.rows[-1]["reason"]
            self._last_rejection = f"step {outcome.step}: {d}: {reason}"
            log.warning(f"{d} the update of {steps}: {reason}; training goes on from the "
                        f"best, {a.accepted.name} ({labels})")
        return outcome

    def _log(self):
        """The node's logger; once the context is shut down, one that skips /rosout."""
        if self.context.ok():
            return self.get_logger()
        return get_logger(f"{self.get_logger().name}.shutdown")

    def _announce(self, path: str) -> None:
        if self.pub_weights is None or not self.context.ok():
            return
        try:
            self.pub_weights.publish(String(data=path))
        except Exception as err:  # noqa: BLE001 - shutting down: the context went away
            self.get_logger().warning(f"{path} not announced: {err}")
            return
        self._count("announcements")

    def _save(self) -> tuple[bool, str]:
        """~/save_now, on the worker thread: close the interval now."""
        outcome = self._close_interval()
        a = self.adapter
        if outcome is None:
            return True, (f"no step since the last checkpoint: the best is "
                          f"{Path(a.accepted).resolve()}")
        reason = a.history.rows[-1]["reason"]
        if outcome.decision == "published":
            return True, (f"saved and announced {Path(outcome.path).resolve()} (step {a.step}; "
                          f"{reason})")
        if outcome.decision == "kept training":
            return True, (f"not a new best ({reason}); the best stays "
                          f"{Path(a.accepted).resolve()}")
        return False, (f"{outcome.decision}: {reason}; kept {Path(a.accepted).resolve()}")

    # ------------------------------------------------------------------ services
    def _on_pause(self, _request, response):
        was = self._paused.is_set()
        self._paused.set()
        response.success = True
        response.message = ("already paused" if was else
                            f"pausing after the step in progress (step {self.adapter.step})"
                            if self._busy else f"paused at step {self.adapter.step}")
        return response

    def _on_resume(self, _request, response):
        was = self._paused.is_set()
        self._paused.clear()
        response.success = True
        response.message = (f"resumed at step {self.adapter.step}" if was else "not paused")
        return response

    def _on_save_now(self, _request, response):
        self._save_done.clear()
        self._save_wanted.set()
        if self._save_done.wait(SAVE_TIMEOUT_S):
            response.success, response.message = self._save_result
        else:
            response.success, response.message = False, (
                f"timed out after {SAVE_TIMEOUT_S:.0f} s waiting for the step in progress")
        return response

    # ------------------------------------------------------------------ diagnostics
    def _state(self, period: Counter) -> tuple[int, str]:
        a, c = self.adapter, self.cfg.adapt
        if a.done():
            parts = [f"done: adapt.max_steps {c.max_steps} reached"]
        elif self._paused.is_set():
            parts = ["pausing" if self._busy else "paused"]
        elif self.counts["scans_received"] == 0:
            parts = ["waiting for scans"]
        elif not a.ready():
            parts = [f"buffering: {len(a.buffer)} scans, longest segment "
                     f"{a.buffer.max_gap() + 1} scans / {a.buffer.span_s():.1f} s; training "
                     f"starts at {c.min_scans} scans and, for the probe set, "
                     f"{a.probe_span_s():g} s"]
        else:
            parts = ["training"]
        level = DiagnosticStatus.OK
        # refused in this period, or the newest interval was refused: the node trains on
        # from old weights until an interval passes (a step can outlast a period)
        last = a.last_outcome
        if period["rejections"] or period["rollbacks"] or (
                last is not None and last.decision in ("refused", "rolled back")):
            level = DiagnosticStatus.WARN
            parts.append(f"update refused ({self._last_rejection})")
        level = period_alarms(period, level, parts, "training steps", DiagnosticStatus.WARN,
                              DiagnosticStatus.ERROR)
        return level, "; ".join(parts)

    def diagnostics(self) -> DiagnosticStatus:
        """The status of the node; starts a new period for the WARN conditions."""
        with self._count_lock:
            c, period = Counter(self.counts), self._period
            self._period = Counter()
        a, cfg = self.adapter, self.cfg
        level, message = self._state(period)
        s, v, buf = a.last_stats, a.last_verdict, a.buffer
        nan = float("nan")

        def last(name: str) -> str:
            return f"{getattr(s, name) if s is not None else nan:.4g}"

        inliers = s.teacher_inliers if s is not None else nan
        o, best = a.last_outcome, a.best_probe
        score = o.score if o is not None else None
        values = {
            "state": message, "steps": a.step, "steps_this_run": a.steps_this_run,
            "steps_per_minute": f"{a.steps_per_minute():.2f}", "gap": s.gap if s else 0,
            "loss": last("loss"), "loss_reg": last("loss_reg"), "loss_corr": last("loss_corr"),
            "loss_sparse": last("loss_sparse"), "loss_pbsa": last("loss_pbsa"),
            "pseudo_labels": last("num_labels"), "labelled": last("labelled"),
            "teacher_inliers": last("teacher_inliers"),
            "teacher_inlier_ratio": f"{inliers / cfg.fgc.num_samples:.4f}",
            "interval_steps": len(a.interval),
            "buffer_scans": len(buf), "buffer_max_scans": buf.max_scans,
            "buffer_mb": f"{buf.megabytes:.1f}", "buffer_max_mb": f"{cfg.adapt.buffer_max_mb:g}",
            "buffer_fill": f"{buf.fill:.3f}",
            "buffer_segments": len(buf.segments()), "evicted_scans": buf.evicted,
            "scans_received": c["scans_received"], "bad_messages": c["bad_messages"],
            "intake_waiting": len(self.intake), "intake_dropped": self.intake.dropped,
            "last_bad_message": self._last_bad,
            "last_checkpoint": str(Path(a.accepted).resolve()),
            "checkpoints_written": a.checkpoints_written,
            "announcements": c["announcements"], "rejections": a.rejections,
            "rejections_this_run": c["rejections"], "last_rejection": self._last_rejection,
            "last_guard": ("accepted" if v and v.accepted else v.reason if v else ""),
            "probe_pairs": len(a.probe) if a.probe is not None else 0,
            "probe_score": f"{score.score if score else nan:.4f}",
            "probe_agree": f"{score.agree if score else nan:.4f}",
            "probe_best": f"{a.best_score:.4f}",
            "probe_best_agree": f"{best.agree if best else nan:.4f}",
            "last_decision": o.decision if o is not None else "",
            "rollbacks": a.rollbacks, "rollbacks_this_run": c["rollbacks"],
            "schedule_top_s": f"{a.schedule.top_s:.3f}",
            "score_history": a.history.tail(8),
            "resumed_from": str(a.resumed_from or ""), "start_weights": a.start_weights,
            "paused": str(self._paused.is_set()).lower(), "worker_errors": c["worker_errors"],
        }
        return diagnostic_status(self, level, "adaptation", message, values)

    def _publish_diagnostics(self) -> None:
        self.pub_diag.publish(diagnostic_array(self, [self.diagnostics()]))

    # ------------------------------------------------------------------ shutdown
    def destroy_node(self) -> None:
        """Stop the worker after its step, then keep the steps since the last checkpoint
        (guarded; not announced: the graph may already be down)."""
        self.intake.close()
        self._intake_thread.join(timeout=5.0)
        if self._join_worker(timeout=SAVE_TIMEOUT_S):
            try:
                self._close_interval(announce=False)
            except Exception as err:  # noqa: BLE001 - shutting down: report, never raise
                self._log().error(f"final checkpoint failed: {err}")
        super().destroy_node()


def main(args: list[str] | None = None) -> int:
    """Console script ``adapt``: init / spin / destroy_node / shutdown."""
    return run_node(AdaptNode, NODE_NAME, args, main_loop=True)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
