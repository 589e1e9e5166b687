"""The recording contract: what a bag must hold to be an experiment record (issue 10).

The topics and types (from :mod:`rcrid_nodes.topics`), a contiguous sample index from 0,
finite values, the same index range on every sample topic, one plan and one controller,
a steady state that is steady. Each check raises a named
:class:`~rcrid_nodes.errors.BagError` subclass whose message names the bag, the topic and
the sample index; :mod:`rcrid_nodes.bag_reader` (and readers of other rigs' bags) call them.
"""

from __future__ import annotations

import json
import warnings
from collections.abc import Collection, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from rcrid_nodes.cdr import (
    BlockCodec,
    JointStateLayout,
    decode_string,
    decode_xy_stamped_many,
    sample_time_ns,
)
from rcrid_nodes.errors import (
    BagError,
    CdrError,
    ConflictingMetadataError,
    IndexRangeMismatchError,
    MissingTopicError,
    NonFiniteSampleError,
    SampleIndexError,
    TruncatedBagWarning,
    WrongMessageTypeError,
)
from rcrid_nodes.topics import (
    BLOCK_TOPICS,
    JOINT_STATE,
    JOINT_TRAJECTORY,
    SAMPLE_BAG,
    SAMPLES,
    STRING,
    by_name,
    by_role,
)

#: Sample topics of a bag written before JointState (two axes ``x, y``): topic ->
#: (message type, ExperimentRecord field). From :data:`rcrid_nodes.topics.TOPICS`.
SAMPLE_TOPICS: dict[str, tuple[str, str]] = {t.name: (str(t.legacy_type), t.role) for t in SAMPLES}
#: Every topic of a per-sample bag, with its type in a bag written before JointState
#: (design.md, "Topics"); the JointState bag's are :data:`rcrid_nodes.topics.SAMPLE_BAG`.
EXPERIMENT_TOPICS: dict[str, str] = {t.name: t.legacy_type or t.msgtype for t in SAMPLE_BAG}
PLAN_TOPIC = by_role("plan").name
#: Types of the sample topics in bags written before JointState.
LEGACY_TYPES = frozenset(str(t.legacy_type) for t in SAMPLES)
CONTROLLER_TOPIC = by_role("controller").name


def is_block_bag(topics: Collection[str]) -> bool:
    """True for a bag of the block rig: a block topic present and no per-sample topic.

    Every other bag (per sample, written before JointState, or holding both kinds) is read
    per sample; the bag reader and the player both decide by this.
    """
    return any(t in topics for t in BLOCK_TOPICS) and not any(t in topics for t in SAMPLE_TOPICS)


def _require(
    label: Path, topics: dict[str, tuple[str, list[bytes]]], topic: str, msgtype: str
) -> list[bytes]:
    if topic not in topics:
        have = ", ".join(f"{t} ({v[0]})" for t, v in sorted(topics.items())) or "no topics"
        raise MissingTopicError(f"{label}: topic {topic} ({msgtype}) missing; the bag has {have}")
    have_type, msgs = topics[topic]
    if have_type != msgtype:
        raise WrongMessageTypeError(f"{label}: topic {topic} has type {have_type}, expected {msgtype}")
    return msgs


def _require_sample(label: Path, topics: dict[str, tuple[str, list[bytes]]], topic: str) -> None:
    """Raise :class:`MissingTopicError` if the sample topic ``topic`` is not in the bag."""
    if topic not in topics:
        # the type the bag's other sample topics suggest: a bag of before JointState or not
        legacy = any(topics.get(s.name, ("",))[0] == s.legacy_type for s in SAMPLES)
        msgtype = by_name(topic).legacy_type if legacy else JOINT_STATE
        have = ", ".join(f"{t} ({v[0]})" for t, v in sorted(topics.items())) or "no topics"
        raise MissingTopicError(f"{label}: topic {topic} ({msgtype}) missing; the bag has {have}")


def _check_index(label: Path, topic: str, k: np.ndarray) -> None:
    """Raise on the first sample index that breaks ``k == 0, 1, 2, ...``."""
    if k.size == 0:
        return
    if k[0] != 0:
        raise SampleIndexError(f"{label}: topic {topic}: first sample index is {k[0]}, expected 0")
    bad = np.flatnonzero(np.diff(k) != 1)
    if bad.size:
        i = int(bad[0])
        a, b = int(k[i]), int(k[i + 1])
        later = np.flatnonzero(k[i + 1 :] == a + 1)
        if b <= a:
            what = (
                f"duplicate of sample index {a} at message {i + 1}"
                if b == a
                else f"sample index {b} out of order after {a} at message {i + 1}"
            )
        elif later.size:
            what = (
                f"sample index {a + 1} out of order: expected at message {i + 1}, "
                f"found at message {i + 1 + int(later[0])} (after {b})"
            )
        else:
            missing = f"{a + 1}" if b == a + 2 else f"{a + 1}..{b - 1}"
            what = f"gap: sample index {missing} missing (after message {i}, index {a})"
        raise SampleIndexError(f"{label}: topic {topic}: {what}")


class LegacyXYDecoder:
    """Decoder of the PointStamped / Vector3Stamped samples of a bag written before JointState.

    Those bags carry two axes (``x, y``); the stamps are ``k * Ts`` at the plan's ``Ts``.

    Parameters
    ----------
    sample_time_ns : int
        The plan's ``Ts`` in nanoseconds.

    """

    n = 2

    def __init__(self, sample_time_ns: int) -> None:
        self.sample_time_ns = sample_time_ns

    def decode_many(self, msgs: Sequence[bytes]) -> tuple[np.ndarray, np.ndarray]:
        """``(k, values (N, 2))`` of the messages (:func:`rcrid_nodes.cdr.decode_xy_stamped_many`)."""
        return decode_xy_stamped_many(msgs, self.sample_time_ns)


def sample_decoder(label: Path, topic: str, msgtype: str, plan: Any) -> JointStateLayout | LegacyXYDecoder:
    """The decoder of a sample topic's messages, for the type the bag gives it and the plan.

    Parameters
    ----------
    label : Path
        The bag, for error messages.
    topic : str
        A sample topic of :data:`rcrid_nodes.topics.SAMPLES`.
    msgtype : str
        Its type in the bag: ``sensor_msgs/msg/JointState`` (any number of axes), or the
        topic's :attr:`~rcrid_nodes.topics.Topic.legacy_type` (two axes).
    plan : rcrid_nodes.plan.Plan
        Gives the axes (the JointState ``name``) and the sample time (the stamp grid).

    Returns
    -------
    JointStateLayout or LegacyXYDecoder
        An object whose ``decode_many(msgs)`` returns ``(k, values (N, n))``.

    Raises
    ------
    WrongMessageTypeError
        If the type is neither, or a legacy type meets a plan of other than two axes.
    BagError
        If the plan's sample time is not a whole number of nanoseconds.

    """
    t = by_name(topic)
    axes = tuple(plan.axes)
    try:
        ts_ns = sample_time_ns(plan.sample_time)
    except CdrError as exc:
        raise BagError(f"{label}: topic {PLAN_TOPIC}: {exc}") from None
    if msgtype == JOINT_STATE:
        return JointStateLayout(axes, str(t.field), ts_ns)
    if msgtype == t.legacy_type:
        if len(axes) != 2:
            raise WrongMessageTypeError(
                f"{label}: topic {topic} has type {msgtype}, which carries two axes (x, y), "
                f"but the plan has {len(axes)}: {list(axes)}")
        return LegacyXYDecoder(ts_ns)
    if msgtype in LEGACY_TYPES:  # a bag of before JointState: its type first
        expected = f"{t.legacy_type} (in a bag written before JointState) or {JOINT_STATE}"
    else:
        expected = f"{JOINT_STATE} (or {t.legacy_type} in a bag written before JointState)"
    raise WrongMessageTypeError(f"{label}: topic {topic} has type {msgtype}, expected {expected}")


def block_decoder(label: Path, topic: str, msgtype: str, plan: Any) -> BlockCodec:
    """The decoder of a block topic's messages for the plan's axes and sample time.

    Raises
    ------
    WrongMessageTypeError
        If the bag gives the topic another type than ``trajectory_msgs/msg/JointTrajectory``.
    BagError
        If the plan's sample time is not a whole number of nanoseconds.

    """
    if msgtype != JOINT_TRAJECTORY:
        raise WrongMessageTypeError(f"{label}: topic {topic} has type {msgtype}, expected {JOINT_TRAJECTORY}")
    try:
        return BlockCodec(tuple(plan.axes), sample_time_ns(plan.sample_time))
    except CdrError as exc:
        raise BagError(f"{label}: topic {PLAN_TOPIC}: {exc}") from None


def _check_blocks(label: Path, topic: str, k0: np.ndarray, points: np.ndarray) -> None:
    """Raise on the first block that does not start where the one before it ended (from 0)."""
    if k0.size == 0:
        return
    if k0[0] != 0:
        raise SampleIndexError(f"{label}: topic {topic}: the first block starts at sample index "
                               f"{k0[0]}, expected 0")
    ends = k0 + points
    bad = np.flatnonzero(k0[1:] != ends[:-1])
    if bad.size:
        i = int(bad[0]) + 1
        a, b = int(ends[i - 1]), int(k0[i])
        span = f"block {i} (sample indices {b}..{b + int(points[i]) - 1})"
        if b > a:
            missing = f"{a}" if b == a + 1 else f"{a}..{b - 1}"
            what = f"gap: sample index {missing} missing before {span}"
        else:
            what = f"{span} repeats or goes back: the block before it ended at sample index {a - 1}"
        raise SampleIndexError(f"{label}: topic {topic}: {what}")


def _decode_blocks(
    label: Path, topic: str, msgs: list[bytes], codec: BlockCodec
) -> tuple[np.ndarray, np.ndarray]:
    """Samples of a block topic: ``(first, second)``, each ``(N, n)``, checked.

    The blocks must run 0, 1, ... without a gap or an overlap and every value be finite
    (the errors name the topic, the block and the sample index).
    """
    try:
        k0, points, first, second = codec.decode_many(msgs)
    except CdrError as exc:
        raise BagError(f"{label}: topic {topic}: {exc}") from None
    _check_blocks(label, topic, k0, points)
    for role, values in zip(BLOCK_TOPICS[topic], (first, second), strict=True):
        finite = np.isfinite(values).all(axis=1)
        if not finite.all():
            i = int(np.flatnonzero(~finite)[0])
            raise NonFiniteSampleError(
                f"{label}: topic {topic}: non-finite value {values[i].tolist()} of {role} at "
                f"sample index {i}")
    return first, second


def _decode_samples(
    label: Path, topic: str, msgs: list[bytes], decoder: JointStateLayout | LegacyXYDecoder
) -> tuple[np.ndarray, np.ndarray]:
    """Sample indices and values of a sample topic, checked (index from 0, finite values)."""
    try:
        k, xy = decoder.decode_many(msgs)
    except CdrError as exc:
        raise BagError(f"{label}: topic {topic}: {exc}") from None
    _check_index(label, topic, k)
    finite = np.isfinite(xy).all(axis=1)
    if not finite.all():
        i = int(np.flatnonzero(~finite)[0])
        raise NonFiniteSampleError(
            f"{label}: topic {topic}: non-finite value {xy[i].tolist()} at sample index {k[i]}"
        )
    return k, xy


# --------------------------------------------------------------------------------------
# One plan and one controller per bag (issue 10)
# --------------------------------------------------------------------------------------

_SHOW = 60  # characters of a value shown in an error message (never the whole input)


def _short(value: Any) -> str:
    text = json.dumps(value) if not isinstance(value, str) else repr(value)
    return text if len(text) <= _SHOW else text[: _SHOW - 3] + "..."


def _json_diff(a: Any, b: Any, where: str = "", limit: int = 3) -> list[str]:
    """Up to ``limit`` paths where two JSON values differ, each with both values (shortened)."""
    if isinstance(a, dict) and isinstance(b, dict):
        out: list[str] = []
        for key in sorted(set(a) | set(b), key=str):
            path = f"{where}.{key}" if where else str(key)
            if key not in a or key not in b:
                out.append(f"{path}: {'absent' if key not in a else _short(a[key])} vs "
                           f"{'absent' if key not in b else _short(b[key])}")
            elif a[key] != b[key]:
                out.extend(_json_diff(a[key], b[key], path, limit - len(out)))
            if len(out) >= limit:
                break
        return out[:limit]
    if isinstance(a, list) and isinstance(b, list) and len(a) == len(b):
        out = []
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            if x != y:
                name = x.get("name") if isinstance(x, dict) and x.get("name") == (
                    y.get("name") if isinstance(y, dict) else None) else None
                out.extend(_json_diff(x, y, f"{where}[{_short(name) if name else i}]", limit - len(out)))
            if len(out) >= limit:
                break
        return out[:limit]
    return [f"{where or 'value'}: {_short(a)} vs {_short(b)}"]


def _what_differs(first: str, other: str) -> str:
    """Short description of how two latched JSON texts differ."""
    try:
        a, b = json.loads(first), json.loads(other)
        return "" if a == b else "; ".join(_json_diff(a, b))
    except (ValueError, RecursionError):
        return f"the texts differ (not comparable JSON: {len(first)} vs {len(other)} characters)"


def _unique_latched(label: Path, topic: str, msgs: list[bytes]) -> bytes:
    """The one message of a latched topic; identical (or JSON-equal) re-publications are fine.

    Raises
    ------
    ConflictingMetadataError
        A later message differs from the first (names both message indices and the
        first differences).

    """
    first = msgs[0]
    for i, m in enumerate(msgs[1:], start=1):
        if m == first:
            continue
        try:
            a, b = decode_string(first), decode_string(m)
        except CdrError as exc:
            raise BagError(f"{label}: topic {topic}: message {i}: {exc}") from None
        what = _what_differs(a, b)
        if what:
            raise ConflictingMetadataError(
                f"{label}: topic {topic} carries {len(msgs)} messages and message {i} differs "
                f"from message 0 ({what}): a second publisher during the run? A bag must hold "
                "one run with one plan and one controller; record the run again"
            )
    return first


def _latched_text(label: Path, topics: dict[str, tuple[str, list[bytes]]], topic: str) -> str:
    msgs = _require(label, topics, topic, STRING)
    if not msgs:
        raise MissingTopicError(f"{label}: topic {topic} has no message")
    msg = _unique_latched(label, topic, msgs)
    try:
        return decode_string(msg)
    except CdrError as exc:
        raise BagError(f"{label}: topic {topic}: {exc}") from None



# --------------------------------------------------------------------------------------
# read_bag
# --------------------------------------------------------------------------------------


def _common_range(
    label: Path, sizes: dict[str, int], total: int, cut: str, allow_truncated: bool
) -> int:
    """The number of samples ``n`` every sample topic holds, checked against the plan.

    Without ``allow_truncated``, topics of different lengths or fewer samples than the
    plan raise :class:`IndexRangeMismatchError`; with it, every topic is cut to the
    common complete range ``0 .. n-1`` (with a :class:`TruncatedBagWarning` saying what
    was cut). More samples than the plan is always an error.
    """
    n = min(sizes.values())
    ranges = ", ".join(f"{t} 0..{s - 1}" for t, s in sizes.items())
    hint = f"To use the samples present: read_bag({str(label)!r}, allow_truncated=True)"
    if max(sizes.values()) > total:
        raise IndexRangeMismatchError(f"{label}: the plan has {total} samples, the bag holds {ranges}")
    if max(sizes.values()) != n:
        text = f"{label}: sample topics cover different index ranges: {ranges}"
        if not allow_truncated:
            raise IndexRangeMismatchError(
                f"{text}" + ("" if cut else " (an interrupted run leaves topics in flight). " + hint))
        ahead = ", ".join(f"{t} {s - n}" for t, s in sizes.items() if s > n)
        warnings.warn(f"{text}; cut every topic to the common complete range 0..{n - 1} "
                      f"(samples dropped: {ahead})", TruncatedBagWarning, stacklevel=3)
    if n < total:
        text = f"{label}: the plan has {total} samples, the bag holds {ranges}"
        if not allow_truncated:
            raise IndexRangeMismatchError(f"{text}. {hint}")
        warnings.warn(text, TruncatedBagWarning, stacklevel=3)
    return n


#: A plan's first steady-state period may differ from the next ones by at most this many
#: times the typical period-to-period difference (noise); more means a transient counted
#: as steady state.
STEADY_STATE_RATIO = 4.0


def _check_steady_state(label: Path, plan: Any, signals: dict[str, np.ndarray], n: int) -> None:
    """Refuse a plan whose first steady-state period of y or u is still in the transient.

    For every complete experiment with at least 3 steady-state periods, the rms difference
    between its first two steady-state periods is compared with the median of the later
    adjacent differences (the noise; adjacent pairs, so a slow drift counts alike). A
    transient counted as steady state (``transient_periods`` too small) shows as a first
    difference many times the others. Experiments with fewer periods are not checked.

    Raises
    ------
    PlanMismatchError
        Names the experiment, the signal and both differences.

    """
    from rcrid_nodes.errors import UnsettledSteadyStateError

    for e in plan.experiments:
        if e.stop_sample > n or e.periods < 3:
            continue
        for topic in ("/stage/y", "/stage/u"):
            x = np.asarray(signals[topic][e.steady_start : e.stop_sample])
            x = x.reshape(e.periods, e.period_samples, x.shape[1])
            d = np.array([np.sqrt(np.mean((x[p + 1] - x[p]) ** 2))  # adjacent periods, one
                          for p in range(e.periods - 1)])          # at a time (memory)
            noise = float(np.median(d[1:]))
            if d[0] > STEADY_STATE_RATIO * noise and d[0] > 1e-12 * max(float(x.max()), -float(x.min())):
                raise UnsettledSteadyStateError(
                    f"{label}: the plan on {PLAN_TOPIC} does not describe the recorded data: "
                    f"experiment {e.name!r} ({e.purpose}): {topic} in its first steady-state "
                    f"period (samples {e.steady_start}..{e.steady_start + e.period_samples - 1}) "
                    f"differs from the next period by {d[0]:.3g} rms, {d[0] / max(noise, 1e-300):.3g} "
                    f"times the period-to-period noise ({noise:.3g}): a transient counted as steady "
                    f"state (the plan says transient_periods={e.transient_periods}; the run had more?)"
                )

def _parse_latched(label: Path, topics: dict[str, tuple[str, list[bytes]]]) -> tuple[Any, Any]:
    """Plan and controller of a bag (one message each, or identical re-publications)."""
    from rcrid_nodes.controller import controller_from_json
    from rcrid_nodes.plan import Plan

    plan_text = _latched_text(label, topics, PLAN_TOPIC)
    controller_text = _latched_text(label, topics, CONTROLLER_TOPIC)
    try:
        plan = Plan.from_json(plan_text)
    except ValueError as exc:
        if isinstance(exc, BagError):
            raise
        raise BagError(f"{label}: topic {PLAN_TOPIC}: {exc}") from None
    try:
        controller = controller_from_json(controller_text)
    except ValueError as exc:
        if isinstance(exc, BagError):
            raise
        raise BagError(f"{label}: topic {CONTROLLER_TOPIC}: {exc}") from None
    return plan, controller

