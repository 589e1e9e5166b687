"""Run the whole story: experiment on the rig with live identification, then the summary.

``rcrid demo`` (what ``make demo`` runs) starts the identification node, runs the default
plan on the rig (plant, controller, excitation and recorder as separate processes over
loopback DDS), waits for the node to publish and write the results, checks that the
offline pipeline on the recorded bag gives the same numbers, and prints a summary with
where the bag, the results and the plots are. While it runs, the identification node serves
the live view (:mod:`rcrid_nodes.live_view`): its URL is printed as ``LIVE VIEW``.
"""

from __future__ import annotations

import argparse
import math
import os
import subprocess
import sys
import threading
import time
from datetime import datetime
from pathlib import Path

from rcrid_nodes.live_view import DEFAULT_PORT


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the ``demo`` arguments to ``parser``."""
    parser.add_argument("--plan", default=None, metavar="FILE",
                        help="experiment plan (default: the packaged default_plan.yaml)")
    parser.add_argument("--plant-file", default=None, metavar="FILE",
                        help="plant file the simulated plant runs (default: the wafer stage)")
    parser.add_argument("--controller", default=None, metavar="FILE",
                        help="controller file (n x n at the plan's sample time; default: Cexp)")
    parser.add_argument("--name", default=None, help="run name (default: demo-<date>-<time>)")
    parser.add_argument("--bags", default="bags", metavar="DIR", help="where the bag goes")
    parser.add_argument("--results", default="results", metavar="DIR",
                        help="where the results folder goes")
    parser.add_argument("--domain-id", type=int, default=None,
                        help="ROS_DOMAIN_ID for the run (default: derived from the process id)")
    parser.add_argument("--timeout", type=float, default=900.0,
                        help="seconds allowed for the identification after the experiment")
    parser.add_argument("--no-offline-check", action="store_true",
                        help="skip re-running the pipeline offline on the bag")
    parser.add_argument("--live-view-port", type=int, default=DEFAULT_PORT, metavar="PORT",
                        help="port of the live view (Foxglove WebSocket on 127.0.0.1; default "
                             f"{DEFAULT_PORT}, a taken port falls back to a free one, 0 = any)")
    parser.add_argument("--no-live-view", action="store_true", help="do not serve the live view")


def _forward(stream, prefix: str) -> None:
    for line in iter(stream.readline, ""):
        sys.stderr.write(f"{prefix} {line}")
        if "live view: ws://" in line:  # the URL, where a person looks for it
            url = line[line.index("live view: ") + len("live view: "):].strip()
            sys.stderr.write(f"rcrid demo: LIVE VIEW {url}\n")
        sys.stderr.flush()


def _compare(live, offline) -> list[str]:
    """Keys whose values differ between two Results (exact comparison)."""
    import numpy as np

    diffs = []
    if live.headline != offline.headline:
        diffs.append(f"headline: live {live.headline} offline {offline.headline}")
    for key in ("gamma_unfalsified", "criterion"):
        a, b = live.summary.get(key), offline.summary.get(key)
        if not (a == b or (isinstance(a, float) and math.isnan(a) and math.isnan(b))):
            diffs.append(f"{key}: live {a!r} offline {b!r}")
    for key, arr in live.arrays.items():
        other = offline.arrays.get(key)
        if other is None or not np.array_equal(arr, other, equal_nan=True):
            diffs.append(f"array {key}")
    return diffs


def run(args: argparse.Namespace) -> int:
    """Run the demo; exit status 0 when the experiment and the identification succeeded."""
    from rcrid_nodes.experiment import ExperimentError, config_path, run_experiment
    from rcrid_nodes.results import Results, format_summary
    from rcrid_nodes.ros_env import ros_environment

    name = args.name or datetime.now().strftime("demo-%Y%m%d-%H%M%S")
    plan = Path(args.plan) if args.plan else config_path("default_plan.yaml")
    bag_dir = Path(args.bags).resolve() / name
    results_dir = Path(args.results).resolve() / name
    domain = args.domain_id if args.domain_id is not None else 10 + os.getpid() % 80
    env = ros_environment(domain)
    t0 = time.monotonic()
    print(f"rcrid demo: plan {plan}\n  bag     -> {bag_dir}\n  results -> {results_dir}\n"
          f"  ROS_DOMAIN_ID {domain}, DDS on 127.0.0.1 only", file=sys.stderr, flush=True)

    # 1. identification node first, so it sees every sample live
    node_cmd = [
        str(Path(sys.executable).with_name("identification_node")), "--ros-args",
        "-p", f"results_dir:={results_dir}", "-p", "exit_when_done:=true",
        "-p", f"source:={bag_dir}",
    ]
    if not args.no_live_view:
        node_cmd += ["-p", "live_view:=true", "-p", f"live_view_port:={args.live_view_port}"]
    ident = subprocess.Popen(node_cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                             text=True, bufsize=1)
    threading.Thread(target=_forward, args=(ident.stdout, "[identification]"), daemon=True).start()
    try:
        # 2. the experiment (runner prints progress: samples, real-time factor)
        try:
            run_result = run_experiment(plan, bag_dir, domain_id=domain, extra_subscribers=1,
                                        log=sys.stderr, plant_file=args.plant_file,
                                        controller_file=args.controller)
        except ExperimentError as exc:
            print(f"rcrid demo: experiment could not start: {exc}", file=sys.stderr)
            return 1
        if not run_result.ok:
            print(f"rcrid demo: experiment failed: {run_result.error}", file=sys.stderr)
            return 1
        print(f"rcrid demo: experiment done, {run_result.samples_done} samples, "
              f"real-time factor {run_result.rtf:.2f}; identification running ...",
              file=sys.stderr, flush=True)
        # 3. the node identifies, publishes, writes the files and exits
        try:
            code = ident.wait(timeout=args.timeout)
        except subprocess.TimeoutExpired:
            print(f"rcrid demo: identification did not finish within {args.timeout:.0f} s",
                  file=sys.stderr)
            return 1
        if code != 0 or not (results_dir / "results.json").is_file():
            print(f"rcrid demo: identification node failed (exit {code}); see its messages above",
                  file=sys.stderr)
            return 1
    finally:
        if ident.poll() is None:
            ident.terminate()
            try:
                ident.wait(timeout=10)
            except subprocess.TimeoutExpired:
                ident.kill()

    live = Results.load(results_dir)
    offline_note = "skipped"
    if not args.no_offline_check:
        # 4. the same pipeline offline on the recorded bag must give the same numbers
        from rcrid_nodes.bag import read_bag
        from rcrid_nodes.pipeline import identify

        print("rcrid demo: re-running the pipeline offline on the bag ...", file=sys.stderr, flush=True)
        from rcrid_nodes.cli.analyze import ProgressBar

        record = read_bag(bag_dir)
        bar = ProgressBar(sys.stderr)
        offline = identify([record], _config_of(live), progress=bar)
        bar.close()
        diffs = _compare(live, offline)
        offline_note = "identical to the live result" if not diffs else "DIFFERS: " + "; ".join(diffs[:5])
    print()
    print(format_summary(live, extra=[("offline check", offline_note)]))
    print()
    print(f"bag:      {bag_dir}")
    print(f"results:  {results_dir / 'results.json'} (+ results.npz, summary.txt)")
    for png in sorted(results_dir.glob("*.png")):
        print(f"plot:     {png}")
    print(f"node logs: {run_result.log_dir}")
    print(f"(total {time.monotonic() - t0:.0f} s; next: `rcrid report {results_dir}`, "
          f"examples/ for your own analysis)")
    return 1 if offline_note.startswith("DIFFERS") else 0


def _config_of(results):
    """The PipelineConfig a result was computed with."""
    from rcrid_nodes.pipeline import PipelineConfig

    return PipelineConfig.from_dict(dict(results.summary["config"]))
