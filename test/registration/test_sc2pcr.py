"""SC2-PCR: recovers known transforms from heavily contaminated correspondences."""

import numpy as np
import pytest
import torch

from integer_ros.config import SC2PCRConfig
from integer_ros.geometry import (
    make_transform,
    rotation_about_axis,
    transform_errors,
    transform_points,
    yaw_rotation,
)
from integer_ros.registration.sc2pcr.estimator import (
    compatibility,
    count_inliers,
    estimate_pose,
    hard_compatibility_,
    leading_eigenvector,
    refine_pose,
    refine_poses,
    residuals,
    sc2pcr,
    second_order_compatibility,
    select_seeds,
    weighted_kabsch,
)


def random_transform(rng):
    """Yaw up to 180 deg, tilt up to 10 deg, translation up to 20 m."""
    tilt_axis = np.array([*rng.normal(size=2), 0.0])
    R = yaw_rotation(rng.uniform(-np.pi, np.pi)) @ rotation_about_axis(
        tilt_axis, np.radians(rng.uniform(0.0, 10.0)))
    direction = rng.normal(size=3)
    t = direction / np.linalg.norm(direction) * rng.uniform(0.0, 20.0)
    return make_transform(R, t)


def scene_points(rng, n):
    """A flat ~50 m scene, like a LiDAR scan."""
    return rng.uniform([-25, -25, -2], [25, 25, 3], size=(n, 3))


def make_problem(seed, n=1000, inlier_ratio=0.1, noise=0.02):
    """Correspondences with a known transform; the outliers point anywhere in the scene."""
    rng = np.random.default_rng(seed)
    T = random_transform(rng)
    src = scene_points(rng, n)
    tgt = transform_points(T, src) + rng.normal(0.0, noise, size=(n, 3))
    is_inlier = np.zeros(n, dtype=bool)
    is_inlier[rng.permutation(n)[:int(n * inlier_ratio)]] = True
    tgt[~is_inlier] = transform_points(T, scene_points(rng, int((~is_inlier).sum())))
    return src.astype(np.float32), tgt.astype(np.float32), T, is_inlier


@pytest.mark.parametrize("seed", range(5))
def test_recovers_transform_with_90_percent_outliers(seed):
    src, tgt, T_gt, is_inlier = make_problem(seed)
    res = sc2pcr(src, tgt, SC2PCRConfig())
    rre, rte = transform_errors(res.T_target_source, T_gt)
    assert res.converged
    assert rte < 0.05 and rre < 0.5, (rre, rte)
    assert res.T_target_source.dtype == np.float64 and res.T_target_source.shape == (4, 4)
    # Inliers are found and few outliers slip in (random ones land within 0.6 m rarely).
    found = res.inlier_mask
    assert found.dtype == bool and found.shape == (len(src),)
    assert (found & is_inlier).sum() >= 0.95 * is_inlier.sum()
    assert (found & ~is_inlier).sum() <= 0.05 * found.sum()
    assert res.num_inliers == found.sum()
    assert res.inlier_ratio == pytest.approx(found.mean())
    assert 0 < res.num_seeds <= 0.2 * len(src)
    assert res.timings["total"] > 0


def test_float64_input_gives_the_same_answer():
    src, tgt, T_gt, _ = make_problem(11)
    res32 = sc2pcr(src, tgt)
    res64 = sc2pcr(src.astype(np.float64), tgt.astype(np.float64))
    rre, rte = transform_errors(res64.T_target_source, T_gt)
    assert rte < 0.05 and rre < 0.5
    rre, rte = transform_errors(res64.T_target_source, res32.T_target_source)
    assert rte < 1e-3 and rre < 1e-2


def test_far_from_origin_float64_input():
    """Map-frame coordinates (km away) must not lose float32 precision."""
    src, tgt, T_gt, _ = make_problem(12)
    offset = np.array([3000.0, -2000.0, 50.0])
    res = sc2pcr(src + offset, tgt.astype(np.float64) + offset)
    # Compare near the points: the km lever arm would turn 0.01 deg into 0.5 m.
    T_local = (make_transform(np.eye(3), -offset) @ res.T_target_source
               @ make_transform(np.eye(3), offset))
    rre, rte = transform_errors(T_local, T_gt)
    assert rte < 0.05 and rre < 0.5


def test_matmul_dtype_does_not_change_the_answer(monkeypatch):
    """CPUs with AMX run the SC2 product in int8 (rounded to bfloat16), others exact: same
    pose."""
    from integer_ros.registration.sc2pcr.estimator import SC2_KERNEL_ENV

    src, tgt, T_gt, _ = make_problem(13, n=2000, inlier_ratio=0.3)  # counts > 256
    results = []
    for kernel in ("float32", "int8"):
        monkeypatch.setenv(SC2_KERNEL_ENV, kernel)
        results.append(sc2pcr(src, tgt))
    for res in results:
        rre, rte = transform_errors(res.T_target_source, T_gt)
        assert rte < 0.05 and rre < 0.5
    assert (results[0].inlier_mask == results[1].inlier_mask).mean() > 0.99


def test_deterministic():
    src, tgt, _, _ = make_problem(3, n=3000)
    cfg = SC2PCRConfig(max_correspondences=1000)  # the seeded subsample is part of it
    a, b = sc2pcr(src, tgt, cfg, seed=7), sc2pcr(src, tgt, cfg, seed=7)
    np.testing.assert_array_equal(a.T_target_source, b.T_target_source)
    np.testing.assert_array_equal(a.inlier_mask, b.inlier_mask)


def test_caps_correspondences_and_masks_all_of_them():
    src, tgt, T_gt, is_inlier = make_problem(4, n=3000, inlier_ratio=0.2)
    res = sc2pcr(src, tgt, SC2PCRConfig(max_correspondences=800))
    rre, rte = transform_errors(res.T_target_source, T_gt)
    assert rte < 0.05 and rre < 0.5
    assert res.inlier_mask.shape == (3000,)
    assert (res.inlier_mask & is_inlier).sum() >= 0.95 * is_inlier.sum()
    assert res.num_seeds <= 0.2 * 800


@pytest.mark.parametrize("src, tgt", [
    (np.zeros((0, 3)), np.zeros((0, 3))),
    (np.zeros((2, 3)), np.ones((2, 3))),
    (np.ones((50, 3)), np.full((50, 3), 2.0)),  # all identical points
    (np.outer(np.arange(50.0), [1.0, 2.0, 0.5]),
     np.outer(np.arange(50.0), [0.5, 1.0, 2.0])),  # collinear: rotation about the line
])
def test_degenerate_input_returns_identity(src, tgt):
    res = sc2pcr(src, tgt)
    assert not res.converged
    np.testing.assert_array_equal(res.T_target_source, np.eye(4))
    assert res.num_inliers == 0 and not res.inlier_mask.any()
    assert res.inlier_mask.shape == (len(src),)


def test_non_finite_rows_are_ignored():
    src, tgt, T_gt, _ = make_problem(5, inlier_ratio=0.3)
    src[:10] = np.nan
    tgt[10:20] = np.inf
    res = sc2pcr(src, tgt)
    rre, rte = transform_errors(res.T_target_source, T_gt)
    assert rte < 0.05 and rre < 0.5
    assert not res.inlier_mask[:20].any()


def test_bad_shapes_raise():
    with pytest.raises(ValueError, match="differ in length"):
        sc2pcr(np.zeros((5, 3)), np.zeros((4, 3)))
    with pytest.raises(ValueError, match=r"\(K, 3\)"):
        sc2pcr(np.zeros((5, 2)), np.zeros((5, 2)))


def test_estimate_pose_stays_in_torch_with_its_own_threshold():
    src, tgt, T_gt, is_inlier = make_problem(6, inlier_ratio=0.3)
    T, mask = estimate_pose(torch.from_numpy(src), torch.from_numpy(tgt), SC2PCRConfig(),
                            inlier_threshold=0.1)
    assert isinstance(T, torch.Tensor) and T.dtype == torch.float64
    assert mask.dtype == torch.bool and mask.shape == (len(src),)
    rre, rte = transform_errors(T.numpy(), T_gt)
    assert rte < 0.05 and rre < 0.5
    # 0.1 m is 5 sigma of the noise: the tight mask is (almost) exactly the true inliers.
    assert (mask.numpy() == is_inlier).mean() > 0.99


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device")
def test_runs_on_cuda():
    src, tgt, T_gt, _ = make_problem(7)
    T, mask = estimate_pose(torch.from_numpy(src).cuda(), torch.from_numpy(tgt).cuda(),
                            SC2PCRConfig())
    assert T.is_cuda and mask.is_cuda
    rre, rte = transform_errors(T.cpu().numpy(), T_gt)
    assert rte < 0.05 and rre < 0.5


# --------------------------------------------------------------------------- pieces

def test_compatibility_matches_its_definition():
    rng = np.random.default_rng(0)
    src = torch.from_numpy(rng.uniform(-5, 5, (60, 3)).astype(np.float32))
    tgt = src + torch.from_numpy(rng.normal(0, 0.3, (60, 3)).astype(np.float32))
    soft = compatibility(src, tgt, 0.6)
    d = (torch.cdist(src, src, compute_mode="donot_use_mm_for_euclid_dist")
         - torch.cdist(tgt, tgt, compute_mode="donot_use_mm_for_euclid_dist")).abs()
    torch.testing.assert_close(soft, (1 - d ** 2 / 0.36).clamp(min=0), atol=2e-3, rtol=0)
    sure = (d - 0.6).abs() > 1e-3  # away from the threshold, rounding cannot flip it
    for dtype in (torch.bfloat16, torch.float32):
        hard = hard_compatibility_(soft.clone(), dtype)
        assert hard.dtype == dtype
        assert torch.equal((hard == 1)[sure], (d < 0.6)[sure])
        assert torch.equal((hard == 1) | (hard == 0), torch.ones_like(d, dtype=torch.bool))


def test_leading_eigenvector_matches_eigh():
    rng = np.random.default_rng(1)
    A = torch.from_numpy(rng.uniform(0, 1, (3, 40, 40)))
    M = A + A.transpose(1, 2)  # positive symmetric: a clear leading eigenvector
    v = leading_eigenvector(M, iters=100)
    ref = torch.linalg.eigh(M).eigenvectors[..., -1]
    torch.testing.assert_close(v, ref * torch.sign(ref[..., :1]), atol=1e-5, rtol=0)
    early = leading_eigenvector(M, iters=100, tol=1e-4)
    torch.testing.assert_close(early, v, atol=1e-3, rtol=0)


@pytest.mark.parametrize("scale", [3.0, 30.0, 300.0])
def test_seeds_are_the_local_maxima(scale, monkeypatch):
    """Grid search for spread-out points, dense blocks for crowded ones: same seeds."""
    import integer_ros.registration.sc2pcr.estimator as module

    rng = np.random.default_rng(2)
    pts = torch.from_numpy(rng.uniform(-scale, scale, (500, 3)))
    scores = torch.from_numpy(rng.uniform(size=500))
    d = torch.cdist(pts, pts)
    beaten = ((d < 0.6) & (scores[None, :] > scores[:, None])).any(dim=1)
    want = torch.nonzero(~beaten)[:, 0]
    want = want[torch.argsort(scores[want], descending=True)]
    assert torch.equal(select_seeds(pts, scores, 0.6, 500), want)
    assert torch.equal(select_seeds(pts, scores, 0.6, 7), want[:7])
    monkeypatch.setattr(module, "_BLOCK_ELEMENTS", 64)  # forces the dense path
    assert torch.equal(select_seeds(pts, scores, 0.6, 500), want)
    assert scale > 10 or len(want) < 400  # the small scene really suppresses


def test_second_order_compatibility_is_masked_square():
    rng = np.random.default_rng(3)
    C = torch.from_numpy((rng.uniform(size=(50, 50)) < 0.3).astype(np.float32))
    C = torch.maximum(C, C.T)
    C.fill_diagonal_(1.0)
    seeds = torch.tensor([3, 7, 20])
    want = (C @ C)[seeds] * C[seeds]
    torch.testing.assert_close(second_order_compatibility(C, seeds), want)
    got_bf16 = second_order_compatibility(C.bfloat16(), seeds).float()
    torch.testing.assert_close(got_bf16, want)  # counts <= 50: exact in bfloat16


def test_weighted_kabsch_is_exact_and_never_reflects():
    rng = np.random.default_rng(4)
    T_gt = np.stack([random_transform(rng) for _ in range(4)])
    src = rng.uniform(-10, 10, (4, 30, 3))
    tgt = np.einsum("bij,bnj->bni", T_gt[:, :3, :3], src) + T_gt[:, None, :3, 3]
    T = weighted_kabsch(torch.from_numpy(src), torch.from_numpy(tgt),
                        torch.from_numpy(rng.uniform(0.1, 1, (4, 30))))
    np.testing.assert_allclose(T.numpy(), T_gt, atol=1e-9)
    mirrored = src * np.array([1.0, 1.0, -1.0])  # best orthogonal fit is a reflection
    R = weighted_kabsch(torch.from_numpy(src), torch.from_numpy(mirrored))[:, :3, :3]
    np.testing.assert_allclose(torch.linalg.det(R).numpy(), 1.0, atol=1e-9)


def test_count_inliers_agrees_with_residuals():
    src, tgt, T_gt, _ = make_problem(8, inlier_ratio=0.5)
    a = torch.from_numpy(src - src.mean(0))
    b = torch.from_numpy(tgt - tgt.mean(0))
    rng = np.random.default_rng(5)
    T = weighted_kabsch(a[None, :50].expand(6, -1, -1), b[None, :50].expand(6, -1, -1),
                        torch.from_numpy(rng.uniform(0, 1, (6, 50))))
    counts = count_inliers(T, a, b, 0.6)
    r = torch.stack([residuals(t, a, b) for t in T])  # (6, N)
    exact = (r < 0.6).sum(dim=1)
    borderline = ((r - 0.6).abs() < 1e-3).sum(dim=1)
    assert ((counts - exact).abs() <= borderline).all()


def test_refine_pose_improves_a_rough_start():
    src, tgt, T_gt, _ = make_problem(9, inlier_ratio=0.5)
    a, b = torch.from_numpy(src).double(), torch.from_numpy(tgt).double()
    rough = torch.from_numpy(T_gt @ make_transform(rotation_about_axis([0, 0, 1], 0.01),
                                                   [0.3, -0.2, 0.1]))
    T = refine_pose(rough, a, b, threshold=1.2, iters=20)
    rre, rte = transform_errors(T.numpy(), T_gt)
    assert rte < 0.02 and rre < 0.1


def test_refine_poses_is_refine_pose_of_each():
    """The batched refinement fits and stops each pose as refine_pose does: starts near
    the answer, far off, and one with fewer than 3 inliers (left as it is)."""
    src, tgt, T_gt, _ = make_problem(10, inlier_ratio=0.3)
    centre = src.mean(0)
    a = torch.from_numpy(src - centre)
    b = torch.from_numpy(tgt - centre)
    shift = np.eye(4)
    shift[:3, 3] = -centre
    T_c = shift @ T_gt @ np.linalg.inv(shift)  # the transform of the centred points
    rng = np.random.default_rng(6)
    starts = [T_c @ make_transform(rotation_about_axis(rng.normal(size=3), s), rng.normal(0, d, 3))
              for s, d in [(0.01, 0.3), (0.03, 0.5), (0.2, 3.0), (0.5, 8.0)]]
    starts.append(make_transform(np.eye(3), [500.0, 0.0, 0.0]))  # no inliers at all
    T0 = torch.from_numpy(np.stack(starts))
    batched = refine_poses(T0, a, b, threshold=1.2, iters=20)
    one_by_one = torch.stack([refine_pose(t, a, b, threshold=1.2, iters=20) for t in T0])
    torch.testing.assert_close(batched, one_by_one, atol=1e-6, rtol=0)
    torch.testing.assert_close(batched[-1], T0[-1])  # under 3 inliers: not re-fitted
    rre, rte = transform_errors(batched[0].numpy(), T_c)
    assert rte < 0.02 and rre < 0.1
    assert refine_poses(T0[:0], a, b, threshold=1.2, iters=20).shape == (0, 4, 4)


def test_int8_second_order_is_the_bfloat16_matmul_bit_for_bit():
    """The AMX path multiplies int8; rounded once to bfloat16 it is the old bf16 product."""
    rng = np.random.default_rng(5)
    C = torch.from_numpy((rng.uniform(size=(700, 700)) < 0.6).astype(np.float32))
    C = torch.maximum(C, C.T)  # counts up to ~500: bfloat16 rounds them
    seeds = torch.tensor([0, 5, 99, 350, 699])
    want = second_order_compatibility(C.bfloat16(), seeds)
    got = second_order_compatibility(C.to(torch.int8), seeds)
    assert got.dtype == torch.bfloat16 and torch.equal(got, want)
    assert (want.float() != second_order_compatibility(C, seeds)).any()  # rounding happened


@pytest.mark.parametrize("dtype", [torch.int8, torch.bfloat16, torch.float32])
def test_compatibility_writes_the_hard_matrix_in_the_same_pass(dtype):
    rng = np.random.default_rng(6)
    src = torch.from_numpy(rng.uniform(-5, 5, (300, 3)).astype(np.float32))
    tgt = src + torch.from_numpy(rng.normal(0, 0.3, (300, 3)).astype(np.float32))
    hard = torch.empty(300, 300, dtype=dtype)
    soft = compatibility(src, tgt, 0.6, hard=hard)
    assert torch.equal(soft, compatibility(src, tgt, 0.6))
    assert torch.equal(hard.float(), hard_compatibility_(soft.clone()))


def test_runner_up_poses_are_the_other_consistent_cluster_and_distinct():
    # 150 correspondences agree with T1, 80 with T2 (the same turn, slid 6 m: a street's
    # repeated facades), 770 are outliers: the best pose is T1, the first runner-up T2.
    rng = np.random.default_rng(3)
    T1 = make_transform(yaw_rotation(0.3), np.array([4.0, 1.0, 0.0]))
    T2 = make_transform(yaw_rotation(0.3), np.array([10.0, 1.0, 0.0]))
    src = scene_points(rng, 1000)
    tgt = transform_points(T1, scene_points(rng, 1000))
    tgt[:150] = transform_points(T1, src[:150])
    tgt[150:230] = transform_points(T2, src[150:230])
    tgt += rng.normal(0.0, 0.02, size=tgt.shape)
    src, tgt = src.astype(np.float32), tgt.astype(np.float32)

    assert sc2pcr(src, tgt, SC2PCRConfig()).alternatives == []
    res = sc2pcr(src, tgt, SC2PCRConfig(), alternatives=3)
    rre, rte = transform_errors(res.T_target_source, T1)
    assert rre < 0.5 and rte < 0.1, (rre, rte)
    assert repr(res.alternatives) == "RunnerUps(unread)"  # refined on first read
    assert 1 <= len(res.alternatives) <= 3
    assert repr(res.alternatives).startswith("RunnerUps([array(")
    again = sc2pcr(src, tgt, SC2PCRConfig(), alternatives=3).alternatives
    assert again == list(res.alternatives)  # the same poses, read later or at once
    rre, rte = transform_errors(res.alternatives[0], T2)
    assert rre < 0.5 and rte < 0.1, (rre, rte)
    poses = [res.T_target_source, *res.alternatives]
    for i, a in enumerate(poses):
        assert a.dtype == np.float64 and a.shape == (4, 4)
        for b in poses[:i]:
            rre, rte = transform_errors(a, b)
            assert rre > 5.0 or rte > 2.0, (rre, rte)
    # asking for runners-up does not change the answer
    plain = sc2pcr(src, tgt, SC2PCRConfig())
    assert np.array_equal(plain.T_target_source, res.T_target_source)
