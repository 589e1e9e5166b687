"""Peak memory of reading a bag for analysis against the length of the recording (issue 10, item 8).

Bags of 1, 10 and 60 minutes of data (2500 Hz, synthesised with the ``write_record`` fast
path: two identification experiments of a 2500-sample period, the plan's excitation on
r1, noise on y / u) are read the way ``rcrid analyze`` reads them -- ``read_bag(...,
planned_reference=True)`` and the closed-loop FRF of the experiments -- each in a fresh
child process; its peak RSS is the child's ``VmHWM`` (``/proc/self/status``), and the
growth over its RSS after the imports. The slope in MB per minute of data is fitted over the
three bags (target: < 10 MB/min). The reference (whole-file) reader that ``read_bag``
used before issue 10 is measured on the 1 and 10 minute bags for comparison. Last, the
whole ``rcrid analyze`` (peak RSS of the command, ``os.wait4``) on simulated bags of the
default plan with 1 and 4 times its periods (2.2 and 7.4 minutes); the same bags need
356 / 868 MB with the reader and FRF before issue 10 (98 MB per minute).

Decision (documented in ``rcrid_nodes/bag.py`` and ``bag_reader.py``): the bag is streamed a record at a time,
each chunk decoded into preallocated ``(N, n)`` float64 arrays of y and u only; r1 / r2
are compared with the plan's multisine chunk by chunk and then served from the plan
(:class:`rcrid_nodes.bag.PlannedSignal`); the FRF transforms blocks of periods
(:data:`rcrid_nodes.frf.BLOCK_SAMPLES`). What grows with the recording is y and u:
2 x 2 x 8 B x 2500 Hz x 60 s = 4.8 MB per minute.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

MINUTES = (1, 10, 60)
OLD_MINUTES = (1, 10)  # the whole-file reader needs ~100 MB a minute: not run on 60
TARGET_MB_PER_MIN = 10.0
PERIOD = 2500  # 1 s at 2.5 kHz

#: The child: imports, baseline RSS, then read + FRF; prints its numbers as JSON. Peak RSS
#: is the child's own ``VmHWM`` (``ru_maxrss`` of a child also counts the RSS of the parent
#: it was forked from, before the exec).
CHILD = r"""
import json, sys, time
import numpy as np, scipy.stats, control
from rcrid_nodes import bag as B, bag_reader as R, mcap_reader as M
from rcrid_nodes.frf import closed_loop_frf
def hwm_kb():
    with open("/proc/self/status") as f:
        return next(int(line.split()[1]) for line in f if line.startswith("VmHWM:"))
base = hwm_kb()
t0 = time.perf_counter()
if sys.argv[2] == "stream":
    rec = B.read_bag(sys.argv[1], planned_reference=True)
    frf = closed_loop_frf(rec)
    n = rec.n_samples
else:  # the whole-file reader (every message in memory), no FRF
    label, files, meta = M._resolve(sys.argv[1])
    n = R._read_whole(label, files, meta, False, True)[3]
print(json.dumps({"base_kb": base, "peak_kb": hwm_kb(), "seconds": time.perf_counter() - t0,
                  "samples": n}))
"""

#: Runs a command (argv) with its stdout discarded; prints its exit status and peak RSS. A
#: small process forks it, so the peak is the command's own (a child's ``ru_maxrss`` also
#: counts the RSS of its parent before the exec).
WRAPPER = r"""
import json, os, sys
pid = os.fork()
if pid == 0:
    fd = os.open(os.devnull, os.O_WRONLY)
    os.dup2(fd, 1)
    os.execv(sys.argv[1], sys.argv[1:])
_, status, usage = os.wait4(pid, 0)
print(json.dumps({"status": os.waitstatus_to_exitcode(status), "peak_kb": usage.ru_maxrss}))
"""

#: The default plan with every experiment's steady-state periods times ``scale``, simulated
#: (the offline closed loop of the true plant) and written as a bag.
SIMULATED = r"""
import sys, yaml
from rcrid_nodes.bag import ExperimentRecord, write_record
from rcrid_nodes.controller import cexp
from rcrid_nodes.experiment import config_path
from rcrid_nodes.plan import plan_from_dict, plan_signal
from sim_plant.model import NoiseConfig, simulate_closed_loop
d = yaml.safe_load(config_path("default_plan.yaml").read_text())
for e in d["experiments"]:
    e["periods"] = e.get("periods", 4) * int(sys.argv[2])
plan = plan_from_dict(d)
r = plan_signal(plan)
sim = simulate_closed_loop(cexp(), r, plan.conditions, NoiseConfig())
write_record(sys.argv[1], ExperimentRecord(plan=plan, controller=cexp(), k=list(range(len(r))), y=sim["y"],
             u=sim["u"], r1=r[:, 2:], r2=r[:, :2], source="sim"))
print(len(r))
"""
ANALYZE_SCALES = (1, 4)  # 2.2 and 7.4 minutes of data

#: Synthesises a bag in a child, so the bench process stays small.
WRITER = "import sys; from bench.bench_bagmem import synthesise; synthesise(sys.argv[1], float(sys.argv[2]))"


def synthesise(bag_dir: Path, minutes: float, seed: int = 0) -> Path:
    """Write a bag of ``minutes`` of data: two identification experiments, noise on y / u."""
    from rcrid_nodes.bag import ExperimentRecord, write_record
    from rcrid_nodes.controller import cexp
    from rcrid_nodes.plan import plan_from_dict, plan_signal

    periods = max(3, round(minutes * 60 / 2))  # per experiment, one of them transient
    exps = [{"name": f"id_{ch}", "purpose": "identification", "excite": [ch],
             "grid": {"type": "all", "f_min": 1.0, "f_max": 50.0},
             "amplitude": {"type": "flat", "rms": 1.0}, "periods": periods - 1,
             "transient_periods": 1, "seed": 1} for ch in ("r1_x", "r1_y")]
    plan = plan_from_dict({"name": "mem", "period_samples": PERIOD, "experiments": exps})
    r = plan_signal(plan)
    n = r.shape[0]
    rng = np.random.default_rng(seed)
    y = 1e-3 * rng.standard_normal((n, 2)) + 1e-2 * r[:, 2:]
    u = rng.standard_normal((n, 2)) + r[:, 2:]
    rec = ExperimentRecord(plan=plan, controller=cexp(), k=np.arange(n), y=y, u=u,
                           r1=r[:, 2:], r2=r[:, :2], source="synthetic")
    return write_record(bag_dir, rec)


def measure(bag: Path, mode: str = "stream") -> dict:
    """Peak RSS (MB, over the child's RSS after imports) and time of reading ``bag``."""
    run = subprocess.run([sys.executable, "-c", CHILD, str(bag), mode],
                         capture_output=True, text=True, check=False)
    if run.returncode:
        raise RuntimeError(f"child failed ({run.returncode}) on {bag}: {run.stderr[-2000:]}")
    got = json.loads(run.stdout)
    got["peak_mb"] = got["peak_kb"] / 1024
    got["delta_mb"] = (got["peak_kb"] - got["base_kb"]) / 1024
    return got


def main() -> None:
    root = Path(tempfile.mkdtemp(prefix="bench_bagmem_"))
    rows = []
    try:
        for m in MINUTES:
            t0 = time.perf_counter()
            bag = root / f"m{m}"
            subprocess.run([sys.executable, "-c", WRITER, str(bag), str(m)], check=True,
                           cwd=Path(__file__).resolve().parent.parent)
            t_write = time.perf_counter() - t0
            size = sum(f.stat().st_size for f in bag.iterdir()) / 1e6
            got = measure(bag)
            minutes = got["samples"] / (60 * 2500)
            rows.append(("streamed read + FRF", minutes, size, got, t_write))
            if m in OLD_MINUTES:
                rows.append(("whole-file reader (old)", minutes, size, measure(bag, "whole"), t_write))
            shutil.rmtree(bag)
        rcrid = str(Path(sys.executable).parent / "rcrid")
        for scale in ANALYZE_SCALES:
            bag = root / f"sim{scale}"
            n = int(subprocess.run([sys.executable, "-c", SIMULATED, str(bag), str(scale)], check=True,
                                   capture_output=True, text=True).stdout)
            size = sum(f.stat().st_size for f in bag.iterdir()) / 1e6
            t0 = time.perf_counter()
            run = subprocess.run([sys.executable, "-c", WRAPPER, rcrid, "analyze", str(bag), "-o",
                                  str(root / f"out{scale}"), "--no-plots", "-q"],
                                 capture_output=True, text=True, check=True)
            got = json.loads(run.stdout)
            if got["status"]:
                raise RuntimeError(f"rcrid analyze failed ({got['status']}) on {bag}")
            got.update(peak_mb=got["peak_kb"] / 1024, delta_mb=float("nan"),
                       seconds=time.perf_counter() - t0)
            rows.append(("rcrid analyze (whole)", n / (60 * 2500), size, got, 0.0))
            shutil.rmtree(bag)
    finally:
        shutil.rmtree(root, ignore_errors=True)
    print(f"{'case':<26}{'minutes':>8}{'bag MB':>9}{'peak RSS MB':>13}{'over imports':>14}{'read s':>8}")
    for name, minutes, size, got, _ in rows:
        print(f"{name:<26}{minutes:>8.2f}{size:>9.0f}{got['peak_mb']:>13.0f}{got['delta_mb']:>14.0f}"
              f"{got['seconds']:>8.1f}")
    for name in ("streamed read + FRF", "whole-file reader (old)", "rcrid analyze (whole)"):
        pts = [(mn, g["peak_mb"]) for n, mn, _, g, _ in rows if n == name]
        slope = float(np.polyfit(*zip(*pts, strict=True), 1)[0])
        note = (f"target < {TARGET_MB_PER_MIN:.0f}: {'MET' if slope < TARGET_MB_PER_MIN else 'NOT MET'}"
                if name.startswith("streamed") else "")
        print(f"slope {name:<26}{slope:>8.1f} MB per minute of data  {note}")


if __name__ == "__main__":
    main()
