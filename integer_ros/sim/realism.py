"""How close are simulated scans to real KITTI ones?  Statistics, a table, a report.

:func:`scan_statistics` summarises one scan; :func:`compare` averages over two sets of
scans and returns table rows; :func:`realism_report` compares two KITTI folders
(:mod:`integer_ros.sim.realism_plot` writes it as JSON plus a PNG).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from integer_ros.errors import DatasetError

RANGE_BINS = np.arange(0.0, 90.0, 10.0)  # 0-80 m in 10 m bins
NN_RANGES = (10.0, 30.0, 50.0)
GROUND_Z = -1.4  # below this in the sensor frame: ground (sensor 1.73 m up)


def load_bin(path: str | Path) -> np.ndarray:
    """``(N, 4) float32`` KITTI scan."""
    data = np.fromfile(path, dtype="<f4")
    if data.size % 4:
        raise DatasetError(f"{path}: size is not a multiple of 4 floats")
    return data.reshape(-1, 4)


def estimate_rings(points: np.ndarray) -> np.ndarray:
    """Ring of every point of a KITTI-ordered scan.

    KITTI ``.bin`` files (and the simulator's) list the beams one after the other, each
    sweeping azimuth counter-clockwise, so a new ring starts wherever the azimuth jumps
    back by more than half a turn.  This is far more robust than binning elevations,
    which blur by a few tenths of a degree at short range.

    Returns:
        ``(N,) int`` ring index, 0 for the first (top) beam.
    """
    az = np.degrees(np.arctan2(points[:, 1], points[:, 0])) % 360.0
    new_ring = np.r_[False, np.diff(az) < -180.0]
    return np.cumsum(new_ring)


def _nn_spacing(xyz: np.ndarray, r: np.ndarray, centre: float) -> float:
    """Mean distance to the nearest other point, for points within ±2 m of ``centre``."""
    import open3d.core as o3c

    band = xyz[np.abs(r - centre) <= 2.0].astype(np.float32)
    if len(band) < 2:
        return float("nan")
    nns = o3c.nns.NearestNeighborSearch(o3c.Tensor(band))
    nns.knn_index()
    _idx, d2 = nns.knn_search(o3c.Tensor(band), 2)
    return float(np.sqrt(d2.numpy()[:, 1]).mean())


def scan_statistics(points: np.ndarray, ring: np.ndarray | None = None) -> dict:
    """Summary numbers of one scan.

    Args:
        points: ``(N, 3+)`` sensor-frame points (a 4th column is the reflectance).
        ring: ``(N,)`` ring per point; estimated from the point order when None.

    Returns:
        ``points``, ``range_hist`` (fractions per 10 m bin, 0-80 m), ``ground_fraction``
        (z < -1.4 m), ``ring_counts`` (points per ring), ``num_rings``, ``nn_spacing``
        (mean nearest-neighbour distance at 10/30/50 m), ``intensity_mean``,
        ``intensity_zero_fraction``, ``max_range`` (99.9th percentile).
    """
    xyz = np.asarray(points[:, :3], np.float64)
    r = np.linalg.norm(xyz, axis=1)
    n = max(len(xyz), 1)
    ring = estimate_rings(points) if ring is None else np.asarray(ring)
    counts = np.bincount(ring, minlength=int(ring.max()) + 1 if len(ring) else 0)
    stats = {
        "points": int(len(xyz)),
        "range_hist": (np.histogram(r, bins=RANGE_BINS)[0] / n).tolist(),
        "ground_fraction": float((xyz[:, 2] < GROUND_Z).sum() / n),
        "ring_counts": counts.tolist(),
        "num_rings": int((counts > 0).sum()),
        "nn_spacing": {f"{c:.0f}": _nn_spacing(xyz, r, c) for c in NN_RANGES},
        "max_range": float(np.percentile(r, 99.9)) if len(r) else 0.0,
    }
    if points.shape[1] > 3:
        inten = points[:, 3]
        stats["intensity_mean"] = float(inten.mean()) if len(inten) else 0.0
        stats["intensity_zero_fraction"] = float((inten <= 0.0).mean()) if len(inten) else 0.0
    return stats


def _scalars(stats: dict) -> dict[str, float]:
    """The comparable numbers of one scan, flat."""
    out = {"points per scan": stats["points"], "ground fraction": stats["ground_fraction"],
           "rings with points": stats["num_rings"], "range p99.9 (m)": stats["max_range"]}
    for k, f in enumerate(stats["range_hist"]):
        out[f"range {k * 10}-{k * 10 + 10} m"] = f
    for c, v in stats["nn_spacing"].items():
        out[f"NN spacing @{c} m (m)"] = v
    rc = np.asarray(stats["ring_counts"], np.float64)
    out["points per ring, median"] = float(np.median(rc)) if rc.size else 0.0
    for key in ("intensity_mean", "intensity_zero_fraction"):
        if key in stats:
            out[key.replace("_", " ")] = stats[key]
    return out


def compare(sim_scans: list[np.ndarray], real_scans: list[np.ndarray]) -> list[dict]:
    """Mean statistics of two scan sets, one row per metric.

    Returns:
        Rows ``{"metric", "sim", "real", "rel_diff"}`` with ``rel_diff = sim / real - 1``.
    """
    if not sim_scans or not real_scans:
        raise DatasetError("compare needs at least one simulated and one real scan")
    sim = [_scalars(scan_statistics(p)) for p in sim_scans]
    real = [_scalars(scan_statistics(p)) for p in real_scans]
    rows = []
    for key in real[0]:
        s = float(np.nanmean([d[key] for d in sim]))
        r = float(np.nanmean([d[key] for d in real]))
        rows.append({"metric": key, "sim": s, "real": r,
                     "rel_diff": s / r - 1.0 if r else float("nan")})
    return rows


def format_rows(rows: list[dict]) -> list[str]:
    """Aligned text lines of a :func:`compare` table, ready to print."""
    lines = [f"{'metric':<28} {'sim':>10} {'real':>10} {'sim/real-1':>11}"]
    for row in rows:
        lines.append(f"{row['metric']:<28} {row['sim']:>10.4g} {row['real']:>10.4g} "
                     f"{row['rel_diff']:>+11.1%}")
    return lines


def read_scans(folder: str | Path, max_scans: int) -> list[np.ndarray]:
    """Up to ``max_scans`` evenly spread scans of a KITTI folder (or its velodyne/)."""
    folder = Path(folder)
    velo = folder / "velodyne" if (folder / "velodyne").is_dir() else folder
    files = sorted(velo.glob("*.bin"))
    if not files:
        raise DatasetError(f"no .bin scans in {velo}")
    pick = np.unique(np.linspace(0, len(files) - 1, min(max_scans, len(files))).astype(int))
    return [load_bin(files[i]) for i in pick]


def realism_report(sim_dir: str | Path, real_dir: str | Path, max_scans: int = 10
                   ) -> tuple[dict, np.ndarray, np.ndarray]:
    """Compare two KITTI folders.

    Returns:
        The report (the rows of :func:`compare` under ``"rows"``, the example statistics),
        and the first scan of each folder: the examples the figure shows.
    """
    sim, real = read_scans(sim_dir, max_scans), read_scans(real_dir, max_scans)
    report = {"sim_dir": str(sim_dir), "real_dir": str(real_dir), "sim_scans": len(sim),
              "real_scans": len(real), "rows": compare(sim, real),
              "sim_example": scan_statistics(sim[0]), "real_example": scan_statistics(real[0])}
    return report, sim[0], real[0]
