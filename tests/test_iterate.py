"""The identify/design loop's table and the synthesis plots, on real identification data.

The data: the short plan in closed loop with Cexp on sim_plant's wafer stage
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
from rcrid_nodes.cli.iterate import RoundRow, format_table, rises, round_row, write_table
from rcrid_nodes.experiment import config_path
from rcrid_nodes.lti import freqresp
from rcrid_nodes.model_set import model_from_perturbation
from rcrid_nodes.performance import performance_lft
from rcrid_nodes.pipeline import identify
from rcrid_nodes.plan import load_plan
from rcrid_nodes.synthesis_plots import sensitivity_bounds, sensitivity_lft, write_synthesis_figures
from rcrid_nodes.weights import default_weights
from sim_plant.model import true_plant_frf


@pytest.fixture(scope="module")
def short_set():
    """The short plan with Cexp on the simulated stage, identified."""
    record = simulated_record(load_plan(config_path("short_plan.yaml")), source="short-sim")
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
