"""DDS stays on 127.0.0.1: while a whole rig runs, no node process binds a UDP or TCP socket
outside loopback and no multicast group is joined (issue 2 item 1, issue 6 item 5).

The sockets are read with ``ss -uapn`` / ``ss -tapn`` and mapped to the rig's PIDs; the
parser is checked against a socket the test binds to 0.0.0.0 itself, so the test fails if
the parsing ever stops seeing sockets.
"""

from __future__ import annotations

import os
import re
import socket
import subprocess
from pathlib import Path

import yaml

from rcrid_nodes.experiment import Progress, config_path, run_experiment

_PID = re.compile(r"pid=(\d+)")


def sockets_by_pid(proto: str) -> dict[int, list[str]]:
    """Local addresses of the ``proto`` ("u" or "t") sockets of every process, from ss."""
    out = subprocess.run(["ss", f"-{proto}apn"], capture_output=True, text=True, check=True)
    result: dict[int, list[str]] = {}
    for line in out.stdout.splitlines()[1:]:
        fields = line.split()
        if len(fields) < 5:
            continue
        local = fields[3]
        for pid in {int(p) for p in _PID.findall(line)}:
            result.setdefault(pid, []).append(local)
    return result


def non_loopback(addresses: list[str]) -> list[str]:
    """Addresses not bound to 127.0.0.1 (0.0.0.0, *, [::], multicast 239.x, a NIC, ...)."""
    return [a for a in addresses if not a.startswith("127.0.0.1:")]


def igmp_groups() -> set[str]:
    """Multicast groups joined on any interface (/proc/net/igmp, dotted quads)."""
    groups = set()
    for line in Path("/proc/net/igmp").read_text().splitlines():
        parts = line.split()
        if parts and re.fullmatch(r"[0-9A-F]{8}", parts[0]):
            b = bytes.fromhex(parts[0])[::-1]  # little-endian hex
            groups.add(".".join(str(x) for x in b))
    return groups


def test_parser_sees_a_wildcard_socket() -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("0.0.0.0", 0))
        mine = sockets_by_pid("u").get(os.getpid(), [])
        assert non_loopback(mine), f"ss parsing missed our 0.0.0.0 socket: {mine}"


def test_rig_binds_loopback_only(tmp_path: Path, ros_domain: int) -> None:
    plan = yaml.safe_load(config_path("short_plan.yaml").read_text())
    plan["experiments"][0]["periods"] = 29  # ~16000 samples: time to look while it runs
    plan_path = tmp_path / "plan.yaml"
    plan_path.write_text(yaml.safe_dump(plan))
    groups_before = igmp_groups()
    seen: dict[str, object] = {}

    def inspect(p: Progress) -> None:
        if seen or p.done < 100:
            return
        seen["pids"] = dict(p.pids)
        seen["udp"] = sockets_by_pid("u")
        seen["tcp"] = sockets_by_pid("t")
        seen["igmp"] = igmp_groups()

    run = run_experiment(plan_path, tmp_path / "bags" / "dds", domain_id=ros_domain,
                         stall_timeout=10.0, progress=inspect)
    assert run.ok, run.error
    assert seen, "the rig finished before its sockets could be inspected"
    for name, pid in seen["pids"].items():
        udp = seen["udp"].get(pid, [])
        tcp = seen["tcp"].get(pid, [])
        assert udp, f"{name} (pid {pid}) has no UDP socket: is it on DDS at all?"
        assert not non_loopback(udp), f"{name} binds UDP outside 127.0.0.1: {non_loopback(udp)}"
        assert not non_loopback(tcp), f"{name} binds TCP outside 127.0.0.1: {non_loopback(tcp)}"
    joined = {g for g in seen["igmp"] - groups_before if g.startswith("239.")}
    assert not joined, f"multicast groups joined while the rig ran: {joined}"
