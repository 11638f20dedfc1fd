"""`integer-ros bench`: prints a table per section and writes all figures as JSON.

Each section is a small module with ``run(options) -> dict`` (options:
:class:`integer_ros.bench.options.BenchOptions`) and ``format_lines(dict)``;
this file only parses the options, states the machine and dispatches:

  sim           simulator ray casting per sensor preset           (simulator.py)
  stages        per-stage cost of one registration                 (stages.py)
  sc2pcr        SC2-PCR against the number of correspondences      (sc2pcr_sweep.py)
  scaling       register cost against scan size                    (scaling.py)
  memory        peak RSS of the register and adapt nodes (ROS 2)   (memory.py)
  train         teacher-student step and FGCM pass                 (training.py)
  alternatives  FPFH+RANSAC, FPFH+SC2-PCR and the learned path     (alternatives.py)
  ddp           training steps/s with 1 and 2 torchrun processes   (ddp.py)
  threads       one registration from the main thread vs a worker  (threads.py)
  gil           how long each per-scan step keeps other threads out (gil.py)
  pipeline      the register node's loop: in turn and pipelined     (pipeline.py)

Timings are median and p95 over ``--repeats`` runs; sections that run torch add a cuda
column where CUDA is available.  Heavy imports wait until a section runs.
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import platform
from dataclasses import replace
from pathlib import Path

MODULES = {"sim": "simulator", "stages": "stages", "sc2pcr": "sc2pcr_sweep",
           "scaling": "scaling", "memory": "memory", "train": "training",
           "alternatives": "alternatives", "ddp": "ddp", "threads": "threads",
           "gil": "gil", "pipeline": "pipeline"}
SECTIONS = tuple(MODULES)


def add_verbs(sub) -> None:
    p = sub.add_parser("bench", help="benchmarks: print figures and write JSON",
                       description="Benchmarks with the machine and thread count stated. "
                                   f"Sections: {', '.join(SECTIONS)} (or 'all').")
    p.add_argument("--sections", default="sim", help=f"comma list of {', '.join(SECTIONS)}, "
                   "or all (default: sim)")
    p.add_argument("--repeats", type=int, default=5,
                   help="timed runs per figure (median and p95 over them; default 5)")
    p.add_argument("--threads", default="0",
                   help="torch intra-op threads, or a comma list (e.g. 1,2) to run the "
                        "sections once per count (default: torch's default)")
    p.add_argument("--baseline", action="store_true",
                   help="stages, sc2pcr: add a cpu-baseline column timed with the pure-PyTorch "
                        "kernel maps and the GEMM SC2 product, interleaved with the default "
                        "kernels (before/after in one run)")
    p.add_argument("--weights", default="",
                   help="stages: comma list of checkpoints ('default': the shipped weights) "
                        "timed side by side, runs interleaved, a column each")
    p.add_argument("--samples", type=int, default=0,
                   help="stages: matched samples per scan (0: the CLI's 5000; the register "
                        "node takes 2000)")
    p.add_argument("--cpu-isa", choices=("native", "avx2", "avx512"), default="native",
                   help="cap oneDNN and MKL at this instruction set; avx2/avx512 also keep "
                        "the SC2 product off AMX (what a CPU without AMX runs)")
    p.add_argument("--scan-source", choices=("auto", "real", "sim"), default="auto",
                   help="auto: ../shared/data/kitti_real_11 when present, else simulated "
                        "HDL-64E scans")
    p.add_argument("--points", type=int, default=0,
                   help="resize every scan to this many points (0: as read; small values "
                        "make quick checks)")
    p.add_argument("--scans", type=int, default=None,
                   help="sim: timed scans per sensor (10); memory: scans fed to each node (4); "
                        "pipeline: scans per run (30)")
    p.add_argument("--correspondences", default=None,
                   help="sc2pcr: comma list (default 500,1000,2000,4000,8000)")
    p.add_argument("--sizes", default=None,
                   help="scaling: comma list of points per scan (default 30000,60000,120000,"
                        "250000)")
    p.add_argument("--pairs", type=int, default=3, help="alternatives: pairs (default 3)")
    p.add_argument("--gap", type=int, default=1, help="train: frame gap of the pairs (1)")
    p.add_argument("--adapt-steps", type=int, default=1,
                   help="memory: adaptation steps before the adapt node is measured (1)")
    p.add_argument("--ddp-steps", type=int, default=4,
                   help="ddp: steps of each stage per run (first one untimed; default 4)")
    p.add_argument("--ddp-configs", default="smoke,kitti",
                   help="ddp: smoke (tiny) and/or kitti (shipped widths)")
    p.add_argument("--ddp-device", choices=("cpu", "cuda"), default="cpu")
    p.add_argument("--json", type=Path, default=None, help="write the figures here")
    p.set_defaults(func=run_bench)


def machine() -> dict:
    import torch

    from integer_ros.bench.kernels import in_use

    info = {"cpu": None, "machine": platform.machine(), "cpus": os.cpu_count(),
            "python": platform.python_version(), "torch": torch.__version__,
            "torch_threads": torch.get_num_threads(),
            "load_avg_1m": round(os.getloadavg()[0], 2)}
    kernels = in_use()
    info["cpu"] = kernels.pop("cpu_model")
    info.update(kernels)
    if torch.cuda.is_available():
        info["cuda"] = torch.cuda.get_device_name(0)
    return info


def _thread_counts(text: str) -> list[int] | None:
    try:
        counts = [int(x) for x in str(text).split(",") if x.strip()]
    except ValueError:
        return None
    return counts if counts and min(counts) >= 0 else None


def _wanted(text: str) -> list[str] | None:
    wanted = [s.strip() for s in text.split(",") if s.strip()]
    if wanted == ["all"]:
        return list(SECTIONS)
    unknown = sorted(set(wanted) - set(SECTIONS))
    if unknown or not wanted:
        print(f"integer-ros bench: unknown section(s) {', '.join(unknown) or '(none)'}; "
              f"use {', '.join(SECTIONS)} or all")
        return None
    return [s for s in SECTIONS if s in wanted]


def options_from_args(args: argparse.Namespace):
    from dataclasses import fields

    from integer_ros.bench.options import BenchOptions

    values = {f.name: getattr(args, f.name) for f in fields(BenchOptions)}
    values["threads"] = 0  # run_bench sets one count per pass
    return BenchOptions(**values)


def run_bench(args: argparse.Namespace) -> int:
    wanted = _wanted(args.sections)
    if wanted is None:
        return 2
    counts = _thread_counts(args.threads)
    if (args.repeats < 1 or counts is None or args.points < 0 or args.pairs < 1
            or args.samples < 0):
        print("integer-ros bench: --repeats and --pairs must be >= 1, --threads (a comma "
              "list), --points and --samples >= 0")
        return 2
    from integer_ros.bench.kernels import apply_isa

    apply_isa(args.cpu_isa)  # before torch loads oneDNN and MKL
    import torch

    base = options_from_args(args)
    out = {"repeats": args.repeats}
    for i, n in enumerate(counts):
        if n:
            torch.set_num_threads(n)
        opts = replace(base, threads=n)  # the sections read one count
        info = machine()
        out.setdefault("machine", info)
        print(("" if i == 0 else "\n") + "machine: "
              + ", ".join(f"{k} {v}" for k, v in info.items())
              + f"; median and p95 over {args.repeats} runs")
        for name in wanted:
            mod = importlib.import_module(f"integer_ros.bench.{MODULES[name]}")
            res = mod.run(opts)
            if len(counts) == 1:
                out[name] = res
            else:
                out.setdefault(name, {"by_threads": {}})["by_threads"][str(n)] = res
            print(f"\n[{name}]" + (f" {n} threads" if len(counts) > 1 else ""))
            print("\n".join(mod.format_lines(res)))
            if args.json:  # after every section: a long run killed midway keeps what it has
                args.json.write_text(json.dumps(out, indent=2, default=float))
    return 0
