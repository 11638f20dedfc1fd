"""``integer-ros soak`` (integer_ros/ros/tools/soak.py): a short soak of a real register node over
loopback DDS whose report holds real figures, and the soak's small helpers."""

import json

import pytest

from integer_ros.cli.main import main
from integer_ros.ros.player import header_stamp_ns
from integer_ros.ros.tools import soak

pytestmark = pytest.mark.ros
SCANS = 40


@pytest.fixture
def tiny_bag(kitti_sequence, tmp_path):
    """6 synthetic 1500-point scans as an MCAP bag (the soak loops it)."""
    from integer_ros.io.bag import convert_kitti

    seq = kitti_sequence(n_frames=6, n_points=1500)
    convert_kitti(seq.path, tmp_path / "bag")
    return tmp_path / "bag"


def run(tmp_path, *argv: str) -> tuple[int, dict]:
    out = tmp_path / "report.json"
    rc = main(["soak", *argv, "--out", str(tmp_path / "results"), "--json", str(out),
               "--quiet"])
    return rc, json.loads(out.read_text())


def test_short_register_soak_reports_real_figures(tiny_bag, tmp_path, capsys):
    rc, report = run(tmp_path, str(tiny_bag), "--scans", str(SCANS), "--sample-every", "2",
                     "--voxel", "0.5", "--set", "model.num_threads=1",
                     "--set", "matching.num_samples=1000")
    c = report["counts"]
    assert c["sent"] == c["answered"] == c["scans_received"] == SCANS
    assert c["timeouts"] == 0 and c["dropped_scans"] == 0 and c["bad_messages"] == 0
    assert c["registrations"] == SCANS - 1 and c["worker_errors"] == 0
    assert c["node_exit_code"] == 0
    # the collector's figures from the node's diagnostics (heap.GcPauses)
    assert isinstance(c["gc_full_collections"], int) and float(c["gc_pause_max_ms"]) >= 0.0
    samples = report["samples"]
    assert [s["scans"] for s in samples] == list(range(0, SCANS + 1, 2))
    assert all(s["rss_kb"] > 50_000 and s["hwm_kb"] >= s["rss_kb"] for s in samples)
    assert all(s["threads"] > 1 and s["fds"] > 3 for s in samples)
    assert [s["t_s"] for s in samples] == sorted(s["t_s"] for s in samples)
    v = report["verdict"]
    assert report["warmup_scans"] == 4 and v["judged_samples"] == 19 and v["window_samples"] == 2
    assert v["threads_start"] > 1 and v["fds_start"] > 3 and v["rss_baseline_kb"] > 50_000
    assert v["rss_end_kb"] == samples[-1]["rss_kb"] and v["rss_max_kb"] >= v["rss_end_kb"]
    # a healthy node over 40 scans: PASS, exit 0 (a leak of ~1 MB a scan fails it)
    assert report["passed"] and not report["reasons"] and rc == 0, report["reasons"]
    assert report["bag_scans"] == 6 and 0 < report["points_per_scan_median"] < 1500
    printed = capsys.readouterr().out
    assert "RSS growth after warm-up" in printed and "PASS" in printed and "FAIL" not in printed
    results = tmp_path / "results" / "latest"
    assert (results / "register_node.log").is_file() and (results / "report.json").is_file()
    assert "qos: reliable" in (results / "register_params.yaml").read_text()


@pytest.mark.slow
def test_adapt_soak_trains_and_checkpoints(tiny_bag, tmp_path):
    rc, report = run(tmp_path, str(tiny_bag), "--node", "adapt", "--scans", "150",
                     "--rate", "10")
    c = report["counts"]
    assert c["sent"] == c["scans_received"] == 150 and c["worker_errors"] == 0
    assert c["steps"] > 10 and c["checkpoints_written"] >= 1 and c["node_exit_code"] == 0
    assert c["evicted_scans"] == 100  # the preset's 50-scan buffer is full: memory is bounded
    ckpts = sorted((tmp_path / "results" / "latest" / "adapt_checkpoints").glob("adapt-*.pt"))
    assert 1 <= len(ckpts) <= 3  # keep_last
    assert len(report["samples"]) == 151 and rc == (0 if report["passed"] else 1)


def test_with_stamp_rewrites_only_the_header_stamp():
    import numpy as np
    from rclpy.serialization import serialize_message

    from integer_ros.io.cloud import Cloud
    from integer_ros.ros.msgs import cloud_to_msg

    raw = serialize_message(cloud_to_msg(Cloud(np.ones((5, 3), np.float32)), stamp_ns=7))
    new = soak.with_stamp(raw, 1_700_000_000_123_456_789)
    assert header_stamp_ns(new) == 1_700_000_000_123_456_789
    assert new[:4] == raw[:4] and new[12:] == raw[12:]
