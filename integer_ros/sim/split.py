"""A simulated KITTI split following the paper's protocol.

Sequences follow the real KITTI trajectories 00-05 (training), 06-07 (validation) and
08-10 (test), each in its own procedural scene (seed derived from the sequence number),
capped at ``frames_per_sequence`` scans.  With ``trajectory.source=procedural`` each
sequence drives a procedural road of its own seed instead.  Layout: ``<root>/sequences/NN/...`` as in the
KITTI odometry download, plus ``<root>/split.yaml`` listing the three sets.
"""

from __future__ import annotations

import copy
from pathlib import Path

from integer_ros.config import to_dict
from integer_ros.sim.config import SimConfig
from integer_ros.sim.sequence import simulate_sequence
from integer_ros.sim.trajectory import kitti_num_poses


def sequence_config(cfg: SimConfig, sequence: int, frames: int | None = None) -> SimConfig:
    """The config of split sequence ``sequence``: its trajectory, seed and frame cap."""
    out = copy.deepcopy(cfg)
    out.seed = cfg.seed + cfg.split.seed_stride * (sequence + 1)
    out.scene.seed = -1  # each sequence gets its own scene
    traj = out.trajectory
    cap = frames if frames is not None else cfg.split.frames_per_sequence
    if traj.source == "procedural":  # no KITTI poses: each sequence drives its own road
        traj.frames = cap
        return out
    traj.sequence = sequence
    available = (kitti_num_poses(traj) - 1 - traj.start) // traj.stride + 1
    traj.frames = max(1, min(cap, available))
    return out


def split_sequences(cfg: SimConfig) -> dict[str, tuple[int, ...]]:
    return {"train": cfg.split.train, "val": cfg.split.val, "test": cfg.split.test}


def make_split(out_root: str | Path, cfg: SimConfig | None = None,
               sequences: list[int] | None = None, frames: int | None = None,
               progress: bool = False, force: bool = False) -> dict:
    """Simulate every sequence of the split into ``out_root/sequences/NN``.

    Args:
        out_root: dataset root (created).
        cfg: base config (default :class:`SimConfig`); its ``split`` section is the recipe.
        sequences: only these sequence numbers (default: all of the split).
        frames: frames per sequence (default ``cfg.split.frames_per_sequence``).
        progress: tqdm bars per sequence.
        force: overwrite sequence folders a previous run wrote.

    Returns:
        ``{"root", "sets": {train/val/test: [..]}, "sequences": {NN: summary}}``.

    Raises:
        SimulationError: a missing trajectory or a non-empty folder without ``force``.
    """
    import yaml

    cfg = cfg or SimConfig()
    root = Path(out_root)
    sets = split_sequences(cfg)
    wanted = [s for group in sets.values() for s in group]
    if sequences is not None:
        wanted = [s for s in wanted if s in set(sequences)]
    summaries = {}
    for seq in wanted:
        seq_cfg = sequence_config(cfg, seq, frames)
        summaries[f"{seq:02d}"] = simulate_sequence(
            seq_cfg, root / "sequences" / f"{seq:02d}", progress=progress, force=force)
    manifest = {"sets": {k: [f"{s:02d}" for s in v] for k, v in sets.items()},
                "generated": sorted(summaries), "config": to_dict(cfg)}
    root.mkdir(parents=True, exist_ok=True)
    (root / "split.yaml").write_text(yaml.safe_dump(manifest, sort_keys=False))
    return {"root": str(root), "sets": manifest["sets"], "sequences": summaries}
