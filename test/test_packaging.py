"""The package builds as ament_python with colcon and keeps its core free of rclpy."""

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
EXECUTABLES = ("register", "adapt", "play", "integer-ros")


def _colcon() -> str:
    exe = Path(sys.executable).with_name("colcon")
    if exe.exists():
        return str(exe)
    found = shutil.which("colcon")
    if not found:
        pytest.skip("colcon is not installed (pip install colcon-core colcon-ros)")
    return found


def test_colcon_build_layout_for_ros2_run(tmp_path):
    src = tmp_path / "src" / "integer_ros"
    # Copy only what the package consists of: a colcon build must not need the rest.
    shutil.copytree(ROOT, src, ignore=shutil.ignore_patterns(
        ".venv", ".git", "build", "install", "log", "results", "__pycache__", "*.egg-info"))
    env = dict(os.environ)
    proc = subprocess.run(
        [_colcon(), "build", "--base-paths", str(tmp_path / "src"),
         "--build-base", str(tmp_path / "build"), "--install-base", str(tmp_path / "install")],
        cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    prefix = tmp_path / "install" / "integer_ros"
    for exe in EXECUTABLES:  # `ros2 run integer_ros <exe>` looks exactly here
        path = prefix / "lib" / "integer_ros" / exe
        assert path.is_file() and os.access(path, os.X_OK), f"{path} missing or not executable"
    marker = prefix / "share" / "ament_index" / "resource_index" / "packages" / "integer_ros"
    assert marker.is_file(), "ament index entry missing: ros2 cannot find the package"
    share = prefix / "share" / "integer_ros"
    assert (share / "package.xml").is_file()
    assert (share / "config" / "fastdds_shm.xml").is_file()
    assert sorted(p.name for p in (share / "config").glob("*.yaml")) == sorted(
        p.name for p in (ROOT / "config").glob("*.yaml"))
    # `ros2 launch integer_ros register.launch.py` and RViz's -d look here
    assert sorted(p.name for p in (share / "launch").iterdir()) == sorted(
        p.name for p in (ROOT / "launch").glob("*.launch.*"))
    assert {"register.launch.py", "register.launch.xml", "register_adapt.launch.py"} <= {
        p.name for p in (share / "launch").iterdir()}
    assert (share / "rviz" / "integer_ros.rviz").is_file()
    site = list((prefix / "lib").glob("python3*/site-packages/integer_ros/__init__.py"))
    assert site, "python package not installed into the prefix"

    # `colcon test` must run pytest (not unittest's 0 tests): one fast test is enough here
    proc = subprocess.run(
        [_colcon(), "test", "--base-paths", str(tmp_path / "src"),
         "--build-base", str(tmp_path / "build"), "--install-base", str(tmp_path / "install"),
         "--return-code-on-test-failure", "--pytest-args", "-q", "-p", "no:cacheprovider",
         "test/evaluation/test_evaluation.py", "-k", "parse_edges"],
        cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    report = (tmp_path / "build" / "integer_ros" / "pytest.xml").read_text()
    assert 'tests="1"' in report and 'failures="0"' in report, report[:500]


def test_pip_puts_only_the_integer_ros_cli_on_path(tmp_path):
    """A wheel (what `pip install .` installs) has one console script: `play`, `register`
    and `adapt` on PATH would shadow SoX's `play` and say nothing of this package."""
    src = tmp_path / "src"
    shutil.copytree(ROOT, src, ignore=shutil.ignore_patterns(
        ".venv", ".git", "build", "install", "log", "results", "__pycache__", "*.egg-info",
        "bags", "test"))
    proc = subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps",
                           "--no-build-isolation", "-w", str(tmp_path / "dist"), str(src)],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    import zipfile

    (wheel,) = (tmp_path / "dist").glob("integer_ros-*.whl")
    with zipfile.ZipFile(wheel) as zf:
        name = next(n for n in zf.namelist() if n.endswith(".dist-info/entry_points.txt"))
        entry_points = zf.read(name).decode()
        data = [n for n in zf.namelist() if ".data/data/share/integer_ros/" in n]
    scripts = [ln.split("=")[0].strip() for ln in entry_points.splitlines() if "=" in ln]
    assert scripts == ["integer-ros"], entry_points
    assert any(n.endswith("launch/register.launch.py") for n in data), data
    assert any(n.endswith("rviz/integer_ros.rviz") for n in data), data


def test_package_xml_is_format3_ament_python():
    import xml.etree.ElementTree as ET

    root = ET.parse(ROOT / "package.xml").getroot()
    assert root.get("format") == "3"
    assert root.findtext("name") == "integer_ros"
    assert root.find("export").findtext("build_type") == "ament_python"
    deps = {e.text for e in root.findall("exec_depend")}
    for dep in ("rclpy", "sensor_msgs", "geometry_msgs", "nav_msgs", "std_srvs",
                "diagnostic_msgs", "python3-numpy", "launch_ros", "tf2_msgs", "rviz2"):
        assert dep in deps


CORE_IMPORT_CHECK = r"""
import importlib, pkgutil, sys

class Block:
    def find_spec(self, name, path=None, target=None):
        top = name.split('.')[0]
        if top in ('rclpy', 'sensor_msgs', 'geometry_msgs', 'nav_msgs', 'std_srvs',
                   'diagnostic_msgs', 'rosgraph_msgs', 'builtin_interfaces'):
            raise ImportError('blocked for the test: ' + name)
        return None

sys.meta_path.insert(0, Block())
import integer_ros
names = [m.name for m in pkgutil.walk_packages(integer_ros.__path__, 'integer_ros.')
         if not m.name.startswith('integer_ros.ros')]
for n in names:
    importlib.import_module(n)
print(len(names))
"""


def test_core_imports_without_rclpy():
    proc = subprocess.run([sys.executable, "-c", CORE_IMPORT_CHECK], cwd=ROOT,
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert int(proc.stdout.split()[-1]) >= 10  # the core modules were really imported


def test_cli_help_is_fast_and_needs_no_torch():
    code = ("import sys; from integer_ros.cli.main import build_parser; build_parser(); "
            "print('torch' in sys.modules, 'open3d' in sys.modules, 'rclpy' in sys.modules)")
    proc = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True,
                          text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.split() == ["False", "False", "False"]


VERB_HELP_CHECK = r"""
import contextlib, io, sys
from integer_ros.cli.main import build_parser

parser = build_parser()
verbs = sorted(parser._subparsers._group_actions[0].choices)
for verb in verbs:
    with contextlib.redirect_stdout(io.StringIO()) as text, contextlib.suppress(SystemExit):
        build_parser().parse_args([verb, '--help'])
    assert 'usage: integer-ros ' + verb in text.getvalue(), verb
print(len(verbs), 'torch' in sys.modules, 'open3d' in sys.modules, 'rclpy' in sys.modules)
"""


def test_every_verb_help_needs_no_torch_or_rclpy():
    proc = subprocess.run([sys.executable, "-c", VERB_HELP_CHECK], cwd=ROOT,
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    n, *loaded = proc.stdout.split()
    assert int(n) >= 14 and loaded == ["False", "False", "False"]
