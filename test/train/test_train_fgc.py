"""Feature-Geometry Clustering recovers a planted, feature-coherent inlier set."""

import numpy as np
import pytest
import torch

from integer_ros.config import SC2PCRConfig
from integer_ros.geometry import make_transform, transform_points, yaw_rotation
from integer_ros.train.config import FGCConfig
from integer_ros.train.fgc import dense_labels, mine, residuals, similarity, sparse_labels

N_IN, N_OUT_P, N_OUT_Q, DIM = 300, 150, 150, 32


def _unit(x: np.ndarray) -> np.ndarray:
    return x / np.linalg.norm(x, axis=-1, keepdims=True)


def planted(seed: int = 0):
    """P, Q with N_IN true correspondences (rows 0..N_IN-1 of both) and outliers.

    Inlier features agree closely for the first half (cosine ~0.95: seeds) and only
    loosely for the second (cosine 0.65-0.8: below the seed threshold, but nearer A+ than
    anything else); outlier points carry random features.
    """
    rng = np.random.default_rng(seed)
    T = make_transform(yaw_rotation(0.4), [3.0, -1.0, 0.2])
    p_in = rng.uniform([-20, -20, -2], [20, 20, 3], (N_IN, 3))
    p = np.concatenate([p_in, rng.uniform([-20, -20, -2], [20, 20, 3], (N_OUT_P, 3))])
    q = np.concatenate([transform_points(T, p_in) + rng.normal(0, 0.03, (N_IN, 3)),
                        rng.uniform([-20, -20, -2], [20, 20, 3], (N_OUT_Q, 3))])
    u = _unit(rng.normal(size=(N_IN, DIM)))
    noise = _unit(rng.normal(size=(N_IN, DIM)))
    cos = np.r_[np.full(N_IN // 2, 0.95), rng.uniform(0.65, 0.8, N_IN - N_IN // 2)]
    # v = cos * u + sin * (noise orthogonalised against u): exactly the wanted cosine
    ortho = _unit(noise - (noise * u).sum(1, keepdims=True) * u)
    v = cos[:, None] * u + np.sqrt(1 - cos[:, None] ** 2) * ortho
    fp = np.concatenate([u, _unit(rng.normal(size=(N_OUT_P, DIM)))])
    fq = np.concatenate([v, _unit(rng.normal(size=(N_OUT_Q, DIM)))])
    f32 = lambda a: torch.as_tensor(a, dtype=torch.float32)  # noqa: E731
    return f32(p), f32(q), f32(fp), f32(fq), torch.as_tensor(T, dtype=torch.float32)


def test_similarity_guards_a_zero_anchor():
    fc = torch.tensor([[0.0, 0.0], [0.3, 0.0], [2.0, 0.0]])
    s = similarity(torch.zeros(2), fc, cos_guard=0.05)
    assert torch.allclose(s, torch.tensor([1.0, 0.7, 0.0]))  # D_E alone: no NaN, no noise
    a = torch.tensor([0.5, 0.0])
    s = similarity(a, torch.tensor([[0.5, 0.0], [-0.5, 0.0]]), 0.05)
    assert torch.allclose(s, torch.tensor([1.0, 0.0]))  # opposite direction: D_C = 0


def test_fgc_recovers_the_planted_inliers_beyond_the_seeds():
    p, q, fp, fq, T = planted()
    cfg = FGCConfig(num_samples=1000)
    res = mine(p, q, fp, fq, cfg, SC2PCRConfig())
    found = {(int(i), int(j)) for i, j in res.inliers}
    truth = {(i, i) for i in range(N_IN)}
    recall = len(found & truth) / len(truth)
    precision = len(found & truth) / max(1, len(found))
    assert recall > 0.9 and precision > 0.95, (recall, precision)
    weak = {(i, i) for i in range(N_IN // 2, N_IN)}  # below the seed threshold
    assert len(found & weak) / len(weak) > 0.8, "the clustering loop did not mine new inliers"
    assert 1 <= res.iterations <= cfg.max_iters
    assert torch.allclose(res.T_target_source, T, atol=0.05)
    assert res.a_pos.norm() < 0.3 < res.a_neg.norm() + 0.3  # A+ ~ 0
    # hard samples are rejected pairs that look like inliers: never true correspondences
    assert all(int(i) != int(j) or int(i) >= N_IN for i, j in res.hard)


def test_fgc_off_is_a_single_sc2pcr_pass():
    p, q, fp, fq, T = planted()
    res = mine(p, q, fp, fq, FGCConfig(enabled=False), SC2PCRConfig())
    assert res.iterations == 0
    assert torch.allclose(res.T_target_source, T, atol=0.05)


def test_labels_keep_n_c_and_follow_the_pose():
    p, q, fp, fq, T = planted()
    gen = torch.Generator().manual_seed(0)
    cfg = FGCConfig(num_labels=100)
    inl = torch.stack([torch.arange(N_IN), torch.arange(N_IN)], 1)
    assert len(dense_labels(inl, p, q, T, cfg, gen)) == 100  # subsampled
    few = inl[:20]
    lab = dense_labels(few, p, q, T, FGCConfig(num_labels=N_IN, min_inliers=10), gen)  # top-up
    assert len(lab) > 20 and torch.equal(lab[:20], few)
    assert (residuals(p, q, lab, T) < 2.0).all()
    sparse = sparse_labels(p, q, T, FGCConfig(num_labels=64), gen)
    assert 0 < len(sparse) <= 64 and (residuals(p, q, sparse, T) < 2.0).all()
    assert len(dense_labels(inl[:29], p, q, T, cfg, gen)) == 0  # pose not trusted: no labels


@pytest.mark.parametrize("seed", [1, 2])
def test_fgc_is_deterministic(seed):
    p, q, fp, fq, _ = planted(seed)
    a = mine(p, q, fp, fq, FGCConfig(), SC2PCRConfig())
    b = mine(p, q, fp, fq, FGCConfig(), SC2PCRConfig())
    assert torch.equal(a.inliers, b.inliers) and a.iterations == b.iterations
