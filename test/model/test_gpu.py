"""The CUDA paths: features, a training step and checkpoints (skip without CUDA).

Run where a GPU is: ``pytest -m gpu``.  On CPU-only machines every test here skips.
"""

import numpy as np
import pytest
import torch
from synthetic_street import street_scene

pytestmark = [pytest.mark.gpu,
              pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")]


@pytest.fixture(scope="module")
def cloud() -> np.ndarray:
    pts = street_scene(np.random.default_rng(0))
    return pts[np.linalg.norm(pts, axis=1) < 35].astype(np.float32)


def test_shipped_weights_give_the_same_features_on_cuda_and_cpu(cloud):
    from integer_ros.config import RegistratorConfig, load_config
    from integer_ros.model.backbone import extract_features
    from integer_ros.model.checkpoint import model_from_checkpoint, resolve_checkpoint

    path = resolve_checkpoint("default")
    cpu, meta = model_from_checkpoint(path, "cpu")
    gpu, _ = model_from_checkpoint(path, "cuda")
    voxel = load_config(RegistratorConfig).data.voxel_size  # what the registrator uses
    kp_c, f_c = extract_features(cpu, cloud, voxel, "cpu")
    kp_g, f_g = extract_features(gpu, cloud, voxel, "cuda")
    np.testing.assert_array_equal(kp_c, kp_g)  # the same voxels and keypoints
    torch.testing.assert_close(f_g.cpu(), f_c, rtol=1e-3, atol=1e-4)


def test_registrator_on_cuda_finds_the_cpu_pose(cloud):
    from integer_ros.config import RegistratorConfig, load_config
    from integer_ros.geometry import (
        make_transform,
        transform_errors,
        transform_points,
        yaw_rotation,
    )
    from integer_ros.registration.registrator import Registrator

    T = make_transform(yaw_rotation(np.radians(15.0)), [3.0, 1.0, 0.0])
    tgt = transform_points(T, cloud).astype(np.float32)
    out = {}
    for dev in ("cpu", "cuda"):
        reg = Registrator(load_config(RegistratorConfig, None, [f"model.device={dev}"]))
        out[dev] = reg.register(cloud, tgt)
    rre, rte = transform_errors(out["cuda"].T_target_source, T)
    assert out["cuda"].converged and rre < 1.0 and rte < 0.3, (rre, rte)
    rre, rte = transform_errors(out["cuda"].T_target_source, out["cpu"].T_target_source)
    assert rre < 0.2 and rte < 0.05, (rre, rte)


def test_one_training_step_on_cuda_and_its_checkpoint_loads_on_cpu(tmp_path):
    from test_train_smoke import smoke_config, write_sequence

    from integer_ros.model.checkpoint import load_checkpoint, model_from_checkpoint
    from integer_ros.train.data import ScanPair, open_stores
    from integer_ros.train.step import TeacherStudentStep, build_model

    seq = write_sequence(tmp_path / "00")
    cfg = smoke_config(tmp_path, [seq], ["model.device=cuda"])
    store = open_stores(cfg.frames, cfg.data.min_range, cfg.data.max_range)[0]
    dev = torch.device("cuda")
    ts = TeacherStudentStep.from_model(cfg, build_model(cfg.model, 0, dev), dev, total_steps=1)
    before = {k: v.clone() for k, v in ts.student.state_dict().items()}
    stats = ts.step([ScanPair(store.scan(0), store.scan(2), store.relative_pose(0, 2))])
    assert np.isfinite(stats.loss)
    after = ts.student.state_dict()
    assert all(v.is_cuda for v in after.values())
    assert any(not torch.equal(before[k], v) for k, v in after.items())
    path = ts.save(tmp_path / "cuda.pt")
    state = load_checkpoint(path, "cpu")
    assert all(v.device.type == "cpu" for v in state["weights"].values())
    model, _ = model_from_checkpoint(path, "cpu")
    loaded = model.state_dict()
    for k, v in after.items():
        assert torch.equal(loaded[k], v.cpu()), k
