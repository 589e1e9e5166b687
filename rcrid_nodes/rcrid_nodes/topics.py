"""The rig's topics: names, roles, message types, JointState fields and QoS, in one table.

Every node, the recorder, the bag writer and reader, the collector and the experiment
runner take topic names, types and QoS from :data:`TOPICS`, so a publisher and its
subscribers cannot disagree (docs/any_stage.md, "Messages of the rig"; docs/design.md,
"Topics"). This module needs no ROS installation: :mod:`rcrid_nodes.qos` builds the rclpy
profiles from :data:`QOS`, :mod:`rcrid_nodes.bag_writer` the rosbag2 ``metadata.yaml`` ones.

======================  ================  ====================================  =========  ==========
topic                   role              type                                  field      QoS
======================  ================  ====================================  =========  ==========
``/clock``              clock             ``rosgraph_msgs/msg/Clock``                      experiment
``/stage/y``            y                 ``sensor_msgs/msg/JointState``        position   experiment
``/stage/u``            u                 ``sensor_msgs/msg/JointState``        effort     experiment
``/excitation/r1``      r1                ``sensor_msgs/msg/JointState``        effort     experiment
``/excitation/r2``      r2                ``sensor_msgs/msg/JointState``        position   experiment
``/stage/block``        stage_block       ``trajectory_msgs/msg/JointTrajectory``  y, u    experiment
``/excitation/block``   excitation_block  ``trajectory_msgs/msg/JointTrajectory``  r2, r1  experiment
``/experiment/plan``    plan              ``std_msgs/msg/String``                          latched
``/controller/cexp``    controller        ``std_msgs/msg/String``                          latched
``/recorder/status``    status            ``diagnostic_msgs/msg/...Array``                 status
======================  ================  ====================================  =========  ==========

The loop runs per sample: ``/stage/y`` (plant -> controller) and ``/stage/u`` (controller ->
plant), one JointState per sample with ``name`` = the plan's axes, not recorded. Everything
else moves in blocks of :func:`block_samples` samples (0.1 s): the excitation publishes
``/excitation/block`` ahead of the loop (``positions`` = r2, ``effort`` = r1), the
controller ``/stage/block`` behind it (``positions`` = y, ``effort`` = u); point ``i`` of a
block stamped ``k0 * Ts`` is sample ``k0 + i`` (:class:`rcrid_nodes.cdr.BlockLayout`). The
recorder writes the two block topics, the plan and the controller (:data:`RECORDED`);
``/clock`` is published once per block for ``use_sim_time`` listeners and not recorded.

Bags of the per-sample rig (issue 11, :data:`SAMPLE_BAG`) carry the four sample topics
(roles ``y, u, r1, r2``, the fields of :class:`rcrid_nodes.record.ExperimentRecord`) and
``/clock``; bags written before JointState carry PointStamped (y, r2) and Vector3Stamped
(u, r1) with the two axes ``x, y`` (:attr:`Topic.legacy_type`). The bag reader reads all
three kinds into the same record.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = [
    "CLOCK",
    "DIAGNOSTIC_ARRAY",
    "BLOCKS",
    "BLOCK_DURATION",
    "BLOCK_TOPICS",
    "JOINT_STATE",
    "JOINT_TRAJECTORY",
    "POINT_STAMPED",
    "QOS",
    "RECORDED",
    "SAMPLE_BAG",
    "SAMPLE_ROLES",
    "SAMPLES",
    "STRING",
    "TOPICS",
    "VECTOR3_STAMPED",
    "QosSpec",
    "Topic",
    "block_samples",
    "by_name",
    "by_role",
]

JOINT_STATE = "sensor_msgs/msg/JointState"
JOINT_TRAJECTORY = "trajectory_msgs/msg/JointTrajectory"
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
    carries : tuple of str
        A block topic: the sample roles in ``positions`` and in ``effort`` (empty else).

    """

    name: str
    role: str
    msgtype: str
    field: str | None = None
    qos: str = "experiment"
    legacy_type: str | None = None
    recorded: bool = True
    carries: tuple[str, ...] = ()

    @property
    def is_sample(self) -> bool:
        """True for the four sample topics (one message per sample index)."""
        return self.role in SAMPLE_ROLES

    @property
    def is_block(self) -> bool:
        """True for the two block topics (one message per block of samples)."""
        return bool(self.carries)

    @property
    def is_latched(self) -> bool:
        """True for the latched description topics (plan, controller)."""
        return self.qos == "latched"


#: Roles of the sample topics, in the order of :class:`~rcrid_nodes.record.ExperimentRecord`.
SAMPLE_ROLES: tuple[str, ...] = ("y", "u", "r1", "r2")

#: Every topic of the rig, in the channel order of the bags rcrid writes.
TOPICS: tuple[Topic, ...] = (
    Topic("/clock", "clock", CLOCK, recorded=False),
    Topic("/stage/y", "y", JOINT_STATE, "position", legacy_type=POINT_STAMPED, recorded=False),
    Topic("/stage/u", "u", JOINT_STATE, "effort", legacy_type=VECTOR3_STAMPED, recorded=False),
    Topic("/excitation/r1", "r1", JOINT_STATE, "effort", legacy_type=VECTOR3_STAMPED,
          recorded=False),
    Topic("/excitation/r2", "r2", JOINT_STATE, "position", legacy_type=POINT_STAMPED,
          recorded=False),
    Topic("/stage/block", "stage_block", JOINT_TRAJECTORY, carries=("y", "u")),
    Topic("/excitation/block", "excitation_block", JOINT_TRAJECTORY, carries=("r2", "r1")),
    Topic("/experiment/plan", "plan", STRING, qos="latched"),
    Topic("/controller/cexp", "controller", STRING, qos="latched"),
    Topic("/recorder/status", "status", DIAGNOSTIC_ARRAY, qos="status", recorded=False),
)

#: The topics the recorder writes, in bag channel order: the two blocks, plan, controller.
RECORDED: tuple[Topic, ...] = tuple(t for t in TOPICS if t.recorded)

#: The two block topics (:attr:`Topic.carries`), in bag channel order.
BLOCKS: tuple[Topic, ...] = tuple(t for t in TOPICS if t.is_block)

#: The topics of a bag of the per-sample rig (issue 11), in its channel order: the clock,
#: the four sample topics, plan and controller (what :func:`rcrid_nodes.bag.write_record`
#: writes without ``blocks``).
SAMPLE_BAG: tuple[Topic, ...] = tuple(
    t for t in TOPICS if t.role in ("clock", "y", "u", "r1", "r2", "plan", "controller"))

#: Sim time one block spans [s]: B = 250 samples at 2.5 kHz (:func:`block_samples`).
BLOCK_DURATION = 0.1


def block_samples(sample_time: float) -> int:
    """Samples per block at ``sample_time``: :data:`BLOCK_DURATION` of sim time, at least 1.

    The one place the block length B is set; the excitation and the controller publish
    blocks of B samples (the last block of a plan may be shorter), every reader takes the
    length from each message.

    Examples
    --------
    >>> block_samples(4e-4), block_samples(1e-3), block_samples(0.1)
    (250, 100, 1)
    """
    return max(1, int(round(BLOCK_DURATION / float(sample_time))))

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

#: Block topic -> the sample topics of its ``positions`` and ``effort``
#: (:attr:`Topic.carries`): ``/stage/block`` y, u; ``/excitation/block`` r2, r1.
BLOCK_TOPICS: dict[str, tuple[str, str]] = {
    t.name: tuple(_BY_ROLE[r].name for r in t.carries) for t in BLOCKS}  # type: ignore[misc]
