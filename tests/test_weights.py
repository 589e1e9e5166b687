"""Weighting filters: bistability checks, the 90 Hz loop-shaping default, YAML loading."""

from __future__ import annotations

from pathlib import Path

import control
import numpy as np
import pytest
import yaml

from rcrid_nodes.errors import SampleTimeMismatchError
from rcrid_nodes.lti import DEFAULT_SAMPLE_TIME as TS
from rcrid_nodes.lti import freqresp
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


@pytest.mark.parametrize(("n_axes", "dt"), [(1, 1e-3), (3, 1e-4)])
def test_default_weights_any_axes_and_rate(n_axes, dt):
    """default_weights(n, dt): n x n, dt carried, the same 90 Hz crossover per axis.

    Independent truth: |ZOH of 1/(m s^2)| = dt^2 cos(t/2) / (4 m sin^2(t/2)), t = w dt.
    """
    w = default_weights(n_axes, dt)
    assert w.n_axes == n_axes and w.dt == dt
    for name in ("Wy", "Wu", "V2", "V1"):
        sys = getattr(w, name)
        assert (sys.ninputs, sys.noutputs, float(sys.dt)) == (n_axes, n_axes, dt), name
    assert (w.W.ninputs, w.V.noutputs) == (2 * n_axes, 2 * n_axes)
    t = 2 * np.pi * 90.0 * dt
    p_nom = dt**2 * np.cos(t / 2) / (4 * 20.0 * np.sin(t / 2) ** 2)
    L = freqresp(w.Wy, [90.0])[0] @ freqresp(w.V1, [90.0])[0]
    np.testing.assert_allclose(np.abs(np.diag(L)) * p_nom, np.ones(n_axes), rtol=1e-9)
    np.testing.assert_array_equal(np.abs(L - np.diag(np.diag(L))), 0.0)


def test_weights_file_carries_its_sample_time(tmp_path):
    d = {"sample_time": 1e-3, "loop_shaping": {"mass_kg": [10.0], "crossover_hz": 40.0,
                                               "lead": {"zero_hz": 15.0, "pole_hz": 120.0}}}
    w = weights_from_dict(d)
    assert (w.n_axes, w.dt) == (1, 1e-3)
    assert weights_from_dict(d, n_axes=1, sample_time=1e-3).dt == 1e-3
    with pytest.raises(SampleTimeMismatchError,
                       match=r"the weights has 0.001 s \(1000 Hz\), the data has 0.0004 s"):
        weights_from_dict(d, sample_time=4e-4)
    with pytest.raises(WeightError, match=r"mass_kg: one number or one per axis \(3\)"):
        weights_from_dict(d, n_axes=3)
    with pytest.raises(WeightError, match=r"weights.sample_time: must be in \[2.5e-05, 0.1\] s"):
        weights_from_dict(d | {"sample_time": 2.0})
    # explicit diagonal weights: one entry per axis
    gain = {"zeros_hz": [], "poles_hz": [], "gain": 1.0}
    spec = {"explicit": {k: {"diag": [gain] * 3} for k in ("Wy", "Wu", "V2", "V1")}}
    assert weights_from_dict(spec, sample_time=1e-4).V1.ninputs == 3
    with pytest.raises(WeightError, match=r"diag: must list one zpk entry per axis \(2\)"):
        weights_from_dict(spec, n_axes=2)
    # the four weights of one set share n and dt
    with pytest.raises(WeightError, match="weight Wu: must be 2x2, got 1x1"):
        Weights(Wy=default_weights().Wy, Wu=default_weights(1).Wu, V2=default_weights().V2,
                V1=default_weights().V1)
    with pytest.raises(WeightError, match="sample times disagree: weight V2 has 0.001 s"):
        Weights(Wy=default_weights().Wy, Wu=default_weights().Wu,
                V2=default_weights(2, 1e-3).V2, V1=default_weights().V1)
