"""DDS stays on 127.0.0.1: while a whole rig runs, no node process binds a UDP or TCP socket
outside loopback and no multicast group is joined (issue 2 item 1, issue 6 item 5); and
every node answers its parameter services meanwhile (issue 12 item 1: ``ros2 param
list/describe/get`` call ``<node>/list_parameters``, ``describe_parameters`` and
``get_parameters``; a plain rclpy client process asks each of the four nodes during the
same run and must get every answer within 2 s).

The sockets are read with ``ss -uapn`` / ``ss -tapn`` and mapped to the rig's PIDs; the
parser is checked against a socket the test binds to 0.0.0.0 itself, so the test fails if
the parsing ever stops seeing sockets.

The samples themselves travel by shared memory (issue 12 item 5): the machine's UDP
datagram counter (/proc/net/snmp) grows by far less than one datagram per sample while the
loop runs (discovery and heartbeats only; over the UDPv4 loopback every sample is one). And
the plant holds its CPU wake-up latency limit (``wakeup_latency_us``, 0 by default) while
it runs, visible in /dev/cpu_dma_latency, and drops it when it exits.
"""

from __future__ import annotations

import json
import os
import re
import socket
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from rcrid_nodes.experiment import Progress, config_path, run_experiment
from rcrid_nodes.rawio import CPU_LATENCY_DEVICE, cpu_latency_limit
from rcrid_nodes.ros_env import ros_environment

_PID = re.compile(r"pid=(\d+)")

#: Node -> (parameter, value the run gives it): the lockstep nodes get twice the runner's
#: stall_timeout (4 s here; rig.yaml says 10), the recorder its status_period of rig.yaml.
PARAMS = {"plant_node": ("stall_timeout", 8.0), "controller_node": ("stall_timeout", 8.0),
         "excitation_node": ("stall_timeout", 8.0), "recorder_node": ("status_period", 0.5)}

#: Calls list/describe/get_parameters on each node named in argv; prints one JSON line.
CLIENT = r"""
import json, sys, time
import rclpy
from rcl_interfaces.srv import DescribeParameters, GetParameters, ListParameters
rclpy.init()
node = rclpy.create_node("param_client")
out = {}
def call(srv_type, name, request):
    cli = node.create_client(srv_type, name)
    if not cli.wait_for_service(timeout_sec=30.0):
        return None, None
    t0 = time.monotonic()
    fut = cli.call_async(request)
    while not fut.done() and time.monotonic() - t0 < 3.0:
        rclpy.spin_once(node, timeout_sec=0.01)
    return (fut.result() if fut.done() else None), time.monotonic() - t0
for item in sys.argv[1:]:
    name, param = item.split(":")
    res, dt_list = call(ListParameters, f"/{name}/list_parameters", ListParameters.Request())
    names = sorted(res.result.names) if res else None
    res, dt_desc = call(DescribeParameters, f"/{name}/describe_parameters",
                        DescribeParameters.Request(names=[param]))
    desc = res.descriptors[0].description if res else None
    res, dt_get = call(GetParameters, f"/{name}/get_parameters",
                       GetParameters.Request(names=[param]))
    value = res.values[0].double_value if res else None
    out[name] = {"names": names, "description": desc, "value": value,
                 "seconds": [dt_list, dt_desc, dt_get]}
print(json.dumps(out), flush=True)
node.destroy_node(); rclpy.try_shutdown()
"""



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


def udp_datagrams() -> int:
    """UDP datagrams received on this machine so far (all sockets, /proc/net/snmp)."""
    rows = [ln.split() for ln in Path("/proc/net/snmp").read_text().splitlines()
            if ln.startswith("Udp:")]
    return int(rows[1][rows[0].index("InDatagrams")])


def test_parser_sees_a_wildcard_socket() -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("0.0.0.0", 0))
        mine = sockets_by_pid("u").get(os.getpid(), [])
        assert non_loopback(mine), f"ss parsing missed our 0.0.0.0 socket: {mine}"


@pytest.fixture(scope="module")
def observed_run(tmp_path_factory: pytest.TempPathFactory):
    """One rig run (~61000 samples: 24 s of sim time, 7-10 s at the rig's 2.5-3.5 times
    real time), observed from outside while it runs: the sockets (ss, /proc/net/igmp) and
    the parameter services of every node (a client process, which needs a few seconds to
    start, discover the nodes and ask all four)."""
    from conftest import _claim_domain, _release_domain

    tmp_path = tmp_path_factory.mktemp("observed")
    plan = yaml.safe_load(config_path("short_plan.yaml").read_text())
    plan["experiments"][0]["periods"] = 119  # time to look while it runs
    plan_path = tmp_path / "plan.yaml"
    plan_path.write_text(yaml.safe_dump(plan))
    groups_before = igmp_groups()
    seen: dict[str, object] = {"latency_before": cpu_latency_limit()}
    domain, lock = _claim_domain()

    def inspect(p: Progress) -> None:
        if p.done < 100:
            return
        if "pids" in seen:
            seen["udp_end"] = (p.done, udp_datagrams())
            return
        seen["udp_start"] = (p.done, udp_datagrams())
        seen["latency_during"] = cpu_latency_limit()
        seen["params"] = subprocess.Popen(
            [sys.executable, "-c", CLIENT, *(f"{n}:{q}" for n, (q, _) in PARAMS.items())],
            env=ros_environment(domain), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
            text=True)
        seen["pids"] = dict(p.pids)
        seen["udp"] = sockets_by_pid("u")
        seen["tcp"] = sockets_by_pid("t")
        seen["igmp"] = igmp_groups()

    try:
        run = run_experiment(plan_path, tmp_path / "bags" / "dds", domain_id=domain,
                             stall_timeout=4.0, progress=inspect)
    finally:
        _release_domain(domain, lock)
    seen["latency_after"] = cpu_latency_limit()
    if "params" in seen:
        try:
            out, err = seen["params"].communicate(timeout=90)
        except subprocess.TimeoutExpired:
            seen["params"].kill()
            out, err = "", "the parameter client did not finish within 90 s"
        seen["answers"], seen["params_err"] = (json.loads(out) if out.strip() else {}), err
    return run, seen, groups_before


def test_rig_binds_loopback_only(observed_run) -> None:
    run, seen, groups_before = observed_run
    assert run.ok, run.error
    assert "pids" in seen, "the rig finished before its sockets could be inspected"
    for name, pid in seen["pids"].items():
        udp = seen["udp"].get(pid, [])
        tcp = seen["tcp"].get(pid, [])
        assert udp, f"{name} (pid {pid}) has no UDP socket: is it on DDS at all?"
        assert not non_loopback(udp), f"{name} binds UDP outside 127.0.0.1: {non_loopback(udp)}"
        assert not non_loopback(tcp), f"{name} binds TCP outside 127.0.0.1: {non_loopback(tcp)}"
    joined = {g for g in seen["igmp"] - groups_before if g.startswith("239.")}
    assert not joined, f"multicast groups joined while the rig ran: {joined}"


def test_rig_nodes_answer_parameter_services_during_a_run(observed_run) -> None:
    # issue 12 item 1: `ros2 param list/describe/get` call these services; the nodes serve
    # them from their RawLoop while the rig runs at full speed
    run, seen, _ = observed_run
    assert "pids" in seen, "the rig finished before its services could be called"
    assert run.ok, run.error  # serving the services did not disturb the run
    answers = seen["answers"]
    for name, (param, value) in PARAMS.items():
        a = answers.get(name)
        assert a and a["names"] is not None, f"{name}: no answer\n{seen['params_err']}"
        assert all(t is not None for t in a["seconds"]), f"{name}: a call got no answer: {a}"
        assert param in a["names"] and "use_sim_time" in a["names"], a["names"]
        assert a["description"] and "[" in a["description"], a  # the range is described
        assert a["value"] == value, a
        assert all(t is not None and t < 2.0 for t in a["seconds"]), (name, a["seconds"])


def test_rig_samples_travel_by_shared_memory(observed_run) -> None:
    run, seen, _ = observed_run
    assert run.ok, run.error
    assert "udp_end" in seen, "the rig finished before a second look"
    (k0, n0), (k1, n1) = seen["udp_start"], seen["udp_end"]
    assert k1 - k0 > 2000, (k0, k1)  # a stretch of the loop, two deliveries per sample
    per_sample = (n1 - n0) / (k1 - k0)
    assert per_sample < 0.2, (f"{n1 - n0} UDP datagrams over {k1 - k0} samples: the samples "
                              "go through the UDPv4 loopback, not shared memory")


@pytest.mark.skipif(cpu_latency_limit() is None, reason=f"{CPU_LATENCY_DEVICE} not readable here")
def test_plant_holds_the_cpu_wakeup_latency_limit_while_it_runs(observed_run) -> None:
    run, seen, _ = observed_run
    assert run.ok, run.error
    assert "latency_during" in seen, "the rig finished before it could be looked at"
    assert seen["latency_during"] == 0, seen  # rig.yaml: wakeup_latency_us 0
    assert seen["latency_after"] == seen["latency_before"] != 0, seen  # dropped at exit


def test_cpu_wakeup_latency_holds_the_limit_until_released(tmp_path: Path) -> None:
    from rcrid_nodes.rawio import CpuWakeupLatency

    device = tmp_path / "cpu_dma_latency"  # a plain file stands in for the PM QoS device
    device.write_bytes(b"")
    with CpuWakeupLatency(25, device) as hold:
        assert hold.held and hold.reason == ""
        assert cpu_latency_limit(device) == 25  # the int32 the kernel reads
        fd = hold._fd  # noqa: SLF001 - the open descriptor is the request
        os.fstat(fd)
    assert not hold.held
    with pytest.raises(OSError):
        os.fstat(fd)  # closed: the kernel drops the request
    off = CpuWakeupLatency(-1, device)
    assert not off.acquire() and off.reason == "not requested"
    missing = CpuWakeupLatency(0, tmp_path / "none")
    assert not missing.acquire() and "cannot open" in missing.reason and not missing.held
    missing.release()  # nothing held: a no-op


def test_stale_shared_memory_segments_are_removed(tmp_path: Path) -> None:
    """A segment whose lock file nobody holds (its process died) is removed; a locked one
    (a live participant), a new one and other files are not."""
    import fcntl
    import time

    from rcrid_nodes.ros_env import remove_stale_shm_segments

    def segment(name: str, age_s: float, size: int = 8192) -> Path:
        (tmp_path / name).write_bytes(b"\x01" * size)
        lock = tmp_path / f"{name}_el"
        lock.write_bytes(b"")
        old = time.time() - age_s
        os.utime(lock, (old, old))
        return lock

    segment("fastrtps_00000000000000aa", 3600)  # dead owner
    live = segment("fastrtps_00000000000000bb", 3600)
    segment("fastrtps_00000000000000cc", 1)  # being created: too new to judge
    (tmp_path / "fastrtps_port7411").write_bytes(b"p")
    (tmp_path / "other_el").write_bytes(b"")
    with open(live, "ab") as held:
        fcntl.flock(held, fcntl.LOCK_EX)  # as the owner does while it lives
        done = remove_stale_shm_segments(tmp_path, min_age_s=60.0)
    assert done.segments == 1 and done.bytes_freed >= 8192, done
    left = sorted(p.name for p in tmp_path.iterdir())
    assert left == ["fastrtps_00000000000000bb", "fastrtps_00000000000000bb_el",
                    "fastrtps_00000000000000cc", "fastrtps_00000000000000cc_el",
                    "fastrtps_port7411", "other_el"], left


def test_a_killed_participant_leaves_a_segment_the_cleanup_removes(ros_env: dict[str, str]) -> None:
    """SIGKILL leaves a Fast DDS participant's 4 MiB segment in /dev/shm; the cleanup the
    plant node does when it starts removes it (and never a live participant's)."""
    import signal
    import time

    from rcrid_nodes.ros_env import SHM_DIR, remove_stale_shm_segments

    if not SHM_DIR.is_dir():
        pytest.skip(f"{SHM_DIR} missing")

    def segment_locks() -> set[str]:
        return {p.name for p in SHM_DIR.glob("fastrtps_*_el")
                if re.fullmatch(r"fastrtps_[0-9a-z]{16}_el", p.name)}

    before = segment_locks()
    code = ("import rclpy, time; rclpy.init(); n = rclpy.create_node('doomed'); "
            "print('UP', flush=True); time.sleep(60)")
    proc = subprocess.Popen([sys.executable, "-c", code], env=ros_env, stdout=subprocess.PIPE,
                            text=True)
    try:
        assert proc.stdout.readline().strip() == "UP"
        mine = segment_locks() - before
        assert len(mine) == 1, f"the participant created no (or several) segments: {mine}"
        remove_stale_shm_segments(min_age_s=0.0)
        assert mine <= segment_locks(), "a live participant's segment was removed"
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()
    time.sleep(0.2)
    assert mine <= segment_locks(), "SIGKILL left no segment (nothing to clean?)"
    done = remove_stale_shm_segments(min_age_s=0.0)
    assert done.segments >= 1 and done.bytes_freed >= 1 << 20, done
    lock = next(iter(mine))
    assert not (SHM_DIR / lock).exists() and not (SHM_DIR / lock[:-3]).exists(), lock
