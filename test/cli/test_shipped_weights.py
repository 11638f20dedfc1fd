"""The shipped weights keep the README's figure on the bundled sample bag (slow).

README, "sample bag, shipped weights, auto": RR 100 / 100 / 100 / 100 / 90, mRR 98.0
(`make demo`: ``evaluate bags/sample_hdl64 --max-pairs-per-bin 10``, the default method).  One pair
is 10 points of its bin and 2 of mRR; MARGIN allows two pairs (thread-count rounding can
flip a pair at a threshold), so a real loss of accuracy fails.
"""

import json
from pathlib import Path

import pytest

from integer_ros.cli.main import main

SAMPLE_BAG = Path(__file__).resolve().parents[2] / "bags" / "sample_hdl64"
README_MRR = 98.0
MARGIN = 4.0


@pytest.mark.slow
def test_shipped_weights_keep_the_documented_mrr_on_the_sample_bag(tmp_path, capsys):
    rc = main(["evaluate", str(SAMPLE_BAG), "--max-pairs-per-bin", "10", "--out",
               str(tmp_path), "--quiet"])
    assert rc == 0
    printed = capsys.readouterr().out
    summary = json.loads((tmp_path / "latest" / "summary.json").read_text())
    (method,) = summary["methods"]
    assert method["weights"] is None and method["method"].startswith("auto"), method
    assert summary["pairs"] == 50
    assert summary["mrr"] >= README_MRR - MARGIN, printed
