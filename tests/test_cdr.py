"""Fixed-layout CDR codec against rclpy's own serializer (the CDR truth)."""

from __future__ import annotations

import numpy as np
import pytest
from geometry_msgs.msg import PointStamped, Vector3Stamped
from hypothesis import given, settings
from hypothesis import strategies as st
from rclpy.serialization import deserialize_message, serialize_message
from rosgraph_msgs.msg import Clock
from std_msgs.msg import String

from rcrid_nodes.cdr import (
    CLOCK_DTYPE,
    CLOCK_SIZE,
    XY_STAMPED_DTYPE,
    XY_STAMPED_SIZE,
    decode_clock,
    decode_string,
    decode_xy_stamped,
    decode_xy_stamped_array,
    decode_xy_stamped_many,
    encode_clock,
    encode_clock_array,
    encode_string,
    encode_xy_stamped,
    encode_xy_stamped_array,
)
from rcrid_nodes.errors import CdrError, RcridError
from rcrid_nodes.lti import TS_NS, index_to_stamp

K_MAX = 2**31 * 1_000_000_000 // TS_NS - 1  # last sample whose stamp fits int32 seconds
finite = st.floats(allow_nan=False, allow_infinity=False, width=64)


def _ros_stamped(cls, k, x, y):
    m = cls()
    m.header.frame_id = "stage"
    m.header.stamp.sec, m.header.stamp.nanosec = index_to_stamp(k)
    v = m.point if cls is PointStamped else m.vector
    v.x, v.y = x, y
    return m, v


@pytest.mark.parametrize("cls", [PointStamped, Vector3Stamped])
@given(k=st.integers(0, K_MAX), x=finite, y=finite)
@settings(max_examples=150, deadline=None)
def test_xy_stamped_matches_rclpy(cls, k, x, y):
    ours = encode_xy_stamped(k, x, y)
    m = deserialize_message(ours, cls)
    v = m.point if cls is PointStamped else m.vector
    assert m.header.frame_id == "stage"
    assert m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec == k * TS_NS
    assert (v.x, v.y, v.z) == (x, y, 0.0)
    ref, _ = _ros_stamped(cls, k, x, y)
    theirs = serialize_message(ref)
    assert len(theirs) == len(ours) == XY_STAMPED_SIZE
    # rclpy may leave junk in the 6 padding bytes 22..27; everything else is identical
    assert ours[:22] == theirs[:22] and ours[28:] == theirs[28:]
    assert ours[22:28] == bytes(6)
    assert decode_xy_stamped(theirs) == (k, x, y)


def test_decoder_ignores_padding_and_options_bytes():
    buf = bytearray(encode_xy_stamped(7, 1.5, -2.5))
    buf[22:28] = b"junk!!"
    buf[2:4] = b"\x12\x34"
    assert decode_xy_stamped(bytes(buf)) == (7, 1.5, -2.5)
    k, xy = decode_xy_stamped_many([bytes(buf)] * 3)
    assert k.tolist() == [7] * 3 and xy.tolist() == [[1.5, -2.5]] * 3


@given(k=st.integers(0, K_MAX))
@settings(max_examples=100, deadline=None)
def test_clock_matches_rclpy(k):
    c = Clock()
    c.clock.sec, c.clock.nanosec = index_to_stamp(k)
    theirs = serialize_message(c)
    assert encode_clock(k) == theirs and len(theirs) == CLOCK_SIZE
    assert decode_clock(theirs) == k


@given(s=st.text(alphabet=st.characters(blacklist_characters="\x00", codec="utf-8")))
@settings(max_examples=150, deadline=None)
def test_string_matches_rclpy(s):
    theirs = serialize_message(String(data=s))
    assert encode_string(s) == theirs
    assert deserialize_message(encode_string(s), String).data == s
    assert decode_string(theirs) == s
    assert decode_string(theirs + b"\x00\x00") == s  # tolerated trailing alignment


def test_vectorised_equals_scalar_and_rclpy():
    rng = np.random.default_rng(0)
    ks = rng.integers(0, 10**9, 500)
    vals = rng.normal(size=(500, 2)) * 10.0 ** rng.integers(-300, 300, (500, 2))
    msgs = []
    for i, (k, (x, y)) in enumerate(zip(ks, vals, strict=True)):
        cls = PointStamped if i % 2 else Vector3Stamped
        msgs.append(serialize_message(_ros_stamped(cls, int(k), float(x), float(y))[0]))
    k, xy = decode_xy_stamped_many(msgs)
    assert k.dtype == np.int64 and xy.shape == (500, 2)
    scalar = [decode_xy_stamped(m) for m in msgs]
    assert k.tolist() == [s[0] for s in scalar] == ks.tolist()
    np.testing.assert_array_equal(xy, np.array([s[1:] for s in scalar]))
    np.testing.assert_array_equal(xy, vals)
    k0, xy0 = decode_xy_stamped_many([])
    assert k0.shape == (0,) and xy0.shape == (0, 2)


def _other_frame(frame):
    m, _ = _ros_stamped(PointStamped, 3, 1.0, 2.0)
    m.header.frame_id = frame
    return serialize_message(m)


@pytest.mark.parametrize(
    ("buf", "match"),
    [
        (encode_xy_stamped(1, 0.0, 0.0)[:-1], "expected 52 bytes"),
        (encode_xy_stamped(1, 0.0, 0.0) + b"\x00", "expected 52 bytes"),
        (_other_frame("stagf"), "frame_id is b'stagf'"),
        (_other_frame("map"), "expected 52 bytes"),
        (b"\x01\x00\x00\x00" + encode_xy_stamped(1, 0.0, 0.0)[4:], "not little-endian CDR"),
        (
            serialize_message(_ros_stamped(PointStamped, 0, 0.0, 0.0)[0])[:4]
            + (3).to_bytes(4, "little")
            + (123).to_bytes(4, "little")
            + encode_xy_stamped(0, 0, 0)[12:],
            "not a multiple of Ts",
        ),
    ],
)
def test_bad_stamped_raises(buf, match):
    with pytest.raises(CdrError, match=match):
        decode_xy_stamped(buf)
    good = encode_xy_stamped(9, 1.0, 1.0)
    with pytest.raises(CdrError, match=f"message 2: .*{match}"):
        decode_xy_stamped_many([good, good, buf, good])


def test_bad_stamp_in_vectorised_path_names_message():
    good = encode_xy_stamped(9, 1.0, 1.0)
    bad = bytearray(good)
    bad[8:12] = (400_001).to_bytes(4, "little")  # nanosec off the sample grid
    with pytest.raises(CdrError, match="message 1: .*not a multiple of Ts"):
        decode_xy_stamped_many([good, bytes(bad), good])


def test_bad_clock_and_string_raise():
    with pytest.raises(CdrError, match="Clock: expected 12 bytes"):
        decode_clock(encode_clock(1) + b"\x00")
    with pytest.raises(CdrError, match="shorter than the minimum"):
        decode_string(b"\x00\x01\x00\x00")
    with pytest.raises(CdrError, match="length field 100"):
        decode_string(b"\x00\x01\x00\x00" + (100).to_bytes(4, "little") + b"ab\x00")
    with pytest.raises(CdrError, match="not NUL-terminated"):
        decode_string(b"\x00\x01\x00\x00" + (3).to_bytes(4, "little") + b"abc")
    with pytest.raises(CdrError, match="NUL character"):
        encode_string("a\x00b")
    with pytest.raises(CdrError, match="negative"):
        encode_xy_stamped(-1, 0.0, 0.0)
    with pytest.raises(CdrError, match="overflows"):
        encode_clock(K_MAX + 1)
    assert issubclass(CdrError, RcridError) and issubclass(CdrError, ValueError)


# awkward doubles: signed zero, subnormals, extremes, infinities, NaNs with payloads
_AWKWARD = np.array([0.0, -0.0, 5e-324, -2.2250738585072014e-308, 1.7976931348623157e308,
                     np.inf, -np.inf, np.nan, 1 / 3, -1e-300])
_NAN_PAYLOAD = np.array([0x7FF8_0000_DEAD_BEEF, 0xFFF0_0000_0000_0001], dtype=np.uint64).view(np.float64)


@given(ks=st.lists(st.integers(0, K_MAX), min_size=0, max_size=40), seed=st.integers(0, 2**32 - 1))
@settings(max_examples=60, deadline=None)
def test_array_encoders_equal_scalar_encoders_byte_for_byte(ks, seed):
    rng = np.random.default_rng(seed)
    k = np.array(ks, dtype=np.int64)
    pool = np.concatenate([_AWKWARD, _NAN_PAYLOAD, rng.normal(size=8) * 10.0 ** rng.integers(-300, 300, 8)])
    xy = rng.choice(pool, size=(k.size, 2))
    a = encode_xy_stamped_array(k, xy)
    assert a.dtype == XY_STAMPED_DTYPE and a.shape == (k.size,)
    # struct.pack("d") keeps the bits of a NaN payload, so the byte streams must agree exactly
    assert a.tobytes() == b"".join(encode_xy_stamped(int(kk), float(x), float(y))
                                   for kk, (x, y) in zip(k, xy, strict=True))
    c = encode_clock_array(k)
    assert c.dtype == CLOCK_DTYPE and c.tobytes() == b"".join(encode_clock(int(kk)) for kk in k)
    if k.size:
        finite = np.where(np.isfinite(xy), xy, 0.0)
        k2, xy2 = decode_xy_stamped_array(encode_xy_stamped_array(k, finite).tobytes(), k.size)
        assert k2.tolist() == k.tolist()
        assert xy2.view(np.uint64).tolist() == finite.view(np.uint64).tolist()


def test_array_encoders_accept_unsigned_and_empty():
    k = np.array([0, 1, 2500], dtype=np.uint32)
    assert encode_clock_array(k).tobytes() == b"".join(encode_clock(i) for i in (0, 1, 2500))
    assert encode_xy_stamped_array(np.zeros(0, np.int64), np.zeros((0, 2))).shape == (0,)
    assert encode_clock_array(np.zeros(0, np.int64)).shape == (0,)


@pytest.mark.parametrize(
    ("k", "xy", "match"),
    [
        (np.array([0, 5, -1]), np.zeros((3, 2)), "message 2: sample index k = -1 is negative"),
        (np.array([K_MAX, K_MAX + 1]), np.zeros((2, 2)), "message 1: .*overflows the int32 seconds"),
        (np.array([2**63 - 1]), np.zeros((1, 2)), "message 0: .*overflows"),
        (np.array([0.0, 1.0]), np.zeros((2, 2)), "1-D integer array"),
        (np.array([0, 1]), np.zeros((2, 3)), r"xy of shape \(n, 2\)"),
        (np.array([0, 1]), np.zeros((3, 2)), r"xy of shape \(n, 2\)"),
        (np.array([[0, 1]]), np.zeros((1, 2)), r"xy of shape \(n, 2\)"),
    ],
)
def test_array_encoders_refuse_bad_input(k, xy, match):
    with pytest.raises(CdrError, match=match):
        encode_xy_stamped_array(k, xy)
    if xy.shape == (k.size, 2) and k.ndim == 1:
        with pytest.raises(CdrError, match=match):
            encode_clock_array(k)


# --------------------------------------------------------------------------------------
# JointState: the rig's sample messages for n axes, against rosbags' CDR serializer
# --------------------------------------------------------------------------------------

from rcrid_nodes.cdr import (  # noqa: E402
    JointStateLayout,
    parse_joint_state,
    sample_time_ns,
)

AXES = {1: ("x",), 2: ("x", "y"), 3: ("x", "y", "z")}


def _rosbags_joint_state(names, field, sec, nanosec, values):
    """The same message serialized by rosbags (an independent CDR implementation)."""
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    t = store.types
    arrays = {a: np.array(values if a == field else [], dtype=np.float64)
              for a in ("position", "velocity", "effort")}
    msg = t["sensor_msgs/msg/JointState"](
        header=t["std_msgs/msg/Header"](stamp=t["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec),
                                        frame_id=""),
        name=list(names), **arrays)
    return bytes(store.serialize_cdr(msg, "sensor_msgs/msg/JointState"))


@pytest.mark.parametrize("n", [1, 2, 3])
@pytest.mark.parametrize("field", ["position", "effort"])
@pytest.mark.parametrize("ts_ns", [400_000, 200_000, 1_000_000, 50_000])
@given(k=st.integers(0, 10**9), data=st.data())
@settings(max_examples=15, deadline=None)
def test_joint_state_equals_rosbags_bytes(n, field, ts_ns, k, data):
    values = data.draw(st.lists(finite, min_size=n, max_size=n))
    lay = JointStateLayout(AXES[n], field, ts_ns)
    ours = lay.encode(k, values)
    sec, nanosec = divmod(k * ts_ns, 1_000_000_000)
    assert ours == _rosbags_joint_state(AXES[n], field, sec, nanosec, values)
    assert len(ours) == lay.size
    assert lay.decode(ours) == (k, tuple(values))
    assert lay.encode_array(np.array([k]), np.array([values])).tobytes() == ours


@pytest.mark.parametrize(("names", "field"), [(("x",), "effort"), (("x", "y"), "position"),
                                              (("joint_1", "j2", "wrist_3"), "effort")])
def test_joint_state_rclpy_bytes_decode(names, field):
    """rclpy leaves junk in the padding and appends 8 bytes: both ignored."""
    from sensor_msgs.msg import JointState

    lay = JointStateLayout(names, field, 200_000)
    vals = [0.5 * (i + 1) for i in range(len(names))]
    m = JointState(name=list(names), **{field: vals})
    m.header.stamp.sec, m.header.stamp.nanosec = 3, 600_000  # k = 15003 at 200 us
    theirs = serialize_message(m)
    assert lay.size <= len(theirs) <= lay.size + 8
    assert lay.decode(theirs) == (15003, tuple(vals))
    k, v = lay.decode_many([theirs] * 4)
    assert k.tolist() == [15003] * 4 and v.tolist() == [vals] * 4
    back = deserialize_message(lay.encode(15003, vals), JointState)
    assert list(back.name) == list(names) and list(getattr(back, field)) == vals
    assert (back.header.stamp.sec, back.header.stamp.nanosec, back.header.frame_id) == (3, 600_000, "")
    p = parse_joint_state(theirs)
    assert p.name == tuple(names) and getattr(p, field) == tuple(vals)


def test_joint_state_many_equals_one_by_one():
    rng = np.random.default_rng(1)
    for n in (1, 2, 3):
        for field in ("position", "effort"):
            lay = JointStateLayout(AXES[n], field, 100_000)
            k = rng.integers(0, 10**8, 300)
            v = rng.normal(size=(300, n)) * 10.0 ** rng.integers(-300, 300, (300, n))
            a = lay.encode_array(k, v)
            assert a.dtype == lay.fields and a.dtype.itemsize == lay.size
            one_by_one = [lay.encode(int(kk), vv.tolist()) for kk, vv in zip(k, v, strict=True)]
            assert a.tobytes() == b"".join(one_by_one)
            k2, v2 = lay.decode_array(a.tobytes(), 300)
            assert k2.dtype == np.int64 and k2.tolist() == k.tolist()
            np.testing.assert_array_equal(v2, v)
            msgs = [a[i].tobytes() for i in range(300)]
            msgs[7] += b"\x00" * 4  # mixed lengths: the one-by-one path
            k3, v3 = lay.decode_many(msgs)
            assert k3.tolist() == k.tolist()
            np.testing.assert_array_equal(v3, v)
    k0, v0 = JointStateLayout(AXES[3], "effort").decode_many([])
    assert k0.shape == (0,) and v0.shape == (0, 3)


def _js(names=("x", "y"), field="position", values=(1.0, 2.0), stamp=(0, 400_000), frame="", **other):
    from sensor_msgs.msg import JointState

    m = JointState(name=list(names), **{field: list(values)}, **other)
    m.header.stamp.sec, m.header.stamp.nanosec = stamp
    m.header.frame_id = frame
    return serialize_message(m)


@pytest.mark.parametrize(
    ("buf", "match"),
    [
        (_js(names=("x", "z")), r"name is \['x', 'z'\], expected \['x', 'y'\]"),
        (_js(names=("x", "y", "z"), values=(1.0, 2.0, 3.0)), r"name is \['x', 'y', 'z'\]"),
        (_js(field="effort"), "position has 0 values, expected 2"),
        (_js(velocity=[0.0, 0.0]), "velocity has 2 values, expected 0"),
        (_js(values=(1.0,)), "position has 1 values, expected 2"),
        (_js(frame="stage"), "header.frame_id is 'stage', expected ''"),
        (_js(stamp=(0, 400_001)), "not a multiple of Ts = 400000 ns"),
        (b"\x01\x00\x00\x00" + _js()[4:], "not little-endian CDR"),
        (_js()[:30], "ends inside"),
        (_js() + bytes(9), "bytes after the message"),
    ],
)
def test_joint_state_mismatch_says_what_differs(buf, match):
    lay = JointStateLayout(("x", "y"), "position", 400_000)
    with pytest.raises(CdrError, match=match):
        lay.decode(buf)
    good = lay.encode(1, [0.0, 0.0])
    with pytest.raises(CdrError, match=f"message 2: .*{match}"):
        lay.decode_many([good, good, buf, good])


def test_joint_state_vectorised_path_names_the_bad_message():
    lay = JointStateLayout(("a", "b"), "effort", 400_000)
    a = bytearray(lay.encode_array(np.arange(5), np.ones((5, 2))).tobytes())
    a[3 * lay.size + 8 : 3 * lay.size + 12] = (400_001).to_bytes(4, "little")
    with pytest.raises(CdrError, match="message 3: .*not a multiple of Ts"):
        lay.decode_array(bytes(a), 5)
    b = bytearray(lay.encode_array(np.arange(5), np.ones((5, 2))).tobytes())
    b[lay.size + 36] = ord("c")  # second name "b" -> "c"
    with pytest.raises(CdrError, match=r"message 1: .*name is \['a', 'c'\]"):
        lay.decode_array(bytes(b), 5)
    with pytest.raises(CdrError, match="not 5 messages of"):
        lay.decode_array(bytes(b)[:-1], 5)


@pytest.mark.parametrize(
    ("args", "match"),
    [
        (((), "position"), "1 or more"),
        ((("x", "x"), "position"), "distinct"),
        ((("x", ""), "position"), "non-empty"),
        ((("x",), "velocity"), "field 'velocity'"),
        ((("x",), "position", 0), "positive integer"),
        ((("x",), "position", 4e5), "positive integer"),
    ],
)
def test_joint_state_layout_refuses_bad_arguments(args, match):
    with pytest.raises(CdrError, match=match):
        JointStateLayout(*args)


def test_joint_state_encoder_refuses_bad_input():
    lay = JointStateLayout(("x", "y"), "position", 400_000)
    with pytest.raises(CdrError, match=r"expected 2 values \(x, y\), got 3"):
        lay.encode(0, [1.0, 2.0, 3.0])
    with pytest.raises(CdrError, match="negative"):
        lay.encode(-1, [1.0, 2.0])
    with pytest.raises(CdrError, match=r"values of shape \(N, 2\)"):
        lay.encode_array(np.arange(3), np.zeros((3, 3)))
    with pytest.raises(CdrError, match="message 1: .*overflows"):
        lay.encode_array(np.array([0, K_MAX + 1]), np.zeros((2, 2)))


@pytest.mark.parametrize(("ts", "ns"), [(4e-4, 400_000), (1e-3, 1_000_000), (1 / 5000, 200_000),
                                        (1e-4, 100_000), (25e-6, 25_000), (0.1, 100_000_000)])
def test_sample_time_ns(ts, ns):
    assert sample_time_ns(ts) == ns


@pytest.mark.parametrize("ts", [1 / 3000, 0.0, -4e-4, float("nan"), float("inf"), "fast", 4.0000001e-4])
def test_sample_time_ns_refuses_non_whole_nanoseconds(ts):
    with pytest.raises(CdrError, match="sample time"):
        sample_time_ns(ts)


@pytest.mark.parametrize("ts_ns", [200_000, 1_000_000, 100_000])
def test_clock_and_stamps_at_any_sample_time(ts_ns):
    k = 123_457
    c = Clock()
    c.clock.sec, c.clock.nanosec = divmod(k * ts_ns, 1_000_000_000)
    theirs = serialize_message(c)
    assert encode_clock(k, ts_ns) == theirs
    assert decode_clock(theirs, ts_ns) == k
    assert encode_clock_array(np.array([k, 0]), ts_ns).tobytes() == theirs + encode_clock(0, ts_ns)
    m, _ = _ros_stamped(PointStamped, 0, 1.0, 2.0)
    m.header.stamp.sec, m.header.stamp.nanosec = c.clock.sec, c.clock.nanosec
    assert decode_xy_stamped(serialize_message(m), ts_ns) == (k, 1.0, 2.0)
    assert decode_xy_stamped(encode_xy_stamped(k, 1.0, 2.0, ts_ns), ts_ns) == (k, 1.0, 2.0)
    k2, xy = decode_xy_stamped_array(encode_xy_stamped_array(np.array([k]), np.array([[1.0, 2.0]]),
                                                             ts_ns).tobytes(), 1, ts_ns)
    assert k2.tolist() == [k]
    # a stamp on the 400 us grid but not on a 1 ms one
    if ts_ns == 1_000_000:
        with pytest.raises(CdrError, match="not a multiple of Ts = 1000000 ns"):
            decode_clock(encode_clock(1), ts_ns)
    p = parse_joint_state(JointStateLayout(("q",), "position", ts_ns).encode(k, [0.0]))
    assert (p.sec, p.nanosec) == (c.clock.sec, c.clock.nanosec)


@given(data=st.data())
@settings(max_examples=300, deadline=None)
def test_joint_state_decoders_raise_only_cdr_errors_on_damaged_bytes(data):
    """Any byte edit, cut or extension: decoded to the same layout, or a CdrError."""
    n = data.draw(st.integers(1, 3))
    lay = JointStateLayout(AXES[n], data.draw(st.sampled_from(["position", "effort"])), 200_000)
    good = bytearray(lay.encode(data.draw(st.integers(0, 10**6)), [1.5] * n))
    for _ in range(data.draw(st.integers(1, 4))):
        i = data.draw(st.integers(0, len(good) - 1))
        good[i] = data.draw(st.integers(0, 255))
    buf = bytes(good[: data.draw(st.integers(0, len(good)))]) + data.draw(st.binary(max_size=12))
    for decode in (lay.decode, parse_joint_state, lambda b: lay.decode_many([b, b])):
        try:
            decode(buf)
        except CdrError:
            pass
