"""ROS parameters from the one config schema (:mod:`integer_ros.config`).

Every field of the node's config dataclass becomes a parameter with a dotted name
(``sc2pcr.inlier_threshold``), its dataclass default, its type and a description taken
from the comment next to the field. Values given with ``--ros-args --params-file`` or
``-p`` reach the node as parameter overrides; they are validated by
:func:`integer_ros.config.from_dict` *before* anything is declared, so unknown keys,
wrong types and out-of-range values give the same one-line :class:`ConfigError` as the
command line. An integer given for a float parameter is accepted (``keyframe_distance: 1``).

Parameters are read once at start and are read-only afterwards, except
``model.checkpoint``, which ``~/reload_weights`` reads again.
"""

from __future__ import annotations

import dataclasses
import inspect
import re
import typing
from dataclasses import dataclass
from typing import Any

from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node
from rclpy.parameter import Parameter

from integer_ros import config as C
from integer_ros.errors import ConfigError

# Parameters rclpy or rcl own; never part of the schema.
ROS_OWNED = ("use_sim_time", "start_type_description_service")
ROS_OWNED_PREFIXES = ("qos_overrides.",)
WRITABLE = ("model.checkpoint",)  # read again by ~/reload_weights
CHOICES = {"registration.method": C.METHODS, "matching.mode": C.MATCHING_MODES,
           "node.mode": C.NODE_MODES, "node.qos": C.QOS_CHOICES,
           "node.publish_tf": C.SWITCH_CHOICES}

_SCALAR_TYPES = {bool: Parameter.Type.BOOL, int: Parameter.Type.INTEGER,
                 float: Parameter.Type.DOUBLE, str: Parameter.Type.STRING}
_ARRAY_TYPES = {bool: Parameter.Type.BOOL_ARRAY, int: Parameter.Type.INTEGER_ARRAY,
                float: Parameter.Type.DOUBLE_ARRAY, str: Parameter.Type.STRING_ARRAY}
_FIELD_RE = re.compile(r"^\s+(\w+)\s*:[^=]*=.*?(?:#\s*(.*))?$")
_COMMENT_RE = re.compile(r"^\s+#\s?(.*)$")


@dataclass
class ParamSpec:
    """One parameter: dotted name, python type of the field, default, description."""

    name: str
    tp: Any
    default: Any
    description: str

    @property
    def ros_type(self) -> Parameter.Type:
        if typing.get_origin(self.tp) is tuple:
            return _ARRAY_TYPES[typing.get_args(self.tp)[0]]
        return _SCALAR_TYPES[self.tp]


def field_comments(cls: type) -> dict[str, str]:
    """Field name -> its comment (trailing ``# ...``, else the ``#`` lines just above)."""
    try:
        lines = inspect.getsource(cls).splitlines()
    except (OSError, TypeError):
        return {}
    out: dict[str, str] = {}
    above: list[str] = []
    for line in lines:
        comment = _COMMENT_RE.match(line)
        if comment:
            above.append(comment.group(1).strip())
            continue
        m = _FIELD_RE.match(line)
        if m:
            text = (m.group(2) or "").strip() or " ".join(above)
            if text:
                out.setdefault(m.group(1), text)
        above = []
    return out


def param_specs(cls: type = C.RegisterNodeConfig, prefix: str = "") -> list[ParamSpec]:
    """The parameters of a config dataclass, nested sections flattened to dotted names.

    A field without a comment is described by its section's docstring.
    """
    hints = typing.get_type_hints(cls)
    comments: dict[str, str] = {}
    for klass in reversed(cls.__mro__):  # inherited fields keep their own comments
        if dataclasses.is_dataclass(klass):
            comments.update(field_comments(klass))
    default = cls()
    specs: list[ParamSpec] = []
    for f in dataclasses.fields(cls):
        name = f"{prefix}{f.name}"
        tp = hints[f.name]
        if dataclasses.is_dataclass(tp):
            specs += param_specs(tp, prefix=f"{name}.")
            continue
        value = getattr(default, f.name)
        section = (inspect.getdoc(cls) or "").splitlines()[0] if prefix else ""
        desc = comments.get(f.name) or (f"{section} (integer_ros/config.py)" if section
                                        else f"{name} (integer_ros/config.py)")
        specs.append(ParamSpec(name, tp, list(value) if isinstance(value, tuple) else value,
                               desc))
    return specs


def _plain(value: Any) -> Any:
    """rclpy parameter values (array.array, tuples) as plain python lists."""
    if isinstance(value, (str, bytes)) or not hasattr(value, "__iter__"):
        return value
    return list(value)


def _ros_owned(name: str) -> bool:
    return name in ROS_OWNED or name.startswith(ROS_OWNED_PREFIXES)


def overrides_of(node: Node) -> dict[str, Any]:
    """The parameter overrides rclpy handed this node (--params-file, -p), by name."""
    # rclpy keeps them in Node._parameter_overrides and applies them at declare time;
    # there is no public accessor, and reading them is what lets unknown keys be refused.
    raw = getattr(node, "_parameter_overrides", {}) or {}
    return {name: _plain(p.value) for name, p in raw.items()
            if not _ros_owned(name) and p.type_ != Parameter.Type.NOT_SET}


def config_from_overrides(overrides: dict[str, Any], cls: type = C.RegisterNodeConfig):
    """Validate overrides exactly like the CLI does (raises ConfigError)."""
    return C.from_dict(cls, C.unflatten(overrides))


def _descriptor(spec: ParamSpec, writable: tuple[str, ...] = WRITABLE) -> ParameterDescriptor:
    desc = ParameterDescriptor(name=spec.name, type=spec.ros_type.value,
                               description=spec.description,
                               read_only=spec.name not in writable)
    if spec.name in CHOICES:
        desc.additional_constraints = "one of: " + ", ".join(CHOICES[spec.name])
    return desc


def declare_config(node: Node, cls: type = C.RegisterNodeConfig,
                   writable: tuple[str, ...] = WRITABLE):
    """Declare every config field as a parameter and return the validated config.

    ``writable`` names the parameters that stay writable (the register node's
    ``model.checkpoint``); every other one is read-only.

    Raises:
        ConfigError: an unknown parameter, a wrong type or an out-of-range value.
    """
    cfg = config_from_overrides(overrides_of(node), cls)
    values = C.flatten(C.to_dict(cfg))
    for spec in param_specs(cls):
        value = values[spec.name]
        # an empty array has no inferable type: declare it by type (value unset)
        node.declare_parameter(spec.name, value if value != [] else spec.ros_type,
                               _descriptor(spec, writable), ignore_override=True)
    return cfg


def qos_overrides_of(node: Node) -> dict[str, Any]:
    """The ``qos_overrides.*`` parameter overrides handed to this node, by name."""
    raw = getattr(node, "_parameter_overrides", {}) or {}
    return {name: _plain(p.value) for name, p in raw.items()
            if name.startswith(ROS_OWNED_PREFIXES)}


def refuse_unused_qos_overrides(node: Node) -> None:
    """A ``qos_overrides.*`` override that no publisher or subscription of the node
    declared is a typo or a policy that cannot be changed: a ConfigError, never ignored.

    Call after every entity that takes overrides was created.
    """
    unused = sorted(n for n in qos_overrides_of(node) if not node.has_parameter(n))
    if unused:
        declared = sorted(node.list_parameters(["qos_overrides"], 0).names)
        raise ConfigError(f"unknown QoS override(s): {', '.join(unused)}; this node takes: "
                            f"{', '.join(declared) or 'none'}")


def current_value(node: Node, name: str) -> Any:
    return _plain(node.get_parameter(name).value)
