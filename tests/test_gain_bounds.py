"""Gain bounds of uncertain LFT sets: Table I, soundness, attainment, bad input."""

from __future__ import annotations

import numpy as np
import pytest

from rcrid_nodes.gain_bounds import (
    elementwise_bounds,
    lft_upper,
    singular_value_bounds,
    sup_gain,
    table1,
)
from rcrid_nodes.model_set import LFT, IllPosedSetError, ShapeMismatchError, SingularH22Error, dual_youla_lft
from rcrid_nodes.mu import mu_upper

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
