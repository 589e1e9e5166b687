"""Topic maps: which topic, message type and field of a foreign bag holds y, u, r1 and r2.

A bag recorded with ``ros2 bag record`` on another rig has its own topic names, message
types and time stamps. A topic map (YAML, read by :func:`load_topic_map`) says, per role of
the recording contract (``y`` the measured outputs, ``u`` the plant inputs, ``r1`` / ``r2``
the force / position references of the excitation, paper Fig. 1 and eq. (1)), where the
``n`` channels are, and how the sample index ``k`` of each message is recovered. The
format, with a worked example, is in ``docs/your_own_stage.md`` (README, "Your own stage")::

    sample_time: 0.0002                 # Ts [s], must equal the plan's
    index: {method: stamp, tolerance: 0.25, t0: first}
    roles:
      y: {topic: /joint_states, type: sensor_msgs/msg/JointState, field: position,
          select: [stage_x, stage_y]}
      u: {topic: /effort_controller/commands, type: std_msgs/msg/Float64MultiArray,
          field: data, index: {method: log_time}}
    plan_topic: /experiment/plan        # std_msgs/String with the plan's JSON (the default)
    controller_topic: /controller/cexp  # std_msgs/String with the controller's JSON (default)

:mod:`rcrid_nodes.foreign_bag` reads a bag through a map. This module only parses and
validates the map; nothing in it depends on the bag.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rcrid_nodes import schema
from rcrid_nodes.config_io import load_yaml_file, parse_yaml_text, short_repr
from rcrid_nodes.errors import SampleTimeError, TopicMapError
from rcrid_nodes.lti import check_sample_time
from rcrid_nodes.topics import SAMPLE_ROLES, by_role

__all__ = [
    "INDEX_METHODS",
    "ROLES",
    "IndexSpec",
    "RoleSpec",
    "TopicMap",
    "load_topic_map",
    "topic_map_from_dict",
    "topic_map_from_text",
]

#: Roles of the recording contract; ``y`` and ``u`` are required, ``r1`` / ``r2`` optional
#: (the plan gives them).
ROLES = SAMPLE_ROLES
REQUIRED_ROLES = ("y", "u")
#: How the sample index of a message is recovered.
INDEX_METHODS = ("stamp", "counter", "log_time")
#: Default tolerance [fraction of Ts] of ``stamp``: a stamp within 0.25 Ts of ``t0 + k Ts``.
DEFAULT_STAMP_TOLERANCE = 0.25
#: Default tolerance of ``log_time``: receive times are only nearest-sample (0.5 Ts is the
#: loosest that still defines ``k``; gaps and duplicates are then what is refused).
DEFAULT_LOG_TIME_TOLERANCE = 0.5
#: Default ``plan_topic`` / ``controller_topic``: rcrid's rig's.
PLAN_TOPIC, CONTROLLER_TOPIC = by_role("plan").name, by_role("controller").name
#: Largest accepted topic map file [bytes].
MAX_TOPIC_MAP_BYTES = 100_000

_TOP_KEYS = {"sample_time", "index", "roles", "plan_topic", "controller_topic"}
_ROLE_KEYS = {"topic", "type", "field", "select", "index"}
_INDEX_KEYS = {"stamp": {"method", "tolerance", "t0"}, "log_time": {"method", "tolerance", "t0"},
               "counter": {"method", "field", "start"}}
_NAME = r"[A-Za-z_][A-Za-z0-9_]*"
_PATH_RE = re.compile(rf"^{_NAME}(\[[0-9]+\])?(\.{_NAME}(\[[0-9]+\])?)*$")
_BRACES_RE = re.compile(rf"^(?P<head>({_NAME}\.)*)\{{(?P<alts>[^{{}}]*)\}}$")
_TYPE_RE = re.compile(rf"^({_NAME})/(msg/)?({_NAME})$")
_TOPIC_RE = re.compile(r"^/[A-Za-z0-9_~/]*[A-Za-z0-9_]$")


@dataclass(frozen=True)
class IndexSpec:
    """How the sample index ``k`` of a message is recovered.

    Attributes
    ----------
    method : str
        ``"stamp"``: ``k = round((header.stamp - t0) / Ts)``; ``"log_time"``: the same with
        the bag's receive time (for headerless types); ``"counter"``: ``k = field - start``.
    tolerance : float
        ``stamp`` / ``log_time``: largest accepted ``|(t - t0) / Ts - k|`` (fraction of Ts,
        in ``(0, 0.5]``).
    t0 : float or None
        ``stamp`` / ``log_time``: time of sample 0 [s]; ``None`` = the earliest first
        message of the roles that share the method.
    field : str or None
        ``counter``: path of the integer field holding the counter (e.g. ``header.seq``,
        ``data[0]``).
    start : int
        ``counter``: value of the counter at sample 0.

    """

    method: str
    tolerance: float = DEFAULT_STAMP_TOLERANCE
    t0: float | None = None
    field: str | None = None
    start: int = 0


@dataclass(frozen=True)
class RoleSpec:
    """Where one role's ``n`` channels are.

    Attributes
    ----------
    role : str
        ``y``, ``u``, ``r1`` or ``r2``.
    topic : str
        Topic name in the bag.
    msgtype : str
        Message type, ``pkg/msg/Name``.
    fields : tuple of str
        One path to a sequence field (``position``, ``data``) when ``array`` is true, else
        one path to a scalar field per channel (``point.x``, ``point.y``).
    array : bool
        ``fields[0]`` is a sequence; ``select`` chooses and orders its elements.
    select : tuple of (str or int), or None
        Names (matched against the message's ``name`` list, as in
        ``sensor_msgs/msg/JointState``) or element indices; ``None`` takes every element.
    index : IndexSpec
        How the sample index of this role's messages is recovered.

    """

    role: str
    topic: str
    msgtype: str
    fields: tuple[str, ...]
    array: bool
    select: tuple[str | int, ...] | None
    index: IndexSpec


@dataclass(frozen=True)
class TopicMap:
    """A validated topic map (module docstring).

    Attributes
    ----------
    sample_time : float
        Ts [s].
    roles : dict of str to RoleSpec
        ``y`` and ``u``, and ``r1`` / ``r2`` when recorded.
    plan_topic, controller_topic : str or None
        ``std_msgs/msg/String`` topics with the plan's / controller's JSON, used when the
        bag has them; default rcrid's ``/experiment/plan`` and ``/controller/cexp``,
        ``None`` (``null`` in the file) not to look for them.
    source : str
        Where the map came from, for messages.

    """

    sample_time: float
    roles: dict[str, RoleSpec]
    plan_topic: str | None = PLAN_TOPIC
    controller_topic: str | None = CONTROLLER_TOPIC
    source: str = "topic map"

    @property
    def topics(self) -> tuple[str, ...]:
        """Every topic the map reads (sample roles, then plan and controller), once each."""
        names = [r.topic for r in self.roles.values()]
        names += [t for t in (self.plan_topic, self.controller_topic) if t]
        return tuple(dict.fromkeys(names))


def _fail(where: str, msg: str) -> TopicMapError:
    return TopicMapError(f"{where}: {msg}")


def _check_keys(d: Any, allowed: set[str], where: str, required: tuple[str, ...] = ()) -> dict:
    return schema.mapping(d, where, TopicMapError, allowed, required)


def _number(value: Any, where: str, lo: float, hi: float, lo_open: bool = True) -> float:
    return schema.number(value, where, TopicMapError, lo, hi, lo_open=lo_open)


def _path(value: Any, where: str) -> str:
    if not isinstance(value, str) or not _PATH_RE.match(value):
        raise _fail(where, f"must be a field path like 'position', 'point.x' or 'data[0]', "
                           f"got {short_repr(value)}")
    return value


def _index(d: Any, where: str) -> IndexSpec:
    if isinstance(d, str):
        d = {"method": d}
    if not isinstance(d, dict):
        raise _fail(where, f"must be a method name {list(INDEX_METHODS)} or a mapping, got "
                           f"{short_repr(d)}")
    method = d.get("method")
    if method not in INDEX_METHODS:
        raise _fail(f"{where}.method", f"must be one of {list(INDEX_METHODS)}, got {short_repr(method)}")
    _check_keys(d, _INDEX_KEYS[method], where, ("field",) if method == "counter" else ())
    if method == "counter":
        start = d.get("start", 0)
        if isinstance(start, bool) or not isinstance(start, int):
            raise _fail(f"{where}.start", f"must be an integer, got {short_repr(start)}")
        return IndexSpec(method, field=_path(d["field"], f"{where}.field"), start=start)
    default = DEFAULT_STAMP_TOLERANCE if method == "stamp" else DEFAULT_LOG_TIME_TOLERANCE
    tolerance = _number(d.get("tolerance", default), f"{where}.tolerance", 0.0, 0.5)
    t0 = d.get("t0", "first")
    if t0 != "first":
        t0 = _number(t0, f"{where}.t0", 0.0, 1e10, lo_open=False)
    return IndexSpec(method, tolerance=tolerance, t0=None if t0 == "first" else t0)


def _fields(value: Any, where: str) -> tuple[tuple[str, ...], bool]:
    """``(paths, array)`` of a ``field`` entry: ``position``, ``point.{x,y}`` or a list."""
    if isinstance(value, list):
        if not value:
            raise _fail(where, "must name at least one field")
        return tuple(_path(v, f"{where}[{i}]") for i, v in enumerate(value)), False
    if isinstance(value, str) and (m := _BRACES_RE.match(value)):
        alts = [a.strip() for a in m["alts"].split(",")]
        return tuple(_path(m["head"] + a, where) for a in alts), False
    return (_path(value, where),), True


def _select(value: Any, where: str) -> tuple[str | int, ...]:
    if not isinstance(value, list) or not value:
        raise _fail(where, f"must be a non-empty list of names or indices, got {short_repr(value)}")
    if all(isinstance(v, str) for v in value):
        pass
    elif all(isinstance(v, int) and not isinstance(v, bool) and v >= 0 for v in value):
        pass
    else:
        raise _fail(where, f"must be all names (strings) or all indices (integers >= 0), got "
                           f"{short_repr(value)}")
    if len(set(value)) != len(value):
        raise _fail(where, f"names a channel twice: {short_repr(value)}")
    return tuple(value)


def _type(value: Any, where: str) -> str:
    m = _TYPE_RE.match(value) if isinstance(value, str) else None
    if not m:
        raise _fail(where, f"must be a message type like 'sensor_msgs/msg/JointState', got "
                           f"{short_repr(value)}")
    return f"{m[1]}/msg/{m[3]}"


def _topic(value: Any, where: str) -> str:
    if not isinstance(value, str) or not _TOPIC_RE.match(value) or "//" in value:
        raise _fail(where, f"must be an absolute topic name like '/joint_states', got {short_repr(value)}")
    return value


def _role(name: str, d: Any, default_index: IndexSpec | None, where: str) -> RoleSpec:
    d = _check_keys(d, _ROLE_KEYS, where, ("topic", "type", "field"))
    fields, array = _fields(d["field"], f"{where}.field")
    select = None
    if "select" in d:
        if not array:
            raise _fail(f"{where}.select", "only for a sequence field (e.g. field: position); "
                                           f"{short_repr(d['field'])} names one field per channel")
        select = _select(d["select"], f"{where}.select")
    if "index" in d:
        index = _index(d["index"], f"{where}.index")
    elif default_index is not None:
        index = default_index
    else:
        raise _fail(where, "no 'index' (give one at the top level or for the role)")
    return RoleSpec(name, _topic(d["topic"], f"{where}.topic"), _type(d["type"], f"{where}.type"),
                    fields, array, select, index)


def topic_map_from_dict(d: Any, source: str = "topic map") -> TopicMap:
    """Validate a topic map mapping (see the module docstring for the format).

    Parameters
    ----------
    d : dict
        The parsed YAML document.
    source : str
        How messages name the map (its file).

    Returns
    -------
    TopicMap
        The validated map.

    Raises
    ------
    TopicMapError
        Unknown or missing keys, a role other than y, u, r1, r2, a malformed topic, type,
        field path, select list or index specification; every message names the key.

    """
    d = _check_keys(d, _TOP_KEYS, source, ("sample_time", "roles"))
    try:
        sample_time = check_sample_time(d["sample_time"], f"{source}: sample_time")
    except SampleTimeError as exc:
        raise TopicMapError(str(exc)) from None
    default_index = _index(d["index"], f"{source}: index") if "index" in d else None
    roles_d = _check_keys(d["roles"], set(ROLES), f"{source}: roles", REQUIRED_ROLES)
    roles = {name: _role(name, roles_d[name], default_index, f"{source}: roles.{name}")
             for name in ROLES if name in roles_d}
    extra = {}
    for key in ("plan_topic", "controller_topic"):
        if key in d:  # null: the bag's copy is not looked for
            extra[key] = None if d[key] is None else _topic(d[key], f"{source}: {key}")
    return TopicMap(sample_time, roles, source=source, **extra)


def topic_map_from_text(text: str, source: str = "topic map") -> TopicMap:
    """Parse and validate a topic map from YAML text (:func:`topic_map_from_dict`)."""
    return topic_map_from_dict(
        parse_yaml_text(text, TopicMapError, source, MAX_TOPIC_MAP_BYTES, "MAX_TOPIC_MAP_BYTES"), source)


def load_topic_map(path: str | Path) -> TopicMap:
    """Read and validate a topic map file.

    Parameters
    ----------
    path : str or Path
        YAML (or JSON) file, at most :data:`MAX_TOPIC_MAP_BYTES`.

    Returns
    -------
    TopicMap
        The validated map.

    Raises
    ------
    TopicMapError
        The file is missing, too large, not valid YAML, or not a valid map (the key named).

    """
    p = Path(path)
    d = load_yaml_file(p, TopicMapError, "topic map", MAX_TOPIC_MAP_BYTES, "MAX_TOPIC_MAP_BYTES")
    return topic_map_from_dict(d, source=f"topic map {p}")
