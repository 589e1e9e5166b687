"""The whole method in one command: identification, designed validation, model set.

``rcrid run`` runs the identification plan on the rig (stage 1), identifies the nominal
model from it, designs validation experiments whose lines resolve Du for every operating
condition to validate (``rcrid design-validation``), runs them (stage 2) and identifies the
model set from both bags. When a condition's validation lines still miss (its
leave-one-out test fails or a resonance is not resolved, e.g. because a condition changed
a mode's damping), a refinement round designs denser lines around what the validation
data show and runs them too (``--rounds``). Bags land in ``bags/<name>-identification``,
``bags/<name>-validation`` (``-validation-2``, ...), the designed plans and the results in
``results/<name>``. Exit status 0 when the model set was identified (its warnings say how
far to trust it), 1 when an experiment or the identification fails, 2 on bad arguments.
"""

from __future__ import annotations

import argparse
import sys
import time
from datetime import datetime
from pathlib import Path
from typing import Any

EXIT_OK, EXIT_FAILED, EXIT_USAGE = 0, 1, 2


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the ``run`` arguments to ``parser``."""
    parser.add_argument("--plan", default=None, metavar="FILE",
                        help="identification plan (default: config/identification_plan.yaml)")
    parser.add_argument("--name", default=None, help="run name (default: run-<date>-<time>)")
    parser.add_argument("--conditions", nargs="+", default=None, metavar="NAME",
                        help="operating conditions to validate (default: the plan's "
                             "validation_conditions)")
    parser.add_argument("--config", default=None, metavar="FILE", help="pipeline configuration")
    parser.add_argument("--design", default=None, metavar="FILE",
                        help="validation design options (YAML, see rcrid design-validation)")
    parser.add_argument("--rounds", type=int, default=2,
                        help="validation rounds at most (1: no refinement; default 2)")
    parser.add_argument("--params", default=None, help="ROS 2 params file for the rig nodes")
    parser.add_argument("--bags", default="bags", metavar="DIR", help="where the bags go")
    parser.add_argument("--results", default="results", metavar="DIR",
                        help="where the results folder goes")
    parser.add_argument("--domain-id", type=int, default=None, help="ROS_DOMAIN_ID of the rig")
    parser.add_argument("--no-plots", action="store_true", help="write results.json/npz only")


def _experiment(plan: Path, bag: Path, args: argparse.Namespace) -> Any:
    from rcrid_nodes.experiment import run_experiment

    print(f"rcrid run: experiment {plan} -> {bag}", file=sys.stderr, flush=True)
    run_ = run_experiment(plan, bag, domain_id=args.domain_id, params_file=args.params,
                          log=sys.stderr)
    if not run_.ok:
        raise RuntimeError(f"experiment {plan.name} failed: {run_.error} (partial bag "
                           f"{run_.bag_dir}, node logs {run_.log_dir})")
    return run_


def _refinement(results: Any, records: list[Any], nominal: Any, options: Any,
                name: str) -> tuple[Any, dict] | None:
    """A further validation round for the conditions whose lines do not resolve Du."""
    from rcrid_nodes.frf import closed_loop_frf
    from rcrid_nodes.pipeline import validation_groups
    from rcrid_nodes.validation_design import Resonance, design_validation, frf_resonances

    bad = [c for c in results.summary["gamma_per_condition"] if not c["resolved"]]
    if not bad:
        return None
    conds = [c["condition"] for c in bad]
    extra: list[Resonance] = []
    for r, cond, names in validation_groups(records):
        if cond in conds:
            extra += frf_resonances(closed_loop_frf(r, experiments=names), options)
    for c in bad:  # missed bands without a detected pole: halve the spacing there
        for lo, hi in c["unresolved_bands_hz"]:
            if not any(lo <= x.f_hz <= hi for x in extra):
                width = max(hi - lo, 1e-9)
                extra.append(Resonance(0.5 * (lo + hi), 0.25 * width, float("nan"), "FRF"))
    plan = nominal.record.plan
    design = design_validation(nominal.fit.P_hat, nominal.controller,
                               plan.by_purpose("identification"), conds, frf=nominal.frf,
                               options=options, extra_resonances=extra)
    return design, design.plan_dict(name)


def run(args: argparse.Namespace) -> int:
    """Run ``rcrid run``; returns the exit status."""
    import yaml

    from rcrid_nodes.bag import read_bag
    from rcrid_nodes.cli.analyze import ProgressBar, load_config
    from rcrid_nodes.cli.design_validation import describe, design_from_records, load_design_options
    from rcrid_nodes.experiment import ExperimentError, config_path
    from rcrid_nodes.pipeline import identify
    from rcrid_nodes.results import format_summary

    name = args.name or datetime.now().strftime("run-%Y%m%d-%H%M%S")
    if "/" in name or name.startswith(".") or not 1 <= args.rounds <= 5:
        print("rcrid run: --name must be a plain name and --rounds in [1, 5]", file=sys.stderr)
        return EXIT_USAGE
    t0 = time.monotonic()
    bags, results_dir = Path(args.bags).resolve(), Path(args.results).resolve() / name
    plan1 = Path(args.plan) if args.plan else config_path("identification_plan.yaml")
    try:
        config = load_config(args.config) if args.config else None
        options = load_design_options(args.design)
    except (ValueError, OSError) as exc:
        print(f"rcrid run: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    try:
        _experiment(plan1, bags / f"{name}-identification", args)
        rec_id = read_bag(bags / f"{name}-identification")
        print("rcrid run: identifying the nominal model and designing the validation ...",
              file=sys.stderr, flush=True)
        nominal, design, plan = design_from_records([rec_id], args.conditions, config, options,
                                                    name=f"{name}-validation")
        records = [rec_id]
        result = None
        for round_ in range(1, args.rounds + 1):
            results_dir.mkdir(parents=True, exist_ok=True)
            suffix = "" if round_ == 1 else f"-{round_}"
            plan_path = results_dir / f"validation_plan{suffix}.yaml"
            plan_path.write_text(yaml.safe_dump(plan, sort_keys=False))
            print(describe(design), file=sys.stderr)
            bag = bags / f"{name}-validation{suffix}"
            _experiment(plan_path, bag, args)
            records.append(read_bag(bag))
            bar = ProgressBar(sys.stderr)
            result = identify(records, config, progress=bar)
            bar.close()
            if round_ == args.rounds or result.headline.gamma_guaranteed:
                break
            nxt = _refinement(result, records, nominal, options, f"{name}-validation-{round_ + 1}")
            if nxt is None:
                break
            design, plan = nxt
            print(f"rcrid run: round {round_} left conditions unresolved; refining",
                  file=sys.stderr, flush=True)
        paths = result.save(results_dir, plots=not args.no_plots)
    except (ExperimentError, RuntimeError) as exc:
        print(f"rcrid run: FAILED: {exc}", file=sys.stderr)
        return EXIT_FAILED
    except (ValueError, OSError) as exc:
        print(f"rcrid run: error: {type(exc).__name__}: {exc}", file=sys.stderr)
        return EXIT_FAILED
    print(format_summary(result))
    print(f"bags:     {', '.join(str(r.source) for r in records)}")
    print(f"results:  {paths['json']}")
    for kind, path in paths.items():
        if kind not in ("json",):
            print(f"  {kind:<10} {path}")
    print(f"(total {time.monotonic() - t0:.0f} s)")
    return EXIT_OK
