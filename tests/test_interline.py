"""Local rational models between validation lines (rcrid_nodes.interline)."""

from __future__ import annotations

import numpy as np

from rcrid_nodes.interline import (
    cross_validate,
    interval_windows,
    local_rational_fit,
    select_local_models,
)

TS = 4e-4


def _resonant(theta: np.ndarray, poles: list[complex], residues: list[np.ndarray]) -> np.ndarray:
    """``vec`` of a 2x2 rational function sum_k R_k / (z - p_k) + conj terms at z = e^{j theta}."""
    z = np.exp(1j * theta)
    out = np.zeros((theta.size, 4), complex)
    for p, R in zip(poles, residues, strict=True):
        out += R.ravel()[None, :] / (z[:, None] - p) + np.conj(R.ravel())[None, :] / (z[:, None] - np.conj(p))
    return out


def _pole(f_hz: float, bandwidth_hz: float) -> complex:
    d = np.pi * bandwidth_hz * TS  # 1 - |p| for a half-power bandwidth b: b = 2 d / (2 pi Ts)
    return (1 - d) * np.exp(2j * np.pi * f_hz * TS)


def test_windows_hold_2r_lines_around_each_interval():
    w = interval_windows(20, 4)
    assert w.shape == (19, 8)
    for j, row in enumerate(w):
        assert np.all(np.diff(row) == 1) and row[0] <= j and row[-1] >= j + 1


def test_rational_model_interpolates_a_resonance_between_coarse_lines():
    # one resonance of 2 Hz bandwidth, lines every 1 Hz: the peak lies between two lines
    rng = np.random.default_rng(0)
    R = rng.standard_normal((2, 2)) + 1j * rng.standard_normal((2, 2))
    p = _pole(200.37, 2.0)
    f = np.arange(180.0, 221.0)
    th = 2 * np.pi * f * TS
    X = _resonant(th, [p], [R * 1e-3])
    win = interval_windows(f.size, 4)
    targets = th[:-1, None] + np.linspace(0.1, 0.9, 9)[None, :] * np.diff(th)[:, None]
    fit = local_rational_fit(th, X, np.ones(f.size), win, targets, deg_num=2, deg_den=2)
    truth = _resonant(targets.ravel(), [p], [R * 1e-3]).reshape(fit.values.shape)
    rel = np.abs(fit.values - truth).max() / np.abs(truth).max()
    assert rel < 1e-6
    # the prediction is linear in the data with the returned weights
    np.testing.assert_allclose(np.einsum("mkw,mwq->mkq", fit.weights, X[win]), fit.values,
                               rtol=1e-10, atol=1e-14)
    # a local pole of the window containing the peak is the true one
    j = int(np.searchsorted(f, 200.37)) - 1
    th_p = 2 * np.pi * 200.37 * TS - 1j * np.log(abs(p))  # z_p = exp(j theta_p)
    assert np.min(np.abs(fit.poles[j] - th_p)) < 1e-9


def test_model_selection_keeps_noise_from_placing_spurious_poles():
    # a smooth function plus white noise: the polynomial explains it; no spike between lines
    rng = np.random.default_rng(1)
    f = np.arange(1.0, 301.0)
    th = 2 * np.pi * f * TS
    smooth = np.stack([np.cos(th * 40), np.sin(th * 30), th, 1 + 0 * th], 1).astype(complex)
    noise = 0.05 * (rng.standard_normal((f.size, 4)) + 1j * rng.standard_normal((f.size, 4)))
    X = smooth + noise
    w = np.full(f.size, 1 / (0.05 * np.sqrt(2)))
    win = interval_windows(f.size, 4)
    targets = th[:-1, None] + np.linspace(0.1, 0.9, 9)[None, :] * np.diff(th)[:, None]
    fit, chosen = select_local_models(th, X, w, win, targets)
    truth_t = np.stack([np.cos(targets * 40), np.sin(targets * 30), targets, 1 + 0 * targets], 2)
    assert np.mean(chosen == 0) > 0.9
    assert np.abs(fit.values - truth_t).max() < 4 * 0.05


def test_cross_validation_flags_unresolved_resonances_and_passes_resolved_ones():
    # three narrow resonances (0.4 Hz bandwidth) within 3 Hz: a window of 8 lines at 1 Hz
    # spacing holds all of them (more than its two local poles), at 0.1 Hz one or two
    rng = np.random.default_rng(2)
    Rs = [1e-4 * (rng.standard_normal((2, 2)) + 1j * rng.standard_normal((2, 2)))
          for _ in range(3)]
    poles = [_pole(fr, 0.4) for fr in (200.05, 201.45, 203.3)]
    for spacing, resolved in ((0.1, True), (1.0, False)):
        f = np.arange(190.0, 215.0, spacing)
        th = 2 * np.pi * f * TS
        X = _resonant(th, poles, Rs)
        cv = cross_validate(th, X, np.ones(f.size), 4, noise_rms=None)
        err = np.abs(cv.values[:, 0] - X).max() / np.abs(X).max()
        assert (err < 1e-3) == resolved, (spacing, err)


def test_batched_helpers_equal_their_reference_definitions():
    # the closed forms used for speed (issue 12) against numpy's general routines
    from rcrid_nodes.interline import _least_squares, _vander, _weighted_powers

    rng = np.random.default_rng(3)
    t = rng.uniform(-1.0, 1.0, (50, 7))
    np.testing.assert_allclose(_vander(t, 4), t[..., None] ** np.arange(5), rtol=4e-16, atol=0)
    coef = rng.normal(size=(50, 1, 3)) + 1j * rng.normal(size=(50, 1, 3))
    P = _vander(t, 3)[..., 1:]
    np.testing.assert_allclose(_weighted_powers(P, coef), np.einsum("mkl,mxl->mk", P, coef),
                               rtol=1e-14)
    y = rng.normal(size=(60, 32)) + 1j * rng.normal(size=(60, 32))
    for k in (1, 2, 3):
        A = rng.normal(size=(60, 32, k)) + 1j * rng.normal(size=(60, 32, k))
        A[0] = 0.0  # all columns zero: the pseudo-inverse gives 0
        if k >= 2:
            A[1, :, 1] = (2.0 - 1.0j) * A[1, :, 0]  # rank one: the minimum-norm solution
        ref = (np.linalg.pinv(A) @ y[..., None])[..., 0]
        np.testing.assert_allclose(_least_squares(A, y), ref, rtol=1e-12, atol=1e-14)
