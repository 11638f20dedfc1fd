"""KITTI -> MCAP rosbag2 conversion, MCAP validation and bag readers.

Bags are written with ``rosbags.rosbag2.Writer`` (MCAP storage, rosbag2 metadata
version 9, messages from the ROS 2 Jazzy typestore; rosbags 0.11 API).  rosbags leaves
every MCAP CRC at 0, so :func:`convert_kitti` seals the finished file and validates it
(:mod:`integer_ros.io.mcap_check`) before moving it into place.

Readers (rosbags) accept a rosbag2 folder (MCAP or sqlite3 storage) or a bare ``.mcap``
file and decode messages with the Jazzy typestore.  Corrupt or truncated files raise
:class:`BagError` naming them.
"""

from __future__ import annotations

import os
import shutil
import tempfile
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any, Iterator, NamedTuple

import numpy as np

from integer_ros.errors import BagError, CloudFormatError
from integer_ros.geometry import make_transform, matrix_from_quaternion, quaternion_from_matrix
from integer_ros.io.cloud import Cloud
from integer_ros.io.kitti import KittiSequence, open_sequence
from integer_ros.io.mcap_check import seal_crcs, validate_mcap
from integer_ros.io.pointcloud2 import cloud_from_msg, encode_fields
from integer_ros.registration.preprocess import voxel_downsample

DEFAULT_START_NS = 1_600_000_000_000_000_000  # fixed epoch added to times.txt (2020-09-13)
POINTCLOUD2 = "sensor_msgs/msg/PointCloud2"
POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
WORLD_FRAME = "world"
ROSBAG2_VERSION = 9  # rosbag2 metadata version written by Jazzy



@lru_cache(maxsize=1)
def _typestore() -> Any:
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_JAZZY)


# =========================================================================== writing

@dataclass
class ConvertSummary:
    """What :func:`convert_kitti` wrote."""

    bag: Path
    mcap: Path
    frames: int
    poses: int
    counts: dict[str, int]
    start_ns: int
    end_ns: int
    elapsed_s: float
    size_bytes: int
    validation: dict[str, Any] = field(default_factory=dict)

    @property
    def frames_per_s(self) -> float:
        return self.frames / self.elapsed_s if self.elapsed_s > 0 else float("inf")

    def describe(self) -> str:
        """One human-readable paragraph (what the CLI prints)."""
        topics = ", ".join(f"{t}: {n}" for t, n in self.counts.items())
        return (f"wrote {self.bag} ({self.size_bytes / 1e6:.1f} MB, MCAP, CRCs checked)\n"
                f"  {self.frames} scans, {self.poses} poses ({topics})\n"
                f"  stamps {self.start_ns} .. {self.end_ns} ns\n"
                f"  {self.elapsed_s:.1f} s, {self.frames_per_s:.1f} scans/s")


def _check_convert_args(out: Path, force: bool, stride: int, max_frames: int | None,
                        start_time_ns: int, topics: tuple[str, str]) -> None:
    if out.exists() or out.is_symlink():
        if not force:
            raise BagError(f"{out} exists; pass force=True (--force) to replace it")
        is_bag = (out.is_dir() and (out / "metadata.yaml").is_file()) or out.suffix == ".mcap"
        if not is_bag:
            raise BagError(f"{out} exists and is not a rosbag2 folder or .mcap file; "
                           "refusing to replace it even with force")
    if stride < 1:
        raise BagError(f"stride must be >= 1, got {stride}")
    if max_frames is not None and max_frames < 1:
        raise BagError(f"max_frames must be >= 1 or None, got {max_frames}")
    if start_time_ns < 0:
        raise BagError(f"start_time_ns must be >= 0, got {start_time_ns}")
    if topics[0] == topics[1] or not all(t.startswith("/") for t in topics):
        raise BagError(f"topics must be distinct absolute names, got {topics}")


def convert_kitti(seq_dir: str | Path, out_bag: str | Path, force: bool = False,
                  progress: bool = False, start_time_ns: int = DEFAULT_START_NS,
                  points_topic: str = "/points", pose_topic: str = "/gt/pose",
                  frame_id: str = "velodyne", stride: int = 1, max_frames: int | None = None,
                  poses_path: str | Path | None = None, voxel: float = 0.0,
                  first: int = 0) -> ConvertSummary:
    """Write a KITTI sequence as a rosbag2 folder with MCAP storage.

    ``points_topic`` carries PointCloud2 (x, y, z, intensity float32, height 1, dense)
    stamped ``start_time_ns + times.txt``; with poses, ``pose_topic`` carries PoseStamped
    in frame ``world`` with ``T_world_velodyne`` at the same stamp.  The bag is built in
    a hidden folder next to ``out_bag``, CRC-sealed, validated, then renamed into place.
    A quaternion carries only rotations: KITTI's 7-digit pose matrices are orthonormal to
    ~1e-7, so poses read back differ from poses.txt by that much (exact rotations
    round-trip to ~1e-12).

    Args:
        seq_dir: KITTI sequence folder (see :func:`integer_ros.io.kitti.open_sequence`).
        out_bag: the bag folder to create.
        force: replace an existing ``out_bag``.
        progress: show a tqdm bar.
        start_time_ns: epoch added to times.txt.
        points_topic, pose_topic, frame_id: names written into the bag.
        stride: keep every ``stride``-th scan.
        max_frames: stop after this many written scans.
        poses_path: camera poses when they are not ``seq_dir/poses.txt``.
        voxel: when > 0, keep one real point per voxel of this size (m) to make small
            bags (the learned path voxelises at 0.3 m anyway).
        first: the first scan written (e.g. a held-out tail of a sequence); the stamps
            keep the sequence's times.

    Raises:
        DatasetError: the sequence folder is inconsistent.
        BagError: ``out_bag`` exists without ``force``, or writing/validation failed.
    """
    out = Path(out_bag)
    _check_convert_args(out, force, stride, max_frames, start_time_ns, (points_topic, pose_topic))
    seq = open_sequence(seq_dir, poses_path)
    if not 0 <= first < len(seq):
        raise BagError(f"first scan {first}: the sequence has scans 0..{len(seq) - 1}")
    frames = list(range(first, len(seq), stride))[:max_frames]
    stamps = [start_time_ns + round(seq.times[i] * 1e9) for i in frames]
    out.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".partial", dir=out.parent))
    t0 = time.perf_counter()
    try:
        bag_dir = staging / out.name
        counts = _write_bag(seq, bag_dir, frames, stamps, points_topic, pose_topic,
                            frame_id, progress, voxel)
        mcap_path = bag_dir / f"{out.name}.mcap"
        seal_crcs(mcap_path)
        report = validate_mcap(mcap_path)
        if report["counts"] != counts:
            raise BagError(f"{mcap_path}: read back {report['counts']}, wrote {counts}")
        _replace(bag_dir, out, staging)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    final_mcap = out / mcap_path.name
    report["path"] = str(final_mcap)
    return ConvertSummary(bag=out, mcap=final_mcap, frames=len(frames),
                          poses=counts.get(pose_topic, 0), counts=counts,
                          start_ns=stamps[0], end_ns=stamps[-1],
                          elapsed_s=time.perf_counter() - t0,
                          size_bytes=final_mcap.stat().st_size, validation=report)


def _replace(new: Path, out: Path, staging: Path) -> None:
    """Move ``new`` to ``out``; an existing ``out`` goes into ``staging`` (removed later)."""
    if out.exists() or out.is_symlink():
        os.replace(out, staging / "previous")
    os.replace(new, out)


def _write_bag(seq: KittiSequence, bag_dir: Path, frames: list[int], stamps: list[int],
               points_topic: str, pose_topic: str, frame_id: str,
               progress: bool, voxel: float = 0.0) -> dict[str, int]:
    """Write scan ``frames[k]`` (and its pose) at ``stamps[k]``; returns counts per topic."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.rosbag2.errors import WriterError
    from tqdm import tqdm

    ts = _typestore()
    counts = {points_topic: 0}
    try:
        with Writer(bag_dir, version=ROSBAG2_VERSION, storage_plugin=StoragePlugin.MCAP) as w:
            w.set_custom_data("integer_ros.source", str(seq.root))
            points_conn = w.add_connection(points_topic, POINTCLOUD2, typestore=ts)
            pose_conn = None
            if seq.poses is not None:
                pose_conn = w.add_connection(pose_topic, POSE_STAMPED, typestore=ts)
                counts[pose_topic] = 0
            for i, stamp in tqdm(zip(frames, stamps), total=len(frames), desc="convert-kitti",
                                 unit="scan", disable=not progress):
                cloud = seq.read(i)
                if voxel > 0:
                    cloud = cloud.select(voxel_downsample(cloud.points, voxel)[1])
                msg = _cloud_msg(cloud, frame_id, stamp)
                w.write(points_conn, stamp, ts.serialize_cdr(msg, POINTCLOUD2))
                counts[points_topic] += 1
                if pose_conn is not None:
                    pose = _pose_msg(seq.poses[i], stamp)
                    w.write(pose_conn, stamp, ts.serialize_cdr(pose, POSE_STAMPED))
                    counts[pose_topic] += 1
    except (WriterError, OSError) as err:
        raise BagError(f"cannot write bag {bag_dir}: {err}") from err
    return counts


def _header(stamp_ns: int, frame_id: str) -> Any:
    t = _typestore().types
    stamp = t["builtin_interfaces/msg/Time"](sec=stamp_ns // 1_000_000_000,
                                              nanosec=stamp_ns % 1_000_000_000)
    return t["std_msgs/msg/Header"](stamp=stamp, frame_id=frame_id)


def _cloud_msg(cloud: Cloud, frame_id: str, stamp_ns: int) -> Any:
    """A dense, height-1 rosbags PointCloud2 (non-finite points dropped)."""
    t = _typestore().types
    finite = np.isfinite(cloud.points).all(axis=1)
    if not finite.all():
        cloud = cloud.select(finite)
    fields, point_step, data = encode_fields(cloud)
    PointField = t["sensor_msgs/msg/PointField"]
    return t[POINTCLOUD2](
        header=_header(stamp_ns, frame_id), height=1, width=len(cloud),
        fields=[PointField(name=n, offset=o, datatype=d, count=c) for n, o, d, c in fields],
        is_bigendian=False, point_step=point_step, row_step=point_step * len(cloud),
        data=np.frombuffer(data, dtype=np.uint8), is_dense=True)


def _pose_msg(T_world_sensor: np.ndarray, stamp_ns: int) -> Any:
    t = _typestore().types
    x, y, z = (float(v) for v in T_world_sensor[:3, 3])
    qx, qy, qz, qw = (float(v) for v in quaternion_from_matrix(T_world_sensor[:3, :3]))
    pose = t["geometry_msgs/msg/Pose"](
        position=t["geometry_msgs/msg/Point"](x=x, y=y, z=z),
        orientation=t["geometry_msgs/msg/Quaternion"](x=qx, y=qy, z=qz, w=qw))
    return t[POSE_STAMPED](header=_header(stamp_ns, WORLD_FRAME), pose=pose)


# =========================================================================== reading

class TopicInfo(NamedTuple):
    """A topic of a bag."""

    msgtype: str
    count: int


class BagReader:
    """An open bag: ``topics`` and decoded ``messages(topic)``; use :func:`open_bag`."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.topics: dict[str, TopicInfo] = {}
        self._reader: Any = None  # rosbags.rosbag2.Reader

    def open(self) -> None:
        """Open the bag and read its topic list (rosbags: folder, .mcap or .db3)."""
        from rosbags.rosbag2 import Reader

        try:
            self._reader = Reader(self.path)
            self._reader.open()
            self.topics = {name: TopicInfo(info.msgtype or "", info.msgcount)
                           for name, info in self._reader.topics.items()}
        except Exception as err:  # corrupt files make the parser raise almost anything
            self.close()
            raise BagError(f"{self._where()}: cannot open bag ({type(err).__name__}: "
                           f"{err}){self._diagnosis()}") from err

    def close(self) -> None:
        if self._reader is not None and self._reader.is_open:
            self._reader.close()
        self._reader = None

    def _where(self) -> str:
        """The bag, and for a folder the storage files in it (what a user inspects)."""
        if self.path.is_dir():
            files = sorted(p.name for p in self.path.iterdir() if p.suffix in (".mcap", ".db3"))
            return f"{self.path} ({', '.join(files) or 'no storage files'})"
        return str(self.path)

    def require(self, topic: str, msgtypes: tuple[str, ...]) -> None:
        """Refuse a missing topic or one of another type, listing what the bag has."""
        info = self.topics.get(topic)
        if info is None:
            have = ", ".join(f"{t} [{i.msgtype}]" for t, i in sorted(self.topics.items()))
            raise BagError(f"{self.path}: no topic {topic}; it has: {have or 'no topics'}")
        if info.msgtype not in msgtypes:
            raise BagError(f"{self.path}: topic {topic} is {info.msgtype}, expected "
                           f"{' or '.join(msgtypes)}")

    def messages(self, topic: str) -> Iterator[tuple[int, Any]]:
        """``(log_time_ns, message)`` of one topic, in log-time order."""
        if self._reader is None:
            raise BagError(f"{self.path}: bag is not open")
        ts = _typestore()
        conns = [c for c in self._reader.connections if c.topic == topic]
        try:
            for conn, stamp, raw in self._reader.messages(connections=conns):
                yield stamp, ts.deserialize_cdr(raw, conn.msgtype)
        except Exception as err:  # corrupt data makes the parser raise almost anything
            raise BagError(f"{self._where()}: corrupt or truncated while reading {topic} "
                           f"({type(err).__name__}: {err}){self._diagnosis()}") from err

    def _diagnosis(self) -> str:
        """Where the damage is, from :func:`validate_mcap` (MCAP storage only)."""
        if self.path.is_dir():
            files = sorted(self.path.glob("*.mcap"))
        else:
            files = [self.path] if self.path.suffix == ".mcap" else []
        for path in files:
            try:
                validate_mcap(path)
            except BagError as err:
                return f"; {err}"
        return ""


@contextmanager
def open_bag(path: str | Path) -> Iterator[BagReader]:
    """Open a rosbag2 folder or a bare .mcap file for reading.

    Raises:
        BagError: missing, not a bag, corrupt or truncated.
    """
    path = Path(path)
    if not path.exists():
        raise BagError(f"{path}: no such bag (expected a rosbag2 folder or a .mcap file)")
    if path.is_file() and path.suffix not in (".mcap", ".db3"):
        raise BagError(f"{path}: not a bag; expected a rosbag2 folder (metadata.yaml) or a "
                       ".mcap file")
    reader = BagReader(path)
    reader.open()
    try:
        yield reader
    finally:
        reader.close()


def bag_topics(path: str | Path) -> dict[str, TopicInfo]:
    """Topic -> (message type, count) of a bag folder or .mcap file."""
    with open_bag(path) as bag:
        return dict(bag.topics)


def iter_scans(bag_path: str | Path, topic: str = "/points") -> Iterator[Cloud]:
    """Decode every PointCloud2 of ``topic``; ``stamp_ns`` comes from ``header.stamp``."""
    with open_bag(bag_path) as bag:
        bag.require(topic, (POINTCLOUD2,))
        for index, (_log_time, msg) in enumerate(bag.messages(topic)):
            try:
                cloud = cloud_from_msg(msg)
            except CloudFormatError as err:
                raise CloudFormatError(f"{bag.path} {topic} message {index}: {err}") from err
            yield cloud


def read_gt_poses(bag_path: str | Path,
                  topic: str = "/gt/pose") -> tuple[np.ndarray, np.ndarray]:
    """Poses of a PoseStamped (or Odometry / PoseWithCovarianceStamped) topic.

    Returns:
        stamps_ns: ``(N,) int64`` from ``header.stamp``.
        T_world_sensor: ``(N, 4, 4) float64``.
    """
    types = (POSE_STAMPED, "nav_msgs/msg/Odometry",
             "geometry_msgs/msg/PoseWithCovarianceStamped")
    stamps, poses = [], []
    with open_bag(bag_path) as bag:
        bag.require(topic, types)
        for _log_time, msg in bag.messages(topic):
            pose = msg.pose.pose if hasattr(msg.pose, "pose") else msg.pose
            q, p = pose.orientation, pose.position
            poses.append(make_transform(matrix_from_quaternion([q.x, q.y, q.z, q.w]),
                                        [p.x, p.y, p.z]))
            stamps.append(msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec)
    return (np.asarray(stamps, dtype=np.int64),
            np.asarray(poses, dtype=np.float64).reshape(-1, 4, 4))
