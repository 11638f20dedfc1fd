"""Synthetic teacher initialisation (STI): a registration pair from one scan.

Two crops of the same scan share a known fraction of its points; the second is moved by
a random rigid motion and each is thinned by periodic sampling around its own random
centre, so the two fragments sample the shared surfaces differently, as two LiDAR
positions would.  The transform between them is exact, so the teacher can learn with
the ordinary supervised loss and no pose is ever needed.

:class:`TeacherInitStep` is stage 1 of training: one such pair per scan, L_reg.  Under
torchrun the lines marked ``DDP`` keep every rank's model identical (docs/DISTRIBUTED.md).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from integer_ros.geometry import make_transform, rotation_about_axis, transform_points, yaw_rotation
from integer_ros.train import distributed, turn
from integer_ros.train.config import STIConfig, TrainConfig
from integer_ros.train.losses import hardest_contrastive, positives_from_transform
from integer_ros.train.optim import Optimised, StepStats, prepare

STI_STREAM = 11  # rng stream of stage-1 steps (data.py draws frames from stream 1)


@dataclass
class FragmentPair:
    """Two fragments of one scan and the transform that maps the first onto the second."""

    source: np.ndarray  # (N, 3) float32, the scan's frame
    target: np.ndarray  # (M, 3) float32, the moved frame
    T_target_source: np.ndarray  # (4, 4) float64, exact
    overlap: float  # share of each crop's points that the other crop also holds
    source_index: np.ndarray  # (N,) rows of the scan
    target_index: np.ndarray  # (M,) rows of the scan


def overlapping_crops(points: np.ndarray, overlap: float,
                      rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Two equal-size slabs along a random horizontal direction sharing ``overlap``.

    With ``n`` points ranked by their projection, crop A takes the lowest ``a`` ranks and
    crop B the highest ``a``; they share ``2a - n`` points, so ``a = n / (2 - overlap)``
    makes ``|A & B| / |A| = overlap``.

    Returns:
        indices of crop A and crop B into ``points`` (sorted).
    """
    n = len(points)
    heading = rng.uniform(0.0, 2.0 * np.pi)
    u = np.array([np.cos(heading), np.sin(heading)])
    order = np.argsort(points[:, :2] @ u, kind="stable")
    a = min(n, int(round(n / (2.0 - overlap))))
    return np.sort(order[:a]), np.sort(order[n - a:])


def periodic_mask(points: np.ndarray, centre: np.ndarray, period: float,
                  prop: float) -> np.ndarray:
    """Keep iff cos(2 pi d / period) > cos(pi prop), d = distance to ``centre``.

    The kept points form concentric bands holding a fraction ``prop`` of every period.
    """
    d = np.linalg.norm(points - centre, axis=1)
    return np.cos(2.0 * np.pi * d / period) > np.cos(np.pi * prop)


def random_motion(cfg: STIConfig, rng: np.random.Generator) -> np.ndarray:
    """A random rigid transform: any yaw, small roll/pitch, a vehicle-scale translation."""
    R = yaw_rotation(np.radians(rng.uniform(-cfg.max_yaw_deg, cfg.max_yaw_deg)))
    tilt_axis = np.array([*rng.normal(size=2), 0.0])
    if np.linalg.norm(tilt_axis) > 0:
        R = rotation_about_axis(tilt_axis, np.radians(rng.uniform(0, cfg.max_tilt_deg))) @ R
    t = np.array([*rng.uniform(-cfg.max_translation, cfg.max_translation, size=2),
                  rng.uniform(-cfg.max_z_translation, cfg.max_z_translation)])
    return make_transform(R, t)


def _thin(points: np.ndarray, cfg: STIConfig, rng: np.random.Generator) -> np.ndarray:
    """Periodic-sampling mask around a random centre near the sensor."""
    r = cfg.centre_radius * np.sqrt(rng.uniform())
    phi = rng.uniform(0.0, 2.0 * np.pi)
    centre = np.array([r * np.cos(phi), r * np.sin(phi), 0.0], dtype=np.float32)
    return periodic_mask(points, centre, rng.uniform(cfg.period_min, cfg.period_max),
                         rng.uniform(cfg.prop_min, cfg.prop_max))


def make_fragment_pair(points: np.ndarray, cfg: STIConfig,
                       rng: np.random.Generator) -> FragmentPair:
    """Two overlapping, differently sampled fragments of ``points`` and their transform.

    Args:
        points: ``(N, 3)`` one scan in its sensor frame.
        cfg: crop, motion and sampling ranges.
        rng: the only source of randomness (seeded by the caller).
    """
    pts = np.asarray(points, dtype=np.float32)
    overlap = float(rng.uniform(cfg.overlap_min, cfg.overlap_max))
    idx_a, idx_b = overlapping_crops(pts, overlap, rng)
    idx_a = idx_a[_thin(pts[idx_a], cfg, rng)]
    # The second fragment is thinned in its own (unmoved) frame: a band pattern centred
    # elsewhere, as a sensor at another position would see the shared surfaces.
    idx_b = idx_b[_thin(pts[idx_b], cfg, rng)]
    T = random_motion(cfg, rng)
    src = pts[idx_a] + rng.normal(0.0, cfg.jitter, size=(len(idx_a), 3)).astype(np.float32)
    tgt = pts[idx_b] + rng.normal(0.0, cfg.jitter, size=(len(idx_b), 3)).astype(np.float32)
    tgt = transform_points(T, tgt).astype(np.float32)
    return FragmentPair(src, tgt, T, overlap, idx_a, idx_b)


# --------------------------------------------------------------------------- stage 1

class TeacherInitStep(Optimised):
    """Stage 1 (STI): the teacher learns L_reg on fragment pairs of single scans.

    Args:
        cfg: the training config (``sti``, ``loss``, ``data``).
        model: the network to train (becomes the teacher).
        device: where it runs.
        total_steps: length of the stage, for the lr schedule.
    """

    def __init__(self, cfg: TrainConfig, model: nn.Module, device: torch.device,
                 total_steps: int | None = None) -> None:
        super().__init__(model, cfg.sti.optim, cfg.sti.steps if total_steps is None
                         else total_steps)
        self.cfg, self.model, self.device = cfg, model, device

    def step(self, scans: list[np.ndarray]) -> StepStats:
        """One update on one fragment pair per scan."""
        from integer_ros.model.backbone import forward_points

        t0 = time.perf_counter()
        c, dev = self.cfg, self.device
        # one stream for the batch; DDP: one per scan of the global batch
        rngs, gens = distributed.step_streams(c.seed, STI_STREAM, self.step_count, len(scans))
        frags = [self._fragments(s, r) for s, r in zip(scans, rngs)]
        self.model.train()
        outs = forward_points(self.model, [x for f in frags for x in (f.source, f.target)],
                              c.data.voxel_size, dev)
        total, npos = 0.0, 0
        for k, frag in enumerate(frags):
            (kp_s, f_s), (kp_t, f_t) = outs[2 * k], outs[2 * k + 1]
            T = torch.as_tensor(frag.T_target_source, dtype=torch.float32, device=dev)
            pairs = positives_from_transform(torch.from_numpy(kp_s).to(dev),
                                             torch.from_numpy(kp_t).to(dev), T,
                                             c.data.voxel_size, c.loss, gens[k])
            reg = hardest_contrastive(f_s, f_t, pairs, c.loss, gens[k])
            total = total + reg.total
            npos += len(pairs)
        n = len(frags)
        loss = total / n
        lr = self._apply(self.model, loss)
        stats = StepStats("sti", self.step_count, lr, float(loss.detach()),
                          loss_reg=float(loss.detach()),
                          num_labels=npos / n, seconds=time.perf_counter() - t0)
        stats = distributed.reduce_stats(stats)  # DDP: the global batch's statistics
        self.step_count += 1
        return stats

    def _fragments(self, scan: np.ndarray, rng: np.random.Generator) -> FragmentPair:
        """One scan's fragment pair, each fragment turned on its own with ``rotation``."""
        c = self.cfg
        frag = make_fragment_pair(prepare(scan, c, rng), c.sti, rng)
        turns = turn.draw_pair(rng, c.rotation) if c.rotation.sti else None
        return frag if turns is None else turn.rotate_fragments(frag, *turns)

    def _apply(self, model: nn.Module, loss: torch.Tensor) -> float:
        if distributed.active():  # DDP: gradients and BN statistics averaged over ranks
            return distributed.apply_step(self, model, loss)
        return super()._apply(model, loss)

    def state_dict(self) -> dict:
        return {"model": self.model.state_dict(), "optimizer": self.optimizer.state_dict(),
                "step": self.step_count}

    def load_state_dict(self, state: dict) -> None:
        self.model.load_state_dict(state["model"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.step_count = int(state["step"])
