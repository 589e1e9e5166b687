"""The bag writers: rosbag2-compatible MCAP bags from pre-serialized messages or a record.

A bag is a directory ``<name>/`` holding ``<name>_0.mcap`` and ``metadata.yaml``, as
rosbag2 (Jazzy, metadata version 9, storage ``mcap``) writes it, so ``ros2 bag info/play``,
Foxglove, the ``mcap`` tools and the ``rosbags`` library read it.

:class:`BagWriter` takes CDR bytes (from :mod:`rcrid_nodes.cdr` or a ``raw=True``
subscription) straight into ``mcap.writer.Writer``. The file object under the MCAP writer
hands every write to the kernel at once; the MCAP writer only writes whole records (a chunk
and its message indexes), so after a SIGKILL every completed chunk is in the file.
:func:`write_record` writes a whole :class:`~rcrid_nodes.record.ExperimentRecord` at once
through :mod:`rcrid_nodes.mcap_blocks` (records of whole chunks assembled with numpy): the
same bytes as :class:`BagWriter` would write message by message, more than 10 times faster.
"""

from __future__ import annotations

import copy
import operator
import os
from collections.abc import Collection, Iterator
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from rcrid_nodes.cdr import JointStateLayout, sample_time_ns
from rcrid_nodes.errors import BagError, BagExistsError, BagInputError, CdrError
from rcrid_nodes.mcap_reader import METADATA_FILE, METADATA_VERSION
from rcrid_nodes.record import ExperimentRecord
from rcrid_nodes.recording import (
    BLOCK_TOPICS,
    CONTROLLER_TOPIC,
    EXPERIMENT_TOPICS,
    PLAN_TOPIC,
    SAMPLE_TOPICS,
    STRING,
)
from rcrid_nodes.topics import QOS, RECORDED, SAMPLE_BAG, SAMPLES, QosSpec, block_samples

# --------------------------------------------------------------------------------------
# QoS profiles as rosbag2 Jazzy records them (metadata version 9 spelling)
# --------------------------------------------------------------------------------------

# rmw's "infinite" duration as rosbag2 Jazzy writes it
_INFINITE = {"sec": 9223372036, "nsec": 854775807}


def _qos(spec: QosSpec) -> dict[str, Any]:
    return {
        "history": spec.history,
        "depth": spec.depth,
        "reliability": spec.reliability,
        "durability": spec.durability,
        "deadline": dict(_INFINITE),
        "lifespan": dict(_INFINITE),
        "liveliness": "automatic",
        "liveliness_lease_duration": dict(_INFINITE),
        "avoid_ros_namespace_conventions": False,
    }


#: Named QoS profiles a topic can be recorded with (:data:`rcrid_nodes.topics.QOS`).
QOS_PROFILES: dict[str, dict[str, Any]] = {name: _qos(QOS[name]) for name in ("experiment", "latched")}


def _default_qos(msgtype: str) -> str:
    return "latched" if msgtype == STRING else "experiment"


@cache
def _typestore() -> Any:
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_JAZZY)


@cache
def message_definition(msgtype: str) -> tuple[str, str]:
    """Full concatenated ``ros2msg`` definition and RIHS01 type hash of a ROS 2 type.

    Parameters
    ----------
    msgtype : str
        ROS 2 type name, e.g. ``"geometry_msgs/msg/PointStamped"``.

    Returns
    -------
    definition : str
        The message definition with every dependency appended, as rosbag2 stores it.
    type_hash : str
        ``"RIHS01_<hex>"`` type description hash.

    Raises
    ------
    BagError
        If the type is unknown to the ROS 2 Jazzy type store.

    """
    store = _typestore()
    try:
        definition, _ = store.generate_msgdef(msgtype, ros_version=2)
        return definition, store.hash_rihs01(msgtype)
    except Exception as exc:  # rosbags raises its own TypesysError / KeyError
        raise BagError(f"unknown ROS 2 message type {msgtype!r}: {exc}") from None


class _ChunkFile:
    """Unbuffered binary file for ``mcap.writer.Writer``.

    The MCAP writer issues one ``write`` per complete record group (header, a chunk, its
    message indexes, the summary), so writing each straight to the kernel makes every
    completed chunk survive a SIGKILL of the process without extra flush calls. It is not
    a ``RawIOBase``, so the MCAP writer does not wrap it in a ``BufferedWriter``.
    """

    def __init__(self, path: Path) -> None:
        self._fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        self._pos = 0

    def write(self, data: bytes) -> int:
        view = memoryview(data)
        while view:
            n = os.write(self._fd, view)
            view = view[n:]
        self._pos += len(data)
        return len(data)

    def tell(self) -> int:
        return self._pos

    def flush(self) -> None:
        pass

    def close(self, sync: bool = True) -> None:
        if self._fd >= 0:
            if sync:
                os.fsync(self._fd)
            os.close(self._fd)
            self._fd = -1


#: Default uncompressed chunk size of both writers (bytes).
DEFAULT_CHUNK_SIZE = 256 * 1024
_COMPRESSIONS = ("zstd", "lz4", None, "")


def _library() -> str:
    """The Header record's library string: ours and the mcap library's identifier."""
    from mcap.writer import LIBRARY_IDENTIFIER

    return f"rcrid-bag; {LIBRARY_IDENTIFIER}"


@dataclass(frozen=True, eq=False)
class _BagLayout:
    """What both bag writers derive from their arguments: paths, QoS, types, metadata.

    Built by :func:`_bag_layout`. Every writer of this module takes the schemas, the
    channel metadata and ``metadata.yaml`` from here, so their bags cannot differ in them.
    """

    bag_dir: Path
    mcap_path: Path
    topics: dict[str, str]  # topic -> type, in channel order
    qos: dict[str, list[dict[str, Any]]]  # topic -> offered QoS profiles
    hashes: dict[str, str]  # type -> RIHS01 hash
    definitions: dict[str, str]  # type -> full definition, in schema order

    def channel_metadata(self, topic: str) -> dict[str, str]:
        """MCAP channel metadata of ``topic`` as rosbag2 writes it."""
        return {
            "offered_qos_profiles": _qos_yaml(self.qos[topic]),
            "topic_type_hash": self.hashes[self.topics[topic]],
        }

    def write_metadata(self, counts: dict[str, int], t_min: int | None, t_max: int) -> None:
        """Write ``metadata.yaml`` (rosbag2 version 9) for the messages written.

        ``counts`` per topic, ``t_min`` / ``t_max`` the log-time range (``t_min`` None when
        there was no message). Written to a temporary file and renamed into place.
        """
        start = t_min or 0
        duration = max(0, t_max - start) if t_min is not None else 0
        total = sum(counts.values())
        fname = self.mcap_path.name
        info = {
            "version": METADATA_VERSION,
            "storage_identifier": "mcap",
            "duration": {"nanoseconds": duration},
            "starting_time": {"nanoseconds_since_epoch": start},
            "message_count": total,
            "topics_with_message_count": [
                {
                    "topic_metadata": {
                        "name": topic,
                        "type": msgtype,
                        "serialization_format": "cdr",
                        "offered_qos_profiles": self.qos[topic],
                        "type_description_hash": self.hashes[msgtype],
                    },
                    "message_count": counts[topic],
                }
                for topic, msgtype in self.topics.items()
            ],
            "compression_format": "",
            "compression_mode": "",
            "relative_file_paths": [fname],
            "files": [
                {
                    "path": fname,
                    "starting_time": {"nanoseconds_since_epoch": start},
                    "duration": {"nanoseconds": duration},
                    "message_count": total,
                }
            ],
            "custom_data": {},
            "ros_distro": "jazzy",
        }
        tmp = self.bag_dir / (METADATA_FILE + ".tmp")
        tmp.write_text(
            yaml.safe_dump({"rosbag2_bagfile_information": info}, sort_keys=False),
            encoding="utf-8",
        )
        os.replace(tmp, self.bag_dir / METADATA_FILE)


def _bag_layout(
    bag_dir: str | os.PathLike[str],
    topics: dict[str, str],
    qos: dict[str, str] | None,
    compression: str | None,
) -> _BagLayout:
    """Check the arguments of a bag writer and derive its :class:`_BagLayout`.

    Raises :class:`BagExistsError` if the directory holds a bag, :class:`BagError` on an
    unknown compression, QoS topic or profile, or message type. Creates nothing.
    """
    bag_dir = Path(bag_dir)
    name = bag_dir.name
    if not name:
        raise BagError(f"bag directory {str(bag_dir)!r} has no name")
    mcap_path = bag_dir / f"{name}_0.mcap"
    if (bag_dir / METADATA_FILE).exists() or mcap_path.exists():
        raise BagExistsError(f"{bag_dir}: already holds a bag; choose a new directory")
    if compression not in _COMPRESSIONS:
        raise BagError(f"{bag_dir}: compression {compression!r} not in zstd, lz4, None")
    qos = dict(qos or {})
    unknown = sorted(set(qos) - set(topics))
    if unknown:
        raise BagError(f"{bag_dir}: QoS given for topics not recorded: {unknown}")
    profiles: dict[str, list[dict[str, Any]]] = {}
    hashes: dict[str, str] = {}
    defs: dict[str, str] = {}
    for topic, msgtype in topics.items():
        profile = qos.get(topic, _default_qos(msgtype))
        if profile not in QOS_PROFILES:
            raise BagError(f"{bag_dir}: topic {topic}: QoS profile {profile!r} not in {sorted(QOS_PROFILES)}")
        profiles[topic] = [copy.deepcopy(QOS_PROFILES[profile])]
        defs[msgtype], hashes[msgtype] = message_definition(msgtype)
    return _BagLayout(bag_dir, mcap_path, dict(topics), profiles, hashes, defs)


class BagWriter:
    """Write pre-serialized CDR messages to a rosbag2-compatible MCAP bag.

    Parameters
    ----------
    bag_dir : str or Path
        Bag directory to create; the MCAP file is ``bag_dir/<dirname>_0.mcap``.
    topics : dict of str to str
        Topic name -> ROS 2 type (``"geometry_msgs/msg/PointStamped"``), in channel order.
    qos : dict of str to str, optional
        Topic -> QoS profile name from :data:`QOS_PROFILES` (``"experiment"`` or
        ``"latched"``). Default: ``"latched"`` for ``std_msgs/msg/String`` topics,
        ``"experiment"`` for the others.
    chunk_size : int
        Uncompressed chunk size in bytes at which a chunk is finished and written. It bounds
        what a SIGKILL can lose.
    compression : {"zstd", "lz4", None}
        Chunk compression.

    Raises
    ------
    BagExistsError
        If ``bag_dir`` already holds a bag.
    BagError
        On an unknown message type, QoS name or compression.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> from rcrid_nodes.cdr import encode_xy_stamped
    >>> d = pathlib.Path(tempfile.mkdtemp()) / "run"
    >>> with BagWriter(d, {"/stage/y": "geometry_msgs/msg/PointStamped"}) as w:
    ...     w.write("/stage/y", 0, encode_xy_stamped(0, 1.0, 2.0))
    >>> bag_info(d)["topics"]["/stage/y"]["count"]
    1

    """

    def __init__(
        self,
        bag_dir: str | os.PathLike[str],
        topics: dict[str, str],
        qos: dict[str, str] | None = None,
        chunk_size: int = DEFAULT_CHUNK_SIZE,
        compression: str | None = "zstd",
    ) -> None:
        from mcap.writer import CompressionType, Writer

        layout = _bag_layout(bag_dir, topics, qos, compression)
        self._layout = layout
        self.bag_dir = layout.bag_dir
        self.mcap_path = layout.mcap_path
        self.topics = layout.topics
        self._qos = layout.qos
        self._hash = layout.hashes
        comp = {
            "zstd": CompressionType.ZSTD,
            "lz4": CompressionType.LZ4,
            None: CompressionType.NONE,
            "": CompressionType.NONE,
        }

        self.bag_dir.mkdir(parents=True, exist_ok=True)
        self._file = _ChunkFile(self.mcap_path)
        self._writer = Writer(self._file, chunk_size=chunk_size, compression=comp[compression])
        self._writer.start(profile="ros2", library=_library())
        schema_ids: dict[str, int] = {}
        for msgtype, definition in layout.definitions.items():
            schema_ids[msgtype] = self._writer.register_schema(
                name=msgtype, encoding="ros2msg", data=definition.encode()
            )
        self._channel: dict[str, int] = {}
        for topic, msgtype in self.topics.items():
            self._channel[topic] = self._writer.register_channel(
                topic=topic,
                message_encoding="cdr",
                schema_id=schema_ids[msgtype],
                metadata=layout.channel_metadata(topic),
            )
        self._count = dict.fromkeys(self.topics, 0)
        self._t_min: int | None = None
        self._t_max = 0
        self._add = self._writer.add_message
        self._closed = False

    def write(self, topic: str, log_time_ns: int, data: bytes, publish_time_ns: int | None = None) -> None:
        """Append one serialized message.

        Parameters
        ----------
        topic : str
            A topic given to the constructor.
        log_time_ns : int
            Receive time in nanoseconds (sim time ``k * Ts`` for the rig).
        data : bytes
            CDR message, written as is.
        publish_time_ns : int, optional
            Publish time; defaults to ``log_time_ns``.

        Raises
        ------
        BagError
            If the topic was not declared or the writer is closed.

        """
        try:
            cid = self._channel[topic]
        except KeyError:
            raise BagError(
                f"{self.bag_dir}: topic {topic!r} was not declared; declared: {list(self.topics)}"
            ) from None
        if self._closed:
            raise BagError(f"{self.bag_dir}: write to {topic} after close()")
        self._add(
            cid,
            log_time_ns,
            data,
            log_time_ns if publish_time_ns is None else publish_time_ns,
        )
        self._count[topic] += 1
        if self._t_min is None or log_time_ns < self._t_min:
            self._t_min = log_time_ns
        if log_time_ns > self._t_max:
            self._t_max = log_time_ns

    @property
    def counts(self) -> dict[str, int]:
        """Messages written so far per topic."""
        return dict(self._count)

    def flush(self) -> None:
        """Finish the chunk in progress and write it, so it survives a crash of the process."""
        if not self._closed:
            self._writer.flush()

    def close(self) -> None:
        """Write the MCAP summary and ``metadata.yaml``; idempotent."""
        if self._closed:
            return
        self._closed = True
        self._writer.finish()
        self._file.close()
        self._write_metadata()

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _write_metadata(self) -> None:
        self._layout.write_metadata(self._count, self._t_min, self._t_max)


def _qos_yaml(profiles: list[dict[str, Any]]) -> str:
    # the MCAP channel copy must parse to the same profiles as metadata.yaml: rosbags
    # matches connections on them and silently reads nothing when they differ
    return yaml.safe_dump(profiles, sort_keys=False).strip()



def write_record(
    bag_dir: str | os.PathLike[str],
    record: ExperimentRecord,
    skip: Collection[tuple[str, int]] = (),
    *,
    chunk_size: int = DEFAULT_CHUNK_SIZE,
    compression: str | None = "zstd",
    qos: dict[str, str] | None = None,
    legacy: bool = False,
    blocks: bool = False,
) -> Path:
    """Write an experiment record as a bag: per sample (issue 11), legacy, or in blocks.

    Plan and controller on their latched topics at log time 0, then per sample ``k`` the
    clock and the four sample topics stamped and logged at ``k * Ts`` (``Ts`` the plan's):
    ``sensor_msgs/msg/JointState`` with ``name`` = the plan's axes, y / r2 in ``position``,
    u / r1 in ``effort`` (docs/any_stage.md). Used to turn data
    simulated offline (or converted from elsewhere) into a bag ``read_bag`` reads back
    exactly.

    The bag is the one :func:`write_record_per_message` writes through :class:`BagWriter`
    (same MCAP bytes, same ``metadata.yaml``), built more than 10 times faster: the message
    records of whole chunks are assembled with numpy by
    :func:`rcrid_nodes.mcap_blocks.write_mcap`, the CDR messages written into them as
    constant bytes plus fields (:attr:`rcrid_nodes.cdr.JointStateLayout.fields`: stamp and
    values).

    Parameters
    ----------
    bag_dir : path
        Bag directory to create (must not hold a bag).
    record : ExperimentRecord
        Plan, controller and signals; ``k`` gives the stamp of each row.
    skip : collection of (topic, k)
        Sample messages to leave out (to reproduce a lost message in tests and drills):
        ``topic`` one of :data:`SAMPLE_TOPICS`, ``k`` a sample index of the record.
    chunk_size, compression, qos
        As for :class:`BagWriter`.
    legacy : bool
        Write the sample topics as bags were written before JointState: PointStamped
        (y, r2) and Vector3Stamped (u, r1), frame ``"stage"``, two axes (x, y). For tests
        and tools that need such a bag; :func:`~rcrid_nodes.bag.read_bag` reads both.
    blocks : bool
        Write the bag the rig's recorder writes since issue 12: ``/stage/block`` (y, u) and
        ``/excitation/block`` (r2, r1) in blocks of
        :func:`~rcrid_nodes.topics.block_samples` samples (:func:`write_block_record`);
        ``skip`` then names block topics, and a skipped sample drops its whole block.

    Returns
    -------
    Path
        The bag directory.

    Raises
    ------
    BagExistsError
        If ``bag_dir`` already holds a bag.
    BagInputError
        If the signals are not ``(N, n)`` with ``N = len(record.k)`` and ``n`` the plan's
        axes (2 for ``legacy``), the plan's sample time is not whole nanoseconds, a sample
        index is negative or too large for a ROS stamp, or a ``skip`` entry is not a
        ``(sample topic, k)`` pair naming a sample of the record. Nothing is written then.
    BagError
        On an unknown compression or QoS profile.

    """
    from rcrid_nodes.mcap_blocks import Channel, Schema, write_mcap

    if blocks:
        return write_block_record(bag_dir, record, skip, chunk_size=chunk_size,
                                  compression=compression, qos=qos)
    layout = _bag_layout(bag_dir, _record_topics(legacy), qos, compression)
    groups, group, row = _record_messages(layout, record, skip, legacy)
    schema_id = {msgtype: i + 1 for i, msgtype in enumerate(layout.definitions)}
    schemas = [
        Schema(schema_id[msgtype], msgtype, "ros2msg", definition.encode())
        for msgtype, definition in layout.definitions.items()
    ]
    channels = [
        Channel(i + 1, schema_id[msgtype], topic, "cdr", layout.channel_metadata(topic))
        for i, (topic, msgtype) in enumerate(layout.topics.items())
    ]
    layout.bag_dir.mkdir(parents=True, exist_ok=True)
    out = _ChunkFile(layout.mcap_path)
    try:
        stats = write_mcap(
            out,
            schemas=schemas,
            channels=channels,
            groups=groups,
            group=group,
            row=row,
            profile="ros2",
            library=_library(),
            chunk_size=chunk_size,
            compression=compression,
        )
    finally:
        out.close()
    counts = {c.topic: stats.channel_message_counts.get(c.id, 0) for c in channels}
    t_min = stats.message_start_time if stats.message_count else None
    layout.write_metadata(counts, t_min, stats.message_end_time)
    return layout.bag_dir


def _record_topics(legacy: bool) -> dict[str, str]:
    """Topic -> type of a record's bag: the table's, or those of a bag before JointState."""
    return dict(EXPERIMENT_TOPICS) if legacy else {t.name: t.msgtype for t in SAMPLE_BAG}


def write_block_record(
    bag_dir: str | os.PathLike[str],
    record: ExperimentRecord,
    skip: Collection[tuple[str, int]] = (),
    **writer_options: Any,
) -> Path:
    """Write an experiment record as the rig's recorder does: the two block topics.

    Plan and controller on their latched topics at log time 0, then per block of
    :func:`~rcrid_nodes.topics.block_samples` samples (the last may be shorter) a
    ``/excitation/block`` (r2 in ``positions``, r1 in ``effort``) and a ``/stage/block``
    (y, u), each stamped and logged at ``k0 * Ts`` of its first sample
    (:class:`rcrid_nodes.cdr.BlockLayout`). One :meth:`BagWriter.write` per block.

    Parameters
    ----------
    bag_dir : path
        Bag directory to create (must not hold a bag).
    record : ExperimentRecord
        Plan, controller and signals, ``k = 0 .. N-1``.
    skip : collection of (topic, k)
        Blocks to leave out (a lost message in tests): ``topic`` a block topic, ``k`` any
        sample index of the block.
    **writer_options
        Passed to :class:`BagWriter` (``chunk_size``, ``compression``, ``qos``).

    Raises
    ------
    BagInputError
        If the signals are not ``(N, n)``, ``k`` is not ``0 .. N-1``, the sample time is not
        whole nanoseconds, or a ``skip`` entry does not name a block topic.

    """
    from rcrid_nodes.cdr import BlockCodec, encode_string
    from rcrid_nodes.controller import controller_to_json

    where = Path(bag_dir)
    plan = record.plan
    axes = tuple(plan.axes)
    try:
        ts = sample_time_ns(plan.sample_time)
        codec = BlockCodec(axes, ts)
    except CdrError as exc:
        raise BagInputError(f"{where}: record.plan: {exc}") from None
    k = np.asarray(record.k)
    n = k.size
    if k.ndim != 1 or not np.array_equal(k, np.arange(n)):
        raise BagInputError(f"{where}: record.k must be 0 .. N-1 for a block bag")
    signals = {}
    for topic in SAMPLE_TOPICS:
        field = SAMPLE_TOPICS[topic][1]
        signals[topic] = np.asarray(getattr(record, field), dtype=float)
        if signals[topic].shape != (n, len(axes)):
            raise BagInputError(f"{where}: record.{field} ({topic}) has shape "
                                f"{signals[topic].shape}, expected ({n}, {len(axes)})")
    b = block_samples(plan.sample_time)
    dropped: dict[str, set[int]] = {t: set() for t in BLOCK_TOPICS}
    for entry in skip:
        if not (isinstance(entry, tuple) and len(entry) == 2 and entry[0] in BLOCK_TOPICS):
            raise BagInputError(f"{where}: skip entry {entry!r}: not a (block topic, k) pair of "
                                f"{list(BLOCK_TOPICS)}")
        dropped[entry[0]].add(int(entry[1]) // b)
    with BagWriter(where, {t.name: t.msgtype for t in RECORDED}, **writer_options) as w:
        w.write(PLAN_TOPIC, 0, encode_string(plan.to_json()))
        w.write(CONTROLLER_TOPIC, 0, encode_string(controller_to_json(record.controller)))
        for k0, topic, data in record_blocks(signals, n, codec, b):
            if k0 // b not in dropped[topic]:
                w.write(topic, k0 * ts, data)
    return where


#: The block topics in the order the rig sends a block: the excitation's (it runs ahead
#: of the loop), then the controller's.
BLOCK_ORDER: tuple[str, ...] = tuple(sorted(BLOCK_TOPICS, key=lambda t: t != "/excitation/block"))


def record_blocks(signals: dict[str, np.ndarray], n: int, codec: Any, b: int
                  ) -> Iterator[tuple[int, str, bytes]]:
    """``(k0, block topic, CDR bytes)`` of samples ``0 .. n-1`` in blocks of ``b``, as sent.

    ``signals``: sample topic -> its ``(n, axes)`` values (:data:`SAMPLE_TOPICS`);
    ``codec``: the :class:`rcrid_nodes.cdr.BlockCodec` of the plan's axes and ``Ts``.
    Per block, the topics of :data:`BLOCK_ORDER`; the last block may be shorter. What
    :func:`write_record` (``blocks=True``) writes and the player replays a per-sample bag as.
    """
    for k0 in range(0, n, b):
        for topic in BLOCK_ORDER:
            first, second = (signals[t][k0:k0 + b] for t in BLOCK_TOPICS[topic])
            yield k0, topic, codec.encode(k0, first, second)


def _sample_layouts(
    where: Path | str, plan: Any, legacy: bool
) -> tuple[int, dict[str, JointStateLayout | None]]:
    """``Ts`` in ns and per sample topic its JointState layout (None: legacy x, y message)."""
    axes = tuple(plan.axes)
    try:
        ts = sample_time_ns(plan.sample_time)
        if legacy:
            if len(axes) != 2:
                raise BagInputError(
                    f"{where}: a legacy bag (PointStamped / Vector3Stamped) carries two axes (x, y), "
                    f"the plan has {len(axes)}: {list(axes)}")
            return ts, dict.fromkeys(SAMPLE_TOPICS)
        return ts, {t.name: JointStateLayout(axes, str(t.field), ts) for t in SAMPLES}
    except CdrError as exc:
        raise BagInputError(f"{where}: record.plan: {exc}") from None


def _record_messages(
    layout: _BagLayout, record: ExperimentRecord, skip: Collection[tuple[str, int]], legacy: bool
) -> tuple[list[Any], np.ndarray, np.ndarray]:
    """Message groups and write order of :func:`write_record` (checked, nothing written).

    Groups: one per topic, in channel order (plan, controller: one row each; clock and
    sample topics: one row per sample). Order: plan, controller, then per sample row ``i``
    the clock and the four sample topics, less the ``skip`` entries.
    """
    from rcrid_nodes.cdr import (
        CLOCK_FIELDS,
        CLOCK_TEMPLATE,
        XY_STAMPED_FIELDS,
        XY_STAMPED_TEMPLATE,
        encode_string,
        stamps_array,
    )
    from rcrid_nodes.controller import controller_to_json
    from rcrid_nodes.mcap_blocks import FieldPayload, MessageGroup

    where = layout.bag_dir
    ts, layouts = _sample_layouts(where, record.plan, legacy)
    try:
        k = np.asarray(record.k, dtype=np.int64)
    except (TypeError, ValueError) as exc:
        raise BagInputError(f"{where}: record.k is not an integer array ({exc})") from None
    if k.ndim != 1:
        raise BagInputError(f"{where}: record.k must be 1-D, got shape {k.shape}")
    n = k.size
    try:
        sec, nanosec = stamps_array(k, ts)  # one stamp per sample, shared by the five topics
    except CdrError as exc:
        raise BagInputError(f"{where}: record.k: {exc}") from None
    t = k * ts
    payload: dict[str, FieldPayload] = {"/clock": FieldPayload(CLOCK_FIELDS, CLOCK_TEMPLATE,
                                                               {"sec": sec, "nanosec": nanosec})}
    for topic, (_type, field) in SAMPLE_TOPICS.items():
        values = np.asarray(getattr(record, field), dtype=float)
        lay = layouts[topic]
        width = 2 if lay is None else lay.n
        if values.shape != (n, width):
            raise BagInputError(
                f"{where}: record.{field} ({topic}) has shape {values.shape}, expected ({n}, {width})"
            )
        if lay is None:
            payload[topic] = FieldPayload(
                XY_STAMPED_FIELDS,
                XY_STAMPED_TEMPLATE,
                {"sec": sec, "nanosec": nanosec, "x": values[:, 0], "y": values[:, 1]},
            )
        else:
            payload[topic] = FieldPayload(
                lay.fields, lay.template, {"sec": sec, "nanosec": nanosec, "values": values})
    latched = {
        PLAN_TOPIC: encode_string(record.plan.to_json()),
        CONTROLLER_TOPIC: encode_string(controller_to_json(record.controller)),
    }
    cid = {topic: i + 1 for i, topic in enumerate(layout.topics)}
    index = {topic: i for i, topic in enumerate(layout.topics)}
    groups: list[Any] = []
    for topic in layout.topics:
        if topic in latched:
            data = np.frombuffer(latched[topic], dtype=np.uint8)[None, :]
            groups.append(MessageGroup(cid[topic], np.zeros(1, np.int64), data))
        else:
            groups.append(MessageGroup(cid[topic], t, payload[topic]))

    per_sample = ["/clock", *SAMPLE_TOPICS]
    group = np.tile(np.array([index[topic] for topic in per_sample], dtype=np.int64), n)
    row = np.repeat(np.arange(n, dtype=np.int64), len(per_sample))
    keep = _skip_mask(where, k, skip)
    if keep is not None:
        group, row = group[keep.reshape(-1)], row[keep.reshape(-1)]
    head = [index[PLAN_TOPIC], index[CONTROLLER_TOPIC]]
    return groups, np.concatenate([head, group]), np.concatenate([[0, 0], row])


def _skip_mask(where: Path, k: np.ndarray, skip: Collection[tuple[str, int]]) -> np.ndarray | None:
    """``(N, 5)`` keep-mask of (clock, y, u, r1, r2) per sample row, None when nothing is skipped."""
    if not skip:
        return None
    per_topic: dict[str, list[int]] = {}
    for entry in skip:
        try:
            topic, kk = entry
            kk = operator.index(kk)
        except (TypeError, ValueError):
            raise BagInputError(f"{where}: skip entry {entry!r} is not a (topic, integer k) pair") from None
        if not isinstance(topic, str) or topic not in SAMPLE_TOPICS:
            raise BagInputError(f"{where}: skip entry {entry!r}: topic not one of {list(SAMPLE_TOPICS)}")
        per_topic.setdefault(topic, []).append(kk)
    keep = np.ones((k.size, 1 + len(SAMPLE_TOPICS)), dtype=bool)
    for j, topic in enumerate(SAMPLE_TOPICS):
        if topic not in per_topic:
            continue
        wanted = np.asarray(per_topic[topic], dtype=np.int64)
        absent = wanted[~np.isin(wanted, k)]
        if absent.size:
            bad = int(absent[0])
            raise BagInputError(f"{where}: skip entry ({topic!r}, {bad}): the record has no sample {bad}")
        keep[:, 1 + j] = ~np.isin(k, wanted)
    return keep


def write_record_per_message(
    bag_dir: str | os.PathLike[str],
    record: ExperimentRecord,
    skip: Collection[tuple[str, int]] = (),
    *,
    legacy: bool = False,
    **writer_options: Any,
) -> Path:
    """:func:`write_record` the way the recorder writes: one :meth:`BagWriter.write` per message.

    The reference implementation (about 4.5 us a message): the tests compare
    :func:`write_record`'s bags with its bags, and ``bench/bench_bagio.py`` times both.

    Parameters
    ----------
    bag_dir : path
        Bag directory to create (must not exist).
    record : ExperimentRecord
        Plan, controller and signals.
    skip : collection of (topic, k)
        Sample messages to leave out; entries naming no message are ignored.
    legacy : bool
        As for :func:`write_record`.
    **writer_options
        Passed to :class:`BagWriter` (``chunk_size``, ``compression``, ``qos``).

    Returns
    -------
    Path
        The bag directory.

    """
    from rcrid_nodes.cdr import encode_clock, encode_string, encode_xy_stamped
    from rcrid_nodes.controller import controller_to_json

    ts, layouts = _sample_layouts(bag_dir, record.plan, legacy)

    def encoder(lay: JointStateLayout | None) -> Any:
        if lay is None:
            return lambda k, v: encode_xy_stamped(k, float(v[0]), float(v[1]), ts)
        return lambda k, v: lay.encode(k, v.tolist())

    signals = [(topic, np.asarray(getattr(record, field), dtype=float), encoder(layouts[topic]))
               for topic, (_type, field) in SAMPLE_TOPICS.items()]
    with BagWriter(bag_dir, _record_topics(legacy), **writer_options) as w:
        w.write(PLAN_TOPIC, 0, encode_string(record.plan.to_json()))
        w.write(CONTROLLER_TOPIC, 0, encode_string(controller_to_json(record.controller)))
        for i, k in enumerate(np.asarray(record.k, dtype=np.int64).tolist()):
            t = k * ts
            w.write("/clock", t, encode_clock(k, ts))
            for topic, values, encode in signals:
                if (topic, k) not in skip:
                    w.write(topic, t, encode(k, values[i]))
    return Path(bag_dir)

