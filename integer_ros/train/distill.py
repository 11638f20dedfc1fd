"""`integer-ros distill`: a narrower student learns a trained student's descriptors.

No poses and no pseudo-labels: the teacher (frozen, eval mode) and the student run on the
same voxels of the same two scans, so every target is exact. One step::

    pair    = two scans of one source, 0..max_gap frames apart, both turned by one yaw
    batch   = both voxelised once (the two models share its kernel maps)
    feature = mean over voxels of 1 - cos(student, teacher), both scans
    match   = KL(teacher || student) of softmax(source . target / temperature), rows of
              sampled source voxels over sampled target voxels: which target the teacher
              would match each source voxel to, and how sure it is
    loss    = feature_weight * feature + relation_weight * match

The feature term alone makes the student's descriptors close to the teacher's; the match
term keeps their order, which is what nearest-neighbour matching reads. With
``student_turn_deg`` the student sees each scan turned again by its own yaw and
voxelised anew; its voxel's point lies in one of the teacher's voxels, whose descriptor
is its target (:func:`teacher_rows`), so the two scans the student matches are turned
apart while the teacher's are not. With ``student_voxel_size`` the student voxelises the
scans at its own edge and its voxels find their targets the same way. The student's
widths are ``model.channels`` / ``model.tr_channels`` of the config; the teacher's come
from its checkpoint. Every step's randomness is a function of (seed, step), so a killed
run resumed with ``--resume`` draws what an uninterrupted one drew.
"""

from __future__ import annotations

import csv
import math
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from integer_ros.config import resolve_device, to_dict
from integer_ros.errors import CheckpointError, ConfigError
from integer_ros.geometry import yaw_rotation
from integer_ros.train.config import DistillConfig, TrainConfig
from integer_ros.train.data import FrameStore, open_stores, step_rng
from integer_ros.train.optim import Optimised, build_model, prepare

STAGE = 3  # the step generators' stage number (1: STI, 2: teacher-student)
LAST, STUDENT, SNAPSHOTS = "last.pt", "student.pt", "snapshots"
LOG_CSV, CONFIG_YAML = "log.csv", "config.yaml"


@dataclass
class DistillStats:
    """One step's log row."""

    step: int
    loss: float
    feature: float  # mean 1 - cos over the voxels of both scans
    match: float  # KL of the matching softmax, per source row
    agree: float  # share of sampled source rows whose best target is the teacher's
    gap: int
    lr: float
    seconds: float


@dataclass
class DistillResult:
    """Where a run left its products."""

    out_dir: Path
    student: Path
    last: Path
    log: Path
    steps: int


Pair = tuple[torch.Tensor, torch.Tensor]  # (source, target) descriptors


def distill_loss(student: Pair, teacher: Pair, source_rows: torch.Tensor,
                 target_rows: torch.Tensor, cfg: DistillConfig
                 ) -> tuple[torch.Tensor, dict[str, float]]:
    """The step's loss from ``(source, target)`` descriptors ``(M, D)`` of both models.

    Args:
        student: unit-norm student descriptors of the two scans.
        teacher: the teacher's, same voxels (no gradient needed).
        source_rows, target_rows: sampled voxel indices of the source and target scan.
        cfg: weights and temperature.

    Returns:
        the loss and its parts as floats (``feature``, ``match``, ``agree``).
    """
    feature = sum((1.0 - (s * t).sum(1)).mean() for s, t in zip(student, teacher)) / 2
    t_logits = teacher[0][source_rows] @ teacher[1][target_rows].T / cfg.temperature
    s_logits = student[0][source_rows] @ student[1][target_rows].T / cfg.temperature
    match = F.kl_div(F.log_softmax(s_logits, 1), F.log_softmax(t_logits, 1), log_target=True,
                     reduction="batchmean")
    loss = cfg.feature_weight * feature + cfg.relation_weight * match
    with torch.no_grad():
        agree = (t_logits.argmax(1) == s_logits.argmax(1)).float().mean()
    return loss, {"feature": float(feature.detach()), "match": float(match.detach()),
                  "agree": float(agree)}


def draw_pair(rng: np.random.Generator, stores: list[FrameStore], max_gap: int
              ) -> tuple[int, int, int]:
    """(store, source frame, target frame): a store in proportion to its scans, a source
    frame, and a target ``0..max_gap`` frames later (clipped to the store's end)."""
    lengths = np.array([len(s) for s in stores], dtype=float)
    k = int(rng.choice(len(stores), p=lengths / lengths.sum()))
    i = int(rng.integers(len(stores[k])))
    return k, i, min(i + int(rng.integers(0, max_gap + 1)), len(stores[k]) - 1)


def teacher_rows(cloud: np.ndarray, point_index: np.ndarray, voxel_size: float) -> np.ndarray:
    """For each voxel of a turned copy of ``cloud`` (its points ``point_index``), the row
    of the voxel of ``cloud`` that holds the same point: the teacher's voxels are those
    of :func:`~integer_ros.registration.preprocess.voxelize`, rows in its order."""
    from integer_ros.registration.preprocess import voxelize

    return voxelize(cloud, voxel_size)[2][point_index]


def student_voxel(cfg: TrainConfig) -> float:
    """The student's voxel edge: ``distill.student_voxel_size``, else ``data.voxel_size``."""
    return cfg.distill.student_voxel_size or cfg.data.voxel_size


def _rows(n: int, k: int, rng: np.random.Generator) -> torch.Tensor:
    return torch.as_tensor(rng.choice(n, min(n, k), replace=False))


def _teacher(cfg: TrainConfig, device: torch.device):
    from integer_ros.model.checkpoint import model_from_checkpoint, resolve_checkpoint

    path = resolve_checkpoint(cfg.distill.teacher)
    if path is None:
        raise CheckpointError(f"distill.teacher '{cfg.distill.teacher}' names no checkpoint: "
                              "distillation needs trained weights to learn from")
    model, meta = model_from_checkpoint(path, device)
    for p in model.parameters():
        p.requires_grad_(False)
    return model.eval(), meta


def _start_from(model, cfg: TrainConfig, device: torch.device) -> None:
    """Load ``distill.init`` into the fresh student; its widths must be the config's."""
    from integer_ros.model.checkpoint import load_checkpoint, load_weights, resolve_checkpoint

    path = resolve_checkpoint(cfg.distill.init)
    if path is None:
        raise CheckpointError(f"distill.init '{cfg.distill.init}' names no checkpoint")
    state = load_checkpoint(path, device)
    widths = {k: list(state["model_config"].get(k, ())) for k in ("channels", "tr_channels")}
    if widths != {"channels": list(cfg.model.channels),
                  "tr_channels": list(cfg.model.tr_channels)}:
        raise ConfigError(f"distill.init {path} has widths {widths}, the config "
                          f"{list(cfg.model.channels)}/{list(cfg.model.tr_channels)}")
    load_weights(model, state, str(path))


class DistillStep(Optimised):
    """The student, its optimizer, and one step of distillation."""

    def __init__(self, cfg: TrainConfig, teacher, device: torch.device) -> None:
        if teacher.final.weight.shape[2] != cfg.model.out_channels:
            raise ConfigError(f"model.out_channels {cfg.model.out_channels} differs from the "
                              f"teacher's {teacher.final.weight.shape[2]}")
        self.cfg, self.teacher, self.device = cfg, teacher, device
        self.model = build_model(cfg.model, cfg.seed, device)
        if cfg.distill.init:
            _start_from(self.model, cfg, device)
        super().__init__(self.model, cfg.distill.optim, cfg.distill.steps)

    def step(self, stores: list[FrameStore], step: int) -> DistillStats:
        from integer_ros.model.backbone import forward_voxels
        from integer_ros.model.sparse.tensor import from_points

        c, t0 = self.cfg, time.perf_counter()
        rng = step_rng(c.seed, STAGE, step)
        k, i, j = draw_pair(rng, stores, c.distill.max_gap)
        turn = yaw_rotation(math.radians(rng.uniform(-c.distill.yaw_deg, c.distill.yaw_deg)))
        clouds = [prepare(stores[k].scan(f) @ turn.T.astype(np.float32), c, rng)
                  for f in (i, j)]
        batch = from_points(clouds, c.data.voxel_size, self.device, self.model.in_channels)
        with torch.no_grad():
            teacher = [f for _, f in forward_voxels(self.teacher, batch)]
        seen, voxel = batch, student_voxel(c)
        if c.distill.student_turn_deg > 0 or voxel != c.data.voxel_size:
            limit = c.distill.student_turn_deg  # the student's own turn of each scan
            turned = [cl @ yaw_rotation(math.radians(rng.uniform(-limit, limit))).T.astype(
                np.float32) for cl in clouds] if limit > 0 else clouds
            seen = from_points(turned, voxel, self.device, self.model.in_channels)
            teacher = [t[torch.as_tensor(teacher_rows(cl, idx, c.data.voxel_size),
                                         device=self.device)]
                       for t, cl, idx in zip(teacher, clouds, seen.point_index)]
        self.model.train()
        student = [f for _, f in forward_voxels(self.model, seen)]
        a = _rows(len(teacher[0]), c.distill.source_samples, rng)
        b = _rows(len(teacher[1]), c.distill.target_samples, rng)
        loss, parts = distill_loss((student[0], student[1]), (teacher[0], teacher[1]),
                                   a.to(self.device), b.to(self.device), c.distill)
        self.step_count = step
        lr = self._apply(self.model, loss)
        return DistillStats(step, float(loss.detach()), parts["feature"], parts["match"],
                            parts["agree"], j - i, lr, time.perf_counter() - t0)


def _save(path: Path, stepper: DistillStep, cfg: TrainConfig, teacher_meta: dict, step: int,
          optimizer: bool) -> Path:
    from integer_ros.model.checkpoint import save_checkpoint

    extra = {"role": "distilled", "teacher": teacher_meta["id"],
             "sources": list(cfg.frames.sources), "seed": cfg.seed,
             "voxel_size": student_voxel(cfg), "teacher_voxel_size": cfg.data.voxel_size}
    state = stepper.optimizer.state_dict() if optimizer else None
    return save_checkpoint(path, stepper.model, cfg.model, to_dict(cfg), extra, state, step)


def _resumable(section: dict) -> dict:
    """The distill settings a resumed run must share (the wall-clock cap may change)."""
    return {k: v for k, v in section.items() if k != "max_seconds"}


def _resume(out: Path, cfg: TrainConfig, stepper: DistillStep, resume: bool) -> int:
    from integer_ros.model.checkpoint import load_checkpoint, load_weights

    last = out / LAST
    if not resume:
        if last.exists():
            raise CheckpointError(f"{last} exists: pass --resume to continue, or another --out")
        return 0
    if not last.is_file():
        return 0
    state = load_checkpoint(last, stepper.device)
    saved = state["train_config"].get("distill") or {}
    if _resumable(saved) != _resumable(to_dict(cfg)["distill"]):
        raise ConfigError(f"{last} was written with other distill settings; resume with the "
                          "same config or choose another --out")
    load_weights(stepper.model, state, str(last))
    stepper.optimizer.load_state_dict(state["optimizer"])
    return int(state["step"])


def _log(path: Path, keep_before: int) -> tuple:
    fields = list(asdict(DistillStats(0, 0.0, 0.0, 0.0, 0.0, 0, 0.0, 0.0)))
    rows = []
    if keep_before and path.is_file():
        with open(path, newline="") as f:
            rows = [r for r in csv.DictReader(f) if int(r["step"]) < keep_before]
    f = open(path, "w", newline="")
    writer = csv.DictWriter(f, fields)
    writer.writeheader()
    writer.writerows(rows)
    return f, writer


def distill(cfg: TrainConfig, out_dir: str | Path, resume: bool = False,
            progress: bool = True) -> DistillResult:
    """Run ``cfg.distill.steps`` steps into ``out_dir`` (resumable); see the module text."""
    import yaml

    from integer_ros.train.trainer import torch_settings

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    device = resolve_device(cfg.model.device)
    with torch_settings(cfg, device):
        teacher, meta = _teacher(cfg, device)
        stepper = DistillStep(cfg, teacher, device)
        start = _resume(out, cfg, stepper, resume)
        (out / CONFIG_YAML).write_text(yaml.safe_dump(to_dict(cfg), sort_keys=False))
        stores = open_stores(cfg.frames, cfg.data.min_range, cfg.data.max_range, progress)
        f, writer = _log(out / LOG_CSV, start)
        deadline = time.monotonic() + cfg.distill.max_seconds if cfg.distill.max_seconds else None
        done = start
        try:
            for step in range(start, cfg.distill.steps):
                stats = stepper.step(stores, step)
                writer.writerow(asdict(stats))
                f.flush()
                done = step + 1
                if progress and (step % 50 == 0 or done == cfg.distill.steps):
                    print(f"distill {done}/{cfg.distill.steps}: loss {stats.loss:.4f} "
                          f"feature {stats.feature:.4f} match {stats.match:.4f} "
                          f"agree {stats.agree:.3f} ({stats.seconds:.2f} s)", flush=True)
                if done % cfg.log.checkpoint_every == 0 or done == cfg.distill.steps:
                    _save(out / LAST, stepper, cfg, meta, done, optimizer=True)
                if cfg.log.snapshot_every and done % cfg.log.snapshot_every == 0:
                    _save(out / SNAPSHOTS / f"student_ds{done:05d}.pt", stepper, cfg, meta, done,
                          optimizer=False)
                if deadline is not None and time.monotonic() > deadline:
                    _save(out / LAST, stepper, cfg, meta, done, optimizer=True)
                    break
        finally:
            f.close()
        student = _save(out / STUDENT, stepper, cfg, meta, done, optimizer=False)
    return DistillResult(out, student, out / LAST, out / LOG_CSV, done)
