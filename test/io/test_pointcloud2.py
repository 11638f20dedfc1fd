"""PointCloud2 decoding for many driver layouts, and encoding."""

import array
import itertools
from types import SimpleNamespace

import numpy as np
import pytest
from ros_support import import_ros

from integer_ros.errors import CloudFormatError
from integer_ros.io.cloud import Cloud
from integer_ros.io.pointcloud2 import (
    FLOAT32,
    FLOAT64,
    INT16,
    INT32,
    UINT8,
    UINT16,
    UINT32,
    cloud_from_msg,
    encode_fields,
)

DATATYPE = {"i1": 1, "u1": UINT8, "i2": INT16, "u2": UINT16, "i4": INT32, "u4": UINT32,
            "f4": FLOAT32, "f8": FLOAT64}
STAMP_NS = 1_700_000_000 * 10**9 + 123


def make_msg(fields, values, *, height=1, lead_pad=0, tail_pad=0, row_pad=0, big=False,
             data_kind="bytes", dense=True):
    """A duck-typed PointCloud2.

    Args:
        fields: ``[(name, numpy type, count), ...]`` laid out in order after ``lead_pad``.
        values: name -> ``(N,)`` values (``(N, count)`` for count > 1).
    """
    offsets, offset = [], lead_pad
    for _name, typ, count in fields:
        offsets.append(offset)
        offset += np.dtype(typ).itemsize * count
    point_step = offset + tail_pad
    order = ">" if big else "<"
    dtype = np.dtype({"names": [f[0] for f in fields],
                      "formats": [(order + f[1], (f[2],)) if f[2] > 1 else order + f[1]
                                  for f in fields],
                      "offsets": offsets, "itemsize": point_step})
    n = len(next(iter(values.values())))
    rec = np.zeros(n, dtype=dtype)
    for name, v in values.items():
        rec[name] = v
    width = n // height
    row_step = width * point_step + row_pad
    buf = bytearray(row_step * height)
    raw = rec.tobytes()
    for r in range(height):
        row = raw[r * width * point_step:(r + 1) * width * point_step]
        buf[r * row_step:r * row_step + len(row)] = row
    data = {"bytes": bytes(buf), "list": list(buf), "numpy": np.frombuffer(bytes(buf), np.uint8),
            "array": array.array("B", bytes(buf)), "memoryview": memoryview(bytes(buf))}[data_kind]
    header = SimpleNamespace(frame_id="lidar", stamp=SimpleNamespace(sec=STAMP_NS // 10**9,
                                                                    nanosec=STAMP_NS % 10**9))
    return SimpleNamespace(
        header=header, height=height, width=width, is_bigendian=big, is_dense=dense,
        point_step=point_step, row_step=row_step, data=data,
        fields=[SimpleNamespace(name=f[0], offset=o, datatype=DATATYPE[f[1]], count=f[2])
                for f, o in zip(fields, offsets)])


def xyz_values(n=60, seed=0):
    rng = np.random.default_rng(seed)
    pts = rng.uniform(-50, 50, (n, 3)).astype(np.float32)
    return pts, {"x": pts[:, 0], "y": pts[:, 1], "z": pts[:, 2]}


# --------------------------------------------------------------------------- layout matrix

MATRIX = list(itertools.product(["f4", "f8"], [None, "u1", "u2", "f4"], [0, 5], [1, 3],
                                [False, True]))


@pytest.mark.parametrize("xyz, inten, pad, height, big", MATRIX)
def test_layout_matrix(xyz, inten, pad, height, big):
    pts, values = xyz_values()
    fields = [("x", xyz, 1), ("y", xyz, 1), ("z", xyz, 1), ("unknown", "u1", 3)]
    values["unknown"] = np.ones((len(pts), 3))
    if inten:
        fields.append(("intensity", inten, 1))
        values["intensity"] = np.arange(len(pts)) % 200
    msg = make_msg(fields, values, height=height, lead_pad=pad, tail_pad=pad,
                   row_pad=7 if height > 1 else 0, big=big)
    cloud = cloud_from_msg(msg)
    assert cloud.points.dtype == np.float32 and cloud.points.shape == pts.shape
    np.testing.assert_array_equal(cloud.points, pts)
    if inten:
        np.testing.assert_array_equal(cloud.intensity, values["intensity"].astype(np.float32))
    else:
        assert cloud.intensity is None
    assert cloud.frame_id == "lidar" and cloud.stamp_ns == STAMP_NS


@pytest.mark.parametrize("kind", ["bytes", "list", "numpy", "array", "memoryview"])
def test_data_container_kinds(kind):
    pts, values = xyz_values(10)
    msg = make_msg([("x", "f4", 1), ("y", "f4", 1), ("z", "f4", 1)], values, data_kind=kind)
    np.testing.assert_array_equal(cloud_from_msg(msg).points, pts)


def test_non_finite_points_dropped_even_if_dense():
    pts, values = xyz_values(20)
    values["x"] = values["x"].copy()
    values["x"][[1, 5]] = np.nan
    values["z"] = values["z"].copy()
    values["z"][7] = np.inf
    values["intensity"] = np.arange(20, dtype=np.float32)
    fields = [("x", "f4", 1), ("y", "f4", 1), ("z", "f4", 1), ("intensity", "f4", 1)]
    msg = make_msg(fields, values, dense=True)
    cloud = cloud_from_msg(msg)
    keep = np.setdiff1d(np.arange(20), [1, 5, 7])
    np.testing.assert_array_equal(cloud.intensity, keep.astype(np.float32))
    np.testing.assert_array_equal(cloud.points, pts[keep])
    assert len(cloud_from_msg(msg, drop_invalid=False)) == 20


def test_intensity_ring_time_aliases():
    pts, values = xyz_values(8)
    values.update(reflectance=np.full(8, 3), ring=np.arange(8), t=np.arange(8) * 1000)
    fields = [("x", "f4", 1), ("y", "f4", 1), ("z", "f4", 1), ("reflectance", "u2", 1),
              ("ring", "u1", 1), ("t", "u4", 1)]
    cloud = cloud_from_msg(make_msg(fields, values))
    np.testing.assert_array_equal(cloud.intensity, np.full(8, 3, np.float32))
    np.testing.assert_array_equal(cloud.ring, np.arange(8, dtype=np.uint16))
    np.testing.assert_allclose(cloud.time, np.arange(8) * 1e-6, rtol=1e-6)  # ns -> s


def test_absolute_point_times_become_relative_to_stamp():
    pts, values = xyz_values(4)
    values["timestamp"] = STAMP_NS * 1e-9 + np.array([0.0, 0.01, 0.02, 0.05])
    values["i"] = np.arange(4)
    fields = [("x", "f4", 1), ("y", "f4", 1), ("z", "f4", 1), ("i", "f4", 1),
              ("timestamp", "f8", 1)]
    cloud = cloud_from_msg(make_msg(fields, values))
    np.testing.assert_allclose(cloud.time, [0.0, 0.01, 0.02, 0.05], atol=1e-6)
    np.testing.assert_array_equal(cloud.intensity, np.arange(4, dtype=np.float32))


def test_empty_cloud_is_fine():
    msg = SimpleNamespace(height=1, width=0, fields=[], point_step=0, row_step=0,
                          is_bigendian=False, data=b"", header=None)
    cloud = cloud_from_msg(msg)
    assert len(cloud) == 0 and cloud.points.shape == (0, 3)


# --------------------------------------------------------------------------- errors

XYZ = [("x", "f4", 1), ("y", "f4", 1), ("z", "f4", 1)]


def test_missing_z_is_an_error():
    _, values = xyz_values(5)
    del values["z"]
    msg = make_msg(XYZ[:2], values)
    with pytest.raises(CloudFormatError, match="lacks field.*z"):
        cloud_from_msg(msg)


def test_truncated_data_is_an_error():
    _, values = xyz_values(5)
    msg = make_msg(XYZ, values)
    msg.data = msg.data[:-3]
    with pytest.raises(CloudFormatError, match="truncated"):
        cloud_from_msg(msg)


def test_point_step_smaller_than_fields():
    _, values = xyz_values(5)
    msg = make_msg(XYZ, values)
    msg.point_step = 10
    with pytest.raises(CloudFormatError, match="point_step 10 is smaller"):
        cloud_from_msg(msg)


def test_field_offset_beyond_point_step():
    _, values = xyz_values(5)
    msg = make_msg(XYZ, values)
    msg.fields.append(SimpleNamespace(name="intensity", offset=40, datatype=FLOAT32, count=1))
    with pytest.raises(CloudFormatError, match="offset 40 lies outside"):
        cloud_from_msg(msg)


def test_unsupported_datatype():
    _, values = xyz_values(5)
    msg = make_msg(XYZ, values)
    msg.fields[1].datatype = 9
    with pytest.raises(CloudFormatError, match="unsupported datatype 9"):
        cloud_from_msg(msg)


def test_integer_coordinates_are_refused():
    _, values = xyz_values(5)
    msg = make_msg([("x", "i2", 1), ("y", "i2", 1), ("z", "i2", 1)], values)
    with pytest.raises(CloudFormatError, match="INT16.*FLOAT32/FLOAT64"):
        cloud_from_msg(msg)


def test_row_step_too_small():
    _, values = xyz_values(6)
    msg = make_msg(XYZ, values, height=2)
    msg.row_step = 10
    with pytest.raises(CloudFormatError, match="row_step"):
        cloud_from_msg(msg)


# --------------------------------------------------------------------------- encoding

def full_cloud(n=50, seed=1):
    rng = np.random.default_rng(seed)
    return Cloud(rng.normal(size=(n, 3)), intensity=rng.uniform(0, 1, n),
                 ring=rng.integers(0, 64, n), time=rng.uniform(-0.1, 0, n),
                 frame_id="velodyne", stamp_ns=42)


def as_msg(cloud, fields, point_step, data):
    return SimpleNamespace(height=1, width=len(cloud), point_step=point_step,
                           row_step=point_step * len(cloud), is_bigendian=False, data=data,
                           fields=fields, is_dense=True, header=None)


def test_encode_round_trip():
    cloud = full_cloud()
    fields, point_step, data = encode_fields(cloud)
    assert [f[0] for f in fields] == ["x", "y", "z", "intensity", "time", "ring"]
    assert point_step % 4 == 0 and len(data) == point_step * len(cloud)
    back = cloud_from_msg(as_msg(cloud, fields, point_step, data))
    np.testing.assert_array_equal(back.points, cloud.points)
    np.testing.assert_array_equal(back.intensity, cloud.intensity)
    np.testing.assert_array_equal(back.ring, cloud.ring)
    np.testing.assert_array_equal(back.time, cloud.time)


def test_encode_minimal_cloud_has_zero_intensity():
    cloud = Cloud(np.ones((3, 3)))
    fields, point_step, data = encode_fields(cloud)
    assert [f[0] for f in fields] == ["x", "y", "z", "intensity"] and point_step == 16
    back = cloud_from_msg(as_msg(cloud, fields, point_step, data))
    np.testing.assert_array_equal(back.intensity, np.zeros(3, np.float32))


def test_rclpy_message():
    msgs = import_ros("sensor_msgs.msg")
    cloud = full_cloud()
    fields, point_step, data = encode_fields(cloud)
    msg = msgs.PointCloud2()
    msg.header.frame_id = "velodyne"
    msg.header.stamp.sec, msg.header.stamp.nanosec = 3, 500
    msg.height, msg.width = 1, len(cloud)
    msg.fields = [msgs.PointField(name=n, offset=o, datatype=d, count=c) for n, o, d, c in fields]
    msg.point_step, msg.row_step = point_step, point_step * len(cloud)
    msg.is_bigendian, msg.is_dense, msg.data = False, True, data
    back = cloud_from_msg(msg)
    np.testing.assert_array_equal(back.points, cloud.points)
    np.testing.assert_array_equal(back.ring, cloud.ring)
    assert back.frame_id == "velodyne" and back.stamp_ns == 3 * 10**9 + 500


def test_rosbags_message():
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_JAZZY)
    T = ts.types
    cloud = full_cloud()
    fields, point_step, data = encode_fields(cloud)
    msg = T["sensor_msgs/msg/PointCloud2"](
        header=T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=1, nanosec=2),
                                        frame_id="velodyne"),
        height=1, width=len(cloud), is_bigendian=False, point_step=point_step,
        row_step=point_step * len(cloud), data=np.frombuffer(data, np.uint8), is_dense=True,
        fields=[T["sensor_msgs/msg/PointField"](name=n, offset=o, datatype=d, count=c)
                for n, o, d, c in fields])
    raw = ts.serialize_cdr(msg, "sensor_msgs/msg/PointCloud2")
    back = cloud_from_msg(ts.deserialize_cdr(raw, "sensor_msgs/msg/PointCloud2"))
    np.testing.assert_array_equal(back.points, cloud.points)
    np.testing.assert_array_equal(back.intensity, cloud.intensity)
    assert back.stamp_ns == 1_000_000_002


def test_cloud_select_and_validation():
    cloud = full_cloud(10)
    sub = cloud.select(np.arange(10) % 2 == 0)
    assert len(sub) == 5 and sub.frame_id == "velodyne" and sub.ring.dtype == np.uint16
    np.testing.assert_array_equal(cloud.select([0, 3]).points, cloud.points[[0, 3]])
    with pytest.raises(CloudFormatError, match=r"\(N, 3\)"):
        Cloud(np.zeros((4, 2)))
    with pytest.raises(CloudFormatError, match="intensity has 3 values for 4"):
        Cloud(np.zeros((4, 3)), intensity=np.zeros(3))
