"""The lockstep rig through real node processes over DDS (short plan, a few thousand samples).

- determinism and no loss: y, u, r1, r2 in the bag equal the independent offline closed-loop
  simulation (``sim_plant.model.simulate_closed_loop``) to 1e-9 relative, the blocks of
  both block topics cover the sample indices 0..N-1 once each, in order;
- the bag opens with rosbags' AnyReader and with mcap's reader, counts agree with
  metadata.yaml;
- faults: a node killed mid-run or stopped (stall) is named by the runner, which fails;
  bad parameters are refused by the node with the valid range in the message.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import warnings
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
import yaml
from conftest import _claim_domain, _release_domain

from rcrid_nodes.bag import iter_raw_messages, read_bag
from rcrid_nodes.cdr import block_span
from rcrid_nodes.errors import BagWarning
from rcrid_nodes.experiment import (
    ExperimentError,
    Progress,
    check_params_file,
    config_path,
    run_experiment,
)
from rcrid_nodes.lti import TS_NS
from rcrid_nodes.plan import load_plan, plan_signal
from rcrid_nodes.qos import RECORDED_TOPICS
from rcrid_nodes.topics import block_samples
from sim_plant.model import NoiseConfig, simulate_closed_loop

SHORT_PLAN = config_path("short_plan.yaml")
RIG_PARAMS = config_path("rig.yaml")


@pytest.fixture(scope="module")
def rig_run(tmp_path_factory: pytest.TempPathFactory):
    """One run of the short plan through the four node processes."""
    domain, lock = _claim_domain()
    try:
        bag = tmp_path_factory.mktemp("rig") / "bags" / "short"
        run = run_experiment(SHORT_PLAN, bag, domain_id=domain, stall_timeout=10.0)
    finally:
        _release_domain(domain, lock)
    assert run.ok, run.error
    return run


def _mcap_messages(bag: Path) -> dict[str, list[bytes]]:
    from mcap.reader import make_reader

    out: dict[str, list[bytes]] = {}
    with open(next(bag.glob("*.mcap")), "rb") as f:
        for _schema, channel, message in make_reader(f).iter_messages():
            out.setdefault(channel.topic, []).append(message.data)
    return out


def _block_indices(blocks: list[bytes], ts_ns: int = TS_NS) -> np.ndarray:
    """The sample indices the blocks cover, block after block (from their stamps and sizes)."""
    out = []
    for b in blocks:
        sec, nanosec, m = block_span(b)
        k0, rem = divmod(sec * 1_000_000_000 + nanosec, ts_ns)
        assert rem == 0, "stamp off the Ts grid"
        out.append(np.arange(k0, k0 + m))
    return np.concatenate(out) if out else np.zeros(0, int)


def test_bag_equals_offline_closed_loop(rig_run) -> None:
    rec = read_bag(rig_run.bag_dir)
    plan = load_plan(SHORT_PLAN)
    n = plan.total_samples
    assert rec.plan.to_json() == plan.to_json()
    np.testing.assert_array_equal(rec.k, np.arange(n))
    r = plan_signal(plan)
    np.testing.assert_array_equal(rec.r2, r[:, :2])
    np.testing.assert_array_equal(rec.r1, r[:, 2:])
    p = yaml.safe_load(RIG_PARAMS.read_text())["plant_node"]["ros__parameters"]
    noise = NoiseConfig(p["measurement_std"], p["disturbance_std"], p["seed"])
    truth = simulate_closed_loop(rec.controller, r, plan.conditions, noise)
    for name in ("y", "u"):
        got, want = getattr(rec, name), truth[name]
        scale = float(np.max(np.abs(want)))
        assert scale > 0, f"{name} is identically zero: the test would be vacuous"
        np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-9 * scale, err_msg=name)


def test_every_topic_contiguous(rig_run) -> None:
    n = load_plan(SHORT_PLAN).total_samples
    msgs = _mcap_messages(rig_run.bag_dir)
    assert set(msgs) == set(RECORDED_TOPICS)
    assert set(msgs) == {"/stage/block", "/excitation/block", "/experiment/plan",
                         "/controller/cexp"}  # docs/design.md, "Topics"
    for topic, data in msgs.items():
        if topic in ("/experiment/plan", "/controller/cexp"):
            assert len(data) == 1, topic
            continue
        assert len(data) == -(-n // block_samples(4e-4)), topic  # blocks of 250 samples
        np.testing.assert_array_equal(_block_indices(data), np.arange(n), err_msg=topic)


def test_bag_opens_with_rosbags_and_mcap(rig_run) -> None:
    from rosbags.highlevel import AnyReader

    meta = yaml.safe_load((rig_run.bag_dir / "metadata.yaml").read_text())
    info = meta["rosbag2_bagfile_information"]
    assert info["version"] == 9
    meta_counts = {t["topic_metadata"]["name"]: t["message_count"]
                   for t in info["topics_with_message_count"]}
    with AnyReader([rig_run.bag_dir]) as reader:
        rb_counts = Counter(conn.topic for conn, _t, _raw in reader.messages())
        # decode one message of every topic with rosbags' own deserializer
        seen = set()
        for conn, _t, raw in reader.messages():
            if conn.topic not in seen:
                reader.deserialize(raw, conn.msgtype)
                seen.add(conn.topic)
    mcap_counts = {t: len(v) for t, v in _mcap_messages(rig_run.bag_dir).items()}
    assert dict(rb_counts) == meta_counts == mcap_counts
    assert sum(meta_counts.values()) == info["message_count"]
    n = load_plan(SHORT_PLAN).total_samples
    assert meta_counts["/stage/block"] == -(-n // block_samples(4e-4))


#: The fault is injected after this many samples: past the end of the first experiment
#: (1000 samples) by more than a block of 250 samples in flight, so the bag always holds a
#: complete experiment; a SIGKILLed recorder also loses what it wrote since its last
#: flush (at most its status period, 0.5 s: up to ~2000 samples), so it is killed later.
FAULT_AT = 1500
FAULT_AT_RECORDER_KILLED = 4000


def _long_plan(tmp_path: Path) -> Path:
    """A plan long enough (82000 samples, 33 s of sim time: 9-13 s at the rig's 2.5-3.5 x
    real time) that a fault is injected mid-run, however late the first progress report.

    The first experiment (1000 samples: no transient period) ends before the fault; the
    second is long. The tests end the run with the fault, so its length costs nothing.
    """
    d = yaml.safe_load(SHORT_PLAN.read_text())
    d["experiments"][0]["transient_periods"] = 0
    d["experiments"][1]["periods"] = 149
    path = tmp_path / "long_plan.yaml"
    path.write_text(yaml.safe_dump(d))
    return path


NODES = ("plant_node", "controller_node", "excitation_node", "recorder_node")
SIGNALS = {"int": signal.SIGINT, "term": signal.SIGTERM, "kill": signal.SIGKILL}
#: Every node gets SIGINT and SIGKILL mid-experiment (issue 6 item 2); SIGTERM goes
#: through the same handler as SIGINT in every node (rawio.StopRequest), so it is run for
#: the recorder, whose finalisation it must not cut short (and for the runner itself in
#: test_rig_safety.test_interrupted_runner_leaves_an_analysable_bag).
_NODE_SIGNALS = [(node, name) for node in NODES for name in ("int", "kill")] + [
    ("recorder_node", "term")]
FAULTS = [
    *[(node, SIGNALS[name], f"{node} exited with status") for node, name in _NODE_SIGNALS],
    # a node that stops answering (SIGSTOP) is a stall, named within the stall timeout
    ("controller_node", signal.SIGSTOP, "controller_node stalled: no heartbeat"),
    ("plant_node", signal.SIGSTOP, "plant_node stalled: no heartbeat"),
]
FAULT_IDS = [f"{name}-{node.removesuffix('_node')}" for node, name in _NODE_SIGNALS] + [
    "stall-controller", "stall-plant"]


@pytest.mark.parametrize(("node", "sig", "expect"), FAULTS, ids=FAULT_IDS)
def test_runner_names_faulty_node(tmp_path: Path, ros_domain: int, node: str, sig: int,
                                  expect: str) -> None:
    hit: dict[str, int] = {}
    at = FAULT_AT_RECORDER_KILLED if (node, sig) == ("recorder_node", signal.SIGKILL) else FAULT_AT

    def inject(p: Progress) -> None:
        if not hit and p.done > at:
            hit["at"] = p.done
            os.kill(p.pids[node], sig)

    run = run_experiment(_long_plan(tmp_path), tmp_path / "bags" / "fault",
                         domain_id=ros_domain, stall_timeout=5.0, progress=inject)
    assert hit, f"the fault was never injected: ok={run.ok} error={run.error}"
    assert not run.ok
    assert expect in run.error, run.error
    assert run.samples_done < run.total_samples
    # every node process is gone afterwards
    assert all(code is not None for code in run.exit_codes.values()), run.exit_codes
    if sig in (signal.SIGINT, signal.SIGTERM):
        # issue 12 item 3: a node exits 0 on SIGINT / SIGTERM (as ROS 2 nodes do); the
        # runner still knows the run was cut short (no RCRID_DONE from it)
        assert run.exit_codes[node] == 0, run.exit_codes
        assert f"{node} exited with status 0" in run.error, run.error
    if node == "recorder_node" and sig != signal.SIGKILL:
        # SIGINT / SIGTERM: the recorder finalises its bag itself; complete and consistent
        # up to where it stopped (metadata counts equal the MCAP content, no index gap)
        from rcrid_nodes.bag import bag_info

        info = bag_info(run.bag_dir)
        assert (run.bag_dir / "metadata.yaml").is_file() and info["complete"]
        assert info["metadata_counts"] == {t: d["count"] for t, d in info["topics"].items()}
        k = _block_indices([b for _, _, b in iter_raw_messages(
            run.bag_dir, topics=["/stage/block"], allow_truncated=True)])
        assert k.size > 0 and np.array_equal(k, np.arange(k.size))
    elif node == "recorder_node":
        # SIGKILL: no summary, no metadata.yaml, but every completed chunk reads back
        with pytest.warns(UserWarning):
            ys = [m for m in iter_raw_messages(run.bag_dir / "fault_0.mcap",
                                               topics=["/stage/block"], allow_truncated=True)]
        assert len(ys) > 0
    else:
        # the recorder was stopped cleanly: the partial bag is complete and consistent
        assert (run.bag_dir / "metadata.yaml").is_file()
        assert run.final_status.get("final") is True
    # whatever stopped, the interrupted run is analysable (issue 10 item 4): every sample
    # topic cut to the common complete range, the first experiment complete in it
    if any(run.bag_dir.glob("*.mcap")):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", BagWarning)
            rec = read_bag(run.bag_dir, allow_truncated=True)
        n = rec.n_samples
        assert all(np.shape(getattr(rec, f)) == (n, 2) for f in ("y", "u", "r1", "r2"))
        first = rec.plan.experiments[0]
        assert first.stop_sample <= n < rec.plan.total_samples, (n, hit)


def _node(module: str, env: dict[str, str], *params: str) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-m", module, "--ros-args"]
    for p in params:
        cmd += ["-p", p]
    return subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=60)


def test_node_refuses_out_of_range_parameter(ros_env: dict[str, str]) -> None:
    res = _node("sim_plant.plant_node", ros_env, "disturbance_std:=-1.0")
    assert res.returncode == 2, res.stderr
    assert "plant_node" in res.stderr and "disturbance_std" in res.stderr
    assert "[0.0, 100.0]" in res.stderr


def test_node_refuses_unknown_parameter(ros_env: dict[str, str]) -> None:
    res = _node("rcrid_nodes.nodes.excitation_node", ros_env, "leed:=3")
    assert res.returncode == 2, res.stderr
    assert "unknown parameter(s) ['leed']" in res.stderr


def test_params_file_with_unknown_node_is_refused(tmp_path: Path) -> None:
    bad = tmp_path / "rig.yaml"
    bad.write_text("plant_nod:\n  ros__parameters:\n    seed: 1\n")
    with pytest.raises(ExperimentError, match=r"node names: unknown keys \['plant_nod'\]"):
        check_params_file(bad)
    check_params_file(RIG_PARAMS)  # the packaged one is fine


def test_launch_file_starts_the_same_four_nodes(repo_root: Path) -> None:
    """rig.launch.py cannot run without a ROS install; check what it would start."""
    import ast

    src = (repo_root / "rcrid_nodes" / "launch" / "rig.launch.py").read_text()
    tree = ast.parse(src)
    nodes = {}
    for call in ast.walk(tree):
        if isinstance(call, ast.Call) and getattr(call.func, "id", "") == "Node":
            kw = {k.arg: k.value.value for k in call.keywords
                  if isinstance(k.value, ast.Constant)}
            nodes[kw["executable"]] = kw["package"]
    assert nodes == {"recorder_node": "rcrid_nodes", "controller_node": "rcrid_nodes",
                     "excitation_node": "rcrid_nodes", "plant_node": "sim_plant"}
    for exe, pkg in nodes.items():
        setup = (repo_root / pkg / "setup.py").read_text()
        assert f"{exe} = " in setup, f"{exe} is not a console script of {pkg}"


def test_rig_launch_files_share_their_arguments(repo_root: Path) -> None:
    """rig.launch.py and experiment.launch.py declare the rig's arguments from one table."""
    from rcrid_nodes.launch_args import rig_argument_table

    table = rig_argument_table(repo_root / "rcrid_nodes" / "config", "b1")
    assert [name for name, _, _ in table] == ["plan_file", "params_file", "output_dir",
                                              "bag_name", "plant_file", "controller_file"]
    assert dict((n, d) for n, d, _ in table)["bag_name"] == "b1"
    assert Path(dict((n, d) for n, d, _ in table)["params_file"]).is_file()
    for launch in ("rig.launch.py", "experiment.launch.py"):
        src = (repo_root / "rcrid_nodes" / "launch" / launch).read_text()
        assert "rig_arguments(config)" in src, launch
        for name, _, _ in table:  # declared once, there, not again in the file
            assert f'DeclareLaunchArgument("{name}"' not in src, (launch, name)


def test_controller_node_refuses_controller_that_does_not_stabilise(tmp_path: Path,
                                                                    ros_env: dict[str, str]) -> None:
    from rcrid_nodes.controller import cexp, save_controller

    bad = tmp_path / "unstable.json"
    save_controller(-1.0 * cexp(), bad, name="sign error")
    res = _node("rcrid_nodes.nodes.controller_node", ros_env, f"controller_file:={bad}")
    assert res.returncode == 2, res.stderr
    assert "controller_file" in res.stderr and "does not stabilise the nominal model" in res.stderr


def test_node_started_without_the_runner_keeps_its_console_for_people(
        tmp_path: Path, ros_env: dict[str, str]) -> None:
    # issue 12 item 3: started by `ros2 run` / `ros2 launch` (no runner link), a node prints
    # no RCRID_* protocol lines, only ROS log lines; SIGINT ends it with status 0
    import subprocess
    import sys
    import time

    proc = subprocess.Popen([sys.executable, "-m", "rcrid_nodes.nodes.excitation_node",
                             "--ros-args", "-p", f"plan_file:={SHORT_PLAN}"], env=ros_env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    time.sleep(4.0)  # waiting for subscribers: heartbeats would be due every 0.5 s
    proc.send_signal(signal.SIGINT)
    out, _ = proc.communicate(timeout=30)
    assert proc.returncode == 0, out
    assert "RCRID_" not in out, out
    assert "stopped by SIGINT" in out and "[WARN]" in out, out


def test_publishers_wait_for_every_listener_the_graph_shows(ros_domain: int, monkeypatch) -> None:
    # issue 12 item 2: listeners are discovered, not counted by hand: while the ROS graph
    # shows a subscription that is not matched, RigPeers.count says 0 (not ready); one that
    # can never match (incompatible QoS) is given up on after LISTENER_GRACE, named
    import time

    import rclpy
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from std_msgs.msg import String

    from rcrid_nodes import rawio
    from rcrid_nodes.ros_env import ros_environment

    for key, value in ros_environment(ros_domain).items():
        monkeypatch.setenv(key, value)
    monkeypatch.delenv("RCRID_RUN_ID", raising=False)
    monkeypatch.setattr(rawio, "LISTENER_GRACE", 2.0)
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=ros_domain)
    try:
        talker = rclpy.create_node("talker", context=ctx)
        listener = rclpy.create_node("listener", context=ctx)
        best_effort = QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT)
        pub = talker.create_publisher(String, "/rcrid_test/t", best_effort)
        peers = rawio.RigPeers(talker)
        assert peers.count("/rcrid_test/t", pub.get_subscription_count()) == 0  # nobody
        # a reliable reader never matches a best-effort writer, but the graph shows it
        listener.create_subscription(String, "/rcrid_test/t", lambda m: None,
                                     QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
        deadline = time.monotonic() + 5.0
        while not talker.get_subscriptions_info_by_topic("/rcrid_test/t"):
            assert time.monotonic() < deadline, "the graph never showed the subscription"
            time.sleep(0.05)
        t0 = time.monotonic()
        while peers.count("/rcrid_test/t", pub.get_subscription_count()) == 0 and \
                not peers._gave_up:
            assert "1 of 1 subscriptions not matched" in peers.unmatched, peers.unmatched
            time.sleep(0.05)
        assert time.monotonic() - t0 >= 1.9  # waited the grace for it
        assert peers._gave_up == {"/rcrid_test/t"}
        # a compatible reader is matched and counted
        listener.create_subscription(String, "/rcrid_test/t", lambda m: None, best_effort)
        deadline = time.monotonic() + 5.0
        while pub.get_subscription_count() < 1:
            assert time.monotonic() < deadline, "never matched"
            time.sleep(0.05)
        assert peers.count("/rcrid_test/t", pub.get_subscription_count()) == 1
    finally:
        rclpy.try_shutdown(context=ctx)


def _plan(name: str, ts: float, axes: list[str], period: int, f_max: float,
          conditions: tuple[str, str]) -> dict:
    """Identification on ``conditions[0]``, validation on ``conditions[1]`` (a switch of the
    user's plant mid-run), one experiment per force channel, 2 + 1 transient periods."""
    return {
        "name": name, "sample_time": ts, "axes": axes, "period_samples": period,
        "experiments": [
            {"name": f"{purpose[:3]}_{cond}_r1{a}", "purpose": purpose, "condition": cond,
             "excite": [f"r1_{a}"], "signs": [1],
             "grid": {"type": "all", "f_min": 1.0 / (period * ts), "f_max": f_max},
             "amplitude": {"type": "flat", "rms": 0.5}, "periods": 2, "transient_periods": 1,
             "seed": seed}
            for purpose, cond, seed in (("identification", conditions[0], 1),
                                        ("validation", conditions[1], 2))
            for a in axes],
    }


#: One axis at 1 kHz (examples/plants/siso_1khz.yaml).
SISO_PLAN = _plan("siso_1khz", 1e-3, ["x"], 500, 400.0, ("nominal", "shifted"))
PLANTS = Path(__file__).resolve().parents[1] / "examples" / "plants"
#: (plant file or None = the wafer stage exported at 5 kHz, plan, Cexp mass [kg] and
#: crossover [Hz] for the plant): 1, 3 and 2 axes at 1, 10, 5 and 20 kHz.
USER_PLANTS = {
    "siso_1khz": (PLANTS / "siso_1khz.yaml", SISO_PLAN, 2.0, 20.0),
    "three_axis_10khz": (PLANTS / "three_axis_10khz.yaml",
                         _plan("three", 1e-4, ["x", "y", "z"], 400, 2000.0,
                               ("nominal", "shifted")), 10.0, 100.0),
    "wafer_5khz": (None, _plan("wafer_5khz", 2e-4, ["x", "y"], 500, 1000.0,
                               ("nominal", "x_far")), 20.0, 40.0),
    # the top of the 1-20 kHz range
    "wafer_20khz": (None, _plan("wafer_20khz", 5e-5, ["x", "y"], 1000, 4000.0,
                                ("nominal", "x_far")), 20.0, 40.0),
}


@pytest.mark.parametrize("name", list(USER_PLANTS))
def test_user_plant_file_in_the_rig_equals_offline(tmp_path: Path, ros_domain: int,
                                                   name: str) -> None:
    """A user plant file through the real rig gives the samples of the offline simulator.

    Done-when of issue 11 item 4, for 1 axis at 1 kHz, 3 axes at 10 kHz and the wafer
    stage written as a plant file at 5 kHz and 20 kHz: y, u equal ``simulate_closed_loop`` of the
    same plan, controller and plant to 1e-9, r1, r2 the plan's, stamps ``k * Ts``.
    """
    import dataclasses

    from rcrid_nodes.controller import cexp, save_controller
    from sim_plant.model import WAFER_STAGE
    from sim_plant.plant_file import load_plant_file, write_plant_file

    plant_file, plan_doc, mass, bandwidth = USER_PLANTS[name]
    if plant_file is None:  # the built-in stage at another rate, as a user would export it
        stage = dataclasses.replace(WAFER_STAGE, sample_time=plan_doc["sample_time"])
        plant_file = write_plant_file(stage, tmp_path / f"{name}.yaml")
    stage = load_plant_file(plant_file)
    plan_path = tmp_path / "plan.yaml"
    plan_path.write_text(yaml.safe_dump(plan_doc))
    plan = load_plan(plan_path)
    ts, n_axes = plan.sample_time, plan.n_axes
    controller = tmp_path / "c.json"
    save_controller(cexp(mass, bandwidth, n_axes=n_axes, sample_time=ts), controller,
                    name=f"Cexp {name}")
    params = yaml.safe_load(RIG_PARAMS.read_text())
    params["controller_node"]["ros__parameters"]["nominal_mass"] = mass  # the plant's
    params_file = tmp_path / "rig.yaml"
    params_file.write_text(yaml.safe_dump(params))
    run = run_experiment(plan_path, tmp_path / "bags" / name, domain_id=ros_domain,
                         params_file=params_file, stall_timeout=10.0, plant_file=plant_file,
                         controller_file=controller)
    assert run.ok, run.error
    assert run.sample_time == ts and run.rtf > 0
    rec = read_bag(run.bag_dir)
    assert rec.plan.to_json() == plan.to_json() and rec.plan.axes == stage.axes
    n = plan.total_samples
    r = plan_signal(plan)
    assert r.shape == (n, 2 * n_axes)
    np.testing.assert_array_equal(rec.r2, r[:, :n_axes])
    np.testing.assert_array_equal(rec.r1, r[:, n_axes:])
    seed = params["plant_node"]["ros__parameters"]["seed"]
    levels = stage.noise or NoiseConfig(params["plant_node"]["ros__parameters"]["measurement_std"],
                                        params["plant_node"]["ros__parameters"]["disturbance_std"])
    noise = NoiseConfig(levels.measurement_std, levels.disturbance_std, seed)
    truth = simulate_closed_loop(rec.controller, r, plan.conditions, noise, stage=stage)
    for field in ("y", "u"):
        got, want = getattr(rec, field), truth[field]
        assert got.shape == want.shape == (n, n_axes), field
        scale = float(np.max(np.abs(want)))
        assert scale > 0, f"{field} is identically zero: the test would be vacuous"
        np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-9 * scale, err_msg=field)
    ts_ns = round(ts * 1e9)
    msgs = _mcap_messages(run.bag_dir)
    for topic in ("/stage/block", "/excitation/block"):  # blocks of 0.1 s at every Ts
        assert len(msgs[topic]) == -(-n // block_samples(ts)), topic
        np.testing.assert_array_equal(_block_indices(msgs[topic], ts_ns), np.arange(n),
                                      err_msg=topic)


def test_plant_that_does_not_fit_the_plan_is_refused() -> None:
    """The plant's Ts and axes must be the plan's: named errors with both values."""
    from sim_plant.model import WAFER_STAGE
    from sim_plant.plant_file import load_plant_file
    from sim_plant.plant_node import PlantMismatchError, check_stage_fits

    siso = load_plant_file(PLANTS / "siso_1khz.yaml")
    short = load_plan(SHORT_PLAN)  # 2.5 kHz, axes x, y
    with pytest.raises(PlantMismatchError, match=r"'siso_1khz.yaml' has 0\.001 s .* the plan "
                       r"'short' has 0\.0004 s"):
        check_stage_fits(siso, short, "plant_file 'siso_1khz.yaml'")
    d = dict(SISO_PLAN, axes=["a"],
             experiments=[dict(e, excite=["r1_a"]) for e in SISO_PLAN["experiments"]])
    from rcrid_nodes.plan import plan_from_dict

    with pytest.raises(PlantMismatchError, match=r"axes \['x'\] but the plan 'siso_1khz' has \['a'\]"):
        check_stage_fits(siso, plan_from_dict(d), "plant_file 'siso_1khz.yaml'")
    check_stage_fits(siso, plan_from_dict(SISO_PLAN), "plant_file")  # fits
    check_stage_fits(WAFER_STAGE, short, "the built-in wafer stage")


def test_runner_names_a_plant_file_at_another_sample_time(tmp_path: Path, ros_domain: int) -> None:
    """A 1 kHz plant file with the 2.5 kHz short plan: the plant node refuses it, named.

    Without a controller file the runner warns that Cexp is the rigid-body design of
    ``nominal_mass``, not one for the plant file."""
    import io

    log = io.StringIO()
    run = run_experiment(SHORT_PLAN, tmp_path / "bags" / "mismatch", domain_id=ros_domain,
                         stall_timeout=5.0, plant_file=PLANTS / "siso_1khz.yaml", log=log)
    assert ("warning: a plant file but no controller: the controller node runs Cexp designed "
            "for a rigid body of nominal_mass = 20.0 kg per axis, not for siso_1khz.yaml"
            in log.getvalue()), log.getvalue()
    assert not run.ok
    assert "plant_node exited with status 2" in run.error, run.error
    assert "has 0.001 s (1000 Hz), the plan 'short' has 0.0004 s (2500 Hz)" in run.error, run.error


def test_rcrid_experiment_refuses_a_missing_plant_file(tmp_path: Path) -> None:
    rcrid = Path(sys.executable).with_name("rcrid")
    res = subprocess.run([str(rcrid), "experiment", "--plant-file", str(tmp_path / "nope.yaml"),
                          "--output-dir", str(tmp_path), "--bag-name", "b"],
                         capture_output=True, text=True, timeout=60)
    assert res.returncode == 2, res.stderr
    assert f"plant file not found: {tmp_path / 'nope.yaml'}" in res.stderr
    assert not (tmp_path / "b").exists()
