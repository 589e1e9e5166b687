"""The vectorised bag writer (``write_record`` over ``rcrid_nodes.mcap_blocks``).

Checked against the per-message path (``write_record_per_message``: ``BagWriter`` over
``mcap.writer.Writer``) byte for byte, and against independent readers: ``read_bag``, the
``mcap`` library's readers (CRCs validated) and ``rosbags``' AnyReader.
"""

from __future__ import annotations

import io
import struct
import zlib
from pathlib import Path

import mcap
import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader
from mcap.stream_reader import CRCValidationError, StreamReader
from mcap.writer import CompressionType
from mcap.writer import Writer as McapWriter

from rcrid_nodes.bag import (
    DEFAULT_CHUNK_SIZE,
    EXPERIMENT_TOPICS,
    SAMPLE_TOPICS,
    ExperimentRecord,
    read_bag,
    write_record,
    write_record_per_message,
)
from rcrid_nodes.cdr import JointStateLayout, decode_clock
from rcrid_nodes.controller import cexp
from rcrid_nodes.errors import (
    BagError,
    BagExistsError,
    BagInputError,
    CorruptBagError,
    IndexRangeMismatchError,
    SampleIndexError,
)
from rcrid_nodes.lti import TS_NS
from rcrid_nodes.mcap_blocks import (
    MESSAGE_HEADER_SIZE,
    Channel,
    FieldPayload,
    MessageGroup,
    Schema,
    chunk_starts,
    message_record_dtype,
    write_mcap,
)
from rcrid_nodes.plan import plan_from_dict
from rcrid_nodes.topics import SAMPLE_BAG, by_name

RIG_TOPICS = {t.name: t.msgtype for t in SAMPLE_BAG}

FIELDS = {topic: field for topic, (_type, field) in SAMPLE_TOPICS.items()}
# finite doubles that a lossy or re-rounding writer would change: signed zero, subnormals, extremes
AWKWARD = np.array([0.0, -0.0, 5e-324, -2.2250738585072014e-308, 1.7976931348623157e308, 1 / 3, -1e-300])


def make_plan(period: int):
    return plan_from_dict(
        {
            "name": "blocks",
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


def make_record(period: int = 100, seed: int = 0) -> ExperimentRecord:
    """A record of 3 periods with awkward but finite values on every signal."""
    plan = make_plan(period)
    n = plan.total_samples
    rng = np.random.default_rng(seed)
    sig = {}
    for i, field in enumerate(("y", "u", "r1", "r2")):
        v = rng.normal(size=(n, 2)) * 10.0 ** rng.integers(-300, 300, (n, 2))
        v[: AWKWARD.size, i % 2] = AWKWARD
        sig[field] = v
    return ExperimentRecord(plan=plan, controller=cexp(), k=np.arange(n), source="test", **sig)


REC = make_record()
N = REC.n_samples
SKIPS = frozenset(
    {("/stage/u", 5), ("/stage/u", 6), ("/stage/y", 0), ("/excitation/r1", 100), ("/excitation/r2", N - 1)}
)


def write_pair(tmp_path: Path, record=REC, skip=(), **options) -> tuple[Path, Path]:
    """The same record written the old way and the new way, in bag directories of one name."""
    old = write_record_per_message(tmp_path / "old" / "run", record, skip, **options)
    new = write_record(tmp_path / "new" / "run", record, skip, **options)
    return old, new


def mcap_file(bag: Path) -> Path:
    return bag / f"{bag.name}_0.mcap"


# --------------------------------------------------------------------------------------
# the same bag as the per-message path
# --------------------------------------------------------------------------------------


@pytest.mark.parametrize("skip", [(), SKIPS], ids=["all", "skip"])
@pytest.mark.parametrize("chunk_size", [1, 1000, 4096, DEFAULT_CHUNK_SIZE])
@pytest.mark.parametrize("compression", ["zstd", "lz4", None])
def test_same_bytes_as_per_message_path(tmp_path, compression, chunk_size, skip):
    old, new = write_pair(tmp_path, skip=skip, chunk_size=chunk_size, compression=compression)
    assert new == tmp_path / "new" / "run"
    assert mcap_file(new).read_bytes() == mcap_file(old).read_bytes()
    assert (new / "metadata.yaml").read_text() == (old / "metadata.yaml").read_text()
    assert sorted(p.name for p in new.iterdir()) == ["metadata.yaml", "run_0.mcap"]


def test_same_bytes_over_several_batches(tmp_path):
    rec = make_record(period=4000, seed=3)  # 12000 samples: 4.5 MB of records, 3 batches of 2 MiB
    old, new = write_pair(tmp_path, rec, skip={("/stage/y", 7000), ("/excitation/r1", 11999)})
    assert mcap_file(new).read_bytes() == mcap_file(old).read_bytes()
    assert (new / "metadata.yaml").read_text() == (old / "metadata.yaml").read_text()


def test_same_bytes_with_qos_option(tmp_path):
    qos = {"/stage/y": "latched", "/experiment/plan": "experiment"}
    old, new = write_pair(tmp_path, qos=qos)
    assert mcap_file(new).read_bytes() == mcap_file(old).read_bytes()
    meta = yaml.safe_load((new / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    depth = {
        t["topic_metadata"]["name"]: t["topic_metadata"]["offered_qos_profiles"][0]["depth"]
        for t in meta["topics_with_message_count"]
    }
    assert depth["/stage/y"] == 1 and depth["/experiment/plan"] == 5000 and depth["/stage/u"] == 5000


# --------------------------------------------------------------------------------------
# independent readers
# --------------------------------------------------------------------------------------


@pytest.mark.parametrize("compression", ["zstd", "lz4", None])
def test_read_bag_gives_back_the_record_bit_for_bit(tmp_path, compression):
    bag = write_record(tmp_path / "run", REC, compression=compression)
    rec = read_bag(bag, check_excitation=False)  # awkward values, not the plan's excitation
    assert rec.plan == REC.plan
    for m in ("A", "B", "C", "D"):
        np.testing.assert_array_equal(getattr(rec.controller, m), getattr(REC.controller, m))
    assert rec.controller.dt == REC.controller.dt
    assert rec.k.tolist() == list(range(N))
    for field in ("y", "u", "r1", "r2"):
        got, want = getattr(rec, field), getattr(REC, field)
        assert got.shape == want.shape
        assert got.view(np.uint64).tolist() == want.view(np.uint64).tolist()  # -0.0 and subnormals too


def _mcap_view(path: Path) -> dict:
    """Everything the mcap library's seeking reader reports, CRCs validated."""
    with path.open("rb") as f:
        reader = make_reader(f, validate_crcs=True)
        header = reader.get_header()
        s = reader.get_summary()
        messages = [
            (sch.name, ch.topic, msg.channel_id, msg.log_time, msg.publish_time, msg.sequence, msg.data)
            for sch, ch, msg in reader.iter_messages(log_time_order=False)
        ]
    st_ = s.statistics
    return {
        "header": (header.profile, header.library),
        "schemas": {i: (x.name, x.encoding, x.data) for i, x in s.schemas.items()},
        "channels": {
            i: (c.topic, c.message_encoding, c.schema_id, c.metadata) for i, c in s.channels.items()
        },
        "statistics": (
            st_.message_count,
            st_.schema_count,
            st_.channel_count,
            st_.chunk_count,
            st_.message_start_time,
            st_.message_end_time,
            dict(st_.channel_message_counts),
        ),
        "chunk_indexes": [
            (
                c.chunk_start_offset,
                c.chunk_length,
                c.message_start_time,
                c.message_end_time,
                dict(c.message_index_offsets),
                c.message_index_length,
                c.compression,
                c.compressed_size,
                c.uncompressed_size,
            )
            for c in s.chunk_indexes
        ],
        "messages": messages,
    }


@pytest.mark.parametrize(("compression", "legacy"), [("zstd", False), ("lz4", False), (None, False),
                                                     ("zstd", True)])
def test_mcap_reader_sees_the_same_bag(tmp_path, compression, legacy):
    old, new = write_pair(tmp_path, skip=SKIPS, chunk_size=2048, compression=compression, legacy=legacy)
    a, b = _mcap_view(mcap_file(old)), _mcap_view(mcap_file(new))
    assert b == a
    assert b["header"] == ("ros2", f"rcrid-bag; mcap-python/{mcap.__version__}")
    types = EXPERIMENT_TOPICS if legacy else RIG_TOPICS
    assert {v[0] for v in b["schemas"].values()} == set(types.values())
    topics = {i: c[0] for i, c in b["channels"].items()}
    assert sorted(topics.values()) == sorted(EXPERIMENT_TOPICS)
    assert all(set(c[3]) == {"offered_qos_profiles", "topic_type_hash"} for c in b["channels"].values())
    skipped = {t: sum(1 for s in SKIPS if s[0] == t) for t in EXPERIMENT_TOPICS}
    expect = {
        t: (1 if t in ("/experiment/plan", "/controller/cexp") else N - skipped[t]) for t in topics.values()
    }
    assert {topics[i]: c for i, c in b["statistics"][6].items()} == expect
    assert b["statistics"][0] == len(b["messages"]) == 2 + 5 * N - len(SKIPS)
    assert b["statistics"][3] == len(b["chunk_indexes"]) > 10
    assert b["statistics"][4:6] == (0, (N - 1) * TS_NS)
    # the non-seeking reader unpacks every chunk, validating its CRC, while it walks all records
    for path in (mcap_file(old), mcap_file(new)):
        with path.open("rb") as f:
            records = list(StreamReader(f, validate_crcs=True).records)
        assert sum(type(r).__name__ == "Message" for r in records) == b["statistics"][0]
        assert sum(type(r).__name__ == "MessageIndex" for r in records) >= b["statistics"][3]
    with mcap_file(old).open("rb") as fa, mcap_file(new).open("rb") as fb:
        assert list(StreamReader(fb).records) == list(StreamReader(fa).records)


@pytest.mark.parametrize("compression", ["zstd", None])
def test_rosbags_anyreader_sees_the_same_bag(tmp_path, compression):
    from rosbags.highlevel import AnyReader

    old, new = write_pair(tmp_path, skip=SKIPS, chunk_size=4096, compression=compression)
    views = []
    for bag in (old, new):
        with AnyReader([bag]) as reader:
            conns = sorted(
                (
                    c.topic,
                    c.msgtype,
                    c.msgcount,
                    c.ext.serialization_format,
                    str(c.ext.offered_qos_profiles),
                    c.digest,
                )
                for c in reader.connections
            )
            msgs = [(c.topic, t, bytes(raw)) for c, t, raw in reader.messages()]
            decoded = {topic: [] for topic in SAMPLE_TOPICS}
            for c, _, raw in reader.messages():
                if c.topic in decoded:
                    m = reader.deserialize(raw, c.msgtype)
                    assert c.msgtype == "sensor_msgs/msg/JointState" and list(m.name) == ["x", "y"]
                    assert m.header.frame_id == "" and m.velocity.size == 0
                    field = by_name(c.topic).field
                    other = "effort" if field == "position" else "position"
                    assert getattr(m, other).size == 0
                    k = (m.header.stamp.sec * 10**9 + m.header.stamp.nanosec) // TS_NS
                    decoded[c.topic].append((k, *getattr(m, field), 0.0))
            views.append((conns, msgs, decoded, reader.duration, reader.message_count))
    assert views[1][:2] == views[0][:2]
    conns, msgs, decoded, _, count = views[1]
    assert count == len(msgs) == 2 + 5 * N - len(SKIPS)
    assert {c[0]: c[2] for c in conns}["/clock"] == N
    for topic, rows in decoded.items():
        field = getattr(REC, FIELDS[topic])
        ks = [r[0] for r in rows]
        assert ks == [k for k in range(N) if (topic, k) not in SKIPS]
        got = np.array([r[1:3] for r in rows])
        assert got.view(np.uint64).tolist() == field[ks].view(np.uint64).tolist()
        assert all(r[3] == 0.0 for r in rows)


def _summary_crc_ok(buf: bytes) -> tuple[int, int]:
    """(stored, computed) summary CRC per the spec: the summary through summary_offset_start."""
    footer = len(buf) - 8 - 29  # footer record: 1 + 8 + 8 + 8 + 4 bytes before the magic
    op, length, summary_start, _offset_start, crc = struct.unpack_from("<BQQQI", buf, footer)
    assert (op, length) == (0x02, 20)
    return crc, zlib.crc32(buf[summary_start : footer + 1 + 8 + 16])


def test_crcs_are_right_and_catch_corruption(tmp_path):
    bag = write_record(tmp_path / "run", REC, chunk_size=4096, compression=None)
    buf = bytearray(mcap_file(bag).read_bytes())
    stored, computed = _summary_crc_ok(bytes(buf))
    assert stored == computed != 0
    with mcap_file(bag).open("rb") as f:
        chunks = make_reader(f).get_summary().chunk_indexes
    for c in chunks:  # each chunk's uncompressed CRC over its records (compression "")
        start = c.chunk_start_offset + 9
        _t0, _t1, size, crc = struct.unpack_from("<QQQI", buf, start)
        records = buf[c.chunk_start_offset + c.chunk_length - size : c.chunk_start_offset + c.chunk_length]
        assert crc == zlib.crc32(records) != 0 and size == c.uncompressed_size
    # one flipped bit in the last byte of a message in chunk 3: every CRC-checking reader objects
    last = chunks[3].chunk_start_offset + chunks[3].chunk_length - 1
    buf[last] ^= 0x01
    mcap_file(bag).write_bytes(bytes(buf))
    with mcap_file(bag).open("rb") as f, pytest.raises(CRCValidationError):
        list(make_reader(f, validate_crcs=True).iter_messages())
    with pytest.raises(CorruptBagError, match="CRC"):
        read_bag(bag)


# --------------------------------------------------------------------------------------
# skip and refusals
# --------------------------------------------------------------------------------------


def _present(bag: Path) -> set[tuple[str, int]]:
    out = set()
    with mcap_file(bag).open("rb") as f:
        for _, ch, msg in make_reader(f, validate_crcs=True).iter_messages():
            if ch.topic == "/clock":
                out.add((ch.topic, decode_clock(msg.data)))
            elif ch.topic in SAMPLE_TOPICS:
                k = JointStateLayout(("x", "y"), by_name(ch.topic).field).decode(msg.data)[0]
                assert msg.log_time == msg.publish_time == k * TS_NS
                out.add((ch.topic, k))
    return out


@pytest.mark.parametrize(
    ("skip", "error"),
    [
        (SKIPS, SampleIndexError),
        ({("/stage/u", k) for k in range(N // 2, N)}, IndexRangeMismatchError),  # a topic's second half
        ([("/excitation/r2", np.int64(7)), ("/excitation/r2", 7)], SampleIndexError),  # numpy int, twice
    ],
    ids=["few", "half-topic", "numpy-duplicate"],
)
def test_skip_drops_exactly_the_named_messages(tmp_path, skip, error):
    bag = write_record(tmp_path / "run", REC, skip=skip, chunk_size=2048)
    wanted = {(t, int(k)) for t, k in skip}
    everything = {(t, k) for t in ("/clock", *SAMPLE_TOPICS) for k in range(N)}
    assert _present(bag) == everything - wanted
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    counts = {t["topic_metadata"]["name"]: t["message_count"] for t in meta["topics_with_message_count"]}
    for topic in SAMPLE_TOPICS:
        assert counts[topic] == N - sum(1 for t, _ in wanted if t == topic)
    assert meta["message_count"] == 2 + 5 * N - len(wanted)
    with pytest.raises(error):  # what read_bag makes of the lost messages
        read_bag(bag)


@pytest.mark.parametrize(
    ("skip", "match"),
    [
        ({("/clock", 3)}, "topic not one of"),
        ({("/stage/q", 3)}, "topic not one of"),
        ({("/stage/u", N)}, f"the record has no sample {N}"),
        ({("/stage/u", -1)}, "the record has no sample -1"),
        ([("/stage/u", 1.5)], "not a .topic, integer k. pair"),
        ([("/stage/u",)], "not a .topic, integer k. pair"),
        (["/stage/u"], "not a .topic, integer k. pair"),
        ([(["/stage/u"], 1)], "topic not one of"),
    ],
)
def test_skip_refuses_entries_that_name_no_message(tmp_path, skip, match):
    with pytest.raises(BagInputError, match=match):
        write_record(tmp_path / "run", REC, skip=skip)
    assert not (tmp_path / "run").exists()


def _with(**changes) -> ExperimentRecord:
    d = {f: getattr(REC, f) for f in ("plan", "controller", "k", "y", "u", "r1", "r2", "source")}
    d.update(changes)
    return ExperimentRecord(**d)


@pytest.mark.parametrize(
    ("record", "error", "match"),
    [
        (
            _with(y=REC.y[:, :1]),
            BagInputError,
            r"record.y \(/stage/y\) has shape \(300, 1\), expected \(300, 2\)",
        ),
        (_with(u=REC.u[:-1]), BagInputError, r"record.u \(/stage/u\) has shape \(299, 2\)"),
        (_with(r2=np.zeros((N, 3))), BagInputError, r"record.r2 .* expected \(300, 2\)"),
        (_with(k=np.arange(N) - 1), BagInputError, "message 0: sample index k = -1 is negative"),
        (_with(k=np.arange(N).reshape(3, -1)), BagInputError, "must be 1-D"),
        (_with(k=np.full(N, 2**62)), BagInputError, "overflows the int32 seconds"),
    ],
)
def test_bad_record_is_refused_before_anything_is_written(tmp_path, record, error, match):
    with pytest.raises(error, match=match):
        write_record(tmp_path / "run", record)
    assert not (tmp_path / "run").exists()


def test_writer_options_are_checked_like_bagwriter(tmp_path):
    write_record(tmp_path / "run", REC)
    with pytest.raises(BagExistsError):
        write_record(tmp_path / "run", REC)
    with pytest.raises(BagError, match="compression 'gzip'"):
        write_record(tmp_path / "b", REC, compression="gzip")
    with pytest.raises(BagError, match="QoS profile 'best'"):
        write_record(tmp_path / "c", REC, qos={"/stage/y": "best"})
    with pytest.raises(BagError, match="QoS given for topics not recorded"):
        write_record(tmp_path / "d", REC, qos={"/nope": "latched"})
    with pytest.raises(BagInputError, match="chunk_size must be an int"):
        write_record(tmp_path / "e", REC, chunk_size=4096.0)
    with pytest.raises(TypeError):
        write_record(tmp_path / "f", REC, chunk_sise=4096)  # a typo is not silently ignored
    assert not any((tmp_path / x).exists() for x in "bcdf")


# --------------------------------------------------------------------------------------
# write_mcap on its own, against mcap.writer.Writer
# --------------------------------------------------------------------------------------

_COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, None: CompressionType.NONE}


@st.composite
def scenarios(draw):
    """Schemas, channels, message groups and a write order, of every awkward kind."""
    n_schemas = draw(st.integers(0, 3))
    schemas = [
        Schema(i + 1, f"pkg/msg/T{i}", "ros2msg", draw(st.binary(max_size=30))) for i in range(n_schemas)
    ]
    text = st.text(max_size=8)
    channels = [
        Channel(
            i + 1,
            draw(st.integers(0, n_schemas)),
            f"/t{i}",
            "cdr",
            draw(st.dictionaries(text, text, max_size=2)),
        )
        for i in range(draw(st.integers(1, 4)))
    ]
    groups, data = [], []
    for _ in range(draw(st.integers(1, 5))):
        m = draw(st.integers(0, 25))
        size = draw(st.sampled_from([0, 1, 7, 12, 52, "fields"]))
        times = st.lists(st.integers(0, 2**63 - 1), min_size=m, max_size=m)
        if size == "fields":
            payload, rows = draw(field_payloads(m))
        else:
            raw = draw(st.binary(min_size=m * size, max_size=m * size))
            payload = np.frombuffer(raw, np.uint8).reshape(m, size)
            rows = [raw[i * size : (i + 1) * size] for i in range(m)]
        data.append(rows)
        publish = draw(st.none() | times.map(lambda v: np.array(v, dtype=np.uint64)))
        seq = draw(
            st.integers(0, 2**32 - 1)
            | st.lists(st.integers(0, 2**32 - 1), min_size=m, max_size=m).map(
                lambda v: np.array(v, dtype=np.uint32)
            )
        )
        groups.append(
            MessageGroup(
                draw(st.sampled_from([c.id for c in channels])),
                np.array(draw(times), dtype=np.uint64),
                payload,
                publish,
                seq,
            )
        )
    rows = [(gi, r) for gi, g in enumerate(groups) for r in range(g.log_time.size)]
    # runs (in-place path), shuffles and repeats (indexed path)
    order = draw(st.lists(st.sampled_from(rows), max_size=120) if rows else st.just([]))
    if rows and draw(st.booleans()):
        order = sorted(rows, key=lambda x: x[1]) + order
    return schemas, channels, groups, order, data


_FIELDS = np.dtype(
    {
        "names": ["a", "b", "c"],
        "formats": ["<u4", "<f8", ("<i2", (2,))],
        "offsets": [1, 5, 13],
        "itemsize": 20,
    }
)


@st.composite
def field_payloads(draw, m):
    """A FieldPayload of m rows (unaligned scalar, float and sub-array fields), and its bytes
    per row built independently with struct."""
    template = draw(st.binary(min_size=20, max_size=20))
    a = draw(st.lists(st.integers(0, 2**32 - 1), min_size=m, max_size=m))
    b = draw(st.lists(st.floats(width=64), min_size=m, max_size=m))
    c = draw(
        st.lists(
            st.tuples(st.integers(-(2**15), 2**15 - 1), st.integers(-(2**15), 2**15 - 1)),
            min_size=m,
            max_size=m,
        )
    )
    rows = []
    for i in range(m):
        buf = bytearray(template)
        struct.pack_into("<I", buf, 1, a[i])
        struct.pack_into("<d", buf, 5, b[i])
        struct.pack_into("<hh", buf, 13, *c[i])
        rows.append(bytes(buf))
    fields = {
        "a": np.array(a, dtype=np.int64),
        "b": np.array(b, dtype=np.float64),
        "c": np.array(c, dtype=np.int16).reshape(m, 2),
    }
    return FieldPayload(_FIELDS, template, fields), rows


def _reference(
    schemas, channels, groups, order, data, chunk_size, compression, profile="ros2", library="test"
):
    """The file mcap.writer.Writer writes for the same calls."""
    buf = io.BytesIO()
    w = McapWriter(buf, chunk_size=chunk_size, compression=_COMPRESSION[compression])
    w.start(profile=profile, library=library)
    for s in schemas:
        assert w.register_schema(s.name, s.encoding, s.data) == s.id
    for c in channels:
        assert w.register_channel(c.topic, c.message_encoding, c.schema_id, dict(c.metadata)) == c.id
    for gi, r in order:
        g = groups[gi]
        pub = g.log_time if g.publish_time is None else g.publish_time
        seq = g.sequence if np.ndim(g.sequence) == 0 else g.sequence[r]
        w.add_message(g.channel_id, int(g.log_time[r]), data[gi][r], int(pub[r]), int(seq))
    w.finish()
    return buf.getvalue()


@given(
    scenario=scenarios(),
    chunk_size=st.sampled_from([0, 1, 60, 300, 2000, 10**6]),
    compression=st.sampled_from(["zstd", "lz4", None]),
    batch_bytes=st.sampled_from([1, 200, 5000, 10**7]),
)
@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
def test_write_mcap_writes_what_the_mcap_writer_writes(scenario, chunk_size, compression, batch_bytes):
    schemas, channels, groups, order, data = scenario
    want = _reference(schemas, channels, groups, order, data, chunk_size, compression)
    out = io.BytesIO()
    g = np.array([o[0] for o in order], dtype=np.int64)
    r = np.array([o[1] for o in order], dtype=np.int64)
    stats = write_mcap(
        out,
        schemas=schemas,
        channels=channels,
        groups=groups,
        group=g,
        row=r,
        profile="ros2",
        library="test",
        chunk_size=chunk_size,
        compression=compression,
        batch_bytes=batch_bytes,
    )
    assert out.getvalue() == want
    assert stats.size == len(want) and stats.message_count == len(order)
    assert sum(stats.channel_message_counts.values()) == len(order)


def test_write_mcap_structured_payloads_and_no_messages():
    xy = np.zeros(3, dtype=[("a", "<u4"), ("b", "<f8")])  # a packed 12-byte structured payload
    xy["a"], xy["b"] = [1, 2, 3], [0.5, -0.0, 1e300]
    ch = [Channel(1, 0, "/x", "cdr", {})]
    out = io.BytesIO()
    stats = write_mcap(
        out,
        schemas=[],
        channels=ch,
        groups=[MessageGroup(1, np.array([5, 6, 7]), xy)],
        group=np.zeros(3, int),
        row=np.arange(3),
    )
    with io.BytesIO(out.getvalue()) as f:
        got = [(m.log_time, m.data) for _, _, m in make_reader(f, validate_crcs=True).iter_messages()]
    assert got == [(5 + i, xy[i].tobytes()) for i in range(3)]
    assert (stats.message_start_time, stats.message_end_time, stats.chunk_count) == (5, 7, 1)
    empty = io.BytesIO()
    stats = write_mcap(
        empty, schemas=[], channels=ch, groups=[], group=np.zeros(0, int), row=np.zeros(0, int)
    )
    assert empty.getvalue() == _reference([], ch, [], [], [], 1024 * 1024, "zstd", profile="", library="")
    assert (stats.message_count, stats.chunk_count, stats.channel_message_counts) == (0, 0, {})


def test_record_layout_matches_the_spec():
    dt = message_record_dtype(52)
    assert dt.itemsize == MESSAGE_HEADER_SIZE + 52 == 83
    rec = np.zeros(1, dt)
    rec["opcode"], rec["length"], rec["channel_id"] = 0x05, 74, 3
    rec["sequence"], rec["log_time"], rec["publish_time"] = 9, 2**40 + 1, 2**41
    assert rec.tobytes()[:31] == struct.pack("<BQHIQQ", 0x05, 74, 3, 9, 2**40 + 1, 2**41)
    assert message_record_dtype(0).itemsize == 31 and "data" not in message_record_dtype(0).names
    with pytest.raises(BagInputError, match="negative"):
        message_record_dtype(-1)


def test_chunk_starts_closes_a_chunk_after_the_message_that_passes_chunk_size():
    offsets = np.arange(0, 101, 10)  # ten 10-byte records
    assert chunk_starts(offsets, 25).tolist() == [0, 3, 6, 9]  # 30 > 25 closes after the third
    assert chunk_starts(offsets, 30).tolist() == [0, 4, 8]  # 30 is not > 30
    assert chunk_starts(offsets, 25, first_prefix=20).tolist() == [0, 1, 4, 7]
    assert chunk_starts(offsets, 0).tolist() == list(range(10))
    assert chunk_starts(offsets, 10**9, first_prefix=10**10).tolist() == [0, 1]
    assert chunk_starts(np.zeros(1, np.int64), 25).tolist() == []


_FP_FIELDS = {"a": np.arange(2), "b": np.zeros(2), "c": np.zeros((2, 2), np.int16)}


def _fp(dtype=_FIELDS, template=bytes(20), fields=None) -> MessageGroup:
    return MessageGroup(
        1, np.array([0, 1]), FieldPayload(dtype, template, _FP_FIELDS if fields is None else fields)
    )


_CH = [Channel(1, 0, "/a", "cdr", {}), Channel(2, 1, "/b", "cdr", {})]
_SCH = [Schema(1, "t", "ros2msg", b"")]
_G = [MessageGroup(1, np.array([0, 1]), np.zeros((2, 4), np.uint8))]


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"channels": [_CH[0], Channel(1, 0, "/c", "cdr")]}, "channel ids must be unique"),
        ({"schemas": [_SCH[0], _SCH[0]]}, "schema ids must be unique"),
        ({"schemas": [Schema(0, "t", "", b"")]}, "schema ids must be unique and in 1..65535"),
        ({"schemas": []}, r"channel 2 \(/b\) refers to undeclared schema 1"),
        (
            {"groups": [MessageGroup(3, np.array([0]), np.zeros((1, 4), np.uint8))], "row": np.zeros(2, int)},
            "channel 3 is not declared",
        ),
        ({"row": np.array([0, 2])}, "message 1 names row 2 of group 0, which has 2"),
        ({"group": np.array([0, 1])}, "message 1 names group 1 of 1"),
        ({"group": np.array([0.0, 0.0])}, "1-D integer arrays"),
        ({"groups": [MessageGroup(1, np.array([0, -5]), np.zeros((2, 4), np.uint8))]}, "negative time -5"),
        (
            {"groups": [MessageGroup(1, np.array([0.0, 1.0]), np.zeros((2, 4), np.uint8))]},
            "integer nanoseconds",
        ),
        ({"groups": [MessageGroup(1, np.array([0, 1]), np.zeros((2, 4, 1), np.uint8))]}, "payload must be"),
        (
            {"groups": [MessageGroup(1, np.array([0, 1]), np.zeros((3, 4), np.uint8))]},
            r"expected shape \(3,\)",
        ),
        (
            {"groups": [MessageGroup(1, np.array([0, 1]), np.array([b"x", 1], dtype=object))]},
            "Python objects",
        ),
        (
            {"groups": [MessageGroup(1, np.array([0, 1]), np.zeros((2, 4), np.uint8), sequence=2**32)]},
            "outside uint32",
        ),
        (
            {
                "groups": [
                    MessageGroup(1, np.array([0, 1]), np.zeros((2, 4), np.uint8), sequence=np.array([1]))
                ]
            },
            "sequence must be",
        ),
        (
            {"groups": [_fp(fields={"a": np.arange(2)})]},
            r"fields \['a'\] are not the dtype's \['a', 'b', 'c'\]",
        ),
        ({"groups": [_fp(template=b"x")]}, "template of 1 bytes for a 20-byte dtype"),
        ({"groups": [_fp(fields={**_FP_FIELDS, "c": np.zeros((2, 3), np.int16)})]}, "field 'c' has shape"),
        ({"groups": [_fp(fields={**_FP_FIELDS, "b": np.zeros(3)})]}, r"field 'b' has shape \(3,\)"),
        (
            {"groups": [_fp(fields={**_FP_FIELDS, "a": np.zeros(2)})]},
            "field 'a' of dtype float64 does not cast",
        ),
        ({"groups": [_fp(fields={**_FP_FIELDS, "a": np.array([0, -1])})]}, "values outside uint32"),
        ({"groups": [_fp(fields={**_FP_FIELDS, "b": np.zeros(2, complex)})]}, "dtype complex128 does not"),
        ({"groups": [_fp(dtype=np.dtype("V20"))]}, "has no fields"),
        ({"compression": "bz2"}, "compression 'bz2'"),
        ({"chunk_size": True}, "chunk_size must be an int"),
    ],
)
def test_write_mcap_refuses_inconsistent_input(kwargs, match):
    args = {"schemas": _SCH, "channels": _CH, "groups": _G, "group": np.zeros(2, int), "row": np.arange(2)}
    args.update(kwargs)
    out = io.BytesIO()
    with pytest.raises(BagInputError, match=match):
        write_mcap(out, **args)
    assert out.getvalue() == b""  # refused before the first byte
