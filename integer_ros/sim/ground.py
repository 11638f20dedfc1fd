"""Ground: the road ribbon (carriageway, markings, curbs, sidewalks) and the terrain.

The road is a ribbon swept along the centre line with a fixed cross-section, so curbs are
true vertical steps.  Beyond the sidewalks a 1 m height field with gentle relief covers
the corridor.  Heights follow the driven path, so KITTI's hills and ramps are kept.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from integer_ros.sim.centerline import Centerline, RoadNetwork
from integer_ros.sim.meshes import MATERIAL_ID, MeshBuilder


@dataclass
class GroundModel:
    """Height of the ground anywhere in the corridor, for meshing and object placement."""

    line: Centerline  # the driven road
    network: RoadNetwork  # the driven road and its side streets
    road_half: float  # half carriageway width (m)
    sidewalk: float
    curb: float
    relief: float
    waves: np.ndarray  # (K, 4): kx, ky, phase, amplitude

    @property
    def road_edge(self) -> float:
        """Distance from the centre line to the outer edge of the sidewalk."""
        return self.road_half + self.sidewalk

    def height(self, xy: np.ndarray) -> np.ndarray:
        """``(K,)`` ground height at ``(K, 2)`` points (road level on the carriageway)."""
        dist, base = self.network.nearest(xy)
        return self._height(xy, dist, base)

    def _height(self, xy: np.ndarray, dist: np.ndarray, base: np.ndarray) -> np.ndarray:
        ramp = np.clip((dist - self.road_edge) / 6.0, 0.0, 1.0)  # relief fades in off-road
        phase = xy @ self.waves[:, :2].T + self.waves[:, 2]  # (K, W)
        relief = self.relief * (np.sin(phase) * self.waves[:, 3]).sum(axis=1)
        return base + np.where(dist > self.road_half, self.curb, 0.0) + ramp * relief


def make_ground_model(line: Centerline, network: RoadNetwork, rng: np.random.Generator, road_half: float,
                      sidewalk: float, curb: float, relief: float) -> GroundModel:
    """Draw the relief waves (wavelengths 12-80 m, plus a little 3-6 m roughness)."""
    k = 6
    wavelength = np.concatenate([rng.uniform(12, 80, k), rng.uniform(3, 6, 2)])
    amp = np.concatenate([np.full(k, 1.0 / k * 1.5), np.full(2, 0.06)])
    ang = rng.uniform(0, 2 * np.pi, len(wavelength))
    kvec = (2 * np.pi / wavelength)[:, None] * np.stack([np.cos(ang), np.sin(ang)], 1)
    waves = np.c_[kvec, rng.uniform(0, 2 * np.pi, len(wavelength)), amp]
    return GroundModel(line, network, road_half, sidewalk, curb, relief, waves)


def add_road(builder: MeshBuilder, ground: GroundModel) -> None:
    """Sweep the road cross-section along every centre line of the network."""
    for line in ground.network.lines:
        _add_ribbon(builder, ground, line)


def _add_ribbon(builder: MeshBuilder, ground: GroundModel, line: Centerline) -> None:
    """One road: where another road (or another stretch of this one: junctions, loops)
    is closer, the raised sidewalk is flattened so no curb runs across a crossing."""
    rh, W, c = ground.road_half, ground.road_edge, ground.curb
    d = np.array([-W, -rh, -rh, -0.08, 0.08, rh, rh, W])  # (C,) cross-section columns
    dz = np.array([c, c, 0.0, 0.0, 0.0, 0.0, c, c])
    strip = ["concrete", "concrete", "asphalt", "marking", "asphalt", "concrete", "concrete"]
    M, C = len(line.s), len(d)
    xy = line.points[:, None, :2] + line.normal[:, None, :] * d[None, :, None]  # (M, C, 2)
    dist, _ = ground.network.nearest(xy.reshape(-1, 2))
    foreign = (dist.reshape(M, C) < np.abs(d)[None] - 0.5)  # another road is closer
    z = line.points[:, None, 2] + np.where(foreign, 0.0, dz[None])  # (M, C)
    verts = np.concatenate([xy, z[..., None]], axis=-1).reshape(-1, 3)
    i, k = np.meshgrid(np.arange(M - 1), np.arange(C - 1), indexing="ij")
    a = (i * C + k).ravel()
    b, cc, dd = a + 1, a + C + 1, a + C
    tris = np.concatenate([np.stack([a, b, cc], 1), np.stack([a, cc, dd], 1)])
    mats = np.array([MATERIAL_ID[m] for m in strip])[k.ravel()]
    flat = foreign.reshape(-1)[a] | foreign.reshape(-1)[cc]
    mats = np.where(flat & (mats == MATERIAL_ID["concrete"]), MATERIAL_ID["asphalt"], mats)
    builder.add(verts, tris, np.concatenate([mats, mats]))


def add_terrain(builder: MeshBuilder, ground: GroundModel, corridor: float,
                rng: np.random.Generator, cell: float = 1.0) -> None:
    """Height-field mesh over the corridor beyond the sidewalks (grass, soil, paving)."""
    pts = np.concatenate([line.points for line in ground.network.lines])
    lo = pts[:, :2].min(0) - corridor
    hi = pts[:, :2].max(0) + corridor
    gx = np.arange(lo[0], hi[0] + cell, cell)
    gy = np.arange(lo[1], hi[1] + cell, cell)
    X, Y = np.meshgrid(gx, gy, indexing="ij")
    xy = np.stack([X.ravel(), Y.ravel()], 1)
    dist, base = ground.network.nearest(xy)
    z = ground._height(xy, dist, base) - 0.01  # just under the sidewalk where they overlap
    nx, ny = len(gx), len(gy)
    i, j = np.meshgrid(np.arange(nx - 1), np.arange(ny - 1), indexing="ij")
    a = (i * ny + j).ravel()
    quads = np.stack([a, a + ny, a + ny + 1, a + 1], 1)  # (Q, 4)
    dmin, dmax = dist[quads].min(1), dist[quads].max(1)
    keep = (dmax > ground.road_edge - 0.3) & (dmin < corridor)
    quads = quads[keep]
    if not len(quads):
        return
    # Paved patches (yards, parking) vs grass, from a coarse random pattern.
    centre = xy[quads[:, 0]] + cell / 2
    pave_wave = rng.uniform(0.05, 0.12, 2)
    paved = np.sin(centre[:, 0] * pave_wave[0] + rng.uniform(0, 6)) + \
        np.sin(centre[:, 1] * pave_wave[1] + rng.uniform(0, 6)) > 0.8
    mats = np.where(paved, MATERIAL_ID["concrete"], MATERIAL_ID["terrain"])
    tris = np.concatenate([quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]])
    verts = np.c_[xy, z]
    builder.add(verts, tris, np.concatenate([mats, mats]))
