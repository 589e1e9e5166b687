"""Bag writer and reader, checked with independent readers (rosbags, mcap + mcap_ros2)."""

from __future__ import annotations

import signal
import subprocess
import sys
import textwrap
import time
import warnings
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rcrid_nodes.bag import (
    EXPERIMENT_TOPICS,
    BagWriter,
    bag_info,
    iter_raw_messages,
    read_bag,
)
from rcrid_nodes.cdr import encode_clock, encode_string, encode_xy_stamped
from rcrid_nodes.controller import cexp, controller_to_json
from rcrid_nodes.errors import (
    BagError,
    BagExistsError,
    CorruptBagError,
    IndexRangeMismatchError,
    MetadataMismatchError,
    MissingMetadataWarning,
    MissingTopicError,
    NonFiniteSampleError,
    SampleIndexError,
    TruncatedBagError,
    TruncatedBagWarning,
    WrongMessageTypeError,
)
from rcrid_nodes.lti import TS_NS
from rcrid_nodes.plan import plan_from_dict, plan_signal

PERIOD = 100
N = 3 * PERIOD  # one transient period + two kept periods


def make_plan(period: int):
    return plan_from_dict(
        {
            "name": "bagtest",
            "period_samples": period,
            "experiments": [
                {
                    "name": "id_r1x",
                    "purpose": "identification",
                    "condition": "nominal",
                    "excite": ["r1_x"],
                    "signs": [1],
                    "grid": {"type": "all", "f_min": 25.0, "f_max": 1000.0},
                    "amplitude": {"type": "flat", "rms": 1.0},
                    "periods": 2,
                    "transient_periods": 1,
                    "seed": 1,
                }
            ],
        }
    )


PLAN = make_plan(PERIOD)
CONTROLLER = cexp()
SIGNAL_TOPICS = {"/stage/y": 0, "/stage/u": 1, "/excitation/r1": 2, "/excitation/r2": 3}


def signal_values(n: int) -> np.ndarray:
    """(4, n, 2) exact reference values, awkward floats included.

    y and u are arbitrary; r1 and r2 are the plan's excitation (``read_bag`` compares
    them with it) as far as the plan goes.
    """
    k = np.arange(n)
    base = np.stack([np.sin(0.01 * k) * 1e-6, np.cos(0.3 * k) * 5.0])
    vals = np.stack([base.T * (i + 1) + np.pi * i for i in range(4)])
    r = plan_signal(PLAN)[:n]
    vals[2, : len(r)], vals[3, : len(r)] = r[:, 2:], r[:, :2]
    return vals


def write_bag(
    bag_dir: Path,
    n: int = N,
    *,
    topics: dict[str, str] | None = None,
    ks: dict[str, list[int]] | None = None,
    values: np.ndarray | None = None,
    chunk_size: int = 4096,
    compression: str | None = "zstd",
    plan_json: str | None = None,
) -> np.ndarray:
    """Write an experiment bag the way the recorder does: one message per sample and topic."""
    topics = dict(EXPERIMENT_TOPICS if topics is None else topics)
    ks = ks or {}
    vals = signal_values(n) if values is None else values
    with BagWriter(bag_dir, topics, chunk_size=chunk_size, compression=compression) as w:
        if "/experiment/plan" in topics:
            w.write("/experiment/plan", 0, encode_string(plan_json or PLAN.to_json()))
        if "/controller/cexp" in topics:
            w.write("/controller/cexp", 0, encode_string(controller_to_json(CONTROLLER)))
        for i in range(n):
            t = i * TS_NS
            if "/clock" in topics:
                w.write("/clock", t, encode_clock(i))
            for topic, j in SIGNAL_TOPICS.items():
                if topic not in topics:
                    continue
                seq = ks.get(topic)
                if seq is not None and i >= len(seq):
                    continue
                k = i if seq is None else seq[i]
                w.write(topic, t, encode_xy_stamped(k, *vals[j, i]))
    return vals


@pytest.fixture
def bag(tmp_path) -> tuple[Path, np.ndarray]:
    d = tmp_path / "run1"
    return d, write_bag(d)


def test_read_bag_exact(bag):
    d, vals = bag
    for path in (d, d / "run1_0.mcap"):
        rec = read_bag(path)
        assert rec.source == str(path)
        assert rec.plan == PLAN
        np.testing.assert_array_equal(rec.controller.A, CONTROLLER.A)
        np.testing.assert_array_equal(rec.controller.D, CONTROLLER.D)
        assert rec.controller.dt == CONTROLLER.dt
        assert rec.k.dtype == np.int64 and rec.k.tolist() == list(range(N))
        for field, j in zip(("y", "u", "r1", "r2"), range(4), strict=True):
            arr = getattr(rec, field)
            assert arr.shape == (N, 2)
            np.testing.assert_array_equal(arr, vals[j])  # bit-exact
            assert not arr.flags.writeable


@pytest.mark.parametrize("compression", ["zstd", "lz4", None])
def test_rosbags_anyreader_reads_every_message(tmp_path, compression):
    from rosbags.highlevel import AnyReader

    d = tmp_path / "bag"
    vals = write_bag(d, compression=compression)
    meta = yaml.safe_load((d / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["version"] == 9 and meta["storage_identifier"] == "mcap"
    assert meta["relative_file_paths"] == ["bag_0.mcap"] and meta["ros_distro"] == "jazzy"
    want = {t["topic_metadata"]["name"]: t["message_count"] for t in meta["topics_with_message_count"]}
    assert want == {t: (1 if "String" in ty else N) for t, ty in EXPERIMENT_TOPICS.items()}
    assert meta["message_count"] == sum(want.values()) == meta["files"][0]["message_count"]
    assert meta["duration"]["nanoseconds"] == (N - 1) * TS_NS
    with AnyReader([d]) as reader:
        assert {c.topic: c.msgcount for c in reader.connections} == want
        got: dict[str, list] = {t: [] for t in want}
        for conn, stamp, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            got[conn.topic].append((stamp, msg))
    assert {t: len(v) for t, v in got.items()} == want  # AnyReader really read them all
    for topic, j in SIGNAL_TOPICS.items():
        for i, (stamp, msg) in enumerate(got[topic]):
            v = msg.point if "Point" in msg.__msgtype__ else msg.vector
            assert stamp == i * TS_NS
            assert msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec == i * TS_NS
            assert msg.header.frame_id == "stage"
            assert (v.x, v.y, v.z) == (vals[j, i, 0], vals[j, i, 1], 0.0)
    assert got["/experiment/plan"][0][1].data == PLAN.to_json()
    clocks = [m.clock.sec * 10**9 + m.clock.nanosec for _, m in got["/clock"]]
    assert clocks == [i * TS_NS for i in range(N)]


def test_qos_and_hash_agree_between_metadata_and_channels(bag):
    from mcap.reader import make_reader
    from rosbags.typesys import Stores, get_typestore

    d, _ = bag
    store = get_typestore(Stores.ROS2_JAZZY)
    meta = yaml.safe_load((d / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    by_topic = {t["topic_metadata"]["name"]: t["topic_metadata"] for t in meta["topics_with_message_count"]}
    with (d / "run1_0.mcap").open("rb") as fh:
        reader = make_reader(fh)
        assert reader.get_header().profile == "ros2"
        summary = reader.get_summary()
    for ch in summary.channels.values():
        tm = by_topic[ch.topic]
        assert yaml.safe_load(ch.metadata["offered_qos_profiles"]) == tm["offered_qos_profiles"]
        assert tm["type_description_hash"] == store.hash_rihs01(tm["type"])
        assert ch.metadata["topic_type_hash"] == tm["type_description_hash"]
        schema = summary.schemas[ch.schema_id]
        assert schema.encoding == "ros2msg" and ch.message_encoding == "cdr"
        assert schema.data.decode() == store.generate_msgdef(tm["type"], ros_version=2)[0]
    assert by_topic["/stage/y"]["offered_qos_profiles"][0]["depth"] == 5000
    assert by_topic["/experiment/plan"]["offered_qos_profiles"][0]["durability"] == "transient_local"


def test_mcap_ros2_decoder_reads_values(bag):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    d, vals = bag
    counts: dict[str, int] = {}
    with (d / "run1_0.mcap").open("rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        for _, channel, message, msg in reader.iter_decoded_messages():
            i = counts.get(channel.topic, 0)
            counts[channel.topic] = i + 1
            if channel.topic in SIGNAL_TOPICS:
                v = msg.point if hasattr(msg, "point") else msg.vector
                j = SIGNAL_TOPICS[channel.topic]
                assert (v.x, v.y) == tuple(vals[j, i])
                assert message.log_time == message.publish_time == i * TS_NS
    info = bag_info(d)
    assert info["source"] == "summary" and info["complete"]
    assert counts == {t: v["count"] for t, v in info["topics"].items()} == info["metadata_counts"]
    assert info["duration_ns"] == (N - 1) * TS_NS and info["start_ns"] == 0


def test_iter_raw_messages_in_log_time_order(bag):
    d, _ = bag
    from rosbags.highlevel import AnyReader

    ours = list(iter_raw_messages(d))
    with AnyReader([d]) as reader:
        theirs = [(c.topic, t, bytes(raw)) for c, t, raw in reader.messages()]
    assert sorted(ours, key=lambda m: m[1]) == ours
    assert sorted(ours) == sorted(theirs)
    only = list(iter_raw_messages(d, topics=["/clock"]))
    assert [t for _, t, _ in only] == [i * TS_NS for i in range(N)]
    assert {m[0] for m in only} == {"/clock"}


def test_writer_refuses_existing_bag_and_unknown_things(bag, tmp_path):
    d, _ = bag
    with pytest.raises(BagExistsError, match="already holds a bag"):
        BagWriter(d, {"/clock": "rosgraph_msgs/msg/Clock"})
    with pytest.raises(BagError, match="unknown ROS 2 message type 'nope/msg/X'"):
        BagWriter(tmp_path / "b", {"/x": "nope/msg/X"})
    with pytest.raises(BagError, match="QoS profile 'fast'"):
        BagWriter(tmp_path / "c", {"/clock": "rosgraph_msgs/msg/Clock"}, qos={"/clock": "fast"})
    with BagWriter(tmp_path / "e", {"/clock": "rosgraph_msgs/msg/Clock"}) as w:
        with pytest.raises(BagError, match="topic '/cl' was not declared"):
            w.write("/cl", 0, encode_clock(0))


# ---------------------------------------------------------------- contract violations


def test_missing_topic(tmp_path):
    d = tmp_path / "b"
    topics = {t: ty for t, ty in EXPERIMENT_TOPICS.items() if t != "/stage/u"}
    write_bag(d, topics=topics)
    with pytest.raises(MissingTopicError, match=r"b: topic /stage/u .* missing; the bag has .*/stage/y"):
        read_bag(d)


def test_wrong_message_type(tmp_path):
    d = tmp_path / "b"
    topics = dict(EXPERIMENT_TOPICS, **{"/stage/y": "geometry_msgs/msg/Vector3Stamped"})
    write_bag(d, topics=topics)
    with pytest.raises(
        WrongMessageTypeError,
        match="topic /stage/y has type geometry_msgs/msg/Vector3Stamped, "
        "expected geometry_msgs/msg/PointStamped",
    ):
        read_bag(d)


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_sample(tmp_path, bad):
    d = tmp_path / "b"
    vals = signal_values(N)
    vals[2, 123, 1] = bad
    write_bag(d, values=vals)
    with pytest.raises(
        NonFiniteSampleError, match=r"topic /excitation/r1: non-finite .* at sample index 123"
    ):
        read_bag(d)


@pytest.mark.parametrize(
    ("seq", "match"),
    [
        ([*range(50), *range(52, N + 2)], "gap: sample index 50..51 missing"),
        ([*range(50), *range(51, N + 1)], "gap: sample index 50 missing"),
        ([*range(51), 50, *range(51, N - 1)], "duplicate of sample index 50"),
        (
            [*range(50), 51, 50, *range(52, N)],
            "sample index 50 out of order: expected at message 50, found at message 51",
        ),
        ([*range(50), 50, 49, *range(51, N - 1)], "sample index 49 out of order after 50"),
        (list(range(1, N + 1)), "first sample index is 1, expected 0"),
    ],
)
def test_sample_index_errors(tmp_path, seq, match):
    d = tmp_path / "b"
    write_bag(d, ks={"/stage/u": seq})
    with pytest.raises(SampleIndexError, match=f"topic /stage/u: {match}"):
        read_bag(d)


def test_topics_with_different_ranges(tmp_path):
    d = tmp_path / "b"
    write_bag(d, ks={"/excitation/r2": list(range(N - 3))})
    with pytest.raises(IndexRangeMismatchError, match=r"different index ranges: .*/excitation/r2 0..296"):
        read_bag(d)


def test_fewer_samples_than_plan(tmp_path):
    d = tmp_path / "b"
    write_bag(d, n=N - PERIOD)
    with pytest.raises(IndexRangeMismatchError, match=f"the plan has {N} samples"):
        read_bag(d)
    with pytest.warns(TruncatedBagWarning):
        assert read_bag(d, allow_truncated=True).k.size == N - PERIOD


def test_bad_plan_json_is_named(tmp_path):
    d = tmp_path / "b"
    write_bag(d, plan_json='{"experiments": 3}')
    with pytest.raises(BagError, match="topic /experiment/plan: plan"):
        read_bag(d)


def test_metadata_counts_disagree(bag):
    d, _ = bag
    p = d / "metadata.yaml"
    doc = yaml.safe_load(p.read_text())
    doc["rosbag2_bagfile_information"]["topics_with_message_count"][1]["message_count"] = 7
    p.write_text(yaml.safe_dump(doc))
    with pytest.raises(MetadataMismatchError, match=r"/stage/y: metadata .*7\) vs mcap .*300\)"):
        read_bag(d)


def test_missing_metadata_reads_mcap_with_warning(bag):
    d, vals = bag
    (d / "metadata.yaml").unlink()
    with pytest.warns(MissingMetadataWarning, match="no metadata.yaml .*ros2 bag reindex"):
        rec = read_bag(d)
    np.testing.assert_array_equal(rec.u, vals[1])


def test_not_a_bag(tmp_path):
    with pytest.raises(BagError, match="no such bag"):
        read_bag(tmp_path / "nothing")
    (tmp_path / "empty").mkdir()
    with pytest.raises(BagError, match="no metadata.yaml and no .mcap file"):
        read_bag(tmp_path / "empty")
    f = tmp_path / "x.mcap"
    f.write_bytes(b"hello world, not mcap")
    with pytest.raises(CorruptBagError, match="not an MCAP file"):
        read_bag(f)


# ---------------------------------------------------------------- damaged files


def _chunk_offsets(mcap: Path) -> list[tuple[int, int]]:
    """(start, end) byte range of every chunk record, from the mcap library's index."""
    from mcap.reader import make_reader

    with mcap.open("rb") as fh:
        idx = make_reader(fh).get_summary().chunk_indexes
    return [(c.chunk_start_offset, c.chunk_start_offset + c.chunk_length) for c in idx]


def _messages_before(raw: bytes) -> dict[str, int]:
    """Per-topic message count that mcap's StreamReader gets out of a cut file."""
    import io

    from mcap.records import Channel, Message
    from mcap.stream_reader import StreamReader

    topic: dict[int, str] = {}
    counts: dict[str, int] = {}
    try:
        for r in StreamReader(io.BytesIO(raw), skip_magic=False, emit_chunks=False).records:
            if isinstance(r, Channel):
                topic[r.id] = r.topic
            elif isinstance(r, Message):
                counts[topic[r.channel_id]] = counts.get(topic[r.channel_id], 0) + 1
    except Exception:  # the cut: StreamReader stops with EndOfFile or a struct error
        pass
    return counts


def test_truncated_mid_chunk_recovers_complete_chunks(bag, tmp_path):
    d, vals = bag
    mcap = d / "run1_0.mcap"
    chunks = _chunk_offsets(mcap)
    assert len(chunks) > 10
    s, e = chunks[len(chunks) // 2]
    cut = (s + e) // 2
    mcap.write_bytes(mcap.read_bytes()[:cut])
    want = _messages_before(mcap.read_bytes())
    with pytest.raises(
        TruncatedBagError, match=r"truncated bag .*complete messages in .* allow_truncated=True"
    ) as ei:
        read_bag(d)
    assert ei.value.recovered == sum(want.values())
    with pytest.warns(TruncatedBagWarning):
        rec = read_bag(d, allow_truncated=True)
    n = min(want[t] for t in SIGNAL_TOPICS)
    assert 0 < n < N and rec.k.size == n
    np.testing.assert_array_equal(rec.y, vals[0, :n])
    np.testing.assert_array_equal(rec.r2, vals[3, :n])
    info = bag_info(d)
    assert info["source"] == "scan" and not info["complete"]
    assert {t: v["count"] for t, v in info["topics"].items()} == want
    with pytest.raises(TruncatedBagError, match="To replay them anyway"):
        list(iter_raw_messages(d))
    with pytest.warns(TruncatedBagWarning):
        assert len(list(iter_raw_messages(d, allow_truncated=True))) == sum(want.values())


def test_corrupt_bytes_in_chunk(bag):
    d, _ = bag
    mcap = d / "run1_0.mcap"
    s, e = _chunk_offsets(mcap)[3]
    raw = bytearray(mcap.read_bytes())
    raw[e - 40] ^= 0xFF  # inside the compressed data of chunk 3
    mcap.write_bytes(bytes(raw))
    with pytest.raises(
        CorruptBagError, match=rf"record at byte {s} \(chunk 3\): chunk (fails its CRC|does not decompress)"
    ):
        read_bag(d)


def test_corrupt_bytes_in_uncompressed_chunk_fail_crc(tmp_path):
    d = tmp_path / "b"
    write_bag(d, compression=None)
    mcap = d / "b_0.mcap"
    s, e = _chunk_offsets(mcap)[2]
    raw = bytearray(mcap.read_bytes())
    raw[e - 5] ^= 0x01  # one bit of a float in the last message of chunk 2
    mcap.write_bytes(bytes(raw))
    with pytest.raises(
        CorruptBagError, match=rf"b_0.mcap: record at byte {s} \(chunk 2\): chunk fails its CRC"
    ):
        read_bag(d)


def test_sigkilled_writer_leaves_readable_chunks(tmp_path):
    d = tmp_path / "killed"
    plan_file = tmp_path / "plan.json"
    plan_file.write_text(make_plan(100_000).to_json())  # 300k samples: more than written
    script = textwrap.dedent(
        f"""
        import sys
        from rcrid_nodes.bag import BagWriter, EXPERIMENT_TOPICS
        from rcrid_nodes.cdr import encode_clock, encode_string, encode_xy_stamped
        w = BagWriter({str(d)!r}, EXPERIMENT_TOPICS, chunk_size=8192)
        w.write("/experiment/plan", 0, encode_string(open({str(plan_file)!r}).read()))
        w.write("/controller/cexp", 0, encode_string({controller_to_json(CONTROLLER)!r}))
        k = 0
        while True:
            t = k * 400000
            w.write("/clock", t, encode_clock(k))
            for topic in ("/stage/y", "/stage/u", "/excitation/r1", "/excitation/r2"):
                w.write(topic, t, encode_xy_stamped(k, k * 0.5, -k * 0.25))
            k += 1
            if k == 20000:
                print("ready", flush=True)
        """
    )
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "ready"
        time.sleep(0.05)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    assert proc.returncode == -signal.SIGKILL
    assert not (d / "metadata.yaml").exists()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", MissingMetadataWarning)
        with pytest.raises(TruncatedBagError, match="complete messages"):
            read_bag(d)
        with pytest.warns(TruncatedBagWarning):
            rec = read_bag(d, allow_truncated=True, check_excitation=False)  # r: not the plan's
    n = rec.k.size
    assert n >= 20000 - 8192 // 60 * 2  # at most about a chunk lost per topic
    np.testing.assert_array_equal(rec.y[:, 0], np.arange(n) * 0.5)
    np.testing.assert_array_equal(rec.u[:, 1], np.arange(n) * -0.25)


# ---------------------------------------------------------------- fuzz


@pytest.fixture(scope="module")
def small_bag_bytes(tmp_path_factory) -> bytes:
    d = tmp_path_factory.mktemp("fuzz") / "f"
    write_bag(d, chunk_size=2048)
    return (d / "f_0.mcap").read_bytes()


@given(
    edits=st.lists(st.tuples(st.integers(0, 10**6), st.integers(0, 255)), max_size=4),
    cut=st.one_of(st.none(), st.integers(0, 10**6)),
)
@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
def test_fuzz_damaged_bag_raises_only_named_errors(tmp_path, small_bag_bytes, edits, cut):
    raw = bytearray(small_bag_bytes)
    for pos, val in edits:
        raw[pos % len(raw)] = val
    if cut is not None:
        raw = raw[: cut % len(raw)]
    f = tmp_path / f"fz{abs(hash((tuple(edits), cut)))}.mcap"
    f.write_bytes(bytes(raw))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for fn in (
            read_bag,
            lambda p: read_bag(p, allow_truncated=True),
            bag_info,
            lambda p: list(iter_raw_messages(p, allow_truncated=True)),
        ):
            try:
                fn(f)
            except BagError:
                pass
