"""Settings for a new sensor, derived from a bag of it: what a user would otherwise have
to guess (voxel size, range crop, the pair schedule in seconds).

Rules (each a ``key=value`` override of the adapt node's config):

- ``data.voxel_size``: the shipped network's 0.3 m, unless the median scan then holds
  fewer than ``matching.num_samples`` (5000) occupied voxels: the largest of 0.25, 0.2,
  0.15, 0.1 m that gives that many. SC2-PCR's protocol samples 5000 points per cloud.
  Thresholds that are "2 x voxel" follow it (sc2pcr.d_thr, nms_radius, inlier_threshold,
  probe.agree_trans_m), and so do the FPFH radii of the probe's reference.
- ``data.min_range``: KITTI's 2 m (returns off the vehicle), or 0.9 x the 1st
  percentile of ranges when that is closer: a hand-held sensor sees close walls.
- ``data.max_range``: 1.25 x the 99th percentile, rounded up to 5 m.
- ``schedule.gap_min_s``: one scan period (median stamp step).
- ``schedule.gap_max_s``: 8 s, or a quarter of the bag when it is shorter than 32 s
  (the probe set must find its widest pair inside the buffer).
- ``schedule.start_s`` / ``grow_s``: one eighth of the range each: the top gap reaches
  ``gap_max_s`` after eight healthy intervals.
- ``adapt.max_scan_interval``: 2.5 periods (a dropped scan is not a new segment).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from integer_ros.train.adapt.buffer import NS

VOXELS = (0.3, 0.25, 0.2, 0.15, 0.1)
GAP_MAX_S = 8.0


@dataclass
class SensorSettings:
    scans: int
    period_s: float
    duration_s: float
    range_pct: dict[str, float]  # "p1", "p50", "p90", "p99" (m)
    voxels_per_scan: dict[float, float]  # median occupied voxels at each candidate size
    values: dict[str, float] = field(default_factory=dict)  # the derived overrides

    @property
    def rate_hz(self) -> float:
        return 1.0 / self.period_s if self.period_s > 0 else float("nan")

    def overrides(self) -> list[str]:
        return [f"{k}={v:g}" for k, v in self.values.items()]

    def describe(self) -> str:
        """The derivation, as printed at the start of an experiment."""
        r = self.range_pct
        vox = ", ".join(f"{v:g} m: {n:.0f}" for v, n in self.voxels_per_scan.items())
        lines = [f"sensor: {self.scans} scans over {self.duration_s:.1f} s, "
                 f"{self.rate_hz:.2f} Hz (scan period {self.period_s:.3f} s)",
                 f"ranges: 1 % under {r['p1']:.2f} m, median {r['p50']:.2f} m, 90 % under "
                 f"{r['p90']:.2f} m, 99 % under {r['p99']:.2f} m",
                 f"occupied voxels per scan (median): {vox}",
                 "derived settings (a --set of the same key wins):"]
        lines += [f"  {k}={v:g}" for k, v in self.values.items()]
        return "\n".join(lines)


def _round_up(x: float, step: float) -> float:
    return float(np.ceil(x / step) * step)


def derive_settings(stamps_ns: np.ndarray, scans: list[np.ndarray],
                    min_samples: int = 5000) -> SensorSettings:
    """Settings from a bag's stamps (all of them) and a sample of its scans (``(N, 3)``)."""
    from integer_ros.registration.preprocess import voxel_downsample

    stamps = np.sort(np.asarray(stamps_ns, dtype=np.int64))
    steps = np.diff(stamps) / NS
    period = float(np.median(steps[steps > 0])) if np.any(steps > 0) else 0.1
    duration = float((stamps[-1] - stamps[0]) / NS) if len(stamps) > 1 else 0.0
    ranges = np.concatenate([np.linalg.norm(s[np.isfinite(s).all(1)], axis=1) for s in scans])
    ranges = ranges[ranges > 0]
    pct = {f"p{q}": float(np.percentile(ranges, q)) for q in (1, 50, 90, 99)}
    min_range = round(min(2.0, 0.9 * pct["p1"]), 1)
    max_range = _round_up(1.25 * pct["p99"], 5.0)
    counts = {}
    for v in VOXELS:
        kept = [s[(np.linalg.norm(s, axis=1) >= min_range)
                  & (np.linalg.norm(s, axis=1) <= max_range)] for s in scans]
        counts[v] = float(np.median([len(voxel_downsample(k.astype(np.float32), v)[0])
                                     for k in kept]))
        if counts[v] >= min_samples:
            break
    voxel = next((v for v in VOXELS if counts.get(v, 0) >= min_samples), VOXELS[-1])
    gap_max = min(GAP_MAX_S, duration / 4) if duration > 0 else GAP_MAX_S
    gap_max = max(gap_max, period)
    step = (gap_max - period) / 8
    values = {
        "data.voxel_size": voxel, "data.min_range": min_range, "data.max_range": max_range,
        "sc2pcr.d_thr": 2 * voxel, "sc2pcr.nms_radius": 2 * voxel,
        "sc2pcr.inlier_threshold": 2 * voxel, "sc2pcr.refine_threshold": 4 * voxel,
        "adapt.store_voxel_size": voxel / 2, "adapt.max_scan_interval": 2.5 * period,
        "schedule.gap_min_s": round(period, 3), "schedule.gap_max_s": round(gap_max, 2),
        "schedule.start_s": round(period + step, 2), "schedule.grow_s": round(max(step, 0.01), 2),
        "probe.agree_trans_m": 2 * voxel, "probe.fpfh.voxel_size": voxel,
        "probe.fpfh.normal_radius": round(voxel * 10 / 3, 3),
        "probe.fpfh.feature_radius": round(voxel * 25 / 3, 3)}
    return SensorSettings(len(stamps), period, duration, pct, counts,
                          {k: float(round(v, 4)) for k, v in values.items()})


def bag_settings(bag, topic: str = "/points", sample: int = 12) -> SensorSettings:
    """:func:`derive_settings` of a bag: every stamp, ``sample`` scans spread over it."""
    from integer_ros.io.bag import iter_scans

    clouds = [(c.stamp_ns, c.points) for c in iter_scans(bag, topic=topic)]
    if not clouds:
        from integer_ros.errors import BagError

        raise BagError(f"{bag}: no scans on {topic}")
    pick = np.unique(np.linspace(0, len(clouds) - 1, min(sample, len(clouds))).round()
                     .astype(int))
    return derive_settings(np.array([s for s, _ in clouds]), [clouds[k][1] for k in pick])
