"""The compiled neighbourhood kernels against Open3D: searches, normals, FPFH, overlap,
and that they let other Python threads run while they work (Open3D does not)."""

import numpy as np
import open3d as o3d
import pytest
from synthetic_street import street_scene

from integer_ros.bench.gil import longest_pause
from integer_ros.config import FPFHConfig
from integer_ros.registration import neighbourhood as nb
from integer_ros.registration.fpfh import compute_fpfh, open3d_fpfh
from integer_ros.registration.preprocess import voxel_downsample


@pytest.fixture(scope="module")
def keypoints() -> np.ndarray:
    """Keypoints (0.3 m voxels) of a synthetic street: ground, facades, poles, boxes."""
    pts = street_scene(np.random.default_rng(3)).astype(np.float32)
    return voxel_downsample(pts, 0.3)[0].astype(np.float64)


def test_radius_knn_returns_open3d_hybrid_neighbourhoods(keypoints):
    tree = o3d.geometry.KDTreeFlann(o3d.geometry.PointCloud(
        o3d.utility.Vector3dVector(keypoints)))
    idx, d2, count = nb.radius_knn(keypoints, keypoints, 1.5, 40)
    assert idx.shape == (len(keypoints), 40) and count.max() == 40 and count.min() >= 1
    for i in range(0, len(keypoints), 23):
        k, ref, ref_d2 = tree.search_hybrid_vector_3d(keypoints[i], 1.5, 40)
        assert count[i] == k
        assert set(idx[i, :k]) == set(ref) and i in idx[i, :k]
        np.testing.assert_allclose(np.sort(d2[i, :k]), np.asarray(ref_d2), atol=1e-9)
        assert np.allclose(d2[i, :k], ((keypoints[idx[i, :k]] - keypoints[i]) ** 2).sum(1))
        assert np.all(idx[i, k:] == -1)


@pytest.mark.parametrize("spread", ["even", "one bucket", "ties", "near the limit"])
def test_kth_smallest_is_the_partitions(spread):
    """The bucketed selection of radius_knn gives np.partition's k-th value for every k,
    also with every value in one bucket (its work space grows) and with ties."""
    rng = np.random.default_rng(5)
    limit = 6.25
    values = {"even": rng.uniform(0, limit, 300),
              "one bucket": rng.uniform(1.0, 1.0 + limit / 200, 300),
              "ties": rng.choice([0.0, 0.5, 0.5, 2.0, 6.0], 300),
              "near the limit": np.nextafter(limit, 0) - rng.uniform(0, 1e-12, 300)}[spread]
    buf = np.concatenate([values, rng.uniform(0, limit, 50)])  # past count: not read
    hist = np.empty(nb._SELECT_BUCKETS, np.int64)
    for k in (0, 1, 99, 150, 299):
        got, _ = nb._kth_smallest(buf, 300, k, limit, hist, np.empty(4, np.float64))
        assert got == np.partition(values, k)[k]


def test_radius_knn_of_queries_outside_the_points():
    pts = np.array([[0.0, 0, 0], [1.0, 0, 0], [0.0, 1, 0]])
    queries = np.array([[0.2, 0, 0], [50.0, -50, 9], [-3.0, 0, 0], [0.0, 0, 0.99]])
    idx, d2, count = nb.radius_knn(pts, queries, 1.0, 5)
    assert count.tolist() == [2, 0, 0, 1]
    assert sorted(idx[0, :2].tolist()) == [0, 1] and np.allclose(sorted(d2[0, :2]), [0.04, 0.64])
    empty = nb.radius_knn(np.zeros((0, 3)), queries, 1.0, 5)[2]
    assert empty.tolist() == [0, 0, 0, 0]
    with pytest.raises(ValueError, match="radius"):
        nb.radius_knn(pts, queries, 0.0, 5)


def test_normals_are_open3d_normals_turned_to_the_viewpoint(keypoints):
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(keypoints))
    pc.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=1.0, max_nn=30))
    pc.orient_normals_towards_camera_location(np.zeros(3))
    ref = np.asarray(pc.normals)
    ours = nb.normals(keypoints, 1.0, 30, viewpoint=np.zeros(3))
    np.testing.assert_allclose(np.linalg.norm(ours, axis=1), 1.0, atol=1e-9)
    dots = (ref * ours).sum(axis=1)
    assert np.mean(dots > 1 - 1e-6) > 0.999, np.sort(dots)[:5]
    assert np.all(((-keypoints) * ours).sum(axis=1) >= -1e-9)  # faces the sensor


def test_normals_at_queries_are_those_rows_of_all_normals(keypoints):
    every = nb.normals(keypoints, 1.0, 30, viewpoint=np.zeros(3))
    some = nb.normals(keypoints, 1.0, 30, viewpoint=np.zeros(3), queries=keypoints[::7])
    np.testing.assert_array_equal(some, every[::7])


def test_constraint_ratio_of_strided_normals_is_the_scans(keypoints):
    """A quarter of the normals (every 4th keypoint) gives the ratio of all of them to
    within 0.02; a plane stays degenerate."""
    from integer_ros.registration.degeneracy import constraint_ratio

    full = constraint_ratio(keypoints, 0.9, max_queries=0)
    part = constraint_ratio(keypoints, 0.9, max_queries=len(keypoints) // 4)
    assert full > 0.05 and abs(part - full) < 0.02, (full, part)
    rng = np.random.default_rng(1)
    plane = np.c_[rng.uniform(-20, 20, (20000, 2)), rng.normal(0, 0.01, 20000)]
    assert constraint_ratio(plane, 0.9, max_queries=1000) < 0.01


def test_normals_of_a_plane_and_of_isolated_points():
    rng = np.random.default_rng(0)
    plane = np.c_[rng.uniform(-3, 3, (500, 2)), np.zeros(500)] @ np.array(
        [[1.0, 0, 0], [0, 0.6, 0.8], [0, -0.8, 0.6]])  # tilted plane, normal (0, -.8, .6)
    n = nb.normals(plane, 1.0, 30)
    np.testing.assert_allclose(np.abs(n @ np.array([0.0, -0.8, 0.6])), 1.0, atol=1e-9)
    far = np.array([[0.0, 0, 0], [10.0, 0, 0], [0, 10.0, 0]])
    assert np.array_equal(nb.normals(far, 1.0, 30), np.tile([0.0, 0, 1], (3, 1)))


def test_fpfh_matches_open3d(keypoints):
    cfg = FPFHConfig()
    kp = keypoints.astype(np.float32)
    ours = compute_fpfh(kp, cfg)[1]
    ref = open3d_fpfh(voxel_downsample(kp, cfg.voxel_size)[0], cfg)
    assert ours.shape == ref.shape == (len(kp), 33)
    diff = np.abs(ours - ref)
    # the first two angles agree; the third changes sign where a pair's two normal
    # angles tie to rounding (that comparison picks which end is the source; flat
    # ground ties in most pairs), which moves weight between its bins, nothing else
    assert np.mean(diff[:, :22].max(axis=1) < 1e-3) > 0.99
    assert diff.mean() < 0.01, diff.mean()
    sums = ours.reshape(-1, 3, 11).sum(axis=2)
    np.testing.assert_allclose(sums[sums.min(axis=1) > 0], 200.0, rtol=1e-4)  # 100 + 100


def test_fpfh_of_a_sample_is_those_rows_of_all(keypoints):
    from integer_ros.registration.fpfh import compute_fpfh_sampled

    cfg = FPFHConfig()
    kp = keypoints.astype(np.float32)
    full_kp, full = compute_fpfh(kp, cfg)
    picked = np.random.default_rng(1).choice(len(full_kp), 300, replace=False)
    kp2, sample, part = compute_fpfh_sampled(kp, cfg, lambda m: picked)
    assert np.array_equal(kp2, full_kp) and np.array_equal(sample, picked)
    assert part.shape == (300, 33) and np.abs(part).sum() > 0
    np.testing.assert_allclose(part, full[picked], rtol=1e-6, atol=1e-6)


def test_fpfh_of_isolated_points_is_zero():
    pts = np.array([[0.0, 0, 0], [10.0, 0, 0], [0, 10.0, 0]])
    out = nb.fpfh(pts, np.tile([0.0, 0, 1], (3, 1)), 1.0, 10)
    assert out.shape == (3, 33) and not out.any()


def test_within_matches_open3d_distances(keypoints):
    rng = np.random.default_rng(1)
    queries = keypoints[::3] + rng.normal(0, 0.5, (len(keypoints[::3]), 3))
    grid = nb.Grid(keypoints, 0.6)
    ref = np.asarray(o3d.geometry.PointCloud(o3d.utility.Vector3dVector(queries))
                     .compute_point_cloud_distance(o3d.geometry.PointCloud(
                         o3d.utility.Vector3dVector(keypoints)))) < 0.6
    assert 0.1 < ref.mean() < 0.9  # both outcomes occur
    assert np.array_equal(nb.within(grid, queries), ref)


def test_kernels_let_other_threads_run_and_open3d_does_not(keypoints, one_torch_thread):
    # one torch thread, so one numba thread: the ticker has a core of its own
    cloud = np.concatenate([keypoints + [dx, 0, 0] for dx in (0.0, 0.1, 0.2)])
    cfg = FPFHConfig()
    nb.warm_up()
    normals = nb.normals(cloud, cfg.normal_radius, cfg.normal_max_nn, np.zeros(3))
    ours, our_gap = longest_pause(lambda: nb.fpfh(cloud, normals, cfg.feature_radius,
                                                   cfg.feature_max_nn))
    theirs, their_gap = longest_pause(lambda: open3d_fpfh(cloud, cfg))
    # the control: Open3D holds the GIL for most of the call (its compute_fpfh_feature
    # throughout; the ticker gets in only between the calls of open3d_fpfh)
    assert their_gap > 0.6 * theirs, (theirs, their_gap)
    assert ours > 0.05 and our_gap < 0.25 * ours, (ours, our_gap)
