"""Spinning-LiDAR models: beam tables of the presets and the ray pattern of one scan.

A scan is ``len(elevations) x azimuth_steps`` rays from the sensor origin, ring-major
(top beam first, as in KITTI ``.bin`` files) and, within a ring, counter-clockwise from
+x (forward), again as KITTI.  Frames: x forward, y left, z up.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from integer_ros.errors import SimulationError
from integer_ros.sim.config import SensorConfig


def hdl64_elevations() -> np.ndarray:
    """KITTI's Velodyne HDL-64E: two blocks of 32 lasers with different spacing.

    Upper block +2.0 .. -8.33 deg at ~1/3 deg, lower block -8.83 .. -24.33 deg at 1/2 deg
    (nominal values; KITTI's calibrated lasers deviate by a few tenths of a degree).
    """
    upper = np.linspace(2.0, -8.33, 32)
    lower = np.linspace(-8.83, -24.33, 32)
    return np.concatenate([upper, lower])


# name: (elevations in degrees, azimuth steps per revolution at 10 Hz, max range in m)
_PRESETS = {
    "hdl64": (hdl64_elevations, 2083, 120.0),
    "hdl32": (lambda: np.linspace(10.67, -30.67, 32), 1080, 100.0),
    "vlp16": (lambda: np.linspace(15.0, -15.0, 16), 1800, 100.0),
    # a 128-beam spinning sensor (Ouster OS1-128 layout: uniform +-22.5 deg, 1024 x 10 Hz)
    "os128": (lambda: np.linspace(22.5, -22.5, 128), 1024, 120.0),
    # a wide vertical field of view, short range (Ouster OS0-128 layout: uniform +-45 deg)
    "wide90": (lambda: np.linspace(45.0, -45.0, 128), 1024, 40.0),
}


@dataclass(frozen=True)
class SensorModel:
    """A resolved sensor: beam table, azimuth sampling and the noise model numbers."""

    elevations_deg: np.ndarray  # (B,) descending: ring 0 is the top beam
    azimuth_steps: int
    max_range: float
    min_range: float
    range_noise: float
    dropout: float
    detection_range: float
    intensity_noise: float
    azimuth_jitter_deg: float
    intensity_fade_range: float
    ego_box: tuple[float, ...]

    @property
    def num_beams(self) -> int:
        return int(self.elevations_deg.shape[0])

    @property
    def num_rays(self) -> int:
        return self.num_beams * self.azimuth_steps


def resolve_sensor(cfg: SensorConfig) -> SensorModel:
    """Turn a preset name plus overrides into a :class:`SensorModel`."""
    if cfg.preset == "custom":
        elev = np.asarray(cfg.elevations_deg, dtype=np.float64)
        steps, max_range = cfg.azimuth_steps, cfg.max_range
    elif cfg.preset in _PRESETS:
        make, steps, max_range = _PRESETS[cfg.preset]
        elev = np.asarray(cfg.elevations_deg, dtype=np.float64) if cfg.elevations_deg \
            else make()
        steps = cfg.azimuth_steps or steps
        max_range = cfg.max_range or max_range
    else:  # pragma: no cover - SensorConfig validates the name
        raise SimulationError(f"unknown sensor preset '{cfg.preset}'")
    if max_range <= cfg.min_range:
        raise SimulationError(f"sensor max_range {max_range} must exceed min_range "
                              f"{cfg.min_range}")
    return SensorModel(
        elevations_deg=np.sort(elev)[::-1].copy(), azimuth_steps=int(steps),
        max_range=float(max_range), min_range=cfg.min_range, range_noise=cfg.range_noise,
        dropout=cfg.dropout, detection_range=cfg.detection_range,
        intensity_noise=cfg.intensity_noise, azimuth_jitter_deg=cfg.azimuth_jitter_deg,
        intensity_fade_range=cfg.intensity_fade_range, ego_box=tuple(cfg.ego_box))


def ray_directions(sensor: SensorModel, azimuth_offset_deg: float = 0.0) -> np.ndarray:
    """Unit ray directions of one scan in the sensor frame.

    Args:
        sensor: the resolved sensor.
        azimuth_offset_deg: rotation of the whole pattern about z (scan start jitter).

    Returns:
        ``(B * A, 3) float32``, ring-major: row ``b * A + a`` is beam ``b``, step ``a``.
    """
    elev = np.radians(sensor.elevations_deg)[:, None]  # (B, 1)
    az = np.radians(azimuth_offset_deg
                    + np.arange(sensor.azimuth_steps) * 360.0 / sensor.azimuth_steps)[None]
    dirs = np.stack([np.cos(elev) * np.cos(az), np.cos(elev) * np.sin(az),
                     np.broadcast_to(np.sin(elev), (elev.shape[0], az.shape[1]))], axis=-1)
    return dirs.reshape(-1, 3).astype(np.float32)  # (B*A, 3)


def ring_index(sensor: SensorModel) -> np.ndarray:
    """``(B * A,) int`` ring of every ray of :func:`ray_directions`."""
    return np.repeat(np.arange(sensor.num_beams), sensor.azimuth_steps)


def ego_blocked(sensor: SensorModel, dirs: np.ndarray) -> np.ndarray:
    """``(K,) bool``: rays (sensor frame) that hit the ego vehicle's box first.

    Slab test of each ray from the origin against ``sensor.ego_box``; the sensor sits
    above the box, so any intersection at positive distance blocks the ray.
    """
    if not sensor.ego_box:
        return np.zeros(len(dirs), bool)
    lo = np.array(sensor.ego_box[0::2])  # xmin, ymin, zmin
    hi = np.array(sensor.ego_box[1::2])
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / dirs.astype(np.float64)
        t1, t2 = lo * inv, hi * inv  # (K, 3)
    t_near = np.nanmax(np.minimum(t1, t2), axis=1)
    t_far = np.nanmin(np.maximum(t1, t2), axis=1)
    return (t_far >= np.maximum(t_near, 0.0)) & (t_far > 0)
