"""Guaranteed gain bounds of an uncertain LFT model set (paper Section IV).

For ``P = Fu(H, Du)``, ``sigma_max(Du) <= gamma`` at one frequency:

- upper bound ``beta = max sigma_max(P)`` (Theorem 14) and ``beta_ij = max |P_ij|``
  (Corollary 15): ``max sigma_max(P) < beta`` iff ``mu(M_beta) < 1`` with
  ``M_beta = [gamma H11, gamma H12; H21 / beta, H22 / beta]`` and
  ``Delta = diag(Du / gamma, Dt)``; infinite when ``mu(gamma H11) >= 1``.
- lower bound ``alpha = min sigma_min(P)`` (Theorem 10) and ``alpha_ij = min |P_ij|``
  (Corollary 11): for square ``H22`` the generalized mu is a standard mu problem
  (Remark 13); it is computed here through the LFT of the inverse system,
  ``P^-1 = Fu(Hinv, Du)``, as ``alpha = 1 / max sigma_max(P^-1)`` (0 if that is infinite,
  and 0 when ``H22`` (or ``H22_ij``) is singular, as the theorems state).

No bisection over beta: with two full blocks mu equals its D-scaling bound, and for a
fixed scale ``D = diag(I, d I)`` the ``beta`` at which ``sigma_max(D M_beta D^-1) = 1``
solves a generalized eigenvalue problem. With ``R1 = [gamma H11, gamma H12 / d]``,
``R2 = [H21, H22 / d]``: ``sigma_max^2 = lambda_max(R1^H R1 + (d / beta)^2 R2^H R2)``, so
``beta(d) = d sqrt(lambda_max(R2 (I - R1^H R1)^-1 R2^H))`` when ``sigma_max(R1) < 1``
(infinite otherwise). ``beta = min_d beta(d)``; ``beta(d)`` is quasi-convex in ``log d``
(its sublevel sets are sublevel sets of the convex ``log sigma_max``), so a vectorised
golden-section search finds it. Every bound comes with the perturbation ``Du`` that
attains it, recovered from the aligned singular vectors at the optimum (:mod:`mu`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rcrid_nodes.model_set import LFT, SingularH22Error, _check_gamma, dual_youla_lft
from rcrid_nodes.mu import golden_section, mu_lower, sigma_max

__all__ = [
    "GainBounds",
    "SingularValueBounds",
    "Table1Row",
    "elementwise_bounds",
    "lft_upper",
    "singular_value_bounds",
    "sup_gain",
    "table1",
]

#: ``sigma_max(gamma H11)`` at or above ``1 - _ILL_TOL`` counts as ``>= 1`` (paper: ``beta``
#: infinite); the slack absorbs rounding in cases such as ``0.4 * 2.5``.
_ILL_TOL = 1e-12


def _herm(X: np.ndarray) -> np.ndarray:
    return np.conj(np.swapaxes(X, -1, -2))


def lft_upper(
    H11: np.ndarray, H12: np.ndarray, H21: np.ndarray, H22: np.ndarray, Du: np.ndarray
) -> np.ndarray:
    """Upper LFT ``Fu(H, Du) = H22 + H21 Du (I - H11 Du)^-1 H12`` (paper (5)).

    Parameters
    ----------
    H11, H12, H21, H22 : numpy.ndarray
        ``(nf, k_in, k_out)``, ``(nf, k_in, m)``, ``(nf, p, k_out)``, ``(nf, p, m)``.
    Du : numpy.ndarray
        ``(nf, k_out, k_in)``.

    Returns
    -------
    numpy.ndarray
        ``(nf, p, m)``.

    Examples
    --------
    >>> import numpy as np
    >>> P = lft_upper(*(np.array([[[x]]]) for x in (-2.5, 1.0, -5.25, 3.0, 0.0)))
    >>> float(P[0, 0, 0].real)
    3.0
    """
    return LFT(H11, H12, H21, H22).evaluate(Du)


@dataclass(frozen=True)
class SupGain:
    """``beta = max sigma_max(Fu(H, Du))`` over ``sigma_max(Du) <= gamma`` per line.

    Attributes
    ----------
    beta : numpy.ndarray
        ``(nf,)``, ``inf`` where ``sigma_max(gamma H11) >= 1``.
    du : numpy.ndarray
        ``(nf, k_out, k_in)`` attaining perturbation, ``sigma_max(du) <= gamma``; where
        ``beta`` is infinite it makes ``I - H11 du`` singular.
    d : numpy.ndarray
        ``(nf,)`` optimal scale.
    mu_gap : numpy.ndarray
        ``(nf,)`` relative gap ``1 - mu_lb(M_beta)`` of the attaining perturbation.
    """

    beta: np.ndarray
    du: np.ndarray
    d: np.ndarray
    mu_gap: np.ndarray


def _beta_of_d(x, g11, g12, h21, h22):
    """``beta(d)`` at ``d = exp(x)`` (module docstring), ``inf`` where infeasible."""
    d = np.exp(x)[:, None, None]
    R1 = np.concatenate([g11, g12 / d], 2)
    R2 = np.concatenate([h21, h22 / d], 2)
    n = R1.shape[2]
    IA = np.eye(n) - _herm(R1) @ R1
    try:
        L = np.linalg.cholesky(IA)
        ok = np.ones(x.shape, bool)
    except np.linalg.LinAlgError:
        # at least one infeasible line: test each (rare, only near the left bracket end)
        lam_min = np.linalg.eigvalsh(IA)[:, 0]
        ok = lam_min > 0
        IA = np.where(ok[:, None, None], IA, np.eye(n))
        L = np.linalg.cholesky(IA)
    Y = np.linalg.solve(L, _herm(R2))  # R2 (I - A)^-1 R2^H = Y^H Y
    S = _herm(Y) @ Y
    lam = S[:, 0, 0].real if S.shape[1] == 1 else np.linalg.eigvalsh(S)[:, -1]
    beta = np.exp(x) * np.sqrt(np.maximum(lam, 0.0))
    return np.where(ok, beta, np.inf)


def sup_gain(lft: LFT, gamma: float, iterations: int = 90) -> SupGain:
    """Maximum gain ``max sigma_max(Fu(H, Du))`` over the ball ``sigma_max(Du) <= gamma``.

    Parameters
    ----------
    lft : LFT
        ``H`` at every line.
    gamma : float
        Radius of the perturbation ball.
    iterations : int
        Golden-section reductions of the scale search.

    Returns
    -------
    SupGain
        Bound, attaining perturbation, scale and residual mu gap.

    Notes
    -----
    Theorem 14 / Corollary 15 (with ``H`` the SISO element LFT), solved without bisection
    (module docstring).
    """
    gamma = _check_gamma(gamma)
    h11, h12, h21, h22 = lft.h11, lft.h12, lft.h21, lft.h22
    nf = lft.nf
    k_out, k_in = lft.delta_shape
    p, m = h22.shape[1:]
    g11, g12 = gamma * h11, gamma * h12
    U11, s11, V11h = np.linalg.svd(h11)
    ill = gamma * s11[:, 0] >= 1.0 - _ILL_TOL
    beta = np.full(nf, np.inf)
    du = np.zeros((nf, k_out, k_in), complex)
    dopt = np.full(nf, np.nan)
    gap = np.zeros(nf)
    # ill-posed: the perturbation v u^H / sigma_max(H11) (norm <= gamma) makes I - H11 Du
    # singular, so the set contains plants with unbounded gain
    if np.any(ill):
        v = np.conj(V11h[ill, 0, :])
        u = U11[ill, :, 0]
        du[ill] = v[:, :, None] * np.conj(u)[:, None, :] / s11[ill, 0][:, None, None]
    ok = np.flatnonzero(~ill)
    if ok.size == 0:
        return SupGain(beta, du, dopt, gap)
    g11o, g12o, h21o, h22o = g11[ok], g12[ok], h21[ok], h22[ok]
    scale = max(float(np.max(np.abs(lft.matrix[ok]))), 1e-300)
    # smallest feasible scale: sigma_max([gamma H11, gamma H12 / d]) < 1  <=>  d > d_min
    W = np.eye(k_in) - g11o @ _herm(g11o)
    Z = _herm(g12o) @ np.linalg.solve(W, g12o)
    dmin2 = np.linalg.eigvalsh(Z)[:, -1]
    x_min = 0.5 * np.log(np.maximum(dmin2, (1e-150 * scale) ** 2))
    # centre: balance the off-diagonal blocks at a small-gain estimate of beta
    n12 = np.linalg.norm(g12o, axis=(1, 2)) + 1e-150 * scale
    n21 = np.linalg.norm(h21o, axis=(1, 2)) + 1e-150 * scale
    beta0 = sigma_max(h22o) + sigma_max(h21o) * sigma_max(g12o) / (1.0 - gamma * s11[ok, 0])
    centre = 0.5 * np.log(beta0 * n12 / n21 + 1e-300)
    lo = np.maximum(x_min + 1e-10, centre - 25.0)
    hi = np.maximum(centre, lo) + 25.0

    def fun(x: np.ndarray) -> np.ndarray:
        return _beta_of_d(x, g11o, g12o, h21o, h22o)

    x, b = golden_section(fun, lo, hi, iterations)
    beta[ok] = b
    dopt[ok] = np.exp(x)
    # attaining perturbation: mu(M_beta) = 1 at the optimum; its aligned vectors give
    # Delta = diag(Du / gamma, Dt) with det(I - M_beta Delta) = 0
    Mb = np.concatenate([
        np.concatenate([g11o, g12o], 2),
        np.concatenate([h21o, h22o], 2) / b[:, None, None],
    ], 1)
    blocks = [(k_out, k_in), (m, p)]
    dd = np.stack([np.ones(ok.size), np.exp(x)], 1)
    lb, delta = mu_lower(Mb, blocks, dd, power_iterations=0)
    open_ = np.flatnonzero(lb < 1.0 - 1e-9)
    if open_.size:
        lb2, delta2 = mu_lower(Mb[open_], blocks, dd[open_], power_iterations=40)
        better = lb2 > lb[open_]
        lb[open_[better]] = lb2[better]
        delta[open_[better]] = delta2[better]
    dn = delta[:, :k_out, :k_in]
    nrm = sigma_max(dn)
    du[ok] = gamma * dn / np.maximum(nrm, 1e-300)[:, None, None]
    gap[ok] = np.abs(1.0 - lb)
    return SupGain(beta, du, dopt, gap)


@dataclass(frozen=True)
class GainBounds:
    """Elementwise gain bounds of the model set (Corollaries 11 and 15).

    Attributes
    ----------
    gamma : float
        Radius of the perturbation ball.
    alpha, beta : numpy.ndarray
        ``(nf, p, m)``: ``alpha_ij <= |P_ij| <= beta_ij`` for every plant in the set;
        ``beta`` may be ``inf``, ``alpha`` may be 0.
    du_alpha, du_beta : numpy.ndarray
        ``(nf, p, m, k_out, k_in)`` perturbations attaining each bound.
    alpha_attained, beta_attained : numpy.ndarray
        ``(nf, p, m)``: ``|P_ij|`` of the attaining perturbations (``inf`` where the set is
        ill-posed).
    """

    gamma: float
    alpha: np.ndarray
    beta: np.ndarray
    du_alpha: np.ndarray
    du_beta: np.ndarray
    alpha_attained: np.ndarray
    beta_attained: np.ndarray


@dataclass(frozen=True)
class SingularValueBounds:
    """Singular-value bounds of the model set (Theorems 10 and 14).

    Attributes
    ----------
    gamma : float
        Radius of the perturbation ball.
    alpha, beta : numpy.ndarray
        ``(nf,)``: ``alpha <= sigma_min(P)`` and ``sigma_max(P) <= beta`` over the set.
    du_alpha, du_beta : numpy.ndarray
        ``(nf, k_out, k_in)`` attaining perturbations.
    alpha_attained, beta_attained : numpy.ndarray
        ``(nf,)``: ``sigma_min`` / ``sigma_max`` of the plants of the attaining
        perturbations.
    """

    gamma: float
    alpha: np.ndarray
    beta: np.ndarray
    du_alpha: np.ndarray
    du_beta: np.ndarray
    alpha_attained: np.ndarray
    beta_attained: np.ndarray


def _attained(lft: LFT, du: np.ndarray, kind: str) -> np.ndarray:
    """Gain of the plants ``Fu(H, du)``; ``inf`` where ``I - H11 du`` is singular."""
    k_in = lft.h11.shape[1]
    IH = np.eye(k_in) - lft.h11 @ du
    s = np.linalg.svd(IH, compute_uv=False)
    sing = s[:, -1] <= 1e-13 * np.maximum(s[:, 0], 1e-300)
    IH = np.where(sing[:, None, None], np.eye(k_in), IH)
    P = lft.h22 + lft.h21 @ du @ np.linalg.solve(IH, lft.h12)
    sv = np.linalg.svd(P, compute_uv=False)
    g = sv[:, 0] if kind == "max" else sv[:, -1]
    return np.where(sing, np.inf, g)


def _inf_gain(lft: LFT, gamma: float, singular_tol: float) -> tuple[np.ndarray, np.ndarray]:
    """``alpha = min sigma_min(Fu(H, Du))`` per line and its perturbation (square H22)."""
    nf = lft.nf
    k_out, k_in = lft.delta_shape
    s22 = np.linalg.svd(lft.h22, compute_uv=False)
    singular = s22[:, -1] <= singular_tol * np.maximum(s22[:, 0], 1e-300)
    alpha = np.zeros(nf)
    du = np.zeros((nf, k_out, k_in), complex)  # Du = 0 gives the singular nominal model
    ok = np.flatnonzero(~singular)
    if ok.size:
        inv = lft.select(ok).inverse(singular_tol)
        sg = sup_gain(inv, gamma)
        alpha[ok] = np.where(np.isfinite(sg.beta), 1.0 / sg.beta, 0.0)
        du[ok] = sg.du
    return alpha, du


def singular_value_bounds(
    lft: LFT, gamma: float, singular_tol: float = 1e-12
) -> SingularValueBounds:
    """Bounds ``alpha <= sigma_min(P)``, ``sigma_max(P) <= beta`` of the set at every line.

    Parameters
    ----------
    lft : LFT
        ``H^`` of the set (17), square ``H22``.
    gamma : float
        ``sigma_max(Du) <= gamma``.
    singular_tol : float
        ``H22`` with ``sigma_min <= singular_tol sigma_max`` counts as singular.

    Returns
    -------
    SingularValueBounds
        Bounds with attaining perturbations.

    Raises
    ------
    SingularH22Error
        ``H22`` is not square (Theorem 10 through Remark 13 needs it square).

    Notes
    -----
    Theorem 14 for ``beta`` (infinite when ``mu(gamma H11) >= 1``); Theorem 10 with
    Remark 13 for ``alpha`` via the inverse LFT (0 where ``H22`` is singular).
    """
    p, m = lft.h22.shape[1:]
    if p != m:
        raise SingularH22Error(
            f"singular_value_bounds: H22 is {p} x {m}; the lower bound (Theorem 10, Remark 13)"
            " needs a square system"
        )
    up = sup_gain(lft, gamma)
    alpha, du_a = _inf_gain(lft, gamma, singular_tol)
    return SingularValueBounds(
        gamma=float(gamma), alpha=alpha, beta=up.beta, du_alpha=du_a, du_beta=up.du,
        alpha_attained=_attained(lft, du_a, "min"), beta_attained=_attained(lft, up.du, "max"),
    )


def _stack_elements(lft: LFT) -> LFT:
    """All SISO element LFTs stacked along the frequency axis, order (i, j, line)."""
    p, m = lft.h22.shape[1:]
    parts = [lft.element(i, j) for i in range(p) for j in range(m)]
    return LFT(*(np.concatenate([getattr(e, n) for e in parts], 0)
                 for n in ("h11", "h12", "h21", "h22")))


def elementwise_bounds(lft: LFT, gamma: float, singular_tol: float = 1e-12) -> GainBounds:
    """Bounds ``alpha_ij <= |P_ij| <= beta_ij`` of every element of the set at every line.

    Parameters
    ----------
    lft : LFT
        ``H^`` of the set (17).
    gamma : float
        ``sigma_max(Du) <= gamma``.
    singular_tol : float
        ``|H22_ij| <= singular_tol max |H22|`` counts as zero (then ``alpha_ij = 0``).

    Returns
    -------
    GainBounds
        Bounds with attaining perturbations.

    Notes
    -----
    Corollary 15 for ``beta_ij`` and Corollary 11 (Remark 13) for ``alpha_ij``, each on
    the SISO LFT ``[H11, H12 u_j^T; u_i H21, u_i H22 u_j^T]`` of (22).

    Examples
    --------
    >>> b = elementwise_bounds(dual_youla_lft(3.0, 1.0, -2.5, 2.25), 0.1)
    >>> round(float(b.alpha[0, 0, 0]), 2), round(float(b.beta[0, 0, 0]), 2)
    (2.58, 3.7)
    """
    gamma = _check_gamma(gamma)
    nf = lft.nf
    p, m = lft.h22.shape[1:]
    k_out, k_in = lft.delta_shape
    st = _stack_elements(lft)
    up = sup_gain(st, gamma)
    # zero elements: scale the singularity test by the size of the whole H22 at that line
    ref = np.tile(sigma_max(lft.h22), p * m)
    alpha = np.zeros(st.nf)
    du_a = np.zeros((st.nf, k_out, k_in), complex)
    nz = np.flatnonzero(np.abs(st.h22[:, 0, 0]) > singular_tol * np.maximum(ref, 1e-300))
    if nz.size:
        a, d = _inf_gain(st.select(nz), gamma, 0.0)
        alpha[nz], du_a[nz] = a, d

    def shape(x: np.ndarray) -> np.ndarray:
        return np.moveaxis(x.reshape((p, m, nf) + x.shape[1:]), 2, 0)

    return GainBounds(
        gamma=gamma,
        alpha=shape(alpha), beta=shape(up.beta),
        du_alpha=shape(du_a), du_beta=shape(up.du),
        alpha_attained=shape(_attained(st, du_a, "min")),
        beta_attained=shape(_attained(st, up.du, "max")),
    )


@dataclass(frozen=True)
class Table1Row:
    """One row of Table I: ``gamma``, ``alpha``, ``beta`` and attaining perturbations."""

    gamma: float
    alpha: float
    beta: float
    du_alpha: complex
    du_beta: complex


#: Coprime-factor responses of the example of Section IV-D (one frequency).
TABLE1_FACTORS = {"N_hat": 3.0, "D_hat": 1.0, "Nc": -2.5, "Dc": 2.25}
#: Norm bounds of Table I.
TABLE1_GAMMAS = (0.1, 0.4, 1.0)


def table1(gammas: tuple[float, ...] = TABLE1_GAMMAS) -> list[Table1Row]:
    """Compute Table I of Section IV-D with the general algorithm.

    Parameters
    ----------
    gammas : tuple of float
        Norm bounds of the scalar complex ``Du``.

    Returns
    -------
    list of Table1Row
        ``N^ = 3``, ``D^ = 1``, ``Nc = -5/2``, ``Dc = 9/4`` through (17) and
        :func:`elementwise_bounds`.

    Examples
    --------
    >>> [(r.gamma, round(r.alpha, 2), round(r.beta, 2)) for r in table1()]
    [(0.1, 2.58, 3.7), (0.4, 1.95, inf), (1.0, 0.5, inf)]
    """
    lft = dual_youla_lft(**TABLE1_FACTORS)
    rows = []
    for g in gammas:
        b = elementwise_bounds(lft, g)
        rows.append(Table1Row(
            gamma=float(g), alpha=float(b.alpha[0, 0, 0]), beta=float(b.beta[0, 0, 0]),
            du_alpha=complex(b.du_alpha[0, 0, 0, 0, 0]), du_beta=complex(b.du_beta[0, 0, 0, 0, 0]),
        ))
    return rows
