"""Live experiment samples into an ExperimentRecord: the identification node's library half.

:class:`SampleCollector` takes the serialized messages of a run (``raw=True`` subscriptions
or a bag) one at a time, stores every sample by its index ``k`` into arrays preallocated
from the plan (``total_samples``), and checks the recording contract as it goes: the index
of each sample topic runs 0, 1, ..., N-1 with nothing missing, duplicated or beyond the
plan. The samples come in the rig's blocks (``/stage/block``: y and u, ``/excitation/block``:
r2 and r1, ``trajectory_msgs/JointTrajectory``, :class:`rcrid_nodes.cdr.BlockCodec`) or one
``sensor_msgs/JointState`` per sample (:class:`rcrid_nodes.rig_messages.SampleCodecs`), with
the plan's axes and ``Ts``; messages that come before the plan are kept and decoded once
it is there. Once every sample of the plan and the
controller have arrived it builds the same :class:`~rcrid_nodes.record.ExperimentRecord` that
:func:`rcrid_nodes.bag.read_bag` returns for the bag of the run, so the live and the
offline results come from identical inputs.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from rcrid_nodes.cdr import decode_string
from rcrid_nodes.errors import CdrError, NonFiniteSampleError, RcridError, SampleIndexError
from rcrid_nodes.plan import Plan
from rcrid_nodes.rig_messages import SampleCodecs
from rcrid_nodes.topics import BLOCK_TOPICS, SAMPLES, by_role

#: Sample topics -> ExperimentRecord field (:data:`rcrid_nodes.topics.SAMPLES`).
SAMPLE_FIELDS: dict[str, str] = {t.name: t.role for t in SAMPLES}
PLAN_TOPIC = by_role("plan").name
CONTROLLER_TOPIC = by_role("controller").name

#: Messages kept while waiting for the plan (the latched plan normally comes first).
MAX_PENDING = 200_000


class CollectorError(RcridError):
    """The live stream breaks the recording contract; the message names topic and index."""


@dataclass(frozen=True)
class Progress:
    """Where a run stands.

    Attributes
    ----------
    received : int
        Samples complete on every sample topic (the least count over the topics).
    total : int
        Samples of the plan (0 before the plan arrived).
    experiment : str
        Name of the experiment sample ``received`` belongs to ("" before the plan / at end).
    experiment_index : int
        Its position in the plan (-1 if none).
    period : int
        Period of that experiment the sample falls in (0-based, transient periods first).
    steady : bool
        True when that period is a steady-state period (kept for the FRF).
    """

    received: int
    total: int
    experiment: str
    experiment_index: int
    period: int
    steady: bool

    @property
    def fraction(self) -> float:
        """``received / total`` (0 before the plan)."""
        return self.received / self.total if self.total else 0.0


class SampleCollector:
    """Accumulate one run's serialized messages into preallocated arrays.

    Parameters
    ----------
    source : str
        Name of the data source for error messages and ``ExperimentRecord.source``
        (e.g. ``"live:/stage"`` or the bag played).

    Examples
    --------
    >>> c = SampleCollector("doc")
    >>> c.progress().total
    0

    """

    def __init__(self, source: str = "live") -> None:
        self.source = source
        self.plan: Plan | None = None
        self.plan_json: str | None = None
        self.controller: Any = None
        self._controller_json: str | None = None
        self._pending: list[tuple[str, bytes]] = []
        self._values: dict[str, np.ndarray] = {}
        self._codecs: SampleCodecs | None = None
        self._next = dict.fromkeys(SAMPLE_FIELDS, 0)

    # -- inputs -----------------------------------------------------------------------

    def add(self, topic: str, buf: bytes) -> None:
        """Take one serialized message of ``topic`` (plan, controller or a sample topic).

        Raises
        ------
        CollectorError
            On a message that does not decode, a second different plan or controller, or a
            sample index that is not the next one expected (gap, duplicate, reordering or
            beyond the plan), naming the topic and the indices.
        NonFiniteSampleError
            On a NaN or infinite sample value (topic and index named).

        """
        if topic == PLAN_TOPIC:
            self._set_plan(self._text(topic, buf))
        elif topic == CONTROLLER_TOPIC:
            self._set_controller(self._text(topic, buf))
        elif topic in SAMPLE_FIELDS or topic in BLOCK_TOPICS:
            if self.plan is None:
                if len(self._pending) >= MAX_PENDING:
                    raise CollectorError(
                        f"{self.source}: {MAX_PENDING} samples arrived but no plan on {PLAN_TOPIC}"
                    )
                self._pending.append((topic, bytes(buf)))
                return
            self._add_sample(topic, buf)
        else:
            raise CollectorError(f"{self.source}: topic {topic!r} is not an experiment topic")

    def _text(self, topic: str, buf: bytes) -> str:
        try:
            return decode_string(buf)
        except CdrError as exc:
            raise CollectorError(f"{self.source}: {topic}: {exc}") from None

    def _set_plan(self, text: str) -> None:
        if self.plan_json is not None:
            if text != self.plan_json:
                raise CollectorError(
                    f"{self.source}: {PLAN_TOPIC}: a different plan arrived during the run; "
                    "one node run identifies one plan (restart the node for a new run)"
                )
            return
        try:
            plan = Plan.from_json(text)
            codecs = SampleCodecs(plan)
        except ValueError as exc:
            raise CollectorError(f"{self.source}: {PLAN_TOPIC}: {exc}") from None
        n = plan.total_samples
        self.plan, self.plan_json, self._codecs = plan, text, codecs
        self._values = {t: np.full((n, len(plan.axes)), np.nan) for t in SAMPLE_FIELDS}
        pending, self._pending = self._pending, []
        for topic, buf in pending:
            self._add_sample(topic, buf)

    def _set_controller(self, text: str) -> None:
        from rcrid_nodes.controller import controller_from_json

        try:
            ctrl = controller_from_json(text)
        except ValueError as exc:
            raise CollectorError(f"{self.source}: {CONTROLLER_TOPIC}: {exc}") from None
        if self.controller is not None and self._controller_json != text:
            raise CollectorError(
                f"{self.source}: {CONTROLLER_TOPIC}: a different controller arrived during the run"
            )
        self.controller, self._controller_json = ctrl, text

    def _add_block(self, topic: str, buf: bytes) -> None:
        """One block: samples ``k0 .. k0 + m - 1`` of its two sample topics."""
        try:
            k0, first, second = self._codecs.block.decode(buf)
        except CdrError as exc:
            raise CollectorError(f"{self.source}: {topic}: {exc}") from None
        m = len(first)
        for sample_topic, values in zip(BLOCK_TOPICS[topic], (first, second), strict=True):
            expected = self._next[sample_topic]
            total = self._values[sample_topic].shape[0]
            if k0 != expected or k0 + m > total:
                if k0 + m > total:
                    why = (f"block of samples {k0}..{k0 + m - 1} goes beyond the plan "
                           f"(total_samples {total})")
                elif k0 < expected:
                    why = f"block from sample {k0} arrived again or out of order (expected {expected})"
                else:
                    why = f"samples {expected}..{k0 - 1} missing (gap before the block from {k0})"
                raise SampleIndexError(f"{self.source}: {topic}: {why}")
            rows = self._values[sample_topic][k0 : k0 + m]
            rows[:] = values
            finite = np.isfinite(rows).all(axis=1)
            if not finite.all():
                i = int(np.flatnonzero(~finite)[0])
                bad = rows[i].tolist()
                rows[:] = np.nan
                raise NonFiniteSampleError(f"{self.source}: {topic}: sample {k0 + i} "
                                           f"({sample_topic}) is not finite {bad}")
        for sample_topic in BLOCK_TOPICS[topic]:
            self._next[sample_topic] = k0 + m

    def _add_sample(self, topic: str, buf: bytes) -> None:
        if topic in BLOCK_TOPICS:
            self._add_block(topic, buf)
            return
        try:
            k, values = self._codecs.by_topic[topic].decode(buf)
        except CdrError as exc:
            raise CollectorError(f"{self.source}: {topic}: {exc}") from None
        expected = self._next[topic]
        if k != expected:
            total = self.plan.total_samples if self.plan else 0
            if k >= total:
                why = f"sample index {k} is beyond the plan (total_samples {total})"
            elif k < expected:
                why = f"sample index {k} arrived again or out of order (expected {expected})"
            else:
                why = f"samples {expected}..{k - 1} missing (gap before index {k})"
            raise SampleIndexError(f"{self.source}: {topic}: {why}")
        if k >= self._values[topic].shape[0]:
            raise SampleIndexError(
                f"{self.source}: {topic}: sample index {k} is beyond the plan "
                f"(total_samples {self._values[topic].shape[0]})"
            )
        row = self._values[topic][k]
        row[:] = values
        if not np.isfinite(row).all():
            row[:] = np.nan
            raise NonFiniteSampleError(f"{self.source}: {topic}: sample {k} is not finite {values}")
        self._next[topic] = k + 1

    # -- state ------------------------------------------------------------------------

    @property
    def complete(self) -> bool:
        """True once the plan, the controller and every sample of every topic arrived."""
        return (
            self.plan is not None
            and self.controller is not None
            and min(self._next.values()) == self.plan.total_samples
        )

    def counts(self) -> dict[str, int]:
        """Samples received per sample topic."""
        return dict(self._next)

    def values(self, topic: str) -> np.ndarray:
        """Read-only view of the ``(total_samples, n_axes)`` array of a sample topic.

        NaN where no sample arrived yet; the first ``counts()[topic]`` rows are complete.
        """
        if topic not in SAMPLE_FIELDS:
            raise CollectorError(f"{self.source}: {topic!r} is not a sample topic")
        if topic not in self._values:
            return np.empty((0, 0))
        v = self._values[topic].view()
        v.flags.writeable = False
        return v

    def progress(self) -> Progress:
        """Samples complete on every topic and the experiment / period they reached."""
        if self.plan is None:
            return Progress(0, 0, "", -1, 0, False)
        n = min(self._next.values())
        for i, e in enumerate(self.plan.experiments):
            if e.start_sample <= n < e.stop_sample:
                period = (n - e.start_sample) // e.period_samples
                return Progress(
                    n, self.plan.total_samples, e.name, i, period, period >= e.transient_periods
                )
        return Progress(n, self.plan.total_samples, "", -1, 0, False)

    def experiments_complete(self, purpose: str) -> bool:
        """True once every sample of every ``purpose`` experiment arrived (plan and controller too).

        False when the plan has no such experiment.
        """
        if self.plan is None or self.controller is None:
            return False
        group = self.plan.by_purpose(purpose)
        return bool(group) and min(self._next.values()) >= max(e.stop_sample for e in group)

    def snapshot(self) -> Any:
        """An :class:`~rcrid_nodes.record.ExperimentRecord` of the run so far (copies).

        The whole plan and ``k = 0 .. total_samples - 1``, with NaN where no sample arrived
        yet: for work on the experiments already complete while the run goes on (the
        identification node fits the nominal model from the identification experiments
        during the validation experiments; :func:`rcrid_nodes.pipeline.identify_nominal`
        reads those experiments' samples only).

        Raises
        ------
        CollectorError
            Before the plan and the controller arrived.
        """
        from rcrid_nodes.record import ExperimentRecord

        if self.plan is None or self.controller is None:
            raise CollectorError(f"{self.source}: no snapshot before the plan and the controller")
        return ExperimentRecord(
            plan=self.plan, controller=self.controller,
            k=np.arange(self.plan.total_samples, dtype=np.int64), source=self.source,
            **{field: self._values[t].copy() for t, field in SAMPLE_FIELDS.items()})

    def record(self) -> Any:
        """The :class:`~rcrid_nodes.record.ExperimentRecord` of the complete run.

        Raises
        ------
        CollectorError
            If the run is not complete (names what is missing).

        """
        from rcrid_nodes.record import ExperimentRecord

        if not self.complete:
            missing = "the plan" if self.plan is None else (
                "the controller" if self.controller is None else f"samples (have {self.counts()})"
            )
            raise CollectorError(f"{self.source}: run not complete: waiting for {missing}")
        n = self.plan.total_samples
        fields = {field: self._values[t] for t, field in SAMPLE_FIELDS.items()}
        return ExperimentRecord(
            plan=self.plan,
            controller=self.controller,
            k=np.arange(n, dtype=np.int64),
            source=self.source,
            **fields,
        )
