"""Topic maps (``rcrid analyze --topic-map``): the format, its defaults, and every refusal named."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from rcrid_nodes.errors import ParameterError, TopicMapError
from rcrid_nodes.topic_map import (
    DEFAULT_LOG_TIME_TOLERANCE,
    DEFAULT_STAMP_TOLERANCE,
    IndexSpec,
    load_topic_map,
    topic_map_from_dict,
    topic_map_from_text,
)

REPO = Path(__file__).resolve().parents[1]
EXAMPLES = sorted((REPO / "examples" / "topic_maps").glob("*.yaml"))


def _base() -> dict:
    return {
        "sample_time": 2e-4,
        "index": {"method": "stamp"},
        "roles": {
            "y": {"topic": "/stage/position", "type": "geometry_msgs/PointStamped", "field": "point.{x, y}"},
            "u": {"topic": "/joint_states", "type": "sensor_msgs/msg/JointState", "field": "effort",
                  "select": ["ax", "ay"]},
        },
    }


def test_examples_load() -> None:
    assert EXAMPLES
    for path in EXAMPLES:
        tmap = load_topic_map(path)
        assert {"y", "u"} <= set(tmap.roles), path
        assert tmap.source == f"topic map {path}"


def test_the_forms_of_field_select_and_index() -> None:
    tmap = topic_map_from_dict(_base())
    y, u = tmap.roles["y"], tmap.roles["u"]
    # braces: one scalar path per channel; the type spelled without /msg/ is normalised
    assert y.fields == ("point.x", "point.y") and not y.array and y.select is None
    assert y.msgtype == "geometry_msgs/msg/PointStamped"
    assert u.fields == ("effort",) and u.array and u.select == ("ax", "ay")
    # the top-level index is every role's default, with its documented defaults
    assert y.index == u.index == IndexSpec("stamp", DEFAULT_STAMP_TOLERANCE, None)
    assert DEFAULT_STAMP_TOLERANCE == 0.25
    assert tmap.topics == ("/stage/position", "/joint_states", "/experiment/plan", "/controller/cexp")
    d = _base()
    d["roles"]["u"] = {"topic": "/cmd", "type": "std_msgs/msg/Float64MultiArray", "field": "data",
                       "select": [1, 0], "index": "log_time"}
    d["roles"]["r1"] = {"topic": "/r1", "type": "geometry_msgs/msg/Vector3Stamped",
                        "field": ["vector.x", "vector.y"],
                        "index": {"method": "counter", "field": "layout.data_offset"}}
    d["roles"]["r2"] = {"topic": "/r2", "type": "std_msgs/msg/Float64MultiArray", "field": "data",
                        "index": {"method": "counter", "field": "data[2]", "start": 100}}
    d["index"] = {"method": "stamp", "tolerance": 0.1, "t0": 12.5}
    d["plan_topic"] = "/rig/plan"
    d["controller_topic"] = None
    tmap = topic_map_from_dict(d)
    u, r1, r2 = tmap.roles["u"], tmap.roles["r1"], tmap.roles["r2"]
    assert u.select == (1, 0) and u.index == IndexSpec("log_time", DEFAULT_LOG_TIME_TOLERANCE, None)
    assert r1.fields == ("vector.x", "vector.y")
    assert r1.index == IndexSpec("counter", field="layout.data_offset")
    assert r2.index.start == 100 and r2.index.field == "data[2]"
    assert tmap.roles["y"].index == IndexSpec("stamp", 0.1, 12.5)
    assert tmap.plan_topic == "/rig/plan" and tmap.controller_topic is None
    assert tmap.topics[-1] == "/rig/plan"


def _set(path: str, value):
    def change(d):
        keys = path.split(".")
        for k in keys[:-1]:
            d = d[k]
        if value is _DELETE:
            del d[keys[-1]]
        else:
            d[keys[-1]] = value
    return change


_DELETE = object()


@pytest.mark.parametrize(("change", "words"), [
    (_set("sample_rate", 5000), "unknown keys ['sample_rate']"),
    (_set("sample_time", _DELETE), "missing keys ['sample_time']"),
    (_set("sample_time", 1e-6), "sample_time: must be in [2.5e-05, 0.1] s (40 kHz to 10 Hz), got 1e-06"),
    (_set("sample_time", 1.5e-4 + 1e-13), "sample_time: must be a whole number of nanoseconds"),
    (_set("sample_time", "0.2 ms"), "sample_time: must be a number of seconds, got '0.2 ms'"),
    (_set("roles.u", _DELETE), "roles: missing keys ['u']"),
    (_set("roles.z", {}), "roles: unknown keys ['z']; allowed: ['r1', 'r2', 'u', 'y']"),
    (_set("roles.y.topic", "stage/position"), "roles.y.topic: must be an absolute topic name"),
    (_set("roles.y.type", "PointStamped"), "roles.y.type: must be a message type like"),
    (_set("roles.y.field", "point..x"), "roles.y.field: must be a field path"),
    (_set("roles.y.select", [0, 1]), "roles.y.select: only for a sequence field"),
    (_set("roles.u.select", ["ax", 1]), "roles.u.select: must be all names (strings) or all indices"),
    (_set("roles.u.select", ["ax", "ax"]), "roles.u.select: names a channel twice"),
    (_set("roles.u.frame", "x"), "roles.u: unknown keys ['frame']"),
    (_set("index.method", "sequence"), "index.method: must be one of ['stamp', 'counter', 'log_time']"),
    (_set("index.tolerance", 0.7), "index.tolerance: must be in (0, 0.5], got 0.7"),
    (_set("index.tolerance", 0), "index.tolerance: must be in (0, 0.5], got 0"),
    (_set("index.t0", "start"), "index.t0: must be a number, got 'start'"),
    (_set("index.field", "seq"), "index: unknown keys ['field']"),
    (_set("index", {"method": "counter"}), "index: missing keys ['field']"),
    (_set("index", {"method": "counter", "field": "seq", "start": 1.5}), "index.start: must be an integer"),
    (_set("index", _DELETE), "roles.y: no 'index' (give one at the top level or for the role)"),
    (_set("plan_topic", 3), "plan_topic: must be an absolute topic name"),
])
def test_refusals_name_the_key(change, words: str) -> None:
    d = _base()
    change(d)
    with pytest.raises(TopicMapError) as info:
        topic_map_from_dict(d, source="topic map m.yaml")
    assert str(info.value).startswith("topic map m.yaml"), str(info.value)
    assert words in str(info.value), str(info.value)
    assert isinstance(info.value, ParameterError)


def test_files_not_yaml_missing_or_too_large(tmp_path: Path) -> None:
    with pytest.raises(TopicMapError, match=r"topic map .*nothere.yaml: cannot be read"):
        load_topic_map(tmp_path / "nothere.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("sample_time: [1,\n")
    with pytest.raises(TopicMapError, match=r"bad.yaml: not valid YAML"):
        load_topic_map(bad)
    big = tmp_path / "big.yaml"
    big.write_text("#" * 200_000)
    with pytest.raises(TopicMapError, match=r"larger than the limit .*MAX_TOPIC_MAP_BYTES"):
        load_topic_map(big)
    with pytest.raises(TopicMapError, match=r"must be a mapping"):
        topic_map_from_text("- 1\n- 2\n")
    # YAML 1.2 floats through the safe loader: 2.0e-4 is a number
    ok = tmp_path / "ok.yaml"
    ok.write_text(yaml.safe_dump(_base()).replace("0.0002", "2.0e-4"))
    assert load_topic_map(ok).sample_time == 2e-4
