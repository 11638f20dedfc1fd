"""`make` on a fresh machine: Debian's libusb (open3d needs it) is checked or installed."""

import re
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
HINT = "run 'sudo apt-get install -y libusb-1.0-0', then make again"


def _make(*args):
    if shutil.which("make") is None:
        pytest.skip("make is not installed")
    return subprocess.run(["make", "-s", "--no-print-directory", "system-deps", *args],
                          cwd=ROOT, capture_output=True, text=True, timeout=120)


def test_libusb_present_is_silent():
    if "libusb-1.0.so.0" not in subprocess.run(["/sbin/ldconfig", "-p"], capture_output=True,
                                               text=True).stdout:
        pytest.skip("libusb-1.0-0 is not installed here")
    proc = _make()
    assert proc.returncode == 0 and proc.stdout == "" and proc.stderr == "", proc


def test_libusb_missing_and_not_installable_says_what_to_run():
    # ldconfig that lists nothing, apt-get that fails: what a machine without it shows
    proc = _make("LDCONFIG=true", "APT_GET=false")
    assert proc.returncode == 2
    # make's own error line is "make:", or "make[1]:" under a parent make (make test)
    said = [ln for ln in proc.stderr.splitlines() if not re.match(r"make(\[\d+\])?:", ln)]
    assert len(said) == 1 and HINT in said[0], proc.stderr
