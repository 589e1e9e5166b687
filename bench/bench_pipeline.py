"""Offline bag reading (read_bag vs rosbags AnyReader) and bag-to-results time, default plan.

Usage: ``python -m bench pipeline`` (part of ``make bench``), or
``python -m bench.bench_pipeline [BAG]`` to time an existing bag. Without a bag, the default
plan's bag is written first with ``write_record`` from the offline closed loop of sim_plant
(the same messages the rig records, 5 per sample plus plan and controller).

Reading: both readers end with the same numpy arrays (y, u, r1, r2 as (N, 2) float64) and
are checked equal, so the comparison is of the same work: rosbags deserializes each message
into an object and the values are copied out; read_bag collects the raw bytes per channel
and decodes each topic with one structured-dtype numpy pass.

Bag -> results (issue 12, item 6: below 3 s for the default plan): what ``rcrid analyze BAG
-o OUT --no-plots`` does, each run in a fresh interpreter. What it includes (the definition
of the row): from the first rcrid import to ``results.json`` and ``results.npz`` on disk,
i.e. ``imports`` (``rcrid_nodes.bag``, ``rcrid_nodes.pipeline`` and what they pull in, and
python-control with scipy.signal and matplotlib.pyplot, which the first step needing it
would import; that part is shown on its own as ``control``) + ``read`` (``read_bag(...,
planned_reference=True)``) + ``identify`` (the pipeline, stage breakdown from
``summary["timings"]``) + ``save`` (``Results.save(plots=False)``: results.json,
results.npz, summary.txt). Not included: the bare interpreter start-up (``process`` shows
the whole interpreter's wall time beside it) and the plots, a separate stage timed on its
own (``plots``: ``Results.save(plots=True)`` minus the same save without them).
It is run on the default plan's bag written per sample (which every version reads) and,
for the current code, on the same record in the rig's block format (the bag the recorder
writes; the target is checked on that row, ``now, block bag``). Every current-code row runs
the pipeline as ``rcrid analyze`` does, its independent stages side by side in forked
workers (``parallel="processes"``); ``now, block, threads`` runs them in threads, as the
identification node does (``cpu`` counts the workers' CPU time too).
The same is run on the code of each of :data:`BASE_REVS` (extracted with ``git archive``)
in the same run, interleaved, best of :data:`REPEATS` each; every baseline's results are
checked equal to the current ones (every summary number and array to 1e-12).
Every driver runs with Python's bytecode cache on (in :data:`PYCACHE`, whatever
``PYTHONDONTWRITEBYTECODE`` says), as an installed package or a second ``rcrid analyze``
has it: the first of the runs of a code version fills it, so the best is a warm run (without
it every run compiles rcrid's modules again, about 0.1 s).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
#: Bytecode cache of the drivers (``PYTHONPYCACHEPREFIX``; ``.bench/`` is not in git).
PYCACHE = ROOT / ".bench" / "pycache"
#: Baselines of the ratio: the code before the bag -> results speed-up of issue 12, and
#: main before the second round (gamma by closed forms, the performance search without
#: attaining perturbations).
BASE_REVS = {"issue-12 start": "f32a93e", "main ee9a721": "ee9a721"}
#: Interleaved runs per code version (the best counts: 2 shared cores).
REPEATS = 2
#: Issue 12 target for bag -> results, default plan [s].
TARGET_S = 3.0
#: Row of the current code on the default plan's bag in the rig's block format.
BLOCK_ROW = "now, block bag"
#: The same with the stages side by side in threads (the identification node's way) instead
#: of forked workers (``rcrid analyze``'s, every other row).
THREADS_ROW = "now, block, threads"

#: ``summary["timings"]`` key of the wall time of the stages run side by side
#: (``rcrid_nodes.pipeline.PARALLEL_STAGES``; absent before), and those stages.
PARALLEL_KEY = "performance + gain bounds (side by side)"
PARALLEL_PARTS = ("performance", "gain bounds")

#: Sample topics -> (record field, JointState field) (docs/any_stage.md).
SAMPLE_FIELDS = {"/stage/y": ("y", "position"), "/stage/u": ("u", "effort"),
                 "/excitation/r1": ("r1", "effort"), "/excitation/r2": ("r2", "position")}

#: Runs in a fresh interpreter on one checkout: argv = bag, output folder.
_DRIVER = r"""
import inspect, json, resource, sys, time
t0, c0 = time.perf_counter(), time.process_time()
from rcrid_nodes.bag import read_bag
from rcrid_nodes.pipeline import identify
tc = time.perf_counter()
import control  # what the first step needing it would import: shown on its own
t1 = time.perf_counter()
record = read_bag(sys.argv[1], planned_reference=True)
t2 = time.perf_counter()
kw = {"parallel": sys.argv[3]} if "parallel" in inspect.signature(identify).parameters else {}
results = identify([record], **kw)
t3 = time.perf_counter()
results.save(sys.argv[2] + "/noplots", plots=False)
t4, c4 = time.perf_counter(), time.process_time()
results.save(sys.argv[2] + "/plots", plots=True)
t5 = time.perf_counter()
print(json.dumps({"imports": t1 - t0, "control": t1 - tc, "read": t2 - t1, "identify": t3 - t2,
                  "save": t4 - t3,
                  "plots": (t5 - t4) - (t4 - t3),
                  "cpu": c4 - c0 + sum(resource.getrusage(resource.RUSAGE_CHILDREN)[:2]),
                  "timings": results.summary["timings"]}))
"""


def write_default_bag(bag_dir: Path, blocks: bool = False) -> float:
    """Write the default plan's bag from the offline closed loop; return the seconds taken.

    ``blocks``: in the rig's block format (``/stage/block``, ``/excitation/block``: what the
    recorder writes), else per sample (what every code version of the baselines reads).
    """
    from rcrid_nodes.bag import write_record
    from rcrid_nodes.experiment import config_path
    from rcrid_nodes.plan import load_plan
    from sim_plant.model import simulated_record

    t0 = time.perf_counter()
    write_record(bag_dir, simulated_record(load_plan(config_path("default_plan.yaml")),
                                           source="bench"), blocks=blocks)
    return time.perf_counter() - t0


def read_with_rosbags(bag: Path) -> tuple[dict[str, np.ndarray], int]:
    """All messages of ``bag`` deserialized by rosbags AnyReader; sample topics into arrays."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    lists: dict[str, list[np.ndarray]] = {t: [] for t in SAMPLE_FIELDS}
    n = 0
    with AnyReader([bag], default_typestore=store) as reader:
        for conn, _t, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            n += 1
            out = lists.get(conn.topic)
            if out is not None:
                out.append(getattr(msg, SAMPLE_FIELDS[conn.topic][1]))
    return {SAMPLE_FIELDS[t][0]: np.asarray(v) for t, v in lists.items()}, n


def best_of(fn, repeats: int = 3) -> tuple[float, object]:
    """Smallest wall time of ``repeats`` calls and the last result."""
    best, result = float("inf"), None
    for _ in range(repeats):
        t0 = time.perf_counter()
        result = fn()
        best = min(best, time.perf_counter() - t0)
    return best, result


def reading_rows(bag: Path) -> None:
    """read_bag against rosbags on the same bag, arrays checked equal."""
    from rcrid_nodes.bag import bag_info, read_bag

    n_msgs = bag_info(bag)["message_count"]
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


def _base_checkout(rev: str, dest: Path) -> Path | None:
    """The packages of ``rev`` extracted into ``dest`` (``None`` without git)."""
    try:
        archive = subprocess.run(["git", "-C", str(ROOT), "archive", rev, "rcrid_nodes",
                                  "sim_plant"], check=True, capture_output=True).stdout
        subprocess.run(["tar", "-x", "-C", str(dest)], input=archive, check=True)
    except (OSError, subprocess.CalledProcessError) as exc:
        print(f"(no baseline: cannot extract {rev}: {exc})")
        return None
    return dest


def _run_driver(code: Path, bag: Path, out: Path, parallel: str = "processes") -> dict:
    """One bag -> results run in a fresh interpreter on the checkout ``code``.

    ``parallel``: the pipeline's ``parallel`` (``rcrid analyze`` uses ``"processes"``, the
    identification node ``"threads"``); code without the option runs as it did.
    """
    env = dict(os.environ, PYTHONPATH=f"{code / 'rcrid_nodes'}{os.pathsep}{code / 'sim_plant'}",
               MPLBACKEND="Agg", PYTHONPYCACHEPREFIX=str(PYCACHE))
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    t0 = time.perf_counter()
    done = subprocess.run([sys.executable, "-c", _DRIVER, str(bag), str(out), parallel], env=env,
                          check=True, capture_output=True, text=True)
    d = json.loads(done.stdout.strip().splitlines()[-1])
    d["process"] = time.perf_counter() - t0
    d["bag_to_results"] = d["imports"] + d["read"] + d["identify"] + d["save"]
    return d


def _same_results(a: Path, b: Path) -> str:
    """Largest relative difference of the arrays and summary numbers of two results."""
    worst = 0.0
    za, zb = np.load(a / "results.npz"), np.load(b / "results.npz")
    for k in za.files:
        x, y = za[k], zb[k]
        if x.shape != y.shape or not np.array_equal(np.isfinite(x), np.isfinite(y)):
            return f"array {k} differs in shape or finite pattern"
        fin = np.isfinite(x)
        if fin.any():
            worst = max(worst, float(np.max(np.abs(x[fin] - y[fin])
                                            / np.maximum(1.0, np.abs(x[fin])))))
    sa = json.loads((a / "results.json").read_text())["summary"]
    sb = json.loads((b / "results.json").read_text())["summary"]
    for k, v in sa.items():
        if isinstance(v, float) and k not in ("time_total",) and isinstance(sb.get(k), float):
            worst = max(worst, abs(v - sb[k]) / max(1.0, abs(v)))
    return f"max relative difference {worst:.1e}" + (" (<= 1e-12)" if worst <= 1e-12 else " (> 1e-12!)")


def results_rows(bag: Path, block_bag: Path | None = None) -> None:
    """Bag -> results for the default plan: the baselines (BASE_REVS) and now, same run.

    ``bag`` (per sample) is read by every version; ``block_bag``, the same record in the
    rig's block format (which the baselines cannot read), by the current code only: its
    row is the one the target is checked on (the bag the rig records).
    """
    with tempfile.TemporaryDirectory(prefix="rcrid-bench-code-") as tmp:
        tmp = Path(tmp)
        versions: dict[str, Path] = {"now": ROOT}
        for j, (label, rev) in enumerate(BASE_REVS.items()):
            (tmp / f"base{j}").mkdir()
            code = _base_checkout(rev, tmp / f"base{j}")
            if code is not None:
                versions[label] = code
        tags = {name: f"v{j}" for j, name in enumerate(versions)}
        runs: dict[str, list[dict]] = {k: [] for k in versions}
        if block_bag is not None:
            runs[BLOCK_ROW] = []
            runs[THREADS_ROW] = []
        for i in range(REPEATS):  # interleaved, so drifting load hits all
            for name, code in versions.items():
                runs[name].append(_run_driver(code, bag, tmp / f"{tags[name]}-{i}"))
            if block_bag is not None:
                runs[BLOCK_ROW].append(_run_driver(ROOT, block_bag, tmp / f"blocks-{i}"))
                runs[THREADS_ROW].append(_run_driver(ROOT, block_bag, tmp / f"threads-{i}",
                                                     "threads"))
        best = {k: min(v, key=lambda d: d["bag_to_results"]) for k, v in runs.items()}
        same = {name: _same_results(tmp / f"{tags[name]}-0" / "noplots", tmp / "v0-0" / "noplots")
                for name in versions if name != "now"}
        if block_bag is not None:
            same[BLOCK_ROW] = _same_results(tmp / "blocks-0" / "noplots", tmp / "v0-0" / "noplots")
            same[THREADS_ROW] = _same_results(tmp / "threads-0" / "noplots",
                                              tmp / "blocks-0" / "noplots")
    stages = list(best["now"]["timings"])
    for d in best.values():
        stages += [s for s in d["timings"] if s not in stages]
    cols = ["imports", "control", "read", *stages, "other", "save", "bag_to_results", "cpu", "plots",
            "process"]
    names = {PARALLEL_KEY: "perf||bnd"}
    print()
    print(f"bag -> results, default plan: fresh interpreter per run, best of {REPEATS} "
          f"interleaved runs each [s], load average {os.getloadavg()[0]:.1f} on "
          f"{os.cpu_count()} cores (bag_to_results = imports + read + identify + save of "
          f"results.json / results.npz: first rcrid import to results on disk; cpu = its "
          f"CPU time, all threads, the load-independent work; plots a separate stage; "
          f"process = the whole interpreter; perf||bnd = wall time of the performance and "
          f"the gain bounds, run side by side)")
    width = 10
    print(f"{'code':<20}" + "".join(f"{names.get(c, c)[:width - 1]:>{width}}" for c in cols))
    for name, d in best.items():
        row = dict(d["timings"])
        # stages that ran side by side count once, by the wall time of the pair
        wall = row.get(PARALLEL_KEY)
        counted = (sum(v for k, v in row.items() if k not in PARALLEL_PARTS + (PARALLEL_KEY,))
                   + wall if wall is not None else sum(row.values()))
        row.update(imports=d["imports"], read=d["read"], control=d.get("control", np.nan),
                   save=d["save"], plots=d["plots"],
                   cpu=d["cpu"],
                   bag_to_results=d["bag_to_results"], process=d["process"],
                   other=d["identify"] - counted)
        print(f"{name:<20}" + "".join(
            f"{row[c]:>{width}.2f}" if c in row else f"{'-':>{width}}" for c in cols))
    target_row = BLOCK_ROW if BLOCK_ROW in best else "now"
    now = best[target_row]["bag_to_results"]
    verdict = "MET" if now < TARGET_S else "NOT MET"
    print(f"bag -> results ({target_row}) {now:.2f} s, target < {TARGET_S:g} s: {verdict}")
    per_sample = best["now"]["bag_to_results"]
    for name, note in same.items():
        before = best[name]["bag_to_results"]
        if name == BLOCK_ROW:
            print(f"  {name}: results against the per-sample bag's: {note}")
            continue
        if name == THREADS_ROW:
            print(f"  {name}: {before:.2f} s, forked workers {now / before:.2f}x of it; "
                  f"results against the forked workers': {note}")
            continue
        print(f"  {name}: {before:.2f} s, ratio {before / per_sample:.2f}x to now on the same "
              f"per-sample bag; results: {note}")


def main(argv: list[str] | None = None) -> None:
    """Print the reading table and the bag-to-results table."""
    from rcrid_nodes.bag import bag_info

    argv = argv or []  # python -m bench calls main() without arguments
    tmp = None
    block_bag = None
    if argv:
        bag = Path(argv[0])
    else:
        tmp = tempfile.TemporaryDirectory(prefix="rcrid-bench-")
        bag = Path(tmp.name) / "default"
        print(f"writing the default plan's bag from the offline closed loop ... "
              f"{write_default_bag(bag):.1f} s")
        block_bag = Path(tmp.name) / "default_blocks"
        print(f"and in the rig's block format ... {write_default_bag(block_bag, True):.1f} s")
    info = bag_info(bag)
    print(f"bag {bag}: {info['message_count']} messages, {info['duration_ns'] * 1e-9:.1f} s "
          "of sim time")
    try:
        reading_rows(bag)
        results_rows(bag, block_bag)
    finally:
        if tmp is not None:
            tmp.cleanup()


if __name__ == "__main__":
    main(sys.argv[1:])
