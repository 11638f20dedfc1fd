"""scripts/auto_report.py: the register node's config or, with --cli, the command line's;
a real run on the bundled sample bag prints both paths' recall and the cost of auto."""

from __future__ import annotations

import importlib.util
import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
SCRIPT = ROOT / "scripts" / "auto_report.py"


def _module():
    spec = importlib.util.spec_from_file_location("auto_report", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_cli_takes_the_command_lines_config_and_the_default_the_nodes():
    from integer_ros.cli.common import registrator_config
    from integer_ros.config import RegisterNodeConfig

    report = _module()
    node, cli = report.config([], False), report.config(["data.min_range=1"], True)
    want_node, want_cli = RegisterNodeConfig(), registrator_config(None, [])
    assert node.registration.method == cli.registration.method == "auto"
    assert (node.model.checkpoint, node.matching.num_samples, node.data.voxel_size) == (
        want_node.model.checkpoint, want_node.matching.num_samples, want_node.data.voxel_size)
    assert (cli.model.checkpoint, cli.matching.num_samples, cli.data.max_range,
            cli.registration.auto_min_inliers) == (
        want_cli.model.checkpoint, want_cli.matching.num_samples, want_cli.data.max_range,
        want_cli.registration.auto_min_inliers)
    assert cli.matching.num_samples != node.matching.num_samples  # 5000 against 1200
    assert cli.data.min_range == 1.0  # --set still applies


def test_a_run_prints_recall_and_the_cost_of_auto():
    proc = subprocess.run([sys.executable, str(SCRIPT), "bags/sample_hdl64", "5,10,20", "1",
                           "1", "--cli", "--set", "registration.pose_alternatives=0"],
                          capture_output=True, text=True, timeout=600, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr[-3000:]
    for path in ("learned", "auto", "fpfh"):
        assert re.search(rf"^{path}\s+RR per bin( +\d+\.\d){{2}} \| mRR +\d+\.\d$",
                         proc.stdout, re.MULTILINE), proc.stdout
    m = re.search(r"median s/pair: learned (\d+\.\d+), auto (\d+\.\d+), ratio (\d+\.\d+); "
                  r"FPFH ran on (\d+) % of pairs", proc.stdout)
    assert m, proc.stdout
    learned, auto, ratio = (float(m.group(k)) for k in (1, 2, 3))
    # the times are printed to 10 ms, the ratio is of the unrounded ones
    assert learned > 0 and auto > 0 and abs(ratio - auto / learned) < 0.05 * ratio
