"""`integer-ros train`: stage 1 (STI), then stage 2 (teacher-student), resumable.

The loop reads as the method does::

    stores  = frame stores of the sources (decoded once)
    stage 1 for each step: scans -> TeacherInitStep.step -> log, checkpoint
    stage 2 for each step: pairs at the scheduled gap -> TeacherStudentStep.step -> ...
    student.pt  (loads with integer_ros.model.checkpoint.model_from_checkpoint)

``OUT/last.pt`` holds everything needed to continue (weights, teacher, optimizer, stage,
step, RNG); every step's randomness is a function of (seed, step), so a run killed and
resumed ends bit-identical to an uninterrupted one on the same machine.

Under torchrun (``torchrun --nproc_per_node=N -m integer_ros train ...``) every rank runs
this loop on its slice of the global batch and rank 0 alone writes files; the lines
marked ``DDP`` are all that changes (integer_ros/train/distributed.py, docs/DISTRIBUTED.md).
"""

from __future__ import annotations

import copy
import os
import warnings
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from pathlib import Path

import torch

from integer_ros.config import resolve_device, to_dict
from integer_ros.errors import CheckpointError, ConfigError
from integer_ros.train import distributed
from integer_ros.train.config import TrainConfig
from integer_ros.train.data import PairSchedule, load_pairs, open_stores, sti_frames
from integer_ros.train.logs import CsvLog, NullLog, plot_log
from integer_ros.train.optim import StepStats, build_model
from integer_ros.train.step import TeacherStudentStep
from integer_ros.train.sti import TeacherInitStep

LAST, STUDENT, TEACHER_STI = "last.pt", "student.pt", "teacher_sti.pt"
SNAPSHOTS = "snapshots"  # stage-2 students every log.snapshot_every steps
LOG_CSV, CURVES_PNG, CONFIG_YAML = "log.csv", "curves.png", "config.yaml"


@dataclass
class TrainResult:
    """Where a run left its products."""

    out_dir: Path
    student: Path
    teacher_sti: Path | None
    last: Path
    log: Path
    curves: Path
    final: dict = field(default_factory=dict)  # last StepStats of each stage, as dicts


RESUME_FREE = ("log", "model.device", "model.num_threads", "frames.cache_dir",
               "sti.max_seconds", "teacher_student.max_seconds")


def _comparable(cfg_dict: dict) -> dict:
    """The config that must match to resume: all but where and how verbosely it runs."""
    from integer_ros.config import flatten

    return {k: v for k, v in flatten(cfg_dict).items()
            if not any(k == f or k.startswith(f + ".") for f in RESUME_FREE)}


def _with_defaults(saved: dict | None) -> dict:
    """A saved config read through today's schema: keys added since take their defaults."""
    from integer_ros.config import from_dict

    try:
        return to_dict(from_dict(TrainConfig, saved or {}))
    except ConfigError:
        return saved or {}  # a key since removed: compared as saved, so it does not match


def _read_resume(out_dir: Path, cfg: TrainConfig, device) -> dict | None:
    from integer_ros.model.checkpoint import load_checkpoint

    path = out_dir / LAST
    if not path.is_file():
        return None
    state = load_checkpoint(path, device)
    if _comparable(_with_defaults(state["train_config"])) != _comparable(to_dict(cfg)):
        raise ConfigError(f"{path} was written with another config; resume with the same "
                          f"config (only {', '.join(RESUME_FREE)} may change) "
                          "or choose another --out")
    return state


def _save_last(out_dir: Path, cfg: TrainConfig, stage: str, stepper, global_step: int) -> None:
    """The resume checkpoint: trained weights, optimizer, teacher, stage, step, RNG."""
    from integer_ros.model.checkpoint import save_checkpoint

    if distributed.is_main():  # DDP: rank 0 writes; the unwrapped modules, as always
        if stage == "ts":
            stepper.save(out_dir / LAST, extra=distributed.record(), global_step=global_step)
        else:
            extra = {"stage": stage, "stage_step": stepper.step_count, "seed": cfg.seed,
                     "torch_rng": torch.get_rng_state(), **distributed.record()}
            save_checkpoint(out_dir / LAST, stepper.model, cfg.model, to_dict(cfg), extra,
                            stepper.optimizer.state_dict(), global_step)
    distributed.barrier()  # DDP: no rank goes past a checkpoint before it is on disk


def _save_model(path: Path, model, cfg: TrainConfig, role: str, stepper, step: int) -> Path:
    from integer_ros.model.checkpoint import save_checkpoint

    extra = {"role": role, "sources": list(cfg.frames.sources), "stage_step": stepper.step_count,
             "seed": cfg.seed, "voxel_size": cfg.data.voxel_size, **distributed.record()}
    if distributed.is_main():  # DDP: rank 0 writes
        path = save_checkpoint(path, model, cfg.model, to_dict(cfg), extra, None, step)
    distributed.barrier()
    return Path(path)


def _bar(total: int, start: int, desc: str, enabled: bool):
    from tqdm import tqdm

    return tqdm(total=total, initial=start, desc=desc, unit="step",
                disable=not (enabled and distributed.is_main()), dynamic_ncols=True)


def _postfix(stats: StepStats) -> dict:
    out = {"loss": f"{stats.loss:.3f}", "s/step": f"{stats.seconds:.2f}"}
    if stats.stage == "ts":
        out.update(labels=f"{stats.num_labels:.0f}", inl=f"{stats.teacher_inliers:.0f}",
                   gap=stats.gap)
        if stats.tir == stats.tir:
            out["tIR"] = f"{stats.tir:.2f}"
    return out


def train(cfg: TrainConfig, out_dir: str | Path, resume: bool = False) -> TrainResult:
    """Run (or continue) both stages; see the module docstring.

    Args:
        cfg: the training config (sources, schedule, every component's switch).
        out_dir: results folder: config.yaml, log.csv, curves.png, last.pt,
            teacher_sti.pt, student.pt.
        resume: continue from ``out_dir/last.pt`` when it exists.

    Raises:
        ConfigError: resuming with another config.  DatasetError: unusable sources.
    """
    out = Path(out_dir)
    device = resolve_device(cfg.model.device)
    # DDP: under torchrun, join the process group (gloo on CPU, nccl on cuda:LOCAL_RANK)
    with distributed.process_group(device) as device, torch_settings(cfg, device):
        return _train(cfg, out, resume, device)


@contextmanager
def torch_settings(cfg: TrainConfig, device: torch.device):
    """Threads and deterministic algorithms for the run; the caller's are restored."""
    saved = (torch.get_num_threads(), torch.are_deterministic_algorithms_enabled(),
             torch.is_deterministic_algorithms_warn_only_enabled())
    if cfg.model.num_threads > 0:
        torch.set_num_threads(cfg.model.num_threads)
    if torch.get_num_threads() > 1 and os.environ.get("OMP_WAIT_POLICY", "").upper() == "PASSIVE":
        # stage-2 steps take 6.8 s instead of 2.6 s at 2 threads (the sparse
        # convs run thousands of short parallel regions; sleeping workers wake for each)
        warnings.warn("OMP_WAIT_POLICY=PASSIVE makes multi-threaded training ~2.6x slower; "
                      "unset it or use model.num_threads=1", stacklevel=2)
    torch.use_deterministic_algorithms(cfg.deterministic, warn_only=device.type != "cpu")
    try:
        yield
    finally:
        torch.set_num_threads(saved[0])
        torch.use_deterministic_algorithms(saved[1], warn_only=saved[2])


def _start(cfg: TrainConfig, out: Path, resume: bool, device: torch.device) -> dict | None:
    """The results folder, the resume state (None for a fresh run) and config.yaml."""
    import yaml

    out.mkdir(parents=True, exist_ok=True)
    state = _read_resume(out, cfg, device) if resume else None
    if not resume and (out / LAST).exists():
        raise CheckpointError(f"{out / LAST} exists: pass --resume to continue, or another --out")
    (out / CONFIG_YAML).write_text(yaml.safe_dump(to_dict(cfg), sort_keys=False))
    return state


def _train(cfg: TrainConfig, out: Path, resume: bool, device: torch.device) -> TrainResult:
    # DDP: rank 0 reads last.pt (on the CPU) and writes config.yaml; every rank gets the state
    state = distributed.on_main(lambda: _start(
        cfg, out, resume, torch.device("cpu") if distributed.active() else device))
    # DDP: local rank 0 builds the frame stores, the other ranks of its machine reuse them
    stores = distributed.local_first(lambda: open_stores(
        cfg.frames, cfg.data.min_range, cfg.data.max_range,
        cfg.log.progress and distributed.is_main()))
    stage = state["extra"]["stage"] if state else "sti"
    if state:
        torch.set_rng_state(state["extra"]["torch_rng"].cpu())
    log = (CsvLog(out / LOG_CSV, (stage, state["extra"]["stage_step"]) if state else None)
           if distributed.is_main() else NullLog())  # DDP: rank 0 logs
    final: dict = {}
    try:
        teacher, sti_steps = _stage1(cfg, out, state, stores, log, device, final)
        ts = _stage2(cfg, out, state, stores, log, device, final, teacher, sti_steps)
    finally:
        log.close()
    student = _save_model(out / STUDENT, ts.student, cfg, "student", ts, sti_steps + ts.step_count)
    if distributed.is_main():  # DDP: rank 0 plots
        plot_log(out / LOG_CSV, out / CURVES_PNG)
    distributed.barrier()
    teacher_sti = out / TEACHER_STI if cfg.sti.enabled else None
    return TrainResult(out, student, teacher_sti, out / LAST, out / LOG_CSV, out / CURVES_PNG,
                       final)


def _stage1(cfg, out, state, stores, log, device, final):
    """Synthetic teacher initialisation; returns the teacher and the stage's length."""
    teacher = _initial_teacher(cfg, device)
    distributed.broadcast_module(teacher)  # DDP: every rank starts from rank 0's weights
    sti = TeacherInitStep(cfg, teacher, device)
    steps = cfg.sti.steps if cfg.sti.enabled else 0
    if state and state["extra"]["stage"] != "sti":
        return teacher, steps  # done before the interruption: stage 2's state has it all
    if state:
        sti.load_state_dict({"model": state["weights"], "optimizer": state["optimizer"],
                             "step": state["extra"]["stage_step"]})
    lengths = [len(s) for s in stores]
    bar = _bar(steps, sti.step_count, "stage 1 STI", cfg.log.progress)
    over = _budget(cfg.sti.max_seconds)
    while sti.step_count < steps:
        if over():
            _save_last(out, cfg, "sti", sti, sti.step_count)
            break
        # DDP: the global batch of the step, this rank's slice of it
        picks = distributed.shard(sti_frames(lengths, distributed.global_batch(
            cfg.sti.batch_size), cfg.seed, sti.step_count))
        stats = sti.step([stores[s].scan(f) for s, f in picks])
        _record(cfg, out, log, bar, stats, final, sti, "sti", sti.step_count, steps)
    bar.close()
    if cfg.sti.enabled:
        _save_model(out / TEACHER_STI, teacher, cfg, "teacher_sti", sti, steps)
    return teacher, steps


def _initial_teacher(cfg: TrainConfig, device: torch.device):
    """Seeded random weights, or ``model.checkpoint``'s when one is named.

    A named checkpoint (e.g. an earlier run's teacher_sti.pt, or the shipped weights with
    ``default``) is where stage 1 continues from, or, with ``sti.enabled: false``, the
    teacher stage 2 starts from: the ablations share one STI teacher this way.
    """
    from integer_ros.model.checkpoint import load_checkpoint, load_weights, resolve_checkpoint

    teacher = build_model(cfg.model, cfg.seed, device)
    path = resolve_checkpoint(cfg.model.checkpoint)
    if path is not None:
        load_weights(teacher, load_checkpoint(path, device), source=str(path))
    return teacher


def _stage2(cfg, out, state, stores, log, device, final, teacher, sti_steps):
    """Teacher-student training on real pairs at the progressive gap."""
    ts_cfg = cfg.teacher_student
    student = (copy.deepcopy(teacher) if ts_cfg.student_init == "teacher"
               else build_model(cfg.model, cfg.seed + 1, device))
    distributed.broadcast_module(student)  # DDP: every rank starts from rank 0's weights
    ts = TeacherStudentStep(cfg, student, copy.deepcopy(teacher), device)
    if state and state["extra"]["stage"] == "ts":
        ts.load_state_dict({"student": state["weights"], "teacher": state["extra"]["teacher"],
                            "optimizer": state["optimizer"],
                            "step": state["extra"]["stage_step"]})
    # DDP: the schedule draws the global batch (per-process batch_size x world size)
    pairs_cfg = replace(cfg.pairs, batch_size=distributed.global_batch(cfg.pairs.batch_size))
    schedule = PairSchedule([len(s) for s in stores], pairs_cfg, ts_cfg.steps, cfg.seed)
    bar = _bar(ts_cfg.steps, ts.step_count, "stage 2 teacher-student", cfg.log.progress)
    over = _budget(ts_cfg.max_seconds)
    while ts.step_count < ts_cfg.steps:
        if over():
            _save_last(out, cfg, "ts", ts, sti_steps + ts.step_count)
            break
        step = ts.step_count
        picks = distributed.shard(schedule.pairs(step))  # DDP: this rank's slice
        gate = cfg.motion_gate if cfg.motion_gate.enabled else None  # None: no probes read
        stats = ts.step(load_pairs(stores, picks, gate), gap=schedule.gap(step))
        _record(cfg, out, log, bar, stats, final, ts, "ts", sti_steps + ts.step_count,
                ts_cfg.steps)
    bar.close()
    if ts_cfg.steps == 0 or not distributed.broadcast_object((out / LAST).is_file()):
        _save_last(out, cfg, "ts", ts, sti_steps + ts.step_count)
    return ts


def _budget(max_seconds: float):
    """``over()``: whether the stage has run ``max_seconds`` (never when 0).  DDP: rank 0's
    clock decides for every rank, so all stop at the same step."""
    import time

    start = time.monotonic()
    if max_seconds <= 0:
        return lambda: False
    return lambda: bool(distributed.broadcast_object(time.monotonic() - start > max_seconds))


def _record(cfg, out, log, bar, stats, final, stepper, stage, global_step, steps) -> None:
    """Log one step; checkpoint and plot on schedule (and at the end of the stage)."""
    log.write(stats)
    bar.update(1)
    bar.set_postfix(_postfix(stats))
    final[stage] = stats.as_dict()
    if stepper.step_count % cfg.log.checkpoint_every == 0 or stepper.step_count == steps:
        _save_last(out, cfg, stage, stepper, global_step)
    every = cfg.log.snapshot_every
    if stage == "ts" and every and stepper.step_count % every == 0:
        name = f"student_ts{stepper.step_count:05d}.pt"
        _save_model(out / SNAPSHOTS / name, stepper.student, cfg, "student", stepper,
                    global_step)
    if stepper.step_count % cfg.log.plot_every == 0 and distributed.is_main():  # DDP: rank 0
        plot_log(out / LOG_CSV, out / CURVES_PNG)
