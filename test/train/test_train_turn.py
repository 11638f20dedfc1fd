"""Rotation augmentation (train/turn.py): each scan of a pair turned on its own, in stage
1 and stage 2, and the labels follow the turn exactly (T' = R_t T R_s^-1)."""

import numpy as np
import pytest
import torch
from test_train_step import _run, setup  # noqa: F401  (module fixture)


def _residuals(T, a, b):
    """|T a - b| per row, in float64."""
    from integer_ros.geometry import transform_points

    return np.linalg.norm(transform_points(np.asarray(T, np.float64), a.astype(np.float64))
                          - b.astype(np.float64), axis=1)


def test_draw_rotation_is_off_or_in_range():
    from integer_ros.train import turn
    from integer_ros.train.config import RotationConfig

    assert turn.draw_pair(np.random.default_rng(0), RotationConfig()) is None
    rng = np.random.default_rng(1)
    Rs = [turn.draw_rotation(rng, 180.0, 4.0) for _ in range(400)]
    tilts = [np.degrees(np.arccos(np.clip(R[2, 2], -1, 1))) for R in Rs]
    yaws = [np.degrees(np.arctan2(R[1, 0], R[0, 0])) for R in Rs]
    assert max(tilts) <= 4.0 + 1e-9 and max(tilts) > 3.0
    assert min(yaws) < -150 and max(yaws) > 150  # the full circle
    for R in Rs[:20]:
        assert np.allclose(R[:3, :3] @ R[:3, :3].T, np.eye(3)) and np.allclose(R[:3, 3], 0)
    gen = torch.Generator().manual_seed(0)  # stage 2 draws from the step's torch stream
    yaws = [np.degrees(np.arctan2(R[1, 0], R[0, 0]))
            for R in (turn.draw_rotation(gen, 30.0, 0.0) for _ in range(200))]
    assert max(np.abs(yaws)) <= 30.0 and np.std(yaws) > 10


def test_sti_fragments_follow_the_rotation_exactly(setup):  # noqa: F811
    from dataclasses import replace

    from integer_ros.train import turn
    from integer_ros.train.config import RotationConfig
    from integer_ros.train.sti import make_fragment_pair

    cfg, store = setup
    rng = np.random.default_rng(4)
    frag = make_fragment_pair(store.scan(0), replace(cfg.sti, jitter=0.0), rng)
    R_s, R_t = turn.draw_pair(rng, RotationConfig(yaw_deg=180.0, tilt_deg=5.0))
    turned = turn.rotate_fragments(frag, R_s, R_t)
    shared, a, b = np.intersect1d(frag.source_index, frag.target_index, return_indices=True)
    assert len(shared) > 100
    r = _residuals(turned.T_target_source, turned.source[a], turned.target[b])
    assert r.max() < 1e-5, r.max()
    assert _residuals(frag.T_target_source, turned.source[a], turned.target[b]).min() > 0.1


def _exact_teacher_pair(store, v):
    """Teacher keypoints of a scan P and of Q = T P (same rows), and the labels between
    the keypoints that are the same scan point: exact correspondences under T."""
    from integer_ros.geometry import make_transform, transform_points, yaw_rotation
    from integer_ros.registration.preprocess import voxel_downsample

    P = store.scan(0)
    T = make_transform(yaw_rotation(0.3), np.array([2.0, -1.0, 0.1]))
    Q = transform_points(T, P).astype(np.float32)
    kp_s, ids_s = voxel_downsample(P, v)
    kp_t, ids_t = voxel_downsample(Q, v)
    _, i, j = np.intersect1d(ids_s, ids_t, return_indices=True)
    labels = torch.as_tensor(np.stack([i, j], 1), dtype=torch.int64)
    return (P, Q), (kp_s, kp_t), labels, T


def test_stage2_labels_follow_the_rotation_exactly(setup):  # noqa: F811
    from integer_ros.model.sparse.tensor import from_points
    from integer_ros.train import turn
    from integer_ros.train.config import RotationConfig

    cfg, store = setup
    v = cfg.data.voxel_size
    dense, kps, labels, T = _exact_teacher_pair(store, v)
    assert _residuals(T, kps[0][labels[:, 0]], kps[1][labels[:, 1]]).max() < 1e-5
    R_s, R_t = turn.draw_pair(np.random.default_rng(2), RotationConfig(180.0, 5.0))
    clouds = [turn.student_cloud(kp, d, R) for kp, d, R in zip(kps, dense, (R_s, R_t))]
    batch = from_points(clouds, v)
    rows = [turn.teacher_rows(batch.point_index[i], len(kps[i])) for i in range(2)]
    moved = turn.follow_labels(labels, *rows)
    assert len(moved) > 0.5 * len(labels)
    # the student's voxels are those of the turned dense scan: no point added or lost
    for kp, d, R, got in zip(kps, dense, (R_s, R_t), batch.keypoints):
        alone = from_points([turn.student_cloud(kp[:0], d, R)], v).keypoints[0]
        assert len(got) == len(alone)
    T_turned = turn.rotated_pose(T, R_s, R_t)
    src, tgt = batch.keypoints[0][moved[:, 0]], batch.keypoints[1][moved[:, 1]]
    r = _residuals(T_turned, src, tgt)
    assert r.max() < 1e-5, r.max()
    assert _residuals(T, src, tgt).min() > 0.1  # the unturned pose does not fit: can fail
    T_torch = turn.rotated_pose(torch.as_tensor(T, dtype=torch.float64), R_s, R_t)
    assert np.allclose(T_torch.numpy(), T_turned)


def test_step_trains_the_turned_student(setup, monkeypatch):  # noqa: F811
    on, changed, _ = _run(setup, ["rotation.yaw_deg=180", "rotation.tilt_deg=3"], steps=1,
                          monkeypatch=monkeypatch)
    off, _, _ = _run(setup, [], steps=1, monkeypatch=monkeypatch)
    s = on[0]
    assert changed and np.isfinite([s.loss, s.loss_reg, s.loss_corr, s.loss_sparse]).all()
    assert s.num_sparse_labels > 50 and s.loss_corr > 0
    # teacher side untouched (same labels), student side different (turned input)
    assert s.num_labels == off[0].num_labels and s.tir == pytest.approx(off[0].tir)
    assert s.loss != pytest.approx(off[0].loss)
    stage1_off, _, _ = _run(setup, ["rotation.yaw_deg=180", "rotation.teacher_student=false"],
                            steps=1, monkeypatch=monkeypatch)
    assert stage1_off[0].loss == pytest.approx(off[0].loss)


def test_sti_step_trains_on_turned_fragments(setup):  # noqa: F811
    from integer_ros.config import from_dict, to_dict
    from integer_ros.train.config import TrainConfig
    from integer_ros.train.optim import build_model
    from integer_ros.train.sti import TeacherInitStep

    cfg, store = setup
    losses = []
    for rot in ({}, {"yaw_deg": 180.0, "tilt_deg": 3.0}):
        c = from_dict(TrainConfig, {**to_dict(cfg), "rotation": rot})
        step = TeacherInitStep(c, build_model(c.model, 0, torch.device("cpu")),
                               torch.device("cpu"), total_steps=1)
        s = step.step([store.scan(0)])
        assert np.isfinite(s.loss) and s.num_labels > 50
        losses.append(s.loss)
    assert losses[0] != pytest.approx(losses[1])


def test_a_fraction_of_pairs_is_turned_and_one_leaves_the_stream_alone():
    from integer_ros.errors import ConfigError
    from integer_ros.train import turn
    from integer_ros.train.config import RotationConfig

    half = RotationConfig(yaw_deg=180.0, fraction=0.5)
    rng = np.random.default_rng(3)
    turned = [turn.draw_pair(rng, half) is not None for _ in range(2000)]
    assert 0.45 < np.mean(turned) < 0.55
    # fraction 1 draws exactly what the section drew before it had a fraction
    a, b = np.random.default_rng(4), np.random.default_rng(4)
    full = turn.draw_pair(a, RotationConfig(yaw_deg=180.0, tilt_deg=3.0))
    assert np.array_equal(full[0], turn.draw_rotation(b, 180.0, 3.0))
    with pytest.raises(ConfigError, match="rotation.fraction"):
        RotationConfig(yaw_deg=180.0, fraction=0.0)
