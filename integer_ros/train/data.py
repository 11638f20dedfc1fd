"""Training data: a random-access frame store and the progressive pair schedule.

Sources (KITTI-format sequence folders or rosbag2/MCAP bags) are decoded once into a
*frame store*: one folder per source holding every scan as float32 rows of a single
memory-mapped file plus an index, so training reads scan ``i`` in microseconds and never
re-decodes a bag.  Stores are keyed by the source path and the store settings and are
written to a temporary folder and renamed, so an interrupted build leaves nothing.

Ground-truth poses, when a source has them, are stored beside the scans for *metrics
only* (tIR in the logs); :class:`ScanPair` carries them to the step, which reads them
after the pseudo-labels and losses are computed.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterator

import numpy as np

from integer_ros.errors import DatasetError
from integer_ros.geometry import invert
from integer_ros.registration.preprocess import prepare_points, voxel_downsample
from integer_ros.train.config import FramesConfig, MotionGateConfig, PairsConfig

STORE_VERSION = 1


@dataclass
class ScanPair:
    """A training pair: source P, target Q, and (metrics only) their true transform."""

    source: np.ndarray  # (N, 3) float32
    target: np.ndarray  # (M, 3) float32
    T_target_source: np.ndarray | None = None  # (4, 4) ground truth, never used by losses
    gap: int = 0  # frames from source to target (0: unknown)
    # motion gate (motion_gate.py): the scan ``probe_gap`` frames after the source, or None
    probe: np.ndarray | None = None
    probe_gap: int = 0


# --------------------------------------------------------------------------- store

class FrameStore:
    """Scans of one source, read from a memory map.

    Attributes:
        root: the store folder.
        name: the source's name (its folder or bag name).
        poses: ``(F, 4, 4) T_world_sensor`` or None (metrics only).
    """

    def __init__(self, root: str | Path) -> None:
        self.root = Path(root)
        try:
            meta = json.loads((self.root / "meta.json").read_text())
            index = np.load(self.root / "index.npz")
        except (OSError, ValueError) as err:
            raise DatasetError(f"{self.root}: not a readable frame store: {err}") from err
        self.name: str = meta["name"]
        self.source: str = meta["source"]
        self.offsets = index["offsets"]  # (F + 1,) int64 rows
        self.poses = index["poses"] if bool(index["has_poses"]) else None
        total = int(self.offsets[-1])
        self._points = (np.memmap(self.root / "points.f32", dtype=np.float32, mode="r",
                                  shape=(total, 3)) if total else np.zeros((0, 3), np.float32))

    def __len__(self) -> int:
        return len(self.offsets) - 1

    def scan(self, i: int) -> np.ndarray:
        """Scan ``i`` as an ``(N, 3) float32`` array (a copy)."""
        return np.array(self._points[self.offsets[i]:self.offsets[i + 1]])

    def relative_pose(self, source: int, target: int) -> np.ndarray | None:
        """Ground truth ``T_target_source`` between two frames, or None (metrics only)."""
        if self.poses is None:
            return None
        return invert(self.poses[target]) @ self.poses[source]


def crop_scan(points: np.ndarray, min_range: float, max_range: float) -> np.ndarray:
    """What the frame store keeps of a raw scan before thinning: finite, range-cropped
    float32 points, none capped (the adapt node's buffer keeps the same)."""
    return prepare_points(points, min_range, max_range, max_points=len(points) or 1)


def thin_cropped(points: np.ndarray, voxel_size: float) -> np.ndarray:
    """One point per ``voxel_size`` voxel of a cropped scan (0: all of them)."""
    return voxel_downsample(points, voxel_size)[0] if voxel_size > 0 else points


def _store_key(source: Path, cfg: FramesConfig, min_range: float, max_range: float) -> str:
    stat = [(p.name, p.stat().st_size) for p in sorted(source.rglob("*")) if p.is_file()]
    blob = json.dumps([STORE_VERSION, str(source.resolve()), stat, cfg.store_voxel_size,
                       cfg.points_topic, cfg.pose_topic, cfg.frame_stride, cfg.max_frames,
                       min_range, max_range])
    return hashlib.sha1(blob.encode()).hexdigest()[:12]


def _is_bag(path: Path) -> bool:
    return path.suffix == ".mcap" or (path.is_dir() and (
        (path / "metadata.yaml").is_file() or any(path.glob("*.mcap"))))


def _kitti_frames(path: Path) -> tuple[int, Callable[[int], np.ndarray], np.ndarray | None]:
    """Frame count, reader and LiDAR poses of a KITTI folder.

    A folder with only ``velodyne/`` (real scans without calib, times or poses, such as
    ``shared/data/kitti_real_11``) is read scan by scan; training needs no more.
    """
    from integer_ros.io import kitti
    try:
        seq = kitti.open_sequence(path)
    except DatasetError:
        if (path / "calib.txt").is_file() or (path / "times.txt").is_file():
            raise
        paths = kitti.list_scans(path / "velodyne")  # raises a DatasetError of its own
        return len(paths), lambda i: kitti.read_scan(paths[i]).points, None
    return len(seq), lambda i: seq.read(i).points, seq.poses


def _bag_frames(path: Path, cfg: FramesConfig) -> Iterator[tuple[np.ndarray, np.ndarray | None]]:
    """(points, T_world_sensor or None) per scan of a bag, poses matched by stamp."""
    from integer_ros.io.bag import bag_topics, iter_scans, read_gt_poses

    poses: dict[int, np.ndarray] = {}
    if cfg.pose_topic in bag_topics(path):
        stamps, T = read_gt_poses(path, cfg.pose_topic)
        poses = {int(s): t for s, t in zip(stamps, T)}
    for cloud in iter_scans(path, cfg.points_topic):
        yield cloud.points, poses.get(cloud.stamp_ns)


def _iter_source(path: Path, cfg: FramesConfig
                 ) -> Iterator[tuple[np.ndarray, np.ndarray | None]]:
    """(points, pose) of the kept frames of a source, in order."""
    if _is_bag(path):
        frames = _bag_frames(path, cfg)
    else:
        n, read, poses = _kitti_frames(path)
        frames = ((read(i), None if poses is None else poses[i]) for i in range(n))
    kept = 0
    for i, item in enumerate(frames):
        if i % cfg.frame_stride:
            continue
        if cfg.max_frames and kept >= cfg.max_frames:
            break
        kept += 1
        yield item


def build_store(source: str | Path, cfg: FramesConfig, min_range: float, max_range: float,
                progress: bool = False) -> FrameStore:
    """Decode ``source`` once into a frame store under ``cfg.cache_dir`` (or reuse it).

    Each scan is range-cropped and thinned to one point per ``cfg.store_voxel_size`` cell
    (0: raw points).

    Raises:
        DatasetError: the source is missing, empty or unreadable.
    """
    path = Path(source)
    if not path.exists():
        raise DatasetError(f"training source {path} does not exist")
    root = Path(cfg.cache_dir) / f"{path.name or 'source'}-{_store_key(path, cfg, min_range, max_range)}"
    if (root / "meta.json").is_file():
        return FrameStore(root)
    tmp = root.with_name(root.name + f".tmp{os.getpid()}")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    offsets, poses, has_pose = [0], [], []
    frames = _iter_source(path, cfg)
    if progress:
        from tqdm import tqdm

        frames = tqdm(frames, desc=f"caching {path.name}", unit="scan", leave=False)
    with open(tmp / "points.f32", "wb") as f:
        for points, pose in frames:
            pts = thin_cropped(crop_scan(points, min_range, max_range), cfg.store_voxel_size)
            f.write(np.ascontiguousarray(pts, dtype=np.float32).tobytes())
            offsets.append(offsets[-1] + len(pts))
            poses.append(np.eye(4) if pose is None else pose)
            has_pose.append(pose is not None)
        f.flush()
        os.fsync(f.fileno())
    if len(offsets) == 1:
        shutil.rmtree(tmp, ignore_errors=True)
        raise DatasetError(f"training source {path} holds no scans")
    np.savez(tmp / "index.npz", offsets=np.asarray(offsets, np.int64),
             poses=np.asarray(poses, np.float64), has_poses=bool(all(has_pose)))
    (tmp / "meta.json").write_text(json.dumps({"name": path.name, "source": str(path),
                                               "version": STORE_VERSION,
                                               "frames": len(offsets) - 1}))
    if root.exists():  # built meanwhile by another run: keep theirs
        shutil.rmtree(tmp, ignore_errors=True)
    else:
        try:
            os.replace(tmp, root)
        except OSError:  # another process (e.g. a rank on another node) renamed first
            if not (root / "meta.json").is_file():
                raise
            shutil.rmtree(tmp, ignore_errors=True)
    return FrameStore(root)


def open_stores(cfg: FramesConfig, min_range: float, max_range: float,
                progress: bool = False) -> list[FrameStore]:
    """One store per configured source, built on first use."""
    if not cfg.sources:
        raise DatasetError("no training sources: set frames.sources in the config")
    return [build_store(s, cfg, min_range, max_range, progress) for s in cfg.sources]


# --------------------------------------------------------------------------- schedule

def frame_gap(step: int, total_steps: int, gap_min: int, gap_max: int) -> int:
    """EYOC's progressive gap: linear from ``gap_min`` at step 0 to ``gap_max`` at the end."""
    if total_steps <= 1:
        return gap_min
    frac = min(1.0, max(0.0, step / (total_steps - 1)))
    return int(round(gap_min + frac * (gap_max - gap_min)))


def ramp_gap(step: int, total_steps: int, cfg: PairsConfig) -> int:
    """:func:`frame_gap` over ``cfg.ramp_steps``, or over ``total_steps`` when that is 0
    (the offline schedule and the adapt node both ramp through here)."""
    return frame_gap(step, cfg.ramp_steps or total_steps, cfg.gap_min, cfg.gap_max)


def pair_starts(length: int, gap: int, stride: int) -> np.ndarray:
    """Frames where a pair of this gap may start: every ``stride``-th, target in range."""
    return np.arange(0, max(0, length - gap), stride)


def step_rng(seed: int, stage: int, step: int) -> np.random.Generator:
    """The generator of one step: a pure function of (seed, stage, step), so resuming at
    step ``s`` draws exactly what an uninterrupted run drew."""
    return np.random.default_rng([seed, stage, step])


def draw_gaps(rng: np.random.Generator, top: int, cfg: PairsConfig, n: int) -> np.ndarray:
    """``gap_sampling: uniform``: ``n`` gaps from ``[gap_min, top]`` (the offline schedule
    and the adapt node draw through here)."""
    return rng.integers(min(cfg.gap_min, top), top + 1, size=n)


class PairSchedule:
    """Which real pairs stage 2 trains on at each step (stateless, seeded).

    Args:
        lengths: frames of each sequence (store).
        cfg: stride, gap range and batch size.
        total_steps: length of the schedule (the gap reaches ``gap_max`` at its end).
        seed: run seed.
    """

    def __init__(self, lengths: list[int], cfg: PairsConfig, total_steps: int,
                 seed: int) -> None:
        if max(lengths, default=0) < 2:
            raise DatasetError("pair schedule: every source has fewer than 2 frames")
        self.lengths, self.cfg, self.total, self.seed = lengths, cfg, total_steps, seed

    def gap(self, step: int) -> int:
        """The frame gap at ``step``, shortened to what the longest sequence allows."""
        return min(ramp_gap(step, self.total, self.cfg), max(self.lengths) - 1)

    def pairs(self, step: int) -> list[tuple[int, int, int]]:
        """``batch_size`` pairs ``(sequence, source frame, target frame)`` for ``step``.

        ``gap_sampling: fixed``: all at the scheduled gap; ``uniform``: each pair's gap is
        drawn from ``[gap_min, scheduled gap]`` first.
        """
        top = self.gap(step)
        rng = step_rng(self.seed, 2, step)
        if self.cfg.gap_sampling == "fixed":
            return self._draw(rng, top, self.cfg.batch_size)
        gaps = draw_gaps(rng, top, self.cfg, self.cfg.batch_size)
        return [p for g in gaps for p in self._draw(rng, int(g), 1)]

    def _draw(self, rng: np.random.Generator, gap: int, n: int) -> list[tuple[int, int, int]]:
        cand = [(s, a) for s, length in enumerate(self.lengths)
                for a in pair_starts(length, gap, self.cfg.pair_stride)]
        pick = rng.choice(len(cand), size=n, replace=len(cand) < n)
        return [(cand[k][0], int(cand[k][1]), int(cand[k][1]) + gap) for k in pick]


def load_pairs(stores: list[FrameStore], picks: list[tuple[int, int, int]],
               gate: MotionGateConfig | None = None) -> list[ScanPair]:
    """Read the picked pairs (with ground truth where the store has poses); with ``gate``,
    pairs longer than ``gate.min_gap`` also carry the scan ``gate.probe_gap`` frames after
    their source (always inside the sequence: ``probe_gap <= min_gap < gap``)."""
    out = []
    for s, a, b in picks:
        probed = gate is not None and b - a > gate.min_gap
        out.append(ScanPair(stores[s].scan(a), stores[s].scan(b), stores[s].relative_pose(a, b),
                            gap=b - a, probe=stores[s].scan(a + gate.probe_gap) if probed
                            else None, probe_gap=gate.probe_gap if probed else 0))
    return out


def sti_frames(lengths: list[int], batch_size: int, seed: int,
               step: int) -> list[tuple[int, int]]:
    """``batch_size`` single frames ``(sequence, frame)`` for STI step ``step``."""
    total = int(sum(lengths))
    rng = step_rng(seed, 1, step)
    flat = rng.choice(total, size=batch_size, replace=total < batch_size)
    starts = np.cumsum([0, *lengths])
    out = []
    for k in flat:
        s = int(np.searchsorted(starts, k, side="right") - 1)
        out.append((s, int(k - starts[s])))
    return out
