"""Coprime factorizations (paper Theorem 3, Definition 5 / eq. (14), eq. (12)) on a dense grid."""

from __future__ import annotations

import control
import numpy as np
import pytest

from rcrid_nodes.controller import cexp
from rcrid_nodes.factorizations import (
    FactorizationError,
    NotStabilizingError,
    closed_loop_poles,
    coinner_lcf,
    control_relevant_rcf,
    inner_rcf,
    weighted_normalized_rcf,
)
from rcrid_nodes.lti import DEFAULT_SAMPLE_TIME as TS
from rcrid_nodes.lti import freqresp
from rcrid_nodes.weights import default_weights
from sim_plant.model import true_plant

# Dense grid: linear up to Nyquist plus a log grid down to 1 mHz (near the integrators).
F = np.unique(np.concatenate([np.linspace(0.5, 1249.5, 10000), np.geomspace(1e-3, 0.5, 300)]))
I2 = np.eye(2)
TOL = 1e-9


def _H(x):
    return np.conj(np.swapaxes(x, 1, 2))


def _spectral_radius(sys):
    return max(np.abs(np.linalg.eigvals(np.asarray(sys.A))), default=0.0)


@pytest.fixture(scope="module")
def setup():
    C = cexp()
    w = default_weights()
    return C, w, coinner_lcf(C, w), weighted_normalized_rcf(C, w)


def test_controller_has_integrators(setup):
    C = setup[0]
    assert np.sum(np.isclose(np.linalg.eigvals(np.asarray(C.A)), 1.0, atol=1e-12)) == 2


def test_coinner_lcf_properties(setup):
    C, w, lcf, _ = setup
    Ne, De = freqresp(lcf.Ne, F), freqresp(lcf.De, F)
    # Ne~ Ne~^* = I
    np.testing.assert_allclose(Ne @ _H(Ne), np.broadcast_to(I2, (F.size, 2, 2)), atol=TOL)
    # De~^-1 Ne~ = [C V2, V1] (relative to the size of the response at each line)
    wide = np.concatenate([freqresp(C, F) @ freqresp(w.V2, F), freqresp(w.V1, F)], axis=2)
    err = np.abs(np.linalg.solve(De, Ne) - wide).max(axis=(1, 2)) / np.abs(wide).max(axis=(1, 2))
    assert err.max() < TOL
    # both factors stable; the split Ne~ = [Ne~2, Ne~1]
    assert _spectral_radius(lcf.Ne) < 1 and _spectral_radius(lcf.De) < 1
    np.testing.assert_array_equal(freqresp(lcf.Ne2, F[:5]), Ne[:5, :, :2])
    np.testing.assert_array_equal(freqresp(lcf.Ne1, F[:5]), Ne[:5, :, 2:])


def test_weighted_normalized_rcf_properties(setup):
    C, w, _, rcf = setup
    Nc, Dc = freqresp(rcf.Nc, F), freqresp(rcf.Dc, F)
    G = np.concatenate([freqresp(w.Wu, F) @ Nc, freqresp(w.Wy, F) @ Dc], axis=1)
    # (14): [Wu Nc; Wy Dc]^* [Wu Nc; Wy Dc] = I
    np.testing.assert_allclose(_H(G) @ G, np.broadcast_to(I2, (F.size, 2, 2)), atol=TOL)
    # Nc Dc^-1 = Cexp, relative per line (C has integrators: |C| grows as f -> 0)
    Cf = freqresp(C, F)
    err = np.abs(Nc @ np.linalg.inv(Dc) - Cf).max(axis=(1, 2)) / np.abs(Cf).max(axis=(1, 2))
    assert err.max() < TOL
    assert _spectral_radius(rcf.Nc) < 1 and _spectral_radius(rcf.Dc) < 1


def test_dc_behaviour_of_factors_with_integrating_controller(setup):
    # C has a pole at z = 1, so Dc(1) must be singular there and De~(1) as well
    _, _, lcf, rcf = setup
    assert np.linalg.svd(freqresp(rcf.Dc, [0.0])[0], compute_uv=False).min() < 1e-9
    assert np.linalg.svd(freqresp(lcf.De, [0.0])[0], compute_uv=False).min() < 1e-9


def test_inner_rcf_of_generic_tall_system():
    rng = np.random.default_rng(3)
    n = 6
    A = rng.standard_normal((n, n))
    A *= 1.3 / max(abs(np.linalg.eigvals(A)))  # unstable on purpose
    G = control.ss(A, rng.standard_normal((n, 2)), rng.standard_normal((3, n)),
                   rng.standard_normal((3, 2)), TS)
    N, M = inner_rcf(G)
    Nf, Mf, Gf = freqresp(N, F), freqresp(M, F), freqresp(G, F)
    np.testing.assert_allclose(_H(Nf) @ Nf, np.broadcast_to(I2, (F.size, 2, 2)), atol=TOL)
    np.testing.assert_allclose(Nf @ np.linalg.inv(Mf), Gf, rtol=TOL, atol=TOL * abs(Gf).max())
    assert _spectral_radius(N) < 1


def test_inner_rcf_rejects_rank_deficient_d():
    G = control.ss([[0.5]], [[1.0, 1.0]], [[1.0], [1.0]], [[1.0, 1.0], [1.0, 1.0]], TS)
    with pytest.raises(FactorizationError, match="D must have full column rank"):
        inner_rcf(G, name="bad")


def test_control_relevant_rcf_of_true_plant(setup):
    C, w, lcf, _ = setup
    P = true_plant()
    N, D = control_relevant_rcf(P, lcf, w, C)
    assert _spectral_radius(N) < 1
    f = F[F > 0.4]
    Pf, Nf, Df = freqresp(P, f), freqresp(N, f), freqresp(D, f)
    # (12) evaluated pointwise as the independent reference
    Ne2 = freqresp(lcf.Ne2, f)
    D12 = np.linalg.inv(freqresp(lcf.De, f) + Ne2 @ np.linalg.inv(freqresp(w.V2, f)) @ Pf)
    np.testing.assert_allclose(Df, D12, atol=TOL * abs(D12).max())
    np.testing.assert_allclose(Nf, Pf @ D12, atol=TOL * abs(Pf @ D12).max())
    # De~ D^ + Ne~2 V2^-1 N^ = I  (the linear structure of (12))
    lhs = freqresp(lcf.De, f) @ Df + Ne2 @ np.linalg.inv(freqresp(w.V2, f)) @ Nf
    np.testing.assert_allclose(lhs, np.broadcast_to(I2, (f.size, 2, 2)), atol=1e-8)


def test_control_relevant_rcf_rejects_unstabilized_model(setup):
    C, w, lcf, _ = setup
    # a plant with the wrong sign: positive feedback, the closed loop is unstable
    P = true_plant()
    bad = control.ss(P.A, -np.asarray(P.B), P.C, P.D, TS)
    assert max(abs(closed_loop_poles(bad, C))) > 1
    with pytest.raises(NotStabilizingError, match="does not stabilize the model"):
        control_relevant_rcf(bad, lcf, w, C)


def test_closed_loop_poles_match_python_control(setup):
    C = setup[0]
    P = true_plant()
    ref = control.poles(control.feedback(control.series(C, P), np.eye(2)))
    ours = closed_loop_poles(P, C)
    np.testing.assert_allclose(np.sort_complex(ours), np.sort_complex(ref), atol=1e-8)


@pytest.mark.parametrize(("plant", "dt", "mass", "bandwidth"), [
    ("siso_1khz.yaml", 1e-3, 2.0, 20.0), ("three_axis_10khz.yaml", 1e-4, 10.0, 100.0)])
def test_factorizations_for_n_axes(plant, dt, mass, bandwidth):
    """Theorem 3, (14) and (12) for n = 1 at 1 kHz and n = 3 at 10 kHz on a dense grid."""
    from pathlib import Path

    from rcrid_nodes.errors import DimensionMismatchError, SampleTimeMismatchError
    from sim_plant.model import true_plant as plant_of
    from sim_plant.plant_file import load_plant_file

    stage = load_plant_file(Path(__file__).resolve().parents[1] / "examples" / "plants" / plant)
    n = len(stage.axes)
    C = cexp(mass, bandwidth, n_axes=n, sample_time=dt)
    w = default_weights(n, dt)
    f = np.unique(np.concatenate([np.linspace(0.5, 0.5 / dt - 0.5, 4000), np.geomspace(1e-3, 0.5, 100)]))
    I = np.broadcast_to(np.eye(n), (f.size, n, n))
    lcf = coinner_lcf(C, w)
    Ne, De = freqresp(lcf.Ne, f), freqresp(lcf.De, f)
    assert Ne.shape[1:] == (n, 2 * n) and float(lcf.Ne.dt) == dt
    np.testing.assert_allclose(Ne @ _H(Ne), I, atol=TOL)
    wide = np.concatenate([freqresp(C, f) @ freqresp(w.V2, f), freqresp(w.V1, f)], axis=2)
    err = np.abs(np.linalg.solve(De, Ne) - wide).max(axis=(1, 2)) / np.abs(wide).max(axis=(1, 2))
    assert err.max() < TOL
    rcf = weighted_normalized_rcf(C, w)
    G = np.concatenate([freqresp(w.Wu, f) @ freqresp(rcf.Nc, f),
                        freqresp(w.Wy, f) @ freqresp(rcf.Dc, f)], axis=1)
    np.testing.assert_allclose(_H(G) @ G, I, atol=TOL)
    P = plant_of(stage=stage)
    N, D = control_relevant_rcf(P, lcf, w, C)
    assert (N.noutputs, N.ninputs, float(N.dt)) == (n, n, dt)
    fp = f[f > 0.4]
    Ne2 = freqresp(lcf.Ne2, fp)
    D12 = np.linalg.inv(freqresp(lcf.De, fp) + Ne2 @ np.linalg.solve(freqresp(w.V2, fp), freqresp(P, fp)))
    np.testing.assert_allclose(freqresp(D, fp), D12, atol=TOL * abs(D12).max())
    with pytest.raises(SampleTimeMismatchError, match="controller C has 0.0004 s"):
        coinner_lcf(cexp(mass, bandwidth, n_axes=n), w)
    with pytest.raises(DimensionMismatchError, match=f"must be {n}x{n} like the weights"):
        coinner_lcf(cexp(mass, bandwidth, n_axes=n + 1, sample_time=dt), w)
