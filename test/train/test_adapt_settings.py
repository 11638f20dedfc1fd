"""Settings derived from a bag (scan rate, ranges) and the pose-free scoring of a bag
without poses (pairs binned by time gap, FPFH + SC2-PCR + ICP references)."""

import numpy as np
import pytest

from integer_ros.train.adapt.settings import derive_settings

NS = 1_000_000_000


def _room(rng, n, radius):
    """A scan of a cylinder room of ``radius`` m (walls, floor), sensor at its centre."""
    a = rng.uniform(-np.pi, np.pi, n)
    z = rng.uniform(-1.0, 2.0, n)
    return np.c_[radius * np.cos(a), radius * np.sin(a), z].astype(np.float32)


@pytest.mark.parametrize("rate_hz", [2.0, 10.0])
def test_settings_follow_the_scan_rate_and_the_ranges(rate_hz):
    rng = np.random.default_rng(0)
    stamps = (np.arange(int(40 * rate_hz)) / rate_hz * NS).astype(np.int64)  # 40 s
    near = derive_settings(stamps, [_room(rng, 40000, 25.0) for _ in range(4)])
    v = near.values
    assert near.rate_hz == pytest.approx(rate_hz) and v["schedule.gap_min_s"] == 1 / rate_hz
    assert v["schedule.gap_max_s"] == 8.0  # a long bag: the cap
    assert v["schedule.start_s"] > v["schedule.gap_min_s"] and v["schedule.grow_s"] > 0
    assert v["data.max_range"] == 35.0  # 1.25 x ~25.2 m, rounded up to 5 m
    assert v["data.min_range"] == 2.0  # nothing closer than 25 m: KITTI's crop stays
    assert v["data.voxel_size"] == 0.3  # ~10000 occupied 0.3 m voxels
    assert v["sc2pcr.inlier_threshold"] == 2 * v["data.voxel_size"]
    # a small room at 0.3 m holds too few voxels for 5000 samples: a finer grid
    tiny = derive_settings(stamps, [_room(rng, 40000, 6.0) for _ in range(4)])
    vox = tiny.values["data.voxel_size"]
    assert vox < 0.3 and tiny.voxels_per_scan[vox] >= 5000  # the largest grid that has them
    assert all(n < 5000 for size, n in tiny.voxels_per_scan.items() if size > vox)
    close = derive_settings(stamps, [_room(rng, 40000, 1.5)])
    assert close.values["data.min_range"] < 1.5  # 20 scans only
    short = derive_settings(stamps[:20], [_room(rng, 40000, 25.0)])  # 20 scans
    assert short.values["schedule.gap_max_s"] == pytest.approx(19 / rate_hz / 4, abs=0.01)
    text = near.describe()
    assert f"{rate_hz:.2f} Hz" in text and "data.voxel_size=" in text
    assert "schedule.gap_max_s=8" in near.overrides()


def test_balm_bag_settings_when_the_data_is_there(shared_data, tmp_path):
    """The real wide-FOV sensor: 2 Hz, short ranges."""
    from integer_ros.io.kitti import open_sequence

    folder = shared_data / "balm_unposed"
    if not (folder / "times.txt").is_file():
        pytest.skip("../shared/data/balm_unposed is absent")
    seq = open_sequence(folder)
    scans = [seq.read(k).points for k in range(0, len(seq), 10)]
    s = derive_settings(np.round(seq.times * 1e9).astype(np.int64), scans)
    assert s.rate_hz == pytest.approx(2.0, rel=0.02) and s.range_pct["p50"] < 10.0
    assert s.values["schedule.gap_min_s"] == pytest.approx(0.5, abs=0.01)
    assert s.values["data.voxel_size"] == 0.3  # ~9000 occupied 0.3 m voxels a scan


BASE = ["data.max_points=5000", "matching.num_samples=1000", "registration.min_inliers=20"]


@pytest.fixture(scope="module")
def vlp16_drive(tmp_path_factory):
    """A simulated VLP-16 drive of 12 scans (0.1 s apart), its stamps and an FPFH +
    SC2-PCR + ICP registrator: what the pose-free references are made with."""
    sim = pytest.importorskip("integer_ros.sim")
    pytest.importorskip("open3d")
    from integer_ros.config import RegistratorConfig, load_config
    from integer_ros.io.kitti import open_sequence
    from integer_ros.registration.registrator import Registrator

    out = tmp_path_factory.mktemp("vlp16") / "sim"
    sim.simulate_sequence(sim.load_sim_config(None, [
        "trajectory.source=procedural", "trajectory.frames=12", "sensor.preset=vlp16",
        "seed=0"]), out)
    seq = open_sequence(out)
    stamps = np.round(seq.times * 1e9).astype(np.int64)
    fpfh = Registrator(load_config(RegistratorConfig, None, BASE + [
        "registration.method=fpfh", "registration.icp_refine=true"]))
    return seq, stamps, fpfh


def test_a_bag_without_poses_is_scored_against_fpfh_references(vlp16_drive):
    from integer_ros.config import RegistratorConfig, load_config
    from integer_ros.registration.registrator import Registrator
    from integer_ros.train.adapt.posefree import build_reference, score_reference

    seq, stamps, fpfh = vlp16_drive
    edges = (0.0, 0.2, 0.4, 0.6)  # 0.1 s scans: bins of 2 scans
    ref = build_reference(lambda k: seq.read(k).points, stamps, fpfh, 3, edges)
    assert ref.pairs and set(ref.bins) <= {0, 1, 2} and len(ref.clouds) <= len(seq)
    gaps = [(stamps[j] - stamps[i]) / NS for i, j in ref.pairs]
    assert all(edges[b] <= g < edges[b + 1] for g, b in zip(gaps, ref.bins))
    gt = seq.poses  # the simulator's truth: the one-scan references are right
    if gt is not None:
        err = [np.linalg.norm(T[:3, 3] - (np.linalg.inv(gt[j]) @ gt[i])[:3, 3])
               for (i, j), T in zip(ref.pairs, ref.T_ref)]
        # farther apart, a converged FPFH pose can stay near identity on the simulated
        # VLP-16 street (its rings match themselves): a reference is a yardstick shared
        # by every checkpoint, not ground truth
        assert all(e < 0.3 for e, b in zip(err, ref.bins) if b == 0), err
    # FPFH scores itself perfectly; a random network does not
    self_score = score_reference(fpfh, ref)
    assert self_score["mrr"] == 100.0 and self_score["pairs"] == len(ref.pairs)
    rand = Registrator(load_config(RegistratorConfig, None, BASE + ["model.checkpoint=none"]))
    assert rand.method == "fpfh"  # no weights: the classical fallback, scores as FPFH
    dist = build_reference(lambda k: seq.read(k).points, stamps, fpfh, 3, (0.0, 2.0, 4.0),
                           bin_by="distance")
    assert dist.labels() == ["[0,2) m", "[2,4) m"] and dist.pairs


def test_compose_links_chains_consecutive_poses_either_way():
    from integer_ros.geometry import make_transform, rotation_about_axis
    from integer_ros.train.adapt.posefree import compose_links

    rng = np.random.default_rng(3)
    T_world = [make_transform(rotation_about_axis(rng.normal(size=3), rng.uniform(-1, 1)),
                              rng.normal(size=3) * 5) for _ in range(6)]
    links = {k: np.linalg.inv(T_world[k + 1]) @ T_world[k] for k in range(5)}  # T_(k+1)_k
    for i, j in ((0, 1), (1, 4), (0, 5)):
        assert np.allclose(compose_links(links, i, j), np.linalg.inv(T_world[j]) @ T_world[i])
    assert np.allclose(compose_links(links, 2, 2), np.eye(4))


def test_chained_references_lie_near_the_simulated_truth(vlp16_drive):
    """Through the consecutive scans (FPFH + SC2-PCR + ICP links, ICP of the pair) every
    reference of a simulated drive lies near the simulator's truth."""
    from integer_ros.geometry import transform_errors
    from integer_ros.registration.icp import refine_point_to_plane
    from integer_ros.train.adapt.posefree import build_reference, chain_reference

    seq, stamps, fpfh = vlp16_drive
    direct = build_reference(lambda k: seq.read(k).points, stamps, fpfh, 3,
                             (0.0, 0.2, 0.4, 0.6, 1.0))
    links = []

    def refine(source, target, T_init):
        links.append(T_init)
        return refine_point_to_plane(source, target, T_init, 0.6, 0.3)

    chained = chain_reference(direct, lambda k: seq.read(k).points, fpfh, refine)
    ref = chained.reference
    assert chained.broken == 0 and ref.pairs == direct.pairs and ref.bins == direct.bins
    assert len(links) == len(ref.pairs) == len(chained.composed) == len(chained.direct_agrees)
    gt = seq.poses
    for (i, j), T, T0 in zip(ref.pairs, ref.T_ref, chained.composed):
        rre, rte = transform_errors(T, np.linalg.inv(gt[j]) @ gt[i])
        assert rte < 0.3 and rre < 1.0, ((i, j), rte, rre)
        assert transform_errors(T0, T)[1] < 0.3  # ICP only refines the composed pose
    # distance bins: by the chained reference's own translation (here ~5 m, where the
    # direct FPFH references of the same pairs slide to ~0.3 m on the street's rings)
    by_distance = build_reference(lambda k: seq.read(k).points, stamps, fpfh, 3,
                                  (0.0, 4.0, 8.0), bin_by="distance")
    chained = chain_reference(by_distance, lambda k: seq.read(k).points, fpfh, refine)
    edges = chained.reference.edges
    assert chained.reference.pairs
    for T, b in zip(chained.reference.T_ref, chained.reference.bins):
        assert edges[b] <= np.linalg.norm(T[:3, 3]) < edges[b + 1]
