"""Plots of a synthesis: the controllers' Bode diagrams and the sensitivity over the model set.

- :func:`plot_controllers_bode`: magnitude and phase of every element of each controller
  (Cexp against the synthesized one).
- :func:`plot_sensitivity`: singular values of the output sensitivity
  ``S(P^, C) = (I + P^ C)^-1`` of the nominal model for each controller, and the set's
  bounds ``alpha <= sigma_min(S(P, C))``, ``sigma_max(S(P, C)) <= beta`` over every ``P`` of
  the dual-Youla set (13) (shaded). The bounds are those of :mod:`rcrid_nodes.gain_bounds`
  (Theorems 10 and 14) on the LFT of ``S`` in ``Du`` at the plotted frequencies
  (:func:`sensitivity_lft`).

PNG files through matplotlib's Agg backend, like :mod:`rcrid_nodes.plots`.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from rcrid_nodes.lti import freqresp
from rcrid_nodes.model_set import LFT
from rcrid_nodes.plots import _db, _limits, _save_atomically, plt

__all__ = ["SYNTHESIS_FIGURES", "plot_controllers_bode", "plot_sensitivity", "sensitivity_bounds",
           "sensitivity_lft", "write_synthesis_figures"]

#: File names of the synthesis figures.
SYNTHESIS_FIGURES: dict[str, str] = {
    "bode": "controllers_bode.png",
    "sensitivity": "sensitivity_set.png",
}

_COLORS = ("#08306b", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e")


def sensitivity_lft(wlft: LFT, weights: Any) -> LFT:
    """LFT of the output sensitivity ``S = (I + P C)^-1`` over the set from that of ``W T V``.

    Parameters
    ----------
    wlft : LFT
        ``W T(P(Du), C) V = h22 + h21 Du (I - h11 Du)^-1 h12`` (``2n x 2n``; eq. (16) for
        Cexp, :func:`rcrid_nodes.synthesis.uncertain_closed_loop` for any C).
    weights : rcrid_nodes.weights.Weights
        ``Wy``, ``V2`` are used.

    Returns
    -------
    LFT
        ``S = I - T_yr2 = I - Wy^-1 (W T V)_11 V2^-1``: ``h22 = I - Wy^-1 A11 V2^-1``,
        ``h21 = -Wy^-1 U1``, ``h12 = E1 V2^-1``, ``h11`` unchanged.
    """
    f = wlft.f_hz
    n = weights.n_axes
    Wyi = np.linalg.inv(freqresp(weights.Wy, f))
    V2i = np.linalg.inv(freqresp(weights.V2, f))
    h22 = np.eye(n) - Wyi @ wlft.h22[:, :n, :n] @ V2i
    return LFT(wlft.h11, wlft.h12[:, :, :n] @ V2i, -(Wyi @ wlft.h21[:, :n, :]), h22, f)


def sensitivity_bounds(wlft: LFT, weights: Any, gamma: float) -> dict[str, np.ndarray]:
    """Nominal singular values of ``S`` and the set's bounds ``alpha``, ``beta`` per line.

    Returns
    -------
    dict
        ``nominal (nf, n)``, ``alpha (nf,)``, ``beta (nf,)``.
    """
    from rcrid_nodes.gain_bounds import singular_value_bounds

    lft = sensitivity_lft(wlft, weights)
    b = singular_value_bounds(lft, gamma)
    return {"nominal": np.linalg.svd(lft.h22, compute_uv=False), "alpha": np.asarray(b.alpha),
            "beta": np.asarray(b.beta)}


def plot_controllers_bode(path: str | Path, f_hz: np.ndarray,
                          controllers: Mapping[str, Any], title: str = "Controllers") -> Path:
    """Bode diagram (magnitude and phase per element) of each controller.

    Parameters
    ----------
    path : str or Path
        Output PNG.
    f_hz : numpy.ndarray
        Frequencies [Hz].
    controllers : mapping
        ``name -> control.StateSpace`` (all ``n x n``).
    title : str
        Figure title.

    Returns
    -------
    Path
        The file written.
    """
    path = Path(path)
    resp = {k: freqresp(C, f_hz) for k, C in controllers.items()}
    n = next(iter(resp.values())).shape[1]
    fig, axes = plt.subplots(2 * n, n, figsize=(11, 3.2 * n + 2), sharex=True, squeeze=False)
    for i in range(n):
        for j in range(n):
            am, ap = axes[2 * i][j], axes[2 * i + 1][j]
            mags = []
            for c, (name, R) in zip(_COLORS * 4, resp.items(), strict=False):
                mag = _db(R[:, i, j])
                mags.append(mag)
                am.semilogx(f_hz, mag, color=c, lw=1.2, label=name)
                ph = np.degrees(np.unwrap(np.angle(R[:, i, j])))
                ap.semilogx(f_hz, np.where(np.abs(R[:, i, j]) > 0, ph, np.nan), color=c, lw=1.0)
            if any(np.any(np.isfinite(m)) for m in mags):
                am.set_ylim(*_limits(mags, 10.0))
            am.set_title(f"C{i + 1}{j + 1}", fontsize=10)
            for ax in (am, ap):
                ax.grid(True, which="both", alpha=0.3)
                ax.set_xlim(f_hz[0], f_hz[-1])
            if j == 0:
                am.set_ylabel("magnitude [dB]")
                ap.set_ylabel("phase [deg]")
    for j in range(n):
        axes[-1][j].set_xlabel("frequency [Hz]")
    axes[0][0].legend(loc="best", fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    _save_atomically(fig, path)
    return path


def plot_sensitivity(path: str | Path, f_hz: np.ndarray, curves: Mapping[str, Mapping[str, np.ndarray]],
                     title: str = "Output sensitivity S = (I + P C)^-1") -> Path:
    """Singular values of ``S(P^, C)`` per controller (lines) and the set's bounds (shaded).

    Parameters
    ----------
    path : str or Path
        Output PNG.
    f_hz : numpy.ndarray
        Frequencies [Hz].
    curves : mapping
        ``name -> {"nominal": (nf, n), "alpha": (nf,), "beta": (nf,)}``
        (:func:`sensitivity_bounds`).
    title : str
        Figure title.

    Returns
    -------
    Path
        The file written.
    """
    path = Path(path)
    fig, axes = plt.subplots(1, len(curves), figsize=(6 * len(curves) + 1, 5.5), sharey=True,
                             squeeze=False)
    series = []
    for cv in curves.values():
        series += [_db(cv["nominal"][:, 0]), _db(cv["nominal"][:, -1])]
        series += [_db(x) for x in (cv["alpha"], cv["beta"]) if np.any(np.isfinite(_db(x)))]
    ylim = _limits(series, 10.0)
    ylim = (max(ylim[0], -120.0), min(ylim[1], 60.0))
    for ax, c, (name, cv) in zip(axes[0], _COLORS * 4, curves.items(), strict=False):
        lo = np.where(np.isfinite(_db(cv["alpha"])), _db(cv["alpha"]), ylim[0])
        hi = np.where(np.isfinite(_db(cv["beta"])), _db(cv["beta"]), ylim[1])
        ax.fill_between(f_hz, np.clip(lo, *ylim), np.clip(hi, *ylim), color=c, alpha=0.25,
                        linewidth=0, label="model set (bounds)")
        sv = cv["nominal"]
        for k in range(sv.shape[1]):
            ax.semilogx(f_hz, _db(sv[:, k]), "-", color=c, lw=1.2,
                        label="nominal model" if k == 0 else None)
        ax.set_xscale("log")
        ax.set_ylim(*ylim)
        ax.set_xlim(f_hz[0], f_hz[-1])
        ax.grid(True, which="both", alpha=0.3)
        ax.set_xlabel("frequency [Hz]")
        ax.set_title(f"{name}: peak of the bound {20 * np.log10(np.max(cv['beta'])):.3g} dB",
                     fontsize=10)
        ax.legend(loc="lower right", fontsize=8)
    axes[0][0].set_ylabel("singular values of S [dB]")
    fig.suptitle(title)
    fig.tight_layout()
    _save_atomically(fig, path)
    return path


def write_synthesis_figures(problem: Any, controllers: Mapping[str, Any], directory: str | Path,
                            f_hz: np.ndarray | None = None,
                            closed_loop: Callable[..., LFT] | None = None) -> dict[str, Path]:
    """Bode diagram of the controllers and the sensitivity figure of the set for each.

    Parameters
    ----------
    problem : rcrid_nodes.synthesis.SynthesisProblem
        The identified set (``weights``, ``gamma``, ``dt``).
    controllers : mapping
        ``name -> control.StateSpace``, e.g. ``{"Cexp": Cexp, "C_new": C}``.
    directory : str or Path
        Where the PNG files go (:data:`SYNTHESIS_FIGURES`).
    f_hz : numpy.ndarray, optional
        Frequencies (default 600 log-spaced from 0.5 Hz to just below Nyquist).
    closed_loop : callable, optional
        ``closed_loop(problem, C, f_hz) -> LFT`` of ``W T V`` over the set (default
        :func:`rcrid_nodes.synthesis.uncertain_closed_loop`).

    Returns
    -------
    dict
        ``{"bode": path, "sensitivity": path}``.
    """
    if closed_loop is None:
        from rcrid_nodes.synthesis import uncertain_closed_loop as closed_loop
    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    f = np.geomspace(0.5, 0.499 / float(problem.dt), 600) if f_hz is None else np.asarray(f_hz, float)
    paths = {k: out / v for k, v in SYNTHESIS_FIGURES.items()}
    plot_controllers_bode(paths["bode"], f, controllers)
    curves = {name: sensitivity_bounds(closed_loop(problem, C, f), problem.weights, problem.gamma)
              for name, C in controllers.items()}
    plot_sensitivity(paths["sensitivity"], f, curves,
                     title=f"Output sensitivity over the model set (gamma = {problem.gamma:.3g})")
    return paths
