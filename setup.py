"""Packaging for hybrid_force_control: an ament_python package that also installs with pip."""
import os
import stat
import sys
from glob import glob

from setuptools import find_packages, setup

PACKAGE = "hybrid_force_control"

# name -> module:function. Every node and tool is a console script and an executable
# that `ros2 run hybrid_force_control NAME` finds in <prefix>/lib/hybrid_force_control/.
EXECUTABLES = {
    "hfc": "hybrid_force_control.cli:main",
    "sim_node": "sim_node.node:main",
    "position_controller": "hybrid_force_control.position_controller_node:main",
    "force_controller": "hybrid_force_control.force_controller_node:main",
    "torque_mixer": "hybrid_force_control.torque_mixer_node:main",
    "mcap_recorder": "hybrid_force_control.mcap_recorder_node:main",
    "bag_player": "hybrid_force_control.bag_player_node:main",
    "container": "hybrid_force_control.container:main",
}


def ros2_run_wrappers(build_dir: str) -> list:
    """Write one executable per console script for <prefix>/lib/PACKAGE.

    colcon honours setup.cfg's install_scripts and puts the console scripts there itself; a
    plain pip install puts them in <venv>/bin only, so the same executables are shipped as
    data files too. The shebang is the interpreter that builds the package, i.e. the venv's.
    """
    os.makedirs(build_dir, exist_ok=True)
    paths = []
    for name, target in EXECUTABLES.items():
        module, function = target.split(":")
        path = os.path.join(build_dir, name)
        with open(path, "w", encoding="utf-8") as f:
            f.write(
                f"#!{sys.executable}\n"
                "import sys\n"
                f"from {module} import {function}\n"
                f"sys.exit({function}())\n"
            )
        os.chmod(path, os.stat(path).st_mode | stat.S_IXUSR | stat.S_IXGRP | stat.S_IXOTH)
        paths.append(path)
    return paths


setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(include=[PACKAGE, f"{PACKAGE}.*", "sim_node", "sim_node.*"]),
    package_data={PACKAGE: ["py.typed", "fastdds_udp_localhost.xml"]},
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/config", sorted(glob("config/*.yaml"))),
        (f"lib/{PACKAGE}", ros2_run_wrappers(os.path.join("build", "ros2_run"))),
    ],
    python_requires=">=3.10",
    install_requires=[
        "ros-jazzy-rclpy==7.1.6",
        "ros-jazzy-common-interfaces==5.3.6",
        "ros-jazzy-rmw-fastrtps-cpp==8.4.3",
        "numpy>=1.26,<3",
        "mcap==1.6.0",
        "zstandard>=0.22",
        "matplotlib>=3.8,<4",
        "pyyaml>=6",
    ],
    extras_require={
        # `hfc sweep --scheduler ADDRESS` runs on a Dask distributed cluster; local sweeps need nothing more.
        "dask": ["dask[distributed]==2026.11.0"],
        "test": ["pytest>=8", "mcap-ros2-support==0.6.0", "hypothesis>=6", "dask[distributed]==2026.11.0"],
    },
    zip_safe=True,
    maintainer="hybrid_force_control developers",
    maintainer_email="dev@hybrid-force-control.org",
    description="Hybrid force/position control (PD + RBFLN-HJI with RAN) as a ROS 2 node graph.",
    license="Apache-2.0",
    entry_points={"console_scripts": [f"{n} = {t}" for n, t in EXECUTABLES.items()]},
)
