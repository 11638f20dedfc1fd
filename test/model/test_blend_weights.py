"""scripts/blend_weights.py: (1 - t) * A + t * B of two checkpoints of one network, an
ordinary checkpoint that loads; networks of other widths are refused."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import torch

from integer_ros.model.checkpoint import (
    bundled_checkpoint_path,
    checkpoint_id,
    load_checkpoint,
    model_from_checkpoint,
)

ROOT = Path(__file__).resolve().parents[2]
SCRIPT = ROOT / "scripts" / "blend_weights.py"


def _blend(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(SCRIPT), *args], capture_output=True,
                          text=True, timeout=120, cwd=ROOT)


def test_the_blend_lies_between_its_sources_and_loads(tmp_path):
    out = tmp_path / "blend.pt"
    proc = _blend("default", "mix", "0.25", str(out))
    assert proc.returncode == 0, proc.stderr
    a = load_checkpoint(bundled_checkpoint_path("default"))["weights"]
    b = load_checkpoint(bundled_checkpoint_path("mix"))["weights"]
    state = load_checkpoint(out)
    w = state["weights"]
    moved = 0
    for k, v in w.items():
        if v.is_floating_point():
            torch.testing.assert_close(v, 0.75 * a[k] + 0.25 * b[k])
            moved += int(not torch.equal(a[k], b[k]))
        else:  # batch-norm step counters are B's
            assert torch.equal(v, b[k])
    assert moved > 10  # the two sources differ, so the blend is a third network
    assert state["extra"]["blend"] == {"a": checkpoint_id(bundled_checkpoint_path("default")),
                                       "b": checkpoint_id(bundled_checkpoint_path("mix")),
                                       "t": 0.25}
    assert checkpoint_id(out) in proc.stdout
    _, meta = model_from_checkpoint(out)
    assert tuple(meta["model_cfg"].channels) == (32, 48, 64, 96)


def test_other_widths_and_a_share_outside_0_1_are_refused(tmp_path):
    proc = _blend("default", "narrow", "0.5", str(tmp_path / "x.pt"))
    assert proc.returncode == 1 and "not the same network" in proc.stderr
    assert not (tmp_path / "x.pt").exists()
    proc = _blend("default", "mix", "1.5", str(tmp_path / "x.pt"))
    assert proc.returncode == 2 and "T must lie in [0, 1]" in proc.stderr
