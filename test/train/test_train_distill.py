"""Distillation into a narrower student (integer_ros/train/distill.py).

- the loss is zero for a student equal to the teacher and grows with the difference;
  only the student gets gradients;
- pairs stay within a store and ``max_gap`` frames, drawn from (seed, step) alone;
- a run on a tiny synthetic sequence brings the student's descriptors towards a fixed
  random teacher's, writes a checkpoint of the config's widths that the Registrator
  loads, and a run stopped by its time cap and resumed ends bit-identical to an
  uninterrupted one.
"""

from pathlib import Path

import numpy as np
import pytest
import torch
from test_train_smoke import SMOKE, write_sequence
from torch.nn import functional as F

from integer_ros.errors import CheckpointError, ConfigError


def _unit(n: int, d: int, seed: int) -> torch.Tensor:
    return F.normalize(torch.randn(n, d, generator=torch.Generator().manual_seed(seed)), dim=1)


def test_loss_is_zero_for_the_teacher_itself_and_grows_with_the_difference():
    from integer_ros.train.config import DistillConfig
    from integer_ros.train.distill import distill_loss

    cfg = DistillConfig()
    teacher = (_unit(300, 16, 0), _unit(400, 16, 1))
    a, b = torch.arange(100), torch.arange(0, 400, 2)
    loss, parts = distill_loss(teacher, teacher, a, b, cfg)
    assert float(loss) == pytest.approx(0.0, abs=1e-5)
    assert parts["agree"] == 1.0
    losses = []
    for noise in (0.05, 0.3, 1.0):
        student = tuple(F.normalize(t + noise * _unit(len(t), 16, 7 + k), dim=1).requires_grad_()
                        for k, t in enumerate(teacher))
        loss, parts = distill_loss(student, teacher, a, b, cfg)
        loss.backward()
        assert all(s.grad is not None and s.grad.abs().sum() > 0 for s in student)
        losses.append((float(loss.detach()), parts["feature"], parts["match"], parts["agree"]))
    assert [x[0] for x in losses] == sorted(x[0] for x in losses)
    assert losses[0][3] > losses[-1][3]  # the closer student picks the teacher's match more often


def test_only_the_weighted_terms_count():
    from integer_ros.train.config import DistillConfig
    from integer_ros.train.distill import distill_loss

    teacher = (_unit(50, 8, 0), _unit(60, 8, 1))
    student = (_unit(50, 8, 2), _unit(60, 8, 3))
    a, b = torch.arange(20), torch.arange(60)
    both, parts = distill_loss(student, teacher, a, b, DistillConfig())
    feat, _ = distill_loss(student, teacher, a, b, DistillConfig(relation_weight=0.0))
    match, _ = distill_loss(student, teacher, a, b, DistillConfig(feature_weight=0.0))
    assert float(feat) == pytest.approx(parts["feature"], rel=1e-6)
    assert float(match) == pytest.approx(parts["match"], rel=1e-6)
    assert float(both) == pytest.approx(parts["feature"] + parts["match"], rel=1e-6)
    with pytest.raises(ConfigError):
        DistillConfig(feature_weight=0.0, relation_weight=0.0)


class _Store:
    def __init__(self, n: int) -> None:
        self.n = n

    def __len__(self) -> int:
        return self.n


def test_pairs_stay_in_their_store_and_within_the_gap():
    from integer_ros.train.data import step_rng
    from integer_ros.train.distill import STAGE, draw_pair

    stores = [_Store(5), _Store(40), _Store(1)]
    picks = [draw_pair(step_rng(3, STAGE, s), stores, 4) for s in range(400)]
    assert picks == [draw_pair(step_rng(3, STAGE, s), stores, 4) for s in range(400)]
    for k, i, j in picks:
        assert 0 <= i <= j < len(stores[k]) and j - i <= 4
    counts = np.bincount([k for k, _, _ in picks], minlength=3)
    assert counts[1] > counts[0] > counts[2]  # in proportion to the stores' scans
    assert {j - i for k, i, j in picks if k == 1} == set(range(5))


@pytest.fixture(scope="module")
def sequence(tmp_path_factory) -> Path:
    return write_sequence(tmp_path_factory.mktemp("seq") / "00", n_frames=6)


@pytest.fixture(scope="module")
def teacher(tmp_path_factory) -> Path:
    """A fixed random network of the smoke widths, saved as a checkpoint."""
    from integer_ros.config import ModelConfig
    from integer_ros.model.checkpoint import save_checkpoint
    from integer_ros.train.optim import build_model

    cfg = ModelConfig(checkpoint="none", channels=(8, 16, 16, 16), tr_channels=(16, 16, 16, 16),
                      out_channels=16)
    path = tmp_path_factory.mktemp("teacher") / "teacher.pt"
    return save_checkpoint(path, build_model(cfg, 5, "cpu"), cfg)


def _config(tmp: Path, sequence: Path, teacher: Path, *extra: str):
    from integer_ros.train.config import load_train_config

    return load_train_config(SMOKE, [f"frames.sources=['{sequence}']",
                                     f"frames.cache_dir={tmp / 'cache'}",
                                     f"distill.teacher={teacher}", "model.channels=[4, 8, 8, 8]",
                                     "model.tr_channels=[8, 8, 8, 8]", "distill.source_samples=128",
                                     "distill.target_samples=256", *extra])


def _cosine(student_path: Path, teacher_path: Path, points: np.ndarray) -> float:
    from integer_ros.model.backbone import extract_features
    from integer_ros.model.checkpoint import model_from_checkpoint

    out = []
    for path in (student_path, teacher_path):
        model, _ = model_from_checkpoint(path)
        out.append(extract_features(model, points, 0.3)[1])
    return float((out[0] * out[1]).sum(1).mean())


def test_student_learns_the_teacher_and_loads(tmp_path, sequence, teacher, one_torch_thread):
    from integer_ros.config import RegistratorConfig, from_dict
    from integer_ros.io.kitti import open_sequence
    from integer_ros.model.checkpoint import model_from_checkpoint
    from integer_ros.registration.registrator import Registrator
    from integer_ros.train.distill import distill

    untrained = distill(_config(tmp_path, sequence, teacher, "distill.steps=0"), tmp_path / "zero")
    result = distill(_config(tmp_path, sequence, teacher, "distill.steps=40",
                             "distill.optim.lr=0.01"), tmp_path / "run")
    assert result.steps == 40 and result.student.is_file() and result.last.is_file()
    points = open_sequence(sequence).read(2).points
    before, after = (_cosine(p, teacher, points) for p in (untrained.student, result.student))
    assert after > before + 0.2, (before, after)
    model, meta = model_from_checkpoint(result.student)
    assert meta["model_cfg"].channels == (4, 8, 8, 8) and meta["extra"]["role"] == "distilled"
    reg = Registrator(from_dict(RegistratorConfig, {"model": {"checkpoint": str(result.student)},
                                                    "matching": {"num_samples": 500}}))
    res = reg.register(points, open_sequence(sequence).read(3).points)
    assert np.isfinite(res.T_target_source).all() and res.num_correspondences > 0


def test_stopped_and_resumed_run_ends_as_an_uninterrupted_one(tmp_path, sequence, teacher,
                                                               one_torch_thread):
    from integer_ros.model.checkpoint import load_checkpoint
    from integer_ros.train.distill import distill

    steps = ["distill.steps=4", "log.checkpoint_every=1"]
    full = distill(_config(tmp_path, sequence, teacher, *steps), tmp_path / "full")
    cut = _config(tmp_path, sequence, teacher, *steps, "distill.max_seconds=0.000001")
    first = distill(cut, tmp_path / "cut")
    assert first.steps == 1  # the cap stops the run after its first step
    with pytest.raises(CheckpointError, match="--resume"):
        distill(cut, tmp_path / "cut")
    with pytest.raises(ConfigError, match="distill settings"):
        distill(_config(tmp_path, sequence, teacher, "distill.steps=5"), tmp_path / "cut",
                resume=True)
    rest = distill(_config(tmp_path, sequence, teacher, *steps), tmp_path / "cut", resume=True)
    assert rest.steps == 4
    a, b = load_checkpoint(full.student)["weights"], load_checkpoint(rest.student)["weights"]
    assert all(torch.equal(a[k], b[k]) for k in a)
    rows = (tmp_path / "cut" / "log.csv").read_text().splitlines()
    assert [r.split(",")[0] for r in rows[1:]] == ["0", "1", "2", "3"]


def test_teacher_must_exist_and_share_the_descriptor_width(tmp_path, sequence, teacher):
    from integer_ros.train.distill import distill

    with pytest.raises(CheckpointError, match="no checkpoint"):
        distill(_config(tmp_path, sequence, "none"), tmp_path / "a")
    with pytest.raises(ConfigError, match="out_channels"):
        distill(_config(tmp_path, sequence, teacher, "model.out_channels=8"), tmp_path / "b")


def test_teacher_rows_find_the_voxel_each_turned_point_lies_in():
    from integer_ros.geometry import yaw_rotation
    from integer_ros.model.sparse.tensor import from_points
    from integer_ros.registration.preprocess import voxelize
    from integer_ros.train.distill import teacher_rows

    rng = np.random.default_rng(0)
    cloud = np.c_[rng.uniform(-30, 30, (5000, 2)), rng.uniform(-2, 4, 5000)].astype(np.float32)
    coords = voxelize(cloud, 0.3)[0]
    same = from_points([cloud], 0.3)
    np.testing.assert_array_equal(teacher_rows(cloud, same.point_index[0], 0.3),
                                  np.arange(len(coords)))
    turned = cloud @ yaw_rotation(np.radians(73.0)).T.astype(np.float32)
    seen = from_points([turned], 0.3)
    rows = teacher_rows(cloud, seen.point_index[0], 0.3)
    assert len(rows) == len(seen.keypoints[0]) != len(coords)  # voxelised anew
    back = seen.keypoints[0] @ yaw_rotation(np.radians(73.0)).astype(np.float32)  # R^T k
    inside = np.all(np.floor(back / 0.3).astype(np.int64) == coords[rows], axis=1)
    assert inside.mean() > 0.99  # the rest sit on a voxel face, a float rounding away
    np.testing.assert_array_equal(coords[rows], np.floor(cloud[seen.point_index[0]] / 0.3))


def _distilled_gain(tmp_path, sequence, teacher, view, voxel: float, *settings: str):
    """A student started from its 0-step weights and distilled 40 steps under
    ``settings``: the mean cosine, before and after, of its descriptors of ``view(points)``
    at ``voxel`` with the teacher's (0.3 m) of the voxel each of its points lies in."""
    from integer_ros.io.kitti import open_sequence
    from integer_ros.model.backbone import extract_features
    from integer_ros.model.checkpoint import model_from_checkpoint
    from integer_ros.model.sparse.tensor import from_points
    from integer_ros.train.distill import distill, teacher_rows

    start = distill(_config(tmp_path, sequence, teacher, "distill.steps=0", *settings),
                    tmp_path / "zero")
    result = distill(_config(tmp_path, sequence, teacher, "distill.steps=40",
                             "distill.optim.lr=0.01", f"distill.init={start.student}",
                             *settings), tmp_path / "run")
    points = open_sequence(sequence).read(3).points.astype(np.float32)
    seen = view(points)
    rows = teacher_rows(points, from_points([seen], voxel).point_index[0], 0.3)
    target = extract_features(model_from_checkpoint(teacher)[0], points, 0.3)[1][rows]

    def cosine(path):
        return float((extract_features(model_from_checkpoint(path)[0], seen, voxel)[1]
                      * target).sum(1).mean())

    return cosine(start.student), cosine(result.student), result


def test_a_turned_student_learns_the_upright_teacher(tmp_path, sequence, teacher,
                                                     one_torch_thread):
    """With student_turn_deg the student, started from given weights, gets closer to the
    teacher's descriptors of the same points seen upright while it sees them turned."""
    from integer_ros.geometry import yaw_rotation
    from integer_ros.train.distill import distill

    turn = yaw_rotation(np.radians(120.0)).T.astype(np.float32)
    before, after, _ = _distilled_gain(tmp_path, sequence, teacher, lambda p: p @ turn, 0.3,
                                       "distill.student_turn_deg=180.0", "distill.yaw_deg=0.0")
    assert after > before + 0.15, (before, after)
    with pytest.raises(ConfigError, match="widths"):
        distill(_config(tmp_path, sequence, teacher, "distill.steps=1",
                        f"distill.init={teacher}"), tmp_path / "wide")
    with pytest.raises(CheckpointError, match="does not exist"):
        distill(_config(tmp_path, sequence, teacher, "distill.steps=1",
                        f"distill.init={tmp_path / 'none.pt'}"), tmp_path / "missing")


def test_teacher_rows_map_coarser_student_voxels_to_the_teachers():
    from integer_ros.model.sparse.tensor import from_points
    from integer_ros.registration.preprocess import voxelize
    from integer_ros.train.distill import teacher_rows

    rng = np.random.default_rng(1)
    cloud = np.c_[rng.uniform(-20, 20, (4000, 2)), rng.uniform(-2, 3, 4000)].astype(np.float32)
    coords = voxelize(cloud, 0.3)[0]
    coarse = from_points([cloud], 0.5)
    rows = teacher_rows(cloud, coarse.point_index[0], 0.3)
    assert len(rows) == len(coarse.keypoints[0]) < len(coords)
    # each coarse voxel's row is the fine voxel that holds its representative point
    np.testing.assert_array_equal(coords[rows], np.floor(cloud[coarse.point_index[0]] / 0.3))
    assert np.array_equal(coarse.keypoints[0], cloud[coarse.point_index[0]])


def test_a_student_at_its_own_voxel_size_learns_the_teacher_and_records_it(
        tmp_path, sequence, teacher, one_torch_thread):
    """With distill.student_voxel_size the student sees 0.5 m voxels and learns the 0.3 m
    teacher's descriptor of the voxel each of its points lies in; its checkpoint records
    0.5, and a Registrator at another data.voxel_size says so."""
    from integer_ros.config import RegistratorConfig, from_dict
    from integer_ros.model.checkpoint import model_from_checkpoint
    from integer_ros.registration.registrator import Registrator

    before, after, result = _distilled_gain(tmp_path, sequence, teacher, lambda p: p, 0.5,
                                            "distill.student_voxel_size=0.5")
    assert after > before + 0.15, (before, after)
    extra = model_from_checkpoint(result.student)[1]["extra"]
    assert (extra["voxel_size"], extra["teacher_voxel_size"]) == (0.5, 0.3)

    def registrator(voxel):
        return Registrator(from_dict(RegistratorConfig, {
            "model": {"checkpoint": str(result.student)}, "data": {"voxel_size": voxel}}))

    assert registrator(0.5).voxel_warning() is None
    # an evaluation row or a bench network of these weights describes at their 0.5 m
    from integer_ros.bench.common import voxel_override
    from integer_ros.evaluation.replay import method_config
    from integer_ros.model.checkpoint import checkpoint_voxel_size

    assert method_config(RegistratorConfig(), "learned", str(result.student),
                         False).data.voxel_size == 0.5
    assert method_config(RegistratorConfig(), "learned", None, False).data.voxel_size == 0.3
    assert voxel_override(checkpoint_voxel_size(str(result.student))) == ["data.voxel_size=0.5"]
    note = registrator(0.3).voxel_warning()
    assert note is not None and "0.5 m" in note and "data.voxel_size=0.5" in note
    with pytest.raises(ConfigError, match="student_voxel_size"):
        _config(tmp_path, sequence, teacher, "distill.student_voxel_size=-1")
