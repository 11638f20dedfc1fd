"""Sparse voxel tensors and sparse 3-D convolutions in plain PyTorch.

A :class:`SparseTensor` holds features of the occupied voxels of a batch of clouds and
their integer coordinates ``[batch, x, y, z]`` at one *level* of the U-Net (level ``l``
has voxels ``2**l`` times the input voxel).  Convolutions follow the semantics of
``torch.nn.functional.conv3d`` evaluated only at occupied voxels (inputs are zero
elsewhere):

- stride 1, odd kernel ``k``, padding ``k // 2``: output voxels = input voxels;
- stride 2, kernel 3, padding 1: output voxels = the unique ``floor(c / 2)``;
- transposed, stride 2, kernel 3, padding 1, output_padding 1: output voxels are the
  given finer voxels (the encoder skip of that level).

A kernel map says which input row each output row reads through each kernel tap.  It is
kept as a neighbour table ``(M_out, K)`` whose missing entries point at an appended zero
row, and runs one of two ways:

- ``"table"``: gather ``(M_out, K * C_in)`` and one matmul; few large kernels (GPU);
- ``"pairs"``: per tap, gather the existing (input, output) pairs and matmul; the
  products go into their output rows by a scatter-add per tap (1 thread, training) or,
  stacked, by one sparse CSR product (inference at 2+ threads,
  :class:`~integer_ros.model.sparse.maps.Pairs`).
  LiDAR voxels have only ~30 % of their 27 neighbours, so on CPU this does a third of the
  work and ~4x less memory traffic than the table path.

Maps depend only on coordinates, so they are built once per forward pass and kept in a
:class:`KernelCache` shared by every tensor derived from the same input (METHOD.md,
"Backbone"); on the CPU compiled code builds them (:mod:`~integer_ros.model.sparse.kernels`).
"""

from __future__ import annotations

import math

import torch
from torch import nn

from integer_ros.model.sparse.maps import (
    Pairs,
    downsample_coords,
    downsample_map,
    downsample_pairs,
    neighbour_table,
    stride1_conv,
    stride1_pairs,
    upsample_map,
    upsample_pairs,
)
from integer_ros.model.sparse.tensor import (
    ALGORITHMS,
    CoordIndex,
    KernelCache,
    SparseTensor,
    VoxelBatch,
    _check_kernel,
    coord_index,
    from_points,
    kernel_offsets,
    voxelize_fast,
)

# The public names of the three sparse modules, importable from here.
__all__ = ["ALGORITHMS", "CoordIndex", "KernelCache", "Pairs", "SparseBatchNorm", "SparseConv3d",
           "SparseConvTranspose3d", "SparseTensor", "VoxelBatch", "cat_features", "coord_index",
           "downsample_coords", "downsample_map", "downsample_pairs", "from_points", "gather_matmul",
           "kernel_offsets", "neighbour_table", "pair_matmul", "relu", "stride1_conv", "stride1_pairs",
           "stride1_table_conv", "table_conv",
           "upsample_map", "upsample_pairs", "voxelize_fast"]

# Narrower inputs always take the table path (see SparseConv3d.forward).
_MIN_PAIR_CHANNELS = 8


class _PairMatmul(torch.autograd.Function):
    """``out[o] += feats[i] @ weight[tap]`` for every pair, plus an optional identity tap.

    Two ways to sum the per-pair products into their output rows (``stacked``, chosen by
    :func:`pair_matmul`; real KITTI scans, shipped widths, this 2-core CPU):

    - one ``index_add_`` per tap: a serial scatter. It stays at 1 thread, where the
      stacked way's CSR costs more to build than its product saves, and where autograd
      records: a training forward + backward of a pair took 660-686 ms this way and
      689-707 ms stacked at 2 threads (the backward scatters tap by tap either way);
    - the products of all taps stacked, then one sparse CSR product
      (:meth:`Pairs.output_sum`) that sums in parallel over the output rows: inference
      at 2 threads, where a forward with its maps built takes 140 ms instead of 150.
    """

    @staticmethod
    def forward(ctx, feats: torch.Tensor, weight: torch.Tensor,  # type: ignore[override]
                pairs: Pairs, m_out: int, identity_tap: int | None,
                stacked: bool) -> torch.Tensor:
        if stacked:
            out = _stacked_pair_sum(feats, weight, pairs, m_out)
            if identity_tap is not None:  # every row reads itself: one plain matmul
                out = torch.addmm(out, feats, weight[identity_tap])
        else:
            out = (feats @ weight[identity_tap] if identity_tap is not None
                   else feats.new_zeros(m_out, weight.shape[2]))
            if _row_adder(out) is _compiled_add:
                _compiled_taps(out, feats, weight, pairs)
            else:
                for tap, i, o in pairs:
                    out.index_add_(0, o, feats.index_select(0, i) @ weight[tap])
        ctx.save_for_backward(feats, weight)
        ctx.pairs, ctx.identity_tap = pairs, identity_tap
        return out

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, grad_out: torch.Tensor):  # type: ignore[override]
        feats, weight = ctx.saved_tensors
        need_feats, need_weight = ctx.needs_input_grad[:2]
        grad_feats = torch.zeros_like(feats) if need_feats else None
        grad_weight = torch.zeros_like(weight) if need_weight else None
        if ctx.identity_tap is not None:
            if need_feats:
                grad_feats = grad_out @ weight[ctx.identity_tap].T
            if need_weight:
                grad_weight[ctx.identity_tap] = feats.T @ grad_out
        add = _row_adder(grad_feats) if need_feats else None
        for tap, i, o in ctx.pairs:
            g = grad_out.index_select(0, o)  # (P, C_out): gathered once for both grads
            if need_feats:
                add(grad_feats, i, g @ weight[tap].T)
            if need_weight:
                grad_weight[tap] = feats.index_select(0, i).T @ g
        return grad_feats, grad_weight, None, None, None, None


def _torch_add(out: torch.Tensor, rows: torch.Tensor, src: torch.Tensor) -> None:
    out.index_add_(0, rows, src)


def _compiled_add(out: torch.Tensor, rows: torch.Tensor, src: torch.Tensor) -> None:
    from integer_ros.model.sparse import kernels

    kernels.add_rows(out.numpy(), rows.numpy(), src.contiguous().numpy())


def _compiled_taps(out: torch.Tensor, feats: torch.Tensor, weight: torch.Tensor,
                   pairs: Pairs) -> None:
    """``out[o] += feats[i] @ weight[tap]`` tap by tap: each tap's rows gathered into one
    buffer (:func:`kernels.gather_rows`), their product written into another and added by
    :func:`kernels.add_rows`: the sums of ``index_add_``, bit for bit, with the buffers
    and the numpy views of the rows made once per conv or per ``Pairs`` rather than once
    per tap (~530 taps a describe)."""
    from integer_ros.model.sparse import kernels

    if not pairs:
        return
    if not isinstance(pairs, Pairs):
        pairs = Pairs(pairs)
    rows = pairs.numpy_rows()
    taps = weight.unbind(0)
    most = max(len(o) for _, o in rows)
    gathered, buf = feats.new_empty(most, feats.shape[1]), out.new_empty(most, out.shape[1])
    src_np, gathered_np = feats.detach().contiguous().numpy(), gathered.numpy()
    buf_np, out_np = buf.numpy(), out.numpy()
    for (tap, _, _), (i, o) in zip(pairs, rows):
        n = len(o)
        kernels.gather_rows(src_np, i, gathered_np[:n])
        torch.mm(gathered[:n], taps[tap], out=buf[:n])
        kernels.add_rows(out_np, o, buf_np[:n])


def _row_adder(out: torch.Tensor):
    """How a tap's products are summed into ``out``'s rows: the compiled row add (the
    same sums as ``index_add_``, bit for bit) for a contiguous float32 CPU tensor where
    the compiled maps are in use, else ``index_add_``."""
    from integer_ros.model.sparse import kernels

    if (out.device.type == "cpu" and out.dtype == torch.float32 and out.is_contiguous()
            and kernels.default_backend() == "numba"):
        return _compiled_add
    return _torch_add


def _stacked_pair_sum(feats: torch.Tensor, weight: torch.Tensor, pairs: Pairs,
                      m_out: int) -> torch.Tensor:
    """The taps' products stacked ``(P, C_out)``, summed into ``(m_out, C_out)`` by CSR."""
    if not pairs:
        return feats.new_zeros(m_out, weight.shape[2])
    if not isinstance(pairs, Pairs):
        pairs = Pairs(pairs)
    stack = feats.new_empty(pairs.num_pairs(), weight.shape[2])
    start = 0
    for tap, i, _ in pairs:
        torch.mm(feats.index_select(0, i), weight[tap], out=stack[start:start + len(i)])
        start += len(i)
    return pairs.output_sum(m_out, stack.dtype) @ stack


def pair_matmul(feats: torch.Tensor, weight: torch.Tensor, pairs: Pairs, m_out: int,
                identity_tap: int | None = None) -> torch.Tensor:
    """Sparse conv over row pairs: ``(M_in, C_in)``, ``(K, C_in, C_out)`` -> ``(M_out, C_out)``.

    ``identity_tap`` names a tap where every output row reads its own input row (the
    centre of a stride-1 kernel), done as one plain matmul.  Without autograd and with
    2+ threads the taps are summed by one CSR product (see :class:`_PairMatmul`).
    """
    stacked = torch.get_num_threads() > 1 and not (
        torch.is_grad_enabled() and (feats.requires_grad or weight.requires_grad))
    return _PairMatmul.apply(feats, weight, pairs, m_out, identity_tap, stacked)


# --------------------------------------------------------------------------- gather-matmul

class _GatherMatmul(torch.autograd.Function):
    """``out = feats_pad[table].view(M_out, K*C_in) @ weight.view(K*C_in, C_out)``.

    The gathered matrix is the big tensor of a conv; it is rebuilt in backward instead of
    being kept, so training memory grows with features, not with ``K`` times features.
    """

    @staticmethod
    def forward(ctx, feats: torch.Tensor, weight: torch.Tensor,  # type: ignore[override]
                table: torch.Tensor) -> torch.Tensor:
        k, c_in, c_out = weight.shape
        padded = torch.cat([feats, feats.new_zeros(1, c_in)])  # (M_in + 1, C_in)
        cols = padded.index_select(0, table.reshape(-1)).view(len(table), k * c_in)
        ctx.save_for_backward(feats, weight, table)
        return cols @ weight.reshape(k * c_in, c_out)  # (M_out, C_out)

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, grad_out: torch.Tensor):  # type: ignore[override]
        feats, weight, table = ctx.saved_tensors
        k, c_in, c_out = weight.shape
        flat = table.reshape(-1)
        grad_feats = grad_weight = None
        if ctx.needs_input_grad[0]:
            g = (grad_out @ weight.reshape(k * c_in, c_out).T).view(-1, c_in)  # (M_out*K, C_in)
            grad_pad = feats.new_zeros(len(feats) + 1, c_in).index_add_(0, flat, g)
            grad_feats = grad_pad[:-1]
        if ctx.needs_input_grad[1]:
            padded = torch.cat([feats, feats.new_zeros(1, c_in)])
            cols = padded.index_select(0, flat).view(len(table), k * c_in)
            grad_weight = (cols.T @ grad_out).view(k, c_in, c_out)
        return grad_feats, grad_weight, None


def gather_matmul(feats: torch.Tensor, weight: torch.Tensor, table: torch.Tensor) -> torch.Tensor:
    """Sparse conv over a table: ``(M_in, C_in)``, ``(K, C_in, C_out)``, ``(M_out, K)``.

    Returns ``(M_out, C_out)``; table entries ``M_in`` read zeros.
    """
    return _GatherMatmul.apply(feats, weight, table)


def table_conv(feats: torch.Tensor, weight: torch.Tensor, table: torch.Tensor,
               cache: KernelCache) -> torch.Tensor:
    """:func:`gather_matmul`, compiled where nothing needs its gradient.

    On the CPU with the compiled maps (``cache.maps == "numba"``) and without autograd,
    :func:`~integer_ros.model.sparse.kernels.table_conv` sums each output row over its
    taps without gathering the table: the backbone's first conv (one input channel,
    125 taps) takes ~8 ms on a 20k-voxel scan instead of ~28 at 2 threads. Training and
    other devices take :func:`gather_matmul` (same values to float32 rounding).
    """
    if _compiled_inference(feats, weight, cache):
        from integer_ros.model.sparse import kernels

        return torch.from_numpy(kernels.table_conv(feats.numpy(), weight.detach().numpy(),
                                                   table.numpy()))
    return gather_matmul(feats, weight, table)


def _compiled_inference(feats: torch.Tensor, weight: torch.Tensor, cache: KernelCache) -> bool:
    """CPU float32 features, compiled maps and nothing that needs a gradient."""
    return (cache.maps == "numba" and feats.device.type == "cpu" and feats.dtype == torch.float32
            and not (torch.is_grad_enabled() and (feats.requires_grad or weight.requires_grad)))


def stride1_table_conv(x: SparseTensor, weight: torch.Tensor) -> torch.Tensor:
    """A stride-1 conv of ``x`` on the table path: ``(M, C_out)``.

    Where :func:`table_conv` would run compiled, the conv is computed straight from the
    level's keys (:func:`~integer_ros.model.sparse.maps.stride1_conv`) and the
    ``(M, k**3)`` neighbour table is never built: the first conv of a 20k-voxel scan
    (k5) saves the table's ~6 ms and ~20 MB. Otherwise :func:`table_conv` over
    :func:`~integer_ros.model.sparse.maps.neighbour_table`; the same values to float32
    rounding either way.
    """
    if _compiled_inference(x.feats, weight, x.cache):
        fused = stride1_conv(x, weight)
        if fused is not None:
            return fused
    k = round(weight.shape[0] ** (1 / 3))
    return table_conv(x.feats, weight, neighbour_table(x, k), x.cache)


def _init_weight(weight: torch.Tensor) -> None:
    # FCGF: Kaiming normal, fan_out, ReLU gain; fan_out of one tap set = K * C_out
    k, _, c_out = weight.shape
    nn.init.normal_(weight, std=math.sqrt(2.0 / (k * c_out)))


# --------------------------------------------------------------------------- modules

class SparseConv3d(nn.Module):
    """Sparse conv, stride 1 (odd ``k``) or 2 (``k = 3``), weights ``(k**3, C_in, C_out)``."""

    def __init__(self, in_channels: int, out_channels: int, kernel_size: int,
                 stride: int = 1, bias: bool = False) -> None:
        super().__init__()
        _check_kernel(kernel_size)
        if stride not in (1, 2):
            raise ValueError(f"stride must be 1 or 2, got {stride}")
        if stride == 2 and kernel_size != 3:
            raise ValueError("a stride-2 sparse conv needs kernel_size 3")
        self.kernel_size, self.stride = kernel_size, stride
        self.weight = nn.Parameter(torch.empty(kernel_size**3, in_channels, out_channels))
        self.bias = nn.Parameter(torch.zeros(out_channels)) if bias else None
        _init_weight(self.weight.data)

    def forward(self, x: SparseTensor) -> SparseTensor:
        """Features at the same voxels (stride 1) or the coarser ones (stride 2)."""
        k = self.kernel_size
        # a few input channels (the ones of the first conv): the table is small and one
        # matmul beats k**3 tiny ones
        pairs = x.cache.use_pairs(x.feats.device) and self.weight.shape[1] >= _MIN_PAIR_CHANNELS
        if self.stride == 2:
            if pairs:  # the pairs path needs no table
                coords = downsample_coords(x, k)
                feats = pair_matmul(x.feats, self.weight, downsample_pairs(x, k), len(coords))
            else:
                coords, table = downsample_map(x, k)
                feats = table_conv(x.feats, self.weight, table, x.cache)
            out = SparseTensor(feats, coords, x.level + 1, x.cache)
        elif k == 1:
            out = x.replace(x.feats @ self.weight[0])
        elif pairs:
            out = x.replace(pair_matmul(x.feats, self.weight, stride1_pairs(x, k), len(x),
                                        identity_tap=k**3 // 2))
        else:
            out = x.replace(stride1_table_conv(x, self.weight))
        if self.bias is None:
            return out
        # the conv output is fresh: without autograd the bias goes in place
        return out.replace(out.feats.add_(self.bias) if not torch.is_grad_enabled()
                           else out.feats + self.bias)

    def extra_repr(self) -> str:
        k, c_in, c_out = self.weight.shape
        return (f"{c_in}, {c_out}, kernel_size={self.kernel_size}, stride={self.stride}, "
                f"bias={self.bias is not None}")


class SparseConvTranspose3d(nn.Module):
    """Stride-2 k3 transposed sparse conv onto given finer voxels.

    Equals ``conv_transpose3d(stride=2, padding=1, output_padding=1)`` read at those
    voxels; weights ``(27, C_in, C_out)`` with tap ``kx * 9 + ky * 3 + kz``.
    """

    def __init__(self, in_channels: int, out_channels: int, kernel_size: int = 3,
                 stride: int = 2, bias: bool = False) -> None:
        super().__init__()
        if kernel_size != 3 or stride != 2:
            raise ValueError("only kernel_size=3, stride=2 transposed convs are supported")
        self.weight = nn.Parameter(torch.empty(27, in_channels, out_channels))
        self.bias = nn.Parameter(torch.zeros(out_channels)) if bias else None
        _init_weight(self.weight.data)

    def forward(self, x: SparseTensor, out_like: SparseTensor) -> SparseTensor:
        """Features of coarse ``x`` written onto the voxels of ``out_like`` (one level finer)."""
        if out_like.level != x.level - 1 or out_like.cache is not x.cache:
            raise ValueError("transposed conv target must be the finer level of the same pass")
        if x.cache.use_pairs(x.feats.device):
            feats = pair_matmul(x.feats, self.weight, upsample_pairs(x, out_like),
                                len(out_like))
        else:
            feats = self._by_parity_groups(x, out_like)
        if self.bias is not None:
            feats = feats + self.bias
        return out_like.replace(feats)

    def _by_parity_groups(self, x: SparseTensor, out_like: SparseTensor) -> torch.Tensor:
        """Table path: one gather-matmul per parity group, rows put back in order."""
        parts, rows = [], []
        for g_rows, taps, table in upsample_map(x, out_like):
            parts.append(gather_matmul(x.feats, self.weight.index_select(0, taps), table))
            rows.append(g_rows)
        if not parts:
            return x.feats.new_zeros(0, self.weight.shape[2])
        order = torch.cat(rows)
        inverse = torch.empty_like(order)
        inverse[order] = torch.arange(len(order), device=order.device)
        return torch.cat(parts).index_select(0, inverse)

    def extra_repr(self) -> str:
        _, c_in, c_out = self.weight.shape
        return f"{c_in}, {c_out}, kernel_size=3, stride=2, bias={self.bias is not None}"


class SparseBatchNorm(nn.BatchNorm1d):
    """BatchNorm1d over all voxels of the batch."""

    def forward(self, x: SparseTensor) -> SparseTensor:  # type: ignore[override]
        return x.replace(super().forward(x.feats))


def relu(x: SparseTensor) -> SparseTensor:
    """Element-wise ReLU of the features."""
    return x.replace(torch.relu(x.feats))


def cat_features(a: SparseTensor, b: SparseTensor) -> SparseTensor:
    """``[a.feats, b.feats]`` on the voxels both tensors share (coords must be identical)."""
    if a.coords is not b.coords and not torch.equal(a.coords, b.coords):
        raise ValueError("cat_features needs tensors on identical coordinates")
    return a.replace(torch.cat([a.feats, b.feats], dim=1))


# --------------------------------------------------------------------------- input
