"""Install fe_strategy_ros: numeric core, ROS 2 nodes and the fe-strategy CLI."""

import os
from glob import glob

from setuptools import find_packages, setup

package_name = "fe_strategy_ros"


def config_data_files() -> list[tuple[str, list[str]]]:
    """Install config/**/* under share/<pkg>/config, keeping the sub-folders."""
    by_dir: dict[str, list[str]] = {}
    for path in sorted(glob("config/**/*", recursive=True)):
        if os.path.isfile(path):
            target = os.path.join("share", package_name, os.path.dirname(path))
            by_dir.setdefault(target, []).append(path)
    return sorted(by_dir.items())


setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["tests", "tests.*"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        *config_data_files(),
    ],
    install_requires=[
        "setuptools",
        "numpy>=1.24",
        "numba>=0.59",  # the DP step compiled (solvers/dp/kernel.py)
        "scipy>=1.11",
        "pyyaml>=6",
        "mcap>=1.1",
        "mcap-ros2-support>=0.5",
        "matplotlib>=3.7",
        "tqdm>=4.65",
        "dask[distributed]>=2024.1",
        "foxglove-sdk>=0.30",
        "websockets>=14",  # the live relay's front (nodes/ws_front.py)
    ],
    # colcon test runs pytest for an ament_python package whose test dependencies name it
    extras_require={"test": ["pytest>=8", "rosbags>=0.11"]},
    zip_safe=True,
    maintainer="FE Strategy Team",
    maintainer_email="team@fe-strategy.dev",
    description="Formula E race-strategy optimisation with ROS 2 nodes.",
    license="Apache-2.0",
    python_requires=">=3.10",
    entry_points={
        "console_scripts": [
            "fe-strategy = fe_strategy_ros.cli.main:main",
            "fe-race = fe_strategy_ros.cli.main:race_main",
            "plant_simulator = fe_strategy_ros.nodes.plant_simulator:main",
            "aecms_strategist = fe_strategy_ros.nodes.aecms_strategist:main",
            "dp_policy_strategist = fe_strategy_ros.nodes.dp_strategist:main",
            "mcap_recorder = fe_strategy_ros.nodes.mcap_recorder:main",
            "strategist = fe_strategy_ros.nodes.strategist:main",
            "foxglove_bridge = fe_strategy_ros.nodes.foxglove_bridge:main",
        ],
    },
)
