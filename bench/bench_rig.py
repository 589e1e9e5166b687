"""Lockstep rig benchmark: full-rig RTF beside the bare two-process ping-pong ceiling.

Rows (all measured in this run, same transport, same raw WaitSet loop as the nodes):

- ``pingpong``: two processes, serialized JointState (two axes, the rig's sample message)
  ping -> pong -> ping, nothing else on
  the graph: the ceiling of a lockstep loop in rclpy on this machine; once with the
  system's idle states as they are, once with the CPU wake-up latency limited to 0 us
  while it runs (``rawio.CpuWakeupLatency``, what the plant node holds by default,
  parameter ``wakeup_latency_us``);
- ``pingpong+recorder``: the same with a recorder process subscribed to both topics;
- ``rig``: plant, controller, excitation and recorder as separate processes, free running,
  ``rcrid_nodes.experiment.run_experiment`` on a 10000-sample plan, without and with the
  plant's depth-two pipeline (``y[k+1]`` sent before ``u[k]`` arrives), and with a live
  identification node listening (the common case, ``make demo``), the last also with
  ``wakeup_latency_us: -1`` (no limit: the lever's share). Per sample the loop
  carries two deliveries (``/stage/y`` plant -> controller, ``/stage/u`` back), like the
  ping-pong; everything else moves in blocks of B = 250 samples (docs/design.md, "Topics"):
  ``/excitation/block`` to controller, recorder and identification, ``/stage/block`` to
  recorder, excitation and identification, i.e. 2 + 6/B deliveries per sample;
- ``rig, user plant``: the same rig with a user plant file (``plant_file``) and a Cexp for
  it: one axis at 1 kHz and three axes at 10 kHz (``examples/plants``), samples per second
  (the Python lockstep loop's rate hardly depends on ``n`` or ``Ts``);
- ``bagwriter``: BagWriter.write of pre-serialized messages in one process (no DDS);
- ``recorder in rig``: block messages the recorder wrote per second during the rig run;
- where the time goes: CPU of every node process per sample [us], for the rig runs.

Usage: ``python -m bench rig`` (or ``python -m bench.bench_rig``).
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml

# `python -m bench` puts the repository root first on sys.path, where the ament package
# directory rcrid_nodes/ (no __init__.py) shadows the installed package as a namespace
# package and importlib.resources then looks for the DDS profile in the wrong place.
_ROOT = str(Path(__file__).resolve().parents[1])
sys.path[:] = [p for p in sys.path if p not in ("", ".", _ROOT)]
if "rcrid_nodes" in sys.modules and getattr(sys.modules["rcrid_nodes"], "__file__", None) is None:
    del sys.modules["rcrid_nodes"]


ROUND_TRIPS = 6000
TARGET_RTF = 1.3
#: Issue 12 item 5: recorder and a live identification node listening.
TARGET_RTF_LISTENING = 1.5

#: The rig's sample message of the benchmark: JointState of the two default axes.
PING_AXES = ("x", "y")

BENCH_PLAN = {
    "name": "bench",
    "sample_time": 0.0004,
    "period_samples": 2500,
    "experiments": [{
        "name": "id_r1x", "purpose": "identification", "condition": "nominal",
        "excite": ["r1_x"], "signs": [1], "grid": {"type": "all", "f_min": 1.0, "f_max": 1000.0},
        "amplitude": {"type": "flat", "rms": 2.0}, "periods": 3, "transient_periods": 1,
        "seed": 1,
    }],
}
#: Samples per second of :data:`BENCH_PLAN` (the real-time factor's reference).
_FS = 1.0 / BENCH_PLAN["sample_time"]


def _role(role: str, n: int, out: str = "") -> None:
    """One process of the ping-pong (run as ``python -m bench.bench_rig ROLE N [DIR]``)."""
    import rclpy
    from rclpy.duration import Duration
    from rclpy.node import Node
    from sensor_msgs.msg import JointState

    from rcrid_nodes.cdr import JointStateLayout
    from rcrid_nodes.qos import EXPERIMENT_QOS
    from rcrid_nodes.rawio import CpuWakeupLatency, RawLoop, tight_timer_slack

    if os.environ.get("BENCH_TIMER_SLACK", "1") == "1":
        tight_timer_slack()  # as every rig node (rawio.node_main): the same transport cost
    rclpy.init()
    node = Node(f"bench_{role}")
    loop = RawLoop(node)
    state = {"k": -1, "count": 0}
    if role == "rec":
        from rcrid_nodes.bag import BagWriter

        writer = BagWriter(Path(out), {"/bench/ping": "sensor_msgs/msg/JointState",
                                       "/bench/pong": "sensor_msgs/msg/JointState"})

        def record(topic: str):  # noqa: ANN202
            def on_msg(raw: bytes) -> None:
                writer.write(topic, state["count"], raw)
                state["count"] += 1
            return on_msg

        for topic in ("/bench/ping", "/bench/pong"):
            loop.subscribe(JointState, topic, EXPERIMENT_QOS, record(topic))
        while state["count"] < 2 * n:
            loop.spin_once(0.1)
        writer.close()
        return
    mine, other = ("/bench/ping", "/bench/pong") if role == "ping" else ("/bench/pong",
                                                                        "/bench/ping")
    pub = node.create_publisher(JointState, mine, EXPERIMENT_QOS)
    layout = JointStateLayout(PING_AXES, "position")
    zeros = (0.0,) * len(PING_AXES)

    def on_other(raw: bytes) -> None:
        k = layout.decode(raw)[0]
        state["k"] = k
        if role == "pong":
            pub.publish(layout.encode(k, zeros))

    sub = loop.subscribe(JointState, other, EXPERIMENT_QOS, on_other)
    want = int(os.environ.get("BENCH_SUBSCRIBERS", "1"))
    while pub.get_subscription_count() < want or sub.get_publisher_count() < 1:
        loop.spin_once(0.02)
    if role == "pong":
        while state["k"] < n - 1:
            loop.spin_once(0.1)
        pub.wait_for_all_acked(Duration(seconds=5))
        return
    time.sleep(0.5)  # let the peer finish its own matching
    with CpuWakeupLatency(int(os.environ.get("BENCH_WAKEUP_LATENCY", "-1"))) as hold:
        if hold.reason and hold.limit_us >= 0:
            print(f"(wake-up latency not limited: {hold.reason})", file=sys.stderr)
        t0 = time.perf_counter()
        for k in range(n):
            pub.publish(layout.encode(k, zeros))
            while state["k"] < k:
                loop.spin_once(1.0)
        dt = time.perf_counter() - t0
    pub.wait_for_all_acked(Duration(seconds=5))
    print(f"RATE {n / dt}", flush=True)


def pingpong(with_recorder: bool, domain_id: int, wakeup_latency_us: int = -1) -> float:
    """Round trips per second of the two-process ping-pong (optionally with a recorder).

    ``wakeup_latency_us``: the CPU wake-up latency limit the ping holds while it measures
    (negative: none, the system's idle states as they are).
    """
    from rcrid_nodes.ros_env import ros_environment

    env = ros_environment(domain_id)
    env["BENCH_SUBSCRIBERS"] = "2" if with_recorder else "1"
    env["BENCH_WAKEUP_LATENCY"] = str(wakeup_latency_us)
    cmd = [sys.executable, "-m", "bench.bench_rig"]
    cwd = Path(__file__).resolve().parents[1]
    with tempfile.TemporaryDirectory() as tmp:
        procs = []
        if with_recorder:
            procs.append(subprocess.Popen([*cmd, "rec", str(ROUND_TRIPS), f"{tmp}/pp"], env=env,
                                          cwd=cwd))
        procs.append(subprocess.Popen([*cmd, "pong", str(ROUND_TRIPS)], env=env, cwd=cwd))
        ping = subprocess.run([*cmd, "ping", str(ROUND_TRIPS)], env=env, cwd=cwd,
                              capture_output=True, text=True, timeout=120)
        for p in procs:
            p.wait(30)
    rate = [ln for ln in ping.stdout.splitlines() if ln.startswith("RATE ")]
    if not rate:
        raise RuntimeError(f"ping-pong failed: {ping.stderr[-800:]}")
    return float(rate[0].split()[1])


def bagwriter_rate(n: int = 100_000) -> float:
    """Messages per second of BagWriter.write with pre-serialized 2-axis JointState messages."""
    from rcrid_nodes.bag import BagWriter
    from rcrid_nodes.cdr import JointStateLayout

    layout = JointStateLayout(PING_AXES, "position")
    msgs = [layout.encode(k, (1.0, 2.0)) for k in range(n)]
    with tempfile.TemporaryDirectory() as tmp:
        w = BagWriter(Path(tmp) / "b", {"/stage/y": "sensor_msgs/msg/JointState"})
        t0 = time.perf_counter()
        for k, m in enumerate(msgs):
            w.write("/stage/y", k * 400_000, m)
        w.close()
        return n / (time.perf_counter() - t0)


def _cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _machine_busy() -> tuple[float, float]:
    """(busy, total) jiffies of all cores from /proc/stat."""
    v = [int(x) for x in Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:]]
    idle = v[3] + v[4]
    return sum(v) - idle, sum(v)


def rig(domain_id: int, pipeline: bool = True, identification: bool = False,
        wakeup_latency_us: int = 0) -> tuple[float, float, int, dict[str, float], float]:
    """RTF, recorder block messages/s, samples, CPU share per node and machine load.

    ``pipeline``: the plant's depth-two pipeline (``pipeline`` parameter); ``identification``:
    a live identification node listens (started first, discovered by the rig);
    ``wakeup_latency_us``: the plant's parameter (0 as in rig.yaml; -1 no limit).
    """
    from rcrid_nodes.experiment import Progress, config_path, run_experiment
    from rcrid_nodes.ros_env import ros_environment

    marks: list[tuple[float, dict[str, float], tuple[float, float]]] = []

    def sample(p: Progress) -> None:
        try:
            marks.append((time.monotonic(), {n: _cpu_seconds(pid)
                                             for n, pid in {**p.pids, **pids}.items()},
                          _machine_busy()))
        except OSError:
            pass

    with tempfile.TemporaryDirectory() as tmp:
        plan = Path(tmp) / "bench_plan.yaml"
        plan.write_text(yaml.safe_dump(BENCH_PLAN))
        params = Path(tmp) / "rig.yaml"
        doc = yaml.safe_load(config_path("rig.yaml").read_text())
        doc["plant_node"]["ros__parameters"]["pipeline"] = pipeline
        doc["plant_node"]["ros__parameters"]["wakeup_latency_us"] = wakeup_latency_us
        params.write_text(yaml.safe_dump(doc))
        listener = None
        pids: dict[str, int] = {}
        if identification:
            listener = subprocess.Popen(
                [str(Path(sys.executable).with_name("identification_node")), "--ros-args",
                 "-p", "results_dir:=''", "-p", "write_plots:=false"],
                env=ros_environment(domain_id), stdout=subprocess.PIPE,
                stderr=subprocess.STDOUT, text=True)
            for line in listener.stdout:  # subscribed: the rig will wait for it
                if "listening on" in line:
                    break
            pids["identification"] = listener.pid
        try:
            run = run_experiment(plan, Path(tmp) / "bags" / "bench", domain_id=domain_id,
                                 params_file=params, progress=sample)
        finally:
            if listener is not None:
                listener.kill()
                listener.wait()
        if not run.ok:
            raise RuntimeError(run.error)
        from rcrid_nodes.topics import block_samples

        blocks = -(-run.samples_done // block_samples(BENCH_PLAN["sample_time"]))
        written = 2 * blocks + 2  # the two block topics, plan, controller
    cpu: dict[str, float] = {}
    load = float("nan")
    if len(marks) >= 3:
        (t1, c1, m1), (t2, c2, m2) = marks[1], marks[-1]
        cpu = {n: (c2[n] - c1[n]) / (t2 - t1) for n in c1}
        load = (m2[0] - m1[0]) / max(m2[1] - m1[1], 1) * (os.cpu_count() or 1)
    return run.rtf, written / run.wall_time, run.samples_done, cpu, load


#: User plants of the benchmark: (plant file, Cexp mass [kg], crossover [Hz], period).
USER_PLANTS = {"siso_1khz": ("siso_1khz.yaml", 2.0, 20.0, 500),
               "three_axis_10khz": ("three_axis_10khz.yaml", 10.0, 100.0, 2000)}


def rig_user_plant(domain_id: int, name: str) -> tuple[float, float, int, int, float]:
    """Samples per second, RTF, samples, axes and Ts of the rig with a user plant file."""
    from rcrid_nodes.controller import cexp, save_controller
    from rcrid_nodes.experiment import config_path, run_experiment
    from sim_plant.plant_file import load_plant_file

    file, mass, bandwidth, period = USER_PLANTS[name]
    plant_file = Path(__file__).resolve().parents[1] / "examples" / "plants" / file
    stage = load_plant_file(plant_file)
    ts = stage.sample_time
    plan = {"name": name, "sample_time": ts, "axes": list(stage.axes), "period_samples": period,
            "experiments": [{
                "name": f"id_r1_{a}", "purpose": "identification", "condition": "nominal",
                "excite": [f"r1_{a}"], "signs": [1],
                "grid": {"type": "all", "f_min": 1.0 / (period * ts), "f_max": 0.4 / ts},
                "amplitude": {"type": "flat", "rms": 0.5}, "periods": 4,
                "transient_periods": 1, "seed": 1} for a in stage.axes]}
    with tempfile.TemporaryDirectory() as tmp:
        plan_path = Path(tmp) / "plan.yaml"
        plan_path.write_text(yaml.safe_dump(plan))
        controller = Path(tmp) / "c.json"
        save_controller(cexp(mass, bandwidth, n_axes=len(stage.axes), sample_time=ts), controller)
        params = Path(tmp) / "rig.yaml"
        doc = yaml.safe_load(config_path("rig.yaml").read_text())
        doc["controller_node"]["ros__parameters"]["nominal_mass"] = mass
        params.write_text(yaml.safe_dump(doc))
        run = run_experiment(plan_path, Path(tmp) / "bags" / name, domain_id=domain_id,
                             params_file=params, plant_file=plant_file,
                             controller_file=controller)
    if not run.ok:
        raise RuntimeError(run.error)
    return run.rtf / ts, run.rtf, run.samples_done, len(stage.axes), ts


def main() -> None:
    """Print the benchmark table."""
    domain = 90 + os.getpid() % 10
    from rcrid_nodes.rawio import CpuWakeupLatency

    probe = CpuWakeupLatency(0)
    if not probe.acquire():
        print(f"note: {probe.reason}: the rows 'wake-up latency 0' run without the limit")
    probe.release()
    bare = pingpong(False, domain)
    bare_limited = pingpong(False, domain, wakeup_latency_us=0)
    with_rec = pingpong(True, domain, wakeup_latency_us=0)
    rtf_serial, _, _, cpu_serial, _ = rig(domain, pipeline=False)
    rtf_ident, _, _, cpu_ident, load_ident = rig(domain, pipeline=True, identification=True)
    rtf_ident_free, _, _, _, _ = rig(domain, pipeline=True, identification=True,
                                     wakeup_latency_us=-1)
    rtf, rec_rate, n, cpu, load = rig(domain)
    users = {name: rig_user_plant(domain, name) for name in USER_PLANTS}
    writer = bagwriter_rate()
    cores = os.cpu_count() or 1
    rows = [
        ("pingpong (2 processes, raw + WaitSet)", f"{bare:8.0f} /s", f"RTF ceiling {bare / _FS:.2f}"),
        ("pingpong, wake-up latency 0", f"{bare_limited:8.0f} /s",
         f"RTF ceiling {bare_limited / _FS:.2f} ({bare_limited / bare:.2f} x)"),
        ("pingpong + recorder, wake-up latency 0", f"{with_rec:8.0f} /s",
         f"RTF ceiling {with_rec / _FS:.2f}"),
        (f"rig, 4 processes, {n} samples, no pipeline", f"{rtf_serial * _FS:8.0f} /s",
         f"RTF {rtf_serial:.2f}"),
        (f"rig, 4 processes, {n} samples, pipeline 2", f"{rtf * _FS:8.0f} /s",
         f"RTF {rtf:.2f} ({rtf / rtf_serial:.2f} x no pipeline)"),
        ("rig + live identification, pipeline 2", f"{rtf_ident * _FS:8.0f} /s",
         f"RTF {rtf_ident:.2f}; target >= {TARGET_RTF_LISTENING}: "
         f"{'met' if rtf_ident >= TARGET_RTF_LISTENING else 'NOT met'}; "
         f"{rtf_ident / max(bare_limited / _FS, 1e-9):.2f} x its ceiling"),
        ("rig + live identification, no latency limit", f"{rtf_ident_free * _FS:8.0f} /s",
         f"RTF {rtf_ident_free:.2f} (the limit: {rtf_ident / max(rtf_ident_free, 1e-9):.2f} x)"),
        *((f"rig, user plant {name}, {s} samples", f"{rate:8.0f} /s",
           f"RTF {r:.2f} ({k} axes at {1e-3 / ts:g} kHz)")
          for name, (rate, r, s, k, ts) in users.items()),
        ("recorder in rig (2 block topics + 2)", f"{rec_rate:8.1f} msg/s", ""),
        ("BagWriter.write, no DDS", f"{writer:8.0f} msg/s", ""),
    ]
    print(f"{'measurement':42s} {'rate':>14s}  note")
    for name, rate, note in rows:
        print(f"{name:42s} {rate:>14s}  {note}")
    if cpu:
        shares = ", ".join(f"{k.removesuffix('_node')} {100 * v:.0f} %" for k, v in cpu.items())
        print(f"CPU during the rig run: {shares}; all processes on the machine "
              f"{load:.2f} of {cores} cores busy")
    for label, r, shares in (("no pipeline", rtf_serial, cpu_serial), ("pipeline 2", rtf, cpu),
                             ("+ live identification", rtf_ident, cpu_ident)):
        if shares and r > 0:  # CPU seconds per second / samples per second
            per = ", ".join(f"{k.removesuffix('_node')} {1e6 * v / (r * _FS):.0f}"
                            for k, v in shares.items())
            print(f"CPU per sample [us], rig {label}: {per} (total "
                  f"{1e6 * sum(shares.values()) / (r * _FS):.0f}; wall {1e6 / (r * _FS):.0f})")
    if load_ident == load_ident:
        print(f"machine load during the run with identification: {load_ident:.2f} of {cores} cores")
    print(f"rig / ping-pong at the same wake-up latency: {rtf * _FS / bare_limited:.2f}; "
          f"target RTF >= {TARGET_RTF}: "
          f"{'met' if rtf >= TARGET_RTF else 'NOT met'}")
    if rtf < TARGET_RTF:
        saturated = load > 0.9 * cores
        print("limit: " + (
            f"the {cores} cores are saturated ({load:.2f} busy), partly by processes outside "
            "the rig: the four rig processes and their DDS threads wait for a core on every "
            "sample" if saturated else
            "latency, not CPU: each sample is one plant -> controller -> plant round trip "
            "through DDS (2 deliveries per sample, as the ping-pong, plus 6 per block of "
            "250 samples)"))
        if bare_limited / _FS < TARGET_RTF:
            print(f"the ping-pong itself ({bare_limited / _FS:.2f}) is below the target on this "
                  "machine now: the rig cannot beat its ceiling")


if __name__ == "__main__":
    if len(sys.argv) >= 3:
        _role(sys.argv[1], int(sys.argv[2]), *sys.argv[3:])
    else:
        main()
