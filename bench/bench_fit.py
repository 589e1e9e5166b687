"""Fit benchmark: ``fit_control_relevant`` now vs before the fast evaluation, and LM vs trf.

Data: the identification experiments of ``rcrid_nodes/config/identification_plan.yaml``
(1000 lines) simulated in the offline closed loop of sim_plant (default noise), order 8 and
the fit's defaults (3 starts, 10 Lawson steps).

1. Whole fit, old vs new, in the same process and interleaved (old, new, old, new, ...),
   ``REPEATS`` times each: minimum and median wall time, their ratios, criterion (10) and
   Jacobian evaluations. "old" is ``rcrid_nodes/rcrid_nodes/fit.py`` at ``BASELINE``
   (batched ``(nf, n, n)`` solves, explicit Jacobian, no start deduplication), loaded from
   git; without git history the row is left out.
2. One Levenberg-Marquardt solve from the same start (the fit's first two subspace
   starts: control-relevant line weights, which converges, and unweighted, the slow one;
   uniform line weights, up to 60 Gauss-Newton steps, ``ftol`` 1e-10): the hand-written
   :func:`rcrid_nodes.fit.levenberg_marquardt` with the Gram normal equations and with the
   explicit Jacobian, and ``scipy.optimize.least_squares(method="trf", x_scale="jac")`` with
   the same residual and analytic Jacobian. Reported: time (min / median), cost reached,
   Jacobian and residual evaluations.

``python -m bench.bench_fit --zoo`` adds the criterion of old and new on every
:data:`sim_plant.zoo.ZOO` variant (one run each, about 2.5 minutes).
"""

from __future__ import annotations

import subprocess
import sys
import time
import types
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
#: Commit whose ``fit.py`` is the "old" fit (the branch point of the fast evaluation).
BASELINE = "76810e3"
REPEATS = 5


def _baseline_fit_module() -> types.ModuleType | None:
    """``fit.py`` at ``BASELINE`` as a module (it imports the current rcrid_nodes otherwise)."""
    try:
        src = subprocess.run(["git", "-C", str(REPO), "show",
                              f"{BASELINE}:rcrid_nodes/rcrid_nodes/fit.py"],
                             check=True, capture_output=True, text=True).stdout
    except (OSError, subprocess.CalledProcessError):
        return None
    mod = types.ModuleType("rcrid_fit_baseline")
    sys.modules[mod.__name__] = mod  # dataclasses look their module up there
    exec(compile(src, f"fit.py@{BASELINE}", "exec"), mod.__dict__)  # noqa: S102 - own repo
    return mod


def _data(stage=None, noise=None):
    from rcrid_nodes.bag import ExperimentRecord
    from rcrid_nodes.controller import cexp
    from rcrid_nodes.factorizations import coinner_lcf
    from rcrid_nodes.frf import closed_loop_frf, coprime_factor_frf
    from rcrid_nodes.plan import load_plan, plan_signal
    from rcrid_nodes.weights import default_weights
    from sim_plant.model import NoiseConfig, simulate_closed_loop

    plan = load_plan(REPO / "rcrid_nodes" / "config" / "identification_plan.yaml")
    C = cexp()
    w = default_weights()
    r = plan_signal(plan)
    kw = {} if stage is None else {"stage": stage}
    sim = simulate_closed_loop(C, r, plan.conditions, noise or NoiseConfig(), **kw)
    rec = ExperimentRecord(plan=plan, controller=C, k=np.arange(r.shape[0]), y=sim["y"],
                           u=sim["u"], r1=r[:, 2:], r2=r[:, :2], source="sim_plant")
    lcf = coinner_lcf(C, w)
    return coprime_factor_frf(closed_loop_frf(rec), lcf, w), lcf, w, C


def _fmt(ts: list[float]) -> str:
    return f"{min(ts):8.3f} {float(np.median(ts)):8.3f}"


def fit_old_vs_new(repeats: int = REPEATS) -> None:
    from rcrid_nodes.fit import fit_control_relevant

    old = _baseline_fit_module()
    cf, lcf, w, C = _data()
    print(f"order 8, {cf.f.size} lines, defaults (3 starts, 10 Lawson steps), {repeats} runs "
          f"each, interleaved; wall time [s]")
    t_old, t_new = [], []
    r_old = r_new = None
    for _ in range(repeats):
        if old is not None:
            t0 = time.perf_counter()
            r_old = old.fit_control_relevant(cf, lcf, w, C, n=8)
            t_old.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        r_new = fit_control_relevant(cf, lcf, w, C, n=8)
        t_new.append(time.perf_counter() - t0)
    print(f"{'fit':<34}{'min':>8} {'median':>8}{'criterion (10)':>16}{'Jacobians':>11}")
    if r_old is not None:
        print(f"{'old (' + BASELINE + ')':<34}{_fmt(t_old)}{r_old.criterion:>16.6f}"
              f"{r_old.iterations:>11d}")
    else:
        print(f"old ({BASELINE}): not available (no git history)")
    print(f"{'new':<34}{_fmt(t_new)}{r_new.criterion:>16.6f}{r_new.iterations:>11d}")
    if r_old is not None:
        print(f"speed-up old / new: {min(t_old) / min(t_new):.2f} (min), "
              f"{np.median(t_old) / np.median(t_new):.2f} (median); criterion new / old - 1 = "
              f"{(r_new.criterion / r_old.criterion - 1) * 100:+.3f} %")


def lm_vs_trf(repeats: int = REPEATS) -> None:
    import scipy.optimize

    from rcrid_nodes.fit import Structure, _CoprimeProblem, _starts, levenberg_marquardt

    cf, lcf, w, C = _data()
    st = Structure(8, 4, 2)
    prob = _CoprimeProblem(cf, lcf, w, st)
    P_data = cf.NoDo[:, :2] @ np.linalg.inv(cf.NoDo[:, 2:])
    # the control-relevant line weight of fit_control_relevant's first start
    ND = cf.NoDo
    L0 = np.concatenate([np.eye(2) - ND[:, :2] @ prob.E, -ND[:, 2:] @ prob.E], axis=1)
    cr_w = (np.linalg.norm(prob.W @ L0, ord=2, axis=(1, 2))
            * np.linalg.norm(ND[:, 2:], ord=2, axis=(1, 2)))
    nres = [0]

    def residual(theta):
        nres[0] += 1
        return prob.residual(theta)

    print("one solve from the same start (uniform line weights, LM <= 60 steps, trf <= 200 "
          "residuals, ftol 1e-10 both); wall time [s]")
    print(f"{'start / optimizer':<44}{'min':>8} {'median':>8}{'cost':>14}{'Jacobians':>11}"
          f"{'residuals':>11}")
    ratios = []
    for start, theta0 in _starts(P_data, cf.f, st, cr_w, 2, dt=float(C.dt)):
        print(start)
        rows = {}
        for name, fn in (
                ("  LM, Gram normal equations", lambda t0=theta0: levenberg_marquardt(
                    residual, prob.jacobian, t0, max_iter=60,
                    normal_equations=prob.normal_equations)[0]),
                ("  LM, explicit Jacobian", lambda t0=theta0: levenberg_marquardt(
                    residual, prob.jacobian, t0, max_iter=60)[0]),
                ("  scipy least_squares trf", lambda t0=theta0: scipy.optimize.least_squares(
                    residual, t0, jac=prob.jacobian, method="trf", x_scale="jac", ftol=1e-10,
                    max_nfev=200).x)):
            ts = []
            for _ in range(repeats if "trf" not in name else 2):
                prob.njev, nres[0] = 0, 0
                t0 = time.perf_counter()
                th = fn()
                ts.append(time.perf_counter() - t0)
            r = prob.residual(th)
            rows[name] = ts
            print(f"{name:<44}{_fmt(ts)}{float(r @ r):>14.6e}{prob.njev:>11d}{nres[0]:>11d}")
        ratios.append(min(rows["  scipy least_squares trf"])
                      / min(rows["  LM, Gram normal equations"]))
    print(f"trf / LM time (min): {', '.join(f'{q:.0f}' for q in ratios)}; kept: "
          f"{'hand-written LM' if min(ratios) >= 1 else 'scipy trf'}")


def zoo_table() -> None:
    from rcrid_nodes.fit import fit_control_relevant
    from sim_plant.zoo import ZOO

    old = _baseline_fit_module()
    if old is None:
        print("old fit not available (no git history)")
        return
    print(f"{'variant':<22}{'order':>6}{'old (10)':>12}{'new (10)':>12}{'new/old-1 %':>13}"
          f"{'old s':>8}{'new s':>8}")
    for v in [None, *ZOO]:
        cf, lcf, w, C = _data(None if v is None else v.stage, None if v is None else v.noise)
        n = 8 if v is None else v.order
        t0 = time.perf_counter()
        a = old.fit_control_relevant(cf, lcf, w, C, n=n)
        t1 = time.perf_counter()
        b = fit_control_relevant(cf, lcf, w, C, n=n)
        t2 = time.perf_counter()
        print(f"{'default' if v is None else v.name:<22}{n:>6}{a.criterion:>12.6f}"
              f"{b.criterion:>12.6f}{(b.criterion / a.criterion - 1) * 100:>+13.3f}"
              f"{t1 - t0:>8.2f}{t2 - t1:>8.2f}", flush=True)


def main() -> None:
    fit_old_vs_new()
    print()
    lm_vs_trf()


if __name__ == "__main__":
    main()
    if "--zoo" in sys.argv[1:]:
        print()
        zoo_table()
