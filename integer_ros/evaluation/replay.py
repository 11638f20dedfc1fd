"""Offline replay of bags with ground truth: the paper's protocol and its result files.

:func:`load_sequence` reads a bag's scans and poses, :func:`evaluate_pairs` registers the
test pairs (each scan described once), :func:`evaluate_offline` scores one or more methods
on the same pairs and writes a results folder; :func:`score_checkpoints` scores several
weights files for the experiment drivers (ablation, adaptation).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from integer_ros.config import RegistratorConfig, to_dict
from integer_ros.errors import BagError, CheckpointError, ConfigError
from integer_ros.evaluation.metrics import (
    DEFAULT_EDGES,
    PairOutcome,
    TestPair,
    make_pairs,
    plot_evaluation,
    score_pair,
    summarize,
    write_outcomes_csv,
    write_summary_json,
)

ROW_NAMES = {"learned": "learned+sc2pcr", "fpfh": "fpfh+sc2pcr", "fpfh-ransac": "fpfh+ransac",
             "auto": "auto (learned, fpfh when weak)"}
YAW = "+yaw"  # suffix of a learned row with the overlap checks (yaw_priors.py)


@dataclass(frozen=True)
class EvaluateOptions:
    """What to replay and how (the ``evaluate`` verb's options)."""

    bags: tuple[Path, ...]
    out: Path = Path("results")  # results root: a timestamped folder is made under it
    edges: tuple[float, ...] = DEFAULT_EDGES
    pair_stride: int = 1
    max_pairs_per_bin: int = 0  # 0: all
    points_topic: str = "/points"
    pose_topic: str = "/gt/pose"
    compare: str = ""  # see parse_methods; empty: the config's method alone
    progress: bool = True


@dataclass(frozen=True)
class Evaluation:
    """An offline evaluation's table rows ``(name, summary)`` and its results folder."""

    rows: list[tuple[str, dict]]
    out: Path


def load_sequence(bag: Path, points_topic: str, pose_topic: str):
    """Scans and ground-truth poses of a bag, matched by stamp.

    Returns:
        clouds: list of Cloud (in bag order), T_world_sensor (N, 4, 4), stamps_ns (N,).
    """
    from integer_ros.io.bag import iter_scans, read_gt_poses

    clouds = list(iter_scans(bag, topic=points_topic))
    if not clouds:
        raise BagError(f"{bag}: no scans on {points_topic}")
    stamps, poses = read_gt_poses(bag, topic=pose_topic)
    if len(stamps) == 0:
        raise BagError(f"{bag}: no ground truth on {pose_topic}; evaluate needs poses")
    by_stamp = {int(s): T for s, T in zip(stamps, poses)}
    missing = [c.stamp_ns for c in clouds if int(c.stamp_ns) not in by_stamp]
    if missing:
        raise BagError(f"{bag}: {len(missing)} scans have no pose at the same stamp "
                       f"(first at {missing[0]} ns)")
    T = np.stack([by_stamp[int(c.stamp_ns)] for c in clouds])
    return clouds, T, np.array([c.stamp_ns for c in clouds], dtype=np.int64)


def evaluate_pairs(registrator, clouds, pairs: list[TestPair], progress: bool = False
                   ) -> list[PairOutcome]:
    """Register every pair; each scan is described once and reused."""
    from tqdm import tqdm

    cache: dict[int, object] = {}
    last_use = {}
    for k, p in enumerate(pairs):
        last_use[p.target] = k
        last_use[p.source] = k

    def describe(i: int):
        if i not in cache:
            cache[i] = registrator.describe(clouds[i].points)
        return cache[i]

    outcomes = []
    for k, p in enumerate(tqdm(pairs, disable=None if progress else True, desc="pairs",
                                unit="pair")):
        res = registrator.register_features(describe(p.source), describe(p.target))
        t = res.timings_ms.get("total", 0.0)
        outcomes.append(score_pair(p, res.T_target_source, res.converged, res.num_inliers, t,
                                   result=res))
        for i in (p.source, p.target):  # free descriptions no later pair needs
            if last_use[i] == k:
                cache.pop(i, None)
    return outcomes


def score_checkpoints(checkpoints: dict[str, Path], bags: list[Path], max_pairs: int,
                      overrides: list[str], points_topic: str = "/points",
                      pose_topic: str = "/gt/pose", stride: int = 1,
                      report: Callable[[str], None] | None = None) -> dict[str, dict]:
    """Each checkpoint + SC2-PCR on the same pairs of ``bags`` (default bins, pooled):
    the pairs of ``evaluate --pair-stride STRIDE --max-pairs-per-bin MAX_PAIRS``.

    ``report`` receives a line per scored checkpoint (progress of long runs).
    Returns summaries by name.
    """
    from integer_ros.config import load_config
    from integer_ros.registration.registrator import Registrator

    sequences = []
    for bag in bags:
        clouds, T, _ = load_sequence(Path(bag), points_topic, pose_topic)
        sequences.append((clouds, make_pairs(T, DEFAULT_EDGES, stride, max_pairs)))
    out = {}
    for name, path in checkpoints.items():
        cfg = load_config(RegistratorConfig, None, [f"model.checkpoint={path}",
                                                    "registration.method=learned", *overrides])
        reg = Registrator(cfg)
        outcomes = []
        for clouds, pairs in sequences:
            outcomes += evaluate_pairs(reg, clouds, pairs)
        out[name] = summarize(outcomes, DEFAULT_EDGES)
        if report is not None:
            report(f"scored {name}: mRR {out[name]['mrr']:.1f} ({out[name]['pairs']} pairs)")
    return out


def parse_methods(text: str) -> list[tuple[str, str | None, bool]]:
    """``--compare`` entries: ``METHOD`` or ``learned@WEIGHTS`` (one row per weights file,
    described at the voxel size it records: :func:`method_config`);
    ``learned+yaw`` (or ``learned+yaw@WEIGHTS``) is the learned row with the overlap
    checks: yaw priors and SC2-PCR runner-up poses (defaults where the config has none).

    Returns:
        (method, weights path or None, yaw priors on) per entry, in order.
    """
    entries = []
    for item in (m.strip() for m in (text or "").split(",")):
        if not item:
            continue
        method, _, weights = item.partition("@")
        yaw = method == "learned" + YAW
        method = "learned" if yaw else method
        if method not in ROW_NAMES:
            raise ConfigError(f"--compare: unknown method '{method}'; use "
                              f"{', '.join(ROW_NAMES)} (learned@WEIGHTS for a given checkpoint, "
                              f"learned{YAW} with yaw priors)")
        if weights and method not in ("learned", "auto"):
            raise ConfigError(f"--compare: '{item}': only learned and auto take @WEIGHTS")
        entries.append((method, weights or None, yaw))
    return entries


def row_name(requested: str, reg, weights: str | None = None, yaw: bool = False) -> str:
    """Table row name; says so when the learned path fell back to FPFH (no weights)."""
    if requested in ("learned", "auto") and reg.method not in ("learned", "auto"):
        return "fpfh+sc2pcr (no weights)"
    name = ROW_NAMES[requested] + (YAW if yaw else "")
    alternatives = reg.cfg.registration.pose_alternatives
    if alternatives and reg.method in ("learned", "auto"):
        name += f"+alt{alternatives}"
    if weights:
        from integer_ros.model.checkpoint import BUNDLED

        path = Path(weights)
        return f"{name} [{weights if weights in BUNDLED else f'{path.parent.name}/{path.stem}'}]"
    return name


def method_config(cfg: RegistratorConfig, method: str, weights: str | None,
                  yaw: bool) -> RegistratorConfig:
    """The config of one ``--compare`` row: its method, weights and overlap checks."""
    from integer_ros.registration.yaw_priors import DEFAULT_ALTERNATIVES, DEFAULT_PRIORS_DEG

    reg = dataclasses.replace(cfg.registration, method=method)
    if yaw and not reg.yaw_priors_deg:
        reg = dataclasses.replace(reg, yaw_priors_deg=DEFAULT_PRIORS_DEG)
    if yaw and not reg.pose_alternatives:
        reg = dataclasses.replace(reg, pose_alternatives=DEFAULT_ALTERNATIVES)
    mcfg = dataclasses.replace(cfg, registration=reg)
    if weights:  # the row's weights describe at the voxel size they were trained at
        from integer_ros.model.checkpoint import checkpoint_voxel_size

        try:
            voxel = checkpoint_voxel_size(weights) or mcfg.data.voxel_size
        except CheckpointError:  # the row's Registrator says so when it loads them
            voxel = mcfg.data.voxel_size
        mcfg = dataclasses.replace(mcfg, model=dataclasses.replace(mcfg.model,
                                                                   checkpoint=weights),
                                   data=dataclasses.replace(mcfg.data, voxel_size=voxel))
    return mcfg


def _sequences(opts: EvaluateOptions) -> list[tuple]:
    """(bag, clouds, T_world, pairs) of every bag; a BagError when none has a pair."""
    sequences = []
    for bag in opts.bags:
        clouds, T_world, _stamps = load_sequence(bag, opts.points_topic, opts.pose_topic)
        pairs = make_pairs(T_world, opts.edges, opts.pair_stride, opts.max_pairs_per_bin)
        sequences.append((bag, clouds, T_world, pairs))
    if not any(seq[3] for seq in sequences):
        raise BagError(f"{', '.join(map(str, opts.bags))}: the trajectory has no pairs in "
                       f"bins {opts.edges}")
    return sequences


def evaluate_offline(opts: EvaluateOptions, cfg: RegistratorConfig) -> Evaluation:
    """Offline evaluation of one or more bags (their pairs pooled, as the paper pools
    KITTI 08-10); ``opts.compare`` scores several methods on the same pairs.

    Writes the config, ``pairs*.csv``, ``summary.json`` and ``recall.png`` into a new
    folder under ``opts.out``.
    """
    from integer_ros.io.results import make_results_dir, save_config
    from integer_ros.registration.registrator import Registrator

    methods = parse_methods(opts.compare) or [(cfg.registration.method, None, False)]
    sequences = _sequences(opts)
    out = make_results_dir(opts.out, "evaluate")
    save_config(out, to_dict(cfg))
    rows, meta = [], []
    for method, weights, yaw in methods:
        reg = Registrator(method_config(cfg, method, weights, yaw))
        name = row_name(method, reg, weights, yaw)
        outcomes = []
        for _bag, clouds, _T, pairs in sequences:
            outcomes += evaluate_pairs(reg, clouds, pairs, progress=opts.progress)
        rows.append((name, summarize(outcomes, opts.edges)))
        meta.append({"method": name, "model_id": reg.model_id, "weights": weights})
        tag = f"{len(rows)}_{method}{'-yaw' if yaw else ''}" if len(methods) > 1 else ""
        write_outcomes_csv(out / (f"pairs_{tag}.csv" if tag else "pairs.csv"), outcomes)
    summary = rows[0][1] if len(rows) == 1 else {"rows": {n: s for n, s in rows}}
    write_summary_json(out / "summary.json", summary,
                       {"bags": [str(b) for b in opts.bags], "methods": meta,
                        "pairs_per_method": sum(len(seq[3]) for seq in sequences)})
    plot_evaluation(out / "recall.png", rows, sequences[0][2])
    return Evaluation(rows, out)
