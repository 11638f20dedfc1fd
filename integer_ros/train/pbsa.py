"""Per-Batch Self-Adaption (PBSA, FGCM pass 1 -> phi).

The teacher's first FGC pass leaves *hard samples*: matches that SC2-PCR rejects although
their correspondence feature sits closer to A+ than to A-.  A few InfoNCE steps on a
deep copy of the teacher push them away from A+ (and pull the found inliers towards
it); the copy, phi, is specific to this batch, mines the pseudo-labels in pass 2 and is
then dropped.  The teacher itself is never changed here.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from integer_ros.train import distributed
from integer_ros.train.config import PBSAConfig
from integer_ros.train.fgc import FGCResult
from integer_ros.train.losses import anchor_push_loss


@dataclass
class PassInput:
    """What one pair contributes to an FGC pass."""

    points: tuple[np.ndarray, np.ndarray]  # dense P, Q given to the network
    sample_p: torch.Tensor  # (N,) keypoint rows of P used by FGC
    sample_q: torch.Tensor  # (M,) keypoint rows of Q


def _choice(n: int, k: int, gen: torch.Generator) -> torch.Tensor:
    return torch.randperm(n, generator=gen)[:k] if n > k else torch.arange(n)


def adapt_teacher(teacher: nn.Module, inputs: list[PassInput], pass1: list[FGCResult],
                  cfg: PBSAConfig, voxel_size: float, device: torch.device,
                  gen: torch.Generator | list[torch.Generator],
                  min_inliers: int = 3) -> tuple[nn.Module, float, int]:
    """Batch-specific teacher phi from the teacher and its pass-1 clustering.

    Args:
        teacher: the EMA teacher (left untouched).
        inputs: per pair, the clouds and the FGC sample rows of pass 1.
        pass1: per pair, the teacher's FGC result on those samples.
        cfg: steps, learning rate, temperature, sample sizes.
        voxel_size: the network's input voxel.
        device: where phi runs.
        gen: CPU generator for the positive samples (or one per pair).
        min_inliers: pairs with fewer pass-1 inliers have no pose to trust (their A+ is
            noise) and take no part.

    Returns:
        (phi, mean PBSA loss of the first step or NaN, hard samples used).  When no pair
        qualifies, phi is the teacher itself.

    Under torchrun (DDP) phi is adapted on the hard samples of the *global* batch: the
    loss is normalised by the plan size over all ranks and phi's gradients are summed
    over ranks, so every rank holds the same phi, the one a single process would adapt
    on the whole batch.  A rank without hard samples still steps phi with the others.
    """
    from integer_ros.model.backbone import forward_points

    plan = []  # (pair, positive pairs, hard pairs, A+) in sample rows
    for k, res in enumerate(pass1):
        hard = res.hard[: cfg.max_hard]
        if len(hard) and len(res.inliers) >= min_inliers:
            g = gen[k] if isinstance(gen, list) else gen
            pos = res.inliers[_choice(len(res.inliers), cfg.num_pos, g).to(hard.device)]
            plan.append((k, pos, hard, res.a_pos))
    ddp = distributed.active()  # DDP: the plan of the global batch decides
    n_plan = int(distributed.all_reduce(len(plan))) if ddp else len(plan)
    if not n_plan or cfg.steps == 0:
        return teacher, float("nan"), 0
    phi = copy.deepcopy(teacher).requires_grad_(True)
    phi.eval()  # BN keeps the teacher's running statistics: phi must label like it
    opt = torch.optim.Adam(phi.parameters(), lr=cfg.lr)
    clouds = [p for inp in inputs for p in inp.points]
    first = float("nan")
    for it in range(cfg.steps):
        loss = 0.0
        if plan:  # DDP: a rank without hard samples adds a zero gradient
            outs = forward_points(phi, clouds, voxel_size, device)
            for k, pos, hard, a_pos in plan:
                fp = outs[2 * k][1][inputs[k].sample_p]  # (N, D) phi features of the sample
                fq = outs[2 * k + 1][1][inputs[k].sample_q]
                loss = loss + anchor_push_loss(a_pos, fp[pos[:, 0]] - fq[pos[:, 1]],
                                               fp[hard[:, 0]] - fq[hard[:, 1]],
                                               cfg.temperature)
            loss = loss / n_plan
        opt.zero_grad(set_to_none=True)
        if plan:
            loss.backward()
        if ddp:  # DDP: the sum of the ranks' shares is the global batch's gradient
            distributed.reduce_grads(phi.parameters(), mean=False)
        opt.step()
        if it == 0:
            first = float(loss.detach()) if plan else 0.0
            first = distributed.all_reduce(first) if ddp else first
    phi.requires_grad_(False)
    return phi, first, int(sum(len(h) for _, _, h, _ in plan))
