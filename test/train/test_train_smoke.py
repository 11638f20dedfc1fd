"""End-to-end training on a tiny synthetic KITTI-format sequence (config/train_smoke.yaml).

- a run writes its checkpoints, log and curves; the student loads in the Registrator;
- a run killed after a checkpoint and resumed ends bit-identical to an uninterrupted one;
- losses and pseudo-labels do not depend on the ground-truth poses: with, without and
  with scrambled poses, the same seed gives identical statistics and weights.
"""

from pathlib import Path

import numpy as np
import pytest
import torch
from synthetic_street import street_scene as _scene  # noqa: F401 (used here and by importers)
from synthetic_street import true_poses
from torch import nn
from torch.nn import functional as F

from integer_ros.geometry import invert, transform_points

ROOT = Path(__file__).resolve().parents[2]
SMOKE = ROOT / "config" / "train_smoke.yaml"


class Oracle(nn.Module):
    """A perfect teacher: random Fourier features of each voxel's *world* position.

    The same place has the same feature in every scan.  The test sets ``poses`` from
    :func:`true_poses` itself, never from the data pipeline, so a step with this teacher
    still proves nothing of the pipeline reads the data's poses.
    """

    def __init__(self, voxel_size: float, dim: int = 32, wavelength: float = 3.0) -> None:
        super().__init__()
        gen = torch.Generator().manual_seed(0)
        self.freq = torch.randn(3, dim // 2, generator=gen) * (2 * np.pi / wavelength)
        self.bias = nn.Parameter(torch.zeros(dim))  # PBSA needs something to adapt
        self.in_channels, self.voxel = 1, voxel_size
        self.poses: list[np.ndarray] = []  # T_world_sensor per cloud of the next batch

    def forward(self, x):
        b, ijk = x.coords[:, 0], x.coords[:, 1:].float()
        local = (ijk + 0.5) * self.voxel  # (M, 3) voxel centres
        T = torch.as_tensor(np.asarray(self.poses), dtype=torch.float32)[b]  # (M, 4, 4)
        world = (T[:, :3, :3] @ local[:, :, None])[:, :, 0] + T[:, :3, 3]
        phase = world @ self.freq
        feats = torch.cat([phase.sin(), phase.cos()], 1) + self.bias
        return x.replace(F.normalize(feats, dim=1))


def write_sequence(root: Path, n_frames: int = 12, poses: str = "true", seed: int = 0
                   ) -> Path:
    """A KITTI odometry folder of a sensor driving 1 m per frame through :func:`_scene`.

    Args:
        poses: "true" (poses.txt of the real trajectory), "none" (no poses.txt) or
            "shuffled" (the true poses in a random order).
    """
    rng = np.random.default_rng(seed)
    world = _scene(rng)
    (root / "velodyne").mkdir(parents=True)
    T_world_velo = true_poses(n_frames)
    for i, T in enumerate(T_world_velo):
        local = transform_points(invert(T), world)
        local = local[np.linalg.norm(local, axis=1) < 35.0]
        local = local[rng.uniform(size=len(local)) < 0.6]  # each scan samples differently
        local = local + rng.normal(0, 0.01, local.shape)
        np.c_[local, np.zeros(len(local))].astype(np.float32).tofile(
            root / "velodyne" / f"{i:06d}.bin")
    np.savetxt(root / "times.txt", 0.1 * np.arange(n_frames), fmt="%.6f")
    identity = " ".join(f"{v:.1f}" for v in np.eye(4)[:3].ravel())
    (root / "calib.txt").write_text("".join(f"P{k}: {identity}\n" for k in range(4))
                                    + f"Tr: {identity}\n")
    T = T_world_velo
    if poses == "shuffled":
        T = T[rng.permutation(n_frames)]
    if poses != "none":  # Tr = I: camera poses equal LiDAR poses
        np.savetxt(root / "poses.txt", T[:, :3, :].reshape(-1, 12), fmt="%.9f")
    return root


def same_stats(a: dict, b: dict, ignore=("seconds", "fgc_time_pass1", "fgc_time_pass2")
               ) -> bool:
    """Step statistics equal field by field (NaN equals NaN), timings ignored."""
    keys = (set(a) | set(b)) - set(ignore)
    return all(a.get(k) == b.get(k) or (isinstance(a.get(k), float) and a[k] != a[k]
                                        and isinstance(b.get(k), float) and b[k] != b[k])
               for k in keys)


def smoke_config(tmp_path: Path, sources: list[Path], extra: list[str] | None = None):
    from integer_ros.train.config import load_train_config

    srcs = "[" + ", ".join(f"'{s}'" for s in sources) + "]"
    return load_train_config(SMOKE, [f"frames.sources={srcs}",
                                     f"frames.cache_dir={tmp_path / 'cache'}", *(extra or [])])


@pytest.fixture(scope="module")
def sequence(tmp_path_factory) -> Path:
    return write_sequence(tmp_path_factory.mktemp("seq") / "00")


def _weights(path: Path) -> dict:
    from integer_ros.model.checkpoint import load_checkpoint

    return load_checkpoint(path)["weights"]


def _rows(path: Path) -> list[dict]:
    from integer_ros.train.logs import read_log

    timing = ("seconds", "fgc_time_pass1", "fgc_time_pass2")
    return [{k: v for k, v in r.items() if k not in timing} for r in read_log(path)]


@pytest.fixture(scope="module")
def full_run(sequence, tmp_path_factory):
    from integer_ros.train.trainer import train

    tmp = tmp_path_factory.mktemp("full")
    return train(smoke_config(tmp, [sequence]), tmp / "out")


def test_run_writes_products_and_student_registers(full_run, sequence):
    from integer_ros.config import RegistratorConfig, from_dict
    from integer_ros.model.checkpoint import model_from_checkpoint
    from integer_ros.registration.registrator import Registrator
    from integer_ros.train.logs import read_log

    out = full_run.out_dir
    for name in ("config.yaml", "log.csv", "curves.png", "last.pt", "teacher_sti.pt",
                 "student.pt"):
        assert (out / name).is_file(), name
    rows = read_log(full_run.log)
    assert [r["stage"] for r in rows] == ["sti"] * 2 + ["ts"] * 3
    assert all(np.isfinite(float(r["loss"])) for r in rows)
    assert all(float(r["num_labels"]) >= 0 for r in rows)  # an untrained toy net may find none
    model, meta = model_from_checkpoint(full_run.student)
    assert meta["extra"]["role"] == "student"
    cfg = from_dict(RegistratorConfig, {"model": {"checkpoint": str(full_run.student)},
                                        "matching": {"num_samples": 500}})
    reg = Registrator(cfg)
    assert reg.method == "auto"  # the default method, with the trained weights
    scans = [np.fromfile(sequence / "velodyne" / f"{i:06d}.bin", np.float32).reshape(-1, 4)
             for i in (0, 1)]
    result = reg.register(scans[0][:, :3], scans[1][:, :3])
    assert result.T_target_source.shape == (4, 4) and result.num_correspondences > 0


def test_killed_run_resumes_bit_identical(full_run, sequence, tmp_path, monkeypatch):
    from integer_ros.train import step as step_mod
    from integer_ros.train.trainer import train

    cfg = smoke_config(tmp_path, [sequence])
    original = step_mod.TeacherStudentStep.step

    def killed_at_2(self, pairs, gap=0):
        if self.step_count == 2:
            raise KeyboardInterrupt  # as if killed after the step-2 checkpoint
        return original(self, pairs, gap)

    monkeypatch.setattr(step_mod.TeacherStudentStep, "step", killed_at_2)
    with pytest.raises(KeyboardInterrupt):
        train(cfg, tmp_path / "out")
    assert (tmp_path / "out" / "last.pt").is_file() and not (tmp_path / "out" / "student.pt").exists()
    monkeypatch.setattr(step_mod.TeacherStudentStep, "step", original)
    resumed = train(cfg, tmp_path / "out", resume=True)
    a, b = _weights(full_run.student), _weights(resumed.student)
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    assert _rows(resumed.log) == _rows(full_run.log)


def test_resume_refuses_another_config(full_run, sequence):
    from integer_ros.errors import ConfigError
    from integer_ros.train.trainer import train

    cfg = smoke_config(full_run.out_dir.parent, [sequence], ["seed=1"])
    with pytest.raises(ConfigError, match="another config"):
        train(cfg, full_run.out_dir, resume=True)


def test_stage2_starts_from_a_named_teacher(full_run, sequence, tmp_path):
    """model.checkpoint + sti.enabled false: the ablations' shared STI teacher."""
    from integer_ros.errors import CheckpointError
    from integer_ros.train.trainer import train

    sti = str(full_run.teacher_sti)
    cfg = smoke_config(tmp_path, [sequence], ["sti.enabled=false", f"model.checkpoint={sti}",
                                              "teacher_student.steps=0"])
    run = train(cfg, tmp_path / "out")
    a, b = _weights(full_run.teacher_sti), _weights(run.student)
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    wide = smoke_config(tmp_path, [sequence], ["sti.enabled=false", f"model.checkpoint={sti}",
                                               "model.channels=[8,16,16,32]"])
    with pytest.raises(CheckpointError):
        train(wide, tmp_path / "wide")


def _without(rows: list[dict], keys: set) -> list[dict]:
    return [{k: v for k, v in r.items() if k not in keys} for r in rows]


def test_training_run_ignores_the_poses(tmp_path):
    """The whole trainer on the same scans with true, no and shuffled poses."""
    from integer_ros.train.trainer import train

    runs = {}
    for mode in ("true", "none", "shuffled"):
        seq = write_sequence(tmp_path / mode / "00", poses=mode)
        runs[mode] = train(smoke_config(tmp_path / mode, [seq]), tmp_path / mode / "out")
    ref = _rows(runs["true"].log)
    for mode in ("none", "shuffled"):
        assert _without(_rows(runs[mode].log), {"tir"}) == _without(ref, {"tir"})
        a, b = _weights(runs["true"].student), _weights(runs[mode].student)
        assert all(torch.equal(a[k], b[k]) for k in a)
    assert all(r["tir"] == "nan" for r in _rows(runs["none"].log))


def test_pseudo_labels_ignore_the_poses(tmp_path, monkeypatch):
    """With a teacher that finds real inliers: identical labels, losses and weights."""
    from integer_ros.train import step as step_mod
    from integer_ros.train.data import PairSchedule, load_pairs, open_stores

    monkeypatch.setattr(step_mod, "ema_update", lambda *a: None)  # oracle != student arch
    truth = true_poses(12)
    runs = {}
    for mode in ("true", "none", "shuffled"):
        seq = write_sequence(tmp_path / mode / "00", poses=mode)
        cfg = smoke_config(tmp_path / mode, [seq], ["fgc.num_samples=400"])
        stores = open_stores(cfg.frames, cfg.data.min_range, cfg.data.max_range)
        assert (stores[0].poses is None) == (mode == "none")
        dev = torch.device("cpu")
        oracle = Oracle(cfg.data.voxel_size, dim=cfg.model.out_channels)
        ts = step_mod.TeacherStudentStep(cfg, step_mod.build_model(cfg.model, 0, dev), oracle,
                                         dev, total_steps=2)
        schedule = PairSchedule([len(s) for s in stores], cfg.pairs, 2, cfg.seed)
        stats = []
        for k in range(2):
            picks = schedule.pairs(k)
            oracle.poses = [truth[picks[0][1]], truth[picks[0][2]]]
            stats.append(ts.step(load_pairs(stores, picks)).as_dict())
        runs[mode] = (stats, ts.student.state_dict())
    ignore = {"tir", "seconds", "fgc_time_pass1", "fgc_time_pass2"}
    ref_stats, ref_weights = runs["true"]
    assert all(s["num_labels"] > 0 and s["tir"] > 0.8 for s in ref_stats)
    assert all(np.isnan(s["tir"]) for s in runs["none"][0])
    assert any(abs(a["tir"] - b["tir"]) > 1e-6 for a, b in zip(ref_stats, runs["shuffled"][0]))
    for mode in ("none", "shuffled"):
        stats, weights = runs[mode]
        for a, b in zip(ref_stats, stats):
            assert same_stats(a, b, ignore), (a, b)
        assert all(torch.equal(ref_weights[k], weights[k]) for k in ref_weights)


def test_cli_trains_and_reports_user_errors(sequence, tmp_path, capsys):
    from integer_ros.cli.main import main

    args = ["train", "--config", str(SMOKE), "--source", str(sequence),
            "--set", f"frames.cache_dir={tmp_path / 'cache'}", "--set", "sti.steps=1",
            "--set", "teacher_student.steps=1", "--out", str(tmp_path / "out"), "--quiet"]
    assert main(args) == 0
    assert (tmp_path / "out" / "student.pt").is_file()
    assert "student:" in capsys.readouterr().out
    assert main(args) == 2  # the folder holds a run: --resume or another --out
    assert "pass --resume" in capsys.readouterr().err
    assert main([*args, "--resume"]) == 0  # a finished run resumes to the same end
    assert main(["train", "--config", str(SMOKE), "--set", "fgc.bogus=1"]) == 2
    assert "unknown config key" in capsys.readouterr().err
