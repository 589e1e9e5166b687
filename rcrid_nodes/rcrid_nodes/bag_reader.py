"""The bag reader: :func:`read_bag` streams a bag into an :class:`ExperimentRecord`.

Three kinds of bag give the same record: the rig's block bags (``/stage/block`` with y and
u, ``/excitation/block`` with r2 and r1, one ``JointTrajectory`` per 0.1 s of samples),
the per-sample JointState bags of issue 11 (four sample topics) and the two-axis
PointStamped / Vector3Stamped bags written before JointState.

It streams the file a record at a time (:mod:`rcrid_nodes.mcap_reader`): each chunk is
decompressed and its sample messages decoded with one vectorised numpy pass into
preallocated arrays, so memory is the signals kept plus one chunk (issue 10). It checks the
recording contract (:mod:`rcrid_nodes.recording`) and returns an
:class:`~rcrid_nodes.record.ExperimentRecord`; a bag that breaks the contract is read
again by the whole-file reader (every message in memory), which names the violation.
"""

from __future__ import annotations

import os
import struct
from collections.abc import Collection
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from rcrid_nodes.cdr import decode_string
from rcrid_nodes.errors import BagError, CdrError, CorruptBagError, PlanMismatchError
from rcrid_nodes.mcap_reader import (
    _OP_CHANNEL,
    _OP_CHUNK,
    _OP_MESSAGE,
    _OP_SCHEMA,
    _Channel,
    _check_cut,
    _chunk_records,
    _metadata_counts,
    _read_topics,
    _resolve,
    _scan_records,
    _walk_file,
)
from rcrid_nodes.record import (
    _REFERENCE_COLUMNS,
    ExperimentRecord,
    PlannedExcitation,
    PlannedSignal,
)
from rcrid_nodes.recording import (
    BLOCK_TOPICS,
    CONTROLLER_TOPIC,
    PLAN_TOPIC,
    SAMPLE_TOPICS,
    STRING,
    _check_blocks,
    _check_steady_state,
    _common_range,
    _decode_blocks,
    _decode_samples,
    _parse_latched,
    _require,
    _require_sample,
    block_decoder,
    is_block_bag,
    sample_decoder,
)
from rcrid_nodes.topics import JOINT_STATE, JOINT_TRAJECTORY

# --------------------------------------------------------------------------------------
# Streaming read: chunk by chunk into preallocated arrays (issue 10)
# --------------------------------------------------------------------------------------


class _IrregularBagError(Exception):
    """The streaming pass met something it leaves to the whole-file reader to name."""



class _Stored:
    """Samples of one topic in a preallocated ``(capacity, n)`` float64 array (grows if needed)."""

    def __init__(self, capacity: int, width: int = 2) -> None:
        self.xy = np.empty((max(capacity, 1), width))
        self.n = 0

    def put(self, xy: np.ndarray) -> None:
        m = len(xy)
        if self.n + m > len(self.xy):
            grown = np.empty((max(2 * len(self.xy), self.n + m), self.xy.shape[1]))
            grown[: self.n] = self.xy[: self.n]
            self.xy = grown
        self.xy[self.n : self.n + m] = xy
        self.n += m

    def array(self) -> np.ndarray:
        return self.xy[: self.n] if self.n == len(self.xy) else self.xy[: self.n].copy()


@dataclass
class _Stream:
    """What the streaming pass of :func:`_read_stream` collected."""

    latched: dict[str, list[bytes]]
    counts: dict[str, tuple[str, int]]
    stored: dict[str, _Stored]
    mismatch: str  # first difference of r1 / r2 from the first plan ("" for none)
    cut: str
    samples: dict[str, int]  # samples read per sample topic (index checked: 0 .. n-1)


class _StreamReader:
    """One pass over a bag, a record at a time: sample topics decoded into arrays.

    The sample topics in ``store`` are kept (``(N, n)`` float64, preallocated from the
    metadata counts or the plan length), the others only checked and counted; r1 / r2 are
    compared with the first plan on the way (``check_excitation``). Sample messages are
    decoded with the first plan's axes and sample time (:func:`sample_decoder`), those
    before it kept as bytes until it comes. Raises
    :class:`_IrregularBagError` on anything the contract checks of the whole-file reader
    name (bad index, non-finite value, odd message, wrong type, malformed record): that
    reader then raises the named error.
    """

    def __init__(self, label: Path, meta: dict[str, Any] | None, store: Collection[str],
                 check_excitation: bool) -> None:
        self.label = label
        self.store = set(store)
        self.check_excitation = check_excitation
        self.want_counts = {t: c for t, (_, c) in _metadata_counts(meta).items()} if meta else {}
        self.latched: dict[str, list[bytes]] = {PLAN_TOPIC: [], CONTROLLER_TOPIC: []}
        self.counts: dict[str, list[Any]] = {}  # topic -> [type, messages]
        self.stored: dict[str, _Stored] = {}
        self.next_k = dict.fromkeys(SAMPLE_TOPICS, 0)
        self.before_plan: list[tuple[_Channel, list[bytes]]] = []  # samples seen before the plan
        self.decoders: dict[str, Any] = {}
        self.plan: Any = None
        self.excitation: PlannedExcitation | None = None
        self.plan_seen = False
        self.mismatch = ""  # first difference of r1 / r2 from the first plan
        self.n_chunks = 0

    def read_file(self, path: Path) -> str:
        """Stream one MCAP file; returns its truncation description ("" when complete)."""
        schemas: dict[int, str] = {}
        channels: dict[int, _Channel] = {}
        state: dict[str, Any] = {}
        try:
            with path.open("rb") as fh:
                size = os.fstat(fh.fileno()).st_size
                for op, raw, where in _walk_file(fh, size, path, state):
                    if op == _OP_CHUNK:
                        where = f"{where} (chunk {self.n_chunks})"
                        rec = _chunk_records(raw, 9, len(raw), where)
                        self.n_chunks += 1
                    elif op in (_OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE):
                        rec = raw
                    else:
                        continue
                    data: dict[int, list[bytes]] = {cid: [] for cid in channels}
                    _scan_records(rec, schemas, channels, data, where)
                    for cid, msgs in data.items():
                        self._messages(channels[cid], msgs)
        except (struct.error, UnicodeDecodeError, IndexError) as exc:
            raise _IrregularBagError(f"{path}: malformed record ({exc})") from None
        return "" if state["complete"] else f"{path.name}: {state['cut']}"

    def _messages(self, ch: _Channel, msgs: list[bytes]) -> None:
        entry = self.counts.setdefault(ch.topic, [ch.msgtype, 0])
        if ch.encoding != "cdr" or entry[0] != ch.msgtype:
            raise _IrregularBagError(f"topic {ch.topic}: encoding or type")
        if not msgs:
            return
        entry[1] += len(msgs)
        if ch.topic in self.latched:
            if ch.msgtype != STRING:
                raise _IrregularBagError(f"topic {ch.topic}: type")
            self.latched[ch.topic].extend(msgs)
            if ch.topic == PLAN_TOPIC and not self.plan_seen:
                self._first_plan(msgs[0])
        elif ch.topic in SAMPLE_TOPICS or ch.topic in BLOCK_TOPICS:
            if not self.plan_seen:
                self.before_plan.append((ch, msgs))
            elif ch.topic in BLOCK_TOPICS:
                self._blocks(ch, msgs)
            else:
                self._samples(ch, msgs)

    def _first_plan(self, msg: bytes) -> None:
        from rcrid_nodes.plan import Plan

        self.plan_seen = True
        try:
            self.plan = Plan.from_json(decode_string(msg))
        except ValueError:  # PlanError, CdrError: named by the whole-file reader
            raise _IrregularBagError(f"{PLAN_TOPIC}: unreadable plan") from None
        if self.check_excitation:
            self.excitation = PlannedExcitation(self.plan)
        for ch, msgs in self.before_plan:
            (self._blocks if ch.topic in BLOCK_TOPICS else self._samples)(ch, msgs)
        self.before_plan.clear()

    def _check(self, topic: str, k0: int, xy: np.ndarray) -> None:
        if not self.mismatch and self.excitation is not None:
            self.mismatch = self.excitation.mismatch(self.label, topic, k0, xy)

    def _blocks(self, ch: _Channel, msgs: list[bytes]) -> None:
        """Blocks of a block topic: their samples go to its two sample topics."""
        topic = ch.topic
        try:
            decoder = self.decoders.get(topic) or self.decoders.setdefault(
                topic, block_decoder(self.label, topic, ch.msgtype, self.plan))
            k0, points, first, second = decoder.decode_many(msgs)
        except (CdrError, BagError) as exc:
            raise _IrregularBagError(str(exc)) from None
        roles = BLOCK_TOPICS[topic]
        start = self.next_k[roles[0]]
        try:
            _check_blocks(self.label, topic, np.concatenate(([0], k0 - start)),
                          np.concatenate(([0], points)))
        except BagError:
            raise _IrregularBagError(f"topic {topic}: sample index") from None
        for sample_topic, xy in zip(roles, (first, second), strict=True):
            self._put(sample_topic, start, xy)

    def _samples(self, ch: _Channel, msgs: list[bytes]) -> None:
        topic = ch.topic
        try:
            decoder = self.decoders.get(topic) or self.decoders.setdefault(
                topic, sample_decoder(self.label, topic, ch.msgtype, self.plan))
            k, xy = decoder.decode_many(msgs)
        except (CdrError, BagError) as exc:
            raise _IrregularBagError(str(exc)) from None
        k0 = self.next_k[topic]
        if k[0] != k0 or (k.size > 1 and not (np.diff(k) == 1).all()):
            raise _IrregularBagError(f"topic {topic}: sample index")
        self._put(topic, k0, xy)

    def _put(self, topic: str, k0: int, xy: np.ndarray) -> None:
        """Samples ``k0 ..`` of a sample topic (index checked): checked, compared, stored."""
        if not np.isfinite(xy).all():
            raise _IrregularBagError(f"topic {topic}: non-finite value")
        self.next_k[topic] = k0 + len(xy)
        if topic in _REFERENCE_COLUMNS:
            self._check(topic, k0, xy)
        if topic in self.store:
            if topic not in self.stored:
                capacity = self.want_counts.get(topic) or int(self.plan.total_samples)
                self.stored[topic] = _Stored(capacity, xy.shape[1])
            self.stored[topic].put(xy)


def _stream(
    label: Path,
    files: list[Path],
    meta: dict[str, Any] | None,
    allow_truncated: bool,
    store: Collection[str],
    check_excitation: bool,
) -> _Stream:
    """Stream the files of a bag (:class:`_StreamReader`), then the truncation / metadata checks."""
    reader = _StreamReader(label, meta, store, check_excitation)
    cuts = [reader.read_file(path) for path in files]
    counts = {t: (v[0], v[1]) for t, v in reader.counts.items()}
    cut = _check_cut(label, cuts, reader.n_chunks, counts, meta, allow_truncated)
    width = len(reader.plan.axes) if reader.plan is not None else 2
    stored = {t: reader.stored.get(t, _Stored(0, width)) for t in store}
    return _Stream(reader.latched, counts, stored, reader.mismatch, cut, dict(reader.next_k))


def _read_whole(
    label: Path,
    files: list[Path],
    meta: dict[str, Any] | None,
    allow_truncated: bool,
    check_excitation: bool,
) -> tuple[Any, Any, dict[str, np.ndarray], int]:
    """The whole-file reader: every message in memory, every contract violation named."""
    topics, cut = _read_topics(label, files, meta, allow_truncated)
    blocks = is_block_bag(topics)
    for topic in (BLOCK_TOPICS if blocks else SAMPLE_TOPICS):
        if blocks:
            _require(label, topics, topic, JOINT_TRAJECTORY)
        else:
            _require_sample(label, topics, topic)
    plan, controller = _parse_latched(label, topics)
    signals: dict[str, np.ndarray] = {}
    sizes: dict[str, int] = {}
    if blocks:
        for topic, roles in BLOCK_TOPICS.items():
            msgtype, msgs = topics[topic]
            values = _decode_blocks(label, topic, msgs, block_decoder(label, topic, msgtype, plan))
            signals.update(zip(roles, values, strict=True))
            sizes[topic] = len(values[0])
    for topic in () if blocks else SAMPLE_TOPICS:
        msgtype, msgs = topics[topic]
        k, xy = _decode_samples(label, topic, msgs, sample_decoder(label, topic, msgtype, plan))
        signals[topic] = xy
        sizes[topic] = k.size
    n = _common_range(label, sizes, int(plan.total_samples), cut, allow_truncated)
    if check_excitation:
        excitation = PlannedExcitation(plan)
        for topic in _REFERENCE_COLUMNS:
            why = excitation.mismatch(label, topic, 0, signals[topic][:n])
            if why:
                raise PlanMismatchError(why)
        _check_steady_state(label, plan, signals, n)
    return plan, controller, signals, n


def _read_stream(
    label: Path,
    files: list[Path],
    meta: dict[str, Any] | None,
    allow_truncated: bool,
    check_excitation: bool,
    planned_reference: bool,
) -> tuple[Any, Any, dict[str, Any], int]:
    """The streaming reader (:func:`_stream`), then the checks of :func:`_read_whole`."""
    store = ["/stage/y", "/stage/u"] + ([] if planned_reference else list(_REFERENCE_COLUMNS))
    s = _stream(label, files, meta, allow_truncated, store, check_excitation or planned_reference)
    blocks = is_block_bag(s.counts)
    types = {t: s.counts.get(t, ("",))[0]
             for t in (*SAMPLE_TOPICS, *BLOCK_TOPICS, PLAN_TOPIC, CONTROLLER_TOPIC)}
    if blocks:
        bad_samples = any(types[t] != JOINT_TRAJECTORY for t in BLOCK_TOPICS)
    else:
        bad_samples = any(types[t] not in (JOINT_STATE, legacy)
                          for t, (legacy, _) in SAMPLE_TOPICS.items())
    if (bad_samples or types[PLAN_TOPIC] != STRING or types[CONTROLLER_TOPIC] != STRING
            or not all(s.latched.values())):
        raise _IrregularBagError("a topic is missing, of another type or without a message")
    topics = {t: (STRING, msgs) for t, msgs in s.latched.items()}
    plan, controller = _parse_latched(label, topics)
    if blocks:  # each block topic covers the samples of its two sample topics
        sizes = {t: s.samples[roles[0]] for t, roles in BLOCK_TOPICS.items()}
    else:
        sizes = {t: s.samples[t] for t in SAMPLE_TOPICS}
    n = _common_range(label, sizes, int(plan.total_samples), s.cut, allow_truncated)
    if s.mismatch:
        raise PlanMismatchError(s.mismatch)
    signals: dict[str, Any] = {t: st.array() for t, st in s.stored.items()}
    if check_excitation or planned_reference:
        _check_steady_state(label, plan, signals, n)
    if planned_reference:
        excitation = PlannedExcitation(plan)
        for topic in _REFERENCE_COLUMNS:
            signals[topic] = PlannedSignal(excitation, topic, n)
    return plan, controller, signals, n


def read_bag(
    path: str | os.PathLike[str],
    allow_truncated: bool = False,
    *,
    check_excitation: bool = True,
    planned_reference: bool = False,
) -> ExperimentRecord:
    """Read an experiment bag into an :class:`ExperimentRecord`, checking the contract.

    Parameters
    ----------
    path : str or Path
        Bag directory, or its ``.mcap`` file.
    allow_truncated : bool
        Read a truncated or interrupted bag (cut mid-chunk, SIGKILLed recorder, run
        stopped early, topics in flight) up to the common complete range: the samples
        present on every topic, from index 0 without a gap. What was cut is said in a
        :class:`~rcrid_nodes.errors.TruncatedBagWarning`, instead of raising.
    check_excitation : bool
        Compare the recorded r1 / r2 with the plan's multisine (to
        :data:`EXCITATION_RTOL` of the experiment's rms); off only for data that does not
        come from a plan's excitation.
    planned_reference : bool
        Return ``r1`` / ``r2`` as :class:`PlannedSignal` (the plan's excitation, computed
        on demand, after the comparison) instead of arrays of the recorded values: the
        record then holds only ``y`` and ``u`` (what ``rcrid analyze`` uses for long
        recordings).

    Returns
    -------
    ExperimentRecord
        Plan, controller and the ``(N, n)`` signals (``n`` axes of the plan), ``k = 0 .. N-1``.

    Raises
    ------
    TruncatedBagError
        The file ends before its summary (says how many messages were recovered).
    CorruptBagError
        A chunk fails its CRC, does not decompress, or a record is malformed.
    MetadataMismatchError
        ``metadata.yaml`` counts or types disagree with the MCAP file.
    MissingTopicError, WrongMessageTypeError
        A required topic is absent or has another type.
    NonFiniteSampleError, SampleIndexError, IndexRangeMismatchError
        NaN / Inf values; gap, duplicate or reordering of the sample index; topics
        covering different sample ranges, or fewer samples than the plan (both without
        ``allow_truncated``), or more samples than the plan.
    ConflictingMetadataError
        ``/experiment/plan`` or ``/controller/cexp`` carries a second, different message.
    PlanMismatchError
        The recorded r1 / r2 are not the plan's excitation (names the experiment, the
        sample index and both values).
    BagError
        Any other violation (bad plan / controller JSON, malformed message).

    Warns
    -----
    MissingMetadataWarning
        The bag directory has no ``metadata.yaml``; its ``.mcap`` files are read anyway.
    TruncatedBagWarning
        With ``allow_truncated``: what was cut.

    Notes
    -----
    The bag is streamed: one record of the file at a time, each chunk decompressed and its
    sample messages decoded by one structured-dtype ``numpy.frombuffer`` pass straight into
    preallocated ``(N, n)`` arrays (the sample index gives the row), so memory is the
    signals kept plus one chunk. A bag that breaks the contract is read again whole by the
    reference reader, which names the violation.

    """
    label, files, meta = _resolve(path)
    try:
        plan, controller, signals, n = _read_stream(
            label, files, meta, allow_truncated, check_excitation, planned_reference)
    except (_IrregularBagError, CorruptBagError):
        plan, controller, signals, n = _read_whole(label, files, meta, allow_truncated, check_excitation)
    k = np.arange(n, dtype=np.int64)
    fields = {}
    for topic, (_type, field) in SAMPLE_TOPICS.items():
        x = signals[topic]
        if isinstance(x, np.ndarray):
            x = x[:n]
            x.flags.writeable = False
        fields[field] = x
    k.flags.writeable = False
    return ExperimentRecord(plan=plan, controller=controller, k=k, source=str(label), **fields)

