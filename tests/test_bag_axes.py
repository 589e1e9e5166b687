"""JointState bags of n axes at any sample time, and the 2-axis bags written before them.

Truths: the record written (its arrays), rosbags' own deserializer, and a bag written by the
writer of before JointState (``tests/data/legacy_xy_bag``, made by ``git show
main:rcrid_nodes/rcrid_nodes/bag.py`` at commit 28589b3, see :func:`make_legacy_bag`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from rcrid_nodes.bag import (
    BagWriter,
    ExperimentRecord,
    bag_info,
    iter_raw_messages,
    read_bag,
    write_record,
    write_record_per_message,
)
from rcrid_nodes.cdr import JointStateLayout, encode_clock, encode_string
from rcrid_nodes.controller import cexp, controller_to_json
from rcrid_nodes.errors import BagError, BagInputError, WrongMessageTypeError
from rcrid_nodes.plan import Plan, plan_from_dict, plan_signal
from rcrid_nodes.recording import sample_decoder
from rcrid_nodes.topics import SAMPLE_BAG, SAMPLES

LEGACY = Path(__file__).parent / "data" / "legacy_xy_bag"
HAS_AXES = hasattr(Plan, "n_axes")  # the n-axis plan of issue 11 (helper A1's plan.py)


def make_plan(period: int = 50, **extra) -> Plan:
    return plan_from_dict({
        "name": "axes", "period_samples": period, **extra,
        "experiments": [{
            "name": "id_r1x", "purpose": "identification", "condition": "nominal",
            "excite": ["r1_" + (extra.get("axes") or ["x"])[0]], "signs": [1],
            "grid": {"type": "all", "f_min": 25.0, "f_max": 0.4 / extra.get("sample_time", 4e-4)},
            "amplitude": {"type": "flat", "rms": 1.0}, "periods": 2, "transient_periods": 1, "seed": 3}],
    })


def make_record(plan: Plan, seed: int = 0) -> ExperimentRecord:
    """y, u random; r1, r2 the plan's excitation (so read_bag's plan check holds)."""
    n_axes = len(getattr(plan, "axes", ("x", "y")))
    r = plan_signal(plan)
    rng = np.random.default_rng(seed)
    y, u = rng.normal(size=(2, plan.total_samples, n_axes))
    return ExperimentRecord(plan=plan, controller=cexp(), k=np.arange(plan.total_samples), y=y, u=u,
                            r1=r[:, n_axes:], r2=r[:, :n_axes], source="test")


def make_legacy_bag(old_bag_module, out: Path) -> None:
    """Write ``tests/data/legacy_xy_bag`` with the writer of before JointState (once)."""
    old_bag_module.write_record(out, make_record(make_plan()), compression="zstd")


def _same(rec: ExperimentRecord, ref: ExperimentRecord) -> None:
    for f in ("y", "u", "r1", "r2"):
        np.testing.assert_array_equal(np.asarray(getattr(rec, f)), np.asarray(getattr(ref, f)))
    assert rec.k.tolist() == list(range(ref.n_samples))
    assert rec.n_axes == ref.n_axes and rec.sample_time == ref.sample_time


def test_legacy_bag_of_the_old_writer_reads_as_before(tmp_path):
    ref = make_record(make_plan())
    old = read_bag(LEGACY)
    _same(old, ref)
    # the legacy option writes the same messages (the plan's JSON may have grown keys since)
    again = write_record(tmp_path / LEGACY.name, ref, legacy=True)
    samples = ["/clock", *(s.name for s in SAMPLES)]
    assert list(iter_raw_messages(again, samples)) == list(iter_raw_messages(LEGACY, samples))
    assert bag_info(again)["topics"] == bag_info(LEGACY)["topics"]
    # the same record as a JointState bag reads to the same record
    new = read_bag(write_record(tmp_path / "joint", ref))
    _same(new, ref)
    assert read_bag(LEGACY, planned_reference=True).y.tolist() == new.y.tolist()


def test_joint_state_bag_is_what_rosbags_reads(tmp_path):
    from rosbags.highlevel import AnyReader

    ref = make_record(make_plan())
    bag = write_record(tmp_path / "b", ref, chunk_size=4096)
    per_message = write_record_per_message(tmp_path / "p" / "b", ref, chunk_size=4096)
    assert (bag / "b_0.mcap").read_bytes() == (per_message / "b_0.mcap").read_bytes()
    got: dict[str, list] = {t.name: [] for t in SAMPLES}
    with AnyReader([bag]) as reader:
        assert {c.topic: c.msgtype for c in reader.connections} == {t.name: t.msgtype for t in SAMPLE_BAG}
        for c, t, raw in reader.messages():
            if c.topic in got:
                m = reader.deserialize(raw, c.msgtype)
                assert list(m.name) == ["x", "y"] and m.header.frame_id == ""
                ns = m.header.stamp.sec * 10**9 + m.header.stamp.nanosec
                assert ns == t == len(got[c.topic]) * 400_000
                got[c.topic].append(getattr(m, next(s.field for s in SAMPLES if s.name == c.topic)))
    for s in SAMPLES:
        np.testing.assert_array_equal(np.array(got[s.name]), getattr(ref, s.role))


def _bag_by_hand(d: Path, plan: Plan, names=("x", "y"), plan_first: bool = True) -> Path:
    """A JointState bag written message by message (the recorder's way), plan first or last."""
    rec = make_record(plan)
    lay = {s.name: JointStateLayout(names, s.field) for s in SAMPLES}
    with BagWriter(d, {t.name: t.msgtype for t in SAMPLE_BAG}, chunk_size=2048) as w:
        latched = [("/experiment/plan", encode_string(plan.to_json())),
                   ("/controller/cexp", encode_string(controller_to_json(rec.controller)))]
        if plan_first:
            for topic, data in latched:
                w.write(topic, 0, data)
        for k in range(rec.n_samples):
            w.write("/clock", k * 400_000, encode_clock(k))
            for s in SAMPLES:
                w.write(s.name, k * 400_000, lay[s.name].encode(k, getattr(rec, s.role)[k].tolist()))
        if not plan_first:
            for topic, data in latched:
                w.write(topic, rec.n_samples * 400_000, data)
    return d


def test_samples_before_the_plan_are_read(tmp_path):
    plan = make_plan()
    _same(read_bag(_bag_by_hand(tmp_path / "late", plan, plan_first=False)), make_record(plan))


def test_joint_state_of_other_axes_is_refused(tmp_path):
    bag = _bag_by_hand(tmp_path / "b", make_plan(), names=("q1", "q2"))
    with pytest.raises(BagError, match=r"topic /stage/y: message 0: .*name is \['q1', 'q2'\], "
                                       r"expected \['x', 'y'\]"):
        read_bag(bag)


def test_record_of_other_shape_is_refused(tmp_path):
    ref = make_record(make_plan())
    bad = ExperimentRecord(plan=ref.plan, controller=ref.controller, k=ref.k, y=ref.y[:, :1], u=ref.u,
                           r1=ref.r1, r2=ref.r2, source="t")
    with pytest.raises(BagInputError, match=r"record.y \(/stage/y\) has shape \(150, 1\), expected "
                                            r"\(150, 2\)"):
        write_record(tmp_path / "b", bad)
    assert not (tmp_path / "b").exists()


# ---- n axes at any sample time (needs the plan of issue 11) ------------------------------


@pytest.mark.skipif(not HAS_AXES, reason="the plan has no axes / sample_time yet (helper A1)")
@pytest.mark.parametrize(("axes", "ts"), [(["x"], 1e-3), (["x", "y"], 2e-4), (["a", "b", "c"], 1e-4),
                                          (["x", "y", "z"], 4e-4)])
def test_n_axes_at_any_sample_time_round_trip(tmp_path, axes, ts):
    plan = make_plan(axes=axes, sample_time=ts)
    ref = make_record(plan)
    assert ref.n_axes == len(axes) and ref.sample_time == ts
    bag = write_record(tmp_path / "b", ref)
    _same(read_bag(bag), ref)
    rec = read_bag(bag, planned_reference=True)
    _same(rec, ref)
    assert rec.r1.shape == (ref.n_samples, len(axes))
    # the vectorised writer writes what the per-message writer (the recorder's way) writes
    per_message = write_record_per_message(tmp_path / "p" / "b", ref)
    assert (per_message / "b_0.mcap").read_bytes() == (bag / "b_0.mcap").read_bytes()
    assert (per_message / "metadata.yaml").read_bytes() == (bag / "metadata.yaml").read_bytes()
    if len(axes) != 2:
        with pytest.raises(BagInputError, match="carries two axes"):
            write_record(tmp_path / "legacy", ref, legacy=True)
        with pytest.raises(WrongMessageTypeError, match="carries two axes"):
            sample_decoder(tmp_path, "/stage/y", "geometry_msgs/msg/PointStamped", plan)
