"""The ``register`` node: online registration of PointCloud2 scans.

Thin by design: callbacks only decode messages and hand them to a bounded queue; one
worker thread describes each scan once (:meth:`Registrator.describe`), registers it and
publishes. The policies (queue, pairing, keyframes, odometry, covariance) are the pure
classes of :mod:`integer_ros.ros.pairing` and :mod:`integer_ros.registration.odometry`.
Topics, parameters, frames, QoS and services: docs/ROS_INTERFACE.md.
"""

from __future__ import annotations

import os
import queue
import sys
import threading
import time
from collections import Counter, deque
from dataclasses import dataclass, field

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PoseWithCovarianceStamped
from nav_msgs.msg import Odometry, Path
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import PointCloud2
from std_msgs.msg import String
from std_srvs.srv import Trigger

from integer_ros.config import LEARNED_METHODS, RegisterNodeSection
from integer_ros.errors import CloudFormatError, ConfigError
from integer_ros.geometry import invert
from integer_ros.io.cloud import Cloud
from integer_ros.registration.odometry import (
    KeyframePolicy,
    OdometryTracker,
    TrackStep,
    covariance_from_inliers,
)
from integer_ros.ros import input_qos as qos_rules
from integer_ros.ros.frames import BaseFrame, StaticTree, transform_from_xyz_rpy
from integer_ros.ros.heap import GcPauses, trim_heap
from integer_ros.ros.msgs import (
    cloud_from_msg,
    diagnostic_array,
    diagnostic_status,
    ns_to_stamp,
    odometry_msg,
    points_msg,
    pose_stamped_msg,
    relative_pose_msg,
    stamp_to_ns,
    tf_message_type,
    transform_stamped_msg,
    transforms_of,
)
from integer_ros.ros.pairing import DropOldestQueue, StampPairer
from integer_ros.ros.params import (
    current_value,
    declare_config,
    qos_overrides_of,
    refuse_unused_qos_overrides,
)
from integer_ros.ros.spin import LoopNode, run_node
from integer_ros.ros.stats import RollingStats, period_alarms
from integer_ros.ros.visual import LocalMap, registered_cloud

NODE_NAME = "register"
MIN_SAMPLES = 3  # fewer sampled keypoints than this cannot be registered
LOG_THROTTLE_S = 5.0
TRIM_EVERY = 10  # scans between heap trims (integer_ros/ros/heap.py): ~1 ms each
STAGES = ("decode", "queue_wait", "describe", "register", "node_total", "stamp_age_receive",
          "stamp_age_publish")


@dataclass
class Scan:
    """A decoded scan waiting for the worker."""

    cloud: Cloud
    frame_id: str
    stamp_ns: int
    t_recv: float  # time.perf_counter() when the callback started
    timing_ms: dict[str, float] = field(default_factory=dict)  # this scan's stages


def start_qos(section: RegisterNodeSection) -> str:
    """The input profile a node starts with: ``auto`` starts best effort (hears anyone)."""
    return "reliable" if section.qos == "reliable" else "sensor_data"


def input_qos(section) -> QoSProfile:
    """The profile a cloud subscription starts with (the adapt node keeps it)."""
    return qos_rules.profile(start_qos(section), section.reliable_depth)


OUTPUT_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100,
                        reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.VOLATILE)
WEIGHTS_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE)
LATCHED_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,  # late RViz gets the last
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
TF_STATIC_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100,  # tf2's /tf_static
                           reliability=ReliabilityPolicy.RELIABLE,
                           durability=DurabilityPolicy.TRANSIENT_LOCAL)
TF_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100,  # tf2's own /tf profile
                    reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
QOS_CHECK_S = 1.0  # node.qos auto: how often the publishers of the input are looked at
SILENT_INPUT_S = 10.0  # best-effort publishers matched and no cloud this long: say why
TF_MISSING = ("off: tf2_msgs cannot be imported (install ros-jazzy-tf2-msgs; "
              "node.publish_tf auto)")


class RegisterNode(LoopNode, Node):
    """Registers each scan to the previous one / a keyframe (sequential) or pairs (pair)."""

    def __init__(self, worker_thread: bool = True, **kwargs):
        """``worker_thread=False``: the caller runs :meth:`run_worker` (main() does, in the
        main thread, where torch's kernels run at full speed: ros/spin.py)."""
        super().__init__(NODE_NAME, **kwargs)
        self.cfg = declare_config(self)  # ConfigError: main() prints it and exits 2
        if self.cfg.node.pipeline:
            # before torch loads (the user's value wins): idle OpenMP threads sleep. Two
            # stages' spinning teams cancel the overlap (2 cores, 6 KITTI scans, one torch
            # thread each: in turn 2.86 s, overlapped 2.90 s spinning / 1.99 s passive),
            # while one stage at 2 threads is ~45 % slower passive (docs/RESULTS.md)
            os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
        from integer_ros.registration.registrator import (
            Registrator,  # torch/open3d: after the parameters passed
        )

        n = self.cfg.node
        self.executor_threads = n.executor_threads  # run_node builds its executor with it
        self._tf_type = self._tf_message_type(n.publish_tf)  # ConfigError before torch
        self.frames: BaseFrame | None = BaseFrame(transform_from_xyz_rpy(n.base_T_sensor))
        self._static = self._static_tree(n)  # ConfigError before torch
        if self._static is not None:
            self.frames = None  # until /tf_static gives base_frame <- sensor frame
        self.registrator = Registrator(self.cfg)
        self.registrator.warm_up()  # the numba kernels, before the first scan
        self.queue: DropOldestQueue = DropOldestQueue(n.queue_size)
        self.tracker = OdometryTracker(KeyframePolicy(n.keyframe_distance, n.keyframe_time))
        self.pairer = StampPairer(round(n.pair_slop * 1e9))
        self.stats = RollingStats()
        self._gc = GcPauses()  # the collector's pauses, for the diagnostics
        self.counts: Counter[str] = Counter()
        self._period_counts: Counter[str] = Counter()  # since the last diagnostics message
        self._count_lock = threading.Lock()  # callbacks, worker and timer all count
        self._last_bad = ""
        self._last_result = None
        self._path: deque = deque(maxlen=n.path_max_length)
        self._state_lock = threading.Lock()  # tracker + path: worker vs reset service
        self._inlier_thr = (self.cfg.ransac.distance_threshold
                            if self.registrator.method == "fpfh-ransac"
                            else self.cfg.sc2pcr.inlier_threshold)

        self._local_map = LocalMap(n.cloud_voxel_size, n.local_map_scans)
        self._last_twist = None  # (linear, angular) of the sensor, for data.deskew
        inputs = MutuallyExclusiveCallbackGroup()
        control = MutuallyExclusiveCallbackGroup()
        self._inputs_group = inputs
        self._inputs: dict[str, list] = {}  # topic -> [subscription, qos kind, callback, name]
        if n.mode == "sequential":
            self._subscribe_input("points", self._on_points, start_qos(n))
        else:
            self._subscribe_input("source_points", lambda m: self._on_pair_part("source", m),
                                  start_qos(n))
            self._subscribe_input("target_points", lambda m: self._on_pair_part("target", m),
                                  start_qos(n))
        pub = self._publisher
        self.pub_relative = pub(PoseWithCovarianceStamped, "~/relative_pose", OUTPUT_QOS)
        self.pub_odom = pub(Odometry, "~/odometry", OUTPUT_QOS)
        self.pub_path = pub(Path, "~/path", OUTPUT_QOS)
        self.pub_diag = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self.pub_timing = pub(DiagnosticArray, "~/timing", OUTPUT_QOS)
        self.pub_cloud = pub(PointCloud2, "~/cloud_registered", OUTPUT_QOS)
        self.pub_map = pub(PointCloud2, "~/local_map", LATCHED_QOS)
        self.pub_tf = (self.create_publisher(self._tf_type, "/tf", TF_QOS)
                       if self._tf_type is not None else None)
        self.create_service(Trigger, "~/reset", self._on_reset, callback_group=control)
        self.create_service(Trigger, "~/reload_weights", self._on_reload,
                            callback_group=control)
        if self._static is not None:
            self.create_subscription(tf_message_type(), "/tf_static", self._on_tf_static,
                                     TF_STATIC_QOS, callback_group=control)
        if n.watch_weights and n.weights_topic:
            self.create_subscription(String, n.weights_topic, self._on_weights_announced,
                                     WEIGHTS_QOS, callback_group=control)
        self.create_timer(n.diagnostics_period, self._publish_diagnostics,
                          callback_group=control)
        self._silence = qos_rules.SilenceWatch(SILENT_INPUT_S)
        self._input_hint = ""
        self.create_timer(QOS_CHECK_S, self._check_inputs, callback_group=inputs)
        refuse_unused_qos_overrides(self)  # ConfigError: main() prints it and exits 2

        self._stop = threading.Event()
        # node.pipeline: scans described by a second thread wait here (one at a time, so
        # the describe thread blocks and only the input queue ever drops)
        self._described: queue.Queue = queue.Queue(maxsize=1)
        self._describer = None
        if n.pipeline and n.mode == "sequential":
            self._describer = threading.Thread(target=self._describe_loop,
                                               name="register-describe", daemon=True)
            self._describer.start()
        self._start_worker(worker_thread, "register-worker")
        self.get_logger().info(
            f"mode {n.mode}, method {self.registrator.method}"
            f"{' model ' + self.registrator.model_id if self.registrator.model_id else ''}, "
            f"input QoS {n.qos}, queue {n.queue_size}; listening on "
            f"{self._input_topics()}; odometry of {n.base_frame or 'the sensor frame'} in "
            f"{n.odom_frame}; TF {self._tf_state()}")
        self._warn_voxel()

    # ------------------------------------------------------------------ set-up helpers
    def _tf_message_type(self, switch: str):
        """tf2_msgs/TFMessage when TF is to be published; ConfigError for ``true`` without."""
        if switch == "false":
            return None
        tf_type = tf_message_type()
        if tf_type is None and switch == "true":
            raise ConfigError("node.publish_tf is true, but tf2_msgs cannot be imported: "
                              "install ros-jazzy-tf2-msgs, or set node.publish_tf to auto "
                              "or false")
        if tf_type is None:
            self.get_logger().warning(f"TF {TF_MISSING}")
        return tf_type

    def _static_tree(self, n: RegisterNodeSection) -> StaticTree | None:
        """node.extrinsic_from_tf: the tree /tf_static fills; ConfigError without tf2_msgs."""
        if not n.extrinsic_from_tf:
            return None
        if tf_message_type() is None:
            raise ConfigError("node.extrinsic_from_tf is true, but tf2_msgs cannot be "
                              "imported: install ros-jazzy-tf2-msgs, or set it false and "
                              "give node.base_T_sensor")
        return StaticTree()

    def _on_tf_static(self, msg) -> None:
        with self._state_lock:
            for parent, child, T in transforms_of(msg):
                self._static.add(parent, child, T)

    def _extrinsic_ready(self, scan: Scan) -> bool:
        """True once base_T_sensor is known; with node.extrinsic_from_tf it is looked up
        on /tf_static for the scan's frame, and a scan before it is skipped and counted."""
        if self.frames is not None:
            return True
        base = self.cfg.node.base_frame
        with self._state_lock:
            T = self._static.lookup(base, scan.frame_id)
        if T is None:
            self._count("waiting_for_extrinsic")
            self.get_logger().warning(
                f"skipping scan: no {base} <- {scan.frame_id} on /tf_static yet "
                f"(node.extrinsic_from_tf; {self.counts['waiting_for_extrinsic']} skipped)",
                throttle_duration_sec=LOG_THROTTLE_S)
            return False
        self.frames = BaseFrame(T)
        self.get_logger().info(f"extrinsic {base} <- {scan.frame_id} from /tf_static: "
                               f"xyz {np.round(T[:3, 3], 3).tolist()}")
        return True

    def _extrinsic_state(self) -> str:
        if self._static is None:
            return "node.base_T_sensor"
        return "from /tf_static" if self.frames is not None else "waiting for /tf_static"

    def _tf_state(self) -> str:
        n = self.cfg.node
        if self.pub_tf is None:
            return "off (node.publish_tf false)" if n.publish_tf == "false" else TF_MISSING
        parent, child = n.odom_frame, n.base_frame or "<sensor frame>"
        return f"{child} -> {parent}" if n.invert_tf else f"{parent} -> {child}"

    def _publisher(self, msg_type, topic: str, qos: QoSProfile):
        """A publisher whose QoS ``qos_overrides.<topic>.publisher.*`` may change."""
        return self.create_publisher(msg_type, topic, qos_rules.fresh(qos),
                                     qos_overriding_options=qos_rules.overriding_options())

    def _subscribe_input(self, topic: str, callback, kind: str) -> None:
        """(Re)create the subscription to a cloud topic with the profile ``kind``."""
        old = self._inputs.get(topic)
        if old is not None:
            self.destroy_subscription(old[0])
        name = self.resolve_topic_name(topic)
        fixed = qos_rules.has_overrides(qos_overrides_of(self), name)
        switching = self.cfg.node.qos == "auto" and not fixed
        sub = self.create_subscription(
            PointCloud2, topic, callback, qos_rules.profile(kind, self.cfg.node.reliable_depth),
            callback_group=self._inputs_group,
            qos_overriding_options=qos_rules.overriding_options() if fixed else None,
            # a subscription that may be re-created gets no QoS-event waitables: the
            # executor's threads would race its destruction (InvalidHandle in
            # add_to_wait_set); auto never subscribes incompatibly anyway
            event_callbacks=(SubscriptionEventCallbacks(use_default_callbacks=False)
                             if switching else None))
        self._inputs[topic] = [sub, "overridden" if fixed else kind, callback, name]

    def _check_inputs(self) -> None:
        """node.qos auto: follow the publishers; any QoS: say why nothing arrives."""
        infos = {topic: self.get_publishers_info_by_topic(entry[3])
                 for topic, entry in list(self._inputs.items())}
        if self.cfg.node.qos == "auto":
            self._follow_publishers(infos)
        names, best_effort = [], 0
        for topic, found in infos.items():
            n = sum(i.qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT for i in found)
            best_effort += n
            names += [self._inputs[topic][3]] if n else []
        if self._silence.update(time.monotonic(), best_effort, self.counts["scans_received"]):
            self._input_hint = qos_rules.SILENT_HINT.format(topic=", ".join(names),
                                                            n=best_effort, s=SILENT_INPUT_S)
            self.get_logger().warning(self._input_hint)
        elif not self._silence.silent:
            self._input_hint = ""

    def _follow_publishers(self, infos: dict) -> None:
        """node.qos auto: reliable while every publisher of the input is reliable
        (``infos``: topic -> its publishers, as just looked up)."""
        for topic, (_, kind, callback, name) in list(self._inputs.items()):
            if kind == "overridden" or topic not in infos:
                continue
            want = qos_rules.kind_for_publishers(infos[topic])
            if want != kind:
                self._subscribe_input(topic, callback, want)
                self._count("input_qos_switches")
                self.get_logger().info(f"node.qos auto: {name} now {want} "
                                       "(follows its publishers)")

    # ------------------------------------------------------------------ callbacks (fast)
    def _input_topics(self) -> str:
        return ", ".join(name for _, _, _, name in self._inputs.values())

    def _decode(self, msg: PointCloud2) -> Scan | None:
        t_recv = time.perf_counter()
        now_ns = self.get_clock().now().nanoseconds
        stamp_ns = stamp_to_ns(msg.header.stamp)
        if now_ns > 0:  # 0: sim time before the first /clock
            self.stats.add("stamp_age_receive", (now_ns - stamp_ns) * 1e-6)
        self._count("scans_received")
        try:
            cloud = cloud_from_msg(msg)
        except (CloudFormatError, ValueError, TypeError) as err:
            self._bad_message(f"undecodable PointCloud2: {err}")
            return None
        if len(cloud) == 0:
            self._bad_message("PointCloud2 without finite points")
            return None
        frame = self.cfg.node.sensor_frame or msg.header.frame_id
        scan = Scan(cloud, frame, stamp_ns, t_recv)
        self._stage(scan, "decode", (time.perf_counter() - t_recv) * 1e3)
        return scan

    def _on_points(self, msg: PointCloud2) -> None:
        scan = self._decode(msg)
        if scan is not None:
            self._enqueue(scan)

    def _on_pair_part(self, side: str, msg: PointCloud2) -> None:
        scan = self._decode(msg)
        if scan is None:
            return
        pair = self.pairer.add(side, scan.stamp_ns, scan)
        if pair is not None:
            self._enqueue(pair)

    def _enqueue(self, item) -> None:
        dropped = self.queue.put(item)
        if dropped is not None:
            self._count("dropped")
            self.get_logger().warning(
                f"falling behind: dropped the oldest waiting scan ({self.queue.dropped} so far; "
                f"node.queue_size={self.queue.maxsize})", throttle_duration_sec=LOG_THROTTLE_S)

    def _count(self, key: str, n: int = 1) -> None:
        with self._count_lock:
            self.counts[key] += n
            self._period_counts[key] += n

    def _bad_message(self, reason: str) -> None:
        self._count("bad_messages")
        self._last_bad = reason
        self.get_logger().warning(f"skipping scan: {reason} ({self.counts['bad_messages']} "
                                  "bad so far)", throttle_duration_sec=LOG_THROTTLE_S)

    # ------------------------------------------------------------------ worker
    def _work(self) -> None:
        self._handled = 0
        self._gc.reset()  # the scans' collections, not the start-up's (run_node's freeze)
        while not self._stop.is_set():
            item = self._next_item()
            if item is None:
                continue
            try:
                if self._describer is not None:
                    self._track(*item)  # (scan, features), in arrival order
                elif isinstance(item, Scan):
                    self._process_scan(item)
                else:
                    self._process_pair(*item)
            except Exception as err:  # noqa: BLE001 - one bad scan must not stop the node
                if self._stopping_after(err, "registration"):
                    return
            self._handled += 1
            if self._handled % TRIM_EVERY == 0:
                trim_heap()

    def _next_item(self):
        """The worker's next item: a described scan with node.pipeline, else the queue's."""
        if self._describer is None:
            return self.queue.get(timeout=0.2)
        try:
            return self._described.get(timeout=0.2)
        except queue.Empty:
            return None

    def _stopping_after(self, err: Exception, stage: str) -> bool:
        """Count and log a failed scan; True when the node is shutting down instead (the
        publishers went away mid-scan: not an error)."""
        if not self.context.ok():
            return True
        self._count("worker_errors")
        self.get_logger().error(f"{stage} failed with {type(err).__name__}: {err}",
                                throttle_duration_sec=LOG_THROTTLE_S)
        return False

    def _describe_loop(self) -> None:
        """node.pipeline: the first half of :meth:`_process_scan` for the next scans,
        handed to the worker in arrival order."""
        while not self._stop.is_set():
            scan = self.queue.get(timeout=0.2)
            if scan is None:
                continue
            try:
                feats = self._prepare(scan)
            except Exception as err:  # noqa: BLE001 - one bad scan must not stop the node
                if self._stopping_after(err, "describing"):
                    return
                continue
            if feats is None:
                continue
            while not self._stop.is_set():
                try:
                    self._described.put((scan, feats), timeout=0.2)
                    break
                except queue.Full:
                    continue
            if len(self.queue) == 0:
                # idle: the degeneracy check's normals while the worker matches this scan
                # (it waits for the value if it gets there first), off the path to its
                # pose; with a scan waiting the worker measures them and this thread
                # describes that scan (describing is the slower stage)
                try:
                    _ = feats.constraint_ratio
                except Exception:  # noqa: BLE001 - the worker reads it again and reports it
                    pass

    def _stage(self, scan: Scan, name: str, ms: float) -> None:
        scan.timing_ms[name] = scan.timing_ms.get(name, 0.0) + ms
        self.stats.add(name, ms)

    def _describe(self, scan: Scan):
        t0 = time.perf_counter()
        if "queue_wait" not in scan.timing_ms:
            self._stage(scan, "queue_wait", (t0 - scan.t_recv) * 1e3)
        feats = self.registrator.describe(scan.cloud.points)
        self._stage(scan, "describe", (time.perf_counter() - t0) * 1e3)
        return self._enough(scan, feats)

    def _enough(self, scan: Scan, feats):
        """The description, or None (logged) when too few keypoints are left to register."""
        if len(feats.sample) < MIN_SAMPLES:
            self._bad_message(f"scan at {scan.stamp_ns} ns has {len(feats.keypoints)} keypoints "
                              f"after range crop [{self.cfg.data.min_range}, "
                              f"{self.cfg.data.max_range}] m; too few to register")
            return None
        return feats

    def _current(self, feats):
        """The description, recomputed when the weights changed since it was made."""
        if self.registrator.is_current(feats):
            return feats
        self._count("redescribed")
        return self.registrator.describe(feats.points)

    def _register(self, scan: Scan, source, target):
        t0 = time.perf_counter()
        result = self.registrator.register_features(source, target)
        self._stage(scan, "register", (time.perf_counter() - t0) * 1e3)
        self.stats.add_all({k: v for k, v in result.timings_ms.items()
                            if k not in ("features_source", "features_target", "total")},
                           prefix="stage_")  # features: in "describe", once per scan
        self.stats.add("inliers", result.num_inliers)
        self._count("registrations")
        self._count("converged" if result.converged else "not_converged")
        self._last_result = result
        if not result.converged:
            self.get_logger().warning(
                f"registration not converged ({result.num_inliers} inliers < "
                f"registration.min_inliers={self.cfg.registration.min_inliers}); published "
                "with a huge covariance, not chained into odometry",
                throttle_duration_sec=LOG_THROTTLE_S)
        return result, covariance_from_inliers(result.num_inliers, result.converged,
                                               self._inlier_thr)

    def _deskew(self, scan: Scan) -> None:
        """data.deskew: the sweep moved into the sensor frame at the stamp, with the
        last twist (none before the second scan or after a reset)."""
        if not self.cfg.data.deskew or scan.cloud.time is None or self._last_twist is None:
            return
        from integer_ros.registration.deskew import deskew

        try:
            scan.cloud.points = deskew(scan.cloud.points, scan.cloud.time, *self._last_twist)
            self._count("deskewed")
        except ValueError as err:
            self._bad_message(f"not deskewed: {err}")

    def _prepare(self, scan: Scan):
        """Extrinsic check, deskew and description; None: the scan is skipped."""
        if not self._extrinsic_ready(scan):
            return None
        self._deskew(scan)
        return self._describe(scan)

    def _process_scan(self, scan: Scan) -> None:
        feats = self._prepare(scan)
        if feats is not None:
            self._track(scan, feats)

    def _track(self, scan: Scan, feats) -> None:
        """Register a described scan to the keyframe, chain it, publish."""
        with self._state_lock:
            kf = self.tracker.keyframe
            if kf is None:
                step = self.tracker.start(feats, scan.stamp_ns)
                result = cov = None
            else:
                kf.features = self._current(kf.features)
                feats = self._current(feats)
                result, cov = self._register(scan, feats, kf.features)
                step = self.tracker.update(feats, scan.stamp_ns, result.T_target_source,
                                           result.converged, cov)
        if result is not None:
            self._publish_relative(scan, result.T_target_source, cov)
        if step.T_odom_sensor is not None:
            self._last_twist = (step.linear, step.angular) if step.dt_s > 0 else None
            self._publish_odometry(step, scan, cov)
            self._publish_clouds(step, scan)
        self._done(scan)

    def _process_pair(self, source: Scan, target: Scan) -> None:
        target.timing_ms = source.timing_ms  # one pair, one timing record
        t0 = time.perf_counter()
        self._stage(source, "queue_wait", (t0 - source.t_recv) * 1e3)
        # both at once where model.parallel_pair allows (Registrator.describe_pair)
        fs, ft = self.registrator.describe_pair(source.cloud.points, target.cloud.points)
        self._stage(source, "describe", (time.perf_counter() - t0) * 1e3)
        fs, ft = self._enough(source, fs), self._enough(target, ft)
        if fs is None or ft is None:
            return
        result, cov = self._register(source, self._current(fs), self._current(ft))
        self._publish_relative(source, result.T_target_source, cov)
        self._done(source)

    def _publish_relative(self, scan: Scan, T_target_source, cov) -> None:
        self.pub_relative.publish(relative_pose_msg(T_target_source, cov, scan.stamp_ns,
                                                    scan.frame_id))
        self._stage(scan, "node_total", (time.perf_counter() - scan.t_recv) * 1e3)

    def _publish_odometry(self, step: TrackStep, scan: Scan, rel_cov) -> None:
        """The base's odometry (the sensor's where node.base_frame is ""), TF and path."""
        n, fr = self.cfg.node, self.frames
        twist_cov = rel_cov / step.dt_s ** 2 if rel_cov is not None and step.dt_s > 0 else None
        T_odom_base = fr.pose(step.T_odom_sensor)
        linear, angular = fr.twist(step.linear, step.angular, step.dt_s)
        child = n.base_frame or scan.frame_id
        self.pub_odom.publish(odometry_msg(T_odom_base, fr.covariance(step.cov), scan.stamp_ns,
                                           n.odom_frame, child, linear, angular,
                                           fr.covariance(twist_cov)))
        self._publish_tf(T_odom_base, scan.stamp_ns, child)
        with self._state_lock:
            self._path.append(pose_stamped_msg(T_odom_base, scan.stamp_ns, n.odom_frame))
            poses = list(self._path)
        if self.pub_path.get_subscription_count() == 0:
            return  # a 10k-pose Path costs ~60 ms to publish: only for listeners
        path = Path()
        path.header.frame_id = n.odom_frame
        path.header.stamp = ns_to_stamp(scan.stamp_ns)
        path.poses = poses
        self.pub_path.publish(path)

    def _publish_tf(self, T_odom_base, stamp_ns: int, child: str) -> None:
        if self.pub_tf is None:
            return
        n = self.cfg.node
        edge = (transform_stamped_msg(invert(T_odom_base), stamp_ns, child, n.odom_frame)
                if n.invert_tf else
                transform_stamped_msg(T_odom_base, stamp_ns, n.odom_frame, child))
        self.pub_tf.publish(self._tf_type(transforms=[edge]))

    def _publish_clouds(self, step: TrackStep, scan: Scan) -> None:
        """~/cloud_registered and ~/local_map, in odom, computed only for listeners."""
        want_cloud = self.pub_cloud.get_subscription_count() > 0
        want_map = self.pub_map.get_subscription_count() > 0
        if not (want_cloud or want_map):
            return
        n = self.cfg.node
        cloud = registered_cloud(self.frames.B @ step.T_odom_sensor, scan.cloud.points,
                                 n.cloud_voxel_size)
        if want_cloud:
            self.pub_cloud.publish(points_msg(cloud, n.odom_frame, scan.stamp_ns))
        if want_map:
            with self._state_lock:
                self._local_map.add(cloud)
                merged = self._local_map.points()
            self.pub_map.publish(points_msg(merged, n.odom_frame, scan.stamp_ns))

    def _done(self, scan: Scan) -> None:
        """Count the scan and publish its timing on ~/timing (stamped with the scan)."""
        if "node_total" not in scan.timing_ms:  # a first scan: no pair, odometry only
            self._stage(scan, "node_total", (time.perf_counter() - scan.t_recv) * 1e3)
        msg = DiagnosticArray(status=[diagnostic_status(
            self, DiagnosticStatus.OK, "scan timing", "ms per stage",
            {f"{k}_ms": f"{v:.3f}" for k, v in scan.timing_ms.items()})])
        msg.header.stamp = ns_to_stamp(scan.stamp_ns)
        msg.header.frame_id = scan.frame_id
        self.pub_timing.publish(msg)
        now_ns = self.get_clock().now().nanoseconds
        if now_ns > 0:
            self.stats.add("stamp_age_publish", (now_ns - scan.stamp_ns) * 1e-6)
        self._count("scans_processed")

    # ------------------------------------------------------------------ services
    def _on_reset(self, _request, response):
        with self._state_lock:
            self.tracker.reset()
            self._path.clear()
            self._local_map.clear()
            self._last_twist = None
        self.pairer.clear()
        self._count("resets")
        self.get_logger().info("reset: odometry back to identity; the next scan starts anew")
        response.success = True
        response.message = "odometry reset to identity; the next scan is the new first keyframe"
        return response

    def _on_reload(self, _request, response):
        response.success, response.message = self.reload_weights(
            str(current_value(self, "model.checkpoint")))
        return response

    def _on_weights_announced(self, msg: String) -> None:
        ok, message = self.reload_weights(msg.data)
        if ok:
            self.set_parameters([Parameter("model.checkpoint", Parameter.Type.STRING, msg.data)])

    def reload_weights(self, checkpoint: str) -> tuple[bool, str]:
        """Validate and swap in new weights; on any failure the current weights stay."""
        reg = self.registrator
        current = f"{reg.method}{' ' + reg.model_id if reg.model_id else ''}"
        ok, message = False, ""
        if self.cfg.registration.method not in LEARNED_METHODS:
            message = (f"registration.method is '{self.cfg.registration.method}': this node "
                       "uses no weights; nothing reloaded")
        else:
            try:
                from integer_ros.model.checkpoint import resolve_checkpoint

                path = resolve_checkpoint(checkpoint)
                if path is None:
                    message = (f"model.checkpoint '{checkpoint}' names no weights; keeping "
                               f"{current}")
                else:
                    new_id = reg.load_weights(path)
                    ok, message = True, (f"loaded {path} (model {new_id}); scans described "
                                         "with the previous weights are recomputed")
            except Exception as err:  # noqa: BLE001 - a bad file must never stop the node
                message = f"refused '{checkpoint}': {err}; keeping {current}"
        self._count("weights_reloads" if ok else "weights_reload_failures")
        if ok:  # one call site per severity: rclpy refuses mixing them on one line
            self.get_logger().info(f"reload_weights: {message}")
            self._warn_voxel()
        else:
            self.get_logger().error(f"reload_weights: {message}")
        return ok, message

    def _warn_voxel(self) -> None:
        if (note := self.registrator.voxel_warning()) is not None:
            self.get_logger().warning(note)

    # ------------------------------------------------------------------ diagnostics
    def _state(self, period: Counter) -> tuple[int, str]:
        c = self.counts
        level, parts = DiagnosticStatus.OK, []
        if c["scans_received"] == 0:
            parts.append("waiting for scans")
        elif self.cfg.node.mode == "pair":
            parts.append("registering pairs")
        else:
            parts.append("tracking" if self.tracker.started else "waiting for a first scan")
        res = self._last_result
        if res is not None and not res.converged:
            level = DiagnosticStatus.WARN
            parts.append(f"last pair not converged ({res.num_inliers} inliers)")
        if self._input_hint:
            level = DiagnosticStatus.WARN
            parts.append("best-effort publisher matched, no clouds arrive (input_hint)")
        if period["dropped"]:
            level = DiagnosticStatus.WARN
            parts.append(f"falling behind: {period['dropped']} scans dropped")
        level = period_alarms(period, level, parts, "registrations", DiagnosticStatus.WARN,
                              DiagnosticStatus.ERROR)
        return level, "; ".join(parts)

    def diagnostics(self) -> DiagnosticStatus:
        """The status of the node; starts a new period for the WARN conditions."""
        with self._count_lock:
            c, period = Counter(self.counts), self._period_counts
            self._period_counts = Counter()
        reg = self.registrator
        level, message = self._state(period)
        regs = c["registrations"]
        values = {
            "state": message, "mode": self.cfg.node.mode, "method": reg.method,
            "model_id": reg.model_id or "none", "checkpoint": str(reg.checkpoint_path or ""),
            "scans_received": c["scans_received"], "scans_processed": c["scans_processed"],
            "registrations": regs, "converged": c["converged"],
            "not_converged": c["not_converged"],
            "converged_ratio": f"{c['converged'] / regs:.3f}" if regs else "nan",
            "last_inliers": self._last_result.num_inliers if self._last_result else -1,
            "queue_depth": len(self.queue), "queue_size": self.queue.maxsize,
            "dropped_scans": self.queue.dropped, "bad_messages": c["bad_messages"],
            "last_bad_message": self._last_bad, "unpaired_messages": self.pairer.unpaired,
            "odometry_breaks": self.tracker.breaks, "resets": c["resets"],
            "weights_reloads": c["weights_reloads"],
            "weights_reload_failures": c["weights_reload_failures"],
            "redescribed_scans": c["redescribed"], "worker_errors": c["worker_errors"],
            "input_qos": ", ".join(f"{name} {kind}"
                                   for _, kind, _, name in self._inputs.values()),
            "input_qos_switches": c["input_qos_switches"], "input_hint": self._input_hint,
            "odometry_frame": self.cfg.node.base_frame or "sensor frame",
            "tf": self._tf_state(), "deskewed_scans": c["deskewed"],
            "extrinsic": self._extrinsic_state(),
            "waiting_for_extrinsic": c["waiting_for_extrinsic"],
            "gc_full_collections": self._gc.full_collections,
            "gc_pause_max_ms": f"{self._gc.max_ms:.1f}",
        }
        inl = self.stats.summary("inliers")
        values["inliers_median"] = f"{inl['median']:.0f}"
        stage_names = list(STAGES) + sorted(k for k in self.stats.names()
                                            if k.startswith("stage_"))
        for name in stage_names:
            s = self.stats.summary(name)
            values[f"{name}_ms_median"] = f"{s['median']:.2f}"
            values[f"{name}_ms_p95"] = f"{s['p95']:.2f}"
        return diagnostic_status(self, level, "registration", message, values)

    def _publish_diagnostics(self) -> None:
        self.pub_diag.publish(diagnostic_array(self, [self.diagnostics()]))

    # ------------------------------------------------------------------ shutdown
    def destroy_node(self) -> None:
        self.queue.close()
        self._join_worker(timeout=30.0)
        if self._describer is not None:
            self._describer.join(timeout=30.0)
        self._gc.close()
        super().destroy_node()


def main(args: list[str] | None = None) -> int:
    """Console script ``register``: init / spin / destroy_node / shutdown."""
    return run_node(RegisterNode, NODE_NAME, args, main_loop=True)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
