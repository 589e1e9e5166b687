"""Print Table I of the paper (Section IV-D), computed by the gain-bound library.

The example has the coprime-factor responses N^ = 3, D^ = 1, Nc = -5/2, Dc = 9/4 at one
frequency and a scalar complex perturbation |Du| <= gamma; alpha and beta are the lower
and upper gain bounds of Theorems 10 and 14, computed with the general algorithm.
"""

from __future__ import annotations

import argparse
import json

from rcrid_nodes.gain_bounds import TABLE1_GAMMAS, table1


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the ``table1`` options."""
    parser.add_argument(
        "--gamma", type=float, nargs="+", default=list(TABLE1_GAMMAS),
        help="norm bounds of Du (default: the paper's 0.1 0.4 1)",
    )
    parser.add_argument("--digits", type=int, default=2, help="decimals printed (paper: 2)")
    parser.add_argument("--json", action="store_true", help="print JSON with full precision")


def _fmt(x: float, digits: int) -> str:
    return "inf" if x == float("inf") else f"{x:.{digits}f}"


def run(args: argparse.Namespace) -> int:
    """Compute and print the table."""
    rows = table1(tuple(args.gamma))
    if args.json:
        print(json.dumps([
            {"gamma": r.gamma, "alpha": r.alpha, "beta": r.beta if r.beta != float("inf")
             else "inf", "du_alpha": [r.du_alpha.real, r.du_alpha.imag],
             "du_beta": [r.du_beta.real, r.du_beta.imag]} for r in rows
        ], indent=2))
        return 0
    print("TABLE I  bounds of the example of Section IV-D")
    print(f"{'gamma':>8}  {'lower bound alpha':>18}  {'upper bound beta':>17}")
    for r in rows:
        print(f"{r.gamma:>8g}  {_fmt(r.alpha, args.digits):>18}  {_fmt(r.beta, args.digits):>17}")
    return 0
