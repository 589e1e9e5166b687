"""The recorded signals of one run (:class:`ExperimentRecord`) and the plan's excitation.

What :func:`rcrid_nodes.bag.read_bag` returns and :func:`rcrid_nodes.bag.write_record` takes
(design.md, "Data records"), independent of how it is stored: :class:`PlannedExcitation`
computes the plan's reference signals ``r = [r2; r1]`` at any sample range from one period
per experiment, :class:`PlannedSignal` serves them as a record's ``r1`` / ``r2`` without
holding them.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from rcrid_nodes.topics import by_role

PLAN_TOPIC = by_role("plan").name


@dataclass(frozen=True, eq=False)
class ExperimentRecord:
    """The recorded signals of one run, as read from a bag (design.md, "Data records").

    Attributes
    ----------
    plan : rcrid_nodes.plan.Plan
        Resolved plan from ``/experiment/plan``.
    controller : control.StateSpace
        Controller realization from ``/controller/cexp``.
    k : numpy.ndarray
        ``(N,)`` int64 sample index, contiguous ``0 .. N-1`` (checked).
    y, u, r1, r2 : numpy.ndarray
        ``(N, n)`` signals, one column per axis of the plan (``plan.axes``), read-only.
        With ``read_bag(..., planned_reference=True)`` r1 and r2 are :class:`PlannedSignal` (array-like,
        ``x[a:b]`` and ``numpy.asarray(x)`` give arrays).
    source : str
        Bag path, for error messages.

    """

    plan: Any
    controller: Any
    k: np.ndarray
    y: np.ndarray
    u: np.ndarray
    r1: np.ndarray
    r2: np.ndarray
    source: str

    @property
    def n_samples(self) -> int:
        """Number of samples ``N``."""
        return int(self.k.size)

    @property
    def sample_time(self) -> float:
        """Sample time ``Ts`` [s]: the plan's."""
        return float(self.plan.sample_time)

    @property
    def n_axes(self) -> int:
        """Number of axes ``n`` (columns of ``y, u, r1, r2``)."""
        return int(np.shape(self.y)[1])


# --------------------------------------------------------------------------------------
# The recorded excitation against the plan's (issue 10)
# --------------------------------------------------------------------------------------

#: Recorded r1 / r2 must equal the plan's multisine to this fraction of the experiment's
#: largest channel rms (the excitation node publishes the plan's float64 values, so they
#: agree exactly; this leaves room for another FFT implementation's rounding).
EXCITATION_RTOL = 1e-9
#: Block of each reference topic in :func:`rcrid_nodes.plan.plan_signal`'s ``(N, 2n)`` array
#: ``r = [r2; r1]``: r2 in columns ``0 .. n-1``, r1 in ``n .. 2n-1``.
_REFERENCE_COLUMNS = {"/excitation/r2": 0, "/excitation/r1": 1}


def reference_columns(plan: Any, topic: str) -> slice:
    """Columns of ``topic`` (``/excitation/r1`` or ``/excitation/r2``) in the plan signal."""
    n = len(plan.axes)
    block = _REFERENCE_COLUMNS[topic]
    return slice(block * n, (block + 1) * n)


class PlannedExcitation:
    """The plan's excitation ``r = [r2; r1]`` (``Plan.channels``) at any range, computed on demand.

    Equal to :func:`rcrid_nodes.plan.plan_signal` (the same periods, the same signs), but
    from one period per experiment, so it costs memory in the period length, not in the
    length of the run.

    Parameters
    ----------
    plan : rcrid_nodes.plan.Plan
        The resolved plan.

    """

    _CACHE = 4  # periods kept (the experiments a chunk of samples touches)

    def __init__(self, plan: Any) -> None:
        self.plan = plan
        self.total = int(plan.total_samples)
        self._starts = np.array([e.start_sample for e in plan.experiments], dtype=np.int64)
        self.channels = tuple(plan.channels)
        self._periods: dict[int, tuple[np.ndarray, float]] = {}

    def _period(self, i: int) -> tuple[np.ndarray, float]:
        """One period ``(N, 2n)`` of experiment ``i`` and its comparison tolerance."""
        if i not in self._periods:
            from rcrid_nodes.plan import multisine_period

            e = self.plan.experiments[i]
            one = np.zeros((e.period_samples, len(self.channels)))
            amps = e.line_amplitudes()
            for channel, sign in zip(e.excite, e.signs, strict=True):
                one[:, self.channels.index(channel)] = sign * multisine_period(
                    np.asarray(e.lines), amps, e.phases(channel), e.period_samples)
            tol = EXCITATION_RTOL * float(np.sqrt(np.mean(one**2, axis=0)).max())
            if len(self._periods) >= self._CACHE:
                self._periods.pop(next(iter(self._periods)))
            self._periods[i] = (one, tol)
        return self._periods[i]

    def segments(self, k0: int, k1: int) -> Iterator[tuple[int, int, int]]:
        """``(experiment index, first k, stop k)`` of the experiments over ``k0 <= k < k1``."""
        k1 = min(k1, self.total)
        k = max(k0, 0)
        while k < k1:
            i = int(np.searchsorted(self._starts, k, side="right")) - 1
            stop = min(k1, self.plan.experiments[i].stop_sample)
            yield i, k, stop
            k = stop

    def values(self, k0: int, k1: int, columns: slice = slice(None)) -> np.ndarray:
        """The planned excitation for ``k0 <= k < k1`` (zero outside the plan)."""
        width = len(range(len(self.channels))[columns])
        out = np.zeros((max(k1 - k0, 0), width))
        for i, a, b in self.segments(k0, k1):
            one, _ = self._period(i)
            e = self.plan.experiments[i]
            out[a - k0 : b - k0] = one[:, columns][(np.arange(a, b) - e.start_sample) % e.period_samples]
        return out

    def mismatch(self, label: Path, topic: str, k0: int, xy: np.ndarray) -> str:
        """Why the recorded ``xy`` of ``topic`` at ``k0, k0 + 1, ...`` is not the plan's ("" if it is)."""
        columns = reference_columns(self.plan, topic)
        for i, a, b in self.segments(k0, k0 + len(xy)):
            _, tol = self._period(i)
            rec = xy[a - k0 : b - k0]
            bad = np.flatnonzero((np.abs(rec - self.values(a, b, columns)) > tol).any(axis=1))
            if bad.size:
                j = int(bad[0])
                e = self.plan.experiments[i]
                planned = self.values(a + j, a + j + 1, columns)[0]
                return (
                    f"{label}: the plan on {PLAN_TOPIC} does not describe the recorded excitation: "
                    f"experiment {e.name!r} ({e.purpose}, samples {e.start_sample}..{e.stop_sample - 1}): "
                    f"{topic} at sample index {a + j} is {rec[j].tolist()}, the plan's multisine is "
                    f"{planned.tolist()} (they differ by more than {tol:.3g}). "
                    "The bag's plan is not the one the excitation ran (period, grid, seed, amplitude, "
                    "order or purpose of the experiments changed?)"
                )
        return ""


class PlannedSignal:
    """A read-only ``(N, n)`` reference signal of a record, generated from the plan on demand.

    What :func:`read_bag` returns as ``r1`` / ``r2`` with ``planned_reference=True``: the
    recorded values were checked equal to the plan's multisine (:data:`EXCITATION_RTOL`),
    so the record needs not hold them. Slicing rows (``x[a:b]``) computes only those rows;
    ``numpy.asarray(x)`` builds the whole array.

    Parameters
    ----------
    excitation : PlannedExcitation
        The plan's excitation.
    topic : str
        ``"/excitation/r1"`` or ``"/excitation/r2"``.
    n : int
        Number of samples ``N``.

    """

    ndim = 2
    dtype = np.dtype(float)

    def __init__(self, excitation: PlannedExcitation, topic: str, n: int) -> None:
        self._excitation = excitation
        self._columns = reference_columns(excitation.plan, topic)
        self.shape = (int(n), self._columns.stop - self._columns.start)

    def __len__(self) -> int:
        return self.shape[0]

    @property
    def size(self) -> int:
        """Number of values."""
        return self.shape[0] * self.shape[1]

    def __getitem__(self, key: Any) -> np.ndarray:
        rows, rest = (key[0], key[1:]) if isinstance(key, tuple) and key else (key, ())
        if isinstance(rows, slice) and rows.step in (None, 1):
            a, b, _ = rows.indices(self.shape[0])
            out = self._excitation.values(a, max(a, b), self._columns)
            return out[(slice(None), *rest)] if rest else out
        return np.asarray(self)[key]

    def __array__(self, dtype: Any = None, copy: Any = None) -> np.ndarray:
        out = self._excitation.values(0, self.shape[0], self._columns)
        return out if dtype is None else out.astype(dtype)

