"""Structured singular value bounds: exactness for two full blocks, validity in general."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.optimize

from rcrid_nodes.mu import BlockStructureError, golden_section, mu_bounds, mu_lower, mu_upper


def _random(rng, nf, n, m):
    return rng.standard_normal((nf, n, m)) + 1j * rng.standard_normal((nf, n, m))


@pytest.mark.parametrize(
    "blocks", [[(2, 2), (2, 2)], [(2, 2), (1, 1)], [(1, 1), (1, 1)], [(2, 3), (1, 2)]]
)
def test_two_full_blocks_close_the_gap(blocks):
    rng = np.random.default_rng(3)
    rows = sum(r for r, _ in blocks)
    cols = sum(c for _, c in blocks)
    M = _random(rng, 500, cols, rows)
    r = mu_bounds(M, blocks)
    assert np.max(r.gap) < 1e-6
    # the perturbation is structured, singularises I - M Delta and has norm 1 / lb
    off = r.delta.copy()
    r0 = c0 = 0
    for rr, cc in blocks:
        off[:, r0 : r0 + rr, c0 : c0 + cc] = 0
        r0, c0 = r0 + rr, c0 + cc
    assert np.max(np.abs(off)) == 0
    det = np.linalg.det(np.eye(cols) - M @ r.delta)
    np.testing.assert_allclose(np.abs(det), 0, atol=1e-10)
    np.testing.assert_allclose(1 / np.linalg.norm(r.delta, 2, axis=(1, 2)), r.lb, rtol=1e-10)


def test_scalar_blocks_closed_form():
    # diagonal M: mu = spectral radius of the diagonal; triangular M: the same
    M = np.array([[[0.5, 7.0], [0.0, 0.3j]], [[2.0, 0.0], [-1.0, 1.5]]])
    r = mu_bounds(M, [(1, 1), (1, 1)])
    np.testing.assert_allclose(r.ub, [0.5, 2.0], rtol=1e-6)
    np.testing.assert_allclose(r.lb, [0.5, 2.0], rtol=1e-12)


def test_two_scalar_blocks_against_formula():
    # for 2x2 M with two scalar blocks, mu = max over |d1|=|d2|=1 of rho(M diag(d1, d2))
    # = (|a| |e| ... ) -- compare with a dense search over the relative phase
    rng = np.random.default_rng(5)
    M = _random(rng, 20, 2, 2)
    r = mu_bounds(M, [(1, 1), (1, 1)])
    phi = np.linspace(0, 2 * np.pi, 20001)
    for k in range(20):
        rho = [np.max(np.abs(np.linalg.eigvals(M[k] @ np.diag([1, np.exp(1j * p)]))))
               for p in phi[::20]]
        best = max(rho)
        assert r.lb[k] >= best * (1 - 1e-6)
        assert r.ub[k] <= best * (1 + 1e-4)


def test_one_block_is_sigma_max():
    rng = np.random.default_rng(2)
    M = _random(rng, 10, 3, 2)
    r = mu_bounds(M, [(2, 3)])
    np.testing.assert_allclose(r.ub, np.linalg.norm(M, 2, axis=(1, 2)), rtol=1e-12)
    np.testing.assert_allclose(r.lb, r.ub, rtol=1e-10)


def test_three_blocks_bounds_are_valid():
    rng = np.random.default_rng(7)
    M = _random(rng, 100, 3, 3)
    blocks = [(1, 1)] * 3
    r = mu_bounds(M, blocks)
    assert np.all(r.lb <= r.ub * (1 + 1e-9))
    det = np.linalg.det(np.eye(3) - M @ r.delta)
    np.testing.assert_allclose(np.abs(det), 0, atol=1e-9)
    assert np.median(r.gap) < 1e-6


def test_upper_bound_matches_scipy_scaling_optimum():
    rng = np.random.default_rng(11)
    M = _random(rng, 30, 4, 4)
    ub, d = mu_upper(M, [(2, 2), (2, 2)])
    for k in range(30):
        def f(x, k=k):
            D = np.diag([1, 1, np.exp(x), np.exp(x)])
            return np.linalg.norm(D @ M[k] @ np.linalg.inv(D), 2)
        res = scipy.optimize.minimize_scalar(f, bounds=(-15, 15), method="bounded",
                                             options={"xatol": 1e-12})
        assert ub[k] <= res.fun * (1 + 1e-9)


def test_golden_section_handles_infeasible_left_side():
    x, fx = golden_section(lambda x: np.where(x < 1.0, np.inf, (x - 2.0) ** 2),
                           np.array([0.0]), np.array([10.0]))
    np.testing.assert_allclose(x, 2.0, atol=1e-8)


def test_bad_block_structure():
    with pytest.raises(BlockStructureError, match="need M of shape"):
        mu_upper(np.zeros((3, 4, 4)), [(2, 2), (1, 1)])
    with pytest.raises(BlockStructureError, match="positive"):
        mu_lower(np.zeros((3, 4, 4)), [])
