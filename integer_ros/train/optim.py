"""Pieces both training stages share: step statistics, model construction, the
optimizer with its schedule, the EMA update and the seeded sampling helpers."""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
import torch
from torch import nn

from integer_ros.config import ModelConfig
from integer_ros.registration.preprocess import prepare_points
from integer_ros.train.config import OptimConfig, TrainConfig

NAN = float("nan")


@dataclass
class StepStats:
    """What one step did; every field is a plain number (a CSV row)."""

    stage: str
    step: int
    lr: float
    loss: float
    loss_reg: float = NAN  # dense L_reg
    loss_corr: float = NAN  # dense L_corr
    loss_sparse: float = NAN  # sparse-view L_ABCont (MDS)
    loss_pbsa: float = NAN
    num_labels: float = NAN  # dense pseudo-labels (or STI positives) per pair
    num_sparse_labels: float = NAN
    labelled: float = NAN  # share of pairs whose pose was trusted (>= fgc.min_inliers)
    gated: float = NAN  # share of pairs the motion gate refused (motion_gate.py)
    teacher_inliers: float = NAN  # |C+| of the labelling pass (phi), per pair
    teacher_inliers_pass1: float = NAN  # |C+| of the teacher's own pass
    hard_samples: float = NAN
    tir: float = NAN  # inlier ratio of the dense labels under ground truth (metrics only)
    fgc_iters_pass1: float = NAN
    fgc_iters_pass2: float = NAN
    fgc_time_pass1: float = NAN  # s per pass (all pairs of the batch)
    fgc_time_pass2: float = NAN
    gap: int = 0  # the scheduled (largest) frame gap of the step
    pair_gap: float = NAN  # mean frame gap of the step's pairs (gap_sampling: uniform draws)
    seconds: float = NAN

    def as_dict(self) -> dict:
        return asdict(self)


# --------------------------------------------------------------------------- helpers

def build_model(cfg: ModelConfig, seed: int, device: torch.device) -> nn.Module:
    """A fresh backbone with seeded weights (the global RNG is left as it was)."""
    from integer_ros.model.backbone import ResUNet

    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        model = ResUNet(cfg)
    return model.to(device)


def lr_at(step: int, total_steps: int, cfg: OptimConfig) -> float:
    """Exponential decay from ``lr`` to ``lr * final_lr_ratio`` over the stage (constant
    when ``total_steps`` is 0, as for open-ended online adaptation)."""
    if total_steps <= 0:
        return cfg.lr
    return cfg.lr * cfg.final_lr_ratio ** (min(step, total_steps) / total_steps)


def make_optimizer(params, cfg: OptimConfig) -> torch.optim.Optimizer:
    """Adam or SGD with momentum, as configured."""
    if cfg.name == "sgd":
        return torch.optim.SGD(params, lr=cfg.lr, momentum=cfg.momentum,
                               weight_decay=cfg.weight_decay)
    return torch.optim.Adam(params, lr=cfg.lr, weight_decay=cfg.weight_decay)


@torch.no_grad()
def ema_update(teacher: nn.Module, student: nn.Module, momentum: float) -> None:
    """teacher <- m teacher + (1 - m) student, BN running statistics included."""
    for t, s in zip(teacher.parameters(), student.parameters()):
        t.mul_(momentum).add_(s.detach(), alpha=1.0 - momentum)
    for t, s in zip(teacher.buffers(), student.buffers()):
        if t.dtype.is_floating_point:
            t.mul_(momentum).add_(s, alpha=1.0 - momentum)
        else:
            t.copy_(s)


def generator(rng: np.random.Generator) -> torch.Generator:
    """A CPU torch generator seeded from the step's numpy generator."""
    return torch.Generator().manual_seed(int(rng.integers(2**62)))


def sample(n: int, k: int, gen: torch.Generator, device) -> torch.Tensor:
    """Sorted seeded subset of ``min(n, k)`` rows (the Registrator's sampling)."""
    from integer_ros.registration.matching import sample_indices

    return sample_indices(n, k, gen, device)


def choice(n: int, k: int, gen: torch.Generator, device) -> torch.Tensor:
    """``min(n, k)`` distinct rows in random order, drawn on the CPU."""
    return (torch.randperm(n, generator=gen)[:k] if n > k else torch.arange(n)).to(device)


class Optimised:
    """Optimizer, schedule and gradient step shared by both stages."""

    def __init__(self, model: nn.Module, cfg: OptimConfig, total_steps: int) -> None:
        self.ocfg, self.total_steps = cfg, total_steps
        self.optimizer = make_optimizer(model.parameters(), cfg)
        self.step_count = 0

    def _apply(self, model: nn.Module, loss: torch.Tensor) -> float:
        """Backward and one optimizer step at the scheduled lr; returns that lr."""
        lr = lr_at(self.step_count, self.total_steps, self.ocfg)
        for group in self.optimizer.param_groups:
            group["lr"] = lr
        self.optimizer.zero_grad(set_to_none=True)
        if loss.requires_grad:
            loss.backward()
            if self.ocfg.grad_clip > 0:
                torch.nn.utils.clip_grad_norm_(model.parameters(), self.ocfg.grad_clip)
            self.optimizer.step()
        return lr


def prepare(points: np.ndarray, cfg: TrainConfig, rng: np.random.Generator) -> np.ndarray:
    """Range crop and point cap of a raw scan (the cap's subset is seeded by ``rng``)."""
    d = cfg.data
    return prepare_points(points, d.min_range, d.max_range, d.max_points,
                          seed=int(rng.integers(2**31)))
