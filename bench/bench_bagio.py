"""Bag I/O rates: our writer and reader against the library baselines, same messages, same run.

- writer: ``rcrid_nodes.bag.BagWriter`` with pre-serialized CDR bytes (what the recorder does
  with ``raw=True`` subscriptions) vs ``mcap_ros2.writer.Writer`` (serializes each message,
  the usual way to write ROS 2 MCAP from Python).
- reader: ``read_bag`` (raw records, one vectorised decode per topic, all contract checks)
  into numpy vs ``rosbags`` AnyReader iterating and deserializing every message of the same
  bag (issue 5 target: >= 4x).

Each rate is the best of a few repeats (2 shared cores: the best is the least disturbed).
"""

from __future__ import annotations

import shutil
import tempfile
import time
from pathlib import Path

from rcrid_nodes.bag import EXPERIMENT_TOPICS, SAMPLE_TOPICS, BagWriter, iter_raw_messages, read_bag
from rcrid_nodes.cdr import encode_clock, encode_string, encode_xy_stamped
from rcrid_nodes.controller import cexp, controller_to_json
from rcrid_nodes.lti import TS_NS
from rcrid_nodes.plan import plan_from_dict

PERIOD = 10_000
SAMPLES = 4 * PERIOD  # 40k samples x 5 stream topics = 200k messages
REPEATS = 3
TARGET = 4.0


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
        for i, topic in enumerate(SAMPLE_TOPICS):
            out.append((topic, t, encode_xy_stamped(k, 1e-3 * k + i, -0.5 * k), k))
    return out


def _as_dict(topic: str, k: int, data: bytes) -> dict:
    """The same message as the dict mcap_ros2's encoder takes."""
    sec, nanosec = divmod(k * TS_NS, 10**9)
    if topic == "/clock":
        return {"clock": {"sec": sec, "nanosec": nanosec}}
    if topic.startswith("/experiment") or topic.startswith("/controller"):
        return {"data": data[8:-1].decode()}
    from rcrid_nodes.cdr import decode_xy_stamped

    _, x, y = decode_xy_stamped(data)
    field = "point" if SAMPLE_TOPICS[topic][0].endswith("PointStamped") else "vector"
    return {
        "header": {"stamp": {"sec": sec, "nanosec": nanosec}, "frame_id": "stage"},
        field: {"x": x, "y": y, "z": 0.0},
    }


def _best(fn, repeats: int = REPEATS) -> float:
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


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
        rec = read_bag(bag)
        assert rec.k.size == SAMPLES

        def ours_read() -> None:
            read_bag(bag)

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

        t_ours_r = _best(ours_read)
        t_raw = _best(ours_raw)
        t_base_r = _best(baseline_read, 2)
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
    ]
    print(f"bag of {n} messages ({SAMPLES} samples x 5 topics + plan + controller)")
    print(f"{'case':<46} {'msg/s':>12} {'ratio':>8}  note")
    for name, rate, ratio, note in rows:
        print(f"{name:<46} {rate:>12,.0f} {ratio:>7.1f}x  {note}")


if __name__ == "__main__":
    main()
