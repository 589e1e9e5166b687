"""Synthesize a robust controller on an identified model set (D-K iteration) and certify it.

``rcrid synthesize RESULTS_DIR -o controller.json`` reads the model set of an ``rcrid
analyze`` results folder (nominal factors, Cexp's normalized factors, gamma, the weights),
minimizes the worst-case criterion J_WC(P, C) over the set by D-K iteration, reduces the
controller's order by balanced truncation, and writes ``controller.json`` in the controller
file format (``rcrid experiment --controller controller.json`` runs it) with a
``"synthesis"`` object holding the certificates. Progress goes to stderr, one line per
iteration; the certificates of C_new and Cexp are printed side by side.

Exit status: 0 when C_new is certified robustly stable and its J_WC upper bound is below
Cexp's; 2 on bad arguments; 1 on a results folder that does not hold a usable set (named
error); 3 when no certified improvement was found (the file is not written).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

#: Exit status when the synthesis ran but found no certified improvement.
EXIT_NOT_CERTIFIED = 3


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the ``synthesize`` options."""
    parser.add_argument("results", metavar="RESULTS_DIR", help="results folder of rcrid analyze")
    parser.add_argument("-o", "--output", required=True, metavar="controller.json",
                        help="controller file to write (.json)")
    parser.add_argument("--max-iterations", type=int, default=8, metavar="N",
                        help="D-K iterations at most (default 8)")
    parser.add_argument("--order", type=int, default=None, metavar="K",
                        help="order of the reduced controller (default: the smallest within "
                             "1%% of the full controller's J_WC)")
    parser.add_argument("--weights", default=None, metavar="FILE",
                        help="weights YAML, if not the one named in the results")


def format_certificates(new, exp) -> str:
    """The certificates of C_new and Cexp as a two-column table."""
    rows = [("order", "order", "d"), ("nominally stable", "nominal_stable", "b"),
            ("closed-loop spectral radius", "spectral_radius", ".6f"),
            ("robustly stable (whole set)", "robustly_stable", "b"),
            ("gamma ||H11||_inf (proven)", "rs_margin", ".4g"),
            ("J(P^, C)", "j_nominal", ".5g"), ("J(P^, C) upper", "j_nominal_upper", ".5g"),
            ("J_WC upper (mu)", "j_wc_upper", ".5g"), ("J_WC lower (mu)", "j_wc_lower", ".5g"),
            ("J_WC peak [Hz]", "f_peak_hz", ".4g")]

    def cell(cert, key, fmt) -> str:
        v = getattr(cert, key)
        if fmt == "b":
            return "yes" if v else "NO"
        return format(v, fmt)

    lines = [f"{'certificate':30s} {'C_new':>14s} {'Cexp':>14s}"]
    for label, key, fmt in rows:
        lines.append(f"{label:30s} {cell(new, key, fmt):>14s} {cell(exp, key, fmt):>14s}")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    """Synthesize, certify, print and write."""
    from rcrid_nodes.errors import ParameterError
    from rcrid_nodes.synthesis import SynthesisProblem, save_synthesis, synthesize

    try:
        if Path(args.output).suffix.lower() != ".json":
            raise ParameterError(f"--output {args.output}: the controller file must be .json "
                                 "(it carries the synthesis certificates)")
        if args.max_iterations < 1:
            raise ParameterError(f"--max-iterations must be at least 1, got {args.max_iterations}")
        if args.order is not None and args.order < 1:
            raise ParameterError(f"--order must be at least 1, got {args.order}")
    except ParameterError as exc:
        print(f"rcrid synthesize: error: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 2
    try:
        problem = SynthesisProblem.from_results(args.results, args.weights)

        def progress(it: int, jwc: float, message: str) -> None:
            print(f"rcrid synthesize: {message}", file=sys.stderr, flush=True)

        result = synthesize(problem, max_iterations=args.max_iterations, order=args.order,
                            progress=progress)
    except (ValueError, OSError) as exc:
        print(f"rcrid synthesize: error: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 1
    red = result.reduction
    print(f"model set {args.results}: gamma = {problem.gamma:.6g}, "
          f"{len(result.iterations)} D-K iterations, {result.seconds:.1f} s")
    print(f"controller order {red['full_order']} -> {red['order']} ({red['reason']})")
    print(format_certificates(result.certificate, result.certificate_exp))
    if not result.improved:
        why = ("not certified robustly stable" if not result.certificate.robustly_stable else
               "J_WC upper bound not below Cexp's")
        print(f"rcrid synthesize: error: NotCertifiedError: no certified improvement ({why}); "
              f"{args.output} not written", file=sys.stderr)
        return EXIT_NOT_CERTIFIED
    save_synthesis(result, args.output, source=str(args.results))
    print(f"wrote {args.output}")
    return 0
