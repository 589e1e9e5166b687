"""Vectorised MCAP writer: the records of whole chunks assembled as numpy byte arrays.

``mcap.writer.Writer`` builds every message record in Python (one ``add_message`` call, a
dataclass and six ``struct.pack`` calls per message), which is what limits writing an
offline-simulated experiment (1.65 million messages) to a bag. Here the messages are given
as *groups* of equal payload size (one channel each in practice: ``/clock``, ``/stage/y``,
...) plus the order in which they are written; the message records of a batch of chunks are
then assembled with a handful of numpy operations per group, and each chunk is compressed,
CRC-checked and indexed as a whole.

The output is the file ``mcap.writer.Writer`` (mcap 1.6) writes for the same calls with its
default options: chunked, every index, statistics, summary offsets, chunk and summary CRCs,
no data-section CRC; schemas and channels registered before the first message, so they open
the first chunk; a chunk is closed after the message that takes its uncompressed size past
``chunk_size``. The tests check this byte for byte against that writer.

Record layouts (https://mcap.dev/spec, "Records"; all integers little-endian; a record is
``opcode uint8 | content length uint64 | content``; ``String`` is ``uint32 length | UTF-8``,
``Map`` and arrays are ``uint32 byte length | entries``)::

    Header        0x01  profile String, library String
    Footer        0x02  summary_start u64, summary_offset_start u64, summary_crc u32
    Schema        0x03  id u16, name String, encoding String, data (u32 length | bytes)
    Channel       0x04  id u16, schema_id u16, topic String, message_encoding String,
                        metadata Map<String, String>
    Message       0x05  channel_id u16, sequence u32, log_time u64, publish_time u64, data
    Chunk         0x06  message_start_time u64, message_end_time u64, uncompressed_size u64,
                        uncompressed_crc u32, compression String, records (u64 length | bytes)
    Message Index 0x07  channel_id u16, records Array<(log_time u64, offset u64)>
    Chunk Index   0x08  message_start_time u64, message_end_time u64, chunk_start_offset u64,
                        chunk_length u64, message_index_offsets Map<u16, u64>,
                        message_index_length u64, compression String, compressed_size u64,
                        uncompressed_size u64
    Statistics    0x0B  message_count u64, schema_count u16, channel_count u32,
                        attachment_count u32, metadata_count u32, chunk_count u32,
                        message_start_time u64, message_end_time u64,
                        channel_message_counts Map<u16, u64>
    Summary Offset 0x0E group_opcode u8, group_start u64, group_length u64
    Data End      0x0F  data_section_crc u32

File: ``magic | Header | data section (Chunk, its Message Indexes, ...) | Data End |
summary (Schemas, Channels, Statistics, Chunk Indexes) | Summary Offsets | Footer | magic``.
"""

from __future__ import annotations

import operator
import struct
import zlib
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from rcrid_nodes.errors import BagInputError

__all__ = [
    "BATCH_BYTES",
    "MAGIC",
    "MESSAGE_HEADER_SIZE",
    "Channel",
    "FieldPayload",
    "MessageGroup",
    "Schema",
    "WriteStats",
    "chunk_starts",
    "message_record_dtype",
    "write_mcap",
]

#: Leading and trailing magic bytes of an MCAP file (major version 0).
MAGIC = b"\x89MCAP0\r\n"
#: Bytes of a Message record before its data: opcode, length, channel, sequence, two times.
MESSAGE_HEADER_SIZE = 31

OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK = 0x01, 0x02, 0x03, 0x04, 0x05, 0x06
OP_MESSAGE_INDEX, OP_CHUNK_INDEX, OP_ATTACHMENT_INDEX = 0x07, 0x08, 0x0A
OP_STATISTICS, OP_METADATA_INDEX, OP_SUMMARY_OFFSET, OP_DATA_END = 0x0B, 0x0D, 0x0E, 0x0F

_REC = struct.Struct("<BQ")
_U16 = struct.Struct("<H")
_U32 = struct.Struct("<I")
_U64 = struct.Struct("<Q")
_CHUNK_HEAD = struct.Struct("<BQQQQI")  # opcode, length, start, end, uncompressed size, crc
_MSG_INDEX_HEAD = struct.Struct("<BQHI")  # opcode, length, channel id, array byte length
_SUMMARY_OFFSET = struct.Struct("<BQBQQ")
_U64_MAX = 2**64 - 1
# opcode, length, channel id, sequence: the bytes of a Message record before its times
_CONST_HEAD = 15
#: Default record bytes of one batch (consecutive chunks) assembled together: large enough
#: to make the numpy calls per group few, small enough that the passes stay in the cache.
BATCH_BYTES = 2 * 1024 * 1024


class _Sink(Protocol):
    def write(self, data: bytes, /) -> object: ...


@dataclass(frozen=True)
class Schema:
    """A Schema record (spec: "Schema (op=0x03)").

    Attributes
    ----------
    id : int
        Schema id, 1..65535 (0 means "no schema" and cannot be declared).
    name : str
        Schema name, e.g. ``"geometry_msgs/msg/PointStamped"``.
    encoding : str
        Schema encoding, e.g. ``"ros2msg"``.
    data : bytes
        The schema text.

    """

    id: int
    name: str
    encoding: str
    data: bytes


@dataclass(frozen=True)
class Channel:
    """A Channel record (spec: "Channel (op=0x04)").

    Attributes
    ----------
    id : int
        Channel id, 0..65535.
    schema_id : int
        Id of a declared :class:`Schema`, or 0 for none.
    topic : str
        Topic name.
    message_encoding : str
        Message encoding, e.g. ``"cdr"``.
    metadata : Mapping of str to str
        Channel metadata, written in its iteration order.

    """

    id: int
    schema_id: int
    topic: str
    message_encoding: str
    metadata: Mapping[str, str] = field(default_factory=dict)


@dataclass(frozen=True, eq=False)
class FieldPayload:
    """Message data of a fixed layout, given as constant bytes plus per-message fields.

    The data of message ``i`` is ``template`` with every field of ``dtype`` set to
    ``fields[name][i]``. Written this way, the data go straight into the record buffer of
    a batch: no array of serialized messages is built first.

    Attributes
    ----------
    dtype : numpy.dtype
        Structured dtype whose itemsize is the data size and whose fields (at their byte
        offsets) are the parts that vary per message, e.g.
        :attr:`rcrid_nodes.cdr.JointStateLayout.fields` (or :data:`rcrid_nodes.cdr.XY_STAMPED_FIELDS`).
    template : bytes
        ``dtype.itemsize`` bytes: the data of every message outside the fields.
    fields : Mapping of str to numpy.ndarray
        One ``(m,) + field shape`` array per field of ``dtype`` (all ``m`` equal): integers
        for an integer field (values in its range), else anything that casts ``same_kind``
        to the field's type.

    """

    dtype: np.dtype
    template: bytes
    fields: Mapping[str, np.ndarray]


@dataclass(frozen=True, eq=False)
class MessageGroup:
    """Messages of one channel whose data all have the same size.

    Attributes
    ----------
    channel_id : int
        Channel of every message of the group.
    log_time : numpy.ndarray
        ``(m,)`` non-negative integer log times in nanoseconds.
    payload : numpy.ndarray or FieldPayload
        The ``m`` message data: a ``(m,)`` array of any fixed-size dtype (e.g. a
        structured CDR layout, each row is the bytes of one message), an ``(m, L)``
        uint8 array, or a :class:`FieldPayload`.
    publish_time : numpy.ndarray, optional
        ``(m,)`` publish times; default ``log_time``.
    sequence : int or numpy.ndarray
        Sequence number of every message (``0``, what ``mcap.writer.Writer`` writes by
        default) or ``(m,)`` values.

    """

    channel_id: int
    log_time: np.ndarray
    payload: np.ndarray | FieldPayload
    publish_time: np.ndarray | None = None
    sequence: int | np.ndarray = 0


@dataclass(frozen=True)
class WriteStats:
    """What :func:`write_mcap` wrote (the content of its Statistics record, plus sizes).

    Attributes
    ----------
    message_count : int
        Messages written.
    channel_message_counts : dict of int to int
        Messages per channel id, for channels with at least one message, in the order of
        their first message.
    message_start_time, message_end_time : int
        Smallest and largest log time (0 and 0 when there is no message).
    chunk_count : int
        Chunks written.
    size : int
        Bytes written (the file size).

    """

    message_count: int
    channel_message_counts: dict[int, int]
    message_start_time: int
    message_end_time: int
    chunk_count: int
    size: int


def message_record_dtype(payload_size: int, payload_dtype: np.dtype | None = None) -> np.dtype:
    """Structured numpy layout of a complete Message record with ``payload_size`` bytes of data.

    Parameters
    ----------
    payload_size : int
        Size of the message data in bytes.
    payload_dtype : numpy.dtype, optional
        Structured dtype of the data (itemsize ``payload_size``); the ``data`` field then
        has this dtype instead of opaque ``V<payload_size>``.

    Returns
    -------
    numpy.dtype
        Packed structured dtype of itemsize ``31 + payload_size`` with the fields of the
        spec's "Message (op=0x05)" record: ``opcode`` u1 at 0, ``length`` <u8 at 1 (the
        content length, ``22 + payload_size``), ``channel_id`` <u2 at 9, ``sequence`` <u4
        at 11, ``log_time`` <u8 at 15, ``publish_time`` <u8 at 23 and ``data`` at 31
        (absent when ``payload_size`` is 0).

    Raises
    ------
    BagInputError
        If ``payload_size`` is negative or disagrees with ``payload_dtype``.

    """
    if payload_size < 0:
        raise BagInputError(f"message payload size {payload_size} is negative")
    if payload_dtype is not None and payload_dtype.itemsize != payload_size:
        raise BagInputError(
            f"payload dtype of {payload_dtype.itemsize} bytes for a payload of {payload_size}"
        )
    names = ["opcode", "length", "channel_id", "sequence", "log_time", "publish_time"]
    formats: list[str | np.dtype] = ["u1", "<u8", "<u2", "<u4", "<u8", "<u8"]
    offsets = [0, 1, 9, 11, 15, 23]
    if payload_size:
        names.append("data")
        formats.append(payload_dtype if payload_dtype is not None else f"V{payload_size}")
        offsets.append(MESSAGE_HEADER_SIZE)
    return np.dtype(
        {
            "names": names,
            "formats": formats,
            "offsets": offsets,
            "itemsize": MESSAGE_HEADER_SIZE + payload_size,
        }
    )


def chunk_starts(record_offsets: np.ndarray, chunk_size: int, first_prefix: int = 0) -> np.ndarray:
    """Index of the first message of every chunk, as ``mcap.writer.Writer`` cuts them.

    A chunk is closed right after the message that takes the size of its uncompressed
    records past ``chunk_size`` (``count > chunk_size``), and at the end. The first chunk
    also holds the Schema and Channel records written before the first message.

    Parameters
    ----------
    record_offsets : numpy.ndarray
        ``(n + 1,)`` increasing byte offsets of the ``n`` message records in the
        concatenated record stream (``record_offsets[-1]`` is its length).
    chunk_size : int
        The writer's ``chunk_size``.
    first_prefix : int
        Bytes of Schema and Channel records at the start of the first chunk.

    Returns
    -------
    numpy.ndarray
        ``(n_chunks,)`` int64 message indices; chunk ``j`` holds messages
        ``starts[j] .. starts[j + 1] - 1`` (the last one up to ``n - 1``). Empty when
        ``n == 0``.

    """
    n = record_offsets.size - 1
    starts: list[int] = []
    s, prefix = 0, first_prefix
    while s < n:
        starts.append(s)
        limit = int(record_offsets[s]) + chunk_size - prefix
        e = int(np.searchsorted(record_offsets, limit, side="right"))
        s = min(max(e, s + 1), n)
        prefix = 0
    return np.asarray(starts, dtype=np.int64)


def _string(s: str) -> bytes:
    data = s.encode("utf-8")
    return _U32.pack(len(data)) + data


def _record(opcode: int, content: bytes) -> bytes:
    return _REC.pack(opcode, len(content)) + content


def _schema_record(s: Schema) -> bytes:
    return _record(
        OP_SCHEMA,
        b"".join((_U16.pack(s.id), _string(s.name), _string(s.encoding), _U32.pack(len(s.data)), s.data)),
    )


def _channel_record(c: Channel) -> bytes:
    meta = b"".join(_string(k) + _string(v) for k, v in c.metadata.items())
    return _record(
        OP_CHANNEL,
        b"".join(
            (
                struct.pack("<HH", c.id, c.schema_id),
                _string(c.topic),
                _string(c.message_encoding),
                _U32.pack(len(meta)),
                meta,
            )
        ),
    )


def _compressor(compression: str | None) -> tuple[str, Callable[[memoryview], bytes | memoryview]]:
    """Chunk compression name and function, as ``mcap.writer.Writer`` compresses."""
    if compression == "zstd":
        import zstandard

        # zstandard.compress(data) (what mcap calls) is ZstdCompressor(level=3).compress(data);
        # one reused compressor writes the same frames without a new context per chunk
        return "zstd", zstandard.ZstdCompressor(level=3).compress
    if compression == "lz4":
        import lz4.frame

        return "lz4", lz4.frame.compress
    if compression in (None, ""):
        return "", lambda data: data
    raise BagInputError(f"compression {compression!r} not in zstd, lz4, None")


@dataclass(frozen=True, eq=False)
class _Group:
    """A validated :class:`MessageGroup` in the form the assembly loop uses."""

    channel_id: int
    log_time: np.ndarray  # (m,) uint64
    publish_time: np.ndarray  # (m,) uint64
    sequence: np.ndarray | None  # (m,) uint32, None when constant (then in the template)
    payload: np.ndarray | None  # (m,) V<size> view, None for empty or field payloads
    fields: dict[str, np.ndarray] | None  # FieldPayload fields, else None
    dtype: np.dtype  # message_record_dtype(size[, payload dtype])
    template: np.ndarray  # (itemsize,) uint8: the constant bytes of every record
    head: np.void  # template[:_CONST_HEAD]: opcode, length, channel id, sequence
    whole: np.void  # the whole template (header and, for field payloads, the data's constants)


def _times(values: np.ndarray, m: int, what: str) -> np.ndarray:
    a = np.asarray(values)
    if a.shape != (m,):
        raise BagInputError(f"{what}: expected shape ({m},), got {a.shape}")
    if m and a.dtype.kind not in "iu":
        raise BagInputError(f"{what}: expected integer nanoseconds, got dtype {a.dtype}")
    if m and a.dtype.kind == "i" and int(a.min()) < 0:
        i = int(np.argmin(a))
        raise BagInputError(f"{what}: negative time {int(a[i])} at message {i}")
    return a.astype(np.uint64, copy=False)


def _prepare_group(i: int, g: MessageGroup, channel_ids: set[int]) -> _Group:
    where = f"message group {i} (channel {g.channel_id})"
    if g.channel_id not in channel_ids:
        raise BagInputError(
            f"{where}: channel {g.channel_id} is not declared; declared: {sorted(channel_ids)}"
        )
    fields: dict[str, np.ndarray] | None = None
    payload_dtype: np.dtype | None = None
    if isinstance(g.payload, FieldPayload):
        fields, payload_dtype, template_data = _check_fields(where, g.payload)
        size = payload_dtype.itemsize
        m = next(iter(fields.values())).shape[0]
    else:
        p = np.asarray(g.payload)
        if p.ndim == 2 and p.dtype == np.uint8:
            m, size = p.shape
        elif p.ndim == 1:
            m, size = p.shape[0], p.dtype.itemsize
        else:
            raise BagInputError(
                f"{where}: payload must be (m,) of a fixed-size dtype, (m, L) uint8 or a FieldPayload, "
                f"got {p.shape} {p.dtype}"
            )
        if p.dtype.hasobject:
            raise BagInputError(f"{where}: payload dtype {p.dtype} holds Python objects, not bytes")
    log = _times(g.log_time, m, f"{where}: log_time")
    pub = log if g.publish_time is None else _times(g.publish_time, m, f"{where}: publish_time")
    dtype = message_record_dtype(size, payload_dtype)
    head = np.zeros(1, dtype)
    head["opcode"] = OP_MESSAGE
    head["length"] = dtype.itemsize - 9
    head["channel_id"] = g.channel_id
    seq: np.ndarray | None = None
    if np.ndim(g.sequence) == 0:
        s = int(g.sequence)
        if not 0 <= s < 2**32:
            raise BagInputError(f"{where}: sequence {s} outside uint32")
        head["sequence"] = s
    else:
        sa = np.asarray(g.sequence)
        if sa.shape != (m,) or (
            m and (sa.dtype.kind not in "iu" or int(sa.min()) < 0 or int(sa.max()) >= 2**32)
        ):
            raise BagInputError(f"{where}: sequence must be an int or ({m},) uint32 values")
        seq = sa.astype(np.uint32, copy=False)
    template = head.view(np.uint8).copy()
    view = None
    if fields is not None:
        template[MESSAGE_HEADER_SIZE:] = np.frombuffer(template_data, np.uint8)
    elif size:
        view = np.ascontiguousarray(p).view(f"V{size}").reshape(m)
    return _Group(
        g.channel_id,
        log,
        pub,
        seq,
        view,
        fields,
        dtype,
        template,
        np.void(template[:_CONST_HEAD].tobytes()),
        np.void(template.tobytes()),
    )


def _check_fields(where: str, fp: FieldPayload) -> tuple[dict[str, np.ndarray], np.dtype, bytes]:
    """Checked fields, dtype and template of a :class:`FieldPayload`."""
    dtype = np.dtype(fp.dtype)
    if not dtype.names:
        raise BagInputError(f"{where}: FieldPayload dtype {dtype} has no fields")
    template = bytes(fp.template)
    if len(template) != dtype.itemsize:
        raise BagInputError(
            f"{where}: FieldPayload template of {len(template)} bytes for a {dtype.itemsize}-byte dtype"
        )
    if set(fp.fields) != set(dtype.names):
        raise BagInputError(
            f"{where}: FieldPayload fields {sorted(fp.fields)} are not the dtype's {sorted(dtype.names)}"
        )
    fields: dict[str, np.ndarray] = {}
    m = None
    for name in dtype.names:
        sub = dtype.fields[name][0]
        a = np.asarray(fp.fields[name])
        base, shape = (sub.base, sub.shape) if sub.subdtype is not None else (sub, ())
        if a.ndim != 1 + len(shape) or a.shape[1:] != shape or (m is not None and a.shape[0] != m):
            raise BagInputError(
                f"{where}: field {name!r} has shape {a.shape}, expected ({m if m is not None else 'm'},)"
                f" + {shape}"
            )
        if a.dtype != base:
            if a.dtype.kind in "iub" and base.kind in "iu":  # integers: any width, values checked
                info = np.iinfo(base)
                if a.size and (int(a.min()) < info.min or int(a.max()) > info.max):
                    raise BagInputError(f"{where}: field {name!r} has values outside {base}")
            elif a.dtype.hasobject or not np.can_cast(a.dtype, base, casting="same_kind"):
                raise BagInputError(f"{where}: field {name!r} of dtype {a.dtype} does not cast to {base}")
        m = a.shape[0]
        fields[name] = a
    return fields, dtype, template


def _is_run(rows: np.ndarray) -> bool:
    """True when ``rows`` is ``rows[0], rows[0] + 1, ...`` (then a slice replaces a gather)."""
    return rows.size == 1 or (int(rows[-1] - rows[0]) == rows.size - 1 and bool((np.diff(rows) == 1).all()))


class _Workspace:
    """Buffers :func:`_assemble` reuses from batch to batch (no page faults per batch).

    ``out`` holds the records of one batch; ``scratch[i]`` holds records of group ``i``
    whose constant bytes (opcode, length, channel, sequence) were written once.
    """

    def __init__(self, groups: Sequence[_Group]) -> None:
        self.out = np.empty(0, dtype=np.uint8)
        self.scratch = [np.empty(0, dtype=g.dtype) for g in groups]

    def output(self, size: int) -> np.ndarray:
        if self.out.size < size:
            self.out = np.empty(size, dtype=np.uint8)
        return self.out[:size]

    def records(self, gi: int, g: _Group, m: int) -> np.ndarray:
        if self.scratch[gi].size < m:
            buf = np.empty(max(m, 2 * self.scratch[gi].size), dtype=g.dtype)
            buf.view(np.uint8).reshape(-1, g.dtype.itemsize)[:] = g.template
            self.scratch[gi] = buf
        return self.scratch[gi][:m]


def _assemble(
    groups: Sequence[_Group],
    members: Sequence[np.ndarray],
    row: np.ndarray,
    offsets: np.ndarray,
    lo: int,
    hi: int,
    work: _Workspace,
) -> np.ndarray:
    """The message records of messages ``lo .. hi - 1`` of the file as one byte array.

    ``members[i]`` are the (sorted) positions in the file of the messages of group ``i``.
    For each group present in the range: when its records are evenly spaced (the usual
    case: one message per topic and sample), write them in place through strided views
    of the output (the constant header bytes, the two times, the sequence, the data);
    otherwise fill them contiguously in the group's scratch records and copy each to its
    offset through a stride-1 view indexed by the offsets. The records tile the output,
    so every byte is written. The result is a view of ``work.out``, valid until the next
    call.
    """
    base = int(offsets[lo])
    out = work.output(int(offsets[hi]) - base)
    for gi, (g, idx) in enumerate(zip(groups, members, strict=True)):
        a, b = np.searchsorted(idx, (lo, hi))
        if a == b:
            continue
        msgs = idx[a:b]
        rows = row[msgs]
        m, size = rows.size, g.dtype.itemsize
        take: slice | np.ndarray = slice(int(rows[0]), int(rows[0]) + m) if _is_run(rows) else rows
        pos = offsets[msgs] - base
        step = int(pos[1] - pos[0]) if m > 1 else size
        in_place = m == 1 or bool((np.diff(pos) == step).all())
        if in_place:
            # the constant bytes: the header's, and for field payloads the data's too
            const, const_size = (g.whole, size) if g.fields is not None else (g.head, _CONST_HEAD)
            head = np.ndarray((m,), dtype=f"V{const_size}", buffer=out, offset=int(pos[0]), strides=(step,))
            head[...] = const
            recs = np.ndarray((m,), dtype=g.dtype, buffer=out, offset=int(pos[0]), strides=(step,))
        else:
            recs = work.records(gi, g, m)
        recs["log_time"] = g.log_time[take]
        recs["publish_time"] = g.publish_time[take]
        if g.sequence is not None:
            recs["sequence"] = g.sequence[take]
        if g.payload is not None:
            recs["data"] = g.payload[take]
        elif g.fields is not None:
            data = recs["data"]
            for name, values in g.fields.items():
                data[name] = values[take]
        if not in_place:
            dst = np.ndarray((out.size - size + 1,), dtype=f"V{size}", buffer=out, strides=(1,))
            dst[pos] = recs.view(f"V{size}")
    return out


@dataclass(frozen=True, eq=False)
class _ChannelIndex:
    """Message Index entries of one channel for the whole file, sliced per chunk.

    ``entries[i]`` is ``(log_time, offset)`` of the channel's ``i``-th message, the offset
    relative to the start of its chunk's uncompressed records (spec: "Message Index
    (op=0x07)"); ``bounds[j] .. bounds[j + 1]`` are the entries of chunk ``j``.
    """

    channel_id: int
    positions: np.ndarray  # (m,) positions in the file of the channel's messages
    entries: np.ndarray  # (m, 2) <u8
    bounds: list[int]  # (n_chunks + 1,)


def _message_indexes(
    indexes: Sequence[_ChannelIndex], order: Sequence[int], chunk: int, at: int
) -> tuple[bytes, dict[int, int]]:
    """Message Index records of one chunk and the file offset of each record (per channel).

    One record per channel present in the chunk, in the order of the channel's first
    message there (``order``, as the mcap writer's dict of indexes), entries in write order.
    """
    pieces: list[bytes] = []
    where: dict[int, int] = {}
    pos = at
    for ci in order:
        ix = indexes[ci]
        a, b = ix.bounds[chunk], ix.bounds[chunk + 1]
        if a == b:
            break  # absent channels sort last
        c = b - a
        rec = (
            _MSG_INDEX_HEAD.pack(OP_MESSAGE_INDEX, 6 + 16 * c, ix.channel_id, 16 * c)
            + ix.entries[a:b].tobytes()
        )
        where[ix.channel_id] = pos
        pieces.append(rec)
        pos += len(rec)
    return b"".join(pieces), where


def _chunk_index(
    t0: int,
    t1: int,
    start: int,
    length: int,
    index_at: dict[int, int],
    index_len: int,
    compression: str,
    compressed: int,
    uncompressed: int,
) -> bytes:
    offsets = b"".join(_U16.pack(cid) + _U64.pack(off) for cid, off in index_at.items())
    return _record(
        OP_CHUNK_INDEX,
        b"".join(
            (
                struct.pack("<QQQQ", t0, t1, start, length),
                _U32.pack(len(offsets)),
                offsets,
                _U64.pack(index_len),
                _string(compression),
                struct.pack("<QQ", compressed, uncompressed),
            )
        ),
    )


def _check_declarations(schemas: Sequence[Schema], channels: Sequence[Channel]) -> None:
    sids = [s.id for s in schemas]
    if len(set(sids)) != len(sids) or any(not 1 <= s <= 0xFFFF for s in sids):
        raise BagInputError(f"schema ids must be unique and in 1..65535, got {sids}")
    cids = [c.id for c in channels]
    if len(set(cids)) != len(cids) or any(not 0 <= c <= 0xFFFF for c in cids):
        raise BagInputError(f"channel ids must be unique and in 0..65535, got {cids}")
    for c in channels:
        if c.schema_id and c.schema_id not in sids:
            raise BagInputError(f"channel {c.id} ({c.topic}) refers to undeclared schema {c.schema_id}")


def _check_order(group: np.ndarray, row: np.ndarray, sizes: Sequence[int]) -> tuple[np.ndarray, np.ndarray]:
    g, r = np.asarray(group), np.asarray(row)
    if (
        g.ndim != 1
        or g.shape != r.shape
        or (g.size and (g.dtype.kind not in "iu" or r.dtype.kind not in "iu"))
    ):
        raise BagInputError(
            f"order: group and row must be 1-D integer arrays of one length, got {g.shape}, {r.shape}"
        )
    g, r = g.astype(np.int64, copy=False), r.astype(np.int64, copy=False)
    if not g.size:
        return g, r
    if int(g.min()) < 0 or int(g.max()) >= len(sizes):
        bad = int(np.flatnonzero((g < 0) | (g >= len(sizes)))[0])
        raise BagInputError(f"order: message {bad} names group {int(g[bad])} of {len(sizes)}")
    m = np.asarray(sizes, dtype=np.int64)[g]
    if int(r.min()) < 0 or bool((r >= m).any()):
        i = int(np.flatnonzero((r < 0) | (r >= m))[0])
        raise BagInputError(
            f"order: message {i} names row {int(r[i])} of group {int(g[i])}, which has {int(m[i])}"
        )
    return g, r


def write_mcap(
    out: _Sink,
    *,
    schemas: Sequence[Schema],
    channels: Sequence[Channel],
    groups: Sequence[MessageGroup],
    group: np.ndarray,
    row: np.ndarray,
    profile: str = "",
    library: str = "",
    chunk_size: int = 1024 * 1024,
    compression: str | None = "zstd",
    batch_bytes: int = BATCH_BYTES,
) -> WriteStats:
    """Write a complete MCAP file whose messages are given as arrays.

    Parameters
    ----------
    out : file-like
        Binary sink with a ``write(bytes)`` method, positioned at the start of the file.
        Each chunk is handed over with its message indexes as soon as it is complete.
    schemas : sequence of Schema
        Written in this order at the start of the first chunk and in the summary.
    channels : sequence of Channel
        Written after the schemas, likewise.
    groups : sequence of MessageGroup
        The messages, by group of equal payload size.
    group, row : numpy.ndarray
        ``(n,)`` integer arrays: message ``i`` of the file is row ``row[i]`` of
        ``groups[group[i]]``. Every row may appear any number of times (or not at all).
    profile, library : str
        The Header record's profile (``"ros2"`` for rosbag2) and library strings.
    chunk_size : int
        Uncompressed chunk size at which a chunk is closed (``mcap.writer.Writer``
        semantics, see :func:`chunk_starts`).
    compression : {"zstd", "lz4", None}
        Chunk compression, as ``mcap.writer.Writer`` applies it (zstd level 3, lz4 frame
        defaults).
    batch_bytes : int
        Record bytes assembled per numpy pass (whole chunks, at least one). A tuning knob
        only: the output does not depend on it.

    Returns
    -------
    WriteStats
        Counts and time range of what was written.

    Raises
    ------
    BagInputError
        If ids are duplicated or undeclared, a group's arrays disagree in length or type,
        a time is negative, the order names a missing group or row, or the compression is
        unknown. Nothing is written then.

    Notes
    -----
    Memory: the per-message order, channel and log-time arrays (about 26 bytes a message)
    plus one batch of records (a few MB); the payloads stay where the caller has them.

    """
    comp_name, compress = _compressor(compression)
    try:
        if isinstance(chunk_size, bool):
            raise TypeError
        chunk_size = operator.index(chunk_size)
    except TypeError:
        raise BagInputError(f"chunk_size must be an int, got {chunk_size!r}") from None
    _check_declarations(schemas, channels)
    channel_ids = {c.id for c in channels}
    prepared = [_prepare_group(i, g, channel_ids) for i, g in enumerate(groups)]
    g, r = _check_order(group, row, [p.log_time.size for p in prepared])
    n = g.size

    # per message: record size, offsets in the record stream, log time; per group: its messages
    itemsize = np.array([p.dtype.itemsize for p in prepared] or [0], dtype=np.int64)
    offsets = np.zeros(n + 1, dtype=np.int64)
    np.cumsum(itemsize[g], out=offsets[1:])
    members = [np.flatnonzero(g == gi) for gi in range(len(prepared))]
    log_time = np.empty(n, dtype=np.uint64)
    for p, idx in zip(prepared, members, strict=True):
        if idx.size:
            rows = r[idx]
            log_time[idx] = (
                p.log_time[int(rows[0]) : int(rows[0]) + rows.size] if _is_run(rows) else p.log_time[rows]
            )

    prefix = b"".join([*map(_schema_record, schemas), *map(_channel_record, channels)])
    starts = chunk_starts(offsets, chunk_size, len(prefix))
    ends = np.append(starts[1:], n).astype(np.int64)
    t_lo = np.minimum.reduceat(log_time, starts) if n else log_time
    t_hi = np.maximum.reduceat(log_time, starts) if n else log_time

    # message index entries per channel, and per chunk the channels in order of appearance
    chunk_base = offsets[starts]
    chunk_base[:1] -= len(prefix)  # the first chunk's records start after the schemas
    indexes: list[_ChannelIndex] = []
    for cid in dict.fromkeys(p.channel_id for p in prepared):
        parts = [idx for p, idx in zip(prepared, members, strict=True) if p.channel_id == cid]
        pos_c = parts[0] if len(parts) == 1 else np.sort(np.concatenate(parts))
        if not pos_c.size:
            continue
        bounds = np.searchsorted(pos_c, np.append(starts, n))
        entries = np.empty((pos_c.size, 2), dtype="<u8")
        entries[:, 0] = log_time[pos_c]
        entries[:, 1] = offsets[pos_c] - np.repeat(chunk_base, np.diff(bounds))
        indexes.append(_ChannelIndex(cid, pos_c, entries, bounds.tolist()))
    if indexes and starts.size:
        first = np.full((len(indexes), starts.size), n, dtype=np.int64)
        for ci, ix in enumerate(indexes):
            b = np.asarray(ix.bounds)
            present = b[1:] > b[:-1]
            first[ci, present] = ix.positions[b[:-1][present]]
        appearance = np.argsort(first, axis=0, kind="stable").T.tolist()
    else:
        appearance = []

    head = MAGIC + _record(OP_HEADER, _string(profile) + _string(library))
    out.write(head)
    pos = len(head)
    chunk_indexes: list[bytes] = []
    work = _Workspace(prepared)
    j = 0
    while j < starts.size:
        # a batch of whole chunks, assembled in one go
        b_end = j + 1
        while b_end < starts.size and offsets[ends[b_end]] - offsets[starts[j]] <= batch_bytes:
            b_end += 1
        s0, s1 = int(starts[j]), int(ends[b_end - 1])
        batch = memoryview(_assemble(prepared, members, r, offsets, s0, s1, work))
        for c in range(j, b_end):
            s, e = int(starts[c]), int(ends[c])
            records: bytes | memoryview = batch[offsets[s] - offsets[s0] : offsets[e] - offsets[s0]]
            if c == 0:
                records = prefix + bytes(records)
            crc = zlib.crc32(records)
            data = compress(records)
            size = len(records)
            t0, t1 = int(t_lo[c]), int(t_hi[c])
            content_len = 8 + 8 + 8 + 4 + 4 + len(comp_name) + 8 + len(data)
            chunk_head = (
                _CHUNK_HEAD.pack(OP_CHUNK, content_len, t0, t1, size, crc)
                + _string(comp_name)
                + _U64.pack(len(data))
            )
            chunk_start, chunk_len = pos, 9 + content_len
            index, index_at = _message_indexes(indexes, appearance[c], c, pos + chunk_len)
            out.write(b"".join((chunk_head, data, index)))
            pos += chunk_len + len(index)
            chunk_indexes.append(
                _chunk_index(t0, t1, chunk_start, chunk_len, index_at, len(index), comp_name, len(data), size)
            )
        j = b_end

    data_end = _record(OP_DATA_END, _U32.pack(0))  # no data-section CRC (mcap's default)
    out.write(data_end)
    pos += len(data_end)

    # statistics: per-channel counts in the order of each channel's first message
    counts = {ix.channel_id: ix.positions.size for ix in sorted(indexes, key=lambda ix: int(ix.positions[0]))}
    t_start = int(log_time.min()) if n else 0
    t_end = int(log_time.max()) if n else 0
    stats = b"".join(
        (
            struct.pack(
                "<QHIIIIQQ", n, len(schemas), len(channels), 0, 0, len(chunk_indexes), t_start, t_end
            ),
            _U32.pack(10 * len(counts)),
            b"".join(_U16.pack(cid) + _U64.pack(c) for cid, c in counts.items()),
        )
    )
    summary_start = pos
    groups_out: list[tuple[int, bytes]] = [
        (OP_SCHEMA, b"".join(map(_schema_record, schemas))),
        (OP_CHANNEL, b"".join(map(_channel_record, channels))),
        (OP_STATISTICS, _record(OP_STATISTICS, stats)),
        (OP_CHUNK_INDEX, b"".join(chunk_indexes)),
        (OP_ATTACHMENT_INDEX, b""),
        (OP_METADATA_INDEX, b""),
    ]
    summary = b"".join(body for _, body in groups_out)
    offs, at = [], summary_start
    for opcode, body in groups_out:
        offs.append(_SUMMARY_OFFSET.pack(OP_SUMMARY_OFFSET, 17, opcode, at, len(body)))
        at += len(body)
    summary_offset_start = summary_start + len(summary)
    summary += b"".join(offs)
    footer_head = _REC.pack(OP_FOOTER, 20) + struct.pack("<QQ", summary_start, summary_offset_start)
    summary_crc = zlib.crc32(footer_head, zlib.crc32(summary))
    tail = summary + footer_head + _U32.pack(summary_crc) + MAGIC
    out.write(tail)
    pos += len(tail)
    return WriteStats(n, counts, t_start, t_end, len(chunk_indexes), pos)
