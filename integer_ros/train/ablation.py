"""`integer-ros ablate`: the paper's Table 3 at equal training budget, in one command.

Every variant is the same stage-2 run (same config, seed, pairs, steps) with one component
switched off in the config; all but "w/o STI" start from one shared STI teacher (an earlier
run's ``teacher_sti.pt``, named with ``--teacher``), "w/o STI" from seeded random weights::

    variant     overrides on top of --config
    full        sti.enabled=false model.checkpoint=TEACHER teacher_student.steps=N
    no_abcont   ... abcont.enabled=false     (L = L_reg)
    no_pbsa     ... pbsa.enabled=false       (pass 2 uses the teacher itself)
    no_fgc      ... fgc.enabled=false        (EYOC: SC2-PCR once on all feature matches)
    no_mds      ... mds.enabled=false        (dense view only)
    no_sti      ... model.checkpoint=none    (teacher from random weights)

Each run is ``integer-ros train --resume`` in a child process (one torch thread each,
``--jobs`` at a time), so an interrupted ablation continues where it stopped.  Then every
student is evaluated on the same pairs of the ``--eval`` bags and the table is made:
tIR over the first ``--tir-fraction`` of stage 2 (our "first epoch": the schedule is in
steps, not epochs), mRR, and RR / RRE / RTE in the last distance bin.  The command line
is :mod:`integer_ros.cli.ablate`.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

VARIANTS: dict[str, tuple[str, list[str]]] = {
    "full": ("full", []),
    "no_abcont": ("w/o ABCont", ["abcont.enabled=false"]),
    "no_pbsa": ("w/o PBSA", ["pbsa.enabled=false"]),
    "no_fgc": ("w/o FGC", ["fgc.enabled=false"]),
    "no_mds": ("w/o MDS", ["mds.enabled=false"]),
    "no_sti": ("w/o STI", []),
}


def variant_overrides(name: str, teacher: Path, steps: int) -> list[str]:
    """The ``--set`` list of one variant (see the module docstring)."""
    if name not in VARIANTS:
        from integer_ros.errors import ConfigError

        raise ConfigError(f"ablate: unknown variant '{name}'; use {', '.join(VARIANTS)}")
    start = "none" if name == "no_sti" else str(teacher)
    return ["sti.enabled=false", f"model.checkpoint={start}", f"teacher_student.steps={steps}",
            "model.num_threads=1", "log.progress=false", *VARIANTS[name][1]]


def _train_command(config: Path, out: Path, overrides: list[str]) -> list[str]:
    cmd = [sys.executable, "-m", "integer_ros", "train", "--config", str(config),
           "--out", str(out), "--resume", "--quiet"]
    for item in overrides:
        cmd += ["--set", item]
    return cmd


def run_variants(config: Path, names: list[str], teacher: Path, steps: int, out: Path,
                 jobs: int, extra: list[str], report: Callable[[str], None] | None = None
                 ) -> dict[str, int]:
    """Train every variant (``jobs`` child processes at a time); returns exit codes.

    ``report`` receives a line per run started and finished.
    """
    report = report or (lambda _line: None)
    env = dict(os.environ, OMP_NUM_THREADS="1", OMP_WAIT_POLICY="PASSIVE")
    pending, running, codes = list(names), {}, {}
    while pending or running:
        while pending and len(running) < jobs:
            name = pending.pop(0)
            (out / name).mkdir(parents=True, exist_ok=True)
            log = open(out / name / "train.out", "ab")  # noqa: SIM115 (closed below)
            cmd = _train_command(config, out / name,
                                 variant_overrides(name, teacher, steps) + extra)
            report(f"ablate: training {name}: {' '.join(cmd[3:])}")
            running[name] = (subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT,
                                              env=env), log)
        for name, (proc, log) in list(running.items()):
            if proc.poll() is not None:
                log.close()
                codes[name] = proc.returncode
                del running[name]
                report(f"ablate: {name} finished (exit {proc.returncode})")
        if running:
            time.sleep(2.0)
    return codes


def first_tir(log_csv: Path, fraction: float) -> float:
    """Mean teacher inlier ratio over the first ``fraction`` of stage-2 steps (NaN: none)."""
    from integer_ros.train.logs import read_log

    rows = [r for r in read_log(log_csv) if r["stage"] == "ts"]
    head = rows[:max(1, math.ceil(fraction * len(rows)))] if rows else []
    vals = [float(r["tir"]) for r in head if float(r["tir"]) == float(r["tir"])]
    return sum(vals) / len(vals) if vals else float("nan")


def format_table3(rows: list[dict]) -> str:
    """The paper's Table 3 layout: tIR (first epoch), mRR, RR / RRE / RTE at the last bin."""
    last = rows[0]["summary"]["bins"][-1]["bin"] if rows else "[40,50)"
    head = (f"{'variant':<11} | {'tIR@1st':>7} | {'mRR':>5} | {'RR ' + last:>11} | "
            f"{'RRE deg':>7} | {'RTE cm':>6} | pairs")
    lines = [head, "-" * len(head)]
    for r in rows:
        b = r["summary"]["bins"][-1]
        lines.append(f"{r['label']:<11} | {100 * r['tir_first']:>7.1f} | "
                     f"{r['summary']['mrr']:>5.1f} | {b['rr']:>11.1f} | {b['rre_deg']:>7.2f} | "
                     f"{100 * b['rte_m']:>6.1f} | {r['summary']['pairs']}")
    return "\n".join(lines)


@dataclass(frozen=True)
class AblationOptions:
    """One ablation (the ``ablate`` verb's options)."""

    config: Path  # training YAML
    teacher: Path  # the shared STI teacher checkpoint
    out: Path
    steps: int = 100  # stage-2 steps per variant
    variants: tuple[str, ...] = tuple(VARIANTS)
    jobs: int = 2  # runs at a time (one thread each)
    overrides: tuple[str, ...] = ()  # training overrides for every variant
    eval_bags: tuple[Path, ...] = ()  # bags with ground truth; none: no table
    eval_overrides: tuple[str, ...] = ()  # registrator overrides for the evaluation
    max_pairs_per_bin: int = 10
    tir_fraction: float = 0.2  # the "first epoch" of tIR, as a fraction of stage 2


def run_ablation(opts: AblationOptions, report: Callable[[str], None] | None = None
                 ) -> str | None:
    """Train every variant, then score them on the evaluation bags.

    Writes ``table3.txt`` and ``table3.json`` into ``opts.out``; ``report`` receives a line
    per training started and finished and per student scored.

    Returns:
        The table (:func:`format_table3`), or None without evaluation bags.
    """
    from integer_ros.errors import ConfigError

    names = list(opts.variants)
    for n in names:
        variant_overrides(n, opts.teacher, opts.steps)  # unknown names fail before training
    if not opts.teacher.is_file():
        raise ConfigError(f"ablate: --teacher {opts.teacher} is not a file")
    out = Path(opts.out)
    codes = run_variants(opts.config, names, opts.teacher, opts.steps, out, opts.jobs,
                         list(opts.overrides), report)
    failed = {n: c for n, c in codes.items() if c != 0}
    if failed:
        raise ConfigError(f"ablate: training failed for {failed}; see OUT/<variant>/train.out")
    if not opts.eval_bags:
        return None
    from integer_ros.evaluation.replay import score_checkpoints

    summaries = score_checkpoints({n: out / n / "student.pt" for n in names},
                                  list(opts.eval_bags), opts.max_pairs_per_bin,
                                  list(opts.eval_overrides), report=report)
    rows = [{"variant": n, "label": VARIANTS[n][0], "summary": summaries[n],
             "tir_first": first_tir(out / n / "log.csv", opts.tir_fraction)} for n in names]
    table = format_table3(rows)
    (out / "table3.txt").write_text(table + "\n")
    (out / "table3.json").write_text(json.dumps(
        {"steps": opts.steps, "teacher": str(opts.teacher),
         "bags": [str(b) for b in opts.eval_bags], "max_pairs_per_bin": opts.max_pairs_per_bin,
         "tir_fraction": opts.tir_fraction, "rows": rows}, indent=2, default=float))
    return table
