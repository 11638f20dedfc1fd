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
