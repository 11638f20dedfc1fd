"""One LiDAR scan: cast the ray pattern, then apply the return model.

Return model, per ray:

1. first hit in the static scene, or in the moving actors if closer;
2. porous surfaces (glass, foliage, fences) let a pulse through with their porosity:
   the ray is cast once more from just behind the surface;
3. detection: the echo strength ``reflectivity * cos(incidence) / range^2`` against the
   sensor's ``detection_range`` gives a soft detection probability, so dark surfaces at
   grazing angles fade out with range like a real Velodyne; plus random dropout;
4. gaussian range noise (sensor + material: foliage is ragged), min/max range;
5. intensity from reflectivity and incidence angle, clipped to [0, 1].
"""

from __future__ import annotations

import numpy as np

from integer_ros.sim.meshes import EXTRA_NOISE, POROSITY
from integer_ros.sim.scene import RayHits, Scene
from integer_ros.sim.sensors import SensorModel, ego_blocked, ray_directions, ring_index

_WHITE = 0.9  # reflectivity of the target that ``detection_range`` refers to


_PATTERN: dict[tuple, tuple[np.ndarray, np.ndarray]] = {}


def _pattern(sensor: SensorModel, offset: float) -> tuple[np.ndarray, np.ndarray]:
    """Ray directions and ego mask, cached: they only change with the sensor."""
    key = (sensor.elevations_deg.tobytes(), sensor.azimuth_steps, sensor.ego_box, offset)
    if key not in _PATTERN:
        if len(_PATTERN) > 8:
            _PATTERN.clear()
        dirs = ray_directions(sensor, offset)
        _PATTERN[key] = (dirs, ego_blocked(sensor, dirs))
    return _PATTERN[key]


def _first_hits(scene: Scene, actors: Scene | None, origin: np.ndarray, dirs: np.ndarray):
    """Closest hit over the static and actor scenes: (t, mat, refl, normal)."""
    hs = scene.cast(origin, dirs)
    t, mat = hs.t, scene.mesh.materials[hs.prim]
    refl, normal = scene.mesh.reflectivity[hs.prim], hs.normal
    if actors is not None:
        ha: RayHits = actors.cast(origin, dirs)
        closer = ha.t < t
        t = np.where(closer, ha.t, t)
        mat = np.where(closer, actors.mesh.materials[ha.prim], mat)
        refl = np.where(closer, actors.mesh.reflectivity[ha.prim], refl)
        normal = np.where(closer[:, None], ha.normal, normal)
    return t, mat, refl, normal


def simulate_scan(scene: Scene, sensor: SensorModel, T_world_sensor: np.ndarray,
                  rng: np.random.Generator, actors: Scene | None = None,
                  return_ring: bool = False):
    """Simulate one scan.

    Args:
        scene: static scene (world frame).
        sensor: the resolved sensor model.
        T_world_sensor: ``(4, 4)`` pose of the sensor.
        rng: noise source (seed it per frame for reproducible scans).
        actors: optional moving objects at this scan's time.
        return_ring: also return the ring of each point.

    Returns:
        ``(N, 4) float32`` x, y, z (sensor frame), reflectance in [0, 1]; ring-major.
        With ``return_ring``, a tuple ``(points, ring (N,) int16)``.
    """
    offset = rng.uniform(-1, 1) * sensor.azimuth_jitter_deg if sensor.azimuth_jitter_deg \
        else 0.0
    dirs_s, blocked = _pattern(sensor, offset)  # (K, 3) sensor frame, (K,) ego-occluded
    R = T_world_sensor[:3, :3].astype(np.float32)
    origin = T_world_sensor[:3, 3].astype(np.float32)
    dirs_w = dirs_s @ R.T  # (K, 3) world frame
    t, mat, refl, normal = _first_hits(scene, actors, origin, dirs_w)

    # Porous surfaces: some pulses go on and hit what is behind (one pass-through only).
    u = rng.random((len(t), 4), dtype=np.float32)  # (K, 4) one stream, fixed use per column
    through = np.isfinite(t) & (u[:, 0] < POROSITY[mat])
    if through.any():
        idx = np.nonzero(through)[0]
        start = origin + dirs_w[idx] * (t[idx, None] + 0.05)
        t2, mat2, refl2, n2 = _first_hits(scene, actors, start, dirs_w[idx])
        t[idx], mat[idx], refl[idx], normal[idx] = t2 + t[idx] + 0.05, mat2, refl2, n2

    cos_inc = np.abs(np.einsum("kd,kd->k", normal, dirs_w)).astype(np.float32)  # (K,)
    # cos^(1/3): rough surfaces (asphalt, grass) scatter far better than Lambert at
    # grazing angles; with plain cos KITTI's ground rings would end at ~25 m, not ~50 m.
    shade = np.cbrt(cos_inc)
    rng_t = np.maximum(np.where(np.isfinite(t), t, np.float32(1e9)), 0.1)
    snr = (refl / _WHITE) * shade * (sensor.detection_range / rng_t) ** 2
    p_detect = snr ** 2 / (1.0 + snr ** 2)  # soft threshold at snr = 1
    keep = (np.isfinite(t) & ~blocked & (u[:, 1] < p_detect * (1.0 - sensor.dropout))
            & (t >= sensor.min_range) & (t <= sensor.max_range))

    sigma = np.sqrt(sensor.range_noise ** 2 + EXTRA_NOISE[mat] ** 2)
    noise = rng.standard_normal(len(t), dtype=np.float32) * sigma
    r = (t + noise)[keep]
    points = dirs_s[keep] * r[:, None]  # (N, 3) sensor frame
    # KITTI reflectance barely depends on incidence (ground ~0.29, walls ~0.35), falls
    # with range (~0.35 at 20 m, ~0.2 at 50 m) and weak echoes are reported as 0 (~30% at
    # 30-40 m, ~85% at 60-70 m, a few percent anywhere).
    r_keep = rng_t[keep]
    intensity = refl[keep] * (0.75 + 0.25 * cos_inc[keep]) / (1.0 + (r_keep / 55.0) ** 2) \
        + (u[keep, 2] - 0.5) * (2.0 * np.sqrt(3.0) * sensor.intensity_noise)
    echo = (refl[keep] / 0.3) * (sensor.intensity_fade_range / r_keep) ** 2
    weak = u[keep, 3] < 0.05 + 0.95 / (1.0 + echo ** 2)
    intensity = np.where(weak, 0.0, intensity)
    out = np.empty((len(r), 4), np.float32)
    out[:, :3] = points
    out[:, 3] = np.clip(intensity, 0.0, 1.0)
    if return_ring:
        return out, ring_index(sensor)[keep].astype(np.int16)
    return out
