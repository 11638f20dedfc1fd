"""``integer-ros evaluate BAG --live`` agrees with the offline evaluate on the same pairs."""

import csv
import json
import subprocess
import sys

import numpy as np
import pytest
from ros_helpers import FRAMES

from integer_ros.evaluation.metrics import TestPair

pytestmark = pytest.mark.ros


def test_live_evaluation_matches_offline_on_the_consecutive_pairs(sim_bag, ground_truth,
                                                                   ros_env, tmp_path):
    out = tmp_path / "results"
    proc = subprocess.run(
        [sys.executable, "-m", "integer_ros", "evaluate", str(sim_bag), "--live", "--quiet",
         "--weights", "none", "--set", "matching.num_samples=1000", "--out", str(out)],
        env=ros_env, capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "[0,5)" in proc.stdout and "live latency" in proc.stdout, proc.stdout
    res = out / "latest"
    rows = list(csv.DictReader(open(res / "pairs.csv")))
    assert len(rows) == FRAMES - 1  # every consecutive pair, all in the [0, 5) m bin
    assert all(int(r["source"]) == int(r["target"]) + 1 and r["bin"] == "0" for r in rows)
    summary = json.loads((res / "summary.json").read_text())
    assert summary["bins"][0]["rr"] == 100.0 and summary["node_exit_code"] == 0
    latency = json.loads((res / "latency.json").read_text())
    assert latency["scans"] == FRAMES - 1 and latency["end_to_end_ms_median"] > 0
    assert latency["transfer_ms_median"] < latency["end_to_end_ms_median"]
    # the node's own timing (~/timing) fits inside the latency measured through the graph;
    # how small the overhead is belongs to `integer-ros bench` (CI load once made it
    # 144 ms against 127 ms of node time; idle here it is 5-19 ms)
    assert 0 <= latency["graph_overhead_ms_median"]
    assert latency["node_total_ms_median"] <= latency["end_to_end_ms_median"]
    assert latency["describe_ms_median"] > 0 and latency["register_ms_median"] > 0

    # the recorded poses are a readable MCAP bag
    from integer_ros.io.bag import read_gt_poses

    stamps, T_live = read_gt_poses(res / "poses", topic="/register/relative_pose")
    assert len(stamps) == FRAMES - 1

    # offline, same config, same pairs
    from integer_ros.config import RegistratorConfig, load_config
    from integer_ros.geometry import invert
    from integer_ros.ros.tools.live_eval import offline_outcomes

    cfg = load_config(RegistratorConfig, None,
                      ["model.checkpoint=none", "matching.num_samples=1000"])
    _, T_world = ground_truth
    pairs = [TestPair(int(r["target"]), int(r["source"]), 0, float(r["distance"]),
                      invert(T_world[int(r["target"])]) @ T_world[int(r["source"])])
             for r in rows]
    offline = offline_outcomes(sim_bag, cfg, pairs)
    for live, off in zip(rows, offline):
        assert float(live["rte_m"]) == pytest.approx(off.rte_m, abs=1e-4)
        assert float(live["rre_deg"]) == pytest.approx(off.rre_deg, abs=1e-3)
        assert (live["success"] == "True") == off.success
        assert int(live["num_inliers"]) == pytest.approx(off.num_inliers, abs=1)
    assert np.isfinite([o.rte_m for o in offline]).all()
