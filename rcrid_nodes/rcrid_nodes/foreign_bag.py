"""Read a bag recorded by anyone (``ros2 bag record`` on another rig) through a topic map.

:func:`read_foreign_bag` opens any rosbag2 bag the ``rosbags`` library reads (storage
``mcap`` or ``sqlite3``, CDR serialization; anything else is refused with
:class:`~rcrid_nodes.errors.UnsupportedBagError`), takes the roles ``y, u`` (and ``r1, r2``
when recorded) from the topics, types and fields a :class:`~rcrid_nodes.topic_map.TopicMap`
names, recovers each message's sample index ``k`` from its header stamp, its receive time
or a counter field, and returns the same :class:`~rcrid_nodes.bag.ExperimentRecord` as
:func:`rcrid_nodes.bag.read_bag`, through the same contract checks: finite values, a
contiguous sample index on every role, the same range on every role and the plan's length,
recorded r1 / r2 equal to the plan's multisine, a settled first steady-state period. The
plan and the controller come from the bag (``plan_topic``, ``controller_topic`` of the map)
or from files; a file that differs from the bag's copy is refused.

Recovering ``k`` from a clock (``index: stamp`` or ``log_time``)::

    k = round((t - t0) / Ts),   refused if |(t - t0) / Ts - k| > tolerance

with ``t0`` the time of sample 0 (given, or the earliest first message of the roles that
use the same clock). Messages before sample 0 or after the plan's last sample (the rig
idling before and after the experiment) are left out; every other sample must be there
exactly once (a gap or a duplicate is a :class:`~rcrid_nodes.errors.SampleIndexError`).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from rcrid_nodes.bag import (
    PLAN_TOPIC,
    STRING,
    ExperimentRecord,
    PlannedExcitation,
    PlannedSignal,
    _check_index,
    _check_steady_state,
    _common_range,
    _latched_text,
    _what_differs,
)
from rcrid_nodes.errors import (
    BagError,
    MetadataFileMismatchError,
    MissingTopicError,
    NonFiniteSampleError,
    PlanMismatchError,
    SampleTimeMismatchError,
    StampJitterError,
    TopicMapError,
    UnsupportedBagError,
    WrongMessageTypeError,
)
from rcrid_nodes.lti import sample_time_ns
from rcrid_nodes.topic_map import RoleSpec, TopicMap
from rcrid_nodes.topics import by_role

__all__ = ["read_foreign_bag"]

#: Storage plugins and serialization formats read (what ``rosbags`` reads of rosbag2).
STORAGES = ("mcap", "sqlite3")
SERIALIZATION = "cdr"
#: rcrid's topics of the references (the keys of the plan's excitation columns).
_REFERENCE_TOPIC = {role: by_role(role).name for role in ("r1", "r2")}


@dataclass
class _Samples:
    """What one role's messages gave: times (or counters), values, in bag order."""

    t: list[int]
    values: list[Any]


def _get(msg: Any, path: str) -> Any:
    """The value at a field path (``point.x``, ``data[0]``) of a deserialized message."""
    value = msg
    for part in path.split("."):
        name, _, rest = part.partition("[")
        value = getattr(value, name)
        if rest:
            value = value[int(rest[:-1])]
    return value


def _field_names(msg: Any) -> list[str]:
    return list(getattr(msg, "__dataclass_fields__", {})) or [n for n in dir(msg) if not n.startswith("_")]


class _Extractor:
    """Turns a deserialized message into ``(time or counter, channel values)`` for one role."""

    def __init__(self, label: Path, spec: RoleSpec, n: int) -> None:
        self.label, self.spec, self.n = label, spec, n
        self._names: dict[tuple[str, ...], list[int]] = {}
        self.where = f"{label}: role {spec.role} ({spec.topic}, {spec.msgtype})"

    def _columns(self, msg: Any) -> list[int]:
        """Element indices of ``select`` for this message (names looked up in ``msg.name``)."""
        spec = self.spec
        if spec.select is None or isinstance(spec.select[0], int):
            return list(spec.select) if spec.select is not None else []
        names = tuple(getattr(msg, "name", ()) or ())
        if names not in self._names:
            missing = [s for s in spec.select if s not in names]
            if not names:
                raise TopicMapError(f"{self.where}: select {list(spec.select)} names joints, but the "
                                    "message has no 'name' list; select elements by index instead")
            if missing:
                raise TopicMapError(f"{self.where}: select names {missing}, the message has {list(names)}")
            self._names[names] = [names.index(s) for s in spec.select]
        return self._names[names]

    def values(self, msg: Any) -> np.ndarray:
        spec = self.spec
        try:
            if spec.array:
                seq = np.asarray(_get(msg, spec.fields[0]), dtype=float)
                cols = self._columns(msg)
                row = seq[cols] if spec.select is not None else seq
            else:
                row = np.array([float(_get(msg, p)) for p in spec.fields])
        except (AttributeError, IndexError, TypeError, ValueError) as exc:
            raise TopicMapError(
                f"{self.where}: field {'/'.join(spec.fields)} cannot be read ({exc}); the message "
                f"has fields {_field_names(msg)}") from None
        if row.ndim != 1 or row.size != self.n:
            raise TopicMapError(
                f"{self.where}: field {'/'.join(spec.fields)}"
                + (f" with select {list(spec.select)}" if spec.select is not None else "")
                + f" gives {row.size} channels, the plan has {self.n} axes"
                + ("; choose them with select" if spec.array and spec.select is None and row.size > self.n
                   else ""))
        return row

    def time(self, msg: Any, log_time: int) -> int:
        index = self.spec.index
        if index.method == "log_time":
            return int(log_time)
        try:
            if index.method == "stamp":
                stamp = msg.header.stamp
                return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)
            value = _get(msg, index.field)
        except (AttributeError, IndexError, TypeError) as exc:
            what = ("has no header.stamp; use index: {method: log_time} or a counter"
                    if index.method == "stamp" else f"counter field {index.field} cannot be read ({exc})")
            raise TopicMapError(f"{self.where}: {what}; the message has fields {_field_names(msg)}") from None
        if isinstance(value, float) and not value.is_integer() or isinstance(value, (str, bytes)):
            raise TopicMapError(f"{self.where}: counter field {index.field} is {value!r}, not an integer")
        return int(value)


def _open(path: Path) -> Any:
    """An open ``rosbags`` AnyReader of a rosbag2 bag, or a named refusal."""
    from rosbags.highlevel import AnyReader, AnyReaderError
    from rosbags.typesys import Stores, get_typestore

    if path.is_file() and path.suffix == ".bag":
        raise UnsupportedBagError(f"{path}: a ROS 1 bag; rcrid reads rosbag2 bags (storage "
                                  f"{' or '.join(STORAGES)}): convert it with 'rosbags-convert'")
    if path.is_dir() and (path / "metadata.yaml").is_file():
        import yaml

        try:
            meta = yaml.safe_load((path / "metadata.yaml").read_text())
            storage = meta["rosbag2_bagfile_information"]["storage_identifier"]
        except (OSError, yaml.YAMLError, KeyError, TypeError):
            storage = None
        if storage is not None and storage not in STORAGES:
            raise UnsupportedBagError(f"{path}: storage {storage!r} cannot be read; rcrid (through the "
                                      f"rosbags library) reads rosbag2 storage {' and '.join(STORAGES)}")
    reader = AnyReader([path], default_typestore=get_typestore(Stores.ROS2_JAZZY))
    try:
        reader.open()
    except (AnyReaderError, KeyError, ValueError) as exc:
        raise UnsupportedBagError(f"{path}: the rosbags library cannot read this bag ({exc}); it "
                                  f"reads rosbag2 storage {' and '.join(STORAGES)}") from None
    except FileNotFoundError as exc:
        raise BagError(f"{path}: {exc}") from None
    return reader


def _connections(label: Path, reader: Any, tmap: TopicMap) -> dict[str, list[Any]]:
    """The bag's connections per topic the map names, types and serialization checked."""
    by_topic: dict[str, list[Any]] = {}
    for c in reader.connections:
        by_topic.setdefault(c.topic, []).append(c)
    want = {r.topic: r.msgtype for r in tmap.roles.values()}
    for t in (tmap.plan_topic, tmap.controller_topic):
        if t:
            want.setdefault(t, STRING)
    have = ", ".join(f"{t} ({cs[0].msgtype})" for t, cs in sorted(by_topic.items())) or "no topics"
    for topic, msgtype in want.items():
        conns = by_topic.get(topic)
        if not conns:
            if topic in (tmap.plan_topic, tmap.controller_topic):
                continue  # then the file is needed (checked by the caller)
            roles = [r.role for r in tmap.roles.values() if r.topic == topic]
            raise MissingTopicError(f"{label}: topic {topic} ({msgtype}, role {'/'.join(roles)} of "
                                    f"{tmap.source}) missing; the bag has {have}")
        for c in conns:
            if c.msgtype != msgtype:
                raise WrongMessageTypeError(f"{label}: topic {topic} has type {c.msgtype}, "
                                            f"{tmap.source} says {msgtype}")
            fmt = getattr(c.ext, "serialization_format", SERIALIZATION)
            if fmt != SERIALIZATION:
                raise UnsupportedBagError(f"{label}: topic {topic} is serialized as {fmt!r}; rcrid "
                                          f"reads {SERIALIZATION!r} (the ROS 2 default)")
    return {t: by_topic[t] for t in want if t in by_topic}


def _read_messages(
    label: Path, reader: Any, tmap: TopicMap, conns: dict[str, list[Any]], n_axes: int
) -> tuple[dict[str, _Samples], dict[str, list[bytes]]]:
    """One pass over the bag: every role's samples, and the raw plan / controller messages."""
    latched = {t: [] for t in (tmap.plan_topic, tmap.controller_topic) if t and t in conns}
    roles_of: dict[str, list[tuple[str, _Extractor]]] = {}
    for name, spec in tmap.roles.items():
        roles_of.setdefault(spec.topic, []).append((name, _Extractor(label, spec, n_axes)))
    samples = {name: _Samples([], []) for name in tmap.roles}
    wanted = [c for cs in conns.values() for c in cs]
    if not wanted:  # (rosbags reads every connection when given none)
        return samples, latched
    try:
        for conn, log_time, raw in reader.messages(connections=wanted):
            if conn.topic in latched:
                latched[conn.topic].append(bytes(raw))
            users = roles_of.get(conn.topic)
            if not users:
                continue
            msg = reader.deserialize(raw, conn.msgtype)
            for name, ex in users:
                samples[name].t.append(ex.time(msg, log_time))
                samples[name].values.append(ex.values(msg))
    except TopicMapError:
        raise
    except Exception as exc:  # noqa: BLE001 - rosbags' own errors (cut file, bad CDR, sqlite)
        raise BagError(f"{label}: reading the messages failed ({type(exc).__name__}: {exc})") from None
    return samples, latched


def _sample_index(label: Path, tmap: TopicMap, samples: dict[str, _Samples],
                  total: int) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """``{role: (k, values)}`` for ``0 <= k < total``, sorted by ``k``, every check done."""
    ts_ns = sample_time_ns(tmap.sample_time)
    t0: dict[str, int] = {}  # "first" per clock: earliest first message of the roles using it
    for name, spec in tmap.roles.items():
        m = spec.index.method
        if m != "counter" and spec.index.t0 is None and samples[name].t:
            t0[m] = min(t0.get(m, samples[name].t[0]), min(samples[name].t))
    out = {}
    for name, spec in tmap.roles.items():
        idx, s = spec.index, samples[name]
        where = f"{spec.topic} ({name})"
        t = np.asarray(s.t, dtype=np.int64)
        values = np.asarray(s.values, dtype=float) if s.values else np.zeros((0, 1))
        if idx.method == "counter":
            k = t - idx.start
            keep = (k >= 0) & (k < total)
        else:
            base = t0.get(idx.method, 0) if idx.t0 is None else int(round(idx.t0 * 1e9))
            x = (t - base).astype(float) / ts_ns
            k = np.rint(x).astype(np.int64)
            keep = (k >= 0) & (k < total)
            dev = np.abs(x - k)
            bad = np.flatnonzero(keep & (dev > idx.tolerance))
            if bad.size:
                i = int(bad[0])
                raise StampJitterError(
                    f"{label}: topic {where}: message {i}: {idx.method} {t[i] / 1e9:.9f} s is "
                    f"{dev[i]:.3g} Ts ({dev[i] * ts_ns / 1e3:.3g} us) from sample {k[i]} at "
                    f"t0 + k Ts = {(base + k[i] * ts_ns) / 1e9:.9f} s; the tolerance is "
                    f"{idx.tolerance:g} Ts ({bad.size} messages beyond it). The clock is not "
                    f"synchronous with Ts = {tmap.sample_time:g} s, or t0 is wrong; record a "
                    "counter, or raise index.tolerance if the jitter is known to be harmless")
        order = np.argsort(k[keep], kind="stable")
        k, values = k[keep][order], values[keep][order]
        _check_index(label, where, k)
        finite = np.isfinite(values).all(axis=1)
        if not finite.all():
            i = int(np.flatnonzero(~finite)[0])
            raise NonFiniteSampleError(
                f"{label}: topic {where}: non-finite value {values[i].tolist()} at sample index {k[i]}")
        out[name] = (k, values)
    return out


def _parse(label: Path, what: str, text: str) -> Any:
    from rcrid_nodes.controller import controller_from_json
    from rcrid_nodes.plan import Plan

    try:
        return Plan.from_json(text) if what == "plan" else controller_from_json(text)
    except ValueError as exc:
        if isinstance(exc, BagError):
            raise
        raise BagError(f"{label}: {what} in the bag: {exc}") from None


def _metadata(label: Path, what: str, topic: str | None, latched: dict[str, list[bytes]],
              given: Any) -> Any:
    """The plan or controller: the bag's (``topic``) or ``given``; both must agree."""
    from rcrid_nodes.controller import controller_to_json

    in_bag = None
    if topic and latched.get(topic):
        in_bag = _parse(label, what, _latched_text(label, {topic: (STRING, latched[topic])}, topic))
    if in_bag is None and given is None:
        option = "--plan" if what == "plan" else "--controller"
        where = (f"the bag has no message on {topic}" if topic
                 else f"the topic map sets {what}_topic: null")
        raise MissingTopicError(f"{label}: no {what}: {where}; give it as a file ({option} FILE)")
    if in_bag is None or given is None:
        return given if in_bag is None else in_bag
    text = (lambda v: v.to_json()) if what == "plan" else controller_to_json
    a, b = text(in_bag), text(given)
    if a != b:
        why = _what_differs(a, b) or "the texts differ"
        raise MetadataFileMismatchError(
            f"{label}: the {what} file differs from the {what} on {topic} ({why}): the bag "
            f"says which {what} ran; leave the file out or give the one of this run")
    return in_bag


def _check_sample_times(label: Path, tmap: TopicMap, plan: Any, controller: Any) -> None:
    """Map, plan and controller at one sample time (:func:`rcrid_nodes.lti.check_same_sample_time`)."""
    from rcrid_nodes.lti import check_same_sample_time

    try:
        check_same_sample_time(tmap.sample_time, tmap.source, plan.sample_time, "the plan")
        check_same_sample_time(tmap.sample_time, tmap.source, float(controller.dt), "the controller")
    except SampleTimeMismatchError as exc:
        raise SampleTimeMismatchError(f"{label}: {exc}") from None


def read_foreign_bag(
    path: str | os.PathLike[str],
    topic_map: TopicMap,
    *,
    plan: Any = None,
    controller: Any = None,
    allow_truncated: bool = False,
    planned_reference: bool = False,
) -> ExperimentRecord:
    """Read a bag recorded by any rig into an :class:`~rcrid_nodes.bag.ExperimentRecord`.

    Parameters
    ----------
    path : str or Path
        Bag directory (``metadata.yaml`` and its ``.mcap`` / ``.db3`` files), or one
        ``.mcap`` / ``.db3`` file.
    topic_map : TopicMap
        Where the roles are (:func:`rcrid_nodes.topic_map.load_topic_map`).
    plan : rcrid_nodes.plan.Plan, optional
        The plan the excitation ran; needed when the map names no ``plan_topic`` (or the
        bag has no message on it); must equal the bag's plan otherwise.
    controller : control.StateSpace, optional
        The controller that closed the loop; as ``plan``, for ``controller_topic``.
    allow_truncated : bool
        Cut every role to the common complete range (a run stopped early), with a
        :class:`~rcrid_nodes.errors.TruncatedBagWarning`, instead of raising.
    planned_reference : bool
        Return r1 / r2 as :class:`~rcrid_nodes.bag.PlannedSignal` (as ``read_bag``).

    Returns
    -------
    ExperimentRecord
        Plan, controller and the ``(N, n)`` signals, ``k = 0 .. N-1``; r1 / r2 are the
        plan's excitation (checked equal to the recorded ones where they are recorded).

    Raises
    ------
    UnsupportedBagError
        A storage, serialization or bag format ``rosbags`` cannot read (ROS 1 bags, other
        storage plugins).
    MissingTopicError, WrongMessageTypeError
        A topic of the map is not in the bag or has another type; no plan / controller.
    TopicMapError
        A field or ``select`` the messages do not have, a channel count other than the
        plan's axes.
    SampleTimeMismatchError
        The map's sample time is not the plan's or the controller's.
    StampJitterError, SampleIndexError
        A stamp further from its sample instant than the tolerance; a gap or a duplicate.
    NonFiniteSampleError, IndexRangeMismatchError, PlanMismatchError
        As for :func:`rcrid_nodes.bag.read_bag`.
    MetadataFileMismatchError
        A plan or controller file differs from the one the bag carries.

    """
    label = Path(path)
    reader = _open(label)
    try:
        conns = _connections(label, reader, topic_map)
        n_axes = int(getattr(plan, "n_axes", 2)) if plan is not None else None
        if n_axes is None:  # the bag's plan gives n: read it first
            latched_only = {t: cs for t, cs in conns.items()
                            if t in (topic_map.plan_topic, topic_map.controller_topic)}
            _, latched = _read_messages(label, reader, _no_roles(topic_map), latched_only, 0)
            plan = _metadata(label, "plan", topic_map.plan_topic, latched, None)
            n_axes = int(getattr(plan, "n_axes", 2))
        samples, latched = _read_messages(label, reader, topic_map, conns, n_axes)
    finally:
        reader.close()
    plan = _metadata(label, "plan", topic_map.plan_topic, latched, plan)
    controller = _metadata(label, "controller", topic_map.controller_topic, latched, controller)
    _check_sample_times(label, topic_map, plan, controller)
    total = int(plan.total_samples)
    indexed = _sample_index(label, topic_map, samples, total)
    names = {name: f"{spec.topic} ({name})" for name, spec in topic_map.roles.items()}
    n = _common_range(label, {names[r]: kv[0].size for r, kv in indexed.items()}, total, "",
                      allow_truncated)
    signals = {r: kv[1][:n] for r, kv in indexed.items()}
    excitation = PlannedExcitation(plan)
    for role, topic in _REFERENCE_TOPIC.items():
        if role in signals:
            why = excitation.mismatch(label, topic, 0, signals[role])
            if why:
                raise PlanMismatchError(_in_map_terms(why, names))
    try:
        _check_steady_state(label, plan, {by_role(r).name: signals[r] for r in ("y", "u")}, n)
    except PlanMismatchError as exc:
        raise type(exc)(_in_map_terms(str(exc), names)) from None
    fields: dict[str, Any] = {"y": signals["y"], "u": signals["u"]}
    for role, topic in _REFERENCE_TOPIC.items():
        planned = PlannedSignal(excitation, topic, n)
        fields[role] = planned if planned_reference else np.asarray(planned)
    for x in fields.values():
        if isinstance(x, np.ndarray):
            x.flags.writeable = False
    k = np.arange(n, dtype=np.int64)
    k.flags.writeable = False
    return ExperimentRecord(plan=plan, controller=controller, k=k, source=str(label), **fields)


def _in_map_terms(text: str, names: dict[str, str]) -> str:
    """A contract message of :mod:`rcrid_nodes.bag` with the bag's topics instead of rcrid's."""
    text = text.replace(f"the plan on {PLAN_TOPIC}", "the plan")
    for role, name in names.items():
        text = text.replace(by_role(role).name, name)
    return text


def _no_roles(tmap: TopicMap) -> TopicMap:
    """``tmap`` without sample roles (a pass that reads only the plan / controller topics)."""
    from dataclasses import replace

    return replace(tmap, roles={})
