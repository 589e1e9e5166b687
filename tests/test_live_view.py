"""Live view: a Foxglove WebSocket client sees the run as the bag holds it (issue 12 item 4).

The identification node serves the live view (``live_view:=true``, port 0) while the player
replays the mini reference bag. A client speaking the Foxglove WebSocket protocol
(subprotocol ``foxglove.sdk.v1``, ``subscribe`` op, binary message frames: opcode 1,
subscription id, log time, JSON payload) subscribes to every channel before the replay
starts; what it receives is checked against the bag, the offline FRF and the results the
node wrote. The server's sockets are checked with ``ss``: TCP on 127.0.0.1 only.
"""

from __future__ import annotations

import json
import re
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from conftest import simulated_record
from test_dds_loopback import non_loopback, sockets_by_pid
from test_identification_node import MINI_PLAN

from rcrid_nodes.bag import read_bag, write_record
from rcrid_nodes.frf import closed_loop_frf
from rcrid_nodes.live_view import CHANNELS, DEFAULT_DECIMATION, LiveView
from rcrid_nodes.plan import load_plan
from rcrid_nodes.results import Results

websockets_sync = pytest.importorskip("websockets.sync.client")
VENV_BIN = Path(sys.executable).parent
_URL = re.compile(r"live view: (ws://127\.0\.0\.1:(\d+))")


class FoxgloveClient:
    """Minimal Foxglove WebSocket protocol client: subscribes to every advertised channel and
    collects ``(topic, log_time_ns, payload)`` of each message frame in a thread."""

    def __init__(self, url: str) -> None:
        self.ws = websockets_sync.connect(url, subprotocols=["foxglove.sdk.v1"],
                                          open_timeout=10).__enter__()
        self.topics: dict[int, str] = {}
        self.messages: list[tuple[str, int, dict]] = []
        deadline = time.monotonic() + 10
        while len(self.topics) < len(CHANNELS) and time.monotonic() < deadline:
            msg = self.ws.recv(timeout=5)
            if isinstance(msg, str) and json.loads(msg)["op"] == "advertise":
                for c in json.loads(msg)["channels"]:
                    assert c["encoding"] == "json" and c["schemaEncoding"] == "jsonschema"
                    self.topics[c["id"]] = c["topic"]
        assert sorted(self.topics.values()) == sorted(CHANNELS)
        self.sub_topic = dict(enumerate(self.topics.values(), start=1))
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": [
            {"id": sid, "channelId": cid} for sid, cid in enumerate(self.topics, start=1)]}))
        self.thread = threading.Thread(target=self._receive, daemon=True)
        self.thread.start()

    def _receive(self) -> None:
        try:
            for msg in self.ws:
                if isinstance(msg, bytes) and msg[0] == 1:
                    sid, log_time = struct.unpack_from("<IQ", msg, 1)
                    self.messages.append((self.sub_topic[sid], log_time, json.loads(msg[13:])))
        except Exception:  # connection closed when the node exits
            return

    def on(self, topic: str) -> list[tuple[int, dict]]:
        """Messages received on ``topic``: ``(log_time_ns, payload)``."""
        return [(t, m) for top, t, m in self.messages if top == topic]


def test_live_view_streams_the_run_as_recorded(tmp_path: Path, ros_env: dict[str, str]) -> None:
    plan_path = tmp_path / "mini_plan.yaml"
    plan_path.write_text(yaml.safe_dump(MINI_PLAN))
    bag = tmp_path / "mini"
    write_record(bag, simulated_record(load_plan(plan_path)))
    node = subprocess.Popen(
        [str(VENV_BIN / "identification_node"), "--ros-args",
         "-p", f"results_dir:={tmp_path / 'live'}", "-p", f"source:={bag}",
         "-p", "exit_when_done:=true", "-p", "write_plots:=false",
         "-p", "live_view:=true", "-p", "live_view_port:=0"],
        env=ros_env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        url = port = None
        lines: list[str] = []
        for line in node.stderr:
            lines.append(line)
            m = _URL.search(line)
            if m:
                url, port = m.group(1), int(m.group(2))
                break
        assert url, "".join(lines)
        threading.Thread(target=lambda: [lines.append(x) for x in node.stderr], daemon=True).start()
        # the server listens on 127.0.0.1 only
        tcp = sockets_by_pid("t").get(node.pid, [])
        assert f"127.0.0.1:{port}" in tcp and not non_loopback(tcp), tcp
        client = FoxgloveClient(url)
        player = subprocess.run(
            [str(VENV_BIN / "player_node"), "--ros-args", "-p", f"bag:={bag}", "-p", "rate:=0.0",
             "-p", "wait_for_subscribers:=1"],
            env=ros_env, capture_output=True, text=True, timeout=120)
        assert player.returncode == 0, player.stderr
        assert node.wait(timeout=300) == 0, "".join(lines)
        client.thread.join(timeout=10)
    finally:
        if node.poll() is None:
            node.kill()
    record = read_bag(bag)
    plan = record.plan
    # every decimated sample of every signal, exactly the recorded values, at t = k Ts
    for topic, field in (("/live/stage/y", "y"), ("/live/stage/u", "u"),
                         ("/live/excitation/r1", "r1"), ("/live/excitation/r2", "r2")):
        got = client.on(topic)
        ks = [m["k"] for _, m in got]
        assert ks == list(range(0, plan.total_samples, DEFAULT_DECIMATION)), topic
        want = getattr(record, field)[ks]
        assert np.array_equal(np.array([m["values"] for _, m in got]), want), topic
        assert all(t == round(m["t"] * 1e9) for t, m in got)
    progress = [m for _, m in client.on("/live/progress")]
    fractions = [p["fraction"] for p in progress]
    assert fractions == sorted(fractions) and fractions[-1] == 1.0
    assert progress[-1]["total"] == plan.total_samples and progress[-1]["state"] == "done"
    # one FRF per experiment group, equal to the offline closed-loop estimate
    frfs = {tuple(m["experiments"]): m for _, m in client.on("/live/frf")}
    assert set(frfs) == {("id_r1_x", "id_r1_y"), ("val_x_far_r1_x", "val_x_far_r1_y")}
    for names, m in frfs.items():
        frf = closed_loop_frf(record, experiments=names)
        assert np.array_equal(m["f_hz"], frf.f)
        P = frf.plant
        for i in range(2):
            for j in range(2):
                np.testing.assert_allclose(m[f"P{i + 1}{j + 1}_db"],
                                           20 * np.log10(np.abs(P[:, i, j])), rtol=1e-12)
    # the final bounds and summary equal the results the node wrote
    res = Results.load(tmp_path / "live")
    (bounds,) = [m for _, m in client.on("/live/bounds")]
    f = res.arrays["f_grid"]
    idx = np.searchsorted(f, bounds["f_hz"])
    assert np.array_equal(f[idx], bounds["f_hz"]) and idx[0] == 0 and idx[-1] == f.size - 1
    beta = np.array([np.inf if v is None else v for v in bounds["beta_sv_db"]])
    with np.errstate(divide="ignore"):
        np.testing.assert_allclose(beta, 20 * np.log10(res.arrays["beta_sv"][idx]), rtol=1e-12)
    (summary,) = [m for _, m in client.on("/live/summary")]
    assert summary["gamma"] == res.summary["gamma"]
    assert summary["J_bound"] == res.summary["J_bound"]
    assert summary["warnings"] == res.summary["warnings"]


def test_live_view_binds_loopback_and_falls_back_from_a_taken_port() -> None:
    first = LiveView(port=0)
    try:
        second = LiveView(port=first.port)  # taken: a free port instead
        try:
            assert second.port not in (0, first.port)
            tcp = sockets_by_pid("t")
            import os

            mine = tcp.get(os.getpid(), [])
            assert f"127.0.0.1:{first.port}" in mine and f"127.0.0.1:{second.port}" in mine
            assert not non_loopback(mine), mine
            assert second.url == f"ws://127.0.0.1:{second.port}"
            assert f"127.0.0.1%3A{second.port}" in second.app_url
        finally:
            second.close()
    finally:
        first.close()


class _Captured(LiveView):
    """A LiveView without a server: what it would send, as ``(channel, message, t)``."""

    def __init__(self) -> None:  # no server: nothing to bind
        self.sent: list[tuple[str, dict, float | None]] = []

    def log(self, channel: str, message, t: float | None = None) -> None:
        self.sent.append((channel, dict(message), t))


def test_live_feeder_streams_every_axis_at_the_plans_sample_time() -> None:
    """3 axes at 10 kHz: n values per sample at t = k Ts, the n x n FRF of each group."""
    from rcrid_nodes.cdr import encode_string
    from rcrid_nodes.collector import SampleCollector
    from rcrid_nodes.controller import cexp, controller_to_json
    from rcrid_nodes.live_view import LiveFeeder
    from rcrid_nodes.plan import plan_from_dict, plan_signal
    from rcrid_nodes.record import ExperimentRecord
    from rcrid_nodes.rig_messages import SampleCodecs
    from sim_plant.model import NoiseConfig, simulate_closed_loop
    from sim_plant.plant_file import load_plant_file

    axes = ["x", "y", "z"]
    plan = plan_from_dict({
        "name": "three", "sample_time": 1e-4, "axes": axes, "period_samples": 400,
        "experiments": [
            {"name": f"id_r1_{a}", "purpose": "identification", "condition": "nominal",
             "excite": [f"r1_{a}"], "signs": [1], "grid": {"type": "all", "f_min": 25.0,
                                                         "f_max": 2000.0},
             "amplitude": {"type": "flat", "rms": 1.0}, "periods": 2, "transient_periods": 1,
             "seed": 1} for a in axes]})
    stage = load_plant_file(Path(__file__).resolve().parents[1] / "examples" / "plants"
                            / "three_axis_10khz.yaml")
    controller = cexp(10.0, 100.0, n_axes=3, sample_time=1e-4)
    r = plan_signal(plan)
    sim = simulate_closed_loop(controller, r, plan.conditions, NoiseConfig(), stage=stage)
    record = ExperimentRecord(plan=plan, controller=controller, k=np.arange(r.shape[0]),
                              y=sim["y"], u=sim["u"], r1=r[:, 3:], r2=r[:, :3], source="test")
    codecs = SampleCodecs(plan)
    collector = SampleCollector("test")
    collector.add("/experiment/plan", encode_string(plan.to_json()))
    collector.add("/controller/cexp", encode_string(controller_to_json(controller)))
    view = _Captured()
    feeder = LiveFeeder(view, decimation=7)
    n = plan.total_samples
    for k0 in range(0, n, 1000):  # samples arrive in batches between updates
        for topic, layout in codecs.by_topic.items():
            field = {"/stage/y": "y", "/stage/u": "u", "/excitation/r1": "r1",
                     "/excitation/r2": "r2"}[topic]
            for k in range(k0, min(k0 + 1000, n)):
                collector.add(topic, layout.encode(k, getattr(record, field)[k]))
        feeder.update(collector, "collecting")
    for channel, field in (("/live/stage/y", "y"), ("/live/excitation/r1", "r1")):
        got = [(m, t) for c, m, t in view.sent if c == channel]
        ks = [m["k"] for m, _ in got]
        assert ks == list(range(0, n, 7)), channel
        assert np.array_equal([m["values"] for m, _ in got], getattr(record, field)[ks])
        assert all(m["t"] == t == k * 1e-4 for (m, t), k in zip(got, ks, strict=True))
    (frf_msg,) = [m for c, m, _ in view.sent if c == "/live/frf"]
    assert frf_msg["axes"] == axes
    frf = closed_loop_frf(record, experiments=tuple(f"id_r1_{a}" for a in axes))
    assert np.array_equal(frf_msg["f_hz"], frf.f)
    assert {k for k in frf_msg if k.endswith("_db")} == {f"P{i}{j}_db" for i in (1, 2, 3)
                                                        for j in (1, 2, 3)}
    for i in range(3):
        for j in range(3):
            np.testing.assert_allclose(frf_msg[f"P{i + 1}{j + 1}_db"],
                                       20 * np.log10(np.abs(frf.plant[:, i, j])), rtol=1e-12)
    # every FRF key the messages use is in the channel's schema
    assert set(frf_msg) <= set(CHANNELS["/live/frf"]["properties"])
