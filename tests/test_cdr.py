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
    CLOCK_SIZE,
    XY_STAMPED_SIZE,
    decode_clock,
    decode_string,
    decode_xy_stamped,
    decode_xy_stamped_many,
    encode_clock,
    encode_string,
    encode_xy_stamped,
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
