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


def constraint_ratio(points: np.ndarray, radius: float, max_nn: int = 30) -> float:
    """``lambda_min / lambda_max`` of ``mean(n n^T)`` over the normals of ``points``.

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
    normals = neighbourhood.normals(pts, radius, max_nn)  # (N, 3) unit; GIL released
    eig = np.linalg.eigvalsh(normals.T @ normals / len(normals))  # ascending
    return float(eig[0] / eig[-1]) if eig[-1] > 0 else 0.0
