"""Matrix balls and Taylor models: every radius encloses the exact value (mpmath, 50 digits)."""

from __future__ import annotations

import mpmath as mp
import numpy as np
import pytest

from rcrid_nodes.matrix_balls import Ball, TaylorBall, norm2_up

mp.mp.dps = 50


def _c(rng, *s):
    return rng.standard_normal(s) + 1j * rng.standard_normal(s)


def _mp(X):
    return mp.matrix([[mp.mpc(complex(x)) for x in row] for row in np.atleast_2d(X)])


def _mp_norm2(M):
    """Exact sigma_max of an mpmath matrix (largest eigenvalue of M^H M)."""
    G = M.H * M
    return mp.sqrt(max(mp.re(e) for e in mp.eighe(G, eigvals_only=True)))


def _dist(M, X):
    """sigma_max(M - X) for an mpmath matrix M and a float matrix X."""
    return _mp_norm2(M - _mp(X))


def test_norm2_up_is_an_upper_bound_and_tight():
    rng = np.random.default_rng(1)
    X = _c(rng, 600, 2, 2)
    X[:200] = np.eye(2) * (1 + 1e-9 * rng.standard_normal((200, 1, 1)))  # equal singular values
    X[200:260, 1] = 2 * X[200:260, 0]  # rank one
    X[260:300] = 1e150 * X[260:300]  # large scale
    up_ = norm2_up(X)
    worst = 0.0
    for k in range(X.shape[0]):
        s = _mp_norm2(_mp(X[k]))
        assert up_[k] >= s, k
        worst = max(worst, float(up_[k] / s - 1))
    assert worst < 1e-7  # loose only for (nearly) equal singular values
    generic = norm2_up(X[300:])
    assert np.max(generic / np.linalg.norm(X[300:], 2, axis=(1, 2)) - 1) < 1e-13
    # scalars: sigma = |x|, to rounding
    x = _c(rng, 50, 1, 1)
    np.testing.assert_allclose(norm2_up(x), np.abs(x[:, 0, 0]), rtol=1e-14)
    # vectors and larger matrices
    for shape in ((1, 5), (4, 1), (3, 4), (3, 3), (6, 6)):
        Y = _c(rng, 20, *shape)
        up_ = norm2_up(Y)
        for k in range(20):
            assert up_[k] >= _mp_norm2(_mp(Y[k]))


def _perturb(rng, X, r):
    """An mpmath matrix within spectral distance r of X (random direction, on the sphere)."""
    E = _c(rng, *X.shape)
    E = E * (r / np.linalg.norm(E, 2)) * (1 - 1e-12)
    return _mp(X) + _mp(E)


@pytest.mark.parametrize("n", [1, 2, 3])
@pytest.mark.parametrize("radius", [0.0, 1e-6])
def test_ball_formula_encloses_exact_value(radius, n):
    """A dual-Youla-like chain: X = D^-1, P = N X, H21 = Dc + P Nc, H11 = X Nc, n x n."""
    rng = np.random.default_rng(2)
    nf = 60 if n == 2 else 20
    N, D, Nc, Dc = _c(rng, nf, n, n), _c(rng, nf, n, n) + 2 * max(1, n - 1) * np.eye(n), \
        _c(rng, nf, n, n), _c(rng, nf, n, n)
    balls = [Ball.exact(x, radius) for x in (N, D, Nc, Dc)]
    X = balls[1].inv()
    P = balls[0] @ X
    H21 = balls[3] + P @ balls[2]
    H11 = X @ balls[2]
    for k in range(nf):
        for trial in range(3 if radius else 1):
            Nm, Dm, Ncm, Dcm = (_perturb(rng, x[k], radius) if radius else _mp(x[k])
                                for x in (N, D, Nc, Dc))
            Xm = Dm**-1
            Pm = Nm * Xm
            for M, b in ((Xm, X), (Pm, P), (Dcm + Pm * Ncm, H21), (Xm * Ncm, H11)):
                assert _dist(M, b.c[k]) <= b.r[k], (k, trial)
    # the rounding radii are a small multiple of the unit roundoff
    if radius == 0:
        assert np.max(H21.r / np.linalg.norm(H21.c, 2, axis=(1, 2))) < 1e-12


def test_ball_inverse_of_singular_matrix_is_infinite():
    A = np.array([[[1.0, 2.0], [2.0, 4.0]], [[1.0, 0.0], [0.0, 1.0]]])
    inv = Ball.exact(A).inv()
    assert np.isinf(inv.r[0]) and inv.r[1] < 1e-14
    # a ball that contains a singular matrix: infinite radius as well
    assert np.isinf(Ball.exact(A[1:], 1.0).inv().r[0])


def test_taylor_model_encloses_matrix_function_on_disc():
    """F(z) = (A0 + z A1)^-1 (B0 + z B1) on discs |z - z_k| <= eps, value and remainder."""
    rng = np.random.default_rng(3)
    nf = 25
    A0, A1, B0, B1 = (_c(rng, nf, 2, 2) for _ in range(4))
    A0 = A0 + 4 * np.eye(2)
    zk = np.exp(1j * rng.uniform(0, np.pi, nf))
    eps = 10.0 ** rng.uniform(-4, -1.5, nf)
    A = TaylorBall(A0 + zk[:, None, None] * A1, A1, np.zeros(nf), eps)
    B = TaylorBall(B0 + zk[:, None, None] * B1, B1, np.zeros(nf), eps)
    F = A.inv() @ B
    assert np.all(np.isfinite(F.r))
    for k in range(nf):
        for t in np.linspace(0, 2 * np.pi, 9)[:-1]:
            z = mp.mpc(complex(zk[k])) + mp.mpf(eps[k]) * mp.expj(t)
            Fm = (_mp(A0[k]) + z * _mp(A1[k])) ** -1 * (_mp(B0[k]) + z * _mp(B1[k]))
            assert _dist(Fm, F.c[k]) <= F.r[k]
            # the first-order model is much tighter than the radius suggests
            lin = _mp(F.c[k]) + (z - mp.mpc(complex(zk[k]))) * _mp(F.d[k])
            assert _mp_norm2(Fm - lin) <= F.t[k]
    # the remainder is second order in eps: halving eps quarters it (up to rounding terms)
    A2 = TaylorBall(A.c, A.d, A.t, eps / 2)
    B2 = TaylorBall(B.c, B.d, B.t, eps / 2)
    ratio = (A2.inv() @ B2).t / F.t
    assert np.all(ratio < 0.3)
