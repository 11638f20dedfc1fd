"""Truncated or damaged MCAP at every offset: a BagError naming the file, nothing else."""

import numpy as np
import pytest

from integer_ros.errors import BagError
from integer_ros.io import bag

MAGIC = b"\x89MCAP0\r\n"


def clouds_equal(a, b) -> bool:
    return (a.stamp_ns == b.stamp_ns and a.frame_id == b.frame_id
            and np.array_equal(a.points, b.points)
            and (a.intensity is None) == (b.intensity is None)
            and (a.intensity is None or np.array_equal(a.intensity, b.intensity)))


def assert_error_or_exact_prefix(path, full: list) -> None:
    """Reading a damaged bag raises a BagError naming it, or yields an exact prefix of
    the intact bag's clouds: never a changed cloud, never a cloud that was not there."""
    got = []
    try:
        for cloud in bag.iter_scans(path):
            got.append(cloud)
    except BagError as err:
        assert path.name in str(err), str(err)
    assert len(got) <= len(full), (len(got), len(full))
    for k, (a, b) in enumerate(zip(got, full)):
        assert clouds_equal(a, b), f"{path.name}: cloud {k} differs from the intact bag's"


def _mcap_bytes(kitti_sequence, tmp_path):
    truth = kitti_sequence(n_frames=3, n_points=200)
    summary = bag.convert_kitti(truth, tmp_path / "small")
    return summary.mcap.read_bytes()


def test_truncation_at_any_offset_is_a_bag_error_naming_file_and_offset(kitti_sequence,
                                                                        tmp_path):
    data = _mcap_bytes(kitti_sequence, tmp_path)
    full = list(bag.iter_scans(tmp_path / "small"))
    assert len(full) == 3
    target = tmp_path / "cut.mcap"
    cuts = sorted(set(np.linspace(0, len(data) - 1, 80).astype(int)))
    for cut in cuts:
        target.write_bytes(data[:cut])
        with pytest.raises(BagError, match="cut.mcap") as err:
            bag.validate_mcap(target)
        assert "offset" in str(err.value), str(err.value)
        assert_error_or_exact_prefix(target, full)


@pytest.mark.parametrize("seed", range(20))
def test_random_bytes_after_the_magic_are_a_bag_error(tmp_path, seed):
    rng = np.random.default_rng(seed)
    target = tmp_path / "junk.mcap"
    target.write_bytes(MAGIC + rng.integers(0, 256, int(rng.integers(0, 4000)),
                                            dtype=np.uint8).tobytes())
    with pytest.raises(BagError, match="junk.mcap"):
        bag.validate_mcap(target)
    with pytest.raises(BagError, match="junk.mcap"):
        list(bag.iter_scans(target))
