"""Checkpoints: round trip, atomic save, corrupt / foreign / unsafe files, strict loading."""

import builtins
import pickle
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import torch

from integer_ros.config import ModelConfig
from integer_ros.errors import CheckpointError
from integer_ros.model import checkpoint as ckpt
from integer_ros.model.backbone import ResUNet
from integer_ros.model.checkpoint import (
    checkpoint_id,
    default_checkpoint_path,
    load_checkpoint,
    load_weights,
    model_from_checkpoint,
    resolve_checkpoint,
    save_checkpoint,
)

TINY = ModelConfig(channels=(4, 4, 8, 8), tr_channels=(4, 4, 4, 8), out_channels=8,
                   conv1_kernel_size=3)


@dataclass
class TrainSettings:
    lr: float = 1e-3
    out_dir: Path = Path("/tmp/run")


class RunsCode:
    """Unpickling this opens (creates) the marker file: a stand-in for any payload."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (builtins.open, (str(self.marker), "w"))


@pytest.fixture()
def tiny_model() -> ResUNet:
    torch.manual_seed(0)
    return ResUNet(TINY)


def test_round_trip(tmp_path, tiny_model):
    opt = torch.optim.Adam(tiny_model.parameters(), lr=1e-3)
    tiny_model(_sparse_input()).feats.sum().backward()
    opt.step()
    path = save_checkpoint(tmp_path / "run" / "ck.pt", tiny_model, TINY,
                           train_cfg=TrainSettings(), extra={"mrr": np.float32(0.5)},
                           optimizer_state=opt.state_dict(), step=7)
    assert [p.name for p in path.parent.iterdir()] == ["ck.pt"]  # no temp file left

    state = load_checkpoint(path)
    assert state["step"] == 7 and state["format_version"] == ckpt.FORMAT_VERSION
    assert state["train_config"] == {"lr": 1e-3, "out_dir": "/tmp/run"}
    assert state["extra"] == {"mrr": 0.5}
    torch.optim.Adam(ResUNet(TINY).parameters()).load_state_dict(state["optimizer"])

    model, meta = model_from_checkpoint(path, "cpu")
    assert not model.training and meta["model_cfg"] == TINY and meta["step"] == 7
    assert "weights" not in meta and meta["id"] == checkpoint_id(path)
    for (name, a), b in zip(tiny_model.state_dict().items(), model.state_dict().values()):
        assert torch.equal(a, b), name
    ident = checkpoint_id(path)
    assert len(ident) == 12 and int(ident, 16) >= 0


def _sparse_input():
    from integer_ros.model.sparse.conv import from_points

    rng = np.random.default_rng(0)
    return from_points([rng.uniform(-3, 3, (300, 3)).astype(np.float32)], 0.3).tensor


def test_missing_random_and_truncated_files(tmp_path, tiny_model):
    with pytest.raises(CheckpointError, match="does not exist"):
        load_checkpoint(tmp_path / "nope.pt")
    noise = tmp_path / "noise.pt"
    noise.write_bytes(np.random.default_rng(0).bytes(4096))
    with pytest.raises(CheckpointError, match="not a readable checkpoint"):
        load_checkpoint(noise)
    good = save_checkpoint(tmp_path / "good.pt", tiny_model, TINY)
    cut = tmp_path / "cut.pt"
    cut.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    with pytest.raises(CheckpointError, match="not a readable checkpoint"):
        model_from_checkpoint(cut)


def test_foreign_and_future_files(tmp_path, tiny_model):
    other = tmp_path / "other.pt"
    torch.save({"state_dict": tiny_model.state_dict()}, other)
    with pytest.raises(CheckpointError, match="not an integer_ros checkpoint"):
        load_checkpoint(other)
    state = load_checkpoint(save_checkpoint(tmp_path / "a.pt", tiny_model, TINY))
    state["format_version"] = 99
    torch.save(state, tmp_path / "future.pt")
    with pytest.raises(CheckpointError, match="version 99"):
        load_checkpoint(tmp_path / "future.pt")
    del state["model_config"]
    state["format_version"] = ckpt.FORMAT_VERSION
    torch.save(state, tmp_path / "partial.pt")
    with pytest.raises(CheckpointError, match="model_config"):
        load_checkpoint(tmp_path / "partial.pt")


@pytest.mark.parametrize("writer", ["torch", "pickle"])
def test_code_in_a_file_is_never_run(tmp_path, writer):
    marker = tmp_path / "pwned"
    path = tmp_path / "evil.pt"
    payload = {"format": ckpt.FORMAT, "format_version": 1, "weights": RunsCode(marker)}
    if writer == "torch":
        torch.save(payload, path)
    else:
        path.write_bytes(pickle.dumps(payload, protocol=2))
    assert not marker.exists()
    with pytest.raises(CheckpointError):
        load_checkpoint(path)
    assert not marker.exists()


def test_incompatible_widths_are_refused(tmp_path, tiny_model):
    wider = ModelConfig(channels=(8, 8, 8, 8), tr_channels=(4, 4, 4, 8), out_channels=8,
                        conv1_kernel_size=3)
    path = save_checkpoint(tmp_path / "lies.pt", tiny_model, wider)  # config != weights
    with pytest.raises(CheckpointError, match="does not fit"):
        model_from_checkpoint(path)
    good = load_checkpoint(save_checkpoint(tmp_path / "ok.pt", tiny_model, TINY))
    with pytest.raises(CheckpointError, match="does not fit"):
        load_weights(ResUNet(wider), good)


def test_unstorable_values_are_refused(tmp_path, tiny_model):
    with pytest.raises(CheckpointError, match="extra.fn"):
        save_checkpoint(tmp_path / "x.pt", tiny_model, TINY, extra={"fn": print})
    assert not list(tmp_path.iterdir())


def test_resolve_checkpoint(tmp_path, monkeypatch):
    assert resolve_checkpoint("") is None and resolve_checkpoint("none") is None
    with pytest.raises(CheckpointError, match="does not exist"):
        resolve_checkpoint(str(tmp_path / "missing.pt"))
    real = tmp_path / "real.pt"
    real.write_bytes(b"x")
    assert resolve_checkpoint(str(real)) == real

    monkeypatch.setattr(ckpt, "_WEIGHTS_DIR", tmp_path / "weights")
    assert default_checkpoint_path() == tmp_path / "weights" / "student_kitti.pt"
    assert resolve_checkpoint("default") is None
    default_checkpoint_path().parent.mkdir()
    default_checkpoint_path().write_bytes(b"x")
    assert resolve_checkpoint("default") == default_checkpoint_path()
    assert resolve_checkpoint("narrow") is None  # a bundled name: absent, not an error
    (tmp_path / "weights" / "student_kitti_narrow.pt").write_bytes(b"x")
    assert resolve_checkpoint("narrow") == tmp_path / "weights" / "student_kitti_narrow.pt"
