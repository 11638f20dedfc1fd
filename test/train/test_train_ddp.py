"""`integer-ros train` under torchrun: two CPU processes (gloo on loopback) against one.

Each run is ``python -m torch.distributed.run --nproc_per_node=N DRIVER`` where the
driver (written below into tmp_path) runs ``integer_ros.cli.main.main(["train", ...])`` like
``-m integer_ros train`` would, after installing what the checks need: an audit hook
listing every file a rank opens for writing, a digest of each rank's models after every
step, and optionally BN frozen (running statistics, as in eval mode).  Before training
it also runs two teacher-student steps with the oracle teacher of test_train_smoke, so
FGC labels, PBSA's hard samples, ABCont and MDS carry real gradients.

- Same global batch, BN frozen: 2 processes x 1 pair = 1 process x 2 pairs (weights,
  teacher, statistics within float tolerance).  With live BN they differ by design: BN
  normalises over each rank's voxels (docs/DISTRIBUTED.md), so that case checks that
  every rank holds bit-identical students and teachers after every step instead.
- Only rank 0 writes; the checkpoints load with model_from_checkpoint.
- (slow) a 2-process run killed after a checkpoint resumes to the uninterrupted end.
"""

import json
import os
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from test_train_smoke import SMOKE, write_sequence  # noqa: I001

TEST_DIR = Path(__file__).resolve().parent
PRODUCTS = {"config.yaml", "log.csv", "curves.png", "last.pt", "teacher_sti.pt", "student.pt"}
TIMING = ("seconds", "fgc_time_pass1", "fgc_time_pass2")

DRIVER = r'''
import hashlib, json, os, sys
from dataclasses import replace
from pathlib import Path

spec = json.loads(Path(sys.argv[1]).read_text())
sys.path[:0] = [spec["test_dir"], str(Path(spec["test_dir"]).parent)]  # test helpers
RANK, OUT, AUDIT = int(os.environ["RANK"]), str(Path(spec["out"]).resolve()), Path(spec["audit"])
writes = []


def _audit(event, args):
    if event == "os.rename":  # also os.replace: atomic saves land under their final name
        path, writing = args[1], True
    elif event == "open":
        path, mode, flags = args[0], args[1], args[2]
        writing = (any(c in mode for c in "wax+") if mode
                   else bool(flags & (os.O_WRONLY | os.O_RDWR)))
    else:
        return
    if not isinstance(path, (str, bytes, os.PathLike)):
        return
    path = os.path.abspath(os.fsdecode(path))
    if writing and path.startswith(OUT):
        writes.append(os.path.relpath(path, OUT))


sys.addaudithook(_audit)

import numpy as np
import torch
import torch.distributed as dist
from torch.nn import functional as F

from integer_ros.model.sparse import conv as sparse
from integer_ros.cli.main import main
from integer_ros.train import distributed, sti, step as step_mod

if spec["freeze_bn"]:  # BN on its running statistics: the forward of a pair is batch-free
    def _frozen(self, x):
        return x.replace(F.batch_norm(x.feats, self.running_mean, self.running_var,
                                      self.weight, self.bias, False, 0.0, self.eps))
    sparse.SparseBatchNorm.forward = _frozen


def digest(*modules):
    h = hashlib.sha256()
    for m in modules:
        for k, v in m.state_dict().items():
            h.update(k.encode() + v.detach().cpu().contiguous().numpy().tobytes())
    return h.hexdigest()


digests = []
ts_step, sti_step = step_mod.TeacherStudentStep.step, sti.TeacherInitStep.step


def ts_wrapped(self, pairs, gap=0):
    if self.step_count == spec["kill_at"]:
        raise KeyboardInterrupt  # as if killed after the checkpoint of this step
    out = ts_step(self, pairs, gap)
    digests.append(["ts", self.step_count, digest(self.student, self.teacher)])
    return out


def sti_wrapped(self, scans):
    out = sti_step(self, scans)
    digests.append(["sti", self.step_count, digest(self.model)])
    return out


step_mod.TeacherStudentStep.step, sti.TeacherInitStep.step = ts_wrapped, sti_wrapped


def oracle_steps(cfg_extra):
    """Two teacher-student steps with the oracle teacher on the global batch's slice."""
    from test_train_smoke import Oracle, smoke_config, true_poses
    from integer_ros.train.data import PairSchedule, load_pairs, open_stores

    cfg = smoke_config(Path(spec["work"]), [Path(spec["source"])], cfg_extra)
    stores = distributed.local_first(lambda: open_stores(cfg.frames, cfg.data.min_range,
                                                         cfg.data.max_range))
    dev, truth = torch.device("cpu"), true_poses(12)
    oracle = Oracle(cfg.data.voxel_size, dim=cfg.model.out_channels)
    ts = step_mod.TeacherStudentStep(cfg, step_mod.build_model(cfg.model, 0, dev), oracle,
                                     dev, total_steps=2)
    pairs_cfg = replace(cfg.pairs, batch_size=distributed.global_batch(cfg.pairs.batch_size))
    schedule = PairSchedule([len(s) for s in stores], pairs_cfg, 2, cfg.seed)
    ema, step_mod.ema_update = step_mod.ema_update, lambda *a: None  # oracle != student arch
    stats = []
    for k in range(2):
        picks = distributed.shard(schedule.pairs(k))
        oracle.poses = [truth[f] for _, a, b in picks for f in (a, b)]
        stats.append(ts_step(ts, load_pairs(stores, picks)).as_dict())
        digests.append(["oracle", k, digest(ts.student)])
    step_mod.ema_update = ema
    if RANK == 0:
        torch.save(ts.student.state_dict(), AUDIT / "oracle_student.pt")
    return stats


dist.init_process_group("gloo")
try:
    stats = oracle_steps(spec["oracle_set"])
    rc = main(spec["argv"])  # the trainer joins the group already set up here
finally:
    dist.destroy_process_group()
(AUDIT / f"rank{RANK}.json").write_text(json.dumps(
    {"writes": writes, "digests": digests, "oracle_stats": stats, "rc": rc}))
sys.exit(rc)
'''


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def torchrun(tmp: Path, source: Path, nproc: int, batch: int, freeze_bn: bool,
             out: Path | None = None, resume: bool = False, kill_at: int = -1) -> dict:
    """One `train` run with ``nproc`` processes of ``batch`` pairs; what each rank saw."""
    tmp.mkdir(parents=True, exist_ok=True)
    out = out or tmp / "out"
    audit = tmp / ("audit-resume" if resume else "audit")
    audit.mkdir(exist_ok=True)
    common = [f"frames.cache_dir={tmp.parent / 'cache'}", f"pairs.batch_size={batch}",
              f"sti.batch_size={batch}"]
    argv = ["train", "--config", str(SMOKE), "--source", str(source), "--out", str(out),
            "--quiet", *(f for c in common for f in ("--set", c))]
    spec = {"test_dir": str(TEST_DIR), "out": str(out), "audit": str(audit),
            "work": str(tmp), "source": str(source), "freeze_bn": freeze_bn,
            "kill_at": kill_at, "argv": argv + (["--resume"] if resume else []),
            "oracle_set": [*common, "fgc.num_samples=400"]}
    (tmp / "spec.json").write_text(json.dumps(spec))
    (tmp / "driver.py").write_text(DRIVER)
    env = {**os.environ, "OMP_NUM_THREADS": "1", "GLOO_SOCKET_IFNAME": "lo"}
    cmd = [sys.executable, "-m", "torch.distributed.run", f"--nproc_per_node={nproc}",
           "--nnodes=1", "--master-addr=127.0.0.1", f"--master-port={_free_port()}",
           str(tmp / "driver.py"), str(tmp / "spec.json")]
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
    ranks = [json.loads((audit / f"rank{r}.json").read_text())
             for r in range(nproc) if (audit / f"rank{r}.json").is_file()]
    return {"rc": proc.returncode, "stdout": proc.stdout, "stderr": proc.stderr,
            "ranks": ranks, "out": out, "audit": audit}


def _ok(run: dict) -> dict:
    assert run["rc"] == 0, run["stderr"][-3000:]
    return run


@pytest.fixture(scope="module")
def sequence(tmp_path_factory) -> Path:
    return write_sequence(tmp_path_factory.mktemp("seq") / "00")


@pytest.fixture(scope="module")
def runs(sequence, tmp_path_factory):
    """BN frozen: 1 process x 2 pairs and 2 processes x 1 pair (the same global batch)."""
    tmp = tmp_path_factory.mktemp("frozen")
    return {n: _ok(torchrun(tmp / f"w{n}", sequence, n, 2 // n, freeze_bn=True)) for n in (1, 2)}


@pytest.fixture(scope="module")
def live(sequence, tmp_path_factory):
    """Live BN, 2 processes x 1 pair."""
    return _ok(torchrun(tmp_path_factory.mktemp("live") / "w2", sequence, 2, 1,
                        freeze_bn=False))


def _state(path: Path) -> dict:
    from integer_ros.model.checkpoint import load_checkpoint

    return load_checkpoint(path)


def _close(a: dict, b: dict, atol: float = 1e-5) -> bool:
    return a.keys() == b.keys() and all(
        torch.allclose(a[k].double(), b[k].double(), atol=atol, rtol=0) for k in a)


def _close_rows(a: list[dict], b: list[dict]) -> bool:
    """Statistics rows equal field by field (numbers within 1e-5, NaN = NaN), no timings."""
    if len(a) != len(b):
        return False
    for ra, rb in zip(a, b):
        for k in set(ra) - set(TIMING):
            x, y = ra[k], rb[k]
            try:
                fx, fy = float(x), float(y)
            except (TypeError, ValueError):
                if x != y:
                    return False
                continue
            if not (fx == fy or (fx != fx and fy != fy) or abs(fx - fy) <= 1e-5 * max(1, abs(fx))):
                return False
    return True


@pytest.mark.slow  # torchrun launches (~50 s for the module's runs)
def test_two_processes_equal_one_on_the_same_global_batch(runs):
    from integer_ros.train.logs import read_log

    one, two = runs[1], runs[2]
    # the oracle steps: real labels, PBSA hard samples, gradients through ABCont and MDS
    stats1, stats2 = one["ranks"][0]["oracle_stats"], two["ranks"][0]["oracle_stats"]
    assert all(s["num_labels"] > 0 and s["hard_samples"] > 0 and s["loss_pbsa"] == s["loss_pbsa"]
               for s in stats1)
    assert _close_rows(stats1, stats2) and _close_rows(stats2, two["ranks"][1]["oracle_stats"])
    s1 = torch.load(one["audit"] / "oracle_student.pt")
    s2 = torch.load(two["audit"] / "oracle_student.pt")
    assert _close(s1, s2)
    # the trainer: STI teacher, student, teacher of last.pt, and the log
    for name in ("teacher_sti.pt", "student.pt"):
        a, b = _state(one["out"] / name)["weights"], _state(two["out"] / name)["weights"]
        assert _close(a, b), name
    assert _close(_state(one["out"] / "last.pt")["extra"]["teacher"],
                  _state(two["out"] / "last.pt")["extra"]["teacher"])
    rows1, rows2 = read_log(one["out"] / "log.csv"), read_log(two["out"] / "log.csv")
    assert [r["stage"] for r in rows2] == ["sti"] * 2 + ["ts"] * 3
    assert _close_rows(rows1, rows2)


@pytest.mark.slow  # torchrun launches (~50 s for the module's runs)
def test_every_rank_holds_the_same_models(runs, live):
    for run in (runs[2], live):
        r0, r1 = run["ranks"]
        assert len(r0["digests"]) == 2 + 2 + 3 and r0["digests"] == r1["digests"]


@pytest.mark.slow  # torchrun launches (~50 s for the module's runs)
def test_only_rank_0_writes_and_checkpoints_load(runs, live, sequence):
    from integer_ros.model.checkpoint import model_from_checkpoint

    for run in (runs[2], live):
        r0, r1 = run["ranks"]
        assert r1["writes"] == []
        assert {Path(w).name for w in r0["writes"]} >= PRODUCTS
        assert {p.name for p in run["out"].iterdir()} == PRODUCTS
        assert run["stdout"].count("student:") == 1  # rank 0 reports
        for name in ("student.pt", "teacher_sti.pt", "last.pt"):
            model, meta = model_from_checkpoint(run["out"] / name)
            assert meta["extra"]["world_size"] == 2
    _registers(runs[2]["out"] / "student.pt", sequence)


def _registers(student: Path, sequence: Path) -> None:
    """The DDP student in the Registrator, on two scans of the sequence."""
    from integer_ros.config import RegistratorConfig, from_dict
    from integer_ros.registration.registrator import Registrator

    cfg = from_dict(RegistratorConfig, {"model": {"checkpoint": str(student)},
                                        "matching": {"num_samples": 500}})
    reg = Registrator(cfg)
    assert reg.method == "auto"  # the default method, with the trained weights
    scans = [np.fromfile(sequence / "velodyne" / f"{i:06d}.bin", np.float32).reshape(-1, 4)
             for i in (0, 1)]
    result = reg.register(scans[0][:, :3], scans[1][:, :3])
    assert result.T_target_source.shape == (4, 4) and result.num_correspondences > 0


@pytest.mark.slow
def test_killed_two_process_run_resumes_to_the_same_end(live, sequence, tmp_path):
    """Killed after the step-2 checkpoint of stage 2, resumed: the uninterrupted end."""
    from integer_ros.train.logs import read_log

    tmp = tmp_path / "w2"
    killed = torchrun(tmp, sequence, 2, 1, freeze_bn=False, kill_at=2)
    assert killed["rc"] != 0 and (tmp / "out" / "last.pt").is_file()
    assert not (tmp / "out" / "student.pt").exists()
    resumed = _ok(torchrun(tmp, sequence, 2, 1, freeze_bn=False, resume=True))
    a = _state(live["out"] / "student.pt")["weights"]
    b = _state(resumed["out"] / "student.pt")["weights"]
    assert all(torch.equal(a[k], b[k]) for k in a)
    def drop(rows):
        return [{k: v for k, v in r.items() if k not in TIMING} for r in rows]

    assert drop(read_log(resumed["out"] / "log.csv")) == drop(read_log(live["out"] / "log.csv"))
    assert resumed["ranks"][0]["digests"] == resumed["ranks"][1]["digests"]
