"""Model uncertainty quantification: the bound gamma of the dual-Youla set from validation data.

The model set (13) is ``P(Du) = (N^ + Dc Du)(D^ - Nc Du)^-1`` with ``||Du||_inf <= gamma``:
a bound over *all* frequencies (Theorem 6). Validation experiments ([16], paper
Section V-C: other lines, other operating conditions) give, for every validated condition
``c``, the perturbation ``Du_c`` that reproduces the true system at their lines, with a
confidence radius from the FRF noise. This module turns them into gamma:

1. per line: ``Du_est`` from the measured coprime factors ``[No; Do]`` (no plant
   inverted, :func:`rcrid_nodes.model_set.perturbation_from_factors`), its covariance by
   linearised propagation (:func:`du_covariance`) and a radius ``r`` with
   ``sigma_max(Du_est - Du) <= r`` at the confidence level (:func:`du_radius`);
2. between the lines: local rational models of ``Du_c`` on the ``2 R`` lines around
   every interval (:mod:`rcrid_nodes.interline`), evaluated inside the interval with
   their own noise radius, plus a bias allowance from leave-one-out cross-validation;
3. ``gamma = max over conditions, lines and inter-line points of the upper values``.

What gamma then means, and under which assumptions, is stated in :func:`estimate_gamma`
and in the README ("Decisions").
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import partial

import numpy as np
import scipy.stats

from rcrid_nodes.interline import (
    MODEL_DEGREES,
    cross_validate,
    interval_windows,
    select_local_models,
)
from rcrid_nodes.lti import DEFAULT_SAMPLE_TIME
from rcrid_nodes.model_set import (
    ControllerMismatchError,
    ModelSetError,
    ShapeMismatchError,
    _check_factor_shapes,
    _herm,
    _lambda,
    _stack,
    perturbation_from_factors,
)
from rcrid_nodes.side_by_side import side_by_side

__all__ = [
    "ConditionUncertainty",
    "GammaResult",
    "InterlineOptions",
    "ValidationData",
    "confidence_quantile",
    "du_covariance",
    "du_radius",
    "estimate_gamma",
]


@dataclass(frozen=True)
class ValidationData:
    """Closed-loop validation data: coprime factors of the true plant on some lines.

    Attributes
    ----------
    name : str
        Experiment / bag name (used in messages).
    f_hz : numpy.ndarray
        ``(nf,)`` measured lines.
    No, Do : numpy.ndarray
        ``(nf, ny, nu)``, ``(nf, nu, nu)``: ``[No; Do] = T(Po, C) V Ne~^*`` estimated from data.
    cov : numpy.ndarray or None
        ``(nf, k, k)`` covariance of ``vec([No; Do])`` (columns stacked; the covariance of
        the estimate, i.e. of the period mean), ``k = (ny + nu) nu``; ``None``: noise-free.
    dof : int or None
        Degrees of freedom of ``cov`` (number of periods - 1) when it is a sample
        covariance; ``None``: treated as known (chi-square quantile).
    controller_frf : numpy.ndarray or None
        ``(nf, nu, ny)`` response of the controller the data were taken with.
    condition : str
        Operating condition label.
    """

    name: str
    f_hz: np.ndarray
    No: np.ndarray
    Do: np.ndarray
    cov: np.ndarray | None = None
    dof: int | None = None
    controller_frf: np.ndarray | None = None
    condition: str = ""

    @classmethod
    def from_frf(cls, name: str, frf, factors) -> ValidationData:
        """Validation data from :mod:`rcrid_nodes.frf` estimates.

        Parameters
        ----------
        name : str
            Record name for messages.
        frf : rcrid_nodes.frf.ClosedLoopFRF
            Closed-loop estimate (gives the controller response and the condition).
        factors : rcrid_nodes.frf.CoprimeFactorFRF
            ``[No; Do]`` with covariance from ``frf``.
        """
        nu = factors.NoDo.shape[2]
        ny = factors.NoDo.shape[1] - nu
        return cls(
            name=name, f_hz=np.asarray(factors.f, float), No=factors.NoDo[:, :ny],
            Do=factors.NoDo[:, ny:], cov=factors.cov, dof=int(factors.dof),
            controller_frf=frf.controller, condition=str(frf.condition),
        )



def du_covariance(
    No: np.ndarray, Do: np.ndarray, cov: np.ndarray, N_hat: np.ndarray, D_hat: np.ndarray,
    Nc: np.ndarray, Dc: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Perturbation ``Du`` from factors and its covariance by linearised propagation.

    Parameters
    ----------
    No, Do : numpy.ndarray
        Estimated factors, shapes as in :func:`perturbation_from_factors`.
    cov : numpy.ndarray
        ``(nf, k, k)`` covariance ``E[e e^H]`` of the estimation error ``e`` of
        ``vec([No; Do])`` with columns stacked (the convention of
        :class:`rcrid_nodes.frf.CoprimeFactorFRF`), ``k = (ny + nu) nu``.
    N_hat, D_hat, Nc, Dc : numpy.ndarray
        Factor responses as in :func:`dual_youla_lft`.

    Returns
    -------
    Du : numpy.ndarray
        ``(nf, ny, nu)``.
    cov_du : numpy.ndarray
        ``(nf, ny nu, ny nu)`` covariance of ``vec(Du)`` (columns stacked).

    Notes
    -----
    ``dDu = (db - Du da) a^-1 = L dX R`` with ``L = [-Du, I] Lambda^-1`` and ``R = a^-1``;
    ``vec(L dX R) = (R^T kron L) vec(dX)``.
    """
    No, Do, N_hat, D_hat, Nc, Dc = (_stack(x, n) for x, n in
                                    ((No, "No"), (Do, "Do"), (N_hat, "N_hat"),
                                     (D_hat, "D_hat"), (Nc, "Nc"), (Dc, "Dc")))
    _check_factor_shapes(N_hat, D_hat, Nc, Dc)
    nf, ny, nu = N_hat.shape
    k = (ny + nu) * nu
    cov = np.asarray(cov, dtype=complex)
    if cov.shape != (nf, k, k):
        raise ShapeMismatchError(
            f"cov must have shape ({nf}, {k}, {k}) (vec of [No; Do]), got {cov.shape}"
        )
    inv_L = np.linalg.inv(_lambda(N_hat, D_hat, Nc, Dc))
    ab = inv_L @ np.concatenate([No, Do], 1)
    a, b = ab[:, :nu], ab[:, nu:]
    R = np.linalg.inv(a)
    Du = b @ R
    L = np.concatenate([-Du, np.broadcast_to(np.eye(ny), (nf, ny, ny))], 2) @ inv_L
    J = np.einsum("nij,nkl->nikjl", np.swapaxes(R, 1, 2), L).reshape(nf, nu * ny, k)
    return Du, J @ cov @ _herm(J)


def confidence_quantile(k: int, confidence: float, dof: int | None) -> float:
    """Quantile ``q`` with ``P(e^H Sigma^-1 e <= q) = confidence`` for ``k`` complex dims.

    For a circular complex Gaussian error with known covariance, ``2 e^H Sigma^-1 e`` is
    chi-square with ``2k`` degrees of freedom; with a sample covariance of ``dof`` degrees of
    freedom, ``e^H S^-1 e`` is ``dof k / (dof - k + 1) F(2k, 2(dof - k + 1))`` (complex
    Hotelling T^2).
    """
    if not 0.0 < confidence < 1.0:
        raise ModelSetError(f"confidence must be in (0, 1), got {confidence!r}")
    if dof is None:
        return float(scipy.stats.chi2.ppf(confidence, 2 * k) / 2.0)
    if dof - k + 1 <= 0:
        raise ModelSetError(
            f"a sample covariance with {dof} degrees of freedom cannot bound {k} complex "
            f"parameters (need at least {k} + 1 periods... dof >= {k})"
        )
    return float(dof * k / (dof - k + 1) * scipy.stats.f.ppf(confidence, 2 * k,
                                                              2 * (dof - k + 1)))


def du_radius(cov_du: np.ndarray, confidence: float, dof: int | None) -> np.ndarray:
    """Radius ``r`` with ``sigma_max(Du_est - Du) <= r`` at the confidence level, per line.

    Parameters
    ----------
    cov_du : numpy.ndarray
        ``(nf, k, k)`` covariance of ``vec(Du_est)`` (:func:`du_covariance`).
    confidence : float
        Level in (0, 1).
    dof : int or None
        Degrees of freedom of the covariance estimate (``None``: known covariance).

    Returns
    -------
    numpy.ndarray
        ``(nf,)`` radii.

    Notes
    -----
    ``sigma_max(E) <= ||E||_F``. With a known covariance, or a sample covariance with
    ``dof >= k``, the joint ellipsoid ``e^H Sigma^-1 e <= q`` (:func:`confidence_quantile`)
    gives ``||E||_F <= sqrt(q lambda_max(Sigma))``. With fewer degrees of freedom (e.g. 4
    periods for a 2 x 2 ``Du``) the joint T^2 does not exist, and each element is bounded
    instead at the Bonferroni level ``1 - (1 - confidence) / k`` with the per-element
    ``F(2, 2 dof)`` quantile (as :func:`rcrid_nodes.frf.band_radius`):
    ``||E||_F <= sqrt(sum_i F var_i)``.
    """
    cov_du = np.asarray(cov_du, dtype=complex)
    k = cov_du.shape[-1]
    if dof is None or dof >= k:
        q = confidence_quantile(k, confidence, dof)
        return np.sqrt(q * np.maximum(np.linalg.eigvalsh(cov_du)[:, -1], 0.0))
    if dof < 1:
        raise ModelSetError(f"a covariance estimate needs dof >= 1, got {dof}")
    level = 1.0 - (1.0 - confidence) / k
    fq = scipy.stats.f.ppf(level, 2, 2 * dof)
    var = np.maximum(np.real(np.diagonal(cov_du, axis1=1, axis2=2)), 0.0)
    return np.sqrt(fq * var.sum(axis=1))


def _evaluate(src, f: np.ndarray, name: str) -> np.ndarray:
    """Response at ``f``: python-control systems through :func:`freqresp`, else a callable."""
    import control

    from rcrid_nodes.lti import freqresp

    if isinstance(src, control.LTI):
        return _stack(freqresp(src, f), name)
    if callable(src):
        return _stack(src(f), name)
    raise ModelSetError(f"{name} must be a python-control system or a callable f_hz -> FRF")



@dataclass(frozen=True)
class InterlineOptions:
    """How ``Du`` is estimated between the validation lines (:mod:`rcrid_nodes.interline`).

    Attributes
    ----------
    half_window : int
        ``R``: each interval's local model is fitted on its ``2 R`` nearest lines.
    degrees : tuple of (int, int)
        Candidate local models ``(deg_num, deg_den)`` (matrix numerator, scalar
        denominator), simplest first; per window the simplest one the data need is used
        (:func:`rcrid_nodes.interline.select_local_models`). Two local poles hold the
        shifted true resonance and the model's one.
    points_per_interval : int
        Evaluation points strictly inside every interval (``K``).
    zoom_rounds : int
        Rounds of ``K`` points around each interval's largest value so far (each round
        narrows the step by ``(K - 1) / 2``): a sharp peak of the local model is found to
        a fraction ``((K - 1) / 2)^-rounds / K`` of the line spacing.
    cv_level : float
        Level of the leave-one-out test: a line whose prediction error exceeds the radius
        at this level marks its neighbourhood as not resolved by the validation lines.
    min_lines_per_bandwidth : float
        Resolution required around every known resonance (``resonances`` of
        :func:`estimate_gamma`): the largest line spacing within the band the resonance may
        move to must be at most its half-power bandwidth over this number.
    shift : float
        Relative frequency range a resonance may move between operating conditions
        (assumption A1 of :func:`estimate_gamma`); the band checked is
        ``f (1 -+ shift) -+ bandwidth``.
    max_end_gap : float
        The validated range is extended to 0 Hz and to Nyquist by the end windows' models
        when the gap is at most this many local line spacings; otherwise that part of the
        frequency axis is reported as not validated.
    """

    half_window: int = 4
    degrees: tuple[tuple[int, int], ...] = MODEL_DEGREES
    points_per_interval: int = 8
    zoom_rounds: int = 6
    cv_level: float = 0.999
    min_lines_per_bandwidth: float = 2.0
    shift: float = 0.03
    max_end_gap: float = 3.0

    def __post_init__(self) -> None:
        if not 2 <= int(self.half_window) <= 50:
            raise ModelSetError(f"InterlineOptions.half_window must be in [2, 50], got "
                                f"{self.half_window}")
        for dn, dd in self.degrees:
            if dn < 0 or dd < 0 or (dn + 1) + dd > 2 * self.half_window:
                raise ModelSetError(
                    f"InterlineOptions: degrees ({dn}, {dd}) need more than "
                    f"2 R = {2 * self.half_window} lines per window")
        if not 1 <= int(self.points_per_interval) <= 1000:
            raise ModelSetError("InterlineOptions.points_per_interval must be in [1, 1000]")
        if not 0.0 < self.cv_level < 1.0:
            raise ModelSetError(f"InterlineOptions.cv_level must be in (0, 1), got {self.cv_level}")
        if not self.max_end_gap >= 0.0:
            raise ModelSetError("InterlineOptions.max_end_gap must be >= 0")


@dataclass(frozen=True)
class ConditionUncertainty:
    """What the validation data of one operating condition say about ``Du_c``.

    Attributes
    ----------
    condition : str
        Operating condition (validation data with the same name are pooled).
    sources : tuple of str
        Records the data came from.
    n_lines : int
        Validation lines.
    f_first_hz, f_last_hz : float
        Lowest and highest validation line.
    validated_range_hz : tuple of float
        Part of the frequency axis the bound covers (the lines, extended to 0 and to
        Nyquist where the end gaps are small, see :class:`InterlineOptions`).
    gamma_lines : float
        ``max over lines of sigma_max(Du_est) + r`` (the per-line bound).
    gamma_continuum : float
        The bound on the whole validated range: lines and local-model upper values between
        them (with the bias allowance).
    gamma_unfalsified : float
        ``max over lines of max(0, sigma_max(Du_est) - r)``.
    f_peak_hz : float
        Where ``gamma_continuum`` is attained.
    line_spacing_at_peak_hz : float
        Spacing of the validation lines around the peak.
    bandwidth_at_peak_hz : float
        Half-power bandwidth of the local pole nearest the peak (``nan`` if none): the
        resolution of the lines there is ``bandwidth / spacing`` lines per bandwidth.
    cv_failures : int
        Lines whose leave-one-out prediction missed at ``cv_level``.
    unresolved_bands_hz : tuple of (float, float)
        Frequency bands around those lines.
    max_bias_allowance : float
        Largest bias allowance added between lines.
    interline : bool
        Whether the local models were used (enough lines).
    min_lines_per_bandwidth : float
        Smallest resolution (half-power bandwidth over the largest local line spacing)
        around the known resonances (``inf`` if none given).
    coarse_resonances_hz : tuple of float
        Known resonances resolved by fewer lines than required.
    nyquist_hz : float
        Nyquist frequency of the data.
    """

    condition: str
    sources: tuple[str, ...]
    n_lines: int
    f_first_hz: float
    f_last_hz: float
    validated_range_hz: tuple[float, float]
    gamma_lines: float
    gamma_continuum: float
    gamma_unfalsified: float
    f_peak_hz: float
    line_spacing_at_peak_hz: float
    bandwidth_at_peak_hz: float
    cv_failures: int
    unresolved_bands_hz: tuple[tuple[float, float], ...]
    max_bias_allowance: float
    interline: bool
    min_lines_per_bandwidth: float
    coarse_resonances_hz: tuple[float, ...]
    nyquist_hz: float

    @property
    def resolved(self) -> bool:
        """The lines resolve ``Du_c`` on the whole frequency axis (no CV miss, full range)."""
        return (self.interline and self.cv_failures == 0 and self.covers_axis
                and not self.coarse_resonances_hz)

    @property
    def covers_axis(self) -> bool:
        """The validated range is the whole axis from 0 Hz to Nyquist."""
        return self.validated_range_hz[0] == 0.0 and self.validated_range_hz[1] >= self.nyquist_hz

    def to_dict(self) -> dict:
        """JSON-safe form (results.json ``gamma_per_condition``)."""
        return {
            "condition": self.condition, "sources": list(self.sources), "lines": self.n_lines,
            "f_first_hz": self.f_first_hz, "f_last_hz": self.f_last_hz,
            "validated_range_hz": list(self.validated_range_hz),
            "gamma_lines": self.gamma_lines, "gamma_continuum": self.gamma_continuum,
            "gamma_unfalsified": self.gamma_unfalsified, "f_peak_hz": self.f_peak_hz,
            "line_spacing_at_peak_hz": self.line_spacing_at_peak_hz,
            "bandwidth_at_peak_hz": self.bandwidth_at_peak_hz,
            "lines_per_bandwidth_at_peak": (self.bandwidth_at_peak_hz
                                            / self.line_spacing_at_peak_hz),
            "cv_failures": self.cv_failures,
            "unresolved_bands_hz": [list(b) for b in self.unresolved_bands_hz],
            "max_bias_allowance": self.max_bias_allowance, "interline": self.interline,
            "min_lines_per_bandwidth": self.min_lines_per_bandwidth,
            "coarse_resonances_hz": list(self.coarse_resonances_hz),
            "resolved": self.resolved,
        }


@dataclass(frozen=True)
class GammaResult:
    """Uncertainty bound from validation data.

    Attributes
    ----------
    gamma : float
        Bound used for the model set: the largest ``gamma_continuum`` over the conditions.
    gamma_lines : float
        The per-line bound ``max over lines of sigma_max(Du_est) + r`` (what the lines
        alone give; below ``gamma`` when ``sigma(Du)`` peaks between lines).
    gamma_unfalsified : float
        Smallest bound not invalidated by the lines:
        ``max over lines of max(0, sigma_max(Du_est) - r)``.
    confidence : float
        Confidence level of each radius.
    guaranteed : bool
        Every condition's lines resolve ``Du_c`` on the whole frequency axis
        (:attr:`ConditionUncertainty.resolved`): gamma then bounds ``||Du_c||_inf`` under
        the assumptions of :func:`estimate_gamma`; otherwise it is the best estimate and
        the diagnostics say where the validation is too coarse or too short.
    per_condition : tuple of ConditionUncertainty
        One entry per validated condition.
    f_hz, sigma, radius, record : numpy.ndarray
        Lines of all conditions: frequency, ``sigma_max(Du_est)``, ``r``, condition index.
    cv_ratio : numpy.ndarray
        Per line: leave-one-out prediction error over its radius at ``cv_level`` (``nan``
        where not computed); above 1 marks an unresolved neighbourhood.
    f_fine, upper_fine, record_fine : numpy.ndarray
        Inter-line evaluation points, their upper values (``sigma_max`` of the local model
        + radius + bias allowance) and condition index.
    """

    gamma: float
    gamma_lines: float
    gamma_unfalsified: float
    confidence: float
    guaranteed: bool
    per_condition: tuple[ConditionUncertainty, ...]
    f_hz: np.ndarray
    sigma: np.ndarray
    radius: np.ndarray
    record: np.ndarray
    cv_ratio: np.ndarray
    f_fine: np.ndarray
    upper_fine: np.ndarray
    record_fine: np.ndarray


def _check_controller(v: ValidationData, f: np.ndarray, nc: np.ndarray, dc: np.ndarray,
                      controller, controller_rtol: float) -> None:
    """Refuse validation data taken with another controller than the set's (Theorem 4)."""
    if v.controller_frf is None:
        return
    Cv = _stack(v.controller_frf, f"{v.name}: controller_frf")
    refs = [("Nc Dc^-1 of the model set",
             np.swapaxes(np.linalg.solve(np.swapaxes(dc, 1, 2), np.swapaxes(nc, 1, 2)), 1, 2))]
    if controller is not None:
        refs.insert(0, ("Cexp", _evaluate(controller, f, "controller")))
    for what, Cref in refs:
        if Cv.shape != Cref.shape:
            raise ControllerMismatchError(
                f"validation record {v.name!r}: controller is {Cv.shape[1:]}, "
                f"{what} is {Cref.shape[1:]}"
            )
        err = np.linalg.norm(Cv - Cref, axis=(1, 2)) / np.maximum(
            np.linalg.norm(Cref, axis=(1, 2)), 1e-300)
        if np.max(err) > controller_rtol:
            i = int(np.argmax(err))
            raise ControllerMismatchError(
                f"validation record {v.name!r} was taken with a different controller "
                f"than {what}: relative difference {err[i]:.3g} at {f[i]:.6g} Hz "
                f"(tolerance {controller_rtol:g}); gamma is only defined for the "
                f"controller whose factors span the set"
            )


def _vec(Du: np.ndarray) -> np.ndarray:
    """``vec(Du)`` with columns stacked (the covariance convention), ``(nf, ny nu)``."""
    return np.swapaxes(Du, 1, 2).reshape(Du.shape[0], -1)


def _unvec(x: np.ndarray, ny: int, nu: int) -> np.ndarray:
    return np.swapaxes(x.reshape(x.shape[:-1] + (nu, ny)), -1, -2)


def _sigma_max(X: np.ndarray) -> np.ndarray:
    """``sigma_max`` of every matrix of a stack ``(..., p, m)`` (an estimate, not a bound).

    With one row or column it is the vector norm, with two the largest eigenvalue of the
    2 x 2 Gram matrix in closed form (a few roundings from the SVD's value, every term
    non-negative); larger blocks go to the batched SVD.
    """
    X = np.asarray(X)
    p, m = X.shape[-2:]
    if min(p, m) == 0:
        return np.zeros(X.shape[:-2])
    if min(p, m) > 2:
        return np.linalg.svd(X, compute_uv=False)[..., 0]
    cols = X if p >= m else np.swapaxes(X, -1, -2)  # (..., long, short)
    sq = cols.real**2 + cols.imag**2
    if cols.shape[-1] == 1:
        return np.sqrt(np.sum(sq[..., 0], axis=-1))
    a, d = np.sum(sq[..., 0], axis=-1), np.sum(sq[..., 1], axis=-1)
    b = np.sum(np.conj(cols[..., 0]) * cols[..., 1], axis=-1)
    half = 0.5 * (a - d)
    return np.sqrt(0.5 * (a + d) + np.sqrt(half * half + (b.real**2 + b.imag**2)))


def _sigma_vec(x: np.ndarray, ny: int, nu: int) -> np.ndarray:
    """``sigma_max`` of every ``vec(Du)`` in ``x`` (``(..., ny nu)`` -> ``(...)``)."""
    return _sigma_max(_unvec(x, ny, nu))


def _combine_cov(c2: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """``sum_w c2[m, k, w] cov[m, w]``: covariances ``(m, k, q, q)`` of linear combinations.

    ``c2`` ``(m, k, W)`` are the squared magnitudes of the combination weights (real),
    ``cov`` ``(m, W, q, q)`` the lines' covariances; one real batched matrix product on
    the real and imaginary parts side by side.
    """
    m, W, q = cov.shape[0], cov.shape[1], cov.shape[2]
    parts = np.ascontiguousarray(cov, complex).reshape(m, W, q * q).view(float)
    out = np.ascontiguousarray(c2, float) @ parts  # (m, k, 2 q q)
    return out.view(complex).reshape(m, c2.shape[1], q, q)


def _bands(f: np.ndarray, flagged: np.ndarray, R: int) -> tuple[tuple[float, float], ...]:
    """Frequency bands covering the flagged lines and their ``R`` neighbours, merged."""
    idx = np.flatnonzero(flagged)
    if idx.size == 0:
        return ()
    out: list[list[int]] = []
    for i in idx:
        lo, hi = max(i - R, 0), min(i + R, f.size - 1)
        if out and lo <= out[-1][1] + 1:
            out[-1][1] = max(out[-1][1], hi)
        else:
            out.append([lo, hi])
    return tuple((float(f[a]), float(f[b])) for a, b in out)


@dataclass
class _Lines:
    """Pooled line data of one condition (sorted by frequency)."""

    f: np.ndarray
    Du: np.ndarray
    cov: np.ndarray | None
    dof: int | None
    sigma: np.ndarray
    radius: np.ndarray
    sources: tuple[str, ...]


def _resolution(f: np.ndarray, resonances: Sequence[tuple[float, float]], opt: InterlineOptions,
                nyq: float) -> tuple[float, tuple[float, ...]]:
    """Lines per half-power bandwidth around each known resonance (its shifted band)."""
    edges = np.concatenate([[-f[0]], f, [2.0 * nyq - f[-1]]])  # mirrored end lines
    worst, coarse = np.inf, []
    for f_r, bw in resonances:
        if not (bw > 0 and np.isfinite(bw)):
            continue
        lo, hi = f_r * (1.0 - opt.shift) - bw, f_r * (1.0 + opt.shift) + bw
        i0 = max(int(np.searchsorted(edges, lo)) - 1, 0)
        i1 = min(int(np.searchsorted(edges, hi)) + 1, edges.size)
        spacing = float(np.max(np.diff(edges[i0:i1]))) if i1 - i0 >= 2 else np.inf
        lpb = bw / spacing
        worst = min(worst, lpb)
        if lpb < opt.min_lines_per_bandwidth:
            coarse.append(float(f_r))
    return float(worst), tuple(coarse)


def _condition_bound(
    cond: str, lines: _Lines, opt: InterlineOptions | None, level: float, sample_time: float,
    resonances: Sequence[tuple[float, float]] = (),
) -> tuple[ConditionUncertainty, np.ndarray, np.ndarray, np.ndarray]:
    """Bound of one condition; also returns per-line CV ratios and the fine-grid values."""
    f, Du, cov, dof = lines.f, lines.Du, lines.cov, lines.dof
    nf, ny, nu = Du.shape
    nyq = 0.5 / sample_time
    upper_lines = lines.sigma + lines.radius
    gl = float(np.max(upper_lines))
    i_line = int(np.argmax(upper_lines))
    unfals = float(np.max(np.maximum(lines.sigma - lines.radius, 0.0)))
    cv_ratio = np.full(nf, np.nan)

    def spacing_at(i: int) -> float:
        nb = [abs(f[j] - f[i]) for j in (i - 1, i + 1) if 0 <= j < nf and f[j] != f[i]]
        return float(min(nb)) if nb else float("nan")

    R = opt.half_window if opt is not None else 0
    if opt is None or nf < 2 * R + 1:
        return (ConditionUncertainty(
            condition=cond, sources=lines.sources, n_lines=nf, f_first_hz=float(f[0]),
            f_last_hz=float(f[-1]), validated_range_hz=(float(f[0]), float(f[-1])),
            gamma_lines=gl, gamma_continuum=gl, gamma_unfalsified=unfals,
            f_peak_hz=float(f[i_line]), line_spacing_at_peak_hz=spacing_at(i_line),
            bandwidth_at_peak_hz=float("nan"), cv_failures=0, unresolved_bands_hz=(),
            max_bias_allowance=0.0, interline=False, min_lines_per_bandwidth=float("nan"),
            coarse_resonances_hz=(), nyquist_hz=nyq),
            cv_ratio, np.zeros(0), np.zeros(0))

    theta = 2.0 * np.pi * f * sample_time
    th_nyq = 2.0 * np.pi * nyq * sample_time
    X = _vec(Du)
    if cov is None:
        weight = np.ones(nf)
        covs = np.zeros((nf, ny * nu, ny * nu), complex)
    else:
        covs = cov
        weight = 1.0 / np.sqrt(np.maximum(np.real(np.trace(cov, axis1=1, axis2=2)), 1e-300)
                               / (ny * nu))
    # Du of a real system has Du(e^-jw) = conj(Du(e^jw)): mirrored lines about 0 Hz and
    # about Nyquist make the end gaps interior intervals when they are short. For circular
    # noise a conjugated copy adds to a linear combination's covariance like an
    # independent line with the conjugate covariance.
    lo_ok = f[0] <= opt.max_end_gap * max(f[1] - f[0], 1e-300)
    hi_ok = nyq - f[-1] <= opt.max_end_gap * max(f[-1] - f[-2], 1e-300)
    lo_idx = np.arange(R)[::-1] if lo_ok else np.zeros(0, int)
    hi_idx = np.arange(nf - 1, nf - 1 - R, -1) if hi_ok else np.zeros(0, int)
    th_a = np.concatenate([-theta[lo_idx], theta, 2.0 * th_nyq - theta[hi_idx]])
    X_a = np.concatenate([X[lo_idx].conj(), X, X[hi_idx].conj()])
    w_a = np.concatenate([weight[lo_idx], weight, weight[hi_idx]])
    cov_a = np.concatenate([covs[lo_idx].conj(), covs, covs[hi_idx].conj()])
    off = lo_idx.size  # index of the first real line in the augmented arrays
    fit_opts = {"degrees": opt.degrees, "noise_rms": None if cov is None else 2.0}

    floor = 1e-9 * float(np.max(lines.sigma))  # noise-free data: rounding only

    def radius_of(c: np.ndarray, lev: float) -> np.ndarray:
        if cov is None:
            return np.full(c.shape[0], floor)
        return du_radius(c, lev, dof)

    # leave-one-out cross-validation: resolution test and bias allowance
    cv = cross_validate(th_a, X_a, w_a, R, **fit_opts)
    real = slice(off, off + nf)
    pred = _unvec(cv.values[real, 0], ny, nu)
    err = _sigma_max(Du - pred)
    cov_err = covs + _combine_cov(np.abs(cv.weights[real, 0][:, None, :]) ** 2,
                                  cov_a[cv.windows[real]])[:, 0]
    r_test = radius_of(cov_err, opt.cv_level)
    r_allow = radius_of(cov_err, level)
    with np.errstate(divide="ignore", invalid="ignore"):
        cv_ratio = np.where(r_test > 0, err / r_test, np.where(err > 0, np.inf, 0.0))
    failed = err > r_test
    bias = np.maximum(err - r_allow, 0.0)
    bias_a = np.concatenate([bias[lo_idx], bias, bias[hi_idx]])

    # local models of every interval, evaluated inside it (on [0, Nyquist] only)
    K = opt.points_per_interval
    windows = interval_windows(th_a.size, R)
    frac = np.arange(1, K + 1) / (K + 1)
    targets = th_a[:-1, None] + frac[None, :] * np.diff(th_a)[:, None]
    keep = (th_a[1:] > 0.0) & (th_a[:-1] < th_nyq)
    if lo_ok:  # the interval around 0 Hz: its right half, and 0 Hz itself
        targets[off - 1] = theta[0] * np.arange(0, K) / K
    if hi_ok:  # the interval around Nyquist: its left half, and Nyquist itself
        targets[off + nf - 1] = theta[-1] + (th_nyq - theta[-1]) * np.arange(1, K + 1) / K
    windows, targets = windows[keep], targets[keep]
    lo_t, hi_t = targets.min(axis=1), targets.max(axis=1)
    allow = bias_a[windows].max(axis=1)
    fit, _ = select_local_models(th_a, X_a, w_a, windows, targets, **fit_opts)
    # zoom in on the largest value of every interval's model (a sharp local peak lies
    # between the evaluation points): rounds of K points around the best one so far
    all_t, best_t = [targets], targets[np.arange(targets.shape[0]),
                                       np.argmax(_sigma_vec(fit.values, ny, nu), axis=1)]
    step = (hi_t - lo_t) / (K - 1 if K > 1 else 1)
    for _ in range(opt.zoom_rounds):
        t_new = np.clip(best_t[:, None] + step[:, None] * np.linspace(-1.0, 1.0, K)[None, :],
                        lo_t[:, None], hi_t[:, None])
        v_new, _ = fit.models.evaluate(t_new)
        best_t = t_new[np.arange(t_new.shape[0]), np.argmax(_sigma_vec(v_new, ny, nu), axis=1)]
        all_t.append(t_new)
        step = 2.0 * step / (K - 1 if K > 1 else 1)
    targets = np.concatenate(all_t, axis=1)
    values, weights_f = fit.models.evaluate(targets)
    vals = _unvec(values, ny, nu).reshape(-1, ny, nu)
    cov_f = _combine_cov(np.abs(weights_f) ** 2, cov_a[windows]).reshape(-1, ny * nu, ny * nu)
    r_f = radius_of(cov_f, level)
    s_f = _sigma_max(vals)
    upper_f = s_f + r_f + np.repeat(allow, targets.shape[1])
    f_f = targets.ravel() / (2.0 * np.pi * sample_time)
    gc = max(gl, float(np.max(upper_f)))
    j = int(np.argmax(upper_f)) if gc > gl else None
    f_peak = float(f_f[j]) if j is not None else float(f[i_line])
    # the window whose interval holds the peak
    mids = 0.5 * (targets[:, 0] + targets[:, -1]) / (2.0 * np.pi * sample_time)
    win = j // targets.shape[1] if j is not None else int(np.argmin(np.abs(mids - f_peak)))
    poles = fit.poles[win]
    i_near = int(np.argmin(np.abs(f - f_peak)))
    # half-power bandwidth of the local pole nearest the peak: pole at theta_p with
    # Im(theta_p) = 1 - |z_p| (to first order), bandwidth 2 Im / (2 pi Ts) Hz
    ok = np.isfinite(poles) & (poles.imag > 0)
    if np.any(ok):
        th_peak = 2.0 * np.pi * f_peak * sample_time
        p = poles[ok][int(np.argmin(np.abs(poles[ok].real - th_peak)))]
        bw = float(2.0 * p.imag / (2.0 * np.pi * sample_time))
    else:
        bw = float("nan")
    rng = (0.0 if lo_ok else float(f[0]), nyq if hi_ok else float(f[-1]))
    lpb_min, coarse = _resolution(f, resonances, opt, nyq)
    cu = ConditionUncertainty(
        condition=cond, sources=lines.sources, n_lines=nf, f_first_hz=float(f[0]),
        f_last_hz=float(f[-1]), validated_range_hz=rng, gamma_lines=gl, gamma_continuum=gc,
        gamma_unfalsified=unfals, f_peak_hz=f_peak, line_spacing_at_peak_hz=spacing_at(i_near),
        bandwidth_at_peak_hz=bw, cv_failures=int(np.sum(failed)),
        unresolved_bands_hz=_bands(f, failed, R), max_bias_allowance=float(np.max(bias)),
        interline=True, min_lines_per_bandwidth=lpb_min, coarse_resonances_hz=coarse,
        nyquist_hz=nyq,
    )
    return cu, cv_ratio, f_f, upper_f


def estimate_gamma(
    validation: Sequence[ValidationData],
    N_hat, D_hat, Nc, Dc,
    controller=None,
    confidence: float = 0.95,
    simultaneous: bool = False,
    controller_rtol: float = 1e-6,
    interline: InterlineOptions | None = InterlineOptions(),
    sample_time: float | None = None,
    resonances: Sequence[tuple[float, float]] = (),
    parallel: str = "threads",
) -> GammaResult:
    """Uncertainty bound gamma of the model set (13) from validation experiments ([16]).

    Parameters
    ----------
    validation : sequence of ValidationData
        Closed-loop experiments on other lines and other operating conditions than the
        identification experiment. Records with the same ``condition`` are pooled.
    N_hat, D_hat, Nc, Dc : StateSpace or callable
        Nominal and controller factors: python-control systems or callables
        ``f_hz -> (nf, p, m)`` response.
    controller : StateSpace or callable, optional
        Cexp; when given, every record's ``controller_frf`` is compared with it (and with
        ``Nc Dc^-1``).
    confidence : float
        Confidence level of every radius.
    simultaneous : bool
        Bonferroni-correct the level over all lines (a simultaneous statement about every
        line) instead of per line.
    controller_rtol : float
        Relative tolerance of the controller comparison.
    interline : InterlineOptions or None
        Local rational models between the lines (default); ``None``: lines only (the
        per-line bound, which says nothing between the lines).
    sample_time : float, optional
        ``Ts`` of the data [s] (the angle of a line is ``2 pi f Ts``); ``None``: the ``dt``
        of the first of ``controller, N_hat, D_hat, Nc, Dc`` that is a system, else
        :data:`rcrid_nodes.lti.DEFAULT_SAMPLE_TIME`.
    resonances : sequence of (float, float)
        Known lightly damped poles ``(f_hz, half-power bandwidth_hz)`` of the closed loop
        (e.g. :func:`rcrid_nodes.validation_design.find_resonances` of the nominal model):
        the lines must resolve each within the band it may move to (A1).
    parallel : {"threads", "processes"}
        How the conditions, which are independent, are bounded side by side
        (:func:`rcrid_nodes.side_by_side.side_by_side`; the same numbers).

    Returns
    -------
    GammaResult
        ``gamma`` (used for the set) with the per-line and unfalsified values beside it,
        per-condition diagnostics and the arrays behind them.

    Raises
    ------
    ControllerMismatchError
        A record was taken with a different controller.
    ShapeMismatchError
        Sizes of a record do not match the factors.

    Notes
    -----
    Decision (issue 9; README "Decisions"). For every line ``Du_est = b a^-1`` from the
    measured ``[No; Do]`` (:func:`rcrid_nodes.model_set.perturbation_from_factors`), its
    covariance by linearised propagation (:func:`du_covariance`) and the radius ``r`` of
    :func:`du_radius` (``sigma_max(Du_est - Du) <= r`` with probability ``confidence``).
    Between the lines, local rational models (:mod:`rcrid_nodes.interline`) predict
    ``Du`` with their own radius; a leave-one-out test of every line measures how well
    the lines resolve ``Du`` and what the noise does not explain is added as a bias
    allowance. ``gamma`` is the largest upper value over all conditions, lines and
    inter-line points.

    Meaning: with probability at least ``confidence``, ``gamma >= sup over all
    frequencies of sigma_max(Du_c)`` for every validated condition ``c`` (the argument
    needs the radius only at the frequency where the true ``sigma_max(Du)`` peaks), under
    the assumptions

    - A1 (resolution): between neighbouring lines ``Du_c`` is the local rational model of
      the surrounding ``2 R`` lines up to the bias allowance. This holds when the lines are
      dense compared with the features of ``Du_c``; it is checked twice: the
      leave-one-out test of every line, and the line spacing around every known
      lightly damped closed-loop pole (``resonances``), which must be at most its
      half-power bandwidth over ``min_lines_per_bandwidth`` within the band
      ``f (1 -+ shift) -+ bandwidth`` the operating conditions may move it to
      (``guaranteed`` is false where either fails);
    - A2 (noise): the FRF errors are circular complex Gaussian, independent between lines
      and periods, and the steady state was reached (transient periods long enough);
    - A3 (conditions): the validated conditions are the operating conditions the set is
      for; the set says nothing about conditions that were not validated;
    - A4 (range): the lines cover the frequency axis up to small end gaps
      (:class:`InterlineOptions`), otherwise ``guaranteed`` is false.

    ``gamma_lines`` (the bound of the lines alone) and ``gamma_unfalsified`` (the
    smallest bound the lines do not invalidate) are reported beside it.
    Theorem 6 then gives ``J_WC <= J(P^, Cexp) + gamma``.
    """
    if not validation:
        raise ModelSetError("estimate_gamma: no validation records given")
    if sample_time is None:
        dts = [float(s.dt) for s in (controller, N_hat, D_hat, Nc, Dc)
               if getattr(s, "dt", None) not in (None, True, False, 0)]
        sample_time = dts[0] if dts else DEFAULT_SAMPLE_TIME
    total_lines = sum(np.size(v.f_hz) for v in validation)
    level = 1.0 - (1.0 - confidence) / total_lines if simultaneous else confidence
    pooled: dict[str, list] = {}
    for v in validation:
        f = np.atleast_1d(np.asarray(v.f_hz, dtype=float))
        Nh, Dh, nc, dc = (_evaluate(s, f, n) for s, n in
                          ((N_hat, "N_hat"), (D_hat, "D_hat"), (Nc, "Nc"), (Dc, "Dc")))
        No = _stack(v.No, f"{v.name}: No")
        Do = _stack(v.Do, f"{v.name}: Do")
        if No.shape != Nh.shape or Do.shape != Dh.shape:
            raise ShapeMismatchError(
                f"validation record {v.name!r}: No {No.shape}, Do {Do.shape} do not match "
                f"{f.size} lines of a {Nh.shape[1]} x {Nh.shape[2]} model"
            )
        _check_controller(v, f, nc, dc, controller, controller_rtol)
        if v.cov is None:
            Du, cdu, r = perturbation_from_factors(No, Do, Nh, Dh, nc, dc), None, np.zeros(f.size)
        else:
            Du, cdu = du_covariance(No, Do, v.cov, Nh, Dh, nc, dc)
            r = du_radius(cdu, level, v.dof)
        pooled.setdefault(v.condition or v.name, []).append((v, f, Du, cdu, r))

    per, f_all, s_all, r_all, rec_all, cv_all, ff_all, uf_all, rf_all = ([] for _ in range(9))
    all_lines = []
    for cond, items in pooled.items():
        f = np.concatenate([it[1] for it in items])
        order = np.argsort(f, kind="stable")
        Du = np.concatenate([it[2] for it in items])[order]
        has_cov = all(it[3] is not None for it in items)
        dofs = [it[0].dof for it in items]
        all_lines.append((cond, _Lines(
            f=f[order], Du=Du,
            cov=np.concatenate([it[3] for it in items])[order] if has_cov else None,
            dof=(None if any(d is None for d in dofs) else min(dofs)) if has_cov else None,
            sigma=np.linalg.svd(Du, compute_uv=False)[:, 0],
            radius=np.concatenate([it[4] for it in items])[order],
            sources=tuple(dict.fromkeys(it[0].name for it in items)),
        )))

    def bound(cond_lines):
        return _condition_bound(cond_lines[0], cond_lines[1], interline, level, sample_time,
                                resonances)

    # the conditions are independent: side by side (forked workers or threads), results
    # in the order of the conditions, the same numbers
    bounds = side_by_side([partial(bound, cl) for cl in all_lines], parallel)
    for idx, ((_, lines), (cu, cvr, ff, uf)) in enumerate(zip(all_lines, bounds, strict=True)):
        per.append(cu)
        f_all.append(lines.f)
        s_all.append(lines.sigma)
        r_all.append(lines.radius)
        rec_all.append(np.full(lines.f.size, idx))
        cv_all.append(cvr)
        ff_all.append(ff)
        uf_all.append(uf)
        rf_all.append(np.full(ff.size, idx))
    s = np.concatenate(s_all)
    r = np.concatenate(r_all)
    return GammaResult(
        gamma=max(c.gamma_continuum for c in per),
        gamma_lines=max(c.gamma_lines for c in per),
        gamma_unfalsified=max(c.gamma_unfalsified for c in per),
        confidence=float(level),
        guaranteed=interline is not None and all(c.resolved for c in per),
        per_condition=tuple(per),
        f_hz=np.concatenate(f_all), sigma=s, radius=r, record=np.concatenate(rec_all),
        cv_ratio=np.concatenate(cv_all),
        f_fine=np.concatenate(ff_all), upper_fine=np.concatenate(uf_all),
        record_fine=np.concatenate(rf_all),
    )
