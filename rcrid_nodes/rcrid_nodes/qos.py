"""The rig's QoS profiles as rclpy ``QoSProfile`` objects (docs/design.md).

Topic names, message types and which profile each topic uses are in the one table of
:mod:`rcrid_nodes.topics`; the policies of the profiles are in :data:`rcrid_nodes.topics.QOS`.
This module builds the rclpy profiles from there, so a publisher and its subscribers can
never disagree on reliability, depth or durability. The topic-name constants and the
dicts below are derived from the table and stay importable from here.
"""

from __future__ import annotations

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from rcrid_nodes import topics as _topics
from rcrid_nodes.errors import WrongMessageTypeError

_HISTORY = {"keep_last": HistoryPolicy.KEEP_LAST, "keep_all": HistoryPolicy.KEEP_ALL}
_RELIABILITY = {"reliable": ReliabilityPolicy.RELIABLE, "best_effort": ReliabilityPolicy.BEST_EFFORT}
_DURABILITY = {"transient_local": DurabilityPolicy.TRANSIENT_LOCAL, "volatile": DurabilityPolicy.VOLATILE}


def profile(name: str) -> QoSProfile:
    """The rclpy profile of a named QoS of :data:`rcrid_nodes.topics.QOS`.

    Raises
    ------
    KeyError
        If ``name`` is not a profile of the table.
    """
    spec = _topics.QOS[name]
    kwargs = {"depth": spec.depth} if spec.history == "keep_last" else {}
    return QoSProfile(
        history=_HISTORY[spec.history],
        reliability=_RELIABILITY[spec.reliability],
        durability=_DURABILITY[spec.durability],
        **kwargs,
    )


#: Sample streams: reliable, keep-last 5000 (2 s at 2.5 kHz), transient-local.  Deep enough
#: that a subscriber (the recorder) may lag by two seconds without losing a sample; the
#: recorder checks the sample index of every message, so a loss can never pass silently.
#:
#: Transient-local, not volatile (a deviation from docs/design.md): a publisher starts when
#: its *writer* has matched every reader, but Fast DDS matches the two sides of a pair
#: independently, and a volatile reader that matches the writer a moment later skips what
#: was sent before (seen here: the controller missing y[0] under load, a lockstep deadlock).
#: A transient-local reader fetches those first samples from the writer's history instead.
EXPERIMENT_QOS = profile("experiment")

#: Latched descriptions (plan, controller, results): the last message reaches late joiners.
LATCHED_QOS = profile("latched")

#: Status / diagnostics: reliable, shallow, volatile.
STATUS_QOS = profile("status")

#: Readers that only listen (recorder, identification node, anything replayed to) keep
#: every sample: a keep-last reader that falls more than its depth behind (a stalled
#: process, a replay at full speed) has its oldest samples overwritten, acknowledged and
#: gone (measured: 40002 messages at full speed to a reader stalled 1.5 s, 14 % lost); a
#: keep-all reader is never overwritten, the reliable writer resends what it refused.
#: History is not part of QoS compatibility, so these readers match the same writers.
LISTENER_QOS = profile("listener")

TOPIC_CLOCK = _topics.by_role("clock").name
TOPIC_Y = _topics.by_role("y").name
TOPIC_U = _topics.by_role("u").name
TOPIC_R1 = _topics.by_role("r1").name
TOPIC_R2 = _topics.by_role("r2").name
TOPIC_PLAN = _topics.by_role("plan").name
TOPIC_CEXP = _topics.by_role("controller").name
TOPIC_STATUS = _topics.by_role("status").name
TOPIC_STAGE_BLOCK = _topics.by_role("stage_block").name
TOPIC_EXCITATION_BLOCK = _topics.by_role("excitation_block").name

#: One message per sample on these topics (index k from the stamp): y, u, r1, r2 (the rig
#: publishes y and u; r1 and r2 only in bags of the per-sample rig).
SAMPLE_TOPICS: tuple[str, ...] = tuple(t.name for t in _topics.SAMPLES)

#: Every topic the recorder writes: name -> ROS type name.
RECORDED_TOPICS: dict[str, str] = {t.name: t.msgtype for t in _topics.RECORDED}

#: QoS each topic of the rig is published with (written to a bag's offered_qos_profiles).
TOPIC_QOS: dict[str, QoSProfile] = {t.name: profile(t.qos) for t in _topics.TOPICS}

#: QoS a listening reader subscribes each topic with.
READER_QOS: dict[str, QoSProfile] = {
    t.name: (LATCHED_QOS if t.is_latched else LISTENER_QOS) for t in _topics.TOPICS
}


def message_class(type_name: str) -> type:
    """Python message class of a ROS type name such as ``geometry_msgs/msg/PointStamped``.

    Raises
    ------
    rcrid_nodes.errors.WrongMessageTypeError
        If the name is not ``pkg/msg/Type`` or the package is not importable.
    """
    import importlib

    parts = type_name.split("/")
    if len(parts) != 3 or parts[1] != "msg":
        raise WrongMessageTypeError(f"message type {type_name!r} is not of the form pkg/msg/Type")
    try:
        module = importlib.import_module(f"{parts[0]}.msg")
        return getattr(module, parts[2])
    except (ImportError, AttributeError) as exc:
        raise WrongMessageTypeError(f"message type {type_name!r} not available: {exc}") from exc
