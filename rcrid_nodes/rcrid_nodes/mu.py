"""Structured singular value bounds for full complex blocks, vectorised over frequency.

The perturbation ``Delta = diag(Delta_1, ..., Delta_F)`` has full complex blocks
``Delta_i`` of size ``rows_i x cols_i``; ``M`` is ``(sum cols) x (sum rows)`` so that
``det(I - M Delta)`` is defined (paper Definition 7). Blocks are given as a list of
``(rows, cols)`` pairs.

Upper bound (D-scaling): ``mu(M) <= min_d sigma_max(D M D^-1)`` with
``D = diag(d_i I)``; ``log sigma_max(e^X M e^-X)`` is convex in the diagonal ``X``, so for
two blocks the minimisation is a one-dimensional convex search in ``log d_2``
(golden section, run for all frequencies at once). For two full blocks the bound equals
``mu``.

Lower bound: an actual perturbation. At the optimal scaling the top singular vectors
``u, v`` of ``D M D^-1`` (a combination of them when the top singular value is multiple)
are aligned blockwise, ``||u_i|| = ||v_i||``, and the rank-one blocks
``v_i u_i^H / (||v_i|| ||u_i||)`` give a unit perturbation ``Delta_0`` with
``rho(M Delta_0) = mu``. The lower bound reported is always ``rho(M Delta_0)`` of the
perturbation actually returned, polished by the power iteration of Packard and Doyle, so
it is a valid lower bound for any number of blocks; the relative gap is reported.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from rcrid_nodes.errors import RcridError

__all__ = [
    "BlockStructureError",
    "MuResult",
    "golden_section",
    "mu_bounds",
    "mu_lower",
    "mu_upper",
    "sigma_max",
]

_GOLDEN = (np.sqrt(5.0) - 1.0) / 2.0
_TINY = 1e-300


class BlockStructureError(RcridError):
    """The block structure does not match the matrix it is applied to."""


@dataclass(frozen=True)
class MuResult:
    """Bounds of the structured singular value at every frequency.

    Attributes
    ----------
    ub : numpy.ndarray
        ``(nf,)`` D-scaling upper bound.
    lb : numpy.ndarray
        ``(nf,)`` lower bound ``1 / sigma_max(delta)`` of the returned perturbation.
    gap : numpy.ndarray
        ``(nf,)`` relative gap ``(ub - lb) / ub`` (0 where ``ub == 0``).
    delta : numpy.ndarray
        ``(nf, sum rows, sum cols)`` block-diagonal perturbation with
        ``det(I - M delta) = 0`` and ``sigma_max(delta) = 1 / lb`` (zero where ``lb == 0``).
    d : numpy.ndarray
        ``(nf, F)`` optimal D-scales (``d[:, 0] == 1``).
    """

    ub: np.ndarray
    lb: np.ndarray
    gap: np.ndarray
    delta: np.ndarray
    d: np.ndarray


def sigma_max(X: np.ndarray) -> np.ndarray:
    """Largest singular value of each matrix of a stack ``(..., p, m)``."""
    X = np.asarray(X)
    if X.shape[-1] == 0 or X.shape[-2] == 0:
        return np.zeros(X.shape[:-2])
    return np.linalg.svd(X, compute_uv=False)[..., 0]


def _check(M: np.ndarray, blocks: Sequence[tuple[int, int]]) -> tuple[np.ndarray, list, list]:
    M = np.asarray(M, dtype=complex)
    if M.ndim == 2:
        M = M[None]
    if M.ndim != 3:
        raise BlockStructureError(f"mu: M must have shape (nf, n, m), got {M.shape}")
    blocks = [(int(r), int(c)) for r, c in blocks]
    if not blocks or any(r < 1 or c < 1 for r, c in blocks):
        raise BlockStructureError(f"mu: blocks must be positive (rows, cols) pairs, got {blocks}")
    rows = sum(r for r, _ in blocks)
    cols = sum(c for _, c in blocks)
    if M.shape[1:] != (cols, rows):
        raise BlockStructureError(
            f"mu: blocks {blocks} need M of shape (nf, {cols}, {rows}) "
            f"(sum of block columns x sum of block rows), got {M.shape}"
        )
    # index sets: M rows are partitioned by block columns, M columns by block rows
    row_idx, col_idx = [], []
    r0 = c0 = 0
    for r, c in blocks:
        row_idx.append(np.arange(c0, c0 + c))
        col_idx.append(np.arange(r0, r0 + r))
        r0 += r
        c0 += c
    return M, row_idx, col_idx


def _expand(logd: np.ndarray, idx: list) -> np.ndarray:
    """Per-row (or per-column) log-scales from per-block log-scales ``(nf, F)``."""
    out = np.empty(logd.shape[:-1] + (sum(len(i) for i in idx),))
    for b, i in enumerate(idx):
        out[..., i] = logd[..., b : b + 1]
    return out


def _scale(M: np.ndarray, logd: np.ndarray, row_idx: list, col_idx: list) -> np.ndarray:
    """``D M D^-1`` for block scales ``exp(logd)`` (``(nf, F)``)."""
    lr = _expand(logd, row_idx)
    lc = _expand(logd, col_idx)
    return M * np.exp(lr[..., :, None] - lc[..., None, :])


def golden_section(
    fun: Callable[[np.ndarray], np.ndarray],
    lo: np.ndarray,
    hi: np.ndarray,
    iterations: int = 80,
) -> tuple[np.ndarray, np.ndarray]:
    """Minimise a unimodal function on ``[lo, hi]`` for many problems at once.

    Parameters
    ----------
    fun : callable
        Maps ``x`` of shape ``(n,)`` to ``(n,)`` values; ``inf`` is allowed and is taken to
        lie on the *left* of the finite values (the infeasible side of the searches here).
    lo, hi : numpy.ndarray
        ``(n,)`` brackets.
    iterations : int
        Number of interval reductions (each by the golden ratio, one evaluation each).

    Returns
    -------
    x, fx : numpy.ndarray
        Best point found and its value, both ``(n,)``.
    """
    a = np.array(lo, dtype=float)
    b = np.array(hi, dtype=float)
    c = b - _GOLDEN * (b - a)
    d = a + _GOLDEN * (b - a)
    fc, fd = fun(c), fun(d)
    for _ in range(iterations):
        # minimum in [a, d] unless both are infinite (then the finite side is to the right)
        left = (fc <= fd) & np.isfinite(fc)
        a = np.where(left, a, c)
        b = np.where(left, d, b)
        keep_x = np.where(left, c, d)
        keep_f = np.where(left, fc, fd)
        xn = np.where(left, b - _GOLDEN * (b - a), a + _GOLDEN * (b - a))
        fn = fun(xn)
        c = np.where(left, xn, keep_x)
        fc = np.where(left, fn, keep_f)
        d = np.where(left, keep_x, xn)
        fd = np.where(left, keep_f, fn)
    best = fc <= fd
    return np.where(best, c, d), np.where(best, fc, fd)


def mu_upper(
    M: np.ndarray, blocks: Sequence[tuple[int, int]], iterations: int = 80, sweeps: int = 6
) -> tuple[np.ndarray, np.ndarray]:
    """D-scaling upper bound of mu for full complex blocks.

    Parameters
    ----------
    M : numpy.ndarray
        ``(nf, sum cols, sum rows)`` (or one matrix).
    blocks : sequence of (int, int)
        ``(rows, cols)`` of each full complex block ``Delta_i``.
    iterations : int
        Golden-section reductions per one-dimensional search.
    sweeps : int
        Coordinate sweeps over the scales when there are more than two blocks.

    Returns
    -------
    ub : numpy.ndarray
        ``(nf,)`` upper bound ``min_d sigma_max(D M D^-1)``.
    d : numpy.ndarray
        ``(nf, F)`` optimal scales, ``d[:, 0] = 1``.

    Notes
    -----
    Paper Definition 7 and Remark 17. For one block mu is ``sigma_max(M)``; for two full
    blocks the bound is exact. For more blocks a cyclic coordinate search is used (the
    function is convex in ``log d``, but a coordinate search can stall at a kink; the gap to
    :func:`mu_lower` says how far from ``mu`` it is).

    Examples
    --------
    >>> import numpy as np
    >>> ub, d = mu_upper(np.array([[[0.5, 2.0], [0.0, 0.3]]]), [(1, 1), (1, 1)])
    >>> round(float(ub[0]), 6)
    0.5
    """
    M, row_idx, col_idx = _check(M, blocks)
    nf, F = M.shape[0], len(blocks)
    logd = np.zeros((nf, F))
    if F == 1:
        return sigma_max(M), np.ones((nf, 1))
    scale = np.maximum(sigma_max(M), _TINY)
    # start from a blockwise balancing of the off-diagonal norms
    for b in range(1, F):
        up = np.linalg.norm(M[:, row_idx[0]][:, :, col_idx[b]], axis=(1, 2))
        down = np.linalg.norm(M[:, row_idx[b]][:, :, col_idx[0]], axis=(1, 2))
        logd[:, b] = 0.5 * (np.log(up + 1e-12 * scale) - np.log(down + 1e-12 * scale))
    half_width = 20.0
    for sweep in range(sweeps if F > 2 else 1):
        for b in range(1, F):

            def fun(x: np.ndarray, b: int = b) -> np.ndarray:
                ld = logd.copy()
                ld[:, b] = x
                return sigma_max(_scale(M, ld, row_idx, col_idx))

            w = half_width if sweep == 0 else 2.0
            x, _ = golden_section(fun, logd[:, b] - w, logd[:, b] + w, iterations)
            logd[:, b] = x
    ub = sigma_max(_scale(M, logd, row_idx, col_idx))
    return ub, np.exp(logd)


def _isotropic(G: np.ndarray) -> np.ndarray:
    """Unit vector ``x`` with ``x^H G x = 0`` for 2x2 Hermitian ``G`` (closest if definite)."""
    lam, E = np.linalg.eigh(G)  # ascending
    lo = np.minimum(lam[:, 0], 0.0)
    hi = np.maximum(lam[:, 1], 0.0)
    w1 = np.sqrt(np.maximum(hi, 0.0))  # weight on the negative eigenvector
    w2 = np.sqrt(np.maximum(-lo, 0.0))  # weight on the positive eigenvector
    x = w1[:, None] * E[:, :, 0] + w2[:, None] * E[:, :, 1]
    n = np.linalg.norm(x, axis=1)
    # G definite: take the eigenvector whose eigenvalue is closest to zero
    fallback = np.where(
        (np.abs(lam[:, 0]) <= np.abs(lam[:, 1]))[:, None], E[:, :, 0], E[:, :, 1]
    )
    ok = n > 1e-300
    return np.where(ok[:, None], x / np.where(ok, n, 1.0)[:, None], fallback)


def _unit_delta(M, u, v, row_idx, col_idx, shape):
    """Block-diagonal unit perturbation from block vectors and its spectral radius."""
    nf = M.shape[0]
    D0 = np.zeros((nf,) + shape, dtype=complex)
    for ri, ci in zip(row_idx, col_idx, strict=True):
        ub = u[:, ri]
        vb = v[:, ci]
        nu = np.linalg.norm(ub, axis=1)
        nv = np.linalg.norm(vb, axis=1)
        den = np.where((nu > 0) & (nv > 0), nu * nv, np.inf)
        D0[:, ci[:, None], ri[None, :]] = vb[:, :, None] * ub.conj()[:, None, :] / den[:, None, None]
    return D0


def _spectral(MD: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Largest-modulus eigenvalue of each matrix with right and left eigenvectors."""
    lam, X = np.linalg.eig(MD)
    k = np.argmax(np.abs(lam), axis=1)
    idx = np.arange(MD.shape[0])
    lam_max = lam[idx, k]
    x = X[idx, :, k]
    try:
        Yh = np.linalg.inv(X)
        y = Yh[idx, k, :].conj()
    except np.linalg.LinAlgError:
        lam2, Y = np.linalg.eig(np.conj(np.swapaxes(MD, 1, 2)))
        k2 = np.argmax(np.abs(lam2), axis=1)
        y = Y[idx, :, k2]
    return lam_max, x, y


def mu_lower(
    M: np.ndarray,
    blocks: Sequence[tuple[int, int]],
    d: np.ndarray | None = None,
    power_iterations: int = 30,
    cluster_tol: float = 1e-5,
) -> tuple[np.ndarray, np.ndarray]:
    """Lower bound of mu from an actual destabilising perturbation.

    Parameters
    ----------
    M : numpy.ndarray
        ``(nf, sum cols, sum rows)``.
    blocks : sequence of (int, int)
        ``(rows, cols)`` of each full complex block.
    d : numpy.ndarray, optional
        ``(nf, F)`` D-scales at which to take singular vectors (default: the optimum of
        :func:`mu_upper`).
    power_iterations : int
        Packard-Doyle power iterations that polish the perturbation (the best one is kept).
    cluster_tol : float
        Relative tolerance below the top singular value within which a second singular
        vector pair is combined with the first to achieve blockwise alignment.

    Returns
    -------
    lb : numpy.ndarray
        ``(nf,)`` lower bound; ``lb = 1 / sigma_max(delta)``.
    delta : numpy.ndarray
        ``(nf, sum rows, sum cols)`` perturbation with ``det(I - M delta) = 0``
        (zero matrix where ``lb == 0``).

    Notes
    -----
    Paper Definition 7: any structured ``delta`` with ``det(I - M delta) = 0`` gives
    ``mu >= 1 / sigma_max(delta)``. With ``delta_0`` of unit blocks and ``lambda`` the
    largest eigenvalue of ``M delta_0``, ``delta = delta_0 / lambda`` is such a perturbation.
    """
    M, row_idx, col_idx = _check(M, blocks)
    nf, F = M.shape[0], len(blocks)
    if d is None:
        _, d = mu_upper(M, blocks)
    logd = np.log(np.asarray(d, dtype=float).reshape(nf, F))
    B = _scale(M, logd, row_idx, col_idx)
    U, s, Vh = np.linalg.svd(B)
    V = np.conj(np.swapaxes(Vh, 1, 2))
    u, v = U[:, :, 0], V[:, :, 0]
    if F == 2 and min(U.shape[2], V.shape[2]) >= 2:
        # combine the top two singular pairs when they form a cluster, so that the block-2
        # parts of u and v have equal norm (alignment at the optimum of the scaling)
        Uc, Vc = U[:, :, :2], V[:, :, :2]
        P2r, P2c = row_idx[1], col_idx[1]
        G = (np.conj(np.swapaxes(Uc[:, P2r], 1, 2)) @ Uc[:, P2r]) - (
            np.conj(np.swapaxes(Vc[:, P2c], 1, 2)) @ Vc[:, P2c]
        )
        x = _isotropic(G)
        clustered = s[:, 1] >= s[:, 0] * (1.0 - cluster_tol)
        u = np.where(clustered[:, None], np.einsum("nik,nk->ni", Uc, x), u)
        v = np.where(clustered[:, None], np.einsum("nik,nk->ni", Vc, x), v)
    shape = (M.shape[2], M.shape[1])
    # singular vectors of D M D^-1 -> vectors of M: u_M = D^-1 u, v_M = D^-1 v (blockwise
    # scalars, so only the rank-one block directions matter)
    best_D0 = _unit_delta(M, u, v, row_idx, col_idx, shape)
    lam, x, y = _spectral(M @ best_D0)
    best = np.abs(lam)
    best_lam = lam
    D0 = best_D0
    for _ in range(power_iterations):
        w = np.conj(np.swapaxes(M, 1, 2)) @ y[:, :, None]
        D0 = _unit_delta(M, x, w[:, :, 0], row_idx, col_idx, shape)
        lam, x, y = _spectral(M @ D0)
        better = np.abs(lam) > best
        best = np.where(better, np.abs(lam), best)
        best_lam = np.where(better, lam, best_lam)
        best_D0 = np.where(better[:, None, None], D0, best_D0)
    lb = best
    ok = lb > 0
    delta = np.where(
        ok[:, None, None], best_D0 / np.where(ok, best_lam, 1.0)[:, None, None], 0.0
    )
    return lb, delta


def mu_bounds(M: np.ndarray, blocks: Sequence[tuple[int, int]]) -> MuResult:
    """Upper and lower bound of mu with the attaining perturbation and the gap.

    Parameters
    ----------
    M : numpy.ndarray
        ``(nf, sum cols, sum rows)`` (or a single matrix).
    blocks : sequence of (int, int)
        ``(rows, cols)`` of each full complex block.

    Returns
    -------
    MuResult
        ``ub``, ``lb``, relative ``gap``, perturbation ``delta`` and scales ``d``.

    Notes
    -----
    Paper Definition 7, Remark 17. For two full blocks the gap closes to rounding.

    Examples
    --------
    >>> import numpy as np
    >>> r = mu_bounds(np.array([[[1.0, 2.0], [0.5, 1.0]]]), [(1, 1), (1, 1)])
    >>> bool(r.gap[0] < 1e-8)
    True
    """
    M, _, _ = _check(M, blocks)
    ub, d = mu_upper(M, blocks)
    lb, delta = mu_lower(M, blocks, d, power_iterations=0)
    # polish with power iterations only where the scaling vectors did not close the gap
    open_ = np.flatnonzero(lb < ub * (1.0 - 1e-9))
    if open_.size:
        lb2, delta2 = mu_lower(M[open_], blocks, d[open_])
        better = lb2 > lb[open_]
        lb[open_[better]] = lb2[better]
        delta[open_[better]] = delta2[better]
    gap = np.where(ub > 0, (ub - lb) / np.where(ub > 0, ub, 1.0), 0.0)
    return MuResult(ub=ub, lb=lb, gap=gap, delta=delta, d=d)
