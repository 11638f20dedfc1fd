"""Descriptors of sampled voxels only: the restricted last level against the full forward."""

import numpy as np
import pytest
import torch

from integer_ros.config import ModelConfig
from integer_ros.model import backbone
from integer_ros.model.sparse import kernels, subset
from integer_ros.model.sparse.conv import from_points, pair_matmul
from integer_ros.model.sparse.maps import stride1_pairs

pytestmark = pytest.mark.usefixtures("one_torch_thread")

VOXEL = 0.3


def cloud(seed: int, n: int = 5000) -> np.ndarray:
    rng = np.random.default_rng(seed)
    k = n // 2
    ground = np.c_[rng.uniform(-15, 15, (k, 2)), rng.normal(-1.7, 0.05, k)]
    rest = rng.normal(0, 6, (n - k, 3))
    return np.concatenate([ground, rest]).astype(np.float32)


def model(seed: int = 0) -> backbone.ResUNet:
    torch.manual_seed(seed)
    net = backbone.ResUNet(ModelConfig(channels=(8, 16, 16, 24), tr_channels=(16, 16, 16, 16)))
    for mod in net.modules():  # BN statistics that are not the identity
        if isinstance(mod, torch.nn.BatchNorm1d):
            mod.running_mean.uniform_(-0.2, 0.2)
            mod.running_var.uniform_(0.5, 2.0)
    return net.eval()


@pytest.mark.parametrize("maps", ["numba", "torch"])
@pytest.mark.parametrize("threads", [1, 2])
def test_features_at_rows_equal_the_full_forward(maps, threads):
    if maps == "numba" and kernels.VERSION is None:
        pytest.skip("numba is not installed")
    net = model()
    x = from_points([cloud(1)], VOXEL, maps=maps).tensor
    m = len(x)
    rng = np.random.default_rng(2)
    saved = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        with torch.no_grad():
            full = net(x).feats
            for rows in (np.sort(rng.choice(m, 300, replace=False)), np.arange(m),
                         np.array([0]), np.array([m - 1]), np.zeros(0, np.int64)):
                got = net.features_at(x, torch.as_tensor(rows, dtype=torch.int64))
                assert got.shape == (len(rows), full.shape[1])
                torch.testing.assert_close(got, full[rows], rtol=1e-5, atol=1e-6)
    finally:
        torch.set_num_threads(saved)


def test_features_at_in_training_is_the_full_forward_indexed():
    """With autograd, or in train mode (batch norm over every voxel), the full forward."""
    net = model().train()
    x = from_points([cloud(3)], VOXEL).tensor
    rows = torch.arange(0, len(x), 7)
    got = net.features_at(x, rows)
    assert got.requires_grad
    torch.testing.assert_close(got, net(x).feats[rows])
    got.sum().backward()
    assert net.enc1.conv.weight.grad is not None
    with torch.no_grad():  # train mode without autograd: still every voxel's statistics
        torch.testing.assert_close(net.features_at(x, rows), net(x).feats[rows])


def test_features_at_on_a_batch_of_two_clouds():
    """Rows index the batch's voxels; the restricted pairs never cross clouds."""
    net = model()
    batch = from_points([cloud(7), cloud(8, n=3000)], VOXEL)
    x = batch.tensor
    rows = torch.as_tensor(np.sort(np.random.default_rng(9).choice(len(x), 400, replace=False)))
    with torch.no_grad():
        torch.testing.assert_close(net.features_at(x, rows), net(x).feats[rows],
                                   rtol=1e-5, atol=1e-6)
    assert int(rows.min()) < int(batch.offsets[1]) <= int(rows.max())  # rows in both clouds


def test_restricted_pairs_compiled_and_pytorch_agree(monkeypatch):
    if kernels.VERSION is None:
        pytest.skip("numba is not installed")
    x = from_points([cloud(4)], VOXEL).tensor
    m = len(x)
    pairs = stride1_pairs(x, 3)
    rows = torch.as_tensor(np.sort(np.random.default_rng(5).choice(m, 200, replace=False)))
    r1 = subset.dilate(pairs, rows, m)
    got = subset.restrict(pairs, rows, m, r1, m, centre_tap=13)
    assert torch.equal(r1, _dilate_reference(pairs, rows, m))
    monkeypatch.setattr(kernels, "VERSION", None)  # the PyTorch filter (other devices)
    assert torch.equal(subset.dilate(pairs, rows, m), r1)
    for want in (subset.restrict(pairs, rows, m, r1, m, centre_tap=13),
                 _restrict_reference(pairs, rows, m, r1, m, 13)):
        assert [t for t, _, _ in got] == [t for t, _, _ in want]
        for (_, i, o), (_, i_ref, o_ref) in zip(got, want):
            assert torch.equal(i, i_ref) and torch.equal(o, o_ref)
    monkeypatch.undo()
    # the restricted conv reads the dilated rows' features and gives the full conv's rows
    feats = torch.randn(m, 3, generator=torch.Generator().manual_seed(6))
    weight = torch.randn(27, 3, 4, generator=torch.Generator().manual_seed(7))
    full = pair_matmul(feats, weight, pairs, m, identity_tap=13)
    part = pair_matmul(feats[r1], weight, got, len(rows))
    torch.testing.assert_close(part, full[rows], rtol=1e-5, atol=1e-6)
    with pytest.raises(ValueError, match="outside in_rows"):
        subset.restrict(pairs, r1, m, rows, m, centre_tap=13)


def _dilate_reference(pairs, rows, m):
    keep = torch.zeros(m, dtype=torch.bool)
    keep[rows] = True
    grown = keep.clone()
    for _t, i, o in pairs:
        grown[i[keep[o]]] = True
    return grown.nonzero().view(-1)


def _restrict_reference(pairs, out_rows, m_out, in_rows, m_in, centre):
    pos_out, pos_in = subset.positions(out_rows, m_out), subset.positions(in_rows, m_in)
    out = []
    for t, i, o in pairs:
        sel = pos_out[o] >= 0
        if sel.any():
            out.append((t, pos_in[i[sel]], pos_out[o[sel]]))
    out.append((centre, pos_in[out_rows], torch.arange(len(out_rows))))
    return out
