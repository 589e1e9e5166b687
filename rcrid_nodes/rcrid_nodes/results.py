"""Identification results: one object for the node, the offline command and the files.

A :class:`Results` holds JSON-safe scalars (``summary``) and numpy arrays (``arrays``).
On disk a results folder contains

- ``results.json``: ``{"format": "rcrid-results/1", "summary": {...}, "arrays": {name:
  {"shape": [...], "dtype": "..."}}}``, readable with the standard library;
- ``results.npz``: every array under the same name, readable with ``numpy.load``;
- PNG plots (analogues of the paper's Fig. 5 and Fig. 6) and ``summary.txt``.

State-space models are stored as four arrays ``<name>_A``, ``<name>_B``, ``<name>_C``,
``<name>_D`` with the sample time in ``summary["sample_time"]``. See
``docs/results_format.md`` for every key.
"""

from __future__ import annotations

import json
import math
import os
import secrets
import shutil
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import control
import numpy as np

from rcrid_nodes.errors import RcridError

FORMAT = "rcrid-results/1"
#: Files a result consists of (plus every ``*.png``); others in the folder are carried over.
RESULT_FILES = ("results.json", "results.npz", "summary.txt", "results.tmp.npz",
                "results.json.tmp")
_TMP_TAG = ".rcrid-tmp-"  # .<name>.rcrid-tmp-<pid>-<random>: a save in progress
_OLD_TAG = ".rcrid-old-"  # .<name>.rcrid-old-<pid>-<random>: the result being replaced
#: Limits on the files carried over from a folder being replaced (else it is refused).
_MAX_CARRIED_FILES, _MAX_CARRIED_BYTES = 50, 100 * 2**20
#: Models stored in results (name -> meaning).
MODEL_NAMES: dict[str, str] = {
    "P_hat": "nominal model P^ = N^ D^^-1 (order n)",
    "N_hat": "numerator coprime factor N^ of (12)",
    "D_hat": "denominator coprime factor D^ of (12)",
    "Nc": "(Wu, Wy)-normalized RCF numerator of Cexp (14)",
    "Dc": "(Wu, Wy)-normalized RCF denominator of Cexp (14)",
    "Cexp": "experimental controller",
}


def to_jsonable(value: Any) -> Any:
    """Strict-JSON form of a summary: numpy scalars and arrays to Python, inf/nan as strings."""
    if isinstance(value, Mapping):
        return {str(k): to_jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [to_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return to_jsonable(value.tolist())
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)  # "inf", "-inf", "nan"
    return value


def from_jsonable(value: Any) -> Any:
    """Inverse of :func:`to_jsonable` (``"inf"``, ``"-inf"``, ``"nan"`` back to floats)."""
    if isinstance(value, dict):
        return {k: from_jsonable(v) for k, v in value.items()}
    if isinstance(value, list):
        return [from_jsonable(v) for v in value]
    if value in ("inf", "-inf", "nan"):
        return float(value)
    return value


class ResultsFolderError(OSError):
    """A results folder cannot be replaced (it is not one); the message names it."""


class ResultsFormatError(RcridError):
    """A results folder is not in the format :meth:`Results.load` reads (named file and key)."""


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _leftovers(out: Path, tag: str) -> list[Path]:
    """``.<name><tag><pid>-*`` folders next to ``out`` whose writing process is gone."""
    found = []
    for path in out.parent.glob(f".{out.name}{tag}*"):
        pid = path.name[len(out.name) + 1 + len(tag):].split("-", 1)[0]
        if path.is_dir() and not (pid.isdigit() and _pid_alive(int(pid))):
            found.append(path)
    return found


def recover_interrupted_save(directory: str | Path) -> None:
    """Clean up after a :meth:`Results.save` killed mid-way (SIGKILL, power loss).

    Temporary folders of dead writers are removed.  A result renamed away for a swap that
    never completed is put back when ``directory`` itself is missing, else removed.
    """
    out = Path(directory).absolute()
    for path in _leftovers(out, _TMP_TAG):
        shutil.rmtree(path, ignore_errors=True)
    for path in sorted(_leftovers(out, _OLD_TAG), key=lambda p: p.stat().st_mtime,
                       reverse=True):
        if not out.exists():
            path.rename(out)  # the previous complete result, renamed away mid-swap
        else:
            shutil.rmtree(path, ignore_errors=True)


def _foreign_files(out: Path) -> list[Path]:
    """Files of an existing folder ``out`` that are not part of a result (carried over).

    Raises
    ------
    ResultsFolderError
        If ``out`` is a file, holds a subfolder, too much else, or contains the working
        directory.
    """
    if not out.exists():
        return []
    if not out.is_dir():
        raise ResultsFolderError(f"results folder {out}: exists and is not a folder")
    cwd = Path.cwd().resolve()
    if out.resolve() == cwd or out.resolve() in cwd.parents:
        raise ResultsFolderError(f"results folder {out}: is the working directory or one of "
                                 "its parents; choose a folder of its own (--output)")
    foreign = []
    for path in out.iterdir():
        if path.is_dir() or path.is_symlink():
            raise ResultsFolderError(
                f"results folder {out}: holds {path.name!r}, which a results folder does not; "
                "not replacing it (choose another --output)")
        if path.name not in RESULT_FILES and path.suffix != ".png":
            foreign.append(path)
    if (len(foreign) > _MAX_CARRIED_FILES
            or sum(p.stat().st_size for p in foreign) > _MAX_CARRIED_BYTES):
        raise ResultsFolderError(
            f"results folder {out}: holds {len(foreign)} other files; not replacing it "
            "(choose another --output)")
    return foreign


def _new_sibling(out: Path, tag: str) -> Path:
    """Create the empty folder ``.<name><tag><pid>-<random>`` next to ``out`` (umask mode)."""
    path = out.parent / f".{out.name}{tag}{os.getpid()}-{secrets.token_hex(4)}"
    path.mkdir()
    return path


def _swap_in(new: Path, out: Path) -> None:
    """Replace ``out`` by the complete folder ``new`` (same parent): old away, new in."""
    if not out.exists():
        new.rename(out)
        return
    old = _new_sibling(out, _OLD_TAG)
    out.replace(old)  # an empty folder can be replaced by rename
    try:
        new.rename(out)
    except BaseException:
        old.rename(out)
        raise
    shutil.rmtree(old, ignore_errors=True)


@dataclass(frozen=True)
class Headline:
    """The numbers every consumer of a result reads, typed (issue 11, "structure").

    The pipeline (:func:`rcrid_nodes.pipeline.identify`) writes them into
    ``Results.summary`` with many more; the result topics, the node status, the plots,
    ``rcrid analyze`` / ``run`` / ``demo`` read them through :attr:`Results.headline`, so a
    missing or mistyped key is one named :class:`ResultsFormatError`, not a ``KeyError``
    (or a silent ``None``) in each reader.

    Attributes
    ----------
    plan : str
        Name of the identification plan.
    sample_time : float
        ``Ts`` of the data and every model [s].
    axes : tuple of str
        Axis names; ``n_axes = len(axes)``, the models are ``n x n``.
    order : int
        McMillan degree of ``P^``.
    gamma : float
        Radius of the dual-Youla set (Section III): ``sup ||Du||_inf`` quantified from
        the validation data.
    gamma_guaranteed : bool
        ``gamma`` bounds ``||Du||_inf`` on the whole frequency axis (diagnostics passed).
    informative : bool
        The set's gain bounds are informative in the control band.
    J_nominal, J_bound, J_wc : float
        ``J(P^, Cexp)``, the Theorem 6 bound ``J(P^, Cexp) + gamma`` (rounding-safe) and
        ``J_WC(P, Cexp)`` from the mu upper bound.
    warnings : tuple of str
        Named warnings of the diagnostics (empty: none).
    """

    plan: str
    sample_time: float
    axes: tuple[str, ...]
    order: int
    gamma: float
    gamma_guaranteed: bool
    informative: bool
    J_nominal: float
    J_bound: float
    J_wc: float
    warnings: tuple[str, ...]

    @property
    def n_axes(self) -> int:
        """Number of axes ``n``."""
        return len(self.axes)

    @classmethod
    def from_summary(cls, summary: Mapping[str, Any]) -> Headline:
        """Read and type-check the headline keys of a summary.

        Raises
        ------
        ResultsFormatError
            A key is missing or has the wrong type (named). A summary written before axes
            were carried (issue 11) reads as the two axes ``x, y``.
        """
        def get(key: str, kind: type | tuple[type, ...]) -> Any:
            if key not in summary:
                raise ResultsFormatError(f"results summary lacks {key!r}")
            v = summary[key]
            if isinstance(v, bool) and kind is not bool:
                raise ResultsFormatError(f"results summary: {key!r} must be a number, got {v!r}")
            if not isinstance(v, kind):
                raise ResultsFormatError(f"results summary: {key!r} has type "
                                         f"{type(v).__name__}, need {kind}")
            return v

        number = (int, float)
        axes = summary.get("axes", ["x", "y"])
        if not isinstance(axes, (list, tuple)) or not all(isinstance(a, str) for a in axes):
            raise ResultsFormatError(f"results summary: 'axes' must be a list of names, got {axes!r}")
        return cls(plan=str(get("plan", str)), sample_time=float(get("sample_time", number)),
                   axes=tuple(axes), order=int(get("order", int)),
                   gamma=float(get("gamma", number)),
                   gamma_guaranteed=bool(get("gamma_guaranteed", bool)),
                   informative=bool(get("informative", bool)),
                   J_nominal=float(get("J_nominal", number)),
                   J_bound=float(get("J_bound", number)), J_wc=float(get("J_wc", number)),
                   warnings=tuple(str(w) for w in get("warnings", list)))


@dataclass(frozen=True)
class Results:
    """Results of one identification run.

    Attributes
    ----------
    summary : dict
        JSON-safe scalars and short lists (order, gamma, J values, grid sizes, sources,
        timings, how each number was obtained).
    arrays : dict of str to numpy.ndarray
        Frequency grids, FRF estimates, gain bounds, model matrices.
    """

    summary: dict[str, Any]
    arrays: dict[str, np.ndarray] = field(default_factory=dict)

    @property
    def headline(self) -> Headline:
        """The typed headline numbers of :attr:`summary` (:class:`Headline`)."""
        return Headline.from_summary(self.summary)

    def model(self, name: str) -> control.StateSpace:
        """The stored state-space model ``name`` (see :data:`MODEL_NAMES`)."""
        try:
            mats = [self.arrays[f"{name}_{m}"] for m in "ABCD"]
        except KeyError as exc:
            have = sorted({k.rsplit("_", 1)[0] for k in self.arrays if k[-2:] in ("_A",)})
            raise ResultsFormatError(f"no model {name!r} in results; have {have}") from exc
        return control.ss(*mats, float(self.summary["sample_time"]))

    def save(self, directory: str | Path, plots: bool = True) -> dict[str, Path]:
        """Write ``results.json``, ``results.npz``, ``summary.txt`` and the plots, atomically.

        Everything is written into a temporary folder next to ``directory``
        (``.<name>.rcrid-tmp-<pid>-<random>``), which is then swapped in: an existing
        folder is renamed away (``.<name>.rcrid-old-...``), the new one renamed in, the old
        one deleted.  So an existing result is only ever replaced by a complete new one,
        plots of an earlier run never sit beside new numbers (``plots=False`` leaves no
        PNG), and an interrupted, refused or disk-full write leaves the previous result as
        it was (the temporary folder is removed, or on SIGKILL the next save removes it).
        Files in the folder that a result does not consist of (e.g. ``rcrid run``'s
        validation plans) are carried over into the new folder.

        Parameters
        ----------
        directory : str or Path
            Results folder (created, or replaced).
        plots : bool
            Also write the PNG figures.

        Returns
        -------
        dict
            Written file paths by kind (inside ``directory``).

        Raises
        ------
        ResultsFolderError
            If ``directory`` exists but is not a results folder (holds subfolders, or is the
            working directory or one of its parents): it is never replaced.
        OSError
            If writing fails; the previous result is then intact.
        """
        out = Path(directory).absolute()
        if out.is_symlink():
            out = out.resolve()  # replace the folder the link points to, keep the link
        out.parent.mkdir(parents=True, exist_ok=True)
        recover_interrupted_save(out)
        carried = _foreign_files(out)
        tmp = _new_sibling(out, _TMP_TAG)
        try:
            names = self._write_into(tmp, plots)
            for path in carried:
                shutil.copy2(path, tmp / path.name)
            _swap_in(tmp, out)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        return {kind: out / name for kind, name in names.items()}

    def _write_into(self, folder: Path, plots: bool) -> dict[str, str]:
        """Write every file of the result into the (new, empty) ``folder``; names by kind."""
        index = {k: {"shape": list(v.shape), "dtype": str(v.dtype)} for k, v in self.arrays.items()}
        doc = {"format": FORMAT, "summary": to_jsonable(self.summary), "arrays": index}
        with open(folder / "results.npz", "wb") as fh:
            np.savez(fh, **self.arrays)
        (folder / "results.json").write_text(json.dumps(doc, indent=2, sort_keys=True))
        (folder / "summary.txt").write_text(format_summary(self) + "\n")
        names = {"json": "results.json", "npz": "results.npz", "summary": "summary.txt"}
        if plots:
            from rcrid_nodes import plots as _plots

            names.update({k: p.name for k, p in _plots.write_figures(self, folder).items()})
        return names

    @classmethod
    def load(cls, directory: str | Path) -> Results:
        """Read a results folder written by :meth:`save`."""
        d = Path(directory)
        jpath = d / "results.json"
        if not jpath.is_file():
            raise FileNotFoundError(f"no results.json in {d} (not a results folder, or incomplete)")
        doc = json.loads(jpath.read_text())
        if doc.get("format") != FORMAT:
            raise ResultsFormatError(f"{jpath}: unknown results format {doc.get('format')!r}, "
                                     f"expected {FORMAT}")
        with np.load(d / "results.npz") as npz:
            arrays = {k: npz[k] for k in npz.files}
        missing = sorted(set(doc["arrays"]) - set(arrays))
        if missing:
            raise ResultsFormatError(f"{d / 'results.npz'}: arrays listed in results.json are "
                                     f"missing: {missing}")
        return cls(summary=from_jsonable(doc["summary"]), arrays=arrays)


def _fmt(x: Any) -> str:
    if isinstance(x, float):
        return "inf" if math.isinf(x) else f"{x:.4g}"
    return str(x)


def format_summary(results: Results, extra: list[tuple[str, Any]] | None = None) -> str:
    """Human-readable summary (what ``make demo`` and ``rcrid report`` print).

    Parameters
    ----------
    results : Results
        The results.
    extra : list of (str, object), optional
        More rows, printed after the summary's own (before the warnings).
    """
    s = results.summary
    rows = [
        ("plan", s.get("plan")),
        ("sources", ", ".join(map(str, s.get("sources", [])))),
        ("model order n", s.get("order")),
        ("identification lines", s.get("n_lines")),
        ("fit criterion (10) at the lines", s.get("criterion")),
        ("gamma (used for the set)", s.get("gamma")),
        ("gamma unfalsified [16]", s.get("gamma_unfalsified")),
        ("confidence level", s.get("confidence")),
        ("J(P^, Cexp)", s.get("J_nominal")),
        ("J(P^, Cexp) + gamma (Thm 6)", s.get("J_bound")),
        ("J_WC(P, Cexp) (mu)", s.get("J_wc")),
        ("gamma / J(P^, Cexp)", s.get("gamma_over_J")),
        ("bound frequencies", s.get("n_bound_frequencies")),
        ("time [s]", s.get("time_total")),
    ]
    d = s.get("diagnostics")
    if d:
        rows[7:7] = [("gamma from the lines alone", s.get("gamma_lines")),
                     ("gamma bounds ||Du||_inf", "yes" if s.get("gamma_guaranteed") else
                      "NO (estimate, see warnings)")]
        for b in d["bands"]:
            rows.append((f"{b['name']} ({b['f_min_hz']:.3g}-{b['f_max_hz']:.4g} Hz)",
                         f"beta finite {100 * b['beta_finite_sv']:.0f} %, alpha > 0 "
                         f"{100 * b['alpha_positive_sv']:.0f} %, median beta/alpha "
                         f"{_fmt(b['median_beta_over_alpha_sv'])}"))
        rows.append(("max sigma(gamma H11)", f"{d['max_gamma_sigma_h11']:.4g} at "
                                             f"{d['f_max_gamma_sigma_h11_hz']:.4g} Hz"))
        for v in d["validation"]:
            lpb = v["lines_per_bandwidth_at_peak"]
            at_peak = (f"{lpb:.3g} lines per bandwidth at the peak" if math.isfinite(lpb)
                       else "no resonance at the peak")
            rows.append((f"validation {v['condition']}",
                         f"{v['lines']} lines, peak at {v['f_peak_hz']:.5g} Hz ({at_peak}), "
                         f"{v['cv_failures']} leave-one-out misses"))
        rows.append(("informative set", "yes" if d["informative"] else "NO"))
    rows += list(extra or [])
    width = max(len(k) for k, _ in rows)
    text = "\n".join(f"{k:<{width}}  {_fmt(v)}" for k, v in rows if v is not None)
    warnings = s.get("warnings") or []
    if warnings:
        text += "\n\nWARNINGS (" + str(len(warnings)) + ")\n" + "\n".join(f"- {w}" for w in warnings)
    return text
