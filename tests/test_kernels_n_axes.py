"""The numeric kernels for n x n systems at other sample times (issue 11): n = 1 and n = 3.

The truths are discrete modal plants made with python-control (ZOH, a double integrator per
axis plus flexible modes): n = 1 at 1 kHz and n = 3 at 10 kHz. Their frequency responses,
the closed loops formed from them and closed-form scalar formulas (n = 1) are the
independent references of the fit, mu, the gain bounds and the performance functions.
"""

from __future__ import annotations

from types import SimpleNamespace

import control
import numpy as np
import pytest

from rcrid_nodes.errors import DimensionMismatchError, SampleTimeMismatchError
from rcrid_nodes.factorizations import closed_loop_poles, coinner_lcf
from rcrid_nodes.fit import (
    FitDimensionError,
    FitError,
    Structure,
    _check_fit_inputs,
    _CoprimeProblem,
    _PlainProblem,
    _response,
    _response_reference,
    _starts,
    fit_control_relevant,
    fit_plain_ls,
    levenberg_marquardt,
    plant_frf_sigma,
    rigid_body_default,
)
from rcrid_nodes.frf import CoprimeFactorFRF, true_coprime_factors
from rcrid_nodes.gain_bounds import dual_youla_bounds, model_set_bounds
from rcrid_nodes.lti import freqresp, unit_circle
from rcrid_nodes.lti_bounds import ModalBounds, unit_circle_points
from rcrid_nodes.model_set import ModelSetError, model_from_perturbation
from rcrid_nodes.mu import mu_bounds
from rcrid_nodes.performance import (
    PerformanceError,
    criterion,
    hinf_bound,
    performance_lft,
    weighted_closed_loop,
    worst_case_performance,
)
from sim_plant.zoo import dense_frequency_grid

#: (axes, sample time [s], masses [kg], flexible modes (Hz, damping)) of the two truths.
CASES = {
    1: (1e-3, [2.0], [(120.0, 0.02)]),
    3: (1e-4, [1.0, 2.0, 3.0], [(150.0, 0.03), (400.0, 0.02)]),
}


def modal_plant(n: int) -> control.StateSpace:
    """ZOH-discretised ``sum_i e_i e_i^T / (m_i s^2) + sum_k c_k b_k^T / (s^2 + 2 z w s + w^2)``."""
    dt, masses, modes = CASES[n]
    rng = np.random.default_rng(10 + n)
    blocks_A, blocks_B, blocks_C = [], [], []
    for i, m in enumerate(masses):  # rigid body of axis i: x = [pos, vel]
        blocks_A.append(np.array([[0.0, 1.0], [0.0, 0.0]]))
        b = np.zeros((2, n))
        b[1, i] = 1.0 / m
        c = np.zeros((n, 2))
        c[i, 0] = 1.0
        blocks_B.append(b)
        blocks_C.append(c)
    for f0, zeta in modes:
        w = 2 * np.pi * f0
        blocks_A.append(np.array([[0.0, 1.0], [-w * w, -2 * zeta * w]]))
        b = np.zeros((2, n))
        b[1] = 0.3 * rng.uniform(0.5, 1.0, n) / np.mean(masses)
        c = np.zeros((n, 2))
        c[:, 0] = rng.uniform(0.5, 1.0, n) * rng.choice([-1.0, 1.0], n)
        blocks_B.append(b)
        blocks_C.append(c)
    import scipy.linalg

    A = scipy.linalg.block_diag(*blocks_A)
    sys = control.ss(A, np.vstack(blocks_B), np.hstack(blocks_C), np.zeros((n, n)))
    return control.sample_system(sys, dt, method="zoh")


def lines(n: int, count: int = 300) -> np.ndarray:
    dt = CASES[n][0]
    return np.geomspace(1.0, 0.45 / dt, count)


def pd_controller(n: int) -> control.StateSpace:
    """A stabilising decentralised PD with a first-order roll-off per axis (discrete, Tustin)."""
    dt, masses, _ = CASES[n]
    wc = 2 * np.pi * (20.0 if n == 1 else 30.0)
    s = control.tf("s")
    per_axis = [m * wc * wc * (1 + 3 * s / wc) / (1 + s / (3 * wc)) for m in masses]
    C = control.append(*(control.ss(control.c2d(k, dt, "tustin")) for k in per_axis))
    return control.ss(C.A, C.B, C.C, C.D, dt)


def static_weights(n: int, dt: float) -> SimpleNamespace:
    """Constant (bistable) weights ``Wy, Wu, V2, V1`` of size ``n`` as discrete systems."""
    rng = np.random.default_rng(40 + n)

    def w(scale):
        return control.ss([], [], [], scale * np.diag(rng.uniform(0.5, 2.0, n)), dt)

    return SimpleNamespace(Wy=w(1e3), Wu=w(1e-2), V2=w(1e-4), V1=w(1e2))


def _stable_factor(n: int, m: int, dt: float, seed: int, d0: float) -> control.StateSpace:
    """A random stable ``n x m`` discrete system (poles in |z| < 0.9) with feedthrough d0 I."""
    rng = np.random.default_rng(seed)
    k = 4
    Q = np.linalg.qr(rng.standard_normal((k, k)))[0]
    A = Q @ np.diag(rng.uniform(-0.9, 0.9, k)) @ Q.T
    D = rng.standard_normal((n, m)) * 0.2
    D[: min(n, m), : min(n, m)] += d0 * np.eye(min(n, m))
    return control.ss(A, 0.2 * rng.standard_normal((k, m)), 0.2 * rng.standard_normal((n, k)), D, dt)


# --------------------------------------------------------------------------------------
# fit kernels


@pytest.mark.parametrize("n", [1, 3])
def test_modal_response_equals_batched_solves(n):
    dt = CASES[n][0]
    z = unit_circle(lines(n), dt)
    rng = np.random.default_rng(n)
    for order, r in ((2 * n + 4, 2 * n), (2 * n + 1, 2 * n - 1), (3, 0)):
        st = Structure(order, r, n)
        theta = rng.standard_normal(st.n_par)
        theta[: st.nf ** 2] *= 0.9 / np.sqrt(max(st.nf, 1))
        fast, ref = _response(theta, st, z), _response_reference(theta, st, z)
        for x, y, shape in zip(fast, ref, ((n, n), (n, order), (order, n)), strict=True):
            assert x.shape == y.shape == (*shape, z.size)
            np.testing.assert_allclose(x, y, rtol=0, atol=1e-11 * np.abs(y).max())
        A, B, C = st.unpack(theta)
        sys = control.ss(A, B, C, np.zeros((n, n)), dt)
        np.testing.assert_allclose(np.moveaxis(fast[0], -1, 0), freqresp(sys, lines(n)),
                                   rtol=1e-9, atol=1e-12 * np.abs(fast[0]).max())


def test_rigid_body_output_map_feeds_one_axis_per_double_integrator():
    for p in (1, 2, 3):
        st = Structure(2 * p + 2, rigid_body_default(p), p)
        Cr = st.c_rb()
        assert Cr.shape == (p, 2 * p)
        # Jordan block i (states 2i, 2i + 1) drives output i through its first state
        np.testing.assert_array_equal(Cr, np.kron(np.eye(p), [[1.0, 0.0]]))


@pytest.mark.parametrize("n", [1, 3])
def test_plain_fit_recovers_a_noise_free_truth_of_the_true_order(n):
    truth = modal_plant(n)
    dt = CASES[n][0]
    f = lines(n)
    P = freqresp(truth, f)
    res = fit_plain_ls(P, f, n=truth.nstates, dt=dt, max_iter=30)
    assert float(res.P_hat.dt) == dt and res.rigid_body_poles == 2 * n
    assert (res.P_hat.noutputs, res.P_hat.ninputs) == (n, n)
    assert res.rms_error < 1e-7 * np.sqrt(np.mean(np.abs(P) ** 2)), res.rms_error
    ev = np.linalg.eigvals(np.asarray(res.P_hat.A))
    assert np.sum(np.abs(ev - 1.0) < 1e-12) == 2 * n
    # off the lines, up to just below Nyquist: the model is the truth
    g = np.geomspace(0.5, 0.49 / dt, 2000)
    Pt, Ph = freqresp(truth, g), freqresp(res.P_hat, g)
    assert np.max(np.abs(Ph - Pt) / np.abs(Pt).max(axis=(1, 2))[:, None, None]) < 1e-6


def _coprime_setup(n: int):
    """Exact ``[No; Do] = [Po; I] (De~ + Ne~2 V2^-1 Po)^-1`` (12) for stable stand-in factors.

    (12) is a coprime factorization of ``Po`` for any ``De~``, ``Ne~2`` with
    ``De~ + Ne~2 V2^-1 Po`` invertible; Theorem 3 needs co-inner ones for (9) = (10), the
    fit's residual and its zero at the truth do not.
    """
    truth, C = modal_plant(n), pd_controller(n)
    dt = CASES[n][0]
    W = static_weights(n, dt)
    De = _stable_factor(n, n, dt, 60 + n, 1.0)
    Ne2 = _stable_factor(n, n, dt, 70 + n, 0.0)
    Ne = control.ss(Ne2.A, np.hstack([Ne2.B, Ne2.B]), Ne2.C, np.hstack([Ne2.D, Ne2.D]), dt)
    lcf = SimpleNamespace(De=De, Ne2=Ne2, Ne=Ne)
    f = lines(n)
    Po = freqresp(truth, f)
    E = freqresp(Ne2, f) @ np.linalg.inv(freqresp(W.V2, f))
    Dn = np.linalg.inv(freqresp(De, f) + E @ Po)
    NoDo = np.concatenate([Po @ Dn, Dn], axis=1)
    data = CoprimeFactorFRF(f=f, lines=np.arange(f.size), NoDo=NoDo,
                            cov=np.zeros((f.size, 2 * n * n, 2 * n * n)),
                            var=np.zeros(NoDo.shape), dof=3, T=np.zeros((f.size, 2 * n, 2 * n)))
    return truth, C, W, lcf, data


@pytest.mark.parametrize("n", [1, 3])
def test_coprime_residual_jacobian_and_normal_equations(n):
    truth, C, W, lcf, data = _coprime_setup(n)
    sel = np.arange(0, data.f.size, 15)
    sub = CoprimeFactorFRF(f=data.f[sel], lines=data.lines[sel], NoDo=data.NoDo[sel],
                           cov=data.cov[sel], var=data.var[sel], dof=3, T=data.T[sel])
    st = Structure(2 * n + 3, 2 * n, n)
    prob = _CoprimeProblem(sub, lcf, W, st)
    rng = np.random.default_rng(n)
    theta = rng.standard_normal(st.n_par)
    theta[: st.nf ** 2] *= 0.3 / np.sqrt(st.nf)
    theta[st.nf ** 2:] *= 1e-3
    res = prob.residual(theta)
    assert res.size == 2 * (2 * n * n * sel.size)
    J = prob.jacobian(theta)
    Jn = np.empty_like(J)
    for i in range(theta.size):
        # central differences with one Richardson step, O(h^4): the rigid-body terms make
        # the residual strongly curved in B (e^2 = 1 / (z - 1)^2 ~ 2.5e4 at 1 Hz, 1 kHz)
        e = np.zeros_like(theta)
        e[i] = 1e-5 * max(abs(theta[i]), 1e-3)

        def d(h, i=i, e=e):
            return (prob.residual(theta + h * e) - prob.residual(theta - h * e)) / (2 * h * e[i])

        Jn[:, i] = (4 * d(0.5) - d(1.0)) / 3
    scale = np.abs(Jn).max(axis=0)
    np.testing.assert_allclose(J / scale, Jn / scale, rtol=0, atol=1e-5)
    JTJ, JTr = prob.normal_equations(theta, res)
    d = np.sqrt(np.diag(J.T @ J))
    np.testing.assert_allclose(JTJ / np.outer(d, d), (J.T @ J) / np.outer(d, d), atol=1e-12)
    np.testing.assert_allclose(JTr / d, (J.T @ res) / d, atol=1e-12 * np.abs(J.T @ res / d).max())
    # the plant problem at another sample time: same shapes, same identities
    pp = _PlainProblem(freqresp(truth, sub.f), sub.f, st, rng.uniform(0.5, 2, sel.size),
                       dt=CASES[n][0])
    Jp, rp = pp.jacobian(theta), pp.residual(theta)
    JTJp, JTrp = pp.normal_equations(theta, rp)
    dp = np.sqrt(np.diag(Jp.T @ Jp))
    np.testing.assert_allclose(JTJp / np.outer(dp, dp), (Jp.T @ Jp) / np.outer(dp, dp), atol=1e-12)


@pytest.mark.parametrize("n", [1, 3])
def test_coprime_fit_reaches_zero_on_exact_data_of_the_true_order(n):
    """Levenberg-Marquardt on (10) from the structured start: criterion near 0, model = truth."""
    truth, C, W, lcf, data = _coprime_setup(n)
    dt = CASES[n][0]
    st = Structure(truth.nstates, 2 * n, n)
    prob = _CoprimeProblem(data, lcf, W, st)
    P_data = data.NoDo[:, :n] @ np.linalg.inv(data.NoDo[:, n:])
    (_, theta0), = _starts(P_data, data.f, st, None, 1, dt=dt)
    theta, _ = levenberg_marquardt(prob.residual, None, theta0, max_iter=20,
                                   normal_equations=prob.normal_equations)
    err = prob.weighted_error(theta)
    scale = np.linalg.norm(prob.W @ data.NoDo, ord=2, axis=(1, 2)).max()
    assert np.linalg.norm(err, ord=2, axis=(1, 2)).max() < 1e-8 * scale
    A, B, Cm = st.unpack(theta)
    g = np.geomspace(0.5, 0.49 / dt, 1500)
    Pt = freqresp(truth, g)
    Ph = freqresp(control.ss(A, B, Cm, np.zeros((n, n)), dt), g)
    assert np.max(np.abs(Ph - Pt) / np.abs(Pt).max(axis=(1, 2))[:, None, None]) < 1e-6


@pytest.mark.parametrize("n", [1, 3])
def test_control_relevant_fit_recovers_the_truth_from_exact_coprime_factors(n):
    """fit_control_relevant on noise-free [No; Do] (11) of an order-n truth: criterion ~ 0."""
    from rcrid_nodes.weights import Weights

    truth, C = modal_plant(n), pd_controller(n)
    dt = CASES[n][0]
    assert max(abs(closed_loop_poles(truth, C))) < 1
    W = Weights(**vars(static_weights(n, dt)))
    lcf = coinner_lcf(C, W)
    f = lines(n)
    ND = true_coprime_factors(freqresp(truth, f), f, lcf, W)
    data = CoprimeFactorFRF(f=f, lines=np.arange(f.size), NoDo=ND,
                            cov=np.zeros((f.size, 2 * n * n, 2 * n * n)), var=np.zeros(ND.shape),
                            dof=3, T=np.zeros((f.size, 2 * n, 2 * n)))
    res = fit_control_relevant(data, lcf, W, C, n=truth.nstates, n_starts=1,
                               lawson_iterations=0, max_iter=10)
    assert res.rigid_body_poles == 2 * n  # the default: a double integrator per axis
    assert float(res.P_hat.dt) == dt and (res.P_hat.noutputs, res.P_hat.ninputs) == (n, n)
    scale = np.linalg.norm(ND, ord=2, axis=(1, 2)).max()
    assert res.criterion < 1e-8 * scale, res.criterion
    ev = np.linalg.eigvals(np.asarray(res.P_hat.A))
    assert np.sum(np.abs(ev - 1.0) < 1e-12) == 2 * n
    g = np.geomspace(0.5, 0.49 / dt, 1500)
    Pt, Ph = freqresp(truth, g), freqresp(res.P_hat, g)
    assert np.max(np.abs(Ph - Pt) / np.abs(Pt).max(axis=(1, 2))[:, None, None]) < 1e-6
    # the factors (12) realise the model, and the dense grid of J(P^, C) ends below Nyquist
    NDh = freqresp(res.N_hat, g) @ np.linalg.inv(freqresp(res.D_hat, g))
    np.testing.assert_allclose(NDh, Ph, atol=1e-8 * np.abs(Ph).max())
    assert res.performance_grid > 4000 and np.isfinite(res.performance)
    # too low an order for 2n rigid-body poles is refused with the n-axis count
    with pytest.raises(FitError, match=f"below the {2 * n} integrating"):
        fit_control_relevant(data, lcf, W, C, n=2 * n - 1)


@pytest.mark.parametrize("n", [1, 3])
def test_plant_frf_sigma_for_n_axes(n):
    """First-order sigma of Po = T_yr1 T_ur1^-1 in closed forms.

    n = 1: ``sqrt(var_y + |P|^2 var_u) / |T_ur1|``; any n with the noise in one element of
    ``T_yr1`` only: ``||T_ur1^-1||_2 sqrt(var)``.
    """
    rng = np.random.default_rng(n)
    nf = 7
    T_r1 = rng.standard_normal((nf, 2 * n, n)) + 1j * rng.standard_normal((nf, 2 * n, n))
    Tu = T_r1[:, n:]
    T_var = np.zeros((nf, 2 * n, 2 * n))
    T_var[:, n - 1, n] = rng.uniform(0.1, 1.0, nf)  # y_n from r1_1
    sig = plant_frf_sigma(SimpleNamespace(T_r1=T_r1, T_var=T_var))
    assert sig.shape == (nf,)
    np.testing.assert_allclose(
        sig, np.linalg.norm(np.linalg.inv(Tu), 2, axis=(1, 2)) * np.sqrt(T_var[:, n - 1, n]),
        rtol=1e-14)
    if n == 1:
        T_var = rng.uniform(0.1, 1.0, (nf, 2, 2))
        P = T_r1[:, 0, 0] / Tu[:, 0, 0]
        closed = np.sqrt(T_var[:, 0, 1] + np.abs(P) ** 2 * T_var[:, 1, 1]) / np.abs(Tu[:, 0, 0])
        np.testing.assert_allclose(plant_frf_sigma(SimpleNamespace(T_r1=T_r1, T_var=T_var)),
                                   closed, rtol=1e-14)


def test_fit_inputs_must_be_square_and_of_one_sample_time():
    truth, C, W, lcf, data = _coprime_setup(3)
    assert _check_fit_inputs(data, lcf, W, C) == (3, 1e-4)
    with pytest.raises(FitDimensionError, match=r"\(nf, 6, 3\)"):
        _check_fit_inputs(SimpleNamespace(NoDo=data.NoDo[:, :4], f=data.f), lcf, W, C)
    with pytest.raises(FitDimensionError, match="square n x n"):
        _check_fit_inputs(data, lcf, W, control.ss([], [], [], np.ones((3, 2)), 1e-4))
    W1 = SimpleNamespace(**{**vars(W), "Wu": static_weights(1, 1e-4).Wu})
    with pytest.raises(FitDimensionError, match="weight Wu must be 3 x 3"):
        _check_fit_inputs(data, lcf, W1, C)
    W2 = SimpleNamespace(**{**vars(W), "V2": static_weights(3, 2e-4).V2})
    with pytest.raises(SampleTimeMismatchError, match=r"weight V2 has 0.0002 s.*0.0001 s"):
        _check_fit_inputs(data, lcf, W2, C)
    with pytest.raises(FitDimensionError, match=r"\(nf, p, p\)"):
        fit_plain_ls(np.zeros((10, 2, 3)), np.arange(1.0, 11.0), n=6, dt=1e-4)


# --------------------------------------------------------------------------------------
# mu


def test_mu_of_two_scalar_blocks_equals_a_brute_force_search():
    """n = 1: mu of diag(d1, d2) is max rho(M diag(d1, d2)) over |d1| = |d2| = 1 (exact)."""
    rng = np.random.default_rng(3)
    M = rng.standard_normal((5, 2, 2)) + 1j * rng.standard_normal((5, 2, 2))
    r = mu_bounds(M, [(1, 1), (1, 1)])
    ph = np.exp(1j * np.linspace(0, 2 * np.pi, 721)[:-1])
    for k in range(M.shape[0]):
        # rho(M diag(1, e^jt)) over t (a common phase does not change rho)
        a, b, c, d = M[k].ravel()
        tr = a + d * ph
        det = (a * d - b * c) * ph
        disc = np.sqrt(tr * tr - 4 * det)
        rho = np.maximum(np.abs(tr + disc), np.abs(tr - disc)) / 2
        brute = rho.max()
        assert r.lb[k] <= r.ub[k] * (1 + 1e-12)
        assert brute <= r.ub[k] * (1 + 1e-9)
        np.testing.assert_allclose(r.ub[k], brute, rtol=1e-4)
        # the attaining perturbation is structured and makes I - M delta singular
        delta = r.delta[k]
        assert abs(delta[0, 1]) == abs(delta[1, 0]) == 0
        assert abs(np.linalg.det(np.eye(2) - M[k] @ delta)) < 1e-9


def test_mu_of_two_full_3x3_blocks_brackets_random_samples():
    rng = np.random.default_rng(4)
    M = rng.standard_normal((4, 6, 6)) + 1j * rng.standard_normal((4, 6, 6))
    r = mu_bounds(M, [(3, 3), (3, 3)])
    assert np.all(r.gap < 1e-6)  # two full blocks: the D-scaling bound is exact
    for k in range(M.shape[0]):
        best = 0.0
        for _ in range(400):
            blocks = []
            for _ in range(2):
                X = rng.standard_normal((3, 3)) + 1j * rng.standard_normal((3, 3))
                blocks.append(X / np.linalg.norm(X, 2))
            Dl = np.zeros((6, 6), complex)
            Dl[:3, :3], Dl[3:, 3:] = blocks
            best = max(best, np.abs(np.linalg.eigvals(M[k] @ Dl)).max())
        assert best <= r.ub[k] * (1 + 1e-9)
        delta = r.delta[k]
        assert np.linalg.norm(delta, 2) <= 1 / r.lb[k] * (1 + 1e-9)
        assert np.abs(np.linalg.eigvals(np.eye(6) - M[k] @ delta)).min() < 1e-8


# --------------------------------------------------------------------------------------
# gain bounds of the set


def _factors(n: int):
    dt = CASES[n][0]
    return (_stable_factor(n, n, dt, 80 + n, 1.0), _stable_factor(n, n, dt, 90 + n, 2.0),
            _stable_factor(n, n, dt, 100 + n, 0.3), _stable_factor(n, n, dt, 110 + n, 2.0))


@pytest.mark.parametrize("n", [1, 3])
def test_gain_bounds_hold_for_random_members_of_the_set(n):
    dt = CASES[n][0]
    factors = _factors(n)
    gamma = 0.2
    f = np.geomspace(1.0, 0.45 / dt, 30)
    fr = [freqresp(s, f) for s in factors]
    b = dual_youla_bounds(*fr, gamma, f)
    e, sv = b.elementwise, b.singular_values
    assert e.alpha.shape == e.beta.shape == (f.size, n, n)
    assert e.attainment_ok and sv.attainment_ok
    assert np.all(np.isfinite(sv.beta)) and np.all(sv.alpha > 0)
    rng = np.random.default_rng(n)
    for _ in range(300):
        Du = rng.standard_normal((f.size, n, n)) + 1j * rng.standard_normal((f.size, n, n))
        Du *= gamma * rng.uniform(0.5, 1.0, (f.size, 1, 1)) / np.linalg.norm(Du, 2, axis=(1, 2))[
            :, None, None] * (1 - 1e-12)
        P = model_from_perturbation(Du, *fr)
        s = np.linalg.svd(P, compute_uv=False)
        assert np.all(s[:, 0] <= sv.beta) and np.all(s[:, -1] >= sv.alpha)
        assert np.all(e.alpha <= np.abs(P)) and np.all(np.abs(P) <= e.beta)
    if n == 1:  # SISO: the set at a line is a disc (Moebius image), sigma = |P|
        N, D, Nc, Dc = (x[:, 0, 0] for x in fr)
        den = np.abs(D) ** 2 - gamma**2 * np.abs(Nc) ** 2
        w0 = (N * np.conj(D) + gamma**2 * Dc * np.conj(Nc)) / den
        R = gamma * np.abs(Dc * D + N * Nc) / den
        assert np.all(den > 0)
        np.testing.assert_allclose(e.beta[:, 0, 0], np.abs(w0) + R, rtol=1e-9)
        np.testing.assert_allclose(e.alpha[:, 0, 0], np.maximum(np.abs(w0) - R, 0), rtol=1e-9)
        np.testing.assert_allclose(sv.beta, e.beta[:, 0, 0], rtol=1e-12)
        np.testing.assert_allclose(sv.alpha, e.alpha[:, 0, 0], rtol=1e-12)


@pytest.mark.parametrize("n", [1, 3])
def test_envelopes_on_the_whole_axis_contain_members_at_other_sample_times(n):
    dt = CASES[n][0]
    factors = _factors(n)
    gamma = 0.2
    nyq = 0.5 / dt
    res = model_set_bounds(*factors, gamma, np.geomspace(1.0, 0.99 * nyq, 60), rtol=0.05)
    assert res.f_hz[-1] < nyq and not res.capped
    g = np.sort(np.random.default_rng(n).uniform(1.0, 0.99 * nyq, 3000))
    fr = [freqresp(s, g) for s in factors]
    k = res.interval_of(g)
    rng = np.random.default_rng(7 + n)
    for _ in range(20):
        Du = rng.standard_normal((n, n)) + 1j * rng.standard_normal((n, n))
        Du *= gamma / np.linalg.norm(Du, 2) * (1 - 1e-12)
        P = model_from_perturbation(np.broadcast_to(Du, (g.size, n, n)).copy(), *fr)
        s = np.linalg.svd(P, compute_uv=False)
        assert np.all(np.abs(P) <= res.beta_env[k]) and np.all(np.abs(P) >= res.alpha_env[k])
        assert np.all(s[:, 0] <= res.beta_sv_env[k]) and np.all(s[:, -1] >= res.alpha_sv_env[k])
    with pytest.raises(ModelSetError, match="inside"):
        model_set_bounds(*factors, gamma, [1.0, 1.01 * nyq])


@pytest.mark.parametrize("n", [1, 3])
def test_modal_bounds_enclose_a_closed_loop_at_other_sample_times(n):
    """The verified values and variation of a stable n x n closed loop (lightly damped modes)."""
    import mpmath as mp

    P, C = modal_plant(n), pd_controller(n)
    dt = CASES[n][0]
    T = control.feedback(P * C, control.ss([], [], [], np.eye(n), dt))  # P C (I + P C)^-1
    assert np.max(np.abs(np.linalg.eigvals(np.asarray(T.A)))) < 1
    mb = ModalBounds.from_statespace(T, None, "T")
    f = np.array([0.5, 20.0, CASES[n][2][0][0], 0.3 / dt, 0.499 / dt])
    z, zerr = unit_circle_points(f, dt)
    (pd,) = mb.evaluate(z, zerr)
    eps = 1e-5
    with mp.workdps(34):
        A, B, Cm, D = (mp.matrix(np.asarray(getattr(T, k), float).tolist()) for k in "ABCD")

        def exact(theta):
            M = mp.expj(theta) * mp.eye(A.rows) - A
            return Cm * (M ** -1) * B + D

        def norm2(M):
            return mp.sqrt(max(mp.re(e) for e in mp.eighe(M.H * M, eigvals_only=True)))

        for k, fk in enumerate(f):
            theta = 2 * mp.pi * mp.mpf(fk) * mp.mpf(dt)
            E = exact(theta)
            assert norm2(E - mp.matrix(pd.value.c[k].tolist())) <= pd.value.r[k]
            assert pd.value.r[k] <= 1e-9 * norm2(E)
            dev = norm2(exact(theta + eps) - E)
            bound = pd.variation(np.full(f.size, eps))[k]
            assert dev <= bound <= 1.2 * float(dev) + 1e-12 * float(norm2(E))


# --------------------------------------------------------------------------------------
# performance


def _loop(n: int):
    truth, C = modal_plant(n), pd_controller(n)
    dt = CASES[n][0]
    return truth, C, static_weights(n, dt), dt


@pytest.mark.parametrize("n", [1, 3])
def test_criterion_equals_the_closed_loop_of_python_control(n):
    P, C, W, dt = _loop(n)
    r = criterion(P, C, W)
    # default grid: from 0.1 Hz to just below this system's Nyquist frequency
    assert r.f_hz[0] == pytest.approx(0.1) and 0.499 / dt < r.f_hz[-1] < 0.5 / dt
    # truth: W T V of python-control's own interconnection and evaluation (sys(z)),
    # T = [P; I] (I + C P)^-1 [C, I]
    S = control.feedback(control.ss([], [], [], np.eye(n), dt), C * P)  # (I + C P)^-1
    f = r.f_hz

    def at(sys):
        return np.moveaxis(sys(np.exp(2j * np.pi * f * dt), squeeze=False), -1, 0)

    left = np.concatenate([at(W.Wy * P * S), at(W.Wu * S)], axis=1)
    right = np.concatenate([at(C * W.V2), at(W.V1)], axis=2)
    vals = np.linalg.svd(left @ right, compute_uv=False)[:, 0]
    np.testing.assert_allclose(r.per_frequency, vals, rtol=1e-8)
    if n == 1:  # rank one: sigma = ||[Wy P; Wu]|| ||[C V2, V1]|| / |1 + C P|
        Pf, Cf = freqresp(P, f)[:, 0, 0], freqresp(C, f)[:, 0, 0]
        wy, wu, v2, v1 = (freqresp(getattr(W, k), f)[:, 0, 0] for k in ("Wy", "Wu", "V2", "V1"))
        closed = (np.hypot(np.abs(wy * Pf), np.abs(wu)) * np.hypot(np.abs(Cf * v2), np.abs(v1))
                  / np.abs(1 + Cf * Pf))
        np.testing.assert_allclose(r.per_frequency, closed, rtol=1e-9)
    # the enclosure over the whole unit circle [0, 0.5 / dt] contains the sampled values
    G = weighted_closed_loop(P, C, W)
    hb = hinf_bound(G, r.f_hz)
    assert r.value <= hb.upper and hb.lower <= hb.upper <= 1.01 * max(hb.lower, r.value)
    assert 0.0 <= hb.f_peak_hz <= 0.5 / dt
    # and the truth between its points: a dense grid refined at every pole of the loop
    fd = dense_frequency_grid(np.linalg.eigvals(np.asarray(G.A)), f_min=1e-3,
                              f_max=0.4999 / dt, sample_time=dt)
    fd = np.concatenate([[0.0], fd, [0.5 / dt]])  # and the ends of the circle
    dense = float(np.linalg.svd(freqresp(G, fd), compute_uv=False)[:, 0].max())
    assert dense <= hb.upper


@pytest.mark.parametrize("n", [1, 3])
def test_worst_case_performance_brackets_sampled_members(n):
    P, C, W, dt = _loop(n)
    N_hat, D_hat, Nc, Dc = _factors(n)
    gamma = 0.1
    f = np.geomspace(1.0, 0.45 / dt, 60)
    r = worst_case_performance(N_hat, D_hat, Nc, Dc, C, W, gamma, f_hz=f, n_peaks=2, rounds=1)
    lft = performance_lft(N_hat, D_hat, Nc, Dc, C, W, r.j_worst_case.f_hz)
    jw = r.j_worst_case.per_frequency
    rng = np.random.default_rng(n)
    brute = np.zeros(jw.size)
    for t in range(400):
        if n == 1:  # the boundary circle |Du| = gamma, finely: max of a convex function
            Du = gamma * np.exp(2j * np.pi * t / 400) * np.ones((jw.size, 1, 1))
        else:
            Du = rng.standard_normal((jw.size, n, n)) + 1j * rng.standard_normal((jw.size, n, n))
            Du *= gamma / np.linalg.norm(Du, 2, axis=(1, 2))[:, None, None]
        G = lft.h22 + lft.h21 @ Du @ lft.h12
        brute = np.maximum(brute, np.linalg.svd(G, compute_uv=False)[:, 0])
    assert np.all(brute <= jw * (1 + 1e-9))
    if n == 1:
        np.testing.assert_allclose(jw, brute, rtol=1e-3)
    assert r.du_worst.shape == (n, n)
    assert np.linalg.norm(r.du_worst, 2) <= gamma * (1 + 1e-9)


def test_performance_refuses_mixed_sample_times_and_sizes():
    P, C, W, dt = _loop(3)
    W2 = SimpleNamespace(**{**vars(W), "V1": static_weights(3, 2 * dt).V1})
    with pytest.raises(SampleTimeMismatchError, match="sample times disagree"):
        criterion(P, C, W2)
    W3 = SimpleNamespace(**{**vars(W), "Wy": static_weights(1, dt).Wy})
    with pytest.raises(DimensionMismatchError, match="Wy must be square 3 x 3"):
        criterion(P, C, W3)
    with pytest.raises(PerformanceError, match="give f_hz"):
        criterion(lambda f: freqresp(P, f), lambda f: freqresp(C, f),
                  SimpleNamespace(**{k: (lambda s: lambda f: freqresp(s, f))(v)
                                     for k, v in vars(W).items()}))
