"""Model set on the default simulated experiment: gamma, J, J_WC, set width, bound timing.

The set of the control-relevant model is compared with the sets of the least-squares
baselines of issue 3 (same order, same rigid-body structure: four poles at ``z = 1``):
plain unweighted LS on the plant FRF and LS with ``1 / sigma`` line weights from the FRF
noise. A model that Cexp does not stabilize has no set (its coprime factors (12) would be
unstable); the table says so, with the closed-loop pole.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import scipy.optimize

from rcrid_nodes import factorizations as fz
from rcrid_nodes.bag import ExperimentRecord
from rcrid_nodes.controller import cexp
from rcrid_nodes.fit import fit_control_relevant, fit_plain_ls, plant_frf_sigma
from rcrid_nodes.frf import closed_loop_frf, coprime_factor_frf
from rcrid_nodes.gain_bounds import _beta_of_d, elementwise_bounds, singular_value_bounds
from rcrid_nodes.lti import freqresp
from rcrid_nodes.model_set import dual_youla_lft
from rcrid_nodes.performance import worst_case_performance
from rcrid_nodes.plan import load_plan, plan_signal
from rcrid_nodes.uncertainty import ValidationData, estimate_gamma
from rcrid_nodes.weights import default_weights
from sim_plant.model import NoiseConfig, simulate_closed_loop

PLAN = Path(__file__).resolve().parents[1] / "rcrid_nodes" / "config" / "default_plan.yaml"
BANDS = [("< 20 Hz", 0.5, 20.0), ("30-100 Hz", 30.0, 100.0), ("150-250 Hz", 150.0, 250.0),
         ("> 400 Hz", 400.0, 1249.0)]


def _model_set(N_hat, D_hat, rcf, C, W, vals):
    g = estimate_gamma(vals, N_hat, D_hat, rcf.Nc, rcf.Dc, controller=C)
    perf = worst_case_performance(N_hat, D_hat, rcf.Nc, rcf.Dc, C, W, g.gamma)
    return g, perf


def _scipy_sup_gain(lft, gamma):
    """Baseline: the same bound, one scipy bounded scalar search per frequency."""
    out = np.empty(lft.nf)
    for k in range(lft.nf):
        args = (gamma * lft.h11[k:k + 1], gamma * lft.h12[k:k + 1], lft.h21[k:k + 1],
                lft.h22[k:k + 1])
        if np.linalg.norm(args[0][0], 2) >= 1:
            out[k] = np.inf
            continue
        res = scipy.optimize.minimize_scalar(
            lambda x, a=args: float(_beta_of_d(np.array([x]), *a)[0]),
            bounds=(-30, 30), method="bounded", options={"xatol": 1e-10})
        out[k] = res.fun
    return out


def main() -> None:
    t0 = time.perf_counter()
    plan = load_plan(PLAN)
    C, W = cexp(), default_weights()
    r = plan_signal(plan)
    out = simulate_closed_loop(C, r, plan.conditions, NoiseConfig())
    rec = ExperimentRecord(plan=plan, controller=C, k=np.arange(r.shape[0]), y=out["y"],
                           u=out["u"], r1=r[:, 2:], r2=r[:, :2], source="simulated")
    lcf, rcf = fz.coinner_lcf(C, W), fz.weighted_normalized_rcf(C, W)
    idf = closed_loop_frf(rec)
    fit = fit_control_relevant(coprime_factor_frf(idf, lcf, W), lcf, W, C)
    ls = fit_plain_ls(idf.plant, idf.f, dt=float(C.dt))
    wls = fit_plain_ls(idf.plant, idf.f, line_weights=1.0 / plant_frf_sigma(idf),
                       dt=float(C.dt))
    conditions = sorted({e.condition for e in plan.experiments if e.purpose == "validation"})
    vals = []
    for cond in conditions:
        v = closed_loop_frf(rec, purpose="validation", condition=cond)
        vals.append(ValidationData.from_frf(f"val_{cond}", v, coprime_factor_frf(v, lcf, W)))
    print(f"data + fits: {time.perf_counter() - t0:.1f} s; validation conditions {conditions}, "
          f"{sum(v.f_hz.size for v in vals)} lines, confidence 0.95 per line")

    rows = []
    g_cr, p_cr = _model_set(fit.N_hat, fit.D_hat, rcf, C, W, vals)
    rows.append(("control-relevant", g_cr, p_cr, ""))
    for name, P_hat in (("plain LS", ls.P_hat), ("LS 1/sigma", wls.P_hat)):
        poles = fz.closed_loop_poles(P_hat, C)
        worst = poles[np.argmax(np.abs(poles))]
        if abs(worst) >= 1:
            rows.append((name, None, None,
                         f"Cexp does not stabilize the model: closed-loop pole z = "
                         f"{worst:.4g} (|z| = {abs(worst):.4f}), so (12) is unstable and the "
                         "set undefined"))
            continue
        N_ls, D_ls = fz.control_relevant_rcf(P_hat, lcf, W, C)
        g_ls, p_ls = _model_set(N_ls, D_ls, rcf, C, W, vals)
        rows.append((name, g_ls, p_ls, ""))
    print()
    print(f"{'model':<18} {'gamma':>8} {'gamma_unf':>9} {'J(P^,C)':>9} {'J_WC':>9} "
          f"{'J+gamma':>9} {'gamma/J':>8}")
    for name, g, p, why in rows:
        if g is None:
            print(f"{name:<18} {'--':>8} {'--':>9} {'--':>9} {'--':>9} {'--':>9} {'--':>8}  "
                  f"({why})")
            continue
        print(f"{name:<18} {g.gamma:8.4f} {g.gamma_unfalsified:9.4f} {p.j_nominal.value:9.4f} "
              f"{p.j_worst_case.value:9.4f} {p.bound:9.4f} {100 * g.gamma / p.j_nominal.value:7.2f}%")
    print("(paper: gamma / J = 2.3 %, J = 89.9, J_WC = 92.0)")
    # Issue 4's check is against the plain least-squares model of issue 3. A model Cexp
    # does not stabilise has J(P^, Cexp) = inf (unstable closed loop), hence J_WC = inf.
    j_cr = p_cr.j_worst_case.value
    for name, _g, p, why in rows[1:]:
        j = p.j_worst_case.value if p is not None else float("inf")
        note = "" if p is not None else f"  [{name}: J = J_WC = inf, {why.split(':')[0]}]"
        print(f"check: control-relevant J_WC {j_cr:.4f} < {name} J_WC {j:.4f} -> {j_cr < j}{note}")
    print(f"grid: {p_cr.j_worst_case.grid}")

    # width of the control-relevant set in four bands
    f = np.geomspace(0.5, 1249, 2000)
    lft = dual_youla_lft(*(freqresp(s, f) for s in (fit.N_hat, fit.D_hat, rcf.Nc, rcf.Dc)),
                         f_hz=f)
    t = time.perf_counter()
    eb = elementwise_bounds(lft, g_cr.gamma)
    t_el = time.perf_counter() - t
    t = time.perf_counter()
    sb = singular_value_bounds(lft, g_cr.gamma)
    t_sv = time.perf_counter() - t
    with np.errstate(divide="ignore"):
        width = sb.beta / sb.alpha
    print()
    print(f"{'band':<12} {'median beta/alpha':>18} {'max beta/alpha':>15} {'inf share':>10}")
    for name, lo, hi in BANDS:
        sel = (f >= lo) & (f <= hi)
        w = width[sel]
        print(f"{name:<12} {np.median(w):18.4g} {np.max(w):15.4g} {np.mean(~np.isfinite(w)):10.2%}")

    # timing: all bounds on 2000 lines against a per-frequency scipy optimiser
    t = time.perf_counter()
    base = _scipy_sup_gain(lft, g_cr.gamma)
    t_scipy = time.perf_counter() - t
    fin = np.isfinite(base)
    agree = np.max(np.abs(base[fin] / sb.beta[fin] - 1)) if np.any(fin) else float("nan")
    print()
    print(f"{'bounds on 2000 lines':<44} {'time [s]':>9}")
    print(f"{'elementwise alpha, beta (8 bounds/line)':<44} {t_el:9.3f}")
    print(f"{'singular values alpha, beta (2 bounds/line)':<44} {t_sv:9.3f}")
    print(f"{'all bounds, vectorised':<44} {t_el + t_sv:9.3f}")
    print(f"{'scipy per-line search, beta(sv) only':<44} {t_scipy:9.3f}")
    print(f"scipy for all 10 bounds (x5 estimate) / vectorised: "
          f"{5 * t_scipy / (t_el + t_sv):.1f}x; "
          f"one bound: {t_scipy / (t_sv / 2):.1f}x; max rel. difference {agree:.2e}")
    gaps = [np.max(np.abs(sb.beta_attained[np.isfinite(sb.beta)] / sb.beta[np.isfinite(sb.beta)]
                          - 1)),
            np.max(np.abs(eb.beta_attained[np.isfinite(eb.beta)] / eb.beta[np.isfinite(eb.beta)]
                          - 1))]
    print(f"attained / bound - 1 (max over finite beta): sv {gaps[0]:.1e}, elementwise "
          f"{gaps[1]:.1e}")
