"""Scene objects: buildings with facade detail, trees, bushes, poles, cars, fences.

Each function adds one object to a :class:`~.meshes.MeshBuilder` in the local frame of a
:class:`Site`: ``u`` metres along the road, ``v`` metres away from it (outward), so the
same code builds both sides of the street.  Sizes are drawn from ``rng``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from integer_ros.sim.meshes import MeshBuilder

# (length, width, height): compact, sedan, estate/SUV, van
CAR_SIZES = np.array([[3.8, 1.70, 1.45], [4.5, 1.80, 1.45], [4.8, 1.90, 1.70],
                      [5.3, 2.00, 2.05]])


@dataclass
class Site:
    """Local frame on one side of the road: origin on the centre line, axes (u, v)."""

    origin: np.ndarray  # (2,) world xy of the centre-line point
    along: np.ndarray  # (2,) unit tangent
    out: np.ndarray  # (2,) unit normal pointing away from the road
    yaw: float  # heading of ``along``

    def xy(self, u: np.ndarray | float, v: np.ndarray | float) -> np.ndarray:
        """``(K, 2)`` world xy of local (u, v)."""
        u, v = np.atleast_1d(u), np.atleast_1d(v)
        return self.origin + u[:, None] * self.along + v[:, None] * self.out

    def at(self, u: float, v: float, z: float) -> np.ndarray:
        return np.r_[self.xy(u, v)[0], z]


def building(b: MeshBuilder, site: Site, u: float, v: float, length: float, depth: float,
             height: float, z: float, rng: np.random.Generator, detail: bool = True) -> None:
    """A block whose facade faces the road at distance ``v``, centred at ``u``.

    The facade is a grid of recessed windows: the wall sits ``inset`` behind a front made
    of floor bands and pillars, with glass panes in the openings.  Optional balconies and a
    gabled roof.  The base is sunk 0.5 m so sloped ground never shows a gap.
    """
    tint = rng.uniform(0.6, 1.3)
    inset = rng.uniform(0.15, 0.4) if detail else 0.0
    base = z - 0.5
    b.box(site.at(u, v + inset + depth / 2, base), (length, depth, height + 0.5), site.yaw,
          "facade", tint)
    if not detail:
        return
    floor_h = rng.uniform(2.8, 3.6)
    floors = max(1, int(height // floor_h))
    bay = rng.uniform(2.2, 4.0)
    bays = max(1, int(length // bay))
    pillar = rng.uniform(0.4, 1.2)
    sill = rng.uniform(0.8, 1.2)
    vf = v + inset / 2  # centre of the front layer
    for f in range(floors + 1):  # floor bands (the sills), the last one is the parapet
        zf = z + f * floor_h
        hb = sill if f < floors else max(0.3, height - floors * floor_h)
        if zf + hb > z + height + 0.01:
            hb = z + height - zf
        if hb > 0.05:
            b.box(site.at(u, vf, zf - (0.5 if f == 0 else 0.0)), (length, inset, hb +
                  (0.5 if f == 0 else 0.0)), site.yaw, "facade", tint)
    edges = u - length / 2 + np.arange(bays + 1) * (length / bays)
    for e in edges:  # pillars between window bays
        w = pillar if 0 < e - edges[0] < length else pillar / 2
        b.box(site.at(float(np.clip(e, edges[0] + w / 2, edges[-1] - w / 2)), vf, base),
              (w, inset, height + 0.5), site.yaw, "facade", tint)
    glass_v = v + inset * 0.7
    for f in range(floors):
        for k in range(bays):
            if rng.random() < 0.25:  # open or dark windows: no pane, the wall shows
                continue
            cu = (edges[k] + edges[k + 1]) / 2
            b.box(site.at(cu, glass_v, z + f * floor_h + sill),
                  (length / bays - pillar, 0.02, floor_h - sill - 0.2), site.yaw, "glass")
    if floors > 1 and rng.random() < 0.4:
        _balconies(b, site, edges, v, z, floor_h, floors, rng, tint)
    if height < 12 and rng.random() < 0.5:
        _gable(b, site, u, v + inset + depth / 2, length, depth, z + height,
               rng.uniform(2.0, 4.5), tint)


def _balconies(b: MeshBuilder, site: Site, edges: np.ndarray, v: float, z: float,
               floor_h: float, floors: int, rng: np.random.Generator, tint: float) -> None:
    """Slabs with railings sticking out of every other bay, floors 1 and up."""
    reach = rng.uniform(0.9, 1.6)
    for k in range(0, len(edges) - 1, 2):
        cu, w = (edges[k] + edges[k + 1]) / 2, (edges[k + 1] - edges[k]) * 0.9
        for f in range(1, floors):
            zf = z + f * floor_h
            b.box(site.at(cu, v - reach / 2, zf), (w, reach, 0.18), site.yaw, "concrete", tint)
            b.box(site.at(cu, v - reach + 0.03, zf + 0.18), (w, 0.06, 0.95), site.yaw, "fence")


def _gable(b: MeshBuilder, site: Site, u: float, v: float, length: float, depth: float,
           z: float, rise: float, tint: float) -> None:
    """Triangular prism roof along the road: ridge at mid depth."""
    hu, hv = length / 2, depth / 2
    local = np.array([[-hu, -hv, 0], [hu, -hv, 0], [hu, hv, 0], [-hu, hv, 0],
                      [-hu, 0, rise], [hu, 0, rise]])
    xy = site.xy(u + local[:, 0], v + local[:, 1])
    verts = np.c_[xy, z + local[:, 2]]
    tris = np.array([[0, 1, 5], [0, 5, 4], [3, 4, 5], [3, 5, 2], [0, 4, 3], [1, 2, 5]])
    b.add(verts, tris, "concrete", tint * 0.8)


def tree(b: MeshBuilder, site: Site, u: float, v: float, z: float,
         rng: np.random.Generator, scale: float = 1.0) -> None:
    """Trunk plus an irregular canopy of one to three overlapping blobs."""
    trunk_h = rng.uniform(1.8, 3.5) * scale
    radius = rng.uniform(0.12, 0.3) * scale
    base = site.at(u, v, z - 0.2)
    b.cylinder(base, radius, trunk_h + 1.0, "bark", segments=7)
    crown = rng.uniform(1.6, 3.8) * scale
    for _ in range(rng.integers(1, 4)):
        off = rng.normal(0, 0.35 * crown, 2)
        radii = crown * rng.uniform(0.7, 1.1, 3) * [1, 1, rng.uniform(0.7, 1.2)]
        # crown bottom at least 3 m up: the sensor (1.73 m) never starts inside a canopy
        cz = max(base[2] + trunk_h + crown * rng.uniform(0.6, 1.0), base[2] + 3.2 + 1.35 * radii[2])
        c = np.r_[base[:2] + off, cz]
        b.blob(c, radii, rng, "foliage", roughness=0.35, tint=rng.uniform(0.8, 1.2))


def bush(b: MeshBuilder, site: Site, u: float, v: float, z: float,
         rng: np.random.Generator) -> None:
    r = rng.uniform(0.5, 1.5)
    b.blob(site.at(u, v, z + 0.3 * r), (r, r * rng.uniform(0.7, 1.3), r * 0.7), rng,
           "foliage", roughness=0.4, tint=rng.uniform(0.8, 1.2))


def pole(b: MeshBuilder, site: Site, u: float, v: float, z: float,
         rng: np.random.Generator) -> None:
    """Street lamp (arm over the road), traffic sign or plain post."""
    kind = rng.choice(3, p=[0.5, 0.35, 0.15])
    base = site.at(u, v, z - 0.2)
    if kind == 0:
        h = rng.uniform(6.0, 9.0)
        b.cylinder(base, rng.uniform(0.08, 0.14), h, "metal", segments=6)
        arm = rng.uniform(1.0, 2.5)
        b.box(site.at(u, v - arm / 2, base[2] + h - 0.1), (0.1, arm, 0.1), site.yaw, "metal")
        b.box(site.at(u, v - arm, base[2] + h - 0.3), (0.5, 0.3, 0.2), site.yaw, "metal")
    elif kind == 1:
        h = rng.uniform(2.6, 3.4)
        b.cylinder(base, 0.04, h, "metal", segments=5)
        w = rng.uniform(0.5, 0.9)
        # faces the traffic: thin along the road
        b.box(site.at(u, v, base[2] + h - w), (0.04, w, w), site.yaw, "sign")
    else:
        b.cylinder(base, rng.uniform(0.05, 0.1), rng.uniform(1.0, 3.0), "metal", segments=5)


def car(b: MeshBuilder, centre: np.ndarray, yaw: float, z: float, size: np.ndarray) -> None:
    """Body on four wheels (gap underneath) with a glazed cabin and a roof."""
    L, W, H = size
    cs = np.array([np.cos(yaw), np.sin(yaw)])
    ln = np.array([-cs[1], cs[0]])
    body_h = H * 0.52
    b.box(np.r_[centre, z + 0.3], (L, W, body_h - 0.3 + 0.05), yaw, "car_paint")
    for fu in (-0.32, 0.32):
        for fv in (-0.42, 0.42):
            p = centre + cs * (fu * L) + ln * (fv * W)
            b.box(np.r_[p, z], (0.6, 0.22, 0.35), yaw, "asphalt")
    cab = centre - cs * (0.05 * L)
    b.box(np.r_[cab, z + body_h], (L * 0.55, W * 0.9, H - body_h - 0.06), yaw, "car_glass")
    b.box(np.r_[cab, z + H - 0.06], (L * 0.52, W * 0.86, 0.06), yaw, "car_paint")


def fence(b: MeshBuilder, site: Site, u0: float, u1: float, v: float, z: float,
          rng: np.random.Generator) -> None:
    """Solid wall, slatted fence or hedge from u0 to u1 at distance v."""
    kind = rng.choice(3)
    length = u1 - u0
    if kind == 0:
        b.box(site.at((u0 + u1) / 2, v, z - 0.3), (length, 0.3, rng.uniform(1.0, 2.5) + 0.3),
              site.yaw, "facade", rng.uniform(0.6, 1.3))
    elif kind == 1:
        h = rng.uniform(1.0, 2.0)
        for pu in np.arange(u0, u1, rng.uniform(1.5, 3.0)):
            b.box(site.at(pu, v, z - 0.2), (0.1, 0.1, h + 0.2), site.yaw, "metal")
        for zr in (0.3, h - 0.1):
            b.box(site.at((u0 + u1) / 2, v, z + zr), (length, 0.05, 0.08), site.yaw, "metal")
        b.box(site.at((u0 + u1) / 2, v + 0.05, z), (length, 0.02, h), site.yaw, "fence")
    else:
        b.box(site.at((u0 + u1) / 2, v + 0.4, z - 0.2),
              (length, rng.uniform(0.6, 1.2), rng.uniform(1.0, 2.2)), site.yaw, "foliage")


def clutter_object(b: MeshBuilder, site: Site, u: float, v: float, z: float,
                   rng: np.random.Generator) -> None:
    """One small object at (u, v): a crate, a bin, a bollard, a bench or a boulder."""
    kind = rng.choice(5, p=[0.3, 0.2, 0.2, 0.15, 0.15])
    yaw = rng.uniform(0, np.pi)
    if kind == 0:  # crate / box / cabinet
        size = (rng.uniform(0.4, 1.4), rng.uniform(0.4, 1.2), rng.uniform(0.4, 1.5))
        b.box(site.at(u, v, z), size, yaw, "concrete" if rng.random() < 0.5 else "metal",
              rng.uniform(0.6, 1.4))
    elif kind == 1:  # bin
        b.cylinder(site.at(u, v, z), rng.uniform(0.25, 0.45), rng.uniform(0.8, 1.2), "metal")
    elif kind == 2:  # bollard
        b.cylinder(site.at(u, v, z), rng.uniform(0.06, 0.15), rng.uniform(0.7, 1.1), "metal")
    elif kind == 3:  # bench: seat and back
        length = rng.uniform(1.4, 2.2)
        b.box(site.at(u, v, z + 0.4), (length, 0.45, 0.06), site.yaw, "fence")
        b.box(site.at(u, v + 0.2, z + 0.45), (length, 0.06, 0.45), site.yaw, "fence")
    else:  # boulder / planter
        r = rng.uniform(0.3, 0.8)
        b.blob(np.r_[site.xy(u, v)[0], z + 0.5 * r], np.array([r, r, 0.7 * r]), rng,
               "concrete")
