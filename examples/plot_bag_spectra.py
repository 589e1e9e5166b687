"""Read a bag with ``rcrid_nodes.bag.read_bag`` and plot the spectra of each experiment.

Starting point for analyses of your own on raw data: the ExperimentRecord holds the plan
(which samples belong to which experiment, its period and excited lines) and the signals
y, u, r1, r2 as ``(N, 2)`` numpy arrays. Here: the DFT of the steady-state periods of y, the
excited lines marked, so the signal-to-noise ratio per line is visible.

Usage::

    python examples/plot_bag_spectra.py bags/<run> [--out spectra.png]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from rcrid_nodes.bag import read_bag  # noqa: E402


def main() -> None:
    """Parse the arguments, read the bag, write the figure."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("bag", help="bag directory or .mcap file")
    parser.add_argument("--out", type=Path, default=Path("spectra.png"))
    args = parser.parse_args()

    record = read_bag(args.bag)
    experiments = record.plan.experiments
    fig, axes = plt.subplots(len(experiments), 1, figsize=(9, 2.4 * len(experiments)), squeeze=False)
    for ax, e in zip(axes[:, 0], experiments, strict=True):
        steady = record.y[e.steady_start : e.stop_sample]  # transient periods dropped
        periods = steady.reshape(e.periods, e.period_samples, record.n_axes)
        Y = np.fft.rfft(periods, axis=1).mean(axis=0) / e.period_samples  # averaged over periods
        f = np.fft.rfftfreq(e.period_samples, record.sample_time)
        lines = np.asarray(e.lines)
        for c, name in enumerate(f"y_{a}" for a in record.plan.axes):
            ax.loglog(f[1:], np.abs(Y[1:, c]), lw=0.6, label=name)
            ax.loglog(f[lines], np.abs(Y[lines, c]), ".", ms=2)
        ax.set_title(f"{e.name} ({e.purpose}, {e.condition}, excites {', '.join(e.excite)})", fontsize=9)
        ax.set_ylabel("|Y| [m]")
        ax.legend(fontsize=7, loc="lower left")
    axes[-1, 0].set_xlabel("frequency [Hz] (dots: excited lines)")
    fig.tight_layout()
    fig.savefig(args.out, dpi=110)
    print(f"{record.source}: {record.n_samples} samples, {len(experiments)} experiments -> {args.out}")


if __name__ == "__main__":
    main()
