"""`integer-ros bench` prints a table per section and writes the figures as JSON.

Each section runs once at its smallest size (simulated scans thinned to a few thousand
points, one repeat), so these tests check the plumbing and the report, not the speed.
"""

import json

import pytest
from ros_support import import_ros

from integer_ros.bench import pipeline
from integer_ros.bench.common import RANDOM_WEIGHTS
from integer_ros.cli.main import main

QUICK = ["--repeats", "1", "--scan-source", "sim", "--points", "3000"]


def bench(tmp_path, capsys, *args):
    """Run ``integer-ros bench ARGS --json``; (JSON, printed text)."""
    out = tmp_path / "bench.json"
    assert main(["bench", *args, "--json", str(out)]) == 0
    return json.loads(out.read_text()), capsys.readouterr().out


def positive(stats: dict) -> bool:
    return stats["runs"] >= 1 and 0 < stats["median_ms"] <= stats["p95_ms"] + 1e-9


def test_sim_section_prints_and_writes_json(tmp_path, capsys):
    data, text = bench(tmp_path, capsys, "--sections", "sim", "--scans", "1")
    rows = {r["sensor"]: r for r in data["sim"]["rows"]}
    assert set(rows) == {"hdl64", "hdl32", "vlp16"}
    assert rows["hdl64"]["rays"] > rows["hdl32"]["rays"] > 0 and rows["hdl64"]["median_s"] > 0
    assert "hdl64" in text and data["machine"]["cpus"] >= 1


def test_stages_section_times_every_stage_and_names_weights_and_threads(
        tmp_path, capsys, one_torch_thread):
    from integer_ros.bench.stages import STAGES

    data, text = bench(tmp_path, capsys, "--sections", "stages", "--threads", "1", *QUICK)
    res = data["stages"]
    assert [r["stage"] for r in res["rows"]] == list(STAGES) and res["devices"][0] == "cpu"
    by = {r["stage"]: r for r in res["rows"]}
    # kernel maps: a first forward minus a second, clipped at 0; at 3000 points the maps
    # take about a millisecond, within the two forwards' noise
    assert all(positive(r["cpu"]) for r in res["rows"] if r["stage"] != "kernel maps")
    assert by["kernel maps"]["cpu"]["median_ms"] >= 0
    assert by["total"]["per"] == "pair" and by["backbone"]["per"] == "scan"
    # the facade does at least the backbone work of its two scans
    assert by["total"]["cpu"]["median_ms"] > by["backbone"]["cpu"]["median_ms"]
    assert res["points_mean"] == 3000
    if res["weights"] == RANDOM_WEIGHTS:  # config/train_kitti.yaml's widths
        assert res["widths"] == {"channels": [32, 48, 64, 96], "tr_channels": [48, 48, 48, 64]}
    else:
        assert res["weights"].endswith(".pt")
    assert data["machine"]["torch_threads"] == 1 and "torch_threads 1" in text
    assert f"weights: {res['weights']}" in text and "kernel maps" in text
    assert res["num_samples"] == 5000 and "5000 matched samples" in text


def test_stages_section_matches_the_samples_asked_for(tmp_path, capsys, one_torch_thread):
    data, text = bench(tmp_path, capsys, "--sections", "stages", "--threads", "1", *QUICK,
                       "--samples", "400")
    assert data["stages"]["num_samples"] == 400 and "400 matched samples" in text
    assert main(["bench", "--sections", "stages", *QUICK, "--samples", "-1"]) == 2


def test_stages_section_times_several_networks_side_by_side(tmp_path, capsys, one_torch_thread):
    from integer_ros.config import ModelConfig
    from integer_ros.model.checkpoint import save_checkpoint
    from integer_ros.train.optim import build_model

    paths = []
    for name, ch in (("wide", (16, 16, 16, 16)), ("thin", (4, 8, 8, 8))):
        cfg = ModelConfig(checkpoint="none", channels=ch, tr_channels=(8, 8, 8, 8))
        paths.append(save_checkpoint(tmp_path / f"{name}.pt", build_model(cfg, 0, "cpu"), cfg))
    data, text = bench(tmp_path, capsys, "--sections", "stages", "--threads", "1", *QUICK,
                       "--weights", ",".join(str(p) for p in paths))
    res = data["stages"]
    assert res["devices"] == ["cpu-wide", "cpu-thin"]
    assert res["networks"]["thin"]["widths"]["channels"] == [4, 8, 8, 8]
    assert res["networks"]["wide"]["weights"] == str(paths[0])
    by = {r["stage"]: r for r in res["rows"]}
    assert positive(by["backbone"]["cpu-wide"]) and positive(by["backbone"]["cpu-thin"])
    assert "cpu-thin med ms" in text and "[4, 8, 8, 8]/[8, 8, 8, 8]" in text
    assert main(["bench", "--sections", "stages", *QUICK, "--weights", "none"]) != 0
    assert "--weights 'none' names no checkpoint" in capsys.readouterr().err


def test_sc2pcr_section_recovers_the_pose_and_states_the_targets(tmp_path, capsys):
    data, text = bench(tmp_path, capsys, "--sections", "sc2pcr", "--repeats", "1",
                       "--correspondences", "300,2000")
    rows = {r["correspondences"]: r for r in data["sc2pcr"]["rows"]}
    assert set(rows) == {300, 2000} and data["sc2pcr"]["inlier_ratio"] == 0.3
    assert rows[2000]["target_ms"] == 30.0 and rows[300]["target_ms"] is None
    for r in rows.values():
        assert positive(r["cpu"]) and r["cpu"]["ok"] and r["cpu"]["inliers"] > 0
    assert isinstance(rows[2000]["cpu"]["meets_target"], bool)
    assert "2000 <= 30 ms, 8000 <= 150 ms" in text
    stages = rows[2000]["cpu"]["stages_ms"]
    assert {"compatibility", "eigenvector", "sc2", "consensus", "refine"} <= set(stages)
    assert 0 < sum(stages.values()) <= rows[2000]["cpu"]["p95_ms"] * 1.01  # one run: p95 = it
    assert "2000 stages ms: compatibility" in text


def test_sc2pcr_section_refuses_bad_sizes():
    assert main(["bench", "--sections", "sc2pcr", "--correspondences", "10,x"]) == 2


def test_scaling_section_reports_voxels_and_cost_per_voxel(tmp_path, capsys):
    data, text = bench(tmp_path, capsys, "--sections", "scaling", "--repeats", "1",
                       "--scan-source", "sim", "--sizes", "2000,5000")
    rows = data["scaling"]["rows"]
    assert [r["points"] for r in rows] == [2000, 5000]
    assert 0 < rows[0]["voxels"] < rows[1]["voxels"] <= 5000
    for r in rows:
        assert positive(r["cpu"]) and r["cpu"]["ms_per_1k_voxels"] > 0
    assert "ms/1k vox" in text and "5000" in text


def test_train_section_times_steps_and_fgcm_passes(tmp_path, capsys):
    data, text = bench(tmp_path, capsys, "--sections", "train", *QUICK)
    res = data["train"]
    rows = {r["what"]: r for r in res["rows"]}
    assert {"step", "fgcm pass 1"} <= set(rows)
    assert positive(rows["step"]["cpu"]) and positive(rows["fgcm pass 1"]["cpu"])
    assert rows["step"]["cpu"]["median_ms"] > rows["fgcm pass 1"]["cpu"]["median_ms"]
    assert rows["fgcm pass 1"]["paper_gpu_s"] == 0.75 and rows["step"]["paper_gpu_s"] is None
    if res["weights"] == RANDOM_WEIGHTS:
        assert res["widths"] == [[32, 48, 64, 96], [48, 48, 48, 64]]  # config/train_kitti.yaml
    assert 0 < res["points_per_scan"] <= 3000 and "paper GPU s" in text


def test_alternatives_section_compares_methods_on_pairs_with_ground_truth(tmp_path, capsys):
    data, text = bench(tmp_path, capsys, "--sections", "alternatives", "--pairs", "1", *QUICK)
    res = data["alternatives"]
    rows = {r["method"]: r for r in res["rows"]}
    assert set(rows) == {"fpfh+ransac", "fpfh+sc2pcr", "learned+sc2pcr", "register node",
                         "node, in turn"}
    assert len(res["pairs"]) == 1 and 5.0 <= res["pairs"][0]["distance_m"] < 10.0
    for r in rows.values():
        assert positive(r["cpu"]) and r["cpu"]["scored"] == 1 and r["cpu"]["x_learned"] > 0
    assert rows["learned+sc2pcr"]["cpu"]["x_learned"] == pytest.approx(1.0)
    assert rows["learned+sc2pcr"]["cpu"]["method_used"] == "learned+sc2pcr"
    assert rows["fpfh+sc2pcr"]["cpu"]["method_used"] == "fpfh+sc2pcr" and "x learned" in text
    assert rows["fpfh+ransac"]["cpu"]["method_used"] == "fpfh-ransac"
    node = rows["register node"]["cpu"]
    assert node["weights"] == "coarse50" and node["method_used"].startswith(("learned", "fpfh"))
    assert node["torch_threads"] == 1 and res["node_threads"] == 1  # model.num_threads
    import torch

    bench_threads = data["machine"]["torch_threads"]
    assert rows["learned+sc2pcr"]["cpu"]["torch_threads"] == bench_threads
    assert torch.get_num_threads() == bench_threads  # restored after the node's row
    assert res["ransac_over_node"] == pytest.approx(
        rows["fpfh+ransac"]["cpu"]["median_ms"] / node["median_ms"])
    assert f"FPFH + RANSAC takes {res['ransac_over_node']:.1f}x the register node's" in text
    in_turn = rows["node, in turn"]["cpu"]  # the same registrator, the pair's scans in turn
    assert in_turn["weights"] == "coarse50" and in_turn["success"] == node["success"]
    assert in_turn["rte_m"] == pytest.approx(node["rte_m"], abs=1e-9)
    assert res["ransac_over_node_in_turn"] == pytest.approx(
        rows["fpfh+ransac"]["cpu"]["median_ms"] / in_turn["median_ms"])


@pytest.mark.ros
@pytest.mark.slow  # two nodes start and replay (~35-50 s)
def test_memory_section_reads_the_peak_rss_of_both_nodes(tmp_path, capsys):
    import_ros("rclpy")
    data, text = bench(tmp_path, capsys, "--sections", "memory", "--scans", "3",
                       "--scan-source", "sim", "--points", "3000")
    rows = {r["node"]: r for r in data["memory"]["rows"]}
    assert set(rows) == {"register", "adapt"}
    assert rows["register"]["answered"] == 3 and rows["register"]["target_mb"] == 1500
    assert rows["adapt"]["steps"] >= 1 and rows["adapt"]["worker_errors"] == 0
    assert rows["adapt"]["scans_received"] == 3 and rows["adapt"]["target_mb"] == 6000
    for r in rows.values():
        # a python process with torch holds far more than 100 MB; the peak is >= now
        assert 100 < r["rss_end_mb"] <= r["peak_rss_mb"] and isinstance(r["within_target"], bool)
    assert "peak RSS MB" in text


def test_threads_section_times_main_and_worker_per_thread_count(tmp_path, capsys):
    data, text = bench(tmp_path, capsys, "--sections", "threads", "--threads", "2", *QUICK)
    rows = data["threads"]["rows"]
    assert [r["threads"] for r in rows] == [1, 2]
    for r in rows:
        for caller in ("main", "worker"):
            assert positive(r[caller]["describe"]) and positive(r[caller]["register"])
    assert "worker" in text and "describe vs main" in text


def test_pipeline_section_runs_the_nodes_loop_three_ways(tmp_path, capsys):
    data, text = bench(tmp_path, capsys, "--sections", "pipeline", "--scans", "6", *QUICK)
    res = data["pipeline"]
    ways = {(r["way"], r["max_range"]) for r in res["rows"]}
    assert ways == {(w, m) for w, _, _ in pipeline.WAYS for m in pipeline.RANGES}
    for r in res["rows"]:
        assert r["ms_per_scan"] > 0 and len(r["ms_per_scan_runs"]) == 1
        # every scan of the run has a latency: the pipelined one registers all of them too
        assert r["latency"]["runs"] == 6 and positive(r["latency"])
    assert res["weights"] == "coarse50" and res["scans_per_run"] == 6
    assert "pipelined" in text and "vs 1 thread" in text


def test_bounce_keeps_neighbours():
    order = pipeline._bounce(4, 9)
    assert order == [0, 1, 2, 3, 2, 1, 0, 1, 2]
    assert pipeline._bounce(1, 3) == [0, 0, 0]


def test_gil_section_pauses_per_step_in_open3d_and_compiled(tmp_path, capsys):
    data, text = bench(tmp_path, capsys, "--sections", "gil", "--threads", "1", *QUICK)
    rows = {r["step"]: r for r in data["gil"]["rows"]}
    for kind in ("normals", "FPFH", "overlap score"):
        assert {f"{kind}, Open3D", f"{kind}, compiled"} <= set(rows)
    assert any(k.startswith("register_features (auto)") for k in rows)
    for r in rows.values():
        assert r["median_ms"] > 0 and 0 < r["longest_pause_ms"] <= r["worst_pause_ms"]
    assert data["gil"]["keypoints"] > 100 and "longest gap" in text


def test_unknown_section_is_refused():
    assert main(["bench", "--sections", "gpu-magic"]) == 2


@pytest.mark.slow  # two torchrun launches (~30-60 s)
def test_ddp_section_times_one_and_two_processes(tmp_path, capsys):
    out = tmp_path / "bench.json"
    assert main(["bench", "--sections", "ddp", "--ddp-configs", "smoke", "--ddp-steps", "2",
                 "--json", str(out)]) == 0
    rows = json.loads(out.read_text())["ddp"]["rows"]
    assert sorted((r["stage"], r["procs"]) for r in rows) == [("sti", 1), ("sti", 2),
                                                              ("ts", 1), ("ts", 2)]
    assert all(r["s_per_step"] > 0 and r["global_batch"] == r["procs"] for r in rows)
    assert "speedup" in capsys.readouterr().out


def test_sc2pcr_section_baseline_column_and_thread_list(tmp_path, capsys):
    """--baseline times the pre-compiled-kernel SC2 product beside the default, per
    thread count; the header names the CPU and the kernels."""
    data, text = bench(tmp_path, capsys, "--sections", "sc2pcr", "--repeats", "1",
                       "--correspondences", "600", "--threads", "1,2", "--baseline")
    by = data["sc2pcr"]["by_threads"]
    assert set(by) == {"1", "2"}
    for res in by.values():
        assert res["devices"][:2] == ["cpu", "cpu-baseline"]
        (row,) = res["rows"]
        assert row["cpu"]["ok"] and row["cpu-baseline"]["ok"]
        assert row["cpu"]["inliers"] == row["cpu-baseline"]["inliers"]  # exact kernels
    m = data["machine"]
    assert m["cpu"] and m["sc2_product"] in ("bits", "int8", "float32")
    assert m["kernel_maps"].startswith(("numba", "pytorch"))
    assert m["match_argmax"] in ("compiled", "torch") and "match_argmax" in text
    assert "sc2_product" in text and "[sc2pcr] 2 threads" in text


def test_bench_refuses_a_bad_thread_list():
    assert main(["bench", "--sections", "sc2pcr", "--threads", "1,x"]) == 2
