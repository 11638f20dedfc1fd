"""Shared pieces of the bench sections: timing statistics, scans, models, devices.

Every section times with :func:`time_runs` (median and p95 over ``--repeats`` runs, after
untimed warm-up runs), reads its scans with :func:`load_scans` (the real KITTI files of
``../shared/data/kitti_real_11`` when present, else simulated HDL-64E scans) and builds
its network with :func:`bench_model` (the shipped weights, else a seeded random network at
the widths of ``config/train_kitti.yaml``, and says which in ``weights``).
"""

from __future__ import annotations

import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from integer_ros.errors import IntegerRosError

SCAN_SOURCES = ("auto", "real", "sim")
RANDOM_WEIGHTS = "random (no shipped file)"
JITTER_M = 0.02  # duplicated points move this much (1 sigma): new points, same surfaces
SIM_FRAMES = 60  # every section drives the same simulated town (the path depends on it)


class BenchError(IntegerRosError):
    """A section cannot run as asked (missing data, a node that does not answer)."""


# --------------------------------------------------------------------------- timing

def stats_ms(seconds: list[float]) -> dict:
    """``median_ms``, ``p95_ms``, ``min_ms`` and ``runs`` of wall times in seconds."""
    ms = np.asarray(seconds, dtype=np.float64) * 1e3
    return {"median_ms": float(np.median(ms)), "p95_ms": float(np.percentile(ms, 95)),
            "min_ms": float(ms.min()), "runs": int(len(ms))}


def synchronize(device) -> None:
    """Wait for queued CUDA work, so that wall time measures it (no-op on CPU)."""
    import torch

    if torch.device(device).type == "cuda":
        torch.cuda.synchronize(device)


def time_runs(fn: Callable[[int], object], repeats: int, device="cpu", warmup: int = 1
              ) -> tuple[dict, list]:
    """Time ``fn(k)`` for ``k`` in ``range(repeats)`` after ``warmup`` untimed calls.

    Returns:
        ``stats_ms`` of the timed calls, and what each timed call returned.
    """
    for k in range(warmup):
        fn(k)
    synchronize(device)
    times, outs = [], []
    for k in range(max(1, repeats)):
        t0 = time.perf_counter()
        outs.append(fn(k))
        synchronize(device)
        times.append(time.perf_counter() - t0)
    return stats_ms(times), outs


def parse_sizes(text: str | None, default: tuple[int, ...], option: str = "sizes"
                ) -> list[int]:
    """``"500,1000"`` -> [500, 1000]; ``None`` or empty gives ``default``."""
    if not text:
        return list(default)
    try:
        sizes = [int(x) for x in text.split(",") if x.strip()]
    except ValueError as err:
        raise BenchError(f"--{option} {text!r}: give comma-separated integers") from err
    if not sizes or min(sizes) < 3:
        raise BenchError(f"--{option} {text!r}: sizes must be integers >= 3")
    return sizes


def devices() -> list[str]:
    """``["cpu"]``, plus ``"cuda"`` when torch sees a CUDA device."""
    import torch

    return ["cpu", "cuda"] if torch.cuda.is_available() else ["cpu"]


# --------------------------------------------------------------------------- files

def repo_file(*parts: str) -> Path | None:
    """A shipped file (``config/...``): source checkout first, then the installed share dir."""
    here = Path(__file__).resolve().parents[2].joinpath(*parts)
    if here.is_file():
        return here
    share = Path(sys.prefix, "share", "integer_ros").joinpath(*parts)
    return share if share.is_file() else None


def default_real_dir() -> Path:
    """``../shared/data/kitti_real_11`` next to the checkout (absent on most machines)."""
    from integer_ros.cli.sim import default_real_dir as real

    return real()


# --------------------------------------------------------------------------- scans

@dataclass
class Scans:
    """Scans of one sequence: ``clouds[i]`` is frame ``frames[i]``."""

    clouds: list[np.ndarray]  # each (N, 3) float32, sensor frame
    frames: list[int]
    poses: np.ndarray | None  # (len(frames), 4, 4) T_world_sensor, None for real scans
    source: str  # what they are, for the report


def resolve_source(source: str, real_dir: Path | None = None) -> tuple[str, Path]:
    """``auto`` -> ``real`` when the real scans exist, else ``sim``."""
    if source not in SCAN_SOURCES:
        raise BenchError(f"--scan-source {source!r}: use one of {', '.join(SCAN_SOURCES)}")
    real_dir = Path(real_dir) if real_dir else default_real_dir()
    present = (real_dir / "velodyne").is_dir()
    if source == "real" and not present:
        raise BenchError(f"--scan-source real: no {real_dir}/velodyne (see "
                         "../shared/data/README); use --scan-source sim")
    return ("real" if present else "sim") if source == "auto" else source, real_dir


def frame_count(source: str, real_dir: Path | None = None) -> int | None:
    """Scans the source holds: the real sequence's count, ``None`` (no limit) when simulated."""
    kind, real_dir = resolve_source(source, real_dir)
    if kind == "sim":
        return None
    from integer_ros.io.kitti import list_scans

    return len(list_scans(real_dir / "velodyne"))


def consecutive(k: int, gap: int, available: int | None) -> tuple[int, int]:
    """Frames ``(target, source)`` of the ``k``-th pair ``gap`` apart, inside the sequence."""
    if available is None:
        return k, k + gap
    if available <= gap:
        raise BenchError(f"the real sequence has {available} scans: no pair {gap} frames apart")
    first = k % (available - gap)
    return first, first + gap


def load_scans(source: str, frames: list[int], real_dir: Path | None = None) -> Scans:
    """Frames of the real KITTI sequence or of a simulated HDL-64E drive (~1 m per frame).

    Real frame numbers wrap around the available scans; simulated ones have poses.
    """
    kind, real_dir = resolve_source(source, real_dir)
    if kind == "real":
        from integer_ros.io.kitti import list_scans, read_scan

        paths = list_scans(real_dir / "velodyne")
        picked = [paths[f % len(paths)] for f in frames]
        clouds = [read_scan(p).points for p in picked]
        return Scans(clouds, [int(p.stem) for p in picked], None,
                     f"real KITTI HDL-64E ({real_dir.name})")
    from integer_ros.sim import iter_scans

    cfg = sim_config(max(frames) + 1)
    got = {i: (T, pts[:, :3].copy()) for i, T, pts in iter_scans(cfg, sorted(set(frames)))}
    return Scans([got[f][1] for f in frames], list(frames),
                 np.stack([got[f][0] for f in frames]), "simulated HDL-64E (procedural town)")


def sim_config(frames: int = SIM_FRAMES):
    """The simulated drive of the bench: HDL-64E, procedural town, ~1 m per frame."""
    from integer_ros.sim import load_sim_config

    return load_sim_config(None, ["trajectory.source=procedural", "sensor.preset=hdl64",
                                  f"trajectory.frames={max(frames, SIM_FRAMES)}", "seed=0"])


def resize(points: np.ndarray, n: int, seed: int = 0) -> np.ndarray:
    """``n`` points of a scan: a random subset, or the scan repeated with jittered copies.

    ``n <= 0`` keeps the scan as it is.
    """
    if n <= 0 or n == len(points):
        return points
    rng = np.random.default_rng(seed)
    if n < len(points):
        return points[np.sort(rng.choice(len(points), n, replace=False))]
    extra = points[rng.integers(0, len(points), n - len(points))]
    extra = extra + rng.normal(0.0, JITTER_M, extra.shape).astype(np.float32)
    return np.concatenate([points, extra]).astype(np.float32, copy=False)


# --------------------------------------------------------------------------- models

def train_model_config():
    """The ``model`` section of ``config/train_kitti.yaml`` (the defaults if not shipped)."""
    from integer_ros.train.config import load_train_config

    return load_train_config(repo_file("config", "train_kitti.yaml")).model


def bench_model(device="cpu", seed: int = 0):
    """The network every section times.

    Returns:
        ``(model in eval mode, ModelConfig, weights)``; ``weights`` is the shipped file's
        path, or ``RANDOM_WEIGHTS`` for a seeded random network at train_kitti's widths.
    """
    import torch

    from integer_ros.model.checkpoint import default_checkpoint_path, model_from_checkpoint

    path = default_checkpoint_path()
    if path.is_file():
        model, meta = model_from_checkpoint(path, torch.device(device))
        return model, meta["model_cfg"], str(path)
    from integer_ros.train.optim import build_model

    cfg = train_model_config()
    return build_model(cfg, seed, torch.device(device)).eval(), cfg, RANDOM_WEIGHTS


def save_bench_weights(folder: Path, device="cpu") -> tuple[Path, str]:
    """A checkpoint file of :func:`bench_model` (the shipped file itself when present)."""
    from integer_ros.model.checkpoint import default_checkpoint_path, save_checkpoint

    model, cfg, weights = bench_model(device)
    if weights != RANDOM_WEIGHTS:
        return default_checkpoint_path(), weights
    return save_checkpoint(Path(folder) / "bench_random.pt", model, cfg), weights


def node_registrator(device="cpu", overrides: list[str] = ()):
    """The register node's :class:`~integer_ros.registration.registrator.Registrator`: its
    schema's defaults (``RegisterNodeConfig``) under ``overrides``. It sets torch's thread
    count to the node's ``model.num_threads``."""
    from integer_ros.config import RegisterNodeConfig, load_config
    from integer_ros.registration.registrator import Registrator

    return Registrator(load_config(RegisterNodeConfig, overrides=list(overrides)),
                       device=device)


def voxel_override(voxel: float | None) -> list[str]:
    """``data.voxel_size`` set to the edge a network's checkpoint records (nothing when it
    records none): a network is timed on the voxels it describes."""
    return [f"data.voxel_size={voxel}"] if voxel else []


def bench_registrator(device="cpu", method: str = "learned", overrides: list[str] = ()):
    """A :class:`~integer_ros.registration.registrator.Registrator` with the bench network.

    Returns:
        ``(registrator, weights)``; ``weights`` is ``""`` for the classical methods.
    """
    from integer_ros.config import LEARNED_METHODS, RegistratorConfig, load_config
    from integer_ros.registration.registrator import Registrator

    cfg = load_config(RegistratorConfig, overrides=[
        f"registration.method={method}", "model.checkpoint=none", *overrides])
    reg = Registrator(cfg, device=device)
    if method not in LEARNED_METHODS:
        return reg, ""
    with tempfile.TemporaryDirectory(prefix="integer_bench_") as tmp:
        path, weights = save_bench_weights(Path(tmp), device)
        reg.load_weights(path)  # read now: the file may go afterwards
    return reg, weights
