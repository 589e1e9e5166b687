"""Whole chain for stages other than the 2x2 wafer stage at 2.5 kHz, against the known truth.

For a SISO stage at 1 kHz and a coupled 3x3 stage at 10 kHz (the example plant files
``examples/plants/siso_1khz.yaml`` and ``three_axis_10khz.yaml``): a plan at the plant's
rate and axes (``examples/plans/``, identification + validation on two conditions) ->
``sim_plant`` offline closed loop with ``cexp(n_axes=..., sample_time=...)`` ->
``ExperimentRecord`` -> :func:`rcrid_nodes.pipeline.identify` -> every claim against the
truth on a dense grid refined at every resonance (``tests/zoo_chain.py`` does the same for
the 2x2 zoo):

- ``gamma >= sup_f sigma_max(Du_c)`` of every validated condition ``c`` (the model set
  holds the true plant);
- the identified ``P^`` matches the true plant in the control band;
- ``alpha <= sigma(Po) <= beta`` and ``alpha_ij <= |Po_ij| <= beta_ij`` at every dense
  frequency, against the envelope of the grid interval that holds it.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import yaml

from rcrid_nodes.bag import ExperimentRecord
from rcrid_nodes.controller import cexp, check_stabilizes_nominal
from rcrid_nodes.errors import DimensionMismatchError, SampleTimeMismatchError
from rcrid_nodes.lti import freqresp
from rcrid_nodes.model_set import perturbation_from_plant
from rcrid_nodes.pipeline import PipelineConfig, identify
from rcrid_nodes.plan import load_plan, plan_signal
from rcrid_nodes.plots import FIGURE_FILES
from rcrid_nodes.results import Results
from sim_plant.model import NoiseConfig, simulate_closed_loop, true_plant_frf
from sim_plant.plant_file import load_plant_file
from sim_plant.zoo import closed_loop_poles, dense_frequency_grid, plant_poles

ROOT = Path(__file__).resolve().parents[1]

#: Per stage: plant file, plan, Cexp design (mass, bandwidth), weights and fit order.
CASES = {
    "siso_1khz": {
        "plant": "siso_1khz.yaml", "plan": "siso_1khz_plan.yaml", "mass": 2.0, "bandwidth": 20.0,
        "order": 6,  # 2 rigid-body poles + the 120 Hz and 310 Hz modes
        "weights": {"sample_time": 1e-3, "loop_shaping": {
            "mass_kg": 2.0, "crossover_hz": 30.0, "output_scale": 1.0e5,
            "boost": {"zero_hz": 3.0, "pole_hz": 0.3}, "lead": {"zero_hz": 10.0, "pole_hz": 90.0}}},
    },
    "three_axis_10khz": {
        "plant": "three_axis_10khz.yaml", "plan": "three_axis_10khz_plan.yaml", "mass": 10.0,
        "bandwidth": 100.0,
        "order": 10,  # 6 rigid-body poles + the 650 Hz and 820 Hz modes
        "weights": {"sample_time": 1e-4, "loop_shaping": {
            "mass_kg": [8.0, 10.0, 12.0], "crossover_hz": 150.0, "output_scale": 1.0e5,
            "boost": {"zero_hz": 15.0, "pole_hz": 1.5}, "lead": {"zero_hz": 50.0, "pole_hz": 450.0}}},
    },
}


def _interval_of(f_dense: np.ndarray, f_grid: np.ndarray) -> np.ndarray:
    """Index ``k`` of the grid interval ``[f_k, f_k+1]`` holding each dense frequency."""
    return np.clip(np.searchsorted(f_grid, f_dense, side="right") - 1, 0, f_grid.size - 2)


def _run(name: str, tmp: Path, seed: int = 3):
    case = CASES[name]
    stage = load_plant_file(ROOT / "examples" / "plants" / case["plant"])
    plan = load_plan(ROOT / "examples" / "plans" / case["plan"])
    n, dt = plan.n_axes, plan.sample_time
    assert (plan.axes, dt) == (tuple(stage.axes), stage.sample_time)
    C = cexp(case["mass"], case["bandwidth"], n_axes=n, sample_time=dt)
    check_stabilizes_nominal(C, case["mass"])
    r = plan_signal(plan)
    assert r.shape == (plan.total_samples, 2 * n)
    noise = NoiseConfig(stage.noise.measurement_std, stage.noise.disturbance_std, seed)
    sim = simulate_closed_loop(C, r, plan.conditions, noise, stage=stage)
    record = ExperimentRecord(plan=plan, controller=C, k=np.arange(r.shape[0]), y=sim["y"],
                              u=sim["u"], r1=r[:, n:], r2=r[:, :n], source=name)
    weights = tmp / "weights.yaml"
    weights.write_text(yaml.safe_dump(case["weights"]))
    cfg = PipelineConfig(order=case["order"], weights_file=str(weights), n_bound_frequencies=300,
                         bounds_max_points=2000, n_starts=1, lawson_iterations=4)
    return stage, plan, C, record, cfg, identify([record], cfg)


@pytest.mark.parametrize("name", sorted(CASES))
def test_chain_against_the_truth(name, tmp_path):
    stage, plan, C, record, cfg, res = _run(name, tmp_path)
    s, a = res.summary, res.arrays
    n, dt = plan.n_axes, plan.sample_time
    assert (s["n_axes"], s["axes"], s["sample_time"]) == (n, list(plan.axes), dt)
    P_hat = res.model("P_hat")
    assert (P_hat.ninputs, P_hat.noutputs, float(P_hat.dt)) == (n, n, dt)
    assert s["order"] == CASES[name]["order"]
    # rigid_body_poles defaulted to 2 n: 2 n poles of P^ at z = 1
    assert np.sum(np.abs(np.linalg.eigvals(np.asarray(P_hat.A)) - 1.0) < 1e-6) == 2 * n
    assert a["f_grid"][-1] == pytest.approx(0.5 / dt - 1.0)  # f_bounds_max: Nyquist - 1 Hz

    factors = [res.model(k) for k in ("N_hat", "D_hat", "Nc", "Dc")]
    conditions = plan.conditions_to_validate()
    assert set(conditions) == {"nominal", "shifted"}
    poles = np.concatenate(
        [plant_poles(stage, c) for c in conditions]
        + [closed_loop_poles(stage, c, C) for c in conditions]
        + [np.linalg.eigvals(np.asarray(x.A)) for x in factors])
    f_dense = dense_frequency_grid(poles, n_base=20_000, f_min=0.5, sample_time=dt)
    F = [freqresp(x, f_dense) for x in factors]
    gamma = float(s["gamma"])

    # 1. the model set holds the true plant of every validated condition
    true_sup = 0.0
    for cond in conditions:
        Po = true_plant_frf(f_dense, cond, stage=stage)
        Du = perturbation_from_plant(Po, *F)
        true_sup = max(true_sup, float(np.linalg.svd(Du, compute_uv=False)[:, 0].max()))
    assert 0.0 < true_sup <= gamma, (true_sup, gamma)
    assert gamma < 1.0  # and the set is informative (a contraction of the coprime factors)
    assert s["gamma_guaranteed"] and not s["warnings"], s["warnings"]  # the lines resolve Du

    # 2. P^ close to the true nominal plant in the control band (0.2 .. 2 x bandwidth)
    bw = CASES[name]["bandwidth"]
    fb = np.geomspace(0.2 * bw, 2.0 * bw, 200)
    Po = true_plant_frf(fb, "nominal", stage=stage)
    err = np.linalg.norm(freqresp(P_hat, fb) - Po, 2, axis=(1, 2)) / np.linalg.norm(Po, 2, axis=(1, 2))
    assert float(err.max()) < 0.05, float(err.max())

    # 3. gain bounds hold for the true plants at every dense frequency (interval envelopes)
    f_grid = a["f_grid"]
    inside = (f_dense >= f_grid[0]) & (f_dense <= f_grid[-1])
    k = _interval_of(f_dense[inside], f_grid)
    for cond in conditions:
        Po = true_plant_frf(f_dense[inside], cond, stage=stage)
        sv = np.linalg.svd(Po, compute_uv=False)
        mag = np.abs(Po)
        # no slack: the bounds are guaranteed to the last digit (the truth is at most 0.95
        # of the upper envelopes and the lower ones at most 0.92 of the truth here)
        assert np.all(sv[:, 0] <= a["beta_sv_env"][k]), cond
        assert np.all(sv[:, -1] >= a["alpha_sv_env"][k]), cond
        assert np.all(mag <= a["beta_elem_env"][k]), cond
        assert np.all(mag >= a["alpha_elem_env"][k]), cond
    # beta is finite over the control band: the bounds say something there
    cb = (f_grid >= 0.5 * bw) & (f_grid <= bw)
    assert np.all(np.isfinite(a["beta_sv"][cb]))

    # 4. results folder and figures for n axes; the models come back at the data's dt
    out = tmp_path / "results"
    res.save(out, plots=True)
    back = Results.load(out)
    assert (back.summary["n_axes"], back.summary["sample_time"]) == (n, dt)
    P_back = back.model("P_hat")
    assert float(P_back.dt) == dt
    np.testing.assert_array_equal(np.asarray(P_back.A), np.asarray(P_hat.A))
    assert all((out / f).stat().st_size > 10_000 for f in FIGURE_FILES.values())


def test_mismatched_sample_time_and_axes_are_refused(tmp_path):
    """A controller at another rate or size than the plan: named errors with both values."""
    plan = load_plan(ROOT / "examples" / "plans" / "siso_1khz_plan.yaml")
    r = plan_signal(plan)
    z = np.zeros((r.shape[0], 1))

    def record(C):
        return ExperimentRecord(plan=plan, controller=C, k=np.arange(r.shape[0]), y=z, u=z,
                                r1=r[:, 1:], r2=r[:, :1], source="siso")

    with pytest.raises(SampleTimeMismatchError, match=r"the controller of siso has 0.0004 s "
                       r"\(2500 Hz\), the plan of siso has 0.001 s \(1000 Hz\)"):
        identify([record(cexp(2.0, 20.0, n_axes=1))])
    with pytest.raises(DimensionMismatchError, match="numbers of axes disagree: plan 1, controller 2"):
        identify([record(cexp(2.0, 20.0, sample_time=1e-3))])
    weights = tmp_path / "w.yaml"
    weights.write_text(yaml.safe_dump({"sample_time": 4e-4, "loop_shaping": {"mass_kg": 2.0}}))
    with pytest.raises(SampleTimeMismatchError, match=r"the weights has 0.0004 s \(2500 Hz\), "
                       r"the data has 0.001 s \(1000 Hz\)"):
        identify([record(cexp(2.0, 20.0, n_axes=1, sample_time=1e-3))],
                 PipelineConfig(weights_file=str(weights), order=6))


def test_designed_validation_keeps_rate_and_axes(tmp_path):
    """rcrid design-validation on the SISO 1 kHz data: a plan at 1 kHz on axis x that resolves
    the 120 Hz mode (truth: 2 zeta f = 2.4 Hz half-power bandwidth; lines_per_bandwidth 4)."""
    from rcrid_nodes.cli.design_validation import design_from_records
    from rcrid_nodes.plan import plan_from_dict
    from rcrid_nodes.validation_design import DesignOptions

    stage, plan, C, record, cfg, _ = _run("siso_1khz", tmp_path)
    ident = dataclasses.replace(record, plan=dataclasses.replace(
        plan, experiments=plan.by_purpose("identification")))
    _, design, d = design_from_records([ident], None, cfg, DesignOptions(), "designed")
    designed = plan_from_dict(d)
    assert (designed.sample_time, designed.axes) == (1e-3, ("x",))
    assert {e.condition for e in designed.experiments} == {"nominal", "shifted"}
    assert all(e.excite == ("r1_x",) for e in designed.experiments)
    near = [r for r in design.resonances if abs(r.f_hz - 120.0) < 5.0]
    assert near and design.line_spacing_hz <= min(r.bandwidth_hz for r in near) / 4 + 1e-12
    lines_hz = designed.experiments[0].frequencies
    assert lines_hz.max() < 500.0
    assert np.min(np.diff(lines_hz[(lines_hz > 115) & (lines_hz < 125)])) <= 2.4 / 4


def test_headline_is_the_typed_summary(tmp_path):
    """Results.headline: the summary's headline numbers, typed; a broken summary is named."""
    from rcrid_nodes.results import Headline, ResultsFormatError

    _, plan, C, _, _, res = _run("siso_1khz", tmp_path)
    h = res.headline
    s = res.summary
    assert (h.plan, h.sample_time, h.axes, h.n_axes) == (plan.name, plan.sample_time, plan.axes, 1)
    assert (h.gamma, h.J_nominal, h.J_bound, h.J_wc) == (s["gamma"], s["J_nominal"], s["J_bound"],
                                                       s["J_wc"])
    assert h.order == s["order"] and h.warnings == tuple(s["warnings"])
    assert h.gamma_guaranteed is s["gamma_guaranteed"] and h.informative is s["informative"]
    # the Theorem 6 bound is above the nominal criterion by gamma at least
    assert h.J_bound >= h.J_nominal + h.gamma
    # saved and loaded: the same headline
    res.save(tmp_path / "out", plots=False)
    assert Results.load(tmp_path / "out").headline == h
    for broken, match in ((dict(s, gamma="0.9"), "'gamma' has type str"),
                          (dict(s, informative=1), "'informative' has type int"),
                          ({k: v for k, v in s.items() if k != "J_wc"}, "lacks 'J_wc'")):
        with pytest.raises(ResultsFormatError, match=match):
            Headline.from_summary(broken)


def test_pipeline_at_20_khz_holds_the_truth_and_says_what_it_does_not_cover():
    """20 kHz (the top of the issue's range): the wafer stage at Ts = 50 us, validation lines
    only up to 1.5 kHz of the 10 kHz Nyquist band. gamma still holds the true plant's
    ``sup sigma(Du)`` on the dense axis, and the result says it is not guaranteed, naming
    the uncovered range."""
    ts, period = 5e-5, 20_000  # 1 Hz lines
    from sim_plant.model import WAFER_STAGE

    stage = dataclasses.replace(WAFER_STAGE, sample_time=ts)

    def exp(purpose: str, ch: str, seed: int, grid: dict) -> dict:
        return {"name": f"{purpose[:3]}_{ch}", "purpose": purpose, "condition": "nominal",
                "excite": [ch], "grid": grid, "amplitude": {"type": "flat", "rms": 2.0},
                "periods": 3, "transient_periods": 1, "seed": seed}

    from rcrid_nodes.plan import plan_from_dict

    plan = plan_from_dict({"name": "p20", "sample_time": ts, "period_samples": period,
                           "experiments": [
                               *(exp("identification", c, 1, {"type": "log", "f_min": 1.0,
                                                              "f_max": 2000.0, "n": 600})
                                 for c in ("r1_x", "r1_y")),
                               *(exp("validation", c, 2, {"type": "all", "f_min": 1.0,
                                                          "f_max": 1500.0})
                                 for c in ("r1_x", "r1_y"))]})
    C = cexp(sample_time=ts)
    r = plan_signal(plan)
    sim = simulate_closed_loop(C, r, plan.conditions, NoiseConfig(seed=1), stage=stage)
    record = ExperimentRecord(plan=plan, controller=C, k=np.arange(r.shape[0]), y=sim["y"],
                              u=sim["u"], r1=r[:, 2:], r2=r[:, :2], source="p20")
    res = identify([record], PipelineConfig(n_bound_frequencies=500, bounds_max_points=4000))
    s = res.summary
    assert s["sample_time"] == ts and res.model("P_hat").dt == ts
    f = np.geomspace(0.5, 0.5 / ts * 0.999, 40_000)
    F = [freqresp(res.model(k), f) for k in ("N_hat", "D_hat", "Nc", "Dc")]
    Du = perturbation_from_plant(true_plant_frf(f, "nominal", stage=stage), *F)
    true_sup = float(np.linalg.svd(Du, compute_uv=False)[:, 0].max())
    assert 0.0 < true_sup <= s["gamma"], (true_sup, s["gamma"])
    assert not s["gamma_guaranteed"]
    assert any(w.startswith("validation_range") and "10000 Hz" in w for w in s["warnings"])
