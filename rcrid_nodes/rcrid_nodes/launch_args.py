"""Launch arguments the rig's launch files share (rig.launch.py, experiment.launch.py).

One place for their names, defaults and descriptions, as :func:`rcrid_nodes.ros_env.
dds_variables` is for the DDS environment. ``launch`` is imported only when the
arguments are built, so this module imports without a ROS install.
"""

from __future__ import annotations

from datetime import datetime
from pathlib import Path
from typing import Any

#: Bag name of a launch without ``bag_name``: the runner's default format.
BAG_NAME_FORMAT = "rcrid_%Y%m%d_%H%M%S"


def rig_argument_table(config: Path, bag_name: str | None = None) -> list[tuple[str, str, str]]:
    """``(name, default, description)`` of the rig's launch arguments.

    Parameters
    ----------
    config : pathlib.Path
        The package's installed ``config`` folder (default plan and params file).
    bag_name : str, optional
        Default bag name (``rcrid_<date>_<time>`` of now when not given).
    """
    return [
        ("plan_file", str(config / "default_plan.yaml"), "experiment plan YAML"),
        ("params_file", str(config / "rig.yaml"), "ROS 2 params file for the four rig nodes"),
        ("output_dir", "bags", "directory the bag directory is created in"),
        ("bag_name", bag_name or datetime.now().strftime(BAG_NAME_FORMAT), "bag directory name"),
        ("plant_file", "", "plant file the plant node simulates ('' = the params file's, by "
                           "default the wafer stage)"),
        ("controller_file", "", "controller file ('' = the params file's, by default Cexp)"),
    ]


def rig_arguments(config: Path, bag_name: str | None = None) -> list[Any]:
    """``DeclareLaunchArgument`` actions of :func:`rig_argument_table`."""
    from launch.actions import DeclareLaunchArgument

    return [DeclareLaunchArgument(name, default_value=default, description=text)
            for name, default, text in rig_argument_table(config, bag_name)]
