"""Nonparametric closed-loop FRF and the coprime-factor FRF ``[No; Do]`` (Theorem 3).

The loop (paper Fig. 1, eq. (2)) has ``T(P, C) = [P; I] (I + C P)^-1 [C  I]``, i.e.
``T = T_r1 [C  I]`` with ``T_r1 = [P; I] (I + C P)^-1``. At every excited line the
controller response ``C(e^jw)`` is known exactly, so the effective input of an experiment
is ``rho = C r2 + r1`` (``n`` forces for ``n`` axes) and ``z = [y; u] = T_r1 rho``. Stacking the
experiments of one identification group (one experiment per input channel, or orthogonal
multisines with Hadamard sign patterns and shared phases) gives ``Z = T_r1 Rho`` per line,
``T_r1 = Z Rho^+`` whenever ``Rho`` (n x n_experiments) has rank n.

Only the steady-state periods are used (the ``transient_periods`` of every experiment are
dropped). Each period is transformed with the DFT of its length; ``Z`` is the mean over
the periods, its covariance the sample covariance of the period-to-period variation
divided by the number of periods (the covariance of the mean). The covariance is
propagated linearly to ``T_r1``, ``T`` and ``[No; Do]``.

``[No; Do] = T(Po, C) V Ne~^*`` (BRIEF section 2): from ``T V = [No; Do] Ne~`` and
``Ne~ Ne~^* = I``. No plant response is ever inverted.

Confidence bands: for a complex element with circular Gaussian error estimated from ``P``
periods, ``|x_hat - x|^2 / var_hat ~ F(2, 2 (P - 1))`` (``var_hat`` the estimated variance
of the mean), so the band radius at level ``q`` is ``sqrt(F_q(2, 2 (P - 1)) var_hat)``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import scipy.stats

from rcrid_nodes.errors import ParameterError, RcridError
from rcrid_nodes.factorizations import CoinnerLCF
from rcrid_nodes.lti import freqresp
from rcrid_nodes.weights import Weights

#: Rank tolerance of the excitation matrix ``Rho`` (ratio of its singular values).
RANK_TOLERANCE = 1e-6


class FrfError(RcridError):
    """The data cannot give a closed-loop FRF estimate."""


class MissingPeriodsError(FrfError):
    """An experiment has fewer than 2 steady-state periods, or the record ends early."""


class NonFiniteDataError(FrfError):
    """A sample used by the estimate is NaN or infinite."""


class NotIdentifiableError(FrfError):
    """The experiments do not make the n x n closed-loop response identifiable at a line."""


@dataclass(frozen=True)
class ClosedLoopFRF:
    """Closed-loop FRF estimate of one identification group, with its noise covariance.

    Attributes
    ----------
    f : numpy.ndarray
        ``(nf,)`` line frequencies [Hz].
    lines : numpy.ndarray
        ``(nf,)`` harmonic indices of the period.
    period_samples : int
        Period length of the group.
    T : numpy.ndarray
        ``(nf, 2n, 2n)`` estimate of ``T(Po, C)`` (2): ``[r2; r1] -> [y; u]`` (``n`` axes).
    T_r1 : numpy.ndarray
        ``(nf, 2n, n)`` estimate of ``[Po; I] (I + C Po)^-1``.
    T_r1_cov : numpy.ndarray
        ``(nf, 2n^2, 2n^2)`` covariance of ``vec(T_r1)`` (columns stacked).
    T_var : numpy.ndarray
        ``(nf, 2n, 2n)`` variance of every element of ``T``.
    controller : numpy.ndarray
        ``(nf, n, n)`` controller response ``C(e^jw)`` at the lines.
    dof : int
        Periods minus one (smallest over the experiments): degrees of freedom of the
        variance estimate.
    experiments : tuple of str
        Names of the experiments used.
    condition : str
        Their operating condition.
    source : str
        Where the data came from.
    """

    f: np.ndarray
    lines: np.ndarray
    period_samples: int
    T: np.ndarray
    T_r1: np.ndarray
    T_r1_cov: np.ndarray
    T_var: np.ndarray
    controller: np.ndarray
    dof: int
    experiments: tuple[str, ...]
    condition: str
    source: str

    def band(self, level: float = 0.99) -> np.ndarray:
        """Radius ``(nf, 2n, 2n)`` of the per-element confidence disc of ``T`` at ``level``."""
        return band_radius(self.T_var, self.dof, level)

    @property
    def plant(self) -> np.ndarray:
        """``(nf, n, n)`` plant FRF ``Po = T_yr1 T_ur1^-1`` (for baselines and plots only)."""
        n = self.T_r1.shape[2]
        return self.T_r1[:, :n, :] @ np.linalg.inv(self.T_r1[:, n:, :])


@dataclass(frozen=True)
class CoprimeFactorFRF:
    """Coprime-factor FRF ``[No; Do] = T(Po, C) V Ne~^*`` (Theorem 3, eq. (11)).

    Attributes
    ----------
    f, lines : numpy.ndarray
        ``(nf,)`` line frequencies [Hz] and harmonic indices.
    NoDo : numpy.ndarray
        ``(nf, 2n, n)`` estimate of ``[No; Do]``.
    cov : numpy.ndarray
        ``(nf, 2n^2, 2n^2)`` covariance of ``vec([No; Do])``.
    var : numpy.ndarray
        ``(nf, 2n, n)`` variance of every element.
    dof : int
        Degrees of freedom of the variance estimate.
    T : numpy.ndarray
        ``(nf, 2n, 2n)`` the closed-loop FRF ``T(Po, C)`` it came from (for criterion (9)).
    """

    f: np.ndarray
    lines: np.ndarray
    NoDo: np.ndarray
    cov: np.ndarray
    var: np.ndarray
    dof: int
    T: np.ndarray

    def band(self, level: float = 0.99) -> np.ndarray:
        """Radius ``(nf, 2n, n)`` of the per-element confidence disc at ``level``."""
        return band_radius(self.var, self.dof, level)


def band_radius(var: np.ndarray, dof: int, level: float = 0.99) -> np.ndarray:
    """Confidence radius of complex estimates from their estimated variance.

    Parameters
    ----------
    var : numpy.ndarray
        Estimated variance of each (complex) estimate.
    dof : int
        Periods minus one of the variance estimate (>= 1).
    level : float
        Confidence level in (0, 1).

    Returns
    -------
    numpy.ndarray
        ``sqrt(F_level(2, 2 dof) var)``: ``|x_hat - x| <=`` radius with probability
        ``level`` for circular complex Gaussian errors.
    """
    if not 0.0 < level < 1.0:
        raise ParameterError(f"band level must be in (0, 1), got {level}")
    if dof < 1:
        raise ParameterError(f"band needs dof >= 1, got {dof}")
    return np.sqrt(scipy.stats.f.ppf(level, 2, 2 * dof) * np.asarray(var))


def _select(plan: Any, purpose: str, condition: str | None,
            experiments: Sequence[str] | None, source: str) -> list[Any]:
    if experiments is not None:
        names = [e.name for e in plan.experiments]
        missing = [n for n in experiments if n not in names]
        if missing:
            raise FrfError(f"{source}: experiments {missing} not in the plan (have {names})")
        chosen = [e for e in plan.experiments if e.name in experiments]
    else:
        chosen = [e for e in plan.experiments if e.purpose == purpose
                  and (condition is None or e.condition == condition)]
    if not chosen:
        raise NotIdentifiableError(
            f"{source}: no {purpose} experiment"
            + (f" on condition {condition!r}" if condition else "") + " in the plan"
        )
    conds = sorted({e.condition for e in chosen})
    if len(conds) > 1:
        raise FrfError(f"{source}: experiments {[e.name for e in chosen]} span conditions "
                       f"{conds}; choose one with condition=")
    periods = sorted({e.period_samples for e in chosen})
    if len(periods) > 1:
        raise FrfError(f"{source}: experiments {[e.name for e in chosen]} have different "
                       f"period lengths {periods}; an FRF group needs one frequency grid")
    return chosen


#: Samples of one block of periods transformed at once by :func:`_period_moments`: memory
#: of the FRF in the period length, not in the length of the experiment.
BLOCK_SAMPLES = 1 << 16


def _period_spectra(record: Any, exp: Any, lines: np.ndarray, p0: int = 0,
                    p1: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """DFT of the steady-state periods ``p0 <= p < p1`` of ``z = [y; u]`` and ``r = [r2; r1]`` at ``lines``.

    Returns ``Z (p1 - p0, nf, 2n)`` and ``R (p1 - p0, nf, 2n)`` for ``n`` axes. Only those periods are read
    from the record (``record.y[a:b]``, ...).
    """
    src = getattr(record, "source", "record")
    if exp.periods < 2:
        raise MissingPeriodsError(
            f"{src}: experiment {exp.name!r} has {exp.periods} steady-state period(s); the "
            "noise covariance needs at least 2 (period-to-period variation)"
        )
    n_rec = int(np.shape(record.y)[0])
    if n_rec < exp.stop_sample:
        have = max(0, (n_rec - exp.steady_start) // exp.period_samples)
        raise MissingPeriodsError(
            f"{src}: record has {n_rec} samples but experiment {exp.name!r} needs samples up to "
            f"{exp.stop_sample - 1} ({exp.periods} steady-state periods of {exp.period_samples}; "
            f"only {have} complete)"
        )
    p1 = exp.periods if p1 is None else p1
    a = exp.steady_start + p0 * exp.period_samples
    b = exp.steady_start + p1 * exp.period_samples
    signals = {"y": record.y, "u": record.u, "r2": record.r2, "r1": record.r1}
    seg = {}
    for name, x in signals.items():
        x = np.asarray(x[a:b], dtype=float)
        bad = ~np.isfinite(x)
        if bad.any():
            i = int(np.flatnonzero(bad.any(axis=1))[0])
            raise NonFiniteDataError(
                f"{src}: experiment {exp.name!r}: signal {name} is not finite at sample "
                f"k = {a + i} (value {x[i].tolist()})"
            )
        seg[name] = x.reshape(p1 - p0, exp.period_samples, x.shape[1])
    z = np.concatenate([seg["y"], seg["u"]], axis=2)
    r = np.concatenate([seg["r2"], seg["r1"]], axis=2)
    Z = np.fft.rfft(z, axis=1)[:, lines, :]
    R = np.fft.rfft(r, axis=1)[:, lines, :]
    return Z, R


def _period_moments(record: Any, exp: Any,
                    lines: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """Mean spectra over the steady-state periods and the scatter of ``Z`` about its mean.

    Returns ``zbar (nf, 2n)``, ``rbar (nf, 2n)``, ``S = sum_p (Z_p - zbar)(Z_p - zbar)^H``
    ``(nf, 2n, 2n)`` and the number of periods ``P``. The periods are transformed in blocks
    of about :data:`BLOCK_SAMPLES` samples, twice (means first, then the scatter), so the
    memory is that of a block, however long the experiment.
    """
    P = exp.periods
    step = max(1, BLOCK_SAMPLES // exp.period_samples)
    blocks = [(p, min(p + step, P)) for p in range(0, max(P, 1), step)]
    zsum: np.ndarray | complex = 0.0
    rsum: np.ndarray | complex = 0.0
    for p0, p1 in blocks:
        Z, R = _period_spectra(record, exp, lines, p0, p1)
        zsum = zsum + Z.sum(axis=0)
        rsum = rsum + R.sum(axis=0)
    zbar, rbar = zsum / P, rsum / P
    S = np.zeros(zbar.shape + zbar.shape[-1:], dtype=complex)
    for p0, p1 in blocks:
        Z, _ = _period_spectra(record, exp, lines, p0, p1) if len(blocks) > 1 else (Z, R)
        dz = Z - zbar
        S += np.einsum("pki,pkj->kij", dz, dz.conj())
    return zbar, rbar, S, P


def closed_loop_frf(
    record: Any,
    purpose: str = "identification",
    condition: str | None = None,
    experiments: Sequence[str] | None = None,
) -> ClosedLoopFRF:
    """Closed-loop FRF ``T(Po, C)`` and its noise covariance from one experiment group.

    Parameters
    ----------
    record : rcrid_nodes.bag.ExperimentRecord
        Recorded run (plan, controller, ``y``, ``u``, ``r1``, ``r2``).
    purpose : str
        Experiments of this purpose form the group (``"identification"``).
    condition : str, optional
        Restrict to one operating condition (needed when the purpose spans several).
    experiments : sequence of str, optional
        Explicit experiment names (overrides ``purpose`` and ``condition``).

    Returns
    -------
    ClosedLoopFRF
        ``T``, ``T_r1`` and covariances at the union of the experiments' lines.

    Raises
    ------
    MissingPeriodsError
        Fewer than 2 steady-state periods, or the record ends before an experiment does.
    NonFiniteDataError
        NaN/Inf in a used sample (names experiment, signal and sample index).
    NotIdentifiableError
        No such experiments, or ``Rho = C R2 + R1`` has rank < n at some lines (names the
        lines and the experiments).
    FrfError
        Experiments of different conditions or period lengths.

    Notes
    -----
    Implements eq. (2) with the structure ``T = T_r1 [C I]``; the covariance of the mean
    over periods is propagated linearly (``vec(Z Rho^+) = (Rho^+T kron I) vec(Z)``).
    """
    src = str(getattr(record, "source", "record"))
    plan = record.plan
    group = _select(plan, purpose, condition, experiments, src)
    period = group[0].period_samples
    lines = np.unique(np.concatenate([np.asarray(e.lines, dtype=np.int64) for e in group]))
    f = lines / (period * float(plan.sample_time))
    Cf = freqresp(record.controller, f)  # (nf, n, n)
    n = Cf.shape[1]
    nf, ne = lines.size, len(group)
    Zbar = np.zeros((nf, 2 * n, ne), dtype=complex)
    Rho = np.zeros((nf, n, ne), dtype=complex)
    covZ = np.zeros((nf, 2 * n * ne, 2 * n * ne), dtype=complex)
    for j, exp in enumerate(group):
        zbar, rbar, S, P = _period_moments(record, exp, lines)  # (nf, 2n), (nf, 2n), (nf, 2n, 2n)
        covZ[:, 2 * n * j:2 * n * (j + 1), 2 * n * j:2 * n * (j + 1)] = S / (P - 1) / P
        Zbar[:, :, j] = zbar
        Rho[:, :, j] = (Cf @ rbar[:, :n, None])[:, :, 0] + rbar[:, n:]
    sv = np.linalg.svd(Rho, compute_uv=False)  # (nf, min(n, ne))
    if ne < n:
        bad = np.arange(nf)
    else:
        bad = np.flatnonzero(sv[:, -1] <= RANK_TOLERANCE * np.maximum(sv[:, 0], 1e-300))
    if bad.size:
        shown = ", ".join(f"{x:g}" for x in f[bad[:8]]) + (" ..." if bad.size > 8 else "")
        raise NotIdentifiableError(
            f"{src}: the plan does not make the {n}x{n} response identifiable: the excitation "
            f"C r2 + r1 of experiments {[e.name for e in group]} has rank < {n} at "
            f"{bad.size} of {nf} lines ({shown} Hz); excite every input direction at every line"
        )
    Rp = np.linalg.pinv(Rho)  # (nf, ne, n)
    T_r1 = Zbar @ Rp
    eye2n = np.eye(2 * n)
    K = np.einsum("kej,ab->kjaeb", Rp, eye2n).reshape(nf, 2 * n * n, 2 * n * ne)  # Rp^T kron I
    T_r1_cov = K @ covZ @ np.conj(np.swapaxes(K, 1, 2))
    CI = np.concatenate([Cf, np.broadcast_to(np.eye(n), (nf, n, n))], axis=2)  # [C I]
    T = T_r1 @ CI
    L = np.einsum("kjm,ab->kmajb", CI, eye2n).reshape(nf, 4 * n * n, 2 * n * n)  # CI^T kron I
    T_var = np.real(np.einsum("kij,kjl,kil->ki", L, T_r1_cov, L.conj()))
    T_var = T_var.reshape(nf, 2 * n, 2 * n, order="F")  # vec stacks columns
    return ClosedLoopFRF(
        f=f, lines=lines, period_samples=period, T=T, T_r1=T_r1, T_r1_cov=T_r1_cov,
        T_var=T_var, controller=Cf, dof=min(e.periods for e in group) - 1,
        experiments=tuple(e.name for e in group), condition=group[0].condition, source=src,
    )


def frf_from_bag(path: str | Path, **kwargs: Any) -> ClosedLoopFRF:
    """:func:`closed_loop_frf` of a recorded bag (``rcrid_nodes.bag.read_bag``).

    Parameters
    ----------
    path : str or pathlib.Path
        Bag directory or ``.mcap`` file.
    **kwargs
        Passed to :func:`closed_loop_frf`.

    Returns
    -------
    ClosedLoopFRF
        The estimate.

    Raises
    ------
    rcrid_nodes.errors.BagError
        Missing topics, NaN samples, index gaps (from the bag reader).
    FrfError
        As :func:`closed_loop_frf`.
    """
    from rcrid_nodes.bag import read_bag

    return closed_loop_frf(read_bag(path), **kwargs)


def coprime_factor_frf(frf: ClosedLoopFRF, lcf: CoinnerLCF, weights: Weights) -> CoprimeFactorFRF:
    """``[No; Do] = T(Po, C) V Ne~^*`` at the measured lines, with covariance (Theorem 3).

    Parameters
    ----------
    frf : ClosedLoopFRF
        Closed-loop estimate from :func:`closed_loop_frf`.
    lcf : CoinnerLCF
        ``{Ne~, De~}`` of ``[C V2, V1]`` for the controller of the experiments.
    weights : Weights
        ``V = diag(V2, V1)`` is used.

    Returns
    -------
    CoprimeFactorFRF
        The coprime-factor FRF of the true system (eq. (11)) and its covariance.

    Notes
    -----
    ``T V Ne~^* = T_r1 [C I] V Ne~^* = T_r1 B`` with ``B = [C V2, V1] Ne~^*`` (n x n per
    line), so ``vec([No; Do]) = (B^T kron I_2n) vec(T_r1)`` carries the covariance.
    """
    f = frf.f
    nf = f.size
    n = frf.controller.shape[1]
    Ne = freqresp(lcf.Ne, f)
    V = np.zeros((nf, 2 * n, 2 * n), dtype=complex)
    V[:, :n, :n] = freqresp(weights.V2, f)
    V[:, n:, n:] = freqresp(weights.V1, f)
    CI = np.concatenate([frf.controller, np.broadcast_to(np.eye(n), (nf, n, n))], axis=2)
    B = CI @ V @ np.conj(np.swapaxes(Ne, 1, 2))  # (nf, n, n)
    NoDo = frf.T_r1 @ B
    K = np.einsum("kjm,ab->kmajb", B, np.eye(2 * n)).reshape(nf, 2 * n * n, 2 * n * n)
    cov = K @ frf.T_r1_cov @ np.conj(np.swapaxes(K, 1, 2))
    var = np.real(np.diagonal(cov, axis1=1, axis2=2)).reshape(nf, 2 * n, n, order="F")
    return CoprimeFactorFRF(f=f, lines=frf.lines, NoDo=NoDo, cov=cov, var=var, dof=frf.dof,
                            T=frf.T)


def true_coprime_factors(P_frf: np.ndarray, f: np.ndarray, lcf: CoinnerLCF,
                         weights: Weights) -> np.ndarray:
    """``[P; I] (De~ + Ne~2 V2^-1 P)^-1`` of a given plant response, eqs. (11)/(12).

    Parameters
    ----------
    P_frf : numpy.ndarray
        ``(nf, n, n)`` plant response (a model, or the truth in tests).
    f : numpy.ndarray
        ``(nf,)`` frequencies [Hz].
    lcf : CoinnerLCF
        ``{Ne~, De~}`` of ``[C V2, V1]``.
    weights : Weights
        ``V2`` is used.

    Returns
    -------
    numpy.ndarray
        ``(nf, 2n, n)`` coprime factors ``[N; D]``.
    """
    Q = freqresp(lcf.De, f) + freqresp(lcf.Ne2, f) @ np.linalg.solve(freqresp(weights.V2, f), P_frf)
    D = np.linalg.inv(Q)
    return np.concatenate([P_frf @ D, D], axis=1)
