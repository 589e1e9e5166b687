"""The rig's topics: names, roles, message types, JointState fields and QoS, in one table.

Every node, the recorder, the bag writer and reader, the collector and the experiment
runner take topic names, types and QoS from :data:`TOPICS`, so a publisher and its
subscribers cannot disagree (docs/any_stage.md, "Messages of the rig"; docs/design.md,
"Topics"). This module needs no ROS installation: :mod:`rcrid_nodes.qos` builds the rclpy
profiles from :data:`QOS`, :mod:`rcrid_nodes.bag_writer` the rosbag2 ``metadata.yaml`` ones.

=====================  ==========  ===============================  =========  =========
topic                  role        type                             field      QoS
=====================  ==========  ===============================  =========  =========
``/clock``             clock       ``rosgraph_msgs/msg/Clock``                 experiment
``/stage/y``           y           ``sensor_msgs/msg/JointState``   position   experiment
``/stage/u``           u           ``sensor_msgs/msg/JointState``   effort     experiment
``/excitation/r1``     r1          ``sensor_msgs/msg/JointState``   effort     experiment
``/excitation/r2``     r2          ``sensor_msgs/msg/JointState``   position   experiment
``/experiment/plan``   plan        ``std_msgs/msg/String``                     latched
``/controller/cexp``   controller  ``std_msgs/msg/String``                     latched
``/recorder/status``   status      ``diagnostic_msgs/msg/...Array``            status
=====================  ==========  ===============================  =========  =========

The sample topics (roles ``y, u, r1, r2``, the fields of
:class:`rcrid_nodes.record.ExperimentRecord`) carry one JointState per sample with
``name`` = the plan's axes; bags written before JointState carry PointStamped (y, r2) and
Vector3Stamped (u, r1) with the two axes ``x, y`` (:attr:`Topic.legacy_type`).
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = [
    "CLOCK",
    "DIAGNOSTIC_ARRAY",
    "JOINT_STATE",
    "POINT_STAMPED",
    "QOS",
    "RECORDED",
    "SAMPLE_ROLES",
    "SAMPLES",
    "STRING",
    "TOPICS",
    "VECTOR3_STAMPED",
    "QosSpec",
    "Topic",
    "by_name",
    "by_role",
]

JOINT_STATE = "sensor_msgs/msg/JointState"
POINT_STAMPED = "geometry_msgs/msg/PointStamped"
VECTOR3_STAMPED = "geometry_msgs/msg/Vector3Stamped"
CLOCK = "rosgraph_msgs/msg/Clock"
STRING = "std_msgs/msg/String"
DIAGNOSTIC_ARRAY = "diagnostic_msgs/msg/DiagnosticArray"


@dataclass(frozen=True)
class QosSpec:
    """A QoS profile as plain data (rosbag2 spelling of the policies).

    Attributes
    ----------
    history : {"keep_last", "keep_all"}
        History policy.
    depth : int
        History depth (0 for ``keep_all``).
    reliability : {"reliable", "best_effort"}
        Reliability policy.
    durability : {"transient_local", "volatile"}
        Durability policy.

    """

    history: str
    depth: int
    reliability: str
    durability: str


#: The named QoS profiles of the rig (built as rclpy profiles by :mod:`rcrid_nodes.qos`).
#:
#: - ``experiment``: sample streams; keep-last 5000 (2 s at 2.5 kHz) so the recorder may lag
#:   two seconds without a loss (it checks every sample index, so a loss cannot pass
#:   silently); transient-local so a reader matched a moment after the writer still gets
#:   the first samples (see :data:`rcrid_nodes.qos.EXPERIMENT_QOS`).
#: - ``latched``: plan, controller, results: the last message reaches late joiners.
#: - ``status``: status and diagnostics: shallow, volatile.
#: - ``listener``: readers that only listen keep every sample (never overwritten).
QOS: dict[str, QosSpec] = {
    "experiment": QosSpec("keep_last", 5000, "reliable", "transient_local"),
    "latched": QosSpec("keep_last", 1, "reliable", "transient_local"),
    "status": QosSpec("keep_last", 10, "reliable", "volatile"),
    "listener": QosSpec("keep_all", 0, "reliable", "transient_local"),
}


@dataclass(frozen=True)
class Topic:
    """One topic of the rig.

    Attributes
    ----------
    name : str
        Topic name, e.g. ``"/stage/y"``.
    role : str
        What it carries: ``y, u, r1, r2`` (the samples), ``clock``, ``plan``,
        ``controller``, ``status``.
    msgtype : str
        ROS 2 message type the rig publishes.
    field : str or None
        The JointState array of a sample topic (``"position"`` or ``"effort"``), else None.
    qos : str
        Name of its QoS profile in :data:`QOS` (what it is published with).
    legacy_type : str or None
        Type of a sample topic in bags written before JointState (two axes ``x, y``).
    recorded : bool
        Whether the recorder writes it to the bag.

    """

    name: str
    role: str
    msgtype: str
    field: str | None = None
    qos: str = "experiment"
    legacy_type: str | None = None
    recorded: bool = True

    @property
    def is_sample(self) -> bool:
        """True for the four sample topics (one message per sample index)."""
        return self.role in SAMPLE_ROLES

    @property
    def is_latched(self) -> bool:
        """True for the latched description topics (plan, controller)."""
        return self.qos == "latched"


#: Roles of the sample topics, in the order of :class:`~rcrid_nodes.record.ExperimentRecord`.
SAMPLE_ROLES: tuple[str, ...] = ("y", "u", "r1", "r2")

#: Every topic of the rig, in the channel order of the bags rcrid writes.
TOPICS: tuple[Topic, ...] = (
    Topic("/clock", "clock", CLOCK),
    Topic("/stage/y", "y", JOINT_STATE, "position", legacy_type=POINT_STAMPED),
    Topic("/stage/u", "u", JOINT_STATE, "effort", legacy_type=VECTOR3_STAMPED),
    Topic("/excitation/r1", "r1", JOINT_STATE, "effort", legacy_type=VECTOR3_STAMPED),
    Topic("/excitation/r2", "r2", JOINT_STATE, "position", legacy_type=POINT_STAMPED),
    Topic("/experiment/plan", "plan", STRING, qos="latched"),
    Topic("/controller/cexp", "controller", STRING, qos="latched"),
    Topic("/recorder/status", "status", DIAGNOSTIC_ARRAY, qos="status", recorded=False),
)

#: The topics the recorder writes, in bag channel order.
RECORDED: tuple[Topic, ...] = tuple(t for t in TOPICS if t.recorded)

_BY_ROLE = {t.role: t for t in TOPICS}
_BY_NAME = {t.name: t for t in TOPICS}
assert len(_BY_ROLE) == len(_BY_NAME) == len(TOPICS)


def by_role(role: str) -> Topic:
    """The topic of a role (``"y"``, ``"plan"``, ...); KeyError for an unknown role."""
    return _BY_ROLE[role]


def by_name(name: str) -> Topic:
    """The topic of a name (``"/stage/y"``, ...); KeyError for a topic not of the rig."""
    return _BY_NAME[name]

#: The four sample topics, in the order of :data:`SAMPLE_ROLES` (y, u, r1, r2).
SAMPLES: tuple[Topic, ...] = tuple(_BY_ROLE[r] for r in SAMPLE_ROLES)
