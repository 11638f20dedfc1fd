"""Training throughput of ``integer-ros train`` over 1, 2, ... processes (torchrun, DDP).

Each row is one real run of the training verb as a user starts it: ``python -m
integer_ros train`` for one process, ``python -m torch.distributed.run
--nproc_per_node=N -m integer_ros train`` for N, on the same scans, for ``steps`` steps of
each stage.  Every process keeps the config's per-process batch, so N processes train on
N times the pairs per step (docs/DISTRIBUTED.md); the figures are read back from the
run's log.csv (``seconds``: the slowest rank's step), median over the steps after the
first (warm-up: kernel maps, allocator).  On a CPU the cores are split evenly between the
processes (``model.num_threads``), so the rows compare the same machine used two ways.

Scans: ``../shared/data/kitti_real_11`` (11 real HDL-64E scans) when present, else a
short simulated HDL-64E drive written into the work folder.
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from integer_ros.bench.options import BenchOptions
from integer_ros.errors import IntegerRosError

CONFIGS = {"smoke": "train_smoke.yaml", "kitti": "train_kitti.yaml"}
SIM_FRAMES = 12
_ROOT = Path(__file__).resolve().parents[2]


class DDPBenchError(IntegerRosError):
    """A benchmark run failed or cannot run as asked."""


def _config(name: str) -> Path:
    """``config/<file>`` of the checkout, else of the installed share folder."""
    for base in (_ROOT / "config", Path(sys.prefix, "share", "integer_ros", "config")):
        if (base / CONFIGS[name]).is_file():
            return base / CONFIGS[name]
    raise DDPBenchError(f"config/{CONFIGS[name]} not found")


def _source(work: Path) -> Path:
    """Real KITTI scans when the shared folder has them, else a simulated drive."""
    real = _ROOT.parent / "shared" / "data" / "kitti_real_11"
    if (real / "velodyne").is_dir():
        return real
    from integer_ros.sim import load_sim_config, simulate_sequence

    out = work / "sim"
    if not (out / "velodyne").is_dir():
        cfg = load_sim_config(None, ["trajectory.source=procedural", "sensor.preset=hdl64",
                                     f"trajectory.frames={SIM_FRAMES}", "seed=0"])
        simulate_sequence(cfg, out, force=True)
    return out


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _command(procs: int) -> list[str]:
    if procs == 1:
        return [sys.executable, "-m", "integer_ros"]
    return [sys.executable, "-m", "torch.distributed.run", f"--nproc_per_node={procs}",
            "--nnodes=1", "--master-addr=127.0.0.1", f"--master-port={_free_port()}",
            "-m", "integer_ros"]


def _run(name: str, procs: int, steps: int, device: str, threads: int, source: Path,
         work: Path) -> tuple[Path, float]:
    """One training run; returns its results folder and wall time."""
    import time

    out = work / f"out-{name}-{procs}"
    sets = [f"frames.cache_dir={work / 'cache'}", f"sti.steps={steps}",
            f"teacher_student.steps={steps}", f"log.checkpoint_every={steps}",
            f"log.plot_every={steps}", f"model.num_threads={threads}", "model.checkpoint=none",
            f"model.device={device}"]
    cmd = [*_command(procs), "train", "--config", str(_config(name)), "--source", str(source),
           "--out", str(out), "--quiet", *(a for s in sets for a in ("--set", s))]
    env = {**os.environ, "OMP_NUM_THREADS": str(threads)}
    env.setdefault("GLOO_SOCKET_IFNAME", "lo")  # one machine: gloo on loopback
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True)
    if proc.returncode != 0:
        raise DDPBenchError(f"{name} x {procs} processes failed (rc {proc.returncode}): "
                            + proc.stderr.strip()[-2000:])
    return out, time.perf_counter() - t0


def _rows(out: Path, name: str, procs: int, threads: int, device: str, wall: float) -> list[dict]:
    from integer_ros.train.config import load_train_config
    from integer_ros.train.logs import read_log

    cfg = load_train_config(out / "config.yaml")
    rows = read_log(out / "log.csv")
    result = []
    for stage, batch in (("sti", cfg.sti.batch_size), ("ts", cfg.pairs.batch_size)):
        secs = [float(r["seconds"]) for r in rows if r["stage"] == stage]
        timed = secs[1:] or secs  # the first step warms up
        s = float(np.median(timed))
        result.append({"config": name, "stage": stage, "procs": procs, "threads": threads,
                       "device": device, "steps": len(secs), "global_batch": batch * procs,
                       "s_per_step": s, "steps_per_s": 1.0 / s,
                       "pairs_per_s": batch * procs / s, "wall_s": wall})
    return result


def bench_ddp(steps: int, procs: list[int], configs: tuple[str, ...] = ("smoke", "kitti"),
              device: str = "cpu", work: str | Path | None = None) -> list[dict]:
    """Steps per second of both training stages for each process count and config.

    Args:
        steps: steps of each stage per run (>= 2: the first is not timed).
        procs: process counts, e.g. ``[1, 2]``.
        configs: ``"smoke"`` (config/train_smoke.yaml, tiny) and/or ``"kitti"``
            (config/train_kitti.yaml: the shipped widths and sample sizes).
        device: ``"cpu"`` or ``"cuda"`` (one GPU per process).
        work: folder for scans, frame stores and results (default: a temporary one).

    Returns:
        one row per (config, stage, procs): ``s_per_step``, ``steps_per_s``,
        ``pairs_per_s``, ``speedup`` (pairs per second over the 1-process row, when run).
    """
    unknown = sorted(set(configs) - set(CONFIGS))
    if unknown or steps < 1 or not procs or min(procs) < 1:
        raise DDPBenchError(f"bench_ddp: configs from {sorted(CONFIGS)} (got {unknown}), "
                            "steps >= 1 and process counts >= 1")
    if device.startswith("cuda"):
        import torch

        if max(procs) > torch.cuda.device_count():
            raise DDPBenchError(f"{max(procs)} processes need as many GPUs; "
                                f"{torch.cuda.device_count()} visible")
    with tempfile.TemporaryDirectory(prefix="bench-ddp-") as tmp:
        root = Path(work) if work else Path(tmp)
        root.mkdir(parents=True, exist_ok=True)
        source = _source(root)
        rows = []
        for name in configs:
            for n in procs:
                threads = max(1, (os.cpu_count() or 1) // n) if device == "cpu" else 1
                out, wall = _run(name, n, steps, device, threads, source, root)
                rows += _rows(out, name, n, threads, device, wall)
    base = {(r["config"], r["stage"]): r["pairs_per_s"] for r in rows if r["procs"] == 1}
    for r in rows:
        ref = base.get((r["config"], r["stage"]))
        r["speedup"] = r["pairs_per_s"] / ref if ref else float("nan")
    return rows


def format_ddp(rows: list[dict]) -> str:
    """The rows as a table: one line per config, stage and process count."""
    head = (f"{'config':<7} {'stage':<5} {'procs':>5} {'threads':>7} {'batch':>5} "
            f"{'s/step':>8} {'steps/s':>8} {'pairs/s':>8} {'speedup':>7}")
    lines = [head]
    for r in rows:
        lines.append(f"{r['config']:<7} {r['stage']:<5} {r['procs']:>5} {r['threads']:>7} "
                     f"{r['global_batch']:>5} {r['s_per_step']:>8.3f} {r['steps_per_s']:>8.2f} "
                     f"{r['pairs_per_s']:>8.2f} {r['speedup']:>7.2f}")
    lines.append("batch: pairs (STI: scans) per step over all processes; speedup: pairs/s "
                 "over 1 process; s/step: slowest rank, median after the first step")
    return "\n".join(lines)


# ------------------------------------------------------------- `integer-ros bench` section

def run(args: BenchOptions) -> dict:
    """``bench --sections ddp``: 1 and 2 processes, ``--ddp-configs``, ``--ddp-steps``."""
    configs = tuple(c.strip() for c in args.ddp_configs.split(",") if c.strip())
    device = "cuda" if args.ddp_device == "cuda" else "cpu"
    return {"rows": bench_ddp(args.ddp_steps, [1, 2], configs, device)}


def format_lines(res: dict) -> list[str]:
    return format_ddp(res["rows"]).splitlines()
