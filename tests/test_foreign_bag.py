"""Bags recorded by another rig (``ros2 bag record``), read through a topic map (issue 11, item 3).

A ros2_control-style rig at 5 kHz (the wafer stage and Cexp at Ts = 0.2 ms) is played by
writing its bag with ``rosbags`` (not rcrid's writer): ``sensor_msgs/msg/JointState`` on
``/joint_states`` (joints ``gripper, stage_y, stage_x`` in that order: the extra joint
ignored, the order fixed by ``select``), the effort commands as
``std_msgs/msg/Float64MultiArray`` on ``/effort_controller/commands`` (no header: indexed
by receive time), r1 as ``Float64MultiArray`` too, r2 not recorded (the plan gives it),
header stamps on a wall clock with 1 us uniform jitter, receive times 20..60 us later, the
rig idling on after the plan's last sample; plan and controller as files. The truth is the
same simulated data written by rcrid's own writer and read by ``read_bag``: the records
must be equal, and so the results of ``rcrid analyze``.
"""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import yaml
from conftest import simulated_record
from test_identification_node import MINI_PLAN

from rcrid_nodes.bag import read_bag, write_record
from rcrid_nodes.controller import cexp, controller_to_json, save_controller
from rcrid_nodes.errors import (
    MetadataFileMismatchError,
    MissingTopicError,
    PlanMismatchError,
    SampleIndexError,
    SampleTimeMismatchError,
    StampJitterError,
    TopicMapError,
    UnsupportedBagError,
    WrongMessageTypeError,
)
from rcrid_nodes.foreign_bag import read_foreign_bag
from rcrid_nodes.plan import load_plan
from rcrid_nodes.topic_map import load_topic_map, topic_map_from_dict
from sim_plant.model import WAFER_STAGE

RCRID = str(Path(sys.executable).parent / "rcrid")
REPO = Path(__file__).resolve().parents[1]
EXAMPLE_MAP = REPO / "examples" / "topic_maps" / "ros2_control_stage.yaml"
#: Sample time of the foreign rig [s]: 5 kHz.
SAMPLE_TIME = 2e-4
#: The mini plan (9000 samples, 2 identification + 2 validation experiments) at 5 kHz.
PLAN = dict(MINI_PLAN, name="mini_5khz", sample_time=SAMPLE_TIME)
#: Wall-clock time of sample 0 on the foreign rig [ns] (a real epoch time, 2026).
T_START_NS = 1_781_000_000_123_456_789
IDLE_AFTER = 25  # samples the rig publishes after the plan's last sample


@dataclass
class Rig:
    """How the foreign rig records (what the fixtures vary)."""

    jitter_s: float = 1e-6          # uniform stamp jitter, +-
    latency_s: tuple[float, float] = (20e-6, 60e-6)  # receive time after the stamp
    storage: str = "mcap"
    drop: tuple[str, int] | None = None       # (role, k) left out
    duplicate: tuple[str, int] | None = None  # (role, k) written twice
    r1: bool = True                 # record r1 on /rig/r1
    idle_before: int = 0            # samples published before sample 0
    latched: bool = False           # plan and controller on /experiment/plan, /controller/cexp
    idle_after: int = IDLE_AFTER    # samples published after the last one


def write_foreign_bag(path: Path, record, rig: Rig | None = None, seed: int = 11) -> Path:
    """Write ``record`` as the ros2_control-style rig's ``ros2 bag record`` would, with rosbags."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    rig = Rig() if rig is None else rig
    ts = get_typestore(Stores.ROS2_JAZZY)
    T = ts.types
    Time, Header = T["builtin_interfaces/msg/Time"], T["std_msgs/msg/Header"]
    JointState, F64 = T["sensor_msgs/msg/JointState"], T["std_msgs/msg/Float64MultiArray"]
    Layout = T["std_msgs/msg/MultiArrayLayout"]
    ts_ns = record.plan.sample_time * 1e9
    rng = np.random.default_rng(seed)
    n = record.n_samples
    y, u, r1 = np.asarray(record.y), np.asarray(record.u), np.asarray(record.r1)
    joints = ["gripper", *(f"stage_{a}" for a in reversed(record.plan.axes))]  # stage_y, stage_x
    rows = np.arange(-rig.idle_before, n + rig.idle_after)
    at = np.clip(rows, 0, n - 1)  # idle: the loop holds its first / last values
    stamp = T_START_NS + np.rint(rows * ts_ns + rng.uniform(-rig.jitter_s, rig.jitter_s, rows.size) * 1e9)
    lat = rng.uniform(*rig.latency_s, (3, rows.size)) * 1e9
    plugin = StoragePlugin.MCAP if rig.storage == "mcap" else StoragePlugin.SQLITE3
    with Writer(path, version=9, storage_plugin=plugin) as w:
        conns = {
            "y": w.add_connection("/joint_states", JointState.__msgtype__, typestore=ts),
            "u": w.add_connection("/effort_controller/commands", F64.__msgtype__, typestore=ts),
        }
        if rig.r1:
            conns["r1"] = w.add_connection("/rig/r1", F64.__msgtype__, typestore=ts)
        if rig.latched:  # std_msgs/String with the JSON, as rcrid's rig publishes them
            String = T["std_msgs/msg/String"]
            for topic, text in (("/experiment/plan", record.plan.to_json()),
                                ("/controller/cexp", controller_to_json(record.controller))):
                c = w.add_connection(topic, String.__msgtype__, typestore=ts)
                w.write(c, T_START_NS - 10**9, ts.serialize_cdr(String(data=text), String.__msgtype__))
        for i, k in enumerate(rows.tolist()):
            j = int(at[i])
            sec, nsec = divmod(int(stamp[i]), 1_000_000_000)
            pos = np.array([0.01, *y[j, ::-1]])  # gripper, then the axes backwards
            msgs = {
                "y": JointState(header=Header(stamp=Time(sec=sec, nanosec=nsec), frame_id=""),
                                name=joints, position=pos, velocity=np.zeros(pos.size),
                                effort=np.array([0.0, *u[j, ::-1]])),
                "u": F64(layout=Layout(dim=[], data_offset=0), data=u[j].copy()),
            }
            if rig.r1:
                msgs["r1"] = F64(layout=Layout(dim=[], data_offset=0),
                                 data=(r1[j] if 0 <= k < n else np.zeros(r1.shape[1])).copy())
            for m, (role, msg) in enumerate(msgs.items()):
                if rig.drop == (role, k):
                    continue
                raw = ts.serialize_cdr(msg, conns[role].msgtype)
                t = int(stamp[i] + lat[m, i])
                w.write(conns[role], t, raw)
                if rig.duplicate == (role, k):
                    w.write(conns[role], t + 1000, raw)
    return path


@pytest.fixture(scope="module")
def truth(tmp_path_factory: pytest.TempPathFactory):
    """The simulated run, its plan and controller files, and rcrid's own bag of it."""
    d = tmp_path_factory.mktemp("foreign")
    plan_file = d / "plan.yaml"
    plan_file.write_text(yaml.safe_dump(PLAN))
    stage = dataclasses.replace(WAFER_STAGE, sample_time=SAMPLE_TIME)  # the wafer stage at 5 kHz
    record = simulated_record(load_plan(plan_file), controller=cexp(sample_time=SAMPLE_TIME), stage=stage)
    assert record.controller.dt == SAMPLE_TIME and record.plan.sample_time == SAMPLE_TIME
    doc = yaml.safe_load(EXAMPLE_MAP.read_text())  # the example map, at the rig's rate
    (d / "map.yaml").write_text(yaml.safe_dump(dict(doc, sample_time=SAMPLE_TIME)))
    controller_file = d / "cexp.json"
    save_controller(record.controller, controller_file)
    own = write_record(d / "own", record)
    return d, record, plan_file, controller_file, own


def _map_file(truth) -> Path:
    return truth[0] / "map.yaml"


def _read(bag: Path, truth, **kw):
    _d, _record, plan_file, controller_file, _own = truth
    from rcrid_nodes.controller import load_controller

    return read_foreign_bag(bag, load_topic_map(_map_file(truth)), plan=load_plan(plan_file),
                            controller=load_controller(controller_file), **kw)


def _assert_same_record(a, b) -> None:
    assert a.plan.to_json() == b.plan.to_json()
    assert controller_to_json(a.controller) == controller_to_json(b.controller)
    np.testing.assert_array_equal(a.k, b.k)
    for name in ("y", "u", "r1", "r2"):
        x, z = np.asarray(getattr(a, name)), np.asarray(getattr(b, name))
        assert x.shape == z.shape == (a.n_samples, a.plan.n_axes), name
        np.testing.assert_array_equal(x, z, err_msg=name)  # bit-identical: float64 throughout


def test_foreign_record_equals_rcrids_own(truth, tmp_path: Path) -> None:
    d, record, *_ , own = truth
    bag = write_foreign_bag(tmp_path / "foreign", record)
    got = _read(bag, truth)
    assert got.n_samples == record.n_samples == 9000  # the idle samples after the plan left out
    _assert_same_record(got, read_bag(own))
    _assert_same_record(got, record)
    # planned_reference: r1 / r2 served from the plan, y / u the same
    lazy = _read(bag, truth, planned_reference=True)
    np.testing.assert_array_equal(np.asarray(lazy.r2), np.asarray(record.r2))
    np.testing.assert_array_equal(lazy.y, record.y)


def test_sqlite3_storage_is_read(truth, tmp_path: Path) -> None:
    _d, record, *_ = truth
    bag = write_foreign_bag(tmp_path / "sq", record, Rig(storage="sqlite3"))
    assert list(bag.glob("*.db3")), "rosbags wrote no sqlite3 file"
    _assert_same_record(_read(bag, truth), record)


def test_idle_before_sample_zero_needs_t0(truth, tmp_path: Path) -> None:
    """Messages before sample 0: left out when t0 is given; with t0 = first, the recorded r1 shows
    the shift (the idle samples taken for the plan's first ones)."""
    _d, record, plan_file, controller_file, _own = truth
    bag = write_foreign_bag(tmp_path / "early", record, Rig(idle_before=40))
    with pytest.raises(PlanMismatchError, match=r"/rig/r1 \(r1\).*sample index 0 is \[0.0, 0.0\]"):
        _read(bag, truth)
    doc = yaml.safe_load(_map_file(truth).read_text())
    t0_stamp = T_START_NS / 1e9
    doc["index"]["t0"] = t0_stamp
    doc["roles"]["u"]["index"]["t0"] = t0_stamp + 40e-6  # receive times: ~20..60 us later
    doc["roles"]["r1"]["index"]["t0"] = t0_stamp + 40e-6
    from rcrid_nodes.controller import load_controller

    got = read_foreign_bag(bag, topic_map_from_dict(doc), plan=load_plan(plan_file),
                           controller=load_controller(controller_file))
    _assert_same_record(got, record)


def test_other_message_forms_and_a_counter(truth, tmp_path: Path) -> None:
    """y as PointStamped ``point.{x,y}`` on stamps with a given t0; u as Float64MultiArray with
    the axes swapped (``select: [1, 0]``) indexed by a counter in ``layout.data_offset``
    starting at 1000; r2 recorded as Vector3Stamped ``vector.{x,y}``; r1 from the plan."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    from rcrid_nodes.controller import load_controller

    _d, record, plan_file, controller_file, _own = truth
    ts = get_typestore(Stores.ROS2_JAZZY)
    T = ts.types
    Time, Header = T["builtin_interfaces/msg/Time"], T["std_msgs/msg/Header"]
    Point, PointStamped = T["geometry_msgs/msg/Point"], T["geometry_msgs/msg/PointStamped"]
    Vector3, Vector3Stamped = T["geometry_msgs/msg/Vector3"], T["geometry_msgs/msg/Vector3Stamped"]
    F64, Layout = T["std_msgs/msg/Float64MultiArray"], T["std_msgs/msg/MultiArrayLayout"]
    y, u, r2 = np.asarray(record.y), np.asarray(record.u), np.asarray(record.r2)
    rng = np.random.default_rng(5)
    t0 = 50_000_000_000  # 50 s on the rig's clock; 10 samples before it are left out
    bag = tmp_path / "forms"
    with Writer(bag, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        cy = w.add_connection("/stage/position", PointStamped.__msgtype__, typestore=ts)
        cu = w.add_connection("/stage/force", F64.__msgtype__, typestore=ts)
        cr = w.add_connection("/stage/r2", Vector3Stamped.__msgtype__, typestore=ts)
        for k in range(-10, record.n_samples):
            j = max(k, 0)
            t = t0 + int(k * SAMPLE_TIME * 1e9 + rng.uniform(-0.2, 0.2) * SAMPLE_TIME * 1e9)
            hdr = Header(stamp=Time(sec=t // 10**9, nanosec=t % 10**9), frame_id="stage")
            w.write(cy, t + 5000, ts.serialize_cdr(
                PointStamped(header=hdr, point=Point(x=y[j, 0], y=y[j, 1], z=0.0)), cy.msgtype))
            if k >= 0:  # the counter starts with the experiment
                w.write(cu, t + 7000, ts.serialize_cdr(
                    F64(layout=Layout(dim=[], data_offset=1000 + k), data=u[k, ::-1].copy()), cu.msgtype))
            w.write(cr, t + 9000, ts.serialize_cdr(
                Vector3Stamped(header=hdr, vector=Vector3(x=r2[j, 0], y=r2[j, 1], z=0.0)), cr.msgtype))
    tmap = topic_map_from_dict({
        "sample_time": SAMPLE_TIME,
        "index": {"method": "stamp", "t0": t0 / 1e9},
        "roles": {
            "y": {"topic": "/stage/position", "type": "geometry_msgs/PointStamped", "field": "point.{x,y}"},
            "u": {"topic": "/stage/force", "type": "std_msgs/Float64MultiArray", "field": "data",
                  "select": [1, 0], "index": {"method": "counter", "field": "layout.data_offset",
                                              "start": 1000}},
            "r2": {"topic": "/stage/r2", "type": "geometry_msgs/msg/Vector3Stamped", "field": "vector.{x,y}"},
        },
    })
    got = read_foreign_bag(bag, tmap, plan=load_plan(plan_file), controller=load_controller(controller_file))
    _assert_same_record(got, record)


def test_three_axes_at_10_khz(tmp_path: Path) -> None:
    """n = 3 at 10 kHz (the example three-axis plant): joints chosen and ordered by name."""
    from rcrid_nodes.plan import plan_from_dict
    from sim_plant.plant_file import load_plant_file

    ts = 1e-4
    plan = plan_from_dict({
        "name": "three_axis_short", "sample_time": ts, "axes": ["x", "y", "z"], "period_samples": 1000,
        "experiments": [
            {"name": f"id_{ch}", "purpose": "identification", "condition": "nominal", "excite": [ch],
             "signs": [1], "grid": {"type": "all", "f_min": 10.0, "f_max": 3000.0},
             "amplitude": {"type": "flat", "rms": 2.0}, "periods": 3, "transient_periods": 1, "seed": 4}
            for ch in ("r1_x", "r1_y", "r1_z")]})
    from rcrid_nodes.bag import ExperimentRecord
    from rcrid_nodes.plan import plan_signal
    from sim_plant.model import NoiseConfig, simulate_closed_loop

    stage = load_plant_file(REPO / "examples" / "plants" / "three_axis_10khz.yaml")
    C = cexp(10.0, 100.0, n_axes=3, sample_time=ts)
    r = plan_signal(plan)  # [r2 | r1], (N, 6)
    sim = simulate_closed_loop(C, r, plan.conditions, NoiseConfig(), stage=stage)
    record = ExperimentRecord(plan=plan, controller=C, k=np.arange(r.shape[0]), y=sim["y"], u=sim["u"],
                              r1=r[:, 3:], r2=r[:, :3], source="xyz")
    assert record.y.shape == (12000, 3)
    bag = write_foreign_bag(tmp_path / "xyz", record)
    doc = yaml.safe_load(EXAMPLE_MAP.read_text())
    doc["sample_time"] = ts
    doc["roles"]["y"]["select"] = ["stage_x", "stage_y", "stage_z"]
    got = read_foreign_bag(bag, topic_map_from_dict(doc), plan=plan, controller=record.controller)
    _assert_same_record(got, record)
    assert got.n_axes == 3


@pytest.mark.parametrize(("rig", "error", "words"), [
    (Rig(jitter_s=150e-6), StampJitterError, ["/joint_states (y)", "tolerance is 0.25 Ts"]),
    (Rig(drop=("u", 4321)), SampleIndexError, ["/effort_controller/commands (u)", "gap",
                                               "sample index 4321 missing"]),
    (Rig(duplicate=("y", 777)), SampleIndexError, ["/joint_states (y)", "duplicate of sample index 777"]),
], ids=["jitter", "gap", "duplicate"])
def test_clock_faults_are_named(truth, tmp_path: Path, rig: Rig, error, words) -> None:
    _d, record, *_ = truth
    bag = write_foreign_bag(tmp_path / "bad", record, rig)
    with pytest.raises(error) as info:
        _read(bag, truth)
    for w in words:
        assert w in str(info.value), str(info.value)


def test_run_stopped_early(truth, tmp_path: Path) -> None:
    """A recording that ends before the plan: refused, or cut to the samples present on request."""
    from rcrid_nodes.bag import ExperimentRecord
    from rcrid_nodes.errors import IndexRangeMismatchError, TruncatedBagWarning

    _d, record, *_ = truth
    n = 6000
    cut = ExperimentRecord(plan=record.plan, controller=record.controller, k=record.k[:n],
                           y=record.y[:n], u=record.u[:n], r1=record.r1[:n], r2=record.r2[:n], source="x")
    bag = write_foreign_bag(tmp_path / "stopped", cut, Rig(idle_after=0))
    with pytest.raises(IndexRangeMismatchError, match=r"the plan has 9000 samples, the bag holds "
                                                      r"/joint_states \(y\) 0\.\.5999"):
        _read(bag, truth)
    with pytest.warns(TruncatedBagWarning):
        got = _read(bag, truth, allow_truncated=True)
    assert got.n_samples == n
    np.testing.assert_array_equal(got.y, record.y[:n])
    np.testing.assert_array_equal(got.r2, record.r2[:n])


def test_recorded_reference_must_be_the_plans(truth, tmp_path: Path) -> None:
    _d, record, *_ = truth
    from rcrid_nodes.bag import ExperimentRecord

    r1 = np.array(record.r1)
    r1[5000, 1] += 1e-3  # the rig ran another excitation at one sample
    other = ExperimentRecord(plan=record.plan, controller=record.controller, k=record.k, y=record.y,
                             u=record.u, r1=r1, r2=record.r2, source="x")
    bag = write_foreign_bag(tmp_path / "r1", other)
    with pytest.raises(PlanMismatchError, match=r"/rig/r1 \(r1\).*sample index 5000"):
        _read(bag, truth)


def test_plan_and_controller_from_the_bag_must_match_the_files(truth, tmp_path: Path) -> None:
    """A bag carrying the plan / controller topics: used without files; a differing file refused."""
    from rcrid_nodes.controller import load_controller

    _d, record, plan_file, controller_file, _own = truth
    meta = write_foreign_bag(tmp_path / "meta", record, Rig(latched=True))
    bag = write_foreign_bag(tmp_path / "plain", record)
    tmap = load_topic_map(_map_file(truth))  # rcrid's topic names: the default
    assert (tmap.plan_topic, tmap.controller_topic) == ("/experiment/plan", "/controller/cexp")
    _assert_same_record(read_foreign_bag(meta, tmap), record)  # no files needed
    _assert_same_record(read_foreign_bag(meta, tmap, plan=load_plan(plan_file),
                                         controller=load_controller(controller_file)), record)
    with pytest.raises(MetadataFileMismatchError, match=r"controller file differs.*/controller/cexp"):
        read_foreign_bag(meta, tmap, controller=cexp(bandwidth_hz=30.0, sample_time=SAMPLE_TIME))
    with pytest.raises(MissingTopicError, match=r"no plan: the bag has no message on /experiment/plan; "
                                                 r"give it as a file \(--plan FILE\)"):
        read_foreign_bag(bag, tmap)  # the bag has no plan: a file is needed
    doc = yaml.safe_load(_map_file(truth).read_text()) | {"plan_topic": None}
    with pytest.raises(MissingTopicError, match=r"no plan: the topic map sets plan_topic: null"):
        read_foreign_bag(meta, topic_map_from_dict(doc))  # told not to look at the bag's


def test_map_that_does_not_fit_the_bag(truth, tmp_path: Path) -> None:
    _d, record, *_ = truth
    bag = write_foreign_bag(tmp_path / "fit", record)
    doc = yaml.safe_load(_map_file(truth).read_text())

    def read(change):
        d = yaml.safe_load(yaml.safe_dump(doc))
        change(d)
        return _read_with(bag, truth, topic_map_from_dict(d))

    with pytest.raises(MissingTopicError, match=r"/stage/y .*role y.*the bag has /effort_controller"):
        read(lambda d: d["roles"]["y"].update(topic="/stage/y"))
    with pytest.raises(WrongMessageTypeError, match=r"/joint_states has type sensor_msgs/msg/JointState"):
        read(lambda d: d["roles"]["y"].update(type="geometry_msgs/msg/PointStamped"))
    with pytest.raises(TopicMapError, match=r"select names \['stage_z'].*'gripper', 'stage_y', 'stage_x'"):
        read(lambda d: d["roles"]["y"].update(select=["stage_x", "stage_z"]))
    with pytest.raises(TopicMapError, match=r"gives 3 channels, the plan has 2 axes; choose them"):
        read(lambda d: d["roles"]["y"].pop("select"))
    with pytest.raises(TopicMapError, match=r"no header.stamp; use index"):
        read(lambda d: d["roles"]["u"].pop("index"))
    with pytest.raises(TopicMapError, match=r"field posit cannot be read"):
        read(lambda d: d["roles"]["y"].update(field="posit"))
    with pytest.raises(SampleTimeMismatchError, match=rf"fit: sample times disagree: topic map has 0.0005 s "
                                                       rf"\(2000 Hz\), the plan has {SAMPLE_TIME!r} s"):
        read(lambda d: d.update(sample_time=0.0005))


def _read_with(bag, truth, tmap):
    from rcrid_nodes.controller import load_controller

    _d, _record, plan_file, controller_file, _own = truth
    return read_foreign_bag(bag, tmap, plan=load_plan(plan_file), controller=load_controller(controller_file))


def test_unsupported_storage_is_refused(tmp_path: Path) -> None:
    bag = tmp_path / "odd"
    bag.mkdir()
    (bag / "metadata.yaml").write_text(yaml.safe_dump({"rosbag2_bagfile_information": {
        "version": 9, "storage_identifier": "hdf5", "relative_file_paths": ["odd_0.h5"]}}))
    with pytest.raises(UnsupportedBagError, match=r"storage 'hdf5' cannot be read.*mcap and sqlite3"):
        read_foreign_bag(bag, load_topic_map(EXAMPLE_MAP))
    ros1 = tmp_path / "old.bag"
    ros1.write_bytes(b"#ROSBAG V2.0\n")
    with pytest.raises(UnsupportedBagError, match=r"ROS 1 bag"):
        read_foreign_bag(ros1, load_topic_map(EXAMPLE_MAP))


# --------------------------------------------------------------------------------------
# rcrid analyze: results equal those of rcrid's own bag; exit statuses of the faults
# --------------------------------------------------------------------------------------


def _analyze(*args: str | Path, timeout: float = 600) -> subprocess.Popen:
    return subprocess.Popen([RCRID, "analyze", *map(str, args), "--no-plots", "--quiet"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _numbers(summary: dict) -> dict:
    """The summary without what differs between two runs of the same data: time taken."""
    out = {}
    for key, value in summary.items():
        if key in ("timings", "time_total", "wall_time"):
            continue
        out[key] = _numbers(value) if isinstance(value, dict) else value
    return out


def test_analyze_results_equal_those_of_rcrids_own_bag(truth, tmp_path: Path) -> None:
    d, record, plan_file, controller_file, own = truth
    bag = write_foreign_bag(tmp_path / "own", record)  # same name: the summary names groups by bag
    runs = {
        "own": _analyze(own, "--output", tmp_path / "r_own"),
        "foreign": _analyze(bag, "--topic-map", _map_file(truth), "--plan", plan_file, "--controller",
                            controller_file, "--output", tmp_path / "r_foreign"),
    }
    for name, p in runs.items():
        _out, err = p.communicate(timeout=600)
        assert p.returncode == 0, f"{name}: {err}"
    a = json.loads((tmp_path / "r_own" / "results.json").read_text())["summary"]
    b = json.loads((tmp_path / "r_foreign" / "results.json").read_text())["summary"]
    assert a.pop("sources") == [str(own)] and b.pop("sources") == [str(bag)]
    assert _numbers(a) == _numbers(b)  # every number, exactly
    assert 0 < a["gamma"] < a["J_bound"] < np.inf and a["order"] == 8
    with np.load(tmp_path / "r_own" / "results.npz") as x, \
            np.load(tmp_path / "r_foreign" / "results.npz") as y:
        assert sorted(x.files) == sorted(y.files) and "f_grid" in x.files
        for name in x.files:
            np.testing.assert_array_equal(x[name], y[name], err_msg=name)


def test_analyze_exit_status_of_foreign_faults(truth, tmp_path: Path) -> None:
    _d, record, plan_file, controller_file, _own = truth
    cases = {
        "jitter": (Rig(jitter_s=150e-6), "StampJitterError"),
        "gap": (Rig(drop=("y", 4000)), "SampleIndexError"),
        "duplicate": (Rig(duplicate=("u", 10)), "SampleIndexError"),
    }
    runs = {}
    for name, (rig, _cls) in cases.items():
        bag = write_foreign_bag(tmp_path / name, record, rig)
        runs[name] = _analyze(bag, "--topic-map", _map_file(truth), "--plan", plan_file, "--controller",
                              controller_file, "--output", tmp_path / f"r_{name}")
    for name, p in runs.items():
        _out, err = p.communicate(timeout=120)
        assert p.returncode == 1, f"{name}: {err}"
        assert f"error: {cases[name][1]}: {tmp_path / name}" in err, err
        assert not (tmp_path / f"r_{name}").exists()
    # usage errors: a missing map file; --plan without --topic-map
    p = _analyze(tmp_path / "jitter", "--topic-map", tmp_path / "nomap.yaml")
    assert p.wait(timeout=60) == 2 and "--topic-map" in p.stderr.read()
    p = _analyze(tmp_path / "jitter", "--plan", plan_file)
    assert p.wait(timeout=60) == 2 and "need --topic-map" in p.stderr.read()
