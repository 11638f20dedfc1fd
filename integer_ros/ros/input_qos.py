"""The QoS of the register node's cloud subscriptions, ``node.qos``.

A best-effort reader hears every writer, but a cloud of 2 MB travels as ~32 fragments
and a best-effort reader loses the whole cloud with one of them.  A reliable reader gets
lost fragments resent, but hears only reliable writers.  ``auto`` therefore starts best
effort and follows the publishers it discovers: reliable while every publisher of the
topic is reliable, best effort as soon as one is not.  The subscription is re-created on
a change (the scans in flight at that moment are lost once, and counted).

With a ``qos_overrides.<topic>.subscription.*`` parameter the user decides: the profile
is fixed (``auto`` starting from sensor_data) and rclpy applies the overrides.
"""

from __future__ import annotations

from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    QoSPolicyKind,
    QoSProfile,
    ReliabilityPolicy,
    qos_profile_sensor_data,
)
from rclpy.qos_overriding_options import QoSOverridingOptions

OVERRIDABLE = (QoSPolicyKind.HISTORY, QoSPolicyKind.DEPTH, QoSPolicyKind.RELIABILITY,
               QoSPolicyKind.DURABILITY)


def overriding_options() -> QoSOverridingOptions:
    """What ``qos_overrides.*`` may change on this node's publishers and subscriptions."""
    return QoSOverridingOptions(OVERRIDABLE)


def fresh(qos: QoSProfile) -> QoSProfile:
    """A copy: rclpy writes ``qos_overrides`` into the profile it is given, and a shared
    one would carry one topic's override to every later entity."""
    return QoSProfile(history=qos.history, depth=qos.depth, reliability=qos.reliability,
                      durability=qos.durability)


def profile(kind: str, reliable_depth: int) -> QoSProfile:
    """``sensor_data`` (best effort, keep last 5) or ``reliable`` (keep last ``reliable_depth``)."""
    if kind == "reliable":
        return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=reliable_depth,
                          reliability=ReliabilityPolicy.RELIABLE,
                          durability=DurabilityPolicy.VOLATILE)
    return fresh(qos_profile_sensor_data)


def kind_for_publishers(infos) -> str:
    """``reliable`` when there are publishers and every one is reliable, else ``sensor_data``."""
    if infos and all(i.qos_profile.reliability == ReliabilityPolicy.RELIABLE for i in infos):
        return "reliable"
    return "sensor_data"


def has_overrides(overrides: dict, topic: str) -> bool:
    return any(k.startswith(f"qos_overrides.{topic}.subscription.") for k in overrides)


# A writer on Fast DDS defaults (no profile) delivers no best-effort sample above its
# 512 KiB shared-memory segment to a reader on the same host, whatever the reader's
# profile: measured with clouds of 0.48 MB (5 of 5 arrive) and 0.96 / 2.0 MB (0 of 5), for
# readers without a profile, with config/fastdds_shm.xml, with UDP only and a 4 MiB
# receive buffer; with the profile on the writer's side 5 of 5 (docs/ROS_INTERFACE.md).
SILENT_HINT = ("{topic}: {n} best-effort publisher(s) matched, but no cloud for {s:.0f} s. "
               "If they publish: a driver on Fast DDS defaults cannot deliver best-effort "
               "clouds above ~512 KB; make the driver's publisher reliable, or start the "
               "driver with FASTRTPS_DEFAULT_PROFILES_FILE="
               "<share>/integer_ros/config/fastdds_shm.xml")


class SilenceWatch:
    """Says when best-effort publishers are matched and still nothing arrives.

    :meth:`update` is called periodically with the number of matched best-effort
    publishers and the running count of received clouds; it returns True once per
    silent stretch of ``after_s`` seconds (a cloud, or no such publisher, ends it).
    """

    def __init__(self, after_s: float):
        self.after_s = after_s
        self.silent = False
        self._since: float | None = None
        self._count = -1

    def update(self, now_s: float, best_effort_publishers: int, received: int) -> bool:
        if best_effort_publishers == 0 or received != self._count:
            self._count = received
            self._since = now_s if best_effort_publishers else None
            self.silent = False
            return False
        if self._since is None:
            self._since = now_s
        if not self.silent and now_s - self._since >= self.after_s:
            self.silent = True
            return True
        return False
