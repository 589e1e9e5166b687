"""Shared fixtures: a private ROS domain per test and the loopback DDS environment."""

from __future__ import annotations

import fcntl
import os
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from rcrid_nodes.ros_env import remove_stale_shm_segments, ros_environment

REPO = Path(__file__).resolve().parents[1]
_LOCK_DIR = Path("/tmp/rcrid-domains")


#: Seconds a released domain rests before it is claimed again: a node killed by a test
#: (SIGKILL) stays in DDS discovery until its lease (10 s, fastdds_localhost.xml) runs
#: out, and its stale readers would count as matched subscribers of the next rig.
DOMAIN_REST = 12.0


def _claim_domain() -> tuple[int, object]:
    """Claim a ROS_DOMAIN_ID no other running test (or test run) holds or used just now."""
    _LOCK_DIR.mkdir(exist_ok=True)
    start = os.getpid() % 80
    for _ in range(2):
        for i in range(80):
            d = 10 + (start + i) % 80
            path = _LOCK_DIR / f"{d}.lock"
            fresh = not path.exists()
            fh = open(path, "a")  # noqa: SIM115 - held for the test
            try:
                fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                fh.close()
                continue
            if not fresh and time.time() - path.stat().st_mtime < DOMAIN_REST:
                fh.close()  # released moments ago: its participants may linger
                continue
            return d, fh
        time.sleep(DOMAIN_REST)
    raise RuntimeError("no free ROS_DOMAIN_ID in 10..89")


@pytest.fixture
def ros_domain() -> Iterator[int]:
    """A ROS_DOMAIN_ID reserved for this test (not used by any test in the last 12 s)."""
    d, fh = _claim_domain()
    try:
        yield d
    finally:
        _release_domain(d, fh)


def _processes_in_domain(d: int) -> list[tuple[int, str]]:
    """``(pid, command line)`` of this user's processes (not this one) in ROS domain ``d``."""
    found, tag, me = [], f"ROS_DOMAIN_ID={d}".encode(), os.getpid()
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit() or int(entry.name) == me:
            continue
        try:
            if entry.stat().st_uid != os.getuid():
                continue
            if tag not in (entry / "environ").read_bytes().split(b"\0"):
                continue
            cmd = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:  # gone meanwhile, or not ours to read
            continue
        found.append((int(entry.name), cmd.strip()))
    return found


def _release_domain(d: int, fh) -> None:
    """Release a claimed domain; it rests :data:`DOMAIN_REST` seconds from now.

    A process a test left running in the domain (a player still waiting for subscribers, a
    node whose runner died) would feed the next test's rig in this domain with samples of
    another run; it is killed here and named on stderr, so the leak shows but cannot
    falsify another test.
    """
    import signal
    import sys

    for pid, cmd in _processes_in_domain(d):
        try:
            os.kill(pid, signal.SIGKILL)
        except OSError:
            continue
        sys.stderr.write(f"\nconftest: killed process {pid} left in ROS domain {d}: {cmd[:200]}\n")
    os.utime(_LOCK_DIR / f"{d}.lock")
    fh.close()


@pytest.fixture
def ros_env(ros_domain: int) -> dict[str, str]:
    """Environment for processes started by a test: loopback DDS, private domain."""
    return ros_environment(ros_domain)


@pytest.fixture(scope="session")
def repo_root() -> Path:
    """Root of the repository checkout."""
    return REPO


def simulated_record(plan, noise=None, controller=None, source: str = "simulated", stage=None):
    """ExperimentRecord of ``plan`` from the offline closed loop of the true plant
    (:func:`sim_plant.model.simulated_record`: the data the rig would record)."""
    from sim_plant.model import simulated_record as record

    return record(plan, noise, controller, source, stage)


def pytest_sessionfinish(session: pytest.Session, exitstatus: int) -> None:
    """Remove the shared-memory segments of the DDS processes the tests killed (SIGKILL
    leaves a participant's 4 MiB segment in /dev/shm; the plant node also does this when
    it starts)."""
    remove_stale_shm_segments(min_age_s=5.0)
