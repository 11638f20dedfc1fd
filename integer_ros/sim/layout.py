"""Street layout: both sides of the road are cut into lots, each lot gets a use.

Lots are buildings (with varied setback, size, gaps and sometimes a wing), open areas,
parks (trees, bushes) or fenced yards.  Street furniture (trees, poles, parked cars) runs
along the curb independently.  Every object is checked against the whole centre line so
nothing lands on the road where the drive loops or crosses itself.
"""

from __future__ import annotations

import numpy as np

from integer_ros.sim.centerline import Centerline
from integer_ros.sim.config import SceneConfig
from integer_ros.sim.ground import GroundModel
from integer_ros.sim.meshes import MeshBuilder
from integer_ros.sim.objects import (
    CAR_SIZES,
    Site,
    building,
    bush,
    car,
    clutter_object,
    fence,
    pole,
    tree,
)


class Layout:
    """Places objects for one scene; call :meth:`street` once per side."""

    def __init__(self, cfg: SceneConfig, ground: GroundModel, builder: MeshBuilder,
                 rng: np.random.Generator) -> None:
        self.cfg, self.ground, self.b, self.rng = cfg, ground, builder, rng
        self.line = ground.line  # the street being lined; see :meth:`street`

    # ------------------------------------------------------------------ helpers
    def site(self, s: float, side: int) -> Site:
        i = int(self.line.index_at(s))
        return Site(self.line.points[i, :2], self.line.tangent[i],
                    side * self.line.normal[i], float(self.line.heading(np.array([i]))[0]))

    def clear(self, site: Site, u: np.ndarray, v: np.ndarray, min_dist: float) -> bool:
        """True when all local points (u, v) are at least ``min_dist`` off the road."""
        dist, _ = self.ground.network.nearest(site.xy(u, v))
        return bool(dist.min() >= min_dist)

    def footprint_clear(self, site: Site, u: float, v0: float, length: float, depth: float,
                        min_dist: float) -> bool:
        # a grid of ~3 m: a side street must not slip between two sample points
        nu, nv = int(length // 3.0) + 2, int(depth // 3.0) + 2
        uu, vv = np.meshgrid(u + np.linspace(-0.5, 0.5, nu) * length,
                             v0 + np.linspace(0.0, 1.0, nv) * depth)
        return self.clear(site, uu.ravel(), vv.ravel(), min_dist)

    def z_at(self, site: Site, u: np.ndarray | float, v: np.ndarray | float) -> float:
        """Lowest ground height under the given local points."""
        return float(self.ground.height(site.xy(u, v)).min())

    # ------------------------------------------------------------------ lots
    def street(self, side: int, line: Centerline | None = None) -> None:
        """Lots and curbside furniture on one side (+1 left, -1 right) of ``line``
        (default: the driven road)."""
        self.line = line if line is not None else self.ground.line
        cfg, rng = self.cfg, self.rng
        s = rng.uniform(0, cfg.lot_length_max)
        probs = np.array([cfg.building_prob, cfg.open_prob, cfg.park_prob])
        probs = np.r_[probs, max(0.0, 1.0 - probs.sum())]
        while s < self.line.length:
            length = rng.uniform(cfg.lot_length_min, cfg.lot_length_max)
            kind = rng.choice(4, p=probs / probs.sum())
            site = self.site(s + length / 2, side)
            [self._building_lot, self._open_lot, self._park_lot, self._yard_lot][kind](
                site, length)
            s += length
        self._curbside(side)
        if cfg.clutter_density > 0:  # no draw at 0: open-road scenes stay as they were
            self._clutter(side)

    def _building_lot(self, site: Site, length: float) -> None:
        cfg, rng, edge = self.cfg, self.rng, self.ground.road_edge
        gap = rng.uniform(0.0, 4.0) if rng.random() < 0.6 else 0.0
        blen = max(4.0, length - gap)
        setback = rng.uniform(0, cfg.setback_max) if rng.random() < 0.8 else 0.0
        v = edge + 0.3 + setback
        depth = rng.uniform(8.0, 20.0)
        height = rng.uniform(cfg.building_height_min, cfg.building_height_max)
        if v + depth > cfg.corridor or not self.footprint_clear(site, 0.0, v, blen, depth,
                                                                edge):
            return
        z = self.z_at(site, [-blen / 2, blen / 2], [v, v])
        building(self.b, site, 0.0, v, blen, depth, height, z, rng)
        if blen > 14 and rng.random() < 0.35:  # a wing stepping forward or back
            wl = blen * rng.uniform(0.25, 0.5)
            wu = rng.choice([-1, 1]) * (blen - wl) / 2
            dv = rng.uniform(-min(setback, 4.0), 5.0)
            wv = v + dv
            if self.footprint_clear(site, wu, wv, wl, depth, edge):
                building(self.b, site, wu, wv, wl, depth,
                         height * rng.uniform(0.5, 1.3), z, rng)
        if setback > 3 and rng.random() < 0.5:
            fence(self.b, site, -blen / 2, blen / 2, edge + 0.4, self.z_at(site, 0, edge), rng)
        self._second_row(site, blen, v + depth)

    def _second_row(self, site: Site, length: float, v_front: float) -> None:
        """Simpler, taller blocks behind: the background above the first row."""
        cfg, rng = self.cfg, self.rng
        if not cfg.second_row or rng.random() < 0.35:
            return
        v = v_front + rng.uniform(3.0, 15.0)
        depth = rng.uniform(8.0, 18.0)
        if v + depth > cfg.corridor:
            return
        ln = length * rng.uniform(0.6, 1.2)
        if self.footprint_clear(site, 0.0, v, ln, depth, self.ground.road_edge):
            building(self.b, site, 0.0, v, ln, depth,
                     rng.uniform(cfg.building_height_min, cfg.building_height_max * 1.3),
                     self.z_at(site, 0.0, v), rng, detail=rng.random() < 0.5)

    def _open_lot(self, site: Site, length: float) -> None:
        """Mostly empty: a field, a square or a parking area; a far block behind."""
        rng, edge = self.rng, self.ground.road_edge
        if rng.random() < 0.4:  # parking area: rows of cars
            for u in np.arange(-length / 2 + 1.5, length / 2 - 1.5, 2.7):
                if rng.random() < 0.7:
                    v = edge + 3.0 + rng.uniform(0, 0.5)
                    xy = site.xy(u, v + 2.5)[0]
                    if self.clear(site, np.array([u]), np.array([v]), edge):
                        size = CAR_SIZES[rng.integers(len(CAR_SIZES))]
                        car(self.b, xy, site.yaw + np.pi / 2, self.z_at(site, u, v + 2.5), size)
        for _ in range(rng.poisson(1.0)):
            u, v = rng.uniform(-length / 2, length / 2), edge + rng.uniform(2.0, 15.0)
            if self.clear(site, np.array([u]), np.array([v]), edge):
                bush(self.b, site, u, v, self.z_at(site, u, v), rng)
        self._second_row(site, length, edge + rng.uniform(15.0, 30.0))

    def _park_lot(self, site: Site, length: float) -> None:
        rng, edge = self.rng, self.ground.road_edge
        depth = min(self.cfg.corridor - edge, 35.0)
        n_trees = rng.poisson(length * depth / 80.0)
        n_bush = rng.poisson(length * depth * self.cfg.bush_density)
        for k in range(n_trees + n_bush):
            u, v = rng.uniform(-length / 2, length / 2), edge + rng.uniform(1.5, depth)
            if not self.clear(site, np.array([u]), np.array([v]), edge + 0.5):
                continue
            z = self.z_at(site, u, v)
            if k < n_trees:
                tree(self.b, site, u, v, z, rng, scale=rng.uniform(0.8, 1.4))
            else:
                bush(self.b, site, u, v, z, rng)

    def _yard_lot(self, site: Site, length: float) -> None:
        """Fence or wall along the sidewalk, a house further back."""
        rng, edge = self.rng, self.ground.road_edge
        u0, u1 = -length / 2, length / 2
        if self.clear(site, np.array([u0, u1]), np.array([edge + 0.4] * 2), edge):
            fence(self.b, site, u0, u1, edge + 0.4, self.z_at(site, [u0, u1], [edge] * 2), rng)
        v = edge + rng.uniform(6.0, 20.0)
        ln, depth = length * rng.uniform(0.4, 0.8), rng.uniform(8.0, 12.0)
        if v + depth < self.cfg.corridor and self.footprint_clear(site, 0.0, v, ln, depth, edge):
            building(self.b, site, 0.0, v, ln, depth, rng.uniform(4.0, 10.0),
                     self.z_at(site, 0.0, v), rng)
        for _ in range(rng.poisson(1.5)):
            u, vv = rng.uniform(u0, u1), edge + rng.uniform(1.5, 6.0)
            if self.clear(site, np.array([u]), np.array([vv]), edge):
                tree(self.b, site, u, vv, self.z_at(site, u, vv), rng)

    # ------------------------------------------------------------------ curbside
    def _curbside(self, side: int) -> None:
        """Street trees and poles on the sidewalk, parked cars along the curb."""
        cfg, rng, g = self.cfg, self.rng, self.ground
        walk_v = g.road_half + g.sidewalk * rng.uniform(0.55, 0.8)
        for spacing, kind in ((cfg.tree_spacing, "tree"), (cfg.pole_spacing, "pole")):
            if spacing <= 0:
                continue
            s = rng.uniform(0, spacing)
            while s < self.line.length:
                site = self.site(s, side)
                v = walk_v if kind == "tree" else g.road_half + 0.4
                if self.clear(site, np.array([0.0]), np.array([v]), v - 0.3):
                    z = self.z_at(site, 0.0, v)
                    (tree if kind == "tree" else pole)(self.b, site, 0.0, v, z, rng)
                s += spacing * rng.uniform(0.5, 1.5) * (1 if rng.random() > 0.15 else 4)
        s = rng.uniform(0, 10)
        parking = rng.random() < 0.7
        while s < self.line.length:
            if rng.random() < 0.1:
                parking = not parking  # stretches with and without parking
            size = CAR_SIZES[rng.choice(len(CAR_SIZES), p=[0.3, 0.35, 0.25, 0.1])]
            if parking and rng.random() < cfg.parked_car_prob:
                site = self.site(s + size[0] / 2, side)
                v = g.road_half - size[1] / 2 - rng.uniform(0.1, 0.4)
                # a lane too narrow for a car beside the driven path holds none
                if v - size[1] / 2 > 1.0 and self.clear(site, np.array([-size[0] / 2, size[0] / 2]), np.array([v, v]),
                              v - 0.3):
                    z = float(self.line.points[self.line.index_at(s), 2])
                    car(self.b, site.xy(0.0, v)[0], site.yaw + rng.normal(0, 0.03), z, size)
            s += size[0] + rng.uniform(0.6, 2.5)

    # ------------------------------------------------------------------ clutter
    def _clutter(self, side: int) -> None:
        """Small objects on the sidewalk and the first metres behind it: crates, bins,
        bollards, benches and boulders, ``clutter_density`` per metre (Poisson)."""
        cfg, rng, g = self.cfg, self.rng, self.ground
        s = rng.exponential(1.0 / cfg.clutter_density)
        while s < self.line.length:
            site = self.site(s, side)
            v = g.road_half + rng.uniform(0.3, g.sidewalk + 4.0)
            if self.clear(site, np.array([0.0]), np.array([v]), g.road_half + 0.2):
                clutter_object(self.b, site, 0.0, v, self.z_at(site, 0.0, v), rng)
            s += rng.exponential(1.0 / cfg.clutter_density)
