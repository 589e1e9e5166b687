"""Rigorous frequency-response values and variation bounds of stable discrete systems.

For a stable ``G(z) = D + C (zI - A)^-1 B`` (a python-control ``StateSpace``, taken as
exact data) :class:`ModalBounds` gives, at points ``z_k`` of the unit circle,

- the value ``G(z_k)`` as a matrix ball (computed value and a bound of its error), and
- a bound of ``sup ||G(z) - G(z_k)||`` over every ``z`` with ``|z - z_k| <= eps``,

so that a frequency interval's worth of responses is enclosed in a ball around an
endpoint (:func:`rcrid_nodes.gain_bounds.model_set_bounds`).

Realisation. The given realisation may be badly scaled (``||A||`` of ``1e9`` for factors
built by series connections), which makes resolvent bounds ``||C R|| ||R B||`` useless.
It is first scaled by powers of two (``scipy.linalg.matrix_balance``, exact), then
transformed to a Gramian-balanced realisation ``(T^-1 A T, T^-1 B, C T)`` by the
square-root method, and that to the modal form ``A_b V = V Lambda``. The transformed
matrices are not trusted: with ``A_b``, ``B_b``, ``C_b`` the floating-point results,
the exact transformed system is ``(A_b + F_A, B_b + F_B, C_b + F_C)`` where

- ``F_A = T^-1 (A T - T A_b)`` and ``F_B = T^-1 (B - T B_b)`` are bounded from the
  residuals ``A T - T A_b``, ``B - T B_b`` computed *exactly* (integer arithmetic on the
  binary floating-point values, rounded once), ``A_b``, ``B_b`` being refined by one
  Newton step on those residuals; so ``||F_A||`` is of the order ``u ||A_b||`` whatever
  the condition of ``T``;
- ``F_C`` is the rounding of the exactly computed ``C T``.

With ``c = (C_b + F_C) V``, ``b = V^-1 (B_b + F_B)`` and ``G_V = V^-1 (A_b V - V Lambda +
F_A V)`` (all bounded), ``G(z) = D + c (zI - Lambda - G_V)^-1 b`` exactly, and with
``D_z = (zI - Lambda)^-1`` (diagonal), ``d_i = |z_k - lambda_i|``, ``w_i = ||c_i|| ||b_i||``:

- value: ``||G(z_k) - D - c D_k b|| <= ||c D_k|| ||D_k b|| g / (1 - ||D_k|| g)``,
  ``g >= ||G_V||``;
- variation (``delta = z - z_k``): ``G(z) - G(z_k) = -delta c R(z) R(z_k) b``, and
  ``c D_z D_k b = c D_k^2 b - delta sum_i c_i b_i / ((z - lambda_i) (z_k - lambda_i)^2)``,
  so ``||G(z) - G(z_k)|| <= eps ||c D_k^2 b|| + eps^2 sum_i w_i / ((d_i - eps) d_i^2) +
  eps ||c|| ||b|| D1 D2 (1 / ((1 - D1 g)(1 - D2 g)) - 1)`` with ``D2 = 1 / min d_i``,
  ``D1 = 1 / (min d_i - eps)``. The first-order term is the norm of the actual
  derivative, so the bound is tight for small ``eps``; the second-order term uses the
  modal sum (loose where partial fractions cancel, but multiplied by ``eps``).

Everything is vectorised over the points; the per-point work is ``O(n)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import control
import numpy as np
import scipy.linalg

from rcrid_nodes.errors import RcridError
from rcrid_nodes.matrix_balls import Ball, TaylorBall, U, fro_up, gam, norm2_up, up

__all__ = ["ModalBounds", "RealisationError", "unit_circle_points"]


class RealisationError(RcridError):
    """A system cannot be brought to a form with rigorous frequency-response bounds."""


def unit_circle_points(f_hz: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """``z_k = exp(j 2 pi f_k dt)`` and a bound of ``|z_k - exp(j theta_k)|`` (rounding)."""
    f = np.asarray(f_hz, dtype=float)
    theta = 2.0 * np.pi * f * dt
    z = np.exp(1j * theta)
    # theta carries <= 3 u relative error (two products and the rounding of 2 pi), exp <= 2u
    return z, up(3.0 * U * np.abs(theta) + 4.0 * U, 2.0)


# --- exact residuals ------------------------------------------------------------------

def _ints(M: np.ndarray) -> tuple[np.ndarray, int]:
    """``M = I * 2**e`` with an object array ``I`` of Python ints (exact).

    ``e <= 0`` is minus the largest power of two in the denominators of the entries as
    reduced fractions (0 when all are integers). Each finite double is ``m 2**(x - 53)``
    with the integer ``m = frexp mantissa * 2**53`` (exact); its reduced denominator is
    ``2**max(0, 53 - x - tz(m))`` (``tz`` the trailing zero bits), so ``I = m 2**(x - 53 - e)``.
    """
    M = np.asarray(M, dtype=float)
    flat = M.ravel()
    if not np.all(np.isfinite(flat)):
        raise RealisationError("exact residuals need finite matrices")
    mant, ex = np.frexp(flat)
    m = np.abs(mant * 2.0**53).astype(np.int64)  # exact: 53-bit integers
    low = m & -m  # lowest set bit (0 for zeros)
    tz = np.where(m > 0, np.log2(np.where(m > 0, low, 1)).astype(np.int64), 0)
    shift = ex.astype(np.int64) - 53  # entry = +-m 2**shift
    k = np.where(m > 0, np.maximum(-(shift + tz), 0), 0)
    e = -int(k.max()) if k.size else 0
    sh = (shift - e).tolist()
    out = [(-v if neg else v) << s_ if s_ >= 0 else (-v if neg else v) >> -s_
           for v, s_, neg in zip(m.tolist(), sh, (mant < 0).tolist(), strict=True)]
    return np.array(out, dtype=object).reshape(M.shape), e


def _exact_sum_of_products(terms: list[tuple[float, np.ndarray, np.ndarray]]) -> np.ndarray:
    """``sum_k s_k X_k @ Y_k`` computed exactly and rounded once to double (``s_k = +-1``)."""
    parts = []
    for s, X, Y in terms:
        Xi, ex = _ints(X)
        Yi, ey = _ints(Y)
        P = Xi.dot(Yi)
        parts.append((P if s > 0 else -P, ex + ey))
    e0 = min(e for _, e in parts)
    tot = sum(P * (1 << (e - e0)) for P, e in parts)
    flat = [(int(v) / (1 << -e0)) if e0 < 0 else float(int(v) << e0) for v in tot.ravel()]
    return np.array(flat, dtype=float).reshape(tot.shape)


def _exact_complex(terms: list[tuple[float, np.ndarray, np.ndarray]]) -> np.ndarray:
    """``sum_k s_k X_k @ Y_k`` for complex matrices, exact then rounded once per part."""
    re, im = [], []
    for s, X, Y in terms:
        Xr, Xi = np.real(X).astype(float), np.imag(X).astype(float)
        Yr, Yi = np.real(Y).astype(float), np.imag(Y).astype(float)
        re += [(s, Xr, Yr), (-s, Xi, Yi)]
        im += [(s, Xr, Yi), (s, Xi, Yr)]
    return _exact_sum_of_products(re) + 1j * _exact_sum_of_products(im)


def _rounding_mm(X: np.ndarray, Y: np.ndarray) -> float:
    """Bound of ``||fl(X Y) - X Y||_2``."""
    return float(gam(X.shape[-1]) * fro_up(np.abs(X)) * fro_up(np.abs(Y)))


# --- the prepared realisation ----------------------------------------------------------

@dataclass(frozen=True)
class _Block:
    """Output block ``rows`` of a modal realisation: residue data of ``C[rows]``."""

    c: np.ndarray  # (p, n) computed c = C_b[rows] V
    ec: float  # ||exact c - c||_2 bound
    cn: np.ndarray  # (n,) column norms of c, raised by ec
    D: np.ndarray  # (p, m) feedthrough (exact)


@dataclass(frozen=True)
class ModalBounds:
    """A stable system in verified modal form, for values and variation bounds on the circle.

    Build with :meth:`from_statespace`; outputs may be split into blocks (``[N^; D^]``
    share their states).

    Attributes
    ----------
    lam : numpy.ndarray
        ``(n,)`` eigenvalues of the balanced state matrix.
    b : numpy.ndarray
        ``(n, m)`` computed ``V^-1 B_b``.
    eb : float
        Bound of ``||exact b - b||``.
    bn : numpy.ndarray
        ``(n,)`` row norms of ``b`` raised by ``eb``.
    g : float
        Bound of ``||G_V||`` (module docstring).
    blocks : tuple
        Per output block: residue data.
    dt : float
        Sample time.
    hsv : numpy.ndarray
        Hankel singular values of the balancing (diagnostic).
    """

    lam: np.ndarray
    b: np.ndarray
    eb: float
    bn: np.ndarray
    g: float
    blocks: tuple
    dt: float
    hsv: np.ndarray

    @classmethod
    def from_statespace(
        cls, sys: control.StateSpace, row_blocks: list[slice] | None = None, name: str = "G"
    ) -> ModalBounds:
        """Prepare ``sys`` (stable, discrete) for :meth:`evaluate`.

        Parameters
        ----------
        sys : control.StateSpace
            Discrete-time stable system (exact data).
        row_blocks : list of slice, optional
            Output row blocks evaluated separately (default: all outputs as one block).
        name : str
            For messages.

        Raises
        ------
        RealisationError
            Not discrete, not stable, or the modal form cannot be verified.
        """
        if not control.isdtime(sys, strict=True):
            raise RealisationError(f"{name}: a discrete-time system with numeric dt is needed")
        A, B, C, D = (np.asarray(getattr(sys, k), dtype=float) for k in "ABCD")
        n = A.shape[0]
        rows = row_blocks or [slice(0, C.shape[0])]
        if n == 0:
            blocks = tuple(_Block(np.zeros((D[r].shape[0], 0), complex), 0.0, np.zeros(0),
                                  D[r]) for r in rows)
            return cls(np.zeros(0, complex), np.zeros((0, B.shape[1]), complex), 0.0,
                       np.zeros(0), 0.0, blocks, float(sys.dt), np.zeros(0))
        rho = float(np.max(np.abs(np.linalg.eigvals(A))))
        if not rho < 1.0:
            raise RealisationError(f"{name}: not stable (spectral radius {rho:.12g})")
        # 1. exact power-of-two scaling
        _, (s, _) = scipy.linalg.matrix_balance(A, permute=False, separate=True)
        A1 = A / s[:, None] * s[None, :]
        B1 = B / s[:, None]
        C1 = C * s[None, :]
        # 2. square-root balancing (regularised Gramians keep T invertible)
        T, Ti, hsv = _balancing(A1, B1, C1)
        # 3. transformed matrices, refined on exact residuals
        Ab = Ti @ (A1 @ T)
        Bb = Ti @ B1
        for _ in range(2):
            RA = _exact_sum_of_products([(1, A1, T), (-1, T, Ab)])
            Ab = Ab + Ti @ RA
            RB = _exact_sum_of_products([(1, B1, np.eye(B1.shape[1])), (-1, T, Bb)])
            Bb = Bb + Ti @ RB
        RA = _exact_sum_of_products([(1, A1, T), (-1, T, Ab)])
        RB = _exact_sum_of_products([(1, B1, np.eye(B1.shape[1])), (-1, T, Bb)])
        Cb = _exact_sum_of_products([(1, C1, T)])  # exactly rounded: |F_C| <= u |Cb|
        eT = float(fro_up(np.eye(n) - Ti @ T)) + _rounding_mm(Ti, T) + 2 * U * np.sqrt(n)
        if not eT < 0.5:
            raise RealisationError(f"{name}: balancing transformation is singular ({eT:.3g})")
        nTi = float(norm2_up(Ti[None])[0])
        nTinv = nTi / (1.0 - eT)  # >= ||T^-1||
        dTinv = nTinv * eT  # >= ||T^-1 - Ti||   (T^-1 - Ti = T^-1 (I - T Ti), same e)

        def solve_bound(R: np.ndarray) -> float:
            # ||T^-1 R|| <= ||Ti R|| + ||T^-1 - Ti|| ||R|| (+ rounding of Ti R); R exact to u
            Rb = np.abs(R) * (1.0 + U)
            return float(fro_up(Ti @ R) + _rounding_mm(Ti, Rb) + nTi * U * fro_up(R)
                         + dTinv * fro_up(Rb))

        fA = solve_bound(RA)
        fB = solve_bound(RB)
        # 4. modal form of Ab; residuals of the eigenvectors and of their inverse exact
        lam, V = np.linalg.eig(Ab)
        V = V / np.linalg.norm(V, axis=0)
        W = np.linalg.inv(V)
        eye = np.eye(n)
        EV = _exact_complex([(1, eye, eye), (-1, W, V)])  # I - W V, rounded once
        eV = float(up(fro_up(EV), 2))
        if not eV < 0.5:
            raise RealisationError(f"{name}: eigenvector matrix is singular ({eV:.3g}): the "
                                   "state matrix is (nearly) defective")
        nW = float(norm2_up(W[None])[0])
        nVinv = nW / (1.0 - eV)  # >= ||V^-1||  (W V = I - EV)
        dVinv = nVinv * eV  # >= ||V^-1 - W||
        nV = float(norm2_up(V[None])[0])
        FV = _exact_complex([(1, Ab, V), (-1, V, np.diag(lam))])
        fV = float(up(fro_up(FV), 2))
        g = float(up(nVinv * (fV + fA * nV), 8))
        # residues: b = V^-1 (Bb + F_B),  c = (Cb + F_C) V, products exactly rounded
        bc = _exact_complex([(1, W, Bb)])
        eb = float(up(U * fro_up(bc) + dVinv * fro_up(Bb) + nVinv * fB, 8))
        bn = up(np.linalg.norm(bc, axis=1), 8) + eb
        blocks = []
        for r in rows:
            cc = _exact_complex([(1, Cb[r], V)])
            fCr = float(U * fro_up(Cb[r]))  # |F_C| <= u |Cb| entrywise, this block's rows
            ec = float(up(U * fro_up(cc) + fCr * nV, 8))
            blocks.append(_Block(cc, ec, up(np.linalg.norm(cc, axis=0), 8) + ec, D[r]))
        return cls(lam, bc, eb, bn, g, tuple(blocks), float(sys.dt), hsv)

    def evaluate(self, z: np.ndarray, z_err: np.ndarray) -> list[PointData]:
        """Values and variation data at points ``z`` (one entry per output block).

        Parameters
        ----------
        z : numpy.ndarray
            ``(nf,)`` computed points on the unit circle.
        z_err : numpy.ndarray
            ``(nf,)`` bound of the distance from ``z`` to the exact point.

        Returns
        -------
        list of PointData
            Value balls at the exact points and variation coefficients around ``z``.
        """
        z = np.asarray(z, dtype=complex)
        n = self.lam.size
        out = []
        if n == 0:
            for blk in self.blocks:
                val = np.broadcast_to(blk.D.astype(complex), z.shape + blk.D.shape).copy()
                zero = np.zeros(z.shape)
                out.append(PointData(Ball(val, zero), np.zeros_like(val), zero, zero, zero,
                                     np.full(z.shape, np.inf), zero, 0.0))
            return out
        dz = z[:, None] - self.lam[None, :]
        inv = 1.0 / dz  # relative error <= 3u
        d = np.abs(dz) * (1.0 - 4.0 * U)  # lower bound of |z - lambda_i|
        dmin = d.min(axis=1)
        D2 = up(1.0 / dmin, 2)
        bD = inv[:, :, None] * self.b[None]  # D_k b  (nf, n, m)
        bD2 = inv[:, :, None] * bD  # D_k^2 b
        absb = np.abs(self.b)
        for blk in self.blocks:
            c = blk.c
            val = c @ bD + blk.D  # (nf, p, m)
            # rounding of the modal sum: entries of |c| |D_k| |b| scaled by g(n + 4)
            mag = np.abs(c)[None] @ (np.abs(inv)[:, :, None] * absb[None])
            rnd = gam(n + 4) * fro_up(mag) + 2 * U * fro_up(val)
            # inexact residues: ||dc D b|| + ||c D db|| + ||dc D db||
            nbD = fro_up(bD)
            ncD = fro_up(c[None] * inv[:, None, :])
            res = blk.ec * nbD + ncD * self.eb + blk.ec * D2 * self.eb
            # non-diagonal remainder G_V
            a = D2 * self.g
            ncD_up = ncD + blk.ec * D2
            nbD_up = nbD + self.eb * D2
            with np.errstate(divide="ignore", over="ignore", invalid="ignore"):
                rem = np.where(a < 0.5, ncD_up * nbD_up * self.g / (1.0 - a), np.inf)
            r_val = up(rnd + res + rem, 8)
            # first-order coefficient: ||c D_k^2 b|| (exact c, b)
            m1c = c @ bD2
            mag2 = np.abs(c)[None] @ (np.abs(inv)[:, :, None] ** 2 * absb[None])
            ncD2 = fro_up(c[None] * (inv**2)[:, None, :])
            nbD2 = fro_up(bD2)
            d_err = up(gam(n + 6) * fro_up(mag2) + blk.ec * nbD2 + ncD2 * self.eb
                       + blk.ec * D2 * D2 * self.eb, 8)
            m1 = norm2_up(m1c) + d_err
            # second-order: sum_i w_i / d_i^3
            w = blk.cn[None, :] * self.bn[None, :]
            w2 = up(np.sum(w / d**3, axis=1), 2 * n + 8)
            cb = float(up(fro_up(blk.c[None])[0] + blk.ec, 4)) * float(
                up(fro_up(self.b[None])[0] + self.eb, 4))
            pd = PointData(Ball(val, r_val), -m1c, d_err, up(m1, 8), w2, dmin, D2, cb, self.g)
            # the value at the exact point: add the variation over |z - z_exact| <= z_err
            out.append(PointData(pd.value.widen(pd.variation(z_err)), pd.deriv, pd.deriv_err,
                                 pd.m1, pd.w2, pd.dmin, pd.D2, pd.cb, self.g))
        return out


@dataclass(frozen=True)
class PointData:
    """Value, derivative and remainder data of one output block at points ``z_k``.

    For ``|z - z_k| <= eps``: ``G(z) = G(z_k) + (z - z_k) G'(z_k) + rho`` with
    ``||rho|| <= remainder(eps)`` (module docstring), ``G'(z_k)`` within ``deriv_err`` of
    ``deriv``; ``variation(eps)`` bounds ``||G(z) - G(z_k)||``. ``inf`` where
    ``eps >= min_i |z_k - lambda_i|``.
    """

    value: Ball
    deriv: np.ndarray
    deriv_err: np.ndarray
    m1: np.ndarray
    w2: np.ndarray
    dmin: np.ndarray
    D2: np.ndarray
    cb: float
    g: float = 0.0

    def remainder(self, eps: np.ndarray) -> np.ndarray:
        """Bound of the second-order remainder over ``|z - z_k| <= eps``."""
        eps = np.asarray(eps, dtype=float)
        with np.errstate(divide="ignore", over="ignore", invalid="ignore"):
            gap = self.dmin - eps
            D1 = 1.0 / gap
            a = D1 * self.g
            b = self.D2 * self.g
            rem = self.cb * D1 * self.D2 * (1.0 / ((1.0 - a) * (1.0 - b)) - 1.0)
            v = eps * eps * self.w2 / (1.0 - eps / self.dmin) + eps * rem
            ok = (gap > 0) & (a < 0.5)
            v = np.where(ok, up(v, 16), np.inf)
        return np.where(eps == 0, 0.0, v)

    def variation(self, eps: np.ndarray) -> np.ndarray:
        """Bound of ``||G(z) - G(z_k)||`` over ``|z - z_k| <= eps``."""
        eps = np.asarray(eps, dtype=float)
        return np.where(eps == 0, 0.0, up(eps * self.m1 + self.remainder(eps), 2))

    def taylor(self, eps: np.ndarray) -> TaylorBall:
        """First-order Taylor model on the discs ``|z - z_k| <= eps``."""
        eps = np.asarray(eps, dtype=float)
        t = self.value.r + eps * self.deriv_err + self.remainder(eps)
        return TaylorBall(self.value.c, self.deriv, up(t, 4), eps)


def _balancing(A: np.ndarray, B: np.ndarray, C: np.ndarray) -> tuple[np.ndarray, ...]:
    """Square-root balancing ``T``, its computed inverse ``Ti`` and Hankel singular values."""
    n = A.shape[0]
    try:
        P = scipy.linalg.solve_discrete_lyapunov(A, B @ B.T)
        Q = scipy.linalg.solve_discrete_lyapunov(A.T, C.T @ C)
    except (np.linalg.LinAlgError, ValueError) as exc:  # pragma: no cover - stable A
        raise RealisationError(f"Gramians do not exist ({exc})") from exc
    P = 0.5 * (P + P.T)
    Q = 0.5 * (Q + Q.T)
    lp, Up = np.linalg.eigh(P)
    lq, Uq = np.linalg.eigh(Q)
    floor = 1e-12
    lp = np.maximum(lp, floor * max(lp.max(), 1e-300))
    lq = np.maximum(lq, floor * max(lq.max(), 1e-300))
    Lp = Up * np.sqrt(lp)
    Lq = Uq * np.sqrt(lq)
    Us, s, Vh = np.linalg.svd(Lq.T @ Lp)
    s = np.maximum(s, 1e-300)
    T = (Lp @ Vh.T) / np.sqrt(s)[None, :]
    Ti = (Us / np.sqrt(s)[None, :]).T @ Lq.T
    if not np.all(np.isfinite(T)) or not np.all(np.isfinite(Ti)):
        T, Ti = np.eye(n), np.eye(n)
    return T, Ti, s
