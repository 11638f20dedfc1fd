"""Sparse convs against torch's dense conv3d / conv_transpose3d on small grids."""

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from integer_ros.errors import CloudFormatError
from integer_ros.model.sparse.conv import (
    CoordIndex,
    KernelCache,
    SparseBatchNorm,
    SparseConv3d,
    SparseConvTranspose3d,
    SparseTensor,
    cat_features,
    from_points,
    kernel_offsets,
    neighbour_table,
    relu,
    voxelize_fast,
)
from integer_ros.registration.preprocess import voxelize

SIDE = 8  # dense grid edge
C_IN, C_OUT = 8, 4  # C_IN >= 8: the pairs path is taken when asked for


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def random_coords(seed: int, lo: int, side: int = SIDE, batch: int = 2,
                  occupancy: float = 0.3) -> torch.Tensor:
    """``(M, 4)`` occupied voxels of a ``side**3`` grid starting at ``lo``, per batch item."""
    rng = np.random.default_rng(seed)
    rows = []
    for b in range(batch):
        occ = np.argwhere(rng.random((side,) * 3) < occupancy) + lo
        rows.append(np.concatenate([np.full((len(occ), 1), b), occ], axis=1))
    return torch.from_numpy(np.concatenate(rows)).long()


def to_dense(feats: torch.Tensor, coords: torch.Tensor, lo: int, side: int) -> torch.Tensor:
    """``(B, C, side, side, side)`` grid, zero where no voxel."""
    batch = int(coords[:, 0].max()) + 1
    dense = feats.new_zeros(batch, feats.shape[1], side, side, side)
    b, x, y, z = (coords - torch.tensor([0, lo, lo, lo])).T
    dense[b, :, x, y, z] = feats
    return dense


def read_dense(dense: torch.Tensor, coords: torch.Tensor, lo: int) -> torch.Tensor:
    b, x, y, z = (coords - torch.tensor([0, lo, lo, lo])).T
    return dense[b, :, x, y, z]  # (M, C)


def dense_conv_weight(w: torch.Tensor, k: int) -> torch.Tensor:
    """Sparse ``(k^3, C_in, C_out)`` -> conv3d ``(C_out, C_in, k, k, k)``."""
    return w.view(k, k, k, w.shape[1], w.shape[2]).permute(4, 3, 0, 1, 2)


def dense_tr_weight(w: torch.Tensor) -> torch.Tensor:
    """Sparse ``(27, C_in, C_out)`` -> conv_transpose3d ``(C_in, C_out, 3, 3, 3)``."""
    return w.view(3, 3, 3, w.shape[1], w.shape[2]).permute(3, 4, 0, 1, 2)


@pytest.fixture(params=[1, 2], ids=["1thread", "2threads"])
def torch_threads(request):
    """Both ways of the pair conv's sum: per-tap index_add_ (1 thread, or autograd), and
    the stacked CSR sum (2 threads, no autograd: the tests' no_grad passes)."""
    saved = torch.get_num_threads()
    torch.set_num_threads(request.param)
    yield request.param
    torch.set_num_threads(saved)


@pytest.mark.parametrize("algorithm", ["pairs", "table"])
@pytest.mark.parametrize("kernel_size,stride,lo", [(3, 1, -4), (5, 1, -4), (3, 2, -4),
                                                    (3, 1, -1001), (3, 2, -1000),
                                                    (1, 1, 0)])
def test_conv_matches_dense(kernel_size, stride, lo, algorithm, torch_threads):
    coords = random_coords(1, lo)
    feats = torch.randn(len(coords), C_IN, requires_grad=True)
    conv = SparseConv3d(C_IN, C_OUT, kernel_size, stride=stride, bias=True)
    with torch.no_grad():
        conv.bias.normal_()
    out = conv(SparseTensor(feats, coords, cache=KernelCache(algorithm)))

    dense_in = to_dense(feats.detach(), coords, lo, SIDE).requires_grad_(True)
    w_dense = conv.weight.detach().clone().requires_grad_(True)
    dense_out = F.conv3d(dense_in, dense_conv_weight(w_dense, kernel_size),
                         conv.bias.detach(), stride=stride,
                         padding=kernel_size // 2)
    if stride == 1:
        assert out.coords is coords and out.level == 0
        expected = read_dense(dense_out, coords, lo)
    else:
        coarse = coords.clone()
        coarse[:, 1:] = torch.div(coarse[:, 1:], 2, rounding_mode="floor")
        assert torch.equal(out.coords, torch.unique(coarse, dim=0)) and out.level == 1
        expected = read_dense(dense_out, out.coords, lo // 2)
    torch.testing.assert_close(out.feats, expected, atol=1e-5, rtol=1e-5)
    with torch.no_grad():  # inference takes the stacked sum at 2 threads
        again = conv(SparseTensor(feats.detach(), coords, cache=KernelCache(algorithm)))
    torch.testing.assert_close(again.feats, expected.detach(), atol=1e-5, rtol=1e-5)

    # gradients: same loss on both sides
    probe = torch.randn_like(expected)
    (out.feats * probe).sum().backward()
    (expected * probe).sum().backward()
    torch.testing.assert_close(conv.weight.grad, w_dense.grad, atol=1e-4, rtol=1e-5)
    torch.testing.assert_close(feats.grad, read_dense(dense_in.grad, coords, lo),
                               atol=1e-4, rtol=1e-5)


@pytest.mark.parametrize("algorithm", ["pairs", "table"])
@pytest.mark.parametrize("lo,independent", [(-4, False), (-4, True), (-1000, False)])
def test_transposed_conv_matches_dense(lo, independent, algorithm, torch_threads):
    fine = random_coords(2, lo)
    if independent:  # coarse voxels unrelated to the fine ones: lookups may miss the box
        coarse = random_coords(3, lo // 2, side=SIDE // 2, occupancy=0.5)
    else:
        coarse = fine.clone()
        coarse[:, 1:] = torch.div(coarse[:, 1:], 2, rounding_mode="floor")
        coarse = torch.unique(coarse, dim=0)
    target = SparseTensor(torch.zeros(len(fine), 1), fine, cache=KernelCache(algorithm))
    feats = torch.randn(len(coarse), C_IN, requires_grad=True)
    x = SparseTensor(feats, coarse, level=1, cache=target.cache)
    conv = SparseConvTranspose3d(C_IN, C_OUT)
    out = conv(x, target)
    assert out.coords is fine and out.level == 0

    dense_in = to_dense(feats.detach(), coarse, lo // 2, SIDE // 2).requires_grad_(True)
    w_dense = conv.weight.detach().clone().requires_grad_(True)
    dense_out = F.conv_transpose3d(dense_in, dense_tr_weight(w_dense), stride=2, padding=1,
                                   output_padding=1)
    assert dense_out.shape[-1] == SIDE
    expected = read_dense(dense_out, fine, lo)
    torch.testing.assert_close(out.feats, expected, atol=1e-5, rtol=1e-5)
    with torch.no_grad():  # inference takes the stacked sum at 2 threads
        again = conv(SparseTensor(feats.detach(), coarse, level=1, cache=target.cache), target)
    torch.testing.assert_close(again.feats, expected.detach(), atol=1e-5, rtol=1e-5)

    probe = torch.randn_like(expected)
    (out.feats * probe).sum().backward()
    (expected * probe).sum().backward()
    torch.testing.assert_close(conv.weight.grad, w_dense.grad, atol=1e-4, rtol=1e-5)
    torch.testing.assert_close(feats.grad, read_dense(dense_in.grad, coarse, lo // 2),
                               atol=1e-4, rtol=1e-5)


@pytest.mark.parametrize("radius", [1, 2])
def test_cube_search_matches_pointwise_lookup(radius):
    coords = random_coords(7, -3, side=6, batch=3, occupancy=0.5)
    index = CoordIndex(coords)
    offsets = kernel_offsets(2 * radius + 1)  # (K, 3)
    queries = coords[:, None].repeat(1, len(offsets), 1)
    queries[..., 1:] += offsets
    expected = index.find(queries)  # (M, K)
    found = index.find_cube(index.encode(coords), radius)
    assert torch.equal(found, expected) and (expected >= 0).any()
    half = index.find_cube(index.encode(coords), radius, half=True)
    assert torch.equal(half, expected[:, : len(offsets) // 2])


@pytest.mark.parametrize("algorithm", ["pairs", "table"])
def test_kernel_maps_are_built_once_per_level(algorithm):
    coords = random_coords(4, -4)
    x = SparseTensor(torch.randn(len(coords), C_IN), coords, cache=KernelCache(algorithm))
    a, b = SparseConv3d(C_IN, C_IN, 3), SparseConv3d(C_IN, C_IN, 3)
    y = a(x)
    built = x.cache.keys()
    assert all(key[0] == 0 for key in built)
    y = b(relu(y))
    assert y.cache is x.cache and x.cache.keys() == built  # nothing new for the 2nd conv
    assert neighbour_table(y, 3) is neighbour_table(x, 3)


def test_unknown_algorithm_is_refused():
    with pytest.raises(ValueError, match="algorithm"):
        KernelCache("fast")


def test_batchnorm_relu_and_cat():
    coords = random_coords(5, 0)
    x = SparseTensor(torch.randn(len(coords), C_IN), coords)
    bn = SparseBatchNorm(C_IN, momentum=0.05)
    y = relu(bn(x))
    assert (y.feats >= 0).all() and y.coords is coords
    z = cat_features(y, x)
    assert z.feats.shape == (len(coords), 2 * C_IN)
    other = SparseTensor(x.feats, coords.flip(0))
    with pytest.raises(ValueError, match="identical"):
        cat_features(x, other)


def test_from_points_matches_preprocess_voxelize():
    rng = np.random.default_rng(6)
    clouds = [rng.uniform(-5, 5, (500, 3)).astype(np.float32),
              rng.uniform(-2, 8, (300, 3)).astype(np.float32),
              np.zeros((0, 3), np.float32)]
    batch = from_points(clouds, 0.5)
    assert batch.tensor.feats.shape == (len(batch.tensor), 1)
    assert (batch.tensor.feats == 1).all()
    for i, pts in enumerate(clouds[:2]):
        ref_coords, ref_first, _ = voxelize(pts, 0.5)
        coords, first = voxelize_fast(pts, 0.5)
        np.testing.assert_array_equal(coords, ref_coords)
        np.testing.assert_array_equal(first, ref_first)
        rows = batch.tensor.coords[batch.offsets[i]:batch.offsets[i + 1]]
        assert (rows[:, 0] == i).all()
        np.testing.assert_array_equal(rows[:, 1:].numpy(), ref_coords)
        np.testing.assert_array_equal(batch.keypoints[i], pts[ref_first])
    parts = batch.split(batch.tensor.feats)
    assert [len(p) for p in parts] == [len(k) for k in batch.keypoints]
    assert len(parts[2]) == 0


def test_voxelize_keys_match_row_unique():
    """The packed-key voxelize gives np.unique(rows)'s voxels, first points and inverse."""
    rng = np.random.default_rng(8)
    clouds = [(rng.normal(size=(4000, 3)) * 40).astype(np.float32),
              rng.uniform(-1, 1, (50, 3)), np.array([[-3.2, 0.0, 7.0]]),
              np.array([[0.0, 0.0, 0.0], [1e12, 0.0, 0.0], [-1e12, 5.0, 5.0]])]  # > 2**62 box
    for pts in clouds:
        for v in (0.15, 0.3):
            q = np.floor(pts / v).astype(np.int64)
            ref = np.unique(q, axis=0, return_index=True, return_inverse=True)
            got = voxelize(pts, v)
            for r, g in zip(ref, got):
                np.testing.assert_array_equal(r.reshape(g.shape), g)
    assert [len(x) for x in voxelize(np.zeros((0, 3)), 0.3)] == [0, 0, 0]


def test_from_points_rejects_bad_clouds():
    with pytest.raises(CloudFormatError, match="NaN"):
        from_points([np.array([[0.0, np.nan, 1.0]], np.float32)], 0.3)
    with pytest.raises(CloudFormatError, match="shape"):
        from_points([np.zeros((4, 2), np.float32)], 0.3)


def per_tap_reference(index: CoordIndex, base: torch.Tensor, offsets: torch.Tensor,
                      taps) -> list:
    """``(tap, found, rows)`` of every non-empty tap, rows ascending: one lookup per tap."""
    pairs = []
    for t in taps:
        query = base.clone()
        query[:, 1:] += offsets[t]
        found = index.find(query)
        rows = (found >= 0).nonzero()[:, 0]
        if len(rows):
            pairs.append((t, found[rows], rows))
    return pairs


def assert_same_pairs(got, want):
    assert [t for t, _, _ in got] == [t for t, _, _ in want]
    for (_, i, o), (_, i_ref, o_ref) in zip(got, want):
        assert torch.equal(i, i_ref) and torch.equal(o, o_ref)


@pytest.mark.parametrize("shuffle", [False, True])
def test_pairs_are_the_per_tap_lookup_in_order(shuffle):
    """Same pairs in the same order as one dense lookup per tap: the convs sum as before."""
    from integer_ros.model.sparse.maps import (
        downsample_map,
        downsample_pairs,
        stride1_pairs,
        upsample_pairs,
    )

    coords = random_coords(8, -5, side=10, batch=2, occupancy=0.35)
    if shuffle:
        coords = coords[torch.randperm(len(coords), generator=torch.Generator().manual_seed(0))]
    x = SparseTensor(torch.zeros(len(coords), 1), coords)
    index = CoordIndex(coords)
    for k in (5, 3):  # k3 is read off the cached k5 hits
        half = k**3 // 2
        first = per_tap_reference(index, coords, kernel_offsets(k), range(half))
        want = first + [(2 * half - t, o, i) for t, i, o in first]
        assert_same_pairs(stride1_pairs(x, k), want)
    alone = SparseTensor(x.feats, coords)  # k3 searched directly: same pairs
    assert_same_pairs(stride1_pairs(alone, 3), stride1_pairs(x, 3))

    coarse_coords, _ = downsample_map(x, 3)
    anchor = coarse_coords.clone()
    anchor[:, 1:] *= 2
    assert_same_pairs(downsample_pairs(x, 3),
                      per_tap_reference(index, anchor, kernel_offsets(3), range(27)))

    coarse = SparseTensor(torch.zeros(len(coarse_coords), 1), coarse_coords, 1, x.cache)
    turned = upsample_pairs(coarse, x)  # the stride-2 pairs of x, turned around
    fresh = SparseTensor(x.feats, coords)  # no stride-2 maps cached: lookups instead
    looked_up = upsample_pairs(SparseTensor(coarse.feats, coarse_coords.clone(), 1,
                                            fresh.cache), fresh)
    assert_same_pairs(turned, looked_up)
    assert sum(len(o) for _, _, o in turned) == sum(len(o) for _, _, o in
                                                    downsample_pairs(x, 3))


def test_output_sum_adds_every_pair_once_in_tap_order():
    """The CSR of the stacked pair sum: row r reads its pairs of every tap, in list order."""
    from integer_ros.model.sparse.maps import Pairs

    pairs = Pairs([(0, torch.tensor([5, 6, 7]), torch.tensor([0, 2, 3])),
                   (4, torch.tensor([1, 2]), torch.tensor([2, 3])),
                   (9, torch.tensor([0]), torch.tensor([2]))])
    csr = pairs.output_sum(5)
    assert pairs.num_pairs() == 6 and csr.shape == (5, 6)
    assert csr.crow_indices().tolist() == [0, 1, 1, 4, 6, 6]
    assert csr.col_indices().tolist() == [0, 1, 3, 5, 2, 4]
    assert pairs.output_sum(5) is csr  # built once
    stacked = torch.arange(12.0).view(6, 2)
    want = torch.zeros(5, 2).index_add_(0, torch.tensor([0, 2, 3, 2, 3, 2]), stacked)
    assert torch.equal(csr @ stacked, want)


def test_output_sum_refuses_a_row_twice_in_one_tap():
    from integer_ros.model.sparse.maps import Pairs

    pairs = Pairs([(0, torch.tensor([1, 2]), torch.tensor([3, 3]))])
    with pytest.raises(ValueError, match="two pairs of one tap"):
        pairs.output_sum(4)
