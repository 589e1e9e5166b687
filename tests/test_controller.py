"""Cexp against the true plant, DiscreteController stepping, controller serialisation."""

from __future__ import annotations

import json
from pathlib import Path

import control
import numpy as np
import pytest
import scipy.optimize

from rcrid_nodes.controller import (
    ControllerError,
    DiscreteController,
    cexp,
    controller_from_dict,
    controller_from_json,
    controller_to_dict,
    controller_to_json,
    load_controller,
    save_controller,
    validate_controller,
)
from rcrid_nodes.errors import DimensionMismatchError, SampleTimeMismatchError
from rcrid_nodes.lti import DEFAULT_SAMPLE_TIME as TS
from rcrid_nodes.lti import freqresp
from sim_plant.model import CONDITIONS, true_plant, true_plant_frf

MS_LIMIT = 2.5  # modulus margin a motion engineer accepts (issue 2, item 3)


def _closed_loop_a(P: control.StateSpace, C: control.StateSpace) -> np.ndarray:
    """A matrix of the loop v = C e, e = -y, y = P v, written out by hand (P has D = 0)."""
    Ap, Bp, Cp = P.A, P.B, P.C
    Ac, Bc, Cc, Dc = C.A, C.B, C.C, C.D
    assert np.all(P.D == 0)
    return np.block([[Ap - Bp @ Dc @ Cp, Bp @ Cc], [-Bc @ Cp, Ac]])


def _grid(P: control.StateSpace) -> np.ndarray:
    """Log grid plus a fine local grid around every lightly damped plant pole."""
    f = [np.logspace(-1, np.log10(1249.0), 4000)]
    z = np.linalg.eigvals(P.A)
    z = z[(np.abs(z) > 1e-12) & (z.imag > 1e-9)]
    s = np.log(z) / TS
    for sk in s:
        fn = abs(sk) / (2 * np.pi)
        zeta = -sk.real / abs(sk)
        half = max(10 * zeta * fn, 1.0)
        f.append(np.linspace(max(fn - half, 0.1), min(fn + half, 1249.0), 801))
    return np.unique(np.concatenate(f))


def _sigma_max_s(P: control.StateSpace, C: control.StateSpace, f: np.ndarray, cond: str):
    L = true_plant_frf(f, cond) @ freqresp(C, f)
    S = np.linalg.inv(np.eye(2) + L)
    return np.linalg.svd(S, compute_uv=False)[:, 0], L


@pytest.fixture(scope="module")
def controller() -> control.StateSpace:
    return cexp()


def test_cexp_structure(controller: control.StateSpace) -> None:
    validate_controller(controller)
    assert controller.dt == TS and controller.nstates == 8
    f = np.logspace(-1, np.log10(1200), 200)
    Cf = freqresp(controller, f)
    np.testing.assert_array_equal(Cf[:, 0, 1], 0)  # decentralized
    np.testing.assert_array_equal(Cf[:, 1, 0], 0)
    # integrator: one pole at z = 1 per axis (|C| grows as 1/f at low frequency)
    poles = np.linalg.eigvals(controller.A)
    assert np.sum(np.abs(poles - 1) < 1e-9) == 2
    assert np.all(np.abs(poles) <= 1 + 1e-12)
    ratio = np.abs(Cf[0, 0, 0]) / np.abs(Cf[1, 0, 0])
    np.testing.assert_allclose(ratio, f[1] / f[0], rtol=0.02)
    # lead: phase advance at the crossover; low-pass: gain rolls off towards Nyquist
    c40 = freqresp(controller, [40.0])[0, 0, 0]
    assert 30 < np.degrees(np.angle(c40)) < 70
    hf = np.abs(freqresp(controller, [400.0, 800.0, 1200.0])[:, 0, 0])
    assert hf[0] > hf[1] > hf[2]


@pytest.mark.parametrize("bandwidth", [30.0, 40.0, 50.0])
@pytest.mark.parametrize("mass", [10.0, 20.0])
def test_cexp_gain_normalisation(mass: float, bandwidth: float) -> None:
    # Loop gain with the nominal rigid body is exactly 1 at the requested bandwidth.
    # Independent model: ZOH of 1/(m s^2) is Ts^2 (z + 1) / (2 m (z - 1)^2), times z^-1.
    z = np.exp(2j * np.pi * bandwidth * TS)
    p_rb = TS**2 * (z + 1) / (2 * mass * (z - 1) ** 2) / z
    c = freqresp(cexp(mass, bandwidth), [bandwidth])[0]
    np.testing.assert_allclose(np.abs(c[0, 0] * p_rb), 1.0, rtol=1e-9)
    np.testing.assert_allclose(np.abs(c[1, 1] * p_rb), 1.0, rtol=1e-9)


@pytest.mark.parametrize("condition", CONDITIONS)
def test_cexp_stabilizes_true_plant(controller: control.StateSpace, condition: str) -> None:
    P = true_plant(condition)
    rho = np.abs(np.linalg.eigvals(_closed_loop_a(P, controller))).max()
    assert rho < 1 - 1e-4, f"{condition}: spectral radius {rho}"
    # Same answer from python-control's own interconnection.
    cl = control.feedback(P * controller, np.eye(2))
    assert np.abs(np.linalg.eigvals(cl.A)).max() < 1


@pytest.mark.parametrize("condition", CONDITIONS)
def test_cexp_modulus_margin_and_crossover(controller: control.StateSpace, condition: str) -> None:
    P = true_plant(condition)
    f = _grid(P)
    sv, L = _sigma_max_s(P, controller, f, condition)
    i = int(np.argmax(sv))
    # refine the peak between its grid neighbours
    lo, hi = f[max(i - 1, 0)], f[min(i + 1, f.size - 1)]
    res = scipy.optimize.minimize_scalar(
        lambda x: -_sigma_max_s(P, controller, np.array([x]), condition)[0][0],
        bounds=(lo, hi), method="bounded", options={"xatol": 1e-6},
    )
    ms = max(sv[i], -res.fun)
    assert ms - sv[i] < 1e-3 * sv[i]  # the grid resolved the peak
    assert 1.2 < ms < MS_LIMIT, f"{condition}: Ms = {ms:.3f} at {f[i]:.1f} Hz"
    # Crossover of each diagonal loop gain: a single downward crossing in 30-50 Hz.
    for axis in range(2):
        g = np.abs(L[:, axis, axis])
        down = np.flatnonzero((g[:-1] >= 1) & (g[1:] < 1))
        up = np.flatnonzero((g[:-1] < 1) & (g[1:] >= 1))
        assert down.size == 1 and up.size == 0, f"{condition} axis {axis}"
        assert 30.0 < f[down[0]] < 50.0, f"{condition} axis {axis}: {f[down[0]]:.1f} Hz"


def test_discrete_controller_matches_forced_response(controller: control.StateSpace) -> None:
    n = 3000
    rng = np.random.default_rng(5)
    e = 1e-6 * rng.standard_normal((n, 2))
    ref = control.forced_response(controller, T=np.arange(n) * TS, U=e.T).outputs.T
    dc = DiscreteController(controller)
    out = np.array([dc.step(ek) for ek in e])
    np.testing.assert_allclose(out, ref, rtol=0, atol=1e-12 * np.abs(ref).max())
    dc.reset()
    np.testing.assert_allclose(np.array([dc.step(ek) for ek in e[:100]]), out[:100], rtol=0,
                               atol=0)


def test_json_round_trip_exact(controller: control.StateSpace) -> None:
    text = controller_to_json(controller, "Cexp")
    d = json.loads(text)
    assert d["name"] == "Cexp" and d["dt"] == TS
    assert set(d) == {"name", "dt", "A", "B", "C", "D"}
    back = controller_from_json(text)
    for m in ("A", "B", "C", "D"):
        np.testing.assert_array_equal(getattr(back, m), getattr(controller, m))
    assert back.dt == controller.dt
    back2 = controller_from_dict(controller_to_dict(controller))
    np.testing.assert_array_equal(back2.A, controller.A)


@pytest.mark.parametrize("suffix", [".json", ".yaml", ".npz"])
def test_file_round_trip_exact(controller: control.StateSpace, tmp_path: Path,
                               suffix: str) -> None:
    path = tmp_path / f"cexp{suffix}"
    save_controller(controller, path, name="Cexp")
    back = load_controller(path)
    for m in ("A", "B", "C", "D"):
        np.testing.assert_array_equal(getattr(back, m), getattr(controller, m))
    assert back.dt == TS


def test_static_gain_controller_round_trip() -> None:
    k = control.ss(np.zeros((0, 0)), np.zeros((0, 2)), np.zeros((2, 0)), np.diag([1e5, 2e5]), TS)
    back = controller_from_json(controller_to_json(k, "gain"))
    assert back.nstates == 0
    np.testing.assert_array_equal(back.D, k.D)


def test_validate_controller_errors() -> None:
    good = cexp()
    with pytest.raises(ValueError, match="not discrete-time"):
        validate_controller(control.ss(good.A, good.B, good.C, good.D))
    with pytest.raises(ControllerError, match=r"controller dt: must be in \[2.5e-05, 0.1\] s"):
        validate_controller(control.ss(good.A, good.B, good.C, good.D, 1.0))
    with pytest.raises(SampleTimeMismatchError, match=r"the controller has 0.001 s \(1000 Hz\), "
                       r"the plan has 0.0004 s \(2500 Hz\)"):
        validate_controller(control.ss(good.A, good.B, good.C, good.D, 1e-3), sample_time=TS)
    with pytest.raises(DimensionMismatchError, match="controller is 2x2 but the plan has 3 axes"):
        validate_controller(good, n_axes=3)
    with pytest.raises(ControllerError, match="must be square n x n"):
        validate_controller(control.ss(good.A, good.B[:, :1], good.C, good.D[:, :1], TS))
    bad = np.array(good.A)
    bad[0, 0] = np.nan
    with pytest.raises(ValueError, match="matrix A has non-finite"):
        validate_controller(control.ss(bad, good.B, good.C, good.D, TS))
    with pytest.raises(ValueError, match="not proper"):
        validate_controller(control.tf([[[1, 0, 0], [0]], [[0], [1, 0, 0]]],
                                       [[[1, -0.5], [1]], [[1], [1, -0.5]]], TS))
    with pytest.raises(ValueError, match="not a state-space system"):
        validate_controller(control.tf([[[1], [0]], [[0], [1]]],
                                       [[[1, -0.5], [1]], [[1], [1, -0.5]]], TS))
    with pytest.raises(ValueError, match="misses keys"):
        controller_from_dict({"dt": TS, "A": [], "B": [], "C": []})
    with pytest.raises(ValueError, match="sizes inconsistent"):
        controller_from_dict({"dt": TS, "A": [[0.5]], "B": [[1.0, 0.0]], "C": [[1.0], [0.0]],
                              "D": [[0.0, 0.0], [0.0, 0.0], [0.0, 0.0]]})
    with pytest.raises(ValueError, match="controller JSON is invalid"):
        controller_from_json("{nope")
    with pytest.raises(ValueError, match="unsupported suffix"):
        save_controller(good, "/tmp/cexp.txt")
    with pytest.raises(ValueError, match="does not exist"):
        load_controller("/nonexistent/cexp.json")


def test_check_stabilizes_nominal_rejects_a_destabilizing_controller():
    from rcrid_nodes.controller import check_stabilizes_nominal

    check_stabilizes_nominal(cexp())  # Cexp stabilises the nominal rigid-body stage
    with pytest.raises(ValueError, match=r"does not stabilise the nominal model .* spectral radius"):
        check_stabilizes_nominal(-1.0 * cexp())
    with pytest.raises(ValueError, match="does not stabilise"):
        check_stabilizes_nominal(10.0 * cexp())  # too much gain: the delay destabilises


@pytest.mark.parametrize(("n_axes", "dt", "bandwidth"), [(1, 1e-3, 20.0), (3, 1e-4, 40.0),
                                                         (2, 2e-4, 60.0)])
def test_cexp_any_axes_and_rate(n_axes: int, dt: float, bandwidth: float) -> None:
    """cexp(n_axes, sample_time): the same per-axis design, block diagonal, crossover exact.

    Truth written out by hand: the ZOH of 1/(m s^2) at dt is ``dt^2 (z + 1) / (2 m (z - 1)^2)``,
    times one sample of delay ``1 / z``; |C P_nom| must be 1 at the bandwidth.
    """
    mass = 20.0
    C = cexp(mass, bandwidth, n_axes=n_axes, sample_time=dt)
    assert (C.ninputs, C.noutputs, C.nstates, float(C.dt)) == (n_axes, n_axes, 4 * n_axes, dt)
    f = np.array([0.3 * bandwidth, bandwidth, 3.0 * bandwidth])
    G = freqresp(C, f)
    off = G * (1 - np.eye(n_axes))
    assert np.max(np.abs(off)) == 0.0  # decentralised
    for i in range(1, n_axes):  # the same block per axis (batched solves round differently)
        np.testing.assert_allclose(G[:, i, i], G[:, 0, 0], rtol=1e-14)
        for m in ("A", "B", "C", "D"):
            M = np.asarray(getattr(C, m))
            r, c = M.shape[0] // n_axes, M.shape[1] // n_axes
            np.testing.assert_array_equal(M[i * r:(i + 1) * r, i * c:(i + 1) * c], M[:r, :c])
    z = np.exp(2j * np.pi * bandwidth * dt)
    p_nom = dt**2 * (z + 1) / (2 * mass * (z - 1) ** 2) / z
    assert abs(abs(G[1, 0, 0] * p_nom) - 1.0) < 1e-10
    validate_controller(C, n_axes=n_axes, sample_time=dt)
    back = controller_from_json(controller_to_json(C))
    np.testing.assert_array_equal(back.A, C.A)
    assert float(back.dt) == dt


def test_cexp_refuses_bad_axes_and_rates() -> None:
    with pytest.raises(ControllerError, match=r"n_axes must be an integer in \[1, 8\], got 0"):
        cexp(n_axes=0)
    with pytest.raises(ControllerError, match=r"sample_time: must be in \[2.5e-05, 0.1\] s"):
        cexp(sample_time=1e-6)
    with pytest.raises(ControllerError, match=r"bandwidth_hz must be in \(0, 50.0\] Hz"):
        cexp(bandwidth_hz=60.0, sample_time=1e-3)
    with pytest.raises(SampleTimeMismatchError, match="the controller has 0.0004 s"):
        controller_from_dict(controller_to_dict(cexp()), sample_time=1e-3)
