"""Nominal-model benchmark: control-relevant coprime-factor fit vs plain least squares.

Order 8 on the identification experiments of the default plan (sim_plant closed loop,
default noise). Criterion (9) ``max_k sigma_max(W (T(Po, C) - T(P^, C)) V)`` at the
measured lines, against the measured FRF and against the true system; the rigid-body
structure of each model (poles at ``z = 1``, ``|P_ii| m w^2`` at 2-10 Hz against the truth).
Baselines: plain unweighted LS on the plant FRF, and the same with ``1 / sigma`` line
weights from the FRF noise (:func:`rcrid_nodes.fit.plant_frf_sigma`).
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import yaml

from rcrid_nodes.bag import ExperimentRecord
from rcrid_nodes.controller import cexp
from rcrid_nodes.factorizations import closed_loop_poles, coinner_lcf
from rcrid_nodes.fit import (
    control_relevant_criterion,
    fit_control_relevant,
    fit_plain_ls,
    plant_frf_sigma,
)
from rcrid_nodes.frf import closed_loop_frf, coprime_factor_frf
from rcrid_nodes.lti import freqresp
from rcrid_nodes.plan import plan_from_dict, plan_signal
from rcrid_nodes.weights import default_weights
from sim_plant.model import _MASS, NoiseConfig, simulate_closed_loop, true_plant_frf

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
    ls = fit_plain_ls(frf.plant, frf.f, n=8, dt=float(C.dt))
    wls = fit_plain_ls(frf.plant, frf.f, n=8, line_weights=1.0 / plant_frf_sigma(frf),
                       dt=float(C.dt))
    T_true = _true_T(frf.f, frf.controller)
    rows = []
    rb = []
    f_rb = np.arange(2.0, 10.5, 0.5)
    Po_rb = true_plant_frf(f_rb)
    for name, P_hat, t_fit, iters in (("control-relevant (10)", cr.P_hat, cr.wall_time,
                                       cr.iterations),
                                      ("plain LS on P", ls.P_hat, ls.wall_time, ls.iterations),
                                      ("LS on P, 1/sigma", wls.P_hat, wls.wall_time,
                                       wls.iterations)):
        stable = max(abs(closed_loop_poles(P_hat, C))) < 1
        rows.append((name, control_relevant_criterion(P_hat, frf.T, frf.f, C, w),
                     control_relevant_criterion(P_hat, T_true, frf.f, C, w), t_fit, iters, stable))
        ev = np.linalg.eigvals(np.asarray(P_hat.A))
        d1 = np.sort(np.abs(ev - 1.0))
        Ph = freqresp(P_hat, f_rb)
        g = [np.abs(Ph[:, i, i]) * _MASS[i] * (2 * np.pi * f_rb) ** 2 for i in range(2)]
        e = [np.max(np.abs(np.abs(Ph[:, i, i]) / np.abs(Po_rb[:, i, i]) - 1)) for i in range(2)]
        rb.append((name, int(np.sum(d1 < 1e-12)), d1[4], g, max(e)))
    print(f"order 8, {frf.f.size} lines ({frf.f[0]:g}..{frf.f[-1]:g} Hz), experiments "
          f"{', '.join(frf.experiments)}, FRF + factors {t_frf:.2f} s")
    print(f"{'model':<24}{'crit (9) data':>15}{'crit (9) true':>15}{'fit time s':>12}"
          f"{'GN steps':>10}{'C stabilizes':>14}")
    for name, c_data, c_true, t_fit, iters, stable in rows:
        print(f"{name:<24}{c_data:>15.4g}{c_true:>15.4g}{t_fit:>12.2f}{iters:>10d}{str(stable):>14}")
    ratio = rows[0][1] / rows[1][1]
    print(f"ratio control-relevant / plain LS (data): {ratio:.4g}  "
          f"(true: {rows[0][2] / rows[1][2]:.4g}); control-relevant lower: {ratio < 1}")
    ratio_w = rows[0][1] / rows[2][1]
    print(f"ratio control-relevant / LS 1/sigma (data): {ratio_w:.4g}  "
          f"(true: {rows[0][2] / rows[2][2]:.4g}); control-relevant lower: {ratio_w < 1}")
    print()
    print(f"{'model':<24}{'poles |z-1|<1e-12':>19}{'5th |z-1|':>11}"
          f"{'|P11| m w^2 2-10 Hz':>21}{'|P22| m w^2 2-10 Hz':>21}{'max |P^ii/Poii - 1|':>21}")
    for name, n1, d5, g, e in rb:
        print(f"{name:<24}{n1:>19d}{d5:>11.3g}{g[0].min():>10.4f}..{g[0].max():<9.4f}"
              f"{g[1].min():>10.4f}..{g[1].max():<9.4f}{e:>21.4f}")
    print(f"criterion (10) of the fit at the lines: {cr.criterion:.4g}; J(P^, Cexp) = "
          f"{cr.performance:.4g} on {cr.performance_grid} frequencies; starts {cr.starts}, "
          f"best '{cr.best_start}', Lawson steps {cr.lawson_iterations}")
