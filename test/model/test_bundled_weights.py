"""The bundled weights: each loads, records the voxel edge its provenance states, and the
students taught every heading describe a turned scan as they describe it upright (turned50)
or closer to it than the default does (mix, allround)."""

import json

import numpy as np
import pytest

from integer_ros.config import DataConfig
from integer_ros.model.backbone import extract_features
from integer_ros.model.checkpoint import (
    BUNDLED,
    bundled_checkpoint_path,
    model_from_checkpoint,
    recorded_voxel_size,
    resolve_checkpoint,
)


@pytest.mark.parametrize("name", sorted(BUNDLED))
def test_every_bundled_checkpoint_loads_at_the_edge_its_provenance_states(name):
    path = bundled_checkpoint_path(name)
    model, meta = model_from_checkpoint(path, "cpu")
    provenance = json.loads(path.with_suffix(".json").read_text())
    # the provenance counts every stored tensor (batch-norm statistics too)
    assert sum(v.numel() for v in model.state_dict().values()) == provenance["params"]
    # without a record the weights are described at data.voxel_size's default, 0.3 m
    recorded = recorded_voxel_size(meta) or DataConfig().voxel_size
    assert recorded == provenance.get("voxel_size", 0.3)


def _rz(deg: float) -> np.ndarray:
    a = np.radians(deg)
    return np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]],
                    np.float32)


def _turned_agreement(model, upright: np.ndarray, points: np.ndarray, deg: float,
                      voxel: float = 0.5) -> float:
    """Mean cosine between a network's descriptors of the scan turned by ``deg`` about z
    and ``upright``'s (its descriptors of the upright scan) of the voxel each turned
    voxel's point lies in (``voxel`` m voxels)."""
    from integer_ros.model.sparse.tensor import from_points
    from integer_ros.train.distill import teacher_rows

    turned = points @ _rz(deg).T
    rows = teacher_rows(points, from_points([turned], voxel).point_index[0], voxel)
    described = extract_features(model, turned, voxel)[1]
    assert len(rows) == len(described) > 1000
    return float((described * upright[rows]).sum(1).mean())


def _scan() -> np.ndarray:
    """One simulated HDL-32E scan of a procedural street (seed 5)."""
    from integer_ros.sim import iter_scans, load_sim_config

    cfg = load_sim_config(None, ["trajectory.source=procedural", "trajectory.frames=1",
                                 "sensor.preset=hdl32", "seed=5"])
    (_, _, points), = list(iter_scans(cfg, [0]))
    return np.ascontiguousarray(points[:, :3], dtype=np.float32)


def _agreements(name: str, points: np.ndarray, voxel: float,
                degs=(90.0, 135.0)) -> list[float]:
    """:func:`_turned_agreement` of bundled network ``name`` at each of ``degs``; the
    network is loaded, and the upright scan described, once."""
    model, _ = model_from_checkpoint(resolve_checkpoint(name), "cpu")
    upright = extract_features(model, points, voxel)[1]
    return [_turned_agreement(model, upright, points, deg, voxel) for deg in degs]


def test_turned50_describes_a_turned_scan_as_upright_and_coarse50_does_not():
    points = _scan()
    agree = {name: _agreements(name, points, 0.5) for name in ("turned50", "coarse50")}
    for turned, upright_only in zip(agree["turned50"], agree["coarse50"]):
        assert turned > 0.95 and upright_only < 0.85, agree


def test_mix_and_allround_describe_a_turned_scan_closer_to_upright_than_the_default():
    """The mix student, trained with half its pairs turned, keeps more of a scan's
    descriptors across a turn than the upright-trained default, and allround (a quarter of
    its pairs turned) sits between the two (0.3 m voxels all; at 90-135 deg the default's
    agreement falls to ~0.37, allround's to ~0.49, the mix's to ~0.58)."""
    points = _scan()
    agree = {name: _agreements(name, points, 0.3) for name in ("mix", "allround", "default")}
    for mix, allround, default in zip(agree["mix"], agree["allround"], agree["default"]):
        assert mix > 0.5 and default < 0.45 and mix - default > 0.15, agree
        assert default + 0.08 < allround < mix - 0.04, agree


def test_allround50_describes_a_turned_scan_closer_to_upright_than_coarse50():
    """allround50 (coarse50's widths, distilled from allround on 0.5 m voxels) keeps more
    of a scan's descriptors across a turn than coarse50, distilled from the default
    (at 90-135 deg: ~0.85 against ~0.76)."""
    points = _scan()
    agree = {name: _agreements(name, points, 0.5) for name in ("allround50", "coarse50")}
    for allround50, coarse50 in zip(agree["allround50"], agree["coarse50"]):
        assert allround50 > 0.8 and allround50 - coarse50 > 0.05, agree
