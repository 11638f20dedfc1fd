"""How well a scan's surfaces constrain translation (a LOAM-style degeneracy measure).

Each surface point with normal ``n`` constrains translation along ``n`` only. The
eigenvalues of ``H = mean(n n^T)`` say how much of each direction the scene constrains:
a plane gives (0, 0, 1), a corridor (0, a, b), a street with buildings all three. The
ratio ``lambda_min / lambda_max`` is 0 for a scene that cannot fix the pose (any
registration is then only as good as noise and luck) and up to 1 (isotropic) for a rich one.
Measured on keypoints (radius 3 voxels): simulated scans 0.21-0.43, real KITTI 0.38-0.40,
corridor 1.3e-3, plane 3.6e-4 (docs/RELIABILITY.md).
"""

from __future__ import annotations

import numpy as np

# Normals taken at most at this many keypoints, evenly strided through the scan (their
# neighbourhoods come from all of them): on the 11 real KITTI scans (18-20k keypoints,
# ratios 0.38-0.40) the ratio moves by at most 0.013, and the check takes 16 ms instead
# of 37 at 2 threads.
MAX_QUERIES = 4096


def constraint_ratio(points: np.ndarray, radius: float, max_nn: int = 30,
                     max_queries: int = MAX_QUERIES) -> float:
    """``lambda_min / lambda_max`` of ``mean(n n^T)`` over the normals of ``points``
    (at ``max_queries`` of them, every k-th, where there are more; 0: all).

    Args:
        points: ``(N, 3)`` keypoints.
        radius: neighbourhood radius of the normal estimate (m).

    Returns:
        The ratio in [0, 1]; 0.0 for fewer than 3 distinct points.
    """
    from integer_ros.registration import neighbourhood

    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if len(pts) < 3:
        return 0.0
    normals = neighbourhood.strided_normals(pts, radius, max_nn, max_queries)  # GIL released
    eig = np.linalg.eigvalsh(normals.T @ normals / len(normals))  # ascending
    return float(eig[0] / eig[-1]) if eig[-1] > 0 else 0.0
