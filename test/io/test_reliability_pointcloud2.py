"""Decoder fuzzing: every message decodes to a valid Cloud or raises CloudFormatError."""

import time
from collections import Counter

import numpy as np
import pytest

from integer_ros.errors import CloudFormatError
from integer_ros.io.cloud import Cloud
from integer_ros.io.pc2_fuzz import GENERATORS, corpus, layout
from integer_ros.io.pointcloud2 import cloud_from_msg
from integer_ros.registration.preprocess import prepare_points

N_CASES = 4200  # 200 per input class
SLOW_MESSAGE_S = 2.0  # the largest corpus message is ~3000 points: far below this


def _check_cloud(cloud, msg):
    assert isinstance(cloud, Cloud)
    n = len(cloud.points)
    assert cloud.points.dtype == np.float32 and cloud.points.shape == (n, 3)
    assert np.isfinite(cloud.points).all()
    assert n <= max(int(msg.height) * int(msg.width), 0)
    for attr in (cloud.intensity, cloud.ring, cloud.time):
        assert attr is None or len(attr) == n


def test_fuzz_corpus_decodes_or_raises_cloud_format_error():
    outcomes = Counter()
    worst = 0.0
    for case in corpus(N_CASES, seed=8):
        t0 = time.perf_counter()
        with np.errstate(all="ignore"):
            try:
                cloud = cloud_from_msg(case.msg)
            except CloudFormatError as err:
                assert str(err), case.kind  # a message a user can act on
                outcome = "error"
            else:
                _check_cloud(cloud, case.msg)
                outcome = "ok"
        worst = max(worst, time.perf_counter() - t0)
        outcomes[(case.kind, outcome)] += 1
        if case.expect != "either":
            assert outcome == case.expect, (case.kind, outcome)
        if outcome == "ok" and case.points is not None:
            np.testing.assert_array_equal(cloud.points, case.points, err_msg=case.kind)
    assert worst < SLOW_MESSAGE_S
    kinds = {k for k, _ in outcomes}
    assert len(kinds) >= len(GENERATORS) - 3  # several generators share a class name
    assert sum(outcomes.values()) == N_CASES


@pytest.mark.parametrize("kind", sorted(GENERATORS))
def test_each_class_is_generated(kind):
    case = GENERATORS[kind](np.random.default_rng(0))
    assert case.expect in ("ok", "error", "either")


def test_two_million_points_are_capped_not_refused():
    rng = np.random.default_rng(0)
    n = 2_000_000
    pts = rng.uniform(-50, 50, (n, 3)).astype(np.float32)
    t0 = time.perf_counter()
    cloud = cloud_from_msg(layout(pts, extra=False))
    assert len(cloud.points) == n
    capped = prepare_points(cloud.points, 2.0, 100.0, max_points=100_000)
    assert len(capped) == 100_000 and capped.dtype == np.float32
    assert time.perf_counter() - t0 < 20.0
