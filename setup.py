"""ament_python package integer_ros; also installs with plain pip (`integer-ros` CLI)."""

from glob import glob

from setuptools import find_packages, setup

PACKAGE = "integer_ros"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test", "test.*"]),
    package_data={PACKAGE: ["weights/*.pt", "weights/*.json"]},
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/config", glob("config/*.yaml") + glob("config/*.xml")),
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
        "console_scripts": [
            "integer-ros = integer_ros.cli.main:main",
            "register = integer_ros.ros.register_node:main",
            "adapt = integer_ros.ros.adapt_node:main",
            "play = integer_ros.cli.play:main",
        ],
    },
)
