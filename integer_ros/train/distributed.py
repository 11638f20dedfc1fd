"""Data-parallel training under torchrun: the process group and the few collectives.

``torchrun --nproc_per_node=N -m integer_ros train ...`` starts N copies of the trainer;
torchrun's ``RANK``, ``WORLD_SIZE``, ``LOCAL_RANK`` and ``MASTER_ADDR``/``MASTER_PORT``
tell each its place.  Without them every helper here is a no-op and the trainer runs as
one process, exactly as before.  The design (docs/DISTRIBUTED.md):

- global batch = per-process ``batch_size`` x world size: the deterministic schedule
  (:class:`~integer_ros.train.data.PairSchedule`, :func:`~integer_ros.train.data.sti_frames`)
  draws the global batch of each step and rank ``r`` takes its ``r``-th slice (:func:`shard`);
- every pair draws its randomness from a stream keyed by (seed, stage, step, global pair
  index) (:func:`step_streams`), so a result depends on the global batch, not on how it
  is split over ranks;
- gradients are averaged over ranks after backward (:func:`apply_step`), which is what
  DistributedDataParallel does, without its module wrapper (see below); BN statistics
  are over each rank's voxels and the running statistics are averaged after every step,
  so students, and the EMA teachers that follow them, stay identical on every rank;
- rank 0 alone writes files (:func:`is_main`); :func:`on_main` runs a step such as
  reading ``last.pt`` there and hands the result (or the error) to every rank.

Why not ``torch.nn.parallel.DistributedDataParallel``: its reducer expects one backward
per forward on every rank, but a rank whose pairs yield no pseudo-labels has no loss graph
at all while the others do (its gradient is zero, the step must still happen), and
PBSA's transient teacher copy runs several forward/backward passes on the ranks that have
hard samples only.  One flat all-reduce per update, as here, handles both and costs the
same as DDP's buckets on models of this size.
"""

from __future__ import annotations

import os
from contextlib import contextmanager
from dataclasses import fields, replace
from datetime import timedelta
from typing import Callable, Iterable, Iterator, TypeVar

import numpy as np
import torch
import torch.distributed as dist
from torch import nn

from integer_ros.train.data import step_rng
from integer_ros.train.optim import Optimised, StepStats, generator, lr_at

T = TypeVar("T")
LAUNCH_VARS = ("RANK", "WORLD_SIZE")
# The frame stores of a KITTI-sized run are built once by local rank 0 while the other
# ranks wait: longer than torch's default 30 min is allowed for that first barrier.
TIMEOUT = timedelta(hours=2)
MAX_STATS = ("seconds", "fgc_time_pass1", "fgc_time_pass2")  # wall time: the slowest rank
SAME_STATS = ("stage", "step", "lr", "gap")  # equal on every rank by construction


# --------------------------------------------------------------------------- who am I

def launched() -> bool:
    """True when started by torchrun (or anything that sets its variables)."""
    return all(v in os.environ for v in LAUNCH_VARS)


def active() -> bool:
    """True while this process is part of an initialised process group."""
    return dist.is_available() and dist.is_initialized()


def rank() -> int:
    """This process's global rank (torchrun's ``RANK``; 0 for a single process)."""
    return dist.get_rank() if active() else int(os.environ.get("RANK", 0))


def local_rank() -> int:
    """Rank on this host (torchrun's ``LOCAL_RANK``): the CUDA device index."""
    return int(os.environ.get("LOCAL_RANK", 0))


def world_size() -> int:
    """Number of processes training together (1 outside a process group)."""
    return dist.get_world_size() if active() else 1


def is_main() -> bool:
    """Rank 0: the one process that writes logs, plots, config and checkpoints."""
    return rank() == 0


def record() -> dict:
    """What a checkpoint notes about the run's processes (nothing for a single one)."""
    return {"world_size": world_size()} if active() else {}


# --------------------------------------------------------------------------- group

@contextmanager
def process_group(device: torch.device) -> Iterator[torch.device]:
    """Join torchrun's process group for the duration; yields this rank's device.

    gloo on CPU, nccl on CUDA (each process on ``cuda:LOCAL_RANK``, whatever index the
    config names).  Without torchrun's variables, or inside a group the caller already
    set up, nothing is initialised or destroyed here.
    """
    if device.type == "cuda" and launched():
        device = torch.device("cuda", local_rank())
        torch.cuda.set_device(device)
    if not launched() or active():
        yield device
        return
    dist.init_process_group("nccl" if device.type == "cuda" else "gloo", timeout=TIMEOUT)
    try:
        yield device
    finally:
        dist.destroy_process_group()


def _comm_device() -> torch.device:
    """Where collective buffers live: the current GPU for nccl, else the CPU."""
    if dist.get_backend() == "nccl":
        return torch.device("cuda", torch.cuda.current_device())
    return torch.device("cpu")


def barrier() -> None:
    """Wait for every rank (no-op for a single process)."""
    if active():
        dist.barrier()


def broadcast_object(obj: T) -> T:
    """Rank 0's ``obj`` on every rank (picklable objects; tensors on the CPU)."""
    if not active():
        return obj
    box = [obj]
    dist.broadcast_object_list(box, src=0)
    return box[0]


def on_main(fn: Callable[[], T]) -> T:
    """Run ``fn`` on rank 0 only; every rank returns its result or raises its error."""
    if not active():
        return fn()
    result: tuple = (True, None)
    if is_main():
        try:
            result = (True, fn())
        except Exception as err:  # handed to every rank, raised there
            result = (False, err)
    ok, value = broadcast_object(result)
    if not ok:
        raise value
    return value


def local_first(fn: Callable[[], T]) -> T:
    """``fn`` on local rank 0 first (e.g. building the frame stores), then on the rest."""
    if not active():
        return fn()
    first, error = local_rank() == 0, None
    if first:
        try:
            value = fn()
        except Exception as err:  # the others must leave the barrier too
            error = err
    dist.barrier()
    if error is not None:
        raise error
    return value if first else fn()


def broadcast_module(module: nn.Module) -> None:
    """Rank 0's parameters and buffers into ``module`` on every rank (once, at start)."""
    if not active():
        return
    with torch.no_grad():
        for t in [*module.parameters(), *module.buffers()]:
            dist.broadcast(t.data, src=0)


# --------------------------------------------------------------------------- batch

def global_batch(per_rank: int) -> int:
    """Pairs (or STI scans) per step over all ranks: per-process size x world size."""
    return per_rank * world_size()


def shard(items: list[T]) -> list[T]:
    """This rank's contiguous slice of a global batch (the whole list when alone)."""
    if not active():
        return items
    n = world_size()
    if len(items) % n:
        raise ValueError(f"global batch of {len(items)} does not split over {n} ranks")
    per = len(items) // n
    return items[rank() * per:(rank() + 1) * per]


def step_streams(seed: int, stage: int, step: int, n: int
                 ) -> tuple[list[np.random.Generator], list[torch.Generator]]:
    """The numpy and torch generators of a step's ``n`` local pairs.

    A single process shares one stream over the whole batch, as it always has (the same
    object ``n`` times, so draws happen in the same order).  Under torchrun every pair
    owns the stream keyed by its index in the global batch, so a pair draws the same
    numbers whichever rank holds it and whatever the world size.
    """
    if not active():
        rng = step_rng(seed, stage, step)
        gen = generator(rng)
        return [rng] * n, [gen] * n
    first = rank() * n
    rngs = [np.random.default_rng([seed, stage, step, first + k]) for k in range(n)]
    return rngs, [generator(r) for r in rngs]


# --------------------------------------------------------------------------- reduce

def all_reduce(value: float, op: str = "sum") -> float:
    """A number summed (``"sum"``) or maximised (``"max"``) over ranks."""
    if not active():
        return value
    t = torch.tensor([float(value)], dtype=torch.float64, device=_comm_device())
    dist.all_reduce(t, op=dist.ReduceOp.MAX if op == "max" else dist.ReduceOp.SUM)
    return float(t.item())


def reduce_grads(params: Iterable[nn.Parameter], mean: bool) -> None:
    """Sum (or average) the gradients over ranks in one flat all-reduce.

    A rank whose loss had no graph contributes zeros; a parameter no rank has a gradient
    for keeps ``grad = None`` (so the optimizer skips it, as it would in one process).
    """
    params = [p for p in params if p.requires_grad]
    if not params:
        return
    dev = _comm_device()
    flat = torch.cat([*(p.grad.detach().reshape(-1).to(dev, torch.float32)
                        if p.grad is not None
                        else torch.zeros(p.numel(), dtype=torch.float32, device=dev)
                        for p in params),
                      torch.tensor([float(p.grad is not None) for p in params],
                                   dtype=torch.float32, device=dev)])
    dist.all_reduce(flat)
    seen = flat[-len(params):]
    offset, scale = 0, 1.0 / world_size() if mean else 1.0
    for k, p in enumerate(params):
        chunk = flat[offset:offset + p.numel()].view_as(p)
        offset += p.numel()
        p.grad = (chunk * scale if mean else chunk).to(p.device, p.dtype) if seen[k] > 0 else None


def average_buffers(module: nn.Module) -> None:
    """Mean over ranks of the floating buffers (BN running statistics), in place."""
    bufs = [b for b in module.buffers() if b.dtype.is_floating_point]
    if not active() or not bufs:
        return
    dev = _comm_device()
    flat = torch.cat([b.detach().reshape(-1).to(dev, torch.float64) for b in bufs])
    dist.all_reduce(flat)
    flat /= world_size()
    offset = 0
    with torch.no_grad():
        for b in bufs:
            b.copy_(flat[offset:offset + b.numel()].view_as(b))
            offset += b.numel()


def apply_step(stepper: Optimised, model: nn.Module, loss: torch.Tensor) -> float:
    """:meth:`Optimised._apply` over all ranks: the gradient of the global batch's loss.

    Each rank's loss is the mean over its pairs, so the rank average of the gradients is
    the gradient of the mean over the global batch.  The optimizer steps when any rank has
    a loss graph (as one process would on the global batch), and BN running statistics
    are averaged so every rank keeps the same model.
    """
    lr = lr_at(stepper.step_count, stepper.total_steps, stepper.ocfg)
    for group in stepper.optimizer.param_groups:
        group["lr"] = lr
    stepper.optimizer.zero_grad(set_to_none=True)
    if all_reduce(float(loss.requires_grad), "max") > 0:
        if loss.requires_grad:
            loss.backward()
        reduce_grads(model.parameters(), mean=True)
        if stepper.ocfg.grad_clip > 0:
            torch.nn.utils.clip_grad_norm_(model.parameters(), stepper.ocfg.grad_clip)
        stepper.optimizer.step()
    average_buffers(model)
    return lr


def reduce_stats(stats: StepStats) -> StepStats:
    """The global batch's statistics: means over the ranks that have a value (NaN-aware),
    the slowest rank's timings; stage, step, lr and gap are the same everywhere."""
    if not active():
        return stats
    mean_keys = [f.name for f in fields(stats)
                 if f.name not in SAME_STATS and f.name not in MAX_STATS]
    vals = [float(getattr(stats, k)) for k in mean_keys]
    ok = [v == v for v in vals]
    dev = _comm_device()
    t = torch.tensor([v if good else 0.0 for v, good in zip(vals, ok)] + [float(g) for g in ok],
                     dtype=torch.float64, device=dev)
    dist.all_reduce(t)
    n = len(mean_keys)
    means = {k: float(t[i] / t[n + i]) if t[n + i] > 0 else float("nan")
             for i, k in enumerate(mean_keys)}
    slow = torch.tensor([float(getattr(stats, k)) for k in MAX_STATS], dtype=torch.float64,
                        device=dev).nan_to_num(nan=-np.inf)
    dist.all_reduce(slow, op=dist.ReduceOp.MAX)
    maxes = {k: float(v) if np.isfinite(float(v)) else float("nan")
             for k, v in zip(MAX_STATS, slow)}
    return replace(stats, **means, **maxes)
