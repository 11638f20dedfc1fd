"""The paper's evaluation protocol (EYOC on KITTI), as pure functions.

Test pairs: for every ``stride``-th frame i and every distance bin [lo, hi), the first later
frame j whose ground-truth distance to i falls in the bin gives a pair with target i and
source j; its reference is ``T_target_source = inv(T_world_i) @ T_world_j``.
A pair succeeds when RTE < 2 m and RRE < 5 deg. RR per bin = successes / pairs;
mRR = mean of the bin RRs; RRE and RTE are averaged over successful pairs only.
No ICP refinement (set by the registration config).
"""

from __future__ import annotations

import csv
import json
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np

from integer_ros.geometry import invert, transform_errors

DEFAULT_EDGES = (5.0, 10.0, 20.0, 30.0, 40.0, 50.0)
MAX_RTE_M = 2.0
MAX_RRE_DEG = 5.0


@dataclass
class TestPair:
    """A scored pair: ``source`` registered onto ``target`` (frame indices)."""

    target: int
    source: int
    bin: int
    distance: float
    T_gt: np.ndarray  # (4, 4) T_target_source


@dataclass
class PairOutcome:
    target: int
    source: int
    bin: int
    distance: float
    rre_deg: float
    rte_m: float
    success: bool
    converged: bool
    num_inliers: int
    time_ms: float
    # what the overlap checks did (registrator.py), NaN / 0 when they did not run
    overlap: float = float("nan")
    yaw_prior_deg: float = 0.0
    alternative: int = 0
    first_overlap: float = float("nan")
    # method auto: the path whose pose this is ("" otherwise) and, where FPFH ran too,
    # this pose's and the other path's overlap in the choice
    path: str = ""
    choice_overlap: float = float("nan")
    fallback_overlap: float = float("nan")


def parse_edges(text: str | Sequence[float]) -> tuple[float, ...]:
    """``"5,10,20"`` -> (5.0, 10.0, 20.0); edges must increase."""
    edges = tuple(float(x) for x in (text.split(",") if isinstance(text, str) else text))
    if len(edges) < 2 or any(b <= a for a, b in zip(edges, edges[1:])):
        raise ValueError(f"bin edges must be >= 2 increasing numbers, got {text!r}")
    return edges


def bin_labels(edges: Sequence[float]) -> list[str]:
    return [f"[{lo:g},{hi:g})" for lo, hi in zip(edges, edges[1:])]


def make_pairs(T_world_sensor: np.ndarray, edges: Sequence[float] = DEFAULT_EDGES,
               stride: int = 1, max_per_bin: int = 0) -> list[TestPair]:
    """EYOC-style test pairs from a ground-truth trajectory ``(N, 4, 4)``."""
    pos = T_world_sensor[:, :3, 3]
    n = len(pos)
    pairs: list[TestPair] = []
    counts = [0] * (len(edges) - 1)
    for i in range(0, n, max(1, stride)):
        d = np.linalg.norm(pos[i + 1:] - pos[i], axis=1)  # (n - i - 1,)
        for b, (lo, hi) in enumerate(zip(edges, edges[1:])):
            if max_per_bin and counts[b] >= max_per_bin:
                continue
            hits = np.flatnonzero((d >= lo) & (d < hi))
            if len(hits) == 0:
                continue
            j = i + 1 + int(hits[0])
            T_gt = invert(T_world_sensor[i]) @ T_world_sensor[j]
            pairs.append(TestPair(i, j, b, float(d[hits[0]]), T_gt))
            counts[b] += 1
    return pairs


def score_pair(pair: TestPair, T_est: np.ndarray, converged: bool, num_inliers: int,
               time_ms: float, result=None) -> PairOutcome:
    """Errors of one estimate; ``result`` (a RegistrationResult) adds its overlap checks."""
    rre, rte = transform_errors(T_est, pair.T_gt)
    ok = rte < MAX_RTE_M and rre < MAX_RRE_DEG
    extra = {} if result is None else {"overlap": float(result.overlap),
                                       "yaw_prior_deg": float(result.yaw_prior_deg),
                                       "alternative": int(result.alternative),
                                       "first_overlap": float(result.first_overlap),
                                       "path": str(result.path),
                                       "choice_overlap": float(result.choice_overlap),
                                       "fallback_overlap": float(result.fallback_overlap)}
    return PairOutcome(pair.target, pair.source, pair.bin, pair.distance, rre, rte, bool(ok),
                       bool(converged), int(num_inliers), float(time_ms), **extra)


def summarize(outcomes: Iterable[PairOutcome], edges: Sequence[float] = DEFAULT_EDGES) -> dict:
    """RR per bin, mRR, mean RRE/RTE over successes, time per pair."""
    outs = list(outcomes)
    bins = []
    for b, label in enumerate(bin_labels(edges)):
        sel = [o for o in outs if o.bin == b]
        ok = [o for o in sel if o.success]
        bins.append({
            "bin": label, "pairs": len(sel), "successes": len(ok),
            "rr": 100.0 * len(ok) / len(sel) if sel else float("nan"),
            "rre_deg": float(np.mean([o.rre_deg for o in ok])) if ok else float("nan"),
            "rte_m": float(np.mean([o.rte_m for o in ok])) if ok else float("nan"),
        })
    rrs = [b["rr"] for b in bins if b["pairs"]]
    ok = [o for o in outs if o.success]
    return {
        "bins": bins,
        "mrr": float(np.mean(rrs)) if rrs else float("nan"),
        "rre_deg": float(np.mean([o.rre_deg for o in ok])) if ok else float("nan"),
        "rte_m": float(np.mean([o.rte_m for o in ok])) if ok else float("nan"),
        "pairs": len(outs),
        "time_ms_median": float(np.median([o.time_ms for o in outs])) if outs else float("nan"),
        "converged_ratio": float(np.mean([o.converged for o in outs])) if outs else float("nan"),
    }


def format_table(rows: Sequence[tuple[str, dict]]) -> str:
    """The paper's Table 1 layout, one line per (name, summary)."""
    labels = [b["bin"] for b in rows[0][1]["bins"]]
    width = max(12, *(len(n) for n, _ in rows))
    head = (f"{'method':<{width}} | " + " ".join(f"{lab:>8}" for lab in labels)
            + " |   mRR | RRE deg | RTE cm | pairs | ms/pair")
    lines = [head, "-" * len(head)]
    for name, s in rows:
        rr = " ".join(f"{b['rr']:8.1f}" for b in s["bins"])
        lines.append(f"{name:<{width}} | {rr} | {s['mrr']:5.1f} | {s['rre_deg']:7.2f} | "
                     f"{100 * s['rte_m']:6.1f} | {s['pairs']:5d} | {s['time_ms_median']:7.0f}")
    return "\n".join(lines)


def write_outcomes_csv(path: Path, outcomes: Sequence[PairOutcome]) -> None:
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(PairOutcome.__dataclass_fields__))
        w.writeheader()
        for o in outcomes:
            w.writerow(asdict(o))


def write_summary_json(path: Path, summary: dict, extra: dict | None = None) -> None:
    data = dict(summary)
    data.update(extra or {})
    Path(path).write_text(json.dumps(data, indent=2, default=float))


def plot_evaluation(path: Path, summaries: Sequence[tuple[str, dict]],
                    trajectory: np.ndarray | None = None) -> None:
    """PNG: RR against distance bin for each row, plus the bird's-eye trajectory."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ncols = 2 if trajectory is not None else 1
    fig, axes = plt.subplots(1, ncols, figsize=(6 * ncols, 4.5), squeeze=False)
    ax = axes[0, 0]
    for name, s in summaries:
        labels = [b["bin"] for b in s["bins"]]
        ax.plot(range(len(labels)), [b["rr"] for b in s["bins"]], marker="o",
                label=f"{name} (mRR {s['mrr']:.1f})")
        ax.set_xticks(range(len(labels)), labels)
    ax.set_xlabel("ground-truth distance between scans (m)")
    ax.set_ylabel("registration recall (%)")
    ax.set_ylim(0, 102)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    if trajectory is not None:
        ax = axes[0, 1]
        ax.plot(trajectory[:, 0, 3], trajectory[:, 1, 3], "-k", lw=1)
        ax.plot(trajectory[0, 0, 3], trajectory[0, 1, 3], "go", label="start")
        ax.set_aspect("equal")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.set_title("ground-truth trajectory (sensor frame of scan 0)")
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
