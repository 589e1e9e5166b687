"""The zoo of true plants through the whole chain, against the truth on a dense grid.

Every variant of ``sim_plant.zoo.ZOO`` (damping 0.003-0.05, modes at 75-400 Hz, shifts of
0.1-2 %, strong coupling, a mode near crossover, ...) runs as a user runs rcrid on a new
stage: identification plan in closed loop with Cexp -> bag -> ``rcrid design-validation``
-> designed validation in closed loop -> bag -> ``rcrid analyze`` (``tests/zoo_chain.py``).
Three variants run with two more noise seeds. The runs share two worker processes.
"""

from __future__ import annotations

import multiprocessing
import os
from concurrent.futures import ProcessPoolExecutor

import numpy as np
import pytest
from zoo_chain import run_variant_args

from sim_plant.zoo import ZOO

SEEDS = {"wafer_stage": (1, 2), "light_damping": (1, 2), "noisy": (1, 2)}
RUNS = [(v.name, 0) for v in ZOO] + [(n, s) for n, seeds in SEEDS.items() for s in seeds]


@pytest.fixture(scope="module")
def zoo(tmp_path_factory: pytest.TempPathFactory) -> dict[tuple[str, int], dict]:
    work = tmp_path_factory.mktemp("zoo")
    saved = {k: os.environ.get(k) for k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS")}
    os.environ.update(OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1")  # one core per worker
    try:
        # a worker that dies (e.g. out of memory) fails the run instead of hanging it
        with ProcessPoolExecutor(2, mp_context=multiprocessing.get_context("spawn")) as pool:
            out = list(pool.map(run_variant_args, [(n, s, str(work)) for n, s in RUNS]))
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    return {(r["name"], r["seed"]): r for r in out}


@pytest.mark.parametrize("run", RUNS, ids=[f"{n}-{s}" for n, s in RUNS])
def test_truth_of_every_validated_condition_lies_in_the_set(zoo, run):
    r = zoo[run]
    for cond, c in r["per_condition"].items():
        assert c["true_sup_du"] <= r["gamma"], (cond, c["true_sup_du"], r["gamma"], r["warnings"])
        # the gain bounds hold at every dense frequency (>= 50,000, refined at resonances)
        for key in ("beta_sv", "alpha_sv", "beta_elem", "alpha_elem"):
            assert c[f"{key}_violations"] == 0, (cond, key)
    assert r["dense_frequencies"] >= 50_000


def test_zoo_sets_are_guaranteed_tight_and_informative(zoo):
    first = [zoo[(v.name, 0)] for v in ZOO]
    ratios = np.array([r["conservatism"] for r in first])
    # gamma / true sup sigma(Du): the median stays within 30 % of the truth
    assert np.median(ratios) <= 1.3, ratios
    assert np.all(ratios >= 1.0)
    guaranteed = [r["name"] for r in first if r["guaranteed"]]
    assert len(guaranteed) >= len(first) - 2, [(r["name"], r["warnings"]) for r in first]
    informative = [r for r in first if r["informative"]]
    assert len(informative) >= len(first) - 2
    for r in informative:
        assert r["beta_finite_control_band"] == 1.0


def test_noise_seeds_miss_no_more_than_the_confidence_allows(zoo):
    # 95 % per run: with 22 runs, 3 misses would have probability < 10 % (binomial);
    # the per-variant test above already demands 0
    misses = sum(r["true_sup_du"] > r["gamma"] for r in zoo.values())
    assert misses <= 2
    for name, seeds in SEEDS.items():
        g = [zoo[(name, s)]["gamma"] for s in (0, *seeds)]
        assert max(g) / min(g) < 1.3, (name, g)  # the bound does not hinge on the noise draw


def test_dense_truth_responses_equal_the_batched_solve():
    """The Schur-form resolvent of the truth check equals :func:`rcrid_nodes.lti.freqresp`
    (here on Cexp's realisation, whose two identical axes give repeated poles, and on a
    random stable 24-state system), to rounding."""
    import control
    from zoo_chain import _shared_freqresp

    from rcrid_nodes.controller import cexp
    from rcrid_nodes.lti import freqresp

    rng = np.random.default_rng(5)
    A = rng.standard_normal((24, 24))
    A *= 0.97 / np.max(np.abs(np.linalg.eigvals(A)))
    G = control.ss(A, rng.standard_normal((24, 2)), rng.standard_normal((2, 24)),
                   rng.standard_normal((2, 2)), 4e-4)
    C = cexp()
    f = np.geomspace(0.01, 1249.0, 3001)
    for sys in (C, G):
        two = control.ss(sys.A, sys.B, 2.0 * np.asarray(sys.C), sys.D, sys.dt)
        got = _shared_freqresp([sys, two], f)
        ref = freqresp(sys, f)
        scale = np.max(np.abs(ref), axis=(1, 2))[:, None, None]
        assert np.max(np.abs(got[0] - ref) / scale) < 1e-9
        assert np.max(np.abs(got[1] - freqresp(two, f)) / (2 * scale)) < 1e-9
