"""``integer-ros soak``'s arguments: checked before anything starts, defaults resolved."""

import argparse

import pytest

from integer_ros.cli.soak import SAMPLE_BAG, add_verbs, options_from_args
from integer_ros.errors import IntegerRosError


def parse(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    add_verbs(parser.add_subparsers())
    return parser.parse_args(["soak", *argv])


def test_bad_arguments_fail_before_anything_starts(tmp_path):
    with pytest.raises(IntegerRosError, match="--scans must be >= 1"):
        options_from_args(parse("--scans", "0"))
    with pytest.raises(IntegerRosError, match="no such bag"):
        options_from_args(parse(str(tmp_path / "missing")))
    opts = options_from_args(parse("--node", "adapt"))
    assert opts.rate == 10.0 and opts.bag == SAMPLE_BAG
    assert opts.sample_every == 20 and opts.scans == 2000  # every scans / 100 by default
