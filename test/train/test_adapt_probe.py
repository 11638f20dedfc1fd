"""The probe guard on the shipped weights and simulated VLP-16 scans: a fixed probe set
with FPFH references, published checkpoints only ever better than the best, roll-back to
the best, resume of the probe and the best score, and a sensor whose scans turn to noise."""

from pathlib import Path

import numpy as np
import pytest

from integer_ros.train.adapt import (
    HISTORY_CSV,
    PROBE_FILE,
    load_adapt_config,
    load_probe,
    score_model,
)

pytest.importorskip("open3d")
sim = pytest.importorskip("integer_ros.sim")

# sizes that keep a step of the shipped network near a second on one core; probe gaps
# 0.1-0.5 s (1-5 m on the simulated 10 m/s drive)
SMALL = ["model.num_threads=1", "data.max_points=5000", "matching.num_samples=1000",
         "fgc.num_samples=500", "fgc.num_labels=256", "fgc.min_seeds=16", "loss.num_pos=256",
         "adapt.min_scans=3", "adapt.checkpoint_every=1", "probe.pairs=3",
         "probe.min_reference_inliers=20", "schedule.gap_max_s=0.5", "schedule.start_s=0.3"]
OPEN = ["guard.min_teacher_inliers=0", "guard.min_labelled=0", "guard.min_inliers_vs_first=0"]


@pytest.fixture(scope="module")
def sim_scans(tmp_path_factory):
    """12 VLP-16 scans of the simulator's town, 0.1 s apart: (stamp_ns, points)."""
    from integer_ros.io.kitti import open_sequence

    out = tmp_path_factory.mktemp("probe") / "sim"
    cfg = sim.load_sim_config(None, ["trajectory.source=procedural", "trajectory.frames=12",
                                     "sensor.preset=vlp16", "seed=0"])
    sim.simulate_sequence(cfg, out)
    seq = open_sequence(out)
    return [(c.stamp_ns, c.points) for c in (seq.read(i) for i in range(len(seq)))]


@pytest.fixture
def torch_one_thread():
    import torch

    saved = torch.get_num_threads()
    torch.set_num_threads(1)
    yield torch
    torch.set_num_threads(saved)


def _shipped(torch, with_cfg: bool = False):
    from integer_ros.model.checkpoint import default_checkpoint_path, model_from_checkpoint

    if not default_checkpoint_path().is_file():
        pytest.skip("no bundled weights")
    model, meta = model_from_checkpoint(default_checkpoint_path())
    return (model, meta["model_cfg"]) if with_cfg else model


def _damage(torch, model, scale: float = 0.5, seed: int = 0):
    """What a drifting interval does to the weights: noise on every conv kernel."""
    gen = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in model.parameters():
            if p.dim() >= 2:
                p.add_(scale * p.std() * torch.randn(p.shape, generator=gen))
    return model


def _adapter(tmp_path, start: str, extra=()):
    import torch

    from integer_ros.train.adapt import Adapter

    cfg = load_adapt_config(None, SMALL + [f"adapt.out_dir={tmp_path / 'out'}",
                                           f"model.checkpoint={start}", *extra])
    return Adapter(cfg, torch.device("cpu"))


def _same_weights(model, path: Path) -> bool:
    from integer_ros.model.checkpoint import load_checkpoint

    saved = load_checkpoint(path)["weights"]
    return all(np.array_equal(saved[k].numpy(), v.numpy())
               for k, v in model.state_dict().items())


def test_probe_publishes_only_a_better_checkpoint_and_rolls_back_to_the_best(
        tmp_path, sim_scans, torch_one_thread):
    torch = torch_one_thread
    from integer_ros.model.checkpoint import model_from_checkpoint, save_checkpoint

    shipped = _shipped(torch)
    damaged, model_cfg = _shipped(torch, with_cfg=True)
    start = save_checkpoint(tmp_path / "damaged.pt", _damage(torch, damaged), model_cfg)
    a = _adapter(tmp_path, str(start), OPEN)
    for stamp, pts in sim_scans:
        a.add_scan(stamp, pts)
    assert a.ready() and a.probe is None
    a.train_step()  # fixes the probe set and scores the start weights on it
    assert a.probe and len(a.probe) >= 2 and (a.rotation.folder / PROBE_FILE).is_file()
    gaps = [p.gap_s for p in a.probe]
    assert gaps == sorted(gaps) and gaps[-1] - gaps[0] >= 0.2  # spread in time gap
    start_score = a.best_score
    assert a.history.rows[0]["decision"] == "start"

    # an interval whose weights are better (the shipped ones): published, a new best
    a.ts.student.load_state_dict(shipped.state_dict())
    out = a.close_interval()
    assert out.decision == "published" and out.path.is_file() and a.accepted == out.path
    assert out.score.score >= start_score + a.cfg.probe.margin and a.best_score == out.score.score
    again = score_model(a.probe, model_from_checkpoint(out.path)[0], a.cfg, a.device)
    assert again.score == pytest.approx(out.score.score)  # the published file scores so

    # an interval that drifted: rolled back to the best, nothing published
    a.train_step()
    _damage(torch, a.ts.student, seed=1)
    out = a.close_interval()
    assert out.decision == "rolled back" and out.path is None and a.rollbacks == 1
    assert out.score.score < a.best_score and _same_weights(a.ts.student, a.accepted)
    assert [p.name for p in a.rotation.checkpoints()] == [a.accepted.name, "adapt-00000000.pt"]
    rows = a.history.rows
    assert [r["decision"] for r in rows] == ["start", "published", "rolled back"]
    assert [r["best_score"] for r in rows] == [start_score, a.best_score, a.best_score]
    csv = (a.rotation.folder / HISTORY_CSV).read_text().splitlines()
    assert len(csv) == 4 and csv[0].startswith("step,time_s,decision")

    # a restart resumes from the best with the same probe set and best score
    b = _adapter(tmp_path, str(start), OPEN)
    assert b.resumed_from == a.accepted and b.best_score == a.best_score
    assert len(b.probe) == len(a.probe) and all(
        np.array_equal(p.T_ref, q.T_ref) for p, q in zip(b.probe, load_probe(
            a.rotation.folder / PROBE_FILE)))
    assert len(b.history.rows) == 3


def test_a_sensor_turned_to_noise_publishes_nothing_worse_and_rolls_back(
        tmp_path, sim_scans, torch_one_thread):
    """Scans turn to noise after 12: the teacher's labels degrade, the guard refuses, the
    schedule shrinks, training goes back to the best; every published score is a new best."""
    torch = torch_one_thread
    from integer_ros.model.checkpoint import model_from_checkpoint

    _shipped(torch)
    a = _adapter(tmp_path, "default", ["adapt.buffer_max_scans=6",
                                       "schedule.healthy_inliers=50"])
    for stamp, pts in sim_scans:
        a.add_scan(stamp, pts)
    for _ in range(2):  # healthy scans
        a.train_step()
        a.close_interval()
    top_clean = a.schedule.top_s
    rng = np.random.default_rng(0)
    t0 = sim_scans[-1][0]
    for k in range(1, 7):  # the sensor now sends noise: evicts every clean scan
        noise = rng.uniform(-20, 20, (5000, 3)).astype(np.float32)
        a.add_scan(t0 + k * 100_000_000, noise)
    noisy = []
    for _ in range(3):
        a.train_step()
        noisy.append(a.close_interval())
        assert _same_weights(a.ts.student, a.accepted) or noisy[-1].decision == "kept training"
    assert all(o.decision in ("refused", "rolled back") for o in noisy), [
        (o.decision, a.history.rows[-1]["reason"]) for o in noisy]
    assert a.schedule.top_s < top_clean  # degraded labels: the curriculum shrinks
    best = a.history.rows[0]["best_score"]
    for r in a.history.rows[1:]:  # nothing published that did not beat the best so far
        if r["decision"] == "published":
            assert r["probe_score"] >= best + a.cfg.probe.margin
            best = r["probe_score"]
        assert r["best_score"] == best
    final = score_model(a.probe, model_from_checkpoint(a.accepted)[0], a.cfg, a.device)
    assert final.score == pytest.approx(a.best_score) and a.best_score >= a.history.rows[0][
        "best_score"]
