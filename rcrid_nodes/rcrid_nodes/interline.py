"""Between the validation lines: local rational models of the perturbation ``Du``.

The model set's guarantee is ``||Du||_inf <= gamma`` on the whole unit circle (Theorem 6,
eq. (13)), but validation experiments measure ``Du`` only at their lines. With lightly
damped modes whose frequency moves between operating conditions, ``sigma_max(Du)`` peaks
between the lines. This module estimates ``Du`` between the lines with the local rational
method (LRM; McKelvey and Guerin, 2012; used for H-infinity norm estimation of lightly
damped systems by Geerardyn, Oomen and Schoukens, 2014-2015): around every interval
between two neighbouring lines, a rational function of the local frequency

    ``Du(theta) ~ N(t) / d(t)``,  ``t = (theta - theta_mid) / s``,

(``N`` a matrix polynomial of degree ``deg_num``, ``d`` a scalar polynomial of degree
``deg_den`` with ``d(0) = 1``) is fitted to the ``2 R`` nearest lines by linear least
squares (Levy) refined by Sanathanan-Koerner reweighting, and evaluated on a fine grid
inside the interval. ``deg_den = 2`` holds two poles near the interval: the shifted true
resonance and the nominal model's one, whose difference ``Du`` is.

For a fixed denominator the prediction is linear in the line estimates,
``Du_hat(theta) = sum_j c_j(theta) Du_j``, so its covariance is
``sum_j |c_j|^2 cov_j`` (lines are independent for periodic excitation).

Whether the lines resolve ``Du`` is checked by leave-one-out cross-validation: every line
is predicted from its ``2 R`` neighbours without it; a prediction error beyond its noise
radius marks the line's neighbourhood as unresolved, and the part of the error the noise
does not explain is carried into the bound as a bias allowance.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rcrid_nodes.errors import ParameterError

__all__ = [
    "MODEL_DEGREES",
    "LocalModels",
    "LocalRationalFit",
    "cross_validate",
    "interval_windows",
    "local_rational_fit",
    "select_local_models",
]


def _herm(X: np.ndarray) -> np.ndarray:
    return np.conj(np.swapaxes(X, -1, -2))


def interval_windows(n: int, R: int) -> np.ndarray:
    """Indices ``(n - 1, 2 R)`` of the ``2 R`` lines around each interval ``[j, j + 1]``.

    The window is ``j - R + 1 .. j + R``, shifted inwards at both ends so it always holds
    ``2 R`` distinct lines (``n >= 2 R`` required).
    """
    if n < 2 * R:
        raise ParameterError(f"interval_windows: need at least {2 * R} lines, got {n}")
    start = np.clip(np.arange(n - 1) - R + 1, 0, n - 2 * R)
    return start[:, None] + np.arange(2 * R)[None, :]


def _loo_windows(n: int, R: int) -> np.ndarray:
    """Indices ``(n, 2 R)`` of the ``2 R`` nearest lines of each line, the line itself left out."""
    if n < 2 * R + 1:
        raise ParameterError(f"cross_validate: need at least {2 * R + 1} lines, got {n}")
    start = np.clip(np.arange(n) - R, 0, n - 2 * R - 1)
    full = start[:, None] + np.arange(2 * R + 1)[None, :]  # 2R + 1 lines containing j
    keep = full != np.arange(n)[:, None]
    return full[keep].reshape(n, 2 * R)


@dataclass(frozen=True)
class LocalModels:
    """Local rational models ``N(t) / d(t)``, one per window of lines.

    ``t = (theta - mid) / scale``; ``N(t) = sum_k num[:, k] t^k`` (``q`` entries),
    ``d(t) = 1 + sum_l den[l - 1] t^l``. The prediction at ``theta`` is linear in the
    window's data, ``values = sum_j c_j(theta) X_j`` with
    ``c(theta) = v(t)^T gain / d(t)`` (``v`` the powers of ``t``).

    Attributes
    ----------
    mid, scale : numpy.ndarray
        ``(m,)`` centre and half width of each window [rad/sample].
    num : numpy.ndarray
        ``(m, dn + 1, q)`` numerator coefficients (zero rows above a window's degree).
    den : numpy.ndarray
        ``(m, dd)`` denominator coefficients ``b_1 .. b_dd`` (zero above its degree).
    gain : numpy.ndarray
        ``(m, dn + 1, W)``: ``num = gain @ X[window]`` (for the noise propagation).
    windows : numpy.ndarray
        ``(m, W)`` line indices of each window.
    poles : numpy.ndarray
        ``(m, dd)`` local poles as complex angles ``theta_p`` (``nan`` padding):
        ``z_p = exp(j theta_p)``, so ``Im(theta_p) = -ln |z_p|`` (``> 0``: stable side).
    residual : numpy.ndarray
        ``(m,)`` weighted root-mean-square fit residual on the window (noise units).
    data : numpy.ndarray
        ``(n, q)`` the line data the windows index.
    """

    mid: np.ndarray
    scale: np.ndarray
    num: np.ndarray
    den: np.ndarray
    gain: np.ndarray
    windows: np.ndarray
    poles: np.ndarray
    residual: np.ndarray
    data: np.ndarray

    def evaluate(self, targets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Predictions ``(m, k, q)`` at angles ``targets`` ``(m, k)`` and their weights ``(m, k, W)``."""
        tt = (np.asarray(targets, float) - self.mid[:, None]) / self.scale[:, None]
        dn, dd = self.num.shape[1] - 1, self.den.shape[1]
        powers = _vander(tt, max(dn, dd))  # the same powers for numerator and denominator
        Vt = np.ascontiguousarray(powers[..., : dn + 1])
        dt = 1.0 + _weighted_powers(powers[..., 1 : dd + 1], self.den[:, None, :])
        c = (Vt @ self.gain) / dt[..., None]
        return c @ self.data[self.windows], c

    def select(self, rows: np.ndarray) -> LocalModels:
        """The models of some windows."""
        return LocalModels(self.mid[rows], self.scale[rows], self.num[rows], self.den[rows],
                           self.gain[rows], self.windows[rows], self.poles[rows],
                           self.residual[rows], self.data)


@dataclass(frozen=True)
class LocalRationalFit:
    """Local rational models fitted on windows of lines, evaluated at target angles.

    Attributes
    ----------
    theta : numpy.ndarray
        ``(m, k)`` target angles [rad/sample] per window (``k`` targets each).
    values : numpy.ndarray
        ``(m, k, q)`` predicted ``vec(Du)`` at the targets.
    weights : numpy.ndarray
        ``(m, k, W)`` linear weights ``c_j`` of the prediction on the window's lines.
    windows : numpy.ndarray
        ``(m, W)`` line indices of each window.
    poles : numpy.ndarray
        ``(m, deg_den)`` local poles as complex angles ``theta_p`` (see
        :class:`LocalModels`).
    residual : numpy.ndarray
        ``(m,)`` weighted root-mean-square fit residual on the window (noise units).
    models : LocalModels
        The models themselves (evaluate them anywhere).
    """

    theta: np.ndarray
    values: np.ndarray
    weights: np.ndarray
    windows: np.ndarray
    poles: np.ndarray
    residual: np.ndarray
    models: LocalModels


def _roots(b: np.ndarray) -> np.ndarray:
    """Roots ``(m, deg)`` of ``d(t) = 1 + b_1 t + ... + b_deg t^deg`` (nan where degenerate)."""
    m, deg = b.shape
    if deg == 1:
        with np.errstate(divide="ignore", invalid="ignore"):
            return -1.0 / b
    if deg == 2:
        b1, b2 = b[:, 0], b[:, 1]
        disc = np.sqrt(b1 * b1 - 4.0 * b2 + 0j)
        # roots of b2 t^2 + b1 t + 1: 2 / (-b1 -+ disc) (stable for small b2)
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.stack([2.0 / (-b1 - disc), 2.0 / (-b1 + disc)], axis=1)
    out = np.full((m, deg), np.nan + 0j)
    for i in range(m):
        r = np.roots(np.concatenate([b[i, ::-1], [1.0]]))
        out[i, : r.size] = r
    return out


def _vander(t: np.ndarray, deg: int) -> np.ndarray:
    """Powers ``t^0 .. t^deg`` along a new last axis (repeated products, not ``pow``)."""
    out = np.empty(t.shape + (deg + 1,), dtype=np.result_type(t, float))
    out[..., 0] = 1.0
    if deg >= 1:
        out[..., 1] = t
    for k in range(2, deg + 1):
        np.multiply(out[..., k - 1], t, out=out[..., k])
    return out


def _least_squares(A: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Minimum-norm least-squares solutions ``pinv(A_i) y_i`` of a stack ``(m, N, k)``.

    One or two columns (the local denominators' degrees) by Gram-Schmidt in closed form
    (a QR factorisation, as accurate as the SVD up to a few roundings times the column
    condition number); for a rank-deficient stack (zero or parallel columns) the
    minimum-norm solution, as the pseudo-inverse gives. More columns go to
    ``numpy.linalg.pinv``.
    """
    k = A.shape[-1]
    if k > 2:
        return (np.linalg.pinv(A) @ y[..., None])[..., 0]

    def dot(u: np.ndarray, v: np.ndarray) -> np.ndarray:
        return np.sum(np.conj(u) * v, axis=-1)

    def sq(u: np.ndarray) -> np.ndarray:
        return np.sum(u.real**2 + u.imag**2, axis=-1)

    a1 = A[..., 0]
    n1 = sq(a1)
    safe1 = np.where(n1 > 0, n1, 1.0)
    c1 = np.where(n1 > 0, dot(a1, y) / safe1, 0.0)
    if k == 1:
        return c1[..., None]
    a2 = A[..., 1]
    r12 = np.where(n1 > 0, dot(a1, a2) / safe1, 0.0)  # a2 = r12 a1 + a2p, a2p orthogonal to a1
    a2p = a2 - r12[..., None] * a1
    n2 = sq(a2p)
    # rank one (the second column a multiple of the first, or zero): pseudo-inverse cut-off
    full = n2 > (1e-15 ** 2) * np.maximum(n1, sq(a2))
    y1 = y - c1[..., None] * a1  # modified Gram-Schmidt: project y before the second column
    b2 = np.where(full, dot(a2p, y1) / np.where(full, n2, 1.0), 0.0)
    b1 = c1 - r12 * b2
    # rank one: A = a1 [1, r12], the minimum-norm solution c1 [1, conj(r12)] / (1 + |r12|^2)
    s = c1 / (1.0 + (r12.real**2 + r12.imag**2))
    b1 = np.where(full, b1, s)
    b2 = np.where(full, b2, np.conj(r12) * s)
    return np.stack([b1, b2], axis=-1)


def _weighted_powers(powers: np.ndarray, coef: np.ndarray) -> np.ndarray:
    """``sum_l powers[..., l] coef[..., l]`` (few terms: explicit sums, no einsum call)."""
    if powers.shape[-1] == 0:
        return np.zeros(np.broadcast_shapes(powers.shape[:-1], coef.shape[:-1]),
                        np.result_type(powers, coef))
    acc = powers[..., 0] * coef[..., 0]
    for k in range(1, powers.shape[-1]):
        acc = acc + powers[..., k] * coef[..., k]
    return acc


def local_rational_fit(
    theta: np.ndarray,
    X: np.ndarray,
    line_weight: np.ndarray,
    windows: np.ndarray,
    targets: np.ndarray,
    deg_num: int = 2,
    deg_den: int = 2,
    sk_iterations: int = 3,
) -> LocalRationalFit:
    """Fit ``N(t) / d(t)`` on every window and evaluate it at the window's targets.

    Parameters
    ----------
    theta : numpy.ndarray
        ``(n,)`` line angles ``2 pi f Ts`` [rad/sample].
    X : numpy.ndarray
        ``(n, q)`` complex data per line (``vec(Du)``).
    line_weight : numpy.ndarray
        ``(n,)`` positive weight per line (inverse noise standard deviation).
    windows : numpy.ndarray
        ``(m, W)`` line indices per window (:func:`interval_windows`).
    targets : numpy.ndarray
        ``(m, k)`` angles at which each window's model is evaluated.
    deg_num, deg_den : int
        Degrees of the numerator (matrix) and denominator (scalar) polynomials.
    sk_iterations : int
        Sanathanan-Koerner reweighting steps after the Levy start.

    Returns
    -------
    LocalRationalFit
        Predictions, their linear weights on the lines, local poles, residuals.

    Notes
    -----
    For a fixed denominator ``d`` the numerator of entry ``e`` is the weighted least
    squares solution ``n_e = (S V)^+ S (d .* x_e)`` (``V`` the Vandermonde matrix of the
    window, ``S`` the line weights), so eliminating it leaves a small least squares
    problem in the denominator coefficients ``b`` (variable projection): with
    ``P = I - Q Q^H`` (``Q`` an orthonormal basis of ``S V``),
    ``min_b sum_e || P S (x_e + sum_l b_l t^l .* x_e) ||``. Sanathanan-Koerner divides the
    line weights by ``|d_prev(t_j)|`` and repeats.
    """
    theta = np.asarray(theta, float)
    X = np.asarray(X, complex)
    m, W = windows.shape
    q = X.shape[1]
    th_w = theta[windows]  # (m, W)
    mid = 0.5 * (th_w[:, 0] + th_w[:, -1])
    s = np.maximum(0.5 * (th_w[:, -1] - th_w[:, 0]), 1e-300)
    t = (th_w - mid[:, None]) / s[:, None]  # (m, W) in [-1, 1]
    x = X[windows]  # (m, W, q)
    w0 = np.asarray(line_weight, float)[windows]  # (m, W)
    V = _vander(t, deg_num).astype(complex)  # (m, W, dn + 1)
    T = _vander(t, deg_den)[..., 1:]  # (m, W, dd) powers 1..dd
    b = np.zeros((m, deg_den), complex)
    sk = np.ones((m, W))
    for _ in range(sk_iterations + 1 if deg_den > 0 else 0):
        w = w0 * sk
        Q, _ = np.linalg.qr(w[..., None] * V)  # (m, W, dn + 1)

        def project(Y: np.ndarray, Q: np.ndarray = Q) -> np.ndarray:
            return Y - Q @ (_herm(Q) @ Y)

        wx = w[..., None] * x  # (m, W, q)
        # columns l of A: P S (t^l .* x_e), stacked over entries e
        A = project((T[..., :, None] * wx[..., None, :]).reshape(m, W, deg_den * q))
        A = A.reshape(m, W, deg_den, q).transpose(0, 3, 1, 2).reshape(m, q * W, deg_den)
        rhs = -project(wx).transpose(0, 2, 1).reshape(m, q * W, 1)
        b = _least_squares(A, rhs[..., 0])
        d = 1.0 + _weighted_powers(T, b[:, None, :])
        sk = 1.0 / np.maximum(np.abs(d), 1e-12)
    w = w0 * sk
    pinv = np.linalg.pinv(w[..., None] * V)  # (m, dn + 1, W)
    d_lines = 1.0 + _weighted_powers(T, b[:, None, :])  # (m, W)
    gain = pinv * (w * d_lines)[:, None, :]  # num = gain @ x
    num = gain @ x  # (m, dn + 1, q)
    resid = w[..., None] * (d_lines[..., None] * x - V @ num)  # weighted (noise units)
    dof = max(W * q - (deg_num + 1) * q - deg_den, 1)
    residual = np.sqrt(np.sum(np.abs(resid) ** 2, axis=(1, 2)) / dof)
    poles = mid[:, None] + s[:, None] * _roots(b) if deg_den > 0 else np.zeros((m, 0), complex)
    models = LocalModels(mid=mid, scale=s, num=num, den=b, gain=gain, windows=windows,
                         poles=poles, residual=residual, data=X)
    values, c = models.evaluate(targets)
    return LocalRationalFit(theta=np.asarray(targets, float), values=values, weights=c,
                            windows=windows, poles=poles, residual=residual, models=models)


#: Candidate local models ``(deg_num, deg_den)``, simplest first: the same number of
#: parameters, 0, 1 or 2 local poles.
MODEL_DEGREES: tuple[tuple[int, int], ...] = ((4, 0), (3, 1), (2, 2))


def select_local_models(
    theta: np.ndarray,
    X: np.ndarray,
    line_weight: np.ndarray,
    windows: np.ndarray,
    targets: np.ndarray,
    degrees: tuple[tuple[int, int], ...] = MODEL_DEGREES,
    noise_rms: float | None = 2.0,
    improvement: float = 0.7,
) -> tuple[LocalRationalFit, np.ndarray]:
    """Per window the simplest local model the data need (no spurious poles from noise).

    Parameters
    ----------
    theta, X, line_weight, windows, targets
        As for :func:`local_rational_fit`.
    degrees : tuple of (int, int)
        Candidate ``(deg_num, deg_den)``, simplest first.
    noise_rms : float or None
        A model whose weighted residual RMS (noise units) is at most this explains the
        window within its noise; ``None`` for noise-free data (the choice is then by
        ``improvement`` alone).
    improvement : float
        A model with more poles is taken only if it lowers the residual below
        ``improvement`` times the simpler one's.

    Returns
    -------
    fit : LocalRationalFit
        The chosen model per window (``poles`` padded with ``nan``).
    chosen : numpy.ndarray
        ``(m,)`` index into ``degrees``.

    Notes
    -----
    Rational interpolation of noisy data places spurious poles (pole-zero doublets) that
    spike between the lines; a pole is kept only where a pole-free local polynomial
    cannot explain the window. ``Du`` is stable (Theorem 4: Cexp stabilises the true
    system), so a model with a pole on the unstable side of the unit circle
    (``Im(theta_p) <= 0``) inside its window is rejected too.
    """
    fits = [local_rational_fit(theta, X, line_weight, windows, targets, deg_num=dn, deg_den=dd)
            for dn, dd in degrees]
    m = windows.shape[0]
    th_w = np.asarray(theta, float)[windows]
    lo, hi = th_w[:, 0], th_w[:, -1]
    chosen = np.zeros(m, dtype=int)
    best = fits[0].residual.copy()
    for k in range(1, len(fits)):
        p = fits[k].poles
        inside = (p.real >= lo[:, None]) & (p.real <= hi[:, None])
        unstable = np.any(inside & ~(p.imag > 0), axis=1) | np.any(~np.isfinite(p), axis=1)
        explained = best <= noise_rms if noise_rms is not None else np.zeros(m, bool)
        take = ~explained & (fits[k].residual < improvement * best) & ~unstable
        chosen[take] = k
        best = np.where(take, fits[k].residual, best)
    dn_max = max(dn for dn, _ in degrees)
    dd_max = max(dd for _, dd in degrees)
    ref = fits[0].models
    W, q = windows.shape[1], ref.num.shape[2]
    num = np.zeros((m, dn_max + 1, q), complex)
    den = np.zeros((m, dd_max), complex)
    gain = np.zeros((m, dn_max + 1, W), complex)
    poles = np.full((m, dd_max), np.nan + 0j)
    values = np.empty_like(fits[0].values)
    weights = np.empty_like(fits[0].weights)
    residual = np.empty(m)
    for k, fk in enumerate(fits):
        sel = chosen == k
        md = fk.models
        values[sel], weights[sel], residual[sel] = fk.values[sel], fk.weights[sel], fk.residual[sel]
        num[sel, : md.num.shape[1]] = md.num[sel]
        gain[sel, : md.gain.shape[1]] = md.gain[sel]
        den[sel, : md.den.shape[1]] = md.den[sel]
        poles[sel, : md.poles.shape[1]] = md.poles[sel]
    models = LocalModels(mid=ref.mid, scale=ref.scale, num=num, den=den, gain=gain,
                         windows=windows, poles=poles, residual=residual, data=ref.data)
    return LocalRationalFit(theta=fits[0].theta, values=values, weights=weights,
                            windows=windows, poles=poles, residual=residual,
                            models=models), chosen


def cross_validate(
    theta: np.ndarray, X: np.ndarray, line_weight: np.ndarray, R: int, **fit_options
) -> LocalRationalFit:
    """Leave-one-out predictions: each line from its ``2 R`` nearest neighbours without it.

    The local models are chosen as in :func:`select_local_models` (``fit_options`` are
    passed to it). Returns the :class:`LocalRationalFit` whose window ``j`` predicts line
    ``j`` (``values[:, 0]``, ``weights[:, 0]``).
    """
    n = np.asarray(theta).size
    windows = _loo_windows(n, R)
    return select_local_models(theta, X, line_weight, windows,
                               np.asarray(theta, float)[:, None], **fit_options)[0]
