"""ament_python package: rcrid experiment, identification and analysis nodes."""
from glob import glob

from setuptools import find_packages, setup

package_name = "rcrid_nodes"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    package_data={"rcrid_nodes": ["resources/*"]},
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/config", glob("config/*.yaml") + glob("config/*.xml")),
        ("share/" + package_name + "/launch", glob("launch/*.py")),
    ],
    install_requires=["setuptools"],
    zip_safe=False,
    maintainer="rcrid developers",
    maintainer_email="rcrid@example.com",
    description="Robust-control-relevant identification nodes for precision motion systems.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "controller_node = rcrid_nodes.nodes.controller_node:main",
            "excitation_node = rcrid_nodes.nodes.excitation_node:main",
            "recorder_node = rcrid_nodes.nodes.recorder_node:main",
            "player_node = rcrid_nodes.nodes.player_node:main",
            "identification_node = rcrid_nodes.nodes.identification_node:main",
            "rcrid = rcrid_nodes.cli.main:main",
        ],
    },
)
