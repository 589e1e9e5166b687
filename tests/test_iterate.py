"""The identify/design loop's table and the synthesis plots, on real identification data.

The data: the short plan (with 6 identification periods) in closed loop with Cexp on sim_plant's wafer stage
(``simulate_closed_loop``, the samples the rig records), identified by
:func:`rcrid_nodes.pipeline.identify`. The full ``rcrid iterate --rounds 3`` on the rig
runs in ``make bench`` (bench/bench_iterate.py): minutes, not a unit test.

- the sensitivity LFT over the set is the sensitivity ``(I + P(Du) C)^-1`` of the set's
  plants ``P(Du) = (N^ + Dc Du)(D^ - Nc Du)^-1`` (13) (defining property), and its bounds
  hold the true plant's sensitivity;
- the table row carries the identification's, the measurement's and the certificate's
  numbers; a rise of J_WC is reported with its reason.
"""

from __future__ import annotations

import json
import types
from pathlib import Path

import numpy as np
import pytest
from conftest import simulated_record

from rcrid_nodes.achieved import achieved_performance
from rcrid_nodes.cli.iterate import RoundRow, format_table, identify_and_design, rises, write_table
from rcrid_nodes.experiment import config_path
from rcrid_nodes.lti import freqresp
from rcrid_nodes.model_set import model_from_perturbation
from rcrid_nodes.performance import performance_lft
from rcrid_nodes.pipeline import identify
from rcrid_nodes.synthesis_plots import sensitivity_bounds, sensitivity_lft, write_synthesis_figures
from rcrid_nodes.weights import default_weights
from sim_plant.model import true_plant_frf


def lean_plan():
    """The short plan with 6 steady periods of identification (5 degrees of freedom for the noise)."""
    import yaml

    from rcrid_nodes.plan import plan_from_dict

    d = yaml.safe_load(config_path("short_plan.yaml").read_text())
    for e in d["experiments"]:
        if e["purpose"] == "identification":
            e["periods"] = 6
    return plan_from_dict(d)


@pytest.fixture(scope="module")
def short_set():
    """The lean plan with Cexp on the simulated stage, identified."""
    record = simulated_record(lean_plan(), source="short-sim")
    results = identify([record])
    models = {n: results.model(n) for n in ("N_hat", "D_hat", "Nc", "Dc", "Cexp")}
    return types.SimpleNamespace(record=record, results=results, weights=default_weights(), **models)


def _wlft(s, f):
    return performance_lft(s.N_hat, s.D_hat, s.Nc, s.Dc, s.Cexp, s.weights, f)


def test_sensitivity_lft_is_the_sensitivity_of_the_sets_plants(short_set) -> None:
    s = short_set
    f = np.geomspace(1.0, 1200.0, 40)
    lft = sensitivity_lft(_wlft(s, f), s.weights)
    C = freqresp(s.Cexp, f)
    gamma = s.results.summary["gamma"]
    rng = np.random.default_rng(3)
    for scale in (0.0, 0.5, 1.0):
        du = rng.standard_normal((f.size, 2, 2)) + 1j * rng.standard_normal((f.size, 2, 2))
        du *= scale * gamma / np.linalg.norm(du, 2, axis=(1, 2))[:, None, None]
        P = model_from_perturbation(du, *(freqresp(getattr(s, n), f) for n in ("N_hat", "D_hat", "Nc", "Dc")))
        want = np.linalg.inv(np.eye(2) + P @ C)
        np.testing.assert_allclose(lft.evaluate(du), want, rtol=1e-8, atol=1e-10)


def test_sensitivity_bounds_hold_the_true_plant(short_set) -> None:
    s = short_set
    f = np.geomspace(0.5, 1249.0, 300)
    b = sensitivity_bounds(_wlft(s, f), s.weights, s.results.summary["gamma"])
    S = np.linalg.inv(np.eye(2) + true_plant_frf(f) @ freqresp(s.Cexp, f))
    sv = np.linalg.svd(S, compute_uv=False)
    assert np.all(sv[:, 0] <= b["beta"] * (1 + 1e-9))
    assert np.all(sv[:, -1] >= b["alpha"] * (1 - 1e-9))
    assert np.all(b["nominal"][:, 0] <= b["beta"] * (1 + 1e-9))
    # informative where the set is tight (the crossover region): beta within 6 dB of nominal
    band = (f > 20) & (f < 100)
    assert np.all(b["beta"][band] < 2.0 * b["nominal"][band, 0])


def test_synthesis_figures_are_written(short_set, tmp_path: Path) -> None:
    s = short_set
    problem = types.SimpleNamespace(weights=s.weights, gamma=s.results.summary["gamma"], dt=4e-4)
    paths = write_synthesis_figures(problem, {"Cexp": s.Cexp}, tmp_path,
                                    closed_loop=lambda p, C, f: _wlft(s, f))
    for p in paths.values():
        assert p.is_file() and p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def _row(k: int, gamma: float, jn: float, jwc: float, measured: float = 9.0) -> RoundRow:
    return RoundRow(round=k, experimental_controller="Cexp" if k == 1 else f"C_{k - 1}",
                    controller_states=8, j_nominal=jn, gamma=gamma, j_wc_experimental=jn + gamma,
                    j_wc_upper=jwc, j_wc_lower=jwc - 0.01, robustly_stable=True,
                    measured_j=measured, measured_lower=measured - 0.1, measured_upper=measured + 0.1)


def test_a_rise_of_j_wc_is_reported_with_its_reason() -> None:
    assert rises([_row(1, 0.9, 10.0, 8.0), _row(2, 0.7, 7.5, 7.9)]) == []
    notes = rises([_row(1, 0.9, 10.0, 8.0), _row(2, 1.2, 7.5, 8.4)])
    assert len(notes) == 1 and notes[0].startswith("round 2: J_WC rose 8 -> 8.4")
    assert "gamma 0.9 -> 1.2" in notes[0]
    notes = rises([_row(1, 0.9, 10.0, 8.0), _row(2, 0.8, 7.5, 8.4, measured=8.5)])
    assert "round 1's set did not hold the plant" in notes[0]


def test_two_rounds_on_real_data(short_set, tmp_path: Path) -> None:
    """Two rounds of the loop after their experiments (simulated lean-plan runs).

    Round 1 identifies around Cexp and synthesizes C_1 (one D-K iteration, reduced);
    round 2 runs C_1 (the experiment's controller: the set is built around the factors of
    a high-order synthesized controller), identifies, and keeps C_1 as its design (so
    the round's certificate of C_1 must agree with the identification's own J_WC of its
    experimental controller: two independent computations). The table carries the
    identification's, the measurement's and the certificate's numbers; the measured and
    the true J(Po, C_1) lie below the J_WC round 1 certified for C_1.
    """
    import argparse

    from rcrid_nodes.cli.iterate import _synthesis_design
    from rcrid_nodes.controller import load_controller, save_controller
    from rcrid_nodes.performance import criterion
    from rcrid_nodes.synthesis import certify
    from sim_plant.model import true_plant

    def keep(problem, path):  # round 2: keep the experimental controller, certified anew
        save_controller(problem.C_exp, path, name="C_1 kept")
        return certify(problem, problem.C_exp).to_dict()

    designs = [_synthesis_design(argparse.Namespace(max_iterations=1, order=None)), keep]
    plan = lean_plan()
    rows, name, record, controllers = [], "Cexp", short_set.record, []
    for k in (1, 2):
        rdir = tmp_path / f"round-{k}"
        rdir.mkdir()
        row, cfile = identify_and_design(k, record, name, rdir, design=designs[k - 1], plots=False)
        rows.append(row)
        name = f"C_{k}"
        controllers.append(load_controller(cfile))
        record = simulated_record(plan, controller=controllers[-1], source=f"round-{k + 1}")
    r1, r2 = rows
    s1 = short_set.results.summary
    assert (r1.j_nominal, r1.gamma, r1.j_wc_experimental) == (s1["J_nominal"], s1["gamma"], s1["J_wc"])
    assert r1.controller_states == 8 and r2.experimental_controller == "C_1"
    assert r2.controller_states == controllers[0].nstates > 8
    a1 = achieved_performance(short_set.record, short_set.weights)
    assert (r1.measured_j, r1.measured_lower, r1.measured_upper) == (a1.j_measured, a1.lower, a1.upper)
    assert r1.robustly_stable and r1.j_wc_upper < r1.j_wc_experimental  # C_1 beats Cexp on set 1
    # round 2 ran C_1: its measured J and the true J(Po, C_1) are below J_WC(C_1) of round 1
    for cond in ("nominal", "x_far", "corner"):
        j_true = criterion(true_plant(cond), controllers[0], short_set.weights).value
        assert j_true <= r1.j_wc_upper, (cond, j_true, r1)
    assert r2.measured_lower <= r1.j_wc_upper, (r2, r1)
    # certify (LFT for any C) and the pipeline's J_WC (eq. (16)) agree for the set's own C
    assert abs(r2.j_wc_upper - r2.j_wc_experimental) <= 1e-3 * r2.j_wc_experimental, r2
    paths = write_table(rows, tmp_path)
    doc = json.loads(paths["json"].read_text())
    assert [d["j_wc_upper"] for d in doc["rounds"]] == [r1.j_wc_upper, r2.j_wc_upper]
    assert doc["j_wc_non_increasing"] == (r2.j_wc_upper <= r1.j_wc_upper * (1 + 1e-6))
    assert doc["j_wc_non_increasing"] == (rises(rows) == [])
    text = paths["txt"].read_text()
    assert text.splitlines()[2].startswith("2  ") and "C_1" in text
    assert paths["png"].is_file()
    assert format_table(rows, rises(rows)) in text
