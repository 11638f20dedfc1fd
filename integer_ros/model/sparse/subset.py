"""Kernel maps restricted to some voxels: a conv's output at a subset of its rows only.

Registration reads the descriptors of a few thousand sampled voxels of a scan, not of all
of them.  The last level of the U-Net (a transposed conv and a residual block of two k3
convs at full resolution) only needs its outputs where they are read: the block's second
conv at the sampled voxels ``R0``, its first conv at ``R1`` (``R0`` and their neighbours),
the transposed conv at ``R2`` (``R1`` and their neighbours).  On a 20k-voxel KITTI scan
with 2000 samples ``R1`` holds ~52 % of the voxels and ``R2`` ~75 %.

Rows are int64 tensors of indices into a level's voxels, ascending.  The restricted pairs
keep the full pairs' order (per tap, output rows ascending), so each output row sums its
taps in the order of the full conv's stacked sum (2+ threads; at 1 thread that conv adds
its centre tap first: the same values to float32 rounding).  The pairs are filtered in compiled code
(:func:`~integer_ros.model.sparse.kernels.restrict`); pairs on another device than the
CPU are filtered by PyTorch.
"""

from __future__ import annotations

import torch

from integer_ros.model.sparse import kernels
from integer_ros.model.sparse.maps import Pairs


def positions(rows: torch.Tensor, m: int) -> torch.Tensor:
    """``(m,)`` int64: the position of each voxel in ``rows``, -1 for those not in it."""
    pos = torch.full((m,), -1, dtype=torch.int64, device=rows.device)
    pos[rows] = torch.arange(len(rows), device=rows.device)
    return pos


def _check_read(ins: torch.Tensor) -> None:
    if bool((ins < 0).any()):
        raise ValueError("restricted conv: a kept output reads an input outside in_rows")


def _compiled(pairs: Pairs, rows: torch.Tensor) -> bool:
    return kernels.VERSION is not None and rows.device.type == "cpu" and all(
        o.device.type == "cpu" for _, _, o in pairs)


def dilate(pairs: Pairs, rows: torch.Tensor, m: int) -> torch.Tensor:
    """``rows`` and every voxel that one of them reads through ``pairs`` (a stride-1
    conv's pairs, centre excluded), ascending."""
    keep = torch.zeros(m, dtype=torch.bool, device=rows.device)
    keep[rows] = True
    if _compiled(pairs, rows):
        _, _, ins, outs = pairs.flat()
        return torch.from_numpy(kernels.grow(ins, outs, keep.numpy()).nonzero()[0])
    grown = keep.clone()
    for _tap, i, o in pairs:
        grown[i[keep[o]]] = True
    return grown.nonzero().view(-1)


def restrict(pairs: Pairs, out_rows: torch.Tensor, m_out: int,
             in_rows: torch.Tensor | None = None, m_in: int = 0,
             centre_tap: int | None = None) -> Pairs:
    """The pairs of a conv whose output is wanted at ``out_rows`` only.

    Args:
        pairs: the conv's full pairs (output rows in ``range(m_out)``).
        out_rows: ascending output rows to keep; they become rows ``0..len - 1``.
        m_out: the full output's row count.
        in_rows: where the input is given as the rows ``in_rows`` of the full input
            (``m_in`` rows), the input rows renumbered to positions in it; every input
            that a kept output reads must be in it. None: the input is the full one.
        centre_tap: the tap of a stride-1 conv where each row reads itself (left out of
            ``pairs``, a plain matmul of the full conv): added as the last entry, since
            ``out_rows`` read their own rows of ``in_rows``.

    Returns:
        the restricted pairs (their CSR is built on first use, as the full ones').

    Raises:
        ValueError: an output of ``out_rows`` reads an input outside ``in_rows``.
    """
    pos_out = positions(out_rows, m_out)
    pos_in = positions(in_rows, m_in) if in_rows is not None else None
    if _compiled(pairs, out_rows):
        taps, counts, ins, outs = pairs.flat()
        kept, new_in, new_out = kernels.restrict(
            counts, ins, outs, pos_out.numpy(), None if pos_in is None else pos_in.numpy())
        n = kept.tolist()
        entries = [(t, i, o) for t, i, o, c in zip(
            taps, torch.from_numpy(new_in).split(n), torch.from_numpy(new_out).split(n), n) if c]
    else:
        entries = []
        for tap, i, o in pairs:
            where = pos_out[o]
            sel = where >= 0
            ins_t = i[sel] if pos_in is None else pos_in[i[sel]]
            _check_read(ins_t)
            if len(ins_t):
                entries.append((tap, ins_t, where[sel]))
    if centre_tap is not None and len(out_rows):
        ins_c = out_rows if pos_in is None else pos_in[out_rows]
        _check_read(ins_c)
        entries.append((centre_tap, ins_c, torch.arange(len(out_rows), device=out_rows.device)))
    return Pairs(entries, compiled=pairs.compiled and _compiled(pairs, out_rows))


__all__ = ["dilate", "positions", "restrict"]
