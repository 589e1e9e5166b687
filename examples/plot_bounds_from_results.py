"""Plot the guaranteed gain bounds of a results folder with numpy, json and matplotlib only.

The results format (docs/results_format.md) needs nothing from rcrid to read: the summary
is plain JSON, every array is in one NPZ file. This script draws the singular-value bounds
of the model set (Theorems 10 and 14) beside the nominal model, and the elementwise bounds
of one entry P_ij (Corollaries 11 and 15).

Usage::

    python examples/plot_bounds_from_results.py results/<run> [--entry 0 1] [--out bounds.png]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def main() -> None:
    """Parse the arguments, load the folder, write the figure."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("results", type=Path, help="folder with results.json and results.npz")
    parser.add_argument("--entry", type=int, nargs=2, default=(0, 0), metavar=("I", "J"))
    parser.add_argument("--out", type=Path, default=None, help="PNG path (default: in the folder)")
    args = parser.parse_args()

    summary = json.loads((args.results / "results.json").read_text())["summary"]
    with np.load(args.results / "results.npz") as npz:
        f, alpha_sv, beta_sv, sv_nom = npz["f_grid"], npz["alpha_sv"], npz["beta_sv"], npz["sv_nominal"]
        alpha, beta, p_nom = npz["alpha_elem"], npz["beta_elem"], npz["P_nominal"]
    i, j = args.entry

    nominal_db = 20 * np.log10(sv_nom[sv_nom > 0])
    top, bottom = nominal_db.max() + 20.0, nominal_db.min() - 20.0

    def db(x: np.ndarray) -> np.ndarray:
        # an infinite upper bound (mu(H11) >= 1: the set holds plants of any gain) is drawn
        # at the top of the axis, a zero lower bound at the bottom
        with np.errstate(divide="ignore"):
            return np.clip(20 * np.log10(np.asarray(x, dtype=float)), bottom, top)

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4), sharex=True)
    ax1.fill_between(f, db(alpha_sv), db(beta_sv), color="0.85", label="every plant of the set")
    ax1.semilogx(f, db(sv_nom[:, 0]), "b", f, db(sv_nom[:, -1]), "b--")
    ax1.set_title(f"singular values, gamma = {summary['gamma']:.3g}")
    ax2.fill_between(f, db(alpha[:, i, j]), db(beta[:, i, j]), color="0.85")
    ax2.semilogx(f, db(np.abs(p_nom[:, i, j])), "b")
    ax2.set_title(f"|P{i + 1}{j + 1}|: nominal model and bounds")
    for ax in (ax1, ax2):
        ax.set_xlabel("frequency [Hz]")
        ax.set_ylabel("magnitude [dB]")
        ax.grid(True, which="both", alpha=0.3)
        ax.set_ylim(bottom, top)
    ax1.legend(loc="lower left")
    out = args.out or args.results / "custom_bounds.png"
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    print(f"J(P^, Cexp) = {summary['J_nominal']:.4g}, bound = {summary['J_bound']:.4g}, "
          f"J_WC = {summary['J_wc']:.4g}; figure: {out}")


if __name__ == "__main__":
    main()
