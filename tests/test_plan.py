"""Experiment plans and multisines: spectra checked with the DFT, errors by message."""

from __future__ import annotations

import json

import numpy as np
import pytest

from rcrid_nodes.plan import (
    CHANNELS,
    Plan,
    PlanError,
    excitation_signal,
    grid_lines,
    load_plan,
    plan_from_dict,
    plan_signal,
)


def _plan(**over):
    d = {
        "period_samples": 2500,
        "experiments": [
            {"name": "id_x", "excite": ["r1_x"], "grid": {"type": "all", "f_min": 1, "f_max": 1000},
             "amplitude": {"type": "flat", "rms": 2.0}, "periods": 3, "transient_periods": 1, "seed": 4},
            {"name": "val", "purpose": "validation", "condition": "x_far", "excite": ["r2_y"],
             "period_samples": 5000, "grid": {"type": "odd", "f_max": 600},
             "amplitude": {"type": "breakpoints", "points": [[1, 1e-6], [600, 4e-6]]}, "periods": 2},
        ],
    }
    d.update(over)
    return plan_from_dict(d)


def test_multisine_spectrum_is_exact_on_the_lines():
    plan = _plan()
    e = plan.experiment("id_x")
    r = excitation_signal(e)
    assert r.shape == (4 * 2500, 4)
    # only the excited channel is non-zero, and the signal is periodic
    assert np.all(r[:, [0, 1, 3]] == 0)
    np.testing.assert_allclose(r[:2500, 2], r[2500:5000, 2], atol=1e-14)
    X = np.fft.rfft(r[2500:5000, 2]) * 2 / 2500
    lines = np.asarray(e.lines)
    assert lines[0] == 1 and lines[-1] == 1000 and lines.size == 1000
    np.testing.assert_allclose(np.abs(X[lines]), 2.0 * np.sqrt(2 / 1000), rtol=1e-10)
    off = np.setdiff1d(np.arange(X.size), lines)
    assert np.max(np.abs(X[off])) < 1e-12
    # flat rms in engineering units
    assert np.std(r[:, 2]) == pytest.approx(2.0, rel=1e-9)
    np.testing.assert_allclose(np.angle(X[lines]), np.angle(np.exp(1j * e.phases("r1_x"))), atol=1e-9)


def test_odd_grid_and_breakpoint_amplitudes():
    e = _plan().experiment("val")
    f = e.frequencies
    np.testing.assert_allclose(f[:3], [0.5, 1.5, 2.5])
    assert f[-1] <= 600 and np.all(np.asarray(e.lines) % 2 == 1)
    a = e.line_amplitudes()
    assert a[0] == pytest.approx(1e-6, rel=1e-12)  # below the first breakpoint: held
    i = int(np.searchsorted(f, 300.5))
    assert a[i] == pytest.approx(1e-6 * 4 ** (np.log(300.5) / np.log(600)), rel=1e-9)
    X = np.fft.rfft(excitation_signal(e)[5000:10000, 1]) * 2 / 5000
    np.testing.assert_allclose(np.abs(X[np.asarray(e.lines)]), a, rtol=1e-9)


def test_log_grid_is_sorted_unique_and_bounded():
    k = grid_lines({"type": "log", "f_min": 1, "f_max": 1000, "n": 300}, 2500)
    assert np.all(np.diff(k) > 0) and k[0] == 1 and k[-1] == 1000 and 300 <= k.size <= 310


def test_schedule_and_global_samples():
    plan = _plan()
    assert plan.total_samples == 4 * 2500 + 3 * 5000
    assert plan.conditions == [(0, "nominal"), (10000, "x_far")]
    assert plan.experiment("val").start_sample == 10000
    assert plan_signal(plan).shape == (plan.total_samples, len(CHANNELS))


def test_orthogonal_multisines_share_phases_and_are_invertible():
    common = {"excite": ["r1_x", "r1_y"], "grid": {"type": "all", "f_max": 500}, "seed": 9,
              "amplitude": {"type": "flat", "rms": 1.0}, "periods": 2}
    plan = plan_from_dict({"experiments": [dict(common, name="a", signs=[1, 1]),
                                           dict(common, name="b", signs=[1, -1])]})
    a, b = plan.experiments
    ra, rb = excitation_signal(a), excitation_signal(b)
    Xa = np.fft.rfft(ra[2500:5000, 2:], axis=0)[np.asarray(a.lines)]
    Xb = np.fft.rfft(rb[2500:5000, 2:], axis=0)[np.asarray(b.lines)]
    U = np.stack([Xa, Xb], axis=-1)  # (lines, channel, experiment)
    assert np.min(np.abs(np.linalg.det(U))) > 1e-6 * np.max(np.abs(U)) ** 2


def test_json_round_trip_is_exact():
    plan = _plan()
    again = Plan.from_json(plan.to_json())
    assert again == plan
    np.testing.assert_array_equal(plan_signal(again), plan_signal(plan))
    d = json.loads(plan.to_json())
    d["experiments"][0]["lines"][0] = 7
    with pytest.raises(PlanError, match="lines: stored value disagrees"):
        Plan.from_json(json.dumps(d))


@pytest.mark.parametrize(
    ("change", "match"),
    [
        ({"bogus": 1}, r"unknown keys \['bogus'\]"),
        ({"sample_time": 1e-6}, r"sample_time: must be in \[2.5e-05, 0.1\] s"),
        ({"sample_time": 0.5}, r"sample_time: must be in \[2.5e-05, 0.1\] s"),
        ({"sample_time": 4.0000001e-4}, "sample_time: must be a whole number of nanoseconds"),
        ({"axes": ["x", "x"]}, "axes: names must be distinct"),
        ({"axes": []}, "axes: must be a list of 1 to 8"),
        ({"axes": [f"a{i}" for i in range(9)]}, "axes: must be a list of 1 to 8"),
        ({"axes": ["x-1"]}, r"axis name 'x-1' must be"),
        ({"axes": ["q"]}, r"unknown channel 'r1_x'; valid: \('r2_q', 'r1_q'\)"),
        ({"experiments": []}, "experiments: must be a non-empty list"),
        ({"experiments": [{"name": "e", "excite": ["r3_x"]}]}, "unknown channel 'r3_x'"),
        ({"experiments": [{"name": "e", "excite": ["r1_x"], "periods": 0}]}, r"periods: must be in \[1"),
        ({"experiments": [{"name": "e", "excite": ["r1_x"], "periods": "4"}]}, "must be an integer"),
        ({"experiments": [{"name": "e", "excite": ["r1_x"], "signs": [1, 1]}]}, "one entry per excited"),
        ({"experiments": [{"name": "e", "excite": ["r1_x"], "grid": {"type": "all", "f_min": 2000}}]},
         r"f_min: must be in \[0, 1250\], got 2000"),
        ({"experiments": [{"name": "e", "excite": ["r1_x"],
                           "amplitude": {"type": "flat", "rms": float("nan")}}]}, "rms: must be finite"),
        ({"experiments": [{"name": "e", "excite": ["r1_x"]}, {"name": "e", "excite": ["r1_y"]}]},
         "duplicate experiment name"),
    ],
)
def test_bad_plans_are_named(change, match):
    d = {"experiments": [{"name": "e", "excite": ["r1_x"]}]}
    d.update(change)
    with pytest.raises(PlanError, match=match):
        plan_from_dict(d)


def test_load_plan_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="plan file not found"):
        load_plan(tmp_path / "none.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("experiments: [\n")
    with pytest.raises(PlanError, match="not valid YAML"):
        load_plan(bad)


@pytest.mark.parametrize(("axes", "dt"), [(["z"], 1e-3), (["x", "y", "rz"], 1e-4)])
def test_plan_any_axes_and_rate(axes, dt):
    """Channels r2_<axis>..., r1_<axis>...; lines at k / (N dt); the DFT of each column."""
    n = len(axes)
    period = 1000
    d = {"sample_time": dt, "axes": axes, "period_samples": period, "experiments": [
        {"name": f"id_{a}", "excite": [f"r1_{a}"], "grid": {"type": "all", "f_min": 0.0,
                                                            "f_max": 0.2 / dt},
         "amplitude": {"type": "flat", "rms": 1.0}, "periods": 2, "transient_periods": 1, "seed": 3}
        for a in axes] + [{"name": "val", "purpose": "validation", "excite": [f"r2_{axes[-1]}"],
                            "amplitude": {"type": "flat", "rms": 1e-6}, "periods": 2}]}
    plan = plan_from_dict(d)
    assert (plan.axes, plan.n_axes, plan.sample_time) == (tuple(axes), n, dt)
    assert plan.channels == tuple(f"r2_{a}" for a in axes) + tuple(f"r1_{a}" for a in axes)
    r = plan_signal(plan)
    assert r.shape == (plan.total_samples, 2 * n)
    for i, e in enumerate(plan.experiments[:n]):
        assert e.channel_indices == (n + i,)
        # 0.2 fs = 200 bins of a 1000-sample period, at k / (N dt) Hz
        np.testing.assert_allclose(e.frequencies, np.arange(1, 201) / (period * dt))
        seg = r[e.steady_start:e.steady_start + period]
        X = np.fft.rfft(seg, axis=0) * 2 / period
        np.testing.assert_allclose(np.abs(X[1:201, n + i]), np.full(200, np.sqrt(2 / 200)), rtol=1e-12)
        assert np.max(np.abs(np.delete(seg, n + i, axis=1))) == 0.0
        rng = np.random.default_rng([3, n + i])  # phases: seed and index in plan.channels
        np.testing.assert_allclose(np.angle(X[1:201, n + i]),
                                   np.angle(np.exp(1j * rng.uniform(0, 2 * np.pi, 200))), atol=1e-9)
    assert plan.experiments[-1].channel_indices == (n - 1,)
    again = Plan.from_json(plan.to_json())
    assert again == plan and json.loads(plan.to_json())["axes"] == axes


def test_default_plan_json_gains_only_the_axes_key():
    """A plan without sample_time / axes resolves as before issue 11 plus "axes": ["x", "y"]."""
    plan = _plan()
    d = json.loads(plan.to_json())
    assert d.pop("axes") == ["x", "y"] and d["sample_time"] == 4e-4
    assert plan.channels == CHANNELS == ("r2_x", "r2_y", "r1_x", "r1_y")
