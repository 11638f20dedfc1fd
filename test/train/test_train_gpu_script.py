"""scripts/train_gpu.sh: refuses clearly without CUDA, and runs end to end on the CPU with
a tiny schedule (DEVICE=cpu STEPS=2), leaving a loadable student."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
import yaml

ROOT = Path(__file__).resolve().parents[2]
SCRIPT = ROOT / "scripts" / "train_gpu.sh"


def _run(out: Path, timeout: float, **env) -> subprocess.CompletedProcess:
    full = {**os.environ, "PYTHON": sys.executable, **env}
    return subprocess.run(["bash", str(SCRIPT), str(out)], env=full, capture_output=True,
                          text=True, timeout=timeout)


@pytest.mark.skipif(torch.cuda.is_available(), reason="a CUDA device is visible")
def test_refuses_without_cuda_with_a_clear_message(tmp_path):
    proc = _run(tmp_path / "out", 120)
    assert proc.returncode == 2
    assert "no CUDA device" in proc.stderr and "DEVICE=cpu" in proc.stderr
    assert not (tmp_path / "out" / "data").exists()  # nothing simulated


def test_usage_without_an_output_folder():
    proc = subprocess.run(["bash", str(SCRIPT)], capture_output=True, text=True, timeout=60)
    assert proc.returncode != 0 and "usage" in proc.stderr


@pytest.mark.slow
def test_cpu_smoke_run_leaves_a_loadable_student(tmp_path):
    from integer_ros.model.checkpoint import model_from_checkpoint

    out = tmp_path / "out"
    env = dict(DEVICE="cpu", STEPS="2", FRAMES="4", THREADS="1",
               EXTRA="sti.batch_size=1 pairs.batch_size=1 fgc.num_samples=500")
    proc = _run(out, 1800, **env)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    sequences = sorted(p.name for p in (out / "data").iterdir() if p.is_dir())
    assert {"hdl64_a", "os128", "wide_a", "robot"} <= set(sequences)
    _model, meta = model_from_checkpoint(out / "student.pt", torch.device("cpu"))
    assert meta["train_config"]["rotation"]["yaw_deg"] == 180.0
    assert meta["train_config"]["teacher_student"]["steps"] == 2
    assert (out / "teacher_sti.pt").is_file() and (out / "last.pt").is_file()
    assert "weights in" in proc.stdout
    # a second run resumes: nothing is simulated or trained again
    again = _run(out, 600, **env)
    assert again.returncode == 0, again.stderr[-3000:]


def test_sim_only_simulates_the_mix_and_trains_nothing(tmp_path):
    """SIM_ONLY=1 needs no CUDA: it leaves the sequences of the mix (the sources of
    config/distill_allround50.yaml) and no weights."""
    out, data = tmp_path / "out", tmp_path / "mix"
    proc = _run(out, 900, SIM_ONLY="1", FRAMES="2", DATA=str(data), THREADS="1")
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    sequences = {p.name for p in data.iterdir() if (p / "times.txt").is_file()}
    assert {"hdl64_a", "hdl64_b", "os128", "hdl32", "wide_a", "wide_b", "robot"} <= sequences
    assert len((data / "robot" / "times.txt").read_text().split()) == 2
    assert not (out / "student.pt").exists() and not (out / "last.pt").exists()
    recipe = yaml.safe_load((ROOT / "config" / "distill_allround50.yaml").read_text())
    named = {Path(s).name for s in recipe["frames"]["sources"] if s.startswith("data/mix/")}
    assert sequences <= named  # the recipe reads every sequence the script makes
