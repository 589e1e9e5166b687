"""Achieved performance J(Po, C) from a rig run with C, against sim_plant's true plant.

The rig (plant, controller, excitation and recorder as separate node processes over
loopback DDS) runs a lean identification plan (2 Hz lines from 2 Hz, where J of the stage
peaks) with Cexp and with a controller of ``rcrid synthesize``
(``tests/data/synthesized_controller.json``: 16 states, full matrices, synthesized on the
default demo results; the file holds its certificate), each through the controller node.
The measured ``max_k sigma_max(W T^ V)`` must lie within its confidence interval of the
truth ``max_k sigma_max(W T(Po, C) V)`` computed from ``sim_plant.model.true_plant_frf`` at
the same lines, the interval must be informative (a few % wide), and the controllers must
be told apart. The synthesized controller's true J(Po, C) (every operating condition) and
the measured one lie below its certified J_WC.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml
from conftest import _claim_domain, _release_domain

from rcrid_nodes.achieved import AchievedPerformanceError, achieved_performance
from rcrid_nodes.bag import read_bag
from rcrid_nodes.controller import cexp, load_controller, save_controller
from rcrid_nodes.experiment import run_experiment
from rcrid_nodes.lti import freqresp
from rcrid_nodes.performance import _weighted_closed_loop, criterion
from rcrid_nodes.weights import default_weights
from sim_plant.model import true_plant, true_plant_frf


def lean_plan(period: int = 1250, periods: int = 6) -> dict:
    """Two identification experiments (one per force channel), 2 Hz lines 2-1000 Hz."""
    def exp(ch: str) -> dict:
        return {"name": f"id_{ch}", "purpose": "identification", "condition": "nominal",
                "excite": [ch], "signs": [1], "grid": {"type": "all", "f_min": 2.0, "f_max": 1000.0},
                "amplitude": {"type": "flat", "rms": 2.0}, "periods": periods,
                "transient_periods": 1, "seed": 1}
    return {"name": "achieved", "sample_time": 0.0004, "period_samples": period,
            "experiments": [exp("r1_x"), exp("r1_y")]}


def truth_at_lines(C, weights, f_hz: np.ndarray) -> np.ndarray:
    """``sigma_max(W T(Po, C) V)`` of the true nominal plant at ``f_hz`` (independent truth)."""
    G = _weighted_closed_loop(true_plant_frf(f_hz), freqresp(C, f_hz),
                              *(freqresp(getattr(weights, n), f_hz) for n in ("Wy", "Wu", "V2", "V1")))
    return np.linalg.svd(G, compute_uv=False)[:, 0]


SYNTHESIZED = Path(__file__).parent / "data" / "synthesized_controller.json"
CONTROLLERS = {"Cexp": None, "C_new": load_controller(SYNTHESIZED)}


@pytest.fixture(scope="module")
def rig_records(tmp_path_factory: pytest.TempPathFactory) -> dict:
    """One rig run of the lean plan per controller."""
    tmp = tmp_path_factory.mktemp("achieved")
    plan = tmp / "plan.yaml"
    plan.write_text(yaml.safe_dump(lean_plan()))
    out = {}
    domain, lock = _claim_domain()
    try:
        for name, C in CONTROLLERS.items():
            cfile = None
            if C is not None:
                cfile = tmp / f"{name}.json"
                save_controller(C, cfile, name=name)
            run = run_experiment(plan, tmp / "bags" / name, domain_id=domain, stall_timeout=10.0,
                                 controller_file=cfile)
            assert run.ok, run.error
            out[name] = read_bag(run.bag_dir)
    finally:
        _release_domain(domain, lock)
    return out


@pytest.mark.parametrize("name", list(CONTROLLERS))
def test_measured_j_within_confidence_of_truth(rig_records: dict, name: str) -> None:
    rec = rig_records[name]
    C = CONTROLLERS[name] or cexp()
    w = default_weights()
    a = achieved_performance(rec, w, C, confidence=0.95)
    truth = truth_at_lines(C, w, a.f_hz)
    # the truth at the lines is inside the interval, at every line and for the maximum
    assert np.all(np.abs(a.sigma - truth) <= a.radius), np.max(np.abs(a.sigma - truth) / a.radius)
    assert a.contains(float(truth.max())), (a.describe(), truth.max())
    # informative: the interval is a few % of J, not vacuous
    assert a.half_width < 0.1 * a.j_measured, a.describe()
    # the supremum between the lines is at least the value at the lines (it is not measured)
    j_sup = criterion(true_plant(), C, w).value
    assert j_sup >= truth.max() - 1e-9 and j_sup >= a.lower
    # 2 Hz lines from 2 Hz catch the peak near 2 Hz to within 1 %
    assert j_sup <= 1.01 * a.upper, (j_sup, a.describe())


def test_synthesized_controller_is_below_its_certified_j_wc(rig_records: dict) -> None:
    """True J(Po, C_new) on every operating condition and the measured one <= certified J_WC."""
    from rcrid_nodes.cli.evaluate import evaluate

    C = CONTROLLERS["C_new"]
    assert C.nstates == 16
    ev = evaluate(rig_records["C_new"].source, SYNTHESIZED, record=rig_records["C_new"])
    jwc = ev["j_wc_upper"]
    w = default_weights()
    for cond in ("nominal", "x_far", "corner"):
        assert criterion(true_plant(cond), C, w).value <= jwc, cond
    assert ev["consistent"] and ev["measured"]["lower"] <= jwc
    assert ev["measured"]["j_measured"] < 0.5 * ev["certificate_exp"]["j_wc_upper"]  # far below Cexp's


def test_the_two_controllers_are_told_apart(rig_records: dict) -> None:
    """C_new has a clearly lower J than Cexp: the intervals are disjoint."""
    w = default_weights()
    a0 = achieved_performance(rig_records["Cexp"], w)
    a1 = achieved_performance(rig_records["C_new"], w)
    assert a1.upper < a0.lower, (a0.describe(), a1.describe())


def test_another_controller_than_the_recorded_one_is_refused(rig_records: dict) -> None:
    with pytest.raises(AchievedPerformanceError, match="another controller"):
        achieved_performance(rig_records["Cexp"], default_weights(), cexp(bandwidth_hz=30.0))


def test_unknown_condition_is_named(rig_records: dict) -> None:
    with pytest.raises(AchievedPerformanceError, match="x_far.*nominal"):
        achieved_performance(rig_records["Cexp"], default_weights(), condition="x_far")

