"""The identification pipeline: recorded experiments in, robust-control-relevant model set out.

One function, :func:`identify`, serves the identification node (live or replayed data)
and the offline command ``rcrid analyze``; there is no second copy. Steps (paper
Sections III-V):

1. weights ``W = diag(Wy, Wu)``, ``V = diag(V2, V1)`` and the factorizations of Cexp:
   the co-inner LCF ``{Ne~, De~}`` of ``[C V2, V1]`` and the (Wu, Wy)-normalized RCF
   ``{Nc, Dc}`` (14);
2. closed-loop FRF of the identification experiments and ``[No; Do] = T V Ne~^*``
   (Theorem 3);
3. order-n control-relevant coprime-factor fit (10) giving ``P^ = N^ D^^-1`` with the
   structure (12);
4. gamma from the validation experiments (other lines, other operating conditions);
5. ``J(P^, Cexp)``, the bound ``J(P^, Cexp) + gamma`` (Theorem 6) and ``J_WC`` (mu);
6. guaranteed gain bounds of the dual-Youla set (13) on a dense grid: elementwise
   (Corollaries 11, 15) and singular values (Theorems 10, 14).
"""

from __future__ import annotations

import math
import time
from collections import OrderedDict
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np

from rcrid_nodes import schema
from rcrid_nodes.config_io import MAX_CONFIG_BYTES, load_yaml_file, short_repr
from rcrid_nodes.errors import DimensionMismatchError, RcridError
from rcrid_nodes.lti import check_same_sample_time, freqresp

#: Progress callback: ``progress(stage, fraction_done)`` with ``fraction_done`` in [0, 1].
Progress = Callable[[str, float], None]


#: Largest pipeline configuration file [bytes] (the packaged one is below 2 kB).
MAX_PIPELINE_CONFIG_BYTES = MAX_CONFIG_BYTES


#: Smallest accepted median signal-to-noise ratio of the identification FRF over its lines:
#: ``||T_r1||_F^2 / trace(cov(vec T_r1))`` per line (power ratio, 10 dB). Pure noise gives
#: about 1; the default plans give about 1e6, a 100 times smaller excitation still 300,
#: and at 4.5 (0.002 N rms on the default identification plan) the fit no longer yields a
#: model Cexp stabilizes.
MIN_FRF_SNR = 10.0


#: Key of ``summary["timings"]`` holding the wall time of the performance and the gain
#: bounds, which run side by side (their own durations are under their names).
PARALLEL_STAGES = "performance + gain bounds (side by side)"


class PipelineError(RcridError):
    """The recorded experiments cannot produce a model set (message says why)."""


class LowSignalToNoiseError(PipelineError):
    """The identification FRF is dominated by noise: the excitation is too small to identify.

    Raised before the fit (which would otherwise fail with a misleading
    ``NotStabilizingError`` or return a model of the noise); the message gives the median
    signal-to-noise ratio, the limit :data:`MIN_FRF_SNR` and the experiments' excitation rms.
    """


def frf_signal_to_noise(frf: Any) -> np.ndarray:
    """Signal-to-noise power ratio of a closed-loop FRF estimate at each of its lines.

    Parameters
    ----------
    frf : rcrid_nodes.frf.ClosedLoopFRF
        Estimate with its noise covariance (from the period-to-period variation).

    Returns
    -------
    numpy.ndarray
        ``(nf,)`` ratio ``||T_r1||_F^2 / trace(cov(vec T_r1))``; about 1 (or below) where
        the estimate is noise only, ``inf`` where the data are noise-free.
    """
    signal = np.sum(np.abs(frf.T_r1) ** 2, axis=(1, 2))
    noise = np.real(np.trace(frf.T_r1_cov, axis1=1, axis2=2))
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(noise > 0, signal / np.where(noise > 0, noise, 1.0), np.inf)


def check_signal_to_noise(frf: Any, record: Any, minimum: float = MIN_FRF_SNR) -> float:
    """Refuse an identification FRF whose median signal-to-noise ratio is below ``minimum``.

    Parameters
    ----------
    frf : rcrid_nodes.frf.ClosedLoopFRF
        Identification FRF.
    record : rcrid_nodes.bag.ExperimentRecord
        Its record (for the plan's excitation levels in the message).
    minimum : float
        Smallest accepted median of :func:`frf_signal_to_noise` (default :data:`MIN_FRF_SNR`).

    Returns
    -------
    float
        The median signal-to-noise ratio.

    Raises
    ------
    LowSignalToNoiseError
        The median is below ``minimum`` (message with the numbers and what to change).
    """
    snr = frf_signal_to_noise(frf)
    median = float(np.median(snr)) if snr.size else math.inf
    if median >= minimum:
        return median
    levels = []
    for name in frf.experiments:
        exp = record.plan.experiment(name)
        rms = math.sqrt(0.5 * float(np.sum(exp.line_amplitudes() ** 2)))
        levels.append(f"{short_repr(name, 60)} {rms:.3g} rms on {'/'.join(exp.excite)}")
    raise LowSignalToNoiseError(
        f"{frf.source}: the identification FRF is dominated by noise: median signal-to-noise "
        f"ratio {median:.3g} ({10 * math.log10(max(median, 1e-300)):.1f} dB) over "
        f"{snr.size} excited lines, below {minimum:g} (MIN_FRF_SNR); "
        f"{float(np.mean(snr < 1.0)):.0%} of the lines have more noise than estimate. "
        f"Excitation: {short_repr('; '.join(levels), 400)}. Increase the excitation "
        "amplitude (or the number of periods) of the identification experiments")


@dataclass(frozen=True)
class PipelineConfig:
    """Options of :func:`identify` (YAML keys of the same names; unknown keys refused).

    Attributes
    ----------
    order : int
        McMillan degree ``n`` of ``P^`` (paper: 8).
    rigid_body_poles : int or None
        Integrating poles the model must hold; ``None``: ``2 n`` for ``n`` axes (a double
        integrator per axis).
    n_starts, lawson_iterations : int
        Fit effort: subspace starts and Lawson reweighting steps towards the H-inf norm.
    confidence : float
        Confidence level of the FRF noise accounting in gamma.
    weights_file : str or None
        YAML weights (``config/weights.yaml`` format); ``None``: the default loop-shaping
        weights aimed at 90 Hz.
    n_bound_frequencies : int
        Log-spaced frequencies the gain-bound grid starts from.
    bounds_rtol : float
        The grid is refined until the envelopes (valid on every interval between grid
        lines) exceed the line values by at most this (relative) where the set is
        informative.
    bounds_max_points : int
        Cap on the refined grid.
    f_bounds_min, f_bounds_max : float
        Range of that grid [Hz]; ``f_bounds_max`` below the data's Nyquist frequency
        ``1 / (2 Ts)`` (checked by :func:`identify`), ``None``: Nyquist minus 1 Hz.
    """

    order: int = 8
    rigid_body_poles: int | None = None
    n_starts: int = 3
    lawson_iterations: int = 10
    confidence: float = 0.95
    weights_file: str | None = None
    n_bound_frequencies: int = 2000
    bounds_rtol: float = 0.01
    bounds_max_points: int = 40_000
    f_bounds_min: float = 0.5
    f_bounds_max: float | None = None

    def __post_init__(self) -> None:
        def bad(key: str, msg: str) -> None:
            raise PipelineError(f"pipeline config: {key}: {msg}")

        for key, lo, hi in (("order", 1, 200), ("rigid_body_poles", 0, 200), ("n_starts", 1, 20),
                            ("lawson_iterations", 0, 200), ("n_bound_frequencies", 2, 100_000),
                            ("bounds_max_points", 2, 1_000_000)):
            v = getattr(self, key)
            if not (v is None and key == "rigid_body_poles"):
                schema.integer(v, f"pipeline config: {key}", PipelineError, lo, hi)
        for key in ("confidence", "f_bounds_min", "f_bounds_max", "bounds_rtol"):
            v = getattr(self, key)
            if not (v is None and key == "f_bounds_max"):
                schema.number(v, f"pipeline config: {key}", PipelineError)
        if not 0.0 < self.confidence < 1.0:
            bad("confidence", f"must be in (0, 1), got {self.confidence}")
        if not 1e-6 <= self.bounds_rtol <= 1.0:
            bad("bounds_rtol", f"must be in [1e-6, 1], got {self.bounds_rtol}")
        if self.bounds_max_points < self.n_bound_frequencies:
            bad("bounds_max_points", f"must be at least n_bound_frequencies = "
                f"{self.n_bound_frequencies}, got {self.bounds_max_points}")
        if not 0.0 < self.f_bounds_min < (math.inf if self.f_bounds_max is None
                                          else self.f_bounds_max):
            bad("f_bounds_min/f_bounds_max",
                f"need 0 < f_bounds_min < f_bounds_max, got "
                f"{self.f_bounds_min}, {self.f_bounds_max}")
        if self.rigid_body_poles is not None and self.order < self.rigid_body_poles:
            bad("order", f"{self.order} is below rigid_body_poles = {self.rigid_body_poles}")
        if self.weights_file is not None and not isinstance(self.weights_file, str):
            bad("weights_file", f"must be a path string, got {short_repr(self.weights_file)}")

    def rigid_body_poles_for(self, n_axes: int) -> int:
        """``rigid_body_poles``, or ``2 n`` (a double integrator per axis) when not set."""
        return 2 * n_axes if self.rigid_body_poles is None else int(self.rigid_body_poles)

    def f_bounds_max_for(self, sample_time: float) -> float:
        """``f_bounds_max``, checked below the Nyquist frequency of ``sample_time``.

        ``None`` gives Nyquist minus 1 Hz (1249 Hz at 2.5 kHz).

        Raises
        ------
        PipelineError
            ``f_bounds_max`` (or ``f_bounds_min``) is not below the Nyquist frequency.
        """
        nyq = 0.5 / float(sample_time)
        f_max = nyq - 1.0 if self.f_bounds_max is None else float(self.f_bounds_max)
        if not self.f_bounds_min < f_max < nyq:
            raise PipelineError(
                f"pipeline config: f_bounds_min/f_bounds_max: need f_bounds_min < f_bounds_max "
                f"< {nyq:g} Hz (the Nyquist frequency of the data, Ts = {sample_time:g} s), "
                f"got {self.f_bounds_min}, {f_max}")
        return f_max

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> PipelineConfig:
        """Config from a mapping; unknown keys are refused with the valid ones listed."""
        schema.mapping(d, "pipeline config", PipelineError, {f.name for f in fields(cls)})
        return cls(**d)

    @classmethod
    def from_yaml(cls, path: str | Path) -> PipelineConfig:
        """Config from a YAML (or JSON) file (see ``config/pipeline.yaml``).

        Raises
        ------
        FileNotFoundError
            The file does not exist.
        PipelineError
            Larger than :data:`MAX_PIPELINE_CONFIG_BYTES`, not valid YAML (anchors,
            aliases, merge keys refused, nesting limited: :mod:`rcrid_nodes.config_io`),
            or bad keys or values (named).
        """
        p = Path(path)
        if not p.is_file():
            raise FileNotFoundError(f"pipeline config file not found: {p}")
        d = load_yaml_file(p, PipelineError, "pipeline config", MAX_PIPELINE_CONFIG_BYTES,
                           "MAX_PIPELINE_CONFIG_BYTES")
        d = {} if d is None else d
        try:
            return cls.from_dict(d)
        except PipelineError as exc:
            raise PipelineError(f"{p}: {exc}") from exc


def _complete_experiments_only(record: Any) -> tuple[Any, list[str]]:
    """The record with its plan cut to the experiments its samples cover completely.

    Returns the record and the names of the experiments left out.

    A bag read with ``allow_truncated=True`` (a run stopped early, a recorder killed) holds
    fewer samples than its plan; the experiments it does hold completely are still valid
    periodic data. A record without any complete experiment is an error.
    """
    import dataclasses

    n = int(np.asarray(record.k).size)
    plan = record.plan
    if n >= plan.total_samples:
        return record, []
    kept = tuple(e for e in plan.experiments if e.stop_sample <= n)
    if not kept:
        raise PipelineError(
            f"identify: {record.source} holds {n} samples, not one complete experiment "
            f"(the first ends at sample {plan.experiments[0].stop_sample})")
    left_out = [e.name for e in plan.experiments if e.stop_sample > n]
    return dataclasses.replace(record, plan=dataclasses.replace(plan, experiments=kept)), left_out


def _same_controller(a: Any, b: Any) -> bool:
    return all(np.array_equal(np.asarray(getattr(a, m)), np.asarray(getattr(b, m)))
               for m in "ABCD") and float(a.dt) == float(b.dt)


def _ss_arrays(name: str, sys: Any) -> dict[str, np.ndarray]:
    return {f"{name}_{m}": np.asarray(getattr(sys, m), dtype=float) for m in "ABCD"}


@dataclass(frozen=True)
class NominalModel:
    """Steps 1-3 of :func:`identify`: what the identification experiments alone give.

    Attributes
    ----------
    controller : control.StateSpace
        Cexp of the records.
    weights : rcrid_nodes.weights.Weights
        ``W``, ``V``.
    lcf, ncf : object
        Co-inner LCF ``{Ne~, De~}`` of ``[C V2, V1]`` and (Wu, Wy)-normalized RCF
        ``{Nc, Dc}`` (14) of Cexp.
    frf : rcrid_nodes.frf.ClosedLoopFRF
        Identification FRF.
    factors : rcrid_nodes.frf.CoprimeFactorFRF
        ``[No; Do]`` at the identification lines (Theorem 3).
    fit : rcrid_nodes.fit.FitResult
        The control-relevant model (10), (12).
    record : object
        The record holding the identification experiments.
    records : tuple
        All records, cut to their complete experiments.
    left_out : tuple of str
        Experiments of truncated records that were left out.
    timings : dict
        Seconds per step.
    """

    controller: Any
    weights: Any
    lcf: Any
    ncf: Any
    frf: Any
    factors: Any
    fit: Any
    record: Any
    records: tuple
    left_out: tuple[str, ...]
    timings: dict


def _check_parallel(where: str, parallel: str) -> None:
    """``parallel`` is a mode of :mod:`rcrid_nodes.side_by_side`, else a named PipelineError."""
    from rcrid_nodes.side_by_side import MODES

    if parallel not in MODES:
        raise PipelineError(f"{where}: parallel must be one of {', '.join(MODES)}, "
                            f"got {short_repr(parallel)}")


def identify_nominal(
    records: Sequence[Any],
    config: PipelineConfig | None = None,
    progress: Progress | None = None,
    parallel: str = "threads",
) -> NominalModel:
    """Nominal model from the identification experiments (steps 1-3 of :func:`identify`).

    The validation design (:mod:`rcrid_nodes.validation_design`) starts from it; records
    need no validation experiment here.

    Parameters
    ----------
    records : sequence of rcrid_nodes.bag.ExperimentRecord
        Recorded runs, all with the same controller; exactly one holds identification
        experiments.
    config : PipelineConfig, optional
        Options; defaults to :class:`PipelineConfig()`.
    progress : callable, optional
        ``progress(stage, fraction)``.
    parallel : {"threads", "processes"}
        How the fit's starts run side by side (as in :func:`identify`).

    Returns
    -------
    NominalModel
        Factorizations of Cexp, identification FRF and the fitted model.

    Raises
    ------
    PipelineError
        No records, records from different controllers, no or several identification
        groups.
    LowSignalToNoiseError
        The identification FRF's median signal-to-noise ratio is below :data:`MIN_FRF_SNR`.
    """
    from rcrid_nodes.blas_threads import single_blas_thread

    _check_parallel("identify_nominal", parallel)
    with single_blas_thread():  # small matrices: BLAS threads only contend (issue 12)
        return _identify_nominal(records, config, progress, parallel)


def _identify_nominal(records: Sequence[Any], config: PipelineConfig | None,
                      progress: Progress | None, parallel: str) -> NominalModel:
    """:func:`identify_nominal` (with one BLAS thread)."""
    from rcrid_nodes.factorizations import coinner_lcf, weighted_normalized_rcf
    from rcrid_nodes.fit import fit_control_relevant
    from rcrid_nodes.frf import closed_loop_frf, coprime_factor_frf
    from rcrid_nodes.weights import Weights, default_weights

    cfg = config or PipelineConfig()
    report = progress or (lambda stage, fraction: None)
    timings: dict[str, float] = {}
    trimmed = [_complete_experiments_only(r) for r in records]
    records = [r for r, _ in trimmed]
    left_out = tuple(name for _, names in trimmed for name in names)
    if not records:
        raise PipelineError("identify: no experiment records given")
    C = records[0].controller
    for r in records[1:]:
        if not _same_controller(r.controller, C):
            raise PipelineError(
                f"identify: {r.source} was recorded with a different controller than "
                f"{records[0].source}; a model set is defined for one Cexp")
    n_axes, dt = _axes_and_sample_time(records)
    id_records = [r for r in records if r.plan.by_purpose("identification")]
    if len(id_records) != 1:
        where = ", ".join(r.source for r in id_records) or "none of the records"
        raise PipelineError(
            f"identify: need exactly one record with identification experiments, found "
            f"{len(id_records)} ({where})")
    rec_id = id_records[0]

    key = _nominal_key(rec_id, cfg)
    cached = _NOMINAL_CACHE.get(key)
    if cached is not None:
        _NOMINAL_CACHE.move_to_end(key)
        report("fit", 0.1)
        weights, lcf, ncf, frf_id, cf_id, fit = cached
        return NominalModel(controller=C, weights=weights, lcf=lcf, ncf=ncf, frf=frf_id,
                            factors=cf_id, fit=fit, record=rec_id, records=tuple(records),
                            left_out=left_out, timings={"fit (same data as before)": 0.0})

    # 1. weights and factorizations of Cexp
    t0 = time.perf_counter()
    report("factorizations", 0.0)
    weights = (Weights.from_yaml(cfg.weights_file, n_axes=n_axes, sample_time=dt)
               if cfg.weights_file else default_weights(n_axes, dt))
    check_same_sample_time(weights.dt, "the weights", dt, "the plan")
    lcf = coinner_lcf(C, weights)
    ncf = weighted_normalized_rcf(C, weights)
    timings["factorizations"] = time.perf_counter() - t0

    # 2. identification FRF and coprime factors from data (Theorem 3)
    t0 = time.perf_counter()
    report("frf", 0.05)
    frf_id = closed_loop_frf(rec_id, purpose="identification")
    check_signal_to_noise(frf_id, rec_id)
    cf_id = coprime_factor_frf(frf_id, lcf, weights)
    timings["frf"] = time.perf_counter() - t0

    # 3. control-relevant fit (10) with structure (12)
    t0 = time.perf_counter()
    report("fit", 0.1)
    fit = fit_control_relevant(cf_id, lcf, weights, C, n=cfg.order,
                               rigid_body_poles=cfg.rigid_body_poles_for(n_axes),
                               n_starts=cfg.n_starts,
                               lawson_iterations=cfg.lawson_iterations, parallel=parallel)
    timings["fit"] = time.perf_counter() - t0
    _NOMINAL_CACHE[key] = (weights, lcf, ncf, frf_id, cf_id, fit)
    while len(_NOMINAL_CACHE) > 4:
        _NOMINAL_CACHE.popitem(last=False)
    return NominalModel(controller=C, weights=weights, lcf=lcf, ncf=ncf, frf=frf_id,
                        factors=cf_id, fit=fit, record=rec_id, records=tuple(records),
                        left_out=left_out, timings=timings)


def _axes_and_sample_time(records: Sequence[Any]) -> tuple[int, float]:
    """Number of axes and sample time shared by every record's plan, data and controller.

    Raises
    ------
    rcrid_nodes.errors.SampleTimeMismatchError
        A plan and the controller (or two plans) have different sample times.
    rcrid_nodes.errors.DimensionMismatchError
        A plan, its data or the controller have a different number of axes.
    """
    first = records[0]
    n, dt = first.plan.n_axes, float(first.plan.sample_time)
    for r in records:
        check_same_sample_time(float(r.plan.sample_time), f"the plan of {r.source}", dt,
                               f"the plan of {first.source}")
        check_same_sample_time(float(r.controller.dt), f"the controller of {r.source}",
                               float(r.plan.sample_time), f"the plan of {r.source}")
        sizes = {"plan": r.plan.n_axes, "controller": int(r.controller.ninputs),
                 "y": int(np.shape(r.y)[1]), "u": int(np.shape(r.u)[1])}
        if set(sizes.values()) != {n}:
            raise DimensionMismatchError(
                f"identify: {r.source}: numbers of axes disagree: "
                + ", ".join(f"{k} {v}" for k, v in sizes.items())
                + f" (the first plan has {n}: {list(first.plan.axes)})")
    return n, dt


#: Steps 1-3 of the last few identifications in this process, by the content of their
#: identification record and the configuration: the fit is deterministic, so ``rcrid run``
#: (stage 1, then both stages) and repeated analyses of the same data reuse it.
_NOMINAL_CACHE: OrderedDict[str, tuple] = OrderedDict()


def _nominal_key(record: Any, cfg: PipelineConfig) -> str:
    """Digest of everything steps 1-3 depend on: identification data, plan, Cexp, options."""
    import hashlib
    import json

    h = hashlib.sha256()
    h.update(record.plan.to_json().encode())
    h.update(json.dumps(asdict(cfg), sort_keys=True).encode())
    if cfg.weights_file:
        h.update(Path(cfg.weights_file).read_bytes())
    for m in "ABCD":
        h.update(np.ascontiguousarray(np.asarray(getattr(record.controller, m), float)).tobytes())
    h.update(repr(float(record.controller.dt)).encode())
    for e in record.plan.by_purpose("identification"):
        for name in ("y", "u", "r1", "r2"):
            h.update(np.ascontiguousarray(  # slice first: r1 / r2 may be computed on demand
                getattr(record, name)[e.start_sample:e.stop_sample], float).tobytes())
    return h.hexdigest()


def validation_groups(records: Sequence[Any]) -> list[tuple[Any, str, list[str]]]:
    """``(record, condition, experiment names)``: one FRF group per record, condition, period.

    The groups of one condition are pooled by
    :func:`rcrid_nodes.uncertainty.estimate_gamma`.
    """
    return [
        (r, cond, [e.name for e in r.plan.by_purpose("validation")
                   if (e.condition, e.period_samples) == (cond, period)])
        for r in records
        for cond, period in dict.fromkeys((e.condition, e.period_samples)
                                          for e in r.plan.by_purpose("validation"))]


def identify(
    records: Sequence[Any],
    config: PipelineConfig | None = None,
    progress: Progress | None = None,
    parallel: str = "threads",
) -> Any:
    """Nominal model, gamma, performance numbers and gain bounds from recorded experiments.

    Parameters
    ----------
    records : sequence of rcrid_nodes.bag.ExperimentRecord
        Recorded runs (from bags or collected live), all with the same controller. One
        of them holds the identification experiments; validation experiments may be in
        any of them.
    config : PipelineConfig, optional
        Options; defaults to :class:`PipelineConfig()`.
    progress : callable, optional
        ``progress(stage, fraction)`` called as the work proceeds.
    parallel : {"threads", "processes"}
        How the independent stages run side by side (:mod:`rcrid_nodes.side_by_side`):
        ``"processes"`` (forked workers, about two times faster on two cores; only for a
        process without other threads, e.g. the command line) or ``"threads"`` (safe
        everywhere, e.g. beside the ROS 2 middleware). The results are the same.

    Returns
    -------
    rcrid_nodes.results.Results
        Everything the node publishes and the command writes.

    Raises
    ------
    PipelineError
        No records, records from different controllers, no or several identification
        groups, no validation experiment.
    LowSignalToNoiseError
        The identification FRF's median signal-to-noise ratio is below :data:`MIN_FRF_SNR`.
    rcrid_nodes.errors.RcridError
        Any named error of the steps (FRF, fit, model set).
    """
    from rcrid_nodes.blas_threads import single_blas_thread

    _check_parallel("identify", parallel)
    with single_blas_thread():  # small matrices: BLAS threads only contend (issue 12)
        return _identify(records, config, progress, parallel)


def _identify(records: Sequence[Any], config: PipelineConfig | None,
              progress: Progress | None, parallel: str) -> Any:
    """:func:`identify` (with one BLAS thread)."""
    from rcrid_nodes.diagnostics import assess
    from rcrid_nodes.frf import closed_loop_frf, coprime_factor_frf
    from rcrid_nodes.gain_bounds import model_set_bounds
    from rcrid_nodes.performance import worst_case_performance
    from rcrid_nodes.results import Results
    from rcrid_nodes.side_by_side import resolved_mode, side_by_side
    from rcrid_nodes.uncertainty import ValidationData, estimate_gamma
    from rcrid_nodes.validation_design import find_resonances

    cfg = config or PipelineConfig()
    report = progress or (lambda stage, fraction: None)
    t_start = time.perf_counter()
    groups = validation_groups(records)
    if not groups:
        raise PipelineError(
            "identify: no validation experiments in the plan(s); gamma is quantified from "
            "validation data on other lines / conditions (add experiments with "
            "purpose: validation, or design them: rcrid design-validation / rcrid run)")
    nominal = identify_nominal(records, cfg, progress, parallel)
    C, weights, lcf, ncf, fit = (nominal.controller, nominal.weights, nominal.lcf,
                                 nominal.ncf, nominal.fit)
    frf_id, cf_id, rec_id = nominal.frf, nominal.factors, nominal.record
    timings = dict(nominal.timings)

    def stage_done(name: str, t0: float) -> float:
        timings[name] = time.perf_counter() - t0
        return time.perf_counter()

    # 4. gamma from validation experiments
    t0 = time.perf_counter()
    report("gamma", 0.6)
    validation = []
    for r, condition, names in validation_groups(nominal.records):
        frf_v = closed_loop_frf(r, experiments=names)
        cf_v = coprime_factor_frf(frf_v, lcf, weights)
        validation.append(ValidationData.from_frf(f"{Path(r.source).name}:{condition}", frf_v, cf_v))

    def response(sys: Any) -> Callable[[np.ndarray], np.ndarray]:
        return lambda f_hz: freqresp(sys, f_hz)

    resonances = find_resonances(fit.P_hat, C, frf_id)
    gam = estimate_gamma(validation, *(response(s) for s in (fit.N_hat, fit.D_hat, ncf.Nc, ncf.Dc)),
                         controller=response(C), confidence=cfg.confidence,
                         sample_time=float(C.dt),
                         resonances=[(r.f_hz, r.bandwidth_hz) for r in resonances],
                         parallel=parallel)
    t0 = stage_done("gamma", t0)

    # 5. performance: J(P^), Theorem 6 bound, exact worst case (mu), and
    # 6. gain bounds of the set (Section IV), guaranteed at the grid lines and, as
    #    envelopes, on every interval between them (the grid is refined until the
    #    envelopes are within bounds_rtol of the line values where the set is informative).
    #    Both need only the model and gamma: the performance runs beside the bounds
    #    (rcrid_nodes.side_by_side: a forked worker or a thread, the same numbers).
    report("performance", 0.7)
    dt = float(rec_id.plan.sample_time)
    # with forked workers the bounds' frequency axis is also cut in two halves (threads
    # would only contend for the GIL there)
    split_bounds = "processes" if resolved_mode(parallel) == "processes" else None

    def performance_stage() -> tuple[Any, float]:
        t_perf = time.perf_counter()
        out = worst_case_performance(fit.N_hat, fit.D_hat, ncf.Nc, ncf.Dc, C, weights,
                                     gam.gamma, P_hat=fit.P_hat)
        return out, time.perf_counter() - t_perf

    f0 = np.geomspace(cfg.f_bounds_min, cfg.f_bounds_max_for(dt), cfg.n_bound_frequencies)

    def bounds_stage() -> tuple[Any, np.ndarray, float]:
        t_bounds = time.perf_counter()
        out = model_set_bounds(fit.N_hat, fit.D_hat, ncf.Nc, ncf.Dc, gam.gamma, f0,
                               rtol=cfg.bounds_rtol, max_points=cfg.bounds_max_points,
                               parallel=split_bounds)
        return out, freqresp(fit.P_hat, out.f_hz), time.perf_counter() - t_bounds

    report("gain bounds", 0.85)
    (msb, P_nom, timings["gain bounds"]), (perf, timings["performance"]) = side_by_side(
        [bounds_stage, performance_stage], parallel)
    f, elem, sv = msb.f_hz, msb.points.elementwise, msb.points.singular_values
    t0 = stage_done(PARALLEL_STAGES, t0)  # the wall time of the two side by side

    # 7. diagnostics: informativeness, well-posedness, validation resolution, transients
    gamma_sigma_h11 = msb.points.wellposed
    attainment_ok = bool(elem.attainment_ok and sv.attainment_ok)
    diag = assess(
        f_grid=f, alpha_sv=sv.alpha, beta_sv=sv.beta, alpha_elem=elem.alpha,
        beta_elem=elem.beta, gamma_sigma_h11=gamma_sigma_h11, gamma=gam,
        J_nominal=float(perf.j_nominal.value), P_hat=fit.P_hat, controller=C, weights=weights,
        experiments=[e for r in nominal.records for e in r.plan.experiments],
        attainment_ok=attainment_ok)
    t0 = stage_done("diagnostics", t0)

    def gap(x: np.ndarray) -> float:
        x = np.asarray(x, float)
        return float(np.nanmax(x)) if np.any(np.isfinite(x)) else 0.0

    arrays: dict[str, np.ndarray] = {
        "f_grid": f,
        "P_nominal": P_nom,
        "sv_nominal": np.linalg.svd(P_nom, compute_uv=False),
        "alpha_elem": elem.alpha, "beta_elem": elem.beta,
        "alpha_sv": sv.alpha, "beta_sv": sv.beta,
        "alpha_elem_env": msb.alpha_env, "beta_elem_env": msb.beta_env,
        "alpha_sv_env": msb.alpha_sv_env, "beta_sv_env": msb.beta_sv_env,
        "wellposed_env": msb.wellposed_env,
        "du_alpha_sv": sv.du_alpha, "du_beta_sv": sv.du_beta,
        "frf_f": np.asarray(frf_id.f, float), "frf_P": frf_id.plant, "frf_T": frf_id.T,
        "frf_NoDo": cf_id.NoDo,
        "fit_criterion_per_line": np.asarray(fit.criterion_per_line, float),
        "gamma_f": gam.f_hz, "gamma_sigma": gam.sigma, "gamma_radius": gam.radius,
        "gamma_record": gam.record, "gamma_cv_ratio": gam.cv_ratio,
        "gamma_sigma_h11": gamma_sigma_h11,
        "gamma_f_fine": gam.f_fine, "gamma_upper_fine": gam.upper_fine,
        "gamma_record_fine": gam.record_fine,
        "J_nominal_f": perf.j_nominal.f_hz, "J_nominal_values": perf.j_nominal.per_frequency,
        "J_wc_f": perf.j_worst_case.f_hz, "J_wc_values": perf.j_worst_case.per_frequency,
    }
    for name, sys in (("P_hat", fit.P_hat), ("N_hat", fit.N_hat), ("D_hat", fit.D_hat),
                      ("Nc", ncf.Nc), ("Dc", ncf.Dc), ("Cexp", C)):
        arrays.update(_ss_arrays(name, sys))

    j_nom = float(perf.j_nominal.value)
    summary: dict[str, Any] = {
        "plan": rec_id.plan.name,
        "sources": [str(r.source) for r in nominal.records],
        "sample_time": dt,
        "n_axes": int(rec_id.plan.n_axes),
        "axes": list(rec_id.plan.axes),
        "order": int(fit.order),
        "n_lines": int(fit.n_lines),
        "identification_experiments": list(frf_id.experiments),
        "validation_groups": [v.name for v in validation],
        "experiments_left_out": list(nominal.left_out),
        "criterion": float(fit.criterion),
        "fit": {"iterations": int(fit.iterations), "starts": int(fit.starts),
                "lawson_iterations": int(fit.lawson_iterations), "best_start": fit.best_start,
                "wall_time": float(fit.wall_time)},
        "gamma": float(gam.gamma),
        "gamma_lines": float(gam.gamma_lines),
        "gamma_unfalsified": float(gam.gamma_unfalsified),
        "gamma_guaranteed": bool(diag.guaranteed),
        "gamma_per_condition": [c.to_dict() for c in gam.per_condition],
        "resonances": [{"f_hz": r.f_hz, "bandwidth_hz": r.bandwidth_hz, "zeta": r.zeta,
                        "source": r.source} for r in resonances],
        "confidence": float(gam.confidence),
        "J_nominal": j_nom,
        "J_nominal_grid": perf.j_nominal.grid,
        "J_nominal_upper": perf.j_nominal_upper,
        "J_bound": float(perf.bound),
        "J_wc": float(perf.j_worst_case.value),
        "J_wc_grid": perf.j_worst_case.grid,
        "gamma_over_J": float(gam.gamma / j_nom) if j_nom > 0 else math.inf,
        "max_inner_defect": float(perf.max_inner_defect),
        "n_bound_frequencies": int(f.size),
        "bound_grid": (f"{f0.size} log-spaced frequencies {f[0]:.3g}-{f[-1]:.5g} Hz refined to "
                       f"{f.size} (envelopes within {100 * msb.rtol:g} % of the line values "
                       f"where informative); alpha and beta hold at every frequency of the "
                       f"range through the envelopes (arrays *_env)"),
        "bound_attainment_gap": {
            "elementwise_alpha": gap(elem.alpha_gap), "elementwise_beta": gap(elem.beta_gap),
            "sv_alpha": gap(sv.alpha_gap), "sv_beta": gap(sv.beta_gap),
        },
        "bound_attainment_ok": attainment_ok,
        "bound_envelopes": {
            "n_start": int(msb.n_start), "n_added": int(msb.n_added), "rounds": int(msb.rounds),
            "rtol": float(msb.rtol), "worst_excess": float(msb.worst_excess),
            "worst_excess_all": float(msb.worst_excess_all),
            "n_unresolved": int(msb.n_unresolved), "capped": bool(msb.capped),
            "wall_time": float(msb.wall_time),
        },
        "diagnostics": diag.to_dict(),
        "informative": bool(diag.informative),
        "warnings": [str(w) for w in diag.warnings],
        "config": asdict(cfg),
        "timings": timings,
    }
    summary["time_total"] = time.perf_counter() - t_start
    report("done", 1.0)
    return Results(summary=summary, arrays=arrays)
