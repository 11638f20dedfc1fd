"""ResUNet backbone: widths, output, determinism, translation invariance, batching."""

import numpy as np
import pytest
import torch

from integer_ros.config import ModelConfig
from integer_ros.model.backbone import ResUNet, extract_features, forward_points, forward_voxels
from integer_ros.model.sparse.conv import from_points

VOXEL = 0.3
SMALL = ModelConfig(channels=(8, 8, 16, 16), tr_channels=(8, 8, 8, 16), conv1_kernel_size=3)


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def street_scene(n: int, seed: int = 0) -> np.ndarray:
    """``(n, 3) float32`` ground, two walls and some poles; points stay 0.1 voxel away from
    voxel faces so that an exact multiple-of-voxel shift keeps every point's voxel."""
    rng = np.random.default_rng(seed)
    k = n // 4
    ground = np.c_[rng.uniform(-30, 30, k), rng.uniform(-30, 30, k), np.full(k, -1.7)]
    wall_l = np.c_[rng.uniform(-30, 30, k), np.full(k, 8.0), rng.uniform(-1.7, 4, k)]
    wall_r = np.c_[rng.uniform(-30, 30, k), np.full(k, -9.0), rng.uniform(-1.7, 3, k)]
    poles = np.c_[rng.integers(-25, 25, n - 3 * k) + rng.normal(0, 0.1, n - 3 * k),
                  rng.integers(-6, 6, n - 3 * k) + rng.normal(0, 0.1, n - 3 * k),
                  rng.uniform(-1.7, 5, n - 3 * k)]
    pts = np.concatenate([ground, wall_l, wall_r, poles]) / VOXEL
    pts = np.floor(pts) + np.clip(pts - np.floor(pts), 0.1, 0.9)  # away from voxel faces
    return (pts * VOXEL).astype(np.float32)


@pytest.fixture(scope="module")
def cloud() -> np.ndarray:
    return street_scene(20_000)


def test_layer_widths_follow_config():
    model = ResUNet(ModelConfig())
    assert model.enc1.conv.weight.shape == (125, 1, 32)
    assert model.enc4.conv.weight.shape == (27, 128, 256)
    assert model.dec4.conv.weight.shape == (27, 256, 128)
    assert model.dec3.conv.weight.shape == (27, 256, 64)
    assert model.dec2.conv.weight.shape == (27, 128, 64)
    assert model.conv1_tr.weight.shape == (1, 96, 64) and model.conv1_tr.bias is None
    assert model.final.weight.shape == (1, 64, 32) and model.final.bias is not None
    assert model.enc2.norm.momentum == pytest.approx(0.05)


def test_default_model_on_20k_points(cloud):
    model = ResUNet(ModelConfig())
    model.train()
    keypoints, feats = extract_features(model, cloud, VOXEL, "cpu")
    assert not model.training
    assert keypoints.dtype == np.float32 and keypoints.shape[1] == 3
    assert feats.shape == (len(keypoints), 32) and 1000 < len(keypoints) < len(cloud)
    torch.testing.assert_close(feats.norm(dim=1), torch.ones(len(feats)))
    # every keypoint is a real input point, one per voxel
    assert len(np.unique(np.floor(keypoints / VOXEL), axis=0)) == len(keypoints)
    assert np.isin(keypoints.view("V12"), cloud.view("V12")).all()
    _, again = extract_features(model, cloud, VOXEL, "cpu")
    assert torch.equal(feats, again)


def test_translation_by_eight_voxels_keeps_features(cloud):
    model = ResUNet(SMALL)
    shift = np.array([8, -16, 8], np.float32) * VOXEL  # whole cells at the coarsest level
    kp_a, feats_a = extract_features(model, cloud, VOXEL)
    kp_b, feats_b = extract_features(model, cloud + shift, VOXEL)
    np.testing.assert_allclose(kp_b, kp_a + shift, atol=1e-4)
    torch.testing.assert_close(feats_b, feats_a, atol=1e-5, rtol=1e-5)


def test_batched_forward_matches_single_and_has_gradients():
    model = ResUNet(SMALL)
    clouds = [street_scene(3000, seed=1), street_scene(2000, seed=2)]
    model.eval()
    with torch.no_grad():
        batched = forward_points(model, clouds, VOXEL)
    for (kp, feats), pts in zip(batched, clouds):
        kp_one, feats_one = extract_features(model, pts, VOXEL)
        np.testing.assert_array_equal(kp, kp_one)
        torch.testing.assert_close(feats, feats_one, atol=1e-5, rtol=1e-5)

    model.train()
    out = forward_points(model, clouds, VOXEL)
    assert model.training and all(f.requires_grad for _, f in out)
    loss = sum((f[:, 0] * f[:, 1]).sum() for _, f in out)
    loss.backward()
    assert all(p.grad is not None and torch.isfinite(p.grad).all()
               for p in model.parameters())
    assert model.enc1.conv.weight.grad.abs().sum() > 0


def test_empty_cloud_gives_empty_features():
    model = ResUNet(SMALL)
    keypoints, feats = extract_features(model, np.zeros((0, 3), np.float32), VOXEL)
    assert keypoints.shape == (0, 3) and feats.shape == (0, 32)


def test_two_models_share_the_kernel_maps_of_one_batch():
    clouds = [street_scene(2000, seed=3)]
    batch = from_points(clouds, VOXEL)
    teacher, student = ResUNet(SMALL).eval(), ResUNet(SMALL).eval()
    with torch.no_grad():
        forward_voxels(teacher, batch)
        built = batch.tensor.cache.keys()
        ((kp, feats),) = forward_voxels(student, batch)
    assert batch.tensor.cache.keys() == built
    _, alone = extract_features(student, clouds[0], VOXEL)
    torch.testing.assert_close(feats, alone)


def test_inference_runs_in_place_with_the_same_features(cloud):
    """Without autograd ReLU, residual add and bias go in place: bit-identical features."""
    model = ResUNet(SMALL).eval()
    batch = from_points([cloud[:5000]], VOXEL)
    with torch.no_grad():
        fast = model(batch.tensor).feats
    slow = model(batch.tensor).feats  # autograd on: out-of-place ops
    assert slow.requires_grad and torch.equal(fast, slow.detach())
