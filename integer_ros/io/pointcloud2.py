"""sensor_msgs/PointCloud2 <-> :class:`Cloud`, for any field layout a driver sends.

Messages are duck-typed: anything with ``height``, ``width``, ``fields`` (each with
``name``, ``offset``, ``datatype``, ``count``, or a ``(name, offset, datatype, count)``
tuple), ``point_step``, ``row_step``, ``is_bigendian`` and ``data`` works, so rclpy
messages, rosbags messages and test doubles all decode the same way.  Nothing here
imports rclpy or sensor_msgs.

Decoding choices:

- x, y, z must be FLOAT32 or FLOAT64.  Integer coordinates are refused: their scale
  (mm, cm, a driver-specific unit) is not in the message, and a guess would silently
  make clouds 10-1000x too large.
- intensity is read from ``intensity``, ``reflectance`` or ``i`` (first found), any
  numeric type, converted to float32 without rescaling.
- ring is read from ``ring`` (any integer type) as uint16.
- time is read from ``time``, ``t`` or ``timestamp``: float types are seconds, integer
  types nanoseconds.  Values that look absolute (> 1e5 s) are made relative to
  ``header.stamp``, so ``Cloud.time`` is always seconds relative to the stamp.
- A field with ``count > 1`` contributes its first element.  Unknown fields are ignored.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np

from integer_ros.errors import CloudFormatError
from integer_ros.io.cloud import Cloud

# sensor_msgs/PointField datatypes (defined here so the core needs no ROS import).
INT8, UINT8, INT16, UINT16, INT32, UINT32, FLOAT32, FLOAT64 = range(1, 9)

_NUMPY_TYPES = {INT8: "i1", UINT8: "u1", INT16: "i2", UINT16: "u2",
                INT32: "i4", UINT32: "u4", FLOAT32: "f4", FLOAT64: "f8"}
_NAMES = {INT8: "INT8", UINT8: "UINT8", INT16: "INT16", UINT16: "UINT16",
          INT32: "INT32", UINT32: "UINT32", FLOAT32: "FLOAT32", FLOAT64: "FLOAT64"}

INTENSITY_NAMES = ("intensity", "reflectance", "i")
RING_NAMES = ("ring",)
TIME_NAMES = ("time", "t", "timestamp")
_ABSOLUTE_TIME_S = 1e5  # per-point offsets within one scan are far below a day


class Field(NamedTuple):
    """One PointField, normalised."""

    name: str
    offset: int
    datatype: int
    count: int


# --------------------------------------------------------------------------- decode

def _fields(msg: Any) -> dict[str, Field]:
    """Name -> Field for every field of the message (the first of duplicate names)."""
    out: dict[str, Field] = {}
    for raw in msg.fields:
        if isinstance(raw, (tuple, list)):
            f = Field(str(raw[0]), int(raw[1]), int(raw[2]), int(raw[3]))
        else:
            f = Field(str(raw.name), int(raw.offset), int(raw.datatype), int(raw.count))
        out.setdefault(f.name, f)
    return out


def _check_layout(fields: dict[str, Field], point_step: int) -> None:
    """Every field must lie inside one point of ``point_step`` bytes."""
    if point_step <= 0:
        raise CloudFormatError(f"point_step must be > 0, got {point_step}")
    for f in fields.values():
        if f.offset < 0 or f.offset >= point_step:
            raise CloudFormatError(f"field '{f.name}' at offset {f.offset} lies outside the "
                                   f"point (point_step={point_step})")
        if f.datatype in _NUMPY_TYPES:
            end = f.offset + np.dtype(_NUMPY_TYPES[f.datatype]).itemsize * max(f.count, 1)
            if end > point_step:
                raise CloudFormatError(f"point_step {point_step} is smaller than the fields: "
                                       f"'{f.name}' ends at byte {end}")


def _numpy_type(f: Field, big_endian: bool) -> np.dtype:
    if f.datatype not in _NUMPY_TYPES:
        raise CloudFormatError(f"field '{f.name}' has unsupported datatype {f.datatype} "
                               "(PointField datatypes are 1..8)")
    return np.dtype(_NUMPY_TYPES[f.datatype]).newbyteorder(">" if big_endian else "<")


def _find(fields: dict[str, Field], names: tuple[str, ...]) -> Field | None:
    return next((fields[n] for n in names if n in fields), None)


def _as_bytes(data: Any) -> np.ndarray:
    """The message payload as a flat uint8 array, without copying buffers."""
    if isinstance(data, np.ndarray):
        return data.reshape(-1).view(np.uint8) if data.dtype.itemsize == 1 else \
            np.frombuffer(data.tobytes(), np.uint8)
    if isinstance(data, (list, tuple)):
        return np.asarray(data, dtype=np.uint8)
    try:
        return np.frombuffer(data, dtype=np.uint8)
    except TypeError as err:
        raise CloudFormatError(f"PointCloud2.data of type {type(data).__name__} is not a "
                               "byte buffer") from err


def _stamp_ns(msg: Any) -> tuple[str, int]:
    header = getattr(msg, "header", None)
    stamp = getattr(header, "stamp", None)
    if stamp is None:
        return str(getattr(header, "frame_id", "") or ""), 0
    return str(header.frame_id), int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def _relative_time(values: np.ndarray, f: Field, stamp_ns: int) -> np.ndarray:
    """Per-point times as float32 seconds relative to the stamp (see module doc)."""
    seconds = values.astype(np.float64)
    if f.datatype not in (FLOAT32, FLOAT64):
        seconds *= 1e-9
    if len(seconds) and np.nanmax(np.abs(seconds)) > _ABSOLUTE_TIME_S:
        seconds -= stamp_ns * 1e-9
    return seconds.astype(np.float32)


def _check_sizes(height: int, width: int, point_step: int, row_step: int, nbytes: int) -> int:
    """Validate the geometry of the payload; returns the effective row_step."""
    if height > 1 and row_step < width * point_step:
        raise CloudFormatError(f"row_step {row_step} < width*point_step "
                               f"({width}*{point_step})")
    row_step = max(row_step, width * point_step)  # some drivers leave row_step 0 when h == 1
    if nbytes < row_step * height:
        raise CloudFormatError(f"PointCloud2.data has {nbytes} bytes, needs row_step*height "
                               f"= {row_step}*{height} = {row_step * height} (truncated?)")
    return row_step


def _record_dtype(fields: dict[str, Field], point_step: int,
                  big: bool) -> tuple[dict[str, Field], np.dtype]:
    """The fields decoded (x, y, z and the optional attributes) and their record dtype."""
    missing = [n for n in "xyz" if n not in fields]
    if missing:
        raise CloudFormatError(f"PointCloud2 lacks field(s) {', '.join(missing)}; "
                               f"it has: {', '.join(fields) or 'none'}")
    used = {"x": fields["x"], "y": fields["y"], "z": fields["z"]}
    for key, names in (("intensity", INTENSITY_NAMES), ("ring", RING_NAMES),
                       ("time", TIME_NAMES)):
        f = _find(fields, names)
        if f is not None:
            used[key] = f
    formats = [_numpy_type(f, big) for f in used.values()]  # refuses unknown datatypes
    for axis in "xyz":
        if used[axis].datatype not in (FLOAT32, FLOAT64):
            raise CloudFormatError(
                f"field '{axis}' is {_NAMES[used[axis].datatype]}; "
                "only FLOAT32/FLOAT64 coordinates are decoded (integer units are unknown)")
    if "ring" in used and used["ring"].datatype in (FLOAT32, FLOAT64):
        raise CloudFormatError("field 'ring' must be an integer type, got "
                               f"{_NAMES[used['ring'].datatype]}")
    return used, np.dtype({"names": list(used), "formats": formats,
                           "offsets": [f.offset for f in used.values()],
                           "itemsize": point_step})


def cloud_from_msg(msg: Any, drop_invalid: bool = True) -> Cloud:
    """Decode a PointCloud2 (any layout, see module doc) into a :class:`Cloud`.

    Args:
        msg: a sensor_msgs/PointCloud2-like object.
        drop_invalid: drop points with a NaN or infinite coordinate, whatever
            ``is_dense`` claims.

    Returns:
        The cloud, organised clouds flattened row by row.

    Raises:
        CloudFormatError: missing x/y/z, unsupported datatypes, fields outside the
            point, or a payload shorter than ``row_step * height``.
    """
    frame_id, stamp_ns = _stamp_ns(msg)
    height, width, point_step = int(msg.height), int(msg.width), int(msg.point_step)
    if height < 0 or width < 0:  # uint32 in ROS, but duck-typed messages can carry anything
        raise CloudFormatError(f"height and width must be >= 0, got {height}x{width}")
    if height * width == 0:
        return Cloud(np.zeros((0, 3), np.float32), frame_id=frame_id, stamp_ns=stamp_ns)
    fields = _fields(msg)
    _check_layout(fields, point_step)
    used, dtype = _record_dtype(fields, point_step, bool(msg.is_bigendian))
    buf = _as_bytes(msg.data)
    row_step = _check_sizes(height, width, point_step, int(msg.row_step), len(buf))
    grid = np.ndarray(shape=(height, width), dtype=dtype, buffer=buf,
                      strides=(row_step, point_step))  # (H, W) records, no copy

    points = np.empty((height * width, 3), dtype=np.float32)  # (N, 3)
    for col, axis in enumerate("xyz"):
        points.reshape(height, width, 3)[:, :, col] = grid[axis]  # converts dtype/endianness

    def column(name: str, dtype: type) -> np.ndarray | None:
        return grid[name].reshape(-1).astype(dtype) if name in used else None

    time = column("time", np.float64)
    cloud = Cloud(points, intensity=column("intensity", np.float32),
                  ring=column("ring", np.uint16),
                  time=None if time is None else _relative_time(time, used["time"], stamp_ns),
                  frame_id=frame_id, stamp_ns=stamp_ns)
    if not drop_invalid:
        return cloud
    finite = np.isfinite(points).all(axis=1)
    return cloud if finite.all() else cloud.select(finite)


# --------------------------------------------------------------------------- encode

def encode_fields(cloud: Cloud) -> tuple[list[tuple[str, int, int, int]], int, bytes]:
    """Lay a cloud out as little-endian PointCloud2 fields.

    Layout: x, y, z, intensity as FLOAT32 at 0, 4, 8, 12 (intensity zero when the cloud
    has none), then ``time`` FLOAT32 and ``ring`` UINT16 when present; point_step is
    padded to a multiple of 4.

    Returns:
        fields: ``(name, offset, datatype, count)`` per field.
        point_step: bytes per point (row_step is ``point_step * len(cloud)``).
        data: the payload, ``point_step * len(cloud)`` bytes.
    """
    fields = [("x", 0, FLOAT32, 1), ("y", 4, FLOAT32, 1), ("z", 8, FLOAT32, 1),
              ("intensity", 12, FLOAT32, 1)]
    offset = 16
    if cloud.time is not None:
        fields.append(("time", offset, FLOAT32, 1))
        offset += 4
    if cloud.ring is not None:
        fields.append(("ring", offset, UINT16, 1))
        offset += 2
    point_step = (offset + 3) // 4 * 4
    dtype = np.dtype({"names": [f[0] for f in fields],
                      "formats": ["<" + _NUMPY_TYPES[f[2]] for f in fields],
                      "offsets": [f[1] for f in fields], "itemsize": point_step})
    rec = np.zeros(len(cloud), dtype=dtype)
    rec["x"], rec["y"], rec["z"] = cloud.points[:, 0], cloud.points[:, 1], cloud.points[:, 2]
    if cloud.intensity is not None:
        rec["intensity"] = cloud.intensity
    if cloud.time is not None:
        rec["time"] = cloud.time
    if cloud.ring is not None:
        rec["ring"] = cloud.ring
    return fields, point_step, rec.tobytes()
