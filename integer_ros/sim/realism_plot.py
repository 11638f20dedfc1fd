"""The realism report's files: JSON, and a figure of bird's-eye views of a simulated and a
real scan with histograms."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from integer_ros.sim.realism import RANGE_BINS, realism_report


def plot_report(sim: np.ndarray, real: np.ndarray, sim_stats: dict, real_stats: dict,
                out_png: str | Path, extent: float = 50.0) -> None:
    """Write a 2x3 figure: BEV sim | BEV real | range histogram / rings / intensity / z.

    Args:
        sim, real: ``(N, 4)`` scans (sensor frame).
        sim_stats, real_stats: their :func:`~.realism.scan_statistics`.
        out_png: output path (parent folders are created).
        extent: half-size of the bird's-eye views (m).
    """
    import matplotlib

    matplotlib.use("Agg")  # no display: files only
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(2, 3, figsize=(18, 11))
    for a, pts, name in ((ax[0, 0], sim, "simulated"), (ax[0, 1], real, "real KITTI")):
        keep = (np.abs(pts[:, 0]) < extent) & (np.abs(pts[:, 1]) < extent)
        p = pts[keep]
        a.scatter(p[:, 0], p[:, 1], c=np.clip(p[:, 2], -2.5, 4.0), s=0.05, cmap="viridis",
                  linewidths=0)
        a.set_aspect("equal")
        a.set_xlim(-extent, extent)
        a.set_ylim(-extent, extent)
        a.set_title(f"{name}: {len(pts)} points (colour: z)")
    centres = (RANGE_BINS[:-1] + RANGE_BINS[1:]) / 2
    ax[0, 2].bar(centres - 2, sim_stats["range_hist"], width=4, label="sim")
    ax[0, 2].bar(centres + 2, real_stats["range_hist"], width=4, label="real")
    ax[0, 2].set_title("range histogram (fraction of points)")
    ax[0, 2].set_xlabel("range (m)")
    ax[0, 2].legend()
    ax[1, 0].plot(sim_stats["ring_counts"], label="sim")
    ax[1, 0].plot(real_stats["ring_counts"], label="real")
    ax[1, 0].set_title("points per ring (0 = top beam)")
    ax[1, 0].legend()
    bins = np.linspace(0, 1, 41)
    ax[1, 1].hist(sim[:, 3], bins=bins, alpha=0.6, density=True, label="sim")
    ax[1, 1].hist(real[:, 3], bins=bins, alpha=0.6, density=True, label="real")
    ax[1, 1].set_title("reflectance")
    ax[1, 1].legend()
    zb = np.linspace(-3, 6, 46)
    ax[1, 2].hist(sim[:, 2], bins=zb, alpha=0.6, density=True, label="sim")
    ax[1, 2].hist(real[:, 2], bins=zb, alpha=0.6, density=True, label="real")
    ax[1, 2].set_title("height z in the sensor frame (m)")
    ax[1, 2].set_yscale("log")
    ax[1, 2].legend()
    fig.tight_layout()
    Path(out_png).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_png, dpi=90)
    plt.close(fig)


def write_realism_report(sim_dir: str | Path, real_dir: str | Path, out_png: str | Path,
                         out_json: str | Path, max_scans: int = 10) -> list[dict]:
    """Compare two KITTI folders; write the table as JSON and a figure as PNG.

    Returns:
        The rows of :func:`~.realism.compare` (also under ``"rows"`` in the JSON).
    """
    report, sim, real = realism_report(sim_dir, real_dir, max_scans)
    Path(out_json).parent.mkdir(parents=True, exist_ok=True)
    Path(out_json).write_text(json.dumps(report, indent=2))
    plot_report(sim, real, report["sim_example"], report["real_example"], out_png)
    return report["rows"]
