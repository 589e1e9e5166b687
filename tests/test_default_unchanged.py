"""The default 2x2 stage at 2.5 kHz gives the numbers it gave before issue 11, to 1e-12.

``tests/data/default_2x2_reference.json`` was computed by rcrid *before* the sample time
and the number of axes became properties of the data (commit 28589b3, where both were
module constants): the default plan in closed loop with Cexp on the wafer stage
(``sim_plant``, noise seed 7) -> :func:`rcrid_nodes.pipeline.identify` with the packaged
configuration. It holds every scalar of the summary and, for every result array and the
simulated y / u, its shape, number of finite entries, sum of magnitudes and 24 entries
drawn at random positions (real and imaginary parts), written with ``repr`` (exact).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from conftest import simulated_record

from rcrid_nodes import pipeline
from rcrid_nodes.experiment import config_path
from rcrid_nodes.pipeline import PipelineConfig, identify
from rcrid_nodes.plan import load_plan
from sim_plant.model import NoiseConfig

REFERENCE = Path(__file__).parent / "data" / "default_2x2_reference.json"
RTOL = 1e-12


def _close(a: float, b: float) -> bool:
    return abs(a - b) <= RTOL * max(1.0, abs(a), abs(b))


@pytest.mark.parametrize("parallel", ["threads", "processes"])
def test_default_stage_numbers_are_unchanged(parallel):
    """Threads (the node) and forked workers (``rcrid analyze``) both give the reference."""
    ref = json.loads(REFERENCE.read_text())
    record = simulated_record(load_plan(config_path("default_plan.yaml")), NoiseConfig(seed=7),
                              source="golden")
    pipeline._NOMINAL_CACHE.clear()  # the fit runs in this mode too, not from a cache
    res = identify([record], PipelineConfig.from_yaml(config_path("pipeline.yaml")),
                   parallel=parallel)
    assert "fit (same data as before)" not in res.summary["timings"]
    arrays = dict(res.arrays, y=record.y, u=record.u)
    bad = []
    for key, value in ref["summary"].items():
        if key in ("time_total",):
            continue
        if not _close(float(res.summary[key]), float(value)):
            bad.append(f"summary {key}: {res.summary[key]!r} != {value!r}")
    for key, want in ref["arrays"].items():
        x = np.asarray(arrays[key])
        flat = x.ravel()
        flat = np.concatenate([flat.real, flat.imag]) if np.iscomplexobj(flat) else flat.astype(float)
        fin = np.isfinite(flat)
        if list(x.shape) != want["shape"] or int(fin.sum()) != want["n_finite"]:
            bad.append(f"{key}: shape {x.shape} / {int(fin.sum())} finite, "
                       f"reference {want['shape']} / {want['n_finite']}")
            continue
        if not _close(float(np.sum(np.abs(flat[fin]))), want["sum_abs"]):
            bad.append(f"{key}: sum of magnitudes {np.sum(np.abs(flat[fin]))!r} != {want['sum_abs']!r}")
        for i, v in want["at"].items():
            got, v = float(flat[int(i)]), float(v)
            if not (np.isnan(got) and np.isnan(v)) and not (got == v or _close(got, v)):
                bad.append(f"{key}[{i}]: {got!r} != {v!r}")
    assert not bad, "\n".join(bad[:20])
    # the reference is what the paper-shaped default gives: an informative set
    assert 0.85 < res.summary["gamma"] < 0.95 and res.summary["gamma_guaranteed"]
