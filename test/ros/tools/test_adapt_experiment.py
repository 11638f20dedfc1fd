"""`integer-ros adapt-experiment` on a tiny bag: settings derived and printed, nodes run,
checkpoints are scored (with poses by KITTI's bins, without pose-free by time gap), the
register node swaps weights, the before/after table and the curve are written."""

import json

import pytest
from ros_helpers import merge
from test_ros_adapt import OPEN_GUARD, TINY, start_weights  # noqa: F401 (fixture)

from integer_ros.cli.main import main
from integer_ros.config import flatten

pytestmark = [pytest.mark.ros, pytest.mark.slow]  # ~50-90 s: nodes start, 36 s of adaptation


def test_experiment_adapts_swaps_and_scores(sim_bag, start_weights, tmp_path, capsys):  # noqa: F811
    params = merge(TINY, OPEN_GUARD)
    sets = [x for k, v in flatten(params).items() for x in ("--set", f"{k}={v}")]
    rc = main(["adapt-experiment", "--start", str(start_weights), "--adapt-bag", str(sim_bag),
               "--test-bag", str(sim_bag), "--minutes", "0.6", "--rate", "4",
               "--checkpoint-every", "2", "--eval-checkpoints", "3", "--max-pairs-per-bin", "1",
               "--out", str(tmp_path), *sets,
               "--register-set", "model.num_threads=1",
               "--eval-set", "matching.num_samples=300", "--eval-set", "model.num_threads=1"])
    assert rc == 0
    printed = capsys.readouterr().out
    assert "before (start weights)" in printed and "after (adapt-" in printed
    out = tmp_path / "latest"
    data = json.loads((out / "experiment.json").read_text())
    assert data["run"]["exit_codes"] == {"adapt": 0, "register": 0}
    assert data["run"]["register_swaps"] >= 1  # the running node took adapted weights
    curve = data["curve_min"]
    assert len(curve) >= 2 and curve[0][0] == 0.0
    assert all(0.0 < t <= 2.0 for t, _ in curve[1:])  # minutes since the start
    assert set(data["scores"]) >= {"before"} and len(data["scores"]) == len(curve)
    assert (out / "curve.png").stat().st_size > 0 and (out / "table.txt").is_file()
    assert data["metric"].startswith("mRR")
    assert "derived settings" in printed and data["derived_settings"]
    assert all(v["steps"] for v in data["pseudo_labels"].values())

    # the scoring again from the folder alone (as after an interrupted scoring)
    (out / "experiment.json").unlink()
    rc = main(["adapt-experiment", "--start", str(start_weights), "--adapt-bag", str(sim_bag),
               "--test-bag", str(sim_bag), "--score-only", str(out.resolve()),
               "--eval-checkpoints", "3", "--max-pairs-per-bin", "1",
               "--eval-set", "matching.num_samples=300", "--eval-set", "model.num_threads=1"])
    assert rc == 0
    again = json.loads((out / "experiment.json").read_text())
    assert again["run"] == data["run"]  # from run.json, written before the first scoring
    # same pairs, same weights: the same successes (times differ; NaN bins are not equal)
    assert {k: v["mrr"] for k, v in again["scores"].items()} == {
        k: v["mrr"] for k, v in data["scores"].items()}
    assert again["curve_min"] == data["curve_min"]


@pytest.fixture(scope="module")
def unposed_bag(sim_sequence, tmp_path_factory):
    """The simulated bag without /gt/pose: what a new user's sensor gives."""
    import shutil

    from integer_ros.io.bag import convert_kitti

    seq = tmp_path_factory.mktemp("unposed") / "seq"
    shutil.copytree(sim_sequence, seq)
    (seq / "poses.txt").unlink(missing_ok=True)
    bag = seq.parent / "bag"
    convert_kitti(seq, bag)
    return bag


def test_experiment_on_a_bag_without_poses_derives_settings_and_scores_pose_free(
        unposed_bag, start_weights, tmp_path, capsys):  # noqa: F811
    from integer_ros.io.bag import bag_topics

    assert "/gt/pose" not in bag_topics(unposed_bag)
    params = merge(TINY, OPEN_GUARD)
    sets = [x for k, v in flatten(params).items() for x in ("--set", f"{k}={v}")]
    rc = main(["adapt-experiment", "--start", str(start_weights), "--adapt-bag",
               str(unposed_bag), "--test-bag", str(unposed_bag), "--minutes", "0.4",
               "--rate", "4", "--checkpoint-every", "2", "--eval-checkpoints", "2",
               "--max-pairs-per-bin", "2", "--out", str(tmp_path), *sets, "--no-register",
               "--eval-set", "matching.num_samples=300", "--eval-set", "model.num_threads=1",
               "--reference", "chained"])
    assert rc == 0
    printed = capsys.readouterr().out
    assert "10.00 Hz" in printed and "schedule.gap_min_s=0.1" in printed  # derived, printed
    assert "test bag without poses" in printed and "[0,2) s" in printed
    assert "references through the consecutive scans:" in printed
    data = json.loads((tmp_path / "latest" / "experiment.json").read_text())
    assert "consecutive scans, pose-free" in data["metric"] and "schedule.gap_min_s=0.1" in data["derived_settings"]
    before = data["scores"]["before"]
    assert before["pairs"] >= 1 and set(before["bins"]) <= {"[0,2) s", "[2,4) s"}
    assert data["history"] and data["history"][0]["step"] >= 0
    assert data["run"]["exit_codes"] == {"adapt": 0}
