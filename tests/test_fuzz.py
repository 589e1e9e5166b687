"""Fuzz of the bag reader and the parameter loaders: only the named errors, never a crash.

Bounded and deterministic (``derandomize=True``, 40-100 examples each) so it runs in
``make test``. tests/test_bag.py already flips random bytes of a zstd-compressed bag; this
file adds what that one does not reach:

- an uncompressed bag, whose record headers, lengths, opcodes and CRCs are all exposed to
  the byte edits, and cuts at and around every record boundary;
- ``metadata.yaml`` replaced by random YAML documents and by mutations of the real one;
- random JSON (and mutations of the real payloads) on ``/experiment/plan`` and
  ``/controller/cexp``;
- the loaders of every parameter file: ``plan_from_dict``, ``PipelineConfig.from_dict``,
  ``weights_from_dict``, ``controller_from_dict`` and ``check_params_file`` with random
  mappings and with one value of a valid file replaced by a random one (huge integers
  included: YAML reads a long digit string as an int that no float can hold).

Allowed outcomes: success, or the error class the loader documents (``BagError`` for the
bag reader, ``PlanError``, ``PipelineError``, ``WeightError``, ``ValueError`` for
controllers, ``ExperimentError`` for params files). Anything else fails the test.
"""

from __future__ import annotations

import copy
import json
import struct
import warnings
from pathlib import Path

import pytest
import yaml
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from rcrid_nodes.bag import EXPERIMENT_TOPICS, BagWriter, bag_info, iter_raw_messages, read_bag
from rcrid_nodes.cdr import encode_clock, encode_string, encode_xy_stamped
from rcrid_nodes.controller import cexp, controller_from_dict, controller_to_dict
from rcrid_nodes.errors import BagError
from rcrid_nodes.experiment import ExperimentError, check_params_file
from rcrid_nodes.lti import TS_NS
from rcrid_nodes.pipeline import PipelineConfig, PipelineError
from rcrid_nodes.plan import PlanError, plan_from_dict
from rcrid_nodes.weights import DEFAULT_LOOP_SHAPING, WeightError, weights_from_dict

FUZZ = settings(max_examples=60, deadline=None, derandomize=True, database=None,
                suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])

PLAN = {
    "name": "fuzz",
    "period_samples": 100,
    "experiments": [
        {"name": "id_r1x", "purpose": "identification", "condition": "nominal", "excite": ["r1_x"],
         "signs": [1], "grid": {"type": "all", "f_min": 25.0, "f_max": 1000.0},
         "amplitude": {"type": "flat", "rms": 1.0}, "periods": 2, "transient_periods": 1, "seed": 1},
        {"name": "val", "purpose": "validation", "condition": "x_far", "excite": ["r1_y", "r2_x"],
         "signs": [1, -1], "period_samples": 50, "grid": {"type": "log", "n": 5},
         "amplitude": {"type": "breakpoints", "points": [[1, 0.5], [1000, 0.1]]}, "periods": 1},
    ],
}
N = 350  # samples of PLAN

# --------------------------------------------------------------------- value strategies

#: Numbers YAML / JSON can deliver, the awkward ones on purpose.
NUMBERS = st.one_of(
    st.integers(-(2**70), 2**70),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0, -1, 1, 2**63, 10**400, -(10**400), 1e308, -0.0, 1e-320]),
)
SCALARS = st.one_of(st.none(), st.booleans(), NUMBERS, st.text(max_size=12))
KEYS = st.one_of(st.text(max_size=12), st.integers(-3, 3), st.booleans(), st.none())
#: Anything ``yaml.safe_load`` can return (mapping keys of mixed types included).
VALUES = st.recursive(
    SCALARS,
    lambda inner: st.one_of(st.lists(inner, max_size=4), st.dictionaries(KEYS, inner, max_size=4)),
    max_leaves=12,
)
#: Anything ``json.loads`` can return (string keys only).
JSON_VALUES = st.recursive(
    st.one_of(st.none(), st.booleans(), st.integers(-(2**70), 2**70), st.floats(), st.text(max_size=12)),
    lambda inner: st.one_of(st.lists(inner, max_size=4), st.dictionaries(st.text(max_size=8), inner,
                                                                          max_size=4)),
    max_leaves=12,
)


def _paths(obj, prefix=()) -> list[tuple]:
    """Every key path of a nested dict / list."""
    out = [prefix] if prefix else []
    items = obj.items() if isinstance(obj, dict) else enumerate(obj) if isinstance(obj, list) else ()
    for k, v in items:
        out += _paths(v, (*prefix, k))
    return out


def mutations(base, values=VALUES):
    """``base`` with one value (or key) replaced by a random value, or a key dropped / added."""
    paths = _paths(base)

    @st.composite
    def build(draw):
        doc = copy.deepcopy(base)
        path = draw(st.sampled_from(paths))
        parent = doc
        for k in path[:-1]:
            parent = parent[k]
        action = draw(st.sampled_from(["replace", "replace", "drop", "add"]))
        if action == "replace":
            parent[path[-1]] = draw(values)
        elif action == "drop":
            del parent[path[-1]]
        elif isinstance(parent, dict):
            parent[draw(KEYS)] = draw(values)
        else:
            parent.append(draw(values))
        return doc

    return build()


def expect(fn, arg, allowed: tuple[type[BaseException], ...]):
    """Call ``fn(arg)``; only success or one of ``allowed`` is acceptable."""
    try:
        fn(arg)
    except allowed:
        pass


# --------------------------------------------------------------------- parameter loaders


HUGE = 10**400  # `f_min: 1000...0` (400 digits) in a YAML file is this int


def _with(base: dict, path: tuple, value) -> dict:
    doc = copy.deepcopy(base)
    obj = doc
    for k in path[:-1]:
        obj = obj[k]
    obj[path[-1]] = value
    return doc


@FUZZ
@given(st.one_of(VALUES, mutations(PLAN)))
@example({"": None, 0: None})  # mixed key types: sorting the unknown keys used to raise TypeError
@example(_with(PLAN, ("experiments", 0, "grid", "f_min"), HUGE))  # float(HUGE): OverflowError
@example(dict(PLAN, sample_time=HUGE))
def test_plan_from_dict(doc) -> None:
    expect(plan_from_dict, doc, (PlanError,))


@FUZZ
@given(st.one_of(st.dictionaries(KEYS, VALUES, max_size=4),
                 mutations({"order": 8, "rigid_body_poles": 4, "n_starts": 3, "lawson_iterations": 10,
                            "confidence": 0.95, "weights_file": None, "n_bound_frequencies": 2000,
                            "f_bounds_min": 0.5, "f_bounds_max": 1249.0})))
@example({None: None, "": None})
@example({"confidence": HUGE})  # math.isfinite(HUGE): OverflowError
@example({"f_bounds_max": HUGE})
def test_pipeline_config_from_dict(doc) -> None:
    expect(PipelineConfig.from_dict, doc, (PipelineError,))


EXPLICIT = {"explicit": {
    "Wy": {"diag": [{"zeros_hz": [10.0], "poles_hz": [100.0], "gain": 1.0},
                    {"zeros_hz": [], "poles_hz": [], "gain": 2.0}]},
    "Wu": {"A": [[0.5]], "B": [[1.0, 0.0]], "C": [[0.1], [0.0]], "D": [[1.0, 0.0], [0.0, 1.0]]},
    "V2": {"diag": [{"gain": 1.0}, {"gain": 1.0}]},
    "V1": {"diag": [{"gain": 1.0}, {"gain": 1.0}]},
}}


@FUZZ
@given(st.one_of(VALUES, mutations({"loop_shaping": copy.deepcopy(DEFAULT_LOOP_SHAPING)}),
                 mutations(EXPLICIT)))
def test_weights_from_dict(doc) -> None:
    try:
        weights_from_dict(doc)
    except WeightError:
        pass


def _explicit_with(axis0: dict) -> dict:
    doc = copy.deepcopy(EXPLICIT)
    doc["explicit"]["Wy"]["diag"][0] = axis0
    return doc


#: Malformed inputs this fuzz found escaping as TypeError / bare ValueError (now WeightError).
WEIGHTS_KNOWN_BAD = [
    {"loop_shaping": {"mass_kg": None}},  # list(None): TypeError
    {"loop_shaping": {"boost": None}},  # `key in None`: TypeError
    {"loop_shaping": {"crossover_hz": HUGE}},  # np.isfinite(HUGE): TypeError
    _explicit_with({"zeros_hz": None, "poles_hz": [1.0], "gain": 1.0}),  # iterating None
    _explicit_with({"zeros_hz": [None], "poles_hz": [1.0], "gain": 1.0}),  # float(None)
    _explicit_with({"zeros_hz": ["x"], "poles_hz": [1.0], "gain": 1.0}),  # bare ValueError, no place
]


@pytest.mark.parametrize("doc", WEIGHTS_KNOWN_BAD)
def test_weights_known_bad_inputs_give_weight_error(doc) -> None:
    with pytest.raises(WeightError, match="weights"):
        weights_from_dict(doc)


CONTROLLER = controller_to_dict(cexp())
SMALL_CONTROLLER = {"name": "p", "dt": 0.0004, "A": [[0.5]], "B": [[1.0, 0.0]], "C": [[1.0], [0.0]],
                    "D": [[1.0, 0.0], [0.0, 1.0]]}


@FUZZ
@given(st.one_of(VALUES, mutations(SMALL_CONTROLLER), mutations(CONTROLLER)))
@example(dict(SMALL_CONTROLLER, dt=HUGE))  # float(HUGE): OverflowError
@example(dict(SMALL_CONTROLLER, A=[[HUGE]]))
def test_controller_from_dict(doc) -> None:
    # documented: ValueError (no named subclass for controllers)
    expect(controller_from_dict, doc, (ValueError,))


RIG = yaml.safe_load((Path(__file__).resolve().parents[1] / "rcrid_nodes" / "config" / "rig.yaml")
                     .read_text())


@FUZZ
@given(doc=st.one_of(VALUES, mutations(RIG)), text=st.one_of(st.none(), st.text(max_size=40)))
def test_check_params_file(tmp_path_factory, doc, text) -> None:
    p = tmp_path_factory.mktemp("params") / "rig.yaml"
    try:
        p.write_text(text if text is not None else yaml.safe_dump(doc))
    except (yaml.YAMLError, UnicodeEncodeError):  # a value PyYAML cannot write: not a file
        return
    expect(check_params_file, p, (ExperimentError,))


# --------------------------------------------------------------------- bag reader


def _write_bag(bag_dir: Path, plan_json: str, cexp_json: str, compression: str | None = "zstd",
               n: int = N) -> Path:
    with BagWriter(bag_dir, EXPERIMENT_TOPICS, chunk_size=2048, compression=compression) as w:
        w.write("/experiment/plan", 0, encode_string(plan_json))
        w.write("/controller/cexp", 0, encode_string(cexp_json))
        for k in range(n):
            t = k * TS_NS
            w.write("/clock", t, encode_clock(k))
            for j, topic in enumerate(("/stage/y", "/stage/u", "/excitation/r1", "/excitation/r2")):
                w.write(topic, t, encode_xy_stamped(k, 1e-6 * k, -0.5 * j))
    return bag_dir


PLAN_JSON = plan_from_dict(PLAN).to_json()
CEXP_JSON = json.dumps(SMALL_CONTROLLER)


def _read_all_ways(path: Path) -> None:
    """Every reader entry point; only BagError subclasses may escape."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for fn in (read_bag, lambda p: read_bag(p, allow_truncated=True), bag_info,
                   lambda p: list(iter_raw_messages(p, allow_truncated=True))):
            try:
                fn(path)
            except BagError:
                pass


@pytest.fixture(scope="module")
def plain_bag(tmp_path_factory) -> tuple[bytes, list[int]]:
    """Bytes of a valid uncompressed bag and the offset of every top-level record."""
    d = _write_bag(tmp_path_factory.mktemp("plain") / "p", PLAN_JSON, CEXP_JSON, compression=None)
    raw = (d / "p_0.mcap").read_bytes()
    offsets, pos = [], 8
    while pos + 9 <= len(raw) - 8:
        offsets.append(pos)
        op, ln = struct.unpack_from("<BQ", raw, pos)
        pos += 9 + ln
    return raw, offsets


@FUZZ
@given(data=st.data())
def test_uncompressed_bag_byte_edits(tmp_path_factory, plain_bag, data) -> None:
    raw, offsets = plain_bag
    buf = bytearray(raw)
    for _ in range(data.draw(st.integers(1, 4))):
        # aim at record headers (opcode, length) half of the time, anywhere otherwise
        if data.draw(st.booleans()):
            pos = data.draw(st.sampled_from(offsets)) + data.draw(st.integers(0, 16))
        else:
            pos = data.draw(st.integers(0, len(buf) - 1))
        buf[pos % len(buf)] = data.draw(st.integers(0, 255))
    f = tmp_path_factory.mktemp("edit") / "e_0.mcap"
    f.write_bytes(bytes(buf))
    _read_all_ways(f)


@FUZZ
@given(data=st.data())
def test_cuts_at_record_boundaries(tmp_path_factory, plain_bag, data) -> None:
    raw, offsets = plain_bag
    cut = data.draw(st.sampled_from([*offsets, len(raw) - 8, len(raw)])) + data.draw(st.integers(-10, 10))
    f = tmp_path_factory.mktemp("cut") / "c_0.mcap"
    f.write_bytes(raw[: max(0, min(cut, len(raw)))])
    _read_all_ways(f)


@pytest.fixture(scope="module")
def good_bag(tmp_path_factory) -> Path:
    return _write_bag(tmp_path_factory.mktemp("good") / "g", PLAN_JSON, CEXP_JSON)


METADATA_KEYS = ["version", "storage_identifier", "relative_file_paths", "topics_with_message_count",
                 "files", "message_count", "duration", "starting_time"]


@FUZZ
@given(doc=st.one_of(VALUES, st.dictionaries(st.just("rosbag2_bagfile_information"), VALUES, min_size=1)),
       key=st.sampled_from(METADATA_KEYS), value=VALUES, text=st.one_of(st.none(), st.text(max_size=60)),
       mode=st.sampled_from(["random", "mutate", "text"]))
def test_metadata_yaml(tmp_path_factory, good_bag, doc, key, value, text, mode) -> None:
    d = tmp_path_factory.mktemp("meta") / "g"
    d.mkdir()
    (d / "g_0.mcap").write_bytes((good_bag / "g_0.mcap").read_bytes())
    meta = yaml.safe_load((good_bag / "metadata.yaml").read_text())
    if mode == "mutate":
        meta["rosbag2_bagfile_information"][key] = value
        doc = meta
    try:
        out = text if mode == "text" and text is not None else yaml.safe_dump(doc)
    except yaml.YAMLError:
        return
    (d / "metadata.yaml").write_text(out)
    _read_all_ways(d)


@settings(FUZZ, max_examples=50)
@given(plan=st.one_of(JSON_VALUES, mutations(json.loads(PLAN_JSON), JSON_VALUES),
                      st.text(max_size=30)),
       controller=st.one_of(st.just(SMALL_CONTROLLER), JSON_VALUES, mutations(SMALL_CONTROLLER, JSON_VALUES)))
def test_random_json_on_plan_and_controller_topics(tmp_path_factory, plan, controller) -> None:
    def text(v):
        return v if isinstance(v, str) else json.dumps(v)

    d = _write_bag(tmp_path_factory.mktemp("json") / "j", text(plan), text(controller), n=60)
    try:
        read_bag(d)
    except BagError:
        pass


@pytest.mark.parametrize("mass", [[], {}, "ab", None, [20.0] * 9])
def test_weights_mass_of_no_axis_or_too_many_is_named(mass) -> None:
    # found by test_weights_from_dict: an empty mass list gave an IndexError (no axis)
    with pytest.raises(WeightError, match="mass_kg"):
        weights_from_dict({"loop_shaping": {"mass_kg": mass}})
