"""A seeded corpus of well-formed and malformed PointCloud2 messages (duck-typed).

Used by the reliability tests (decoder fuzzing and the same classes over DDS).  Each
case is a ``FuzzCase``: a class name, the message (``SimpleNamespace``, the shape of
``sensor_msgs/PointCloud2``), what the decoder must do with it (``"ok"``: a Cloud,
``"error"``: ``CloudFormatError``, ``"either"``: one of the two) and, for ``"ok"`` cases,
the expected finite ``(N, 3)`` points.  No rclpy import.
"""

from __future__ import annotations

from types import SimpleNamespace
from typing import Any, Callable, Iterator, NamedTuple

import numpy as np

from integer_ros.io.pointcloud2 import FLOAT32, FLOAT64, INT16, INT32, UINT8, UINT16

_NP = {FLOAT32: "f4", FLOAT64: "f8", INT32: "i4", INT16: "i2", UINT16: "u2", UINT8: "u1"}


class FuzzCase(NamedTuple):
    kind: str
    msg: Any
    expect: str  # "ok" | "error" | "either"
    points: np.ndarray | None = None  # expected finite points (ok cases)
    ros_ok: bool = True  # representable as an rclpy message (unsigned sizes, byte data)


def _msg(fields, point_step, data, height, width, big=False, row_step=None):
    header = SimpleNamespace(frame_id="velodyne", stamp=SimpleNamespace(sec=1, nanosec=0))
    return SimpleNamespace(
        header=header, height=height, width=width, is_bigendian=big, is_dense=False,
        point_step=point_step, row_step=width * point_step if row_step is None else row_step,
        data=data, fields=[SimpleNamespace(name=n, offset=o, datatype=d, count=c)
                           for n, o, d, c in fields])


def layout(points: np.ndarray, coord: int = FLOAT32, big: bool = False, pad: int = 0,
           extra: bool = True, height: int = 1):
    """Encode ``points`` with x, y, z of type ``coord`` (+ intensity, ring) -> message."""
    order = ">" if big else "<"
    size = np.dtype(_NP[coord]).itemsize
    fields = [("x", pad, coord, 1), ("y", pad + size, coord, 1), ("z", pad + 2 * size, coord, 1)]
    offset = pad + 3 * size
    if extra:
        fields += [("intensity", offset, FLOAT32, 1), ("ring", offset + 4, UINT16, 1)]
        offset += 6
    step = (offset + 3) // 4 * 4
    dtype = np.dtype({"names": [f[0] for f in fields],
                      "formats": [order + _NP[f[2]] for f in fields],
                      "offsets": [f[1] for f in fields], "itemsize": step})
    n = len(points)
    rec = np.zeros(n, dtype=dtype)
    with np.errstate(over="ignore", invalid="ignore"):
        for col, axis in enumerate("xyz"):
            rec[axis] = points[:, col]
    if extra:
        rec["intensity"] = np.arange(n) % 255
        rec["ring"] = np.arange(n) % 16
    if height > 1 and n % height:
        height = 1
    return _msg(fields, step, rec.tobytes(), height, n // height, big)


def _finite32(points: np.ndarray) -> np.ndarray:
    with np.errstate(over="ignore", invalid="ignore"):
        p = points.astype(np.float32)
    return p[np.isfinite(p).all(axis=1)]


def _ok(kind, points, **kw) -> FuzzCase:
    return FuzzCase(kind, layout(points, **kw), "ok", _finite32(points))


def _pts(rng, n, scale=30.0):
    return rng.uniform(-scale, scale, (n, 3))


# one generator per input class; each takes (rng) and returns a FuzzCase
def _valid(rng):
    n = int(rng.integers(2, 3000))
    return _ok("valid", _pts(rng, n), coord=int(rng.choice([FLOAT32, FLOAT64])),
               big=bool(rng.integers(2)), pad=int(rng.choice([0, 4, 8])),
               extra=bool(rng.integers(2)), height=int(rng.choice([1, 2, 16])))


def _float64(rng):
    return _ok("float64", _pts(rng, int(rng.integers(2, 2000))), coord=FLOAT64)


def _big_endian(rng):
    return _ok("big_endian", _pts(rng, int(rng.integers(2, 2000))),
               coord=int(rng.choice([FLOAT32, FLOAT64])), big=True)


def _empty(rng):
    m = layout(_pts(rng, 0))
    m.height, m.width = int(rng.choice([0, 1])), 0
    return FuzzCase("empty", m, "ok", np.zeros((0, 3), np.float32))


def _one_point(rng):
    return _ok("one_point", _pts(rng, 1))


def _all_zeros(rng):
    return _ok("all_zeros", np.zeros((int(rng.integers(1, 3000)), 3)))


def _duplicates(rng):
    p = np.repeat(_pts(rng, int(rng.integers(1, 5))), int(rng.integers(2, 500)), axis=0)
    return _ok("duplicates", p)


def _nan_inf(rng):
    p = _pts(rng, int(rng.integers(1, 2000)))
    bad = rng.random(p.shape) < rng.uniform(0.0, 1.0)
    p[bad] = rng.choice([np.nan, np.inf, -np.inf], size=int(bad.sum()))
    return _ok("nan_inf", p, coord=int(rng.choice([FLOAT32, FLOAT64])))


def _huge_coords(rng):
    p = _pts(rng, int(rng.integers(1, 1000)), scale=float(rng.choice([1e9, 1e30, 1e38])))
    if rng.integers(2):  # float64 beyond float32's range becomes inf and is dropped
        p[: len(p) // 2] *= 1e200
        return _ok("huge_coords", p, coord=FLOAT64)
    return _ok("huge_coords", p)


def _int_coords(rng):
    m = layout(_pts(rng, 100), coord=int(rng.choice([INT32, INT16, UINT8])))
    return FuzzCase("int_coords", m, "error")


def _missing_xyz(rng):
    m = layout(_pts(rng, 100))
    drop = set(rng.choice(list("xyz"), size=int(rng.integers(1, 4)), replace=False))
    m.fields = [f for f in m.fields if f.name not in drop]
    return FuzzCase("missing_xyz", m, "error")


def _point_step_small(rng):
    m = layout(_pts(rng, 100))
    m.point_step = int(rng.integers(1, 12))  # x, y, z alone need 12 bytes
    m.row_step = m.width * m.point_step
    return FuzzCase("point_step_small", m, "error")


def _truncated(rng):
    m = layout(_pts(rng, int(rng.integers(2, 1000))))
    m.data = m.data[: int(rng.integers(0, len(m.data)))]
    return FuzzCase("size_mismatch_short", m, "error")


def _size_claims_more(rng):
    m = layout(_pts(rng, 100))
    m.width = int(rng.choice([101, 10**6, 2**31 - 1, 2**32 - 1]))
    m.row_step = 0
    return FuzzCase("size_mismatch_short", m, "error")


def _data_longer(rng):
    p = _pts(rng, 200)
    m = layout(p)
    keep = int(rng.integers(1, 200))
    m.width = keep  # trailing bytes beyond width*point_step are ignored
    m.row_step = keep * m.point_step
    return FuzzCase("size_mismatch_long", m, "ok", _finite32(p[:keep]))


def _row_step_small(rng):
    m = layout(_pts(rng, 64), height=4)
    m.row_step = int(rng.integers(0, m.width * m.point_step))
    return FuzzCase("row_step_small", m, "error")


def _bad_datatype(rng):
    m = layout(_pts(rng, 50))
    m.fields[int(rng.integers(3))].datatype = int(rng.choice([0, 9, 42, 255]))
    return FuzzCase("bad_datatype", m, "error")


def _offset_outside(rng):
    m = layout(_pts(rng, 50))
    m.fields[int(rng.integers(3))].offset = int(rng.choice([m.point_step, 10**6]))
    return FuzzCase("offset_outside", m, "error")


def _negative_sizes(rng):
    m = layout(_pts(rng, 50))
    attr = str(rng.choice(["height", "width", "point_step", "row_step"]))
    setattr(m, attr, -int(rng.integers(1, 100)))
    if attr == "row_step":  # height 1: row_step is recomputed, the message is fine
        return FuzzCase("negative_sizes", m, "either", ros_ok=False)
    return FuzzCase("negative_sizes", m, "error", ros_ok=False)


def _garbage(rng):
    """Random field tables, sizes and bytes: anything but a crash is acceptable."""
    names = ["x", "y", "z", "intensity", "ring", "time", "t", "q"]
    fields = [(str(rng.choice(names)), int(rng.integers(-2, 40)), int(rng.integers(0, 10)),
               int(rng.integers(0, 3))) for _ in range(int(rng.integers(0, 8)))]
    step = int(rng.integers(0, 48))
    height, width = int(rng.integers(0, 4)), int(rng.integers(0, 300))
    data = rng.integers(0, 256, int(rng.integers(0, 8000)), dtype=np.uint8).tobytes()
    m = _msg(fields, step, data, height, width, bool(rng.integers(2)),
             int(rng.integers(0, 2 * max(step * width, 1))))
    return FuzzCase("garbage", m, "either")


def _bit_flips(rng):
    """A valid message with random bytes of its payload overwritten (NaNs, denormals...)."""
    p = _pts(rng, int(rng.integers(10, 1000)))
    m = layout(p)
    buf = bytearray(m.data)
    for i in rng.integers(0, len(buf), int(rng.integers(1, 200))):
        buf[i] = int(rng.integers(0, 256))
    m.data = bytes(buf)
    return FuzzCase("bit_flips", m, "either")


GENERATORS: dict[str, Callable[[np.random.Generator], FuzzCase]] = {
    f.__name__.lstrip("_"): f for f in (
        _valid, _float64, _big_endian, _empty, _one_point, _all_zeros, _duplicates, _nan_inf,
        _huge_coords, _int_coords, _missing_xyz, _point_step_small, _truncated,
        _size_claims_more, _data_longer, _row_step_small, _bad_datatype, _offset_outside,
        _negative_sizes, _garbage, _bit_flips)}


def corpus(n: int, seed: int = 0, ros_only: bool = False) -> Iterator[FuzzCase]:
    """``n`` cases cycling through every generator, seeded."""
    rng = np.random.default_rng(seed)
    gens = list(GENERATORS.values())
    made = k = 0
    while made < n:
        case = gens[k % len(gens)](rng)
        k += 1
        if ros_only and not case.ros_ok:
            continue
        made += 1
        yield case
