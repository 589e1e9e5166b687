"""Robust controller synthesis on the identified set (issue 13): LFT, certificates, D-K.

One session-scoped synthesis on the default demo data (the default plan in closed loop with
Cexp on the simulated wafer stage, noise seed 7, identified offline), checked against the
truth of ``sim_plant``: the true plants of every operating condition and of the zoo.
"""

from __future__ import annotations

import json
import warnings

import control
import numpy as np
import pytest
from conftest import simulated_record

from rcrid_nodes.controller import load_controller
from rcrid_nodes.experiment import config_path
from rcrid_nodes.lti import freqresp
from rcrid_nodes.model_set import perturbation_from_plant
from rcrid_nodes.performance import _weighted_closed_loop, criterion, performance_lft
from rcrid_nodes.pipeline import PipelineConfig, identify
from rcrid_nodes.plan import load_plan
from rcrid_nodes.synthesis import (
    SynthesisInputError,
    SynthesisProblem,
    bilinear_c2d,
    bilinear_d2c,
    certify,
    generalized_plant,
    hinf_enclosure,
    lower_lft,
    save_synthesis,
    synthesize,
    uncertain_closed_loop,
)
from sim_plant.model import CONDITIONS, NoiseConfig, true_plant, true_plant_frf
from sim_plant.zoo import ZOO, closed_loop_poles


@pytest.fixture(scope="session")
def demo(tmp_path_factory):
    """Default demo results folder, its problem and one synthesis (about 1-2 min)."""
    record = simulated_record(load_plan(config_path("default_plan.yaml")), NoiseConfig(seed=7),
                              source="demo")
    res = identify([record], PipelineConfig.from_yaml(config_path("pipeline.yaml")))
    out = tmp_path_factory.mktemp("synthesis") / "results"
    res.save(out, plots=False)
    problem = SynthesisProblem.from_results(out)
    seen = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # SLICOT order warnings of the balanced truncations
        result = synthesize(problem, max_iterations=4, progress=lambda *a: seen.append(a))
    return {"dir": out, "results": res, "problem": problem, "result": result, "progress": seen}


def _grid(problem: SynthesisProblem) -> np.ndarray:
    return np.geomspace(0.5, 0.49 / problem.dt, 3000)


def test_lft_of_cexp_is_eq16(demo):
    """For C = Cexp, E = 0 and H is the LFT (16) of rcrid_nodes.performance."""
    pr = demo["problem"]
    f = _grid(pr)
    a = uncertain_closed_loop(pr, pr.C_exp, f)
    b = performance_lft(pr.N_hat, pr.D_hat, pr.Nc, pr.Dc, pr.C_exp, pr.weights, f)
    for k in ("h12", "h21", "h22"):
        x, y = getattr(a, k), getattr(b, k)
        assert np.max(np.abs(x - y)) <= 1e-9 * np.max(np.abs(y)), k
    assert np.max(np.abs(a.h11)) < 1e-9


def test_lft_is_the_closed_loop_of_every_true_plant(demo):
    """Fu(H, Du) = W T(Po, C_new) V for the Du of each true plant; Fl(G, C) = H."""
    pr, C = demo["problem"], demo["result"].controller
    f = _grid(pr)[::10]
    lft = uncertain_closed_loop(pr, C, f)
    F = [freqresp(x, f) for x in (pr.N_hat, pr.D_hat, pr.Nc, pr.Dc)]
    w = pr.weights
    Wf = [freqresp(getattr(w, k), f) for k in ("Wy", "Wu", "V2", "V1")]
    for cond in CONDITIONS:
        Po = true_plant_frf(f, cond)
        direct = _weighted_closed_loop(Po, freqresp(C, f), *Wf)
        via = lft.evaluate(perturbation_from_plant(Po, *F))
        assert np.max(np.abs(via - direct)) <= 1e-8 * np.max(np.abs(direct)), cond
    n = pr.n_axes
    H = freqresp(lower_lft(generalized_plant(pr), C, n, n), f)
    M = np.concatenate([np.concatenate([lft.h11, lft.h12], 2),
                        np.concatenate([lft.h21, lft.h22], 2)], 1)
    assert np.max(np.abs(H - M)) <= 1e-8 * np.max(np.abs(M))


def test_synthesis_beats_cexp_with_certificates(demo):
    res = demo["result"]
    new, old = res.certificate, res.certificate_exp
    assert res.improved
    assert new.nominal_stable and new.robustly_stable and new.rs_margin < 1.0
    assert new.j_wc_upper < old.j_wc_upper
    assert 0 < new.j_wc_lower <= new.j_wc_upper * (1 + 1e-12)
    assert new.j_nominal <= new.j_wc_lower * (1 + 1e-9)
    # Cexp: J_WC as the pipeline computed it, E = 0 so H11 = 0
    assert old.j_wc_upper == pytest.approx(demo["results"].summary["J_wc"], rel=1e-9)
    assert old.rs_margin < 1e-6
    # one progress line per iteration, J_WC of the kept controller the best one seen
    assert [p[0] for p in demo["progress"]] == [it["iteration"] for it in res.iterations]
    assert res.reduction["j_wc_reduced"] <= res.reduction["j_wc_full"] * 1.01 + 1e-12
    assert res.controller.nstates == res.reduction["order"]


def test_new_controller_on_the_true_plants(demo):
    """C_new stabilizes every condition of sim_plant; J(Po, C_new) <= J_WC where Po is in the set."""
    pr, res = demo["problem"], demo["result"]
    C = res.controller
    f = np.geomspace(0.1, 0.4995 / pr.dt, 20_000)
    F = [freqresp(x, f) for x in (pr.N_hat, pr.D_hat, pr.Nc, pr.Dc)]
    inside = 0
    for cond in CONDITIONS:
        assert np.max(np.abs(closed_loop_poles_wafer(cond, C))) < 1.0, cond
        du = perturbation_from_plant(true_plant_frf(f, cond), *F)
        if np.max(np.linalg.svd(du, compute_uv=False)[:, 0]) <= pr.gamma:
            inside += 1
            J = criterion(true_plant(cond), C, pr.weights).value
            assert J <= res.certificate.j_wc_upper * (1 + 1e-9), (cond, J)
    assert inside >= 1


def closed_loop_poles_wafer(cond: str, C: control.StateSpace) -> np.ndarray:
    from sim_plant.model import WAFER_STAGE

    return closed_loop_poles(WAFER_STAGE, cond, C)


def test_new_controller_stabilizes_the_zoo(demo):
    """Every plant of the zoo, every operating condition: C_new stabilizes it; where the
    zoo plant lies in this set, its J is below the certified J_WC."""
    pr, C = demo["problem"], demo["result"].controller
    f = np.geomspace(0.1, 0.4995 / pr.dt, 4000)
    F = [freqresp(x, f) for x in (pr.N_hat, pr.D_hat, pr.Nc, pr.Dc)]
    for v in ZOO:
        for cond in v.stage.condition_names:
            rho = np.max(np.abs(closed_loop_poles(v.stage, cond, C)))
            assert rho < 1.0, (v.name, cond, rho)
            du = perturbation_from_plant(true_plant_frf(f, cond, stage=v.stage), *F)
            if np.max(np.linalg.svd(du, compute_uv=False)[:, 0]) <= pr.gamma:
                J = criterion(true_plant(cond, stage=v.stage), C, pr.weights, f_hz=f).value
                assert J <= demo["result"].certificate.j_wc_upper * (1 + 1e-9), (v.name, cond)


def test_saved_controller_loads_and_carries_certificates(demo, tmp_path):
    res = demo["result"]
    path = tmp_path / "controller.json"
    save_synthesis(res, path, source=str(demo["dir"]))
    K = load_controller(path)
    assert np.array_equal(np.asarray(K.A), np.asarray(res.controller.A))
    doc = json.loads(path.read_text())
    syn = doc["synthesis"]
    assert syn["certificate"]["j_wc_upper"] == res.certificate.j_wc_upper
    assert syn["certificate_exp"]["j_wc_upper"] == res.certificate_exp.j_wc_upper
    assert syn["source"] == str(demo["dir"]) and len(syn["iterations"]) == len(res.iterations)
    # and the certificate recomputed from the file is the same
    assert certify(demo["problem"], K).j_wc_upper == pytest.approx(res.certificate.j_wc_upper,
                                                                    rel=1e-12)


def test_from_results_checks_the_weights(demo, tmp_path):
    from rcrid_nodes.weights import DEFAULT_LOOP_SHAPING

    with pytest.raises(SynthesisInputError, match="not a usable results folder"):
        SynthesisProblem.from_results(tmp_path)
    other = dict(DEFAULT_LOOP_SHAPING, crossover_hz=60.0)
    wf = tmp_path / "weights.yaml"
    import yaml

    wf.write_text(yaml.safe_dump({"loop_shaping": other}))
    with pytest.raises(SynthesisInputError, match="not inner"):
        SynthesisProblem.from_results(demo["dir"], weights_file=wf)


def test_hinf_enclosure_and_bilinear_transform():
    """The enclosure is above the norm on a dense grid and tight; the bilinear transform keeps
    the response at the mapped frequencies."""
    rng = np.random.default_rng(3)
    A = rng.normal(size=(6, 6))
    A = 0.97 * A / np.max(np.abs(np.linalg.eigvals(A)))
    G = control.ss(A, rng.normal(size=(6, 2)), rng.normal(size=(2, 6)), rng.normal(size=(2, 2)),
                   1e-3)
    f = np.linspace(0, 499.9, 200_001)
    peak = np.max(np.linalg.svd(freqresp(G, f), compute_uv=False)[:, 0])
    upper, _ = hinf_enclosure(G, np.geomspace(1, 499, 200))
    assert peak <= upper <= 1.002 * peak
    Gc = bilinear_d2c(G)
    w = np.tan(np.pi * f[1::5000] * 1e-3)
    resp_c = np.array([Gc(1j * x) for x in w])
    assert np.allclose(resp_c, freqresp(G, f[1::5000]), rtol=1e-9, atol=1e-12)
    back = bilinear_c2d(Gc, 1e-3)
    assert np.allclose(freqresp(back, f[::5000]), freqresp(G, f[::5000]), rtol=1e-9)


def test_cli_errors_are_named(tmp_path, capsys):
    from rcrid_nodes.cli.main import main

    assert main(["synthesize", str(tmp_path), "-o", str(tmp_path / "c.json")]) == 1
    assert "SynthesisInputError" in capsys.readouterr().err
    assert main(["synthesize", str(tmp_path), "-o", str(tmp_path / "c.yaml")]) == 2
    assert "ParameterError" in capsys.readouterr().err
