"""The rig's sample messages of one plan: a JointState layout per sample topic.

docs/any_stage.md, "Messages of the rig": every sample topic carries
``sensor_msgs/msg/JointState``, one message per sample, ``name`` = the plan's axes,
``/stage/y`` and ``/excitation/r2`` in ``position``, ``/stage/u`` and ``/excitation/r1`` in
``effort``, ``header.stamp = k * Ts`` with the plan's ``Ts``. For one plan every message of a
topic has the same layout (:class:`rcrid_nodes.cdr.JointStateLayout`), so the nodes, the
collector and the recorder build the four layouts once, from the plan, with
:class:`SampleCodecs`.
"""

from __future__ import annotations

from typing import Any

from rcrid_nodes.cdr import JointStateLayout, sample_time_ns

#: Sample topic -> (ExperimentRecord field, JointState array holding the values).
SAMPLE_FIELDS: dict[str, tuple[str, str]] = {
    "/stage/y": ("y", "position"),
    "/stage/u": ("u", "effort"),
    "/excitation/r1": ("r1", "effort"),
    "/excitation/r2": ("r2", "position"),
}


class SampleCodecs:
    """The JointState layouts of a plan's four sample topics.

    Parameters
    ----------
    plan : rcrid_nodes.plan.Plan
        Gives the axes (``name`` of every message) and the sample time (the stamps).

    Attributes
    ----------
    y, u, r1, r2 : rcrid_nodes.cdr.JointStateLayout
        Layout of ``/stage/y``, ``/stage/u``, ``/excitation/r1``, ``/excitation/r2``.
    by_topic : dict of str to JointStateLayout
        The same, by topic name.
    sample_time_ns : int
        The plan's ``Ts`` in whole nanoseconds (the stamp grid).

    Raises
    ------
    rcrid_nodes.errors.CdrError
        If the plan's sample time is not a whole number of nanoseconds.

    Examples
    --------
    ``codecs.y.encode(k, y)`` -> bytes; ``codecs.u.decode(raw)`` -> ``(k, values)``.
    """

    def __init__(self, plan: Any) -> None:
        self.sample_time_ns = sample_time_ns(plan.sample_time)
        axes = tuple(plan.axes)
        self.by_topic: dict[str, JointStateLayout] = {
            topic: JointStateLayout(axes, field, self.sample_time_ns)
            for topic, (_record_field, field) in SAMPLE_FIELDS.items()
        }
        self.y = self.by_topic["/stage/y"]
        self.u = self.by_topic["/stage/u"]
        self.r1 = self.by_topic["/excitation/r1"]
        self.r2 = self.by_topic["/excitation/r2"]
