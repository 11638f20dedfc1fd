"""The compiled (numba) maps and voxelisation against the PyTorch builders they replace.

Same voxels, same pairs in the same order, same CSR sums: so a conv through either gives
bit-identical features and gradients.
"""

import numpy as np
import pytest
import torch

from integer_ros.config import ModelConfig
from integer_ros.model import backbone
from integer_ros.model.sparse import kernels, maps
from integer_ros.model.sparse.conv import (
    KernelCache,
    SparseConv3d,
    SparseConvTranspose3d,
    SparseTensor,
    from_points,
    voxelize_fast,
)
from integer_ros.registration.preprocess import voxel_key

pytestmark = [pytest.mark.usefixtures("one_torch_thread"),
              pytest.mark.skipif(kernels.VERSION is None, reason="numba is not installed")]

VOXEL = 0.3


def lidar_like(seed: int, n: int = 6000) -> np.ndarray:
    """``(n, 3) float32``: a ground plane, a wall and scattered points, negative coords too."""
    rng = np.random.default_rng(seed)
    k = n // 3
    ground = np.c_[rng.uniform(-20, 20, (k, 2)), rng.normal(-1.7, 0.05, k)]
    wall = np.c_[rng.uniform(-20, 20, k), np.full(k, 6.0), rng.uniform(-1.7, 3, k)]
    rest = rng.normal(0, 8, (n - 2 * k, 3))
    return np.concatenate([ground, wall, rest]).astype(np.float32)


def real_scan(shared_data):
    path = shared_data / "kitti_real_11" / "velodyne" / "000000.bin"
    if not path.is_file():
        pytest.skip(f"{path} absent (see ../shared/data/README.md)")
    return np.fromfile(path, np.float32).reshape(-1, 4)[:, :3]


def levels(points: list[np.ndarray], backend: str) -> list[SparseTensor]:
    """Level 0..3 tensors of a batch, each level made by the stride-2 conv's coordinates."""
    x = from_points(points, VOXEL, maps=backend).tensor
    out = [x]
    for _ in range(3):
        cur = out[-1]
        coarse = maps.downsample_coords(cur, 3)
        out.append(SparseTensor(torch.zeros(len(coarse), 1), coarse, cur.level + 1, cur.cache))
    return out


def assert_same_pairs(got, want):
    assert [t for t, _, _ in got] == [t for t, _, _ in want]
    for (_, i, o), (_, i_ref, o_ref) in zip(got, want):
        assert torch.equal(i, i_ref) and torch.equal(o, o_ref)


def assert_same_csr(a, b):
    assert torch.equal(a.crow_indices(), b.crow_indices())
    assert torch.equal(a.col_indices(), b.col_indices()) and a.shape == b.shape


def assert_same_maps(compiled: list[SparseTensor], reference: list[SparseTensor]):
    for level, (x, ref) in enumerate(zip(compiled, reference)):
        assert torch.equal(x.coords, ref.coords)
        for k in ((5, 3) if level == 0 else (3,)):
            assert torch.equal(maps.neighbour_table(x, k), maps.neighbour_table(ref, k))
            assert_same_pairs(maps.stride1_pairs(x, k), maps.stride1_pairs(ref, k))
        assert_same_csr(maps.stride1_pairs(x, 3).output_sum(len(x)),
                        maps.stride1_pairs(ref, 3).output_sum(len(x)))
        if level == 3:
            continue
        for got, want in zip(maps.downsample_map(x, 3), maps.downsample_map(ref, 3)):
            assert torch.equal(got, want)
        down, down_ref = maps.downsample_pairs(x, 3), maps.downsample_pairs(ref, 3)
        assert_same_pairs(down, down_ref)
        m_out = len(compiled[level + 1])
        assert_same_csr(down.output_sum(m_out), down_ref.output_sum(m_out))
        up = maps.upsample_pairs(compiled[level + 1], x)
        up_ref = maps.upsample_pairs(reference[level + 1], ref)
        assert_same_pairs(up, up_ref)
        assert_same_csr(up.output_sum(len(x)), up_ref.output_sum(len(x)))
        assert up.compiled and not up_ref.compiled


@pytest.mark.parametrize("seeds", [(0,), (1, 2, 3)], ids=["one", "batch"])
def test_maps_equal_the_pytorch_builders(seeds):
    clouds = [lidar_like(s) for s in seeds]
    compiled, reference = levels(clouds, "numba"), levels(clouds, "torch")
    assert compiled[0].cache.maps == "numba" and reference[0].cache.maps == "torch"
    assert compiled[0].cache.peek((0, 0, "level"))  # the compiled builders ran
    assert_same_maps(compiled, reference)


def test_maps_of_a_real_scan_equal_the_pytorch_builders(shared_data):
    scan = real_scan(shared_data)
    compiled, reference = levels([scan], "numba"), levels([scan], "torch")
    assert len(compiled[0]) > 15_000
    assert_same_maps(compiled, reference)


def test_voxelisation_equals_numpy_unique(shared_data):
    rng = np.random.default_rng(5)
    clouds = [lidar_like(4), rng.uniform(-1, 1, (50, 3)), np.array([[-3.2, 0.0, 7.0]]),
              np.repeat(rng.normal(0, 3, (40, 3)), 5, axis=0)]  # many points per voxel
    path = shared_data / "kitti_real_11" / "velodyne" / "000003.bin"
    if path.is_file():
        clouds.append(np.fromfile(path, np.float32).reshape(-1, 4)[:, :3])
    for pts in clouds:
        for v in (0.15, 0.3):
            for got, want in zip(voxelize_fast(pts, v, "numba"), voxelize_fast(pts, v, "torch")):
                np.testing.assert_array_equal(got, want)
    wide = np.floor(np.array([[0.0, 0.0, 0.0], [1e12, 0.0, 0.0], [-1e12, 5.0, 5.0]]) / 0.3)
    np.testing.assert_array_equal(kernels.voxel_key(wide.astype(np.int64)),
                                  voxel_key(wide.astype(np.int64)))
    huge = np.array([[0, 0, 0], [10**17, 10**17, 0]])  # a box of more than 2**62 cells
    assert kernels.voxel_key(huge) is None and voxel_key(huge) is None


def test_unsorted_coordinates_take_the_pytorch_builders():
    x = from_points([lidar_like(6)], VOXEL, maps="numba").tensor
    perm = torch.randperm(len(x), generator=torch.Generator().manual_seed(0))
    shuffled = SparseTensor(x.feats, x.coords[perm], cache=KernelCache(maps="numba"))
    reference = SparseTensor(x.feats, x.coords[perm], cache=KernelCache(maps="torch"))
    assert_same_pairs(maps.stride1_pairs(shuffled, 3), maps.stride1_pairs(reference, 3))
    assert shuffled.cache.peek((0, 0, "level")) is False  # compiled index refused


@pytest.mark.parametrize("kind", ["k3", "k5", "down", "up"])
def test_conv_features_and_gradients_are_bit_identical(kind):
    """Values and gradients of a conv through the compiled maps equal the PyTorch maps'."""
    torch.manual_seed(0)
    k = 5 if kind == "k5" else 3
    conv = (SparseConvTranspose3d(8, 6) if kind == "up" else
            SparseConv3d(8, 6, k, stride=2 if kind == "down" else 1))
    results = []
    for backend in ("numba", "torch"):
        lv = levels([lidar_like(7)], backend)
        src = lv[1] if kind == "up" else lv[0]
        feats = torch.randn(len(src), 8, generator=torch.Generator().manual_seed(1),
                            requires_grad=True)
        x = SparseTensor(feats, src.coords, src.level, src.cache)
        out = conv(x, lv[0]) if kind == "up" else conv(x)
        probe = torch.randn(out.feats.shape, generator=torch.Generator().manual_seed(2))
        grads = torch.autograd.grad((out.feats * probe).sum(), [feats, conv.weight])
        results.append((out.feats.detach(), *grads))
    for got, want in zip(*results):
        assert torch.equal(got, want)


def test_compiled_gather_is_index_select_into_a_kept_buffer():
    """kernels.gather_rows copies the rows index_select takes, repeats and all, into the
    head of a larger buffer and leaves the rest of it alone."""
    from integer_ros.model.sparse import kernels

    rng = np.random.default_rng(3)
    src = rng.normal(size=(50, 7)).astype(np.float32)
    rows = rng.integers(0, 50, 120).astype(np.int64)
    buf = np.full((200, 7), -1.0, np.float32)
    kernels.gather_rows(src, rows, buf[:120])
    want = torch.from_numpy(src).index_select(0, torch.from_numpy(rows)).numpy()
    assert np.array_equal(buf[:120], want) and (buf[120:] == -1.0).all()


@pytest.mark.parametrize("kind", ["k3", "down", "up"])
@pytest.mark.parametrize("grad", [True, False])
def test_compiled_row_add_is_index_add_bit_for_bit(kind, grad, monkeypatch):
    """The taps' products summed by kernels.add_rows give index_add_'s values and
    gradients exactly (the same additions in the same order), in training and inference."""
    from integer_ros.model.sparse import conv as conv_mod

    assert conv_mod._row_adder(torch.zeros(2, 2)) is conv_mod._compiled_add
    assert conv_mod._row_adder(torch.zeros(2, 2, dtype=torch.float64)) is conv_mod._torch_add
    torch.manual_seed(0)
    conv = SparseConvTranspose3d(8, 6) if kind == "up" else SparseConv3d(
        8, 6, 3, stride=2 if kind == "down" else 1)
    lv = levels([lidar_like(5)], "numba")
    src = lv[1] if kind == "up" else lv[0]
    results = []
    for adder in (None, conv_mod._torch_add):
        if adder is not None:
            monkeypatch.setattr(conv_mod, "_row_adder", lambda out: adder)
        feats = torch.randn(len(src), 8, generator=torch.Generator().manual_seed(1),
                            requires_grad=grad)
        x = SparseTensor(feats, src.coords, src.level, src.cache)
        with torch.set_grad_enabled(grad):
            out = conv(x, lv[0]) if kind == "up" else conv(x)
        if grad:
            probe = torch.randn(out.feats.shape, generator=torch.Generator().manual_seed(2))
            results.append((out.feats.detach(), *torch.autograd.grad(
                (out.feats * probe).sum(), [feats, conv.weight])))
        else:
            results.append((out.feats,))
    for got, want in zip(*results):
        assert torch.equal(got, want)


@pytest.mark.parametrize("kind", ["k5", "k3", "down"])
@pytest.mark.parametrize("c_in", [1, 3])
def test_table_conv_equals_gather_matmul(kind, c_in):
    """The compiled table conv (few input channels, no autograd) gives gather_matmul's
    values to float32 rounding; with autograd the conv takes gather_matmul itself, so its
    values and gradients are the PyTorch ones exactly."""
    from integer_ros.model.sparse.conv import gather_matmul

    torch.manual_seed(0)
    conv = SparseConv3d(c_in, 6, 5 if kind == "k5" else 3, stride=2 if kind == "down" else 1)
    x0 = levels([lidar_like(3)], "numba")[0]
    feats = torch.randn(len(x0), c_in, generator=torch.Generator().manual_seed(1))
    x = SparseTensor(feats, x0.coords, x0.level, x0.cache)
    if kind == "down":
        _, table = maps.downsample_map(x, 3)
    else:
        table = maps.neighbour_table(x, conv.kernel_size)
    want = gather_matmul(feats, conv.weight.detach(), table)
    with torch.no_grad():
        got = conv(x).feats
    assert got.shape == want.shape and not torch.equal(got, torch.zeros_like(got))
    torch.testing.assert_close(got, want, rtol=1e-5, atol=1e-5)
    # autograd: the PyTorch path, bit for bit, gradients included
    leaf = feats.clone().requires_grad_(True)
    out = conv(SparseTensor(leaf, x0.coords, x0.level, x0.cache)).feats
    assert torch.equal(out.detach(), want)
    probe = torch.randn(out.shape, generator=torch.Generator().manual_seed(2))
    g_feats, g_weight = torch.autograd.grad((out * probe).sum(), [leaf, conv.weight])
    leaf_ref = feats.clone().requires_grad_(True)
    weight_ref = conv.weight.detach().clone().requires_grad_(True)
    ref = gather_matmul(leaf_ref, weight_ref, table)
    g_ref = torch.autograd.grad((ref * probe).sum(), [leaf_ref, weight_ref])
    assert torch.equal(g_feats, g_ref[0]) and torch.equal(g_weight, g_ref[1])


@pytest.mark.parametrize("kernel_size", [3, 5])
@pytest.mark.parametrize("threads", [1, 2])
def test_stride1_conv_from_keys_equals_the_table_conv(kernel_size, threads):
    """The first conv straight from a level's keys: the table conv's values (same taps,
    same order per row) at any thread count, and no neighbour table is built."""
    x0 = levels([lidar_like(5)], "numba")[0]
    feats = torch.randn(len(x0), 2, generator=torch.Generator().manual_seed(3))
    x = SparseTensor(feats, x0.coords, x0.level, x0.cache)
    weight = torch.randn(kernel_size**3, 2, 5, generator=torch.Generator().manual_seed(4))
    saved = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        got = maps.stride1_conv(x, weight)
    finally:
        torch.set_num_threads(saved)
    assert (0, kernel_size, "s1") not in x.cache.keys()
    want = torch.from_numpy(kernels.table_conv(feats.numpy(), weight.numpy(),
                                               maps.neighbour_table(x, kernel_size).numpy()))
    assert torch.equal(got, want)
    with pytest.raises(ValueError, match="do not fit"):
        kernels.stride1_conv(np.arange(4, dtype=np.int64), 10, 3, 1,
                             np.ones((4, 1), np.float32), np.ones((125, 1, 2), np.float32))


def test_first_conv_in_inference_builds_no_table():
    """Without autograd the k5 conv runs from the keys; with it, on the table (training)."""
    conv = SparseConv3d(1, 4, 5)
    x = levels([lidar_like(6)], "numba")[0]
    x = x.replace(torch.ones(len(x), 1))
    with torch.no_grad():
        fast = conv(x).feats
    assert (0, 5, "s1") not in x.cache.keys()
    slow = conv(x).feats
    assert (0, 5, "s1") in x.cache.keys()
    torch.testing.assert_close(fast, slow.detach(), rtol=1e-5, atol=1e-5)


def test_table_conv_refuses_shapes_that_do_not_fit():
    with pytest.raises(ValueError, match="do not fit"):
        kernels.table_conv(np.ones((3, 2), np.float32), np.ones((4, 1, 5), np.float32),
                           np.zeros((3, 4), np.int64))


@pytest.mark.parametrize("threads", [1, 2])
def test_backbone_features_equal_the_pytorch_path(shared_data, threads):
    """The whole ResUNet (both ways of the pair sum) on a real scan, compiled vs PyTorch:
    the maps are identical, the compiled first conv sums its taps in another order, so
    the features agree to float32 rounding."""
    scan = real_scan(shared_data)
    torch.manual_seed(0)
    model = backbone.ResUNet(ModelConfig(channels=(16, 16, 32, 32),
                                         tr_channels=(16, 16, 16, 32))).eval()
    saved = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        with torch.no_grad():
            feats = [model(from_points([scan], VOXEL, maps=b).tensor).feats
                     for b in ("numba", "torch")]
    finally:
        torch.set_num_threads(saved)
    torch.testing.assert_close(feats[0], feats[1], rtol=1e-4, atol=2e-5)


def test_compiled_sum_refuses_a_row_twice_in_one_tap():
    pairs = maps.Pairs([(0, torch.tensor([1, 2]), torch.tensor([3, 3]))], compiled=True)
    with pytest.raises(ValueError, match="two pairs of one tap"):
        pairs.output_sum(4)


def test_backend_choice(monkeypatch):
    monkeypatch.setenv(kernels.ENV, "torch")
    assert KernelCache().maps == "torch"
    monkeypatch.setenv(kernels.ENV, "")
    assert KernelCache().maps == "numba"
    with pytest.raises(ValueError, match="maps backend"):
        KernelCache(maps="fast")


def test_warm_up_runs_every_kernel():
    from integer_ros.registration.sc2pcr import bits, consensus_kernel

    kernels.warm_up()
    bits.warm_up()
    consensus_kernel.warm_up()
    assert kernels._cube_pairs.signatures and kernels._csr.signatures
    assert kernels._table_conv.signatures and kernels._stride1_conv.signatures
    assert kernels._restrict.signatures and kernels._grow.signatures
    assert bits._second_order_top.signatures and bits._pack_columns.signatures
    assert consensus_kernel._consensus.signatures


def test_compiled_loops_leave_torch_on_its_thread_count():
    """numba's OpenMP pool shares torch's libgomp; starting it (the first parallel kernel
    of a process) must not move torch's thread count, that model.num_threads set."""
    import subprocess
    import sys

    code = (
        "import numpy as np, torch\n"
        "torch.set_num_threads(1)\n"
        "from integer_ros.model.sparse import kernels\n"
        "f = np.ones((4, 3), np.float32); w = np.ones((2, 3, 5), np.float32)\n"
        "t = np.array([[0, 1], [2, 4], [3, 4], [4, 4]], np.int64)\n"
        "out = kernels.table_conv(f, w, t)\n"
        "assert out.shape == (4, 5), out.shape\n"
        "print(torch.get_num_threads())\n")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=300)
    assert res.returncode == 0, res.stderr
    assert res.stdout.split()[-1] == "1"
