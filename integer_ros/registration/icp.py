"""Optional point-to-plane ICP refinement (Open3D). Off by default: the paper has none."""

from __future__ import annotations

import numpy as np


def refine_point_to_plane(source: np.ndarray, target: np.ndarray, T_init: np.ndarray,
                          max_distance: float, voxel_size: float,
                          max_iterations: int = 30) -> np.ndarray:
    """Refine ``T_target_source`` starting from ``T_init``; returns the refined 4x4."""
    import open3d as o3d

    def cloud(points):
        pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points.astype(np.float64)))
        pc = pc.voxel_down_sample(voxel_size)
        pc.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=3 * voxel_size,
                                                                 max_nn=30))
        return pc

    reg = o3d.pipelines.registration
    result = reg.registration_icp(
        cloud(source), cloud(target), max_distance, np.asarray(T_init, dtype=np.float64),
        reg.TransformationEstimationPointToPlane(),
        reg.ICPConvergenceCriteria(max_iteration=max_iterations))
    return np.asarray(result.transformation, dtype=np.float64)
