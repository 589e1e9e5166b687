r"""Fixed-layout CDR encode/decode of the rig's messages, without rclpy.

The rig's sample topics carry ``sensor_msgs/msg/JointState`` (docs/any_stage.md, "Messages
of the rig"): one message per sample, ``name`` = the plan's axes, the values in
``position`` (y, r2) or ``effort`` (u, r1), the other arrays empty, ``header.frame_id ==
""`` and ``header.stamp = k * Ts``. For a given (axes, field, Ts) every message has the same
layout, so :class:`JointStateLayout` encodes and decodes it with one ``struct`` template
(one message) or one structured numpy dtype (many). Little-endian CDR, encapsulation
header ``00 01 00 00``; for axes ``("x", "y")`` in ``position`` (offsets include the
encapsulation header; 8-byte alignment counts from the end of it)::

    0  encapsulation  00 01 00 00
    4  int32   header.stamp.sec
    8  uint32  header.stamp.nanosec
    12 uint32  len(frame_id) + 1 = 1, then "\0" and 3 padding bytes
    20 uint32  len(name) = 2
    24 uint32  2, then "x\0" and 2 padding bytes
    32 uint32  2, then "y\0" and 2 padding bytes
    40 uint32  len(position) = 2
    44 float64 position[0], position[1]   (8-byte aligned counting from byte 4)
    60 uint32  len(velocity) = 0
    64 uint32  len(effort) = 0
    68 end

Bags written before JointState (two axes ``x, y``) carry ``geometry_msgs/msg/PointStamped``
or ``geometry_msgs/msg/Vector3Stamped`` with ``header.frame_id == "stage"``. Both types have
the same CDR layout (a header, then three float64), so one encoder and one decoder serve
both; they stay for reading (and writing, in tests) those bags::

    0  encapsulation  00 01 00 00
    4  int32   header.stamp.sec
    8  uint32  header.stamp.nanosec
    12 uint32  len(frame_id) + 1 = 6
    16 char[6] "stage\0"
    22 6 padding bytes (to the 8-byte alignment of the body; writers may leave junk here)
    28 float64 x, y, z
    52 end

Stamps are ``k * Ts`` in exact integer nanoseconds: every function takes the sample time
in whole nanoseconds (``sample_time_ns``, default :data:`DEFAULT_SAMPLE_TIME_NS` = 400 000,
the simulated stage's 2.5 kHz; :func:`sample_time_ns` converts seconds), the sample index
is ``k = stamp_ns // sample_time_ns`` and a stamp off that grid is an error.

Decoders accept any bytes in the padding and in the two options bytes of the encapsulation
header (rclpy leaves uninitialised memory in the padding, and its serializer appends up to
:data:`TRAILING_BYTES` bytes after a JointState), and reject everything else that differs
from the layout: wrong length, big-endian representation, another frame id, other names,
another number of values, a non-empty array that should be empty, a stamp off the grid.
"""

from __future__ import annotations

import struct
from collections.abc import Sequence
from typing import Any, NamedTuple

import numpy as np

from rcrid_nodes.errors import CdrError
from rcrid_nodes.lti import TS_NS

#: Sample time (ns) of the functions' ``sample_time_ns`` default: 400 us, 2.5 kHz.
DEFAULT_SAMPLE_TIME_NS: int = TS_NS

#: ``frame_id`` of every sample message.
FRAME_ID = "stage"
#: Serialized size of a PointStamped / Vector3Stamped with frame ``"stage"``.
XY_STAMPED_SIZE = 52
#: Serialized size of a ``rosgraph_msgs/msg/Clock``.
CLOCK_SIZE = 12

_NS_PER_S = 1_000_000_000
_ENCAPSULATION = b"\x00\x01\x00\x00"  # CDR little endian, no options
_FRAME = FRAME_ID.encode() + b"\x00"

# header, sec, nanosec, frame length, frame chars, 6 pad bytes, x, y, z
_XY = struct.Struct("<4siII6s6xddd")
_CLOCK = struct.Struct("<4siI")
_U32 = struct.Struct("<I")
assert _XY.size == XY_STAMPED_SIZE and _CLOCK.size == CLOCK_SIZE
#: A sample message with stamp 0 and values 0: the bytes every sample message shares
#: outside :data:`XY_STAMPED_FIELDS` (encapsulation, frame id, zero padding, ``z = 0``).
XY_STAMPED_TEMPLATE = _XY.pack(_ENCAPSULATION, 0, 0, 6, _FRAME, 0.0, 0.0, 0.0)
#: A Clock at time 0: the bytes every Clock message shares outside :data:`CLOCK_FIELDS`.
CLOCK_TEMPLATE = _CLOCK.pack(_ENCAPSULATION, 0, 0)
#: The fields of a sample message that differ from message to message (itemsize 52; the
#: other bytes are those of :data:`XY_STAMPED_TEMPLATE`).
XY_STAMPED_FIELDS = np.dtype(
    {"names": ["sec", "nanosec", "x", "y"], "formats": ["<i4", "<u4", "<f8", "<f8"],
     "offsets": [4, 8, 28, 36], "itemsize": XY_STAMPED_SIZE}
)
#: The fields of a Clock message that differ from message to message (itemsize 12).
CLOCK_FIELDS = np.dtype(
    {"names": ["sec", "nanosec"], "formats": ["<i4", "<u4"], "offsets": [4, 8], "itemsize": CLOCK_SIZE}
)

#: numpy view of one serialized sample message (padding as opaque void bytes).
XY_STAMPED_DTYPE = np.dtype(
    [
        ("encap", "V2"),
        ("options", "V2"),
        ("sec", "<i4"),
        ("nanosec", "<u4"),
        ("frame_len", "<u4"),
        ("frame", "S6"),
        ("pad", "V6"),
        ("xyz", "<f8", (3,)),
    ]
)
assert XY_STAMPED_DTYPE.itemsize == XY_STAMPED_SIZE

#: numpy view of one serialized ``rosgraph_msgs/msg/Clock``.
CLOCK_DTYPE = np.dtype([("encap", "V2"), ("options", "V2"), ("sec", "<i4"), ("nanosec", "<u4")])
assert CLOCK_DTYPE.itemsize == CLOCK_SIZE

# a sample time must be this close (ns) to a whole number of nanoseconds
_NS_TOLERANCE = 1e-3


def sample_time_ns(sample_time: float) -> int:
    """A sample time in seconds as the whole nanoseconds the stamps are counted in.

    Parameters
    ----------
    sample_time : float
        Sample time ``Ts`` in seconds, e.g. ``4e-4``.

    Returns
    -------
    int
        ``Ts`` in nanoseconds, e.g. ``400000``.

    Raises
    ------
    CdrError
        If ``Ts`` is not positive and finite, or not a whole number of nanoseconds (to
        1e-3 ns): the stamps ``k * Ts`` could not be exact.

    Examples
    --------
    >>> sample_time_ns(4e-4), sample_time_ns(1 / 5000)
    (400000, 200000)

    """
    try:
        ns = float(sample_time) * _NS_PER_S
    except (TypeError, ValueError):
        raise CdrError(f"sample time {sample_time!r} is not a number of seconds") from None
    if not (np.isfinite(ns) and ns >= 0.5):
        raise CdrError(f"sample time {sample_time!r} s is not a positive duration of at least 1 ns")
    whole = round(ns)
    if abs(ns - whole) > _NS_TOLERANCE:
        raise CdrError(
            f"sample time {sample_time!r} s is not a whole number of nanoseconds ({ns!r} ns):"
            " the stamps k * Ts must be exact"
        )
    return int(whole)


def _check_ts(ts_ns: int) -> int:
    if isinstance(ts_ns, bool) or not isinstance(ts_ns, (int, np.integer)) or ts_ns <= 0:
        raise CdrError(f"sample_time_ns must be a positive integer of nanoseconds, got {ts_ns!r}")
    return int(ts_ns)


def _k_max(ts_ns: int) -> int:
    """Largest sample index whose stamp fits the int32 seconds of a ROS Time."""
    return ((0x7FFFFFFF + 1) * _NS_PER_S - 1) // ts_ns


def _stamp(k: int, ts_ns: int = DEFAULT_SAMPLE_TIME_NS) -> tuple[int, int]:
    if k < 0:
        raise CdrError(f"sample index k = {k} is negative")
    sec, nanosec = divmod(k * ts_ns, _NS_PER_S)
    if sec > 0x7FFFFFFF:
        raise CdrError(f"sample index k = {k} overflows the int32 seconds of a ROS stamp")
    return sec, nanosec


def encode_xy_stamped(k: int, x: float, y: float, sample_time_ns: int = DEFAULT_SAMPLE_TIME_NS) -> bytes:
    """Serialize sample ``k`` as a PointStamped / Vector3Stamped CDR message.

    Parameters
    ----------
    k : int
        Sample index; the stamp is ``k * Ts`` in exact integer nanoseconds.
    x, y : float
        First two vector components; ``z`` is 0.
    sample_time_ns : int
        Sample time ``Ts`` in nanoseconds (default 400 000).

    Returns
    -------
    bytes
        The 52-byte CDR message (frame ``"stage"``, zero padding).

    Raises
    ------
    CdrError
        If ``k`` is negative or its stamp does not fit a ROS ``Time``.

    Examples
    --------
    >>> decode_xy_stamped(encode_xy_stamped(2500, 1.0, -2.0))
    (2500, 1.0, -2.0)

    """
    sec, nanosec = _stamp(k, _check_ts(sample_time_ns))
    return _XY.pack(_ENCAPSULATION, sec, nanosec, 6, _FRAME, x, y, 0.0)


def encode_clock(k: int, sample_time_ns: int = DEFAULT_SAMPLE_TIME_NS) -> bytes:
    """Serialize a ``rosgraph_msgs/msg/Clock`` at sim time ``k * Ts``.

    Parameters
    ----------
    k : int
        Sample index.
    sample_time_ns : int
        Sample time ``Ts`` in nanoseconds (default 400 000).

    Returns
    -------
    bytes
        The 12-byte CDR message.

    Raises
    ------
    CdrError
        If ``k`` is negative or its stamp does not fit a ROS ``Time``.

    """
    sec, nanosec = _stamp(k, _check_ts(sample_time_ns))
    return _CLOCK.pack(_ENCAPSULATION, sec, nanosec)


def stamps_array(
    k: np.ndarray, sample_time_ns: int = DEFAULT_SAMPLE_TIME_NS
) -> tuple[np.ndarray, np.ndarray]:
    """ROS stamps of many sample indices: ``k * Ts`` as ``(sec, nanosec)``.

    Parameters
    ----------
    k : numpy.ndarray
        ``(n,)`` integer sample indices.
    sample_time_ns : int
        Sample time ``Ts`` in nanoseconds (default 400 000).

    Returns
    -------
    sec : numpy.ndarray
        ``(n,)`` int32 seconds.
    nanosec : numpy.ndarray
        ``(n,)`` uint32 nanoseconds.

    Raises
    ------
    CdrError
        If ``k`` is not a 1-D integer array, or a ``k`` is negative or its stamp does not
        fit a ROS ``Time`` (the position of the first bad one is named).

    """
    ts = _check_ts(sample_time_ns)
    k = np.asarray(k)
    if k.ndim != 1 or (k.size and k.dtype.kind not in "iu"):
        raise CdrError(f"sample indices must be a 1-D integer array, got shape {k.shape} dtype {k.dtype}")
    bad = np.flatnonzero((k < 0) | (k > _k_max(ts)))
    if bad.size:
        i = int(bad[0])
        try:
            _stamp(int(k[i]), ts)
        except CdrError as exc:
            raise CdrError(f"message {i}: {exc}") from None
    sec, nanosec = np.divmod(k.astype(np.int64) * ts, _NS_PER_S)
    return sec.astype(np.int32), nanosec.astype(np.uint32)


def _from_template(n: int, dtype: np.dtype, template: bytes, fields: dict[str, np.ndarray]) -> np.ndarray:
    out = np.empty(n, dtype=np.dtype((np.void, len(template))))
    out.view(np.uint8).reshape(n, len(template))[:] = np.frombuffer(template, np.uint8)
    view = out.view(dtype)
    for name, values in fields.items():
        view[name] = values
    return out


def encode_xy_stamped_array(
    k: np.ndarray, xy: np.ndarray, sample_time_ns: int = DEFAULT_SAMPLE_TIME_NS
) -> np.ndarray:
    """Serialize many samples as PointStamped / Vector3Stamped CDR messages at once.

    Parameters
    ----------
    k : numpy.ndarray
        ``(n,)`` integer sample indices; message ``i`` is stamped ``k[i] * Ts``.
    xy : numpy.ndarray
        ``(n, 2)`` first two vector components (float64); ``z`` is 0.
    sample_time_ns : int
        Sample time ``Ts`` in nanoseconds (default 400 000).

    Returns
    -------
    numpy.ndarray
        ``(n,)`` array of :data:`XY_STAMPED_DTYPE`; row ``i`` holds exactly the bytes of
        ``encode_xy_stamped(k[i], xy[i, 0], xy[i, 1])`` (frame ``"stage"``, zero padding),
        so ``.tobytes()`` is the concatenation of the ``n`` messages.

    Raises
    ------
    CdrError
        If the shapes disagree, or a ``k`` is negative or its stamp does not fit a ROS
        ``Time`` (the position of the first bad one is named).

    Notes
    -----
    The message is :data:`XY_STAMPED_TEMPLATE` with the :data:`XY_STAMPED_FIELDS` filled
    in; a writer can do the same without this intermediate array.

    Examples
    --------
    >>> a = encode_xy_stamped_array(np.array([0, 2500]), np.array([[1.0, 2.0], [3.0, -4.0]]))
    >>> a[1].tobytes() == encode_xy_stamped(2500, 3.0, -4.0)
    True

    """
    xy = np.asarray(xy, dtype=np.float64)
    k = np.asarray(k)
    if xy.ndim != 2 or xy.shape[1] != 2 or k.shape != (xy.shape[0],):
        raise CdrError(f"expected k of shape (n,) and xy of shape (n, 2), got {k.shape} and {xy.shape}")
    sec, nanosec = stamps_array(k, sample_time_ns)
    fields = {"sec": sec, "nanosec": nanosec, "x": xy[:, 0], "y": xy[:, 1]}
    return _from_template(k.size, XY_STAMPED_FIELDS, XY_STAMPED_TEMPLATE, fields).view(XY_STAMPED_DTYPE)


def encode_clock_array(k: np.ndarray, sample_time_ns: int = DEFAULT_SAMPLE_TIME_NS) -> np.ndarray:
    """Serialize many ``rosgraph_msgs/msg/Clock`` messages at sim times ``k * Ts``.

    Parameters
    ----------
    k : numpy.ndarray
        ``(n,)`` integer sample indices.
    sample_time_ns : int
        Sample time ``Ts`` in nanoseconds (default 400 000).

    Returns
    -------
    numpy.ndarray
        ``(n,)`` array of :data:`CLOCK_DTYPE`; row ``i`` holds exactly the bytes of
        ``encode_clock(k[i])``.

    Raises
    ------
    CdrError
        If a ``k`` is negative or its stamp does not fit a ROS ``Time`` (position named).

    """
    sec, nanosec = stamps_array(k, sample_time_ns)
    fields = {"sec": sec, "nanosec": nanosec}
    return _from_template(sec.size, CLOCK_FIELDS, CLOCK_TEMPLATE, fields).view(CLOCK_DTYPE)


def _stamp_to_k(sec: int, nanosec: int, where: str, ts_ns: int = DEFAULT_SAMPLE_TIME_NS) -> int:
    if sec < 0 or nanosec >= _NS_PER_S:
        raise CdrError(f"{where}: invalid stamp sec={sec} nanosec={nanosec}")
    k, rem = divmod(sec * _NS_PER_S + nanosec, ts_ns)
    if rem:
        raise CdrError(f"{where}: stamp {sec}.{nanosec:09d} s is not a multiple of Ts = {ts_ns} ns")
    return k


def _stamps_to_k(sec: np.ndarray, nanosec: np.ndarray, ts_ns: int) -> tuple[np.ndarray, np.ndarray]:
    """Sample indices of many stamps and the mask of the valid ones (on the grid)."""
    ok = (sec >= 0) & (nanosec < _NS_PER_S)
    ns = sec.astype(np.int64) * _NS_PER_S + nanosec.astype(np.int64)
    k, rem = np.divmod(ns, ts_ns)
    return k, ok & (rem == 0)


def _check_header(buf: bytes, where: str) -> None:
    if buf[:2] != b"\x00\x01":
        raise CdrError(f"{where}: encapsulation {bytes(buf[:4]).hex()} is not little-endian CDR (0001....)")


def decode_clock(buf: bytes, sample_time_ns: int = DEFAULT_SAMPLE_TIME_NS) -> int:
    """Sample index ``k`` of a serialized ``rosgraph_msgs/msg/Clock``.

    Parameters
    ----------
    buf : bytes
        CDR message.
    sample_time_ns : int
        Sample time ``Ts`` in nanoseconds (default 400 000).

    Returns
    -------
    int
        ``k`` such that the clock reads ``k * Ts``.

    Raises
    ------
    CdrError
        If the length or encapsulation is wrong or the time is not on the sample grid.

    """
    if len(buf) != CLOCK_SIZE:
        raise CdrError(f"Clock: expected {CLOCK_SIZE} bytes, got {len(buf)}")
    _check_header(buf, "Clock")
    _, sec, nanosec = _CLOCK.unpack(buf)
    return _stamp_to_k(sec, nanosec, "Clock", _check_ts(sample_time_ns))


def decode_xy_stamped(buf: bytes, sample_time_ns: int = DEFAULT_SAMPLE_TIME_NS) -> tuple[int, float, float]:
    """Decode a PointStamped / Vector3Stamped sample message.

    Parameters
    ----------
    buf : bytes
        CDR message as received with ``raw=True`` or read from a bag.
    sample_time_ns : int
        Sample time ``Ts`` in nanoseconds (default 400 000).

    Returns
    -------
    k : int
        Sample index from the stamp.
    x, y : float
        First two components.

    Raises
    ------
    CdrError
        If the length is not 52, the encapsulation is not little-endian CDR, the frame is
        not ``"stage"`` or the stamp is not a multiple of Ts. Padding bytes are ignored.

    """
    if len(buf) != XY_STAMPED_SIZE:
        raise CdrError(
            f"stamped sample: expected {XY_STAMPED_SIZE} bytes (frame_id {FRAME_ID!r}), got {len(buf)}"
        )
    encap, sec, nanosec, flen, frame, x, y, _ = _XY.unpack(buf)
    if encap[:2] != b"\x00\x01":
        _check_header(buf, "stamped sample")
    if flen != 6 or frame != _FRAME:
        raise CdrError(
            f"stamped sample: frame_id is {frame[: max(flen - 1, 0)]!r} (length field {flen}),"
            f" expected {FRAME_ID!r}"
        )
    return _stamp_to_k(sec, nanosec, "stamped sample", _check_ts(sample_time_ns)), x, y


def decode_xy_stamped_many(
    bufs: Sequence[bytes], sample_time_ns: int = DEFAULT_SAMPLE_TIME_NS
) -> tuple[np.ndarray, np.ndarray]:
    """Decode many sample messages at once.

    Parameters
    ----------
    bufs : sequence of bytes
        Serialized PointStamped / Vector3Stamped messages.
    sample_time_ns : int
        Sample time ``Ts`` in nanoseconds (default 400 000).

    Returns
    -------
    k : numpy.ndarray
        ``(n,)`` int64 sample indices.
    xy : numpy.ndarray
        ``(n, 2)`` float64 first two components.

    Raises
    ------
    CdrError
        As :func:`decode_xy_stamped`; the message names the position of the first bad
        message in ``bufs``.

    Notes
    -----
    When every message has the standard 52 bytes they are joined and viewed with a
    structured dtype (one pass in numpy); otherwise each is decoded with
    :func:`decode_xy_stamped`, which gives the precise error for the odd one.

    """
    n = len(bufs)
    joined = b"".join(bufs)
    if len(joined) != n * XY_STAMPED_SIZE or (n and set(map(len, bufs)) != {XY_STAMPED_SIZE}):
        return _decode_many_general(bufs, sample_time_ns)
    return decode_xy_stamped_array(joined, n, sample_time_ns)


def decode_xy_stamped_array(
    joined: bytes, n: int, sample_time_ns: int = DEFAULT_SAMPLE_TIME_NS
) -> tuple[np.ndarray, np.ndarray]:
    """Decode ``n`` concatenated 52-byte sample messages (the vectorised kernel).

    Parameters
    ----------
    joined : bytes
        ``n * 52`` bytes.
    n : int
        Number of messages.
    sample_time_ns : int
        Sample time ``Ts`` in nanoseconds (default 400 000).

    Returns
    -------
    k : numpy.ndarray
        ``(n,)`` int64 sample indices.
    xy : numpy.ndarray
        ``(n, 2)`` float64 first two components.

    Raises
    ------
    CdrError
        If the size does not match or a message breaks the layout (position named).

    """
    if len(joined) != n * XY_STAMPED_SIZE:
        raise CdrError(f"expected {n} x {XY_STAMPED_SIZE} bytes, got {len(joined)}")
    ts = _check_ts(sample_time_ns)
    a = np.frombuffer(joined, dtype=XY_STAMPED_DTYPE, count=n)
    k, ok = _stamps_to_k(a["sec"], a["nanosec"], ts)
    ok &= (a["encap"] == np.void(b"\x00\x01")) & (a["frame_len"] == 6) & (a["frame"] == b"stage")
    if not ok.all():
        i = int(np.flatnonzero(~ok)[0])
        try:
            decode_xy_stamped(joined[i * XY_STAMPED_SIZE : (i + 1) * XY_STAMPED_SIZE], ts)
        except CdrError as exc:
            raise CdrError(f"message {i}: {exc}") from None
        raise CdrError(f"message {i}: does not match the stamped-sample layout")  # unreachable
    return k, a["xyz"][:, :2].copy()


def _decode_many_general(bufs: Sequence[bytes], ts_ns: int) -> tuple[np.ndarray, np.ndarray]:
    n = len(bufs)
    k = np.empty(n, dtype=np.int64)
    xy = np.empty((n, 2))
    for i, b in enumerate(bufs):
        try:
            k[i], xy[i, 0], xy[i, 1] = decode_xy_stamped(b, ts_ns)
        except CdrError as exc:
            raise CdrError(f"message {i}: {exc}") from None
    return k, xy


def encode_string(s: str) -> bytes:
    """Serialize a ``std_msgs/msg/String``.

    Parameters
    ----------
    s : str
        Text (UTF-8 encoded, must not contain NUL).

    Returns
    -------
    bytes
        CDR message: header, uint32 length including the terminating NUL, bytes, NUL.

    Raises
    ------
    CdrError
        If ``s`` contains a NUL character.

    """
    data = s.encode("utf-8")
    if b"\x00" in data:
        raise CdrError("String: text contains a NUL character, which CDR strings cannot hold")
    return b"".join((_ENCAPSULATION, _U32.pack(len(data) + 1), data, b"\x00"))


def decode_string(buf: bytes) -> str:
    """Decode a ``std_msgs/msg/String``.

    Parameters
    ----------
    buf : bytes
        CDR message.

    Returns
    -------
    str
        The text.

    Raises
    ------
    CdrError
        If the message is too short, the length field disagrees with the size, the string
        is not NUL-terminated or not valid UTF-8.

    """
    if len(buf) < 9:
        raise CdrError(f"String: message of {len(buf)} bytes is shorter than the minimum 9")
    _check_header(buf, "String")
    (n,) = _U32.unpack_from(buf, 4)
    # a writer may pad the end to a multiple of 4; more than that is a layout error
    if n == 0 or not (8 + n <= len(buf) <= 8 + n + 3):
        raise CdrError(f"String: length field {n} does not fit a message of {len(buf)} bytes")
    if buf[8 + n - 1] != 0:
        raise CdrError("String: text is not NUL-terminated")
    try:
        return bytes(buf[8 : 8 + n - 1]).decode("utf-8")
    except UnicodeDecodeError as exc:
        raise CdrError(f"String: text is not valid UTF-8 ({exc})") from None


# --------------------------------------------------------------------------------------
# sensor_msgs/msg/JointState: the rig's sample messages for n axes
# --------------------------------------------------------------------------------------

#: The JointState arrays, in message order.
JOINT_STATE_ARRAYS = ("position", "velocity", "effort")
#: The arrays a rig sample message carries its values in.
JOINT_STATE_FIELDS = ("position", "effort")
#: Bytes a decoder accepts after a JointState message (rclpy's serializer appends 8).
TRAILING_BYTES = 8


class JointStateMessage(NamedTuple):
    """A ``sensor_msgs/msg/JointState`` as parsed by :func:`parse_joint_state`.

    Attributes
    ----------
    sec, nanosec : int
        ``header.stamp``.
    frame_id : str
        ``header.frame_id``.
    name : tuple of str
        Joint (axis) names.
    position, velocity, effort : tuple of float
        The three arrays.

    """

    sec: int
    nanosec: int
    frame_id: str
    name: tuple[str, ...]
    position: tuple[float, ...]
    velocity: tuple[float, ...]
    effort: tuple[float, ...]


class _Cursor:
    """Bounds-checked reading of a CDR body (alignment from the end of the 4-byte header)."""

    def __init__(self, buf: bytes) -> None:
        self.buf, self.pos = bytes(buf), 4

    def take(self, fmt: str, size: int, what: str) -> tuple[Any, ...]:
        self.pos = 4 + -(-(self.pos - 4) // size) * size
        count = struct.calcsize("<" + fmt)
        if self.pos + count > len(self.buf):
            raise CdrError(f"JointState: message of {len(self.buf)} bytes ends inside {what}")
        out = struct.unpack_from("<" + fmt, self.buf, self.pos)
        self.pos += count
        return out

    def string(self, what: str) -> str:
        (n,) = self.take("I", 4, f"the length of {what}")
        if n == 0 or self.pos + n > len(self.buf):
            raise CdrError(
                f"JointState: {what}: length field {n} does not fit a message of {len(self.buf)} bytes"
            )
        raw = self.buf[self.pos : self.pos + n]
        self.pos += n
        if raw[-1] != 0:
            raise CdrError(f"JointState: {what} is not NUL-terminated")
        try:
            return raw[:-1].decode("utf-8")
        except UnicodeDecodeError:
            raise CdrError(f"JointState: {what} is not valid UTF-8") from None

    def count(self, what: str) -> int:
        (n,) = self.take("I", 4, f"the length of {what}")
        if n > len(self.buf):
            raise CdrError(f"JointState: {what} claims {n} elements in a message of {len(self.buf)} bytes")
        return n


def _open_named_stamped(buf: bytes, what: str, names_field: str
                        ) -> tuple[_Cursor, int, int, str, tuple[str, ...]]:
    """Header and name list of a JointState / JointTrajectory (both start the same way).

    Returns ``(cursor, sec, nanosec, frame_id, names)``, the cursor after the names.
    """
    if len(buf) < 4:
        raise CdrError(f"{what}: message of {len(buf)} bytes is shorter than its CDR header")
    _check_header(buf, what)
    c = _Cursor(buf)
    sec, nanosec = c.take("iI", 4, "header.stamp")
    frame_id = c.string("header.frame_id")
    names = tuple(c.string(f"{names_field}[{i}]") for i in range(c.count(names_field)))
    return c, sec, nanosec, frame_id, names


def parse_joint_state(buf: bytes) -> JointStateMessage:
    """Parse any serialized ``sensor_msgs/msg/JointState`` (the general, slow decoder).

    Parameters
    ----------
    buf : bytes
        Little-endian CDR message.

    Returns
    -------
    JointStateMessage
        Stamp, frame id, names and the three arrays.

    Raises
    ------
    CdrError
        If the encapsulation is not little-endian CDR, a length field runs past the end,
        a string is not NUL-terminated UTF-8, or more than :data:`TRAILING_BYTES` bytes
        follow the message.

    """
    c, sec, nanosec, frame_id, names = _open_named_stamped(buf, "JointState", "name")
    arrays: dict[str, tuple[float, ...]] = {}
    for what in JOINT_STATE_ARRAYS:
        n = c.count(what)
        arrays[what] = c.take(f"{n}d", 8, what) if n else ()
    extra = len(c.buf) - c.pos
    if extra > TRAILING_BYTES:
        raise CdrError(f"JointState: {extra} bytes after the message (at most {TRAILING_BYTES} expected)")
    return JointStateMessage(sec, nanosec, frame_id, names, **arrays)


class JointStateLayout:
    """The fixed CDR layout of the rig's JointState messages for given axes, field and ``Ts``.

    Every sample message of one topic has the same names, the same array lengths, so the
    same bytes outside the stamp and the values: one ``struct`` format encodes and decodes
    a message, one structured dtype many (docs/any_stage.md, "Messages of the rig").

    Parameters
    ----------
    names : tuple of str
        ``name`` of every message: the plan's axes (1 or more, distinct, non-empty, no NUL).
    field : {"position", "effort"}
        The array holding the values (``len(names)`` of them); the other two are empty.
    sample_time_ns : int
        Sample time ``Ts`` in nanoseconds: message ``k`` is stamped ``k * Ts``.

    Attributes
    ----------
    names, field, sample_time_ns
        As given.
    n : int
        Number of channels, ``len(names)``.
    size : int
        Bytes of one message.
    template : bytes
        A message with stamp 0 and values 0 (zero padding).
    fields : numpy.dtype
        Structured dtype of itemsize :attr:`size` with the parts that vary: ``sec`` (<i4),
        ``nanosec`` (<u4) and ``values`` (``(n,)`` <f8), for
        :class:`rcrid_nodes.mcap_blocks.FieldPayload`.

    Raises
    ------
    CdrError
        On empty, duplicate or non-string names, an unknown field or a bad sample time.

    Examples
    --------
    >>> lay = JointStateLayout(("x", "y"), "position", 400_000)
    >>> lay.size, lay.decode(lay.encode(2500, [1.0, -2.0]))
    (68, (2500, (1.0, -2.0)))

    """

    def __init__(
        self, names: Sequence[str], field: str, sample_time_ns: int = DEFAULT_SAMPLE_TIME_NS
    ) -> None:
        names = tuple(names)
        if not names or not all(isinstance(a, str) and a and "\x00" not in a for a in names):
            raise CdrError(f"JointState names must be 1 or more non-empty strings without NUL, got {names!r}")
        if len(set(names)) != len(names):
            raise CdrError(f"JointState names must be distinct, got {names!r}")
        if field not in JOINT_STATE_FIELDS:
            raise CdrError(f"JointState field {field!r} not in {JOINT_STATE_FIELDS}")
        self.names, self.field, self.n = names, field, len(names)
        self.sample_time_ns = _check_ts(sample_time_ns)
        self._k_max = _k_max(self.sample_time_ns)

        # the message as a struct format: constant segments ("<n>s", checked by the
        # decoders), padding ("<n>x", ignored), the stamp and the values
        msg = bytearray(_ENCAPSULATION + bytes(8))  # header and stamp; values stay 0
        fmt = ["<2s2xiI"]  # encapsulation kind, options (ignored), stamp
        const: list[bytes] = []
        checked = [range(0, 2)]
        start = len(msg)  # of the constant segment being built

        def close() -> None:
            nonlocal start
            if len(msg) > start:
                fmt.append(f"{len(msg) - start}s")
                const.append(bytes(msg[start:]))
                checked.append(range(start, len(msg)))
            start = len(msg)

        def align(size: int) -> None:
            nonlocal start
            pad = -(len(msg) - 4) % size
            if pad:
                close()
                fmt.append(f"{pad}x")
                msg.extend(bytes(pad))
                start = len(msg)

        msg.extend(_U32.pack(1) + b"\x00")  # frame_id ""
        align(4)
        msg.extend(_U32.pack(self.n))
        for a in names:
            align(4)
            text = a.encode("utf-8") + b"\x00"
            msg.extend(_U32.pack(len(text)) + text)
        for what in JOINT_STATE_ARRAYS:
            align(4)
            msg.extend(_U32.pack(self.n if what == field else 0))
            if what == field:
                align(8)
                close()
                values_at, n_head = len(msg), len(const)
                fmt.append(f"{self.n}d")
                msg.extend(bytes(8 * self.n))
                start = len(msg)
        close()
        self._struct = struct.Struct("".join(fmt))
        self.size = len(msg)
        assert self._struct.size == self.size
        self.template = bytes(msg)
        self._head, self._tail = tuple(const[:n_head]), tuple(const[n_head:])
        self._const = (b"\x00\x01", *const)
        self._values = slice(3 + n_head, 3 + n_head + self.n)
        self._values_at = values_at
        self.fields = self._dtype(self.size)
        self._checked = np.concatenate([np.arange(r.start, r.stop) for r in checked])
        self._expected = np.frombuffer(self.template, np.uint8)[self._checked]

    def _dtype(self, itemsize: int) -> np.dtype:
        """The varying fields of a message stored in ``itemsize`` bytes (trailing bytes after)."""
        return np.dtype(
            {"names": ["sec", "nanosec", "values"], "formats": ["<i4", "<u4", ("<f8", (self.n,))],
             "offsets": [4, 8, self._values_at], "itemsize": itemsize}
        )

    def __repr__(self) -> str:
        return f"JointStateLayout({self.names!r}, {self.field!r}, {self.sample_time_ns})"

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, JointStateLayout):
            return NotImplemented
        return self._key() == other._key()

    def _key(self) -> tuple[tuple[str, ...], str, int]:
        return self.names, self.field, self.sample_time_ns

    def __hash__(self) -> int:
        return hash(self._key())

    # ---- one message ------------------------------------------------------------------

    def encode(self, k: int, values: Sequence[float]) -> bytes:
        """Serialize sample ``k`` with its ``n`` values.

        Parameters
        ----------
        k : int
            Sample index; the stamp is ``k * Ts``.
        values : sequence of float
            The ``n`` values, in the order of :attr:`names`.

        Returns
        -------
        bytes
            The :attr:`size`-byte CDR message (zero padding).

        Raises
        ------
        CdrError
            If ``k`` is negative or its stamp overflows, or there are not ``n`` values.

        """
        sec, nanosec = _stamp(k, self.sample_time_ns)
        try:
            return self._struct.pack(b"\x00\x01", sec, nanosec, *self._head, *values, *self._tail)
        except struct.error:
            got = len(values) if hasattr(values, "__len__") else values
            raise CdrError(
                f"JointState {self.field}: expected {self.n} values ({', '.join(self.names)}), got {got!r}"
            ) from None

    def decode(self, buf: bytes) -> tuple[int, tuple[float, ...]]:
        """Sample index and values of one message of this layout.

        Parameters
        ----------
        buf : bytes
            CDR message (padding, encapsulation options and up to :data:`TRAILING_BYTES`
            trailing bytes are ignored).

        Returns
        -------
        k : int
            Sample index from the stamp.
        values : tuple of float
            The ``n`` values.

        Raises
        ------
        CdrError
            If the message is not of this layout; the message says what differs (names,
            number of values, a non-empty array, frame id, encapsulation, stamp).

        """
        m = len(buf)
        if self.size <= m <= self.size + TRAILING_BYTES:
            t = self._struct.unpack_from(buf)
            if t[:1] + t[3 : self._values.start] + t[self._values.stop :] == self._const:
                return _stamp_to_k(t[1], t[2], "JointState", self.sample_time_ns), t[self._values]
        raise CdrError(self._why(buf))

    def _why(self, buf: bytes) -> str:
        """What makes ``buf`` differ from this layout (the slow path of the decoders)."""
        msg = parse_joint_state(buf)
        prefix = f"JointState ({self.field} of {', '.join(self.names)})"
        if msg.name != self.names:
            return f"{prefix}: name is {list(msg.name)}, expected {list(self.names)}"
        for what in JOINT_STATE_ARRAYS:
            got = len(getattr(msg, what))
            want = self.n if what == self.field else 0
            if got != want:
                return f"{prefix}: {what} has {got} values, expected {want}"
        if msg.frame_id:
            return f"{prefix}: header.frame_id is {msg.frame_id!r}, expected ''"
        try:
            _stamp_to_k(msg.sec, msg.nanosec, "JointState", self.sample_time_ns)
        except CdrError as exc:
            return f"{prefix}: {exc}"
        return f"{prefix}: message of {len(buf)} bytes does not match the layout of {self.size}"

    # ---- many messages ----------------------------------------------------------------

    def encode_array(self, k: np.ndarray, values: np.ndarray) -> np.ndarray:
        """Serialize many samples at once.

        Parameters
        ----------
        k : numpy.ndarray
            ``(N,)`` integer sample indices.
        values : numpy.ndarray
            ``(N, n)`` values (float64).

        Returns
        -------
        numpy.ndarray
            ``(N,)`` array of dtype :attr:`fields`; row ``i`` holds exactly the bytes of
            ``encode(k[i], values[i])``, so ``.tobytes()`` is the concatenated messages.

        Raises
        ------
        CdrError
            If the shapes disagree, or a ``k`` is negative or its stamp overflows (the
            position of the first bad one is named).

        """
        values = np.asarray(values, dtype=np.float64)
        k = np.asarray(k)
        if values.ndim != 2 or values.shape[1] != self.n or k.shape != (values.shape[0],):
            raise CdrError(
                f"JointState {self.field}: expected k of shape (N,) and values of shape (N, {self.n}),"
                f" got {k.shape} and {values.shape}"
            )
        sec, nanosec = stamps_array(k, self.sample_time_ns)
        fields = {"sec": sec, "nanosec": nanosec, "values": values}
        return _from_template(k.size, self.fields, self.template, fields).view(self.fields)

    def decode_array(self, joined: bytes, count: int) -> tuple[np.ndarray, np.ndarray]:
        """Decode ``count`` concatenated messages of equal length (the vectorised kernel).

        Parameters
        ----------
        joined : bytes
            ``count * L`` bytes, ``L`` from :attr:`size` to ``size + TRAILING_BYTES``.
        count : int
            Number of messages.

        Returns
        -------
        k : numpy.ndarray
            ``(count,)`` int64 sample indices.
        values : numpy.ndarray
            ``(count, n)`` float64 values.

        Raises
        ------
        CdrError
            If the size does not match or a message is not of this layout (position and
            what differs named).

        """
        if count == 0:
            if len(joined):
                raise CdrError(f"JointState: {len(joined)} bytes for 0 messages")
            return np.zeros(0, np.int64), np.zeros((0, self.n))
        length, rem = divmod(len(joined), count)
        if rem or not self.size <= length <= self.size + TRAILING_BYTES:
            raise CdrError(
                f"JointState: {len(joined)} bytes are not {count} messages of {self.size} bytes"
                f" ({self.field} of {', '.join(self.names)})"
            )
        raw = np.frombuffer(joined, np.uint8).reshape(count, length)
        ok = (raw[:, self._checked] == self._expected).all(axis=1)
        a = np.frombuffer(joined, self.fields if length == self.size else self._dtype(length), count)
        k, on_grid = _stamps_to_k(a["sec"], a["nanosec"], self.sample_time_ns)
        ok &= on_grid
        if not ok.all():
            i = int(np.flatnonzero(~ok)[0])
            try:
                self.decode(joined[i * length : (i + 1) * length])
            except CdrError as exc:
                raise CdrError(f"message {i}: {exc}") from None
            raise CdrError(f"message {i}: does not match the JointState layout")  # unreachable
        return k, a["values"].copy()

    def decode_many(self, bufs: Sequence[bytes]) -> tuple[np.ndarray, np.ndarray]:
        """Decode many messages of this layout at once.

        Parameters
        ----------
        bufs : sequence of bytes
            Serialized messages.

        Returns
        -------
        k : numpy.ndarray
            ``(N,)`` int64 sample indices.
        values : numpy.ndarray
            ``(N, n)`` float64 values.

        Raises
        ------
        CdrError
            As :meth:`decode`; the message names the position of the first bad message.

        Notes
        -----
        Messages of one length are joined and decoded by :meth:`decode_array` (one numpy
        pass); otherwise each is decoded by :meth:`decode`, which names the odd one.

        """
        lengths = set(map(len, bufs))
        if len(lengths) <= 1:
            return self.decode_array(b"".join(bufs), len(bufs))
        k = np.empty(len(bufs), dtype=np.int64)
        values = np.empty((len(bufs), self.n))
        for i, b in enumerate(bufs):
            try:
                k[i], values[i] = self.decode(b)
            except CdrError as exc:
                raise CdrError(f"message {i}: {exc}") from None
        return k, values


# --------------------------------------------------------------------------------------
# trajectory_msgs/msg/JointTrajectory: a block of B samples of two signals
# --------------------------------------------------------------------------------------

#: Byte kinds of a block layout (what :class:`BlockLayout` checks, ignores or fills).
_CONST, _PAD, _STAMP, _FIRST, _SECOND = range(5)


def block_trailing_bytes(points: int) -> int:
    """Bytes a decoder accepts after a block of ``points`` samples.

    rclpy's serializer reports a length up to 8 bytes per point (plus
    :data:`TRAILING_BYTES`) beyond the message; rosbags and rcrid write none.
    """
    return TRAILING_BYTES + 8 * points


class JointTrajectoryBlock(NamedTuple):
    """A ``trajectory_msgs/msg/JointTrajectory`` as parsed by :func:`parse_joint_trajectory`.

    Attributes
    ----------
    sec, nanosec : int
        ``header.stamp``.
    frame_id : str
        ``header.frame_id``.
    joint_names : tuple of str
        Joint (axis) names.
    points : tuple of tuple
        Per point ``(positions, velocities, accelerations, effort, (sec, nanosec))``.

    """

    sec: int
    nanosec: int
    frame_id: str
    joint_names: tuple[str, ...]
    points: tuple[tuple[Any, ...], ...]


def parse_joint_trajectory(buf: bytes) -> JointTrajectoryBlock:
    """Parse any serialized ``trajectory_msgs/msg/JointTrajectory`` (the general, slow decoder).

    Raises
    ------
    CdrError
        If the encapsulation is not little-endian CDR, a length field runs past the end,
        a string is not NUL-terminated UTF-8, or more than :data:`TRAILING_BYTES` bytes
        follow the message.

    """
    c, sec, nanosec, frame_id, names = _open_named_stamped(buf, "JointTrajectory", "joint_names")
    points = []
    for i in range(c.count("points")):
        arrays = []
        for what in ("positions", "velocities", "accelerations", "effort"):
            n = c.count(f"points[{i}].{what}")
            arrays.append(c.take(f"{n}d", 8, f"points[{i}].{what}") if n else ())
        arrays.append(c.take("iI", 4, f"points[{i}].time_from_start"))
        points.append(tuple(arrays))
    extra = len(c.buf) - c.pos
    if extra > block_trailing_bytes(len(points)):
        raise CdrError(f"JointTrajectory: {extra} bytes after the message (at most "
                       f"{block_trailing_bytes(len(points))} expected)")
    return JointTrajectoryBlock(sec, nanosec, frame_id, names, tuple(points))


def block_span(buf: bytes) -> tuple[int, int, int]:
    """``(sec, nanosec, points)`` of any serialized JointTrajectory, without its values.

    Reads the stamp, skips ``frame_id`` and ``joint_names`` and reads the points count: a
    few ``struct`` reads, for readers that do not know the axes (the recorder before the
    plan arrived).

    Raises
    ------
    CdrError
        If the message is not little-endian CDR or ends before its points count.

    """
    try:
        _check_header(buf, "JointTrajectory")
        sec, nanosec, n = struct.unpack_from("<iII", buf, 4)
        pos = 16 + n
        pos += -(pos - 4) % 4
        (names,) = _U32.unpack_from(buf, pos)
        pos += 4
        for _ in range(min(names, len(buf))):
            (n,) = _U32.unpack_from(buf, pos)
            pos += 4 + n
            pos += -(pos - 4) % 4
        (points,) = _U32.unpack_from(buf, pos)
    except struct.error:
        raise CdrError(f"JointTrajectory: message of {len(buf)} bytes ends before its points count") from None
    return sec, nanosec, points


class BlockLayout:
    """The fixed CDR layout of one block message: ``m`` samples of two ``n``-axis signals.

    A block (docs/design.md, "Topics") is a ``trajectory_msgs/msg/JointTrajectory`` with
    ``header.stamp = k0 * Ts`` (the sim time of its first sample ``k0``), ``frame_id ""``,
    ``joint_names`` = the plan's axes and ``m`` points; point ``i`` holds sample ``k0 + i``:
    the first signal in ``positions``, the second in ``effort`` (``n`` values each),
    ``velocities`` and ``accelerations`` empty, ``time_from_start = i * Ts``. For given
    names, ``m`` and ``Ts`` every block has the same bytes outside the stamp and the values,
    so one template and two index arrays encode and decode it (numpy gather / scatter, no
    per-sample Python); the bytes are those of rosbags' CDR serializer (zero padding).

    Parameters
    ----------
    names : tuple of str
        ``joint_names``: the plan's axes.
    points : int
        Samples in the block, ``m >= 1``.
    sample_time_ns : int
        ``Ts`` in nanoseconds (``time_from_start`` and the stamp grid).

    Attributes
    ----------
    size : int
        Bytes of one block message.
    template : bytes
        The block with stamp 0 and all values 0.

    Raises
    ------
    CdrError
        On bad names, ``points < 1`` or a bad sample time.

    Examples
    --------
    >>> lay = BlockLayout(("x", "y"), 3, 400_000)
    >>> k0, a, b = lay.decode(lay.encode(250, np.ones((3, 2)), np.zeros((3, 2))))
    >>> k0, a.shape, float(a.sum()), float(b.sum())
    (250, (3, 2), 6.0, 0.0)

    """

    def __init__(self, names: Sequence[str], points: int,
                 sample_time_ns: int = DEFAULT_SAMPLE_TIME_NS) -> None:
        names = tuple(names)
        JointStateLayout(names, "position", sample_time_ns)  # the same rules for names and Ts
        if isinstance(points, bool) or not isinstance(points, (int, np.integer)) or points < 1:
            raise CdrError(f"JointTrajectory block: points must be an integer >= 1, got {points!r}")
        self.names, self.n, self.points = names, len(names), int(points)
        self.sample_time_ns = int(sample_time_ns)
        msg = bytearray(_ENCAPSULATION)
        kind = [_CONST, _CONST, _PAD, _PAD]

        def put(data: bytes, what: int = _CONST) -> None:
            msg.extend(data)
            kind.extend([what] * len(data))

        def align(size: int) -> None:
            pad = -(len(msg) - 4) % size
            put(bytes(pad), _PAD)

        put(bytes(8), _STAMP)
        put(_U32.pack(1) + b"\x00")  # frame_id ""
        align(4)
        put(_U32.pack(self.n))
        for a in names:
            align(4)
            text = a.encode("utf-8") + b"\x00"
            put(_U32.pack(len(text)) + text)
        align(4)
        self._points_at = len(msg)
        put(_U32.pack(self.points))
        for i in range(self.points):
            for _what, values in (("positions", _FIRST), ("velocities", None),
                                 ("accelerations", None), ("effort", _SECOND)):
                align(4)
                put(_U32.pack(self.n if values is not None else 0))
                if values is not None:
                    align(8)
                    put(bytes(8 * self.n), values)
            align(4)
            sec, nanosec = divmod(i * self.sample_time_ns, _NS_PER_S)
            put(struct.pack("<iI", sec, nanosec))
        self.size = len(msg)
        self._trailing = block_trailing_bytes(self.points)
        self.template = bytes(msg)
        kinds = np.array(kind, np.uint8)
        # the bytes a decoder checks: template & mask == message & mask
        self._mask = np.where(kinds == _CONST, 0xFF, 0).astype(np.uint8)
        self._masked = np.frombuffer(self.template, np.uint8) & self._mask
        # byte positions of the values, (m * n * 8,) in sample-major, axis-minor order
        self._first = np.flatnonzero(kinds == _FIRST)
        self._second = np.flatnonzero(kinds == _SECOND)
        # the same as float64 indices counted from byte 4 (values are 8-aligned from there)
        self._first_f = (self._first[::8] - 4) // 8
        self._second_f = (self._second[::8] - 4) // 8
        self._floats = (self.size - 4) // 8

    def __repr__(self) -> str:
        return f"BlockLayout({self.names!r}, {self.points}, {self.sample_time_ns})"

    def encode(self, k0: int, first: np.ndarray, second: np.ndarray) -> bytes:
        """Serialize the block of samples ``k0 .. k0 + m - 1``.

        Parameters
        ----------
        k0 : int
            Index of the first sample; the stamp is ``k0 * Ts``.
        first, second : numpy.ndarray
            ``(m, n)`` values: ``positions`` and ``effort`` of the points.

        Raises
        ------
        CdrError
            If ``k0`` is negative or overflows a stamp, or a shape is not ``(m, n)``.

        """
        shape = (self.points, self.n)
        first = np.ascontiguousarray(first, dtype="<f8")
        second = np.ascontiguousarray(second, dtype="<f8")
        if first.shape != shape or second.shape != shape:
            raise CdrError(f"JointTrajectory block: expected values of shape {shape}, got "
                           f"{first.shape} and {second.shape}")
        sec, nanosec = _stamp(k0, self.sample_time_ns)
        buf = np.frombuffer(self.template, np.uint8).copy()
        buf[self._first] = first.view(np.uint8).ravel()
        buf[self._second] = second.view(np.uint8).ravel()
        out = buf.tobytes()
        return out[:4] + struct.pack("<iI", sec, nanosec) + out[12:]

    def decode(self, buf: bytes) -> tuple[int, np.ndarray, np.ndarray]:
        """First sample index and the ``(m, n)`` values of one block of this layout.

        Raises
        ------
        CdrError
            If the message is not of this layout (what differs is named).

        """
        k0, first, second = self.decode_many([buf])
        return int(k0[0]), first[0], second[0]

    def decode_many(self, bufs: Sequence[bytes]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Decode many blocks of this layout in one numpy pass.

        Returns
        -------
        k0 : numpy.ndarray
            ``(M,)`` int64 first sample indices.
        first, second : numpy.ndarray
            ``(M, m, n)`` float64 values.

        Raises
        ------
        CdrError
            If a message is not of this layout (position and what differs named).

        """
        count = len(bufs)
        if count == 0:
            empty = np.zeros((0, self.points, self.n))
            return np.zeros(0, np.int64), empty, empty.copy()
        lengths = {len(b) for b in bufs}
        length = lengths.pop() if len(lengths) == 1 else -1
        if not self.size <= length <= self.size + self._trailing:
            for i, b in enumerate(bufs):
                if not self.size <= len(b) <= self.size + self._trailing:
                    raise CdrError(f"message {i}: {self._why(b)}")
            return self._decode_each(bufs)
        joined = b"".join(bufs)
        raw = np.frombuffer(joined, np.uint8).reshape(count, length)[:, : self.size]
        ok = ~((raw & self._mask) != self._masked).any(axis=1)
        sec = np.ndarray((count,), "<i4", joined, 4, (length,))
        nanosec = np.ndarray((count,), "<u4", joined, 8, (length,))
        k0, on_grid = _stamps_to_k(sec, nanosec, self.sample_time_ns)
        ok &= on_grid
        if not ok.all():
            i = int(np.flatnonzero(~ok)[0])
            raise CdrError(f"message {i}: {self._why(bufs[i])}")
        shape = (count, self.points, self.n)
        floats = np.ndarray((count, self._floats), "<f8", joined, 4, (length, 8))
        return k0, floats[:, self._first_f].reshape(shape), floats[:, self._second_f].reshape(shape)

    def _decode_each(self, bufs: Sequence[bytes]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        parts = [self.decode_many([b]) for b in bufs]
        return tuple(np.concatenate([p[j] for p in parts]) for j in range(3))  # type: ignore[return-value]

    def _why(self, buf: bytes) -> str:
        """What makes ``buf`` differ from this layout (the slow path of the decoders)."""
        msg = parse_joint_trajectory(buf)
        prefix = f"JointTrajectory block ({', '.join(self.names)})"
        if msg.joint_names != self.names:
            return f"{prefix}: joint_names is {list(msg.joint_names)}, expected {list(self.names)}"
        if msg.frame_id:
            return f"{prefix}: header.frame_id is {msg.frame_id!r}, expected ''"
        if len(msg.points) != self.points:
            return f"{prefix}: {len(msg.points)} points, expected {self.points}"
        for i, p in enumerate(msg.points):
            for j, what in enumerate(("positions", "velocities", "accelerations", "effort")):
                want = self.n if what in ("positions", "effort") else 0
                if len(p[j]) != want:
                    return f"{prefix}: points[{i}].{what} has {len(p[j])} values, expected {want}"
            sec, nanosec = divmod(i * self.sample_time_ns, _NS_PER_S)
            if tuple(p[4]) != (sec, nanosec):
                return (f"{prefix}: points[{i}].time_from_start is {p[4][0]}.{p[4][1]:09d} s, "
                        f"expected i * Ts = {sec}.{nanosec:09d} s")
        try:
            _stamp_to_k(msg.sec, msg.nanosec, "JointTrajectory block", self.sample_time_ns)
        except CdrError as exc:
            return str(exc)
        return f"{prefix}: message of {len(buf)} bytes does not match the layout of {self.size}"


class BlockCodec:
    """Encode and decode the blocks of one plan: any number of points per block.

    Holds a :class:`BlockLayout` per block length met (normally two: ``B`` and the last,
    shorter block of a plan).

    Parameters
    ----------
    names : tuple of str
        The plan's axes.
    sample_time_ns : int
        The plan's ``Ts`` in nanoseconds.

    Examples
    --------
    >>> codec = BlockCodec(("x",), 400_000)
    >>> k0, y, u = codec.decode(codec.encode(5, np.ones((2, 1)), np.zeros((2, 1))))
    >>> k0, y.ravel().tolist()
    (5, [1.0, 1.0])

    """

    def __init__(self, names: Sequence[str], sample_time_ns: int = DEFAULT_SAMPLE_TIME_NS) -> None:
        self.names = tuple(names)
        self.sample_time_ns = _check_ts(sample_time_ns)
        self._layouts: dict[int, BlockLayout] = {}
        self._points_at = self.layout(1)._points_at

    def layout(self, points: int) -> BlockLayout:
        """The layout of a block of ``points`` samples (built once)."""
        lay = self._layouts.get(points)
        if lay is None:
            lay = self._layouts[points] = BlockLayout(self.names, points, self.sample_time_ns)
        return lay

    def points(self, buf: bytes) -> int:
        """Number of points of a block of these names (read at its fixed offset).

        Raises
        ------
        CdrError
            If the message is too short to hold the count, or it is zero.

        """
        if len(buf) < self._points_at + 4:
            raise CdrError(f"JointTrajectory block: message of {len(buf)} bytes ends before its points")
        (m,) = _U32.unpack_from(buf, self._points_at)
        if m < 1 or m > len(buf):
            raise CdrError(f"JointTrajectory block ({', '.join(self.names)}): points count {m} "
                           f"does not fit a message of {len(buf)} bytes (or names differ: "
                           f"{self._names_of(buf)})")
        return m

    def span(self, buf: bytes) -> tuple[int, int]:
        """``(k0, m)``: first sample index and samples of a block, without its values.

        Raises
        ------
        CdrError
            If the header or the points count is not that of a block of these names and ``Ts``.

        """
        if len(buf) < 12:
            raise CdrError(f"JointTrajectory block: message of {len(buf)} bytes ends inside its header")
        _check_header(buf, "JointTrajectory block")
        sec, nanosec = struct.unpack_from("<iI", buf, 4)
        return _stamp_to_k(sec, nanosec, "JointTrajectory block", self.sample_time_ns), self.points(buf)

    def _names_of(self, buf: bytes) -> str:
        try:
            return str(list(parse_joint_trajectory(buf).joint_names))
        except CdrError as exc:
            return str(exc)

    def encode(self, k0: int, first: np.ndarray, second: np.ndarray) -> bytes:
        """The block of samples ``k0 ..`` with the ``(m, n)`` values ``first`` and ``second``."""
        return self.layout(len(first)).encode(k0, first, second)

    def decode(self, buf: bytes) -> tuple[int, np.ndarray, np.ndarray]:
        """``(k0, first (m, n), second (m, n))`` of one block (any ``m``)."""
        return self.layout(self.points(buf)).decode(buf)

    def decode_many(self, bufs: Sequence[bytes]) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Decode many blocks: runs of equal length in one numpy pass each.

        Returns
        -------
        k0 : numpy.ndarray
            ``(M,)`` first sample index of each block.
        points : numpy.ndarray
            ``(M,)`` samples of each block.
        first, second : numpy.ndarray
            ``(sum(points), n)`` values of every sample, block after block.

        Raises
        ------
        CdrError
            If a message is not a block of these names and ``Ts`` (its position named).

        """
        k0 = np.empty(len(bufs), np.int64)
        points = np.empty(len(bufs), np.int64)
        firsts, seconds = [], []
        i = 0
        while i < len(bufs):
            try:
                m = self.points(bufs[i])
            except CdrError as exc:
                raise CdrError(f"message {i}: {exc}") from None
            j = i + 1
            while j < len(bufs) and len(bufs[j]) == len(bufs[i]) and self.points(bufs[j]) == m:
                j += 1
            try:
                k, a, b = self.layout(m).decode_many(bufs[i:j])
            except CdrError as exc:
                raise CdrError(f"message {i}+{str(exc).removeprefix('message ')}") from None
            k0[i:j], points[i:j] = k, m
            firsts.append(a.reshape(-1, len(self.names)))
            seconds.append(b.reshape(-1, len(self.names)))
            i = j
        n = len(self.names)
        first = np.concatenate(firsts) if firsts else np.zeros((0, n))
        second = np.concatenate(seconds) if seconds else np.zeros((0, n))
        return k0, points, first, second
