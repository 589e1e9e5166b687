"""Weighting filters: bistability checks, the 90 Hz loop-shaping default, YAML loading."""

from __future__ import annotations

from pathlib import Path

import control
import numpy as np
import pytest
import yaml

from rcrid_nodes.lti import TS, freqresp
from rcrid_nodes.weights import (
    DEFAULT_LOOP_SHAPING,
    WeightError,
    Weights,
    check_bistable,
    default_weights,
    weights_from_dict,
)
from sim_plant.model import true_plant_frf

CONFIG = Path(__file__).resolve().parents[1] / "rcrid_nodes" / "config" / "weights.yaml"


def _poles_zeros(sys):
    A, B, C, D = (np.asarray(m) for m in (sys.A, sys.B, sys.C, sys.D))
    if A.size == 0:
        return np.zeros(0), np.zeros(0)
    return np.linalg.eigvals(A), np.linalg.eigvals(A - B @ np.linalg.solve(D, C))


def test_default_weights_are_bistable_loop_shaping():
    w = default_weights()
    f = np.geomspace(0.1, 1249.0, 2000)
    for name in ("Wy", "Wu", "V2", "V1"):
        poles, zeros = _poles_zeros(getattr(w, name))
        assert np.all(np.abs(poles) < 1) and np.all(np.abs(zeros) < 1), name
        assert abs(np.linalg.det(np.asarray(getattr(w, name).D))) > 0, name
    # loop-shaping structure: Wy = W2, V2 = W2^-1, Wu = W1^-1, V1 = W1
    I = np.eye(2)
    np.testing.assert_allclose(freqresp(w.Wy, f) @ freqresp(w.V2, f), np.broadcast_to(I, (f.size, 2, 2)),
                               atol=1e-12)
    np.testing.assert_allclose(freqresp(w.Wu, f) @ freqresp(w.V1, f), np.broadcast_to(I, (f.size, 2, 2)),
                               atol=1e-12)


def test_shaped_nominal_plant_crosses_over_at_90_hz():
    # independent truth: |ZOH of 1/(m s^2)| = Ts^2 cos(t/2) / (4 m sin^2(t/2)), t = w Ts
    w = default_weights()
    f = np.array([90.0])
    W1 = freqresp(w.V1, f)[0]
    W2 = freqresp(w.Wy, f)[0]
    t = 2 * np.pi * 90.0 * TS
    p_nom = TS**2 * np.cos(t / 2) / (4 * 20.0 * np.sin(t / 2) ** 2)
    np.testing.assert_allclose(np.abs(np.diag(W2 @ W1)) * p_nom, [1.0, 1.0], rtol=1e-9)


def test_shaped_true_plant_crosses_over_near_90_hz():
    w = default_weights()
    f = np.linspace(40.0, 180.0, 1401)
    L = freqresp(w.Wy, f) @ true_plant_frf(f) @ freqresp(w.V1, f)
    sv = np.linalg.svd(L, compute_uv=False)
    # crossover of the largest and smallest singular value within 80..100 Hz
    for k in (0, 1):
        fc = f[np.argmax(sv[:, k] < 1.0)]
        assert 80.0 < fc < 100.0, (k, fc)


def test_yaml_config_equals_builtin_default():
    d = yaml.safe_load(CONFIG.read_text())
    assert d["loop_shaping"] == DEFAULT_LOOP_SHAPING
    w_file = Weights.from_yaml(CONFIG)
    w_def = default_weights()
    f = np.geomspace(1, 1000, 50)
    for name in ("Wy", "Wu", "V2", "V1"):
        np.testing.assert_allclose(freqresp(getattr(w_file, name), f),
                                   freqresp(getattr(w_def, name), f), rtol=1e-14)


def _explicit(**override):
    unit = {"diag": [{"zeros_hz": [], "poles_hz": [], "gain": 1.0}] * 2}
    spec = {n: unit for n in ("Wy", "Wu", "V2", "V1")}
    spec.update(override)
    return {"explicit": spec}


def test_explicit_weights_zpk():
    lead = {"diag": [{"zeros_hz": [10.0], "poles_hz": [100.0], "gain": 2.0}] * 2}
    w = weights_from_dict(_explicit(V1=lead))
    # high-frequency gain 2 (Tustin maps s = inf to z = -1), DC gain 2 * 10 / 100
    g = freqresp(w.V1, [1e-6, 1249.9999])
    np.testing.assert_allclose(abs(g[0, 0, 0]), 0.2, rtol=1e-6)
    np.testing.assert_allclose(abs(g[1, 0, 0]), 2.0, rtol=1e-4)


def test_non_bistable_weights_are_rejected_by_name():
    # zero in the right half plane -> non-minimum phase -> unstable inverse
    nmp = {"diag": [{"zeros_hz": [-10.0], "poles_hz": [100.0], "gain": 1.0}] * 2}
    with pytest.raises(WeightError, match="weight Wu: not bistable, inverse unstable"):
        weights_from_dict(_explicit(Wu=nmp))
    unstable = {"diag": [{"zeros_hz": [10.0], "poles_hz": [-5.0], "gain": 1.0}] * 2}
    with pytest.raises(WeightError, match="weight V2: not bistable, unstable pole"):
        weights_from_dict(_explicit(V2=unstable))
    strictly_proper = {"diag": [{"zeros_hz": [], "poles_hz": [5.0], "gain": 1.0}] * 2}
    with pytest.raises(WeightError, match="weight Wy: not bistable, axis 0 is not biproper"):
        weights_from_dict(_explicit(Wy=strictly_proper))
    integrator = control.ss([[1.0]], [[1.0, 0.0]], [[1.0], [0.0]], np.eye(2), TS)
    with pytest.raises(WeightError, match="weight V1: not bistable, unstable pole at z = 1"):
        check_bistable(integrator, "V1")
    singular_d = control.ss([[0.5]], [[1.0, 0.0]], [[1.0], [0.0]], [[1.0, 0.0], [0.0, 0.0]], TS)
    with pytest.raises(WeightError, match="weight Wy: not bistable, not biproper"):
        Weights(Wy=singular_d, Wu=default_weights().Wu, V2=default_weights().V2,
                V1=default_weights().V1)


def test_bad_weight_descriptions():
    with pytest.raises(WeightError, match="exactly one top-level key"):
        weights_from_dict({})
    with pytest.raises(WeightError, match="crossover_hz"):
        weights_from_dict({"loop_shaping": {"crossover_hz": -1}})
    with pytest.raises(WeightError, match="lead.zero_hz < crossover_hz"):
        weights_from_dict({"loop_shaping": {"lead": {"zero_hz": 100.0, "pole_hz": 300.0}}})
    with pytest.raises(WeightError, match="unknown keys"):
        weights_from_dict({"loop_shaping": {"masses": 3}})
    with pytest.raises(WeightError, match="does not exist"):
        Weights.from_yaml("/nonexistent/weights.yaml")
