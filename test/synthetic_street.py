"""A synthetic street and the sensor path through it, shared by tests of several folders."""

import numpy as np

from integer_ros.geometry import make_transform, yaw_rotation


def street_scene(rng: np.random.Generator) -> np.ndarray:
    """(N, 3) world points of a street: ground, two facades with gaps, poles, boxes."""
    ground = np.c_[rng.uniform(-20, 60, 6000), rng.uniform(-12, 12, 6000),
                   rng.normal(-1.7, 0.02, 6000)]
    parts = [ground]
    for side in (-10.0, 11.0):
        for x0 in np.arange(-20, 60, 9.0):
            w, h = rng.uniform(4, 8), rng.uniform(3, 9)
            n = int(120 * w)
            parts.append(np.c_[rng.uniform(x0, x0 + w, n), side + rng.normal(0, 0.02, n),
                               rng.uniform(-1.7, -1.7 + h, n)])
    for _ in range(25):
        c, r = rng.uniform([-20, -9], [60, 9]), rng.uniform(0.1, 0.3)
        a, z = rng.uniform(0, 2 * np.pi, 150), rng.uniform(-1.7, 2.5, 150)
        parts.append(np.c_[c[0] + r * np.cos(a), c[1] + r * np.sin(a), z])
    for _ in range(10):
        lo = np.r_[rng.uniform([-20, -8], [60, 8]), -1.7]
        parts.append(rng.uniform(lo, lo + [4.0, 1.8, 1.5], size=(300, 3)))
    return np.concatenate(parts)


def true_poses(n_frames: int) -> np.ndarray:
    """(N, 4, 4) T_world_velo of the sensor: 1 m per frame, a slight weave."""
    return np.asarray([make_transform(yaw_rotation(0.02 * np.sin(0.5 * i)),
                                      [1.0 * i, 0.3 * np.sin(i), 0]) for i in range(n_frames)])
