"""Offline bag reading (read_bag vs rosbags AnyReader) and bag-to-results time, default plan.

Usage: ``python -m bench pipeline`` (part of ``make bench``), or
``python -m bench.bench_pipeline [BAG]`` to time an existing bag. Without a bag, the default
plan's bag is written first with BagWriter from the offline closed loop of sim_plant (the
same messages the rig records, 5 per sample plus plan and controller).

Both readers end with the same numpy arrays (y, u, r1, r2 as (N, 2) float64) and are checked
equal, so the comparison is of the same work: rosbags deserializes each message into an
object and the values are copied out; read_bag collects the raw bytes per channel and
decodes each topic with one structured-dtype numpy pass.
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

import numpy as np

SAMPLE_FIELDS = {"/stage/y": "y", "/stage/u": "u", "/excitation/r1": "r1", "/excitation/r2": "r2"}


def write_default_bag(bag_dir: Path) -> float:
    """Write the default plan's bag from the offline closed loop; return the seconds taken."""
    from rcrid_nodes.bag import ExperimentRecord, write_record
    from rcrid_nodes.controller import cexp
    from rcrid_nodes.experiment import config_path
    from rcrid_nodes.plan import load_plan, plan_signal
    from sim_plant.model import NoiseConfig, simulate_closed_loop

    t0 = time.perf_counter()
    plan = load_plan(config_path("default_plan.yaml"))
    controller = cexp()
    r = plan_signal(plan)
    sim = simulate_closed_loop(controller, r, plan.conditions, NoiseConfig())
    write_record(bag_dir, ExperimentRecord(plan=plan, controller=controller, k=np.arange(r.shape[0]),
                                           y=sim["y"], u=sim["u"], r1=r[:, 2:], r2=r[:, :2],
                                           source="bench"))
    return time.perf_counter() - t0


def read_with_rosbags(bag: Path) -> tuple[dict[str, np.ndarray], int]:
    """All messages of ``bag`` deserialized by rosbags AnyReader; sample topics into arrays."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    lists: dict[str, list[tuple[float, float]]] = {t: [] for t in SAMPLE_FIELDS}
    n = 0
    with AnyReader([bag], default_typestore=store) as reader:
        for conn, _t, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            n += 1
            out = lists.get(conn.topic)
            if out is not None:
                v = msg.point if conn.msgtype.endswith("PointStamped") else msg.vector
                out.append((v.x, v.y))
    return {SAMPLE_FIELDS[t]: np.asarray(v) for t, v in lists.items()}, n


def best_of(fn, repeats: int = 3) -> tuple[float, object]:
    """Smallest wall time of ``repeats`` calls and the last result."""
    best, result = float("inf"), None
    for _ in range(repeats):
        t0 = time.perf_counter()
        result = fn()
        best = min(best, time.perf_counter() - t0)
    return best, result


def main(argv: list[str] | None = None) -> None:
    """Print the reading table and the bag-to-results time."""
    from rcrid_nodes.bag import bag_info, read_bag
    from rcrid_nodes.pipeline import identify

    argv = argv or []  # python -m bench calls main() without arguments
    tmp = None
    if argv:
        bag = Path(argv[0])
    else:
        tmp = tempfile.TemporaryDirectory(prefix="rcrid-bench-")
        bag = Path(tmp.name) / "default"
        print(f"writing the default plan's bag from the offline closed loop ... "
              f"{write_default_bag(bag):.1f} s")
    info = bag_info(bag)
    n_msgs = info["message_count"]
    print(f"bag {bag}: {n_msgs} messages, {info['duration_ns'] * 1e-9:.1f} s of sim time")

    t_fast, rec = best_of(lambda: read_bag(bag))
    t_rosbags, (arrays, n_rb) = best_of(lambda: read_with_rosbags(bag), repeats=1)
    assert n_rb == n_msgs, f"rosbags read {n_rb} messages, the bag holds {n_msgs}"
    for field, values in arrays.items():  # the two readers must agree to the last bit
        np.testing.assert_array_equal(values, getattr(rec, field), err_msg=field)
    rate_fast, rate_rb = n_msgs / t_fast, n_msgs / t_rosbags
    print()
    print(f"{'reader':<44}{'time [s]':>10}{'messages/s':>14}")
    print(f"{'rosbags AnyReader + deserialize, into numpy':<44}{t_rosbags:>10.3f}{rate_rb:>14,.0f}")
    print(f"{'rcrid read_bag (raw bytes + numpy decode)':<44}{t_fast:>10.3f}{rate_fast:>14,.0f}")
    print(f"speed-up {rate_fast / rate_rb:.1f}x (target >= 4x); arrays equal bit for bit")

    progress_t0 = time.perf_counter()
    stages: list[tuple[str, float]] = []
    t0 = time.perf_counter()
    record = read_bag(bag)
    t_read = time.perf_counter() - t0
    results = identify([record], progress=lambda s, f: stages.append((s, time.perf_counter() - progress_t0)))
    t_total = time.perf_counter() - t0
    s = results.summary
    print()
    print(f"bag to complete results (default plan, default config): {t_total:.1f} s "
          f"(read {t_read:.2f} s, identify {t_total - t_read:.1f} s)")
    print("  stage timings [s]: " + ", ".join(f"{k} {v:.2f}" for k, v in s.get("timings", {}).items()))
    print(f"  order {s['order']}, gamma {s['gamma']:.4g}, J(P^,Cexp) {s['J_nominal']:.4g}, "
          f"bound {s['J_bound']:.4g}, J_WC {s['J_wc']:.4g}")
    if tmp is not None:
        tmp.cleanup()


if __name__ == "__main__":
    main(sys.argv[1:])
