"""J(P, C), the Theorem 6 bound and the exact worst case J_WC over the model set."""

from __future__ import annotations

import numpy as np
import pytest

from rcrid_nodes import factorizations as fz
from rcrid_nodes.controller import cexp
from rcrid_nodes.gain_bounds import sup_gain
from rcrid_nodes.lti import freqresp
from rcrid_nodes.model_set import LFT, model_from_perturbation, perturbation_from_plant
from rcrid_nodes.performance import (
    WC_SEARCH_ITERATIONS,
    _weighted_closed_loop,
    criterion,
    peak_search,
    performance_lft,
    worst_case_performance,
)
from rcrid_nodes.weights import default_weights
from sim_plant.model import true_plant, true_plant_frf

VALIDATION = ("x_far", "y_far", "corner")


@pytest.fixture(scope="module")
def synthetic_set():
    """A model set around P^ = true nominal plant; the other conditions play Po."""
    C, W = cexp(), default_weights()
    lcf = fz.coinner_lcf(C, W)
    rcf = fz.weighted_normalized_rcf(C, W)
    P_hat = true_plant("nominal")
    N_hat, D_hat = fz.control_relevant_rcf(P_hat, lcf, W, C)
    return C, W, lcf, rcf, P_hat, N_hat, D_hat


def test_criterion_independent_truth(synthetic_set):
    C, W, lcf, rcf, P_hat, N_hat, D_hat = synthetic_set
    f = np.geomspace(0.1, 1249, 300)
    P, Cf = freqresp(P_hat, f), freqresp(C, f)
    # T(P, C) of (2) assembled independently as one 4x4 matrix
    T = np.zeros((f.size, 4, 4), complex)
    S = np.linalg.inv(np.eye(2) + Cf @ P)
    T[:, :2, :2], T[:, :2, 2:] = P @ S @ Cf, P @ S
    T[:, 2:, :2], T[:, 2:, 2:] = S @ Cf, S
    Wf = np.zeros_like(T)
    Vf = np.zeros_like(T)
    Wf[:, :2, :2], Wf[:, 2:, 2:] = freqresp(W.Wy, f), freqresp(W.Wu, f)
    Vf[:, :2, :2], Vf[:, 2:, 2:] = freqresp(W.V2, f), freqresp(W.V1, f)
    ref = np.linalg.norm(Wf @ T @ Vf, 2, axis=(1, 2))
    r = criterion(P_hat, C, W, f_hz=f, rounds=0)
    np.testing.assert_allclose(r.per_frequency, ref, rtol=1e-10)
    assert r.n_base == 300 and r.n_refined == 0


def test_affine_form_16(synthetic_set):
    """W T(P(Du), C) V = A + U Du Ne~, U inner, Ne~ co-inner (Theorem 6 proof)."""
    C, W, lcf, rcf, P_hat, N_hat, D_hat = synthetic_set
    f = np.geomspace(0.5, 1200, 200)
    lft = performance_lft(N_hat, D_hat, rcf.Nc, rcf.Dc, C, W, f)
    np.testing.assert_allclose(lft.h12, freqresp(lcf.Ne, f), atol=1e-9)  # E = Ne~ for (12)
    U = lft.h21
    np.testing.assert_allclose(np.conj(np.swapaxes(U, 1, 2)) @ U,
                               np.broadcast_to(np.eye(2), (f.size, 2, 2)), atol=1e-9)
    rng = np.random.default_rng(0)
    Du = 0.3 * (rng.standard_normal((f.size, 2, 2)) + 1j * rng.standard_normal((f.size, 2, 2)))
    fac = [freqresp(s, f) for s in (N_hat, D_hat, rcf.Nc, rcf.Dc)]
    P = model_from_perturbation(Du, *fac)
    G = _weighted_closed_loop(P, freqresp(C, f), *(freqresp(getattr(W, n), f)
                                                  for n in ("Wy", "Wu", "V2", "V1")))
    np.testing.assert_allclose(G, lft.h22 + U @ Du @ lft.h12, rtol=1e-8, atol=1e-10)


def test_true_systems_in_synthetic_set_and_theorem6(synthetic_set):
    C, W, lcf, rcf, P_hat, N_hat, D_hat = synthetic_set
    f = np.geomspace(0.1, 1249, 6000)
    fac = [freqresp(s, f) for s in (N_hat, D_hat, rcf.Nc, rcf.Dc)]
    gamma = 0.0
    for cond in VALIDATION:
        Du = perturbation_from_plant(true_plant_frf(f, cond), *fac)
        gamma = max(gamma, float(np.linalg.norm(Du, 2, axis=(1, 2)).max()))
    gamma *= 1.01
    r = worst_case_performance(N_hat, D_hat, rcf.Nc, rcf.Dc, C, W, gamma)
    assert r.max_inner_defect < 1e-8
    np.testing.assert_allclose(r.j_nominal.value, criterion(P_hat, C, W).value, rtol=1e-9)
    for cond in VALIDATION:
        j_true = criterion(true_plant(cond), C, W).value
        assert j_true <= r.j_worst_case.value * (1 + 1e-9)
    assert r.j_worst_case.value <= r.bound * (1 + 1e-12)
    assert r.j_worst_case.value >= r.j_nominal.value
    assert np.linalg.norm(r.du_worst, 2) <= gamma * (1 + 1e-9)
    assert r.j_worst_case.n_base == 2000 and r.j_worst_case.n_refined > 0
    assert "log-spaced" in r.j_worst_case.grid


def test_worst_case_attained_by_its_perturbation(synthetic_set):
    C, W, lcf, rcf, P_hat, N_hat, D_hat = synthetic_set
    gamma = 0.7
    r = worst_case_performance(N_hat, D_hat, rcf.Nc, rcf.Dc, C, W, gamma, rounds=1)
    f = np.array([r.j_worst_case.f_peak_hz])
    lft = performance_lft(N_hat, D_hat, rcf.Nc, rcf.Dc, C, W, f)
    G = lft.h22[0] + lft.h21[0] @ r.du_worst @ lft.h12[0]
    np.testing.assert_allclose(np.linalg.norm(G, 2), r.j_worst_case.value, rtol=1e-6)
    # random perturbations of the ball never exceed J_WC at that line
    rng = np.random.default_rng(1)
    for _ in range(2000):
        D = rng.standard_normal((2, 2)) + 1j * rng.standard_normal((2, 2))
        D *= gamma / np.linalg.norm(D, 2)
        assert np.linalg.norm(lft.h22[0] + lft.h21[0] @ D @ lft.h12[0], 2) <= \
            r.j_worst_case.value * (1 + 1e-9)


def test_peak_search_finds_sharp_peak():
    f0, zeta = 333.3, 1e-4
    def fun(f):
        return 1.0 / np.abs(1 - (f / f0) ** 2 + 2j * zeta * f / f0)
    r = peak_search(fun, n_base=200, rounds=8, dt=4e-4)
    np.testing.assert_allclose(r.value, 1 / (2 * zeta * np.sqrt(1 - zeta**2)), rtol=1e-3)


def test_bad_gamma(synthetic_set):
    C, W, lcf, rcf, P_hat, N_hat, D_hat = synthetic_set
    with pytest.raises(ValueError, match="gamma must be finite"):
        worst_case_performance(N_hat, D_hat, rcf.Nc, rcf.Dc, C, W, float("nan"))


def test_hinf_bound_encloses_the_norm_on_the_whole_circle():
    # ||W T(P, C) V||_inf of the true plant with Cexp: the proven upper bound lies above
    # the largest value on a dense grid refined at every pole, and within 1e-3 of it
    from rcrid_nodes.controller import cexp
    from rcrid_nodes.lti import freqresp
    from rcrid_nodes.performance import hinf_bound, weighted_closed_loop
    from rcrid_nodes.weights import default_weights
    from sim_plant.model import true_plant
    from sim_plant.zoo import dense_frequency_grid

    G = weighted_closed_loop(true_plant("nominal"), cexp(), default_weights())
    hb = hinf_bound(G, np.geomspace(0.1, 1249.0, 2000))
    f = dense_frequency_grid(np.linalg.eigvals(np.asarray(G.A)), f_min=1e-3)
    dense = float(np.linalg.svd(freqresp(G, f), compute_uv=False)[:, 0].max())
    assert abs(hb.lower - dense) <= 1e-6 * dense
    assert dense <= hb.upper <= dense * (1 + 1e-3)


@pytest.mark.parametrize("k_in, p", [(2, 4), (3, 6), (1, 2)])
def test_wc_search_iterations_reach_the_optimum(k_in, p):
    """``WC_SEARCH_ITERATIONS`` reductions give the value of 90 to rounding (random LFTs).

    The J_WC lines are LFTs ``[0, E; U, A]`` with ``k_in`` = axes and ``p`` = 2 axes; random
    blocks of those shapes (and of 3 axes) are a harder test than the inner ``U``, ``E`` of
    the stage. 40 reductions already leave 1e-13, 30 leave 1e-9: the count is not idle.
    """
    rng = np.random.default_rng(k_in * 10 + p)

    def c(*shape):
        return rng.standard_normal(shape) + 1j * rng.standard_normal(shape)

    n = 3000
    lft = LFT(0.3 * c(n, k_in, k_in), c(n, k_in, p), c(n, p, k_in), c(n, p, p))
    ref = sup_gain(lft, 0.5, 90, attain=False).beta
    got = sup_gain(lft, 0.5, WC_SEARCH_ITERATIONS, attain=False).beta
    coarse = sup_gain(lft, 0.5, 30, attain=False).beta
    assert np.all(np.isfinite(ref)) and np.all(np.isfinite(got))
    assert np.max(np.abs(got / ref - 1)) <= 4e-15
    assert np.max(coarse / ref - 1) > 1e-11  # fewer reductions do show
