"""The "what can go wrong" catalogue (docs/errors.md), one test per row, through real files.

Every bad input is built as a real file (bag directory, YAML, JSON) and handed to the real
command in a subprocess (``rcrid analyze``, ``rcrid experiment`` up to its input checks,
which come before any node is started) or, where no command reads it offline, to the
library loader. Each row checks

- the exit status (non-zero, except the one row where reading on is the right answer),
- that the message names the problem and where (bag path, topic, sample index, key, file),
- that nothing recorded is lost: the input files are byte-identical afterwards and the
  output folder holds no ``results.json`` claiming a complete result.

The bags come from one offline closed-loop simulation of a short plan (two identification
and two validation experiments, 4500 samples), written with ``BagWriter`` as the recorder
writes them; the commands run two at a time in a module fixture.
"""

from __future__ import annotations

import hashlib
import json
import re
import shutil
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import control
import numpy as np
import pytest
import yaml

from rcrid_nodes.bag import EXPERIMENT_TOPICS, BagWriter
from rcrid_nodes.cdr import encode_clock, encode_string, encode_xy_stamped
from rcrid_nodes.controller import cexp, controller_to_json, load_controller
from rcrid_nodes.experiment import ExperimentError, check_params_file
from rcrid_nodes.lti import TS_NS
from rcrid_nodes.plan import load_plan, plan_from_dict, plan_signal

RCRID = str(Path(sys.executable).parent / "rcrid")
REPO = Path(__file__).resolve().parents[1]
SAMPLE_TOPICS = ("/stage/y", "/stage/u", "/excitation/r1", "/excitation/r2")


def _experiments(id_periods: int = 2) -> list[dict]:
    ident = [
        {"name": f"id_{ch}", "purpose": "identification", "condition": "nominal", "excite": [ch],
         "signs": [1], "grid": {"type": "all", "f_min": 10.0, "f_max": 1000.0},
         "amplitude": {"type": "flat", "rms": 2.0}, "periods": id_periods, "transient_periods": 1,
         "seed": 1}
        for ch in ("r1_x", "r1_y")
    ]
    val = [
        {"name": f"val_{ch}", "purpose": "validation", "condition": "x_far", "excite": [ch],
         "signs": [1], "period_samples": 500, "grid": {"type": "odd", "f_min": 5.0, "f_max": 1000.0},
         "amplitude": {"type": "flat", "rms": 2.0}, "periods": 2, "transient_periods": 1, "seed": 2}
        for ch in ("r1_x", "r1_y")
    ]
    return ident + val


#: 2 identification (3 x 250 samples) + 2 validation (3 x 500) experiments: 4500 samples.
PLAN = {"name": "catalogue", "sample_time": 0.0004, "period_samples": 250,
        "experiments": _experiments()}
#: The same with one steady-state period per identification experiment (no noise estimate).
PLAN_ONE_PERIOD = dict(PLAN, name="one_period", experiments=_experiments(id_periods=1))
#: Pipeline options that keep the rows which reach the fit short.
FAST_CONFIG = {"n_starts": 1, "lawson_iterations": 0, "n_bound_frequencies": 50}


# ------------------------------------------------------------------------------ inputs


@dataclass
class Simulated:
    plan_json: str
    cexp_json: str
    signals: dict[str, np.ndarray]

    @property
    def n(self) -> int:
        return self.signals["/stage/y"].shape[0]


def simulate(plan_dict: dict) -> Simulated:
    from sim_plant.model import NoiseConfig, simulate_closed_loop

    plan = plan_from_dict(plan_dict)
    C = cexp()
    r = plan_signal(plan)
    sim = simulate_closed_loop(C, r, plan.conditions, NoiseConfig())
    return Simulated(plan.to_json(), controller_to_json(C),
                     {"/stage/y": sim["y"], "/stage/u": sim["u"], "/excitation/r1": r[:, 2:],
                      "/excitation/r2": r[:, :2]})


def write_bag(
    bag_dir: Path,
    sim: Simulated,
    *,
    types: dict[str, str] | None = None,
    omit: tuple[str, ...] = (),
    values: dict[str, np.ndarray] | None = None,
    ks: dict[str, list[int]] | None = None,
    raw: dict[tuple[str, int], bytes] | None = None,
    n: int | None = None,
    plan_json: str | None = None,
    cexp_json: str | None = None,
) -> Path:
    """Write ``sim`` as the recorder does, with the requested faults."""
    topics = {t: ty for t, ty in dict(EXPERIMENT_TOPICS, **(types or {})).items() if t not in omit}
    signals = dict(sim.signals, **(values or {}))
    ks, raw = ks or {}, raw or {}
    with BagWriter(bag_dir, topics, chunk_size=64 * 1024) as w:
        if "/experiment/plan" in topics:
            w.write("/experiment/plan", 0, encode_string(plan_json or sim.plan_json))
        if "/controller/cexp" in topics:
            w.write("/controller/cexp", 0, encode_string(cexp_json or sim.cexp_json))
        for i in range(sim.n if n is None else n):
            t = i * TS_NS
            if "/clock" in topics:
                w.write("/clock", t, encode_clock(i))
            for topic in SAMPLE_TOPICS:
                seq = ks.get(topic)
                if topic not in topics or (seq is not None and i >= len(seq)):
                    continue
                k = i if seq is None else seq[i]
                data = raw.get((topic, i))
                if data is None:
                    v = signals[topic]
                    j = min(k, v.shape[0] - 1)
                    data = encode_xy_stamped(k, float(v[j, 0]), float(v[j, 1]))
                w.write(topic, t, data)
    return bag_dir


def chunk_ranges(mcap: Path) -> list[tuple[int, int]]:
    """(start, end) byte range of every chunk record, from the mcap library's index."""
    from mcap.reader import make_reader

    with mcap.open("rb") as fh:
        idx = make_reader(fh).get_summary().chunk_indexes
    return [(c.chunk_start_offset, c.chunk_start_offset + c.chunk_length) for c in idx]


def digest(paths: list[Path]) -> dict[str, str]:
    """sha256 of every file under ``paths`` (what must survive a failed command unchanged)."""
    out = {}
    for p in paths:
        for f in sorted([p] if p.is_file() else p.rglob("*")):
            if f.is_file():
                out[str(f)] = hashlib.sha256(f.read_bytes()).hexdigest()
    return out


# ------------------------------------------------------------------------------ rows


@dataclass
class Row:
    """One catalogue row run through a command: what is built, what must be seen."""

    name: str
    build: object  # (case_dir, ctx) -> (argv, inputs to keep unchanged, output dir)
    exit_status: int
    error: str  # exception class named on stderr
    where: list[str] = field(default_factory=list)  # regexes the message must match
    complete: bool = False  # True only for the row that reads on with a warning


def _analyze(bag: Path, out: Path, *extra: str) -> list[str]:
    return [RCRID, "analyze", str(bag), "-o", str(out), "--no-plots", *extra]


def _config(d: Path, **cfg) -> Path:
    p = d / "pipeline.yaml"
    p.write_text(yaml.safe_dump(cfg))
    return p


def _bag_row(**faults):
    def build(d: Path, ctx: dict):
        kw = dict(faults)
        if "values" in kw:  # {"topic": "nan@k"} -> that value at sample k, channel 0
            kw["values"] = _inject(ctx["sim"], kw["values"])
        bag = write_bag(d / "bag", ctx["sim"], **kw)
        return _analyze(bag, d / "out", "-q"), [bag], d / "out"
    return build


def _build_truncated(d: Path, ctx: dict):
    bag = d / "good"
    shutil.copytree(ctx["good"], bag)
    mcap = bag / "good_0.mcap"
    data = mcap.read_bytes()
    s, e = chunk_ranges(mcap)[2]
    mcap.write_bytes(data[: (s + e) // 2])  # cut mid-chunk 2: no summary, metadata.yaml kept
    return _analyze(bag, d / "out", "-q"), [bag], d / "out"


def _build_killed(d: Path, ctx: dict):
    """What a SIGKILLed recorder leaves: no metadata.yaml and a file cut mid-chunk."""
    bag = d / "killed"
    bag.mkdir()
    data = (ctx["good"] / "good_0.mcap").read_bytes()
    s, e = chunk_ranges(ctx["good"] / "good_0.mcap")[3]
    (bag / "killed_0.mcap").write_bytes(data[: (s + e) // 2])
    return _analyze(bag, d / "out", "-q"), [bag], d / "out"


def _build_corrupt(d: Path, ctx: dict):
    bag = d / "bag"
    shutil.copytree(ctx["good"], bag)
    mcap = bag / "good_0.mcap"
    raw = bytearray(mcap.read_bytes())
    s, e = chunk_ranges(mcap)[3]
    raw[e - 100] ^= 0xFF  # inside the compressed data of chunk 3
    mcap.write_bytes(bytes(raw))
    ctx["corrupt_chunk_start"] = s
    return _analyze(bag, d / "out", "-q"), [bag], d / "out"


def _build_metadata_mismatch(d: Path, ctx: dict):
    bag = d / "bag"
    shutil.copytree(ctx["good"], bag)
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())
    for t in meta["rosbag2_bagfile_information"]["topics_with_message_count"]:
        if t["topic_metadata"]["name"] == "/stage/y":
            t["message_count"] = 7
    (bag / "metadata.yaml").write_text(yaml.safe_dump(meta, sort_keys=False))
    return _analyze(bag, d / "out", "-q"), [bag], d / "out"


def _build_no_metadata(d: Path, ctx: dict):
    bag = d / "bag"
    shutil.copytree(ctx["good"], bag)
    (bag / "metadata.yaml").unlink()
    return _analyze(bag, d / "out", "--config", str(_config(d, **FAST_CONFIG))), [bag], d / "out"


def _build_not_stabilizing(d: Path, ctx: dict):
    C = cexp()
    flipped = control.ss(C.A, C.B, -C.C, -C.D, C.dt)  # positive feedback: destabilises P
    bag = write_bag(d / "bag", ctx["sim"], cexp_json=controller_to_json(flipped, name="flipped"))
    return _analyze(bag, d / "out", "--config", str(_config(d, **FAST_CONFIG))), [bag], d / "out"


def _build_too_few_periods(d: Path, ctx: dict):
    bag = write_bag(d / "bag", ctx["sim_one_period"])
    return _analyze(bag, d / "out"), [bag], d / "out"


def _config_row(text: str):
    def build(d: Path, ctx: dict):
        cfg = d / "pipeline.yaml"
        cfg.write_text(text)
        return _analyze(ctx["good"], d / "out", "-q", "--config", str(cfg)), [ctx["good"], cfg], d / "out"
    return build


def _weights_row(weights: dict):
    def build(d: Path, ctx: dict):
        wf = d / "weights.yaml"
        wf.write_text(yaml.safe_dump(weights))
        cfg = _config(d, weights_file=str(wf))
        argv = _analyze(ctx["good"], d / "out", "-q", "--config", str(cfg))
        return argv, [ctx["good"], cfg, wf], d / "out"
    return build


def _experiment_argv(d: Path, plan: Path, params: Path | None = None) -> list[str]:
    argv = [RCRID, "experiment", "--plan", str(plan), "--output-dir", str(d / "bags"),
            "--bag-name", "run", "--start-timeout", "1", "--stall-timeout", "0.5"]
    return argv + (["--params", str(params)] if params else [])


def _plan_row(edit):
    def build(d: Path, ctx: dict):
        plan = json.loads(json.dumps(PLAN))
        edit(plan)
        p = d / "plan.yaml"
        p.write_text(yaml.safe_dump(plan, sort_keys=False))
        return _experiment_argv(d, p), [p], d / "bags"
    return build


def _params_row(text: str):
    def build(d: Path, ctx: dict):
        plan = d / "plan.yaml"
        plan.write_text(yaml.safe_dump(PLAN, sort_keys=False))
        params = d / "rig.yaml"
        params.write_text(text)
        return _experiment_argv(d, plan, params), [plan, params], d / "bags"
    return build


def _set(path: str, value):
    def edit(plan: dict) -> None:
        keys = path.split(".")
        obj = plan
        for k in keys[:-1]:
            obj = obj[int(k)] if isinstance(obj, list) else obj[k]
        obj[keys[-1]] = value
    return edit


def _drop(seq_len: int, k: int) -> list[int]:
    return [i for i in range(seq_len) if i != k]


N = 4500
ROWS = [
    # ---- bags (rcrid analyze)
    Row("truncated_bag", _build_truncated, 1, "TruncatedBagError",
        [r"good: truncated bag \(good_0\.mcap: file ends inside a record \(opcode 0x06\) at byte \d+",
         r"\d+ complete messages in 2 chunks were recovered", r"allow_truncated=True"]),
    Row("killed_recorder_bag", _build_killed, 1, "TruncatedBagError",
        [r"killed: truncated bag \(killed_0\.mcap", r"in 3 chunks were recovered"]),
    Row("corrupt_chunk", _build_corrupt, 1, "CorruptBagError",
        [r"good_0\.mcap: record at byte \d+ \(chunk 3\): chunk (fails its CRC|does not decompress)"]),
    Row("no_metadata", _build_no_metadata, 0, "MissingMetadataWarning",
        [r"bag: no metadata\.yaml", r"reading good_0\.mcap directly", r"ros2 bag reindex .*bag -s mcap"],
        complete=True),
    Row("metadata_mismatch", _build_metadata_mismatch, 1, "MetadataMismatchError",
        [r"bag: metadata\.yaml disagrees with the MCAP data: /stage/y: metadata "
         r"\('geometry_msgs/msg/PointStamped', 7\) vs mcap \('geometry_msgs/msg/PointStamped', 4500\)"]),
    Row("missing_sample_topic", _bag_row(omit=("/stage/u",)), 1, "MissingTopicError",
        [r"bag: topic /stage/u \(geometry_msgs/msg/Vector3Stamped\) missing; the bag has"]),
    Row("missing_plan_topic", _bag_row(omit=("/experiment/plan",)), 1, "MissingTopicError",
        [r"bag: topic /experiment/plan \(std_msgs/msg/String\) missing"]),
    Row("wrong_message_type", _bag_row(types={"/stage/y": "geometry_msgs/msg/Vector3Stamped"}), 1,
        "WrongMessageTypeError",
        [r"bag: topic /stage/y has type geometry_msgs/msg/Vector3Stamped, "
         r"expected geometry_msgs/msg/PointStamped"]),
    Row("nan_sample", _bag_row(values={"/stage/y": "nan@1234"}), 1, "NonFiniteSampleError",
        [r"bag: topic /stage/y: non-finite value \[nan, .*\] at sample index 1234"]),
    Row("inf_sample", _bag_row(values={"/excitation/r1": "inf@777"}), 1, "NonFiniteSampleError",
        [r"bag: topic /excitation/r1: non-finite value \[.*inf.*\] at sample index 777"]),
    Row("wrong_vector_size", _bag_row(raw={("/stage/u", 100): encode_xy_stamped(100, 0.0, 0.0)[:44]}),
        1, "BagError",
        [r"bag: topic /stage/u: message 100: stamped sample: expected 52 bytes .*got 44"]),
    Row("sample_index_gap", _bag_row(ks={"/stage/u": _drop(N + 1, 2000)}), 1, "SampleIndexError",
        [r"bag: topic /stage/u: gap: sample index 2000 missing \(after message 1999, index 1999\)"]),
    Row("late_duplicate_sample", _bag_row(ks={"/stage/y": [*range(2001), 2000, *range(2001, N)]}), 1,
        "SampleIndexError", [r"bag: topic /stage/y: duplicate of sample index 2000 at message 2001"]),
    Row("topic_ranges_differ", _bag_row(ks={"/excitation/r2": list(range(N - 5))}), 1,
        "IndexRangeMismatchError",
        [r"bag: sample topics cover different index ranges: .*/excitation/r2 0\.\.4494"]),
    Row("fewer_samples_than_plan", _bag_row(n=N - 500), 1, "IndexRangeMismatchError",
        [r"bag: the plan has 4500 samples, the bag holds /stage/y 0\.\.3999"]),
    Row("bad_plan_json", _bag_row(plan_json='{"experiments": [{"name": "x", "excite": ["r9"]}]}'), 1,
        "BagError", [r"bag: topic /experiment/plan: plan: experiment 'x'\.excite: unknown channel 'r9'"]),
    Row("bad_controller_json",
        _bag_row(cexp_json=json.dumps({"dt": 1.0, "A": [], "B": [], "C": [], "D": [[1, 0], [0, 1]]})),
        1, "BagError", [r"bag: topic /controller/cexp: controller dt: must be in \[2\.5e-05, 0\.1\] s "
                        r"\(40 kHz to 10 Hz\), got 1\.0"]),
    Row("controller_not_stabilizing", _build_not_stabilizing, 1, "NotStabilizingError",
        [r"\] .* fit\n", r"the controller does not stabilize any fitted order-8 model"]),
    Row("too_few_periods", _build_too_few_periods, 1, "MissingPeriodsError",
        [r"\] .* frf\n", r"bag: experiment 'id_r1_x' has 1 steady-state period\(s\); the noise "
         r"covariance needs at least 2"]),
    # ---- pipeline configuration (rcrid analyze --config)
    Row("config_unknown_key", _config_row("order: 8\nmodel_order: 9\n"), 1, "PipelineError",
        [r"pipeline config: unknown keys \['model_order'\]; allowed: \[.*'order'"]),
    # ---- weights (weights_file of the pipeline configuration)
    Row("weights_unknown_key", _weights_row({"loop_shaping": {"crossover": 90.0}}), 1, "WeightError",
        [r"weights file .*weights\.yaml: weights\.loop_shaping: unknown keys \['crossover'\]"]),
    Row("weights_not_bistable",
        _weights_row({"explicit": {
            "Wy": {"diag": [{"zeros_hz": [-5.0], "poles_hz": [50.0], "gain": 1.0},
                            {"zeros_hz": [], "poles_hz": [], "gain": 1.0}]},
            **{w: {"diag": [{"gain": 1.0}, {"gain": 1.0}]} for w in ("Wu", "V2", "V1")}}}),
        1, "WeightError", [r"weights file .*weights\.yaml: weight Wy: not bistable, inverse unstable"]),
    # ---- plan YAML (rcrid experiment: refused before any node starts)
    Row("plan_unknown_key", _plan_row(_set("experiments.0.perods", 2)), 2, "plan",
        [r"plan: experiments\[0\]: unknown keys \['perods'\]; allowed: \["]),
    # ---- rig params file (rcrid experiment --params: check_params_file before any node starts)
    Row("params_unknown_node", _params_row("controler_node:\n  ros__parameters: {stall_timeout: 3.0}\n"),
        2, "params file",
        [r"params file .*rig\.yaml: node names: unknown keys \['controler_node'\]; allowed: \["]),
]
ROW_NAMES = [r.name for r in ROWS]


def _inject(sim: Simulated, spec: dict[str, str]) -> dict[str, np.ndarray]:
    """``{"topic": "nan@k"}``: signals with that value at sample ``k``, channel 0."""
    out = {}
    for topic, what in spec.items():
        val, k = what.split("@")
        arr = sim.signals[topic].copy()
        arr[int(k), 0] = float(val)
        out[topic] = arr
    return out


@pytest.fixture(scope="module")
def ran(tmp_path_factory: pytest.TempPathFactory) -> dict[str, tuple]:
    """Build every row's input and run every command (two at a time)."""
    root = tmp_path_factory.mktemp("catalogue")
    sim = simulate(PLAN)
    assert sim.n == N
    ctx = {"sim": sim, "sim_one_period": simulate(PLAN_ONE_PERIOD)}
    ctx["good"] = write_bag(root / "good", sim)
    jobs = {}
    for row in ROWS:
        d = root / row.name
        d.mkdir()
        argv, inputs, out = row.build(d, ctx)
        jobs[row.name] = (argv, inputs, out, digest(inputs), d)

    def run(name: str) -> subprocess.CompletedProcess:
        argv, *_, d = jobs[name]
        return subprocess.run(argv, capture_output=True, text=True, timeout=300, cwd=d)

    with ThreadPoolExecutor(max_workers=2) as pool:
        procs = dict(zip(jobs, pool.map(run, jobs), strict=True))
    return {name: (procs[name], *jobs[name][1:4], ctx) for name in jobs}


@pytest.mark.parametrize("name", ROW_NAMES)
def test_catalogue_row(ran, name: str) -> None:
    row = next(r for r in ROWS if r.name == name)
    proc, inputs, out, before, _ctx = ran[name]
    err = proc.stderr
    assert proc.returncode == row.exit_status, f"{name}: exit {proc.returncode}\n{err}"
    assert row.error in err, err
    for pattern in row.where:
        assert re.search(pattern, err), f"{name}: {pattern!r} not in stderr:\n{err}"
    assert "Traceback" not in err, err
    # nothing recorded is lost: the inputs are byte-identical after the command
    assert digest(inputs) == before
    if row.complete:  # read on: a full result from complete data, and it says so
        assert json.loads((out / "results.json").read_text())["summary"]["order"] == 8
        return
    assert not (out / "results.json").exists(), f"{name}: a results.json was written"
    if row.exit_status == 2 and "experiment" in proc.args:
        assert not out.exists() or not any(out.rglob("*")), f"{name}: wrote {list(out.rglob('*'))}"


def test_the_bag_path_is_in_every_bag_message(ran) -> None:
    """Bag rows name the bag itself (full path), not only a topic."""
    for name in ("missing_sample_topic", "wrong_message_type", "nan_sample", "sample_index_gap",
                 "wrong_vector_size", "truncated_bag", "corrupt_chunk"):
        proc, inputs, *_ = ran[name]
        assert str(inputs[0]) in proc.stderr, (name, proc.stderr)


# ------------------------------------------------------------------ library-loader rows


def _controller_file(tmp_path: Path, name: str, content: dict | str) -> Path:
    p = tmp_path / name
    p.write_text(content if isinstance(content, str) else json.dumps(content))
    return p


_I2 = [[1.0, 0.0], [0.0, 1.0]]


@pytest.mark.parametrize(
    ("fname", "content", "match"),
    [
        ("continuous.json", {"dt": 0, "A": [], "B": [], "C": [], "D": _I2},
         r"continuous\.json: controller is not discrete-time: dt = 0"),
        ("wrong_dt.json", {"dt": 1.0, "A": [], "B": [], "C": [], "D": _I2},
         r"wrong_dt\.json: controller dt: must be in \[2\.5e-05, 0\.1\] s \(40 kHz to 10 Hz\), got 1\.0"),
        ("odd_dt.json", {"dt": 4.0000001e-4, "A": [], "B": [], "C": [], "D": _I2},
         r"odd_dt\.json: controller dt: must be a whole number of nanoseconds"),
        ("sizes.yaml",
         "dt: 0.0004\nA: [[0.5]]\nB: [[1.0, 0.0, 0.0]]\nC: [[1.0], [0.0]]\nD: [[1, 0], [0, 1]]\n",
         r"sizes\.yaml: controller matrix sizes inconsistent: A \(1, 1\), B \(1, 3\)"),
        ("two_by_three.json", {"dt": 0.0004, "A": [], "B": [], "C": [], "D": np.eye(2, 3).tolist()},
         r"two_by_three\.json: controller must be square n x n .* got 2x3"),
        ("nine_axes.json", {"dt": 0.0004, "A": [], "B": [], "C": [], "D": np.eye(9).tolist()},
         r"nine_axes\.json: controller must be square n x n with 1 <= n <= 8 .* got 9x9"),
        ("nan.json", {"dt": 0.0004, "A": [[float("nan")]], "B": [[1, 0]], "C": [[1], [0]], "D": _I2},
         r"nan\.json: .*(not valid JSON|non-finite|must be finite)"),
        ("missing.json", {"dt": 0.0004, "A": [[0.5]]}, r"missing\.json: controller description misses keys"),
        ("tf.yaml", "num: [1, 2]\nden: [1, 3, 2]\n", r"tf\.yaml: controller description misses keys \['dt'"),
        ("list.json", "[1, 2, 3]", r"list\.json: controller description must be a mapping, got list"),
        ("garbage.json", "{not json", r"garbage\.json: controller JSON is invalid"),
    ],
)
def test_controller_file_not_a_discrete_state_space_system(tmp_path, fname, content, match) -> None:
    p = _controller_file(tmp_path, fname, content)
    before = p.read_bytes()
    with pytest.raises(ValueError, match=match):
        load_controller(p)
    assert p.read_bytes() == before


def _plan_yaml(edit) -> str:
    plan = json.loads(json.dumps(PLAN))
    edit(plan)
    return yaml.safe_dump(plan, sort_keys=False)


def _load_config(path: Path):
    from rcrid_nodes.cli.analyze import load_config  # what `rcrid analyze --config` calls

    return load_config(path)


def _load_weights(path: Path):
    from rcrid_nodes.weights import Weights

    return Weights.from_yaml(path)  # what the pipeline calls for `weights_file`


def _weights_yaml(spec: dict) -> str:
    return yaml.safe_dump(spec)


_EXPLICIT_UNIT = {w: {"diag": [{"gain": 1.0}, {"gain": 1.0}]} for w in ("Wu", "V2", "V1")}

#: (row, loader, file name, content, exception, message regex): rows checked with the loader
#: the command uses, on a real file (one process per row would only add start-up time).
LOADER_ROWS = [
    ("config_wrong_type", _load_config, "pipeline.yaml", "order: eight\n", "PipelineError",
     r"pipeline config: order: must be an integer, got 'eight'"),
    ("config_out_of_range", _load_config, "pipeline.yaml", "confidence: 1.5\n", "PipelineError",
     r"pipeline config: confidence: must be in \(0, 1\), got 1\.5"),
    ("config_not_yaml", _load_config, "pipeline.yaml", "order: [8\n", "PipelineError",
     r"pipeline config .*pipeline\.yaml: not valid YAML"),
    ("config_not_a_mapping", _load_config, "pipeline.yaml", "- 8\n", "PipelineError",
     r"pipeline config: must be a mapping, got list"),
    ("weights_wrong_type", _load_weights, "weights.yaml",
     _weights_yaml({"loop_shaping": {"crossover_hz": "ninety"}}), "WeightError",
     r"weights\.yaml: weights\.loop_shaping\.crossover_hz: must be a number, got 'ninety'"),
    ("weights_out_of_range", _load_weights, "weights.yaml",
     _weights_yaml({"loop_shaping": {"lead": {"zero_hz": 200.0, "pole_hz": 270.0}}}), "WeightError",
     r"weights\.yaml: weight W1: need .*0 < lead\.zero_hz < crossover_hz"),
    ("weights_not_biproper", _load_weights, "weights.yaml",
     _weights_yaml({"explicit": {"Wy": {"diag": [{"zeros_hz": [], "poles_hz": [50.0], "gain": 1.0},
                                                 {"gain": 1.0}]}, **_EXPLICIT_UNIT}}),
     "WeightError", r"weights\.yaml: weight Wy: not bistable, axis 0 is not biproper \(0 zeros, 1 poles\)"),
    ("weights_unstable_pole", _load_weights, "weights.yaml",
     _weights_yaml({"explicit": {"Wy": {"A": [[1.5]], "B": [[1.0, 0.0]], "C": [[1.0], [0.0]],
                                        "D": [[1.0, 0.0], [0.0, 1.0]]}, **_EXPLICIT_UNIT}}),
     "WeightError", r"weights\.yaml: weight Wy: not bistable, unstable pole at z = 1\.5"),
    ("weights_missing_file", _load_weights, "nothere.yaml", None, "WeightError",
     r"weights file .*nothere\.yaml does not exist"),
    ("plan_wrong_type", load_plan, "plan.yaml", _plan_yaml(_set("experiments.1.periods", "two")),
     "PlanError", r"plan: experiment 'id_r1_y'\.periods: must be an integer, got 'two'"),
    ("plan_out_of_range", load_plan, "plan.yaml", _plan_yaml(_set("experiments.2.grid.f_max", 5000.0)),
     "PlanError", r"plan: experiment 'val_r1_x'\.grid\.f_max: must be in \[0, 1250\], got 5000\.0"),
    ("plan_negative_amplitude", load_plan, "plan.yaml",
     _plan_yaml(_set("experiments.3.amplitude", {"type": "flat", "rms": -1.0})),
     "PlanError", r"experiment 'val_r1_y'\.amplitude\.rms: must be >= 0, got -1\.0"),
    ("plan_wrong_size", load_plan, "plan.yaml", _plan_yaml(_set("experiments.0.signs", [1, -1])),
     "PlanError", r"experiment 'id_r1_x'\.signs: must be a list with one entry per excited channel \(1\)"),
    ("plan_not_yaml", load_plan, "plan.yaml", "experiments: [\n", "PlanError",
     r"plan: .*plan\.yaml: not valid YAML"),
    ("params_no_ros_parameters", check_params_file, "rig.yaml", "controller_node:\n  stall_timeout: 3.0\n",
     "ExperimentError",
     r"params file .*rig\.yaml: controller_node: unknown keys \['stall_timeout'\]; "
     r"allowed: \['ros__parameters'\]"),
    ("params_not_yaml", check_params_file, "rig.yaml", "controller_node: [\n", "ExperimentError",
     r"params file .*rig\.yaml: while parsing"),
    ("params_not_a_mapping", check_params_file, "rig.yaml", "- just\n- a list\n", "ExperimentError",
     r"params file .*rig\.yaml: node names: must be a mapping, got list"),
]


@pytest.mark.parametrize(("name", "loader", "fname", "content", "exc", "match"), LOADER_ROWS,
                         ids=[r[0] for r in LOADER_ROWS])
def test_loader_row(tmp_path, name, loader, fname, content, exc, match) -> None:
    p = tmp_path / fname
    if content is not None:
        p.write_text(content)
    before = digest([tmp_path])
    with pytest.raises((ValueError, ExperimentError)) as info:
        loader(p)
    assert type(info.value).__name__ == exc, repr(info.value)
    assert re.search(match, str(info.value)), str(info.value)
    assert digest([tmp_path]) == before


def test_packaged_files_pass_their_loaders() -> None:
    config = REPO / "rcrid_nodes" / "config"
    assert "controller_node" in check_params_file(config / "rig.yaml")
    assert load_plan(config / "default_plan.yaml").total_samples > 0
    if (config / "weights.yaml").is_file():
        _load_weights(config / "weights.yaml")
    if (config / "pipeline.yaml").is_file():
        _load_config(config / "pipeline.yaml")


def test_catalogue_documents_every_row() -> None:
    """docs/errors.md names every exception class the rows produce."""
    doc = (REPO / "docs" / "errors.md").read_text()
    for row in ROWS:
        if row.error[0].isupper():
            assert row.error in doc, row.error
    for cls in ("TruncatedBagError", "CorruptBagError", "MissingMetadataWarning", "PlanError",
                "ExperimentError", "WeightError", "PipelineError", "MissingPeriodsError",
                "NotStabilizingError", "ConfigError", "RigError"):
        assert cls in doc, cls
