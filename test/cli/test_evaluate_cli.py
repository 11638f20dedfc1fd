"""`integer-ros evaluate` end to end on a bag the test writes: table, files, comparisons."""

import json

import pytest

from integer_ros.cli.main import main


@pytest.fixture(scope="module")
def small_bag(tmp_path_factory):
    from integer_ros.io.bag import convert_kitti
    from integer_ros.sim import load_sim_config, simulate_sequence

    root = tmp_path_factory.mktemp("eval")
    cfg = load_sim_config(None, ["trajectory.source=procedural", "trajectory.frames=8",
                                 "sensor.preset=vlp16", "seed=11"])
    simulate_sequence(cfg, root / "seq")
    convert_kitti(root / "seq", root / "bag")
    return root / "bag"


def test_compare_scores_methods_on_the_same_pairs(small_bag, tmp_path, capsys):
    rc = main(["evaluate", str(small_bag), "--compare", "fpfh,fpfh-ransac", "--bins", "1,3,6",
               "--out", str(tmp_path), "--quiet", "--set", "matching.num_samples=800",
               "--set", "model.num_threads=1"])
    assert rc == 0
    printed = capsys.readouterr().out
    assert "fpfh+sc2pcr" in printed and "fpfh+ransac" in printed and "[3,6)" in printed
    out = tmp_path / "latest"
    summary = json.loads((out / "summary.json").read_text())
    rows = summary["rows"]
    assert set(rows) == {"fpfh+sc2pcr", "fpfh+ransac"}
    assert rows["fpfh+sc2pcr"]["pairs"] == rows["fpfh+ransac"]["pairs"] == summary[
        "pairs_per_method"] > 0
    # consecutive simulated scans ~1 m apart: the classical path gets the short bin right
    assert rows["fpfh+sc2pcr"]["bins"][0]["rr"] >= 80.0
    assert (out / "recall.png").stat().st_size > 0 and (out / "config.yaml").exists()


def test_unknown_compare_method_is_a_user_error(small_bag, tmp_path, capsys):
    assert main(["evaluate", str(small_bag), "--compare", "icp", "--out", str(tmp_path)]) == 2
    assert "unknown method" in capsys.readouterr().err


def _tiny_checkpoint(path, seed):
    import torch

    from integer_ros.config import ModelConfig
    from integer_ros.model.backbone import ResUNet
    from integer_ros.model.checkpoint import save_checkpoint

    cfg = ModelConfig(channels=(8, 8, 16, 16), tr_channels=(8, 8, 8, 16), out_channels=8,
                      num_threads=1)
    torch.manual_seed(seed)
    return save_checkpoint(path, ResUNet(cfg), cfg, {}, {"role": "test"}, None, 0)


def test_weights_rows_and_pooled_bags(small_bag, tmp_path, capsys):
    """learned@PATH gives one row per checkpoint; several bags pool their pairs."""
    a = _tiny_checkpoint(tmp_path / "run_a" / "student.pt", 0)
    b = _tiny_checkpoint(tmp_path / "run_b" / "student.pt", 1)
    common = ["--bins", "1,3,6", "--quiet", "--set", "matching.num_samples=300",
              "--set", "model.num_threads=1", "--max-pairs-per-bin", "2"]
    assert main(["evaluate", str(small_bag), "--compare", "fpfh", "--out",
                 str(tmp_path / "one"), *common]) == 0
    one = json.loads((tmp_path / "one" / "latest" / "summary.json").read_text())
    assert main(["evaluate", str(small_bag), str(small_bag), "--compare",
                 f"learned@{a},learned@{b},fpfh", "--out", str(tmp_path / "two"), *common]) == 0
    printed = capsys.readouterr().out
    assert "[run_a/student]" in printed and "[run_b/student]" in printed
    two = json.loads((tmp_path / "two" / "latest" / "summary.json").read_text())
    # the command line's learned rows score 64 runner-up poses, and their names say so
    assert set(two["rows"]) == {"learned+sc2pcr+alt64 [run_a/student]",
                                "learned+sc2pcr+alt64 [run_b/student]", "fpfh+sc2pcr"}
    assert two["pairs_per_method"] == 2 * one["pairs"] > 0
    weights = {m["weights"] for m in two["methods"]}
    assert weights == {str(a), str(b), None}
    ids = [m["model_id"] for m in two["methods"][:2]]
    assert ids[0] != ids[1]


def test_weights_only_for_learned(small_bag, tmp_path, capsys):
    assert main(["evaluate", str(small_bag), "--compare", "fpfh@x.pt", "--out",
                 str(tmp_path)]) == 2
    assert "only learned" in capsys.readouterr().err
