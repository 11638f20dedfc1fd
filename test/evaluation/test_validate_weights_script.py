"""scripts/validate_weights.py: scores a candidate against the shipped weights on a posed
set (a real `integer-ros evaluate` run, here the bundled sample bag as the set's bag),
skips a missing set with the command that makes it, and refuses unknown sets."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
SCRIPT = ROOT / "scripts" / "validate_weights.py"


def _run(*args: str, timeout: float = 600) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(SCRIPT), *args], capture_output=True,
                          text=True, timeout=timeout, cwd=ROOT)


def test_a_candidate_row_against_the_shipped_weights_and_a_skipped_set(tmp_path):
    (tmp_path / "eval").mkdir()
    (tmp_path / "eval" / "bag_wide").symlink_to(ROOT / "bags" / "sample_hdl64")
    proc = _run("coarse50", "--sets", "wide,robot", "--max-pairs-per-bin", "1",
                "--data", str(tmp_path), "--set", "registration.pose_alternatives=0")
    assert proc.returncode == 0, proc.stderr
    rows = [line for line in proc.stdout.splitlines() if line.startswith("| wide |")]
    assert len(rows) == 1, proc.stdout
    shipped, candidate = rows[0].strip("| ").split(" | ")[1:]
    cell = r"(\d+\.\d|nan)( / (\d+\.\d|nan))*: (\d+\.\d)"
    assert re.fullmatch(cell, shipped), shipped
    m = re.fullmatch(cell + r" \(([+-]\d+\.\d)\)", candidate)
    assert m, candidate
    assert abs(float(m.group(4)) - float(re.fullmatch(cell, shipped).group(4))
               - float(m.group(5))) < 0.11  # the difference is the two mRRs'
    assert "skipped robot" in proc.stderr and "make_eval_data.sh eval" in proc.stderr
    assert "| robot |" not in proc.stdout


def test_unknown_set_and_nothing_to_score_fail_clearly(tmp_path):
    proc = _run("coarse50", "--sets", "bogus", timeout=60)
    assert proc.returncode == 2 and "unknown sets ['bogus']" in proc.stderr
    proc = _run("coarse50", "--sets", "val", "--data", str(tmp_path), timeout=60)
    assert proc.returncode == 1
    assert "skipped val" in proc.stderr and "make_eval_data.sh split" in proc.stderr
