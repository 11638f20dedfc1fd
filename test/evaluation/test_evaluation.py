"""The EYOC/paper protocol: pairs by distance bins, success criteria, summary table."""

import numpy as np
import pytest

from integer_ros.evaluation.metrics import (
    format_table,
    make_pairs,
    parse_edges,
    score_pair,
    summarize,
    write_outcomes_csv,
)
from integer_ros.geometry import invert, make_transform, yaw_rotation


def straight_line(n=120, step=1.0):
    T = np.stack([make_transform(yaw_rotation(0.01 * i), [step * i, 0.0, 0.0]) for i in range(n)])
    return T


def test_pairs_fall_in_their_bins_and_reference_maps_source_into_target():
    T = straight_line()
    pairs = make_pairs(T, (5, 10, 20, 30, 40, 50))
    assert {p.bin for p in pairs} == {0, 1, 2, 3, 4}
    for p in pairs:
        lo, hi = (5, 10, 20, 30, 40, 50)[p.bin], (5, 10, 20, 30, 40, 50)[p.bin + 1]
        assert lo <= p.distance < hi and p.source > p.target
        # a point at the source origin lands where the source sensor is in the target frame
        expected = (invert(T[p.target]) @ T[p.source])[:3, 3]
        assert np.allclose(p.T_gt[:3, 3], expected)
    # the first source for bin [5,10) from frame 0 is frame 5 (5 m away)
    assert pairs[0].target == 0 and pairs[0].source == 5


def test_stride_and_cap_reduce_pairs():
    T = straight_line()
    all_pairs = make_pairs(T)
    assert len(make_pairs(T, stride=10)) < len(all_pairs)
    capped = make_pairs(T, max_per_bin=3)
    assert max(sum(p.bin == b for p in capped) for b in range(5)) == 3


def test_success_thresholds_are_2m_and_5deg():
    T = straight_line()
    p = make_pairs(T)[0]
    off_t = p.T_gt.copy()
    off_t[0, 3] += 1.9
    assert score_pair(p, off_t, True, 100, 1.0).success
    off_t[0, 3] += 0.2
    assert not score_pair(p, off_t, True, 100, 1.0).success
    rot = p.T_gt @ make_transform(yaw_rotation(np.radians(5.1)), [0, 0, 0])
    assert not score_pair(p, rot, True, 100, 1.0).success


def test_summary_mrr_is_mean_of_bin_recalls():
    T = straight_line()
    pairs = make_pairs(T)
    outs = [score_pair(p, p.T_gt if p.bin < 3 else np.eye(4), True, 10, 5.0) for p in pairs]
    s = summarize(outs)
    rr = [b["rr"] for b in s["bins"]]
    assert rr[:3] == [100.0, 100.0, 100.0] and rr[3] == 0.0 and rr[4] == 0.0
    assert s["mrr"] == pytest.approx(60.0)
    assert s["rte_m"] == pytest.approx(0.0, abs=1e-9)
    table = format_table([("perfect-near", s)])
    assert "[40,50)" in table and "60.0" in table


def test_the_pairs_file_says_which_path_auto_kept(tmp_path):
    """pairs*.csv carries auto's path and the two overlaps of its choice, per pair."""
    import csv

    from integer_ros.registration.registrator import RegistrationResult

    p = make_pairs(straight_line())[0]
    chose = RegistrationResult(p.T_gt, True, 80, 0.5, 160, "auto", path="fpfh",
                               choice_overlap=0.41, fallback_overlap=0.32)
    confident = RegistrationResult(p.T_gt, True, 900, 0.9, 1000, "auto", path="learned")
    outs = [score_pair(p, r.T_target_source, r.converged, r.num_inliers, 1.0, result=r)
            for r in (chose, confident)]
    write_outcomes_csv(tmp_path / "pairs.csv", outs)
    rows = list(csv.DictReader(open(tmp_path / "pairs.csv")))
    assert [r["path"] for r in rows] == ["fpfh", "learned"]
    assert float(rows[0]["choice_overlap"]) == pytest.approx(0.41)
    assert float(rows[0]["fallback_overlap"]) == pytest.approx(0.32)
    assert np.isnan(float(rows[1]["choice_overlap"]))  # FPFH did not run


def test_parse_edges_validates():
    assert parse_edges("5,10") == (5.0, 10.0)
    with pytest.raises(ValueError):
        parse_edges("10,5")
