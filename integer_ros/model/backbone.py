"""FCGF ResUNetBN2C backbone on :mod:`integer_ros.model.sparse.conv`, and feature extraction.

Layout (METHOD.md, "Backbone"; widths from :class:`~integer_ros.config.ModelConfig`,
defaults ``channels = (32, 64, 128, 256)``, ``tr_channels = (64, 64, 64, 128)``)::

    level 0  conv k5 in->c1, BN, block, ReLU ----------------------------- skip s1
    level 1  conv k3/2 c1->c2, BN, block, ReLU -------------------- skip s2    |
    level 2  conv k3/2 c2->c3, BN, block, ReLU ----------- skip s4    |        |
    level 3  conv k3/2 c3->c4, BN, block, ReLU                |       |        |
    level 2  tr-conv c4->t4, BN, block, ReLU, cat(., s4) <----+       |        |
    level 1  tr-conv c3+t4->t3, BN, block, ReLU, cat(., s2) <---------+        |
    level 0  tr-conv c2+t3->t2, BN, block, ReLU, cat(., s1) <------------------+
             conv k1 c1+t2->t1, ReLU; conv k1 t1->out (bias); L2 normalise
"""

from __future__ import annotations

from typing import Callable, Sequence

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from integer_ros.config import ModelConfig
from integer_ros.model.sparse import subset
from integer_ros.model.sparse.conv import (
    SparseBatchNorm,
    SparseConv3d,
    SparseConvTranspose3d,
    SparseTensor,
    VoxelBatch,
    cat_features,
    from_points,
    pair_matmul,
    relu,
)
from integer_ros.model.sparse.maps import stride1_pairs, upsample_pairs


def _relu_own(x: SparseTensor) -> SparseTensor:
    """ReLU of features that nothing else holds (a fresh conv/BN output).

    Without autograd it runs in place, saving an allocation and a pass per layer; the
    values are those of :func:`~integer_ros.model.sparse.conv.relu` either way.
    """
    return x.replace(x.feats.relu_()) if not torch.is_grad_enabled() else relu(x)


def _add_own(a: SparseTensor, b: SparseTensor) -> SparseTensor:
    """``a + b`` on ``a``'s voxels, in place into ``a`` (a fresh output) without autograd."""
    if not torch.is_grad_enabled():
        return a.replace(a.feats.add_(b.feats))
    return a.replace(a.feats + b.feats)


class ResBlock(nn.Module):
    """FCGF BasicBlock: conv-BN-ReLU-conv-BN, identity add, ReLU (k3, same width)."""

    def __init__(self, channels: int, bn_momentum: float) -> None:
        super().__init__()
        self.conv1 = SparseConv3d(channels, channels, 3)
        self.norm1 = SparseBatchNorm(channels, momentum=bn_momentum)
        self.conv2 = SparseConv3d(channels, channels, 3)
        self.norm2 = SparseBatchNorm(channels, momentum=bn_momentum)

    def forward(self, x: SparseTensor) -> SparseTensor:
        out = _relu_own(self.norm1(self.conv1(x)))
        out = self.norm2(self.conv2(out))
        return _relu_own(_add_own(out, x))


class _Stage(nn.Module):
    """conv (or transposed conv), BN, residual block; the caller applies ReLU/cat."""

    def __init__(self, conv: nn.Module, channels: int, bn_momentum: float) -> None:
        super().__init__()
        self.conv = conv
        self.norm = SparseBatchNorm(channels, momentum=bn_momentum)
        self.block = ResBlock(channels, bn_momentum)

    def forward(self, x: SparseTensor, out_like: SparseTensor | None = None) -> SparseTensor:
        y = self.conv(x) if out_like is None else self.conv(x, out_like)
        # the block already ends in ReLU; FCGF's extra ReLU after it is a no-op
        return self.block(self.norm(y))


class ResUNet(nn.Module):
    """FCGF ResUNetBN2C: sparse voxel features ``(M, out_channels)``, unit L2 norm."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        c1, c2, c3, c4 = cfg.channels
        t1, t2, t3, t4 = cfg.tr_channels
        m = cfg.bn_momentum
        self.in_channels = cfg.in_channels
        self.enc1 = _Stage(SparseConv3d(cfg.in_channels, c1, cfg.conv1_kernel_size), c1, m)
        self.enc2 = _Stage(SparseConv3d(c1, c2, 3, stride=2), c2, m)
        self.enc3 = _Stage(SparseConv3d(c2, c3, 3, stride=2), c3, m)
        self.enc4 = _Stage(SparseConv3d(c3, c4, 3, stride=2), c4, m)
        self.dec4 = _Stage(SparseConvTranspose3d(c4, t4), t4, m)
        self.dec3 = _Stage(SparseConvTranspose3d(c3 + t4, t3), t3, m)
        self.dec2 = _Stage(SparseConvTranspose3d(c2 + t3, t2), t2, m)
        self.conv1_tr = SparseConv3d(c1 + t2, t1, 1)
        self.final = SparseConv3d(t1, cfg.out_channels, 1, bias=True)

    def forward(self, x: SparseTensor) -> SparseTensor:
        """Level-0 tensor in (``in_channels`` wide), same voxels out."""
        s1, out = self._to_level1(x)
        out = cat_features(self.dec2(out, s1), s1)
        out = self.final(_relu_own(self.conv1_tr(out)))
        return out.replace(F.normalize(out.feats, dim=1))

    def features_at(self, x: SparseTensor, rows: torch.Tensor) -> torch.Tensor:
        """``forward(x).feats[rows]``: the descriptors of some voxels, ``(len(rows), D)``.

        ``rows`` are ascending indices into ``x``'s voxels.  In eval mode, without
        autograd, on the pairs path (CPU) the last level runs only where the output reads
        it (:mod:`~integer_ros.model.sparse.subset`): on a 20k-voxel scan with 2000 rows
        that level costs about half.  Otherwise (training, where batch norm needs every
        voxel, or the table path) the full forward, indexed.  The same values to float32
        rounding either way.
        """
        if (self.training or torch.is_grad_enabled() or not x.cache.use_pairs(x.feats.device)
                or len(x) == 0):
            return self.forward(x).feats.index_select(0, rows)
        s1, coarse = self._to_level1(x)
        return F.normalize(self._head_at(coarse, s1, rows), dim=1)

    def _to_level1(self, x: SparseTensor) -> tuple[SparseTensor, SparseTensor]:
        """The level-0 skip and the decoder's level-1 output (with its skip)."""
        s1 = self.enc1(x)
        s2 = self.enc2(s1)
        s4 = self.enc3(s2)
        s8 = self.enc4(s4)
        out = cat_features(self.dec4(s8, s4), s4)
        return s1, cat_features(self.dec3(out, s2), s2)

    def _head_at(self, coarse: SparseTensor, s1: SparseTensor, rows: torch.Tensor
                 ) -> torch.Tensor:
        """dec2 (transposed conv, BN, residual block), cat, conv1_tr and final at ``rows``
        only, unnormalised; inference on the pairs path."""
        m = len(s1)
        near = stride1_pairs(s1, 3)
        r1 = subset.dilate(near, rows, m)  # what the block's second conv reads
        r2 = subset.dilate(near, r1, m)  # what its first conv reads
        stage, block = self.dec2, self.dec2.block
        up = subset.restrict(upsample_pairs(coarse, s1), r2, m)
        y = pair_matmul(coarse.feats, stage.conv.weight, up, len(r2))
        if stage.conv.bias is not None:
            y = y + stage.conv.bias
        y = _bn(stage.norm, y)
        centre = 13  # the k3 kernel's centre tap
        h = pair_matmul(y, block.conv1.weight,
                        subset.restrict(near, r1, m, r2, m, centre), len(r1))
        h = _bn(block.norm1, h).relu_()
        out = pair_matmul(h, block.conv2.weight,
                          subset.restrict(near, rows, m, r1, m, centre), len(rows))
        out = _bn(block.norm2, out).add_(y.index_select(0, subset.positions(r2, m)[rows]))
        out = torch.cat([out.relu_(), s1.feats.index_select(0, rows)], dim=1)
        out = (out @ self.conv1_tr.weight[0]).relu_()
        return torch.addmm(self.final.bias, out, self.final.weight[0])


def _bn(norm: SparseBatchNorm, feats: torch.Tensor) -> torch.Tensor:
    """A sparse batch norm applied to bare features (eval mode: per row)."""
    return nn.BatchNorm1d.forward(norm, feats)


def _device_of(model: nn.Module, device: torch.device | str | None) -> torch.device:
    if device is not None:
        return torch.device(device)
    return next(model.parameters()).device


def forward_points(model: ResUNet, points_list: Sequence[np.ndarray], voxel_size: float,
                   device: torch.device | str | None = None
                   ) -> list[tuple[np.ndarray, torch.Tensor]]:
    """Run the model on a batch of clouds (with autograd; the model's mode is kept).

    Args:
        model: the backbone, already on ``device``.
        points_list: ``B`` clouds ``(N_i, 3)`` in metres.
        voxel_size: input voxel in metres.
        device: where to run; ``None`` uses the model's device.

    Returns:
        per cloud ``(keypoints (M_i, 3) float32, feats (M_i, D))``: one real point per
        occupied voxel and its feature.
    """
    batch = from_points(points_list, voxel_size, _device_of(model, device), model.in_channels)
    return forward_voxels(model, batch)


def forward_voxels(model: ResUNet, batch: VoxelBatch) -> list[tuple[np.ndarray, torch.Tensor]]:
    """:func:`forward_points` on clouds voxelised once with :func:`~integer_ros.model.sparse.conv.from_points`.

    Several models run on the same ``batch`` (teacher, student) share its kernel maps,
    which are built by the first one.
    """
    if len(batch.tensor) == 0:
        width = model.final.weight.shape[2]
        return [(kp, batch.tensor.feats.new_zeros(0, width)) for kp in batch.keypoints]
    feats = model(batch.tensor).feats  # (M, D)
    return list(zip(batch.keypoints, batch.split(feats)))


def extract_sampled(model: ResUNet, points: np.ndarray, voxel_size: float,
                    choose: Callable[[int], np.ndarray],
                    device: torch.device | str | None = None
                    ) -> tuple[np.ndarray, np.ndarray, torch.Tensor]:
    """Features of some voxels of one cloud for registration: eval mode, no autograd.

    Args:
        choose: given the voxel count ``M``, the ascending rows wanted.

    Returns:
        keypoints: ``(M, 3) float32``, one real point per occupied voxel.
        rows: ``(S,) int64``, what ``choose`` gave.
        feats: ``(S, D)`` unit-norm features of ``keypoints[rows]`` on ``device``, those of
            :func:`extract_features` (:meth:`ResUNet.features_at` computes only them).
    """
    model.eval()
    with torch.no_grad():
        batch = from_points([points], voxel_size, _device_of(model, device), model.in_channels)
        rows = np.asarray(choose(len(batch.tensor)), dtype=np.int64)
        if len(batch.tensor) == 0:
            return batch.keypoints[0], rows, batch.tensor.feats.new_zeros(
                0, model.final.weight.shape[2])
        index = torch.as_tensor(rows, device=batch.tensor.feats.device)
        return batch.keypoints[0], rows, model.features_at(batch.tensor, index)


def extract_features(model: ResUNet, points: np.ndarray, voxel_size: float,
                     device: torch.device | str | None = None
                     ) -> tuple[np.ndarray, torch.Tensor]:
    """Features of one cloud for registration: eval mode, no autograd.

    The model is left in eval mode.

    Returns:
        keypoints: ``(M, 3) float32``, one real point per occupied voxel.
        feats: ``(M, D)`` unit-norm features on ``device``.
    """
    model.eval()
    with torch.no_grad():
        ((keypoints, feats),) = forward_points(model, [points], voxel_size, device)
    return keypoints, feats
