"""Self-describing checkpoints: weights + the model config that built them.

A checkpoint is one ``torch.save`` file holding only plain data (tensors, numbers,
strings, lists, dicts), so it loads with ``torch.load(weights_only=True)``: a file from
elsewhere cannot run code.  Saves are atomic (temp file, fsync, rename), so a crash
mid-save never leaves a half-written checkpoint under the final name.
"""

from __future__ import annotations

import dataclasses
import hashlib
import os
import tempfile
from pathlib import Path
from typing import Any, Mapping

import numpy as np
import torch
from torch import nn

from integer_ros.config import ModelConfig, from_dict, to_dict
from integer_ros.errors import CheckpointError, ConfigError

FORMAT = "integer_ros.checkpoint"
FORMAT_VERSION = 1
REQUIRED_KEYS = ("format", "format_version", "weights", "model_config", "train_config",
                 "step", "extra", "optimizer")

_WEIGHTS_DIR = Path(__file__).resolve().parents[1] / "weights"
# names ``model.checkpoint`` takes for the bundled files (docs/TRAINING.md has their recipes)
BUNDLED = {"default": "student_kitti.pt",  # the KITTI recipe's student
           "narrow": "student_kitti_narrow.pt",  # distilled from it, half the parameters
           "turned": "student_kitti_turned.pt",  # narrow, taught one description per heading
           "tiny": "student_kitti_tiny.pt",  # distilled too, a quarter of the parameters
           "coarse": "student_kitti_coarse.pt",  # tiny's widths at 0.4 m voxels
           "coarse50": "student_kitti_coarse50.pt",  # at 0.5 m: the register node's
           "turned50": "student_kitti_turned50.pt",  # coarse50 taught any heading
           "mix": "student_mix.pt",  # default's widths, fine-tuned on the sensor mix, turned
           "allround": "student_allround.pt",  # the same with a quarter of the pairs turned
           "allround50": "student_allround50.pt"}  # it, distilled onto coarse50's widths


def default_checkpoint_path() -> Path:
    """Where the bundled KITTI student weights live (the file may be absent)."""
    return bundled_checkpoint_path("default")


def bundled_checkpoint_path(name: str) -> Path:
    """Where the bundled weights of :data:`BUNDLED` ``name`` live (the file may be absent)."""
    return _WEIGHTS_DIR / BUNDLED[name]


def resolve_checkpoint(spec: str) -> Path | None:
    """Turn ``model.checkpoint`` into a path.

    Args:
        spec: ``"default"`` or another name of :data:`BUNDLED` (bundled weights, ``None``
            when not installed), ``""`` or ``"none"`` (no weights), or a path to a
            checkpoint file.

    Raises:
        CheckpointError: an explicit path does not exist.
    """
    text = spec.strip()
    if text.lower() in ("", "none"):
        return None
    if text in BUNDLED:
        path = bundled_checkpoint_path(text)
        return path if path.is_file() else None
    path = Path(text).expanduser()
    if not path.is_file():
        names = ", ".join(map(repr, BUNDLED))
        raise CheckpointError(f"checkpoint '{spec}' does not exist (model.checkpoint); "
                              f"use {names}, 'none' or the path of a trained checkpoint")
    return path


def recorded_voxel_size(state: Mapping[str, Any]) -> float | None:
    """The voxel edge (m) a loaded checkpoint (or :func:`model_from_checkpoint`'s meta)
    records in ``extra.voxel_size``; None where it records none."""
    voxel = (state.get("extra") or {}).get("voxel_size")
    return float(voxel) if voxel else None


def checkpoint_voxel_size(spec: str) -> float | None:
    """The voxel edge (m) the weights ``spec`` (as :func:`resolve_checkpoint`) were
    trained at, as their checkpoint records it; None without weights or record."""
    path = resolve_checkpoint(spec)
    return None if path is None else recorded_voxel_size(load_checkpoint(path))


def _plain(value: Any, where: str) -> Any:
    """``value`` as types ``weights_only`` loading accepts (dataclasses and paths converted)."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return _plain(to_dict(value), where)
    if isinstance(value, Path):
        return str(value)
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return torch.from_numpy(value.copy())
    if value is None or isinstance(value, (bool, int, float, str, torch.Tensor)):
        return value
    if isinstance(value, Mapping):
        # int keys stay: optimizer state is keyed by parameter number
        return {k if isinstance(k, (str, int)) else str(k): _plain(v, f"{where}.{k}")
                for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        items = [_plain(v, f"{where}[{i}]") for i, v in enumerate(value)]
        return items if isinstance(value, list) else tuple(items)
    raise CheckpointError(f"cannot store {where} of type {type(value).__name__} in a "
                          "checkpoint; use numbers, strings, lists, dicts or tensors")


def save_checkpoint(path: str | Path, model: nn.Module, model_cfg: ModelConfig,
                    train_cfg: Mapping[str, Any] | Any | None = None,
                    extra: Mapping[str, Any] | None = None,
                    optimizer_state: Mapping[str, Any] | None = None, step: int = 0) -> Path:
    """Write a checkpoint atomically.

    Args:
        path: destination file; its folder is created.
        model: the network whose ``state_dict`` is stored.
        model_cfg: the config that built ``model``.
        train_cfg: training settings (mapping or dataclass), kept for the record.
        extra: anything else plain (metrics, seeds, data description).
        optimizer_state: ``optimizer.state_dict()`` to resume training.
        step: training step reached.

    Returns:
        The path written.
    """
    path = Path(path)
    state = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "weights": {k: v.detach().cpu() for k, v in model.state_dict().items()},
        "model_config": to_dict(model_cfg),
        "train_config": _plain(train_cfg, "train_config"),
        "step": int(step),
        "extra": _plain(extra or {}, "extra"),
        "optimizer": _plain(optimizer_state, "optimizer_state"),
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            torch.save(state, f)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o644)  # mkstemp makes 0600; weights are meant to be shared
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def load_checkpoint(path: str | Path, device: torch.device | str = "cpu") -> dict[str, Any]:
    """Read and validate a checkpoint without running any code from it.

    Raises:
        CheckpointError: missing file, not a checkpoint, corrupt/truncated, unknown
            version or a file that asks to run code.
    """
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint {path} does not exist")
    try:
        state = torch.load(path, map_location=device, weights_only=True)
    except Exception as err:  # torch raises many types: pickle, zip, EOF, Runtime...
        first_line = (str(err).strip().splitlines() or [""])[0]
        raise CheckpointError(f"{path} is not a readable checkpoint (corrupt, truncated or "
                              f"unsafe): {type(err).__name__}: {first_line}") from err
    if not isinstance(state, dict) or state.get("format") != FORMAT:
        raise CheckpointError(f"{path} is not an integer_ros checkpoint")
    version = state.get("format_version")
    if version != FORMAT_VERSION:
        raise CheckpointError(f"{path} has checkpoint format version {version!r}; this "
                              f"integer_ros reads version {FORMAT_VERSION}")
    missing = [k for k in REQUIRED_KEYS if k not in state]
    if missing:
        raise CheckpointError(f"{path} lacks checkpoint entries: {', '.join(missing)}")
    if not isinstance(state["weights"], dict) or not isinstance(state["model_config"], dict):
        raise CheckpointError(f"{path}: weights and model_config must be mappings")
    return state


def checkpoint_id(path: str | Path) -> str:
    """First 12 hex digits of the file's sha256, to tell checkpoints apart in logs."""
    digest = hashlib.sha256()
    try:
        with open(path, "rb") as f:
            for block in iter(lambda: f.read(1 << 20), b""):
                digest.update(block)
    except OSError as err:
        raise CheckpointError(f"cannot read checkpoint {path}: {err}") from err
    return digest.hexdigest()[:12]


def load_weights(model: nn.Module, state: Mapping[str, Any], source: str = "checkpoint") -> None:
    """Load ``state["weights"]`` into ``model`` strictly.

    Raises:
        CheckpointError: missing/unexpected parameters or shape mismatch.
    """
    try:
        model.load_state_dict(state["weights"], strict=True)
    except RuntimeError as err:
        raise CheckpointError(f"{source} does not fit the model (widths or layers "
                              f"differ): {err}") from err


def model_from_checkpoint(path: str | Path, device: torch.device | str = "cpu"
                          ) -> tuple[nn.Module, dict[str, Any]]:
    """Build the backbone a checkpoint describes and load its weights.

    Returns:
        model: a :class:`~integer_ros.model.backbone.ResUNet` on ``device``, in eval mode.
        meta: the checkpoint without weights and optimizer state, plus ``path``, ``id``
            and ``model_cfg`` (the :class:`ModelConfig` object).

    Raises:
        CheckpointError: unreadable checkpoint, invalid model config, weights that do not
            fit.
    """
    from integer_ros.model.backbone import (
        ResUNet,  # here: checkpoint inspection needs no model code
    )

    state = load_checkpoint(path, device)
    try:
        model_cfg = from_dict(ModelConfig, state["model_config"])
    except ConfigError as err:
        raise CheckpointError(f"{path}: invalid model config: {err}") from err
    model = ResUNet(model_cfg)
    load_weights(model, state, source=str(path))
    model.to(device).eval()
    meta = {k: v for k, v in state.items() if k not in ("weights", "optimizer")}
    meta.update(path=str(path), id=checkpoint_id(path), model_cfg=model_cfg)
    return model, meta
