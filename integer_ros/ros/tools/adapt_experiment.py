"""`integer-ros adapt-experiment`: adapt to a new LiDAR from bag playback, scored before/after.

What issue 6 asks a user to see, in one command::

    score START on held-out pairs of --test-bag                      (before)
        (a bag without /gt/pose: agreement with chained ICP, integer_ros.evaluation.icp_agreement)
    adapt node (child) <- play --adapt-bag --loop  (/points only, no poses)
    register node (child, optional) follows the adapt node's announcements (hot swap)
    ... for --minutes of wall time ...
    stop all; score every kept checkpoint on the same held-out pairs (learning curve)
    print before | after side by side; write curve.png, table.txt, experiment.json

The adapt node runs exactly as in the field (``python -m integer_ros adapt``, its params
file written here from config/adapt.yaml plus ``--set`` overrides); nothing here trains.
The register node's hot swaps are counted from its log (``reload_weights:`` lines).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from integer_ros.errors import ConfigError


def adapt_params(base: Path | None, start: Path, ckpt_dir: Path, every: int,
                 overrides: list[str]) -> dict:
    """The adapt node's parameters: ``base`` YAML <- the experiment's <- ``overrides``."""
    from integer_ros.train.adapt.core import load_adapt_config
    from integer_ros.config import to_dict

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
    from integer_ros.train.adapt.core import CheckpointRotation

    rotation = CheckpointRotation(ckpt_dir, 1)
    found = [p for p in reversed(rotation.checkpoints()) if rotation.step_of(p)]  # not step 0
    if len(found) <= limit:
        return found
    if limit <= 1:
        return found[-1:] if limit == 1 else []
    picks = {round(i * (len(found) - 1) / (limit - 1)) for i in range(limit)}
    return [found[i] for i in sorted(picks)]


def run_nodes(args: argparse.Namespace, out: Path) -> dict:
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
        codes = {"adapt": adapt.stop(120.0)}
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
    from integer_ros.io.bag import read_gt_poses
    from integer_ros.errors import BagError

    try:
        return len(read_gt_poses(bag)[0]) > 0
    except BagError:
        return False


def score_by_icp(checkpoints: dict[str, Path], bag: Path, max_gap: int,
                 overrides: list[str]) -> dict[str, dict]:
    """No ground truth: each checkpoint's agreement with the chained ICP reference."""
    from integer_ros.io.bag import iter_scans
    from integer_ros.config import RegistratorConfig, load_config
    from integer_ros.evaluation.icp_agreement import agreement, icp_chain
    from integer_ros.registration.registrator import Registrator

    clouds = [c.points for c in iter_scans(bag, topic="/points")]
    ref = icp_chain(clouds, max_gap)
    out = {}
    for name, path in checkpoints.items():
        cfg = load_config(RegistratorConfig, None, [f"model.checkpoint={path}",
                                                    "registration.method=learned", *overrides])
        out[name] = agreement(Registrator(cfg), clouds, ref)
        print(f"scored {name}: {out[name]['agree_pct']:.1f} % within ICP's pose", flush=True)
    return out


def _pseudo_labels(path: Path) -> dict:
    """The guard's interval statistics a checkpoint carries (teacher inliers, labelled)."""
    from integer_ros.model.checkpoint import load_checkpoint

    guard = (load_checkpoint(path).get("extra") or {}).get("guard") or {}
    return {k: guard.get(k) for k in ("teacher_inliers", "labelled", "loss", "steps")}


def run_adapt_experiment(args: argparse.Namespace) -> int:
    from integer_ros.cli.evaluate import score_checkpoints
    from integer_ros.evaluation.metrics import format_table
    from integer_ros.evaluation.icp_agreement import format_agreement
    from integer_ros.io.results import make_results_dir

    if not args.start.is_file():
        raise ConfigError(f"--start {args.start}: no such checkpoint")
    with_gt = _has_poses(args.test_bag)
    if args.score_only is not None:
        out = args.score_only
        run = recorded_run(out)
    else:
        out = make_results_dir(args.out, "adapt_experiment")
        (out / "checkpoints").mkdir()
        run = run_nodes(args, out)
    kept = _checkpoints(out / "checkpoints", args.eval_checkpoints)
    names = {"before": args.start, **{p.stem: p for p in kept}}
    last = kept[-1].stem if kept else "before"
    rows = [("before (start weights)", "before"), (f"after ({last})", last)]
    if with_gt:
        scores = score_checkpoints(names, [args.test_bag], args.max_pairs_per_bin,
                                   args.eval_set, stride=args.pair_stride)
        metric, key = "mRR on held-out pairs (%)", "mrr"
        table = format_table([(label, scores[n]) for label, n in rows])
    else:
        scores = score_by_icp(names, args.test_bag, args.icp_max_gap, args.eval_set)
        metric, key = "agreement with chained ICP (%)", "agree_pct"
        table = format_agreement([(label, scores[n]) for label, n in rows])
    labels = {p.stem: _pseudo_labels(p) for p in kept}
    curve = [(0.0, scores["before"][key])] + [
        ((p.stat().st_mtime - run["t0"]) / 60.0, scores[p.stem][key]) for p in kept]
    print(table)
    steps = int(last.split("-")[-1]) if kept else 0
    summary = (f"adaptation: {run['wall_s'] / 60:.1f} min wall, {steps} steps, "
               f"{len(kept)} checkpoints scored, register hot swaps: {run['register_swaps']}, "
               f"{metric} {scores['before'][key]:.1f} -> {scores[last][key]:.1f}")
    if kept:
        first, final = labels[kept[0].stem], labels[last]
        summary += (f"; pseudo-labels (teacher inliers, labelled share) "
                    f"{first['teacher_inliers']:.0f}, {first['labelled']:.2f} in the first "
                    f"interval -> {final['teacher_inliers']:.0f}, {final['labelled']:.2f} in "
                    "the last")
    print(summary)
    (out / "table.txt").write_text(table + "\n" + summary + "\n")
    plot_curve(out / "curve.png", curve, metric, f"{args.test_bag.name}: adaptation from "
                                                 f"{args.start.parent.name}/{args.start.stem}")
    (out / "experiment.json").write_text(json.dumps(
        {"run": run, "start": str(args.start), "adapt_bag": str(args.adapt_bag),
         "test_bag": str(args.test_bag), "metric": metric, "curve_min": curve,
         "scores": scores, "pseudo_labels": labels}, indent=2, default=float))
    print(f"results: {out}")
    return 0


def _nice(text: str) -> str:
    if text == "idle" or (text.isdigit() and int(text) <= 19):
        return text
    raise argparse.ArgumentTypeError(f"{text!r}: 'idle' or a niceness 0-19")


def add_verbs(sub) -> None:
    p = sub.add_parser("adapt-experiment", help="adapt to a new sensor from a bag; before/after",
                       description=__doc__.split("\n\n")[0])
    p.add_argument("--start", type=Path, required=True, help="weights to adapt (e.g. shipped)")
    p.add_argument("--adapt-bag", type=Path, required=True, help="bag played (looping)")
    p.add_argument("--test-bag", type=Path, required=True, help="held-out bag with /gt/pose")
    p.add_argument("--minutes", type=float, default=15.0, help="wall time of adaptation")
    p.add_argument("--rate", type=float, default=1.0, help="playback speed factor")
    p.add_argument("--checkpoint-every", type=int, default=20, help="steps per checkpoint")
    p.add_argument("--config", type=Path, default=None, help="adapt params YAML")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="adapt node parameter")
    p.add_argument("--no-register", dest="register", action="store_false",
                   help="no register node beside the adapt node")
    p.add_argument("--register-set", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--register-nice", default="idle", type=_nice,
                   help="priority of the register node: it shows the hand-over, the CPU is "
                        "the adapt node's. 'idle' (SCHED_IDLE: only CPU the rest leaves "
                        "idle), or a niceness 1-19 (0: as this process)")
    p.add_argument("--eval-set", action="append", default=[], metavar="KEY=VALUE",
                   help="registrator override for scoring")
    p.add_argument("--eval-checkpoints", type=int, default=6, help="points of the curve")
    p.add_argument("--max-pairs-per-bin", type=int, default=10)
    p.add_argument("--pair-stride", type=int, default=1,
                   help="one target frame every N (as evaluate): spreads the capped pairs "
                        "over the test bag instead of its first frames")
    p.add_argument("--icp-max-gap", type=int, default=10,
                   help="test bag without poses: pairs up to this many frames apart, scored "
                        "against chained ICP")
    p.add_argument("--ready-timeout", type=float, default=300.0, help="s for the adapt node")
    p.add_argument("--out", default="results")
    p.add_argument("--score-only", type=Path, default=None, metavar="RUN_DIR",
                   help="no adaptation: score the checkpoints of an earlier run's folder "
                        "(e.g. after its scoring was interrupted) and write its results there")
    p.set_defaults(func=run_adapt_experiment)
