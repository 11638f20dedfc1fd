"""FPFH features through SC2-PCR, and the FPFH + RANSAC baseline, on real and synthetic scans."""

from pathlib import Path

import numpy as np
import pytest

from integer_ros.config import FPFHConfig, RansacConfig, SC2PCRConfig
from integer_ros.geometry import make_transform, transform_errors, transform_points, yaw_rotation
from integer_ros.registration.fpfh import compute_fpfh, fpfh_ransac
from integer_ros.registration.matching import match_features_np, sample_indices
from integer_ros.registration.preprocess import crop_range
from integer_ros.registration.sc2pcr.estimator import sc2pcr

KITTI = Path(__file__).resolve().parents[3] / "shared" / "data" / "kitti_real_11" / "velodyne"
NUM_SAMPLES = 5000  # SC2-PCR's KITTI protocol


def load_scan(name: str) -> np.ndarray:
    pts = np.fromfile(KITTI / name, dtype=np.float32).reshape(-1, 4)[:, :3]
    return pts[crop_range(pts, 2.0, 60.0)]


def fpfh_sc2pcr(src_kp, src_f, tgt_kp, tgt_f):
    """One-way feature NN from 5000 sampled keypoints per cloud, then SC2-PCR."""
    a = sample_indices(len(src_kp), NUM_SAMPLES, seed=0).numpy()
    b = sample_indices(len(tgt_kp), NUM_SAMPLES, seed=1).numpy()
    src_idx, tgt_idx, _ = match_features_np(src_f[a], tgt_f[b], mode="one_way")
    return sc2pcr(src_kp[a][src_idx], tgt_kp[b][tgt_idx], SC2PCRConfig())


def box_surface(rng, centre, size, n):
    pts = rng.uniform(-0.5, 0.5, (n, 3))
    face = rng.integers(0, 3, n)
    pts[np.arange(n), face] = np.sign(pts[np.arange(n), face]) * 0.5
    return pts * size + centre


def synthetic_scene(rng):
    """Wavy ground, boxes and poles: structure enough for FPFH, no data needed."""
    ground = rng.uniform(-30, 30, (15000, 2))
    parts = [np.c_[ground, -1.7 + 0.1 * np.sin(ground[:, 0] / 3) * np.cos(ground[:, 1] / 5)]]
    for _ in range(40):
        size = rng.uniform(0.5, 4.0, 3)
        centre = np.r_[rng.uniform(-28, 28, 2), -1.7 + size[2] / 2]
        parts.append(box_surface(rng, centre, size, int(300 * size.prod() ** (2 / 3))))
    for _ in range(25):
        radius, height = rng.uniform(0.1, 0.4), rng.uniform(2, 6)
        angle, z = rng.uniform(0, 2 * np.pi, 400), rng.uniform(0, height, 400)
        c = rng.uniform(-28, 28, 2)
        parts.append(np.c_[c[0] + radius * np.cos(angle), c[1] + radius * np.sin(angle), z - 1.7])
    return np.concatenate(parts).astype(np.float32)


def test_compute_fpfh_shapes():
    rng = np.random.default_rng(0)
    pts = synthetic_scene(rng)
    keypoints, feats = compute_fpfh(pts, FPFHConfig())
    assert keypoints.dtype == np.float32 and feats.dtype == np.float32
    assert keypoints.shape[1] == 3 and feats.shape == (len(keypoints), 33)
    assert 1000 < len(keypoints) < len(pts)
    # One keypoint per 0.3 m voxel, each a real input point.
    cells = np.floor(keypoints / 0.3).astype(np.int64)
    assert len(np.unique(cells, axis=0)) == len(keypoints)
    assert np.isfinite(feats).all() and (feats >= 0).all()
    # Three 11-bin sub-histograms, each summing to 200 in Open3D where a point has
    # neighbours (its own SPFH, 100, plus the normalised neighbour SPFHs, 100).
    sums = feats.reshape(-1, 3, 11).sum(axis=2)
    assert np.allclose(np.median(sums, axis=0), 200.0, atol=1e-2)
    keypoints, feats = compute_fpfh(np.zeros((0, 3), np.float32), FPFHConfig())
    assert keypoints.shape == (0, 3) and feats.shape == (0, 33)


def test_self_consistency_transformed_copy():
    rng = np.random.default_rng(1)
    src = synthetic_scene(rng)
    T_gt = make_transform(yaw_rotation(np.radians(30.0)), [3.0, 1.0, 0.2])
    tgt = transform_points(T_gt, src).astype(np.float32)
    cfg = FPFHConfig()
    res = fpfh_sc2pcr(*compute_fpfh(src, cfg), *compute_fpfh(tgt, cfg))
    rre, rte = transform_errors(res.T_target_source, T_gt)
    assert res.converged and res.num_inliers > 100
    assert rte < 0.1 and rre < 0.5, (rre, rte)


def test_ransac_degenerate_input_gives_identity():
    T, num, fitness = fpfh_ransac(np.zeros((2, 3)), np.zeros((2, 33)), np.zeros((2, 3)),
                                  np.zeros((2, 33)), RansacConfig())
    np.testing.assert_array_equal(T, np.eye(4))
    assert num == 0 and fitness == 0.0


@pytest.mark.skipif(not KITTI.is_dir(), reason=f"real KITTI scans not found at {KITTI}")
def test_real_kitti_pair_sc2pcr_and_ransac_agree():
    """Frames 0 and 5 are about 4 m apart; no ground truth, so the two must agree."""
    cfg = FPFHConfig()
    src_kp, src_f = compute_fpfh(load_scan("000000.bin"), cfg)
    tgt_kp, tgt_f = compute_fpfh(load_scan("000005.bin"), cfg)
    res = fpfh_sc2pcr(src_kp, src_f, tgt_kp, tgt_f)
    assert res.converged and res.num_inliers > 100
    T_ransac, num, fitness = fpfh_ransac(src_kp, src_f, tgt_kp, tgt_f, RansacConfig(), seed=0)
    assert num > 100 and 0.0 < fitness <= 1.0
    for T in (res.T_target_source, T_ransac):
        assert 2.0 < np.linalg.norm(T[:3, 3]) < 7.0
    rre, rte = transform_errors(res.T_target_source, T_ransac)
    assert rte < 0.3 and rre < 1.0, (rre, rte)
    # Seeded: the baseline is reproducible.
    again, num_again, _ = fpfh_ransac(src_kp, src_f, tgt_kp, tgt_f, RansacConfig(), seed=0)
    np.testing.assert_array_equal(again, T_ransac)
    assert num_again == num
