"""The identify/design loop: experiment, identify the set, synthesize, run the new controller, repeat.

``rcrid iterate --rounds N`` runs round 1 on the rig with Cexp (the plan: identification
and validation experiments, default ``config/default_plan.yaml``), identifies the model set
(:func:`rcrid_nodes.pipeline.identify`), synthesizes the controller C_1 that minimizes J_WC
over it (``rcrid synthesize``); round 2 runs C_1 as the experimental controller, so the
dual-Youla set is built around C_1's factors, re-identifies and synthesizes C_2; and so
on. Every round also measures the achieved J(Po, C) of the controller it ran
(:mod:`rcrid_nodes.achieved`), which the previous round certified.

Output folder (``-o``, default ``results/iterate-<date>-<time>``): ``round-<k>/`` with the
bag (``bag/``), the results (``results/``), ``controller.json`` of C_k and its plots;
``iterate.json``, ``iterate.txt`` (the table) and ``iterate.png`` (J per round). Exit 0 when
every round finished, 1 when an experiment, identification or synthesis failed (the
table of the finished rounds is still written), 2 on bad arguments.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from datetime import datetime
from pathlib import Path
from typing import Any

EXIT_OK, EXIT_FAILED, EXIT_USAGE = 0, 1, 2

#: Relative tolerance of the "J_WC per round is non-increasing" check.
RISE_RTOL = 1e-6


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the ``iterate`` arguments to ``parser``."""
    parser.add_argument("--rounds", type=int, default=3, help="rounds (1-10, default 3)")
    parser.add_argument("-o", "--output", default=None, metavar="DIR",
                        help="output folder (default results/iterate-<date>-<time>)")
    parser.add_argument("--plan", default=None, metavar="FILE",
                        help="plan of every round: identification and validation experiments "
                             "(default: config/default_plan.yaml)")
    parser.add_argument("--config", default=None, metavar="FILE", help="pipeline configuration")
    parser.add_argument("--params", default=None, help="ROS 2 params file for the rig nodes")
    parser.add_argument("--domain-id", type=int, default=None, help="ROS_DOMAIN_ID of the rig")
    parser.add_argument("--max-iterations", type=int, default=8,
                        help="D-K iterations of each synthesis at most (default 8)")
    parser.add_argument("--order", type=int, default=None,
                        help="order of the synthesized controllers (default: the synthesis')")
    parser.add_argument("--confidence", type=float, default=0.95,
                        help="confidence level of the measured J (default 0.95)")
    parser.add_argument("--no-plots", action="store_true", help="no PNG files")


@dataclass(frozen=True)
class RoundRow:
    """One row of the iteration table.

    Attributes
    ----------
    round : int
        1, 2, ...
    experimental_controller : str
        The controller the round's experiment ran (Cexp, C_1, ...).
    controller_states : int
        Its number of states.
    j_nominal : float
        ``J(P^_k, C_exp,k)`` of the round's nominal model with its experimental controller.
    gamma : float
        The round's uncertainty bound.
    j_wc_experimental : float
        ``J_WC(P_k, C_exp,k)`` of the round's set (mu, from the identification).
    j_wc_upper : float
        Certified ``J_WC`` (mu upper bound) of the round's synthesized controller C_k over
        the round's set.
    j_wc_lower : float
        Its mu lower bound.
    robustly_stable : bool
        C_k robustly stable over the round's set.
    measured_j, measured_lower, measured_upper : float
        Achieved ``J(Po, C_exp,k)`` of the experiment at its lines, with its confidence.
    """

    round: int
    experimental_controller: str
    controller_states: int
    j_nominal: float
    gamma: float
    j_wc_experimental: float
    j_wc_upper: float
    j_wc_lower: float
    robustly_stable: bool
    measured_j: float
    measured_lower: float
    measured_upper: float


def round_row(round_: int, name: str, results: Any, achieved: Any,
              certificate: dict[str, Any]) -> RoundRow:
    """The table row of one round from its results, measured J and synthesis certificate.

    Parameters
    ----------
    round_ : int
        Round number.
    name : str
        Name of the round's experimental controller.
    results : rcrid_nodes.results.Results
        The round's identification.
    achieved : rcrid_nodes.achieved.AchievedPerformance
        Measured J of the experimental controller.
    certificate : dict
        ``Certificate.to_dict()`` of the round's synthesized controller (``j_wc_upper``,
        ``j_wc_lower``, ``robustly_stable``).
    """
    s = results.summary
    states = int(results.arrays["Cexp_A"].shape[0])
    return RoundRow(
        round=int(round_), experimental_controller=str(name), controller_states=states,
        j_nominal=float(s["J_nominal"]), gamma=float(s["gamma"]),
        j_wc_experimental=float(s["J_wc"]),
        j_wc_upper=float(certificate["j_wc_upper"]),
        j_wc_lower=float(certificate.get("j_wc_lower", math.nan)),
        robustly_stable=bool(certificate.get("robustly_stable", False)),
        measured_j=float(achieved.j_measured), measured_lower=float(achieved.lower),
        measured_upper=float(achieved.upper))


def rises(rows: list[RoundRow]) -> list[str]:
    """Why the certified J_WC rose from one round to the next (one note per rise; none: non-increasing).

    The sets of two rounds differ (identified around different experimental controllers
    from different data), so J_WC of the new controller over the new set need not fall;
    each note names the round and the numbers that explain it: a wider set (gamma), a
    worse nominal fit of the new loop (J(P^, C_exp)), or a previous set that the new
    experiment falsified (measured J of C_{k-1} above its certified J_WC).
    """
    notes = []
    for prev, row in zip(rows, rows[1:], strict=False):
        if not row.j_wc_upper > prev.j_wc_upper * (1 + RISE_RTOL):
            continue
        why = []
        if row.gamma > prev.gamma:
            why.append(f"the set is wider: gamma {prev.gamma:.4g} -> {row.gamma:.4g} "
                       f"(validation data around {row.experimental_controller})")
        if row.j_nominal > prev.j_wc_upper:
            why.append(f"J(P^, {row.experimental_controller}) = {row.j_nominal:.4g} of the new "
                       f"nominal model exceeds the J_WC {prev.j_wc_upper:.4g} certified for it")
        if row.measured_lower > prev.j_wc_upper:
            why.append(f"the measured J(Po, {row.experimental_controller}) >= "
                       f"{row.measured_lower:.4g} exceeds its certified J_WC {prev.j_wc_upper:.4g}: "
                       f"round {prev.round}'s set did not hold the plant")
        if not why:
            why.append("the new set (other data, other controller factors) has a larger worst "
                       f"case (gamma {prev.gamma:.4g} -> {row.gamma:.4g}, J(P^) "
                       f"{prev.j_nominal:.4g} -> {row.j_nominal:.4g})")
        notes.append(f"round {row.round}: J_WC rose {prev.j_wc_upper:.4g} -> {row.j_wc_upper:.4g}: "
                     + "; ".join(why))
    return notes


def measured_verdict(row: RoundRow, prev: RoundRow) -> str:
    """Is the measured J of round ``row``'s controller below the J_WC ``prev`` certified for it."""
    if row.measured_upper <= prev.j_wc_upper:
        return f"yes ({prev.j_wc_upper:.4g})"
    if row.measured_lower <= prev.j_wc_upper:
        return f"within conf. ({prev.j_wc_upper:.4g})"
    return f"NO ({prev.j_wc_upper:.4g})"


_COLUMNS = (("round", "round", "{:d}"), ("experimental C", "experimental_controller", "{}"),
            ("states", "controller_states", "{:d}"), ("J(P^, C)", "j_nominal", "{:.4g}"),
            ("gamma", "gamma", "{:.4g}"), ("J_WC(P, C)", "j_wc_experimental", "{:.4g}"),
            ("J_WC(C_new) upper", "j_wc_upper", "{:.4g}"), ("RS", "robustly_stable", "{}"))


def format_table(rows: list[RoundRow], notes: list[str] | None = None) -> str:
    """The table: one line per round (``C`` is the round's experimental controller)."""
    head = [c for c, _, _ in _COLUMNS] + ["measured J(Po, C) [conf.]", "<= J_WC certified"]
    body = []
    for prev, r in zip([None, *rows], rows, strict=False):
        d = asdict(r)
        cells = [fmt.format(d[k]) for _, k, fmt in _COLUMNS]
        cells.append(f"{r.measured_j:.4g} [{r.measured_lower:.4g}, {r.measured_upper:.4g}]")
        cells.append("-" if prev is None else measured_verdict(r, prev))
        body.append(cells)
    widths = [max(len(h), *(len(b[i]) for b in body)) if body else len(h) for i, h in enumerate(head)]
    lines = ["  ".join(h.ljust(w) for h, w in zip(head, widths, strict=True))]
    lines += ["  ".join(c.ljust(w) for c, w in zip(b, widths, strict=True)) for b in body]
    lines.append("C_new: the controller synthesized in the round (the next round's experimental C). "
                 "Measured J: at the excited lines only; '<= J_WC certified': below the J_WC the "
                 "previous round certified for that controller.")
    if notes is not None:
        lines += notes or ["J_WC(C_new) per round is non-increasing."]
    return "\n".join(lines)


def plot_rounds(rows: list[RoundRow], path: str | Path) -> Path:
    """J per round: nominal, J_WC of the experimental and of the new controller, measured J."""
    import numpy as np

    from rcrid_nodes.plots import _save_atomically, plt

    k = np.array([r.round for r in rows])
    fig, ax = plt.subplots(figsize=(8, 4.8))
    ax.plot(k, [r.j_nominal for r in rows], "o-", label="J(P^, C_exp)")
    ax.plot(k, [r.j_wc_experimental for r in rows], "s-", label="J_WC(P, C_exp)")
    ax.plot(k, [r.j_wc_upper for r in rows], "D-", label="J_WC(P, C_new) (certified upper)")
    m = np.array([r.measured_j for r in rows])
    err = np.array([[r.measured_j - r.measured_lower for r in rows],
                    [r.measured_upper - r.measured_j for r in rows]])
    ax.errorbar(k, m, yerr=err, fmt="^", capsize=4, label="measured J(Po, C_exp) at the lines")
    ax.set_xticks(k)
    ax.set_xlabel("round")
    ax.set_ylabel("J")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title("rcrid iterate: identification / robust design rounds")
    fig.tight_layout()
    _save_atomically(fig, Path(path))
    return Path(path)


def write_table(rows: list[RoundRow], directory: str | Path, plots: bool = True,
                extra: dict[str, Any] | None = None) -> dict[str, Path]:
    """Write ``iterate.json``, ``iterate.txt`` and (``plots``) ``iterate.png``."""
    out = Path(directory)
    notes = rises(rows)
    paths = {"json": out / "iterate.json", "txt": out / "iterate.txt"}
    doc = {"rounds": [asdict(r) for r in rows], "j_wc_non_increasing": not notes,
           "rises": notes, **(extra or {})}
    paths["json"].write_text(json.dumps(doc, indent=1) + "\n")
    paths["txt"].write_text(format_table(rows, notes) + "\n")
    if plots and rows:
        paths["png"] = plot_rounds(rows, out / "iterate.png")
    return paths


def _say(msg: str) -> None:
    print(f"rcrid iterate: {msg}", file=sys.stderr, flush=True)


#: ``design(problem, path) -> certificate dict``: writes the round's controller to ``path``
#: (a controller file the controller node reads) and returns its certificate on the set.
Design = Callable[[Any, Path], dict]


def _synthesis_design(args: argparse.Namespace) -> Design:
    """The design of ``rcrid iterate``: :func:`rcrid_nodes.synthesis.synthesize` (D-K iteration)."""
    from rcrid_nodes.synthesis import save_synthesis, synthesize

    def design(problem: Any, path: Path) -> dict:
        syn = synthesize(problem, max_iterations=args.max_iterations, order=args.order,
                         progress=lambda it, j, msg: _say(f"  synthesis {msg}"))
        save_synthesis(syn, path)
        return syn.certificate.to_dict()

    return design


def identify_and_design(k: int, record: Any, name: str, rdir: Path, *, design: Design,
                        config: Any = None, confidence: float = 0.95, plots: bool = True,
                        label: str = "") -> tuple[RoundRow, Path]:
    """One round after its experiment: identify the set, measure J, design C_k, plot.

    Parameters
    ----------
    k : int
        Round number.
    record : rcrid_nodes.record.ExperimentRecord
        The round's experiment (run with the controller ``name``).
    name : str
        Name of the experimental controller (Cexp, C_1, ...).
    rdir : pathlib.Path
        The round's folder: ``results/``, ``controller.json`` and the plots go there.
    design : callable
        ``design(problem, path) -> certificate dict`` (:data:`Design`).
    config : rcrid_nodes.pipeline.PipelineConfig, optional
        Identification options.
    confidence : float
        Level of the measured J's interval.
    plots : bool
        Write the results' and the synthesis' figures.
    label : str
        Shown after the round number in the progress lines (``"/3"``).

    Returns
    -------
    row : RoundRow
        The table row.
    controller : pathlib.Path
        The file of C_k (the next round's experimental controller).
    """
    from rcrid_nodes.achieved import achieved_performance
    from rcrid_nodes.cli.analyze import ProgressBar
    from rcrid_nodes.cli.evaluate import weights_of_results
    from rcrid_nodes.controller import load_controller
    from rcrid_nodes.pipeline import identify
    from rcrid_nodes.synthesis import SynthesisProblem

    _say(f"round {k}{label}: identifying the model set around {name}")
    bar = ProgressBar(sys.stderr)
    results = identify([record], config, progress=bar)
    bar.close()
    results.save(rdir / "results", plots=plots)
    weights = weights_of_results(rdir / "results", record.n_axes, record.sample_time)
    achieved = achieved_performance(record, weights, confidence=confidence)
    _say(f"round {k}{label}: J(P^, {name}) {results.summary['J_nominal']:.4g}, "
         f"gamma {results.summary['gamma']:.4g}, J_WC {results.summary['J_wc']:.4g}; "
         f"measured J(Po, {name}) {achieved.describe()}")
    _say(f"round {k}{label}: designing C_{k} on the set")
    problem = SynthesisProblem.from_results(rdir / "results")
    controller = rdir / "controller.json"
    cert = design(problem, controller)
    row = round_row(k, name, results, achieved, cert)
    _say(f"round {k}{label}: C_{k}: certified J_WC {row.j_wc_upper:.4g} "
         f"(robustly stable: {row.robustly_stable})")
    if plots:
        from rcrid_nodes.synthesis_plots import write_synthesis_figures

        write_synthesis_figures(problem, {name: record.controller,
                                          f"C_{k}": load_controller(controller)}, rdir)
    return row, controller


def run(args: argparse.Namespace) -> int:
    """Run ``rcrid iterate``; returns the exit status."""
    from rcrid_nodes.bag import read_bag
    from rcrid_nodes.cli.analyze import load_config
    from rcrid_nodes.errors import RcridError
    from rcrid_nodes.experiment import ExperimentError, config_path, run_experiment

    if not 1 <= args.rounds <= 10 or not 0.0 < args.confidence < 1.0:
        print("rcrid iterate: --rounds must be in [1, 10] and --confidence in (0, 1)", file=sys.stderr)
        return EXIT_USAGE
    out = Path(args.output or Path("results") / datetime.now().strftime("iterate-%Y%m%d-%H%M%S"))
    plan = Path(args.plan) if args.plan else config_path("default_plan.yaml")
    try:
        config = load_config(args.config) if args.config else None
    except (ValueError, OSError) as exc:
        print(f"rcrid iterate: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    if out.exists() and any(out.iterdir()):
        print(f"rcrid iterate: output folder {out} exists and is not empty", file=sys.stderr)
        return EXIT_USAGE
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.monotonic()
    rows: list[RoundRow] = []
    controller_file: Path | None = None
    name = "Cexp"
    status = EXIT_OK
    try:
        for k in range(1, args.rounds + 1):
            rdir = out / f"round-{k}"
            rdir.mkdir()
            _say(f"round {k}/{args.rounds}: experiment {plan.name} with {name} "
                 f"({time.monotonic() - t0:.0f} s)")
            run_ = run_experiment(plan, rdir / "bag", domain_id=args.domain_id,
                                  params_file=args.params, log=sys.stderr,
                                  controller_file=controller_file)
            if not run_.ok:
                raise RuntimeError(f"round {k}: experiment failed: {run_.error} (node logs "
                                   f"{run_.log_dir})")
            record = read_bag(run_.bag_dir)
            row, controller_file = identify_and_design(
                k, record, name, rdir, config=config, confidence=args.confidence,
                plots=not args.no_plots, design=_synthesis_design(args), label=f"/{args.rounds}")
            rows.append(row)
            write_table(rows, out, plots=False)
            name = f"C_{k}"
    except (ExperimentError, RuntimeError, RcridError, OSError) as exc:
        print(f"rcrid iterate: FAILED: {type(exc).__name__}: {exc}", file=sys.stderr)
        status = EXIT_FAILED
    paths = write_table(rows, out, plots=not args.no_plots,
                        extra={"plan": str(plan), "output": str(out),
                               "wall_time_s": time.monotonic() - t0})
    notes = rises(rows)
    print(format_table(rows, notes))
    for kind, p in paths.items():
        print(f"{kind:<5} {p}")
    print(f"(total {time.monotonic() - t0:.0f} s)")
    return status
