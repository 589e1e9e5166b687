"""Run an experiment plan on the lockstep rig and record it to an MCAP bag.

Starts recorder, controller, excitation and plant as separate ROS 2 processes (loopback
DDS, private domain if ``--domain-id`` is given), shows progress on stderr, stops every
node when the plan is complete and prints the bag directory on stdout.  Exits 1 with a
message naming the node if a node dies, stalls or a sample is lost, 2 on bad input.
"""

from __future__ import annotations

import argparse
import sys
from datetime import datetime
from pathlib import Path

from rcrid_nodes.experiment import ExperimentError, config_path, run_experiment


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``rcrid experiment``."""
    parser.add_argument("--plan", default=None, help="plan YAML (default: config/default_plan.yaml)")
    parser.add_argument("--plant-file", default=None, metavar="FILE", help="plant file "
                        "(YAML: sample_time, axes, A B C D per operating condition) the "
                        "simulated plant runs instead of the built-in wafer stage")
    parser.add_argument("--controller", default=None, metavar="FILE", help="discrete "
                        "state-space controller (.json/.yaml/.npz, n x n at the plan's "
                        "sample time) instead of Cexp")
    parser.add_argument("--params", default=None, help="ROS 2 params file for the nodes "
                        "(default: config/rig.yaml)")
    parser.add_argument("--bag-name", default=None, help="bag directory name, any plain "
                        "name but 'logs' (default: rcrid_<date>_<time>, with -2, -3, ... "
                        "if taken)")
    parser.add_argument("--output-dir", default="bags", help="where the bag directory is "
                        "created (default: bags)")
    parser.add_argument("--domain-id", type=int, default=None, help="ROS_DOMAIN_ID (0-101) for "
                        "every node (default: the environment's)")
    parser.add_argument("--stall-timeout", type=float, default=5.0, help="seconds without "
                        "progress before the run fails naming the stalled node (default: 5)")
    parser.add_argument("--start-timeout", type=float, default=60.0, help="seconds allowed "
                        "for start-up (default: 60)")


def default_bag_name(output_dir: Path) -> str:
    """``rcrid_<date>_<time>``, or with ``-2``, ``-3``, ... when a bag of that name exists.

    Two runs started in the same second get different names; should they still race for
    one name, the second's recorder refuses the existing bag before it writes anything.
    """
    base = datetime.now().strftime("rcrid_%Y%m%d_%H%M%S")
    name, i = base, 1
    while (output_dir / name).exists():
        i += 1
        name = f"{base}-{i}"
    return name


def run(args: argparse.Namespace) -> int:
    """Run ``rcrid experiment``; returns the exit status."""
    name = args.bag_name or default_bag_name(Path(args.output_dir))
    if "/" in name or name.startswith("."):
        print(f"rcrid experiment: --bag-name {name!r} must be a plain directory name",
              file=sys.stderr)
        return 2
    if not 0.1 <= args.stall_timeout <= 3600 or not 1 <= args.start_timeout <= 3600:
        print("rcrid experiment: --stall-timeout must be in [0.1, 3600] s and "
              "--start-timeout in [1, 3600] s", file=sys.stderr)
        return 2
    try:
        plan = Path(args.plan) if args.plan else config_path("default_plan.yaml")
        run_ = run_experiment(plan, Path(args.output_dir) / name, domain_id=args.domain_id,
                              params_file=args.params, stall_timeout=args.stall_timeout,
                              start_timeout=args.start_timeout, log=sys.stderr,
                              plant_file=args.plant_file, controller_file=args.controller)
    except (ExperimentError, ValueError, OSError) as exc:
        print(f"rcrid experiment: {exc}", file=sys.stderr)
        return 2
    if not run_.ok:
        print(f"rcrid experiment: FAILED: {run_.error}", file=sys.stderr)
        if run_.bag_created:
            print(f"rcrid experiment: partial bag (readable up to the fault): {run_.bag_dir}; "
                  f"node logs: {run_.log_dir}", file=sys.stderr)
        else:  # e.g. the recorder refused: whatever is at bag_dir is not this run's
            print(f"rcrid experiment: no bag was written by this run; node logs: "
                  f"{run_.log_dir}", file=sys.stderr)
        return 1
    print(run_.bag_dir)
    return 0
