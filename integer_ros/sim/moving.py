"""Moving cars and pedestrians, as a small separate scene per scan.

Actors move along the road at their own speed and are kept near the ego vehicle: an
actor that falls more than ``radius`` metres behind or ahead (in arc length) re-enters
at the other end.  Their position is a closed-form function of time, so any scan can be
simulated on its own and results do not depend on the order frames are produced in.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from integer_ros.sim.centerline import Centerline
from integer_ros.sim.config import SceneConfig
from integer_ros.sim.meshes import MeshBuilder
from integer_ros.sim.objects import CAR_SIZES, car
from integer_ros.sim.scene import Scene


@dataclass
class Actors:
    """``K`` actors: arc-length offset at t=0, lateral offset, world speed along s, kind."""

    offset: np.ndarray  # (K,) m, relative to the ego's arc length at t=0
    lateral: np.ndarray  # (K,) m, left of the centre line
    speed: np.ndarray  # (K,) m/s along +s (negative: towards decreasing s)
    size: np.ndarray  # (K, 3) length, width, height
    is_car: np.ndarray  # (K,) bool
    radius: float = 70.0
    curb: float = 0.15  # sidewalk height, where pedestrians walk


def make_actors(cfg: SceneConfig, road_half: float, rng: np.random.Generator) -> Actors:
    """Oncoming cars on the left lane, pedestrians on both sidewalks."""
    nc, npd = cfg.moving_cars, cfg.pedestrians
    radius = 70.0
    lane = max(road_half / 2, 2.1)  # clear of the ego car, which drives on the centre line
    walk = road_half + cfg.sidewalk_width * 0.4
    sizes = CAR_SIZES[rng.integers(len(CAR_SIZES), size=nc)] if nc else np.zeros((0, 3))
    ped = np.c_[rng.uniform(0.4, 0.6, npd), rng.uniform(0.35, 0.5, npd),
                rng.uniform(1.55, 1.9, npd)]
    return Actors(
        offset=rng.uniform(-radius, radius, nc + npd),
        lateral=np.r_[np.full(nc, lane), rng.choice([-1.0, 1.0], npd) * walk],
        speed=np.r_[-rng.uniform(6.0, 13.0, nc), rng.choice([-1, 1], npd)
                    * rng.uniform(0.8, 1.6, npd)],
        size=np.concatenate([sizes, ped]) if nc + npd else np.zeros((0, 3)),
        is_car=np.r_[np.ones(nc, bool), np.zeros(npd, bool)], radius=radius,
        curb=cfg.curb_height)


def actor_scene(actors: Actors, line: Centerline, s_ego: float, s_ego0: float,
                t: float) -> Scene | None:
    """Meshes of all actors at time ``t`` (None when there are none).

    Args:
        actors: from :func:`make_actors`.
        line: the road centre line.
        s_ego: ego arc length now; ``s_ego0``: at t=0.
        t: seconds since the first scan.
    """
    if len(actors.offset) == 0:
        return None
    r = actors.radius
    rel = actors.offset + actors.speed * t - (s_ego - s_ego0)
    rel = np.mod(rel + r, 2 * r) - r  # re-enter at the far end
    s = s_ego + rel
    inside = (s >= 0) & (s <= line.length)
    b = MeshBuilder()
    for k in np.nonzero(inside)[0]:
        i = int(line.index_at(s[k]))
        xy = line.points[i, :2] + line.normal[i] * actors.lateral[k]
        yaw = float(line.heading(np.array([i]))[0]) + (np.pi if actors.speed[k] < 0 else 0.0)
        if actors.is_car[k]:
            car(b, xy, yaw, float(line.points[i, 2]), actors.size[k])
        else:
            z = float(line.points[i, 2]) + actors.curb  # on the sidewalk
            L, W, H = actors.size[k]
            swing = 0.15 * np.sin(3.0 * t + k)  # legs apart while walking
            b.box(np.r_[xy, z], (L * (0.5 + abs(swing)), W, H * 0.5), yaw, "person")
            b.box(np.r_[xy, z + H * 0.5], (L * 0.6, W, H * 0.35), yaw, "person")
            b.box(np.r_[xy, z + H * 0.85], (0.2, 0.2, H * 0.15), yaw, "person")
    mesh = b.build()
    return Scene(mesh) if mesh.num_triangles else None
