"""Bag I/O rates: our writer and reader against the library baselines, same messages, same run.

- writer: ``rcrid_nodes.bag.BagWriter`` with pre-serialized CDR bytes (what the recorder does
  with ``raw=True`` subscriptions) vs ``mcap_ros2.writer.Writer`` (serializes each message,
  the usual way to write ROS 2 MCAP from Python).
- reader: ``read_bag`` (raw records, one vectorised decode per topic, all contract checks)
  into numpy vs ``rosbags`` AnyReader iterating and deserializing every message of the same
  bag (issue 5 target: >= 4x), and vs the fair baseline of issue 12: the ``mcap`` package's
  readers (``StreamReader`` records in file order, ``make_reader(...).iter_messages()``)
  collecting the raw bytes of every sample topic and decoding them with the same numpy
  decoder (``JointStateLayout.decode_many``); both end in the same arrays as ``read_bag``
  (checked).
- write_record for the default plan (330k samples of the offline closed loop, 1.65 M
  messages): ``write_record`` (vectorised, ``rcrid_nodes.mcap_blocks``) vs
  ``write_record_per_message`` (one ``BagWriter.write`` per message, the old path); runs
  interleaved, best of each, and the two bags checked byte-identical (target: >= 10x).

- read, default plan (issue 12 item 5): ``read_bag`` of the same record (330k samples) as
  the rig's block bag (``/stage/block`` + ``/excitation/block``, 2 x 1320 blocks) and as the
  per-sample JointState bag of issue 11 (1.65 M messages), with the contract checks the
  pipeline's "read" stage runs; both give the same arrays (checked).

Each rate is the best of a few repeats (2 shared cores: the best is the least disturbed).
"""

from __future__ import annotations

import shutil
import tempfile
import time
from pathlib import Path

from rcrid_nodes import topics
from rcrid_nodes.bag import BagWriter, iter_raw_messages, read_bag
from rcrid_nodes.cdr import JointStateLayout, encode_clock, encode_string
from rcrid_nodes.controller import cexp, controller_to_json
from rcrid_nodes.lti import TS_NS
from rcrid_nodes.plan import plan_from_dict

#: The rig's bag: JointState samples of the axes x, y (docs/any_stage.md).
EXPERIMENT_TOPICS = {t.name: t.msgtype for t in topics.SAMPLE_BAG}
LAYOUTS = {t.name: JointStateLayout(("x", "y"), str(t.field)) for t in topics.SAMPLES}

PERIOD = 10_000
SAMPLES = 4 * PERIOD  # 40k samples x 5 stream topics = 200k messages
REPEATS = 3
TARGET = 4.0
WRITE_RECORD_REPEATS = 2  # per path; the per-message path takes ~8 s a run
WRITE_RECORD_TARGET = 10.0


def _plan():
    exp = {
        "name": "bench",
        "purpose": "identification",
        "condition": "nominal",
        "excite": ["r1_x"],
        "signs": [1],
        "grid": {"type": "all", "f_min": 1.0, "f_max": 5.0},
        "amplitude": {"type": "flat", "rms": 1.0},
        "periods": 3,
        "transient_periods": 1,
        "seed": 1,
    }
    return plan_from_dict({"name": "bench", "period_samples": PERIOD, "experiments": [exp]})


def _messages() -> list[tuple[str, int, bytes, int]]:
    """(topic, log time, CDR bytes, k) in recording order."""
    plan = _plan()
    assert plan.total_samples == SAMPLES
    out = [
        ("/experiment/plan", 0, encode_string(plan.to_json()), 0),
        ("/controller/cexp", 0, encode_string(controller_to_json(cexp())), 0),
    ]
    for k in range(SAMPLES):
        t = k * TS_NS
        out.append(("/clock", t, encode_clock(k), k))
        for i, topic in enumerate(LAYOUTS):
            out.append((topic, t, LAYOUTS[topic].encode(k, (1e-3 * k + i, -0.5 * k)), k))
    return out


def _as_dict(topic: str, k: int, data: bytes) -> dict:
    """The same message as the dict mcap_ros2's encoder takes."""
    sec, nanosec = divmod(k * TS_NS, 10**9)
    if topic == "/clock":
        return {"clock": {"sec": sec, "nanosec": nanosec}}
    if topic.startswith("/experiment") or topic.startswith("/controller"):
        return {"data": data[8:-1].decode()}
    lay = LAYOUTS[topic]
    _, values = lay.decode(data)
    return {
        "header": {"stamp": {"sec": sec, "nanosec": nanosec}, "frame_id": ""},
        "name": list(lay.names),
        **{a: list(values) if a == lay.field else [] for a in ("position", "velocity", "effort")},
    }


def _best(fn, repeats: int = REPEATS) -> float:
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def _default_record():
    """The default plan's record from the offline closed loop (the data tests write)."""
    from rcrid_nodes.experiment import config_path
    from rcrid_nodes.plan import load_plan
    from sim_plant.model import simulated_record

    return simulated_record(load_plan(config_path("default_plan.yaml")), source="bench")


def write_record_rows() -> None:
    """write_record old (per message) vs new (vectorised) for the default plan, same run."""
    from rcrid_nodes.bag import bag_info, write_record, write_record_per_message

    rec = _default_record()
    root = Path(tempfile.mkdtemp(prefix="bench_write_record_"))
    try:
        times: dict[str, list[float]] = {"old": [], "new": []}
        for i in range(WRITE_RECORD_REPEATS):  # interleaved, so drifting load hits both
            for name, fn in (("old", write_record_per_message), ("new", write_record)):
                d = root / f"{name}{i}"
                t0 = time.perf_counter()
                fn(d, rec)
                times[name].append(time.perf_counter() - t0)
        n = bag_info(root / "new0")["message_count"]
        same = (root / "old0" / "old0_0.mcap").read_bytes() == (root / "new0" / "new0_0.mcap").read_bytes()
    finally:
        shutil.rmtree(root, ignore_errors=True)
    t_old, t_new = min(times["old"]), min(times["new"])
    ratio = t_old / t_new
    print(f"\nwrite_record, default plan: {rec.n_samples} samples, {n} messages; best of "
          f"{WRITE_RECORD_REPEATS} interleaved runs each; MCAP files byte-identical: "
          f"{'yes' if same else 'NO'}")
    print(f"{'case':<46} {'s':>7} {'msg/s':>12} {'ratio':>8}  note")
    print(f"{'write_record_per_message (BagWriter, old)':<46} {t_old:>7.2f} {n / t_old:>12,.0f} "
          f"{1.0:>7.1f}x  baseline")
    verdict = "MET" if ratio >= WRITE_RECORD_TARGET else "NOT MET"
    print(f"{'write_record (mcap_blocks, vectorised)':<46} {t_new:>7.2f} {n / t_new:>12,.0f} "
          f"{ratio:>7.1f}x  target >= {WRITE_RECORD_TARGET:.0f}x: {verdict}")


def read_default_rows() -> None:
    """read_bag of the default plan: block bag against per-sample bag, same record."""
    import numpy as np

    from rcrid_nodes.bag import bag_info, write_record

    rec = _default_record()
    root = Path(tempfile.mkdtemp(prefix="bench_read_default_"))
    try:
        bags = {"per-sample JointState bag (issue 11)": write_record(root / "sample", rec),
                "block bag (the rig's, issue 12)": write_record(root / "block", rec, blocks=True)}
        rows = []
        for name, bag in bags.items():
            got = read_bag(bag)
            for field in ("y", "u", "r1", "r2"):
                np.testing.assert_array_equal(getattr(got, field), getattr(rec, field), err_msg=field)
            for planned in (False, True):
                t = _best(lambda b=bag, p=planned: read_bag(b, planned_reference=p), 3)
                size = sum(f.stat().st_size for f in bag.glob("*.mcap"))
                rows.append((name, planned, bag_info(bag)["message_count"], size, t))
    finally:
        shutil.rmtree(root, ignore_errors=True)
    print(f"\nread_bag, default plan ({rec.n_samples} samples), best of 3; "
          "planned_reference: r1 / r2 from the plan (what `rcrid analyze` reads)")
    print(f"{'bag':<40} {'planned':>8} {'messages':>10} {'MB':>7} {'s':>7} {'ratio':>7}")
    base = {p: t for name, p, _, _, t in rows if name.startswith("per-sample")}
    for name, planned, count, size, t in rows:
        print(f"{name:<40} {str(planned):>8} {count:>10,} {size / 1e6:>7.1f} {t:>7.3f} "
              f"{base[planned] / t:>6.1f}x")


def _mcap_file(bag: Path) -> Path:
    (path,) = sorted(bag.glob("*.mcap"))
    return path


def read_with_mcap_stream(bag: Path) -> tuple[dict[str, tuple], int]:
    """Every record of the bag's MCAP file by ``mcap.stream_reader.StreamReader``, in file
    order; the sample topics' payloads decoded by ``JointStateLayout.decode_many``.

    Returns ``{topic: (k, values)}`` and the number of messages seen.
    """
    from mcap.records import Channel, Message
    from mcap.stream_reader import StreamReader

    topic_of: dict[int, str] = {}
    payloads: dict[str, list[bytes]] = {t: [] for t in LAYOUTS}
    n = 0
    with _mcap_file(bag).open("rb") as fh:
        for rec in StreamReader(fh).records:
            if isinstance(rec, Message):
                n += 1
                out = payloads.get(topic_of[rec.channel_id])
                if out is not None:
                    out.append(rec.data)
            elif isinstance(rec, Channel):
                topic_of[rec.id] = rec.topic
    return {t: LAYOUTS[t].decode_many(b) for t, b in payloads.items()}, n


def read_with_mcap_reader(bag: Path) -> tuple[dict[str, tuple], int]:
    """The same through ``mcap.reader.make_reader(...).iter_messages()`` (indexed, log-time order)."""
    from mcap.reader import make_reader

    payloads: dict[str, list[bytes]] = {t: [] for t in LAYOUTS}
    n = 0
    with _mcap_file(bag).open("rb") as fh:
        for _schema, channel, message in make_reader(fh).iter_messages():
            n += 1
            out = payloads.get(channel.topic)
            if out is not None:
                out.append(message.data)
    return {t: LAYOUTS[t].decode_many(b) for t, b in payloads.items()}, n


def _check_same(decoded: dict[str, tuple], rec, what: str) -> None:
    """The baseline's arrays equal read_bag's, bit for bit."""
    import numpy as np

    for t in topics.SAMPLES:
        k, values = decoded[t.name]
        np.testing.assert_array_equal(k, rec.k, err_msg=f"{what}: {t.name} k")
        np.testing.assert_array_equal(values, getattr(rec, t.role), err_msg=f"{what}: {t.name}")


def main() -> None:
    from mcap_ros2.writer import Writer as Ros2Writer
    from rosbags.highlevel import AnyReader

    from rcrid_nodes.bag import message_definition

    msgs = _messages()
    n = len(msgs)
    root = Path(tempfile.mkdtemp(prefix="bench_bagio_"))
    try:
        counter = iter(range(10**6))

        def ours_write() -> None:
            d = root / f"w{next(counter)}"
            with BagWriter(d, EXPERIMENT_TOPICS) as w:
                write = w.write
                for topic, t, data, _ in msgs:
                    write(topic, t, data)

        dicts = [(topic, t, _as_dict(topic, k, data)) for topic, t, data, k in msgs]

        def baseline_write() -> None:
            with (root / f"m{next(counter)}.mcap").open("wb") as fh:
                w = Ros2Writer(fh)
                schemas = {
                    ty: w.register_msgdef(ty, message_definition(ty)[0])
                    for ty in set(EXPERIMENT_TOPICS.values())
                }
                by_topic = {t: schemas[ty] for t, ty in EXPERIMENT_TOPICS.items()}
                for topic, t, msg in dicts:
                    w.write_message(topic, by_topic[topic], msg, log_time=t)
                w.finish()

        t_ours_w = _best(ours_write)
        t_base_w = _best(baseline_write, 1 if n > 100_000 else REPEATS)

        bag = root / "w0"
        rec = read_bag(bag, check_excitation=False)  # synthetic ramps, not the plan's excitation
        assert rec.k.size == SAMPLES

        def ours_read() -> None:
            read_bag(bag, check_excitation=False)

        def ours_raw() -> None:
            for _ in iter_raw_messages(bag):
                pass

        def baseline_read() -> None:
            with AnyReader([bag]) as reader:
                count = 0
                for conn, _, raw in reader.messages():
                    reader.deserialize(raw, conn.msgtype)
                    count += 1
            assert count == n

        def mcap_stream() -> None:
            decoded, count = read_with_mcap_stream(bag)
            assert count == n

        def mcap_indexed() -> None:
            decoded, count = read_with_mcap_reader(bag)
            assert count == n

        _check_same(read_with_mcap_stream(bag)[0], rec, "mcap StreamReader")
        _check_same(read_with_mcap_reader(bag)[0], rec, "mcap make_reader")
        t_ours_r = _best(ours_read)
        t_raw = _best(ours_raw)
        t_base_r = _best(baseline_read, 2)
        t_stream = _best(mcap_stream, 2)
        t_indexed = _best(mcap_indexed, 2)
    finally:
        shutil.rmtree(root, ignore_errors=True)

    rows = [
        ("writer: mcap_ros2 Writer (serializes dicts)", n / t_base_w, 1.0, "baseline"),
        ("writer: BagWriter, pre-serialized CDR", n / t_ours_w, t_base_w / t_ours_w, ""),
        ("reader: rosbags AnyReader + deserialize", n / t_base_r, 1.0, "baseline"),
        (
            "reader: read_bag -> numpy (all checks)",
            n / t_ours_r,
            t_base_r / t_ours_r,
            f"target >= {TARGET:.0f}x: {'MET' if t_base_r / t_ours_r >= TARGET else 'NOT MET'}",
        ),
        ("reader: iter_raw_messages (player path)", n / t_raw, t_base_r / t_raw, ""),
        ("reader: mcap StreamReader + numpy decode", n / t_stream, t_base_r / t_stream,
         f"fair baseline: read_bag {t_stream / t_ours_r:.1f}x faster"),
        ("reader: mcap make_reader + numpy decode", n / t_indexed, t_base_r / t_indexed,
         f"fair baseline: read_bag {t_indexed / t_ours_r:.1f}x faster"),
    ]
    print(f"bag of {n} messages ({SAMPLES} samples x 5 topics + plan + controller)")
    print("ratio: against rosbags; the mcap rows decode with the same numpy decoder as read_bag")
    print(f"{'case':<46} {'msg/s':>12} {'ratio':>8}  note")
    for name, rate, ratio, note in rows:
        print(f"{name:<46} {rate:>12,.0f} {ratio:>7.1f}x  {note}")
    read_default_rows()
    write_record_rows()


if __name__ == "__main__":
    main()
