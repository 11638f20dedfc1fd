"""`integer-ros adapt-experiment`: adapt to a new LiDAR from bag playback, scored before/after.

What a user runs to see adaptation on their own sensor, in one command::

    derive settings from --adapt-bag (scan rate, ranges) and print them   (settings.py)
    test bag with /gt/pose: RR by KITTI's distance bins; without: pose-free, pairs binned
        by time gap (or distance) with FPFH + SC2-PCR + ICP references   (posefree.py)
    adapt node (child) <- play --adapt-bag --loop  (/points only, no poses)
    register node (child, optional) follows the adapt node's announcements (only bests)
    ... for minutes of wall time ...
    stop all; score every published checkpoint on the same held-out pairs (learning curve)
    print before | after side by side, the probe history per published checkpoint;
    write curve.png, table.txt, experiment.json

The adapt node runs exactly as in the field (``python -m integer_ros adapt``, its params
file written here from config/adapt.yaml plus the derived settings plus overrides); nothing
here trains. The register node's hot swaps are counted from its log (``reload_weights:``).
The command line is integer_ros/cli/adapt_experiment.py; this side takes
:class:`ExperimentOptions` and reports through a ``log`` callable (nothing is printed here).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Callable

from integer_ros.errors import ConfigError

REGISTRATOR_SECTIONS = ("data.", "sc2pcr.", "matching.")  # derived keys scoring also uses
ADAPT_STOP_S = 600.0  # the adapt node's save on SIGINT waits for its step (ros/adapt_node.py)


@dataclass(frozen=True)
class ExperimentOptions:
    """What one experiment does (the CLI's flags, integer_ros/cli/adapt_experiment.py)."""

    start: Path  # weights to adapt (e.g. the shipped ones)
    adapt_bag: Path  # played in a loop into the adapt node
    test_bag: Path  # held-out scans; with or without /gt/pose
    minutes: float = 15.0
    rate: float = 1.0  # playback speed factor
    checkpoint_every: int = 20  # steps per interval
    config: Path | None = None  # adapt params YAML
    overrides: list[str] = field(default_factory=list)  # adapt node KEY=VALUE
    derive: bool = True  # derive the sensor's settings from adapt_bag (overrides win)
    register: bool = True  # a register node beside the adapt node
    register_set: list[str] = field(default_factory=list)
    register_nice: str = "idle"  # "idle" (SCHED_IDLE) or a niceness
    eval_set: list[str] = field(default_factory=list)  # registrator overrides for scoring
    eval_checkpoints: int = 6  # points of the curve
    max_pairs_per_bin: int = 10
    pair_stride: int = 1  # with poses: one target frame every N
    bin_by: str = "time"  # without poses: "time" (s) | "distance" (m) bins
    reference: str = "direct"  # without poses: "direct" | "chained" (posefree.chain_reference)
    ready_timeout: float = 300.0  # s for the adapt node
    out: str = "results"
    score_only: Path | None = None  # score an earlier run's folder, no adaptation


def adapt_params(base: Path | None, start: Path, ckpt_dir: Path, every: int,
                 overrides: list[str]) -> dict:
    """The adapt node's parameters: ``base`` YAML <- the experiment's <- ``overrides``."""
    from integer_ros.config import to_dict
    from integer_ros.train.adapt import load_adapt_config

    fixed = [f"model.checkpoint={start}", f"adapt.out_dir={ckpt_dir}", "adapt.resume=false",
             f"adapt.checkpoint_every={every}", "adapt.keep_last=100000", "node.qos=reliable"]
    return to_dict(load_adapt_config(base, fixed + list(overrides)))


def _write_params(path: Path, node: str, params: dict) -> Path:
    import yaml

    path.write_text(yaml.safe_dump({node: {"ros__parameters": params}}, sort_keys=False))
    return path


def lower_priority(pid: int, nice: str) -> None:
    """Every thread of ``pid`` to ``nice``: a niceness (0: left alone), or ``idle`` for
    SCHED_IDLE, which runs only on a core nothing else wants (no root needed)."""
    if nice in ("", "0"):
        return
    try:
        tids = [int(t) for t in os.listdir(f"/proc/{pid}/task")]
    except FileNotFoundError:  # the process has ended
        return
    for tid in tids:
        try:
            if nice == "idle":
                os.sched_setscheduler(tid, os.SCHED_IDLE, os.sched_param(0))
            else:
                os.setpriority(os.PRIO_PROCESS, tid, int(nice))
        except ProcessLookupError:  # a thread that just ended
            pass


def _checkpoints(ckpt_dir: Path, limit: int) -> list[Path]:
    """Checkpoints after step 0, oldest first, thinned evenly to ``limit`` (the last always in)."""
    from integer_ros.train.adapt import CheckpointRotation

    rotation = CheckpointRotation(ckpt_dir, 1)
    found = [p for p in reversed(rotation.checkpoints()) if rotation.step_of(p)]  # not step 0
    if len(found) <= limit:
        return found
    if limit <= 1:
        return found[-1:] if limit == 1 else []
    picks = {round(i * (len(found) - 1) / (limit - 1)) for i in range(limit)}
    return [found[i] for i in sorted(picks)]


def run_nodes(args: ExperimentOptions, out: Path) -> dict:
    """Adapt (and register) fed by the looping player for ``args.minutes``; what happened."""
    from integer_ros.ros.tools.harness import NodeProcess, ros_environment
    from integer_ros.ros.tools.live_eval import write_params_file

    env = ros_environment()
    params = adapt_params(args.config, args.start, out / "checkpoints", args.checkpoint_every,
                          args.overrides)
    adapt = NodeProcess(_write_params(out / "adapt_params.yaml", "adapt", params),
                        out / "adapt.log", env=env, verb="adapt")
    register = None
    if args.register:
        from integer_ros.config import RegisterNodeConfig, load_config

        rcfg = load_config(RegisterNodeConfig, None, [f"model.checkpoint={args.start}",
                                                      "node.qos=reliable", *args.register_set])
        register = NodeProcess(write_params_file(out / "register_params.yaml", rcfg),
                               out / "register.log", env=env)
        lower_priority(register.proc.pid, args.register_nice)  # threads started later inherit
    _wait_first_checkpoint(adapt, out / "checkpoints", args.ready_timeout)
    if register is not None:  # and any thread that started before the call above
        lower_priority(register.proc.pid, args.register_nice)
    play = subprocess.Popen([sys.executable, "-m", "integer_ros", "play", str(args.adapt_bag),
                             "--loop", "--rate", str(args.rate), "--topics", "/points",
                             "--qos", "reliable", "--quiet"], env=env,
                            stdout=open(out / "play.log", "wb"), stderr=subprocess.STDOUT)
    t0 = time.time()
    try:
        while time.time() - t0 < 60.0 * args.minutes:
            if not adapt.alive():
                raise ConfigError(f"the adapt node exited early:\n{adapt.log_tail()}")
            time.sleep(2.0)
    finally:
        play.send_signal(signal.SIGINT)
        play.wait(30)
        # the node closes its open interval on SIGINT: guard, probe score (minutes on a
        # busy CPU), maybe a checkpoint; killed earlier, that interval is lost
        codes = {"adapt": adapt.stop(ADAPT_STOP_S)}
        if register is not None:
            codes["register"] = register.stop()
    run = {"t0": t0, "wall_s": time.time() - t0, "exit_codes": codes,
           "register_swaps": _swaps(out)}
    # written before the scoring, so `--score-only` can redo a scoring that failed
    (out / "run.json").write_text(json.dumps(run, indent=2))
    return run


def _swaps(out: Path) -> int:
    """The register node's hot swaps, counted from its log (0 without one)."""
    log = out / "register.log"
    return log.read_text(errors="replace").count("reload_weights:") if log.is_file() else 0


def recorded_run(out: Path) -> dict:
    """What :func:`run_nodes` returned for the run in ``out`` (``--score-only``).

    ``run.json`` when present; else (a run older than that file) reconstructed from the
    checkpoints: the clock starts at the step-0 checkpoint (the player starts right
    after it) and the wall time ends at the last one.
    """
    if (out / "run.json").is_file():
        return json.loads((out / "run.json").read_text())
    stamps = sorted(p.stat().st_mtime for p in (out / "checkpoints").glob("adapt-*.pt"))
    if not stamps:
        raise ConfigError(f"--score-only {out}: no checkpoints/adapt-*.pt to score")
    return {"t0": stamps[0], "wall_s": stamps[-1] - stamps[0], "register_swaps": _swaps(out),
            "reconstructed": "from checkpoint times (no run.json)"}


def _wait_first_checkpoint(adapt, ckpt_dir: Path, timeout: float) -> None:
    """The adapt node writes its step-0 checkpoint once its model is up: the clock's start."""
    t0 = time.time()
    while not any(ckpt_dir.glob("adapt-*.pt")):
        if not adapt.alive():
            raise ConfigError(f"the adapt node exited at start:\n{adapt.log_tail()}")
        if time.time() - t0 > timeout:
            adapt.stop()
            raise ConfigError(f"the adapt node was not up after {timeout:.0f} s")
        time.sleep(0.5)


def plot_curve(path: Path, points: list[tuple[float, float]], metric: str, label: str) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.plot([p[0] for p in points], [p[1] for p in points], "o-")
    ax.set_xlabel("adaptation wall time (min)")
    ax.set_ylabel(metric)
    ax.set_title(label)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def _has_poses(bag: Path) -> bool:
    from integer_ros.errors import BagError
    from integer_ros.io.bag import read_gt_poses

    try:
        return len(read_gt_poses(bag)[0]) > 0
    except BagError:
        return False


def _registrator(path: Path, overrides: list[str], method: str = "learned"):
    from integer_ros.config import RegistratorConfig, load_config
    from integer_ros.registration.registrator import Registrator

    spec = [f"model.checkpoint={path}"] if method == "learned" else []
    return Registrator(load_config(RegistratorConfig, None, spec + [
        f"registration.method={method}", *overrides]))


def posefree_references(bag: Path, per_bin: int, overrides: list[str], bin_by: str,
                        chained: bool = False):
    """FPFH + SC2-PCR + ICP references for the test bag's pairs (no poses needed); with
    ``chained`` the same pairs' references through the consecutive scans between them
    (posefree.chain_reference: FPFH + SC2-PCR + ICP links, ICP of the pair), from the same
    scans and descriptions.

    Returns:
        the direct PosefreeReference and the ChainedReference (None without ``chained``).
    """
    import numpy as np

    from integer_ros.io.bag import iter_scans
    from integer_ros.registration.icp import refine_point_to_plane
    from integer_ros.train.adapt.posefree import (
        DISTANCE_EDGES_M,
        TIME_EDGES_S,
        build_reference,
        chain_reference,
    )

    clouds = [(c.stamp_ns, c.points) for c in iter_scans(bag, topic="/points")]
    fpfh = _registrator(Path(), [*overrides, "registration.icp_refine=true"], "fpfh")
    edges = TIME_EDGES_S if bin_by == "time" else DISTANCE_EDGES_M
    described: dict[int, object] = {}
    direct = build_reference(lambda k: clouds[k][1], np.array([s for s, _ in clouds]), fpfh,
                             per_bin, edges, bin_by, described)
    if not chained:
        return direct, None
    r = fpfh.cfg

    def refine(source, target, T_init):
        return refine_point_to_plane(source, target, T_init, r.registration.icp_threshold,
                                     r.data.voxel_size)

    return direct, chain_reference(direct, lambda k: clouds[k][1], fpfh, refine, described)


def score_posefree(checkpoints: dict[str, Path], ref, overrides: list[str],
                   log: Callable[[str], None]) -> dict[str, dict]:
    """Each checkpoint on the pose-free reference pairs."""
    from integer_ros.train.adapt.posefree import score_reference

    out = {}
    for name, path in checkpoints.items():
        out[name] = score_reference(_registrator(path, overrides), ref)
        log(f"scored {name}: mRR {out[name]['mrr']:.1f} against the references "
            f"({out[name]['pairs']} pairs)")
    return out


def _pseudo_labels(path: Path) -> dict:
    """The guard's interval statistics and probe score a checkpoint carries."""
    from integer_ros.model.checkpoint import load_checkpoint

    extra = load_checkpoint(path).get("extra") or {}
    guard, probe = extra.get("guard") or {}, extra.get("probe") or {}
    row = {k: guard.get(k) for k in ("teacher_inliers", "labelled", "loss", "steps")}
    row.update(probe_score=probe.get("score"), probe_agree=probe.get("agree"),
               probe_inlier_ratio=probe.get("inlier_ratio"))
    return row


def derived_settings(opts: ExperimentOptions, log: Callable[[str], None]) -> list[str]:
    """The sensor's settings from the adapt bag, printed; [] when not derived."""
    if not opts.derive:
        return []
    from integer_ros.train.adapt.settings import bag_settings

    settings = bag_settings(opts.adapt_bag)
    log(settings.describe())
    return settings.overrides()


def _history(out: Path) -> list[dict]:
    from integer_ros.train.adapt import HISTORY_JSON

    path = out / "checkpoints" / HISTORY_JSON
    return json.loads(path.read_text()) if path.is_file() else []


def format_history(rows: list[dict], scores: dict[str, dict], key: str) -> str:
    """Per published checkpoint: the adapt node's probe score and pseudo-label health
    beside the held-out score."""
    head = ("step | decision  | probe score | probe agree | probe IR | teacher inliers | "
            f"labelled | gap top s | held-out {key}")
    lines = [head, "-" * len(head)]
    for r in rows:
        if r["decision"] not in ("start", "published"):
            continue
        name = Path(r["checkpoint"]).stem if r["checkpoint"] else (
            "before" if r["decision"] == "start" else "")
        held = scores.get(name, {}).get(key)

        def f(v, fmt):
            return format(v, fmt) if isinstance(v, (int, float)) else "-"

        lines.append(f"{r['step']:>4} | {r['decision']:<9} | {f(r['probe_score'], '11.3f')} | "
                     f"{f(r['probe_agree'], '11.3f')} | {f(r['probe_inlier_ratio'], '8.3f')} | "
                     f"{f(r['teacher_inliers'], '15.1f')} | {f(r['labelled'], '8.2f')} | "
                     f"{f(r['schedule_top_s'], '9.2f')} | {f(held, '.1f')}")
    n = {d: sum(r["decision"] == d for r in rows) for d in
         ("published", "kept training", "rolled back", "refused")}
    lines.append(", ".join(f"{v} {k}" for k, v in n.items()) + " intervals")
    return "\n".join(lines)


def run_adapt_experiment(opts: ExperimentOptions, log: Callable[[str], None] | None = None
                         ) -> int:
    """The experiment; returns the exit code (0). ``log`` receives every line of output."""
    from integer_ros.evaluation.metrics import format_table
    from integer_ros.evaluation.replay import score_checkpoints
    from integer_ros.io.results import make_results_dir
    from integer_ros.train.adapt.posefree import format_posefree

    log = log or (lambda _line: None)
    if not opts.start.is_file():
        raise ConfigError(f"--start {opts.start}: no such checkpoint")
    derived = derived_settings(opts, log)
    opts = replace(opts, overrides=[*derived, *opts.overrides])
    eval_set = [o for o in derived if o.startswith(REGISTRATOR_SECTIONS)] + list(opts.eval_set)
    with_gt = _has_poses(opts.test_bag)
    ref = None
    if not with_gt:  # before the nodes: the reference needs no weights
        # the reference's own matching: a scoring override (e.g. fewer samples) is not its
        ref, chained = posefree_references(
            opts.test_bag, opts.max_pairs_per_bin,
            [o for o in eval_set if o.startswith(("data.", "sc2pcr."))], opts.bin_by,
            opts.reference == "chained")
        log(f"test bag without poses: {len(ref.pairs)} pairs with an FPFH + SC2-PCR + ICP "
            f"reference ({ref.dropped} dropped: not converged), bins {', '.join(ref.labels())}")
        if chained is not None:
            log(chained.summary())
            ref = chained.reference
    if opts.score_only is not None:
        out = opts.score_only
        run = recorded_run(out)
    else:
        out = make_results_dir(opts.out, "adapt_experiment")
        (out / "checkpoints").mkdir()
        run = run_nodes(opts, out)
    kept = _checkpoints(out / "checkpoints", opts.eval_checkpoints)
    names = {"before": opts.start, **{p.stem: p for p in kept}}
    last = kept[-1].stem if kept else "before"
    rows = [("before (start weights)", "before"), (f"after ({last})", last)]
    if with_gt:
        scores = score_checkpoints(names, [opts.test_bag], opts.max_pairs_per_bin,
                                   eval_set, stride=opts.pair_stride, report=log)
        metric, key = "mRR on held-out pairs (%)", "mrr"
        table = format_table([(label, scores[n]) for label, n in rows])
    else:
        scores = score_posefree(names, ref, eval_set, log)
        against = ("references through the consecutive scans" if opts.reference == "chained"
                   else "FPFH + SC2-PCR references")
        metric, key = f"mRR against {against}, pose-free (%)", "mrr"
        table = format_posefree([(label, scores[n]) for label, n in rows], against)
    labels = {p.stem: _pseudo_labels(p) for p in kept}
    curve = [(0.0, scores["before"][key])] + [
        ((p.stat().st_mtime - run["t0"]) / 60.0, scores[p.stem][key]) for p in kept]
    history = _history(out)
    log(table)
    log(format_history(history, scores, key))
    steps = int(last.split("-")[-1]) if kept else 0
    summary = (f"adaptation: {run['wall_s'] / 60:.1f} min wall, {steps} steps at the last "
               f"published checkpoint, {len(kept)} checkpoints scored, register hot swaps: "
               f"{run['register_swaps']}, {metric} {scores['before'][key]:.1f} -> "
               f"{scores[last][key]:.1f}")
    if kept:
        first, final = labels[kept[0].stem], labels[last]
        summary += (f"; pseudo-labels (teacher inliers, labelled share) "
                    f"{first['teacher_inliers']:.0f}, {first['labelled']:.2f} at the first "
                    f"published checkpoint -> {final['teacher_inliers']:.0f}, "
                    f"{final['labelled']:.2f} at the last")
    log(summary)
    (out / "table.txt").write_text(table + "\n" + format_history(history, scores, key) + "\n"
                                   + summary + "\n")
    plot_curve(out / "curve.png", curve, metric, f"{opts.test_bag.name}: adaptation from "
                                                 f"{opts.start.parent.name}/{opts.start.stem}")
    (out / "experiment.json").write_text(json.dumps(
        {"run": run, "start": str(opts.start), "adapt_bag": str(opts.adapt_bag),
         "test_bag": str(opts.test_bag), "metric": metric, "curve_min": curve,
         "derived_settings": derived, "scores": scores, "pseudo_labels": labels,
         "history": history}, indent=2, default=float))
    log(f"results: {out}")
    return 0
