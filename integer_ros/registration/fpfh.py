"""Classical features: FPFH, and the FPFH + RANSAC reference baseline.

FPFH keypoints feed the same matcher and SC2-PCR estimator as the learned features
(the ``fpfh`` method, also the fallback without weights); :func:`fpfh_ransac` is Open3D's
feature RANSAC, kept only as a reference to compare against.
"""

from __future__ import annotations

import numpy as np
import open3d as o3d

from integer_ros.config import FPFHConfig, RansacConfig
from integer_ros.registration import neighbourhood
from integer_ros.registration.preprocess import voxel_downsample

FPFH_DIM = 33
# Edge-length checker: a sampled triple is rejected unless all its source/target edge
# lengths agree within this ratio (Open3D's and the FPFH baselines' usual 0.9).
_EDGE_LENGTH_RATIO = 0.9


def _cloud(points: np.ndarray) -> o3d.geometry.PointCloud:
    pcd = o3d.geometry.PointCloud()
    pcd.points = o3d.utility.Vector3dVector(np.asarray(points, dtype=np.float64))
    return pcd


def _features(feats: np.ndarray) -> o3d.pipelines.registration.Feature:
    out = o3d.pipelines.registration.Feature()
    out.data = np.ascontiguousarray(np.asarray(feats, dtype=np.float64).T)  # (33, M)
    return out


def compute_fpfh(points: np.ndarray, cfg: FPFHConfig) -> tuple[np.ndarray, np.ndarray]:
    """Voxel-downsampled keypoints of a scan and their FPFH descriptors.

    Normals come from a hybrid radius/KNN neighbourhood and are turned towards the sensor
    at the origin (points are in the sensor frame), so that both scans of a pair flip
    them the same way: FPFH angles change sign with the normal.

    Args:
        points: ``(N, 3) float32`` scan in its sensor frame.
        cfg: voxel size and neighbourhoods.

    Returns:
        keypoints: ``(M, 3) float32``, one measured point per occupied voxel.
        feats: ``(M, 33) float32`` FPFH histograms (not normalised).
    """
    keypoints, _, feats = compute_fpfh_sampled(points, cfg)
    return keypoints, feats


def compute_fpfh_sampled(points: np.ndarray, cfg: FPFHConfig, choose=None
                         ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`compute_fpfh` with the descriptors of a sample of the keypoints only.

    Args:
        choose: ``M -> (S,)`` indices of the keypoints to describe; None: all of them.

    Returns:
        keypoints ``(M, 3) float32``, sample ``(S,) int64``, feats ``(S, 33) float32``:
        the same values as ``compute_fpfh``'s rows ``sample``, at the cost of the sample
        and its neighbourhoods.
    """
    pts = np.asarray(points, dtype=np.float32).reshape(-1, 3)
    keypoints, _ = voxel_downsample(pts, cfg.voxel_size)  # (M, 3)
    sample = np.arange(len(keypoints)) if choose is None else np.asarray(
        choose(len(keypoints)), dtype=np.int64)
    if len(keypoints) == 0 or len(sample) == 0:
        return keypoints, sample, np.zeros((0, FPFH_DIM), dtype=np.float32)
    # compiled, GIL released (neighbourhood.py); open3d_fpfh is the same in Open3D
    normals = neighbourhood.normals(keypoints, cfg.normal_radius, cfg.normal_max_nn,
                                    viewpoint=np.zeros(3))
    feats = neighbourhood.fpfh(keypoints, normals, cfg.feature_radius, cfg.feature_max_nn,
                               rows=None if choose is None else sample)
    return keypoints, sample, np.ascontiguousarray(feats, dtype=np.float32)


def open3d_fpfh(keypoints: np.ndarray, cfg: FPFHConfig) -> np.ndarray:
    """``(M, 33) float32``: Open3D's normals and FPFH of the keypoints, the reference of
    :mod:`~integer_ros.registration.neighbourhood` (which releases the GIL; this holds it)."""
    pcd = _cloud(keypoints)
    pcd.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(
        radius=cfg.normal_radius, max_nn=cfg.normal_max_nn))
    pcd.orient_normals_towards_camera_location(np.zeros(3))
    fpfh = o3d.pipelines.registration.compute_fpfh_feature(
        pcd, o3d.geometry.KDTreeSearchParamHybrid(radius=cfg.feature_radius,
                                                  max_nn=cfg.feature_max_nn))
    return np.ascontiguousarray(np.asarray(fpfh.data, dtype=np.float32).T)  # (M, 33)


def fpfh_ransac(src_pts: np.ndarray, src_feats: np.ndarray, tgt_pts: np.ndarray,
                tgt_feats: np.ndarray, cfg: RansacConfig,
                seed: int = 0) -> tuple[np.ndarray, int, float]:
    """Open3D feature-matching RANSAC with edge-length and distance checkers.

    Args:
        src_pts: ``(N, 3)`` source keypoints; ``src_feats``: ``(N, 33)`` their features.
        tgt_pts: ``(M, 3)`` target keypoints; ``tgt_feats``: ``(M, 33)``.
        cfg: thresholds and iteration budget.
        seed: seeds Open3D's global random generator, so that a run is reproducible.

    Returns:
        T_target_source: ``(4, 4) float64``, maps source points into the target frame.
        num_inliers: correspondences within ``cfg.distance_threshold`` under T.
        fitness: ``num_inliers / N`` as Open3D reports it.
    """
    if len(src_pts) < cfg.ransac_n or len(tgt_pts) < cfg.ransac_n:
        return np.eye(4), 0, 0.0
    reg = o3d.pipelines.registration
    o3d.utility.random.seed(int(seed))
    result = reg.registration_ransac_based_on_feature_matching(
        _cloud(src_pts), _cloud(tgt_pts), _features(src_feats), _features(tgt_feats),
        cfg.mutual_filter, cfg.distance_threshold,
        reg.TransformationEstimationPointToPoint(False), cfg.ransac_n,
        [reg.CorrespondenceCheckerBasedOnEdgeLength(_EDGE_LENGTH_RATIO),
         reg.CorrespondenceCheckerBasedOnDistance(cfg.distance_threshold)],
        reg.RANSACConvergenceCriteria(cfg.max_iterations, cfg.confidence))
    T = np.array(result.transformation, dtype=np.float64)
    return T, len(result.correspondence_set), float(result.fitness)
