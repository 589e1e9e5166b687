"""Robust controller synthesis on the default demo set: rcrid's D-K iteration vs dkpy.

Both run D-K iteration on the same generalized plant: :func:`rcrid_nodes.synthesis.hinf_problem`
at the level ``beta = J_WC(Cexp)`` (bilinear transform of the discrete generalized plant,
``gamma`` on the ``Du`` inputs, ``1 / beta`` on the performance outputs, measurements scaled,
realization balanced), blocks ``Du`` (2 x 2) and the performance block (4 x 4). dkpy
(``DkIterFixedOrder``: python-control ``hinfsyn``, LMI mu bisection with cvxpy, SLICOT
D-scale fits) gets 3 iterations with second-order D-scales on 60 lines; its controller is
mapped back to discrete time exactly as rcrid's. Each controller is certified by
:func:`rcrid_nodes.synthesis.certify` (robust stability over the whole set, J_WC with mu
bounds on the dense grid). dkpy is optional: the row says so when it is not installed.
"""

from __future__ import annotations

import time
import warnings
from pathlib import Path

import numpy as np

from rcrid_nodes.experiment import config_path
from rcrid_nodes.pipeline import PipelineConfig, identify
from rcrid_nodes.plan import load_plan
from rcrid_nodes.synthesis import SynthesisProblem, certify, hinf_problem, synthesize
from sim_plant.model import NoiseConfig, simulated_record


def _demo_problem(out: Path) -> SynthesisProblem:
    record = simulated_record(load_plan(config_path("default_plan.yaml")), NoiseConfig(seed=7),
                              source="bench")
    identify([record], PipelineConfig.from_yaml(config_path("pipeline.yaml"))).save(
        out, plots=False)
    return SynthesisProblem.from_results(out)


def _dkpy_row(problem: SynthesisProblem, beta: float) -> dict:
    try:
        import dkpy
    except ImportError as exc:
        return {"status": f"dkpy not installed ({exc}); pip install dkpy==0.1.9"}
    hp = hinf_problem(problem, beta)
    n = problem.n_axes
    f = np.geomspace(0.1, 0.49 / problem.dt, 60)
    omega = np.tan(np.pi * f * problem.dt) / hp.w0
    dk = dkpy.DkIterFixedOrder(controller_synthesis=dkpy.HinfSynSlicot(),
                               structured_singular_value=dkpy.SsvLmiBisection(n_jobs=1),
                               d_scale_fit=dkpy.DScaleFitSlicot(), n_iterations=3, fit_order=2)
    t0 = time.perf_counter()
    K0, _, mu, _, _ = dk.synthesize(hp.plant, n, n, omega,
                                    [dkpy.ComplexFullBlock(n, n), dkpy.ComplexFullBlock(2 * n, 2 * n)])
    seconds = time.perf_counter() - t0
    if K0 is None:
        return {"status": "dkpy found no controller", "seconds": seconds}
    K = hp.controller(K0)
    cert = certify(problem, K)
    return {"status": "ok", "seconds": seconds, "mu": float(mu), "cert": cert}


def main() -> None:
    import tempfile

    with tempfile.TemporaryDirectory() as tmp, warnings.catch_warnings():
        warnings.simplefilter("ignore")
        problem = _demo_problem(Path(tmp) / "results")
        t0 = time.perf_counter()
        res = synthesize(problem)
        t_rcrid = time.perf_counter() - t0
        exp, new = res.certificate_exp, res.certificate
        print(f"gamma = {problem.gamma:.6g}; J_WC(Cexp) = {exp.j_wc_upper:.6g} "
              f"[mu lower {exp.j_wc_lower:.6g}], Cexp order {exp.order}")
        print(f"{'method':34s} {'J_WC upper':>11s} {'J_WC lower':>11s} {'RS margin':>10s} "
              f"{'order':>6s} {'time [s]':>9s}")
        print(f"{'rcrid D-K (' + str(len(res.iterations)) + ' it.) + reduction':34s} "
              f"{new.j_wc_upper:11.6g} {new.j_wc_lower:11.6g} {new.rs_margin:10.4g} "
              f"{new.order:6d} {t_rcrid:9.1f}")
        red = res.reduction
        print(f"{'  rcrid before reduction':34s} {red['j_wc_full']:11.6g} {'':11s} {'':10s} "
              f"{red['full_order']:6d}", flush=True)
        dk = _dkpy_row(problem, exp.j_wc_upper)
    best = new.j_wc_upper
    if dk.get("status") == "ok":
        c = dk["cert"]
        rs = "yes" if c.robustly_stable else "NO"
        print(f"{'dkpy 0.1.9 (3 it., order-2 D)':34s} {c.j_wc_upper:11.6g} {c.j_wc_lower:11.6g} "
              f"{c.rs_margin:10.4g} {c.order:6d} {dk['seconds']:9.1f}  robustly stable: {rs}")
        if c.robustly_stable:
            best = min(best, c.j_wc_upper)
    else:
        print(f"{'dkpy':34s} {dk['status']}")
    print(f"J_WC: Cexp {exp.j_wc_upper:.5g} -> C_new {new.j_wc_upper:.5g} "
          f"({100 * (1 - new.j_wc_upper / exp.j_wc_upper):.1f} % lower); rcrid is "
          f"{100 * (new.j_wc_upper / best - 1):.2f} % above the better of the two "
          f"(target <= 5 %)")
