"""Stage 2's yaw augmentation of the student's source (train/turn.py).

Labels made by the teacher on the unturned pair must stay true correspondences once they
are re-indexed to the student's own voxels of the turned scan, under the turned pose.
"""

import numpy as np
import pytest
import torch

from test_train_step import _run, setup  # noqa: F401  (module fixture)


def test_followed_labels_stay_true_correspondences(setup):  # noqa: F811
    from integer_ros.geometry import transform_points
    from integer_ros.registration.preprocess import voxel_downsample
    from integer_ros.train import turn
    from integer_ros.train.fgc import nn_pairs, residuals

    cfg, store = setup
    v = cfg.data.voxel_size
    src, tgt = store.scan(0), store.scan(2)
    T = torch.as_tensor(store.relative_pose(0, 2), dtype=torch.float32)
    kp_s = torch.from_numpy(voxel_downsample(src, v)[0])
    kp_t = torch.from_numpy(voxel_downsample(tgt, v)[0])
    labels = nn_pairs(kp_s, kp_t, T, 0.1, torch.arange(len(kp_s)))  # true pairs (10 cm)
    assert len(labels) > 500
    gen = torch.Generator().manual_seed(3)
    R = turn.draw_turn(gen, 180.0)
    assert R is not None and abs(np.degrees(np.arctan2(R[1, 0], R[0, 0]))) > 5
    kp_turned = torch.from_numpy(voxel_downsample(transform_points(R, src), v)[0])
    followed = turn.follow_labels(labels, kp_s, kp_turned, R, v * 3 ** 0.5)
    assert len(followed) >= 0.99 * len(labels)
    r = residuals(kp_turned, kp_t, followed, turn.turned_pose(T, R))
    assert float(r.max()) < 0.1 + v * 3 ** 0.5
    # the unturned pose on the turned points is wrong: the check can fail
    assert float(residuals(kp_turned, kp_t, followed, T).median()) > 1.0


def test_draw_turn_off_and_in_range():
    from integer_ros.train import turn

    gen = torch.Generator().manual_seed(0)
    assert turn.draw_turn(gen, 0.0) is None
    yaws = [np.degrees(np.arctan2(R[1, 0], R[0, 0]))
            for R in (turn.draw_turn(gen, 30.0) for _ in range(200))]
    assert max(np.abs(yaws)) <= 30.0 and np.std(yaws) > 10


def test_step_trains_the_turned_student(setup, monkeypatch):  # noqa: F811
    on, changed, _ = _run(setup, ["teacher_student.student_yaw_deg=90"], steps=1,
                          monkeypatch=monkeypatch)
    off, _, _ = _run(setup, [], steps=1, monkeypatch=monkeypatch)
    s = on[0]
    assert changed and np.isfinite([s.loss, s.loss_reg, s.loss_corr, s.loss_sparse]).all()
    assert s.num_sparse_labels > 50 and s.loss_corr > 0
    # teacher side untouched (same labels), student side different (turned input)
    assert s.num_labels == off[0].num_labels and s.tir == pytest.approx(off[0].tir)
    assert s.loss != pytest.approx(off[0].loss)
