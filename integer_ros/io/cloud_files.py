"""Read point clouds from files: KITTI ``.bin``, ``.npy``, ``.pcd`` and ``.ply``."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from integer_ros.errors import CloudFormatError
from integer_ros.io.cloud import Cloud

EXTENSIONS = (".bin", ".npy", ".pcd", ".ply")
_KITTI_RECORD = 16  # float32 x, y, z, reflectance


def read_bin(path: str | Path) -> Cloud:
    """A KITTI Velodyne scan: float32 ``x y z reflectance`` records, nothing else."""
    path = Path(path)
    size = _existing_size(path)
    if size % _KITTI_RECORD:
        raise CloudFormatError(f"{path}: {size} bytes is not a multiple of 16; a KITTI .bin "
                               "holds float32 x, y, z, reflectance per point")
    raw = np.fromfile(path, dtype="<f4").reshape(-1, 4)  # (N, 4)
    return Cloud(raw[:, :3], intensity=raw[:, 3])


def read_npy(path: str | Path) -> Cloud:
    """An ``(N, 3)`` (xyz) or ``(N, 4)`` (xyz + intensity) numeric array."""
    path = Path(path)
    _existing_size(path)
    try:
        arr = np.load(path, allow_pickle=False)
    except (ValueError, OSError) as err:
        raise CloudFormatError(f"{path}: not a readable .npy array: {err}") from err
    if arr.ndim != 2 or arr.shape[1] not in (3, 4) or not np.issubdtype(arr.dtype, np.number):
        raise CloudFormatError(f"{path}: expected a numeric (N, 3) or (N, 4) array, got "
                               f"{arr.dtype} {arr.shape}")
    return Cloud(arr[:, :3], intensity=arr[:, 3] if arr.shape[1] == 4 else None)


def read_open3d(path: str | Path) -> Cloud:
    """A ``.pcd`` or ``.ply`` file through Open3D (intensity kept when present)."""
    path = Path(path)
    _existing_size(path)
    import open3d as o3d  # heavy: only when such a file is read

    with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
        pcd = o3d.t.io.read_point_cloud(str(path))
    if "positions" not in pcd.point:
        raise CloudFormatError(f"{path}: Open3D could not read any points from it "
                               "(corrupt, empty or not a point cloud)")
    points = pcd.point.positions.numpy().reshape(-1, 3)
    intensity = pcd.point.intensity.numpy().reshape(-1) if "intensity" in pcd.point else None
    return Cloud(points, intensity=intensity)


_READERS = {".bin": read_bin, ".npy": read_npy, ".pcd": read_open3d, ".ply": read_open3d}


def read_cloud(path: str | Path) -> Cloud:
    """Read a cloud, choosing the reader by extension (see :data:`EXTENSIONS`).

    Raises:
        CloudFormatError: missing file, unknown extension, or contents of the wrong shape.
    """
    path = Path(path)
    reader = _READERS.get(path.suffix.lower())
    if reader is None:
        raise CloudFormatError(f"{path}: unknown point cloud extension '{path.suffix}'; "
                               f"use one of {', '.join(EXTENSIONS)}")
    return reader(path)


def _existing_size(path: Path) -> int:
    if not path.is_file():
        raise CloudFormatError(f"{path}: no such point cloud file")
    return path.stat().st_size
