"""Experiment plans and periodic random-phase multisine excitation.

A plan lists the closed-loop experiments of a run (BRIEF section 5, paper Section V):
identification experiments that make the full n x n closed-loop response identifiable
(one experiment per input channel, or orthogonal multisines that share phases and
differ by a Hadamard sign pattern), and validation experiments on other frequency lines
and other operating conditions, used to quantify the uncertainty bound gamma.

Experiments run back to back on one global sample counter ``k``; experiment ``e``
occupies samples ``start_sample <= k < start_sample + n_samples`` with
``n_samples = (transient_periods + periods) * period_samples``.

A plan names its axes (``axes``, default ``[x, y]``; ``n`` = their number, 1 to 8) and its
sample time (``sample_time``, default :data:`rcrid_nodes.lti.DEFAULT_SAMPLE_TIME`, 25 us to
100 ms); the reference channels are ``r2_<axis>`` for every axis, then ``r1_<axis>``
(``r = [r2; r1]``, docs/any_stage.md).

The YAML format is documented in ``docs/design.md`` and in ``config/default_plan.yaml``.
"""

from __future__ import annotations

import json
import math
import re
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from rcrid_nodes import schema
from rcrid_nodes.config_io import MAX_CONFIG_BYTES, load_yaml_file, parse_json_text, short_repr
from rcrid_nodes.errors import PlausibilityWarning, RcridError
from rcrid_nodes.lti import DEFAULT_SAMPLE_TIME, check_sample_time

#: Axes of a plan without ``axes`` (the 2-axis wafer stage).
DEFAULT_AXES: tuple[str, ...] = ("x", "y")
#: Most axes a plan may name.
MAX_AXES = 8
_AXIS_NAME = re.compile(r"[A-Za-z0-9_]+")


def channels_of(axes: tuple[str, ...]) -> tuple[str, ...]:
    """Reference channels of ``axes`` in the order of ``r = [r2; r1]``: ``r2_<axis>``, then ``r1_<axis>``."""
    return tuple(f"r2_{a}" for a in axes) + tuple(f"r1_{a}" for a in axes)


#: Reference channels of the default axes, in the order of ``r = [r2; r1]``.
CHANNELS: tuple[str, ...] = channels_of(DEFAULT_AXES)
#: Purposes an experiment can have.
PURPOSES: tuple[str, ...] = ("identification", "validation")
#: Frequency-grid types: every line, a log-spaced subset, the odd lines of the period, or
#: bands with their own line step (zoom multisines, e.g. a designed validation).
GRID_TYPES: tuple[str, ...] = ("all", "log", "odd", "bands")

_PLAN_KEYS = {"name", "description", "sample_time", "axes", "period_samples", "experiments",
              "validation_conditions"}
_EXPERIMENT_KEYS = {
    "name", "purpose", "condition", "excite", "signs", "period_samples", "grid",
    "amplitude", "periods", "transient_periods", "seed",
    # written by to_json (checked against the recomputed values when read back)
    "start_sample", "n_samples", "lines",
}
_GRID_KEYS = {"type", "f_min", "f_max", "n", "bands", "avoid_period_samples"}
_BAND_KEYS = {"f_min", "f_max", "every", "offset"}
_AMPLITUDE_KEYS = {"type", "rms", "points"}

#: Longest run a plan may describe [samples] (one hour at 2.5 kHz, 15 min at 10 kHz). The
#: excitation node precomputes the whole reference signal (16 n bytes per sample: 288 MB
#: at the cap for 2 axes) and ``rcrid analyze`` is benchmarked up to 9 million samples.
MAX_PLAN_SAMPLES = 9_000_000
#: Most excited frequency lines over all experiments of a plan (the resolved plan JSON
#: lists every line; the default plan has 10 340).
MAX_PLAN_LINES = 200_000
#: Largest plan file [bytes] (the packaged plans are below 5 kB).
MAX_PLAN_FILE_BYTES = MAX_CONFIG_BYTES
#: Largest resolved plan JSON (``/experiment/plan``, bags) [bytes]: the plan file plus
#: its resolved lines (at most :data:`MAX_PLAN_LINES` numbers of up to 8 digits).
MAX_PLAN_JSON_BYTES = 4_000_000
#: Excitation rms above which a force channel ``r1_*`` gets a :class:`PlausibilityWarning`
#: [N]: 1 kN accelerates the 20 kg stage at 5 g, beyond the actuators of a motion stage
#: (the default plans use 2 N).
PLAUSIBLE_FORCE_RMS_N = 1.0e3
#: Excitation rms above which a position channel ``r2_*`` gets a
#: :class:`PlausibilityWarning` [m]: 10 mm rms (a peak of several cm) exceeds the
#: excitation range of a precision stage (identification uses micrometres).
PLAUSIBLE_POSITION_RMS_M = 1.0e-2


class PlanError(RcridError):
    """An experiment plan is malformed; the message names the experiment and key."""


def _require(cond: bool, where: str, msg: str) -> None:
    if not cond:
        raise PlanError(f"plan: {where}: {msg}")


def _as_int(value: Any, where: str, lo: int, hi: int | None = None) -> int:
    return schema.integer(value, f"plan: {where}", PlanError, lo, hi)


def _as_float(value: Any, where: str, lo: float | None = None, hi: float | None = None) -> float:
    return schema.number(value, f"plan: {where}", PlanError, lo, hi)


def _check_keys(d: Any, allowed: set[str], where: str) -> None:
    schema.mapping(d, f"plan: {where}", PlanError, allowed)


def grid_lines(grid: dict[str, Any], period_samples: int,
               sample_time: float = DEFAULT_SAMPLE_TIME) -> np.ndarray:
    """Harmonic indices of the excited DFT bins of one period.

    Parameters
    ----------
    grid : dict
        ``{"type": "all" | "log" | "odd", "f_min": Hz, "f_max": Hz, "n": count}``;
        ``n`` only for ``log`` (number of log-spaced lines, duplicates merged). Or
        ``{"type": "bands", "bands": [{"f_min": Hz, "f_max": Hz, "every": k, "offset": o},
        ...]}``: in each band every ``k``-th bin ``b`` with ``b = o (mod k)`` (defaults
        ``k = 1``, ``o = 0``), bands merged. Any type may give ``avoid_period_samples: N``:
        bins on the line grid of an ``N``-sample period (e.g. the identification lines) are
        left out.
    period_samples : int
        Samples per period ``N``; line ``k`` is at ``k / (N * sample_time)`` Hz.
    sample_time : float
        Sample time in s.

    Returns
    -------
    numpy.ndarray
        Sorted unique int64 harmonic indices ``0 < k < N / 2``.

    """
    f0 = 1.0 / (period_samples * sample_time)
    nyq = period_samples // 2
    kind = grid.get("type", "all")
    f_min = float(grid.get("f_min", f0))
    f_max = float(grid.get("f_max", (nyq - 1) * f0))
    k_min = max(1, math.ceil(f_min / f0 - 1e-9))
    k_max = min(nyq - 1, math.floor(f_max / f0 + 1e-9))
    if kind == "bands":
        parts = []
        for band in grid.get("bands", []):
            every = int(band.get("every", 1))
            lo = max(1, math.ceil(float(band.get("f_min", f0)) / f0 - 1e-9))
            hi = min(nyq - 1, math.floor(float(band.get("f_max", (nyq - 1) * f0)) / f0 + 1e-9))
            kb = np.arange(lo, hi + 1, dtype=np.int64)
            parts.append(kb[kb % every == int(band.get("offset", 0)) % every])
        k = np.unique(np.concatenate(parts)) if parts else np.zeros(0, dtype=np.int64)
        k = k[(k >= k_min) & (k <= k_max)]
        return _avoid(k, grid, period_samples)
    if k_max < k_min:
        return np.zeros(0, dtype=np.int64)
    k = np.arange(k_min, k_max + 1, dtype=np.int64)
    if kind == "odd":
        k = k[k % 2 == 1]
    elif kind == "log":
        # n distinct log-spaced bins: at the low end the bins are denser than the log
        # spacing, so take more log points until n distinct bins are selected.
        n = min(int(grid.get("n", 400)), k.size)
        m = n
        while True:
            sel = np.unique(np.round(np.geomspace(k_min, k_max, m)).astype(np.int64))
            if sel.size >= n:
                break
            m += max(1, (n - sel.size) // 2)
        k = sel
    return _avoid(k, grid, period_samples)


def _avoid(k: np.ndarray, grid: dict[str, Any], period_samples: int) -> np.ndarray:
    """Leave out the bins that fall on the line grid of ``avoid_period_samples``."""
    other = grid.get("avoid_period_samples")
    if other is None:
        return k
    # bin k of an N-sample period is at k / N cycles per sample: on the grid of an
    # M-sample period iff k M / N is an integer
    return k[(k * int(other)) % period_samples != 0]


@dataclass(frozen=True)
class Experiment:
    """One closed-loop experiment of a plan (a resolved, validated plan entry).

    Attributes
    ----------
    name, purpose, condition : str
        Identifier, ``identification`` or ``validation``, operating-condition name.
    excite : tuple of str
        Excited channels among :attr:`channels` (``r2_<axis>``, ``r1_<axis>``).
    signs : tuple of float
        Sign (or gain) per excited channel; rows of a Hadamard matrix for orthogonal
        multisines that share the same ``seed``.
    period_samples, periods, transient_periods, seed, start_sample : int
        Period length, steady-state periods, discarded transient periods, phase seed,
        first global sample index.
    grid, amplitude : dict
        Frequency-grid and amplitude-spectrum specifications (see module docs).
    lines : tuple of int
        Excited harmonic indices of the period.
    sample_time : float
        Sample time of the plan [s].
    axes : tuple of str
        Axes of the plan (``n = len(axes)``).

    """

    name: str
    purpose: str
    condition: str
    excite: tuple[str, ...]
    signs: tuple[float, ...]
    period_samples: int
    grid: dict = field(hash=False, compare=True)
    amplitude: dict = field(hash=False, compare=True)
    periods: int
    transient_periods: int
    seed: int
    start_sample: int
    lines: tuple[int, ...]
    sample_time: float = DEFAULT_SAMPLE_TIME
    axes: tuple[str, ...] = DEFAULT_AXES

    @property
    def channels(self) -> tuple[str, ...]:
        """Reference channels ``r2_<axis>..., r1_<axis>...`` (columns of the signal)."""
        return channels_of(self.axes)

    @property
    def n_samples(self) -> int:
        """Samples of the experiment, transient periods included."""
        return (self.transient_periods + self.periods) * self.period_samples

    @property
    def stop_sample(self) -> int:
        """One past the last global sample index of the experiment."""
        return self.start_sample + self.n_samples

    @property
    def steady_start(self) -> int:
        """Global index of the first steady-state sample (after the transient periods)."""
        return self.start_sample + self.transient_periods * self.period_samples

    @property
    def frequencies(self) -> np.ndarray:
        """Excited frequencies in Hz."""
        return np.asarray(self.lines, dtype=float) / (self.period_samples * self.sample_time)

    @property
    def channel_indices(self) -> tuple[int, ...]:
        """Column index in :attr:`channels` (``r = [r2; r1]``) of each excited channel."""
        return tuple(self.channels.index(c) for c in self.excite)

    def line_amplitudes(self) -> np.ndarray:
        """Amplitude of each sinusoid (engineering units of the channel) per line."""
        f = self.frequencies
        kind = self.amplitude.get("type", "flat")
        if kind == "flat":
            rms = float(self.amplitude["rms"])
            return np.full(f.size, rms * math.sqrt(2.0 / max(f.size, 1)))
        pts = np.asarray(self.amplitude["points"], dtype=float)
        return np.exp(np.interp(np.log(f), np.log(pts[:, 0]), np.log(pts[:, 1])))

    def phases(self, channel: str) -> np.ndarray:
        """Random phases of ``channel`` per line: ``default_rng([seed, channel index])``."""
        rng = np.random.default_rng([self.seed, self.channels.index(channel)])
        return rng.uniform(0.0, 2.0 * np.pi, size=len(self.lines))

    def to_dict(self) -> dict[str, Any]:
        """JSON-safe dictionary (the resolved form, with start sample and lines)."""
        return {
            "name": self.name, "purpose": self.purpose, "condition": self.condition,
            "excite": list(self.excite), "signs": list(self.signs),
            "period_samples": self.period_samples, "grid": dict(self.grid),
            "amplitude": dict(self.amplitude), "periods": self.periods,
            "transient_periods": self.transient_periods, "seed": self.seed,
            "start_sample": self.start_sample, "n_samples": self.n_samples,
            "lines": list(self.lines),
        }


@dataclass(frozen=True)
class Plan:
    """A validated experiment plan: experiments back to back on one sample counter."""

    name: str
    sample_time: float
    experiments: tuple[Experiment, ...]
    description: str = ""
    #: Operating conditions a designed validation stage covers (``rcrid run``,
    #: ``rcrid design-validation``); empty: those of the plan's validation experiments.
    validation_conditions: tuple[str, ...] = ()
    #: Axes of the stage (``n = len(axes)``); channels ``r2_<axis>``, then ``r1_<axis>``.
    axes: tuple[str, ...] = DEFAULT_AXES

    @property
    def n_axes(self) -> int:
        """Number of axes ``n`` (``C`` is ``n x n``, the plan signal has ``2 n`` columns)."""
        return len(self.axes)

    @property
    def channels(self) -> tuple[str, ...]:
        """Reference channels ``r2_<axis>..., r1_<axis>...`` (``r = [r2; r1]``)."""
        return channels_of(self.axes)

    @property
    def total_samples(self) -> int:
        """Number of samples of the whole run."""
        return self.experiments[-1].stop_sample if self.experiments else 0

    @property
    def conditions(self) -> list[tuple[int, str]]:
        """Operating-condition schedule ``[(start_sample, condition), ...]``, merged."""
        out: list[tuple[int, str]] = []
        for e in self.experiments:
            if not out or out[-1][1] != e.condition:
                out.append((e.start_sample, e.condition))
        return out

    def experiment(self, name: str) -> Experiment:
        """The experiment called ``name`` (``KeyError`` listing the names otherwise)."""
        for e in self.experiments:
            if e.name == name:
                return e
        raise KeyError(f"no experiment {short_repr(name)} in plan; "
                       f"have {short_repr([e.name for e in self.experiments])}")

    def by_purpose(self, purpose: str) -> tuple[Experiment, ...]:
        """Experiments with the given purpose, in plan order."""
        return tuple(e for e in self.experiments if e.purpose == purpose)

    def to_dict(self) -> dict[str, Any]:
        """JSON-safe resolved plan (the ``/experiment/plan`` payload)."""
        return {
            "name": self.name, "description": self.description,
            "sample_time": self.sample_time, "axes": list(self.axes),
            "total_samples": self.total_samples,
            "conditions": [[s, c] for s, c in self.conditions],
            "experiments": [e.to_dict() for e in self.experiments],
        } | ({"validation_conditions": list(self.validation_conditions)}
             if self.validation_conditions else {})

    def conditions_to_validate(self) -> tuple[str, ...]:
        """``validation_conditions``, else the conditions of the validation experiments."""
        if self.validation_conditions:
            return self.validation_conditions
        return tuple(dict.fromkeys(e.condition for e in self.by_purpose("validation")))

    def to_json(self) -> str:
        """Resolved plan as JSON (floats round-trip exactly)."""
        return json.dumps(self.to_dict(), sort_keys=True)

    @classmethod
    def from_json(cls, text: str | bytes) -> Plan:
        """Rebuild a plan from :meth:`to_json` output (recomputed fields are checked).

        Raises
        ------
        PlanError
            Text above :data:`MAX_PLAN_JSON_BYTES`, nested too deeply, not valid JSON, or
            not a valid plan.

        """
        d = parse_json_text(text, PlanError, "plan", MAX_PLAN_JSON_BYTES,
                            "MAX_PLAN_JSON_BYTES")
        _require(isinstance(d, dict), "plan", "JSON must be an object")
        d = dict(d)
        d.pop("total_samples", None)
        d.pop("conditions", None)
        return plan_from_dict(d)


def plan_from_dict(d: dict[str, Any], default_name: str = "plan") -> Plan:
    """Validate a plan mapping (from YAML or JSON) and resolve it.

    Raises
    ------
    PlanError
        Unknown keys, wrong types, out-of-range values, each naming the experiment and
        the key with the valid range; a run longer than :data:`MAX_PLAN_SAMPLES` or more
        lines than :data:`MAX_PLAN_LINES` (the limit named).

    Warns
    -----
    PlausibilityWarning
        An excitation rms above :data:`PLAUSIBLE_FORCE_RMS_N` (``r1``) or
        :data:`PLAUSIBLE_POSITION_RMS_M` (``r2``): accepted, but probably a unit mistake.

    """
    _check_keys(d, _PLAN_KEYS, "top level")
    sample_time = _as_float(d.get("sample_time", DEFAULT_SAMPLE_TIME), "sample_time", lo=0.0)
    try:
        check_sample_time(sample_time, "sample_time")
    except RcridError as exc:
        raise PlanError(f"plan: {exc}") from None
    axes = _axes(d.get("axes", list(DEFAULT_AXES)))
    channels = channels_of(axes)
    default_period = _as_int(d.get("period_samples", 2500), "period_samples", 4, 10**7)
    raw = d.get("experiments")
    _require(isinstance(raw, list) and len(raw) > 0, "experiments", "must be a non-empty list")
    experiments: list[Experiment] = []
    start = 0
    n_lines = 0
    names: set[str] = set()
    for i, e in enumerate(raw):
        where = f"experiments[{i}]"
        _check_keys(e, _EXPERIMENT_KEYS, where)
        name = e.get("name", f"exp{i}")
        _require(isinstance(name, str) and name != "", f"{where}.name", "must be a non-empty string")
        _require(name not in names, f"{where}.name", f"duplicate experiment name {short_repr(name)}")
        names.add(name)
        where = f"experiment {short_repr(name, 80)}"
        purpose = e.get("purpose", "identification")
        _require(purpose in PURPOSES, f"{where}.purpose",
                 f"must be one of {PURPOSES}, got {short_repr(purpose)}")
        condition = e.get("condition", "nominal")
        _require(isinstance(condition, str) and condition != "", f"{where}.condition",
                 "must be a non-empty string")
        excite = e.get("excite")
        _require(isinstance(excite, list) and len(excite) > 0, f"{where}.excite",
                 f"must be a non-empty list of channels from {channels}")
        for c in excite:
            _require(c in channels, f"{where}.excite",
                     f"unknown channel {short_repr(c)}; valid: {channels}")
        _require(len(set(excite)) == len(excite), f"{where}.excite", "channels must be distinct")
        signs = e.get("signs", [1.0] * len(excite))
        _require(isinstance(signs, list) and len(signs) == len(excite), f"{where}.signs",
                 f"must be a list with one entry per excited channel ({len(excite)})")
        signs = tuple(_as_float(s, f"{where}.signs", -1e6, 1e6) for s in signs)
        period = _as_int(e.get("period_samples", default_period), f"{where}.period_samples", 4, 10**7)
        _require(period % 2 == 0, f"{where}.period_samples", f"must be even, got {period}")
        grid = e.get("grid", {"type": "all"})
        _check_keys(grid, _GRID_KEYS, f"{where}.grid")
        gtype = grid.get("type", "all")
        _require(gtype in GRID_TYPES, f"{where}.grid.type",
                 f"must be one of {GRID_TYPES}, got {short_repr(gtype)}")
        nyquist = 0.5 / sample_time
        for key in ("f_min", "f_max"):
            if key in grid:
                _as_float(grid[key], f"{where}.grid.{key}", lo=0.0, hi=nyquist)
        if "n" in grid:
            _as_int(grid["n"], f"{where}.grid.n", 1, 10**6)
        if "avoid_period_samples" in grid:
            _as_int(grid["avoid_period_samples"], f"{where}.grid.avoid_period_samples", 1, 10**7)
        _require(("bands" in grid) == (gtype == "bands"), f"{where}.grid.bands",
                 "is required for (and only for) grid type 'bands'")
        if gtype == "bands":
            _require(isinstance(grid["bands"], list) and len(grid["bands"]) > 0,
                     f"{where}.grid.bands", "must be a non-empty list of bands")
            for b_i, band in enumerate(grid["bands"]):
                bw = f"{where}.grid.bands[{b_i}]"
                _check_keys(band, _BAND_KEYS, bw)
                for key in ("f_min", "f_max"):
                    if key in band:
                        _as_float(band[key], f"{bw}.{key}", lo=0.0, hi=nyquist)
                if "every" in band:
                    _as_int(band["every"], f"{bw}.every", 1, 10**6)
                if "offset" in band:
                    _as_int(band["offset"], f"{bw}.offset", 0, 10**6)
        amplitude = e.get("amplitude", {"type": "flat", "rms": 1.0})
        _check_keys(amplitude, _AMPLITUDE_KEYS, f"{where}.amplitude")
        atype = amplitude.get("type", "flat")
        if atype == "flat":
            rms = _as_float(amplitude.get("rms"), f"{where}.amplitude.rms", lo=0.0)
            _require(rms > 0.0, f"{where}.amplitude.rms", "must be > 0 (an experiment must excite)")
        elif atype == "breakpoints":
            pts = amplitude.get("points")
            _require(isinstance(pts, list) and len(pts) >= 1, f"{where}.amplitude.points",
                     "must be a list of [frequency_hz, amplitude] pairs")
            for p in pts:
                _require(isinstance(p, list) and len(p) == 2, f"{where}.amplitude.points",
                         f"entry {short_repr(p)} must be [frequency_hz, amplitude]")
                _as_float(p[0], f"{where}.amplitude.points", lo=1e-12)
                _as_float(p[1], f"{where}.amplitude.points", lo=1e-300)
        else:
            raise PlanError(f"plan: {where}.amplitude.type: must be 'flat' or 'breakpoints', "
                            f"got {short_repr(atype)}")
        periods = _as_int(e.get("periods", 4), f"{where}.periods", 1, 10**5)
        transient = _as_int(e.get("transient_periods", 1), f"{where}.transient_periods", 0, 10**5)
        seed = _as_int(e.get("seed", i), f"{where}.seed", 0, 2**63 - 1)
        n_samples = (transient + periods) * period
        _require(start + n_samples <= MAX_PLAN_SAMPLES, where,
                 f"the plan would run {start + n_samples} samples "
                 f"({(start + n_samples) * sample_time / 3600:.3g} h) up to this experiment, "
                 f"more than the limit of {MAX_PLAN_SAMPLES} samples "
                 f"({MAX_PLAN_SAMPLES * sample_time / 3600:g} h at {1 / sample_time:g} Hz, "
                 "MAX_PLAN_SAMPLES)")
        lines = grid_lines(grid, period, sample_time)
        _require(lines.size > 0, f"{where}.grid", f"selects no frequency line for a {period}-sample period")
        n_lines += lines.size
        _require(n_lines <= MAX_PLAN_LINES, f"{where}.grid",
                 f"the plan would excite {n_lines} frequency lines up to this experiment, "
                 f"more than the limit of {MAX_PLAN_LINES} (MAX_PLAN_LINES)")
        exp = Experiment(
            name=name, purpose=purpose, condition=condition, excite=tuple(excite), signs=signs,
            period_samples=period, grid=dict(grid), amplitude=dict(amplitude), periods=periods,
            transient_periods=transient, seed=seed, start_sample=start,
            lines=tuple(int(k) for k in lines), sample_time=sample_time, axes=axes,
        )
        for key, value in (("start_sample", exp.start_sample), ("n_samples", exp.n_samples),
                           ("lines", list(exp.lines))):
            if key in e:
                _require(e[key] == value, f"{where}.{key}",
                         f"stored value disagrees with the recomputed one ({short_repr(value)})")
        _warn_if_implausible(exp, where)
        experiments.append(exp)
        start = exp.stop_sample
    name = d.get("name", default_name)
    _require(isinstance(name, str), "name", "must be a string")
    description = d.get("description", "")
    _require(isinstance(description, str), "description", "must be a string")
    vc = d.get("validation_conditions", [])
    _require(isinstance(vc, list) and all(isinstance(c, str) and c for c in vc)
             and len(set(vc)) == len(vc), "validation_conditions",
             "must be a list of distinct non-empty condition names")
    return Plan(name=name, sample_time=sample_time, experiments=tuple(experiments),
                description=description, validation_conditions=tuple(vc), axes=axes)


def _axes(value: Any) -> tuple[str, ...]:
    """The plan's ``axes``: 1 to :data:`MAX_AXES` distinct names of ``[A-Za-z0-9_]+``."""
    _require(isinstance(value, list) and 1 <= len(value) <= MAX_AXES, "axes",
             f"must be a list of 1 to {MAX_AXES} axis names, got {short_repr(value)}")
    for a in value:
        _require(isinstance(a, str) and _AXIS_NAME.fullmatch(a) is not None, "axes",
                 f"axis name {short_repr(a)} must be a non-empty string of [A-Za-z0-9_]")
    _require(len(set(value)) == len(value), "axes", f"names must be distinct, got {short_repr(value)}")
    return tuple(value)


def _warn_if_implausible(exp: Experiment, where: str) -> None:
    """:class:`PlausibilityWarning` for an excitation rms beyond what a motion stage takes."""
    rms = math.sqrt(0.5 * float(np.sum(exp.line_amplitudes() ** 2)))
    for channel, sign in zip(exp.excite, exp.signs, strict=True):
        value = rms * abs(sign)
        if channel.startswith("r1") and value > PLAUSIBLE_FORCE_RMS_N:
            warnings.warn(
                f"plan: {where}: {channel} excitation of {value:.3g} N rms is physically "
                f"implausible (above {PLAUSIBLE_FORCE_RMS_N:g} N, PLAUSIBLE_FORCE_RMS_N); "
                "r1 is a force in N", PlausibilityWarning, stacklevel=4)
        elif channel.startswith("r2") and value > PLAUSIBLE_POSITION_RMS_M:
            warnings.warn(
                f"plan: {where}: {channel} excitation of {value:.3g} m rms is physically "
                f"implausible (above {PLAUSIBLE_POSITION_RMS_M:g} m, PLAUSIBLE_POSITION_RMS_M); "
                "r2 is a position reference in m", PlausibilityWarning, stacklevel=4)


def load_plan(path: str | Path) -> Plan:
    """Read and validate a plan YAML (or JSON) file.

    Raises
    ------
    FileNotFoundError
        The file does not exist.
    PlanError
        The content is not a valid plan (message names experiment and key), or the file
        is larger than :data:`MAX_PLAN_FILE_BYTES`, is not valid YAML, uses anchors,
        aliases or merge keys, or nests too deeply (:mod:`rcrid_nodes.config_io`).

    Warns
    -----
    PlausibilityWarning
        An excitation above :data:`PLAUSIBLE_FORCE_RMS_N` or
        :data:`PLAUSIBLE_POSITION_RMS_M`.

    """
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"plan file not found: {p}")
    d = load_yaml_file(p, PlanError, "plan: file", MAX_PLAN_FILE_BYTES, "MAX_PLAN_FILE_BYTES")
    if not isinstance(d, dict):
        raise PlanError(f"plan: {p}: must be a mapping with an 'experiments' list")
    try:
        return plan_from_dict(d, default_name=p.stem)
    except PlanError as exc:
        raise PlanError(f"{p}: {exc}") from exc


def multisine_period(lines: np.ndarray, amplitudes: np.ndarray, phases: np.ndarray,
                     period_samples: int) -> np.ndarray:
    """One period of ``sum_k a_k cos(2 pi k n / N + phi_k)``, ``n = 0..N-1``.

    Computed with one inverse real FFT, so every line falls exactly on a DFT bin of the
    period (no leakage in the steady state).
    """
    spectrum = np.zeros(period_samples // 2 + 1, dtype=complex)
    amplitudes = np.asarray(amplitudes, dtype=float)
    spectrum[np.asarray(lines)] = 0.5 * period_samples * amplitudes * np.exp(1j * np.asarray(phases))
    return np.fft.irfft(spectrum, n=period_samples)


def excitation_signal(experiment: Experiment) -> np.ndarray:
    """Reference signal of one experiment, shape ``(n_samples, 2 n)``, columns ``r = [r2; r1]``.

    Each excited channel is a periodic random-phase multisine on the experiment's lines
    with the experiment's amplitude spectrum, times its sign; other channels are zero.
    """
    e = experiment
    out = np.zeros((e.n_samples, len(e.channels)))
    amps = e.line_amplitudes()
    reps = e.transient_periods + e.periods
    for channel, sign in zip(e.excite, e.signs, strict=True):
        one = multisine_period(np.asarray(e.lines), amps, e.phases(channel), e.period_samples)
        out[:, e.channels.index(channel)] = sign * np.tile(one, reps)
    return out


def plan_signal(plan: Plan) -> np.ndarray:
    """Reference signal of the whole run, shape ``(total_samples, 2 n)`` (``[r2; r1]``)."""
    return np.concatenate([excitation_signal(e) for e in plan.experiments], axis=0)
