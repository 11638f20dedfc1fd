"""ament_python package integer_ros; also installs with plain pip (`integer-ros` CLI)."""

import sys
from glob import glob

from setuptools import find_packages, setup

PACKAGE = "integer_ros"
CLI = "integer-ros = integer_ros.cli.main:main"
# `ros2 run integer_ros register|adapt|play` finds these in lib/integer_ros (setup.cfg's
# install_scripts), where colcon's `setup.py install` / `develop` puts them.  A pip
# install (wheel or editable) would put them on PATH, where `play` is SoX's and
# `register` / `adapt` say nothing of this package: pip gets the `integer-ros` CLI only
# (`integer-ros register`, `integer-ros adapt`, `integer-ros play`).
ROS_EXECUTABLES = [
    "register = integer_ros.ros.register_node:main",
    "adapt = integer_ros.ros.adapt_node:main",
    "play = integer_ros.cli.play:main",
]
AMENT_BUILD = bool({"install", "develop"} & set(sys.argv[1:]))

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test", "test.*"]),
    package_data={PACKAGE: ["weights/*.pt", "weights/*.json"]},
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/config", glob("config/*.yaml") + glob("config/*.xml")),
        (f"share/{PACKAGE}/launch", glob("launch/*.launch.py") + glob("launch/*.launch.xml")),
        (f"share/{PACKAGE}/rviz", glob("rviz/*.rviz")),
    ],
    install_requires=["setuptools"],
    zip_safe=False,
    maintainer="integer_ros maintainers",
    maintainer_email="maintainers@integer-ros.invalid",
    description="Unsupervised learned LiDAR registration (INTEGER) for ROS 2",
    license="Apache-2.0",
    python_requires=">=3.10",
    tests_require=["pytest"],
    extras_require={"test": ["pytest"]},  # colcon picks pytest from here
    entry_points={
        "console_scripts": [CLI] + (ROS_EXECUTABLES if AMENT_BUILD else []),
    },
)
