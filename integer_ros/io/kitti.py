"""KITTI odometry layout: scans, calibration, poses and timestamps.

A sequence folder holds ``velodyne/NNNNNN.bin``, ``calib.txt`` (with ``Tr``, the
velodyne -> cam0 transform ``T_cam_velo``), ``times.txt`` (seconds, one per scan) and
optionally ``poses.txt`` (``T_world_cam`` of every scan, 12 numbers per line).  LiDAR
poses are ``T_world_velo = inv(Tr) @ T_world_cam @ Tr``: the world is the velodyne
frame of the first scan when the first camera pose is the identity.
"""

from __future__ import annotations

import os
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from integer_ros.errors import DatasetError
from integer_ros.io.cloud import Cloud
from integer_ros.io.cloud_files import read_bin

TR_KEYS = ("Tr", "Tr_velo_to_cam", "Tr_velo_cam")  # odometry, raw and tracking spellings
_ORTHO_TOL = 1e-4  # KITTI stores 12 digits; a real rotation is orthonormal far below this


def read_scan(path: str | Path) -> Cloud:
    """One Velodyne scan (``points`` and ``intensity`` = reflectance) in frame velodyne."""
    cloud = read_bin(path)
    cloud.frame_id = "velodyne"
    return cloud


# --------------------------------------------------------------------------- text files

def _read_lines(path: Path, what: str) -> list[str]:
    try:
        return path.read_text().splitlines()
    except OSError as err:
        raise DatasetError(f"cannot read {what} {path}: {err}") from err


def read_calib(path: str | Path) -> dict[str, np.ndarray]:
    """``KEY: numbers`` lines as float64 arrays; lines with non-numeric values are skipped."""
    path = Path(path)
    out: dict[str, np.ndarray] = {}
    for line in _read_lines(path, "calibration"):
        key, sep, values = line.partition(":")
        if not sep:
            continue
        try:
            out[key.strip()] = np.array([float(v) for v in values.split()], dtype=np.float64)
        except ValueError:
            continue  # e.g. "calib_time: 15-Mar-2012" in raw KITTI files
    return out


def velo_to_cam(calib: dict[str, np.ndarray]) -> np.ndarray:
    """``Tr`` as a 4x4 ``T_cam_velo``; refuses a missing or non-rigid ``Tr``."""
    key = next((k for k in TR_KEYS if k in calib), None)
    if key is None:
        raise DatasetError(f"calibration has no Tr line (velodyne -> cam0, 12 numbers); "
                           f"keys found: {', '.join(calib) or 'none'}")
    values = np.asarray(calib[key], dtype=np.float64)
    if values.size != 12:
        raise DatasetError(f"calibration {key} has {values.size} numbers, expected 12 (3x4)")
    Tr = np.eye(4)
    Tr[:3, :] = values.reshape(3, 4)
    if not np.allclose(Tr[:3, :3] @ Tr[:3, :3].T, np.eye(3), atol=_ORTHO_TOL):
        raise DatasetError(f"calibration {key}: the 3x3 part is not a rotation")
    return Tr


def read_poses(path: str | Path) -> np.ndarray:
    """``(N, 4, 4) float64`` poses, one 3x4 row-major matrix (12 numbers) per line."""
    path = Path(path)
    rows = []
    for num, line in enumerate(_read_lines(path, "poses"), start=1):
        if not line.strip():
            continue
        try:
            values = [float(v) for v in line.split()]
        except ValueError as err:
            raise DatasetError(f"{path}:{num}: not a number: {err}") from err
        if len(values) != 12:
            raise DatasetError(f"{path}:{num}: {len(values)} numbers, expected 12 (3x4 pose)")
        rows.append(values)
    poses = np.tile(np.eye(4), (len(rows), 1, 1))  # (N, 4, 4)
    if rows:
        poses[:, :3, :] = np.asarray(rows).reshape(-1, 3, 4)
    return poses


def write_poses(path: str | Path, poses: np.ndarray) -> None:
    """Write ``(N, 4, 4)`` poses in KITTI format, exactly (17 significant digits)."""
    poses = np.asarray(poses, dtype=np.float64)
    if poses.ndim != 3 or poses.shape[1:] != (4, 4):
        raise DatasetError(f"write_poses: expected (N, 4, 4) poses, got {poses.shape}")
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    np.savetxt(tmp, poses[:, :3, :].reshape(-1, 12), fmt="%.16e")
    os.replace(tmp, path)


def read_times(path: str | Path) -> np.ndarray:
    """``(N,) float64`` timestamps in seconds, one per line."""
    path = Path(path)
    out = []
    for num, line in enumerate(_read_lines(path, "times"), start=1):
        if not line.strip():
            continue
        try:
            out.append(float(line.split()[0]))
        except ValueError as err:
            raise DatasetError(f"{path}:{num}: not a time in seconds: {line!r}") from err
    return np.asarray(out, dtype=np.float64)


# --------------------------------------------------------------------------- frames

def cam_to_velo_poses(T_world_cam: np.ndarray, Tr: np.ndarray) -> np.ndarray:
    """``(N, 4, 4)`` camera poses -> LiDAR poses: ``inv(Tr) @ T_cam @ Tr``."""
    return np.linalg.inv(Tr) @ np.asarray(T_world_cam, dtype=np.float64) @ Tr


def velo_to_cam_poses(T_world_velo: np.ndarray, Tr: np.ndarray) -> np.ndarray:
    """Inverse of :func:`cam_to_velo_poses`: ``Tr @ T_velo @ inv(Tr)``."""
    return Tr @ np.asarray(T_world_velo, dtype=np.float64) @ np.linalg.inv(Tr)


# --------------------------------------------------------------------------- sequence

@dataclass
class KittiSequence:
    """A consistent KITTI odometry sequence (see :func:`open_sequence`).

    Attributes:
        root: the sequence folder.
        scan_paths: ``velodyne/*.bin`` in frame order.
        times: ``(N,) float64`` seconds from times.txt.
        calib: every numeric line of calib.txt.
        Tr: ``(4, 4)`` ``T_cam_velo``.
        poses: ``(N, 4, 4)`` ``T_world_velo`` (LiDAR frame), or None without poses.
    """

    root: Path
    scan_paths: list[Path]
    times: np.ndarray
    calib: dict[str, np.ndarray]
    Tr: np.ndarray
    poses: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.scan_paths)

    def read(self, index: int) -> Cloud:
        """Scan ``index`` with ``stamp_ns`` from times.txt (relative to the sequence)."""
        cloud = read_scan(self.scan_paths[index])
        cloud.stamp_ns = int(round(self.times[index] * 1e9))
        return cloud


def list_scans(velodyne: str | Path) -> list[Path]:
    """``velodyne/*.bin`` sorted by number; refuses non-numeric names, gaps and odd sizes."""
    velodyne = Path(velodyne)
    if not velodyne.is_dir():
        raise DatasetError(f"{velodyne.parent}: no velodyne/ folder of NNNNNN.bin scans")
    paths = list(velodyne.glob("*.bin"))
    if not paths:
        raise DatasetError(f"{velodyne}: no .bin scans")
    bad = sorted(p.name for p in paths if not p.stem.isdigit())
    if bad:
        raise DatasetError(f"{velodyne}: scan names must be frame numbers, got {bad[:3]}")
    paths.sort(key=lambda p: int(p.stem))
    numbers = [int(p.stem) for p in paths]
    if len(set(numbers)) != len(numbers):
        dup = sorted(n for n, k in Counter(numbers).items() if k > 1)
        raise DatasetError(f"{velodyne}: several files for frame(s) {dup[:5]}")
    if numbers != list(range(len(numbers))):
        missing = sorted(set(range(numbers[-1] + 1)) - set(numbers))
        raise DatasetError(f"{velodyne}: scans must be numbered 0..{len(numbers) - 1} without "
                           f"gaps; missing {', '.join(f'{m:06d}' for m in missing[:5])}"
                           f"{' ...' if len(missing) > 5 else ''}")
    for p in paths:
        size = p.stat().st_size
        if size == 0 or size % 16:
            raise DatasetError(f"{p}: {size} bytes is not a whole number of 16-byte points")
    return paths




def open_sequence(seq_dir: str | Path, poses_path: str | Path | None = None) -> KittiSequence:
    """Open and check a sequence folder.

    Args:
        seq_dir: folder with ``velodyne/``, ``calib.txt``, ``times.txt``.
        poses_path: camera poses; default ``seq_dir/poses.txt`` when it exists (the
            official layout keeps them in ``dataset/poses/NN.txt``: pass that here).

    Raises:
        DatasetError: anything missing or of inconsistent length.
    """
    root = Path(seq_dir)
    if not root.is_dir():
        raise DatasetError(f"{root}: not a KITTI sequence folder (does not exist)")
    scans = list_scans(root / "velodyne")
    for name in ("calib.txt", "times.txt"):
        if not (root / name).is_file():
            hint = " (for a 10 Hz sensor write i*0.1 for scan i)" if name == "times.txt" else ""
            raise DatasetError(f"{root}: missing {name}{hint}")
    calib = read_calib(root / "calib.txt")
    try:
        Tr = velo_to_cam(calib)
    except DatasetError as err:
        raise DatasetError(f"{root / 'calib.txt'}: {err}") from err
    times = read_times(root / "times.txt")
    if len(times) != len(scans):
        raise DatasetError(f"{root}: times.txt has {len(times)} lines for {len(scans)} scans")
    if len(times) > 1 and not np.all(np.diff(times) > 0):
        first = int(np.argmin(np.diff(times) > 0)) + 2
        raise DatasetError(f"{root / 'times.txt'}:{first}: times must strictly increase")
    if poses_path is None and (root / "poses.txt").is_file():
        poses_path = root / "poses.txt"
    poses = None
    if poses_path is not None:
        T_cam = read_poses(poses_path)
        if len(T_cam) != len(scans):
            raise DatasetError(f"{poses_path}: {len(T_cam)} poses for {len(scans)} scans")
        poses = cam_to_velo_poses(T_cam, Tr)
    return KittiSequence(root=root, scan_paths=scans, times=times, calib=calib, Tr=Tr,
                         poses=poses)
