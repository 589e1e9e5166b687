"""rosbag2-compatible MCAP bags of experiment records: the one import for writing and reading.

A bag is a directory ``<name>/`` holding ``<name>_0.mcap`` and ``metadata.yaml``, as
rosbag2 (Jazzy, metadata version 9, storage ``mcap``) writes it, so ``ros2 bag info/play``,
Foxglove, the ``mcap`` tools and the ``rosbags`` library read it.

This module gathers the parts, each in its own module:

- :mod:`rcrid_nodes.record`: :class:`ExperimentRecord` (the recorded signals of one run),
  :class:`PlannedExcitation` and :class:`PlannedSignal` (the plan's excitation on demand);
- :mod:`rcrid_nodes.bag_writer`: :class:`BagWriter` (pre-serialized messages, as the
  recorder writes them), :func:`write_record` (a whole record, vectorised) and
  ``metadata.yaml``;
- :mod:`rcrid_nodes.mcap_reader`: the MCAP record parser (whole file or streamed),
  truncation and metadata checks, :func:`bag_info`, :func:`iter_raw_messages`;
- :mod:`rcrid_nodes.recording`: the recording contract (topics, types, sample index, finite
  values, index ranges, one plan and one controller, steady state);
- :mod:`rcrid_nodes.bag_reader`: :func:`read_bag`, streaming a bag into an
  :class:`ExperimentRecord` through the contract.

Memory (``bench/bench_bagmem.py``): the record's float64 y and u are 4.8 MB per minute of
data (2 axes at 2.5 kHz); ``read_bag(planned_reference=True)`` (``rcrid analyze``) keeps only
those, serving r1 / r2 from the plan (:class:`PlannedSignal`) once checked, and the FRF
transforms blocks of periods, so analysis memory grows by about 6 MB per minute instead of
~100.
"""

from __future__ import annotations

from rcrid_nodes.bag_reader import read_bag
from rcrid_nodes.bag_writer import (
    DEFAULT_CHUNK_SIZE,
    QOS_PROFILES,
    BagWriter,
    message_definition,
    write_record,
    write_record_per_message,
)
from rcrid_nodes.mcap_reader import METADATA_FILE, METADATA_VERSION, bag_info, iter_raw_messages
from rcrid_nodes.record import EXCITATION_RTOL, ExperimentRecord, PlannedExcitation, PlannedSignal
from rcrid_nodes.recording import (
    CONTROLLER_TOPIC,
    EXPERIMENT_TOPICS,
    PLAN_TOPIC,
    SAMPLE_TOPICS,
    STEADY_STATE_RATIO,
    _check_index,
    _check_steady_state,
    _common_range,
    _latched_text,
    _what_differs,
)
from rcrid_nodes.topics import CLOCK, JOINT_STATE, POINT_STAMPED, STRING, VECTOR3_STAMPED

__all__ = [
    "CLOCK",
    "CONTROLLER_TOPIC",
    "DEFAULT_CHUNK_SIZE",
    "EXCITATION_RTOL",
    "EXPERIMENT_TOPICS",
    "JOINT_STATE",
    "METADATA_FILE",
    "METADATA_VERSION",
    "PLAN_TOPIC",
    "POINT_STAMPED",
    "QOS_PROFILES",
    "SAMPLE_TOPICS",
    "STEADY_STATE_RATIO",
    "STRING",
    "VECTOR3_STAMPED",
    "BagWriter",
    "ExperimentRecord",
    "PlannedExcitation",
    "PlannedSignal",
    "_check_index",
    "_check_steady_state",
    "_common_range",
    "_latched_text",
    "_what_differs",
    "bag_info",
    "iter_raw_messages",
    "message_definition",
    "read_bag",
    "write_record",
    "write_record_per_message",
]
