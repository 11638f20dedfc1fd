"""Training config, frame stores (KITTI folder, scans-only folder, MCAP bag), schedule."""

from pathlib import Path

import numpy as np
import pytest
from test_train_smoke import true_poses, write_sequence  # noqa: I001 (test helpers)

from integer_ros.errors import ConfigError, DatasetError
from integer_ros.geometry import invert
from integer_ros.train.config import TrainConfig, load_train_config
from integer_ros.train.data import (
    PairSchedule,
    build_store,
    frame_gap,
    open_stores,
    pair_starts,
    sti_frames,
)

ROOT = Path(__file__).resolve().parents[2]


# --------------------------------------------------------------------------- config

@pytest.mark.parametrize("name", ["train_kitti.yaml", "train_smoke.yaml"])
def test_shipped_recipes_load(name):
    cfg = load_train_config(ROOT / "config" / name)
    assert isinstance(cfg, TrainConfig)


def test_unknown_and_bad_keys_are_errors():
    with pytest.raises(ConfigError, match="unknown config key.*'fgc'.*top_k"):
        load_train_config(None, ["fgc.top_k=0.4"])
    with pytest.raises(ConfigError, match="pbsa.enabled: expected true/false"):
        load_train_config(None, ["pbsa.enabled=maybe"])
    with pytest.raises(ConfigError, match="gap_min <= gap_max"):
        load_train_config(None, ["pairs.gap_min=40"])
    with pytest.raises(ConfigError, match="optim.name"):
        load_train_config(None, ["sti.optim.name=lbfgs"])


def test_every_component_has_a_switch():
    cfg = load_train_config(None, [f"{c}.enabled=false" for c in
                                   ("sti", "pbsa", "fgc", "abcont", "mds")])
    assert not any(getattr(cfg, c).enabled for c in ("sti", "pbsa", "fgc", "abcont", "mds"))


# --------------------------------------------------------------------------- schedule

def test_gap_grows_linearly_from_1_to_30():
    gaps = [frame_gap(s, 291, 1, 30) for s in range(291)]
    assert gaps[0] == 1 and gaps[-1] == 30 and gaps[145] in (15, 16)
    assert all(b >= a for a, b in zip(gaps, gaps[1:]))
    assert frame_gap(0, 0, 1, 30) == 1


def test_ramp_steps_reach_gap_max_early_and_stay():
    cfg = load_train_config(None, ["pairs.ramp_steps=10"]).pairs
    sched = PairSchedule([100], cfg, total_steps=50, seed=0)
    gaps = [sched.gap(s) for s in range(50)]
    assert gaps[0] == 1 and gaps[9] == 30 and set(gaps[9:]) == {30}
    assert PairSchedule([100], load_train_config(None, []).pairs, 50, 0).gap(9) < 10
    with pytest.raises(Exception, match="ramp_steps"):
        load_train_config(None, ["pairs.ramp_steps=-1"])


def test_pairs_start_every_11_frames_at_the_scheduled_gap():
    cfg = load_train_config(None, ["pairs.batch_size=4"]).pairs
    sched = PairSchedule([100, 60], cfg, total_steps=50, seed=3)
    for step in (0, 25, 49):
        gap = sched.gap(step)
        for seq, a, b in sched.pairs(step):
            assert a % 11 == 0 and b - a == gap and b < (100, 60)[seq]
    assert sched.pairs(7) == PairSchedule([100, 60], cfg, 50, seed=3).pairs(7)  # stateless
    assert sched.pairs(7) != PairSchedule([100, 60], cfg, 50, seed=4).pairs(7)
    assert list(pair_starts(40, 30, 11)) == [0]
    short = PairSchedule([12], cfg, total_steps=10, seed=0)
    assert short.gap(9) == 11  # shortened to what the sequence allows


def test_sti_frames_cover_all_sequences():
    picks = {sti_frames([5, 3], 1, seed=0, step=s)[0] for s in range(200)}
    assert picks == {(0, i) for i in range(5)} | {(1, i) for i in range(3)}


# --------------------------------------------------------------------------- stores

@pytest.fixture
def frames_cfg(tmp_path):
    return load_train_config(None, [f"frames.cache_dir={tmp_path / 'cache'}"]).frames


def test_store_from_kitti_folder_is_cached_once(tmp_path, frames_cfg):
    seq = write_sequence(tmp_path / "00", n_frames=4)
    store = build_store(seq, frames_cfg, 1.0, 40.0)
    assert len(store) == 4 and store.poses is not None
    assert np.allclose(store.poses, true_poses(4), atol=1e-6)
    scan = store.scan(2)
    raw = np.fromfile(seq / "velodyne" / "000002.bin", np.float32).reshape(-1, 4)[:, :3]
    assert scan.dtype == np.float32 and scan.shape[1] == 3 and 0 < len(scan) <= len(raw)
    assert np.linalg.norm(scan, axis=1).max() <= 40.0
    again = build_store(seq, frames_cfg, 1.0, 40.0)
    assert again.root == store.root and np.array_equal(again.scan(2), scan)
    truth = true_poses(4)
    assert np.allclose(store.relative_pose(0, 3), invert(truth[3]) @ truth[0], atol=1e-6)


def test_store_from_scans_only_folder(tmp_path, frames_cfg):
    seq = write_sequence(tmp_path / "real", n_frames=3)
    for name in ("calib.txt", "times.txt", "poses.txt"):
        (seq / name).unlink()
    store = build_store(seq, frames_cfg, 1.0, 40.0)
    assert len(store) == 3 and store.poses is None and store.relative_pose(0, 1) is None


def test_store_from_a_bag_matches_the_folder(tmp_path, frames_cfg):
    from integer_ros.io.bag import convert_kitti

    seq = write_sequence(tmp_path / "00", n_frames=3)
    bag = tmp_path / "bag"
    convert_kitti(seq, bag)
    from_bag = build_store(bag, frames_cfg, 1.0, 40.0)
    from_dir = build_store(seq, frames_cfg, 1.0, 40.0)
    assert from_bag.root != from_dir.root and len(from_bag) == 3
    assert np.array_equal(from_bag.scan(1), from_dir.scan(1))
    assert np.allclose(from_bag.poses, from_dir.poses, atol=1e-6)


def test_missing_sources_are_dataset_errors(tmp_path, frames_cfg):
    with pytest.raises(DatasetError, match="no training sources"):
        open_stores(frames_cfg, 1.0, 40.0)
    with pytest.raises(DatasetError, match="does not exist"):
        build_store(tmp_path / "nope", frames_cfg, 1.0, 40.0)
    (tmp_path / "empty").mkdir()
    with pytest.raises(DatasetError):
        build_store(tmp_path / "empty", frames_cfg, 1.0, 40.0)
