"""The rig's messages of one plan: a JointState layout per sample topic, the block codec.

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

from rcrid_nodes.cdr import BlockCodec, JointStateLayout, sample_time_ns
from rcrid_nodes.topics import SAMPLES, block_samples


class SampleCodecs:
    """The JointState layouts of a plan's four sample topics.

    Parameters
    ----------
    plan : rcrid_nodes.plan.Plan
        Gives the axes (``name`` of every message) and the sample time (the stamps).

    Attributes
    ----------
    y, u, r1, r2 : rcrid_nodes.cdr.JointStateLayout
        Layout of ``/stage/y``, ``/stage/u``, ``/excitation/r1``, ``/excitation/r2``
        (topic, field: :data:`rcrid_nodes.topics.SAMPLES`).
    by_topic : dict of str to JointStateLayout
        The same, by topic name.
    sample_time_ns : int
        The plan's ``Ts`` in whole nanoseconds (the stamp grid).
    block : rcrid_nodes.cdr.BlockCodec
        Encoder / decoder of ``/stage/block`` and ``/excitation/block`` (the plan's axes).
    block_samples : int
        Samples per block B (:func:`rcrid_nodes.topics.block_samples` of the plan's ``Ts``).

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
        by_role = {t.role: JointStateLayout(axes, t.field, self.sample_time_ns) for t in SAMPLES}
        self.by_topic: dict[str, JointStateLayout] = {t.name: by_role[t.role] for t in SAMPLES}
        self.y, self.u, self.r1, self.r2 = (by_role[r] for r in ("y", "u", "r1", "r2"))
        self.block = BlockCodec(axes, self.sample_time_ns)
        self.block_samples = block_samples(plan.sample_time)
