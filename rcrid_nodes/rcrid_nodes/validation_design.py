"""Validation experiments designed for the plant (paper ref. [16]): lines that resolve ``Du``.

gamma must bound ``sigma_max(Du)`` on the whole frequency axis (:mod:`rcrid_nodes.
uncertainty`), so the validation lines must resolve ``Du`` between them. ``Du`` of a
validated condition has the poles of that condition's closed loop (the true resonances,
shifted by the condition) and of the nominal factors; a pole at ``z_p`` with
``1 - |z_p| = d`` gives features of half-power bandwidth ``b = 2 d / (2 pi Ts)`` Hz
(``b = 2 zeta f`` for a resonance), and the lines resolve it when their spacing is a
fraction of ``b``. This module designs the validation stage from what the identification
stage gives:

1. **resonances** (:func:`find_resonances`): the lightly damped poles of the nominal model
   ``P^`` and of its closed loop with Cexp, and resonances of the identification FRF that
   the model leaves out (found by local rational models of the measured closed loop,
   :mod:`rcrid_nodes.interline`). The poles of the factors ``N^, D^`` are the closed-loop
   poles of ``(P^, Cexp)`` (eq. (12)); those of ``Nc, Dc`` (controller and weights) enter
   ``Du`` with residues that scale with the model error there, which is small where they
   lie (e.g. the slow real poles of the weights near 0 Hz, where the rigid body is
   modelled exactly); the leave-one-out test of :mod:`rcrid_nodes.uncertainty` checks
   the outcome;
2. **lines**: a period long enough that the spacing in a zoom band around every resonance
   is at most ``bandwidth / lines_per_bandwidth`` (the band covers the resonance's frequency
   shifted by up to ``shift`` either way, as operating conditions move modes, plus
   ``band_halfwidths`` bandwidths); a coarse grid elsewhere; all the way from the first bin
   to the last one below Nyquist (gamma must cover the whole axis); never on an
   identification line;
3. **transient**: enough transient periods for the slowest closed-loop pole of
   ``(P^, Cexp)`` to decay to ``transient_residue``;
4. **experiments**: per condition, the identification stage's excitation pattern (one
   experiment per excited channel group), the same amplitude spectrum type and level.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import control
import numpy as np

from rcrid_nodes.errors import RcridError
from rcrid_nodes.lti import DEFAULT_SAMPLE_TIME

__all__ = [
    "DesignError",
    "DesignOptions",
    "Resonance",
    "ValidationDesign",
    "design_validation",
    "find_resonances",
    "frf_resonances",
]


class DesignError(RcridError):
    """A validation stage cannot be designed from the given data or options."""


@dataclass(frozen=True)
class DesignOptions:
    """Options of :func:`design_validation` (YAML keys of the same names).

    Attributes
    ----------
    lines_per_bandwidth : float
        Lines per half-power bandwidth in every zoom band.
    shift : float
        Relative frequency range a resonance may move between operating conditions
        (0.03: +-3 %); the zoom band covers it.
    band_halfwidths : float
        Bandwidths the zoom band extends beyond the shifted range on each side.
    base_spacing_hz : float
        Line spacing outside the zoom bands.
    damping_threshold : float
        Poles with ``zeta`` below it (or real poles narrower than the base spacing) get a
        zoom band.
    max_period_s : float
        Longest validation period; a finer requirement is capped (and reported).
    periods : int
        Steady-state periods per experiment (>= 2; the noise estimate has ``periods - 1``
        degrees of freedom).
    transient_residue : float
        The closed-loop transient must decay to this fraction before the first kept period.
    seed : int
        Phase seed of the first condition (the next ones count up).
    """

    lines_per_bandwidth: float = 4.0
    shift: float = 0.03
    band_halfwidths: float = 4.0
    base_spacing_hz: float = 1.0
    damping_threshold: float = 0.1
    max_period_s: float = 40.0
    periods: int = 4
    transient_residue: float = 1e-6
    seed: int = 1000

    def __post_init__(self) -> None:
        def bad(key: str, msg: str) -> None:
            raise DesignError(f"validation design: {key}: {msg}")

        for key in ("lines_per_bandwidth", "band_halfwidths", "base_spacing_hz",
                    "max_period_s", "damping_threshold"):
            v = getattr(self, key)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                bad(key, f"must be a positive number, got {v!r}")
        if not (isinstance(self.shift, (int, float)) and 0.0 <= self.shift < 0.5):
            bad("shift", f"must be in [0, 0.5), got {self.shift!r}")
        if not (isinstance(self.periods, int) and 2 <= self.periods <= 1000):
            bad("periods", f"must be an integer in [2, 1000], got {self.periods!r}")
        if not 0.0 < self.transient_residue < 1.0:
            bad("transient_residue", f"must be in (0, 1), got {self.transient_residue!r}")

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> DesignOptions:
        """Options from a mapping; unknown keys are refused."""
        names = set(cls.__dataclass_fields__)
        unknown = sorted(set(d) - names)
        if unknown:
            raise DesignError(f"validation design: unknown keys {unknown}; allowed: {sorted(names)}")
        return cls(**d)


@dataclass(frozen=True)
class Resonance:
    """A lightly damped pole the validation lines must resolve.

    Attributes
    ----------
    f_hz : float
        Frequency (0 for a real pole).
    bandwidth_hz : float
        Half-power bandwidth ``2 (1 - |z_p|) / (2 pi Ts)``.
    zeta : float
        Damping ratio (``nan`` for a real pole).
    source : str
        Where it was found: ``model``, ``closed loop`` or ``FRF``.
    """

    f_hz: float
    bandwidth_hz: float
    zeta: float
    source: str


@dataclass(frozen=True)
class ValidationDesign:
    """A designed validation stage.

    Attributes
    ----------
    experiments : tuple of dict
        Plan entries (the plan YAML format, ``docs/design.md``).
    resonances : tuple of Resonance
        What the lines resolve.
    period_samples : int
        Period of every validation experiment.
    line_spacing_hz : float
        Finest spacing (``1 / (period_samples Ts)``).
    bands : tuple of dict
        The grid's bands (``f_min``, ``f_max``, ``every``).
    n_lines : int
        Lines per experiment.
    transient_periods : int
        Transient periods per experiment.
    duration_s : float
        Length of the validation stage.
    notes : tuple of str
        What could not be met (e.g. a period capped by ``max_period_s``).
    sample_time : float
        Sample time of the designed experiments [s] (the model's ``dt``).
    axes : tuple of str
        Axes of the plan (those of the identification experiments).
    """

    experiments: tuple[dict, ...]
    resonances: tuple[Resonance, ...]
    period_samples: int
    line_spacing_hz: float
    bands: tuple[dict, ...]
    n_lines: int
    transient_periods: int
    duration_s: float
    notes: tuple[str, ...] = field(default_factory=tuple)
    sample_time: float = DEFAULT_SAMPLE_TIME
    axes: tuple[str, ...] = ("x", "y")

    def plan_dict(self, name: str, description: str = "") -> dict[str, Any]:
        """The designed stage as a plan mapping (write it with ``yaml.safe_dump``)."""
        return {"name": name, "description": description or (
            f"validation designed by rcrid: {self.n_lines} lines, period "
            f"{self.period_samples} samples ({self.line_spacing_hz:.4g} Hz), "
            f"{len(self.resonances)} resonances resolved"),
            "sample_time": self.sample_time, "axes": list(self.axes),
            "period_samples": self.period_samples,
            "experiments": [dict(e) for e in self.experiments]}


def _pole_resonances(poles: np.ndarray, source: str, sample_time: float,
                     damping_threshold: float, base_spacing_hz: float) -> list[Resonance]:
    out = []
    for p in poles:
        r = abs(p)
        if r >= 1.0 or r == 0.0 or p.imag < 0:
            continue
        d = 1.0 - r
        bw = 2.0 * d / (2.0 * math.pi * sample_time)
        ang = math.atan2(p.imag, p.real)
        f = ang / (2.0 * math.pi * sample_time)
        if ang > 1e-9:
            wn = math.hypot(math.log(r), ang)
            zeta = -math.log(r) / wn
            if zeta < damping_threshold:
                out.append(Resonance(f, bw, zeta, source))
        elif p.real > 0 and bw < base_spacing_hz:
            out.append(Resonance(0.0, bw, float("nan"), source))
    return out


def find_resonances(
    P_hat: control.StateSpace,
    controller: control.StateSpace,
    frf: Any = None,
    options: DesignOptions | None = None,
) -> tuple[Resonance, ...]:
    """Lightly damped poles the validation lines must resolve.

    Parameters
    ----------
    P_hat : control.StateSpace
        Nominal model.
    controller : control.StateSpace
        Cexp.
    frf : rcrid_nodes.frf.ClosedLoopFRF, optional
        Identification FRF: resonances the model leaves out are found in it by local
        rational models of the measured closed loop ``T_r1``.
    options : DesignOptions, optional
        Damping threshold and base spacing.

    Returns
    -------
    tuple of Resonance
        Sorted by frequency; resonances closer than a bandwidth are merged (the
        narrower one kept).
    """
    from rcrid_nodes.factorizations import closed_loop_poles

    opt = options or DesignOptions()
    ts = float(P_hat.dt)
    found = _pole_resonances(np.linalg.eigvals(np.asarray(P_hat.A)), "model", ts,
                             opt.damping_threshold, opt.base_spacing_hz)
    found += _pole_resonances(closed_loop_poles(P_hat, controller), "closed loop", ts,
                              opt.damping_threshold, opt.base_spacing_hz)
    if frf is not None:
        found += _frf_resonances(frf, ts, opt)
    found.sort(key=lambda r: (r.f_hz, r.bandwidth_hz))
    merged: list[Resonance] = []
    for r in found:
        if merged and abs(r.f_hz - merged[-1].f_hz) < 0.5 * max(r.bandwidth_hz,
                                                                   merged[-1].bandwidth_hz):
            merged[-1] = min((merged[-1], r), key=lambda x: x.bandwidth_hz)
        else:
            merged.append(r)
    return tuple(merged)


def frf_resonances(frf: Any, options: DesignOptions | None = None) -> list[Resonance]:
    """Lightly damped resonances a measured closed-loop FRF shows (local rational models).

    Parameters
    ----------
    frf : rcrid_nodes.frf.ClosedLoopFRF
        Identification or validation FRF.
    options : DesignOptions, optional
        The damping threshold.

    Returns
    -------
    list of Resonance
        Source ``FRF``.
    """
    return _frf_resonances(frf, _sample_time(frf), options or DesignOptions())


def _sample_time(frf: Any) -> float:
    """``Ts`` of an FRF from its lines: ``f = k / (N Ts)``."""
    return float(frf.lines[0] / (frf.f[0] * frf.period_samples))


def _frf_resonances(frf: Any, sample_time: float, opt: DesignOptions) -> list[Resonance]:
    """Resonances seen by local rational models of the measured closed loop ``T_r1``.

    A window's local poles count only where a pole is needed: the local polynomial of the
    same number of parameters leaves a residual of more than three noise standard
    deviations and the rational model at most half of it; the pole must lie inside its
    window and be lightly damped, and at least three overlapping windows must agree
    (noise poles do not).
    """
    from rcrid_nodes.interline import interval_windows, local_rational_fit

    f = np.asarray(frf.f, float)
    R = 4
    if f.size < 2 * R + 1:
        return []
    th = 2.0 * np.pi * f * sample_time
    X = frf.T_r1.reshape(f.size, -1)
    var = np.real(np.diagonal(frf.T_r1_cov, axis1=1, axis2=2)).mean(axis=1)
    w = 1.0 / np.sqrt(np.maximum(var, 1e-300 * np.max(var) + 1e-300))
    win = interval_windows(f.size, R)
    targets = th[win[:, 0], None]
    rational = local_rational_fit(th, X, w, win, targets, deg_num=2, deg_den=2)
    polynomial = local_rational_fit(th, X, w, win, targets, deg_num=4, deg_den=0)
    needed = (polynomial.residual > 3.0) & (rational.residual < 0.5 * polynomial.residual)
    lo, hi = th[win[:, 0]], th[win[:, -1]]
    hits = []
    for i in np.flatnonzero(needed):
        for p in rational.poles[i]:
            if not np.isfinite(p) or p.imag <= 0 or not lo[i] <= p.real <= hi[i]:
                continue
            if p.imag / max(p.real, 1e-300) < opt.damping_threshold:
                hits.append((p.real, p.imag))
    if not hits:
        return []
    hits.sort()
    out, group = [], [hits[0]]
    for h in hits[1:] + [(math.inf, 0.0)]:
        if h[0] - group[-1][0] <= 2.0 * (th[1] - th[0]) + group[-1][1]:
            group.append(h)
            continue
        if len(group) >= 3:
            re = float(np.median([g[0] for g in group]))
            im = float(np.median([g[1] for g in group]))
            out.append(Resonance(re / (2 * math.pi * sample_time), 2 * im / (2 * math.pi * sample_time),
                                 im / re, "FRF"))
        group = [h]
    return out


def _transient_periods(P_hat: control.StateSpace, controller: control.StateSpace, period: int,
                       residue: float) -> tuple[int, float]:
    """Transient periods for the slowest closed-loop pole to decay to ``residue``."""
    from rcrid_nodes.factorizations import closed_loop_poles

    rho = float(np.max(np.abs(closed_loop_poles(P_hat, controller))))
    if rho >= 1.0:
        raise DesignError("validation design: Cexp does not stabilise the nominal model")
    samples = math.log(residue) / math.log(rho) if rho > 0 else 1.0
    return max(1, math.ceil(samples / period)), float(samples)


def design_validation(
    P_hat: control.StateSpace,
    controller: control.StateSpace,
    identification: Sequence[Any],
    conditions: Sequence[str],
    frf: Any = None,
    options: DesignOptions | None = None,
    extra_resonances: Sequence[Resonance] = (),
) -> ValidationDesign:
    """Validation experiments whose lines resolve ``Du`` of every condition ([16]).

    Parameters
    ----------
    P_hat : control.StateSpace
        Nominal model from the identification stage.
    controller : control.StateSpace
        Cexp.
    identification : sequence of rcrid_nodes.plan.Experiment
        The identification experiments (their excitation pattern, amplitude and line grid
        are reused or avoided).
    conditions : sequence of str
        Operating conditions to validate.
    frf : rcrid_nodes.frf.ClosedLoopFRF, optional
        Identification FRF (for resonances the model leaves out).
    options : DesignOptions, optional
        Design options.
    extra_resonances : sequence of Resonance
        Further poles to resolve (e.g. found in the validation data of an earlier round,
        :func:`frf_resonances`).

    Returns
    -------
    ValidationDesign
        Experiments and what they resolve.

    Raises
    ------
    DesignError
        No conditions, no identification experiments, or Cexp does not stabilise ``P^``.

    Notes
    -----
    The finest spacing asked for is ``min_r b_r / lines_per_bandwidth`` over the zoom
    bands (and at most half the identification spacing). Bins on the identification grid
    are left out (validation at other frequencies, paper Section V-C), which leaves gaps of
    two bins there, so the bins are half the spacing: the period is ``2 / spacing``
    rounded up to an even number of samples (capped by ``max_period_s``). Each zoom band
    uses every ``m``-th bin with ``2 m`` bins within its own resonance's spacing; the
    coarse grid every ``round(base_spacing / bin)``-th bin, offset by half of that.
    """
    opt = options or DesignOptions()
    conditions = list(dict.fromkeys(conditions))
    if not conditions:
        raise DesignError("validation design: no operating conditions to validate; name them "
                          "(plan key validation_conditions, or --conditions)")
    ident = list(identification)
    if not ident:
        raise DesignError("validation design: no identification experiments to take the "
                          "excitation pattern from")
    ts = float(P_hat.dt)
    nyq = 0.5 / ts
    res = tuple(sorted(find_resonances(P_hat, controller, frf, opt) + tuple(extra_resonances),
                       key=lambda r: r.f_hz))
    notes: list[str] = []
    need = [r.bandwidth_hz / opt.lines_per_bandwidth for r in res]
    # at most half the identification spacing, so that lines between them exist
    id_spacing = min(1.0 / (e.period_samples * ts) for e in ident)
    spacing = min([opt.base_spacing_hz, 0.5 * id_spacing] + need)
    # bins on the identification grid are left out, which doubles the spacing there:
    # bins of half the spacing keep every gap within it
    period = 2 * math.ceil(1.0 / (spacing * ts))
    cap = 2 * math.floor(0.5 * opt.max_period_s / ts)
    if period > cap:
        notes.append(f"the finest line spacing asked for ({spacing:.4g} Hz) needs a "
                     f"{period * ts:.4g} s period; capped at {cap * ts:.4g} s "
                     f"(max_period_s): {1.0 / (cap * ts):.4g} Hz spacing")
        period = cap
    df = 1.0 / (period * ts)
    every_base = max(1, round(opt.base_spacing_hz / df))
    bands = [{"f_min": 0.0, "f_max": nyq, "every": every_base, "offset": every_base // 2}]
    for r, sp in zip(res, need, strict=True):
        half = r.f_hz * opt.shift + opt.band_halfwidths * r.bandwidth_hz
        lo, hi = max(r.f_hz - half, 0.0), min(r.f_hz + half, nyq)
        bands.append({"f_min": float(lo), "f_max": float(hi),
                      "every": max(1, math.floor(sp / (2.0 * df) + 1e-9))})
    id_periods = sorted({e.period_samples for e in ident})
    grid: dict[str, Any] = {"type": "bands", "bands": bands}
    if len(id_periods) == 1:
        grid["avoid_period_samples"] = id_periods[0]
    from rcrid_nodes.plan import grid_lines

    n_lines = int(grid_lines(grid, period, ts).size)
    if n_lines == 0:
        raise DesignError("validation design: the grid selects no line")
    n_tr, tr_samples = _transient_periods(P_hat, controller, period, opt.transient_residue)
    experiments = []
    for c_i, cond in enumerate(conditions):
        for e in ident:
            channel = "_".join(x.replace("_", "") for x in e.excite)
            experiments.append({
                "name": f"val_{cond}_{channel}", "purpose": "validation", "condition": cond,
                "excite": list(e.excite), "signs": list(e.signs), "period_samples": period,
                "grid": copy.deepcopy(grid), "amplitude": dict(e.amplitude), "periods": opt.periods,
                "transient_periods": n_tr, "seed": opt.seed + c_i,
            })
    names = [e["name"] for e in experiments]
    if len(set(names)) != len(names):  # identification experiments with equal channels
        for i, e in enumerate(experiments):
            e["name"] = f"{e['name']}_{i}"
    duration = len(experiments) * (n_tr + opt.periods) * period * ts
    return ValidationDesign(
        experiments=tuple(experiments), resonances=res, period_samples=period,
        line_spacing_hz=df, bands=tuple(bands), n_lines=n_lines, transient_periods=n_tr,
        duration_s=duration, notes=tuple(notes), sample_time=ts,
        axes=tuple(getattr(ident[0], "axes", ("x", "y"))))
