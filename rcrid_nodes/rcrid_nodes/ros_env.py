"""Environment for every process rcrid starts: DDS stays on 127.0.0.1.

Fast DDS ignores a missing or malformed profile and then binds 0.0.0.0, so the profile
path is checked here and the rig test checks the bound sockets with ``ss``.
"""

from __future__ import annotations

import os
from pathlib import Path

#: Discovery range that does not make Jazzy's rmw add its own unrestricted UDP transport.
DISCOVERY_RANGE = "SYSTEM_DEFAULT"


def dds_profile_path() -> Path:
    """Path of the packaged loopback-only Fast DDS profile (raises if it is missing)."""
    # next to this module, not through importlib.resources: under `python -m pytest` from
    # the repository root the source folder rcrid_nodes/ shadows the installed package
    path = Path(__file__).resolve().parent / "resources" / "fastdds_localhost.xml"
    if not path.is_file():
        raise FileNotFoundError(f"Fast DDS loopback profile missing: {path}")
    return path


def dds_variables() -> dict[str, str]:
    """The variables that keep DDS on 127.0.0.1 (profile, discovery range, rmw).

    Set by :func:`ros_environment` for every process rcrid starts, and by the launch
    files (``SetEnvironmentVariable`` for each).
    """
    return {
        "FASTRTPS_DEFAULT_PROFILES_FILE": str(dds_profile_path()),
        "ROS_AUTOMATIC_DISCOVERY_RANGE": DISCOVERY_RANGE,
        "RMW_IMPLEMENTATION": "rmw_fastrtps_cpp",
    }


def ros_environment(domain_id: int | None = None, base: dict | None = None) -> dict[str, str]:
    """Return an environment for a ROS process that keeps DDS on this machine.

    Parameters
    ----------
    domain_id : int, optional
        ``ROS_DOMAIN_ID`` for the process (0-101 on Linux); ``None`` keeps the caller's
        value (or 0).
    base : dict, optional
        Environment to start from; defaults to ``os.environ``.

    Returns
    -------
    dict
        The environment with the Fast DDS profile, discovery range and rmw set.

    """
    env = dict(os.environ if base is None else base)
    env.update(dds_variables())
    env.pop("ROS_LOCALHOST_ONLY", None)
    if domain_id is not None:
        from rcrid_nodes import schema
        from rcrid_nodes.errors import ParameterError

        env["ROS_DOMAIN_ID"] = str(schema.integer(domain_id, "ROS_DOMAIN_ID", ParameterError, 0, 101))
    env.setdefault("ROS_DOMAIN_ID", "0")
    env.setdefault("PYTHONUNBUFFERED", "1")
    return env


def apply_to_current_process(domain_id: int | None = None) -> None:
    """Set the loopback DDS environment in this process (before ``rclpy.init``)."""
    os.environ.update(ros_environment(domain_id))
