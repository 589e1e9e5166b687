"""Environment for every process rcrid starts: DDS stays on 127.0.0.1.

Fast DDS ignores a missing or malformed profile and then binds 0.0.0.0, so the profile
path is checked here and the rig test checks the bound sockets with ``ss``.
"""

from __future__ import annotations

import os
import re
import time
from dataclasses import dataclass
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


#: Where Fast DDS keeps its shared-memory files on Linux (the SHM transport's segments).
SHM_DIR = Path("/dev/shm")

#: A Fast DDS segment's lock file: ``fastrtps_<16 hex>_el``, locked (flock) by its owner
#: while the owner lives; the segment itself is the same name without ``_el``.
_SEGMENT_LOCK = re.compile(r"^fastrtps_[0-9a-z]{16}_el$")


@dataclass(frozen=True)
class ShmCleanup:
    """What :func:`remove_stale_shm_segments` removed."""

    segments: int
    bytes_freed: int


def remove_stale_shm_segments(shm_dir: Path = SHM_DIR, min_age_s: float = 60.0) -> ShmCleanup:
    """Remove the shared-memory segments of Fast DDS participants whose process died.

    Every participant creates a segment (4 MiB with rcrid's profile) and removes it when it
    exits; a process killed with SIGKILL (or crashed) leaves it behind in ``/dev/shm``,
    i.e. in memory, until the machine restarts. A segment is stale when its lock file is
    not locked: the owner holds an exclusive ``flock`` on it while it lives (the rule
    eProsima's ``fastdds shm clean`` applies). Files younger than ``min_age_s`` are left
    alone (a participant that is being created may not hold its lock yet). Ports (small,
    reused by number) are left to Fast DDS. The plant node calls this when it starts (one
    per rig, however the rig is started: ``rcrid experiment``, ``ros2 launch``, ``ros2 run``).

    Parameters
    ----------
    shm_dir : pathlib.Path
        The shared-memory folder.
    min_age_s : float
        Minimum age of a lock file [s] (by its modification time) to be considered.

    Returns
    -------
    ShmCleanup
        Segments removed and the bytes they held.
    """
    import fcntl

    now, removed, freed = time.time(), 0, 0
    try:
        names = [p for p in shm_dir.iterdir() if _SEGMENT_LOCK.match(p.name)]
    except OSError:
        return ShmCleanup(0, 0)
    for lock in names:
        segment = lock.with_name(lock.name[:-3])
        try:
            if now - lock.stat().st_mtime < min_age_s:
                continue
            with open(lock, "ab") as fd:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)  # fails while the owner lives
                size = segment.stat().st_blocks * 512 if segment.exists() else 0
                segment.unlink(missing_ok=True)
                lock.unlink(missing_ok=True)
        except OSError:
            continue  # locked (alive), gone meanwhile, or not ours to remove
        removed, freed = removed + 1, freed + size
    return ShmCleanup(removed, freed)


def apply_to_current_process(domain_id: int | None = None) -> None:
    """Set the loopback DDS environment in this process (before ``rclpy.init``)."""
    os.environ.update(ros_environment(domain_id))
