"""Control criterion J(P, C) (1), the bound of Theorem 6, and the worst case J_WC over the set.

- ``J(P, C) = || W T(P, C) V ||_inf`` with ``T = [P; I] (I + C P)^-1 [C, I]`` (2).
- Over the dual-Youla set (13) the weighted closed loop is affine in ``Du`` (16):
  ``W T(P(Du), C) V = W T(P^, C) V + [Wy Dc; -Wu Nc] Du (D^^-1 (I + C P^)^-1 [C V2, V1])``;
  the last factor equals ``Ne~`` when ``[N^; D^]`` is normalised as in (12), and
  ``[Wy Dc; -Wu Nc]`` is inner for the (Wu, Wy)-normalized RCF (14), so
  ``J_WC <= J(P^, C) + gamma`` (Theorem 6).
- ``J_WC(w) = sup_{sigma(Du) <= gamma} sigma_max(A + U Du E)`` is the maximum gain of the
  LFT ``[0, E; U, A]`` over the ball: a mu problem with two full complex blocks (Du and
  the performance block), computed exactly by :func:`rcrid_nodes.gain_bounds.sup_gain`.

Systems are python-control systems or callables ``f_hz -> (nf, p, m)``, square ``p x p`` for
``p`` axes (weights ``p x p`` each); H-infinity norms are taken on a log-spaced grid up to
just below the Nyquist frequency ``0.5 / dt`` of the systems, refined around the largest
peaks (the result says how).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import control
import numpy as np

from rcrid_nodes.errors import DimensionMismatchError, RcridError, SampleTimeError
from rcrid_nodes.gain_bounds import sup_gain
from rcrid_nodes.lti import check_same_sample_time, freqresp
from rcrid_nodes.model_set import LFT, _check_gamma

__all__ = [
    "CriterionResult",
    "PerformanceError",
    "PerformanceResult",
    "criterion",
    "default_grid",
    "peak_search",
    "performance_lft",
    "worst_case_performance",
]

#: Default base grid: log-spaced from 0.1 Hz to just below Nyquist (``F_MAX_FS`` times the
#: sample frequency ``1 / dt``).
F_MIN_HZ: float = 0.1
F_MAX_FS: float = 0.4995

#: Golden-section reductions of the D-scale search of ``J_WC`` at every line of the peak
#: search (:func:`worst_case_performance`; the attaining perturbation at the peak keeps the
#: default 90 of :func:`rcrid_nodes.gain_bounds.sup_gain`). The bracket of ``log d`` is at
#: most 50 wide, so 50 reductions narrow it to ``50 * 0.618^50 = 1.8e-9``. Each line value
#: is verified at whatever scale the search ends on, so the count decides tightness, never
#: validity: at a smooth minimum the value is exact to rounding (the error is quadratic in
#: the bracket), at a kink (two eigenvalues meeting) at most about ``2e-9`` relative above
#: the best scale's. Measured on the default stage against 90: every line value within
#: 1.1e-15, the peak unchanged, the search 0.3 s shorter.
WC_SEARCH_ITERATIONS: int = 50


class PerformanceError(RcridError):
    """A criterion has no frequency grid: neither ``f_hz`` nor a system with a ``dt``."""


def default_grid(dt: float, n_base: int = 2000) -> np.ndarray:
    """The default base grid: ``n_base`` log-spaced lines from 0.1 Hz to ``0.4995 / dt``."""
    return np.geomspace(F_MIN_HZ, F_MAX_FS * (1.0 / float(dt)), n_base)


def sample_time_of(*systems) -> float | None:
    """The common ``dt`` of the python-control systems among ``systems`` (``None`` if none).

    Raises
    ------
    rcrid_nodes.errors.SampleTimeMismatchError
        Two systems with different ``dt`` (:func:`rcrid_nodes.lti.check_same_sample_time`).
    rcrid_nodes.errors.SampleTimeError
        A continuous-time system.
    """
    dt = None
    for k, s in enumerate(systems):
        if not isinstance(s, control.LTI):
            continue
        if not control.isdtime(s, strict=True):
            raise SampleTimeError("performance: every system must be discrete-time with a "
                                  f"numeric dt, got dt = {s.dt!r}")
        if dt is None:
            dt, first = float(s.dt), k
        else:
            check_same_sample_time(float(s.dt), f"performance: system {k}", dt,
                                   f"system {first}")
    return dt


def _search_grid(f_hz, search: dict, *systems) -> dict:
    """``search`` with the ``dt`` of ``systems`` for the default grid of :func:`peak_search`."""
    dt = sample_time_of(*systems)
    if f_hz is None and "dt" not in search:
        if dt is None:
            raise PerformanceError("performance: give f_hz when no system is a python-control "
                                   "system (the default grid needs the sample time)")
        search = {**search, "dt": dt}
    return search


def _frf(src, f: np.ndarray) -> np.ndarray:
    if isinstance(src, control.LBI if hasattr(control, "LBI") else control.LTI):
        out = freqresp(src, f)
    elif callable(src):
        out = np.asarray(src(f), dtype=complex)
    else:  # a constant matrix
        out = np.broadcast_to(np.asarray(src, dtype=complex), (f.size,) + np.shape(src))
    return out


@dataclass(frozen=True)
class CriterionResult:
    """An H-infinity norm evaluated on a refined grid.

    Attributes
    ----------
    value : float
        Largest value found.
    f_peak_hz : float
        Frequency of the largest value.
    f_hz : numpy.ndarray
        All frequencies evaluated (sorted).
    per_frequency : numpy.ndarray
        The function on ``f_hz``.
    n_base : int
        Size of the log-spaced base grid.
    n_refined : int
        Frequencies added by the peak refinement.
    """

    value: float
    f_peak_hz: float
    f_hz: np.ndarray
    per_frequency: np.ndarray
    n_base: int
    n_refined: int

    @property
    def grid(self) -> str:
        """How the number was obtained."""
        return (f"{self.n_base} log-spaced lines {self.f_hz[0]:.3g}-{self.f_hz[-1]:.5g} Hz "
                f"+ {self.n_refined} refined near peaks (peak at {self.f_peak_hz:.6g} Hz)")


def peak_search(
    fun: Callable[[np.ndarray], np.ndarray],
    f_hz: np.ndarray | None = None,
    n_base: int = 2000,
    n_peaks: int = 6,
    rounds: int = 4,
    points: int = 16,
    dt: float | None = None,
) -> CriterionResult:
    """Maximum of a nonnegative function of frequency on a log grid refined near peaks.

    Parameters
    ----------
    fun : callable
        ``f_hz (n,) -> (n,)`` values.
    f_hz : numpy.ndarray, optional
        Base grid (default: :func:`default_grid`, ``n_base`` log-spaced lines from 0.1 Hz to
        ``0.4995 / dt``).
    n_base : int
        Size of the default base grid.
    n_peaks : int
        Local maxima refined per round.
    rounds : int
        Refinement rounds; each places ``points`` lines between the neighbours of a peak.
    points : int
        Lines per peak per round.
    dt : float, optional
        Sample time [s] for the default grid (needed when ``f_hz`` is not given).

    Returns
    -------
    CriterionResult
        The maximum and the grid used.

    Raises
    ------
    PerformanceError
        Neither ``f_hz`` nor ``dt`` given.
    """
    if f_hz is None and dt is None:
        raise PerformanceError("peak_search: give the grid f_hz or the sample time dt")
    f = np.sort(np.asarray(f_hz, float)) if f_hz is not None else default_grid(dt, n_base)
    vals = np.asarray(fun(f), float)
    base = f.size
    for _ in range(rounds):
        inner = (vals[1:-1] >= vals[:-2]) & (vals[1:-1] >= vals[2:])
        peaks = np.flatnonzero(inner) + 1
        if vals[0] >= vals[1]:
            peaks = np.append(peaks, 0)
        if vals[-1] >= vals[-2]:
            peaks = np.append(peaks, f.size - 1)
        peaks = peaks[np.argsort(vals[peaks])[::-1][:n_peaks]]
        new = []
        for k in peaks:
            lo, hi = f[max(k - 1, 0)], f[min(k + 1, f.size - 1)]
            if hi > lo:
                new.append(np.geomspace(lo, hi, points + 2)[1:-1])
        if not new:
            break
        fn = np.setdiff1d(np.concatenate(new), f)
        if fn.size == 0:
            break
        f = np.concatenate([f, fn])
        vals = np.concatenate([vals, np.asarray(fun(fn), float)])
        order = np.argsort(f)
        f, vals = f[order], vals[order]
    k = int(np.argmax(vals))
    return CriterionResult(float(vals[k]), float(f[k]), f, vals, base, f.size - base)


def _weighted_closed_loop(P: np.ndarray, C: np.ndarray, Wy, Wu, V2, V1) -> np.ndarray:
    """``W T(P, C) V`` per line, ``T = [P; I] (I + C P)^-1 [C, I]`` (2)."""
    nf, ny, nu = P.shape
    _check_square(P=P, C=C, Wy=Wy, Wu=Wu, V2=V2, V1=V1)
    S = np.linalg.inv(np.eye(nu) + C @ P)  # (I + C P)^-1
    left = np.concatenate([Wy @ P @ S, Wu @ S], 1)
    right = np.concatenate([C @ V2, V1], 2)
    return left @ right


def _check_square(**responses: np.ndarray) -> None:
    """Every response ``(nf, p, p)`` with the ``p`` of the first one (``p`` axes)."""
    (first, X0), *_ = responses.items()
    p = X0.shape[1]
    for name, X in responses.items():
        if X.shape[1:] != (p, p):
            raise DimensionMismatchError(f"performance: {name} must be square {p} x {p} like "
                                         f"{first}, got {' x '.join(map(str, X.shape[1:]))}")


def criterion(P, C, weights, f_hz: np.ndarray | None = None, **search) -> CriterionResult:
    """Control criterion ``J(P, C) = || W T(P, C) V ||_inf`` (1).

    Parameters
    ----------
    P, C : StateSpace or callable
        Plant (a model, or the truth) and controller.
    weights : object
        With attributes ``Wy``, ``Wu``, ``V2``, ``V1`` (e.g. ``rcrid_nodes.weights.Weights``),
        each a system or callable.
    f_hz : numpy.ndarray, optional
        Base grid (see :func:`peak_search`; default up to just below ``0.5 / dt`` of the
        systems).
    **search
        Passed to :func:`peak_search`.

    Returns
    -------
    CriterionResult
        ``J`` and the grid it was found on.

    Raises
    ------
    rcrid_nodes.errors.DimensionMismatchError, rcrid_nodes.errors.SampleTimeMismatchError
        Systems of different sizes or sample times.
    PerformanceError
        No grid.
    """
    search = _search_grid(f_hz, search, P, C, *(getattr(weights, n)
                                                for n in ("Wy", "Wu", "V2", "V1")))

    def fun(f: np.ndarray) -> np.ndarray:
        G = _weighted_closed_loop(_frf(P, f), _frf(C, f), _frf(weights.Wy, f),
                                  _frf(weights.Wu, f), _frf(weights.V2, f), _frf(weights.V1, f))
        return np.linalg.svd(G, compute_uv=False)[:, 0]

    return peak_search(fun, f_hz, **search)


def performance_lft(N_hat, D_hat, Nc, Dc, C, weights, f_hz: np.ndarray) -> LFT:
    """LFT ``[0, E; U, A]`` of the weighted closed loop over the set, eq. (16).

    Parameters
    ----------
    N_hat, D_hat, Nc, Dc : StateSpace or callable
        Nominal-model and controller factors (13).
    C : StateSpace or callable
        Cexp.
    weights : object
        ``Wy``, ``Wu``, ``V2``, ``V1``.
    f_hz : numpy.ndarray
        Lines.

    Returns
    -------
    LFT
        ``A = W T(P^, C) V``, ``U = [Wy Dc; -Wu Nc]``,
        ``E = D^^-1 (I + C P^)^-1 [C V2, V1]`` (``= Ne~`` for (12)-normalised factors), so
        that ``W T(P(Du), C) V = A + U Du E``.
    """
    f = np.atleast_1d(np.asarray(f_hz, float))
    Nh, Dh, nc, dc, Cf = (_frf(x, f) for x in (N_hat, D_hat, Nc, Dc, C))
    Wy, Wu, V2, V1 = (_frf(getattr(weights, n), f) for n in ("Wy", "Wu", "V2", "V1"))
    _check_square(N_hat=Nh, D_hat=Dh, Nc=nc, Dc=dc)
    P_hat = Nh @ np.linalg.inv(Dh)
    A = _weighted_closed_loop(P_hat, Cf, Wy, Wu, V2, V1)
    nu = Dh.shape[1]
    S = np.linalg.inv(np.eye(nu) + Cf @ P_hat)
    E = np.linalg.solve(Dh, S @ np.concatenate([Cf @ V2, V1], 2))
    U = np.concatenate([Wy @ dc, -(Wu @ nc)], 1)
    ny = Nh.shape[1]
    return LFT(np.zeros((f.size, nu, ny)), E, U, A, f)


def weighted_closed_loop(P: control.StateSpace, C: control.StateSpace,
                         weights) -> control.StateSpace:
    """``W T(P, C) V`` as one state-space system: inputs ``[r2; r1]``, outputs ``[y; u]`` (1), (2).

    Parameters
    ----------
    P, C : control.StateSpace
        Plant (or model) and controller, same ``dt``.
    weights : rcrid_nodes.weights.Weights
        ``Wy``, ``Wu``, ``V2``, ``V1`` (state-space systems).

    Returns
    -------
    control.StateSpace
        The closed loop of :func:`rcrid_nodes.factorizations.closed_loop` (stable when C
        stabilises P) between the weights.
    """
    from rcrid_nodes.factorizations import closed_loop

    return (control.append(weights.Wy, weights.Wu) * closed_loop(P, C)
            * control.append(weights.V2, weights.V1))


@dataclass(frozen=True)
class HinfBound:
    """A guaranteed enclosure of ``||G||_inf`` on the unit circle.

    Attributes
    ----------
    lower : float
        ``sigma_max(G)`` at the best grid point (a value the norm reaches).
    upper : float
        Proven upper bound: every interval of the grid covering ``[0, pi]`` is enclosed
        (value ball at its midpoint plus the variation bound, :mod:`rcrid_nodes.lti_bounds`).
    f_peak_hz : float
        Where ``lower`` was found.
    n_points : int
        Grid points used.
    """

    lower: float
    upper: float
    f_peak_hz: float
    n_points: int


def hinf_bound(G: control.StateSpace, f_hz: np.ndarray, rtol: float = 1e-3,
               max_rounds: int = 40, max_points: int = 100_000) -> HinfBound:
    """``||G||_inf`` of a stable discrete system, enclosed over the whole unit circle.

    Parameters
    ----------
    G : control.StateSpace
        Stable discrete-time system (exact data).
    f_hz : numpy.ndarray
        Start grid [Hz] (0 and Nyquist are added); a grid already refined near the peaks
        (:func:`peak_search`) converges fastest.
    rtol : float
        Intervals whose enclosure exceeds the best value found by more than ``rtol``
        (relative) are bisected. Near a peak the enclosure exceeds the sampled value by
        about ``eps ||G'||``, so the points needed grow like ``1 / rtol``.
    max_rounds : int
        Bisection rounds at most.
    max_points : int
        Grid size at most; bisection stops there (the bound is valid whenever it stops,
        only less tight).

    Returns
    -------
    HinfBound
        ``lower <= ||G||_inf <= upper``.
    """
    from rcrid_nodes.lti_bounds import ModalBounds, unit_circle_points

    dt = float(G.dt)
    nyq = 0.5 / dt
    mb = ModalBounds.from_statespace(G, name="W T V")
    f = np.unique(np.concatenate([[0.0, nyq], np.clip(np.asarray(f_hz, float), 0.0, nyq)]))
    chunk = 20_000

    def point_values(x: np.ndarray) -> np.ndarray:
        out = np.empty(x.size)
        for i in range(0, x.size, chunk):
            z, ze = unit_circle_points(x[i:i + chunk], dt)
            out[i:i + chunk] = np.linalg.svd(mb.evaluate(z, ze)[0].value.c,
                                             compute_uv=False)[:, 0]
        return out

    def enclosures(f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        lo, hi = f[:-1], f[1:]
        mid = 0.5 * (lo + hi)
        # every z of the arc lies within 2 sin(h / 4) of its midpoint (h its angle)
        eps = 2.0 * np.sin(2.0 * np.pi * (hi - lo) * dt / 4.0) * (1.0 + 1e-12) + 1e-15
        upper = np.empty(mid.size)
        for i in range(0, mid.size, chunk):
            z, ze = unit_circle_points(mid[i:i + chunk], dt)
            pd = mb.evaluate(z, ze)[0]
            upper[i:i + chunk] = pd.value.norm_up + pd.variation(eps[i:i + chunk])
        return mid, upper

    vals = point_values(f)
    for _ in range(max_rounds):
        mid, upper = enclosures(f)
        bad = upper > float(vals.max()) * (1.0 + rtol)
        if not np.any(bad) or f.size + int(bad.sum()) > max_points:
            break
        new = mid[bad]
        f = np.concatenate([f, new])
        vals = np.concatenate([vals, point_values(new)])
        order = np.argsort(f)
        f, vals = f[order], vals[order]
    else:
        mid, upper = enclosures(f)
    k = int(np.argmax(vals))
    return HinfBound(lower=float(vals[k]), upper=float(max(np.max(upper), vals[k])),
                     f_peak_hz=float(f[k]), n_points=int(f.size))


@dataclass(frozen=True)
class PerformanceResult:
    """Nominal, bound and worst-case performance of the model set.

    Attributes
    ----------
    gamma : float
        Uncertainty bound.
    j_nominal : CriterionResult
        ``J(P^, Cexp)``.
    j_worst_case : CriterionResult
        ``J_WC(P, Cexp)`` (exact mu, two full blocks), per line on its refined grid.
    bound : float
        ``J(P^, Cexp) + gamma`` (Theorem 6), guaranteed when ``j_nominal_upper`` is
        known: ``j_nominal_upper + gamma (1 + max_inner_defect)^2`` (the inner and
        co-inner factors of (16) are inner to ``max_inner_defect``).
    max_inner_defect : float
        ``max | sigma(U) - 1 |`` and ``| sigma(E) - 1 |`` over the grid: 0 (to rounding)
        when (12) and (14) hold, which Theorem 6 assumes.
    du_worst : numpy.ndarray
        ``(ny, nu)`` worst-case perturbation at the peak of ``J_WC``.
    j_nominal_upper : float or None
        Proven upper bound of ``J(P^, Cexp)`` over the whole unit circle
        (:func:`hinf_bound`; ``None`` when the model was given as responses only).
    """

    gamma: float
    j_nominal: CriterionResult
    j_worst_case: CriterionResult
    bound: float
    max_inner_defect: float
    du_worst: np.ndarray
    j_nominal_upper: float | None = None


def worst_case_performance(
    N_hat, D_hat, Nc, Dc, C, weights, gamma: float, f_hz: np.ndarray | None = None,
    P_hat: control.StateSpace | None = None, **search
) -> PerformanceResult:
    """``J(P^, Cexp)``, the bound ``J(P^, Cexp) + gamma`` and the exact ``J_WC`` (Theorem 6).

    Parameters
    ----------
    N_hat, D_hat, Nc, Dc : StateSpace or callable
        Nominal-model factors (12) and (Wu, Wy)-normalized controller factors (14).
    C : StateSpace or callable
        Cexp.
    weights : object
        ``Wy``, ``Wu``, ``V2``, ``V1``.
    gamma : float
        ``||Du||_inf <= gamma``.
    f_hz : numpy.ndarray, optional
        Base grid.
    P_hat : control.StateSpace, optional
        The nominal model ``N^ D^^-1`` as a system: then ``J(P^, Cexp)`` is also enclosed
        over the whole circle (:func:`hinf_bound`) and the Theorem 6 bound is guaranteed.
    **search
        Passed to :func:`peak_search`.

    Returns
    -------
    PerformanceResult
        The three numbers with their grids.

    Raises
    ------
    rcrid_nodes.errors.DimensionMismatchError, rcrid_nodes.errors.SampleTimeMismatchError
        Systems of different sizes or sample times.
    PerformanceError
        No grid.

    Notes
    -----
    ``J_WC(w) = max_{sigma(Du) <= gamma} sigma_max(A + U Du E)`` by
    :func:`rcrid_nodes.gain_bounds.sup_gain` on :func:`performance_lft` (the main-loop
    theorem turns it into mu with blocks ``Du`` and a full performance block).
    """
    gamma = _check_gamma(gamma)
    search = _search_grid(f_hz, search, N_hat, D_hat, Nc, Dc, C, P_hat,
                          *(getattr(weights, n) for n in ("Wy", "Wu", "V2", "V1")))
    defect = [0.0]
    lfts: dict[bytes, LFT] = {}  # both searches start on the same base grid

    def lft_at(f: np.ndarray) -> LFT:
        key = np.asarray(f, float).tobytes()
        if key not in lfts:
            lfts[key] = performance_lft(N_hat, D_hat, Nc, Dc, C, weights, f)
        return lfts[key]

    def nominal(f: np.ndarray) -> np.ndarray:
        lft = lft_at(f)
        return np.linalg.svd(lft.h22, compute_uv=False)[:, 0]

    def worst(f: np.ndarray) -> np.ndarray:
        lft = lft_at(f)
        su = np.linalg.svd(lft.h21, compute_uv=False)
        se = np.linalg.svd(lft.h12, compute_uv=False)
        defect[0] = max(defect[0], float(np.max(np.abs(su - 1))), float(np.max(np.abs(se - 1))))
        # the bound only (the same beta), WC_SEARCH_ITERATIONS scale reductions
        return sup_gain(lft, gamma, WC_SEARCH_ITERATIONS, attain=False).beta

    jn = peak_search(nominal, f_hz, **search)
    jw = peak_search(worst, f_hz, **search)
    lft = performance_lft(N_hat, D_hat, Nc, Dc, C, weights, np.array([jw.f_peak_hz]))
    du = sup_gain(lft, gamma).du[0]
    if P_hat is not None and isinstance(C, control.StateSpace):
        hb = hinf_bound(weighted_closed_loop(P_hat, C, weights), jn.f_hz)
        upper = max(hb.upper, jn.value)
        bound = upper + gamma * (1.0 + defect[0]) ** 2
        return PerformanceResult(gamma, jn, jw, float(bound), defect[0], du, float(upper))
    return PerformanceResult(gamma, jn, jw, jn.value + gamma, defect[0], du)
