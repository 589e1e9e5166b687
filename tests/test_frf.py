"""Closed-loop FRF and [No; Do] from simulated closed-loop data against the true plant."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from rcrid_nodes.bag import ExperimentRecord
from rcrid_nodes.controller import cexp
from rcrid_nodes.factorizations import coinner_lcf
from rcrid_nodes.frf import (
    MissingPeriodsError,
    NonFiniteDataError,
    NotIdentifiableError,
    closed_loop_frf,
    coprime_factor_frf,
    true_coprime_factors,
)
from rcrid_nodes.plan import plan_from_dict, plan_signal
from rcrid_nodes.weights import default_weights
from sim_plant.model import NoiseConfig, simulate_closed_loop, true_plant_frf

PLAN = Path(__file__).resolve().parents[1] / "rcrid_nodes" / "config" / "default_plan.yaml"
NO_NOISE = NoiseConfig(measurement_std=0.0, disturbance_std=0.0)


def identification_plan(experiments=None, transient_periods=None):
    d = yaml.safe_load(PLAN.read_text())
    d["experiments"] = experiments or [e for e in d["experiments"]
                                       if e["purpose"] == "identification"]
    if transient_periods is not None:
        for e in d["experiments"]:
            e["transient_periods"] = transient_periods
    return plan_from_dict(d)


def simulate(plan, noise=None, controller=None):
    C = controller if controller is not None else cexp()
    noise = noise if noise is not None else NoiseConfig()
    r = plan_signal(plan)
    out = simulate_closed_loop(C, r, plan.conditions, noise)
    return ExperimentRecord(plan=plan, controller=C, k=np.arange(r.shape[0]), y=out["y"],
                            u=out["u"], r1=r[:, 2:], r2=r[:, :2], source="simulated")


def true_T(f, C_frf):
    """Independent truth: T(Po, C) of eq. (2) from the true plant response."""
    P = true_plant_frf(f)
    S = np.linalg.inv(np.eye(2) + C_frf @ P)
    CI = np.concatenate([C_frf, np.broadcast_to(np.eye(2), (f.size, 2, 2))], axis=2)
    return np.concatenate([P @ S, S], axis=1) @ CI


@pytest.fixture(scope="module")
def noisy():
    return closed_loop_frf(simulate(identification_plan()))


def test_default_plan_groups_two_identification_experiments(noisy):
    assert noisy.experiments == ("id_r1x", "id_r1y")
    assert noisy.condition == "nominal"
    assert noisy.f.size == 1000 and noisy.f[0] == 1.0 and noisy.f[-1] == 1000.0
    assert noisy.dof == 3  # 4 steady-state periods (the transient period is dropped)


def test_frf_within_its_confidence_band_on_default_noise(noisy):
    # Per element the band is |T_hat - T| <= sqrt(F_q(2, 2 dof) var_hat). With a per-element
    # level q = 1 - 0.01/16 (Bonferroni over the 16 elements), all of a line's elements are
    # inside with probability >= 99 %; we require >= 95 % of the 1000 lines (robust against
    # the approximations: leakage of the non-periodic noise, estimated variance).
    err = np.abs(noisy.T - true_T(noisy.f, noisy.controller))
    joint = (err <= noisy.band(1 - 0.01 / 16)).all(axis=(1, 2))
    assert joint.mean() >= 0.95, joint.mean()
    # The band is not inflated: per-element coverage matches the nominal level.
    cover_90 = (err <= noisy.band(0.90)).mean()
    cover_50 = (err <= noisy.band(0.50)).mean()
    assert 0.87 <= cover_90 <= 0.94, cover_90
    assert 0.45 <= cover_50 <= 0.60, cover_50


def test_coprime_factor_frf_within_band(noisy):
    C = cexp()
    w = default_weights()
    lcf = coinner_lcf(C, w)
    cf = coprime_factor_frf(noisy, lcf, w)
    truth = true_coprime_factors(true_plant_frf(noisy.f), noisy.f, lcf, w)
    err = np.abs(cf.NoDo - truth)
    joint = (err <= cf.band(1 - 0.01 / 8)).all(axis=(1, 2))
    assert joint.mean() >= 0.95, joint.mean()
    assert 0.87 <= (err <= cf.band(0.90)).mean() <= 0.94


def test_noise_free_frf_is_exact():
    # The slowest closed-loop pole has a time constant of 0.116 s: with 3 s of transient
    # periods the remaining transient is ~exp(-26), so the steady-state FRF is exact.
    frf = closed_loop_frf(simulate(identification_plan(transient_periods=3), NO_NOISE))
    truth = true_T(frf.f, frf.controller)
    rel = np.abs(frf.T - truth).max(axis=(1, 2)) / np.abs(truth).max(axis=(1, 2))
    assert rel.max() < 1e-8
    assert np.abs(frf.T_var).max() < 1e-20 * np.abs(truth).max() ** 2


def _exp(name, excite, signs, seed=5, periods=2, grid=None, transient_periods=15, **kw):
    e = {"name": name, "purpose": "identification", "condition": "nominal", "excite": excite,
         "signs": signs, "period_samples": 500, "grid": grid or {"type": "all", "f_min": 5.0,
                                                                  "f_max": 1000.0},
         "amplitude": {"type": "flat", "rms": 2.0}, "periods": periods,
         "transient_periods": transient_periods, "seed": seed}
    e.update(kw)
    return e


def test_orthogonal_multisines_and_r2_excitation_noise_free():
    plans = [
        # Hadamard sign patterns on both force channels, shared phases (same seed)
        [_exp("h1", ["r1_x", "r1_y"], [1, 1]), _exp("h2", ["r1_x", "r1_y"], [1, -1])],
        # reference excitation: the effective input is C r2
        [_exp("r2x", ["r2_x"], [1], amplitude={"type": "flat", "rms": 1e-5}),
         _exp("r2y", ["r2_y"], [1], amplitude={"type": "flat", "rms": 1e-5})],
    ]
    for exps in plans:
        frf = closed_loop_frf(simulate(identification_plan(exps), NO_NOISE))
        truth = true_T(frf.f, frf.controller)
        rel = np.abs(frf.T - truth).max(axis=(1, 2)) / np.abs(truth).max(axis=(1, 2))
        assert rel.max() < 1e-7, [e["name"] for e in exps]


def _with(record, **changes):
    d = {k: getattr(record, k) for k in ("plan", "controller", "k", "y", "u", "r1", "r2",
                                        "source")}
    d.update(changes)
    return ExperimentRecord(**d)


def test_bad_input_errors():
    base = simulate(identification_plan([_exp("a", ["r1_x"], [1]), _exp("b", ["r1_y"], [1])]),
                    NO_NOISE)
    # NaN sample inside a steady-state period
    y = np.array(base.y)
    y[7700, 1] = np.nan
    with pytest.raises(NonFiniteDataError, match=r"experiment 'a': signal y is not finite at "
                                                 r"sample k = 7700"):
        closed_loop_frf(_with(base, y=y))
    # record ends before the last period of experiment b
    cut = {s: np.asarray(getattr(base, s))[:15000] for s in ("y", "u", "r1", "r2")}
    with pytest.raises(MissingPeriodsError, match=r"experiment 'b' needs samples up to 16999"):
        closed_loop_frf(_with(base, k=np.arange(15000), **cut))
    # a single steady-state period gives no noise estimate
    one = simulate(identification_plan([_exp("a", ["r1_x"], [1], periods=1),
                                        _exp("b", ["r1_y"], [1], periods=1)]), NO_NOISE)
    with pytest.raises(MissingPeriodsError, match=r"'a' has 1 steady-state period"):
        closed_loop_frf(one)
    # the same sign pattern twice: rank 1 at every line
    same = simulate(identification_plan([_exp("h1", ["r1_x", "r1_y"], [1, 1]),
                                         _exp("h2", ["r1_x", "r1_y"], [1, 1])]), NO_NOISE)
    with pytest.raises(NotIdentifiableError, match=r"\['h1', 'h2'\] has rank < 2 at 200 of 200 "
                                                   r"lines \(5, 10, 15"):
        closed_loop_frf(same)
    # one channel only
    with pytest.raises(NotIdentifiableError, match=r"\['a'\] has rank < 2"):
        closed_loop_frf(base, experiments=["a"])
    # the second experiment misses the upper half of the lines
    half = simulate(identification_plan([
        _exp("a", ["r1_x"], [1]),
        _exp("b", ["r1_y"], [1], grid={"type": "all", "f_min": 5.0, "f_max": 500.0})]), NO_NOISE)
    with pytest.raises(NotIdentifiableError, match=r"at 100 of 200 lines \(505, 510"):
        closed_loop_frf(half)


def test_no_experiment_of_purpose():
    rec = simulate(identification_plan([_exp("a", ["r1_x"], [1]), _exp("b", ["r1_y"], [1])]),
                   NO_NOISE)
    with pytest.raises(NotIdentifiableError, match="no validation experiment"):
        closed_loop_frf(rec, purpose="validation")


def _write_bag(path, record, skip=()):
    from rcrid_nodes.bag import EXPERIMENT_TOPICS, SAMPLE_TOPICS, BagWriter
    from rcrid_nodes.cdr import encode_string, encode_xy_stamped
    from rcrid_nodes.controller import controller_to_json

    topics = {t: v for t, v in EXPERIMENT_TOPICS.items() if t not in skip and t != "/clock"}
    with BagWriter(path, topics) as w:
        w.write("/experiment/plan", 0, encode_string(record.plan.to_json()))
        w.write("/controller/cexp", 0, encode_string(controller_to_json(record.controller)))
        for topic, (_, field) in SAMPLE_TOPICS.items():
            if topic in skip:
                continue
            x = np.asarray(getattr(record, field))
            for k in range(x.shape[0]):
                w.write(topic, k * 400_000, encode_xy_stamped(k, x[k, 0], x[k, 1]))


def test_frf_from_bag_round_trip_and_missing_topic(tmp_path):
    from rcrid_nodes.errors import MissingTopicError
    from rcrid_nodes.frf import frf_from_bag

    rec = simulate(identification_plan([_exp("a", ["r1_x"], [1], transient_periods=1),
                                        _exp("b", ["r1_y"], [1], transient_periods=1)]))
    _write_bag(tmp_path / "full", rec)
    from_bag = frf_from_bag(tmp_path / "full")
    direct = closed_loop_frf(rec)
    np.testing.assert_array_equal(from_bag.T, direct.T)
    _write_bag(tmp_path / "no_u", rec, skip=("/stage/u",))
    with pytest.raises(MissingTopicError, match="/stage/u"):
        frf_from_bag(tmp_path / "no_u")


@pytest.mark.parametrize(("plant", "axes", "dt", "mass", "bandwidth"), [
    ("siso_1khz.yaml", ["x"], 1e-3, 2.0, 20.0),
    ("three_axis_10khz.yaml", ["x", "y", "z"], 1e-4, 10.0, 100.0),
])
def test_noise_free_frf_is_exact_for_n_axes(plant, axes, dt, mass, bandwidth):
    """n = 1 at 1 kHz, n = 3 at 10 kHz: T and [No; Do] equal the truth of eqs. (2), (11).

    20 transient periods: the lightly damped modes decay to rounding before the steady state.
    """
    from rcrid_nodes.lti import freqresp
    from sim_plant.plant_file import load_plant_file

    stage = load_plant_file(Path(__file__).resolve().parents[1] / "examples" / "plants" / plant)
    n = len(axes)
    plan = plan_from_dict({"sample_time": dt, "axes": axes, "period_samples": 400, "experiments": [
        {"name": f"id_{a}", "excite": [f"r1_{a}"], "grid": {"type": "all", "f_max": 0.3 / dt},
         "amplitude": {"type": "flat", "rms": 1.0}, "periods": 2, "transient_periods": 20, "seed": 2}
        for a in axes] + [{"name": "id_r2", "excite": [f"r2_{axes[0]}"], "periods": 2,
                           "grid": {"type": "all", "f_max": 0.3 / dt},
                           "transient_periods": 20, "amplitude": {"type": "flat", "rms": 1e-6}}]})
    C = cexp(mass, bandwidth, n_axes=n, sample_time=dt)
    r = plan_signal(plan)
    out = simulate_closed_loop(C, r, plan.conditions, NO_NOISE, stage=stage)
    rec = ExperimentRecord(plan=plan, controller=C, k=np.arange(r.shape[0]), y=out["y"],
                           u=out["u"], r1=r[:, n:], r2=r[:, :n], source="simulated")
    frf = closed_loop_frf(rec)
    assert frf.T.shape == (frf.f.size, 2 * n, 2 * n) and frf.T_r1_cov.shape[1:] == (2 * n * n,) * 2
    np.testing.assert_allclose(frf.f, np.arange(1, 121) / (400 * dt))
    Cf = freqresp(C, frf.f)
    P = true_plant_frf(frf.f, stage=stage)
    S = np.linalg.inv(np.eye(n) + Cf @ P)
    CI = np.concatenate([Cf, np.broadcast_to(np.eye(n), (frf.f.size, n, n))], axis=2)
    T = np.concatenate([P @ S, S], axis=1) @ CI
    assert np.max(np.abs(frf.T - T)) / np.max(np.abs(T)) < 1e-8
    w = default_weights(n, dt)
    lcf = coinner_lcf(C, w)
    cf = coprime_factor_frf(frf, lcf, w)
    truth = true_coprime_factors(P, frf.f, lcf, w)
    assert cf.NoDo.shape == (frf.f.size, 2 * n, n)
    assert np.max(np.abs(cf.NoDo - truth)) / np.max(np.abs(truth)) < 1e-8
