"""Procedural outdoor scene around a trajectory, as one Open3D ray-casting scene.

:func:`build_scene` lays out road, terrain and objects along the drive (seeded: the same
config and trajectory give the same triangles), and wraps them in
``open3d.t.geometry.RaycastingScene``.  Scenes are cached in memory per (config,
trajectory), so simulating, benchmarking and testing one sequence builds it once.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass

import numpy as np

from integer_ros.config import to_dict
from integer_ros.errors import SimulationError
from integer_ros.sim.centerline import Centerline, RoadNetwork, centerline_from_path, side_streets
from integer_ros.sim.config import SimConfig
from integer_ros.sim.ground import GroundModel, add_road, add_terrain, make_ground_model
from integer_ros.sim.layout import Layout
from integer_ros.sim.meshes import MeshBuilder, MeshData
from integer_ros.sim.trajectory import Trajectory

_CACHE: dict[str, "Scene"] = {}
_CACHE_SIZE = 2  # a scene of a 200-frame drive is ~30 MB; keep the last two


@dataclass
class RayHits:
    """First hits of a batch of rays (``K`` rays).

    Attributes:
        t: ``(K,) float32`` distance along the (unit) ray, ``inf`` when nothing was hit.
        prim: ``(K,) int64`` triangle index (undefined where ``t`` is inf).
        normal: ``(K, 3) float32`` unit triangle normal (either orientation).
    """

    t: np.ndarray
    prim: np.ndarray
    normal: np.ndarray


class Scene:
    """A triangle soup with per-triangle material and a ray caster over it."""

    def __init__(self, mesh: MeshData, ground: GroundModel | None = None) -> None:
        import open3d as o3d

        self.mesh = mesh
        self.ground = ground
        self._caster = o3d.t.geometry.RaycastingScene()
        if mesh.num_triangles:
            self._caster.add_triangles(mesh.to_open3d())

    @property
    def num_triangles(self) -> int:
        return self.mesh.num_triangles

    def cast(self, origins: np.ndarray, dirs: np.ndarray) -> RayHits:
        """Cast ``(K, 3)`` rays (origins may be one ``(3,)`` point) and return first hits."""
        import open3d as o3d

        rays = np.empty((len(dirs), 6), np.float32)
        rays[:, :3] = origins
        rays[:, 3:] = dirs
        if not self.num_triangles:
            return RayHits(np.full(len(dirs), np.inf, np.float32), np.zeros(len(dirs),
                           np.int64), np.zeros((len(dirs), 3), np.float32))
        ans = self._caster.cast_rays(o3d.core.Tensor(rays))
        t = ans["t_hit"].numpy()
        prim = ans["primitive_ids"].numpy().astype(np.int64)
        prim[~np.isfinite(t)] = 0  # INVALID_ID would overflow the material lookup
        return RayHits(t, prim, ans["primitive_normals"].numpy())


def build_mesh(cfg: SimConfig, line: Centerline) -> tuple[MeshData, GroundModel]:
    """All static geometry of a scene (road, terrain, buildings, vegetation, cars)."""
    sc = cfg.scene
    rng = np.random.default_rng([cfg.scene_seed, 1])
    road_half = rng.uniform(sc.road_width_min, sc.road_width_max) / 2.0
    branches = side_streets(line, rng, sc.side_street_spacing, sc.corridor + 10.0)
    network = RoadNetwork([line, *branches])
    ground = make_ground_model(line, network, rng, road_half, sc.sidewalk_width,
                               sc.curb_height, sc.terrain_relief)
    builder = MeshBuilder()
    add_road(builder, ground)
    add_terrain(builder, ground, sc.corridor, rng)
    layout = Layout(sc, ground, builder, rng)
    for street in network.lines:
        for side in (1, -1):
            layout.street(side, street)
    return builder.build(), ground


def build_scene(cfg: SimConfig, trajectory: Trajectory, use_cache: bool = True) -> Scene:
    """The static scene along ``trajectory`` (cached per config and trajectory).

    Raises:
        SimulationError: the trajectory is too short to lay out a road.
    """
    key = _cache_key(cfg, trajectory)
    if use_cache and key in _CACHE:
        return _CACHE[key]
    line = centerline_from_path(trajectory.path, cfg.sensor.mount_height)
    mesh, ground = build_mesh(cfg, line)
    if mesh.num_triangles == 0:  # pragma: no cover - the road alone has triangles
        raise SimulationError("scene has no geometry")
    scene = Scene(mesh, ground)
    if use_cache:
        while len(_CACHE) >= _CACHE_SIZE:
            _CACHE.pop(next(iter(_CACHE)))
        _CACHE[key] = scene
    return scene


def _cache_key(cfg: SimConfig, trajectory: Trajectory) -> str:
    """Everything the static geometry depends on: scene config, seed, mount, path."""
    h = hashlib.sha1()
    h.update(json.dumps([to_dict(cfg.scene), cfg.scene_seed, cfg.sensor.mount_height],
                        sort_keys=True).encode())
    h.update(np.ascontiguousarray(trajectory.path, np.float64).tobytes())
    return h.hexdigest()
