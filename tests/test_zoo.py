"""The zoo of true plants (sim_plant.zoo): what it spans, Cexp on every variant, truth helpers.

Facts about the plants are read back from the built systems (poles of ``true_plant``, the
low-frequency FRF), not from the tables the zoo was written with, so a builder that
ignored a table entry would fail here.
"""

from __future__ import annotations

import time

import control
import numpy as np
import pytest
import scipy.optimize

from rcrid_nodes.controller import DiscreteController, cexp
from rcrid_nodes.lti import freqresp
from sim_plant.model import (
    SAMPLE_TIME,
    WAFER_STAGE,
    NoiseConfig,
    PlantError,
    PlantSimulator,
    StateSpaceStage,
    simulate_closed_loop,
    true_plant,
    true_plant_frf,
)
from sim_plant.zoo import (
    THREE_AXIS_10KHZ,
    ZOO,
    ZooVariant,
    closed_loop_poles,
    dense_frequency_grid,
    loop_margins,
    modal_matrix_stage,
    output_sensitivity_frf,
    plant_poles,
    sigma_max,
    sigma_max_2x2,
)

MS_MAX = 3.5  # modulus margin: max_f sigma_max(S_o) below this
MIN_STABILITY_MARGIN = 5e-4  # 1 - max |closed-loop pole| at least this
CEXP = cexp()
BY_NAME = {v.name: v for v in ZOO}
NYQUIST = 0.5 / SAMPLE_TIME


def _modes(variant: ZooVariant, condition: str) -> tuple[np.ndarray, np.ndarray]:
    """Natural frequencies [Hz] and damping of the plant's complex poles, from eig(A)."""
    z = np.linalg.eigvals(true_plant(condition, stage=variant.stage).A)
    s = np.log(z[(np.abs(z) > 1e-12) & (z.imag > 0)]) / SAMPLE_TIME
    wn = np.abs(s)
    keep = wn > 2 * np.pi * 1.0  # drop the rigid-body poles scattered off z = 1 by eig
    order = np.argsort(wn[keep])
    return wn[keep][order] / (2 * np.pi), (-s.real / wn)[keep][order]


def _modelled(variant: ZooVariant, condition: str = "nominal") -> tuple[np.ndarray, np.ndarray]:
    fn, zeta = _modes(variant, condition)
    m = (variant.order - 4) // 2
    return fn[:m], zeta[:m]


def _inverse_mass_from_frf(variant: ZooVariant, condition: str = "nominal") -> np.ndarray:
    """``Minv`` read off the FRF at 0.5 Hz: ``-w^2 P`` with the 1.5-sample lag removed."""
    f = 0.5
    w = 2 * np.pi * f
    G = true_plant_frf([f], condition, stage=variant.stage)[0]
    lag = np.exp(1j * w * (variant.stage.delay_samples + 0.5) * SAMPLE_TIME)
    return (-(w**2) * G * lag).real


def test_catalogue() -> None:
    assert len(ZOO) >= 12
    assert len(BY_NAME) == len(ZOO)
    for v in ZOO:
        assert v.description and "\n" not in v.description and len(v.description) < 140, v.name
        assert v.conditions[0] == "nominal" and 2 <= len(v.conditions) - 1 <= 3
        assert set(v.conditions) <= set(v.stage.condition_names)
        # the default plan validates on nominal, x_far and corner: every stage has them
        assert {"nominal", "x_far", "corner"} <= set(v.stage.condition_names), v.name
        assert v.order == 4 + 2 * len(v.modelled_modes) and v.order >= 6
        assert true_plant(stage=v.stage).nstates == v.stage.nstates
    # noise differs from the default levels only where a variant is about noise
    odd = [v.name for v in ZOO if v.noise != NoiseConfig()]
    assert odd and all("noise" in BY_NAME[n].description for n in odd)
    assert BY_NAME["wafer_stage"].stage is WAFER_STAGE


@pytest.mark.parametrize("name", list(BY_NAME))
def test_cexp_stabilises_every_condition_with_margins(name: str) -> None:
    v = BY_NAME[name]
    for cond in v.conditions:
        # Independent closed loop: python-control's feedback of the series connection.
        loop = control.feedback(control.series(CEXP, true_plant(cond, stage=v.stage)), np.eye(2))
        radius = np.max(np.abs(np.linalg.eigvals(loop.A)))
        assert radius <= 1 - MIN_STABILITY_MARGIN, (name, cond, radius)
        ours = closed_loop_poles(v.stage, cond, CEXP)
        assert ours.size == loop.nstates
        assert abs(np.max(np.abs(ours)) - radius) < 1e-9
        m = loop_margins(v.stage, cond, CEXP, n_base=10_000)
        assert abs(m.spectral_radius - radius) < 1e-9
        assert 1.0 < m.ms < MS_MAX, (name, cond, m)


def test_sensitivity_peak_is_right() -> None:
    # The variant with the largest Ms: the lightly damped 75 Hz mode near crossover.
    v = BY_NAME["crossover_mode"]
    m = loop_margins(v.stage, "corner", CEXP, n_base=10_000)
    # S_o from python-control's realizations and numpy's SVD (independent of the fast paths)
    f = np.linspace(0.5, 1249.0, 2001)
    L = freqresp(true_plant("corner", stage=v.stage), f) @ freqresp(CEXP, f)
    S_ref = np.linalg.inv(np.eye(2) + L)
    S = output_sensitivity_frf(v.stage, "corner", CEXP, f)
    np.testing.assert_allclose(S, S_ref, rtol=0, atol=1e-9 * np.abs(S_ref).max())
    np.testing.assert_allclose(sigma_max_2x2(S), np.linalg.svd(S_ref, compute_uv=False)[:, 0],
                               rtol=1e-9)
    # The grid's maximum is the true local maximum (continuous search around it).
    res = scipy.optimize.minimize_scalar(
        lambda x: -sigma_max_2x2(output_sensitivity_frf(v.stage, "corner", CEXP, [x]))[0],
        bounds=(m.f_ms - 1.0, m.f_ms + 1.0), method="bounded", options={"xatol": 1e-6})
    # Points spaced d / 20 around a peak of half-width ~d miss its top by < (1/40)^2 / 2.
    assert m.ms <= -res.fun <= m.ms * (1 + 1e-3)
    assert 60 < m.f_ms < 90 and m.ms > 2.5  # the peak is the crossover mode's


def test_sigma_max_2x2() -> None:
    rng = np.random.default_rng(5)
    M = rng.standard_normal((500, 2, 2)) + 1j * rng.standard_normal((500, 2, 2))
    M[:100, 1] = 1e-3 * M[:100, 0]  # nearly singular
    M[100] = 0.0
    M[101:200] = np.eye(2) + 1e-7 * M[101:200]  # nearly equal singular values
    np.testing.assert_allclose(sigma_max_2x2(M), np.linalg.svd(M, compute_uv=False)[:, 0],
                               rtol=1e-12, atol=1e-300)


def test_zoo_spans_damping_and_frequencies() -> None:
    modelled = {v.name: _modelled(v) for v in ZOO}
    zetas = [(z, f) for fn, zeta in modelled.values() for f, z in zip(fn, zeta, strict=True)]
    z_min, f_at_min = min(zetas)
    assert z_min <= 0.003 * (1 + 1e-9) and 180 < f_at_min < 240
    assert max(z for z, _ in zetas) >= 0.05 * (1 - 1e-9)
    # the orders match the modes actually present below 500 Hz (nothing else to model)
    for v in ZOO:
        fn, _ = _modes(v, "nominal")
        assert np.sum(fn < 500) == (v.order - 4) // 2, v.name
    fns = list(modelled.values())
    assert any(fn.size == 1 for fn, _ in fns)  # a single mode
    assert any(fn.size == 2 and 140 < fn[0] and fn[1] < 170 and fn[1] - fn[0] >= 5 for fn, _ in fns)
    assert any(fn.size == 2 and 195 < fn[0] < 210 and fn[1] / fn[0] - 1 <= 0.025 for fn, _ in fns)
    assert any(np.any((fn > 300) & (fn < 400)) for fn, _ in fns)
    # a lightly damped mode between crossover (40 Hz) and 90 Hz (stabilised: test above)
    assert any(np.any((fn > 60) & (fn < 90) & (z <= 0.02)) for fn, z in fns)
    # higher modes (500-1200 Hz) the recommended order leaves out, in most variants
    with_high = [v for v in ZOO if np.any((_modes(v, "nominal")[0] >= 500)
                                          & (_modes(v, "nominal")[0] <= 1200))]
    assert len(with_high) >= 0.75 * len(ZOO)


def test_zoo_spans_condition_shifts() -> None:
    per_variant = {}
    for v in ZOO:
        f0, z0 = _modelled(v)
        shifts, dzeta = [], []
        for cond in v.conditions[1:]:
            f1, z1 = _modelled(v, cond)
            shifts.append(np.max(np.abs(f1 / f0 - 1)))
            dzeta.append(np.max(np.abs(z1 / z0 - 1)))
        per_variant[v.name] = (np.array(shifts), np.array(dzeta))
    moved = np.concatenate([s[s > 1e-9] for s, _ in per_variant.values()])
    assert moved.min() <= 0.001 * (1 + 1e-6)
    assert moved.max() >= 0.02 * (1 - 1e-6)
    # variants where only one validation condition shifts the modelled resonances, by 0.2 %
    only_one = [n for n, (s, _) in per_variant.items()
                if np.sum(s > 1e-9) == 1 and 0.0015 <= s.max() <= 0.0025]
    assert len(only_one) >= 2, only_one
    assert sum(s.max() >= 0.0195 for s, _ in per_variant.values()) >= 2
    # some condition changes the damping itself (not only through the frequency)
    assert max(d.max() for _, d in per_variant.values()) >= 0.3


def test_zoo_spans_masses_and_coupling() -> None:
    minv = {}
    for v in ZOO:
        for cond in v.conditions:
            est = _inverse_mass_from_frf(v, cond)
            k = v.stage.coupling * v.stage.condition(cond).coupling_scale
            table = np.array([[1 / v.stage.mass[0], k], [k, 1 / v.stage.mass[1]]])
            np.testing.assert_allclose(est, table, rtol=0, atol=1e-4 * table[0, 0])
        minv[v.name] = _inverse_mass_from_frf(v)
    masses = np.array([1 / np.diag(m) for m in minv.values()])
    assert masses.min() <= 15.0 * (1 + 1e-3) and masses.max() >= 30.0 * (1 - 1e-3)
    coupling = [abs(m[0, 1]) / np.sqrt(m[0, 0] * m[1, 1]) for m in minv.values()]
    assert max(coupling) >= 0.2  # strong cross-coupling
    assert np.median(coupling) < 0.05  # slight in the others


def test_simulate_closed_loop_matches_per_sample_simulator_on_zoo_stages() -> None:
    n = 1200
    rng = np.random.default_rng(9)
    r = np.zeros((n, 4))
    r[:, :2] = 1e-6 * rng.standard_normal((n, 2))
    r[:, 2:] = rng.standard_normal((n, 2))
    for name in ("crossover_mode", "damping_drift"):
        v = BY_NAME[name]
        schedule = ((0, "nominal"), (400, v.conditions[1]), (801, v.conditions[2]))
        noise = NoiseConfig(measurement_std=5e-9, disturbance_std=0.1, seed=4)
        ref = simulate_closed_loop(CEXP, r, schedule, noise, stage=v.stage)
        sim = PlantSimulator(schedule, noise, stage=v.stage)
        ctl = DiscreteController(CEXP)
        y, u = np.empty((n, 2)), np.empty((n, 2))
        for k in range(n):
            y[k] = sim.output()
            u[k] = r[k, 2:] + ctl.step(r[k, :2] - y[k])
            sim.step(u[k])
        for key, val in (("y", y), ("u", u)):
            scale = np.abs(ref[key]).max()
            np.testing.assert_allclose(val, ref[key], rtol=0, atol=1e-9 * scale, err_msg=name)
        # the stage is really used: the default stage gives a visibly different response
        default = simulate_closed_loop(CEXP, r, ((0, "nominal"),), noise)
        assert np.abs(default["y"] - ref["y"]).max() > 1e-3 * np.abs(ref["y"]).max()


def _max_gap_near(theta: np.ndarray, phi: float, d: float, half_width: float) -> float:
    """Largest spacing of the grid ``theta`` over ``[phi - w, phi + w]`` (w = half_width d),
    clipped to the grid's range; intervals that straddle an edge of the window count."""
    lo, hi = max(phi - half_width * d, theta[0]), min(phi + half_width * d, theta[-1])
    if lo >= hi:
        return 0.0
    i0 = max(np.searchsorted(theta, lo, side="right") - 1, 0)
    i1 = min(np.searchsorted(theta, hi, side="left"), theta.size - 1)
    return float(np.max(np.diff(theta[i0:i1 + 1]))) if i1 > i0 else np.inf


def test_dense_grid_resolves_every_pole() -> None:
    extra = np.array([
        np.exp(-1e-6 + 2j * np.pi * 205.3 * SAMPLE_TIME),  # an almost undamped model pole
        1.0001 * np.exp(2j * np.pi * 600.0 * SAMPLE_TIME),  # an unstable model pole
        0.9995 * np.exp(2j * np.pi * 1249.8 * SAMPLE_TIME),  # next to Nyquist
        0.999, 1.0, 0.0,  # real poles: near z = 1, on it (rigid body), at the origin (delay)
    ])
    sizes = []
    for v in ZOO:
        poles = [extra] + [plant_poles(v.stage, c) for c in v.conditions]
        poles += [closed_loop_poles(v.stage, c, CEXP) for c in v.conditions]
        p = np.concatenate(poles)
        f = dense_frequency_grid(p)
        sizes.append(f.size)
        assert f.size >= 50_000
        assert np.all(np.diff(f) > 0) and f[0] > 0 and f[-1] < NYQUIST
        theta = 2 * np.pi * f * SAMPLE_TIME
        for pole in p:
            d = max(abs(1 - abs(pole)), 1e-10)
            gap = _max_gap_near(theta, abs(np.angle(pole)), d, 5.0)
            assert gap <= d / 10, (v.name, pole, d, gap)
    assert max(sizes) < 80_000  # refinement is local, not a denser grid everywhere
    # The property fails without refinement: 50,000 base points do not resolve the
    # closed-loop pole of the zeta = 0.003 mode (feedback takes damping away).
    v = BY_NAME["light_damping"]
    cl = closed_loop_poles(v.stage, "nominal", CEXP)
    pole = cl[np.argmax(np.abs(cl) * (cl.imag > 0))]
    d = 1 - abs(pole)
    assert 200 < np.angle(pole) / (2 * np.pi * SAMPLE_TIME) < 210 and d < 1e-3
    base = 2 * np.pi * dense_frequency_grid(()) * SAMPLE_TIME
    assert _max_gap_near(base, np.angle(pole), d, 5.0) > d / 10
    assert dense_frequency_grid(()).size == 50_000


def test_dense_grid_arguments() -> None:
    f = dense_frequency_grid([0.99 * np.exp(0.5j)], n_base=1000, f_min=1.0, f_max=1000.0)
    assert f[0] == 1.0 and f[-1] == 1000.0 and f.size >= 1000
    with pytest.raises(ValueError, match="f_min < f_max"):
        dense_frequency_grid((), f_min=10.0, f_max=5.0)
    with pytest.raises(ValueError, match="f_min < f_max"):
        dense_frequency_grid((), f_max=NYQUIST)
    with pytest.raises(ValueError, match="n_base"):
        dense_frequency_grid((), n_base=2)
    with pytest.raises(ValueError, match="finite"):
        dense_frequency_grid([np.nan])


def test_plant_poles_are_the_eigenvalues() -> None:
    for v in ZOO:
        for cond in v.conditions:
            ours = plant_poles(v.stage, cond)
            eig = np.linalg.eigvals(true_plant(cond, stage=v.stage).A)
            assert ours.size == eig.size
            # match every eigenvalue to its nearest block pole (Jordan blocks at z = 1 are
            # scattered by ~sqrt(eps) in eig)
            dist = np.min(np.abs(eig[:, None] - ours[None, :]), axis=1)
            assert dist.max() < 1e-6
            assert np.sum(ours == 1.0) == 4 and np.sum(ours == 0.0) == 2 * v.stage.delay_samples


def test_truth_frf_fast_and_exact() -> None:
    for v in ZOO:
        for cond in v.conditions:
            fn, _ = _modes(v, cond)
            f = np.unique(np.concatenate([np.geomspace(0.5, 1249.0, 100)]
                                         + [fi * (1 + np.linspace(-0.01, 0.01, 11)) for fi in fn]))
            f = f[f < NYQUIST]
            G = true_plant_frf(f, cond, stage=v.stage)
            ref = freqresp(true_plant(cond, stage=v.stage), f)
            scale = np.abs(ref).max(axis=(1, 2))[:, None, None]
            assert np.max(np.abs(G - ref) / scale) < 1e-9, (v.name, cond)
    f = np.linspace(0.1, 1249.0, 50_000)
    best = np.inf
    for _ in range(3):
        t0 = time.perf_counter()
        true_plant_frf(f, "corner")
        best = min(best, time.perf_counter() - t0)
    assert best < 0.25, best  # 20 states, 50,000 frequencies: well under a second


def test_variant_validation() -> None:
    with pytest.raises(ValueError, match="'nominal' then 2-3 others"):
        ZooVariant("x", "d", WAFER_STAGE, ("x_far", "corner"), 8)
    with pytest.raises(ValueError, match="unknown operating condition 'moon'"):
        ZooVariant("x", "d", WAFER_STAGE, ("nominal", "x_far", "moon"), 8)
    with pytest.raises(ValueError, match="order 7"):
        ZooVariant("x", "d", WAFER_STAGE, ("nominal", "x_far", "corner"), 7)
    with pytest.raises(ValueError, match="unknown operating condition 'y_far'.*close_pair"):
        true_plant("y_far", stage=BY_NAME["close_pair_200_204"].stage)
    with pytest.raises(ValueError, match="controller must be 2x2"):
        closed_loop_poles(WAFER_STAGE, "nominal", control.ss([[0.5]], [[1.0]], [[1.0]], [[0.0]],
                                                             SAMPLE_TIME))


def test_sigma_max_any_n() -> None:
    rng = np.random.default_rng(6)
    for n in (1, 2, 3, 5):
        M = rng.standard_normal((50, n, n)) + 1j * rng.standard_normal((50, n, n))
        np.testing.assert_allclose(sigma_max(M), np.linalg.svd(M, compute_uv=False)[:, 0], rtol=1e-12)


def test_output_sensitivity_of_three_axes_is_the_feedback_loop() -> None:
    # Independent truth: control.feedback of the true plant and a 3x3 controller
    # (a static gain through a one-sample delay, D = 0), evaluated by a batched solve.
    st = THREE_AXIS_10KHZ
    ts = st.sample_time
    K = control.ss(np.zeros((3, 3)), np.eye(3), 2e3 * np.eye(3), np.zeros((3, 3)), ts)
    f = np.geomspace(1.0, 4999.0, 300)
    for cond in st.condition_names:
        P = true_plant(cond, stage=st)
        S_ref = freqresp(control.feedback(control.ss(np.zeros((0, 0)), np.zeros((0, 3)), np.zeros((3, 0)),
                                                     np.eye(3), ts), control.series(K, P)), f)
        np.testing.assert_allclose(output_sensitivity_frf(st, cond, K, f), S_ref, rtol=1e-9, atol=1e-12)


def test_modal_matrix_stage_is_the_modal_construction() -> None:
    # The n-axis builder reproduces the default stage's nominal matrices bit for bit.
    minv = np.array([[1 / 20, 0.02 / 21], [0.02 / 21, 1 / 22]])
    modes = []
    for m in WAFER_STAGE.modes:
        g = np.sqrt(m.gain)
        c = g * np.array([np.cos(np.deg2rad(m.c_angle_deg)), np.sin(np.deg2rad(m.c_angle_deg))])
        b = g * np.array([np.cos(np.deg2rad(m.b_angle_deg)), np.sin(np.deg2rad(m.b_angle_deg))])
        modes.append((m.frequency_hz, m.zeta, c, b))
    st = modal_matrix_stage("w", ("x", "y"), minv, modes, {"hot": {"freq_scale": 1.01}},
                            sample_time=SAMPLE_TIME)
    assert isinstance(st, StateSpaceStage) and st.condition_names == ("nominal", "hot")
    for key in "ABCD":
        np.testing.assert_array_equal(getattr(st.condition("nominal"), key),
                                      np.asarray(getattr(true_plant("nominal"), key)))
    fn = np.sort(np.abs(np.log(np.linalg.eigvals(st.condition("hot").A)[
        np.abs(np.linalg.eigvals(st.condition("hot").A)) > 1e-9])) / (2 * np.pi * SAMPLE_TIME))
    assert np.any(np.isclose(fn, 196.0 * 1.01, rtol=1e-3))
    with pytest.raises(PlantError, match="inverse_mass must be a symmetric positive definite"):
        modal_matrix_stage("w", ("x", "y"), -minv, modes, {}, sample_time=SAMPLE_TIME)
    with pytest.raises(PlantError, match="freq_scale needs 7 positive values"):
        modal_matrix_stage("w", ("x", "y"), minv, modes, {"a": {"freq_scale": (1.0, 2.0)}},
                           sample_time=SAMPLE_TIME)
    with pytest.raises(PlantError, match="needs 0 < f < 1250 Hz"):
        modal_matrix_stage("w", ("x", "y"), minv, [(1300.0, 0.01, (1, 0), (1, 0))], {},
                           sample_time=SAMPLE_TIME)
