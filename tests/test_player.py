"""Player node: a bag replayed to a subscriber process arrives whole, in order, bytes equal.

A block bag (the rig's) is replayed byte for byte; a per-sample bag (JointState of issue
11, PointStamped / Vector3Stamped of before) arrives as the rig's blocks, values equal to
the bag's record.
"""

from __future__ import annotations

import pickle
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from rcrid_nodes.bag import BagWriter, iter_raw_messages
from rcrid_nodes.cdr import DEFAULT_SAMPLE_TIME_NS, BlockCodec, encode_clock, encode_string
from rcrid_nodes.qos import RECORDED_TOPICS

VENV_BIN = Path(sys.executable).parent

#: Subscriber process: raw subscriptions to every recorded topic with the rig's QoS; pickles
#: [(topic, bytes), ...] in arrival order once ``expected`` messages arrived (or on timeout).
#: It can stall for a while after subscribing, to lag behind the player on purpose.
SUBSCRIBER = r"""
import pickle, sys, time
import rclpy
from rcrid_nodes.qos import READER_QOS, RECORDED_TOPICS, message_class
from rcrid_nodes.rawio import RawLoop
out, expected, timeout, stall = sys.argv[1], int(sys.argv[2]), float(sys.argv[3]), float(sys.argv[4])
rclpy.init()
node = rclpy.create_node("test_subscriber")
loop = RawLoop(node)
got = []
for topic, type_name in RECORDED_TOPICS.items():
    loop.subscribe(message_class(type_name), topic, READER_QOS[topic],
                   lambda b, t=topic: got.append((t, bytes(b))))
print("READY", flush=True)
time.sleep(stall)  # a subscriber that falls behind its own queue depth (5000) on purpose
deadline = time.monotonic() + timeout
while len(got) < expected and time.monotonic() < deadline:
    loop.spin_once(0.05)
# a short grace period: anything beyond `expected` would be a duplicate
end = time.monotonic() + 0.3
while time.monotonic() < end:
    loop.spin_once(0.05)
with open(out, "wb") as fh:
    pickle.dump(got, fh)
loop.close(); node.destroy_node(); rclpy.try_shutdown()
"""


def write_small_bag(bag_dir: Path, n: int, ts_ns: int = DEFAULT_SAMPLE_TIME_NS,
                    axes: tuple[str, ...] = ("x", "y")) -> None:
    """A block bag shaped like a rig recording: plan and controller latched, the two block
    topics (``axes``) and a clock, ``n`` messages each: blocks of one sample (stamps
    ``k * ts_ns``), so a stream outgrows a reader's queue depth (5000)."""
    rng = np.random.default_rng(7)
    codec = BlockCodec(axes, ts_ns)
    with BagWriter(bag_dir, {**RECORDED_TOPICS, "/clock": "rosgraph_msgs/msg/Clock"}) as w:
        w.write("/experiment/plan", 0, encode_string('{"name": "player-test"}'))
        w.write("/controller/cexp", 0, encode_string('{"name": "C"}'))
        values = rng.standard_normal((n, 4, len(axes)))
        for k in range(n):
            t = k * ts_ns
            w.write("/clock", t, encode_clock(k, ts_ns))
            w.write("/excitation/block", t, codec.encode(k, values[k:k + 1, 0], values[k:k + 1, 1]))
            w.write("/stage/block", t, codec.encode(k, values[k:k + 1, 2], values[k:k + 1, 3]))


def _listen_and_play(tmp_path: Path, ros_env: dict[str, str], bag: Path, count: int,
                     player_params: tuple[str, ...], stall: float = 0.0,
                     wait_s: float = 60.0) -> tuple[list, subprocess.CompletedProcess, float]:
    """A listener process for ``count`` messages, then the player on ``bag`` with
    ``player_params`` (``name:=value``); returns (received, player outcome, player seconds)."""
    out = tmp_path / f"received_{bag.name}.pkl"
    sub = subprocess.Popen([sys.executable, "-c", SUBSCRIBER, str(out), str(count), str(wait_s),
                            str(stall)], env=ros_env, stdout=subprocess.PIPE, text=True)
    try:
        assert sub.stdout.readline().strip() == "READY"
        t0 = time.monotonic()
        args = [a for p in (f"bag:={bag}", *player_params) for a in ("-p", p)]
        player = subprocess.run([str(VENV_BIN / "player_node"), "--ros-args", *args],
                                env=ros_env, capture_output=True, text=True, timeout=120)
        elapsed = time.monotonic() - t0
        assert player.returncode == 0, player.stderr
        assert sub.wait(timeout=wait_s + 30) == 0
    finally:
        if sub.poll() is None:
            sub.kill()
    with out.open("rb") as fh:
        return pickle.load(fh), player, elapsed


def _run_replay(
    tmp_path: Path, ros_env: dict[str, str], n: int, rate: float, stall: float = 0.0
) -> tuple[list, list, str]:
    bag = tmp_path / f"bag_rate{rate}"
    write_small_bag(bag, n)
    expected = [m for m in iter_raw_messages(bag) if m[0] != "/clock"]  # not subscribed
    received, player, elapsed = _listen_and_play(
        tmp_path, ros_env, bag, len(expected),
        (f"rate:={rate}", "wait_for_subscribers:=1", "wait_timeout:=30.0"), stall)
    return expected, received, f"{elapsed:.2f} s; {player.stdout.strip()}"


def _check_lossless(expected: list, received: list) -> None:
    assert len(received) == len(expected), f"received {len(received)} of {len(expected)}"
    for topic in RECORDED_TOPICS:
        want = [data for t, _, data in expected if t == topic]
        got = [data for t, data in received if t == topic]
        assert len(got) == len(want), f"{topic}: {len(got)} of {len(want)} messages"
        # per topic: the same bytes in the same order (DDS orders per writer only)
        first_bad = next(
            (i for i, (a, b) in enumerate(zip(got, want, strict=True)) if a != _rtps_padded(b)), None
        )
        assert first_bad is None, f"{topic}: message {first_bad} differs"


def _rtps_padded(data: bytes) -> bytes:
    """The bytes a subscriber receives for ``data``: RTPS pads a serialized payload with
    zeros to a multiple of 4 bytes (only the String messages here have other lengths)."""
    return data + b"\x00" * (-len(data) % 4)


def test_player_as_fast_as_possible_loses_nothing(tmp_path: Path, ros_env: dict[str, str]) -> None:
    # 2 x 8000 + 2 messages while the subscriber does not take any for 1.5 s: more than its
    # queue depth (5000) per topic piles up, and still nothing may be lost
    expected, received, how = _run_replay(tmp_path, ros_env, 8000, rate=0.0, stall=1.5)
    _check_lossless(expected, received)
    print(f"rate 0: {len(received)} messages, {how}")


def test_player_real_time_rate(tmp_path: Path, ros_env: dict[str, str]) -> None:
    # 0.4 s of sim time (one axis at 1 kHz) at rate 1.0 must take at least 0.4 s of wall time
    n, ts_ns = 400, 1_000_000
    bag = tmp_path / "rt"
    write_small_bag(bag, n, ts_ns, axes=("x",))
    received, player, _ = _listen_and_play(tmp_path, ros_env, bag, 2 * n + 2, ("rate:=1.0",),
                                           wait_s=30.0)
    _done, count, seconds = player.stdout.split()[-3:]
    assert int(count) == 3 * n + 2  # the clock too
    assert float(seconds) >= (n - 1) * ts_ns * 1e-9 * 0.98
    _check_lossless([m for m in iter_raw_messages(bag) if m[0] != "/clock"], received)


@pytest.mark.parametrize("legacy", [False, True], ids=["joint_state", "legacy_xy"])
def test_a_per_sample_bag_is_replayed_as_blocks(tmp_path: Path, ros_env: dict[str, str],
                                               legacy: bool) -> None:
    """JointState (issue 11) and PointStamped bags reach a listener as the rig's blocks."""
    from conftest import simulated_record
    from test_identification_node import MINI_PLAN

    from rcrid_nodes.bag import read_bag, write_record
    from rcrid_nodes.plan import plan_from_dict

    bag = write_record(tmp_path / "per_sample", simulated_record(plan_from_dict(MINI_PLAN)),
                       legacy=legacy)
    record = read_bag(bag)
    n_blocks = -(-record.n_samples // 250)
    received, _, _ = _listen_and_play(tmp_path, ros_env, bag, 2 * n_blocks + 2, ("rate:=0.0",))
    latched = {t: b for t, _, b in iter_raw_messages(bag, topics=["/experiment/plan",
                                                                 "/controller/cexp"])}
    codec = BlockCodec(tuple(record.plan.axes), DEFAULT_SAMPLE_TIME_NS)
    got: dict[str, list] = {"/stage/block": [], "/excitation/block": []}
    for topic, data in received:
        if topic in latched:
            assert data == _rtps_padded(latched[topic]), topic
        else:
            got[topic].append(codec.decode(data))
    for topic, fields in (("/stage/block", ("y", "u")), ("/excitation/block", ("r2", "r1"))):
        assert len(got[topic]) == n_blocks, topic
        assert [k0 for k0, _, _ in got[topic]] == list(range(0, record.n_samples, 250))
        for j, field in enumerate(fields):
            values = np.concatenate([block[1 + j] for block in got[topic]])
            np.testing.assert_array_equal(values, np.asarray(getattr(record, field)), err_msg=field)


def test_player_refuses_a_per_sample_bag_with_a_gap(tmp_path: Path, ros_env: dict[str, str]) -> None:
    from conftest import simulated_record
    from test_identification_node import MINI_PLAN

    from rcrid_nodes.bag import write_record
    from rcrid_nodes.plan import plan_from_dict

    bag = write_record(tmp_path / "gap", simulated_record(plan_from_dict(MINI_PLAN)),
                       skip={("/stage/u", 1234)})
    player = subprocess.run([str(VENV_BIN / "player_node"), "--ros-args", "-p", f"bag:={bag}"],
                            env=ros_env, capture_output=True, text=True, timeout=60)
    assert player.returncode == 2, player.stderr
    assert "/stage/u" in player.stderr and "1234" in player.stderr, player.stderr


def test_player_refuses_a_bag_without_signal_topics(tmp_path: Path, ros_env: dict[str, str]) -> None:
    """Neither the rig's blocks nor per-sample topics: refused by the reader's own rule
    (:func:`rcrid_nodes.recording.is_block_bag`), the missing topic named, as ``rcrid
    analyze`` names it, instead of replaying a bag nothing can be identified from."""
    bag = tmp_path / "latched_only"
    latched = {t: RECORDED_TOPICS[t] for t in ("/experiment/plan", "/controller/cexp")}
    with BagWriter(bag, latched) as w:
        w.write("/experiment/plan", 0, encode_string('{"name": "player-test"}'))
        w.write("/controller/cexp", 0, encode_string('{"name": "C"}'))
    player = subprocess.run([str(VENV_BIN / "player_node"), "--ros-args", "-p", f"bag:={bag}",
                             "-p", "wait_timeout:=5.0"],
                            env=ros_env, capture_output=True, text=True, timeout=60)
    assert player.returncode == 2, player.stderr
    assert "/stage/y" in player.stderr, player.stderr


def test_block_or_per_sample_is_one_rule() -> None:
    from rcrid_nodes.recording import BLOCK_TOPICS, SAMPLE_TOPICS, is_block_bag

    blocks, samples = set(BLOCK_TOPICS), set(SAMPLE_TOPICS)
    assert is_block_bag(blocks | {"/experiment/plan"})
    assert not is_block_bag(samples)
    assert not is_block_bag(blocks | samples)  # both kinds: read (and replayed) per sample
    assert not is_block_bag({"/experiment/plan", "/controller/cexp"})


def test_player_names_a_missing_bag(tmp_path: Path, ros_env: dict[str, str]) -> None:
    missing = tmp_path / "nope"
    player = subprocess.run(
        [str(VENV_BIN / "player_node"), "--ros-args", "-p", f"bag:={missing}"],
        env=ros_env, capture_output=True, text=True, timeout=60,
    )
    assert player.returncode == 2
    assert "bag" in player.stderr and str(missing) in player.stderr


@pytest.mark.parametrize("param", ["rate:=-1.0", "wait_timeout:=-2.0", "speed:=2.0"])
def test_player_refuses_bad_parameters(tmp_path: Path, ros_env: dict[str, str], param: str) -> None:
    bag = tmp_path / "b"
    write_small_bag(bag, 3)
    player = subprocess.run(
        [str(VENV_BIN / "player_node"), "--ros-args", "-p", f"bag:={bag}", "-p", param],
        env=ros_env, capture_output=True, text=True, timeout=60,
    )
    assert player.returncode == 2, player.stderr
    assert param.split(":=")[0] in player.stderr
