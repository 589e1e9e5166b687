"""Regenerate the plots of a results folder and print its summary.

``rcrid report RESULTS_DIR`` loads ``results.json`` + ``results.npz`` with
``Results.load``, redraws the Fig. 5 / Fig. 6 analogues (:mod:`rcrid_nodes.plots`) into the
same folder (or ``--output``) and prints the summary: model order, gamma, J(P^, Cexp), the
bound of Theorem 6, J_WC and where the files are. Nothing is recomputed. Exit status 1
with a named error if the folder is not a complete results folder.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the ``report`` arguments to ``parser``."""
    parser.add_argument("results", metavar="RESULTS_DIR", help="folder written by analyze or the node")
    parser.add_argument("--output", "-o", default=None, metavar="DIR",
                        help="where to write the plots (default: RESULTS_DIR)")
    parser.add_argument("--no-plots", action="store_true", help="print the summary only")


def run(args: argparse.Namespace) -> int:
    """Run ``rcrid report``; returns the exit status."""
    from rcrid_nodes.results import Results, format_summary

    folder = Path(args.results)
    try:
        results = Results.load(folder)
    except (OSError, ValueError, KeyError) as exc:
        print(f"rcrid report: error: results folder {folder}: {exc}", file=sys.stderr)
        return 1
    written: dict[str, Path] = {}
    if not args.no_plots:
        from rcrid_nodes import plots

        out = Path(args.output) if args.output else folder
        out.mkdir(parents=True, exist_ok=True)
        try:
            written = dict(plots.write_figures(results, out))
        except (ValueError, KeyError) as exc:
            print(f"rcrid report: error: plotting {folder}: {exc}", file=sys.stderr)
            return 1
    print(format_summary(results))
    print(f"results: {folder}")
    for kind, path in written.items():
        print(f"  {kind:<10} {path}")
    return 0
