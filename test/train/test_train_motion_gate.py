"""The motion gate (train/motion_gate.py), uniform gap sampling and stage-2 snapshots.

The gate must refuse exactly the failure that collapses stage 2 without it: a far pair
whose teacher pose is near identity while the teacher's own short probe says the sensor
moved.  An oracle teacher (test_train_smoke.Oracle) that is told the far target sits where
the source is reproduces that failure on demand.
"""

import numpy as np
import pytest
import torch
from test_train_smoke import Oracle, smoke_config, write_sequence  # noqa: I001


def _T(x: float) -> torch.Tensor:
    T = torch.eye(4)
    T[0, 3] = x
    return T


def test_consistent_compares_lengths_with_the_extrapolated_probe():
    from integer_ros.train.config import MotionGateConfig
    from integer_ros.train.motion_gate import consistent, expected_length, needs_probe

    cfg = MotionGateConfig(enabled=True, probe_gap=2, min_gap=4, tol_abs=2.0, tol_rel=0.4)
    assert expected_length(_T(2.0), 20, 2) == pytest.approx(20.0)
    assert consistent(_T(19.0), _T(2.0), 20, 2, cfg)  # right pose
    assert consistent(_T(-27.0), _T(2.0), 20, 2, cfg)  # |t| 27 <= 20 + 2 + 8
    assert not consistent(_T(0.5), _T(2.0), 20, 2, cfg)  # identity collapse: refused
    assert not consistent(_T(40.0), _T(2.0), 20, 2, cfg)
    assert consistent(_T(0.3), _T(0.01), 20, 2, cfg)  # stopped vehicle keeps identity
    assert not needs_probe(4, cfg) and needs_probe(5, cfg)
    assert not needs_probe(30, MotionGateConfig(enabled=False))
    with pytest.raises(Exception, match="probe_gap"):
        MotionGateConfig(probe_gap=5, min_gap=4)


def test_uniform_gap_sampling_covers_the_range_up_to_the_schedule():
    from integer_ros.train.config import load_train_config
    from integer_ros.train.data import PairSchedule

    cfg = load_train_config(None, ["pairs.batch_size=64", "pairs.gap_sampling=uniform",
                                   "pairs.pair_stride=3"]).pairs
    sched = PairSchedule([200, 150], cfg, total_steps=100, seed=1)
    late = sched.pairs(99)
    gaps = {b - a for _, a, b in late}
    assert min(gaps) >= 1 and max(gaps) <= sched.gap(99) == 30 and len(gaps) > 10
    assert all(a % 3 == 0 and b < (200, 150)[s] for s, a, b in late)
    assert all(b - a == 1 for _, a, b in sched.pairs(0))  # the range starts at gap_min
    assert late == PairSchedule([200, 150], cfg, 100, seed=1).pairs(99)  # stateless
    fixed = load_train_config(None, ["pairs.batch_size=64"]).pairs
    assert {b - a for _, a, b in PairSchedule([200, 150], fixed, 100, 1).pairs(99)} == {30}
    with pytest.raises(Exception, match="gap_sampling"):
        load_train_config(None, ["pairs.gap_sampling=random"])


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    from integer_ros.train.data import open_stores

    tmp = tmp_path_factory.mktemp("gate")
    seq = write_sequence(tmp / "00")  # 1 m per frame
    cfg = smoke_config(tmp, [seq], ["fgc.num_samples=600", "fgc.num_labels=256",
                                    "motion_gate.enabled=true", "motion_gate.probe_gap=2",
                                    "motion_gate.min_gap=4"])
    store = open_stores(cfg.frames, cfg.data.min_range, cfg.data.max_range)[0]
    return cfg, store, seq


def _step(setup, monkeypatch, lie: bool):
    """One step on the pair (0, 8) with its probe 2; ``lie``: the oracle sees the far
    target at the source's pose, so its pose for the pair is identity (wrong by 8 m)."""
    from integer_ros.train import step as step_mod
    from integer_ros.train.data import load_pairs

    cfg, store, _ = setup
    dev = torch.device("cpu")
    oracle = Oracle(cfg.data.voxel_size, dim=cfg.model.out_channels)
    monkeypatch.setattr(step_mod, "ema_update", lambda *a: None)  # oracle != student arch
    ts = step_mod.TeacherStudentStep(cfg, step_mod.build_model(cfg.model, 0, dev), oracle, dev,
                                     total_steps=1)
    pairs = load_pairs([store], [(0, 0, 8)], cfg.motion_gate)
    assert pairs[0].gap == 8 and pairs[0].probe_gap == 2
    assert np.array_equal(pairs[0].probe, store.scan(2))  # the scan 2 frames after the source
    # order of the teacher's forward: source, target, then the probes
    oracle.poses = [store.poses[0], store.poses[0] if lie else store.poses[8], store.poses[2]]
    return ts.step(pairs, gap=8)


def test_gate_keeps_a_true_far_pose(setup, monkeypatch):
    s = _step(setup, monkeypatch, lie=False)
    assert s.gated == 0.0 and s.labelled == 1.0 and s.tir > 0.8, s


def test_gate_refuses_the_identity_collapse(setup, monkeypatch):
    s = _step(setup, monkeypatch, lie=True)
    # without the gate this pair is labelled with confident, wrong labels (checked below)
    assert s.gated == 1.0 and s.labelled == 0.0 and s.num_labels == 0 and np.isnan(s.tir), s
    assert s.hard_samples == 0 and np.isfinite(s.loss)


def test_without_the_gate_the_lie_gives_wrong_labels(setup, monkeypatch):
    from integer_ros.config import from_dict, to_dict
    from integer_ros.train.config import TrainConfig

    cfg, store, seq = setup
    data = to_dict(cfg)
    data["motion_gate"]["enabled"] = False
    s = _step((from_dict(TrainConfig, data), store, seq), monkeypatch, lie=True)
    assert s.labelled == 1.0 and s.tir < 0.2 and s.gated == 0.0, s
    assert s.hard_samples > 0  # so the gated run's 0 hard samples is the gate's doing


def test_a_far_pair_without_its_probe_is_refused(setup, monkeypatch):
    from integer_ros.train import step as step_mod
    from integer_ros.train.data import ScanPair

    cfg, store, _ = setup
    dev = torch.device("cpu")
    oracle = Oracle(cfg.data.voxel_size, dim=cfg.model.out_channels)
    monkeypatch.setattr(step_mod, "ema_update", lambda *a: None)
    ts = step_mod.TeacherStudentStep(cfg, step_mod.build_model(cfg.model, 0, dev), oracle, dev,
                                     total_steps=1)
    oracle.poses = [store.poses[0], store.poses[8]]  # a true pose, but nothing to check it
    s = ts.step([ScanPair(store.scan(0), store.scan(8), gap=8)], gap=8)
    assert s.gated == 1.0 and s.labelled == 0.0 and s.teacher_inliers_pass1 > 50, s


def test_training_with_gate_writes_snapshots_that_load(setup, tmp_path):
    from integer_ros.model.checkpoint import model_from_checkpoint
    from integer_ros.train.logs import read_log
    from integer_ros.train.trainer import train

    cfg, _, seq = setup
    cfg = smoke_config(tmp_path, [seq], ["motion_gate.enabled=true", "motion_gate.min_gap=1",
                                         "motion_gate.probe_gap=1", "pairs.gap_max=6",
                                         "pairs.gap_sampling=uniform", "log.snapshot_every=2",
                                         "teacher_student.steps=4"])
    run = train(cfg, tmp_path / "out")
    snaps = sorted((run.out_dir / "snapshots").glob("*.pt"))
    assert [p.name for p in snaps] == ["student_ts00002.pt", "student_ts00004.pt"]
    _, meta = model_from_checkpoint(snaps[0])
    assert meta["extra"]["role"] == "student" and meta["extra"]["stage_step"] == 2
    rows = [r for r in read_log(run.log) if r["stage"] == "ts"]
    assert len(rows) == 4 and all(r["gated"] in ("0.0", "1.0") for r in rows)  # batch 1
    assert all(1 <= float(r["pair_gap"]) <= int(r["gap"]) for r in rows)  # drawn up to it
