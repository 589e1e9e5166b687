"""Block bags (issue 12 item 5): the rig's /stage/block and /excitation/block.

The block message is ``trajectory_msgs/msg/JointTrajectory`` (docs/design.md, "Topics"):
its bytes must be rosbags' serializer's, rclpy must read them and rcrid must read rclpy's.
A block bag reads to the same :class:`ExperimentRecord` as the per-sample JointState bag
and the legacy bag of the same record (bit for bit), and every sample index is checked:
a lost, repeated or non-finite block is a named error.
"""

from __future__ import annotations

import copy
import dataclasses

import numpy as np
import pytest
from conftest import simulated_record
from test_identification_node import MINI_PLAN

from rcrid_nodes.bag import bag_info, read_bag, write_record
from rcrid_nodes.cdr import BlockCodec, BlockLayout, block_span
from rcrid_nodes.errors import (
    BagError,
    BagInputError,
    CdrError,
    IndexRangeMismatchError,
    NonFiniteSampleError,
    SampleIndexError,
    TruncatedBagWarning,
)
from rcrid_nodes.plan import plan_from_dict
from rcrid_nodes.topics import JOINT_TRAJECTORY, block_samples

TS_NS = 400_000


def _rosbags_block(names, k0, first, second, ts_ns=TS_NS) -> bytes:
    """The block serialized by rosbags from message objects (the independent truth)."""
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    t = store.types
    point, header = t["trajectory_msgs/msg/JointTrajectoryPoint"], t["std_msgs/msg/Header"]
    stamp, duration = t["builtin_interfaces/msg/Time"], t["builtin_interfaces/msg/Duration"]
    sec, nanosec = divmod(k0 * ts_ns, 10**9)
    points = [point(positions=first[i], velocities=np.zeros(0), accelerations=np.zeros(0),
                    effort=second[i],
                    time_from_start=duration(*divmod(i * ts_ns, 10**9)))
              for i in range(len(first))]
    msg = t[JOINT_TRAJECTORY](header=header(stamp=stamp(sec=sec, nanosec=nanosec), frame_id=""),
                              joint_names=list(names), points=points)
    return bytes(store.serialize_cdr(msg, JOINT_TRAJECTORY))


@pytest.mark.parametrize(("names", "m"), [(("x", "y"), 250), (("q",), 1), (("a", "bb", "ccc"), 7)])
def test_block_bytes_are_rosbags_and_rclpy_reads_them(names, m) -> None:
    from rclpy.serialization import deserialize_message, serialize_message
    from trajectory_msgs.msg import JointTrajectory

    rng = np.random.default_rng(m)
    first, second = rng.standard_normal((m, len(names))), rng.standard_normal((m, len(names)))
    k0 = 123_457
    mine = BlockLayout(names, m, TS_NS).encode(k0, first, second)
    assert mine == _rosbags_block(names, k0, first, second)
    assert block_span(mine) == (*divmod(k0 * TS_NS, 10**9), m)
    msg = deserialize_message(mine, JointTrajectory)
    assert list(msg.joint_names) == list(names) and len(msg.points) == m
    np.testing.assert_array_equal(msg.points[-1].positions, first[-1])
    np.testing.assert_array_equal(msg.points[-1].effort, second[-1])
    assert (msg.points[-1].time_from_start.sec * 10**9 + msg.points[-1].time_from_start.nanosec
            == (m - 1) * TS_NS)
    # rclpy's serializer (junk padding, bytes after the message) decodes to the same values
    got_k0, a, b = BlockCodec(names, TS_NS).decode(serialize_message(msg))
    assert got_k0 == k0
    np.testing.assert_array_equal(a, first)
    np.testing.assert_array_equal(b, second)


def test_a_block_of_another_layout_is_named() -> None:
    codec = BlockCodec(("x", "y"), TS_NS)
    other = BlockLayout(("x", "z"), 3, TS_NS).encode(0, np.zeros((3, 2)), np.zeros((3, 2)))
    with pytest.raises(CdrError, match=r"joint_names is \['x', 'z'\], expected \['x', 'y'\]"):
        codec.decode(other)
    off_grid = bytearray(BlockLayout(("x", "y"), 3, TS_NS).encode(1, np.zeros((3, 2)), np.zeros((3, 2))))
    off_grid[8:12] = (1234).to_bytes(4, "little")
    with pytest.raises(CdrError, match="not a multiple of Ts"):
        codec.decode(bytes(off_grid))
    with pytest.raises(CdrError, match=r"expected values of shape \(3, 2\)"):
        codec.layout(3).encode(0, np.zeros((3, 1)), np.zeros((3, 2)))


@pytest.fixture(scope="module")
def mini_record():
    """The 9000-sample mini plan simulated offline (36 blocks of 250 samples)."""
    return simulated_record(plan_from_dict(MINI_PLAN))


@pytest.fixture(scope="module")
def bags(mini_record, tmp_path_factory):
    d = tmp_path_factory.mktemp("blocks")
    return {kind: write_record(d / kind, mini_record, blocks=kind == "block", legacy=kind == "legacy")
            for kind in ("block", "sample", "legacy")}


def test_block_bag_reads_to_the_same_record_as_the_per_sample_bags(bags, mini_record) -> None:
    info = bag_info(bags["block"])
    n_blocks = -(-mini_record.n_samples // block_samples(mini_record.sample_time))
    assert {t: e["count"] for t, e in info["topics"].items()} == {
        "/stage/block": n_blocks, "/excitation/block": n_blocks, "/experiment/plan": 1,
        "/controller/cexp": 1}
    block = read_bag(bags["block"])
    for kind in ("sample", "legacy"):
        other = read_bag(bags[kind])
        for field in ("k", "y", "u", "r1", "r2"):
            np.testing.assert_array_equal(getattr(block, field), getattr(other, field),
                                          err_msg=f"{kind} {field}")
        assert block.plan == other.plan
    for field in ("y", "u", "r1", "r2"):
        np.testing.assert_array_equal(getattr(block, field), getattr(mini_record, field))
    planned = read_bag(bags["block"], planned_reference=True)
    np.testing.assert_array_equal(np.asarray(planned.r1), block.r1)


def test_a_lost_block_is_named(mini_record, tmp_path) -> None:
    bag = write_record(tmp_path / "gap", mini_record, skip={("/stage/block", 600)}, blocks=True)
    with pytest.raises(SampleIndexError,
                       match=r"topic /stage/block: gap: sample index 500\.\.749 missing before "
                             r"block 2 \(sample indices 750\.\.999\)"):
        read_bag(bag)


def test_a_non_finite_sample_is_named(mini_record, tmp_path) -> None:
    u = mini_record.u.copy()
    u[4321, 1] = np.nan
    bag = write_record(tmp_path / "nan", dataclasses.replace(mini_record, u=u), blocks=True)
    with pytest.raises(NonFiniteSampleError,
                       match=r"topic /stage/block: non-finite value .* of /stage/u at sample index 4321"):
        read_bag(bag)


def test_a_repeated_block_is_named(mini_record, tmp_path) -> None:
    from rcrid_nodes.bag import BagWriter
    from rcrid_nodes.cdr import encode_string
    from rcrid_nodes.controller import controller_to_json
    from rcrid_nodes.topics import RECORDED

    rec = mini_record
    codec = BlockCodec(tuple(rec.plan.axes), TS_NS)
    with BagWriter(tmp_path / "dup", {t.name: t.msgtype for t in RECORDED}) as w:
        w.write("/experiment/plan", 0, encode_string(rec.plan.to_json()))
        w.write("/controller/cexp", 0, encode_string(controller_to_json(rec.controller)))
        for k0 in range(0, rec.n_samples, 250):
            w.write("/excitation/block", k0 * TS_NS,
                    codec.encode(k0, rec.r2[k0:k0 + 250], rec.r1[k0:k0 + 250]))
        for k0 in (*range(0, 1000, 250), 750, *range(1000, rec.n_samples, 250)):  # 750 twice
            w.write("/stage/block", k0 * TS_NS, codec.encode(k0, rec.y[k0:k0 + 250], rec.u[k0:k0 + 250]))
    with pytest.raises(SampleIndexError, match=r"topic /stage/block: block 4 \(sample indices "
                                               r"750\.\.999\) repeats or goes back"):
        read_bag(tmp_path / "dup")


def test_an_interrupted_block_bag_is_cut_to_the_common_range(mini_record, tmp_path) -> None:
    stop = 5000  # the controller's blocks stop 2 blocks behind the excitation's
    rec = dataclasses.replace(mini_record, k=mini_record.k[:stop], y=mini_record.y[:stop],
                              u=mini_record.u[:stop], r1=mini_record.r1[:stop],
                              r2=mini_record.r2[:stop])
    bag = write_record(tmp_path / "cut", rec, blocks=True,
                       skip={("/stage/block", k) for k in (4500, 4750)})
    with pytest.raises(IndexRangeMismatchError, match=r"/stage/block 0\.\.4499, /excitation/block 0\.\.4999"):
        read_bag(bag)
    with pytest.warns(TruncatedBagWarning):
        cut = read_bag(bag, allow_truncated=True)
    np.testing.assert_array_equal(cut.y, mini_record.y[:4500])


def test_block_bag_input_errors(mini_record, tmp_path) -> None:
    with pytest.raises(BagInputError, match="not a \\(block topic, k\\) pair"):
        write_record(tmp_path / "a", mini_record, skip={("/stage/u", 3)}, blocks=True)
    wrong = copy.copy(mini_record)
    wrong = dataclasses.replace(wrong, y=wrong.y[:, :1])
    with pytest.raises(BagInputError, match=r"record.y \(/stage/y\) has shape"):
        write_record(tmp_path / "b", wrong, blocks=True)
    assert issubclass(BagInputError, BagError)
