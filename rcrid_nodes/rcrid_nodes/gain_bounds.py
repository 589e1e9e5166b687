"""Guaranteed gain bounds of an uncertain LFT model set (paper Section IV).

For ``P = Fu(H, Du)``, ``sigma_max(Du) <= gamma`` at one frequency:

- upper bound ``beta >= max sigma_max(P)`` (Theorem 14) and ``beta_ij >= max |P_ij|``
  (Corollary 15): ``max sigma_max(P) < beta`` iff ``mu(M_beta) < 1`` with
  ``M_beta = [gamma H11, gamma H12; H21 / beta, H22 / beta]`` and
  ``Delta = diag(Du / gamma, Dt)``; infinite when ``mu(gamma H11) >= 1``.
- lower bound ``alpha <= min sigma_min(P)`` (Theorem 10) and ``alpha_ij <= min |P_ij|``
  (Corollary 11): for square ``H22`` the generalized mu is a standard mu problem
  (Remark 13), here through the LFT of the inverse system, ``P^-1 = Fu(Hinv, Du)``, as
  ``alpha = 1 / max sigma_max(P^-1)`` (0 if that is infinite; 0 where ``H22`` (or
  ``H22_ij``) is singular, as the theorems state). For the dual-Youla set the inverse LFTs
  are formed from the factors without cancellation
  (:func:`rcrid_nodes.model_set.dual_youla_inverse_lft`,
  :func:`rcrid_nodes.model_set.dual_youla_element_inverse_lft`).

Guarantee. ``beta`` is an upper bound and ``alpha`` a lower bound of the *exact* max / min
gain over the set for the given data (the blocks of ``H`` within their radii, or the
factor responses, taken as exact), rounding included:

1. D-scale value. No bisection over beta: with two full blocks mu equals its D-scaling
   bound, and for a fixed scale ``D = diag(I, d I)`` the ``beta`` at which
   ``sigma_max(D M_beta D^-1) = 1`` solves a generalized eigenvalue problem. With
   ``R1 = [gamma H11, gamma H12 / d]``, ``R2 = [H21, H22 / d]``:
   ``sigma_max^2 = lambda_max(R1^H R1 + (d / beta)^2 R2^H R2)``, so
   ``beta(d) = d sqrt(lambda_max(R2 (I - R1^H R1)^-1 R2^H))`` when ``sigma_max(R1) < 1``
   (infinite otherwise). ``beta = min_d beta(d)``; ``beta(d)`` is quasi-convex in
   ``log d`` (its sublevel sets are sublevel sets of the convex ``log sigma_max``), so a
   vectorised golden-section search finds it. Any ``d`` gives an upper bound, so the
   search affects tightness only.
2. Verification (rounding of the beta computation). The candidate is computed with the
   slack ``mu``: ``beta_mu(d) = d sqrt(lambda_max(R2 ((1 - mu)^2 I - R1^H R1)^-1 R2^H))``
   makes ``sigma_max(S) <= 1 - mu`` for ``S = [R1; (d / beta) R2]`` in exact arithmetic.
   ``S`` is then formed from the data (entries with relative error ``<= 2.01 u``) and
   ``sigma_max`` bounded above (:func:`rcrid_nodes.matrix_balls.norm2_up`); only if the
   bound is ``< 1`` is ``beta_mu`` accepted (small-gain theorem: ``mu(M_beta) < 1``, so
   every plant of the set has ``sigma_max < beta``); otherwise ``mu`` grows (x4) and the
   test is repeated, and ``beta`` is infinite if it never passes. Near
   ``gamma sigma(H11) = 1`` the needed slack is ``~ u / (1 - gamma sigma(H11))``, which is
   exactly the rounding growth the D-scale value suffers there.
3. Data error (margin). If the exact blocks differ from the computed ones by
   ``||E_ab|| <= e_ab`` (:attr:`rcrid_nodes.model_set.LFT.radius`: rounding of forming
   ``H`` from factors, and for frequency intervals the variation of ``H`` over the
   interval), then for every ``||Du|| <= gamma``, with ``X = (I - H11 Du)^-1``,
   ``X' = (I - (H11 + E11) Du)^-1``::

       Fu(H + E) - Fu(H) = E22 + E21 Du X' (H12 + E12) + H21 Du X' E12
                           + H21 Du X' E11 Du X H12

   (``X' - X = X' E11 Du X``), hence with ``s11 = ||H11||``, ``x = 1 / (1 - gamma s11)``,
   ``x' = 1 / (1 - gamma (s11 + e11))``, ``h12 = ||H12||``, ``h21 = ||H21||``::

       |gain(Fu(H + E)) - gain(Fu(H))| <= e22 + gamma x' (e21 (h12 + e12) + h21 e12)
                                          + gamma^2 x x' h12 h21 e11.

   That is added to the verified ``beta`` (and the result rounded up); ``beta`` is
   infinite when ``gamma (s11 + e11) >= 1``: then the exact set may be ill-posed.
4. ``alpha`` is ``1 / beta`` of the inverse set, rounded down.

Every bound comes with the perturbation ``Du`` (``sigma_max(Du) <= gamma`` exactly) that
attains it to the mu gap, recovered from the aligned singular vectors at the optimum
(:mod:`mu`); the plant of that perturbation is a member of the set, so its gain (computed
with an error bound) must lie in ``[alpha, beta]``: that is checked (``attainment_ok``).

Frequency intervals: :func:`model_set_bounds` (envelopes valid on the whole axis).
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass, fields

import control
import numpy as np

from rcrid_nodes.lti_bounds import ModalBounds, unit_circle_points
from rcrid_nodes.matrix_balls import Ball, U, fro_up, norm2_up, up
from rcrid_nodes.model_set import (
    LFT,
    ModelSetError,
    ShapeMismatchError,
    SingularH22Error,
    _check_gamma,
    _factor_balls,
    dual_youla_balls,
)
from rcrid_nodes.mu import golden_section, mu_lower, sigma_max

__all__ = [
    "AttainmentWarning",
    "GainBounds",
    "ModelSetBounds",
    "SetBounds",
    "SingularValueBounds",
    "SupGain",
    "Table1Row",
    "dual_youla_bounds",
    "elementwise_bounds",
    "lft_upper",
    "model_set_bounds",
    "singular_value_bounds",
    "sup_gain",
    "sup_gain_with_radius",
    "table1",
]

#: Verification: the first slack ``mu`` is 1.25 times what the test itself needs (the
#: rounding allowance of :func:`rcrid_nodes.matrix_balls.norm2_up` for the size of ``S``
#: plus that of forming ``S``); it grows x4 per failed test, at most
#: :data:`_VERIFY_TRIES` times.
_VERIFY_TRIES = 18


def _mu0(n: int) -> float:
    need = (24.0 if n <= 2 else 64.0 * n) + 2.05 * n
    return 1.25 * need * U


class AttainmentWarning(RuntimeWarning):
    """The plant of an attaining perturbation has a gain outside ``[alpha, beta]``.

    That cannot happen for correct bounds (the plant is a member of the set); the warning
    means a bound is wrong and names where.
    """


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
    """``beta >= max sigma_max(Fu(H, Du))`` over ``sigma_max(Du) <= gamma`` per line.

    Attributes
    ----------
    beta : numpy.ndarray
        ``(nf,)`` guaranteed bound for every ``H`` within the LFT's radii (module
        docstring, steps 1-3); ``inf`` where ``gamma (sigma_max(H11) + e11) >= 1`` or the
        verification failed.
    beta_hat : numpy.ndarray
        ``(nf,)`` verified bound for the blocks as given (radius 0), steps 1-2.
    beta_est : numpy.ndarray
        ``(nf,)`` D-scale value of step 1 (no verification: an estimate of the exact value,
        accurate to the mu gap and to rounding).
    du : numpy.ndarray
        ``(nf, k_out, k_in)`` attaining perturbation, ``sigma_max(du) <= gamma``; where the
        centre is ill-posed it makes ``I - H11 du`` (nearly) singular.
    d : numpy.ndarray
        ``(nf,)`` D-scale of the bound.
    mu_gap : numpy.ndarray
        ``(nf,)`` relative gap ``1 - mu_lb(M_beta)`` of the attaining perturbation.
    s11, n12, n21 : numpy.ndarray
        ``(nf,)`` upper bounds of ``sigma_max`` of the computed ``H11``, ``H12``, ``H21``
        (for the margin of step 3 with other radii, :func:`sup_gain_with_radius`).
    wellposed : numpy.ndarray
        ``(nf,)`` upper bound of ``gamma sigma_max(H11)`` within the radii.
    """

    beta: np.ndarray
    beta_hat: np.ndarray
    beta_est: np.ndarray
    du: np.ndarray
    d: np.ndarray
    mu_gap: np.ndarray
    s11: np.ndarray
    n12: np.ndarray
    n21: np.ndarray
    wellposed: np.ndarray


def _beta_of_d(x, g11, g12, h21, h22):
    """``beta(d)`` at ``d = exp(x)`` (module docstring), ``inf`` where infeasible."""
    return _BetaSmall(g11, g12, h21, h22)(x)


def _gram(X: np.ndarray, Y: np.ndarray) -> np.ndarray:
    """``X Y^H`` for stacks with few rows each (explicit sums: no per-matrix call)."""
    out = np.empty((X.shape[0], X.shape[1], Y.shape[1]), complex)
    for i in range(X.shape[1]):
        for j in range(Y.shape[1]):
            out[:, i, j] = np.sum(X[:, i, :] * np.conj(Y[:, j, :]), axis=1)
    return out


class _BetaSmall:
    """:func:`_beta_of_d` by the push-through identity on ``k_in`` and ``p`` rows.

    Push-through: ``R2 (I - R1^H R1)^-1 R2^H = R2 R2^H + Y^H Q^-1 Y`` with
    ``Q = I - R1 R1^H`` (``k_in x k_in``) and ``Y = R1 R2^H``; feasibility
    (``sigma_max(R1) < 1``) is ``Q > 0``. With ``R1 = [g11, g12 / d]``,
    ``R2 = [h21, h22 / d]`` every Gram block is ``X0 + X1 / d^2``, so the blocks are formed
    once and each evaluation of the search is closed-form 2 x 2 algebra on arrays for
    ``k_in, p <= 2`` (one and two axes) and, for more axes, batched ``k_in x k_in`` and
    ``p x p`` Hermitian eigenvalue problems and one inverse (instead of a Cholesky factor
    and solve of the ``(k_out + m)``-square ``I - R1^H R1``).
    """

    def __init__(self, g11, g12, h21, h22) -> None:
        self.k = g11.shape[1]
        self.p = h21.shape[1]
        self.A0, self.A1 = _gram(g11, g11), _gram(g12, g12)
        self.B0, self.B1 = _gram(g11, h21), _gram(g12, h22)
        self.C0, self.C1 = _gram(h21, h21), _gram(h22, h22)

    def __call__(self, x: np.ndarray) -> np.ndarray:
        if self.k > 2 or self.p > 2:
            return self._batched(x)
        d = np.exp(x)
        w = 1.0 / (d * d)
        with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
            Q = -(self.A0 + self.A1 * w[:, None, None])
            Y = self.B0 + self.B1 * w[:, None, None]  # k x p
            S = self.C0 + self.C1 * w[:, None, None]  # p x p
            if self.k == 1:
                q = 1.0 + Q[:, 0, 0].real
                ok = q > 0
                Qi = [[1.0 / q]]
            else:
                a = 1.0 + Q[:, 0, 0].real
                c = 1.0 + Q[:, 1, 1].real
                b = Q[:, 0, 1]
                det = a * c - (b.real**2 + b.imag**2)
                ok = (a > 0) & (det > 0)
                Qi = [[c / det, -b / det], [-np.conj(b) / det, a / det]]
            # S += Y^H Q^-1 Y
            for i in range(self.p):
                for j in range(i, self.p):
                    acc = 0.0
                    for u in range(self.k):
                        for v in range(self.k):
                            acc = acc + np.conj(Y[:, u, i]) * Qi[u][v] * Y[:, v, j]
                    S[:, i, j] = S[:, i, j] + acc
            if self.p == 1:
                lam = S[:, 0, 0].real
            else:
                s1, s2 = S[:, 0, 0].real, S[:, 1, 1].real
                off = np.abs(S[:, 0, 1])
                lam = 0.5 * (s1 + s2) + np.sqrt(0.25 * (s1 - s2) ** 2 + off**2)
            beta = d * np.sqrt(np.maximum(lam, 0.0))
        return np.where(ok & np.isfinite(beta), beta, np.inf)

    def _batched(self, x: np.ndarray) -> np.ndarray:
        """The same for ``k_in > 2`` or ``p > 2`` with batched LAPACK calls."""
        d = np.exp(x)
        w = (1.0 / (d * d))[:, None, None]
        eye = np.eye(self.k)
        with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
            Q = eye - (self.A0 + self.A1 * w)  # I - R1 R1^H
            Y = self.B0 + self.B1 * w  # k x p
            S = self.C0 + self.C1 * w  # p x p
            ok = np.all(np.isfinite(Q), axis=(1, 2)) & np.all(np.isfinite(Y), axis=(1, 2))
            Q = np.where(ok[:, None, None], Q, eye)
            try:  # Q > 0 at every line (the rule inside the bracket): one Cholesky call
                np.linalg.cholesky(Q)
            except np.linalg.LinAlgError:  # some line infeasible: test each
                ok &= np.linalg.eigvalsh(Q)[:, 0] > 0
            Qi = np.linalg.inv(np.where(ok[:, None, None], Q, eye))
            S = S + _herm(Y) @ Qi @ np.where(ok[:, None, None], Y, 0.0)
            S = np.where(np.all(np.isfinite(S), axis=(1, 2))[:, None, None], S, 0.0)
            lam = S[:, 0, 0].real if self.p == 1 else np.linalg.eigvalsh(S)[:, -1]
            beta = d * np.sqrt(np.maximum(lam, 0.0))
        return np.where(ok & np.isfinite(beta), beta, np.inf)


def _verified(h11, h12, h21, h22, gamma: float, x: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``sigma_max(D M_b D^-1) < 1`` proven for the data (step 2 of the module docstring)."""
    d = np.exp(x)
    t = (d / b)[:, None, None]
    with np.errstate(over="ignore", invalid="ignore"):
        top = np.concatenate([gamma * h11, (gamma * h12) / d[:, None, None]], 2)
        bot = np.concatenate([h21 * t, h22 / b[:, None, None]], 2)
        S = np.concatenate([top, bot], 1)
        fin = np.all(np.isfinite(S), axis=(1, 2))
        S = np.where(fin[:, None, None], S, 0.0)
        s = norm2_up(S) + 2.05 * U * fro_up(S)
    return fin & np.isfinite(b) & (s < 1.0)


def _verify(h11, h12, h21, h22, gamma, x, b_est) -> np.ndarray:
    """Verified bounds ``beta_mu(d) >= b_est`` (``inf`` where none passes)."""
    g11, g12 = gamma * h11, gamma * h12
    out = np.full(b_est.shape, np.inf)
    todo = np.flatnonzero(np.isfinite(b_est))
    mu = _mu0(max(h11.shape[1] + h21.shape[1], h11.shape[2] + h12.shape[2]))
    for _ in range(_VERIFY_TRIES):
        if todo.size == 0:
            break
        s = 1.0 / (1.0 - mu)
        cand = up(_beta_of_d(x[todo], g11[todo] * s, g12[todo] * s, h21[todo], h22[todo])
                  * s, 16.0)
        fin = np.isfinite(cand)
        ok = np.zeros(todo.size, bool)
        if np.any(fin):
            f = np.flatnonzero(fin)
            ok[f] = _verified(h11[todo[f]], h12[todo[f]], h21[todo[f]], h22[todo[f]], gamma,
                              x[todo[f]], cand[f])
        out[todo[ok]] = cand[ok]
        todo = todo[fin & ~ok]
        mu *= 4.0
    return out


def _margin(beta_hat, s11, n12, n21, gamma: float, radius: np.ndarray) -> np.ndarray:
    """Step 3 of the module docstring: ``beta_hat`` plus the data-error margin, rounded up."""
    e11, e12, e21, e22 = (radius[:, k] for k in range(4))
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        t = gamma * s11 * (1.0 + 2.0 * U)
        t2 = gamma * (s11 + e11) * (1.0 + 4.0 * U)
        ok = (t2 < 1.0) & np.isfinite(beta_hat)
        x = up(1.0 / (1.0 - t), 4.0)
        x2 = up(1.0 / (1.0 - t2), 4.0)
        delta = (e22 + gamma * x2 * (e21 * (n12 + e12) + n21 * e12)
                 + gamma * gamma * x * x2 * n12 * n21 * e11)
        beta = up(beta_hat + up(delta, 16.0), 4.0)
    return np.where(ok & np.isfinite(beta), beta, np.inf)


def sup_gain_with_radius(sg: SupGain, gamma: float, radius: np.ndarray) -> np.ndarray:
    """The guaranteed ``beta`` of :func:`sup_gain` for other block radii (same centres).

    Parameters
    ----------
    sg : SupGain
        Result of :func:`sup_gain` on the centres.
    gamma : float
        The same ``gamma``.
    radius : numpy.ndarray
        ``(nf, 4)`` block radii (e.g. rounding plus the variation over an interval).

    Returns
    -------
    numpy.ndarray
        ``(nf,)`` upper bound of the max gain for every ``H`` within ``radius`` of the
        centres (module docstring, step 3).
    """
    return _margin(sg.beta_hat, sg.s11, sg.n12, sg.n21, float(gamma), np.asarray(radius))


def _scaled_du(dn: np.ndarray, target: np.ndarray) -> np.ndarray:
    """``dn`` scaled to ``sigma_max <= target`` (exactly, rounding included)."""
    nrm = norm2_up(dn)
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.where(nrm > 0, target / nrm, 0.0) * (1.0 - 8.0 * U)
    return dn * s[:, None, None]


def sup_gain(lft: LFT, gamma: float, iterations: int = 90, attain: bool = True) -> SupGain:
    """Maximum gain ``max sigma_max(Fu(H, Du))`` over the ball ``sigma_max(Du) <= gamma``.

    Parameters
    ----------
    lft : LFT
        ``H`` at every line, with the error radii of its blocks.
    gamma : float
        Radius of the perturbation ball.
    iterations : int
        Golden-section reductions of the scale search.
    attain : bool
        Also compute the attaining perturbation and the residual mu gap (``du``,
        ``mu_gap``); ``False`` when only the bound is needed (``du`` is then zero where the
        loop is well-posed, ``mu_gap`` zero; ``beta`` is the same).

    Returns
    -------
    SupGain
        Guaranteed bound, attaining perturbation, scale and residual mu gap.

    Notes
    -----
    Theorem 14 / Corollary 15 (with ``H`` the SISO element LFT), solved without bisection
    and made rigorous by verification and the data-error margin (module docstring).
    """
    gamma = _check_gamma(gamma)
    h11, h12, h21, h22 = lft.h11, lft.h12, lft.h21, lft.h22
    nf = lft.nf
    k_out, k_in = lft.delta_shape
    p, m = h22.shape[1:]
    s11, n12, n21 = norm2_up(h11), norm2_up(h12), norm2_up(h21)
    wellposed = gamma * (s11 + lft.radius[:, 0]) * (1.0 + 4.0 * U)
    centre_ok = gamma * s11 * (1.0 + 2.0 * U) < 1.0
    beta_est = np.full(nf, np.inf)
    beta_hat = np.full(nf, np.inf)
    du = np.zeros((nf, k_out, k_in), complex)
    dopt = np.full(nf, np.nan)
    gap = np.zeros(nf)
    ill = np.flatnonzero(~centre_ok | (wellposed >= 1.0))
    if ill.size:
        # the perturbation v u^H / sigma_max(H11) (norm <= gamma) makes I - H11 Du
        # singular: the set contains plants with unbounded gain (capped at norm gamma
        # where only the radius makes the line ill-posed)
        U11, s, V11h = np.linalg.svd(h11[ill])
        v = np.conj(V11h[:, 0, :])
        u = U11[:, :, 0]
        dn = v[:, :, None] * np.conj(u)[:, None, :]
        with np.errstate(divide="ignore"):
            tgt = np.minimum(gamma, np.where(s[:, 0] > 0, 1.0 / s[:, 0], np.inf))
        du[ill] = _scaled_du(dn, tgt)
        if np.any(s[:, 0] * gamma >= 1.0):  # exactly singular loop where the centre is
            sing = s[:, 0] * gamma >= 1.0
            du[ill[sing]] = dn[sing] / s[sing, 0][:, None, None]
    ok = np.flatnonzero(centre_ok)
    if ok.size:
        g11o, g12o = gamma * h11[ok], gamma * h12[ok]
        h21o, h22o = h21[ok], h22[ok]
        scale = max(float(np.max(np.abs(lft.matrix[ok]))), 1e-300)
        # smallest feasible scale: sigma_max([gamma H11, gamma H12 / d]) < 1  <=>  d > d_min
        W = np.eye(k_in) - g11o @ _herm(g11o)
        Z = _herm(g12o) @ np.linalg.solve(W, g12o)
        dmin2 = np.linalg.eigvalsh(Z)[:, -1]
        x_min = 0.5 * np.log(np.maximum(dmin2, (1e-150 * scale) ** 2))
        # centre: balance the off-diagonal blocks at a small-gain estimate of beta
        nn12 = np.linalg.norm(g12o, axis=(1, 2)) + 1e-150 * scale
        nn21 = np.linalg.norm(h21o, axis=(1, 2)) + 1e-150 * scale
        beta0 = sigma_max(h22o) + sigma_max(h21o) * sigma_max(g12o) / (
            1.0 - np.minimum(gamma * s11[ok], 1.0 - 1e-16))
        centre = 0.5 * np.log(beta0 * nn12 / nn21 + 1e-300)
        lo = np.maximum(x_min + 1e-10, centre - 25.0)
        hi = np.maximum(centre, lo) + 25.0

        x, b = golden_section(_BetaSmall(g11o, g12o, h21o, h22o), lo, hi, iterations)
        beta_est[ok] = b
        dopt[ok] = np.exp(x)
        beta_hat[ok] = _verify(h11[ok], h12[ok], h21o, h22o, gamma, x, b)
        fin = np.flatnonzero(np.isfinite(b)) if attain else np.zeros(0, int)
        if fin.size:
            # attaining perturbation: mu(M_beta) = 1 at the optimum; its aligned vectors
            # give Delta = diag(Du / gamma, Dt) with det(I - M_beta Delta) = 0
            bf = b[fin]
            Mb = np.concatenate([
                np.concatenate([g11o[fin], g12o[fin]], 2),
                np.concatenate([h21o[fin], h22o[fin]], 2) / bf[:, None, None],
            ], 1)
            blocks = [(k_out, k_in), (m, p)]
            dd = np.stack([np.ones(fin.size), np.exp(x[fin])], 1)
            lb, delta = mu_lower(Mb, blocks, dd, power_iterations=0)
            open_ = np.flatnonzero(lb < 1.0 - 1e-9)
            if open_.size:
                lb2, delta2 = mu_lower(Mb[open_], blocks, dd[open_], power_iterations=40)
                better = lb2 > lb[open_]
                lb[open_[better]] = lb2[better]
                delta[open_[better]] = delta2[better]
            du[ok[fin]] = _scaled_du(delta[:, :k_out, :k_in], np.full(fin.size, gamma))
            gap[ok[fin]] = np.abs(1.0 - lb)
    beta = _margin(beta_hat, s11, n12, n21, gamma, lft.radius)
    return SupGain(beta=beta, beta_hat=beta_hat, beta_est=beta_est, du=du, d=dopt,
                   mu_gap=gap, s11=s11, n12=n12, n21=n21, wellposed=wellposed)


# --- attainment -----------------------------------------------------------------------

def _gain_interval(P: Ball) -> dict[str, np.ndarray]:
    """Bounds of the singular values of the exact plant in the ball ``P``.

    ``|sigma_i(P) - sigma_i(c)| <= r`` (Weyl), and the computed singular values of ``c``
    are within ``64 n u sigma_max`` of the exact ones (LAPACK SVD backward error).
    """
    c, r = P.c, P.r
    sv = np.linalg.svd(c, compute_uv=False)
    tol = 64.0 * max(c.shape[1:]) * U * sv[:, 0]
    with np.errstate(invalid="ignore"):
        return {
            "smax": np.where(np.isfinite(r), sv[:, 0], np.inf),
            "smax_lo": np.maximum(sv[:, 0] - tol - r, 0.0),
            "smin": np.where(np.isfinite(r), sv[:, -1], np.inf),
            "smin_hi": sv[:, -1] + tol + r,
        }


def _rel_gap(bound: np.ndarray, attained: np.ndarray, lower: bool) -> np.ndarray:
    """``(beta - att) / beta`` or ``(att - alpha) / att``; NaN where not defined."""
    with np.errstate(invalid="ignore", divide="ignore"):
        if lower:
            g = (attained - bound) / attained
            return np.where((bound > 0) & np.isfinite(attained) & (attained > 0), g, np.nan)
        g = (bound - attained) / bound
        return np.where(np.isfinite(bound) & (bound > 0) & np.isfinite(attained), g, np.nan)


def _warn_attainment(what: str, bad: np.ndarray, f_hz: np.ndarray | None) -> None:
    k = int(np.flatnonzero(bad.reshape(bad.shape[0], -1).any(axis=1))[0])
    where = f"line {k}" + (f" ({f_hz[k]:.6g} Hz)" if f_hz is not None else "")
    warnings.warn(f"{what}: the plant of an attaining perturbation has a gain outside "
                  f"[alpha, beta] at {int(bad.sum())} place(s), first at {where}",
                  AttainmentWarning, stacklevel=3)


@dataclass(frozen=True)
class GainBounds:
    """Elementwise gain bounds of the model set (Corollaries 11 and 15).

    Attributes
    ----------
    gamma : float
        Radius of the perturbation ball.
    alpha, beta : numpy.ndarray
        ``(nf, p, m)``: ``alpha_ij <= |P_ij| <= beta_ij`` for every plant in the set
        (guaranteed, rounding included); ``beta`` may be ``inf``, ``alpha`` may be 0.
    du_alpha, du_beta : numpy.ndarray
        ``(nf, p, m, k_out, k_in)`` perturbations attaining each bound
        (``sigma_max <= gamma``).
    alpha_attained, beta_attained : numpy.ndarray
        ``(nf, p, m)``: ``|P_ij|`` of the plants of the attaining perturbations (``inf``
        where that plant has a pole: the set is ill-posed there).
    alpha_gap, beta_gap : numpy.ndarray
        ``(nf, p, m)`` relative gaps ``(attained - alpha) / attained`` and
        ``(beta - attained) / beta`` (NaN where alpha is 0 / beta is infinite).
    attainment_ok : bool
        Every attained gain (with its error bound) lies in ``[alpha, beta]``.
    """

    gamma: float
    alpha: np.ndarray
    beta: np.ndarray
    du_alpha: np.ndarray
    du_beta: np.ndarray
    alpha_attained: np.ndarray
    beta_attained: np.ndarray
    alpha_gap: np.ndarray
    beta_gap: np.ndarray
    attainment_ok: bool


@dataclass(frozen=True)
class SingularValueBounds:
    """Singular-value bounds of the model set (Theorems 10 and 14).

    Attributes
    ----------
    gamma : float
        Radius of the perturbation ball.
    alpha, beta : numpy.ndarray
        ``(nf,)``: ``alpha <= sigma_min(P)`` and ``sigma_max(P) <= beta`` over the set
        (guaranteed, rounding included).
    du_alpha, du_beta : numpy.ndarray
        ``(nf, k_out, k_in)`` attaining perturbations (``sigma_max <= gamma``).
    alpha_attained, beta_attained : numpy.ndarray
        ``(nf,)``: ``sigma_min`` / ``sigma_max`` of the plants of the attaining
        perturbations.
    alpha_gap, beta_gap : numpy.ndarray
        ``(nf,)`` relative gaps as in :class:`GainBounds`.
    attainment_ok : bool
        Every attained gain (with its error bound) lies in ``[alpha, beta]``.
    """

    gamma: float
    alpha: np.ndarray
    beta: np.ndarray
    du_alpha: np.ndarray
    du_beta: np.ndarray
    alpha_attained: np.ndarray
    beta_attained: np.ndarray
    alpha_gap: np.ndarray
    beta_gap: np.ndarray
    attainment_ok: bool


def _alpha_of(beta_inv: np.ndarray) -> np.ndarray:
    """``1 / beta_inv`` rounded down (0 where infinite)."""
    with np.errstate(divide="ignore"):
        a = (1.0 / beta_inv) * (1.0 - 2.0 * U)
    return np.where(np.isfinite(beta_inv) & (beta_inv > 0), a, 0.0)


def _elementwise_result(gamma, alpha, beta, du_a, du_b, va, ra, vb, rb,
                        f_hz) -> GainBounds:
    """Attainment check of element values ``va``, ``vb`` (``(nf, p, m)``, radii alike)."""
    def interval(v, r):
        a = np.abs(v)
        return (np.where(np.isfinite(r), a, np.inf), np.maximum(a * (1.0 - 2.0 * U) - r, 0.0),
                a * (1.0 + 2.0 * U) + r)

    att_a, lo_a, hi_a = interval(va, ra)
    att_b, lo_b, hi_b = interval(vb, rb)
    bad = (lo_a > beta) | (hi_a < alpha) | (lo_b > beta) | (hi_b < alpha)
    ok = not bool(np.any(bad))
    if not ok:
        _warn_attainment("elementwise bounds", bad, f_hz)
    return GainBounds(
        gamma=float(gamma), alpha=alpha, beta=beta, du_alpha=du_a, du_beta=du_b,
        alpha_attained=att_a, beta_attained=att_b,
        alpha_gap=_rel_gap(alpha, att_a, True), beta_gap=_rel_gap(beta, att_b, False),
        attainment_ok=ok,
    )


def _sv_result(gamma, alpha, beta, du_a, du_b, Pa: Ball, Pb: Ball,
               f_hz) -> SingularValueBounds:
    ga, gb = _gain_interval(Pa), _gain_interval(Pb)
    bad = ((ga["smax_lo"] > beta) | (ga["smin_hi"] < alpha)
           | (gb["smax_lo"] > beta) | (gb["smin_hi"] < alpha))
    ok = not bool(np.any(bad))
    if not ok:
        _warn_attainment("singular-value bounds", bad, f_hz)
    return SingularValueBounds(
        gamma=float(gamma), alpha=alpha, beta=beta, du_alpha=du_a, du_beta=du_b,
        alpha_attained=ga["smin"], beta_attained=gb["smax"],
        alpha_gap=_rel_gap(alpha, ga["smin"], True), beta_gap=_rel_gap(beta, gb["smax"], False),
        attainment_ok=ok,
    )


# --- bounds of a general LFT ---------------------------------------------------------

def _stack_elements(lft: LFT) -> LFT:
    """All SISO element LFTs stacked along the frequency axis, order (i, j, line)."""
    p, m = lft.h22.shape[1:]
    parts = [lft.element(i, j) for i in range(p) for j in range(m)]
    return LFT(*(np.concatenate([getattr(e, n) for e in parts], 0)
                 for n in ("h11", "h12", "h21", "h22")),
               radius=np.concatenate([e.radius for e in parts], 0))


def _unstack(x: np.ndarray, p: int, m: int, nf: int) -> np.ndarray:
    """(i, j, line)-stacked array -> ``(nf, p, m, ...)``."""
    return np.moveaxis(x.reshape((p, m, nf) + x.shape[1:]), 2, 0)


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
        inv = lft.select(ok).inverse(0.0)
        sg = sup_gain(inv, gamma)
        alpha[ok] = _alpha_of(sg.beta)
        du[ok] = sg.du
    return alpha, du


def singular_value_bounds(
    lft: LFT, gamma: float, singular_tol: float = 1e-12
) -> SingularValueBounds:
    """Bounds ``alpha <= sigma_min(P)``, ``sigma_max(P) <= beta`` of the set at every line.

    Parameters
    ----------
    lft : LFT
        ``H^`` of the set (17), square ``H22``, with its error radii.
    gamma : float
        ``sigma_max(Du) <= gamma``.
    singular_tol : float
        ``H22`` with ``sigma_min <= singular_tol sigma_max`` counts as singular (alpha 0).

    Returns
    -------
    SingularValueBounds
        Bounds with attaining perturbations and the attainment check.

    Raises
    ------
    SingularH22Error
        ``H22`` is not square (Theorem 10 through Remark 13 needs it square).

    Notes
    -----
    Theorem 14 for ``beta`` (infinite when ``mu(gamma H11) >= 1``); Theorem 10 with
    Remark 13 for ``alpha`` via the generic inverse LFT :meth:`LFT.inverse` (0 where
    ``H22`` is singular). For a dual-Youla set, :func:`dual_youla_bounds` forms the inverse
    from the factors without cancellation and is preferred.
    """
    p, m = lft.h22.shape[1:]
    if p != m:
        raise SingularH22Error(
            f"singular_value_bounds: H22 is {p} x {m}; the lower bound (Theorem 10, Remark 13)"
            " needs a square system"
        )
    gamma = _check_gamma(gamma)
    up_ = sup_gain(lft, gamma)
    alpha, du_a = _inf_gain(lft, gamma, singular_tol)
    return _sv_result(gamma, alpha, up_.beta, du_a, up_.du, lft.evaluate_ball(du_a),
                      lft.evaluate_ball(up_.du), lft.f_hz)


def elementwise_bounds(lft: LFT, gamma: float, singular_tol: float = 1e-12) -> GainBounds:
    """Bounds ``alpha_ij <= |P_ij| <= beta_ij`` of every element of the set at every line.

    Parameters
    ----------
    lft : LFT
        ``H^`` of the set (17), with its error radii.
    gamma : float
        ``sigma_max(Du) <= gamma``.
    singular_tol : float
        ``|H22_ij| <= singular_tol max |H22|`` counts as zero (then ``alpha_ij = 0``).

    Returns
    -------
    GainBounds
        Bounds with attaining perturbations and the attainment check.

    Notes
    -----
    Corollary 15 for ``beta_ij`` and Corollary 11 (Remark 13) for ``alpha_ij``, each on
    the SISO LFT ``[H11, H12 u_j^T; u_i H21, u_i H22 u_j^T]`` of (22); the inverse of the
    element LFT is the generic one (:meth:`LFT.inverse`). For a dual-Youla set,
    :func:`dual_youla_bounds` forms it from the factors without cancellation.

    Examples
    --------
    >>> from rcrid_nodes.model_set import dual_youla_lft
    >>> b = elementwise_bounds(dual_youla_lft(3.0, 1.0, -2.5, 2.25), 0.1)
    >>> round(float(b.alpha[0, 0, 0]), 2), round(float(b.beta[0, 0, 0]), 2)
    (2.58, 3.7)
    """
    gamma = _check_gamma(gamma)
    nf = lft.nf
    p, m = lft.h22.shape[1:]
    k_out, k_in = lft.delta_shape
    st = _stack_elements(lft)
    up_ = sup_gain(st, gamma)
    # zero elements: scale the singularity test by the size of the whole H22 at that line
    ref = np.tile(sigma_max(lft.h22), p * m)
    alpha = np.zeros(st.nf)
    du_a = np.zeros((st.nf, k_out, k_in), complex)
    nz = np.flatnonzero(np.abs(st.h22[:, 0, 0]) > singular_tol * np.maximum(ref, 1e-300))
    if nz.size:
        a, d = _inf_gain(st.select(nz), gamma, 0.0)
        alpha[nz], du_a[nz] = a, d
    Pa, Pb = st.evaluate_ball(du_a), st.evaluate_ball(up_.du)

    def shape(x: np.ndarray) -> np.ndarray:
        return _unstack(x, p, m, nf)

    return _elementwise_result(gamma, shape(alpha), shape(up_.beta), shape(du_a),
                               shape(up_.du), shape(Pa.c[:, 0, 0]), shape(Pa.r),
                               shape(Pb.c[:, 0, 0]), shape(Pb.r), lft.f_hz)


# --- the dual-Youla set from its factors -------------------------------------------------

@dataclass(frozen=True)
class SetBounds:
    """Point bounds of a dual-Youla model set at frequency lines.

    Attributes
    ----------
    gamma : float
        ``||Du|| <= gamma``.
    f_hz : numpy.ndarray or None
        ``(nf,)`` lines.
    elementwise : GainBounds
        ``alpha_ij <= |P_ij| <= beta_ij`` (Corollaries 11, 15).
    singular_values : SingularValueBounds or None
        ``alpha <= sigma_min(P)``, ``sigma_max(P) <= beta`` (Theorems 10, 14); ``None``
        for a non-square plant.
    wellposed : numpy.ndarray
        ``(nf,)`` upper bound of ``gamma sigma_max(H11)`` (below 1: well-posed).
    """

    gamma: float
    f_hz: np.ndarray | None
    elementwise: GainBounds
    singular_values: SingularValueBounds | None
    wellposed: np.ndarray


@dataclass(frozen=True)
class _MarginData:
    """What the envelope margins need from the point computations (per line)."""

    eb: tuple[np.ndarray, ...]  # (beta_hat, s11, n12, n21), each (nf, p, m)
    ea: tuple[np.ndarray, ...]
    sb: tuple[np.ndarray, ...] | None  # each (nf,)
    sa: tuple[np.ndarray, ...] | None


def _margin_tuple(sg: SupGain, shape=None) -> tuple[np.ndarray, ...]:
    out = (sg.beta_hat, sg.s11, sg.n12, sg.n21)
    return out if shape is None else tuple(shape(x) for x in out)


def _tile(b: Ball, k: int) -> Ball:
    return Ball(np.tile(b.c, (k, 1, 1)), np.tile(b.r, k))


def _factor_plant(N: Ball, D: Ball, Nc: Ball, Dc: Ball, du: np.ndarray) -> Ball:
    """``P(du) = (N^ + Dc du)(D^ - Nc du)^-1`` (13) with its error radius."""
    d = Ball.exact(du)
    return (N + Dc @ d) @ (D - Nc @ d).inv()


def _element_inverse_stack(db, p: int, m: int) -> LFT:
    order = [(i, j) for i in range(p) for j in range(m)]
    blocks = []
    for k in range(4):
        blocks.append(Ball(np.concatenate([db.elements[ij][k].c for ij in order], 0),
                           np.concatenate([db.elements[ij][k].r for ij in order], 0)))
    return LFT.from_balls(blocks)


def _bounds_from_balls(N: Ball, D: Ball, Nc: Ball, Dc: Ball, gamma: float,
                       f_hz: np.ndarray | None, iterations: int = 90
                       ) -> tuple[SetBounds, _MarginData]:
    """Point bounds from factor balls (exact data or data with radii)."""
    nf = N.c.shape[0]
    p, m = N.c.shape[1:]
    square = p == m
    db = dual_youla_balls(N, D, Nc, Dc, inverse=square, elements=True)
    lft = LFT.from_balls(db.h, f_hz)

    def shape(x: np.ndarray) -> np.ndarray:
        return _unstack(x, p, m, nf)

    # elementwise (Corollaries 15 and 11)
    sg_eb = sup_gain(_stack_elements(lft), gamma, iterations)
    sg_ea = sup_gain(_element_inverse_stack(db, p, m), gamma, iterations)
    alpha_e = _alpha_of(sg_ea.beta)
    tiles = [_tile(b, p * m) for b in (N, D, Nc, Dc)]
    Pa = _factor_plant(*tiles, sg_ea.du)
    Pb = _factor_plant(*tiles, sg_eb.du)
    ii = np.repeat(np.repeat(np.arange(p), m), nf)
    jj = np.repeat(np.tile(np.arange(m), p), nf)
    rows = np.arange(nf * p * m)
    elem = _elementwise_result(
        gamma, shape(alpha_e), shape(sg_eb.beta), shape(sg_ea.du), shape(sg_eb.du),
        shape(Pa.c[rows, ii, jj]), shape(Pa.r), shape(Pb.c[rows, ii, jj]), shape(Pb.r), f_hz)
    # singular values (Theorems 14 and 10 via the inverse set)
    sg_sb = sup_gain(lft, gamma, iterations)
    sv = None
    sa = None
    if square:
        sg_sa = sup_gain(LFT.from_balls(db.hinv, f_hz), gamma, iterations)
        sv = _sv_result(gamma, _alpha_of(sg_sa.beta), sg_sb.beta, sg_sa.du, sg_sb.du,
                        _factor_plant(N, D, Nc, Dc, sg_sa.du),
                        _factor_plant(N, D, Nc, Dc, sg_sb.du), f_hz)
        sa = _margin_tuple(sg_sa)
    sb = SetBounds(gamma=float(gamma), f_hz=f_hz, elementwise=elem, singular_values=sv,
                   wellposed=sg_sb.wellposed)
    md = _MarginData(eb=_margin_tuple(sg_eb, shape), ea=_margin_tuple(sg_ea, shape),
                     sb=_margin_tuple(sg_sb), sa=sa)
    return sb, md


def dual_youla_bounds(
    N_hat: np.ndarray, D_hat: np.ndarray, Nc: np.ndarray, Dc: np.ndarray, gamma: float,
    f_hz: np.ndarray | None = None, iterations: int = 90,
) -> SetBounds:
    """Guaranteed gain bounds of the dual-Youla set (13) from factor responses.

    Parameters
    ----------
    N_hat, D_hat, Nc, Dc : numpy.ndarray
        Factor responses ``(nf, ny, nu)``, ``(nf, nu, nu)``, ``(nf, nu, ny)``,
        ``(nf, ny, ny)`` (scalars for a SISO line), taken as exact data.
    gamma : float
        ``sigma_max(Du) <= gamma``.
    f_hz : numpy.ndarray, optional
        Frequencies of the lines (for messages).
    iterations : int
        Golden-section reductions of each D-scale search.

    Returns
    -------
    SetBounds
        Elementwise and singular-value bounds with attaining perturbations, the
        attainment check, and the well-posedness bound.

    Notes
    -----
    Corollaries 11 and 15, Theorems 10 and 14. ``H^`` (17), the inverse-set LFT and the
    element inverse LFTs are formed from the factors in ball arithmetic
    (:func:`rcrid_nodes.model_set.dual_youla_balls`: no cancellation, every rounding
    error bounded), the bounds are verified and get the margin of their blocks' error
    (module docstring), and the attained gains are those of the plants
    ``(N^ + Dc Du)(D^ - Nc Du)^-1`` of the attaining perturbations, evaluated from the
    factors with an error bound.

    Examples
    --------
    >>> b = dual_youla_bounds(3.0, 1.0, -2.5, 2.25, 0.1)
    >>> round(float(b.elementwise.alpha[0, 0, 0]), 2), round(float(b.elementwise.beta[0, 0, 0]), 2)
    (2.58, 3.7)
    """
    gamma = _check_gamma(gamma)
    balls = _factor_balls(N_hat, D_hat, Nc, Dc)
    if f_hz is not None:
        f_hz = np.atleast_1d(np.asarray(f_hz, float))
    return _bounds_from_balls(*balls, gamma, f_hz, iterations)[0]


# --- bounds valid on frequency intervals -----------------------------------------------

@dataclass(frozen=True)
class ModelSetBounds:
    """Gain bounds of the set at grid lines and envelopes valid on every grid interval.

    Attributes
    ----------
    gamma : float
        ``||Du||_inf <= gamma``.
    f_hz : numpy.ndarray
        ``(nf,)`` the (refined) grid, increasing.
    points : SetBounds
        Point bounds at ``f_hz`` (exact transfer functions of the factor realisations,
        evaluation error included).
    beta_env, alpha_env : numpy.ndarray
        ``(nf - 1, p, m)``: for every ``f`` in ``[f_k, f_k+1]`` and every plant of the set,
        ``alpha_env[k] <= |P_ij(f)| <= beta_env[k]``.
    beta_sv_env, alpha_sv_env : numpy.ndarray
        ``(nf - 1,)`` the same for ``sigma_max`` and ``sigma_min`` (``None`` entries for a
        non-square plant are all-NaN arrays).
    wellposed_env : numpy.ndarray
        ``(nf - 1,)`` upper bound of ``gamma sigma_max(H11(f))`` over each interval.
    excess : numpy.ndarray
        ``(nf - 1,)`` largest relative excess of the interval's informative envelopes
        over its endpoint bounds (``beta_env / max(beta_k, beta_k+1) - 1``,
        ``1 - alpha_env / min(alpha_k, alpha_k+1)``; 0 where the endpoint bound is
        infinite / 0 or the bound is not informative (``informative_margin``), ``inf``
        where the envelope is infinite / 0 but the endpoints not).
    n_start, n_added : int
        Grid points given and added by refinement.
    rtol : float
        Refinement target for ``excess``.
    worst_excess : float
        Largest finite ``excess`` after refinement.
    worst_excess_all : float
        The same over all bounds, the non-informative ones included (next to the
        boundary of well-posedness the envelopes are valid but not refined).
    n_unresolved : int
        Intervals whose ``excess`` is still above ``rtol`` (cap reached, or too narrow
        to split).
    capped : bool
        Refinement stopped at ``max_points`` (or ``max_rounds``) with intervals still
        above ``rtol``.
    rounds : int
        Refinement rounds run.
    wall_time : float
        Seconds spent.
    """

    gamma: float
    f_hz: np.ndarray
    points: SetBounds
    beta_env: np.ndarray
    alpha_env: np.ndarray
    beta_sv_env: np.ndarray
    alpha_sv_env: np.ndarray
    wellposed_env: np.ndarray
    excess: np.ndarray
    n_start: int
    n_added: int
    rtol: float
    worst_excess: float
    worst_excess_all: float
    n_unresolved: int
    capped: bool
    rounds: int
    wall_time: float

    def interval_of(self, f_hz: np.ndarray) -> np.ndarray:
        """Index ``k`` of the interval ``[f_k, f_k+1]`` holding each frequency.

        Raises
        ------
        ModelSetError
            A frequency outside the grid.
        """
        f = np.atleast_1d(np.asarray(f_hz, float))
        if np.any(f < self.f_hz[0]) or np.any(f > self.f_hz[-1]):
            raise ModelSetError(
                f"interval_of: frequencies must lie in [{self.f_hz[0]:g}, {self.f_hz[-1]:g}] Hz")
        return np.clip(np.searchsorted(self.f_hz, f, side="right") - 1, 0, self.f_hz.size - 2)


class _FactorSystems:
    """The four factor realisations prepared for values and variation bounds."""

    def __init__(self, N_hat, D_hat, Nc, Dc) -> None:
        systems = {"N_hat": N_hat, "D_hat": D_hat, "Nc": Nc, "Dc": Dc}
        for name, s in systems.items():
            if not isinstance(s, control.StateSpace) or not control.isdtime(s, strict=True):
                raise ModelSetError(f"model_set_bounds: {name} must be a discrete-time "
                                    f"control.StateSpace")
        dts = {float(s.dt) for s in systems.values()}
        if len(dts) != 1:
            raise ModelSetError(f"model_set_bounds: the factors have different dt {sorted(dts)}")
        self.dt = dts.pop()
        ny, nu = N_hat.noutputs, N_hat.ninputs
        want = {"N_hat": (ny, nu), "D_hat": (nu, nu), "Nc": (nu, ny), "Dc": (ny, ny)}
        for name, s in systems.items():
            if (s.noutputs, s.ninputs) != want[name]:
                raise ShapeMismatchError(
                    f"model_set_bounds: {name} is {s.noutputs} x {s.ninputs}, needs "
                    f"{want[name][0]} x {want[name][1]} to match N_hat {ny} x {nu}")
        self.shape = (ny, nu)
        self.parts = []  # (ModalBounds, [factor index per row block])
        for (a, an), (b, bn), ia, ib in (((N_hat, "N_hat"), (D_hat, "D_hat"), 0, 1),
                                         ((Nc, "Nc"), (Dc, "Dc"), 2, 3)):
            if _same_states(a, b):
                joint = control.ss(a.A, a.B, np.vstack([a.C, b.C]), np.vstack([a.D, b.D]),
                                   a.dt)
                pa = a.noutputs
                mb = ModalBounds.from_statespace(
                    joint, [slice(0, pa), slice(pa, pa + b.noutputs)], f"[{an}; {bn}]")
                self.parts.append((mb, [ia, ib]))
            else:
                self.parts.append((ModalBounds.from_statespace(a, None, an), [ia]))
                self.parts.append((ModalBounds.from_statespace(b, None, bn), [ib]))

    def evaluate(self, f: np.ndarray):
        z, zerr = unit_circle_points(f, self.dt)
        out = [None] * 4
        for mb, idx in self.parts:
            for k, pd in zip(idx, mb.evaluate(z, zerr), strict=True):
                out[k] = pd
        return out, zerr


def _same_states(a: control.StateSpace, b: control.StateSpace) -> bool:
    return all(np.array_equal(np.asarray(getattr(a, k)), np.asarray(getattr(b, k)))
               for k in "AB")


def _take(obj, idx: np.ndarray, n: int):
    """Index every per-line array (first axis ``n``) of nested dataclasses / tuples."""
    if isinstance(obj, np.ndarray):
        return obj[idx] if obj.ndim and obj.shape[0] == n else obj
    if isinstance(obj, (tuple, list)):
        return type(obj)(_take(o, idx, n) for o in obj)
    if hasattr(obj, "__dataclass_fields__"):
        return type(obj)(**{f.name: _take(getattr(obj, f.name), idx, n) for f in fields(obj)})
    return obj


def _cat(objs: list, ns: list[int]):
    """Concatenate per-line arrays of equally structured nested dataclasses / tuples."""
    first = objs[0]
    if isinstance(first, np.ndarray):
        if first.ndim and first.shape[0] == ns[0]:
            return np.concatenate(objs, 0)
        return first
    if isinstance(first, (tuple, list)):
        return type(first)(_cat([o[k] for o in objs], ns) for k in range(len(first)))
    if isinstance(first, bool):
        return all(objs)
    if first is None:
        return None
    if hasattr(first, "__dataclass_fields__"):
        return type(first)(**{f.name: _cat([getattr(o, f.name) for o in objs], ns)
                              for f in fields(first)})
    return first


def _pd_take(pd, idx):
    n = pd.m1.shape[0]
    return _take(pd, idx, n)


def _envelopes(f: np.ndarray, dt: float, pds: list, zerr: np.ndarray, md: _MarginData,
               gamma: float, p: int, m: int, K: np.ndarray | None = None
               ) -> dict[str, np.ndarray]:
    """Envelopes over every interval ``[f_k, f_k+1]`` (bounds valid for all ``f`` in it).

    Each interval is split at its midpoint; the half next to ``f_k`` lies in
    ``|z - z_k| <= 2 sin(h / 4) <= h / 2`` (``h`` its angular width) around the computed
    ``z_k``, plus the rounding ``zerr`` of ``z_k``. On that disc every factor is a
    first-order Taylor model (value, exact derivative, second-order remainder:
    :class:`rcrid_nodes.lti_bounds.ModalBounds`); ``H`` and the inverse LFTs formed from
    them in Taylor-model arithmetic (:class:`rcrid_nodes.matrix_balls.TaylorBall`: the
    derivative by the chain rule, so variations that cancel between factors cancel)
    enclose every ``H(z)`` there within ``eps ||H'|| + remainder`` of ``H(z_k)``, and the
    margin of the point bound for those radii (module docstring, step 3) bounds the gains
    on the half interval. The interval's envelope is the worse of its two halves.
    """
    K = np.arange(f.size - 1) if K is None else np.asarray(K)
    n1 = K.size
    half = up(np.pi * (f[K + 1] - f[K]) * dt, 8.0)  # h / 2, h = 2 pi df dt
    idx = np.concatenate([K, K + 1])
    eps = np.concatenate([half + zerr[K], half + zerr[K + 1]])
    balls = [_pd_take(pd, idx).taylor(eps) for pd in pds]
    square = md.sa is not None
    db = dual_youla_balls(*balls, inverse=square, elements=True)
    rad_h = np.stack([b.r for b in db.h], 1)

    def take(t):
        return tuple(x[idx] for x in t)

    sb = take(md.sb)
    beta_sv = _margin(*sb, gamma, rad_h)
    wp = gamma * (sb[1] + rad_h[:, 0]) * (1.0 + 4.0 * U)
    eb, ea = take(md.eb), take(md.ea)
    be = np.empty((2 * n1, p, m))
    ae = np.empty((2 * n1, p, m))
    h11, h12, h21, h22 = db.h
    for i in range(p):
        for j in range(m):
            # the element LFT's own blocks: the derivative part of the radius is the
            # sub-block's (small off-diagonal elements vary little)
            rad_ij = np.stack([h11.r, h12.cols(j).r, h21.rows(i).r, h22.entry(i, j).r], 1)
            be[:, i, j] = _margin(*(x[:, i, j] for x in eb), gamma, rad_ij)
            rad_e = np.stack([b.r for b in db.elements[(i, j)]], 1)
            ae[:, i, j] = _alpha_of(_margin(*(x[:, i, j] for x in ea), gamma, rad_e))
    if square:
        rad_i = np.stack([b.r for b in db.hinv], 1)
        alpha_sv = _alpha_of(_margin(*take(md.sa), gamma, rad_i))
    else:
        alpha_sv = np.full(2 * n1, np.nan)
    return {
        "beta_env": np.maximum(be[:n1], be[n1:]),
        "alpha_env": np.minimum(ae[:n1], ae[n1:]),
        "beta_sv_env": np.maximum(beta_sv[:n1], beta_sv[n1:]),
        "alpha_sv_env": np.minimum(alpha_sv[:n1], alpha_sv[n1:]),
        "wellposed_env": np.maximum(wp[:n1], wp[n1:]),
    }


def _excess(points: SetBounds, env: dict[str, np.ndarray], md: _MarginData, gamma: float,
            margin: float | None) -> np.ndarray:
    """Relative excess of each interval's envelopes over its endpoint bounds.

    Only informative bounds count: those whose LFT (``H`` for beta, the inverse LFT for
    alpha) has ``gamma sigma_max(H11) <= 1 - margin`` at both endpoints. Next to the
    boundary of well-posedness beta tends to infinity (alpha to 0) and a relative
    tolerance cannot be met there; the set is not informative there either. ``margin``
    ``None``: every bound counts.
    """
    lim = np.inf if margin is None else 1.0 - margin

    def informative(s11):
        w = gamma * s11 <= lim
        return w[:-1] & w[1:]

    def upper(pt, en, inf_):
        ref = np.maximum(pt[:-1], pt[1:])
        with np.errstate(divide="ignore", invalid="ignore"):
            ex = np.where(np.isfinite(en), en / ref - 1.0, np.inf)
        return np.where(inf_ & np.isfinite(ref) & (ref > 0), ex, 0.0)

    def lower(pt, en, inf_):
        ref = np.minimum(pt[:-1], pt[1:])
        with np.errstate(divide="ignore", invalid="ignore"):
            ex = np.where(en > 0, 1.0 - en / ref, np.inf)
        return np.where(inf_ & (ref > 0), ex, 0.0)

    e = points.elementwise
    n1 = e.beta.shape[0] - 1
    ih = informative(md.sb[1])
    ie = informative(md.ea[1])
    parts = [upper(e.beta, env["beta_env"], ih[:, None, None]).reshape(n1, -1),
             lower(e.alpha, env["alpha_env"], ie).reshape(n1, -1)]
    if points.singular_values is not None:
        sv = points.singular_values
        parts += [upper(sv.beta, env["beta_sv_env"], ih)[:, None],
                  lower(sv.alpha, env["alpha_sv_env"], informative(md.sa[1]))[:, None]]
    return np.max(np.concatenate(parts, 1), axis=1)


def model_set_bounds(
    N_hat: control.StateSpace, D_hat: control.StateSpace, Nc: control.StateSpace,
    Dc: control.StateSpace, gamma: float, f_grid: np.ndarray, rtol: float = 1e-3,
    max_points: int = 100_000, max_rounds: int = 40, min_rel_width: float = 1e-9,
    informative_margin: float = 0.1, iterations: int = 60, parallel: str | None = None,
) -> ModelSetBounds:
    """Gain bounds of the dual-Youla set valid on the whole frequency axis (Section IV).

    Parameters
    ----------
    N_hat, D_hat, Nc, Dc : control.StateSpace
        Stable discrete-time factors of the nominal model (12) and of Cexp (14), the same
        ``dt``; their transfer functions are the exact data.
    gamma : float
        ``||Du||_inf <= gamma``.
    f_grid : numpy.ndarray
        Start grid [Hz] (sorted and made unique), inside ``(0, 1 / (2 dt))``.
    rtol : float
        Intervals whose envelope exceeds the endpoint bounds by more than ``rtol``
        (relative) are bisected.
    max_points : int
        Cap on the grid size.
    max_rounds : int
        Cap on the refinement rounds.
    min_rel_width : float
        Intervals narrower than ``min_rel_width f`` are not bisected.
    informative_margin : float
        A bound drives refinement only where its LFT has
        ``gamma sigma_max(H11) <= 1 - informative_margin`` at both interval ends (beta:
        ``H``; alpha: the inverse LFT). Closer to ill-posedness beta tends to infinity
        (alpha to 0): the envelopes stay valid there but are not refined.
    iterations : int
        Golden-section reductions of each D-scale search (60 narrow the log-scale
        bracket to ``1e-11``; the bound is valid for any scale).
    parallel : {"processes", "threads"} or None
        ``None`` (default): one pass over the whole grid. Otherwise the start grid is cut
        at its middle line and the two halves are refined side by side
        (:func:`rcrid_nodes.side_by_side.side_by_side`), then joined. Refinement is local
        to each interval, so the joined grid, bounds and envelopes are those of one pass,
        except when a cap is reached: then each half has its share of ``max_points``
        (in proportion to its start lines) and its own ``max_rounds``.

    Returns
    -------
    ModelSetBounds
        Point bounds on the refined grid, envelopes on its intervals, refinement report.

    Raises
    ------
    ModelSetError
        Factors not discrete, different ``dt``, unstable, or a grid outside
        ``(0, Nyquist)``.
    ShapeMismatchError
        Factor sizes that do not fit.

    Notes
    -----
    Corollaries 11, 15 and Theorems 10, 14 at the grid lines (:func:`dual_youla_bounds`
    with the factor values and their evaluation error bounds), and on every interval the
    envelopes of :func:`_envelopes`: the factors' variation over each half interval
    (first-order term from the actual derivative, second-order remainder from the modal
    form, :mod:`rcrid_nodes.lti_bounds`) becomes a radius of the blocks of ``H`` and of
    the inverse LFTs, and the margin of step 3 (module docstring) turns it into a bound of
    the gains over the interval. Where the excess over the endpoint bounds is above
    ``rtol`` (near lightly damped poles of ``H``: fast variation) the interval is bisected,
    largest excess first, until none is or a cap is reached.
    """
    t0 = time.perf_counter()
    gamma = _check_gamma(gamma)
    systems = _FactorSystems(N_hat, D_hat, Nc, Dc)
    f = np.unique(np.asarray(f_grid, dtype=float))
    nyq = 0.5 / systems.dt
    if f.size < 2 or f[0] <= 0 or f[-1] >= nyq:
        raise ModelSetError(f"model_set_bounds: need a grid of >= 2 frequencies inside "
                            f"(0, {nyq:g}) Hz, got {f.size} in [{f.min():g}, {f.max():g}]")
    if not 0 < rtol:
        raise ModelSetError(f"model_set_bounds: rtol must be > 0, got {rtol}")
    opts = (rtol, max_rounds, min_rel_width, informative_margin, iterations)
    if parallel is None or f.size < 4:
        return _refined_bounds(systems, gamma, f, max_points, *opts, t0)
    from rcrid_nodes.side_by_side import side_by_side

    k = f.size // 2  # the halves share the line f[k]; each gets its share of the cap
    cap_lo = max(2, round(max_points * (k + 1) / (f.size + 1)))
    cap_hi = max(2, max_points + 1 - cap_lo)
    lo, hi = side_by_side([
        lambda: _refined_bounds(systems, gamma, f[:k + 1], cap_lo, *opts, t0),
        lambda: _refined_bounds(systems, gamma, f[k:], cap_hi, *opts, t0)], parallel)
    return _joined(lo, hi, time.perf_counter() - t0)


def _joined(lo: ModelSetBounds, hi: ModelSetBounds, wall_time: float) -> ModelSetBounds:
    """The bounds of two adjacent grids that share their boundary line, as one grid."""
    n_lo, n_hi = lo.f_hz.size, hi.f_hz.size
    rest = np.arange(1, n_hi)

    def lines(a, b):  # per-line arrays: the boundary line once
        return _cat([a, _take(b, rest, n_hi)], [n_lo, n_hi - 1])

    per_interval = {name: np.concatenate([getattr(lo, name), getattr(hi, name)], 0)
                    for name in ("beta_env", "alpha_env", "beta_sv_env", "alpha_sv_env",
                                 "wellposed_env", "excess")}
    return ModelSetBounds(
        gamma=lo.gamma, f_hz=lines(lo.f_hz, hi.f_hz), points=lines(lo.points, hi.points),
        **per_interval,
        n_start=lo.n_start + hi.n_start - 1, n_added=lo.n_added + hi.n_added, rtol=lo.rtol,
        worst_excess=max(lo.worst_excess, hi.worst_excess),
        worst_excess_all=max(lo.worst_excess_all, hi.worst_excess_all),
        n_unresolved=lo.n_unresolved + hi.n_unresolved, capped=lo.capped or hi.capped,
        rounds=max(lo.rounds, hi.rounds), wall_time=float(wall_time),
    )


def _refined_bounds(systems: _FactorSystems, gamma: float, f: np.ndarray, max_points: int,
                    rtol: float, max_rounds: int, min_rel_width: float,
                    informative_margin: float, iterations: int, t0: float) -> ModelSetBounds:
    """:func:`model_set_bounds` on the sorted grid ``f`` in one pass."""
    p, m = systems.shape

    def evaluate(fs: np.ndarray):
        pds, zerr = systems.evaluate(fs)
        sb, md = _bounds_from_balls(*(pd.value for pd in pds), gamma, fs, iterations)
        return pds, zerr, sb, md

    n_start = f.size
    state = evaluate(f)
    rounds = 0
    capped = False
    env = _envelopes(f, systems.dt, state[0], state[1], state[3], gamma, p, m)
    while True:
        pds, zerr, sb, md = state
        ex = _excess(sb, env, md, gamma, informative_margin)
        splittable = (f[1:] - f[:-1]) > min_rel_width * f[1:]
        flag = np.flatnonzero((ex > rtol) & splittable)
        budget = max_points - f.size
        if flag.size == 0:
            break
        if budget <= 0 or rounds >= max_rounds:
            capped = True
            break
        if flag.size > budget:
            flag = flag[np.argsort(-ex[flag], kind="stable")[:budget]]
            flag.sort()
        f_new = 0.5 * (f[flag] + f[flag + 1])
        f_new = f_new[(f_new > f[flag]) & (f_new < f[flag + 1])]
        if f_new.size == 0:
            break
        new = evaluate(f_new)
        n_old, n_new = f.size, f_new.size
        f_all = np.concatenate([f, f_new])
        order = np.argsort(f_all, kind="stable")
        state = tuple(_take(_cat([a, b], [n_old, n_new]), order, n_old + n_new)
                      for a, b in zip(state, new, strict=True))
        f = f_all[order]
        # envelopes: intervals between two old points that were not split keep theirs
        pos = np.empty(order.size, int)
        pos[order] = np.arange(order.size)
        po = pos[:n_old]
        kept = np.flatnonzero(po[1:] == po[:-1] + 1)
        fresh = np.ones(f.size - 1, bool)
        fresh[po[kept]] = False
        K = np.flatnonzero(fresh)
        env_k = _envelopes(f, systems.dt, state[0], state[1], state[3], gamma, p, m, K)
        env_new = {}
        for key, old_v in env.items():
            v = np.empty((f.size - 1,) + old_v.shape[1:], old_v.dtype)
            v[po[kept]] = old_v[kept]
            v[K] = env_k[key]
            env_new[key] = v
        env = env_new
        rounds += 1
    finite = ex[np.isfinite(ex)]
    ex_all = _excess(state[2], env, state[3], gamma, None)
    fin_all = ex_all[np.isfinite(ex_all)]
    sbp = state[2]
    nan_sv = np.full(f.size - 1, np.nan)
    return ModelSetBounds(
        gamma=gamma, f_hz=f, points=sbp,
        beta_env=env["beta_env"], alpha_env=env["alpha_env"],
        beta_sv_env=env["beta_sv_env"] if sbp.singular_values is not None else nan_sv,
        alpha_sv_env=env["alpha_sv_env"] if sbp.singular_values is not None else nan_sv,
        wellposed_env=env["wellposed_env"], excess=ex, n_start=int(n_start),
        n_added=int(f.size - n_start), rtol=float(rtol),
        worst_excess=float(finite.max()) if finite.size else 0.0,
        worst_excess_all=float(fin_all.max()) if fin_all.size else 0.0,
        n_unresolved=int(np.sum(ex > rtol)), capped=bool(capped),
        rounds=int(rounds), wall_time=float(time.perf_counter() - t0),
    )


# --- Table I ---------------------------------------------------------------------------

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
        ``N^ = 3``, ``D^ = 1``, ``Nc = -5/2``, ``Dc = 9/4`` through
        :func:`dual_youla_bounds` (guaranteed bounds).

    Examples
    --------
    >>> [(r.gamma, round(r.alpha, 2), round(r.beta, 2)) for r in table1()]
    [(0.1, 2.58, 3.7), (0.4, 1.95, inf), (1.0, 0.5, inf)]
    """
    rows = []
    for g in gammas:
        b = dual_youla_bounds(**TABLE1_FACTORS, gamma=g).elementwise
        rows.append(Table1Row(
            gamma=float(g), alpha=float(b.alpha[0, 0, 0]), beta=float(b.beta[0, 0, 0]),
            du_alpha=complex(b.du_alpha[0, 0, 0, 0, 0]), du_beta=complex(b.du_beta[0, 0, 0, 0, 0]),
        ))
    return rows
