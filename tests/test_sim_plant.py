"""The true system (sim_plant.model): structure, physics, noise and the two simulators."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import control
import numpy as np
import pytest
import yaml

from rcrid_nodes.controller import DiscreteController, cexp
from rcrid_nodes.lti import freqresp
from sim_plant import model
from sim_plant.model import (
    CONDITIONS,
    NOISE_BLOCK,
    SAMPLE_TIME,
    WAFER_STAGE,
    NoiseConfig,
    NoiseSource,
    OperatingCondition,
    PlantSimulator,
    continuous_plant,
    modal_stage,
    simulate_closed_loop,
    true_plant,
    true_plant_frf,
)

MASS = (20.0, 22.0)  # the moving masses the mode table documents


def _modes(P: control.StateSpace) -> tuple[np.ndarray, np.ndarray]:
    """Natural frequencies [Hz] and damping of the complex pole pairs (upper half plane)."""
    z = np.linalg.eigvals(P.A)
    z = z[(np.abs(z) > 1e-12) & (z.imag > 1e-9)]
    s = np.log(z) / SAMPLE_TIME
    wn = np.abs(s)
    order = np.argsort(wn)
    return wn[order] / (2 * np.pi), (-s.real / wn)[order]


@pytest.mark.parametrize("condition", CONDITIONS)
def test_structure(condition: str) -> None:
    P = true_plant(condition)
    assert P.nstates >= 20
    assert (P.noutputs, P.ninputs) == (2, 2)
    assert P.dt == SAMPLE_TIME
    np.testing.assert_array_equal(P.D, 0.0)
    # Well scaled: no structurally nonzero entry of B or C is of order 1e-10.
    for M in (P.B, P.C):
        nz = np.abs(M[M != 0])
        assert nz.max() <= 1.0 and nz.min() > 1e-7


def test_zoh_matches_independent_discretisation() -> None:
    # control.c2d (scipy cont2discrete) of the continuous model, then one delay sample.
    pc = continuous_plant("nominal")
    pd = control.c2d(pc, SAMPLE_TIME, method="zoh")
    delay = control.ss(np.zeros((2, 2)), np.eye(2), np.eye(2), np.zeros((2, 2)), SAMPLE_TIME)
    f = np.logspace(0, np.log10(1200), 300)
    ref = freqresp(control.series(delay, pd), f)
    np.testing.assert_allclose(true_plant_frf(f), ref, rtol=1e-9, atol=0)
    np.testing.assert_allclose(freqresp(true_plant(), f), ref, rtol=1e-9, atol=0)


@pytest.mark.parametrize("condition", CONDITIONS)
def test_rigid_body_and_delay(condition: str) -> None:
    f = np.array([5.0, 10.0, 20.0])
    w = 2 * np.pi * f
    G = true_plant_frf(f, condition)
    for i in range(2):
        # |P_ii| ~ 1 / (m w^2) at low frequency (within 10 %)
        np.testing.assert_allclose(np.abs(G[:, i, i]) * MASS[i] * w**2, 1.0, rtol=0.1)
        # ZOH (half a sample) + computational delay (one sample) = 1.5 samples of lag
        lag = -np.angle(-G[:, i, i]) / (w * SAMPLE_TIME)  # -G: remove the -180 deg
        np.testing.assert_allclose(lag, 1.5, atol=0.05)
    # slight rigid-body coupling: a few percent, not zero
    ratio = np.abs(G[1, 0, 1]) / np.abs(G[1, 0, 0])
    assert 0.005 < ratio < 0.1


def test_relative_degree_two_samples() -> None:
    # u[k] first reaches y at k + 2: h1 = C B = 0 (computational delay), h2 = C A B is the
    # ZOH of 1/(m s^2) over one sample, Ts^2 / (2 m), plus the flexible modes' share (their
    # residues add ~20 % of the inverse mass; the higher ones are not small against Ts).
    P = true_plant()
    A, B, C = P.A, P.B, P.C
    assert np.abs(C @ B).max() == 0.0
    np.testing.assert_allclose(
        np.diag(C @ A @ B), [SAMPLE_TIME**2 / (2 * m) for m in MASS], rtol=0.3
    )


@pytest.mark.parametrize("condition", CONDITIONS)
def test_flexible_modes(condition: str) -> None:
    fn, zeta = _modes(true_plant(condition))
    near_200 = (fn > 170) & (fn < 240)
    high = (fn > 500) & (fn < 1200)
    assert near_200.sum() == 2 and high.sum() >= 3
    assert np.all(zeta[near_200] < 0.03) and np.all(zeta[near_200] > 0.001)
    # Both 200 Hz modes visible: the FRF rises well above the rigid-body line,
    # and they couple the axes (off-diagonal comparable to diagonal at the peaks).
    f = np.linspace(170, 240, 3000)
    G = true_plant_frf(f, condition)
    rb = 1 / (MASS[0] * (2 * np.pi * f) ** 2)
    sv = np.linalg.svd(G, compute_uv=False)[:, 0]
    assert (sv / rb).max() > 2.0
    assert np.abs(G[:, 0, 1]).max() > 0.3 * np.abs(G[:, 0, 0]).max()


def test_conditions_differ_by_a_few_percent() -> None:
    ref, _ = _modes(true_plant("nominal"))
    for cond in CONDITIONS[1:]:
        fn, _ = _modes(true_plant(cond))
        rel = np.abs(fn / ref - 1)
        assert rel.max() > 0.01, cond
        assert rel.max() < 0.1, cond
        G0 = true_plant_frf([190.0], "nominal")
        G1 = true_plant_frf([190.0], cond)
        assert np.abs(G1 - G0).max() / np.abs(G0).max() > 0.01


def test_shared_state_coordinates() -> None:
    # Only parameters change: the rigid-body and output structure is the same.
    P0 = true_plant("nominal")
    for cond in CONDITIONS[1:]:
        P1 = true_plant(cond)
        np.testing.assert_array_equal(P1.C, P0.C)
        np.testing.assert_array_equal(P1.B, P0.B)
        np.testing.assert_array_equal(P1.A == 0, P0.A == 0)


def test_errors() -> None:
    with pytest.raises(ValueError, match="unknown operating condition 'moon'"):
        true_plant("moon")
    with pytest.raises(ValueError, match="frequencies must lie in"):
        true_plant_frf([0.0, 10.0])
    with pytest.raises(ValueError, match="must start at sample 0"):
        PlantSimulator(((5, "nominal"),))
    with pytest.raises(ValueError, match="increase strictly"):
        PlantSimulator(((0, "nominal"), (10, "x_far"), (10, "corner")))
    with pytest.raises(ValueError, match="measurement_std"):
        NoiseConfig(measurement_std=-1.0)
    with pytest.raises(ValueError, match="r must have shape"):
        simulate_closed_loop(cexp(), np.zeros((10, 3)))


def test_noise_random_access() -> None:
    cfg = NoiseConfig(measurement_std=3e-9, disturbance_std=0.05, seed=7)
    n = 3 * NOISE_BLOCK + 123
    whole = NoiseSource(cfg).values(0, n)
    # The documented contract: block b is default_rng([seed, b]) scaled per column.
    blk1 = np.random.default_rng([7, 1]).standard_normal((NOISE_BLOCK, 4)) * [3e-9, 3e-9, 0.05, 0.05]
    np.testing.assert_array_equal(whole[NOISE_BLOCK:2 * NOISE_BLOCK], blk1)
    # Arbitrary chunking, backwards access and per-sample rows give the same numbers.
    rng = np.random.default_rng(0)
    src = NoiseSource(cfg)
    parts, k = [], 0
    while k < n:
        c = int(rng.integers(1, 3000))
        parts.append(src.values(k, min(c, n - k)))
        k += c
    np.testing.assert_array_equal(np.vstack(parts), whole)
    src = NoiseSource(cfg)
    for k in (n - 1, 5, 2 * NOISE_BLOCK - 1, 2 * NOISE_BLOCK, 0):
        np.testing.assert_array_equal(src.row(k), whole[k])
        np.testing.assert_array_equal(src.values(k, 1)[0], whole[k])
    # Levels as configured, seeds independent.
    np.testing.assert_allclose(whole.std(axis=0), [3e-9, 3e-9, 0.05, 0.05], rtol=0.05)
    other = NoiseSource(NoiseConfig(seed=8)).values(0, 100)
    assert not np.allclose(other[:, 2:] / 0.02, whole[:100, 2:] / 0.05)


def test_simulators_agree_with_switching_schedule() -> None:
    """Per-sample PlantSimulator + DiscreteController == interconnect + forced_response."""
    n = 5000
    rng = np.random.default_rng(3)
    r = np.zeros((n, 4))
    r[:, :2] = 1e-6 * rng.standard_normal((n, 2))
    r[:, 2:] = rng.standard_normal((n, 2))
    schedule = ((0, "nominal"), (1700, "corner"), (3301, "x_far"))
    noise = NoiseConfig(measurement_std=5e-9, disturbance_std=0.1, seed=11)
    C = cexp()
    ref = simulate_closed_loop(C, r, schedule, noise)
    sim = PlantSimulator(schedule, noise)
    ctl = DiscreteController(C)
    y = np.empty((n, 2))
    u = np.empty((n, 2))
    conds = []
    for k in range(n):
        assert sim.k == k
        conds.append(sim.condition)
        y[k] = sim.output()
        u[k] = r[k, 2:] + ctl.step(r[k, :2] - y[k])
        sim.step(u[k])
    assert conds[1699] == "nominal" and conds[1700] == "corner" and conds[3301] == "x_far"
    for key, val in (("y", y), ("u", u)):
        scale = np.abs(ref[key]).max()
        assert scale > 0
        np.testing.assert_allclose(val, ref[key], rtol=0, atol=1e-9 * scale)
    # The switch matters: simulating everything at nominal gives a visibly different y.
    nominal = simulate_closed_loop(C, r, ((0, "nominal"),), noise)
    assert np.abs(nominal["y"] - ref["y"]).max() > 1e-4 * np.abs(ref["y"]).max()


def test_plant_yaml_documents_defaults(repo_root: Path) -> None:
    cfg = yaml.safe_load((repo_root / "sim_plant" / "config" / "plant.yaml").read_text())
    params = cfg["/**"]["ros__parameters"]
    default = NoiseConfig()
    assert params["measurement_std"] == default.measurement_std
    assert params["disturbance_std"] == default.disturbance_std
    assert params["seed"] == default.seed
    text = (repo_root / "sim_plant" / "config" / "plant.yaml").read_text()
    for cond in CONDITIONS:
        assert cond in text


@pytest.mark.parametrize("condition", CONDITIONS)
def test_default_stage_bit_identical_to_recorded_matrices(repo_root: Path, condition: str) -> None:
    # tests/data/wafer_stage_matrices.npz holds continuous_plant(c) and true_plant(c) as
    # computed by sim_plant/model.py at commit c1f3dcd (before the plant became data, a
    # ModalStage); the default stage must reproduce them bit for bit (pinned numpy/scipy).
    ref = np.load(repo_root / "tests" / "data" / "wafer_stage_matrices.npz")
    assert len(ref.files) == 8 * len(CONDITIONS)
    for key, sys in (("ct", continuous_plant(condition)), ("dt", true_plant(condition))):
        for name in "ABCD":
            expected = ref[f"{condition}/{key}/{name}"]
            assert expected.size > 0 or name == "D"
            np.testing.assert_array_equal(np.asarray(getattr(sys, name)), expected,
                                          err_msg=f"{condition} {key} {name}")
    assert true_plant(condition).dt == SAMPLE_TIME


def test_module_docstring_mode_table_is_the_default_stage() -> None:
    rows = [line.split() for line in model.__doc__.splitlines()
            if line.startswith(("flex ", "high "))]
    table = [tuple(float(x) for x in (r[2], r[3], r[4], r[5], r[7])) for r in rows]
    stage = [(m.frequency_hz, m.zeta, m.gain, m.c_angle_deg, m.b_angle_deg) for m in WAFER_STAGE.modes]
    assert table == stage
    assert f"moving mass {WAFER_STAGE.mass[0]:g} / {WAFER_STAGE.mass[1]:g} kg" in model.__doc__
    assert WAFER_STAGE.coupling == 0.02 / 21 and WAFER_STAGE.delay_samples == 1
    assert WAFER_STAGE.sample_time == SAMPLE_TIME and WAFER_STAGE.condition_names == CONDITIONS


@pytest.mark.parametrize("delay", [0, 1, 2, 3])
def test_delay_samples(delay: int) -> None:
    stage = dataclasses.replace(WAFER_STAGE, delay_samples=delay)
    P = true_plant("corner", stage=stage)
    assert P.nstates == 18 + 2 * delay == stage.nstates
    # Markov parameters: u[k] first reaches y at k + delay + 1 (the ZOH adds one sample).
    A, B, C = P.A, P.B, P.C
    h = [C @ np.linalg.matrix_power(A, i) @ B for i in range(delay + 2)]
    assert all(np.abs(hi).max() == 0.0 for hi in h[:delay])
    assert np.abs(h[delay]).max() > 0
    # Each delay sample is a factor z^-1 on the response of the default stage.
    f = np.array([3.0, 196.0, 700.0, 1249.0])
    z = np.exp(2j * np.pi * f * SAMPLE_TIME)
    ref = true_plant_frf(f, "corner") * (z ** (1 - delay))[:, None, None]
    np.testing.assert_allclose(true_plant_frf(f, "corner", stage=stage), ref, rtol=1e-12)
    np.testing.assert_allclose(freqresp(P, f), ref, rtol=1e-9)


def test_stage_validation() -> None:
    modes = [(200.0, 0.01, 0.004, 0.0, 0.0)]
    ok = modal_stage("s", (20.0, 20.0), 0.0, modes, {"x_far": {"freq_scale": 0.99, "b_rotation": 1.0}})
    assert ok.condition_names == ("nominal", "x_far")
    assert isinstance(ok.condition("x_far"), OperatingCondition)
    assert ok.condition("x_far").freq_scale == (0.99,)
    with pytest.raises(ValueError, match="freq_scale needs 1 values, got 2"):
        modal_stage("s", (20.0, 20.0), 0.0, modes, {"a": {"freq_scale": (1, 1), "b_rotation": 0}})
    with pytest.raises(ValueError, match="needs freq_scale and b_rotation"):
        modal_stage("s", (20.0, 20.0), 0.0, modes, {"a": {"freq_scale": 1.0}})
    with pytest.raises(ValueError, match="not positive definite"):
        modal_stage("s", (20.0, 20.0), 0.06, modes, {})
    with pytest.raises(ValueError, match="'nominal' must leave every parameter unchanged"):
        modal_stage("s", (20.0, 20.0), 0.0, modes, {"nominal": {"freq_scale": 1.01, "b_rotation": 0}})
    with pytest.raises(ValueError, match="zeta must lie in"):
        modal_stage("s", (20.0, 20.0), 0.0, [(200.0, 0.0, 0.004, 0.0, 0.0)], {})
    with pytest.raises(ValueError, match="not below Nyquist"):
        modal_stage("s", (20.0, 20.0), 0.0, [(1300.0, 0.01, 0.004, 0.0, 0.0)], {})
    with pytest.raises(ValueError, match="delay_samples"):
        dataclasses.replace(WAFER_STAGE, delay_samples=-1)
    with pytest.raises(ValueError, match="unknown operating condition 'y_far'.*stage 's'"):
        PlantSimulator(((0, "nominal"), (5, "y_far")), stage=ok)
    with pytest.raises(ValueError, match="controller dt must be 0.0005"):
        simulate_closed_loop(cexp(), np.zeros((4, 4)), stage=dataclasses.replace(ok, sample_time=5e-4))


def test_errors_are_named_and_sample_times_checked() -> None:
    from rcrid_nodes.errors import RcridError
    from sim_plant.model import PlantError, check_axes, check_sample_time

    with pytest.raises(PlantError) as info:
        true_plant("moon")
    assert isinstance(info.value, RcridError)
    for ts in (25e-6, 1e-4, 4e-4, 1e-3, 0.1, 1.5e-5 * 2):
        assert check_sample_time(ts, "t") == ts
    for ts, pattern in ((2.4e-5, "must be in"), (0.11, "must be in"), (float("nan"), "must be in"),
                        (1e-4 + 1e-11, "whole number of nanoseconds"), (True, "must be a number"),
                        ("1e-3", "must be a number")):
        with pytest.raises(PlantError, match=pattern):
            check_sample_time(ts, "t")
    with pytest.raises(PlantError, match="ModalStage 'wafer_stage': sample_time: must be a whole number"):
        dataclasses.replace(WAFER_STAGE, sample_time=4e-4 + 1e-11)
    assert check_axes(["x", "y_2", "Z"], "t") == ("x", "y_2", "Z")
    for axes, pattern in (([], "1 to 8"), (["x"] * 2, "distinct"), (["x-1"], "must match"), ("xy", "list")):
        with pytest.raises(PlantError, match=pattern):
            check_axes(axes, "t")
    assert (WAFER_STAGE.axes, WAFER_STAGE.n_axes) == (("x", "y"), 2)


def test_block_simulation_equals_the_reference_simulation() -> None:
    """``method="blocks"`` gives the samples of ``control.forced_response`` to rounding,
    across condition switches, with noise, for a block length that does not divide N."""
    from sim_plant.zoo import ZOO

    rng = np.random.default_rng(11)
    r = rng.standard_normal((5003, 4)) * [1e-6, 1e-6, 1.0, 1.0]
    schedule = ((0, "nominal"), (1700, "corner"), (4001, "x_far"))
    noise = model.NoiseConfig(2e-9, 0.02, 4)
    for stage in (model.WAFER_STAGE, ZOO[1].stage):
        ref = model.simulate_closed_loop(cexp(), r, schedule, noise, stage=stage)
        fast = model.simulate_closed_loop(cexp(), r, schedule, noise, stage=stage, method="blocks")
        for key in ("y", "u"):
            assert np.max(np.abs(fast[key] - ref[key])) <= 1e-12 * np.max(np.abs(ref[key]))
    with pytest.raises(model.PlantError, match="method"):
        model.simulate_closed_loop(cexp(), r, schedule, noise, method="euler")
