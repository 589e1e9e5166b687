"""Order-n control-relevant nominal model as coprime factors (paper Definition 2, Theorem 3).

The nominal model minimises the control-relevant criterion (9),
``|| W (T(Po, C) - T(P^, C)) V ||_inf``, which by Theorem 3 equals the coprime-factor fit
(10), ``|| W ([No; Do] - [N^; D^]) ||_inf`` with ``[N^; D^] = [P^; I](De~ + Ne~2 V2^-1 P^)^-1``
(12), because ``W (T_o - T^) V = W ([No; Do] - [N^; D^]) Ne~`` and ``Ne~`` is co-inner.
Here it is evaluated at the measured lines from :class:`rcrid_nodes.frf.CoprimeFactorFRF`.

Parametrization (numerically reliable at 2.5 kHz with ~1000 lines): ``P^`` is a discrete
``p x p`` state-space system ``(A, B, C, 0)`` of order ``n`` (:class:`Structure`; ``p``
axes, taken from the controller, ``dt`` from the controller's ``dt``) with
``A = blkdiag(A_rb, A_f)``. The rigid-body block ``A_rb`` is fixed: for the default
``rigid_body_poles = 2 p`` (4 for the two-axis stage) one Jordan block ``[[1, 1], [0, 1]]``
per axis, the ZOH double integrator ``1 / (m s^2)`` of that axis up to a state scaling, so
``P^`` holds exactly ``2 p`` poles at ``z = 1`` for every parameter value, as the model of
the paper's Section V-B "clearly encompasses the two rigid-body modes". ``A_f``
(``n - 2 p`` states, the flexible part) and all of ``B`` and ``C`` are free (its similarity
redundancy is harmless for Levenberg-Marquardt), so no polynomial basis in ``z`` or ``s`` is
ever formed. Without the fixed block a free order-8 fit of closed-loop data leaves the
integrators out: the loop gain hides the plant below a few Hz, and the fit placed spurious
resonances near 1.4 Hz with a finite DC gain there. ``D = 0`` is fixed: the rig has one
sample of computational delay plus the ZOH, so the true plant is strictly proper, and a
strictly proper model keeps ``De~ + Ne~2 V2^-1 P^`` equal to ``De~`` at ``z = inf`` (well
posed for every parameter value).

Steps:

1. Initialisation by the frequency-domain subspace method (McKelvey et al., 1996) on the
   plant response ``No Do^-1`` at the lines. The basis ``z_k^i`` on the unit circle has
   unit modulus, so the block-Hankel data matrix is well conditioned; every line is scaled
   by a control-relevant weight (the first-order sensitivity of (10) to plant errors) or
   left unscaled, and several row dimensions ``q`` give several starts. Each estimate is
   made structured by :func:`structured_start`: the ``r`` eigenvalues nearest ``z = 1``
   are split off by an ordered Schur form and replaced by ``A_rb``, the rest gives
   ``(A_f, C_f)``, and ``B = [B_rb; B_f]`` (rigid-body gains included) follows by linear
   least squares over all lines. This start is exact for noise-free data of the true order.
2. Levenberg-Marquardt (:func:`levenberg_marquardt`) on the weighted residual
   ``W_k ([No; Do]_k - [N^; D^]_k)`` with the analytic Jacobian of (12):
   ``d[N^; D^] = [I - N^ E; -D^ E] dP^ D^`` with ``E = Ne~2 V2^-1`` and
   ``dP^ = C R dA_f R B + C R dB + dC R B`` (``R = (zI - A)^-1``, only the ``A_f`` block of
   ``dA`` nonzero).
3. Lawson iterative reweighting per line, ``w_k <- w_k s_k / sum(w s)`` with ``s_k`` the
   largest singular value of the weighted residual at line ``k``, moves the weighted
   2-norm fit towards the infinity norm (10). The best iterate over all starts and
   reweighting steps, among models that ``C`` stabilizes, is returned. A start whose
   first (uniformly weighted) solve ends at the model an earlier start reached (the same
   weighted error at every line, to :data:`SAME_MODEL_RTOL`, in whatever state
   coordinates) is not reweighted again: its Lawson sequence would repeat the earlier one.

Evaluation (the cost of steps 2-3; about 250-450 Gauss-Newton steps and twice as many
residuals per fit): the resolvent of the block-diagonal ``A`` is formed in closed form,
``(z I - A_rb)^-1 = e I + e^2 N`` (``e = 1 / (z - 1)``, ``N`` the nilpotent part of the
Jordan blocks) and ``(z I - A_f)^-1 = V diag(1 / (z - lam)) V^-1`` from one eigen-
decomposition of the small ``A_f`` per evaluation, with batched solves of the ``A_f`` block
when ``V`` is ill-conditioned (:func:`_response`). The Gauss-Newton matrix ``J^T J`` and
gradient ``J^T r`` come from per-line Gram matrices of the factors of ``J`` (its columns
are Kronecker products of a left and a right factor) without writing ``J``
(:func:`_normal_equations`). Arrays are kept frequency last so the elementwise algebra of
``p x p`` blocks runs over contiguous lines (closed-form inverses for ``p <= 2``). The values
equal those of batched ``(n x n)`` solves and the explicit Jacobian to rounding
(``tests/test_fit.py``); the iterates are the same as before up to rounding, the fit about
6-8 times faster (``bench/bench_fit.py``).

The baseline :func:`fit_plain_ls` uses the same parametrization, start and optimizer on
the unweighted plant residual ``P_data - P^`` (no Lawson steps), with the flexible block
kept stable; optional line weights give the noise-weighted variant (``1 / sigma_k`` from
:func:`plant_frf_sigma`).
"""

from __future__ import annotations

import copy
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from functools import partial

import control
import numpy as np
import scipy.linalg

from rcrid_nodes.errors import DimensionMismatchError, RcridError, SampleTimeError
from rcrid_nodes.factorizations import (
    CoinnerLCF,
    NotStabilizingError,
    closed_loop_poles,
    control_relevant_rcf,
)
from rcrid_nodes.frf import ClosedLoopFRF, CoprimeFactorFRF
from rcrid_nodes.lti import check_same_sample_time, freqresp, unit_circle
from rcrid_nodes.weights import Weights

#: Integrating poles the model holds for the two rigid-body (double-integrator) axes of the
#: wafer stage; the fits default to ``2 n`` for ``n`` axes (:func:`rigid_body_default`).
RIGID_BODY_POLES = 4


class FitError(RcridError):
    """The nominal model fit cannot be carried out with the given data or options."""


class OrderTooLowError(FitError):
    """The requested McMillan degree cannot hold the integrating poles the data require."""


class FitDimensionError(FitError, DimensionMismatchError):
    """Data, controller, factors or weights are not square ``n x n`` of one ``n``."""


def rigid_body_default(n_axes: int) -> int:
    """Default rigid-body poles for ``n_axes`` axes: a double integrator per axis, ``2 n``."""
    return 2 * int(n_axes)


@dataclass(frozen=True)
class FitResult:
    """Control-relevant nominal model ``P^ = N^ D^^-1`` and how it was obtained.

    Attributes
    ----------
    P_hat : control.StateSpace
        Model of McMillan degree ``order`` (``p x p`` discrete, the controller's ``dt``,
        ``D = 0``).
    N_hat, D_hat : control.StateSpace
        Stable coprime factors of ``P^`` from (12).
    order : int
        McMillan degree ``n``.
    criterion : float
        Criterion (10) at the lines, ``max_k sigma_max(W_k ([No; Do]_k - [N^; D^]_k))``.
    criterion_per_line : numpy.ndarray
        ``(nf,)`` the largest singular value per line.
    performance : float
        ``J(P^, C) = || W T(P^, C) V ||_inf`` (1) of the model on a dense grid.
    performance_grid : int
        Number of frequencies of that grid (log-spaced plus the lines).
    f : numpy.ndarray
        Lines used [Hz].
    iterations : int
        Total Jacobian evaluations (Gauss-Newton steps) over all starts and Lawson steps.
    lawson_iterations : int
        Reweighting steps per start.
    starts : int
        Number of initialisations tried.
    best_start : str
        Description of the start that gave the returned model.
    wall_time : float
        Seconds spent in :func:`fit_control_relevant`.
    rigid_body_poles : int
        Poles of ``P^`` fixed at ``z = 1`` (the leading block of ``P_hat.A``).
    """

    P_hat: control.StateSpace
    N_hat: control.StateSpace
    D_hat: control.StateSpace
    order: int
    criterion: float
    criterion_per_line: np.ndarray
    performance: float
    performance_grid: int
    f: np.ndarray
    iterations: int
    lawson_iterations: int
    starts: int
    best_start: str
    wall_time: float
    rigid_body_poles: int = RIGID_BODY_POLES

    @property
    def n_lines(self) -> int:
        """Number of frequency lines used."""
        return int(self.f.size)


@dataclass(frozen=True)
class PlainFit:
    """Baseline order-n model from unweighted least squares on the plant FRF.

    Attributes
    ----------
    P_hat : control.StateSpace
        The model (``D = 0``).
    order : int
        McMillan degree.
    rms_error : float
        RMS of ``|P_data - P^|`` over lines and elements.
    iterations : int
        Jacobian evaluations.
    wall_time : float
        Seconds.
    rigid_body_poles : int
        Poles of ``P^`` fixed at ``z = 1``.
    """

    P_hat: control.StateSpace
    order: int
    rms_error: float
    iterations: int
    wall_time: float
    rigid_body_poles: int = RIGID_BODY_POLES


# ---------------------------------------------------------------------------------------
# parametrization


@dataclass(frozen=True)
class Structure:
    """State-space structure of ``P^``: ``r`` poles fixed at ``z = 1`` plus ``n - r`` free states.

    ``A = blkdiag(A_rb, A_f)`` with the fixed rigid-body block ``A_rb`` (``r // 2`` Jordan
    blocks ``[[1, 1], [0, 1]]``, the ZOH double integrator of one axis up to a state scaling,
    and one ``[1]`` if ``r`` is odd) and the free ``(n - r) x (n - r)`` flexible block
    ``A_f``; ``B`` (``n x p``) and ``C`` (``p x n``) are free, ``D = 0``. The parameter
    vector is ``theta = [vec A_f, vec B, vec C]`` (row-major).

    Attributes
    ----------
    n : int
        McMillan degree of the model.
    r : int
        Number of poles held exactly at ``z = 1`` (rigid-body poles; ``2 p`` for a double
        integrator per axis).
    p : int
        Number of axes: ``P^`` is ``p x p``.
    """

    n: int
    r: int
    p: int

    @property
    def nf(self) -> int:
        """Order of the free (flexible) part ``n - r``."""
        return self.n - self.r

    @property
    def n_par(self) -> int:
        """Number of real parameters."""
        return self.nf * self.nf + 2 * self.n * self.p

    def a_rb(self) -> np.ndarray:
        """The fixed ``r x r`` block: Jordan blocks of size 2 (one of size 1 if ``r`` odd)."""
        A = np.eye(self.r)
        for i in range(self.r // 2):
            A[2 * i, 2 * i + 1] = 1.0
        return A

    def unpack(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(A, B, C)`` of a parameter vector."""
        n, r, nf, p = self.n, self.r, self.nf, self.p
        A = np.zeros((n, n))
        A[:r, :r] = self.a_rb()
        A[r:, r:] = theta[: nf * nf].reshape(nf, nf)
        B = theta[nf * nf: nf * nf + n * p].reshape(n, p)
        C = theta[nf * nf + n * p:].reshape(p, n)
        return A, B, C

    def pack(self, A_f: np.ndarray, B: np.ndarray, C: np.ndarray) -> np.ndarray:
        """Parameter vector of the flexible block ``A_f`` and the full ``B``, ``C``."""
        return np.concatenate([np.asarray(A_f, float).ravel(), np.asarray(B, float).ravel(),
                               np.asarray(C, float).ravel()])

    def c_rb(self) -> np.ndarray:
        """Output map of the rigid-body block used at initialisation (``p x r``).

        Jordan block ``i`` feeds output ``i mod p`` through its first state. For
        ``r = 2 p`` and ``B_rb`` free this realises every ``R2 / (z - 1)^2 + R1 / (z - 1)``
        (real ``p x p`` ``R1``, ``R2``): block ``i`` gives ``y_i = b_i1^T u / (z - 1) +
        b_i2^T u / (z - 1)^2``.
        """
        p = self.p
        Cr = np.zeros((p, self.r))
        for i in range(self.r // 2):
            Cr[i % p, 2 * i] = 1.0
        if self.r % 2:
            Cr[(self.r // 2) % p, self.r - 1] = 1.0
        return Cr


#: Largest condition number of the eigenvector matrix of ``A_f`` for which :func:`_response`
#: uses the modal form of the resolvent; above it (``A_f`` near defective) the ``A_f`` block
#: is solved per line instead. The modal form's error relative to a backward-stable solve
#: grows with this number: at most ~1e-10 relative, 1e-15 typical.
EIG_COND_MAX = 1e6

# Layout: the evaluation below keeps the frequency index LAST, ``(rows, cols, nf)``, so
# every elementwise operation runs over contiguous length-``nf`` inner loops (numpy's
# batched ``matmul`` of 2 x 2 blocks, frequency first, is several times slower; the loops run
# over the ``p`` axes, so the cost per line grows like ``p^2`` to ``p^3``).


def _response_reference(theta: np.ndarray, st: Structure, z: np.ndarray):
    """``G``, ``C R`` and ``R B`` of :func:`_response` by batched ``(n x n)`` solves.

    The direct computation, two LU solves of ``z_k I - A`` per line (backward stable), that
    :func:`_response` is tested against. Same layout: ``(p, p, nf)``, ``(p, n, nf)``,
    ``(n, p, nf)``.
    """
    A, B, C = st.unpack(theta)
    n, p = st.n, st.p
    M = z[:, None, None] * np.eye(n) - A
    RB = np.linalg.solve(M, np.broadcast_to(B.astype(complex), (z.size, n, p)))
    CR = np.swapaxes(np.linalg.solve(np.swapaxes(M, 1, 2),
                                     np.broadcast_to(C.T.astype(complex), (z.size, n, p))), 1, 2)
    return tuple(np.moveaxis(x, 0, -1) for x in (C @ RB, CR, RB))


def _modal(A_f: np.ndarray):
    """``(lam, V, V^-1)`` with ``A_f = V diag(lam) V^-1``, or ``None`` if ``cond(V) > EIG_COND_MAX``."""
    if not np.all(np.isfinite(A_f)):
        return None
    try:
        lam, V = np.linalg.eig(A_f)
    except np.linalg.LinAlgError:
        return None
    sv = np.linalg.svd(V, compute_uv=False)
    if not sv[-1] > sv[0] / EIG_COND_MAX:
        return None
    return lam, V, np.linalg.inv(V)


def _response(theta: np.ndarray, st: Structure, z: np.ndarray, parts: bool = True):
    """``G_k = C (z_k I - A)^-1 B`` and, if ``parts``, the factors ``C R_k`` and ``R_k B``.

    The resolvent ``R_k = (z_k I - A)^-1`` of ``A = blkdiag(A_rb, A_f)`` is block diagonal.
    The rigid-body block is ``A_rb = I + N`` with ``N`` nilpotent (``N^2 = 0``: the
    off-diagonal ones of its Jordan blocks), so ``(z I - A_rb)^-1 = e I + e^2 N`` with
    ``e = 1 / (z - 1)``, in closed form. The free block is diagonalised once per call,
    ``A_f = V diag(lam) V^-1`` (LAPACK ``geev``), so ``(z I - A_f)^-1 = V diag(1 / (z -
    lam)) V^-1`` costs ``O(nf m)`` instead of an ``(nf, n, n)`` batched LU, and ``G`` is a
    sum of rank-one residue terms ``(C_f v_i)(w_i^T B_f) / (z - lam_i)`` (``w_i^T`` the
    rows of ``V^-1``; the partial-fraction form of a transfer matrix, Kailath, *Linear
    Systems*, 1980). As for any matrix function evaluated as ``V f(diag(lam)) V^-1``, the
    error is ``O(eps cond(V))`` relative to the solves (Golub & Van Loan, *Matrix
    Computations*, 4th ed., 2013, Sec. 9.1); if
    ``cond(V) > EIG_COND_MAX`` (``A_f`` near defective) the ``m x m`` block is solved per
    line instead (:func:`_response_reference` does all of ``A`` that way).

    Parameters
    ----------
    theta : numpy.ndarray
        Parameter vector of ``st``.
    st : Structure
        Model structure.
    z : numpy.ndarray
        ``(nf,)`` points (on the unit circle).
    parts : bool
        Also return ``C R`` and ``R B`` (for the Jacobian).

    Returns
    -------
    G : numpy.ndarray
        ``(p, p, nf)``, frequency last.
    CR, RB : numpy.ndarray
        ``(p, n, nf)`` and ``(n, p, nf)``; only if ``parts``.
    """
    n, r, m, p = st.n, st.r, st.nf, st.p
    nz = z.size
    if not np.all(np.isfinite(theta)):  # a diverged trial step: NaN response, no solve
        out = [np.full((p, p, nz), np.nan + 0j), np.full((p, n, nz), np.nan + 0j),
               np.full((n, p, nz), np.nan + 0j)]
        return tuple(out) if parts else out[0]
    _, B, C = st.unpack(theta)
    A_f = theta[: m * m].reshape(m, m)
    e = 1.0 / (z - 1.0)
    e2 = e * e
    Nrb = st.a_rb() - np.eye(r)
    C_rb, B_rb, C_f, B_f = C[:, :r], B[:r], C[:, r:], B[r:]
    CN, NB = C_rb @ Nrb, Nrb @ B_rb
    G = (C_rb @ B_rb).reshape(p * p, 1) * e + (C_rb @ NB).reshape(p * p, 1) * e2  # (p p, nf)
    modal = _modal(A_f) if m else None
    if modal is not None:
        lam, V, Vi = modal
        d = 1.0 / (z - lam[:, None])  # (m, nf)
        Cv, Bv = C_f @ V, Vi @ B_f
        G += (Cv.T[:, :, None] * Bv[:, None, :]).reshape(m, p * p).T @ d
    elif m:
        M = z[:, None, None] * np.eye(m) - A_f
        RB_f = np.moveaxis(np.linalg.solve(M, np.broadcast_to(B_f.astype(complex),
                                                              (nz, m, p))), 0, -1)
        G += np.tensordot(C_f, RB_f, axes=(1, 0)).reshape(p * p, nz)
    G = G.reshape(p, p, nz)
    if not parts:
        return G
    CR = np.empty((p, n, nz), dtype=complex)
    RB = np.empty((n, p, nz), dtype=complex)
    CR[:, :r] = C_rb[:, :, None] * e + CN[:, :, None] * e2
    RB[:r] = B_rb[:, :, None] * e + NB[:, :, None] * e2
    if modal is not None:
        CR[:, r:] = Vi.T @ (Cv[:, :, None] * d)  # C_f V diag(d) V^-1
        RB[r:] = (V @ (Bv[:, :, None] * d[:, None, :]).reshape(m, p * nz)).reshape(m, p, nz)
    elif m:
        RB[r:] = RB_f
        CRt_f = np.linalg.solve(np.swapaxes(M, 1, 2),
                                np.broadcast_to(C_f.T.astype(complex), (nz, m, p)))
        CR[:, r:] = np.moveaxis(np.swapaxes(CRt_f, 1, 2), 0, -1)
    return G, CR, RB


def _mul(X: np.ndarray, Y: np.ndarray) -> np.ndarray:
    """``X_k Y_k`` for ``(a, q, nf)`` and ``(q, s, nf)`` stacks, as ``q`` elementwise terms.

    The inner dimension ``q`` is the number of axes (or ``n + p``): a short loop of
    contiguous length-``nf`` products, faster than a batched ``matmul`` of small blocks.
    """
    out = X[:, 0, None] * Y[None, 0]
    for i in range(1, X.shape[1]):
        out += X[:, i, None] * Y[None, i]
    return out


def _gram(X: np.ndarray, Y: np.ndarray) -> np.ndarray:
    """``X_k^T Y_k`` for ``(q, a, nf)`` and ``(q, b, nf)`` stacks."""
    out = X[0, :, None] * Y[0, None]
    for p in range(1, X.shape[0]):
        out += X[p, :, None] * Y[p, None]
    return out


def _inv(M: np.ndarray) -> np.ndarray:
    """Inverse of a ``(p, p, nf)`` stack: closed form for ``p <= 2`` (the adjugate), else LU."""
    p = M.shape[0]
    if p == 1:
        return 1.0 / M
    if p == 2:
        a, b, c, d = M[0, 0], M[0, 1], M[1, 0], M[1, 1]
        out = np.empty_like(M)
        out[0, 0], out[0, 1], out[1, 0], out[1, 1] = d, -b, -c, a
        out /= a * d - b * c
        return out
    return np.ascontiguousarray(np.moveaxis(np.linalg.inv(np.moveaxis(M, -1, 0)), 0, -1))


def _eye_stack(nz: int, p: int) -> np.ndarray:
    """``(p, p, nf)`` identity stack."""
    out = np.zeros((p, p, nz), dtype=complex)
    for i in range(p):
        out[i, i] = 1.0
    return out


def _to_real(x: np.ndarray) -> np.ndarray:
    """Real residual vector of a complex array: real and imaginary parts interleaved (a view)."""
    return np.ascontiguousarray(x).reshape(-1).view(float)


def _jac_real(left: np.ndarray, CR: np.ndarray, RB: np.ndarray, right: np.ndarray,
              r: int) -> np.ndarray:
    """Real Jacobian of ``_to_real(left_k dG_k right_k)`` w.r.t. ``[vec A_f, vec B, vec C]``.

    ``dG = C R dA R B + C R dB + dC R B`` with ``R = (zI - A)^-1``; only the flexible
    block ``A[r:, r:]`` of ``A`` is free (the rigid-body block is fixed). Each column block
    is an outer product ``x_k[p, i] y_k[j, s]`` with ``x`` one of ``left C R`` and ``left``,
    ``y`` one of ``R B right`` and ``right``; all are written into one ``(n_par, q, s, nf)``
    complex array whose real view is the transposed real Jacobian (no concatenations).
    Shapes (frequency last): ``left (q, p, nf)``, ``CR (p, n, nf)``, ``RB (n, p, nf)``,
    ``right (p, s, nf)``; returns a ``(2 q s nf, n_par)`` view.
    """
    a = _mul(left, CR).transpose(1, 0, 2)[:, None, :, None, :]  # (n, 1, q, 1, nf)
    b = _mul(RB, right)[None, :, None, :, :]  # (1, n, 1, s, nf)
    n, q, s, nz = a.shape[0], left.shape[0], right.shape[1], left.shape[2]
    m, p = n - r, CR.shape[0]
    JT = np.empty((m * m + 2 * n * p, q, s, nz), dtype=complex)
    np.multiply(a[r:], b[:, r:], out=JT[: m * m].reshape(m, m, q, s, nz))
    np.multiply(a, right[None, :, None, :, :], out=JT[m * m: m * m + n * p].reshape(n, p, q, s, nz))
    np.multiply(left.transpose(1, 0, 2)[:, None, :, None, :], b,
                out=JT[m * m + n * p:].reshape(p, n, q, s, nz))
    return JT.reshape(JT.shape[0], -1).view(float).T


def _param_blocks(n: int, r: int, p: int) -> tuple[tuple[slice, slice], ...]:
    """Index ranges ``(x, y)`` of the three parameter blocks in :func:`_normal_equations`."""
    return ((slice(r, n), slice(r, n)), (slice(0, n), slice(n, n + p)),
            (slice(n, n + p), slice(0, n)))


def _normal_equations(left: np.ndarray, CR: np.ndarray, RB: np.ndarray, right: np.ndarray,
                      r: int, res: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``J^T J`` and ``J^T res`` of :func:`_jac_real` without forming ``J``.

    Every column of ``J`` is ``vec(x_a y_c^T)`` per line with ``x = left U``, ``U = [C R,
    I]`` (``p x (n + p)``), and ``y = right^T V^T``, ``V = [R B; I]``: the pair ``(a, c)``
    is ``(r + i, r + j)`` for ``A_f[i, j]``, ``(i, n + j)`` for ``B[i, j]`` and ``(n + i,
    j)`` for ``C[i, j]``. With the per-line Gram matrices ``GX = U^H (left^H left) U`` and
    ``GY = conj(V) (conj(right) right^T) V^T`` (both ``(n + p) x (n + p)``, through
    ``p x p`` cores), ``(J^H J)[(a, c), (b, d)] = sum_k GX_k[a, b] GY_k[c, d]`` and ``(J^H res)[(a,
    c)] = sum_k (U^H left^H res right^H V^H)_k[a, c]``; for the interleaved real stacking
    ``J^T J = Re J^H J``: the mixed-product rule ``(a (x) b)^H (c (x) d) = (a^H c)(b^H d)``
    of Kronecker products (Horn & Johnson, *Topics in Matrix Analysis*, 1991, Lemma
    4.2.10) applied per line. Each of the 6 pairs of parameter blocks is one real product
    ``(a_u a_v x 2 nf) (2 nf x b_u b_v)`` of interleaved real views: about ``nf n_par^2``
    multiplications instead of ``8 nf n_par^2`` for ``J^T J`` from ``J``, and no ``(16 nf x
    n_par)`` array is written.

    Parameters
    ----------
    left, CR, RB, right : numpy.ndarray
        As in :func:`_jac_real` (frequency last).
    r : int
        Rigid-body states.
    res : numpy.ndarray
        ``(q, s, nf)`` complex residual at the same parameter.

    Returns
    -------
    JTJ : numpy.ndarray
        ``(n_par, n_par)``.
    JTr : numpy.ndarray
        ``(n_par,)``.
    """
    p, n, nz = CR.shape
    U = np.concatenate([CR, _eye_stack(nz, p)], axis=1)  # (p, Q, nf)
    V = np.concatenate([RB, _eye_stack(nz, p)], axis=0)  # (Q, p, nf)
    lc = left.conj()
    Uc, Vc, rc = U.conj(), V.conj(), right.conj()
    T1 = _mul(_gram(lc, left), U)  # (left^H left) U, (p, Q, nf)
    GX = _gram(Uc, T1)  # (Q, Q, nf)
    Kc = _mul(right, rc.transpose(1, 0, 2))  # right right^H = conj(conj(right) right^T)
    T2 = _mul(Kc, Vc.transpose(1, 0, 2))  # (p, Q, nf)
    GYc = _mul(V, T2)  # conj(GY), (Q, Q, nf)
    blocks = _param_blocks(n, r, p)
    sizes = [(xs.stop - xs.start) * (ys.stop - ys.start) for xs, ys in blocks]
    off = np.concatenate([[0], np.cumsum(sizes)])
    JTJ = np.empty((off[-1], off[-1]))
    for u, (xu, yu) in enumerate(blocks):
        for v in range(u, len(blocks)):
            xv, yv = blocks[v]
            gx, gy = GX[xu, xv], GYc[yu, yv]
            (au, av), (bu, bv) = gx.shape[:2], gy.shape[:2]
            # Re sum_k gx_k gy_k as one real product of the interleaved (re, im) views
            T = (np.ascontiguousarray(gx).reshape(au * av, nz).view(float)
                 @ np.ascontiguousarray(gy).reshape(bu * bv, nz).view(float).T)
            T = T.reshape(au, av, bu, bv).transpose(0, 2, 1, 3).reshape(au * bu, av * bv)
            if u == v:
                T = 0.5 * (T + T.T)  # symmetric to rounding; exactly, as J^T J
            JTJ[off[u]:off[u + 1], off[v]:off[v + 1]] = T
            JTJ[off[v]:off[v + 1], off[u]:off[u + 1]] = T.T
    core = _mul(_gram(lc, res), rc.transpose(1, 0, 2))  # left^H res right^H, (p, p, nf)
    S = _gram(Uc, core)  # U^H core, (Q, p, nf)
    Z = np.tensordot(S, Vc, axes=([1, 2], [1, 2])).real  # sum_k S_k V_k^H, (Q, Q)
    JTr = np.concatenate([Z[xs, ys].ravel() for xs, ys in blocks])
    return JTJ, JTr


class _CoprimeProblem:
    """Weighted coprime-factor residual (10) with (12) and its analytic Jacobian.

    Arrays ending in ``_t`` are stored frequency last (see :func:`_response`).
    """

    def __init__(self, data: CoprimeFactorFRF, lcf: CoinnerLCF, weights: Weights,
                 st: Structure):
        f = data.f
        self.st = st
        self.z = unit_circle(f, float(lcf.De.dt))
        self.NoDo = data.NoDo
        self.De = freqresp(lcf.De, f)
        self.E = freqresp(lcf.Ne2, f) @ np.linalg.inv(freqresp(weights.V2, f))  # Ne~2 V2^-1
        Wy, Wu = freqresp(weights.Wy, f), freqresp(weights.Wu, f)
        self.W = _block_diag(Wy, Wu)

        def last(x):
            return np.ascontiguousarray(np.moveaxis(x, 0, -1))

        self.NoDo_t, self.De_t, self.E_t = last(self.NoDo), last(self.De), last(self.E)
        self.Wy_t, self.Wu_t = last(Wy), last(Wu)
        self.I_t = _eye_stack(f.size, st.p)
        self.sqrt_w = np.full(f.size, 1.0 / np.sqrt(f.size))
        self.njev = 0

    def _factor_parts(self, G: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``N^ = G D^`` and ``D^ = (De~ + E G)^-1`` of (12), frequency last."""
        D = _inv(self.De_t + _mul(self.E_t, G))
        return _mul(G, D), D

    def factors(self, G: np.ndarray) -> np.ndarray:
        """``[N^; D^]`` of (12), ``(nf, 2 p, p)``, for ``G`` as returned by :func:`_response`."""
        return np.moveaxis(np.concatenate(self._factor_parts(G), axis=0), -1, 0)

    def _weighted_error_t(self, theta: np.ndarray) -> np.ndarray:
        N, D = self._factor_parts(_response(theta, self.st, self.z, parts=False))
        p = self.st.p
        out = np.empty((2 * p, p, self.z.size), dtype=complex)
        out[:p] = _mul(self.Wy_t, self.NoDo_t[:p] - N)
        out[p:] = _mul(self.Wu_t, self.NoDo_t[p:] - D)
        return out

    def weighted_error(self, theta: np.ndarray) -> np.ndarray:
        """``W_k ([No; Do]_k - [N^; D^]_k)``, ``(nf, 2 p, p)``."""
        return np.moveaxis(self._weighted_error_t(theta), -1, 0)

    def residual(self, theta: np.ndarray) -> np.ndarray:
        return _to_real(self.sqrt_w * self._weighted_error_t(theta))

    def _jacobian_parts(self, theta: np.ndarray):
        """``(left, C R, R B, right)`` with ``d residual = left dP^ right`` (frequency last)."""
        self.njev += 1
        G, CR, RB = _response(theta, self.st, self.z)
        N, D = self._factor_parts(G)
        p = self.st.p
        left = np.empty((2 * p, p, self.z.size), dtype=complex)  # -sqrt(w) W [I - N^ E; -D^ E]
        left[:p] = -self.sqrt_w * _mul(self.Wy_t, self.I_t - _mul(N, self.E_t))
        left[p:] = self.sqrt_w * _mul(self.Wu_t, _mul(D, self.E_t))
        return left, CR, RB, D

    def jacobian(self, theta: np.ndarray) -> np.ndarray:
        """``d residual / d theta``: ``-sqrt(w) W [I - N^ E; -D^ E] dP^ D^`` (module docstring)."""
        return _jac_real(*self._jacobian_parts(theta), self.st.r)

    def normal_equations(self, theta: np.ndarray, res: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(J^T J, J^T res)`` at ``theta`` by :func:`_normal_equations` (``res = residual(theta)``)."""
        return _normal_equations(*self._jacobian_parts(theta), self.st.r,
                                 res.view(complex).reshape(2 * self.st.p, self.st.p,
                                                           self.z.size))


class _PlainProblem:
    """Plant residual ``w_k (P_data_k - P^_k)`` (``w_k = 1``: unweighted) and its Jacobian."""

    def __init__(self, P: np.ndarray, f: np.ndarray, st: Structure,
                 line_weights: np.ndarray | None = None, *, dt: float):
        self.st = st
        self.z = unit_circle(f, dt)
        self.w = np.ones(f.size) if line_weights is None else np.asarray(line_weights, dtype=float)
        self.P = P
        self.P_t = np.ascontiguousarray(np.moveaxis(P, 0, -1))
        self.njev = 0
        self.left = -self.w * _eye_stack(f.size, st.p)
        self.right = _eye_stack(f.size, st.p)

    def residual(self, theta: np.ndarray) -> np.ndarray:
        return _to_real(self.w * (self.P_t - _response(theta, self.st, self.z, parts=False)))

    def jacobian(self, theta: np.ndarray) -> np.ndarray:
        self.njev += 1
        _, CR, RB = _response(theta, self.st, self.z)
        return _jac_real(self.left, CR, RB, self.right, self.st.r)

    def normal_equations(self, theta: np.ndarray, res: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(J^T J, J^T res)`` at ``theta`` by :func:`_normal_equations`."""
        self.njev += 1
        _, CR, RB = _response(theta, self.st, self.z)
        return _normal_equations(self.left, CR, RB, self.right, self.st.r,
                                 res.view(complex).reshape(self.st.p, self.st.p, self.z.size))


def levenberg_marquardt(residual, jacobian, theta: np.ndarray, max_iter: int = 100,
                        ftol: float = 1e-10, feasible=None,
                        normal_equations=None) -> tuple[np.ndarray, int]:
    """Levenberg-Marquardt with Marquardt scaling on the normal equations.

    Parameters
    ----------
    residual, jacobian : callable
        ``r(theta)`` (real vector) and ``dr/dtheta`` (real matrix); ``jacobian`` is not
        called (and may be ``None``) when ``normal_equations`` is given.
    theta : numpy.ndarray
        Start.
    max_iter : int
        Maximum number of Jacobian evaluations (Gauss-Newton steps).
    ftol : float
        Stop when an accepted step lowers the cost by less than this fraction.
    feasible : callable, optional
        ``feasible(theta) -> bool``; a trial step into an infeasible point is rejected like
        a step that raises the cost (more damping), so a feasible start stays feasible.
    normal_equations : callable, optional
        ``normal_equations(theta, r) -> (J^T J, J^T r)`` at ``theta`` with ``r =
        residual(theta)``, for problems that form them without the Jacobian (as
        :func:`_normal_equations`); the iterates are the same as with ``jacobian``.

    Returns
    -------
    theta : numpy.ndarray
        The minimiser found.
    iterations : int
        Jacobian evaluations used.

    Notes
    -----
    ``scipy.optimize.least_squares(method="lm")`` factors the full ``(2 nf p m) x n_par``
    Jacobian by MINPACK's unblocked QR, ~100 times slower here than forming
    ``J^T J`` (``n_par`` <= ~100) with BLAS; the redundant directions of the full
    state-space parametrization are handled by the damping. The normal equations lose
    accuracy only near machine precision of the cost, far below any criterion of interest.
    ``method="trf"`` (trust region with an SVD of the scaled Jacobian per iteration) from
    the same start reaches the same cost where this solve converges, in 30-50 times the
    time (``bench/bench_fit.py``), and on a start that creeps (the slow unweighted start of
    the default data) a 0.2 % lower cost after 156 instead of 60 Jacobians.
    """
    r = residual(theta)
    cost = float(r @ r)
    lam = 1e-4
    it = 0
    while it < max_iter:
        if normal_equations is not None:
            H, g = normal_equations(theta, r)
        else:
            J = jacobian(theta)
            g = J.T @ r
            H = J.T @ J
        it += 1
        d = np.maximum(np.diag(H), 1e-30 * max(np.diag(H).max(), 1e-300))
        improved = False
        for _ in range(30):
            try:
                step = -np.linalg.solve(H + lam * np.diag(d), g)
            except np.linalg.LinAlgError:
                lam *= 10.0
                continue
            trial = theta + step
            if feasible is not None and not feasible(trial):
                lam *= 4.0
                continue
            r_new = residual(trial)
            cost_new = float(r_new @ r_new) if np.all(np.isfinite(r_new)) else np.inf
            if cost_new < cost:
                rel = (cost - cost_new) / max(cost, 1e-300)
                theta, r, cost = trial, r_new, cost_new
                lam = max(lam / 5.0, 1e-12)
                improved = True
                break
            lam *= 4.0
        if not improved or rel < ftol:
            break
    return theta, it


# ---------------------------------------------------------------------------------------
# frequency-domain subspace initialisation


def fd_subspace(P: np.ndarray, f: np.ndarray, n: int, q: int,
                line_weights: np.ndarray | None = None, *, dt: float
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Frequency-domain subspace estimate of a strictly proper ``(A, B, C)`` of order ``n``.

    Parameters
    ----------
    P : numpy.ndarray
        ``(nf, p, m)`` frequency response at ``z_k = exp(j 2 pi f_k dt)``.
    f : numpy.ndarray
        ``(nf,)`` frequencies [Hz].
    n : int
        Model order.
    q : int
        Block rows of the data matrix (``q > n / p``).
    line_weights : numpy.ndarray, optional
        ``(nf,)`` positive weight per line (emphasis of the fit).
    dt : float
        Sample time [s] of the data.

    Returns
    -------
    A, B, C : numpy.ndarray
        Unstructured realization (``n x n``, ``n x m``, ``p x n``), ``D = 0``;
        :func:`structured_start` imposes the rigid-body poles on it.

    Notes
    -----
    McKelvey, Akcay, Ljung (1996), Algorithm 1 (discrete time): with
    ``Y = [z_k^i P_k]`` and ``U = [z_k^i I]`` (rows ``i = 0..q-1``, columns the lines,
    real and imaginary parts side by side), the range of the extended observability
    matrix is the dominant left singular subspace of ``Y`` projected on the orthogonal
    complement of the row space of ``U``. ``A`` follows from its shift invariance, ``C``
    from its first block row, ``B`` from weighted linear least squares.
    """
    nf, p, m = P.shape
    z = unit_circle(f, dt)
    w = np.ones(nf) if line_weights is None else np.asarray(line_weights, dtype=float)
    powers = z[None, :] ** np.arange(q)[:, None]  # (q, nf)
    Y = (powers[:, None, :, None, None] * P[None, None, :, :, :])  # (q, 1, nf, p, m)
    Y = np.transpose(Y[:, 0], (0, 2, 1, 3)).reshape(q * p, nf * m)
    U = (powers[:, None, :, None, None] * np.eye(m)[None, None, None])
    U = np.transpose(U[:, 0], (0, 2, 1, 3)).reshape(q * m, nf * m)
    cw = np.repeat(w, m)
    Y = Y * cw
    U = U * cw
    Yr = np.hstack([Y.real, Y.imag])
    Ur = np.hstack([U.real, U.imag])
    # LQ of [U; Y]: the projection of Y on the complement of row(U) is L22 Q2
    _, Rm = np.linalg.qr(np.vstack([Ur, Yr]).T, mode="reduced")
    L = Rm.T
    L22 = L[q * m:, q * m:]
    Us, _, _ = np.linalg.svd(L22)
    O = Us[:, :n]
    C = O[:p]
    A = np.linalg.lstsq(O[:-p], O[p:], rcond=None)[0]
    # B by weighted linear least squares: P_k = C (z_k I - A)^-1 B
    CR = np.swapaxes(np.linalg.solve(np.swapaxes(z[:, None, None] * np.eye(n) - A, 1, 2),
                                     np.broadcast_to(C.T.astype(complex), (nf, n, p))), 1, 2)
    # vec_rows(CR B) for each column j of B: P_k[:, j] = CR_k B[:, j]
    Mtx = (w[:, None, None] * CR).reshape(nf * p, n)
    rhs = (w[:, None, None] * P).reshape(nf * p, m)
    B = np.linalg.lstsq(np.vstack([Mtx.real, Mtx.imag]), np.vstack([rhs.real, rhs.imag]),
                        rcond=None)[0]
    return A, B, C


def _input_ls(P: np.ndarray, z: np.ndarray, A: np.ndarray, C: np.ndarray,
              w: np.ndarray) -> np.ndarray:
    """``B`` minimising ``sum_k w_k^2 ||P_k - C (z_k I - A)^-1 B||_F^2`` (linear in ``B``)."""
    nf, p, _ = P.shape
    n = A.shape[0]
    CR = np.swapaxes(np.linalg.solve(np.swapaxes(z[:, None, None] * np.eye(n) - A, 1, 2),
                                     np.broadcast_to(C.T.astype(complex), (nf, n, p))), 1, 2)
    Mtx = (w[:, None, None] * CR).reshape(nf * p, n)
    rhs = (w[:, None, None] * P).reshape(nf * p, -1)
    Mr = np.vstack([Mtx.real, Mtx.imag])
    scale = np.linalg.norm(Mr, axis=0)
    scale[scale == 0] = 1.0
    B = np.linalg.lstsq(Mr / scale, np.vstack([rhs.real, rhs.imag]), rcond=None)[0]
    return B / scale[:, None]


def structured_start(P: np.ndarray, f: np.ndarray, A: np.ndarray, C: np.ndarray,
                     st: Structure, line_weights: np.ndarray | None = None, *,
                     dt: float) -> np.ndarray:
    """Impose the rigid-body structure on an unstructured ``(A, C)`` and re-fit ``B``.

    Parameters
    ----------
    P : numpy.ndarray
        ``(nf, p, p)`` plant FRF.
    f : numpy.ndarray
        ``(nf,)`` frequencies [Hz].
    A, C : numpy.ndarray
        Order-``n`` unstructured estimate (e.g. from :func:`fd_subspace`).
    st : Structure
        Target structure (``r`` poles at ``z = 1``).
    line_weights : numpy.ndarray, optional
        ``(nf,)`` weight per line of the least-squares fit of ``B``.
    dt : float
        Sample time [s] of the data.

    Returns
    -------
    numpy.ndarray
        Parameter vector of ``st``.

    Notes
    -----
    The real Schur form of ``A`` is ordered so that the ``r`` eigenvalues closest to
    ``z = 1`` (the rigid-body cluster a subspace estimate places near 1) lead; a Sylvester
    equation decouples them, and the trailing block with its output map gives the free
    flexible part ``(A_f, C_f)``. The leading block is replaced by the exact rigid-body
    block of :class:`Structure` with the output map :meth:`Structure.c_rb`, which with a
    free ``B_rb`` realises any ``R2 / (z - 1)^2 + R1 / (z - 1)``. ``B = [B_rb; B_f]``
    then follows by linear least squares over all lines. For noise-free data of the
    true order the subspace estimate is exact, so this start is exact too. If a complex
    pair straddles the cut, the cluster takes one eigenvalue more and the flexible part is
    padded with a state at ``z = 0``.
    """
    n, r, m = st.n, st.r, st.nf
    w = np.ones(f.size) if line_weights is None else np.asarray(line_weights, float)
    A_f = np.zeros((m, m))
    C_f = np.zeros((st.p, m))
    if m > 0:
        d = np.sort(np.abs(np.linalg.eigvals(A) - 1.0))
        k = r
        if 0 < k < n and d[k] == d[k - 1]:
            k += 1  # a conjugate pair straddles the cut: both go to the cluster
        cut = -1.0 if k == 0 else (np.inf if k >= n else 0.5 * (d[k - 1] + d[k]))
        T, Z, sdim = scipy.linalg.schur(A, output="real",
                                        sort=lambda x, y: abs(complex(x, y) - 1.0) < cut)
        Cz = C @ Z
        Cf_all = Cz[:, sdim:]
        if 0 < sdim < n:
            X = scipy.linalg.solve_sylvester(T[:sdim, :sdim], -T[sdim:, sdim:],
                                             -T[:sdim, sdim:])
            Cf_all = Cz[:, :sdim] @ X + Cf_all
        Af_all = T[sdim:, sdim:]
        kf = min(n - sdim, m)
        if 0 < kf < n - sdim and Af_all[kf, kf - 1] != 0.0:
            kf -= 1  # keep 2x2 bumps of the quasi-triangular form whole
        A_f[:kf, :kf] = Af_all[:kf, :kf]
        C_f[:, :kf] = Cf_all[:, :kf]
        if kf < m:  # padding state(s) at z = 0 with a small output map
            C_f[0, kf:] = 1e-3 * max(float(np.abs(Cf_all).max(initial=0.0)), 1e-12)
    Cfull = np.hstack([st.c_rb(), C_f])
    Afull = np.zeros((n, n))
    Afull[:r, :r] = st.a_rb()
    Afull[r:, r:] = A_f
    B = _input_ls(P, unit_circle(f, dt), Afull, Cfull, w)
    return st.pack(A_f, B, Cfull)


# ---------------------------------------------------------------------------------------
# fits


def _check_fit_inputs(data: CoprimeFactorFRF, lcf: CoinnerLCF, weights: Weights,
                      C: control.StateSpace) -> tuple[int, float]:
    """The number of axes ``p`` and the sample time of a control-relevant fit's inputs.

    ``p`` is taken from the controller (square ``p x p``); ``[No; Do]`` must be
    ``(nf, 2p, p)``, ``De~`` ``p x p``, ``Ne~`` ``p x 2p`` and every weight ``p x p``, all
    with ``C``'s ``dt`` (:func:`rcrid_nodes.lti.check_same_sample_time`).
    """
    if not isinstance(C, control.StateSpace) or not control.isdtime(C, strict=True):
        raise SampleTimeError("fit: the controller C must be a discrete-time "
                              "control.StateSpace with a numeric dt")
    p = C.noutputs
    if C.ninputs != p:
        raise FitDimensionError(f"fit: the controller C must be square n x n, got "
                                f"{C.noutputs} x {C.ninputs}")
    shape = np.shape(data.NoDo)
    if len(shape) != 3 or shape[1:] != (2 * p, p) or shape[0] != np.size(data.f):
        raise FitDimensionError(f"fit: [No; Do] must have shape (nf, {2 * p}, {p}) for the "
                                f"{p} x {p} controller with nf = {np.size(data.f)} lines, "
                                f"got {shape}")
    dt = float(C.dt)
    systems = {"De~ (lcf.De)": (lcf.De, (p, p)), "Ne~ (lcf.Ne)": (lcf.Ne, (p, 2 * p))}
    systems.update({f"weight {k}": (getattr(weights, k), (p, p))
                    for k in ("Wy", "Wu", "V2", "V1")})
    for name, (sys, want) in systems.items():
        if (sys.noutputs, sys.ninputs) != want:
            raise FitDimensionError(f"fit: {name} must be {want[0]} x {want[1]} for the "
                                    f"{p} x {p} controller, got {sys.noutputs} x {sys.ninputs}")
        if not control.isdtime(sys, strict=True):
            raise SampleTimeError(f"fit: {name} must be discrete-time with a numeric dt")
        check_same_sample_time(float(sys.dt), f"fit: {name}", dt, "the controller C")
    return p, dt


def _check_order(n: int, rigid_body_poles: int) -> None:
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
        raise FitError(f"model order must be a positive integer, got {n!r}")
    if rigid_body_poles < 0:
        raise FitError(f"rigid_body_poles must be >= 0, got {rigid_body_poles}")
    if n < rigid_body_poles:
        raise OrderTooLowError(
            f"model order n = {n} is below the {rigid_body_poles} integrating (rigid-body) "
            f"poles the data require (double integrator per axis); use n >= {rigid_body_poles}"
        )


def _system(theta: np.ndarray, st: Structure, dt: float) -> control.StateSpace:
    A, B, C = st.unpack(theta)
    return control.ss(A, B, C, np.zeros((st.p, st.p)), dt)


def _starts(P: np.ndarray, f: np.ndarray, st: Structure, weighted: np.ndarray | None,
            n_starts: int, *, dt: float) -> list[tuple[str, np.ndarray]]:
    n = st.n
    qs = [n + 1, 2 * n, n // 2 + 2]
    specs = []
    for q in qs:
        if weighted is not None:
            specs.append((f"subspace q={q}, control-relevant line weights", q, weighted))
        specs.append((f"subspace q={q}, unweighted", q, None))

    def start(spec: tuple[str, int, np.ndarray | None]) -> np.ndarray | None:
        _, q, w = spec
        try:
            A, _, Cs = fd_subspace(P, f, n, q, w, dt=dt)
            return structured_start(P, f, A, Cs, st, w, dt=dt)
        except (np.linalg.LinAlgError, ValueError):
            return None

    # independent starts side by side (numpy releases the GIL in LAPACK), in their order
    specs = specs[:n_starts]
    with ThreadPoolExecutor(max_workers=max(1, min(len(specs), 2)),
                            thread_name_prefix="rcrid-fit-start") as pool:
        thetas = list(pool.map(start, specs))
    return [(name, theta) for (name, _, _), theta in zip(specs, thetas, strict=True)
            if theta is not None and np.all(np.isfinite(theta))]


def _dense_performance(P_hat: control.StateSpace, C: control.StateSpace, weights: Weights,
                       f_lines: np.ndarray) -> tuple[float, int]:
    """``J(P^, C) = || W T(P^, C) V ||_inf`` (1) on a log grid up to Nyquist plus the lines."""
    f = np.unique(np.concatenate([np.geomspace(0.1, 0.5 / float(C.dt) * 0.999, 4000), f_lines]))
    T, W, V = _closed_loop_and_weights(P_hat, C, weights, f)
    return float(np.linalg.norm(W @ T @ V, ord=2, axis=(1, 2)).max()), int(f.size)


def _closed_loop_and_weights(P_hat: control.StateSpace, C: control.StateSpace, weights: Weights,
                             f: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``T(P^, C)`` (2), ``W = diag(Wy, Wu)`` and ``V = diag(V2, V1)`` at ``f``, each (nf, 2p, 2p)."""
    P = freqresp(P_hat, f)
    Cf = freqresp(C, f)
    p = P.shape[1]
    S = np.linalg.inv(np.eye(p) + Cf @ P)
    CI = np.concatenate([Cf, np.broadcast_to(np.eye(p), (f.size, p, p))], axis=2)
    T = np.concatenate([P @ S, S], axis=1) @ CI
    W = _block_diag(freqresp(weights.Wy, f), freqresp(weights.Wu, f))
    V = _block_diag(freqresp(weights.V2, f), freqresp(weights.V1, f))
    return T, W, V


def _block_diag(X: np.ndarray, Y: np.ndarray) -> np.ndarray:
    """``diag(X_k, Y_k)`` per line of two ``(nf, p, p)`` responses, ``(nf, 2p, 2p)``."""
    nf, p, _ = X.shape
    out = np.zeros((nf, 2 * p, 2 * p), dtype=complex)
    out[:, :p, :p] = X
    out[:, p:, p:] = Y
    return out


#: Two weighted fits are the same model when their weighted errors (10) differ by at most
#: this fraction of the criterion at every line (converged solves from different starts
#: that reach one minimum agree to ~1e-5 in any state coordinates; distinct minima differ
#: by O(1)).
SAME_MODEL_RTOL = 1e-4


def _same_model(err: np.ndarray, err0: np.ndarray, crit: float) -> bool:
    """Whether two weighted errors ``(nf, 2p, p)`` belong to the same model (``SAME_MODEL_RTOL``)."""
    d = np.linalg.norm(err - err0, ord=2, axis=(1, 2)).max()
    return bool(d <= SAME_MODEL_RTOL * crit)


@dataclass(frozen=True)
class _Step:
    """One solve of a start: parameters, per-line weighted error norms, criterion."""

    theta: np.ndarray
    s: np.ndarray
    crit: float
    stable: bool


@dataclass(frozen=True)
class _FirstSolve:
    step: _Step
    err: np.ndarray
    njev: int


def _solve(prob: _CoprimeProblem, theta: np.ndarray, max_iter: int, st: Structure,
           dt: float, C: control.StateSpace) -> tuple[_Step, np.ndarray]:
    """Levenberg-Marquardt from ``theta`` with the line weights of ``prob``."""
    theta, _ = levenberg_marquardt(prob.residual, prob.jacobian, theta, max_iter=max_iter,
                                   normal_equations=prob.normal_equations)
    err = prob.weighted_error(theta)
    s = np.linalg.norm(err, ord=2, axis=(1, 2))
    if not np.all(np.isfinite(s)):
        return _Step(theta, s, float("nan"), False), err
    stable = bool(max(abs(closed_loop_poles(_system(theta, st, dt), C))) < 1.0)
    return _Step(theta, s, float(s.max()), stable), err


def _first_solve(prob: _CoprimeProblem, theta: np.ndarray, max_iter: int, st: Structure,
                 dt: float, C: control.StateSpace) -> _FirstSolve:
    """The uniformly weighted solve of a start (on a copy of ``prob``: its own weights)."""
    prob = copy.copy(prob)
    prob.njev = 0
    prob.sqrt_w = np.full(prob.z.size, 1.0 / np.sqrt(prob.z.size))
    step, err = _solve(prob, theta, max_iter, st, dt, C)
    return _FirstSolve(step, err, prob.njev)


def _lawson_steps(prob: _CoprimeProblem, first: _Step, lawson_iterations: int,
                  lawson_max_iter: int, st: Structure, dt: float, C: control.StateSpace
                  ) -> tuple[list[_Step], int]:
    """Lawson reweighting steps after a start's first solve; the steps and the Jacobians."""
    prob = copy.copy(prob)
    prob.njev = 0
    nf = first.s.size
    wl = np.full(nf, 1.0 / nf)
    step, steps = first, []
    for _ in range(lawson_iterations):
        wl = wl * step.s
        wl = np.maximum(wl / wl.sum(), 1e-12 / nf)
        wl /= wl.sum()
        prob.sqrt_w = np.sqrt(wl)
        step, _ = _solve(prob, step.theta, lawson_max_iter, st, dt, C)
        if not np.all(np.isfinite(step.s)):
            break
        steps.append(step)
    return steps, prob.njev


def fit_control_relevant(
    data: CoprimeFactorFRF,
    lcf: CoinnerLCF,
    weights: Weights,
    C: control.StateSpace,
    n: int = 8,
    rigid_body_poles: int | None = None,
    n_starts: int = 3,
    lawson_iterations: int = 10,
    max_iter: int = 60,
    lawson_max_iter: int = 10,
    parallel: str = "threads",
) -> FitResult:
    """Control-relevant nominal model of McMillan degree ``n`` by the coprime-factor fit (10).

    Parameters
    ----------
    data : rcrid_nodes.frf.CoprimeFactorFRF
        ``[No; Do]`` at the identification lines (from :func:`rcrid_nodes.frf.coprime_factor_frf`).
    lcf : CoinnerLCF
        ``{Ne~, De~}`` of ``[C V2, V1]`` used to form ``data``.
    weights : Weights
        Criterion weights; ``Wy``, ``Wu`` weight the residual, ``V2`` enters (12).
    C : control.StateSpace
        The experimental controller Cexp.
    n : int
        McMillan degree of ``P^`` (default 8: two rigid-body modes, two resonances).
    rigid_body_poles : int, optional
        Poles held exactly at ``z = 1`` (default ``2 p`` for ``p`` axes: a double
        integrator per axis, known from the mechanics), as a fixed block of ``A``
        (:class:`Structure`); the other ``n - rigid_body_poles`` states are free. ``n``
        below it is refused.
    n_starts : int
        Subspace initialisations tried (row dimensions ``q`` and line weightings). A start
        whose first solve reaches the model of an earlier one is not reweighted again.
    lawson_iterations : int
        Lawson reweighting steps per start (0: the weighted 2-norm fit only).
    max_iter : int
        Gauss-Newton steps of the first Levenberg-Marquardt solve of a start.
    lawson_max_iter : int
        Gauss-Newton steps of each warm-started solve after a reweighting.
    parallel : {"threads", "processes"}
        ``"processes"``: the starts' solves run side by side in forked workers
        (:mod:`rcrid_nodes.side_by_side`); ``"threads"``: one after the other (threads
        would only contend for the GIL). The same result.

    Returns
    -------
    FitResult
        The best model over starts and reweighting steps that ``C`` stabilizes.

    Raises
    ------
    OrderTooLowError
        If ``n < rigid_body_poles``.
    NotStabilizingError
        If ``C`` stabilizes none of the fitted models (Theorem 3 needs a stabilized
        model; the factors (12) would be unstable).
    FitDimensionError
        ``C`` not square ``p x p``, or data ``(nf, 2p, p)``, factors or weights of other
        sizes.
    rcrid_nodes.errors.SampleTimeMismatchError
        ``C``, ``lcf`` and ``weights`` with different ``dt`` (the fit's unit-circle map and
        its dense grid up to ``0.5 / dt`` use ``C.dt``).
    FitError
        Bad options or data.

    Notes
    -----
    Minimises (10), which equals (9) by Theorem 3 because ``Ne~`` is co-inner. ``P^``
    has exactly ``rigid_body_poles`` poles at ``z = 1`` (a fixed block of ``A``) and
    ``D = 0``; ``C`` must stabilize it, so ``N^``, ``D^`` of (12) are stable (``D^`` then
    has the transmission zeros at ``z = 1``). See the module docstring for the
    parametrization, the algorithm and how the residual, ``J^T J`` and ``J^T r`` are
    evaluated (modal resolvent, Gram normal equations).
    """
    t0 = time.perf_counter()
    p, dt = _check_fit_inputs(data, lcf, weights, C)
    if rigid_body_poles is None:
        rigid_body_poles = rigid_body_default(p)
    _check_order(n, rigid_body_poles)
    if not np.all(np.isfinite(data.NoDo)):
        raise FitError("coprime-factor data [No; Do] contain NaN or Inf")
    st = Structure(int(n), int(rigid_body_poles), p)
    prob = _CoprimeProblem(data, lcf, weights, st)
    f = data.f
    # plant response from the data for the initialisation only: Po = No Do^-1
    P_data = data.NoDo[:, :p] @ np.linalg.inv(data.NoDo[:, p:])
    # control-relevant line weight: first-order gain from a plant error to the residual
    ND0 = data.NoDo
    L0 = np.concatenate([np.eye(p) - ND0[:, :p] @ prob.E, -ND0[:, p:] @ prob.E], axis=1)
    cr_w = (np.linalg.norm(prob.W @ L0, ord=2, axis=(1, 2))
            * np.linalg.norm(ND0[:, p:], ord=2, axis=(1, 2)))
    starts = _starts(P_data, f, st, cr_w, n_starts, dt=dt)
    if not starts:
        raise FitError("no subspace initialisation could be computed from the data")
    # first (uniformly weighted) solve of every start, then the Lawson sequences of the
    # starts that reached a model of their own; both side by side (rcrid_nodes.side_by_side)
    # with forked workers, one after the other otherwise. The replay below takes the steps
    # in the order of a single loop over starts and steps: the same result either way.
    from rcrid_nodes.side_by_side import side_by_side

    def run(tasks):
        return side_by_side(tasks, parallel, threads=False)

    firsts = run([partial(_first_solve, prob, theta, max_iter, st, dt, C)
                  for _, theta in starts])
    njev = sum(fs.njev for fs in firsts)
    kept: list[int] = []
    reached: list[np.ndarray] = []  # weighted errors after the first solve of each start
    for i, fs in enumerate(firsts):
        if not np.all(np.isfinite(fs.step.s)):
            continue
        if any(_same_model(fs.err, e0, fs.step.crit) for e0 in reached):
            continue  # the weighted fit of an earlier start: same Lawson sequence
        reached.append(fs.err)
        kept.append(i)
    sequences = run([partial(_lawson_steps, prob, firsts[i].step, lawson_iterations,
                             lawson_max_iter, st, dt, C) for i in kept])
    best: tuple[float, np.ndarray, np.ndarray, str] | None = None
    unstable_seen = 0
    for i, (steps, nj) in zip(kept, sequences, strict=True):
        njev += nj
        for step in [firsts[i].step, *steps]:
            if not step.stable:
                unstable_seen += 1
            elif best is None or step.crit < best[0]:
                best = (step.crit, step.theta.copy(), step.s, starts[i][0])
    if best is None:
        raise NotStabilizingError(
            f"the controller does not stabilize any fitted order-{n} model "
            f"({unstable_seen} candidates from {len(starts)} starts had unstable closed loops)"
        )
    crit, theta, s, name = best
    P_hat = _system(theta, st, dt)
    N_hat, D_hat = control_relevant_rcf(P_hat, lcf, weights, C)
    perf, n_grid = _dense_performance(P_hat, C, weights, f)
    return FitResult(
        P_hat=P_hat, N_hat=N_hat, D_hat=D_hat, order=n, criterion=crit,
        criterion_per_line=s, performance=perf, performance_grid=n_grid, f=f,
        iterations=njev, lawson_iterations=lawson_iterations, starts=len(starts),
        best_start=name, wall_time=time.perf_counter() - t0, rigid_body_poles=st.r,
    )


def _flexible_stable(st: Structure):
    """Feasibility test for :func:`levenberg_marquardt`: ``A_f`` has all poles in ``|z| < 1``."""
    m = st.nf

    def feasible(theta: np.ndarray) -> bool:
        if m == 0:
            return True
        ev = np.linalg.eigvals(theta[: m * m].reshape(m, m))
        return bool(np.all(np.isfinite(ev)) and np.max(np.abs(ev)) < 1.0)

    return feasible


def fit_plain_ls(frf_P: np.ndarray, f: np.ndarray, n: int = 8,
                 rigid_body_poles: int | None = None, max_iter: int = 200,
                 line_weights: np.ndarray | None = None,
                 stable_flexible: bool = True, *, dt: float) -> PlainFit:
    """Baseline: order-``n`` model by plain unweighted least squares on the plant FRF.

    Parameters
    ----------
    frf_P : numpy.ndarray
        ``(nf, p, p)`` plant FRF (e.g. :attr:`rcrid_nodes.frf.ClosedLoopFRF.plant`).
    f : numpy.ndarray
        ``(nf,)`` frequencies [Hz].
    n : int
        McMillan degree.
    rigid_body_poles : int, optional
        Poles held exactly at ``z = 1``, as in :func:`fit_control_relevant` (default
        ``2 p``).
    max_iter : int
        Gauss-Newton steps of the Levenberg-Marquardt solve.
    line_weights : numpy.ndarray, optional
        ``(nf,)`` weight ``w_k`` per line; ``None`` (default) is the plain unweighted fit.
        ``w_k = 1 / sigma_k`` with the FRF's noise level gives the classical
        noise-weighted (open-loop, not control-relevant) fit.
    stable_flexible : bool
        Keep the free part ``A_f`` stable (default): Levenberg-Marquardt rejects steps
        that would move one of its poles onto or outside the unit circle. The mechanics
        has damped flexible modes, so this is part of the model structure, not a
        weighting. Without it the unweighted fit spends free poles on noise at the lowest
        lines and may end with unstable ones.
    dt : float
        Sample time [s] of the data (the model's ``dt``).

    Returns
    -------
    PlainFit
        Model minimising ``sum_k w_k^2 ||P_data_k - P^_k||_F^2``.

    Raises
    ------
    OrderTooLowError
        If ``n < rigid_body_poles``.
    FitDimensionError
        ``frf_P`` not ``(nf, p, p)`` with ``nf = f.size``.

    Notes
    -----
    Same parametrization (:class:`Structure`: ``rigid_body_poles`` poles fixed at
    ``z = 1``, ``n - rigid_body_poles`` free states), start (:func:`structured_start` on
    an unweighted subspace estimate) and optimizer as :func:`fit_control_relevant`, no
    Lawson steps: the classical open-loop fit the paper's control-relevant criterion (9)
    is compared against. Whether ``Cexp`` stabilizes the result is not checked here.
    On closed-loop data the plant FRF at the lowest lines is dominated by noise (the loop
    suppresses the excitation's effect on ``y``), and an unweighted fit follows that
    noise.
    """
    t0 = time.perf_counter()
    P = np.asarray(frf_P)
    f = np.asarray(f, dtype=float)
    if P.ndim != 3 or P.shape[1] != P.shape[2] or P.shape[0] != f.size:
        raise FitDimensionError(f"fit_plain_ls: the plant FRF must be (nf, p, p) square with "
                                f"nf = {f.size} lines, got shape {P.shape}")
    p = P.shape[1]
    if rigid_body_poles is None:
        rigid_body_poles = rigid_body_default(p)
    _check_order(n, rigid_body_poles)
    if not np.all(np.isfinite(P)):
        raise FitError("plant FRF contains NaN or Inf")
    st = Structure(int(n), int(rigid_body_poles), p)
    if line_weights is not None:
        line_weights = np.asarray(line_weights, dtype=float)
        if line_weights.shape != f.shape or not np.all(np.isfinite(line_weights)) \
                or np.any(line_weights < 0):
            raise FitError(f"line_weights must be {f.size} finite non-negative numbers")
    prob = _PlainProblem(P, f, st, line_weights, dt=dt)
    A, _, Cs = fd_subspace(P, f, n, 2 * n, line_weights, dt=dt)
    theta = structured_start(P, f, A, Cs, st, line_weights, dt=dt)
    feasible = _flexible_stable(st) if stable_flexible else None
    if feasible is not None and not feasible(theta):
        m = st.nf
        ev, V = np.linalg.eig(theta[: m * m].reshape(m, m))
        ev = np.where(np.abs(ev) >= 0.999, 0.999 * ev / np.abs(ev), ev)  # reflect inside
        theta[: m * m] = np.real(V @ np.diag(ev) @ np.linalg.inv(V)).ravel()
    theta, _ = levenberg_marquardt(prob.residual, prob.jacobian, theta, max_iter=max_iter,
                                   feasible=feasible, normal_equations=prob.normal_equations)
    P_hat = _system(theta, st, dt)
    rms = float(np.sqrt(np.mean(np.abs(P - freqresp(P_hat, f)) ** 2)))
    return PlainFit(P_hat=P_hat, order=n, rms_error=rms, iterations=prob.njev,
                    wall_time=time.perf_counter() - t0, rigid_body_poles=st.r)


def plant_frf_sigma(frf: ClosedLoopFRF) -> np.ndarray:
    """First-order standard deviation per line of the plant FRF ``Po = T_yr1 T_ur1^-1``.

    Parameters
    ----------
    frf : rcrid_nodes.frf.ClosedLoopFRF
        Closed-loop FRF with its per-element variances ``T_var``.

    Returns
    -------
    numpy.ndarray
        ``(nf,)`` ``sigma_k = ||T_ur1^-1||_2 sqrt(sum_ij var(dT_y - Po dT_u)_ij)``, from
        ``dPo = (dT_y - Po dT_u) T_ur1^-1`` with independent element errors: the noise
        level for the noise-weighted baseline ``fit_plain_ls(..., line_weights=1 /
        sigma)``.
    """
    p = frf.T_r1.shape[2]
    Ty, Tu = frf.T_r1[:, :p, :], frf.T_r1[:, p:, :]
    vy, vu = frf.T_var[:, :p, p:], frf.T_var[:, p:, p:]
    P = Ty @ np.linalg.inv(Tu)
    v = vy + (np.abs(P) ** 2) @ vu
    return np.linalg.norm(np.linalg.inv(Tu), ord=2, axis=(1, 2)) * np.sqrt(v.sum(axis=(1, 2)))


def control_relevant_criterion(P_hat: control.StateSpace, T: np.ndarray, f: np.ndarray,
                               C: control.StateSpace, weights: Weights) -> float:
    """Criterion (9), ``max_k sigma_max(W (T_k - T(P^, C)_k) V)``, at the given lines.

    Parameters
    ----------
    P_hat : control.StateSpace
        Model.
    T : numpy.ndarray
        ``(nf, 2p, 2p)`` closed-loop FRF ``T(Po, C)`` (measured or true).
    f : numpy.ndarray
        ``(nf,)`` frequencies [Hz].
    C : control.StateSpace
        Controller.
    weights : Weights
        Criterion weights.

    Returns
    -------
    float
        The criterion value.
    """
    That, W, V = _closed_loop_and_weights(P_hat, C, weights, f)
    return float(np.linalg.norm(W @ (T - That) @ V, ord=2, axis=(1, 2)).max())
