"""Measured J(Po, C) of the controller a bag was recorded with, beside its certified J_WC.

``rcrid evaluate BAG`` estimates the achieved performance ``J(Po, C) = ||W T(Po, C) V||_inf``
(criterion (1)) of the bag's controller from its closed-loop FRF at the excited lines,
with a simultaneous confidence interval (:mod:`rcrid_nodes.achieved`: noise model,
Bonferroni over lines and elements; the supremum between the lines is not measured).
``--synthesis controller.json`` (written by ``rcrid synthesize``) adds the certified
``J_WC(C)`` of that controller over the model set and whether the measured value is below
it; the bag must have been recorded with that controller (``rcrid experiment --controller
controller.json``). The weights are those of ``--weights-from RESULTS_DIR`` (the
identification's), else the default ones. Exit 0 when measured, 1 when the measured value
exceeds J_WC beyond its confidence, 2 on bad input.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

EXIT_OK, EXIT_ABOVE, EXIT_USAGE = 0, 1, 2


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the ``evaluate`` arguments to ``parser``."""
    parser.add_argument("bag", metavar="BAG", help="bag recorded with the controller to evaluate")
    parser.add_argument("--synthesis", default=None, metavar="FILE",
                        help="controller.json of rcrid synthesize: compare with its J_WC")
    parser.add_argument("--weights-from", default=None, metavar="RESULTS_DIR",
                        help="results folder whose weights to use (default: the default weights)")
    parser.add_argument("--confidence", type=float, default=0.95,
                        help="simultaneous confidence level (default 0.95)")
    parser.add_argument("--condition", default=None,
                        help="operating condition whose experiments to use (default: the "
                             "identification experiments')")
    parser.add_argument("--json", default=None, metavar="FILE", help="also write the result as JSON")


def weights_of_results(results_dir: str | Path, n_axes: int, sample_time: float) -> Any:
    """The weights a results folder was identified with (checked against its factors (14))."""
    from rcrid_nodes.errors import DimensionMismatchError
    from rcrid_nodes.lti import check_same_sample_time
    from rcrid_nodes.synthesis import SynthesisProblem

    w = SynthesisProblem.from_results(results_dir).weights
    if w.n_axes != n_axes:
        raise DimensionMismatchError(f"the weights of {results_dir} are {w.n_axes} x {w.n_axes}, "
                                     f"the bag has {n_axes} axes")
    check_same_sample_time(w.dt, f"the weights of {results_dir}", sample_time, "the bag")
    return w


def synthesis_summary(path: str | Path) -> dict[str, Any]:
    """The ``synthesis`` object of a controller.json (empty dict for a plain controller).

    ``rcrid synthesize`` writes ``certificate`` (``j_wc_upper``, ``j_wc_lower``,
    ``j_nominal``, ``robustly_stable``, ...) of the new controller, ``certificate_exp`` of
    Cexp and ``source``, the results folder of the set.
    """
    from rcrid_nodes.config_io import parse_json_text, read_text_file
    from rcrid_nodes.controller import MAX_CONTROLLER_BYTES, ControllerError

    text = read_text_file(Path(path), ControllerError, "controller file", MAX_CONTROLLER_BYTES,
                          "MAX_CONTROLLER_BYTES")
    d = parse_json_text(text, ControllerError, f"controller file {path}: invalid JSON",
                        MAX_CONTROLLER_BYTES, "MAX_CONTROLLER_BYTES")
    syn = d.get("synthesis") if isinstance(d, dict) else None
    return dict(syn) if isinstance(syn, dict) else {}


def evaluate(bag: str | Path, synthesis: str | Path | None = None,
             weights_from: str | Path | None = None, confidence: float = 0.95,
             condition: str | None = None, record: Any = None) -> dict[str, Any]:
    """Measured J of a bag's controller, and its certified J_WC when a synthesis file is given.

    Parameters
    ----------
    bag : path
        Bag recorded with the controller.
    synthesis : path, optional
        ``controller.json`` of ``rcrid synthesize``; its controller must be the bag's.
    weights_from : path, optional
        Results folder whose weights to use (default weights otherwise).
    confidence : float
        Simultaneous confidence level.
    condition : str, optional
        Operating condition of the experiments used.
    record : rcrid_nodes.record.ExperimentRecord, optional
        The bag already read.

    Returns
    -------
    dict
        ``measured`` (:meth:`AchievedPerformance.to_dict`), ``weights``, and with a
        synthesis file ``j_wc_upper``, ``below_j_wc`` (measured upper end <= J_WC: holds
        with the confidence), ``consistent`` (measured lower end <= J_WC: not falsified).
    """
    from rcrid_nodes.achieved import achieved_performance
    from rcrid_nodes.bag import read_bag
    from rcrid_nodes.controller import load_controller
    from rcrid_nodes.weights import default_weights

    rec = record if record is not None else read_bag(bag)
    syn = synthesis_summary(synthesis) if synthesis is not None else {}
    if weights_from is None and syn.get("source") and (Path(syn["source"]) / "results.json").is_file():
        weights_from = syn["source"]  # the set the controller was synthesized on
    if weights_from is not None:
        w = weights_of_results(weights_from, rec.n_axes, rec.sample_time)
    else:
        w = default_weights(rec.n_axes, rec.sample_time)
    C = load_controller(synthesis) if synthesis is not None else None
    a = achieved_performance(rec, w, C, confidence=confidence, condition=condition)
    out: dict[str, Any] = {"bag": str(bag), "measured": a.to_dict(),
                           "weights": str(weights_from) if weights_from else "default",
                           "controller_states": int(rec.controller.nstates)}
    if synthesis is not None:
        cert = syn.get("certificate") if isinstance(syn.get("certificate"), dict) else {}
        out["synthesis"] = str(synthesis)
        out["certificate"] = cert
        if isinstance(syn.get("certificate_exp"), dict):
            out["certificate_exp"] = syn["certificate_exp"]
        jwc = cert.get("j_wc_upper")
        if jwc is not None:
            out["j_wc_upper"] = float(jwc)
            out["below_j_wc"] = bool(a.upper <= float(jwc))
            out["consistent"] = bool(a.lower <= float(jwc))
    return out


def format_evaluation(ev: dict[str, Any]) -> str:
    """The lines ``rcrid evaluate`` prints."""
    m = ev["measured"]
    rows = [
        ("bag", ev["bag"]),
        ("controller states", ev["controller_states"]),
        ("weights", ev["weights"]),
        ("measured J(Po, C) at the lines", f"{m['j_measured']:.4g}"),
        (f"confidence interval ({100 * m['confidence']:g} %)", f"[{m['lower']:.4g}, {m['upper']:.4g}]"),
        ("lines", f"{m['n_lines']} from {m['f_min_hz']:.3g} to {m['f_max_hz']:.5g} Hz on "
                  f"{m['condition']!r}, peak at {m['f_peak_hz']:.5g} Hz (dof {m['dof']})"),
        ("between the lines", "not measured (J(Po, C) >= the value at the lines)"),
    ]
    if "j_wc_upper" in ev:
        c = ev["certificate"]
        rows.append(("certified J_WC(C) (mu upper)", f"{ev['j_wc_upper']:.4g}"))
        if c.get("j_wc_lower") is not None:
            rows.append(("J_WC(C) mu lower", f"{float(c['j_wc_lower']):.4g}"))
        if c.get("j_nominal") is not None:
            rows.append(("predicted J(P^, C)", f"{float(c['j_nominal']):.4g}"))
        if ev.get("certificate_exp", {}).get("j_wc_upper") is not None:
            rows.append(("J_WC(Cexp) on the same set", f"{float(ev['certificate_exp']['j_wc_upper']):.4g}"))
        verdict = ("yes" if ev["below_j_wc"] else
                   "within the confidence" if ev["consistent"] else "NO: the set does not hold Po")
        rows.append(("measured <= J_WC", verdict))
    elif "synthesis" in ev:
        rows.append(("certified J_WC(C)", "none in the file (a plain controller)"))
    width = max(len(k) for k, _ in rows)
    return "\n".join(f"{k:<{width}}  {v}" for k, v in rows)


def run(args: argparse.Namespace) -> int:
    """Run ``rcrid evaluate``; returns the exit status."""
    from rcrid_nodes.errors import RcridError

    if not 0.0 < args.confidence < 1.0:
        print("rcrid evaluate: --confidence must be in (0, 1)", file=sys.stderr)
        return EXIT_USAGE
    try:
        ev = evaluate(args.bag, args.synthesis, args.weights_from, args.confidence, args.condition)
    except (RcridError, OSError) as exc:
        print(f"rcrid evaluate: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    print(format_evaluation(ev))
    if args.json:
        Path(args.json).write_text(json.dumps(ev, indent=1) + "\n")
    return EXIT_ABOVE if ev.get("consistent") is False else EXIT_OK
