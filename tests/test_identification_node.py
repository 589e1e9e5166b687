"""Identification node + player as processes: replayed results equal the offline ones.

The reference bag is written in the test session with BagWriter from the offline closed
loop of sim_plant (the block bag the rig records: /stage/block, /excitation/block), for a
mini plan of 9000 samples: two
identification experiments (r1_x, r1_y) and two validation experiments on another
operating condition. The player replays it at full speed to the identification node; a
third process collects the latched result topics. Everything published must equal
``pipeline.identify([read_bag(bag)])`` bit for bit: the node builds its ExperimentRecord
from the very bytes read_bag decodes (struct vs numpy decode of the same IEEE doubles), so
the pipeline gets identical inputs and runs the same code.
"""

from __future__ import annotations

import pickle
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from conftest import simulated_record

from rcrid_nodes.bag import read_bag, write_record
from rcrid_nodes.plan import load_plan
from rcrid_nodes.result_msgs import ARRAY_TOPICS, MODEL_TOPICS, SCALAR_TOPICS

VENV_BIN = Path(sys.executable).parent

MINI_PLAN = {
    "name": "mini",
    "description": "test plan: 2 identification + 2 validation experiments, 9000 samples",
    "sample_time": 0.0004,
    "period_samples": 500,
    "experiments": [
        {"name": f"id_{ch}", "purpose": "identification", "condition": "nominal", "excite": [ch],
         "signs": [1], "grid": {"type": "all", "f_min": 5.0, "f_max": 1000.0},
         "amplitude": {"type": "flat", "rms": 2.0}, "periods": 2, "transient_periods": 1, "seed": 1}
        for ch in ("r1_x", "r1_y")
    ] + [
        {"name": f"val_x_far_{ch}", "purpose": "validation", "condition": "x_far", "excite": [ch],
         "signs": [1], "period_samples": 1000, "grid": {"type": "odd", "f_min": 2.5, "f_max": 1000.0},
         "amplitude": {"type": "flat", "rms": 2.0}, "periods": 2, "transient_periods": 1, "seed": 2}
        for ch in ("r1_x", "r1_y")
    ],
}

#: Collects the latched result topics and every status; pickles (summary, arrays, statuses).
RESULT_SUBSCRIBER = r"""
import pickle, sys, time
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rcrid_nodes.qos import LATCHED_QOS
from rcrid_nodes import result_msgs
out, timeout = sys.argv[1], float(sys.argv[2])
rclpy.init()
node = rclpy.create_node("result_listener")
got, statuses = {}, []
for topic, msg_type in result_msgs.RESULT_TOPICS.items():
    node.create_subscription(msg_type, topic, lambda m, t=topic: got.__setitem__(t, m), LATCHED_QOS)
def on_status(m):
    s = m.status[0]
    if not statuses:
        print("SEEN", flush=True)  # the node is discovered: the test may start the player
    statuses.append((int.from_bytes(s.level, "little") if isinstance(s.level, bytes) else int(s.level),
                     {kv.key: kv.value for kv in s.values}, s.message))
node.create_subscription(DiagnosticArray, result_msgs.TOPIC_STATUS, on_status, LATCHED_QOS)
print("READY", flush=True)
deadline = time.monotonic() + timeout
def finished():
    return (len(got) == len(result_msgs.RESULT_TOPICS)
            or (statuses and statuses[-1][1].get("state") == "error"))
while not finished() and time.monotonic() < deadline:
    rclpy.spin_once(node, timeout_sec=0.1)
end = time.monotonic() + 1.0  # anything published after an error would show up here
while time.monotonic() < end:
    rclpy.spin_once(node, timeout_sec=0.1)
result = None
if len(got) == len(result_msgs.RESULT_TOPICS):
    result = result_msgs.messages_to_results(got)
with open(out, "wb") as fh:
    pickle.dump((result, sorted(got), statuses), fh)
node.destroy_node(); rclpy.try_shutdown()
"""


def write_reference_bag(bag_dir: Path, plan_path: Path, drop: tuple[str, int] | None = None) -> None:
    """Write the block bag the rig would record for ``plan_path``, from the offline closed loop.

    ``drop = (block topic, k)`` leaves the block holding sample ``k`` out (a lost message).
    """
    write_record(bag_dir, simulated_record(load_plan(plan_path)), skip={drop} if drop else (),
                 blocks=True)


@pytest.fixture(scope="module")
def reference_bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A short reference bag (mini plan, 9000 samples, 2 x 36 blocks + plan + controller)."""
    d = tmp_path_factory.mktemp("reference")
    plan_path = d / "mini_plan.yaml"
    plan_path.write_text(yaml.safe_dump(MINI_PLAN))
    write_reference_bag(d / "mini", plan_path)
    return d / "mini"


def _replay(bag: Path, tmp_path: Path, ros_env: dict[str, str], timeout: float = 300.0,
            rate: float = 0.0):
    """Run listener, identification node and player (``rate``: 0 = fastest); return their
    outcomes."""
    out = tmp_path / "listener.pkl"
    listener = subprocess.Popen([sys.executable, "-c", RESULT_SUBSCRIBER, str(out), str(timeout)],
                                env=ros_env, stdout=subprocess.PIPE, text=True)
    node = None
    try:
        assert listener.stdout.readline().strip() == "READY"
        node = subprocess.Popen(
            [str(VENV_BIN / "identification_node"), "--ros-args",
             "-p", f"results_dir:={tmp_path / 'live'}", "-p", f"source:={bag}", "-p", "exit_when_done:=true",
             "-p", "status_period:=0.2", "-p", "write_plots:=false"],
            env=ros_env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )
        assert listener.stdout.readline().strip() == "SEEN"
        player = subprocess.run(
            [str(VENV_BIN / "player_node"), "--ros-args", "-p", f"bag:={bag}", "-p", f"rate:={rate}",
             "-p", "wait_for_subscribers:=1"],
            env=ros_env, capture_output=True, text=True, timeout=120,
        )
        assert player.returncode == 0, player.stderr
        node_out, node_err = node.communicate(timeout=timeout)
        assert listener.wait(timeout=60) == 0
    finally:
        for p in (listener, node):
            if p is not None and p.poll() is None:
                p.kill()
    with out.open("rb") as fh:
        result, topics, statuses = pickle.load(fh)
    return node.returncode, node_err, result, topics, statuses


def test_replayed_results_equal_offline(reference_bag: Path, tmp_path: Path, ros_env: dict[str, str]) -> None:
    from rcrid_nodes.pipeline import identify
    from rcrid_nodes.results import Results

    offline = identify([read_bag(reference_bag)])
    code, err, result, _topics, statuses = _replay(reference_bag, tmp_path, ros_env)
    assert code == 0, err
    assert result is not None, f"no complete results; last status {statuses[-1] if statuses else None}"
    summary, arrays = result
    states = [s[1]["state"] for s in statuses]
    assert "collecting" in states and "identifying" in states and states[-1] == "done", states
    assert summary["complete"] is True
    # scalars: bit-equal
    for topic, key in SCALAR_TOPICS.items():
        assert summary[key] == offline.summary[key], topic
    for key in ("order", "n_lines", "plan", "criterion", "gamma_unfalsified"):
        if key in offline.summary:
            assert summary[key] == offline.summary[key], key
    # arrays and models: bit-equal (array_equal, NaN/inf in the same places)
    names = [k for k, _ in ARRAY_TOPICS.values()]
    names += [f"{m}_{x}" for m in MODEL_TOPICS.values() for x in "ABCD"]
    for name in names:
        want = np.asarray(offline.arrays[name])
        assert arrays[name].shape == want.shape, name
        np.testing.assert_array_equal(arrays[name], want, err_msg=name)
    # the files the node wrote hold the same numbers
    live = Results.load(tmp_path / "live")
    for name in names:
        np.testing.assert_array_equal(live.arrays[name], offline.arrays[name], err_msg=name)
    assert live.summary["gamma"] == offline.summary["gamma"]


def test_fit_during_the_run_gives_the_same_results(reference_bag: Path, tmp_path: Path,
                                                   ros_env: dict[str, str]) -> None:
    """Replayed at 2x real time (3.6 s of samples in 1.8 s): the node fits the nominal model
    once the identification experiments (the first 2000 samples) are in, while the
    validation experiments replay, and the identification after the last sample takes
    that fit (timings: 'fit (same data as before)'). Every number equals the offline one."""
    from rcrid_nodes.pipeline import identify
    from rcrid_nodes.results import Results

    offline = identify([read_bag(reference_bag)])
    code, err, result, _topics, _statuses = _replay(reference_bag, tmp_path, ros_env, rate=2.0)
    assert code == 0, err
    assert "fitting the nominal model while the validation experiments run" in err, err
    live = Results.load(tmp_path / "live")
    assert "fit (same data as before)" in live.summary["timings"], live.summary["timings"]
    assert "fit" not in live.summary["timings"], live.summary["timings"]
    for key in ("gamma", "J_nominal", "J_bound", "J_wc", "criterion", "order"):
        assert live.summary[key] == offline.summary[key], key
    for name, want in offline.arrays.items():
        np.testing.assert_array_equal(live.arrays[name], want, err_msg=name)


def test_lost_sample_is_an_error_and_nothing_is_published(tmp_path: Path, ros_env: dict[str, str]) -> None:
    plan_path = tmp_path / "plan.yaml"
    plan_path.write_text(yaml.safe_dump(MINI_PLAN))
    bag = tmp_path / "gap"
    write_reference_bag(bag, plan_path, drop=("/stage/block", 1234))
    code, err, result, topics, statuses = _replay(bag, tmp_path, ros_env, timeout=120)
    assert code == 1
    assert result is None and topics == [], f"results published despite the gap: {topics}"
    level, values, message = statuses[-1]
    assert level == 2 and values["state"] == "error"
    want = "/stage/block: samples 1000..1249 missing"
    assert want in message, message
    assert want in err, err


@pytest.mark.parametrize(("n", "ts"), [(1, 1e-3), (3, 1e-4)])
def test_result_messages_carry_n_by_n_results_and_their_sample_time(n: int, ts: float) -> None:
    """Results of an n x n set at any Ts survive the result topics bit for bit (no DDS)."""
    from rcrid_nodes.result_msgs import messages_to_results, multiarray_to_statespace, results_to_messages
    from rcrid_nodes.results import Results

    rng = np.random.default_rng([n, 7])
    nf, nx = 11, 2 * n + 1
    arrays: dict[str, np.ndarray] = {}
    for name in MODEL_TOPICS.values():
        arrays |= {f"{name}_A": rng.standard_normal((nx, nx)), f"{name}_B": rng.standard_normal((nx, n)),
                   f"{name}_C": rng.standard_normal((n, nx)), f"{name}_D": rng.standard_normal((n, n))}
    for key, labels in ARRAY_TOPICS.values():
        shape = [nf if lab == "frequency" else n for lab in labels]
        complex_ = key in ("P_nominal", "frf_P")
        a = rng.standard_normal(shape)
        arrays[key] = a + 1j * rng.standard_normal(shape) if complex_ else a
    summary = {"plan": "p", "gamma": 0.25, "J_nominal": 1.5, "J_bound": 1.75, "J_wc": 1.6,
               "sample_time": ts, "n_axes": n, "axes": [f"a{i}" for i in range(n)], "order": nx,
               "gamma_guaranteed": True, "informative": True, "warnings": []}
    messages = results_to_messages(Results(summary=summary, arrays=arrays))
    dims = {d.label: d.size for d in messages["/rcrid/bounds/alpha_elem"].layout.dim}
    assert dims == {"frequency": nf, "output": n, "input": n}
    *_, dt = multiarray_to_statespace(messages["/rcrid/model/P_hat"])
    assert dt == ts
    got_summary, got = messages_to_results(messages)
    assert got_summary["sample_time"] == ts and got_summary["gamma"] == 0.25
    assert set(got) == set(arrays)
    for key, want in arrays.items():
        assert got[key].shape == want.shape, key
        np.testing.assert_array_equal(got[key], want, err_msg=key)


def test_identification_node_does_not_import_the_cli(tmp_path: Path) -> None:
    """Structure (issue 11): the node reads its pipeline config through the library."""
    config = tmp_path / "pipeline.yaml"
    config.write_text("n_starts: 1\n")
    code = ("import sys\n"
            "from rcrid_nodes.nodes import identification_node as m\n"
            f"cfg = m._load_config({str(config)!r})\n"
            "assert cfg.n_starts == 1, cfg\n"
            "cli = sorted(k for k in sys.modules if k.startswith('rcrid_nodes.cli'))\n"
            "assert not cli, cli\n")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr


#: Publishes sensor_msgs/JointState on /stage/block (another rig's type) until killed.
WRONG_TYPE_PUBLISHER = r"""
import time
import rclpy
from sensor_msgs.msg import JointState
rclpy.init()
node = rclpy.create_node("old_tool")
pub = node.create_publisher(JointState, "/stage/block", 10)
while True:
    pub.publish(JointState())
    time.sleep(0.1)
"""


def test_a_block_topic_of_another_type_is_named(tmp_path: Path, ros_env: dict[str, str]) -> None:
    """A publisher of another type on a block topic: named error, not silence.

    DDS never matches a JointTrajectory subscription with a JointState publisher; the node
    sees the other type in the ROS graph and fails, naming it.
    """
    node = subprocess.Popen(
        [str(VENV_BIN / "identification_node"), "--ros-args", "-p", f"results_dir:={tmp_path / 'live'}",
         "-p", "exit_when_done:=true", "-p", "status_period:=0.2"],
        env=ros_env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    other = subprocess.Popen([sys.executable, "-c", WRONG_TYPE_PUBLISHER], env=ros_env,
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        _out, err = node.communicate(timeout=60)
    finally:
        for p in (node, other):
            if p.poll() is None:
                p.kill()
    assert node.returncode == 1, err
    assert "/stage/block is published as sensor_msgs/msg/JointState" in err, err
    assert "trajectory_msgs/msg/JointTrajectory" in err and "player_node" in err, err


def test_replayed_siso_1khz_results_equal_offline(tmp_path: Path, ros_env: dict[str, str]) -> None:
    """One axis at 1 kHz (a user plant file): the live results equal the offline ones."""
    from test_rig import PLANTS, SISO_PLAN

    from rcrid_nodes.controller import cexp
    from rcrid_nodes.pipeline import identify
    from rcrid_nodes.plan import plan_from_dict, plan_signal
    from rcrid_nodes.record import ExperimentRecord
    from sim_plant.model import simulate_closed_loop
    from sim_plant.plant_file import load_plant_file

    plan = plan_from_dict(SISO_PLAN)
    stage = load_plant_file(PLANTS / "siso_1khz.yaml")
    controller = cexp(2.0, 20.0, n_axes=1, sample_time=1e-3)
    r = plan_signal(plan)
    sim = simulate_closed_loop(controller, r, plan.conditions, stage.noise, stage=stage)
    bag = tmp_path / "siso"
    write_record(bag, ExperimentRecord(plan=plan, controller=controller, k=np.arange(r.shape[0]),
                                       y=sim["y"], u=sim["u"], r1=r[:, 1:], r2=r[:, :1],
                                       source="siso"))
    offline = identify([read_bag(bag)])
    code, err, result, _topics, statuses = _replay(bag, tmp_path, ros_env)
    assert code == 0, err
    assert result is not None, f"no complete results; last status {statuses[-1] if statuses else None}"
    summary, arrays = result
    assert summary["sample_time"] == 1e-3
    for key in SCALAR_TOPICS.values():
        assert summary[key] == offline.summary[key], key
    for key, _labels in ARRAY_TOPICS.values():
        assert arrays[key].shape == np.shape(offline.arrays[key]), key
        np.testing.assert_array_equal(arrays[key], offline.arrays[key], err_msg=key)
    assert arrays["P_nominal"].shape[1:] == (1, 1)
    A, B, C, D = (arrays[f"P_hat_{x}"] for x in "ABCD")
    assert B.shape[1] == C.shape[0] == 1
    np.testing.assert_array_equal(A, offline.arrays["P_hat_A"])
