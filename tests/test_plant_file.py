"""A user's own plant (sim_plant.plant_file): the file format, the examples and the simulators.

Truths used: the examples' matrices are checked against an independent construction
(``control.c2d`` of the continuous transfer functions, times ``z^-1``); the per-sample
simulator against the offline ``control.interconnect`` + ``forced_response`` one; an
exported default stage against the built-in model.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import control
import numpy as np
import pytest
import yaml

from rcrid_nodes.controller import cexp
from rcrid_nodes.errors import RcridError
from rcrid_nodes.lti import freqresp
from sim_plant.model import (
    NOISE_BLOCK,
    WAFER_STAGE,
    NoiseConfig,
    NoiseSource,
    PlantError,
    PlantSimulator,
    StateSpaceCondition,
    StateSpaceStage,
    simulate_closed_loop,
    true_plant,
    true_plant_frf,
)
from sim_plant.plant_file import (
    MAX_PLANT_FILE_BYTES,
    PlantFileError,
    load_plant_file,
    main,
    plant_to_dict,
    write_plant_file,
)
from sim_plant.zoo import EXAMPLE_PLANTS, SISO_1KHZ, THREE_AXIS_10KHZ

REPO = Path(__file__).resolve().parents[1]
EXAMPLES = REPO / "examples" / "plants"
#: (file, cexp mass [kg], crossover [Hz]) of every shipped example.
EXAMPLE_FILES = (("siso_1khz.yaml", 2.0, 20.0), ("three_axis_10khz.yaml", 10.0, 100.0))


def _cexp(mass: float, bandwidth_hz: float, n: int, ts: float) -> control.StateSpace:
    """Cexp for ``n`` axes at ``ts``: the decentralised PID-with-lead the rig uses."""
    return cexp(mass, bandwidth_hz, n_axes=n, sample_time=ts)


def _per_sample(stage: StateSpaceStage, controller: control.StateSpace, r: np.ndarray,
                schedule: tuple, noise: NoiseConfig) -> dict[str, np.ndarray]:
    """PlantSimulator in closed loop with the controller stepped by hand, sample by sample."""
    n = stage.n_axes
    A, B, C, D = (np.asarray(m, float) for m in (controller.A, controller.B, controller.C, controller.D))
    xc = np.zeros(A.shape[0])
    sim = PlantSimulator(schedule, noise, stage=stage)
    y, u = np.empty((r.shape[0], n)), np.empty((r.shape[0], n))
    for k in range(r.shape[0]):
        y[k] = sim.output()
        e = r[k, :n] - y[k]
        u[k] = r[k, n:] + C @ xc + D @ e
        xc = A @ xc + B @ e
        sim.step(u[k])
    return {"y": y, "u": u}


def _references(n: int, count: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.hstack([1e-6 * rng.standard_normal((count, n)), rng.standard_normal((count, n))])


@pytest.mark.parametrize("fname", [f for f, _, _ in EXAMPLE_FILES])
def test_example_file_is_its_truth(fname: str) -> None:
    path = EXAMPLES / fname
    stage = load_plant_file(path)
    raw = yaml.safe_load(path.read_text())  # an independent reader of the same file
    assert stage.condition_names == tuple(raw["conditions"]) and stage.axes == tuple(raw["axes"])
    assert stage.sample_time == raw["sample_time"]
    for cname, mats in raw["conditions"].items():
        P = true_plant(cname, stage=stage)
        assert P.dt == raw["sample_time"]
        for key in "ABCD":
            np.testing.assert_array_equal(np.asarray(getattr(P, key)), np.array(mats[key], float))
    # the shipped file is what the documented export writes today (up to expm rounding)
    built = EXAMPLE_PLANTS[stage.name]
    for cname in stage.condition_names:
        for key in "ABC":
            ref = getattr(built.condition(cname), key)
            np.testing.assert_allclose(getattr(stage.condition(cname), key), ref, rtol=0,
                                       atol=1e-12 * np.abs(ref).max())


def _continuous_truth(inverse_mass: np.ndarray, modes: list[tuple[float, float, np.ndarray, np.ndarray]],
                      ts: float) -> control.StateSpace:
    """Independent truth: c2d (scipy) of ``Minv/s^2 + sum c b^T/(s^2 + 2 zeta w s + w^2)``
    in unscaled coordinates, in series with one sample of delay per input."""
    n = inverse_mass.shape[0]
    parts = [control.ss(np.array([[0.0, 1.0], [0.0, 0.0]]), np.array([[0.0], [1.0]]),
                        np.array([[1.0, 0.0]]), 0.0)]
    rigid = control.ss(np.kron(np.eye(n), parts[0].A), np.kron(inverse_mass, parts[0].B),
                       np.kron(np.eye(n), parts[0].C), np.zeros((n, n)))
    total = control.c2d(rigid, ts, method="zoh")
    for w, zeta, c, b in modes:
        mode = control.ss([[0.0, 1.0], [-w * w, -2 * zeta * w]], np.vstack([np.zeros(n), b]),
                          np.column_stack([c, np.zeros(n)]), np.zeros((n, n)))
        total = control.parallel(total, control.c2d(mode, ts, method="zoh"))
    delay = control.ss(np.zeros((n, n)), np.eye(n), np.eye(n), np.zeros((n, n)), ts)
    return control.series(delay, total)


def test_examples_match_the_physics_they_describe() -> None:
    # SISO 1 kHz: m = 2 kg, 120 Hz (zeta 0.01, residue 0.04), 310 Hz (0.008, 0.03)
    w1, w2 = 2 * np.pi * 120.0, 2 * np.pi * 310.0
    one = np.ones(1)
    cases = [
        (SISO_1KHZ, "nominal", np.array([[0.5]]),
         [(w1, 0.01, 0.2 * one, 0.2 * one), (w2, 0.008, np.sqrt(0.03) * one, np.sqrt(0.03) * one)]),
        (SISO_1KHZ, "shifted", np.array([[1 / 2.1]]),
         [(0.985 * w1, 0.01, 0.2 * one, 0.2 * one),
          (1.01 * w2, 0.008, np.sqrt(0.03) * one, np.sqrt(0.03) * one)]),
    ]
    # 3 axes at 10 kHz: masses 8 / 10 / 12 kg, neighbour coupling 0.002 (doubled when shifted)
    table = [(650.0, 0.010, 0.008, [1.0, 0.6, 0.2]), (820.0, 0.012, 0.006, [-0.3, 1.0, 0.5]),
             (1600.0, 0.020, 0.006, [0.4, -0.5, 1.0]), (3100.0, 0.020, 0.005, [1.0, 1.0, -1.0])]
    for cname, fscale, k in (("nominal", (1, 1, 1, 1), 0.002),
                             ("shifted", (0.985, 1.012, 0.98, 1.02), 0.004)):
        minv = np.array([[1 / 8, k, 0], [k, 1 / 10, k], [0, k, 1 / 12]])
        modes = []
        for (f, zeta, g, d), sc in zip(table, fscale, strict=True):
            v = np.sqrt(g) * np.array(d) / np.linalg.norm(d)
            modes.append((2 * np.pi * f * sc, zeta, v, v))
        cases.append((THREE_AXIS_10KHZ, cname, minv, modes))
    for stage, cname, minv, modes in cases:
        truth = _continuous_truth(minv, modes, stage.sample_time)
        nyq = 0.5 / stage.sample_time
        f = np.concatenate([np.geomspace(1.0, nyq * 0.999, 400), [m[0] / (2 * np.pi) for m in modes]])
        ref = freqresp(truth, f)
        np.testing.assert_allclose(true_plant_frf(f, cname, stage=stage), ref, rtol=1e-8, atol=0,
                                   err_msg=f"{stage.name} {cname}")
        # the Schur-based FRF and a plain batched solve of the same matrices agree
        np.testing.assert_allclose(freqresp(true_plant(cname, stage=stage), f), ref, rtol=1e-8, atol=0)
        assert true_plant(cname, stage=stage).nstates == 2 * minv.shape[0] + 2 * len(modes) + minv.shape[0]


@pytest.mark.parametrize(("fname", "mass", "bandwidth"), EXAMPLE_FILES)
def test_per_sample_and_offline_simulators_agree(fname: str, mass: float, bandwidth: float) -> None:
    stage = load_plant_file(EXAMPLES / fname)
    n = stage.n_axes
    controller = _cexp(mass, bandwidth, n, stage.sample_time)
    count = 3000
    r = _references(n, count, seed=5)
    schedule = ((0, "nominal"), (1234, "shifted"))
    noise = NoiseConfig(measurement_std=5e-9, disturbance_std=0.1, seed=3)
    ref = simulate_closed_loop(controller, r, schedule, noise, stage=stage)
    got = _per_sample(stage, controller, r, schedule, noise)
    for key in ("y", "u"):
        assert ref[key].shape == (count, n)
        scale = np.abs(ref[key]).max()
        assert 0 < scale < 1e3  # the loop is stable and really driven
        np.testing.assert_allclose(got[key], ref[key], rtol=0, atol=1e-9 * scale, err_msg=key)
    # the switch is simulated: all-nominal differs visibly after sample 1234
    nominal = simulate_closed_loop(controller, r, ((0, "nominal"),), noise, stage=stage)
    np.testing.assert_allclose(nominal["y"][:1234], ref["y"][:1234], rtol=0,
                               atol=1e-12 * np.abs(ref["y"]).max())
    assert np.abs(nominal["y"] - ref["y"]).max() > 1e-4 * np.abs(ref["y"]).max()


@pytest.mark.parametrize("fname", [f for f, _, _ in EXAMPLE_FILES])
def test_pipeline_output_is_exact_for_the_examples(fname: str) -> None:
    stage = load_plant_file(EXAMPLES / fname)
    n = stage.n_axes
    sim = PlantSimulator(((0, "nominal"), (7, "shifted")), NoiseConfig(seed=2), stage=stage)
    assert sim.input_delayed
    rng = np.random.default_rng(1)
    for _ in range(20):
        early = sim.next_output()
        sim.step(rng.standard_normal(n))
        np.testing.assert_array_equal(early, sim.output())
    with pytest.raises(PlantError, match=f"must be {n} finite forces"):
        sim.step(np.zeros(n + 1))


def _stage(A, B, C, *, n_axes: int = 1, ts: float = 1e-3, **kw) -> StateSpaceStage:
    D = np.zeros((n_axes, n_axes))
    return StateSpaceStage("t", tuple(f"a{i}" for i in range(n_axes)), ts,
                           (StateSpaceCondition("nominal", A, B, C, D),), **kw)


def test_input_delayed_only_when_structurally_exact() -> None:
    # no delay: y[k+1] depends on u[k]
    direct = _stage(np.array([[1.0]]), np.array([[1.0]]), np.array([[1.0]]))
    assert not PlantSimulator(stage=direct).input_delayed
    # C B = 0 by cancellation only (state 0 and 1 both driven and read): not exact
    cancel = _stage(np.eye(2) * 0.5, np.array([[1.0], [1.0]]), np.array([[1.0, -1.0]]))
    assert (cancel.condition("nominal").C @ cancel.condition("nominal").B).item() == 0.0
    assert not PlantSimulator(stage=cancel).input_delayed
    # a delay state: exact
    delayed = _stage(np.array([[1.0, 1.0], [0.0, 0.0]]), np.array([[0.0], [1.0]]), np.array([[1.0, 0.0]]))
    assert PlantSimulator(stage=delayed).input_delayed


def test_exported_default_stage_gives_the_builtin_samples(tmp_path: Path) -> None:
    path = write_plant_file(WAFER_STAGE, tmp_path / "wafer.yaml", noise=NoiseConfig())
    stage = load_plant_file(path)
    assert stage.condition_names == WAFER_STAGE.condition_names and stage.axes == ("x", "y")
    assert stage.sample_time == WAFER_STAGE.sample_time and stage.noise == NoiseConfig()
    for cname in WAFER_STAGE.condition_names:
        for key in "ABCD":
            np.testing.assert_array_equal(np.asarray(getattr(true_plant(cname, stage=stage), key)),
                                          np.asarray(getattr(true_plant(cname), key)))
    r = _references(2, 1500, seed=8)
    schedule = ((0, "nominal"), (500, "corner"), (1001, "x_far"))
    noise = NoiseConfig(seed=7)
    ref = simulate_closed_loop(cexp(), r, schedule, noise)
    got = simulate_closed_loop(cexp(), r, schedule, noise, stage=stage)
    per_sample = _per_sample(stage, cexp(), r, schedule, noise)
    builtin_per_sample = _per_sample(WAFER_STAGE, cexp(), r, schedule, noise)
    for key in ("y", "u"):
        scale = np.abs(ref[key]).max()
        np.testing.assert_allclose(got[key], ref[key], rtol=0, atol=1e-12 * scale)
        np.testing.assert_array_equal(per_sample[key], builtin_per_sample[key])
    f = np.linspace(1.0, 1250.0, 500)
    np.testing.assert_allclose(true_plant_frf(f, "y_far", stage=stage), true_plant_frf(f, "y_far"),
                               rtol=1e-9, atol=0)


def test_export_command(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "s.yaml"
    assert main(["export", "siso_1khz", str(out)]) == 0
    assert "siso_1khz: 1 axes ['x']" in capsys.readouterr().out
    assert yaml.safe_load(out.read_text()) == plant_to_dict(SISO_1KHZ)
    assert main(["export", "moon", str(out)]) == 2
    assert "unknown plant 'moon'" in capsys.readouterr().err
    # as a user runs it
    proc = subprocess.run([sys.executable, "-m", "sim_plant.plant_file", "check",
                           str(EXAMPLES / "three_axis_10khz.yaml")], capture_output=True, text=True,
                          check=False, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "3 axes ['x', 'y', 'z'], 17 states, Ts = 0.0001 s" in proc.stdout
    assert "input delay (rig pipeline): yes" in proc.stdout
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: b\n")
    proc = subprocess.run([sys.executable, "-m", "sim_plant.plant_file", "check", str(bad)],
                          capture_output=True, text=True, check=False, timeout=120)
    assert proc.returncode == 2 and f"plant file {bad}: missing key 'sample_time'" in proc.stderr


def test_noise_source_for_n_axes() -> None:
    cfg = NoiseConfig(measurement_std=3e-9, disturbance_std=0.05, seed=4)
    for n in (1, 2, 3, 8):
        rows = NoiseSource(cfg, n).values(NOISE_BLOCK - 3, 6)
        scale = np.array([3e-9] * n + [0.05] * n)
        blk0 = np.random.default_rng([4, 0]).standard_normal((NOISE_BLOCK, 2 * n)) * scale
        blk1 = np.random.default_rng([4, 1]).standard_normal((NOISE_BLOCK, 2 * n)) * scale
        np.testing.assert_array_equal(rows, np.vstack([blk0[-3:], blk1[:3]]))
    np.testing.assert_array_equal(NoiseSource(cfg).values(0, 50), NoiseSource(cfg, 2).values(0, 50))
    with pytest.raises(PlantError, match="n_axes must be an integer from 1 to 8"):
        NoiseSource(cfg, 9)


def _doc() -> dict:
    return plant_to_dict(SISO_1KHZ)


def _set(path: tuple, value: object):  # noqa: ANN202 - a mutation of the document
    def mutate(doc: dict) -> None:
        target = doc
        for p in path[:-1]:
            target = target[p]
        if value is KeyError:
            del target[path[-1]]
        else:
            target[path[-1]] = value
    return mutate


_BIG = [[0.0] * 201 for _ in range(201)]
BAD = {
    "missing_key": (_set(("sample_time",), KeyError), "missing key 'sample_time'"),
    "unknown_key": (_set(("delay_samples",), 1), r"unknown keys \['delay_samples'\]"),
    "no_nominal": (lambda d: d["conditions"].pop("nominal"), "'nominal' among them"),
    "missing_matrix": (_set(("conditions", "shifted", "B"), KeyError),
        "condition 'shifted': missing key 'B'"),
    "unknown_matrix_key": (_set(("conditions", "nominal", "E"), [[0.0]]),
        r"condition 'nominal': unknown keys \['E'\]"),
    "ragged": (_set(("conditions", "shifted", "A", 2), [1.0, 2.0]),
        r"condition 'shifted': A: row 2 has 2 entries, row 0 has 7"),
    "text_entry": (_set(("conditions", "nominal", "C", 0, 1), "x"),
        r"condition 'nominal': C\[0\]\[1\]: must be a number"),
    "bool_entry": (_set(("conditions", "nominal", "C", 0, 1), True),
        r"condition 'nominal': C\[0\]\[1\]: must be a number"),
    "nan": (_set(("conditions", "shifted", "A", 3, 3), float("nan")),
        r"condition 'shifted': A\[3\]\[3\]: must be finite"),
    "inf": (_set(("conditions", "nominal", "B", 6, 0), float("inf")),
        r"condition 'nominal': B\[6\]\[0\]: must be finite"),
    "shape": (_set(("conditions", "shifted", "B"), [[0.0, 1.0]] * 7),
        r"condition 'shifted': B has shape 7 x 2, need 7 x 1"),
    "states_differ": (_set(("conditions", "shifted"), {"A": [[1.0]], "B": [[1.0]], "C": [[1.0]]}),
                      r"condition 'shifted': A has shape 1 x 1, need 7 x 7"),
    "too_many_states": (_set(("conditions", "nominal", "A"), _BIG), "A has 201 states, need 1 to 200"),
    "nonzero_D": (_set(("conditions", "nominal", "D"), [[0.5]]), "condition 'nominal': D must be zero"),
    "sample_time_range": (_set(("sample_time",), 1e-6), r"sample_time: must be in \[2.5e-05, 0.1\] s"),
    "sample_time_ns": (_set(("sample_time",), 1.0000001e-3), "must be a whole number of nanoseconds"),
    "sample_time_text": (_set(("sample_time",), "1 ms"), "sample_time must be a number"),
    "too_many_axes": (_set(("axes",), [f"a{i}" for i in range(9)]), "axes must name 1 to 8 axes"),
    "duplicate_axes": (_set(("axes",), ["x", "x"]), "axis names must be distinct"),
    "bad_axis_name": (_set(("axes",), ["x y"]), r"axis name 'x y' must match"),
    "axes_vs_B": (_set(("axes",), ["x", "y"]), r"condition 'nominal': B has shape 7 x 1, need 7 x 2"),
    "bad_condition_name": (lambda d: d["conditions"].update({"a b": d["conditions"]["shifted"]}),
                           "condition name 'a b' must match"),
    "negative_noise": (_set(("noise", "disturbance_std"), -1.0), "noise: NoiseConfig.disturbance_std"),
    "noise_key": (_set(("noise", "seed"), 3), "noise must be a mapping with keys"),
    "name": (_set(("name",), ""), "name must be a non-empty string"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_files_give_named_errors(tmp_path: Path, case: str) -> None:
    mutate, pattern = BAD[case]
    doc = _doc()
    mutate(doc)
    path = tmp_path / f"{case}.yaml"
    path.write_text(yaml.safe_dump(doc, sort_keys=False, default_flow_style=None, width=10**6))
    with pytest.raises(PlantFileError, match=pattern) as info:
        load_plant_file(path)
    assert isinstance(info.value, RcridError) and isinstance(info.value, ValueError)
    assert str(info.value).startswith(f"plant file {path}: ")


def test_unreadable_files(tmp_path: Path) -> None:
    cases = {"missing.yaml": (None, "cannot be read"),
             "syntax.yaml": ("name: [unclosed\n", "not valid YAML"),
             "list.yaml": ("- 1\n- 2\n", "must be a mapping"),
             "empty.yaml": ("", "must be a mapping")}
    for name, (text, pattern) in cases.items():
        path = tmp_path / name
        if text is not None:
            path.write_text(text)
        with pytest.raises(PlantFileError, match=pattern):
            load_plant_file(path)
    big = tmp_path / "big.yaml"
    big.write_text("#" * (MAX_PLANT_FILE_BYTES + 1))
    with pytest.raises(PlantFileError, match="larger than the limit of 4000000 bytes"):
        load_plant_file(big)


def test_state_space_stage_works_everywhere_a_modal_stage_does() -> None:
    from sim_plant.zoo import closed_loop_poles, loop_margins, plant_poles

    st = THREE_AXIS_10KHZ
    K = _cexp(10.0, 100.0, 3, st.sample_time)
    for cname in st.condition_names:
        poles = plant_poles(st, cname)
        np.testing.assert_allclose(np.sort(np.abs(poles)), np.sort(np.abs(np.linalg.eigvals(
            np.asarray(true_plant(cname, stage=st).A)))), atol=1e-7)
        cl = closed_loop_poles(st, cname, K)
        ref = control.feedback(control.series(K, true_plant(cname, stage=st)), np.eye(3))
        np.testing.assert_allclose(np.sort(np.abs(cl)), np.sort(np.abs(np.linalg.eigvals(np.asarray(ref.A)))),
                                   atol=1e-9)
        m = loop_margins(st, cname, K, n_base=4000)
        assert 0 < m.stability_margin < 0.01 and 1.0 < m.ms < 3.0
    with pytest.raises(PlantError, match="controller must be 3x3"):
        loop_margins(st, "nominal", _cexp(10.0, 100.0, 2, st.sample_time))
    with pytest.raises(PlantError, match=r"r must have shape \(N, 6\)"):
        simulate_closed_loop(K, np.zeros((5, 4)), stage=st)
    with pytest.raises(PlantError, match="unknown operating condition 'far'.*stage 'three_axis_10khz'"):
        true_plant("far", stage=st)


def test_npz_plant_file_is_the_yaml_one(tmp_path: Path) -> None:
    yaml_stage = load_plant_file(EXAMPLES / "three_axis_10khz.yaml")
    path = write_plant_file(yaml_stage, tmp_path / "p.npz")
    stage = load_plant_file(path)
    assert (stage.name, stage.axes, stage.sample_time, stage.condition_names, stage.noise,
            stage.description) == (yaml_stage.name, yaml_stage.axes, yaml_stage.sample_time,
                                   yaml_stage.condition_names, yaml_stage.noise, yaml_stage.description)
    with np.load(path) as f:  # the documented layout, read independently
        np.testing.assert_array_equal(f["shifted/B"], np.asarray(true_plant("shifted", stage=yaml_stage).B))
        assert f["axes"].tolist() == ["x", "y", "z"] and float(f["sample_time"]) == 1e-4
    for cname in stage.condition_names:
        for key in "ABCD":
            np.testing.assert_array_equal(getattr(stage.condition(cname), key),
                                          getattr(yaml_stage.condition(cname), key))
    # the same checks as the YAML file
    arrays = dict(np.load(path))
    arrays["shifted/A"] = arrays["shifted/A"].copy()
    arrays["shifted/A"][2, 5] = np.nan
    np.savez(tmp_path / "nan.npz", **arrays)
    with pytest.raises(PlantFileError, match=r"nan.npz: condition 'shifted': A\[2\]\[5\]: must be finite"):
        load_plant_file(tmp_path / "nan.npz")
    del arrays["nominal/C"]
    np.savez(tmp_path / "noc.npz", **arrays)
    with pytest.raises(PlantFileError, match="condition 'nominal': missing key 'C'"):
        load_plant_file(tmp_path / "noc.npz")
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(PlantFileError, match="junk.npz: not a valid .npz archive"):
        load_plant_file(tmp_path / "junk.npz")
    np.savez(tmp_path / "huge.npz", nominal_A=np.zeros(MAX_PLANT_FILE_BYTES // 8 + 1))
    with pytest.raises(PlantFileError, match="bytes uncompressed, more than the limit"):
        load_plant_file(tmp_path / "huge.npz")
    with pytest.raises(PlantFileError, match="cannot be read"):
        load_plant_file(tmp_path / "missing.npz")


@pytest.mark.parametrize(("fname", "mass", "bandwidth"), EXAMPLE_FILES)
def test_cexp_stabilises_the_examples(fname: str, mass: float, bandwidth: float) -> None:
    from sim_plant.zoo import loop_margins

    stage = load_plant_file(EXAMPLES / fname)
    K = _cexp(mass, bandwidth, stage.n_axes, stage.sample_time)
    for cname in stage.condition_names:
        m = loop_margins(stage, cname, K, n_base=20_000)
        # the zoo's requirements (tests/test_zoo.py): stable with margin, modulus margin < 3.5
        assert m.stability_margin > 5e-4 and m.ms < 3.5, (cname, m)
