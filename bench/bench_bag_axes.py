"""Bag I/O for n axes at their sample times (issue 11): 1x1 at 1 kHz, 2x2 at 2.5 kHz, 3x3 at 10 kHz.

For each case, 30 s of data (one identification experiment per axis of 1 s periods, the
plan's excitation on r1, noise on y / u) is written as the rig's JointState bag with
``write_record`` and read back the way ``rcrid analyze`` reads it (``read_bag(...,
planned_reference=True)``: every contract check, r1 / r2 compared with the plan). Best of
``REPEATS``; the read is checked to give back the record's y exactly.
"""

from __future__ import annotations

import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

CASES = ((("x",), 1e-3), (("x", "y"), 4e-4), (("x", "y", "z"), 1e-4))
SECONDS = 30.0
REPEATS = 2


def _record(axes: tuple[str, ...], ts: float):
    from rcrid_nodes.bag import ExperimentRecord
    from rcrid_nodes.controller import cexp
    from rcrid_nodes.plan import plan_from_dict, plan_signal

    period = round(1.0 / ts)  # 1 s
    periods = max(3, round(SECONDS / len(axes)))
    exps = [{"name": f"id_r1_{a}", "purpose": "identification", "excite": [f"r1_{a}"],
             "grid": {"type": "all", "f_min": 1.0, "f_max": 50.0}, "amplitude": {"type": "flat", "rms": 1.0},
             "periods": periods - 1, "transient_periods": 1, "seed": 1} for a in axes]
    plan = plan_from_dict({"name": "axes", "period_samples": period, "sample_time": ts, "axes": list(axes),
                           "experiments": exps})
    r = plan_signal(plan)
    n = len(axes)
    rng = np.random.default_rng(0)
    y = 1e-3 * rng.standard_normal((r.shape[0], n)) + 1e-2 * r[:, n:]
    u = rng.standard_normal((r.shape[0], n)) + r[:, n:]
    return ExperimentRecord(plan=plan, controller=cexp(n_axes=n, sample_time=ts), k=np.arange(r.shape[0]),
                            y=y, u=u, r1=r[:, n:], r2=r[:, :n], source="bench")


def main() -> None:
    from rcrid_nodes.bag import read_bag, write_record

    root = Path(tempfile.mkdtemp(prefix="bench_bag_axes_"))
    print(f"{'case':<22} {'samples':>9} {'messages':>10} {'write s':>8} {'read s':>8} {'read msg/s':>12}")
    try:
        for axes, ts in CASES:
            rec = _record(axes, ts)
            n_msg = 2 + 5 * rec.n_samples
            t_w, t_r = float("inf"), float("inf")
            for i in range(REPEATS):
                d = root / f"b{len(axes)}_{i}"
                t0 = time.perf_counter()
                write_record(d, rec)
                t_w = min(t_w, time.perf_counter() - t0)
                t0 = time.perf_counter()
                back = read_bag(d, planned_reference=True)
                t_r = min(t_r, time.perf_counter() - t0)
                assert np.array_equal(back.y, rec.y) and back.n_axes == len(axes)
                shutil.rmtree(d)
            name = f"{len(axes)}x{len(axes)} at {1 / ts / 1000:g} kHz"
            print(f"{name:<22} {rec.n_samples:>9} {n_msg:>10} {t_w:>8.2f} {t_r:>8.2f} {n_msg / t_r:>12,.0f}")
    finally:
        shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    main()
