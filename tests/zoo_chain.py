"""The zoo through the whole chain, as a user runs it, checked against the truth.

For one zoo plant and noise seed: the identification plan in closed loop with Cexp
(``sim_plant``'s offline simulator) -> bag (rcrid's BagWriter, as the recorder writes) ->
``rcrid design-validation`` -> the designed validation plan in closed loop -> second bag
-> ``rcrid analyze`` both bags -> results; then every claim of the results against the
truth on a dense grid (>= 50,000 frequencies, refined at every resonance of the true
plants, their closed loops and the identified model):

- every validated condition's true ``Du`` lies in the set: ``sup sigma_max(Du) <= gamma``;
- ``alpha <= |Po_ij| <= beta`` elementwise and ``alpha <= sigma(Po) <= beta`` for the
  singular values, at every dense frequency, against the bounds' envelope of the grid
  interval that holds it.

Used by ``tests/test_zoo_chain.py`` (in parallel worker processes) and by
``bench/bench_zoo.py``. The CLI verbs run in-process through ``rcrid_nodes.cli.main``.
"""

from __future__ import annotations

import contextlib
import io
import time
from pathlib import Path
from typing import Any

import numpy as np
import yaml

IDENTIFICATION_PLAN = "identification_plan.yaml"


def _cli(argv: list[str]) -> str:
    from rcrid_nodes.cli.main import main

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(argv)
    if code != 0:
        raise RuntimeError(f"rcrid {' '.join(argv)} exited {code}:\n{err.getvalue()[-3000:]}")
    return out.getvalue()


def _record(plan: Any, variant: Any, seed: int, source: str) -> Any:
    from sim_plant.model import NoiseConfig, simulated_record

    noise = NoiseConfig(variant.noise.measurement_std, variant.noise.disturbance_std, seed)
    return simulated_record(plan, noise, source=source, stage=variant.stage, method="blocks")


def _interval_of(f_dense: np.ndarray, f_grid: np.ndarray) -> np.ndarray:
    """Index ``k`` of the grid interval ``[f_k, f_k+1]`` holding each dense frequency."""
    return np.clip(np.searchsorted(f_grid, f_dense, side="right") - 1, 0, f_grid.size - 2)


#: The validation of the plan before issue 9: odd lines of a 2 s period (1 Hz spacing, off
#: the identification grid) up to 1 kHz, for comparison (``validation="fixed"``).
FIXED_VALIDATION = {"period_samples": 5000, "grid": {"type": "odd", "f_min": 0.5, "f_max": 1000.0},
                    "periods": 4, "transient_periods": 1}


def _fixed_validation_plan(plan1: Any, conditions: tuple[str, ...], path: Path) -> None:
    exps = []
    for c_i, cond in enumerate(conditions):
        for e in plan1.by_purpose("identification"):
            exps.append({"name": f"val_{cond}_{'_'.join(e.excite)}", "purpose": "validation",
                         "condition": cond, "excite": list(e.excite), "signs": list(e.signs),
                         "amplitude": dict(e.amplitude), "seed": 100 + c_i, **FIXED_VALIDATION})
    path.write_text(yaml.safe_dump({"name": "fixed_validation", "sample_time": 4e-4,
                                    "experiments": exps}, sort_keys=False))


def _schur_resolvent(A: np.ndarray, B: np.ndarray, z: np.ndarray) -> np.ndarray:
    """``(z I - A)^-1 B`` per point through the complex Schur form ``A = Q T Q^H``.

    The unitary ``Q`` keeps it backward stable like the batched LU solve of
    :func:`rcrid_nodes.lti.freqresp`; the triangular ``z I - T`` is solved by back
    substitution over all points at once: ``O(nf n^2 m)`` instead of ``O(nf n^3)``, which
    matters on the dense truth grid (>= 50,000 points).
    """
    import scipy.linalg

    T, Q = scipy.linalg.schur(np.asarray(A, float), output="complex")
    Bt = Q.conj().T @ np.asarray(B, float)
    n = T.shape[0]
    X = np.empty((z.size, n, Bt.shape[1]), complex)
    for i in range(n - 1, -1, -1):
        rhs = np.broadcast_to(Bt[i], (z.size, Bt.shape[1]))
        if i < n - 1:
            rhs = rhs + np.einsum("j,fjm->fm", T[i, i + 1:], X[:, i + 1:])
        X[:, i] = rhs / (z - T[i, i])[:, None]
    return np.einsum("ij,fjm->fim", Q, X)


def _shared_freqresp(systems: list[Any], f_hz: np.ndarray) -> list[np.ndarray]:
    """Frequency responses on the dense grid, one resolvent per shared (A, B).

    ``N^``, ``D^`` share their ``A`` and ``B``, so do ``Nc``, ``Dc``: one resolvent
    (:func:`_schur_resolvent`) serves both, each system's ``C``, ``D`` applied to it.
    Tested against :func:`rcrid_nodes.lti.freqresp` in tests/test_zoo_chain.py.
    """
    from rcrid_nodes.lti import unit_circle

    groups: dict[bytes, list[int]] = {}
    for i, x in enumerate(systems):
        key = b"".join(np.ascontiguousarray(np.asarray(m, float)).tobytes() + repr(np.shape(m)).encode()
                       for m in (x.A, x.B)) + repr(float(x.dt)).encode()
        groups.setdefault(key, []).append(i)
    out: list[np.ndarray | None] = [None] * len(systems)
    for idx in groups.values():
        first = systems[idx[0]]
        X = _schur_resolvent(first.A, first.B, unit_circle(np.asarray(f_hz, float), float(first.dt)))
        for i in idx:
            C, D = (np.asarray(m, float) for m in (systems[i].C, systems[i].D))
            out[i] = C @ X + D
    return out


def run_variant(name: str, seed: int, workdir: str, validation: str = "designed") -> dict[str, Any]:
    """The chain for zoo variant ``name`` with noise seed ``seed``; numbers for the checks.

    ``validation``: ``"designed"`` (``rcrid design-validation``, the method) or ``"fixed"``
    (:data:`FIXED_VALIDATION`, the plan before issue 9).
    """
    from rcrid_nodes.bag import write_record
    from rcrid_nodes.experiment import config_path
    from rcrid_nodes.model_set import perturbation_from_plant
    from rcrid_nodes.plan import load_plan
    from rcrid_nodes.results import Results
    from sim_plant.model import true_plant_frf
    from sim_plant.zoo import ZOO, closed_loop_poles, dense_frequency_grid, plant_poles

    t0, cpu0 = time.perf_counter(), time.process_time()
    variant = next(v for v in ZOO if v.name == name)
    work = Path(workdir) / f"{name}-{seed}-{validation}"
    work.mkdir(parents=True, exist_ok=True)
    config = work / "pipeline.yaml"
    config.write_text(yaml.safe_dump({"order": int(variant.order)}))
    plan1 = load_plan(config_path(IDENTIFICATION_PLAN))
    bag1 = write_record(work / "bag_id", _record(plan1, variant, seed, "id"), blocks=True)
    plan2_path = work / "validation_plan.yaml"
    if validation == "designed":
        _cli(["design-validation", str(bag1), "-o", str(plan2_path), "--config", str(config),
              "--conditions", *variant.conditions])
    else:
        _fixed_validation_plan(plan1, tuple(variant.conditions), plan2_path)
    plan2 = load_plan(plan2_path)
    bag2 = write_record(work / "bag_val", _record(plan2, variant, seed + 1000, "val"),
                        blocks=True)
    out = work / "results"
    _cli(["analyze", str(bag1), str(bag2), "-o", str(out), "--config", str(config),
          "--no-plots", "-q"])
    res = Results.load(out)
    s, a = res.summary, res.arrays
    from rcrid_nodes.controller import cexp

    C = cexp()
    factors = [res.model(n) for n in ("N_hat", "D_hat", "Nc", "Dc")]
    poles = np.concatenate(
        [plant_poles(variant.stage, c) for c in variant.conditions]
        + [closed_loop_poles(variant.stage, c, C) for c in variant.conditions]
        + [np.linalg.eigvals(np.asarray(x.A)) for x in factors])
    f_dense = dense_frequency_grid(poles)
    F = _shared_freqresp(factors, f_dense)
    gamma = float(s["gamma"])
    per_condition = {}
    # bounds: the envelope of the grid interval holding each dense frequency
    f_grid = a["f_grid"]
    inside = (f_dense >= f_grid[0]) & (f_dense <= f_grid[-1])
    fd = f_dense[inside]
    k = _interval_of(fd, f_grid)
    env = {n: a[f"{n}_env"] for n in ("alpha_sv", "beta_sv", "alpha_elem", "beta_elem")}
    for cond in variant.conditions:
        Po = true_plant_frf(f_dense, cond, stage=variant.stage)
        Du = perturbation_from_plant(Po, *F)
        sv_du = np.linalg.svd(Du, compute_uv=False)[:, 0]
        sv_p = np.linalg.svd(Po[inside], compute_uv=False)
        mag = np.abs(Po[inside])
        per_condition[cond] = {
            "true_sup_du": float(sv_du.max()),
            "f_true_sup_hz": float(f_dense[int(np.argmax(sv_du))]),
            "beta_sv_violations": int(np.sum(sv_p[:, 0] > env["beta_sv"][k])),
            "alpha_sv_violations": int(np.sum(sv_p[:, -1] < env["alpha_sv"][k])),
            "beta_elem_violations": int(np.sum(mag > env["beta_elem"][k])),
            "alpha_elem_violations": int(np.sum(mag < env["alpha_elem"][k])),
        }
    true_sup = max(c["true_sup_du"] for c in per_condition.values())
    control = next(b for b in s["diagnostics"]["bands"] if b["name"] == "control band")
    return {
        "name": name, "seed": seed, "validation": validation, "gamma": gamma,
        "gamma_lines": float(s["gamma_lines"]),
        "gamma_unfalsified": float(s["gamma_unfalsified"]),
        "guaranteed": bool(s["gamma_guaranteed"]), "informative": bool(s["informative"]),
        "true_sup_du": true_sup, "conservatism": gamma / true_sup,
        "gamma_over_J": float(s["gamma_over_J"]),
        "beta_finite_control_band": control["beta_finite_sv"],
        "median_beta_over_alpha_control_band": control["median_beta_over_alpha_sv"],
        "beta_finite_grid": s["diagnostics"]["beta_finite_sv"],
        "warnings": list(s["warnings"]), "per_condition": per_condition,
        "dense_frequencies": int(f_dense.size),
        "validation_duration_s": float(plan2.total_samples * 4e-4),
        "wall_time_s": time.perf_counter() - t0,
        "cpu_time_s": time.process_time() - cpu0,
    }


def run_variant_args(args: tuple) -> dict[str, Any]:
    """:func:`run_variant` for ``Executor.map``."""
    return run_variant(*args)
