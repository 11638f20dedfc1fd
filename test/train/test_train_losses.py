"""Training losses on toy inputs: zero when perfect, positive otherwise, gradients flow."""

import numpy as np
import pytest
import torch

from integer_ros.train.config import RegLossConfig
from integer_ros.train.losses import (
    anchor_corr_loss,
    anchor_push_loss,
    hardest_contrastive,
    info_nce,
    positives_from_transform,
    radius_pairs,
)


def _gen(seed: int = 0) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


def _one_hot(n: int, dim: int) -> torch.Tensor:
    return torch.eye(dim)[:n]  # pairwise distance sqrt(2) > neg_margin 1.4


def test_hardest_contrastive_zero_for_perfect_features():
    f = _one_hot(40, 64)
    pairs = torch.stack([torch.arange(40), torch.arange(40)], 1)
    loss = hardest_contrastive(f, f.clone(), pairs, RegLossConfig(), _gen())
    assert float(loss.total) == 0.0 and float(loss.pos) == 0.0 and float(loss.neg) == 0.0


def test_hardest_contrastive_excludes_positives_from_negatives():
    # two target points are both true partners of source 0: neither is its negative
    f0 = _one_hot(10, 16)
    f1 = torch.cat([f0, f0[:1]])
    pairs = torch.tensor([[i, i] for i in range(10)] + [[0, 10]])
    loss = hardest_contrastive(f0, f1, pairs, RegLossConfig(), _gen())
    assert float(loss.total) == 0.0


def test_hardest_contrastive_positive_and_differentiable_otherwise():
    f0 = torch.nn.functional.normalize(torch.randn(50, 16, generator=_gen(1)), dim=1)
    f1 = torch.nn.functional.normalize(torch.randn(50, 16, generator=_gen(2)), dim=1)
    f0.requires_grad_(True)
    f1.requires_grad_(True)
    pairs = torch.stack([torch.arange(50), torch.arange(50)], 1)
    loss = hardest_contrastive(f0, f1, pairs, RegLossConfig(num_pos=20, num_hn=30), _gen())
    assert float(loss.pos.detach()) > 0 and float(loss.neg.detach()) > 0
    loss.total.backward()
    assert f0.grad.abs().sum() > 0 and f1.grad.abs().sum() > 0
    assert torch.isfinite(f0.grad).all()


def test_hardest_contrastive_empty_pairs_is_zero_with_graph():
    f = torch.randn(5, 4, requires_grad=True)
    loss = hardest_contrastive(f, f, torch.zeros(0, 2, dtype=torch.int64), RegLossConfig(),
                               _gen())
    assert float(loss.total.detach()) == 0.0 and loss.total.requires_grad


def test_positives_from_transform_are_within_the_radius():
    rng = np.random.default_rng(0)
    xyz0 = torch.as_tensor(rng.uniform(-10, 10, (500, 3)), dtype=torch.float32)
    T = torch.eye(4)
    T[:3, 3] = torch.tensor([1.0, 2.0, 0.0])
    xyz1 = xyz0 + T[:3, 3] + 0.05
    pairs = positives_from_transform(xyz0, xyz1, T, 0.3, RegLossConfig(num_pos=50), _gen())
    d = (xyz0[pairs[:, 0]] + T[:3, 3] - xyz1[pairs[:, 1]]).norm(dim=1)
    assert len(pairs) >= 200 and (d < 0.45).all()
    assert (pairs[:, 0] == pairs[:, 1]).sum() == len(torch.unique(pairs[:, 0]))
    all_pairs = radius_pairs(xyz0 + T[:3, 3], xyz1, 0.45, 10_000, _gen())
    assert len(torch.unique(all_pairs[:, 0])) == 500  # every row searched when allowed


def test_info_nce_prefers_the_positive():
    good = info_nce(torch.tensor([10.0]), torch.tensor([[0.0, 0.0]]))
    bad = info_nce(torch.tensor([0.0]), torch.tensor([[10.0, 0.0]]))
    assert 0 <= float(good) < 1e-3 < float(bad)


def test_anchor_losses_small_when_inliers_sit_on_a_plus():
    a_pos, a_neg = torch.zeros(8), torch.full((8,), 0.5)
    pos = torch.zeros(20, 8, requires_grad=True)
    neg = torch.nn.functional.normalize(torch.randn(30, 8, generator=_gen(3)), dim=1) * 1.4
    neg.requires_grad_(True)
    corr = anchor_corr_loss(pos, neg, a_pos, a_neg, 0.07)
    assert float(corr.detach()) < 1e-3
    push = anchor_push_loss(a_pos, pos, neg, 0.07)
    assert float(push.detach()) < 1e-3
    # inliers far from A+ and hard samples on it: large losses, gradients to both sides
    pos2 = (torch.ones(20, 8) * 0.3).requires_grad_(True)
    hard = torch.full((30, 8), 0.01, requires_grad=True)  # at A+ exactly the gradient is 0
    push2 = anchor_push_loss(a_pos, pos2, hard, 0.07)
    assert float(push2.detach()) > 3.0
    push2.backward()
    assert pos2.grad.abs().sum() > 0 and hard.grad.abs().sum() > 0


def test_anchors_are_stop_gradient():
    a_pos = torch.zeros(4, requires_grad=True)
    a_neg = torch.ones(4, requires_grad=True)
    pos = torch.randn(5, 4, requires_grad=True)
    neg = torch.randn(6, 4, requires_grad=True)
    anchor_corr_loss(pos, neg, a_pos, a_neg, 0.07).backward()
    assert a_pos.grad is None and a_neg.grad is None
    assert pos.grad is not None and neg.grad is not None


@pytest.mark.parametrize("tau", [0.07, 0.5])
def test_anchor_corr_loss_is_finite_at_zero_distance(tau):
    x = torch.zeros(3, 4, requires_grad=True)
    loss = anchor_corr_loss(x, torch.zeros(0, 4), torch.zeros(4), torch.zeros(4), tau)
    loss.backward()
    assert torch.isfinite(loss) and torch.isfinite(x.grad).all()
