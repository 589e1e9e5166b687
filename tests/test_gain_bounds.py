"""Gain bounds of uncertain LFT sets: Table I, guarantees against 50-digit truths,
attainment, envelopes on frequency intervals, bad input."""

from __future__ import annotations

import control
import mp_truth as mt
import mpmath as mp
import numpy as np
import pytest

from rcrid_nodes import factorizations as fz
from rcrid_nodes.controller import cexp
from rcrid_nodes.gain_bounds import (
    dual_youla_bounds,
    elementwise_bounds,
    lft_upper,
    model_set_bounds,
    singular_value_bounds,
    sup_gain,
    table1,
)
from rcrid_nodes.lti import freqresp
from rcrid_nodes.matrix_balls import U
from rcrid_nodes.model_set import (
    LFT,
    IllPosedSetError,
    ModelSetError,
    ShapeMismatchError,
    SingularH22Error,
    dual_youla_element_inverse_lft,
    dual_youla_inverse_lft,
    dual_youla_lft,
    perturbation_from_plant,
)
from rcrid_nodes.mu import mu_upper
from rcrid_nodes.weights import default_weights
from sim_plant.model import true_plant, true_plant_frf

PAPER_TABLE1 = [(0.1, 2.58, 3.70), (0.4, 1.95, np.inf), (1.0, 0.5, np.inf)]


def mobius_bounds(a, b, c, d, gamma):
    """Independent truth: min / max |(a + b x) / (c + d x)| over |x| <= gamma (circle map)."""
    den = abs(c) ** 2 - gamma**2 * abs(d) ** 2
    if abs(den) < 1e-12:  # pole on the circle: the image is a half plane
        # boundary line through the image of the point opposite to the pole
        x_pole = -c / d
        w = (a + b * (-x_pole)) / (c + d * (-x_pole))
        w2 = (a + b * (1j * x_pole)) / (c + d * (1j * x_pole))
        # distance from 0 to the line through w and w2, 0 if 0 is on the nominal side
        t = w2 - w
        dist = abs((np.conj(t) * (0 - w)).imag) / abs(t)
        nominal = a / c
        side = np.sign((np.conj(t) * (nominal - w)).imag)
        zero_side = np.sign((np.conj(t) * (0 - w)).imag)
        return (0.0 if side == zero_side else dist), np.inf
    w0 = (a * np.conj(c) - gamma**2 * b * np.conj(d)) / den
    R = gamma * abs(b * c - a * d) / abs(den)
    if den > 0:
        return max(0.0, abs(w0) - R), abs(w0) + R
    return (max(0.0, R - abs(w0)) if abs(w0) < R else 0.0), np.inf


def test_table1_exact():
    rows = table1()
    assert [r.gamma for r in rows] == [g for g, _, _ in PAPER_TABLE1]
    for r, (g, alpha, beta) in zip(rows, PAPER_TABLE1, strict=True):
        assert round(r.alpha, 2) == alpha
        assert (round(r.beta, 2) == beta) if np.isfinite(beta) else np.isinf(r.beta)
        # closed-form Moebius values (N = 3, D = 1, Nc = -5/2, Dc = 9/4 in (13))
        lo, hi = mobius_bounds(3.0, 2.25, 1.0, 2.5, g)
        np.testing.assert_allclose(r.alpha, lo, rtol=1e-9)
        if np.isfinite(hi):
            np.testing.assert_allclose(r.beta, hi, rtol=1e-9)
        # the attaining perturbations are in the ball and attain the bounds
        P = lambda x: (3 + 2.25 * x) / (1 + 2.5 * x)  # noqa: E731
        assert abs(r.du_alpha) <= g * (1 + 1e-9)
        np.testing.assert_allclose(abs(P(r.du_alpha)), r.alpha, rtol=1e-9)
        assert abs(r.du_beta) <= g * (1 + 1e-9)
        if np.isfinite(r.beta):
            np.testing.assert_allclose(abs(P(r.du_beta)), r.beta, rtol=1e-9)
        else:
            assert abs(1 + 2.5 * r.du_beta) < 1e-12  # the perturbed plant has a pole


def test_table1_bounds_are_guaranteed():
    """Table I with the exact values: beta above, alpha below, the attained inside."""
    for g in (0.1, 0.4, 1.0, 0.39999999999999997):
        b = dual_youla_bounds(3.0, 1.0, -2.5, 2.25, g)
        beta, alpha = mt.moebius(3.0, 1.0, -2.5, 2.25, g)
        e, sv = b.elementwise, b.singular_values
        assert e.attainment_ok and sv.attainment_ok
        for bb, aa in ((e.beta[0, 0, 0], e.alpha[0, 0, 0]), (sv.beta[0], sv.alpha[0])):
            assert (np.isinf(bb) and mp.isinf(beta)) or mp.mpf(bb) >= beta
            assert mp.mpf(aa) <= alpha
            if np.isfinite(bb):
                assert bb <= beta * (1 + 1e-12)
            assert aa >= alpha * (1 - 1e-12)


def _siso_factors(rng, n, mode, gamma):
    """Single-frequency SISO factor values N^, D^, Nc, Dc (exact binary data)."""
    def c(k):
        return rng.standard_normal(k) + 1j * rng.standard_normal(k)

    D = c(n) * 10.0 ** rng.uniform(-3, 1, n)
    N = c(n) * 10.0 ** rng.uniform(-1, 2, n)
    Dc = c(n) * 10.0 ** rng.uniform(-2, 1, n)
    phi = np.exp(1j * rng.uniform(0, 2 * np.pi, n))
    delta = 10.0 ** rng.uniform(-9, -6, n)
    Nc = D * rng.uniform(0.05, 0.9, n) / gamma * phi  # gamma |h11| in [0.05, 0.9]
    if mode == "beta threshold":  # gamma |h11| = 1 - delta
        Nc = D * (1 - delta) / gamma * phi
    elif mode == "alpha threshold":  # gamma |Dc / N| = 1 - delta: P comes close to 0
        N = Dc * gamma / (1 - delta) * phi
    elif mode == "alpha zero":  # 0 on the image circle (exactly) or inside it
        Dc = 2.0 ** rng.integers(-3, 4, n) * np.where(np.arange(n) % 2 == 0, 1.0, 1j)
        sign = np.where(rng.uniform(size=n) < 0.5, 1.0, -1.0)
        N = np.where(np.arange(n) % 3 == 0, gamma * Dc * sign, Dc * gamma * (1 - delta) * phi)
        D = c(n) * 10.0 ** rng.uniform(-7, -4, n)  # |P Nc| >> |Dc|: the generic inverse
        Nc = c(n) * 10.0 ** rng.uniform(-4, -2, n)  # cancels (and beta is infinite)
    return [x.reshape(n, 1, 1) for x in (N, D, Nc, Dc)]


@pytest.mark.parametrize("mode", ["benign", "beta threshold", "alpha threshold", "alpha zero"])
def test_siso_bounds_from_factors_against_exact_moebius(mode):
    """beta >= exact max and alpha <= exact min always; the excess is rounding-sized.

    The exact values come from the Moebius image of the disc in 50-digit arithmetic from the
    same (binary) factor values; near ``gamma |h11| = 1`` the exact value itself changes by
    ``~ u / (1 - gamma^2 |h11|^2)`` relative under a rounding of the data, and the excess
    must stay within a modest multiple of that.
    """
    rng = np.random.default_rng({"benign": 21, "beta threshold": 22, "alpha threshold": 23,
                                 "alpha zero": 24}[mode])
    n, gamma = 1500, 0.37
    fac = _siso_factors(rng, n, mode, gamma)
    b = dual_youla_bounds(*fac, gamma)
    assert b.elementwise.attainment_ok and b.singular_values.attainment_ok
    worst_beta = worst_alpha = 0.0
    n_zero = 0
    for k in range(n):
        beta, alpha = mt.moebius(*(f[k, 0, 0] for f in fac), gamma)
        h11 = mt.h_blocks(*(f[k, 0, 0] for f in fac))[0][0, 0]
        cond_b = U / float(1 - mp.mpf(gamma) ** 2 * abs(h11) ** 2) if mp.isfinite(beta) else 0
        hi11 = mt.hinv_blocks(*(f[k, 0, 0] for f in fac))[0][0, 0]
        cond_a = U / max(float(1 - mp.mpf(gamma) ** 2 * abs(hi11) ** 2), 1e-300)
        for bb, aa in ((b.elementwise.beta[k, 0, 0], b.elementwise.alpha[k, 0, 0]),
                       (b.singular_values.beta[k], b.singular_values.alpha[k])):
            if mp.isinf(beta):
                assert np.isinf(bb)
            else:
                assert np.isfinite(bb) and mp.mpf(bb) >= beta
                ex = float((mp.mpf(bb) - beta) / beta)
                assert ex <= max(1e-12, 300 * cond_b)
                worst_beta = max(worst_beta, ex)
            assert mp.mpf(aa) <= alpha
            if alpha == 0:
                assert aa == 0
                n_zero += 1
            else:
                ex = float((alpha - mp.mpf(aa)) / alpha)
                assert ex <= max(1e-11, 300 * cond_a)
                worst_alpha = max(worst_alpha, ex)
    if mode == "benign":
        assert worst_beta < 1e-12 and worst_alpha < 1e-11
    if mode == "beta threshold":
        assert worst_beta > 1e-8  # the threshold is really exercised ...
        assert worst_beta < 2e-5  # ... and the margin stays small
    if mode == "alpha zero":
        assert n_zero > n  # most cases (both bounds) have an exact minimum of 0


def _c2(rng, *s):
    return rng.standard_normal(s) + 1j * rng.standard_normal(s)


def test_mimo_bounds_hold_for_exact_plants_of_many_perturbations():
    """2 x 2 sets: beta >= sigma_max and alpha <= sigma_min (and elementwise) of the exact
    plants (50 digits) of random perturbations and of the attaining ones."""
    rng = np.random.default_rng(25)
    nf, gamma = 40, 0.3
    N = _c2(rng, nf, 2, 2) + 2 * np.eye(2)
    D = _c2(rng, nf, 2, 2) + 3 * np.eye(2)
    Nc = _c2(rng, nf, 2, 2)
    Dc = _c2(rng, nf, 2, 2) + 2 * np.eye(2)
    b = dual_youla_bounds(N, D, Nc, Dc, gamma)
    e, sv = b.elementwise, b.singular_values
    assert e.attainment_ok and sv.attainment_ok
    assert np.mean(np.isfinite(sv.beta)) > 0.5 and np.mean(sv.alpha > 0) > 0.5
    for k in range(nf):
        fk = (N[k], D[k], Nc[k], Dc[k])
        dus = [_c2(rng, 2, 2) for _ in range(12)]
        dus = [d * (gamma * (1.0 if t % 2 else rng.uniform()) / np.linalg.norm(d, 2))
               * (1 - 1e-15) for t, d in enumerate(dus)]
        dus += [sv.du_beta[k], sv.du_alpha[k]] + [e.du_beta[k, i, j] for i in range(2)
                                                  for j in range(2)]
        dus += [e.du_alpha[k, i, j] for i in range(2) for j in range(2)]
        for du in dus:
            assert np.linalg.norm(du, 2) <= gamma
            P = mt.plant(*fk, du)
            s = mt.svals(P)
            assert s[0] <= sv.beta[k] and s[1] >= sv.alpha[k]
            for i in range(2):
                for j in range(2):
                    assert e.alpha[k, i, j] <= abs(P[i, j]) <= e.beta[k, i, j]
        # the attaining perturbations nearly attain (the mu gap closes for two full blocks)
        if np.isfinite(sv.beta[k]):
            s = mt.svals(mt.plant(*fk, sv.du_beta[k]))[0]
            assert float((mp.mpf(sv.beta[k]) - s) / s) < 1e-6
        if sv.alpha[k] > 0:
            s = mt.svals(mt.plant(*fk, sv.du_alpha[k]))[1]
            assert float((s - mp.mpf(sv.alpha[k])) / s) < 1e-6
    fin = np.isfinite(e.beta)
    assert np.nanmax(e.beta_gap[fin]) < 1e-6 and np.nanmax(e.alpha_gap[e.alpha > 0]) < 1e-6


def _old_alpha(inv: LFT, gamma: float) -> float:
    """The former computation: unverified D-scale value, ``gamma sigma >= 1 - 1e-12`` ill."""
    if gamma * np.linalg.norm(inv.h11[0], 2) >= 1.0 - 1e-12:
        return 0.0
    b = sup_gain(LFT(inv.h11, inv.h12, inv.h21, inv.h22), gamma).beta_est[0]
    return 0.0 if not np.isfinite(b) else 1.0 / b


@pytest.mark.parametrize("kind", ["singular values", "element"])
def test_mimo_alpha_is_right_where_the_generic_inverse_was_not(kind):
    """gamma just above / below the exact threshold of the inverse set (50 digits):
    the minimum is exactly 0 above it; the former formula (which cancels) said alpha > 0."""
    rng = np.random.default_rng(26 if kind == "element" else 27)
    nf = 10
    if kind == "singular values":  # |P^| large: H11 - H12 H22^-1 H21 cancels
        fac = (_c2(rng, nf, 2, 2), 1e-5 * (_c2(rng, nf, 2, 2) + 2 * np.eye(2)),
               _c2(rng, nf, 2, 2), 1e-3 * _c2(rng, nf, 2, 2))
    else:  # element (0, 0): |P_00 Nc_0| >> |Dc_0|, Nc's second row tiny
        D = _c2(rng, nf, 2, 2) + 2 * np.eye(2)
        P = _c2(rng, nf, 2, 2)
        P[:, 0, 0] *= 1e4
        Nc = _c2(rng, nf, 2, 2)
        Nc[:, 1, :] *= 1e-6
        fac = (P @ D, D, Nc, 1e-2 * _c2(rng, nf, 2, 2))
    old_wrong = 0
    for k in range(nf):
        fk = tuple(f[k] for f in fac)
        if kind == "singular values":
            exact = mt.hinv_blocks(*fk)
            generic = dual_youla_lft(*(f[k:k + 1] for f in fac)).inverse()
        else:
            exact = mt.element_inverse_blocks(*fk, 0, 0)
            generic = dual_youla_lft(*(f[k:k + 1] for f in fac)).element(0, 0).inverse()
        threshold = 1 / mt.norm2(exact[0])
        above = float(threshold * (1 + 1e-12))
        while mp.mpf(above) < threshold:
            above = np.nextafter(above, np.inf)
        b = dual_youla_bounds(*(f[k:k + 1] for f in fac), above)
        alpha = b.singular_values.alpha[0] if kind == "singular values" else \
            b.elementwise.alpha[0, 0, 0]
        assert alpha == 0  # exact minimum: 0 (a member of the set has P (or P_00) = 0)
        old_wrong += _old_alpha(generic, above) > 0
        # just below: the exact minimum is positive; the bound is below it. (The element's
        # P^_01 = n_0 . x_1 cancels in the data, |n_0| |x_1| ~ 1e4 |P^_01|: its error radius
        # is real, and 1 / (1 - gamma sigma) amplifies it; hence further from the threshold.)
        below = float(threshold * (1 - (1e-7 if kind == "singular values" else 1e-5)))
        b = dual_youla_bounds(*(f[k:k + 1] for f in fac), below)
        alpha = b.singular_values.alpha[0] if kind == "singular values" else \
            b.elementwise.alpha[0, 0, 0]
        upper = mt.sup_gain_upper(*exact, below, iterations=120)  # >= exact max of inverse
        assert alpha <= 1 / upper
        assert alpha >= (1 / upper) * (1 - 1e-3)
    assert old_wrong >= 2  # the former formula claimed a positive minimum


def test_element_inverse_lft_used_by_the_bounds_matches_factors():
    rng = np.random.default_rng(28)
    fac = (_c2(rng, 5, 2, 2), _c2(rng, 5, 2, 2) + 3 * np.eye(2), _c2(rng, 5, 2, 2),
           _c2(rng, 5, 2, 2))
    b = dual_youla_bounds(*fac, 0.2)
    for i in range(2):
        for j in range(2):
            inv = dual_youla_element_inverse_lft(*fac, i, j)
            sg = sup_gain(inv, 0.2)
            np.testing.assert_allclose(b.elementwise.alpha[:, i, j], 1 / sg.beta, rtol=1e-13)
    sg = sup_gain(dual_youla_inverse_lft(*fac), 0.2)
    np.testing.assert_allclose(b.singular_values.alpha, 1 / sg.beta, rtol=1e-13)


def test_siso_random_against_moebius():
    rng = np.random.default_rng(4)
    n = 400
    a, b, c, d = (rng.standard_normal(n) + 1j * rng.standard_normal(n) for _ in range(4))
    gamma = 0.3
    # (a + b x)/(c + d x) = Fu([-d/c, 1/c; b - a d / c, a / c], x)
    lft = LFT(*(x.reshape(n, 1, 1) for x in (-d / c, 1 / c, b - a * d / c, a / c)))
    gb = elementwise_bounds(lft, gamma)
    for k in range(n):
        lo, hi = mobius_bounds(a[k], b[k], c[k], d[k], gamma)
        np.testing.assert_allclose(gb.alpha[k, 0, 0], lo, rtol=1e-7, atol=1e-12)
        if np.isfinite(hi):
            np.testing.assert_allclose(gb.beta[k, 0, 0], hi, rtol=1e-7)
        else:
            assert np.isinf(gb.beta[k, 0, 0])


def _random_lft(rng, nf, h11_scale=0.4):
    def c(*s):
        return rng.standard_normal(s) + 1j * rng.standard_normal(s)

    h22 = c(nf, 2, 2) + 2.0 * np.eye(2)  # mostly well conditioned: many finite alphas
    return LFT(h11_scale * c(nf, 2, 2), 0.5 * c(nf, 2, 2), 0.5 * c(nf, 2, 2), h22)


def _ball(rng, shape, gamma, radius):
    D = rng.standard_normal(shape) + 1j * rng.standard_normal(shape)
    return D * (gamma * radius / np.linalg.norm(D, 2, axis=(-2, -1)))[..., None, None]


def test_soundness_random_lfts():
    """Thousands of perturbations (interior, boundary, near the extremes) stay in bounds."""
    rng = np.random.default_rng(12)
    nf, gamma = 200, 0.8
    lft = _random_lft(rng, nf)
    eb = elementwise_bounds(lft, gamma)
    sb = singular_value_bounds(lft, gamma)
    assert np.mean(np.isfinite(sb.beta)) > 0.3 and np.mean(sb.alpha > 0) > 0.3
    starts = [eb.du_alpha[:, i, j] for i in range(2) for j in range(2)]
    starts += [eb.du_beta[:, i, j] for i in range(2) for j in range(2)]
    starts += [sb.du_alpha, sb.du_beta]
    n_checked = 0
    for trial in range(60):
        if trial < 20:
            D = _ball(rng, (nf, 2, 2), gamma, rng.uniform(0, 1, (nf,)) ** 0.5)  # interior
        elif trial < 40:
            D = _ball(rng, (nf, 2, 2), gamma, np.ones(nf))  # boundary
        else:  # small moves around the attaining perturbations, projected on the ball
            D = starts[trial % len(starts)] + _ball(rng, (nf, 2, 2), gamma, 0.01 * np.ones(nf))
            nrm = np.linalg.norm(D, 2, axis=(1, 2))
            D = D * np.minimum(1.0, gamma / nrm)[:, None, None]
        P = lft.h22 + lft.h21 @ D @ np.linalg.solve(np.eye(2) - lft.h11 @ D, lft.h12)
        mag = np.abs(P)
        assert np.all(mag <= eb.beta * (1 + 1e-9))
        assert np.all(mag >= eb.alpha * (1 - 1e-9))
        s = np.linalg.svd(P, compute_uv=False)
        assert np.all(s[:, 0] <= sb.beta * (1 + 1e-9))
        assert np.all(s[:, 1] >= sb.alpha * (1 - 1e-9))
        n_checked += nf
    assert n_checked >= 10_000


def test_attaining_perturbations():
    rng = np.random.default_rng(13)
    nf, gamma = 300, 0.8
    lft = _random_lft(rng, nf)
    eb = elementwise_bounds(lft, gamma)
    sb = singular_value_bounds(lft, gamma)
    for bound, att, du in ((eb.beta, eb.beta_attained, eb.du_beta),
                           (eb.alpha, eb.alpha_attained, eb.du_alpha),
                           (sb.beta, sb.beta_attained, sb.du_beta),
                           (sb.alpha, sb.alpha_attained, sb.du_alpha)):
        nrm = np.linalg.norm(du, 2, axis=(-2, -1))
        assert np.all(nrm <= gamma * (1 + 1e-9))
        fin = np.isfinite(bound) & (bound > 0)
        np.testing.assert_allclose(att[fin], bound[fin], rtol=1e-6)
        # infinite beta: the perturbation makes the loop singular; alpha 0: the plant singular
        assert np.all(np.isinf(att[np.isinf(bound)]))
        zero = bound == 0
        assert np.all(att[zero] <= 1e-8 * np.max(np.abs(lft.h22)))
    # the attained plant really has that gain (evaluate independently)
    fin = np.flatnonzero(np.isfinite(sb.beta))
    P = lft_upper(lft.h11[fin], lft.h12[fin], lft.h21[fin], lft.h22[fin], sb.du_beta[fin])
    np.testing.assert_allclose(np.linalg.norm(P, 2, axis=(1, 2)), sb.beta[fin], rtol=1e-6)


def test_beta_agrees_with_bisection_on_mu():
    """Theorem 14 literally: bisection on beta with the D-scaling mu of M_beta."""
    rng = np.random.default_rng(14)
    nf, gamma = 12, 0.8
    lft = _random_lft(rng, nf)
    sg = sup_gain(lft, gamma)
    for k in np.flatnonzero(np.isfinite(sg.beta)):
        lo, hi = 1e-6, 1e6
        for _ in range(80):
            b = np.sqrt(lo * hi)
            M = np.block([[gamma * lft.h11[k], gamma * lft.h12[k]],
                          [lft.h21[k] / b, lft.h22[k] / b]])
            mu, _ = mu_upper(M[None], [(2, 2), (2, 2)])
            lo, hi = (b, hi) if mu[0] >= 1 else (lo, b)
        np.testing.assert_allclose(sg.beta[k], hi, rtol=1e-6)


def test_bound_only_search_gives_the_same_beta_bit_for_bit():
    # attain=False (the performance peak search) skips only the attaining perturbation
    rng = np.random.default_rng(16)
    for h11_scale in (0.4, 0.9):  # mostly well-posed lines, and more ill-posed ones
        lft = _random_lft(rng, 80, h11_scale)
        full, bound = sup_gain(lft, 0.8), sup_gain(lft, 0.8, attain=False)
        assert np.isfinite(full.beta).any() and np.isinf(full.beta).any()
        for name in ("beta", "beta_hat", "beta_est", "d", "wellposed"):
            np.testing.assert_array_equal(getattr(bound, name), getattr(full, name), err_msg=name)
        assert np.all(bound.mu_gap == 0.0)


def test_inverse_lft():
    rng = np.random.default_rng(15)
    lft = _random_lft(rng, 50)
    D = _ball(rng, (50, 2, 2), 0.5, np.ones(50))
    np.testing.assert_allclose(lft.inverse().evaluate(D), np.linalg.inv(lft.evaluate(D)),
                               rtol=1e-9, atol=1e-12)


def test_ill_posed_gamma_gives_infinite_beta_with_singular_loop():
    lft = dual_youla_lft(3.0, 1.0, -2.5, 2.25)
    sg = sup_gain(lft, 0.5)
    assert np.isinf(sg.beta[0])
    assert abs(1 - lft.h11[0, 0, 0] * sg.du[0, 0, 0]) < 1e-12
    with pytest.raises(IllPosedSetError, match="singular"):
        lft.evaluate(sg.du)


def test_singular_h22():
    rng = np.random.default_rng(16)
    lft = _random_lft(rng, 4)
    h22 = lft.h22.copy()
    h22[1] = np.array([[1.0, 2.0], [2.0, 4.0]])  # rank one at line 1
    h22[2, 0, 1] = 0.0  # zero element at line 2
    lft = LFT(lft.h11, lft.h12, lft.h21, h22)
    with pytest.raises(SingularH22Error, match="singular at 1 line"):
        lft.inverse()
    sb = singular_value_bounds(lft, 0.1)
    assert sb.alpha[1] == 0 and np.all(sb.du_alpha[1] == 0)  # Theorem 10: alpha := 0
    eb = elementwise_bounds(lft, 0.1)
    assert eb.alpha[2, 0, 1] == 0  # Corollary 11
    with pytest.raises(SingularH22Error, match="needs a square"):
        singular_value_bounds(LFT(lft.h11, lft.h12, lft.h21[:, :1], lft.h22[:, :1]), 0.1)


def test_bad_sizes_and_gamma():
    with pytest.raises(ShapeMismatchError, match="block sizes do not fit"):
        LFT(np.zeros((3, 2, 2)), np.zeros((3, 2, 2)), np.zeros((3, 2, 1)), np.zeros((3, 2, 2)))
    with pytest.raises(ShapeMismatchError, match="frequency lines"):
        LFT(np.zeros((3, 2, 2)), np.zeros((4, 2, 2)), np.zeros((3, 2, 2)), np.zeros((3, 2, 2)))
    with pytest.raises(ValueError, match="gamma must be finite"):
        elementwise_bounds(dual_youla_lft(3.0, 1.0, -2.5, 2.25), -1.0)


def test_table1_command(capsys):
    from rcrid_nodes.cli.main import main

    assert main(["table1"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[2].split() == ["0.1", "2.58", "3.70"]
    assert out[3].split() == ["0.4", "1.95", "inf"]
    assert out[4].split() == ["1", "0.50", "inf"]


# --- envelopes valid on the whole frequency axis (a realistic set from sim_plant) ----------

@pytest.fixture(scope="module")
def realistic_set():
    """P^ = true plant at 'nominal', Po = true plant at 'x_far', gamma just above its Du."""
    C, W = cexp(), default_weights()
    lcf, rcf = fz.coinner_lcf(C, W), fz.weighted_normalized_rcf(C, W)
    N_hat, D_hat = fz.control_relevant_rcf(true_plant("nominal"), lcf, W, C)
    factors = (N_hat, D_hat, rcf.Nc, rcf.Dc)
    # 52,000 check frequencies, refined at the flexible modes (the true plant's are shifted)
    f_chk = np.unique(np.concatenate(
        [np.geomspace(0.5, 1249.0, 10000)]
        + [f0 * np.linspace(0.96, 1.04, 6000) for f0 in (196, 214, 530, 680, 850, 1010, 1160)]))
    # N^ and D^ share their states: one solve for both
    ND = control.ss(N_hat.A, N_hat.B, np.vstack([N_hat.C, D_hat.C]),
                    np.vstack([N_hat.D, D_hat.D]), N_hat.dt)
    nd = freqresp(ND, f_chk)
    fac = [nd[:, :2], nd[:, 2:], freqresp(rcf.Nc, f_chk), freqresp(rcf.Dc, f_chk)]
    Po = true_plant_frf(f_chk, "x_far")
    du = perturbation_from_plant(Po, *fac)
    gamma = 1.02 * float(np.max(np.linalg.norm(du, 2, axis=(1, 2))))
    res = model_set_bounds(*factors, gamma, np.geomspace(0.5, 1249.0, 400), rtol=1e-2,
                           max_points=40000)
    return factors, gamma, res, f_chk, Po, du


def test_refinement_report(realistic_set):
    factors, gamma, res, *_ = realistic_set
    assert res.n_start == 400 and res.n_added == res.f_hz.size - 400 > 1000
    assert np.all(np.diff(res.f_hz) > 0)
    assert not res.capped and res.n_unresolved == 0 and res.worst_excess <= 1e-2
    assert np.all(res.excess >= 0)
    # refined where H varies fast: the flexible modes of P^ (196 and 214 Hz)
    near = np.sum((res.f_hz > 190) & (res.f_hz < 220))
    far = np.sum((res.f_hz > 300) & (res.f_hz < 330))
    assert near > 20 * far
    assert res.points.elementwise.attainment_ok and res.points.singular_values.attainment_ok
    # envelopes enclose their endpoint bounds
    e, sv = res.points.elementwise, res.points.singular_values
    assert np.all(res.beta_env >= np.maximum(e.beta[:-1], e.beta[1:]))
    assert np.all(res.alpha_env <= np.minimum(e.alpha[:-1], e.alpha[1:]))
    assert np.all(res.beta_sv_env >= np.maximum(sv.beta[:-1], sv.beta[1:]))
    assert np.all(res.alpha_sv_env <= np.minimum(sv.alpha[:-1], sv.alpha[1:]))


def test_envelopes_bound_point_bounds_on_a_finer_grid(realistic_set):
    """Brute force: point bounds on a 100x finer grid inside intervals stay in the envelope."""
    factors, gamma, res, *_ = realistic_set
    rng = np.random.default_rng(29)
    sv = res.points.singular_values
    fin = np.flatnonzero(np.isfinite(sv.beta[:-1]))
    peaks = fin[np.argsort(-sv.beta[:-1][fin])[:15]]  # at the resonances
    lows = np.flatnonzero((res.f_hz[:-1] > 0.5) & (res.f_hz[:-1] < 8.0))  # alpha informative
    ks = np.unique(np.concatenate([peaks, rng.choice(res.f_hz.size - 1, 15, replace=False),
                                   rng.choice(lows, 10, replace=False)]))
    t = np.linspace(0, 1, 102)[1:-1]
    f = (res.f_hz[ks, None] + t[None] * (res.f_hz[ks + 1] - res.f_hz[ks])[:, None]).ravel()
    kk = np.repeat(ks, t.size)
    pts = dual_youla_bounds(*(freqresp(s, f) for s in factors), gamma, f)
    e = pts.elementwise
    assert np.all(e.beta <= res.beta_env[kk]) and np.all(e.alpha >= res.alpha_env[kk])
    assert np.all(pts.singular_values.beta <= res.beta_sv_env[kk])
    assert np.all(pts.singular_values.alpha >= res.alpha_sv_env[kk])
    assert np.all(pts.wellposed <= res.wellposed_env[kk])
    assert np.any(np.isfinite(res.beta_sv_env[kk])) and np.any(res.alpha_sv_env[kk] > 0)


def test_plant_inside_the_set_is_inside_the_envelopes(realistic_set):
    factors, gamma, res, f_chk, Po, du = realistic_set
    assert f_chk.size >= 50000
    assert np.all(np.linalg.norm(du, 2, axis=(1, 2)) <= gamma)  # a member at every f_chk
    k = res.interval_of(f_chk)
    mag = np.abs(Po)
    assert np.all(mag <= res.beta_env[k]) and np.all(mag >= res.alpha_env[k])
    s = np.linalg.svd(Po, compute_uv=False)
    assert np.all(s[:, 0] <= res.beta_sv_env[k]) and np.all(s[:, 1] >= res.alpha_sv_env[k])
    # informative where it should be: finite upper bounds across the 200 Hz modes
    m = (f_chk > 150) & (f_chk < 250)
    assert np.all(np.isfinite(res.beta_env[k[m]]))
    with pytest.raises(ModelSetError, match="must lie in"):
        res.interval_of(np.array([2000.0]))


@pytest.mark.parametrize("mode", ["processes", "threads"])
def test_halves_side_by_side_equal_one_pass(realistic_set, mode):
    """The start grid cut in two halves refined side by side: the one-pass result, bit for bit."""
    factors, gamma, res, *_ = realistic_set
    two = model_set_bounds(*factors, gamma, np.geomspace(0.5, 1249.0, 400), rtol=1e-2,
                           max_points=40000, parallel=mode)
    assert two.n_start == res.n_start and two.n_added == res.n_added
    assert two.rounds == res.rounds and two.n_unresolved == res.n_unresolved == 0
    assert two.worst_excess == res.worst_excess and not two.capped
    np.testing.assert_array_equal(two.f_hz, res.f_hz)
    for name in ("beta_env", "alpha_env", "beta_sv_env", "alpha_sv_env", "wellposed_env",
                 "excess"):
        np.testing.assert_array_equal(getattr(two, name), getattr(res, name), err_msg=name)
    for part in ("elementwise", "singular_values"):
        a, b = getattr(two.points, part), getattr(res.points, part)
        for name in ("alpha", "beta", "du_alpha", "du_beta", "alpha_gap", "beta_gap"):
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
        assert a.attainment_ok == b.attainment_ok
    np.testing.assert_array_equal(two.points.wellposed, res.points.wellposed)


def test_model_set_bounds_input_errors():
    C, W = cexp(), default_weights()
    rcf = fz.weighted_normalized_rcf(C, W)
    with pytest.raises(ModelSetError, match="discrete-time"):
        model_set_bounds(np.eye(2), rcf.Nc, rcf.Nc, rcf.Dc, 0.1, [1.0, 2.0])
    with pytest.raises(ModelSetError, match="inside"):
        model_set_bounds(rcf.Dc, rcf.Dc, rcf.Nc, rcf.Dc, 0.1, [1.0, 2000.0])
