"""Control-relevant coprime-factor fit: Theorem 3, exactness at the true order, errors."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from rcrid_nodes import fit as fit_module
from rcrid_nodes.bag import ExperimentRecord
from rcrid_nodes.controller import cexp
from rcrid_nodes.factorizations import NotStabilizingError, closed_loop_poles, coinner_lcf
from rcrid_nodes.fit import (
    FitError,
    OrderTooLowError,
    Structure,
    _CoprimeProblem,
    _modal,
    _PlainProblem,
    _response,
    _response_reference,
    _same_model,
    _starts,
    control_relevant_criterion,
    fit_control_relevant,
    fit_plain_ls,
    levenberg_marquardt,
    plant_frf_sigma,
)
from rcrid_nodes.frf import (
    CoprimeFactorFRF,
    closed_loop_frf,
    coprime_factor_frf,
    true_coprime_factors,
)
from rcrid_nodes.lti import freqresp, unit_circle
from rcrid_nodes.plan import load_plan, plan_from_dict, plan_signal
from rcrid_nodes.weights import default_weights
from sim_plant.model import (
    _MASS,
    NoiseConfig,
    simulate_closed_loop,
    true_plant,
    true_plant_frf,
)

PLAN = Path(__file__).resolve().parents[1] / "rcrid_nodes" / "config" / "default_plan.yaml"
ID_PLAN = PLAN.with_name("identification_plan.yaml")
#: Sample time of the simulated wafer stage, the data of these tests.
TS = 4e-4
FAST = {"n_starts": 1, "lawson_iterations": 2, "max_iter": 40}
#: Criterion (10) of the default fit (3 starts, 10 Lawson steps) before the modal response,
#: the Gram normal equations and the start deduplication (commit 76810e3), per data set:
#: the default identification data and zoo variants (identification_plan.yaml).
KNOWN_CRITERION = {"default": 0.172761, "pair_150_160": 0.174996, "single_mode": 0.174046}


@pytest.fixture(scope="module")
def setup():
    C = cexp()
    w = default_weights()
    return C, w, coinner_lcf(C, w)


@pytest.fixture(scope="module")
def measured(setup):
    C, w, lcf = setup
    d = yaml.safe_load(PLAN.read_text())
    d["experiments"] = [e for e in d["experiments"] if e["purpose"] == "identification"]
    plan = plan_from_dict(d)
    r = plan_signal(plan)
    out = simulate_closed_loop(C, r, plan.conditions, NoiseConfig())
    rec = ExperimentRecord(plan=plan, controller=C, k=np.arange(r.shape[0]), y=out["y"],
                           u=out["u"], r1=r[:, 2:], r2=r[:, :2], source="simulated")
    frf = closed_loop_frf(rec)
    return frf, coprime_factor_frf(frf, lcf, w)


@pytest.fixture(scope="module")
def fitted(setup, measured):
    C, w, lcf = setup
    return fit_control_relevant(measured[1], lcf, w, C, n=8, **FAST)


def _exact_data(setup, f):
    """Noise-free [No; Do] of the true plant, eq. (11)."""
    _, w, lcf = setup
    ND = true_coprime_factors(true_plant_frf(f), f, lcf, w)
    return CoprimeFactorFRF(f=f, lines=np.round(f).astype(int), NoDo=ND,
                            cov=np.zeros((f.size, 8, 8)), var=np.zeros((f.size, 4, 2)), dof=3,
                            T=np.zeros((f.size, 4, 4)))


def _weighted(w, f, X, side):
    n = X.shape[1] if side == "left" else X.shape[2]
    M = np.zeros((f.size, n, n), dtype=complex)
    a, b = (w.Wy, w.Wu) if side == "left" else (w.V2, w.V1)
    M[:, :2, :2], M[:, 2:, 2:] = freqresp(a, f), freqresp(b, f)
    return M @ X if side == "left" else X @ M


def test_fit_result_is_a_stable_coprime_factorization(setup, fitted):
    C, _, _ = setup
    assert fitted.P_hat.nstates == 8 and np.all(np.asarray(fitted.P_hat.D) == 0)
    assert max(abs(closed_loop_poles(fitted.P_hat, C))) < 1
    for s in (fitted.N_hat, fitted.D_hat):
        assert max(abs(np.linalg.eigvals(np.asarray(s.A)))) < 1
    f = np.linspace(0.5, 1249.5, 3000)
    P = freqresp(fitted.P_hat, f)
    ND = freqresp(fitted.N_hat, f) @ np.linalg.inv(freqresp(fitted.D_hat, f))
    np.testing.assert_allclose(ND, P, atol=1e-9 * abs(P).max())
    assert fitted.n_lines == 1000 and fitted.iterations > 0 and fitted.starts == 1


def test_theorem3_criteria_9_and_10_agree(setup, measured, fitted):
    C, w, lcf = setup
    frf, cf = measured
    f = frf.f
    # (9) from the measured closed-loop FRF T and T(P^, C)
    crit9 = control_relevant_criterion(fitted.P_hat, frf.T, f, C, w)
    # (10) from the coprime factors: measured [No; Do] and the realized N^, D^ of (12)
    NDhat = np.concatenate([freqresp(fitted.N_hat, f), freqresp(fitted.D_hat, f)], axis=1)
    crit10 = np.linalg.norm(_weighted(w, f, cf.NoDo - NDhat, "left"), ord=2, axis=(1, 2)).max()
    assert abs(crit9 - crit10) <= 1e-6 * crit10
    assert abs(fitted.criterion - crit10) <= 1e-6 * crit10
    # and per frequency on a dense grid against the truth (11), not only the maximum
    g = np.unique(np.concatenate([np.geomspace(0.2, 1249.0, 4000), np.arange(190, 230, 0.05)]))
    Po = true_plant_frf(g)
    Cf = freqresp(C, g)
    CI = np.concatenate([Cf, np.broadcast_to(np.eye(2), (g.size, 2, 2))], axis=2)

    def T(P):
        S = np.linalg.inv(np.eye(2) + Cf @ P)
        return np.concatenate([P @ S, S], axis=1) @ CI

    e9 = np.linalg.norm(_weighted(w, g, _weighted(w, g, T(Po) - T(freqresp(fitted.P_hat, g)),
                                                  "left"), "right"), ord=2, axis=(1, 2))
    NDo = true_coprime_factors(Po, g, lcf, w)
    NDh = np.concatenate([freqresp(fitted.N_hat, g), freqresp(fitted.D_hat, g)], axis=1)
    e10 = np.linalg.norm(_weighted(w, g, NDo - NDh, "left"), ord=2, axis=(1, 2))
    np.testing.assert_allclose(e9, e10, rtol=1e-6)


def test_noise_free_true_order_reaches_numerical_zero(setup):
    C, w, lcf = setup
    f = np.arange(1.0, 1001.0)
    data = _exact_data(setup, f)
    order8 = fit_control_relevant(data, lcf, w, C, n=8, **FAST)
    n_true = true_plant().nstates  # 20: 4 rigid-body + 14 flexible + 2 delay states
    exact = fit_control_relevant(data, lcf, w, C, n=n_true, n_starts=1, lawson_iterations=0,
                                 max_iter=5)
    assert order8.criterion > 1e-3
    assert exact.criterion < 1e-6 * order8.criterion, (exact.criterion, order8.criterion)


def _rigid_body_checks(P_hat, n_rb=4):
    """Exactly ``n_rb`` poles at z = 1 and |P_ii| m w^2 against the truth at 2-10 Hz."""
    ev = np.linalg.eigvals(np.asarray(P_hat.A))
    at_one = np.abs(ev - 1.0)
    assert np.sum(at_one < 1e-12) == n_rb, np.sort(at_one)[: n_rb + 2]
    assert np.sort(at_one)[n_rb] > 1e-3  # no further pole near 1 (no spurious slow mode)
    f = np.arange(2.0, 10.5, 0.5)
    Ph, Po = freqresp(P_hat, f), true_plant_frf(f)
    wm2 = (2 * np.pi * f) ** 2
    out = []
    for i in range(2):
        rel = np.abs(Ph[:, i, i]) * _MASS[i] * wm2
        truth = np.abs(Po[:, i, i]) * _MASS[i] * wm2
        np.testing.assert_allclose(truth, 1.0, atol=0.02)  # the physics: 1 / (m s^2)
        out.append(np.max(np.abs(rel - 1.0)))
        np.testing.assert_allclose(rel, truth, rtol=0.10)
    return out


def test_rigid_body_poles_are_exact_and_gains_match_truth(setup, fitted):
    err = _rigid_body_checks(fitted.P_hat)
    assert max(err) < 0.05, err  # measured about 1 % (before the fixed block: 190 % at 2 Hz)
    assert fitted.rigid_body_poles == 4
    # DC behaviour: a double integrator, the gain grows by 12 dB per halving of f
    g = np.abs(freqresp(fitted.P_hat, np.array([0.25, 0.5]))[:, 0, 0])
    assert 3.9 < g[0] / g[1] < 4.1


def test_structure_holds_poles_for_any_parameter_and_odd_counts():
    rng = np.random.default_rng(3)
    for n, r in ((8, 4), (5, 3), (3, 0), (4, 4)):
        st = Structure(n, r, 2)
        A, B, C = st.unpack(rng.standard_normal(st.n_par))
        assert A.shape == (n, n) and B.shape == (n, 2) and C.shape == (2, n)
        ev = np.linalg.eigvals(A)
        assert np.sum(np.abs(ev - 1) < 1e-12) >= r
        np.testing.assert_array_equal(A[:r, :r], st.a_rb())
        np.testing.assert_array_equal(A[:r, r:], 0)
        np.testing.assert_array_equal(A[r:, :r], 0)


def _fd_jacobian(res, theta, h=1e-6):
    J = np.empty((res(theta).size, theta.size))
    for i in range(theta.size):
        e = np.zeros_like(theta)
        e[i] = h * max(1.0, abs(theta[i]))
        J[:, i] = (res(theta + e) - res(theta - e)) / (2 * e[i])
    return J


def test_analytic_jacobians_match_finite_differences(setup, measured):
    C, w, lcf = setup
    frf, cf = measured
    sel = np.arange(0, cf.f.size, 50)
    sub = CoprimeFactorFRF(f=cf.f[sel], lines=cf.lines[sel], NoDo=cf.NoDo[sel], cov=cf.cov[sel],
                           var=cf.var[sel], dof=cf.dof, T=cf.T[sel])
    st = Structure(7, 4, 2)
    rng = np.random.default_rng(0)
    theta = rng.standard_normal(st.n_par)
    m = st.nf
    theta[: m * m] *= 0.3 / np.sqrt(m)  # flexible block well inside the unit circle
    theta[m * m:] *= 0.01
    for prob in (_CoprimeProblem(sub, lcf, w, st),
                 _PlainProblem(frf.plant[sel], frf.f[sel], st, rng.uniform(0.5, 2, sel.size),
                               dt=TS)):
        Ja = prob.jacobian(theta)
        Jn = _fd_jacobian(prob.residual, theta)
        assert Ja.shape == Jn.shape == (prob.residual(theta).size, st.n_par)
        np.testing.assert_allclose(Ja, Jn, atol=1e-6 * np.abs(Jn).max())


def test_control_relevant_beats_plain_least_squares(setup, measured, fitted):
    C, w, _ = setup
    frf, _ = measured
    plain = fit_plain_ls(frf.plant, frf.f, n=8, max_iter=60, dt=TS)
    crit_cr = control_relevant_criterion(fitted.P_hat, frf.T, frf.f, C, w)
    crit_ls = control_relevant_criterion(plain.P_hat, frf.T, frf.f, C, w)
    assert crit_cr < crit_ls
    # the baseline does what it claims: its unweighted plant error is below the
    # control-relevant model's; the rigid-body poles are held, the flexible part is stable
    rms_cr = np.sqrt(np.mean(np.abs(frf.plant - freqresp(fitted.P_hat, frf.f)) ** 2))
    assert plain.rms_error < rms_cr
    ev = np.linalg.eigvals(np.asarray(plain.P_hat.A))
    assert np.sum(np.abs(ev - 1) < 1e-12) == 4 and np.max(np.abs(ev[np.abs(ev - 1) > 1e-12])) < 1
    # noise-weighted LS (1 / sigma per line): Cexp stabilizes it, control-relevant still lower
    sig = plant_frf_sigma(frf)
    Pt = true_plant_frf(frf.f)
    ratio = np.linalg.norm(frf.plant - Pt, axis=(1, 2)) / sig
    assert 0.3 < np.median(ratio) < 3  # sigma is the actual error level
    wls = fit_plain_ls(frf.plant, frf.f, n=8, line_weights=1 / sig, dt=TS)
    assert max(abs(closed_loop_poles(wls.P_hat, C))) < 1
    _rigid_body_checks(wls.P_hat)
    assert crit_cr < control_relevant_criterion(wls.P_hat, frf.T, frf.f, C, w)


def test_bad_fit_input(setup, measured):
    C, w, lcf = setup
    _, cf = measured
    with pytest.raises(OrderTooLowError, match=r"n = 3 is below the 4 integrating"):
        fit_control_relevant(cf, lcf, w, C, n=3)
    with pytest.raises(OrderTooLowError, match=r"n = 1 is below the 2 integrating"):
        fit_plain_ls(cf.NoDo[:, :2], cf.f, n=1, rigid_body_poles=2, dt=TS)
    with pytest.raises(FitError, match="line_weights must be 1000"):
        fit_plain_ls(cf.NoDo[:, :2], cf.f, n=8, line_weights=np.ones(3), dt=TS)
    bad = CoprimeFactorFRF(f=cf.f, lines=cf.lines, NoDo=np.where(np.arange(cf.f.size)[:, None, None]
                                                                 == 7, np.nan, cf.NoDo),
                           cov=cf.cov, var=cf.var, dof=cf.dof, T=cf.T)
    with pytest.raises(FitError, match="NaN"):
        fit_control_relevant(bad, lcf, w, C, n=8)
    # a controller that does not stabilize any model that fits the data (sign flipped)
    with pytest.raises(NotStabilizingError, match="does not stabilize any fitted order-8 model"):
        fit_control_relevant(cf, lcf, w, -C, n=8, n_starts=1, lawson_iterations=0, max_iter=3)


# ---------------------------------------------------------------------------------------
# fast evaluation: modal resolvent, Gram normal equations, start deduplication


def _theta_of(P_hat, st):
    A, B, C = (np.asarray(x) for x in (P_hat.A, P_hat.B, P_hat.C))
    np.testing.assert_array_equal(A[: st.r, : st.r], st.a_rb())
    return st.pack(A[st.r:, st.r:], B, C)


def _per_line_rel(x, ref):
    """Largest error per line relative to the largest entry of that line (frequency last)."""
    return float((np.abs(x - ref).max(axis=(0, 1)) / np.abs(ref).max(axis=(0, 1))).max())


def test_modal_response_equals_batched_solves(fitted):
    rng = np.random.default_rng(5)
    z = unit_circle(np.concatenate([np.arange(1.0, 1001.0), np.linspace(190.0, 230.0, 801)]), TS)
    cases = []
    for n, r in ((8, 4), (10, 4), (5, 3), (3, 0), (4, 4)):
        st = Structure(n, r, 2)
        theta = rng.standard_normal(st.n_par)
        theta[: st.nf ** 2] *= 0.9 / np.sqrt(max(st.nf, 1))
        cases.append((st, theta))
    st8 = Structure(8, 4, 2)
    theta_fit = _theta_of(fitted.P_hat, st8)  # lightly damped poles, |z| ~ 0.995
    assert np.abs(np.linalg.eigvals(theta_fit[:16].reshape(4, 4))).max() > 0.99
    cases.append((st8, theta_fit))
    for st, theta in cases:
        ref = _response_reference(theta, st, z)
        fast = _response(theta, st, z)
        np.testing.assert_array_equal(_response(theta, st, z, parts=False), fast[0])
        for x, y, shape in zip(fast, ref, ((2, 2), (2, st.n), (st.n, 2)), strict=True):
            assert x.shape == y.shape == (*shape, z.size)
            assert _per_line_rel(x, y) < 1e-12, (st, _per_line_rel(x, y))
    # and the response the fitted model's state space gives (python-control's freqresp)
    f = np.array([1.0, 10.0, 200.0, 1000.0])
    np.testing.assert_allclose(np.moveaxis(_response(theta_fit, st8, unit_circle(f, TS),
                                                     parts=False), -1, 0),
                               freqresp(fitted.P_hat, f), rtol=1e-11)


def test_response_falls_back_to_solves_for_a_defective_flexible_block(monkeypatch):
    st = Structure(8, 4, 2)
    rng = np.random.default_rng(8)
    # a Jordan block at 0.9 in A_f: the eigenvectors are parallel, the modal form fails
    A_f = np.array([[0.9, 1.0, 0.0, 0.0], [0.0, 0.9, 0.0, 0.0], [0.0, 0.0, 0.5, 0.3],
                    [0.0, 0.0, -0.3, 0.5]])
    assert _modal(A_f) is None
    assert _modal(A_f + np.diag([0.0, 0.05, 0.0, 0.0])) is not None
    theta = st.pack(A_f, rng.standard_normal((8, 2)), rng.standard_normal((2, 8)))
    z = unit_circle(np.arange(1.0, 1001.0), TS)
    for x, y in zip(_response(theta, st, z), _response_reference(theta, st, z), strict=True):
        assert _per_line_rel(x, y) < 1e-13
    # the fallback path for every matrix agrees with the modal path
    theta2 = st.pack(A_f + np.diag([0.0, 0.05, 0.0, 0.0]), rng.standard_normal((8, 2)),
                     rng.standard_normal((2, 8)))
    modal = _response(theta2, st, z)
    monkeypatch.setattr(fit_module, "EIG_COND_MAX", 1.0)
    assert _modal(theta2[:16].reshape(4, 4)) is None
    for x, y in zip(_response(theta2, st, z), modal, strict=True):
        assert _per_line_rel(x, y) < 1e-12
    # NaN parameters give a NaN response (a rejected Levenberg-Marquardt trial), no error
    # (a batched solve of a NaN matrix may raise LinAlgError)
    bad = theta.copy()
    bad[0] = np.nan
    assert np.all(np.isnan(_response(bad, st, z, parts=False)))


def _weighted_problem(setup, measured, st, seed=1):
    """The coprime problem on the measured data with random Lawson-like line weights."""
    C, w, lcf = setup
    prob = _CoprimeProblem(measured[1], lcf, w, st)
    wl = np.random.default_rng(seed).uniform(0.2, 5.0, prob.z.size)
    prob.sqrt_w = np.sqrt(wl / wl.sum())
    return prob


def test_normal_equations_equal_those_of_the_explicit_jacobian(setup, measured, fitted):
    frf, _ = measured
    st = Structure(8, 4, 2)
    theta_fit = _theta_of(fitted.P_hat, st)
    rng = np.random.default_rng(2)
    probs = [_weighted_problem(setup, measured, st),
             _PlainProblem(frf.plant, frf.f, st, rng.uniform(0.5, 2.0, frf.f.size), dt=TS)]
    for prob in probs:
        for theta in (theta_fit, theta_fit * (1 + 0.01 * rng.standard_normal(theta_fit.size))):
            J = prob.jacobian(theta)
            res = prob.residual(theta)
            JTJ, JTr = prob.normal_equations(theta, res)
            JTJ0, JTr0 = J.T @ J, J.T @ res
            d = np.sqrt(np.diag(JTJ0))  # compare scaled: entries span many decades
            np.testing.assert_allclose(JTJ / np.outer(d, d), JTJ0 / np.outer(d, d), rtol=0,
                                       atol=1e-12)
            np.testing.assert_allclose(JTr / d, JTr0 / d, rtol=0,
                                       atol=1e-12 * np.abs(JTr0 / d).max())
            np.testing.assert_array_equal(JTJ, JTJ.T)


def test_jacobian_matches_finite_differences_at_the_fitted_model(setup, measured, fitted):
    st = Structure(8, 4, 2)
    theta = _theta_of(fitted.P_hat, st)
    prob = _weighted_problem(setup, measured, st)
    J = prob.jacobian(theta)
    # steps relative to each parameter: the fitted B entries are ~1e-9 (1 / mass in the
    # state scaling), an absolute step would change the model by orders of magnitude
    Jn = np.empty_like(J)
    for i in range(theta.size):
        e = np.zeros_like(theta)
        e[i] = 1e-6 * (abs(theta[i]) + 1e-12)
        Jn[:, i] = (prob.residual(theta + e) - prob.residual(theta - e)) / (2 * e[i])
    scale = np.abs(Jn).max(axis=0)  # per parameter: the columns span many decades
    np.testing.assert_allclose(J / scale, Jn / scale, rtol=0, atol=2e-5)


def test_levenberg_marquardt_iterates_equal_with_normal_equations(setup, measured):
    st = Structure(8, 4, 2)
    prob = _weighted_problem(setup, measured, st, seed=4)
    P_data = measured[1].NoDo[:, :2] @ np.linalg.inv(measured[1].NoDo[:, 2:])
    (_, theta0), = _starts(P_data, measured[1].f, st, None, 1, dt=TS)
    thJ, itJ = levenberg_marquardt(prob.residual, prob.jacobian, theta0, max_iter=6)
    thN, itN = levenberg_marquardt(prob.residual, None, theta0, max_iter=6,
                                   normal_equations=prob.normal_equations)
    cost = [float(prob.residual(t) @ prob.residual(t)) for t in (theta0, thJ, thN)]
    assert itJ == itN == 6 and cost[1] < 0.5 * cost[0]
    assert abs(cost[2] - cost[1]) <= 1e-9 * cost[1]
    np.testing.assert_allclose(thN, thJ, rtol=0, atol=1e-6 * np.abs(thJ).max())


def test_same_model_in_other_state_coordinates(setup, measured, fitted):
    st = Structure(8, 4, 2)
    theta = _theta_of(fitted.P_hat, st)
    prob = _weighted_problem(setup, measured, st)
    A, B, C = st.unpack(theta)
    T = np.eye(4) + 0.3 * np.random.default_rng(6).standard_normal((4, 4))
    Ti = np.linalg.inv(T)
    theta_t = st.pack(Ti @ A[4:, 4:] @ T, np.vstack([B[:4], Ti @ B[4:]]),
                      np.hstack([C[:, :4], C[:, 4:] @ T]))
    assert np.abs(theta_t - theta).max() > 0.1 * np.abs(theta).max()
    e = prob.weighted_error(theta)
    crit = np.linalg.norm(e, ord=2, axis=(1, 2)).max()
    assert _same_model(prob.weighted_error(theta_t), e, crit)
    moved = theta.copy()
    moved[0] *= 1.001  # a pole moves: another model
    assert not _same_model(prob.weighted_error(moved), e, crit)


def _id_factors(setup, stage=None, noise=None):
    from conftest import simulated_record

    _, w, lcf = setup
    frf = closed_loop_frf(simulated_record(load_plan(ID_PLAN), noise=noise, stage=stage))
    return frf, coprime_factor_frf(frf, lcf, w)


@pytest.mark.parametrize("variant", sorted(KNOWN_CRITERION))
def test_default_fit_reaches_the_known_criterion(setup, variant):
    from sim_plant.zoo import ZOO

    C, w, lcf = setup
    if variant == "default":
        frf, cf = _id_factors(setup)
        n = 8
    else:
        v = next(v for v in ZOO if v.name == variant)
        frf, cf = _id_factors(setup, v.stage, v.noise)
        n = v.order
    res = fit_control_relevant(cf, lcf, w, C, n=n)  # defaults: 3 starts, 10 Lawson steps
    assert res.starts == 3 and res.order == n
    assert res.criterion <= 1.005 * KNOWN_CRITERION[variant], res.criterion
    assert max(abs(closed_loop_poles(res.P_hat, C))) < 1.0
    # the reported value is criterion (9) of the returned model at the measured lines
    crit9 = control_relevant_criterion(res.P_hat, frf.T, frf.f, C, w)
    assert abs(crit9 - res.criterion) <= 1e-6 * res.criterion
    # Lawson reweighting did its part: below the weighted 2-norm fit of the same starts
    ls = fit_control_relevant(cf, lcf, w, C, n=n, lawson_iterations=0)
    assert res.criterion < 0.97 * ls.criterion, (res.criterion, ls.criterion)
