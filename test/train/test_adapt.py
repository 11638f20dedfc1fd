"""The adapt node's core without rclpy: buffer, schedule in seconds, guard, checkpoint
rotation, the schema, and the Adapter's start / resume / roll-back on a tiny network.
The probe guard on the shipped weights: test_adapt_probe.py."""

from pathlib import Path

import numpy as np
import pytest

from integer_ros.config import DataConfig
from integer_ros.errors import CheckpointError, ConfigError
from integer_ros.train.adapt import (
    AdaptNodeConfig,
    BufferedScan,
    CheckpointRotation,
    GapSchedule,
    GuardConfig,
    Health,
    ScanBuffer,
    judge,
    load_adapt_config,
    thin_scan,
)

ROOT = Path(__file__).resolve().parents[2]
NS = 1_000_000_000
TINY = ["model.channels=[8, 8, 16, 16]", "model.tr_channels=[16, 16, 16, 16]",
        "model.out_channels=16", "model.num_threads=1", "data.min_range=1.0",
        "data.max_range=40.0", "data.max_points=3000", "fgc.num_samples=128", "fgc.min_seeds=16",
        "fgc.num_labels=64", "fgc.max_iters=5", "loss.num_pos=64", "loss.num_hn=32",
        "pbsa.num_pos=32", "pbsa.max_hard=32", "abcont.num_pos=32", "abcont.num_neg=64",
        "adapt.min_scans=2", "pairs.pair_stride=1", "pairs.gap_max=3"]


def _pts(n: int, value: float = 0.0) -> np.ndarray:
    return np.full((n, 3), value, np.float32)


# --------------------------------------------------------------------------- buffer

def test_buffer_keeps_the_newest_within_both_caps():
    buf = ScanBuffer(max_scans=3, max_mb=1.0, max_interval_s=1.0)
    for k in range(5):
        buf.add(k * NS // 10, _pts(100, k))
    assert len(buf) == 3 and buf.evicted == 2 and buf.fill == 1.0
    big = 1 << 20  # bytes: one 0.4 MiB scan each (12 bytes a point)
    buf = ScanBuffer(max_scans=100, max_mb=1.0, max_interval_s=1.0)
    for k in range(4):
        buf.add(k * NS // 10, _pts(big // 30, k))
    assert len(buf) == 2 and buf.megabytes <= 1.0 and buf.evicted == 2
    huge = ScanBuffer(max_scans=10, max_mb=0.001, max_interval_s=1.0)
    huge.add(0, _pts(1000))
    huge.add(NS // 10, _pts(1000))
    assert len(huge) == 1 and huge.max_gap() == 0  # the newest always stays


def test_buffer_segments_on_stamp_jumps_and_pairs_never_span_them():
    buf = ScanBuffer(max_scans=50, max_mb=10.0, max_interval_s=0.5)
    stamps = [0, 1, 2, 3, 0, 1, 2, 9, 10]  # tenths of s: a loop restart, then a 0.7 s hole
    for k, t in enumerate(stamps):
        buf.add(t * NS // 10, _pts(10, k))
    assert buf.segments() == [4, 3, 2] and buf.max_gap() == 3
    assert buf.span_s() == pytest.approx(0.3)
    rng = np.random.default_rng(0)
    for gap in (1, 2):
        for p in buf.pick(gap / 10, 20, rng):
            assert p.source.segment == p.target.segment and p.frames == gap
            assert p.target.stamp_ns - p.source.stamp_ns == gap * NS // 10
    only = buf.pick(0.3, 5, rng)
    assert {(p.source.points[0, 0], p.target.points[0, 0]) for p in only} == {(0.0, 3.0)}
    longest = buf.pick(0.9, 5, rng)  # no segment spans 0.9 s: the longest gap there is
    assert all(p.seconds == pytest.approx(0.3) for p in longest)
    assert ScanBuffer(5, 1.0, 1.0).pick(0.1, 1, rng) == []
    # the motion gate's probe: a later scan of the same segment only
    src = only[0].source
    assert buf.after(src, 2).points[0, 0] == 2.0 and buf.after(src, 3).points[0, 0] == 3.0
    assert buf.after(src, 4) is None  # the next segment
    assert buf.after(BufferedScan(0, _pts(1), 0), 1) is None  # not in the buffer


def test_thin_scan_crops_and_voxelises_like_the_frame_store():
    rng = np.random.default_rng(0)
    near = rng.uniform(-0.5, 0.5, (100, 3))
    far = rng.uniform(10, 10.1, (500, 3))  # one 0.15 m cell holds them all ... nearly
    pts = np.concatenate([near, far, [[np.nan, 0, 0]]]).astype(np.float32)
    out = thin_scan(pts, DataConfig(min_range=2.0, max_range=50.0), 0.15)
    assert out.dtype == np.float32 and 1 <= len(out) <= 8
    assert np.linalg.norm(out, axis=1).min() > 2.0
    assert len(thin_scan(pts, DataConfig(min_range=2.0), 0.0)) == 500


def test_a_scan_is_thinned_once_when_a_pair_first_uses_it_as_thin_scan_would():
    rng = np.random.default_rng(1)
    raw = rng.uniform(-30, 30, (4000, 3)).astype(np.float32)
    data = DataConfig(min_range=2.0, max_range=40.0)
    buf = ScanBuffer(max_scans=2, max_mb=10.0, max_interval_s=1.0)
    buf.add(0, raw, thinned=False)
    buf.add(NS // 10, raw.copy(), thinned=False)
    pick = buf.pick(0.1, 1, rng)[0]
    source, target = pick.source, pick.target
    assert not source.thinned and buf.megabytes == 2 * raw.nbytes / 2**20
    calls = []

    def thin(p):
        calls.append(len(p))
        return thin_scan(p, data, 2.0)

    out = buf.thin(source, thin)
    assert np.array_equal(out, thin_scan(raw, data, 2.0)) and len(out) < len(raw)
    assert buf.thin(source, thin) is out and calls == [len(raw)]  # once
    assert buf.megabytes == (raw.nbytes + out.nbytes) / 2**20  # the byte count follows
    buf.add(2 * NS // 10, raw.copy(), thinned=False)  # evicts the source
    before = buf.megabytes
    buf.thin(target, thin)  # still buffered: counted
    assert buf.megabytes == before - (raw.nbytes - out.nbytes) / 2**20
    evicted = BufferedScan(0, raw, 0, thinned=False)
    before = buf.megabytes
    buf.thin(evicted, thin)  # no longer in the buffer: its bytes are not counted
    assert buf.megabytes == before and evicted.thinned


@pytest.mark.parametrize("rate_hz", [2.0, 10.0])
def test_pair_gaps_follow_the_stamps_in_seconds_at_any_scan_rate(rate_hz):
    """The same schedule gives the same seconds between paired scans at 2 Hz and 10 Hz;
    only the frame count differs (a frame schedule gave 15 s pairs on a 2 Hz sensor)."""
    period_ns = int(NS / rate_hz)
    buf = ScanBuffer(max_scans=1000, max_mb=100.0, max_interval_s=1.0)
    jitter = np.random.default_rng(3).integers(0, period_ns // 20, 400)  # stamp jitter
    for k in range(int(20 * rate_hz) + 1):  # 20 s of scans
        buf.add(k * period_ns + int(jitter[k]), _pts(10, k))
    rng = np.random.default_rng(0)
    half = 0.5 / rate_hz + 0.05  # nearest scan: within half a period (+ jitter)
    for gap_s in (0.5, 1.0, 3.0, 7.5):
        picks = buf.pick(gap_s, 30, rng)
        assert len(picks) == 30 and all(abs(p.seconds - gap_s) <= half for p in picks)
        assert {p.frames for p in picks} <= {round(gap_s * rate_hz) + d for d in (-1, 0, 1)}
    cfg = load_adapt_config(None, ["schedule.gap_min_s=0.5", "schedule.start_s=4.0"]).schedule
    sched = GapSchedule(cfg)
    drawn = [sched.draw(np.random.default_rng(k)) for k in range(200)]
    assert min(drawn) >= 0.5 and max(drawn) <= 3.0  # start_s is capped by gap_max_s
    seconds = [p.seconds for k in range(50) for p in buf.pick(sched.draw(rng), 1, rng)]
    assert max(seconds) <= 3.0 + half and min(seconds) >= 0.5 - half


def test_schedule_grows_only_while_pseudo_labels_are_healthy_and_shrinks_when_not():
    cfg = load_adapt_config(None, [
        "schedule.gap_min_s=0.5", "schedule.gap_max_s=8.0", "schedule.start_s=1.0",
        "schedule.grow_s=1.0", "schedule.shrink=0.5", "schedule.healthy_labelled=0.8",
        "schedule.healthy_inliers=100"]).schedule
    sched = GapSchedule(cfg)
    assert sched.top_s == 1.0
    good, few_labels, few_inliers = Health(0.9, 150.0), Health(0.5, 150.0), Health(0.9, 60.0)
    tops = []
    for h in [good] * 3 + [few_labels, few_inliers, Health(float("nan"), 150.0)] + [good] * 9:
        sched.update(h)
        tops.append(sched.top_s)
    assert tops[:3] == [2.0, 3.0, 4.0]  # healthy: +1 s each
    assert tops[3:6] == [2.25, 1.375, 0.9375]  # degraded: halfway back to gap_min_s
    assert tops[-1] == 8.0 and max(tops) == 8.0  # capped at gap_max_s
    assert [ok for _, ok in sched.history][:6] == [True] * 3 + [False] * 3
    assert GapSchedule(cfg, top_s=100.0).top_s == 8.0  # a resumed value is clamped


# --------------------------------------------------------------------------- guard

class S:  # the StepStats fields the guard reads
    def __init__(self, inliers=100.0, labelled=1.0, loss=1.0, gap=1):
        self.teacher_inliers, self.labelled, self.loss = inliers, labelled, loss
        self.pair_gap, self.gap = float(gap), gap


def test_guard_accepts_healthy_and_refuses_collapsed_intervals():
    g = GuardConfig(min_teacher_inliers=30, min_labelled=0.5, min_inliers_vs_first=0.5)
    ok = judge([S(), S(80)], True, g, None)
    assert ok.accepted and ok.reason == "" and ok.teacher_inliers == 90 and ok.steps == 2
    cases = {
        "non-finite losses": ([S(), S(loss=float("nan"))], True, None),
        "non-finite weights": ([S()], False, None),
        "guard.min_teacher_inliers": ([S(10), S(20)], True, None),
        "guard.min_labelled": ([S(labelled=0.0), S(labelled=0.5)], True, None),
        "at the same frame gaps": ([S(90)], True, {1: 200.0}),
    }
    for needle, (stats, finite, ref) in cases.items():
        v = judge(stats, finite, g, ref)
        assert not v.accepted and needle in v.reason, (needle, v)
    assert not judge([S(float("nan"))], True, g, None).accepted
    assert judge([S(0, 0)], True, GuardConfig(0, 0, 0), None).accepted  # all floors off


def test_guard_compares_teacher_inliers_at_like_frame_gaps():
    from integer_ros.train.adapt import gap_bucket, inliers_by_gap

    g = GuardConfig(min_teacher_inliers=30, min_labelled=0.5, min_inliers_vs_first=0.5)
    assert [gap_bucket(S(gap=k)) for k in (1, 2, 3, 4, 7, 8, 30)] == [1, 2, 2, 3, 3, 4, 5]
    first = [S(360, gap=1), S(340, gap=1), S(300, gap=2)]
    ref = inliers_by_gap(first)
    assert ref == {1: 350.0, 2: 300.0}
    # the ramp reached far gaps: fewer inliers there, near gaps healthy -> accepted
    ramp = [S(340, gap=1), S(90, gap=20), S(80, gap=25), S(120, gap=12)]
    assert judge(ramp, True, g, ref).accepted
    # the same near gaps collapsed -> refused, whatever the far gaps do
    collapsed = [S(100, gap=1), S(80, gap=2), S(90, gap=20)]
    v = judge(collapsed, True, g, ref)
    assert not v.accepted and "at the same frame gaps" in v.reason
    assert judge(collapsed, True, g, {}).accepted  # no reference yet: no comparison


# --------------------------------------------------------------------------- rotation

def test_rotation_orders_by_step_prunes_to_k_and_cleans_interrupted_saves(tmp_path):
    rot = CheckpointRotation(tmp_path / "out", keep=2)
    assert rot.checkpoints() == [] and rot.clean_temp() == []
    rot.folder.mkdir()
    for step in (9, 10, 100, 2):
        rot.path(step).write_bytes(b"x")
    (rot.folder / "notes.pt").write_bytes(b"x")
    (rot.folder / "adapt-latest.pt").write_bytes(b"x")
    stale = rot.folder / ".adapt-00000003.pt.abc123.tmp"
    stale.write_bytes(b"half")
    assert [CheckpointRotation.step_of(p) for p in rot.checkpoints()] == [100, 10, 9, 2]
    assert [p.name for p in rot.prune()] == ["adapt-00000009.pt", "adapt-00000002.pt"]
    assert [p.name for p in rot.checkpoints()] == ["adapt-00000100.pt", "adapt-00000010.pt"]
    assert (rot.folder / "notes.pt").exists()  # not ours: never deleted
    assert rot.clean_temp() == [stale] and not stale.exists()


# --------------------------------------------------------------------------- schema

def test_shipped_yaml_is_the_defaults_and_bad_values_are_one_line_errors():
    assert load_adapt_config(ROOT / "config" / "adapt.yaml") == AdaptNodeConfig()
    with pytest.raises(ConfigError, match="adapt.checkpoint_every and adapt.keep_last"):
        load_adapt_config(None, ["adapt.keep_last=0"])
    with pytest.raises(ConfigError, match="unknown config key.*sti"):
        load_adapt_config(None, ["sti.steps=3"])  # stage 1 is not part of the node
    with pytest.raises(ConfigError, match="node.qos 'fast'"):
        load_adapt_config(None, ["node.qos=fast"])
    with pytest.raises(ConfigError, match="0 < gap_min_s <= gap_max_s"):
        load_adapt_config(None, ["schedule.gap_min_s=5", "schedule.gap_max_s=3"])
    with pytest.raises(ConfigError, match="probe: need pairs >= 0"):
        load_adapt_config(None, ["probe.pairs=-1"])
    tc = load_adapt_config(None, ["adapt.store_voxel_size=0.2", "fgc.num_samples=99"]
                           ).train_config()
    assert tc.frames.store_voxel_size == 0.2 and tc.fgc.num_samples == 99
    assert not tc.sti.enabled


# --------------------------------------------------------------------------- adapter

@pytest.fixture
def one_thread():
    """model.num_threads=1 as the node applies it: two threads on a shared 2-core CPU make
    a tiny step ~10x slower."""
    import torch

    saved = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(saved)


@pytest.fixture
def scans(kitti_sequence, one_thread):
    seq = kitti_sequence(n_frames=6, n_points=3000)
    return [(int(t * NS), s[:, :3]) for t, s in zip(seq.times, seq.scans)]


def _adapter(tmp_path, extra=()):
    import torch

    from integer_ros.train.adapt import Adapter

    cfg = load_adapt_config(None, TINY + [f"adapt.out_dir={tmp_path / 'out'}",
                                          f"model.checkpoint={tmp_path / 'start.pt'}", *extra])
    return Adapter(cfg, torch.device("cpu"))


def _start_weights(tmp_path):
    import torch

    from integer_ros.model.checkpoint import save_checkpoint
    from integer_ros.train.step import build_model

    cfg = load_adapt_config(None, TINY)
    save_checkpoint(tmp_path / "start.pt", build_model(cfg.model, 0, torch.device("cpu")),
                    cfg.model)


def test_adapter_trains_checkpoints_rolls_back_and_resumes(tmp_path, scans):
    import torch

    from integer_ros.model.checkpoint import load_checkpoint

    _start_weights(tmp_path)
    # probe.pairs=0: every accepted interval is published (the probe: test_adapt_probe.py)
    off = ["guard.min_teacher_inliers=0", "guard.min_labelled=0", "adapt.checkpoint_every=2",
           "adapt.keep_last=2", "probe.pairs=0"]
    a = _adapter(tmp_path, off)
    assert a.step == 0 and a.resumed_from is None and a.accepted.name == "adapt-00000000.pt"
    assert not a.ready()
    for stamp, pts in scans:
        assert a.add_scan(stamp, pts) > 0
    assert a.ready() and a.buffer.segments() == [6]
    a.train_step()
    assert not a.interval_due()
    a.train_step()
    assert a.interval_due()
    out = a.close_interval()
    assert out.verdict.accepted and out.path.name == "adapt-00000002.pt" and a.step == 2
    assert load_checkpoint(out.path)["extra"]["role"] == "adapt"
    assert a.close_interval() is None  # nothing new

    # a refused update: the weights go back to the last accepted checkpoint, steps go on
    a.cfg.guard.min_teacher_inliers = 1e9
    a.train_step()
    with torch.no_grad():
        next(a.ts.student.parameters()).add_(1.0)  # what a bad step would do
    out = a.close_interval()
    assert not out.verdict.accepted and out.path is None and a.rejections == 1 and a.step == 3
    saved = load_checkpoint(a.accepted)["weights"]
    assert all(torch.equal(saved[k], v) for k, v in a.ts.student.state_dict().items())
    a.cfg.guard.min_teacher_inliers = 0
    a.train_step()
    assert a.close_interval().path.name == "adapt-00000004.pt"
    assert [p.name for p in a.rotation.checkpoints()] == ["adapt-00000004.pt",
                                                         "adapt-00000002.pt"]

    # a restart resumes from the newest readable checkpoint, skipping a corrupt one
    b = _adapter(tmp_path, off)
    assert b.step == 4 and b.resumed_from.name == "adapt-00000004.pt" and b.rejections == 1
    newest = b.rotation.checkpoints()[0]
    newest.write_bytes(newest.read_bytes()[:2000])
    c = _adapter(tmp_path, off)
    assert c.step == 2 and c.resumed_from.name == "adapt-00000002.pt" and len(c.skipped) == 1
    with pytest.raises(ConfigError, match="adapt.resume"):
        _adapter(tmp_path, off + ["adapt.resume=false"])


def test_adapter_refuses_missing_start_weights(tmp_path, one_thread):
    from integer_ros.model.checkpoint import default_checkpoint_path

    with pytest.raises(CheckpointError, match="does not exist"):
        _adapter(tmp_path)  # start.pt was never written
    if not default_checkpoint_path().is_file():
        with pytest.raises(CheckpointError, match="no bundled weights"):
            _adapter(tmp_path, ["model.checkpoint=default"])
    a = _adapter(tmp_path, ["model.checkpoint=none"])  # a seeded random start
    assert a.start_weights == "none" and a.accepted.is_file()


def test_the_probe_waits_for_its_span_or_for_a_stream_that_stopped_short(tmp_path, scans):
    """Training starts once a segment spans the probe's widest gap; a stream that stops
    short of it (a short bag) starts after the span's wall time plus a grace period."""
    import time

    from integer_ros.train.adapt.adapter import PROBE_GRACE_S

    _start_weights(tmp_path)
    a = _adapter(tmp_path, ["probe.pairs=2", "schedule.gap_max_s=2.0"])
    for stamp, pts in scans:  # 6 scans, 0.5 s
        a.add_scan(stamp, pts)
    assert a.probe_span_s() == 2.0 and a.buffer.span_s() < 2.0 and not a.ready()
    a._first_scan_t = time.monotonic() - 2.0 - PROBE_GRACE_S  # as if the stream stopped then
    assert a.ready()
    b = _adapter(tmp_path, ["probe.pairs=2", "probe.min_span_s=0.4",
                            f"adapt.out_dir={tmp_path / 'b'}"])
    for stamp, pts in scans:
        b.add_scan(stamp, pts)
    assert b.ready()  # 0.5 s buffered >= probe.min_span_s


def test_with_data_level_the_adapter_trains_on_levelled_scans(tmp_path, one_thread):
    """data.level: a tilted scan reaches the training pairs levelled, as the register
    node will describe it (its ground normal back on +z); off, as the sensor gave it."""
    import math

    from synthetic_street import street_scene

    from integer_ros.geometry import rotation_about_axis
    from integer_ros.registration.level import up_direction
    from integer_ros.registration.preprocess import voxelize

    pts = (street_scene(np.random.default_rng(0)) - [20.0, 0.0, 0.0]).astype(np.float32)
    tilt = rotation_about_axis([1.0, 0.0, 0.0], math.radians(12.0))
    tilted = pts @ tilt.T.astype(np.float32)

    def up_of(adapter):
        assert adapter.add_scan(0, tilted) > 0
        thinned = adapter._points(adapter.buffer._scans[0])
        kp = thinned[voxelize(thinned, 0.5)[1]]
        return up_direction(kp, 1.5)

    for level, deg in ((True, 0.0), (False, 12.0)):
        run = tmp_path / str(level)
        run.mkdir()
        _start_weights(run)
        up = up_of(_adapter(run, [f"data.level={str(level).lower()}"]))
        assert abs(math.degrees(math.acos(min(1.0, float(up[2])))) - deg) < 1.0
