"""Bode magnitude diagrams of model sets: analogues of the paper's Fig. 5 and Fig. 6.

PNG files through matplotlib's Agg backend (no display needed). Magnitudes in dB,
frequency in Hz on a log axis. Infinite upper bounds are shaded to the top of the axis,
zero lower bounds to the bottom.
"""

from __future__ import annotations

import os
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

__all__ = ["envelope_steps", "plot_elementwise", "plot_singular_values", "write_figures"]

_SET_COLOR = "#9ecae1"
_NOMINAL_COLOR = "#08306b"
_FRF_COLOR = "#d62728"


def _save_atomically(fig, path: str | Path) -> None:
    """Write ``fig`` to ``path`` through a temporary file in the same folder, then rename.

    A plot interrupted or refused (read-only file, full disk) never leaves a half-written
    PNG under the real name; the temporary file is removed on failure.
    """
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}.png")
    try:
        fig.savefig(tmp, dpi=110)
        os.replace(tmp, path)
    finally:
        plt.close(fig)
        tmp.unlink(missing_ok=True)


def _db(x: np.ndarray) -> np.ndarray:
    with np.errstate(divide="ignore"):
        return 20.0 * np.log10(np.abs(x))


def _limits(lines: list[np.ndarray], margin_db: float = 15.0) -> tuple[float, float]:
    vals = np.concatenate([v[np.isfinite(v)] for v in lines if np.any(np.isfinite(v))])
    return float(np.min(vals) - margin_db), float(np.max(vals) + margin_db)


def _shade(ax, f, lo_db, hi_db, ylim, label=None) -> None:
    lo = np.where(np.isfinite(lo_db), lo_db, ylim[0])
    hi = np.where(np.isfinite(hi_db), hi_db, ylim[1])
    ax.fill_between(f, np.clip(lo, *ylim), np.clip(hi, *ylim), color=_SET_COLOR, alpha=0.8,
                    linewidth=0, label=label)


def plot_elementwise(
    path: str | Path,
    f_hz: np.ndarray,
    alpha: np.ndarray,
    beta: np.ndarray,
    nominal: np.ndarray,
    frf_f_hz: np.ndarray | None = None,
    frf: np.ndarray | None = None,
    title: str = "Model set, elementwise gain bounds",
    bounds_f_hz: np.ndarray | None = None,
) -> Path:
    """Fig. 5 analogue: ``|P_ij|`` of the FRF (dots), the model (line) and the set (shaded).

    Parameters
    ----------
    path : str or Path
        Output PNG.
    f_hz : numpy.ndarray
        ``(nf,)`` frequencies of the bounds and the nominal model.
    alpha, beta : numpy.ndarray
        ``(nf, n, n)`` elementwise bounds (Corollaries 11 and 15).
    nominal : numpy.ndarray
        ``(nf, n, n)`` nominal model response.
    frf_f_hz, frf : numpy.ndarray, optional
        Lines and ``(nl, n, n)`` nonparametric estimate.
    title : str
        Figure title.
    bounds_f_hz : numpy.ndarray, optional
        Frequencies of ``alpha`` and ``beta`` when they differ from ``f_hz`` (the step
        form of the interval envelopes, :func:`envelope_steps`).

    Returns
    -------
    Path
        The file written.
    """
    path = Path(path)
    p, m = nominal.shape[1:]
    fig, axes = plt.subplots(p, m, figsize=(11, 8), sharex=True, squeeze=False)
    for i in range(p):
        for j in range(m):
            ax = axes[i][j]
            nom = _db(nominal[:, i, j])
            series = [nom, _db(alpha[:, i, j]), _db(beta[:, i, j])]
            if frf is not None:
                series.append(_db(frf[:, i, j]))
            ylim = _limits(series)
            _shade(ax, f_hz if bounds_f_hz is None else bounds_f_hz, _db(alpha[:, i, j]),
                   _db(beta[:, i, j]), ylim, "model set")
            if frf is not None:
                ax.semilogx(frf_f_hz, _db(frf[:, i, j]), ".", ms=2.5, color=_FRF_COLOR,
                            label="FRF estimate")
            ax.semilogx(f_hz, nom, "-", color=_NOMINAL_COLOR, lw=1.2, label="nominal model")
            ax.set_ylim(*ylim)
            ax.set_xlim(f_hz[0], f_hz[-1])
            ax.grid(True, which="both", alpha=0.3)
            ax.set_title(f"P{i + 1}{j + 1}", fontsize=10)
            if j == 0:
                ax.set_ylabel("magnitude [dB]")
            if i == p - 1:
                ax.set_xlabel("frequency [Hz]")
    axes[0][0].legend(loc="lower left", fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    _save_atomically(fig, path)
    return path


def plot_singular_values(
    path: str | Path,
    f_hz: np.ndarray,
    alpha: np.ndarray,
    beta: np.ndarray,
    nominal: np.ndarray,
    title: str = "Model set, singular-value bounds",
    bounds_f_hz: np.ndarray | None = None,
) -> Path:
    """Fig. 6 analogue: singular values of the model (lines) and the set (shaded).

    Parameters
    ----------
    path : str or Path
        Output PNG.
    f_hz : numpy.ndarray
        ``(nf,)`` frequencies.
    alpha, beta : numpy.ndarray
        ``(nf,)`` bounds ``alpha <= sigma_min(P)``, ``sigma_max(P) <= beta``
        (Theorems 10 and 14).
    nominal : numpy.ndarray
        ``(nf, p, m)`` nominal model response.
    title : str
        Figure title.
    bounds_f_hz : numpy.ndarray, optional
        Frequencies of ``alpha`` and ``beta`` when they differ from ``f_hz``.

    Returns
    -------
    Path
        The file written.
    """
    path = Path(path)
    sv = np.linalg.svd(nominal, compute_uv=False)
    fig, ax = plt.subplots(figsize=(10, 5.5))
    series = [_db(sv[:, 0]), _db(sv[:, -1]), _db(alpha), _db(beta)]
    ylim = _limits(series)
    _shade(ax, f_hz if bounds_f_hz is None else bounds_f_hz, _db(alpha), _db(beta), ylim,
           "model set")
    for k in range(sv.shape[1]):
        ax.semilogx(f_hz, _db(sv[:, k]), "-", color=_NOMINAL_COLOR, lw=1.2,
                    label="nominal model" if k == 0 else None)
    ax.set_ylim(*ylim)
    ax.set_xlim(f_hz[0], f_hz[-1])
    ax.grid(True, which="both", alpha=0.3)
    ax.set_xlabel("frequency [Hz]")
    ax.set_ylabel("singular values [dB]")
    ax.legend(loc="lower left", fontsize=9)
    ax.set_title(title)
    fig.tight_layout()
    _save_atomically(fig, path)
    return path


#: File names of the figures a results folder holds.
FIGURE_FILES: dict[str, str] = {
    "fig5": "fig5_elementwise_bounds.png",
    "fig6": "fig6_singular_value_bounds.png",
}


def envelope_steps(f_hz: np.ndarray, env: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Step form of interval envelopes: ``env[k]`` on ``[f_k, f_k+1]`` for plotting.

    Returns frequencies ``(2 (nf - 1),)`` and values ``(2 (nf - 1), ...)``.
    """
    f = np.asarray(f_hz, float)
    return np.repeat(f, 2)[1:-1], np.repeat(np.asarray(env), 2, axis=0)


def write_figures(results, directory: str | Path) -> dict[str, Path]:
    """Write the Fig. 5 and Fig. 6 analogues of a :class:`rcrid_nodes.results.Results`.

    The set is shaded between the envelopes valid on every grid interval
    (``*_env`` arrays) when the results hold them, else between the line values.

    Parameters
    ----------
    results : rcrid_nodes.results.Results
        Needs arrays ``f_grid``, ``alpha_elem``, ``beta_elem``, ``P_nominal``,
        ``alpha_sv``, ``beta_sv`` and optionally ``frf_f``, ``frf_P`` and the envelopes.
    directory : str or Path
        Results folder.

    Returns
    -------
    dict
        ``{"fig5": path, "fig6": path}``.
    """
    a = results.arrays
    out = Path(directory)
    h = results.headline
    tag = f"order {h.order}, gamma = {h.gamma:.3g}"
    paths = {k: out / v for k, v in FIGURE_FILES.items()}
    f = a["f_grid"]
    bounds = {}
    for name in ("alpha_elem", "beta_elem", "alpha_sv", "beta_sv"):
        if f"{name}_env" in a:
            f_b, bounds[name] = envelope_steps(f, a[f"{name}_env"])
        else:
            f_b, bounds[name] = f, a[name]
    plot_elementwise(paths["fig5"], f, bounds["alpha_elem"], bounds["beta_elem"], a["P_nominal"],
                     frf_f_hz=a.get("frf_f"), frf=a.get("frf_P"),
                     title=f"Model set, elementwise gain bounds ({tag})", bounds_f_hz=f_b)
    plot_singular_values(paths["fig6"], f, bounds["alpha_sv"], bounds["beta_sv"], a["P_nominal"],
                         title=f"Model set, singular-value bounds ({tag})", bounds_f_hz=f_b)
    return paths
