"""Nominal-model benchmark: control-relevant coprime-factor fit vs plain least squares.

Order 8 on the identification experiments of the default plan (sim_plant closed loop,
default noise). Criterion (9) ``max_k sigma_max(W (T(Po, C) - T(P^, C)) V)`` at the
measured lines, against the measured FRF and against the true system.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import yaml

from rcrid_nodes.bag import ExperimentRecord
from rcrid_nodes.controller import cexp
from rcrid_nodes.factorizations import closed_loop_poles, coinner_lcf
from rcrid_nodes.fit import control_relevant_criterion, fit_control_relevant, fit_plain_ls
from rcrid_nodes.frf import closed_loop_frf, coprime_factor_frf
from rcrid_nodes.plan import plan_from_dict, plan_signal
from rcrid_nodes.weights import default_weights
from sim_plant.model import NoiseConfig, simulate_closed_loop, true_plant_frf

PLAN = Path(__file__).resolve().parents[1] / "rcrid_nodes" / "config" / "default_plan.yaml"


def _true_T(f, Cf):
    P = true_plant_frf(f)
    S = np.linalg.inv(np.eye(2) + Cf @ P)
    CI = np.concatenate([Cf, np.broadcast_to(np.eye(2), (f.size, 2, 2))], axis=2)
    return np.concatenate([P @ S, S], axis=1) @ CI


def main() -> None:
    d = yaml.safe_load(PLAN.read_text())
    d["experiments"] = [e for e in d["experiments"] if e["purpose"] == "identification"]
    plan = plan_from_dict(d)
    C = cexp()
    w = default_weights()
    r = plan_signal(plan)
    out = simulate_closed_loop(C, r, plan.conditions, NoiseConfig())
    rec = ExperimentRecord(plan=plan, controller=C, k=np.arange(r.shape[0]), y=out["y"],
                           u=out["u"], r1=r[:, 2:], r2=r[:, :2], source="sim_plant default noise")
    t0 = time.perf_counter()
    frf = closed_loop_frf(rec)
    lcf = coinner_lcf(C, w)
    cf = coprime_factor_frf(frf, lcf, w)
    t_frf = time.perf_counter() - t0
    cr = fit_control_relevant(cf, lcf, w, C, n=8)
    ls = fit_plain_ls(frf.plant, frf.f, n=8)
    T_true = _true_T(frf.f, frf.controller)
    rows = []
    for name, P_hat, t_fit, iters in (("control-relevant (10)", cr.P_hat, cr.wall_time,
                                       cr.iterations),
                                      ("plain LS on P", ls.P_hat, ls.wall_time, ls.iterations)):
        stable = max(abs(closed_loop_poles(P_hat, C))) < 1
        rows.append((name, control_relevant_criterion(P_hat, frf.T, frf.f, C, w),
                     control_relevant_criterion(P_hat, T_true, frf.f, C, w), t_fit, iters, stable))
    print(f"order 8, {frf.f.size} lines ({frf.f[0]:g}..{frf.f[-1]:g} Hz), experiments "
          f"{', '.join(frf.experiments)}, FRF + factors {t_frf:.2f} s")
    print(f"{'model':<24}{'crit (9) data':>15}{'crit (9) true':>15}{'fit time s':>12}"
          f"{'GN steps':>10}{'C stabilizes':>14}")
    for name, c_data, c_true, t_fit, iters, stable in rows:
        print(f"{name:<24}{c_data:>15.4g}{c_true:>15.4g}{t_fit:>12.2f}{iters:>10d}{str(stable):>14}")
    ratio = rows[0][1] / rows[1][1]
    print(f"ratio control-relevant / plain LS (data): {ratio:.4g}  "
          f"(true: {rows[0][2] / rows[1][2]:.4g}); control-relevant lower: {ratio < 1}")
    print(f"criterion (10) of the fit at the lines: {cr.criterion:.4g}; J(P^, Cexp) = "
          f"{cr.performance:.4g} on {cr.performance_grid} frequencies; starts {cr.starts}, "
          f"best '{cr.best_start}', Lawson steps {cr.lawson_iterations}")
