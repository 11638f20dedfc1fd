"""Training improves what it should: a fixed pair, oracle labels, 200 steps.

The oracle teacher (test_train_smoke.Oracle, features of each voxel's world position)
gives true pseudo-labels, so the student's loss on the pair's true correspondences and its
feature-match inlier ratio must both get better; a sign error in a loss, a detached
gradient or an optimizer that never steps leaves them where they start.  The margins come
from the spread over seeds (the docstring of each test says what was seen).
"""

import copy

import numpy as np
import pytest
import torch
from test_train_smoke import Oracle, smoke_config, write_sequence

STEPS = 200
PAIR = (0, 2)  # 2 m apart
LR = 0.005  # at the smoke config's 0.001 the pooled inlier ratio is still at chance after 60
MARGIN = 0.2  # loss drop required (drops over seeds 0-3: 0.40-0.71)
RATIO_MARGIN = 0.01  # pooled inlier ratio gain required (gains over seeds 0-3: 0.020-0.045)


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    from integer_ros.train.data import open_stores

    tmp = tmp_path_factory.mktemp("learns")
    seq = write_sequence(tmp / "00")
    cfg = smoke_config(tmp, [seq], ["fgc.num_samples=600", "fgc.num_labels=256",
                                    f"teacher_student.steps={STEPS}",
                                    f"teacher_student.optim.lr={LR}"])
    store = open_stores(cfg.frames, cfg.data.min_range, cfg.data.max_range)[0]
    return cfg, store


POOL = 200  # source keypoints with a true partner, matched among those partners


def pair_scores(model, cfg, store) -> tuple[float, float]:
    """(hardest-contrastive loss on the true correspondences, feature-match inlier ratio)
    of the fixed pair, in eval mode as the registrator runs it, seeded.

    The inlier ratio matches ``POOL`` source keypoints that have a true partner one-way
    among the features of those ``POOL`` partners (random features: ~1 / POOL) and counts
    the matches within the tIR threshold of the true pose.  Over all ~3000 target
    keypoints a few dozen steps of the smoke network stay at chance level (0.1-0.7 %),
    while the pooled ratio moves measurably within 200 steps."""
    from integer_ros.model.backbone import extract_features
    from integer_ros.registration.matching import match_features, sample_indices
    from integer_ros.registration.preprocess import prepare_points
    from integer_ros.train.fgc import residuals
    from integer_ros.train.losses import hardest_contrastive, positives_from_transform

    a, b = PAIR
    d = cfg.data
    clouds = [prepare_points(store.scan(k), d.min_range, d.max_range, d.max_points, seed=k)
              for k in (a, b)]
    (kp_s, f_s), (kp_t, f_t) = [extract_features(model, c, d.voxel_size) for c in clouds]
    kp_s, kp_t = torch.from_numpy(kp_s), torch.from_numpy(kp_t)
    T = torch.as_tensor(store.relative_pose(a, b), dtype=torch.float32)
    pos = positives_from_transform(kp_s, kp_t, T, d.voxel_size, cfg.loss,
                                   torch.Generator().manual_seed(0))
    loss = hardest_contrastive(f_s, f_t, pos, cfg.loss, torch.Generator().manual_seed(1))
    first = torch.ones(len(pos), dtype=torch.bool)
    first[1:] = pos[1:, 0] != pos[:-1, 0]  # one partner per source row (its pairs are adjacent)
    pos = pos[first]
    pool = pos[sample_indices(len(pos), POOL, seed=0)]
    i, j, _ = match_features(f_s[pool[:, 0]], f_t[pool[:, 1]], mode="one_way")
    matches = torch.stack([pool[i, 0], pool[j, 1]], 1)
    good = residuals(kp_s, kp_t, matches, T) < cfg.log.tir_threshold
    return float(loss.total), float(good.float().mean())


def oracle_training(cfg, store, seed: int, steps: int = STEPS, monkeypatch=None):
    """``steps`` teacher-student steps on the fixed pair with the oracle as teacher."""
    from integer_ros.train import step as step_mod
    from integer_ros.train.data import ScanPair

    dev = torch.device("cpu")
    torch.manual_seed(seed)
    student = step_mod.build_model(cfg.model, seed, dev)
    initial = copy.deepcopy(student)
    oracle = Oracle(cfg.data.voxel_size, dim=cfg.model.out_channels)
    monkeypatch.setattr(step_mod, "ema_update", lambda *a: None)  # oracle != student arch
    ts = step_mod.TeacherStudentStep(cfg, student, oracle, dev, total_steps=steps)
    a, b = PAIR
    oracle.poses = [store.poses[a], store.poses[b]]
    pair = [ScanPair(store.scan(a), store.scan(b), store.relative_pose(a, b))]
    stats = [ts.step(pair, gap=b - a) for _ in range(steps)]
    monkeypatch.undo()
    return initial, student, stats


@pytest.mark.slow
def test_oracle_labels_lower_the_loss_and_raise_the_inlier_ratio_on_the_pair(
        setup, monkeypatch, one_torch_thread):
    """200 steps (lr 0.005) lower the pair's true-correspondence loss by >= MARGIN and
    raise its pooled feature-match inlier ratio by >= RATIO_MARGIN.

    Seeds 0-3 (this config, `pair_scores`): loss 1.814 -> 1.244, 1.653 -> 1.185,
    1.658 -> 1.254, 1.915 -> 1.209 (drops 0.40-0.71); pooled inlier ratio 0.020 -> 0.040,
    0.020 -> 0.055, 0.025 -> 0.045, 0.005 -> 0.050 (gains 0.020-0.045, chance 0.005). A
    loss of the wrong sign raises the loss and leaves the ratio at chance."""
    cfg, store = setup
    initial, student, stats = oracle_training(cfg, store, seed=0, monkeypatch=monkeypatch)
    assert all(s.tir > 0.8 and s.num_labels > 0 for s in stats)  # the labels are true
    loss0, ratio0 = pair_scores(initial, cfg, store)
    loss1, ratio1 = pair_scores(student, cfg, store)
    print(f"loss {loss0:.3f} -> {loss1:.3f}, pooled inlier ratio {ratio0:.3f} -> {ratio1:.3f}")
    assert loss1 < loss0 - MARGIN, (loss0, loss1)
    assert ratio1 > ratio0 + RATIO_MARGIN, (ratio0, ratio1)


def test_one_step_moves_the_teacher_by_the_unpatched_ema(setup, one_torch_thread):
    """from_model: the teacher is a real copy of the student and ema_update runs as
    shipped: teacher_after = m * teacher_before + (1 - m) * student_after, buffers too."""
    from integer_ros.train.data import ScanPair
    from integer_ros.train.step import TeacherStudentStep, build_model

    cfg, store = setup
    m = cfg.teacher_student.ema_momentum
    ts = TeacherStudentStep.from_model(cfg, build_model(cfg.model, 0, torch.device("cpu")),
                                       torch.device("cpu"), total_steps=1)
    before = {k: v.clone() for k, v in ts.teacher.state_dict().items()}
    a, b = PAIR
    stats = ts.step([ScanPair(store.scan(a), store.scan(b), store.relative_pose(a, b))])
    assert np.isfinite(stats.loss)
    student, teacher = ts.student.state_dict(), ts.teacher.state_dict()
    moved = 0
    for k, t0 in before.items():
        if t0.dtype.is_floating_point:
            want = m * t0 + (1 - m) * student[k]
            torch.testing.assert_close(teacher[k], want, rtol=1e-5, atol=1e-6, msg=k)
            moved += not torch.equal(teacher[k], t0)
        else:
            assert torch.equal(teacher[k], student[k]), k
    assert moved > len(before) // 2  # the student stepped, so the teacher followed
