"""TeacherStudentStep with an oracle teacher: the label plumbing yields true inliers.

The oracle's features are random Fourier features of each voxel's *world* position (it
is given the ground-truth poses), so a perfect teacher exists; with it FGC, PBSA, the
dense and sparse labels, ABCont and MDS all run on meaningful data and the pseudo-labels
must be true correspondences.  (Only this test fixture sees poses; the step never does.)
"""

import numpy as np
import pytest
import torch
from test_train_smoke import Oracle, same_stats, smoke_config, write_sequence  # noqa: I001
from torch import nn


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    from integer_ros.train.data import open_stores

    tmp = tmp_path_factory.mktemp("step")
    seq = write_sequence(tmp / "00")
    cfg = smoke_config(tmp, [seq], ["fgc.num_samples=600", "fgc.num_labels=256"])
    store = open_stores(cfg.frames, cfg.data.min_range, cfg.data.max_range)[0]
    return cfg, store


def _run(setup, overrides=(), steps=2, monkeypatch=None):
    from integer_ros.config import from_dict, merge, parse_override, to_dict, unflatten
    from integer_ros.train import step as step_mod
    from integer_ros.train.config import TrainConfig
    from integer_ros.train.data import ScanPair

    cfg, store = setup
    data = to_dict(cfg)
    for text in overrides:
        key, value = parse_override(text)
        data = merge(data, unflatten({key: value}))
    cfg = from_dict(TrainConfig, data)
    dev = torch.device("cpu")
    oracle = Oracle(cfg.data.voxel_size, dim=cfg.model.out_channels)
    student = step_mod.build_model(cfg.model, 0, dev)
    before = {k: v.clone() for k, v in student.state_dict().items()}
    monkeypatch.setattr(step_mod, "ema_update", lambda *a: None)  # oracle != student arch
    ts = step_mod.TeacherStudentStep(cfg, student, oracle, dev, total_steps=steps)
    out = []
    for k in range(steps):
        a, b = 2 * k, 2 * k + 2
        oracle.poses = [store.poses[a], store.poses[b]]
        out.append(ts.step([ScanPair(store.scan(a), store.scan(b),
                                     store.relative_pose(a, b))], gap=b - a))
    changed = any(not torch.equal(before[k], v) for k, v in student.state_dict().items())
    return out, changed, cfg


def test_oracle_teacher_gives_true_pseudo_labels(setup, monkeypatch):
    stats, changed, cfg = _run(setup, monkeypatch=monkeypatch)
    for s in stats:
        assert s.teacher_inliers > 50 and s.teacher_inliers_pass1 > 50
        assert s.num_labels == cfg.fgc.num_labels
        assert s.tir > 0.8, s
        assert s.num_sparse_labels > 50
        assert s.fgc_iters_pass1 >= 1 and s.fgc_iters_pass2 >= 1
        assert np.isfinite([s.loss, s.loss_reg, s.loss_corr, s.loss_sparse]).all()
        assert s.loss_corr > 0 and s.fgc_time_pass1 > 0
    assert changed


@pytest.mark.parametrize("off, check", [
    ("pbsa", lambda s: np.isnan(s.loss_pbsa) and np.isnan(s.fgc_time_pass2)),
    ("fgc", lambda s: s.fgc_iters_pass1 == 0 and s.tir > 0.8),
    ("abcont", lambda s: s.loss_corr == 0.0),
    ("mds", lambda s: np.isnan(s.loss_sparse) and np.isnan(s.num_sparse_labels)),
])
def test_each_component_switches_off(setup, monkeypatch, off, check):
    stats, changed, _ = _run(setup, [f"{off}.enabled=false"], steps=1, monkeypatch=monkeypatch)
    assert check(stats[0]), stats[0]
    assert np.isfinite(stats[0].loss) and changed


def test_ema_update_and_lr_schedule():
    from integer_ros.train.config import OptimConfig
    from integer_ros.train.optim import ema_update, lr_at

    t, s = nn.BatchNorm1d(3), nn.BatchNorm1d(3)
    with torch.no_grad():
        t.weight.fill_(1.0)
        s.weight.fill_(3.0)
        s.running_mean.fill_(2.0)
        s.num_batches_tracked.fill_(7)
    ema_update(t, s, 0.75)
    assert torch.allclose(t.weight, torch.full((3,), 1.5))
    assert torch.allclose(t.running_mean, torch.full((3,), 0.5))
    assert int(t.num_batches_tracked) == 7
    o = OptimConfig(lr=1.0, final_lr_ratio=0.01)
    assert lr_at(0, 100, o) == 1.0 and lr_at(100, 100, o) == pytest.approx(0.01)
    assert lr_at(50, 100, o) == pytest.approx(0.1) and lr_at(10**6, 0, o) == 1.0


def test_state_dict_round_trip_continues_identically(setup):
    from integer_ros.train.data import ScanPair
    from integer_ros.train.step import TeacherStudentStep, build_model

    cfg, store = setup
    dev = torch.device("cpu")
    pairs = [[ScanPair(store.scan(k), store.scan(k + 1))] for k in range(3)]
    a = TeacherStudentStep.from_model(cfg, build_model(cfg.model, 0, dev), dev, total_steps=3)
    ref = [a.step(p).loss for p in pairs]
    b = TeacherStudentStep.from_model(cfg, build_model(cfg.model, 0, dev), dev, total_steps=3)
    b.step(pairs[0])
    c = TeacherStudentStep.from_model(cfg, build_model(cfg.model, 5, dev), dev, total_steps=3)
    c.load_state_dict(b.state_dict())
    assert [c.step(p).loss for p in pairs[1:]] == ref[1:]


def test_save_and_resume_for_the_adapt_node(setup, tmp_path):
    """Start from plain weights (as the shipped ones), save mid-way, resume identically."""
    from integer_ros.model.checkpoint import model_from_checkpoint, save_checkpoint
    from integer_ros.train.data import ScanPair
    from integer_ros.train.step import TeacherStudentStep, build_model

    cfg, store = setup
    dev = torch.device("cpu")
    shipped = save_checkpoint(tmp_path / "shipped.pt", build_model(cfg.model, 0, dev), cfg.model)
    pairs = [[ScanPair(store.scan(k), store.scan(k + 2))] for k in range(3)]
    a = TeacherStudentStep.resume(shipped, cfg, dev, total_steps=0)
    assert a.step_count == 0
    assert all(torch.equal(v, a.teacher.state_dict()[k]) for k, v in a.student.state_dict().items())
    ref = [a.step(p).as_dict() for p in pairs]
    b = TeacherStudentStep.resume(shipped, cfg, dev, total_steps=0)
    b.step(pairs[0])
    path = b.save(tmp_path / "adapt.pt", extra={"note": "adapt"})
    model, meta = model_from_checkpoint(path)  # what the register node hot-swaps
    assert meta["extra"]["note"] == "adapt" and meta["step"] == 1
    c = TeacherStudentStep.resume(path, cfg, dev, total_steps=0)
    assert c.step_count == 1
    got = [c.step(p).as_dict() for p in pairs[1:]]
    assert all(same_stats(a, b) for a, b in zip(got, ref[1:]))
