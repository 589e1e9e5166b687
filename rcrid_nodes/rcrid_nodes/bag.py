"""rosbag2-compatible MCAP bags: a fast writer of pre-serialized messages and a fast reader.

A bag is a directory ``<name>/`` holding ``<name>_0.mcap`` and ``metadata.yaml``, as
rosbag2 (Jazzy, metadata version 9, storage ``mcap``) writes it, so ``ros2 bag info/play``,
Foxglove, the ``mcap`` tools and the ``rosbags`` library read it.

Writing: :class:`BagWriter` takes CDR bytes (from :mod:`rcrid_nodes.cdr` or a ``raw=True``
subscription) straight into ``mcap.writer.Writer``. The file object under the MCAP writer
hands every write to the kernel at once; the MCAP writer only writes whole records (a chunk
and its message indexes), so after a SIGKILL every completed chunk is in the file.

Reading: :func:`read_bag` parses the MCAP records itself (struct on the record headers, no
object per message), collects the bytes per channel and decodes each sample topic with one
vectorised numpy pass, then checks the recording contract (topics, types, finite values,
contiguous sample index, same index range on every topic) and returns an
:class:`ExperimentRecord`. Every violation raises a named :class:`~rcrid_nodes.errors.BagError`
subclass whose message names the bag, the topic and the sample index.
"""

from __future__ import annotations

import copy
import os
import struct
import warnings
import zlib
from collections.abc import Iterator
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from rcrid_nodes.cdr import XY_STAMPED_SIZE, decode_string, decode_xy_stamped_array
from rcrid_nodes.errors import (
    BagError,
    BagExistsError,
    CdrError,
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

__all__ = [
    "BagWriter",
    "ExperimentRecord",
    "EXPERIMENT_TOPICS",
    "SAMPLE_TOPICS",
    "bag_info",
    "iter_raw_messages",
    "read_bag",
]

POINT_STAMPED = "geometry_msgs/msg/PointStamped"
VECTOR3_STAMPED = "geometry_msgs/msg/Vector3Stamped"
STRING = "std_msgs/msg/String"
CLOCK = "rosgraph_msgs/msg/Clock"

#: Sample topics of an experiment: topic -> (message type, ExperimentRecord field).
SAMPLE_TOPICS: dict[str, tuple[str, str]] = {
    "/stage/y": (POINT_STAMPED, "y"),
    "/stage/u": (VECTOR3_STAMPED, "u"),
    "/excitation/r1": (VECTOR3_STAMPED, "r1"),
    "/excitation/r2": (POINT_STAMPED, "r2"),
}
#: Every topic the recorder writes, with its type (design.md, "Topics").
EXPERIMENT_TOPICS: dict[str, str] = {
    "/clock": CLOCK,
    **{t: v[0] for t, v in SAMPLE_TOPICS.items()},
    "/experiment/plan": STRING,
    "/controller/cexp": STRING,
}
PLAN_TOPIC = "/experiment/plan"
CONTROLLER_TOPIC = "/controller/cexp"

METADATA_FILE = "metadata.yaml"
METADATA_VERSION = 9

# --------------------------------------------------------------------------------------
# QoS profiles as rosbag2 Jazzy records them (metadata version 9 spelling)
# --------------------------------------------------------------------------------------

# rmw's "infinite" duration as rosbag2 Jazzy writes it
_INFINITE = {"sec": 9223372036, "nsec": 854775807}


def _qos(depth: int, durability: str) -> dict[str, Any]:
    return {
        "history": "keep_last",
        "depth": depth,
        "reliability": "reliable",
        "durability": durability,
        "deadline": dict(_INFINITE),
        "lifespan": dict(_INFINITE),
        "liveliness": "automatic",
        "liveliness_lease_duration": dict(_INFINITE),
        "avoid_ros_namespace_conventions": False,
    }


#: Named QoS profiles a topic can be recorded with (design.md: EXPERIMENT_QOS, LATCHED_QOS).
QOS_PROFILES: dict[str, dict[str, Any]] = {
    "experiment": _qos(5000, "volatile"),
    "latched": _qos(1, "transient_local"),
}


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
        chunk_size: int = 256 * 1024,
        compression: str | None = "zstd",
    ) -> None:
        from mcap.writer import CompressionType, Writer

        self.bag_dir = Path(bag_dir)
        name = self.bag_dir.name
        if not name:
            raise BagError(f"bag directory {str(bag_dir)!r} has no name")
        self.mcap_path = self.bag_dir / f"{name}_0.mcap"
        if (self.bag_dir / METADATA_FILE).exists() or self.mcap_path.exists():
            raise BagExistsError(f"{self.bag_dir}: already holds a bag; choose a new directory")
        comp = {
            "zstd": CompressionType.ZSTD,
            "lz4": CompressionType.LZ4,
            None: CompressionType.NONE,
            "": CompressionType.NONE,
        }
        if compression not in comp:
            raise BagError(f"{self.bag_dir}: compression {compression!r} not in zstd, lz4, None")
        qos = dict(qos or {})
        unknown = sorted(set(qos) - set(topics))
        if unknown:
            raise BagError(f"{self.bag_dir}: QoS given for topics not recorded: {unknown}")
        self.topics = dict(topics)
        self._qos: dict[str, list[dict[str, Any]]] = {}
        self._hash: dict[str, str] = {}
        defs: dict[str, str] = {}
        for topic, msgtype in self.topics.items():
            profile = qos.get(topic, _default_qos(msgtype))
            if profile not in QOS_PROFILES:
                raise BagError(
                    f"{self.bag_dir}: topic {topic}: QoS profile {profile!r} not in "
                    f"{sorted(QOS_PROFILES)}"
                )
            self._qos[topic] = [copy.deepcopy(QOS_PROFILES[profile])]
            defs[msgtype], self._hash[msgtype] = message_definition(msgtype)

        self.bag_dir.mkdir(parents=True, exist_ok=True)
        self._file = _ChunkFile(self.mcap_path)
        self._writer = Writer(self._file, chunk_size=chunk_size, compression=comp[compression])
        from mcap.writer import LIBRARY_IDENTIFIER

        self._writer.start(profile="ros2", library=f"rcrid-bag; {LIBRARY_IDENTIFIER}")
        schema_ids: dict[str, int] = {}
        for msgtype, definition in defs.items():
            schema_ids[msgtype] = self._writer.register_schema(
                name=msgtype, encoding="ros2msg", data=definition.encode()
            )
        self._channel: dict[str, int] = {}
        for topic, msgtype in self.topics.items():
            self._channel[topic] = self._writer.register_channel(
                topic=topic,
                message_encoding="cdr",
                schema_id=schema_ids[msgtype],
                metadata={
                    "offered_qos_profiles": _qos_yaml(self._qos[topic]),
                    "topic_type_hash": self._hash[msgtype],
                },
            )
        self._count = dict.fromkeys(self.topics, 0)
        self._t_min: int | None = None
        self._t_max = 0
        self._add = self._writer.add_message
        self._closed = False

    def write(
        self, topic: str, log_time_ns: int, data: bytes, publish_time_ns: int | None = None
    ) -> None:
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
        start = self._t_min or 0
        duration = max(0, self._t_max - start) if self._t_min is not None else 0
        total = sum(self._count.values())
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
                        "offered_qos_profiles": self._qos[topic],
                        "type_description_hash": self._hash[msgtype],
                    },
                    "message_count": self._count[topic],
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


def _qos_yaml(profiles: list[dict[str, Any]]) -> str:
    # the MCAP channel copy must parse to the same profiles as metadata.yaml: rosbags
    # matches connections on them and silently reads nothing when they differ
    return yaml.safe_dump(profiles, sort_keys=False).strip()
