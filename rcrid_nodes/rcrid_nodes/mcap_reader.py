"""The MCAP reader: records, chunks, channels and message bytes of rosbag2 MCAP files.

It parses the MCAP records itself (struct on the record headers, no object per message),
either from the whole file in memory (:func:`_scan`) or a record at a time from an open
file (:func:`_walk_file`, used by the streaming reader); both walks share one framing check
(:func:`_record_bounds`: cut, corrupt, end) and one record loop (:func:`_scan_records`).
Also the bag's ``metadata.yaml``, its truncation checks, :func:`bag_info` and
:func:`iter_raw_messages` (replay).
"""

from __future__ import annotations

import os
import struct
import warnings
import zlib
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from rcrid_nodes.errors import (
    BagError,
    CorruptBagError,
    MetadataMismatchError,
    MissingMetadataWarning,
    TruncatedBagError,
    TruncatedBagWarning,
    WrongMessageTypeError,
)

METADATA_FILE = "metadata.yaml"
METADATA_VERSION = 9

_MAGIC = b"\x89MCAP0\r\n"
_REC = struct.Struct("<BQ")
_REC_CH = struct.Struct("<BQH")  # opcode, record length, first u16 of the record (channel id)
_U16 = struct.Struct("<H")
_U32 = struct.Struct("<I")
_U64 = struct.Struct("<Q")
_CHUNK_HDR = struct.Struct("<QQQI")  # start time, end time, uncompressed size, uncompressed crc
_OP_HEADER, _OP_FOOTER, _OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE, _OP_CHUNK = 1, 2, 3, 4, 5, 6
_OP_DATA_END = 0x0F
_MSG_DATA = 22  # channel u16, sequence u32, log time u64, publish time u64


@dataclass
class _Channel:
    topic: str
    msgtype: str
    encoding: str
    metadata: dict[str, str]


@dataclass
class _Scan:
    """Everything a pass over the data section of one MCAP file found."""

    path: Path
    channels: dict[int, _Channel]
    data: dict[int, list[bytes]]
    complete: bool  # the data section ended with a DataEnd record
    cut: str  # why the file counts as truncated ("" when complete)
    n_chunks: int
    t_min: int | None  # log-time span of the chunks read
    t_max: int


def _str(buf: bytes, pos: int, where: str) -> tuple[str, int]:
    (n,) = _U32.unpack_from(buf, pos)
    end = pos + 4 + n
    if end > len(buf):
        raise CorruptBagError(f"{where}: string of {n} bytes runs past its record")
    return bytes(buf[pos + 4 : end]).decode("utf-8"), end


def _parse_schema(buf: bytes, start: int, schemas: dict[int, str], where: str) -> None:
    (sid,) = _U16.unpack_from(buf, start)
    name, _ = _str(buf, start + 2, where)
    schemas[sid] = name


def _parse_channel(
    buf: bytes,
    start: int,
    schemas: dict[int, str],
    channels: dict[int, _Channel],
    data: dict[int, list[bytes]],
    where: str,
) -> None:
    cid, sid = struct.unpack_from("<HH", buf, start)
    topic, pos = _str(buf, start + 4, where)
    encoding, pos = _str(buf, pos, where)
    (mlen,) = _U32.unpack_from(buf, pos)
    pos += 4
    meta: dict[str, str] = {}
    stop = pos + mlen
    while pos < stop:
        key, pos = _str(buf, pos, where)
        meta[key], pos = _str(buf, pos, where)
    if sid and sid not in schemas:
        raise CorruptBagError(f"{where}: channel {topic} refers to unknown schema {sid}")
    channels[cid] = _Channel(topic, schemas.get(sid, ""), encoding, meta)
    data.setdefault(cid, [])


def _chunk_records(buf: bytes, start: int, end: int, where: str) -> bytes:
    """Decompressed, CRC-checked record bytes of the chunk record at ``buf[start:end]``."""
    _, _, size, crc = _CHUNK_HDR.unpack_from(buf, start)
    compression, pos = _str(buf, start + _CHUNK_HDR.size, where)
    (clen,) = _U64.unpack_from(buf, pos)
    pos += 8
    if pos + clen > end:
        raise CorruptBagError(f"{where}: chunk data of {clen} bytes runs past its record")
    payload = buf[pos : pos + clen]
    try:
        if compression == "zstd":
            import zstandard

            declared = zstandard.frame_content_size(payload)
            if declared not in (size, -1):
                raise CorruptBagError(
                    f"{where}: zstd frame holds {declared} bytes, the chunk header says {size}"
                )
            records = zstandard.ZstdDecompressor().decompress(payload, max_output_size=size)
        elif compression == "lz4":
            import lz4.frame

            records = lz4.frame.decompress(payload)
        elif compression == "":
            records = bytes(payload)
        else:
            raise CorruptBagError(f"{where}: unknown chunk compression {compression!r}")
    except CorruptBagError:
        raise
    except Exception as exc:  # zstd.ZstdError, RuntimeError of lz4
        raise CorruptBagError(f"{where}: chunk does not decompress ({compression}): {exc}") from None
    if len(records) != size:
        raise CorruptBagError(f"{where}: chunk decompresses to {len(records)} bytes, its header says {size}")
    if crc and zlib.crc32(records) != crc:
        raise CorruptBagError(f"{where}: chunk fails its CRC check (corrupt bytes)")
    return records


def _walk(buf: bytes, path: Path, state: dict[str, Any]) -> Iterator[tuple[int, int, int, str]]:
    """Top-level records ``(opcode, start, end, where)`` of the data section.

    Stops at DataEnd (``state["complete"] = True``) or at a cut, described in
    ``state["cut"]``. A record overrunning a file that still ends with the MCAP magic is
    corruption, not a cut.
    """
    n = len(buf)
    if buf[:8] != _MAGIC:
        raise CorruptBagError(f"{path}: not an MCAP file (magic bytes {bytes(buf[:8])!r})")
    has_end = n >= 16 and buf[-8:] == _MAGIC
    pos = 8
    state.update(complete=False, cut="")
    while True:
        bounds = _record_bounds(buf, pos, pos, n, has_end, path, state)
        if bounds is None:
            return
        op, end = bounds
        yield op, pos + 9, end, f"{path}: record at byte {pos}"
        pos = end


def _record_bounds(src: Any, offset: int, pos: int, n: int, has_end: bool, path: Path,
                   state: dict[str, Any]) -> tuple[int, int] | None:
    """``(opcode, end)`` of the top-level record at byte ``pos`` of an ``n``-byte file.

    Its 9-byte header is read from ``src`` at ``offset``. None where the data section
    stops: at DataEnd / Footer (``state["complete"] = True``) or at a cut (described in
    ``state["cut"]``). A record overrunning a file that still ends with the MCAP magic
    (``has_end``) is corruption, not a cut. Shared by :func:`_walk` (whole buffer) and
    :func:`_walk_file` (streaming).
    """
    if pos + 9 > n:
        state["cut"] = (
            f"file ends at byte {n} without a summary"
            if pos == n
            else f"file ends inside a record header at byte {pos} of {n}"
        )
        return None
    op, ln = _REC.unpack_from(src, offset)
    end = pos + 9 + ln
    if end > n:
        if has_end:
            raise CorruptBagError(
                f"{path}: record at byte {pos} (opcode {op:#04x}) claims {ln} bytes, "
                f"past the end of the file (corrupt record header)"
            )
        state["cut"] = f"file ends inside a record (opcode {op:#04x}) at byte {pos} of {n}"
        return None
    if op == _OP_DATA_END or op == _OP_FOOTER:
        state["complete"] = True
        return None
    return op, end


def _scan(path: Path) -> _Scan:
    """One pass over the data section of ``path``: channels and message bytes per channel."""
    buf = path.read_bytes()
    schemas: dict[int, str] = {}
    channels: dict[int, _Channel] = {}
    data: dict[int, list[bytes]] = {}
    state: dict[str, Any] = {}
    n_chunks = 0
    t_min, t_max = None, 0
    try:
        for op, start, end, where in _walk(buf, path, state):
            if op == _OP_CHUNK:
                c0, c1 = struct.unpack_from("<QQ", buf, start)
                t_min = c0 if t_min is None else min(t_min, c0)
                t_max = max(t_max, c1)
                where = f"{where} (chunk {n_chunks})"
                rec = _chunk_records(buf, start, end, where)
                _scan_records(rec, schemas, channels, data, where)
                n_chunks += 1
            elif op in (_OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE):
                _scan_records(buf[start - 9 : end], schemas, channels, data, where)
    except (struct.error, UnicodeDecodeError, IndexError) as exc:
        raise CorruptBagError(f"{path}: malformed record ({exc})") from None
    return _Scan(path, channels, data, state["complete"], state["cut"], n_chunks, t_min, t_max)


def _scan_records(
    rec: bytes,
    schemas: dict[int, str],
    channels: dict[int, _Channel],
    data: dict[int, list[bytes]],
    where: str,
    order: list[tuple[int, int]] | None = None,
) -> None:
    """Collect the message bytes of the records in ``rec`` per channel (the hot loop).

    The one record loop of the reader: the whole-file scan, the streaming reader and the
    replay all walk records through it. ``order``, when given, receives ``(log_time,
    channel id)`` of every message in record order (the replay's interleaving).
    """
    unpack = _REC_CH.unpack_from
    pos, n = 0, len(rec)
    while pos < n:
        op, ln, cid = unpack(rec, pos)
        start = pos + 9
        end = start + ln
        if end > n:
            raise CorruptBagError(f"{where}: record at offset {pos} overruns the chunk")
        if op == _OP_MESSAGE:
            try:
                data[cid].append(rec[start + _MSG_DATA : end])
            except KeyError:
                raise CorruptBagError(
                    f"{where}: message on channel {cid}, which was never declared"
                ) from None
            if order is not None:
                order.append((_U64.unpack_from(rec, start + 6)[0], cid))
        elif op == _OP_CHANNEL:
            _parse_channel(rec, start, schemas, channels, data, where)
        elif op == _OP_SCHEMA:
            _parse_schema(rec, start, schemas, where)
        pos = end


def _resolve(path: str | os.PathLike[str]) -> tuple[Path, list[Path], dict[str, Any] | None]:
    """Bag label, its MCAP files and its parsed metadata.yaml (None when absent)."""
    p = Path(path)
    if not p.exists():
        raise BagError(f"{p}: no such bag directory or file")
    bag_dir = p if p.is_dir() else p.parent
    meta_path = bag_dir / METADATA_FILE
    meta = None
    if meta_path.is_file():
        try:
            doc = yaml.safe_load(meta_path.read_text(encoding="utf-8"))
            meta = doc["rosbag2_bagfile_information"]
            files = [str(f) for f in meta["relative_file_paths"]]
        except (yaml.YAMLError, KeyError, TypeError, UnicodeDecodeError) as exc:
            raise BagError(f"{meta_path}: not a rosbag2 metadata file ({exc})") from None
        if meta.get("storage_identifier", "mcap") != "mcap":
            raise BagError(f"{meta_path}: storage {meta.get('storage_identifier')!r} is not mcap")
    if p.is_file():
        if meta is not None and p.name not in files:
            meta = None  # the metadata describes other files
        return p, [p], meta
    if meta is None:
        mcaps = sorted(p.glob("*.mcap"))
        if not mcaps:
            raise BagError(f"{p}: no metadata.yaml and no .mcap file; not a bag directory")
        warnings.warn(
            f"{p}: no {METADATA_FILE} (recording not finalised?); reading "
            f"{', '.join(m.name for m in mcaps)} directly. To fix, re-index the bag with "
            f"`ros2 bag reindex {p} -s mcap`.",
            MissingMetadataWarning,
            stacklevel=3,
        )
        return p, mcaps, None
    paths = [bag_dir / f for f in files]
    missing = [str(f) for f in paths if not f.is_file()]
    if missing:
        raise BagError(f"{p}: files listed in {METADATA_FILE} are missing: {missing}")
    return p, paths, meta


def _metadata_counts(meta: dict[str, Any]) -> dict[str, tuple[str, int]]:
    out = {}
    try:
        for t in meta.get("topics_with_message_count") or []:
            tm = t["topic_metadata"]
            out[tm["name"]] = (tm["type"], int(t["message_count"]))
    except (KeyError, TypeError, ValueError, AttributeError) as exc:
        raise BagError(f"{METADATA_FILE}: malformed topics_with_message_count ({exc!r})") from None
    return out


def _by_topic(label: Path, scans: list[_Scan]) -> dict[str, tuple[str, list[bytes]]]:
    """Merge the channels of all files per topic (checking one type per topic)."""
    out: dict[str, tuple[str, list[bytes]]] = {}
    for s in scans:
        for cid, ch in s.channels.items():
            if ch.encoding != "cdr":
                raise WrongMessageTypeError(
                    f"{label}: topic {ch.topic}: message encoding {ch.encoding!r}, expected cdr"
                )
            if ch.topic in out:
                msgtype, lst = out[ch.topic]
                if msgtype != ch.msgtype:
                    raise WrongMessageTypeError(
                        f"{label}: topic {ch.topic} carries two types, {msgtype} and {ch.msgtype}"
                    )
                lst.extend(s.data[cid])
            else:
                out[ch.topic] = (ch.msgtype, list(s.data[cid]))
    return out


def _check_cut(
    label: Path,
    cuts: list[str],
    n_chunks: int,
    counts: dict[str, tuple[str, int]],
    meta: dict[str, Any] | None,
    allow_truncated: bool,
) -> str:
    """Truncation / ``metadata.yaml`` checks of a scanned bag; returns the cut description.

    ``cuts`` are the per-file truncation descriptions ("" for a complete file), ``counts``
    ``{topic: (type, messages)}`` of the whole bag.
    """
    cut = next((c for c in cuts if c), "")
    if cut:
        recovered = sum(c for _, c in counts.values())
        listed = ", ".join(f"{t} {c}" for t, (_, c) in sorted(counts.items()))
        text = (
            f"{label}: truncated bag ({cut}); {recovered} complete messages in "
            f"{n_chunks} chunks were recovered ({listed or 'none'})"
        )
        if not allow_truncated:
            raise TruncatedBagError(
                f"{text}. To use them: read_bag({str(label)!r}, allow_truncated=True)", recovered
            )
        warnings.warn(text, TruncatedBagWarning, stacklevel=4)
    elif meta is not None:
        want = _metadata_counts(meta)
        if want != counts:
            diff = sorted(
                f"{t}: metadata {want.get(t)} vs mcap {counts.get(t)}"
                for t in set(want) | set(counts)
                if want.get(t) != counts.get(t)
            )
            raise MetadataMismatchError(
                f"{label}: {METADATA_FILE} disagrees with the MCAP data: {'; '.join(diff)}"
            )
    return cut


def _read_topics(
    label: Path, files: list[Path], meta: dict[str, Any] | None, allow_truncated: bool
) -> tuple[dict[str, tuple[str, list[bytes]]], str]:
    """Message bytes per topic of a bag, with the truncation / metadata checks done.

    Returns ``{topic: (type, [bytes, ...])}`` and the truncation description ("" for a
    complete bag).
    """
    scans = [_scan(f) for f in files]
    topics = _by_topic(label, scans)
    cuts = [f"{s.path.name}: {s.cut}" if not s.complete else "" for s in scans]
    counts = {t: (v[0], len(v[1])) for t, v in topics.items()}
    cut = _check_cut(label, cuts, sum(s.n_chunks for s in scans), counts, meta, allow_truncated)
    return topics, cut



def _walk_file(fh: Any, n: int, path: Path, state: dict[str, Any]) -> Iterator[tuple[int, bytes, str]]:
    """:func:`_walk` on an open file: top-level records ``(opcode, record bytes, where)``.

    The record bytes include the 9-byte header. Reads one record at a time (a chunk is
    about :data:`DEFAULT_CHUNK_SIZE` compressed), so the file is never held whole.
    """
    head = fh.read(8)
    if head != _MAGIC:
        raise CorruptBagError(f"{path}: not an MCAP file (magic bytes {bytes(head)!r})")
    has_end = False
    if n >= 16:
        fh.seek(n - 8)
        has_end = fh.read(8) == _MAGIC
        fh.seek(8)
    pos = 8
    state.update(complete=False, cut="")
    while True:
        header = fh.read(9)
        bounds = _record_bounds(header, 0, pos, n, has_end, path, state)
        if bounds is None:
            return
        op, end = bounds
        yield op, header + fh.read(end - pos - 9), f"{path}: record at byte {pos}"
        pos = end



def bag_info(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Topics, types, message counts and time span of a bag.

    Parameters
    ----------
    path : str or Path
        Bag directory or ``.mcap`` file.

    Returns
    -------
    dict
        ``{"path", "files", "complete", "source", "topics": {topic: {"type", "count"}},
        "message_count", "start_ns", "end_ns", "duration_ns", "metadata_counts"}``. Counts
        come from the MCAP summary (``source == "summary"``) when the file has one, else
        from a scan of the chunks (``"scan"``); ``metadata_counts`` are the per-topic counts
        of ``metadata.yaml`` (None when there is none), for comparison.

    Raises
    ------
    BagError
        If the path is not a bag, or a named subclass for corrupt files.

    """
    from mcap.reader import make_reader

    label, files, meta = _resolve(path)
    topics: dict[str, dict[str, Any]] = {}
    start, end, complete, source = None, None, True, "summary"
    for f in files:
        summary = None
        with f.open("rb") as fh:  # the end magic only, not the whole file
            fh.seek(max(0, f.stat().st_size - 8))
            ends_with_magic = fh.read(8) == _MAGIC
        if ends_with_magic:
            try:
                with f.open("rb") as fh:
                    summary = make_reader(fh).get_summary()
            except Exception as exc:  # mcap raises assorted errors on bad files
                raise CorruptBagError(f"{f}: unreadable MCAP summary ({exc})") from None
        if summary is not None and summary.statistics is not None:
            st = summary.statistics
            for cid, ch in summary.channels.items():
                sch = summary.schemas.get(ch.schema_id)
                entry = topics.setdefault(ch.topic, {"type": sch.name if sch else "", "count": 0})
                entry["count"] += int(st.channel_message_counts.get(cid, 0))
            if st.message_count:
                start = min(start, st.message_start_time) if start is not None else (st.message_start_time)
                end = max(end or 0, st.message_end_time)
            continue
        source = "scan"
        scan = _scan(f)
        complete &= scan.complete
        for cid, ch in scan.channels.items():
            entry = topics.setdefault(ch.topic, {"type": ch.msgtype, "count": 0})
            entry["count"] += len(scan.data[cid])
        if scan.t_min is not None:
            start = min(start, scan.t_min) if start is not None else scan.t_min
            end = max(end or 0, scan.t_max)
    total = sum(t["count"] for t in topics.values())
    return {
        "path": str(label),
        "files": [str(f) for f in files],
        "complete": complete,
        "source": source,
        "topics": topics,
        "message_count": total,
        "start_ns": start,
        "end_ns": end,
        "duration_ns": (end - start) if start is not None else 0,
        "metadata_counts": (
            {t: c for t, (_, c) in _metadata_counts(meta).items()} if meta is not None else None
        ),
    }


def iter_raw_messages(
    path: str | os.PathLike[str],
    topics: list[str] | None = None,
    allow_truncated: bool = False,
) -> Iterator[tuple[str, int, bytes]]:
    """Serialized messages of a bag in log-time order, for replay.

    Parameters
    ----------
    path : str or Path
        Bag directory or ``.mcap`` file.
    topics : list of str, optional
        Only these topics (default: all).
    allow_truncated : bool
        For a truncated bag, end after the last complete chunk with a
        :class:`~rcrid_nodes.errors.TruncatedBagWarning` instead of raising
        :class:`~rcrid_nodes.errors.TruncatedBagError` there.

    Yields
    ------
    topic : str
        Topic name.
    log_time_ns : int
        Log time in nanoseconds.
    data : bytes
        The CDR message as recorded.

    Raises
    ------
    BagError
        As :func:`read_bag` for unreadable, corrupt or truncated files.

    Notes
    -----
    Messages are sorted by log time within each chunk (stable, so equal times keep their
    recorded order); chunks whose time ranges overlap (not written by :class:`BagWriter`)
    are merged by reading the whole file first.

    """
    label, files, _ = _resolve(path)
    wanted = None if topics is None else set(topics)
    for f in files:
        yield from _iter_file(label, f, wanted, allow_truncated)


def _iter_file(
    label: Path, path: Path, wanted: set[str] | None, allow_truncated: bool
) -> Iterator[tuple[str, int, bytes]]:
    buf = path.read_bytes()
    state: dict[str, Any] = {}
    schemas: dict[int, str] = {}
    channels: dict[int, _Channel] = {}
    try:
        records = list(_walk(buf, path, state))
        spans = [struct.unpack_from("<QQ", buf, start) for op, start, _, _ in records if op == _OP_CHUNK]
        overlapping = any(b[0] < a[1] for a, b in zip(spans, spans[1:], strict=False))
        pending: list[tuple[int, int, str, bytes]] = []
        seq = 0
        n_out = 0
        for op, start, end, where in records:
            if op == _OP_CHUNK:
                rec = _chunk_records(buf, start, end, where)
            elif op in (_OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE):
                rec = buf[start - 9 : end]
            else:
                continue
            data = {cid: [] for cid in channels}
            order: list[tuple[int, int]] = []
            _scan_records(rec, schemas, channels, data, where, order)
            payloads = {cid: iter(lst) for cid, lst in data.items()}
            msgs: list[tuple[int, int, str, bytes]] = []
            for log_time, cid in order:
                payload, topic = next(payloads[cid]), channels[cid].topic
                if wanted is None or topic in wanted:
                    msgs.append((log_time, seq, topic, payload))
                    seq += 1
            if overlapping:
                pending.extend(msgs)
                continue
            msgs.sort()
            for log_time, _, topic, payload in msgs:
                yield topic, log_time, payload
            n_out += len(msgs)
        pending.sort()
        for log_time, _, topic, payload in pending:
            yield topic, log_time, payload
        n_out += len(pending)
    except (struct.error, UnicodeDecodeError, IndexError) as exc:
        raise CorruptBagError(f"{path}: malformed record ({exc})") from None
    if not state["complete"]:
        text = f"{label}: truncated bag ({path.name}: {state['cut']}); {n_out} messages replayed"
        if not allow_truncated:
            raise TruncatedBagError(f"{text}. To replay them anyway pass allow_truncated=True", n_out)
        warnings.warn(text, TruncatedBagWarning, stacklevel=3)

