"""ament_python package: the simulated wafer stage (the only holder of the truth)."""
from glob import glob

from setuptools import find_packages, setup

package_name = "sim_plant"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/config", glob("config/*.yaml")),
        ("share/" + package_name + "/launch", glob("launch/*.py")),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="rcrid developers",
    maintainer_email="rcrid@example.com",
    description="Simulated 2.5 kHz two-axis wafer stage and its lockstep plant node.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "plant_node = sim_plant.plant_node:main",
        ],
    },
)
