"""gamma on the frequency continuum (rcrid_nodes.uncertainty) against known perturbations."""

from __future__ import annotations

import numpy as np
import pytest

from rcrid_nodes.uncertainty import InterlineOptions, ValidationData, estimate_gamma

TS = 4e-4
NYQ = 0.5 / TS


def _du(f: np.ndarray, f_r: float = 200.0, bw: float = 1.0) -> np.ndarray:
    """A 2x2 stable perturbation with a resonance of half-power bandwidth ``bw``."""
    d = np.pi * bw * TS
    p = (1 - d) * np.exp(2j * np.pi * f_r * TS)
    z = np.exp(2j * np.pi * f * TS)[:, None, None]
    R = np.array([[1.0, 0.4j], [-0.3, 0.5]]) * 2 * d
    return 0.05 + R / (z - p) + np.conj(R) / (z - np.conj(p))


def _sup(f_r: float = 200.0, bw: float = 1.0) -> float:
    f = np.linspace(f_r - 5 * bw, f_r + 5 * bw, 200001)
    return float(np.linalg.svd(_du(f, f_r, bw), compute_uv=False)[:, 0].max())


# factors with N^ = 0, D^ = I, Nc = 0, Dc = I: [No; Do] = [Du; I] and Du is read directly
def _factor(kind: str):
    I = np.eye(2)
    value = {"N_hat": 0 * I, "D_hat": I, "Nc": 0 * I, "Dc": I}[kind]
    return lambda f: np.broadcast_to(value, (np.size(f), 2, 2)).astype(complex)


FACTORS = [_factor(k) for k in ("N_hat", "D_hat", "Nc", "Dc")]


def _validation(f: np.ndarray, noise: float, rng, dof: int = 9, f_r: float = 200.0,
                bw: float = 1.0) -> ValidationData:
    Du = _du(f, f_r, bw)
    No, Do = Du.copy(), np.broadcast_to(np.eye(2), Du.shape).astype(complex).copy()
    cov = None
    if noise > 0:
        e = noise * (rng.standard_normal((f.size, 2, 2)) + 1j * rng.standard_normal((f.size, 2, 2)))
        No = No + e / np.sqrt(2)
        cov = np.zeros((f.size, 8, 8), complex)
        for i in (0, 1, 4, 5):  # vec([No; Do]) columns stacked: No entries at 0, 1, 4, 5
            cov[:, i, i] = noise**2
        cov += 1e-30 * np.eye(8)  # Do is exact
    return ValidationData("val", f, No, Do, cov=cov, dof=dof if noise > 0 else None,
                          condition="c")


def _lines(spacing: float, zoom: tuple[float, float] | None = None,
           base: float = 2.0) -> np.ndarray:
    """Lines at ``spacing`` (offset by half of it); with ``zoom``, only there, else ``base``."""
    if zoom is None:
        return np.arange(0.5 * spacing, NYQ, spacing)
    coarse = np.arange(0.5 * base, NYQ, base)
    coarse = coarse[(coarse < zoom[0]) | (coarse > zoom[1])]
    return np.sort(np.concatenate([coarse, np.arange(zoom[0], zoom[1], spacing)]))


def test_lines_alone_miss_a_peak_between_lines_the_continuum_does_not():
    f = _lines(1.0)  # 1 Hz spacing, peak halfway between two lines, bandwidth 1 Hz
    g = estimate_gamma([_validation(f, 0.0, None)], *FACTORS, sample_time=TS)
    true = _sup()
    assert g.gamma_lines < 0.9 * true  # the issue: the lines underestimate the peak
    assert true <= g.gamma <= 1.05 * true
    assert g.f_fine.size > 0 and g.upper_fine.max() == pytest.approx(g.gamma)


def test_noisy_coverage_stays_within_the_confidence():
    rng = np.random.default_rng(7)
    f = _lines(0.25, zoom=(190.125, 210.0))
    true = _sup()
    misses, ratios = 0, []
    for _ in range(40):
        g = estimate_gamma([_validation(f, 2e-3, rng)], *FACTORS, confidence=0.95,
                           sample_time=TS, resonances=[(200.0, 1.0)])
        misses += g.gamma < true
        ratios.append(g.gamma / true)
        assert g.gamma_unfalsified <= g.gamma_lines <= g.gamma
    # P(miss) <= 5 % per run: 40 runs allow 5 (binomial tail < 5 %)
    assert misses <= 5
    assert np.median(ratios) < 1.3


def test_guarantee_needs_resolution_range_and_passing_cross_validation():
    true_res = [(200.0, 1.0)]
    fine = estimate_gamma([_validation(_lines(0.25, zoom=(190.125, 210.0)), 0.0, None)], *FACTORS,
                          sample_time=TS,
                          resonances=true_res)
    assert fine.guaranteed and fine.per_condition[0].covers_axis
    coarse = estimate_gamma([_validation(_lines(1.0), 0.0, None)], *FACTORS, sample_time=TS,
                            resonances=true_res)
    c = coarse.per_condition[0]
    assert not coarse.guaranteed and c.coarse_resonances_hz == (200.0,)
    assert c.min_lines_per_bandwidth == pytest.approx(1.0, rel=0.01)
    short = estimate_gamma([_validation(np.arange(0.5, 1000.0, 1.0), 0.0, None)], *FACTORS,
                           sample_time=TS, resonances=true_res)
    s = short.per_condition[0]
    assert not short.guaranteed and not s.covers_axis and s.validated_range_hz[1] < 1000


def test_records_of_one_condition_are_pooled_and_lines_only_mode_still_works():
    f = _lines(2.0)
    a = _validation(f[::2], 0.0, None)
    b = _validation(f[1::2], 0.0, None)
    g = estimate_gamma([a, b], *FACTORS, sample_time=TS)
    assert len(g.per_condition) == 1 and g.per_condition[0].n_lines == f.size
    only = estimate_gamma([a, b], *FACTORS, sample_time=TS, interline=None)
    assert only.gamma == only.gamma_lines and not only.guaranteed
    with pytest.raises(ValueError, match="half_window"):
        InterlineOptions(half_window=1)


def test_fast_sigma_max_and_covariance_combination_equal_svd_and_einsum():
    # closed forms used for speed (issue 12) against their definitions
    from rcrid_nodes.uncertainty import _combine_cov, _sigma_max

    rng = np.random.default_rng(5)
    for shape in ((200, 2, 2), (200, 1, 3), (200, 3, 1), (200, 2, 4), (200, 4, 2), (50, 3, 3)):
        X = rng.normal(size=shape) + 1j * rng.normal(size=shape)
        X[0] *= 1e-9  # scale-free
        X[1, ..., 0] = 0.0  # rank deficient
        np.testing.assert_allclose(_sigma_max(X), np.linalg.svd(X, compute_uv=False)[:, 0],
                                   rtol=1e-14)
    c2 = rng.uniform(size=(30, 5, 8))
    cov = rng.normal(size=(30, 8, 4, 4)) + 1j * rng.normal(size=(30, 8, 4, 4))
    np.testing.assert_allclose(_combine_cov(c2, cov), np.einsum("mkw,mwab->mkab", c2, cov),
                               rtol=1e-13, atol=1e-15)
