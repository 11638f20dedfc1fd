"""The launch files: the XML parses with the documented arguments, the Python files load
where ROS 2's launch packages are installed, and setup.py installs them with the RViz
configuration (the colcon layout test in test/test_packaging.py checks the install)."""

from __future__ import annotations

import importlib.util
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[2]
LAUNCH = ROOT / "launch"
ARGS = {"points", "params_file", "use_sim_time", "rviz", "namespace"}


def test_xml_launch_declares_the_arguments_and_the_nodes():
    root = ET.parse(LAUNCH / "register.launch.xml").getroot()
    assert root.tag == "launch"
    assert {a.get("name") for a in root.findall("arg")} == ARGS
    nodes = {n.get("exec"): n for n in root.findall("node")}
    assert set(nodes) == {"register", "rviz2"}
    reg = nodes["register"]
    assert reg.get("pkg") == "integer_ros" and reg.get("namespace") == "$(var namespace)"
    assert reg.find("remap").get("from") == "points"
    assert "integer_ros.rviz" in nodes["rviz2"].get("args")
    assert nodes["rviz2"].get("if") == "$(var rviz)"


def _load(name: str):
    spec = importlib.util.spec_from_file_location(name.replace(".", "_"), LAUNCH / name)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize("name", ["register.launch.py", "register_adapt.launch.py"])
def test_python_launch_builds_its_description(name):
    pytest.importorskip("launch")
    pytest.importorskip("launch_ros")
    from launch.actions import DeclareLaunchArgument
    from launch_ros.actions import Node

    desc = _load(name).generate_launch_description()
    declared = {e.name for e in desc.entities if isinstance(e, DeclareLaunchArgument)}
    assert ARGS <= declared
    executables = [e.node_executable for e in desc.entities if isinstance(e, Node)]
    want = ["register", "rviz2"] if name == "register.launch.py" else ["register", "adapt",
                                                                         "rviz2"]
    assert sorted(executables) == sorted(want)


def test_python_launch_files_are_valid_python():
    for path in LAUNCH.glob("*.launch.py"):
        compile(path.read_text(), str(path), "exec")


def test_rviz_config_shows_the_node_in_odom():
    cfg = yaml.safe_load((ROOT / "rviz" / "integer_ros.rviz").read_text())
    manager = cfg["Visualization Manager"]
    assert manager["Global Options"]["Fixed Frame"] == "odom"
    topics = {d["Topic"]["Value"] for d in manager["Displays"] if "Topic" in d}
    assert {"/register/cloud_registered", "/register/local_map", "/register/path",
            "/register/odometry"} <= topics
    local_map = next(d for d in manager["Displays"] if d["Name"] == "Local map")
    assert local_map["Topic"]["Durability Policy"] == "Transient Local"

