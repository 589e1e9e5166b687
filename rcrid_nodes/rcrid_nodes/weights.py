"""Weighting filters of the control criterion (1): ``W = diag(Wy, Wu)``, ``V = diag(V2, V1)``.

The criterion ``J(P, C) = || W T(P, C) V ||_inf`` (paper (1)) needs four bistable weights
(stable, biproper, stable inverse). The default is the loop-shaping choice of BRIEF
section 1::

    Wy = W2,  Wu = W1^-1,  V2 = W2^-1,  V1 = W1,   J = || T(W2 P W1, W1^-1 C W2^-1) ||_inf

with ``W2`` a constant output scaling and ``W1`` a per-axis shaping filter designed from
engineering data only (nominal moving mass 20 kg, *not* the simulated truth) so that the
shaped plant ``W2 P W1`` crosses over at the 90 Hz target bandwidth (paper Section V-A).

Per axis, in continuous time and then Tustin-discretised (prewarped at the crossover)::

    W1(s) = K * (s + 2 pi f_bz) / (s + 2 pi f_bp) * (s / (2 pi f_lz) + 1) / (s / (2 pi f_lp) + 1)

a low-frequency boost (a bistable stand-in for an integrator: gain ``f_bz / f_bp`` at DC)
and a lead around the crossover; ``K`` makes ``|W2 P_nom W1| = 1`` at the crossover with
``P_nom`` the ZOH of ``1 / (m s^2)``. Tustin maps stable poles and zeros of a biproper filter
to stable poles and zeros, so the discrete weights stay bistable.

Weights are configured in ``config/weights.yaml`` (format documented there and in
:func:`weights_from_dict`); the defaults below are the same numbers. Weights are ``n x n``
per block for ``n`` axes (``W`` and ``V`` are ``2n x 2n``) and carry their sample time
(every weight's ``dt``); a weights file may state ``sample_time``, which must then agree
with the data's.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import control
import numpy as np

from rcrid_nodes import schema
from rcrid_nodes.config_io import MAX_CONFIG_BYTES, clip, load_yaml_file, short_repr
from rcrid_nodes.errors import RcridError, SampleTimeMismatchError
from rcrid_nodes.lti import DEFAULT_SAMPLE_TIME, check_same_sample_time, check_sample_time

#: Default loop-shaping design (identical to ``config/weights.yaml``).
DEFAULT_LOOP_SHAPING: dict[str, Any] = {
    "mass_kg": [20.0, 20.0],
    "crossover_hz": 90.0,
    "output_scale": 1.0e6,
    "boost": {"zero_hz": 9.0, "pole_hz": 0.9},
    "lead": {"zero_hz": 30.0, "pole_hz": 270.0},
}

#: Names of the four weights, in the order ``Wy, Wu, V2, V1``.
WEIGHT_NAMES: tuple[str, ...] = ("Wy", "Wu", "V2", "V1")

_STABILITY_MARGIN = 1e-9  # a pole or zero with |z| >= 1 - margin is not accepted

#: Highest order (number of poles) of one axis of an explicit weight. The default weights
#: have 2 per axis; every weight state enters the factorizations and the generalized plant
#: of the mu analysis, and order-60 weights took 71 s and 4 GB.
MAX_WEIGHT_ORDER_PER_AXIS = 20
#: Largest weights file [bytes] (the packaged one is below 3 kB).
MAX_WEIGHTS_FILE_BYTES = MAX_CONFIG_BYTES


class WeightError(RcridError):
    """A weighting filter is not bistable, has the wrong size, or its description is bad."""


def check_bistable(sys: control.StateSpace, name: str, size: int | None = None,
                   sample_time: float | None = None) -> None:
    """Raise unless ``sys`` is a discrete, stable, biproper system with a stable inverse.

    Parameters
    ----------
    sys : control.StateSpace
        Candidate weighting filter (square, discrete).
    name : str
        Name used in the error message (``"Wy"``, ``"V1"``, ...).
    size : int, optional
        Required number of inputs and outputs; ``None``: any square size.
    sample_time : float, optional
        Required ``dt``; ``None``: any valid sample time.

    Raises
    ------
    WeightError
        Naming the weight and which of the conditions (discrete with a valid ``dt``, size,
        at most ``size *`` :data:`MAX_WEIGHT_ORDER_PER_AXIS` states, stable, biproper,
        stable inverse) fails, with the offending pole or zero.

    Notes
    -----
    Bistability is required by the criterion (1) of the paper: ``W`` and ``V`` must be
    units of RH-infinity so that ``J`` and the coprime factorizations of Theorem 3 and
    Definition 5 are well defined. The test is on the realization: the poles are the
    eigenvalues of ``A``, the zeros those of ``A - B D^-1 C``.
    """
    if not isinstance(sys, control.StateSpace):
        raise WeightError(f"weight {name}: must be a control.StateSpace, got {type(sys).__name__}")
    if not control.isdtime(sys, strict=True) or sys.dt is True:
        raise WeightError(f"weight {name}: must be discrete-time with a numeric dt, got dt = {sys.dt}")
    try:
        check_sample_time(float(sys.dt), f"weight {name}: dt")
        if sample_time is not None:
            check_same_sample_time(float(sys.dt), f"weight {name}", sample_time, "the other weights")
    except RcridError as exc:
        raise WeightError(str(exc)) from None
    size = sys.ninputs if size is None else size
    if sys.ninputs != size or sys.noutputs != size:
        raise WeightError(
            f"weight {name}: must be {size}x{size}, got {sys.noutputs}x{sys.ninputs}"
        )
    if sys.nstates > size * MAX_WEIGHT_ORDER_PER_AXIS:
        raise WeightError(
            f"weight {name}: {sys.nstates} states, more than the limit of "
            f"{size * MAX_WEIGHT_ORDER_PER_AXIS} ({MAX_WEIGHT_ORDER_PER_AXIS} per axis, "
            "MAX_WEIGHT_ORDER_PER_AXIS)")
    A, B, C, D = (np.asarray(m, dtype=float) for m in (sys.A, sys.B, sys.C, sys.D))
    if not all(np.all(np.isfinite(m)) for m in (A, B, C, D)):
        raise WeightError(f"weight {name}: realization has non-finite entries")
    if A.size:
        poles = np.linalg.eigvals(A)
        worst = poles[np.argmax(np.abs(poles))]
        if abs(worst) >= 1.0 - _STABILITY_MARGIN:
            raise WeightError(
                f"weight {name}: not bistable, unstable pole at z = {worst:.6g} (|z| = {abs(worst):.6g})"
            )
    if np.linalg.cond(D) > 1e12:
        raise WeightError(f"weight {name}: not bistable, not biproper (D is singular, cond = "
                          f"{np.linalg.cond(D):.3g})")
    if A.size:
        zeros = np.linalg.eigvals(A - B @ np.linalg.solve(D, C))
        worst = zeros[np.argmax(np.abs(zeros))]
        if abs(worst) >= 1.0 - _STABILITY_MARGIN:
            raise WeightError(
                f"weight {name}: not bistable, inverse unstable: zero at z = {worst:.6g} "
                f"(|z| = {abs(worst):.6g})"
            )


def inverse(sys: control.StateSpace) -> control.StateSpace:
    """Inverse of a biproper system: ``[A - B D^-1 C, B D^-1; -D^-1 C, D^-1]``.

    Parameters
    ----------
    sys : control.StateSpace
        Square system with invertible ``D``.

    Returns
    -------
    control.StateSpace
        ``sys^-1`` with the same number of states and the same ``dt``.
    """
    A, B, C, D = (np.asarray(m, dtype=float) for m in (sys.A, sys.B, sys.C, sys.D))
    Di = np.linalg.inv(D)
    return control.ss(A - B @ Di @ C, B @ Di, -Di @ C, Di, sys.dt)


@dataclass(frozen=True)
class Weights:
    """The four bistable weights of criterion (1), ``n x n`` discrete state-space systems.

    All four have the same size ``n`` (the number of axes) and the same ``dt``.

    Attributes
    ----------
    Wy, Wu : control.StateSpace
        Output weights, ``W = diag(Wy, Wu)`` acting on ``[y; u]``.
    V2, V1 : control.StateSpace
        Input weights, ``V = diag(V2, V1)`` acting on ``[r2; r1]``.

    Raises
    ------
    WeightError
        On construction, if any weight is not bistable (the message names it).
    """

    Wy: control.StateSpace
    Wu: control.StateSpace
    V2: control.StateSpace
    V1: control.StateSpace

    def __post_init__(self) -> None:
        check_bistable(self.Wy, "Wy")
        for name in WEIGHT_NAMES[1:]:
            check_bistable(getattr(self, name), name, self.Wy.ninputs, float(self.Wy.dt))

    @property
    def n_axes(self) -> int:
        """Number of axes ``n`` (each weight is ``n x n``)."""
        return int(self.Wy.ninputs)

    @property
    def dt(self) -> float:
        """Sample time of the weights [s]."""
        return float(self.Wy.dt)

    @property
    def W(self) -> control.StateSpace:
        """Output weight ``W = diag(Wy, Wu)`` (``2n x 2n``)."""
        return control.append(self.Wy, self.Wu)

    @property
    def V(self) -> control.StateSpace:
        """Input weight ``V = diag(V2, V1)`` (``2n x 2n``)."""
        return control.append(self.V2, self.V1)

    @classmethod
    def from_yaml(cls, path: str | Path, *, n_axes: int | None = None,
                  sample_time: float | None = None) -> Weights:
        """Weights from a YAML file in the format of ``config/weights.yaml``.

        Parameters
        ----------
        path : str or pathlib.Path
            YAML file.
        n_axes, sample_time : optional
            Number of axes and sample time of the data (see :func:`weights_from_dict`).

        Returns
        -------
        Weights
            The validated weights.

        Raises
        ------
        WeightError
            If the file is missing, larger than :data:`MAX_WEIGHTS_FILE_BYTES`, not valid
            YAML (anchors, aliases and merge keys refused, nesting limited, see
            :mod:`rcrid_nodes.config_io`), or describes a bad weight.
        """
        p = Path(path)
        if not p.is_file():
            raise WeightError(f"weights file {p} does not exist")
        d = load_yaml_file(p, WeightError, "weights file", MAX_WEIGHTS_FILE_BYTES,
                           "MAX_WEIGHTS_FILE_BYTES")
        try:
            return weights_from_dict(d, n_axes=n_axes, sample_time=sample_time)
        except WeightError as exc:
            raise WeightError(f"weights file {p}: {exc}") from exc


def _number(d: Mapping[str, Any], key: str, where: str) -> float:
    """The positive finite number ``d[key]`` (missing: named error)."""
    schema.mapping(d, where, WeightError, d if isinstance(d, Mapping) else (), required=(key,))
    return schema.number(d[key], f"{where}.{key}", WeightError, 0.0, lo_open=True)


def _nominal_rigid_body(mass: float, dt: float) -> control.StateSpace:
    """ZOH discretisation of ``1 / (m s^2)``: the engineering model the weights are shaped on."""
    g = control.ss([[0.0, 1.0], [0.0, 0.0]], [[0.0], [1.0 / mass]], [[1.0, 0.0]], [[0.0]])
    return control.c2d(g, dt, method="zoh")


def _response(sys: control.StateSpace, f_hz: float) -> complex:
    from rcrid_nodes.lti import freqresp

    return complex(freqresp(sys, [f_hz])[0, 0, 0])


def shaping_filter(
    mass_kg: float,
    crossover_hz: float,
    output_scale: float,
    boost: tuple[float, float],
    lead: tuple[float, float],
    sample_time: float = DEFAULT_SAMPLE_TIME,
) -> control.StateSpace:
    """One axis of ``W1``: boost and lead, gain set for crossover of ``W2 P_nom W1``.

    Parameters
    ----------
    mass_kg : float
        Nominal moving mass of the axis [kg] (engineering data).
    crossover_hz : float
        Target crossover of the shaped loop ``W2 P W1`` [Hz] (paper: 90 Hz).
    output_scale : float
        Constant ``W2`` of the axis [1/m].
    boost : tuple of float
        ``(zero_hz, pole_hz)`` of the low-frequency boost, ``pole_hz < zero_hz``.
    lead : tuple of float
        ``(zero_hz, pole_hz)`` of the lead, ``zero_hz < crossover_hz < pole_hz``.
    sample_time : float
        Sample time ``dt`` of the filter [s].

    Returns
    -------
    control.StateSpace
        SISO discrete bistable filter (2 states), Tustin prewarped at the crossover.

    Raises
    ------
    WeightError
        If the corner frequencies are out of order or above the Nyquist frequency.
    """
    dt = float(sample_time)
    nyq = 0.5 / dt
    bz, bp = boost
    lz, lp = lead
    if not (0 < bp < bz and 0 < lz < crossover_hz < lp < nyq):
        raise WeightError(
            "weight W1: need 0 < boost.pole_hz < boost.zero_hz and "
            f"0 < lead.zero_hz < crossover_hz < lead.pole_hz < {nyq} Hz; got boost "
            f"({bz}, {bp}), lead ({lz}, {lp}), crossover {crossover_hz}"
        )
    s = control.tf("s")
    w = 2 * np.pi
    shape = (s + w * bz) / (s + w * bp) * (s / (w * lz) + 1) / (s / (w * lp) + 1)
    wc = w * crossover_hz
    shape_d = control.c2d(control.ss(shape), dt, method="tustin", prewarp_frequency=wc)
    loop = output_scale * _response(_nominal_rigid_body(mass_kg, dt), crossover_hz)
    k = 1.0 / abs(loop * _response(shape_d, crossover_hz))
    return control.ss(shape_d.A, shape_d.B, shape_d.C * k, shape_d.D * k, dt)


def _diag(systems: Sequence[control.StateSpace]) -> control.StateSpace:
    out = systems[0]
    for s in systems[1:]:
        out = control.append(out, s)
    return control.ss(out.A, out.B, out.C, out.D, systems[0].dt)


def loop_shaping_weights(W1: control.StateSpace, W2: control.StateSpace) -> Weights:
    """Loop-shaping weights ``Wy = W2, Wu = W1^-1, V2 = W2^-1, V1 = W1`` (BRIEF section 1).

    Parameters
    ----------
    W1 : control.StateSpace
        n x n bistable input shaping filter.
    W2 : control.StateSpace
        n x n bistable output shaping filter (same size and ``dt``).

    Returns
    -------
    Weights
        With ``J(P, C) = || T(W2 P W1, W1^-1 C W2^-1) ||_inf`` (criterion (1)).

    Raises
    ------
    WeightError
        If ``W1`` or ``W2`` is not bistable.
    """
    check_bistable(W1, "W1")
    check_bistable(W2, "W2", W1.ninputs, float(W1.dt))
    return Weights(Wy=W2, Wu=inverse(W1), V2=inverse(W2), V1=W1)


def _explicit_weight(spec: Any, name: str, n: int, dt: float) -> control.StateSpace:
    where = f"weights.explicit.{name}"
    if not isinstance(spec, Mapping):
        raise WeightError(f"{where}: must be a mapping")
    if "diag" in spec:
        axes = spec["diag"]
        if not isinstance(axes, list) or len(axes) != n:
            raise WeightError(f"{where}.diag: must list one zpk entry per axis ({n})")
        blocks = []
        for i, ax in enumerate(axes):
            w = f"{where}.diag[{i}]"
            if not isinstance(ax, Mapping) or "gain" not in ax:
                raise WeightError(f"{w}: needs keys zeros_hz, poles_hz, gain")
            for key in ("zeros_hz", "poles_hz"):
                roots = ax.get(key, [])
                if not isinstance(roots, list):
                    raise WeightError(f"{w}.{key}: must be a list of frequencies in Hz")
                if len(roots) > MAX_WEIGHT_ORDER_PER_AXIS:
                    raise WeightError(
                        f"weight {name}: axis {i} has {len(roots)} {key[:-3]}, more than the "
                        f"limit of {MAX_WEIGHT_ORDER_PER_AXIS} per axis (MAX_WEIGHT_ORDER_PER_AXIS)")
            zeros = [-2 * np.pi * float(f) for f in ax.get("zeros_hz", [])]
            poles = [-2 * np.pi * float(f) for f in ax.get("poles_hz", [])]
            if len(zeros) != len(poles):
                raise WeightError(f"weight {name}: not bistable, axis {i} is not biproper "
                                  f"({len(zeros)} zeros, {len(poles)} poles)")
            g = float(ax["gain"])
            if not poles:
                blocks.append(control.ss([], [], [], [[g]], dt))
                continue
            # gain is the high-frequency (s -> inf) gain of the continuous filter
            tf = control.zpk(zeros, poles, g)
            blocks.append(control.ss(control.c2d(control.ss(tf), dt, method="tustin")))
        return _diag(blocks)
    keys = ("A", "B", "C", "D")
    if not all(k in spec for k in keys):
        raise WeightError(f"{where}: needs either 'diag' or all of {keys}")
    n_max = n * MAX_WEIGHT_ORDER_PER_AXIS
    if isinstance(spec["A"], list) and len(spec["A"]) > n_max:
        raise WeightError(
            f"weight {name}: {len(spec['A'])} states, more than the limit of {n_max} for the "
            f"{n} axes ({MAX_WEIGHT_ORDER_PER_AXIS} per axis, MAX_WEIGHT_ORDER_PER_AXIS)")
    try:
        D = np.array(spec["D"], dtype=float)
        nx = len(spec["A"])
        A = np.array(spec["A"], dtype=float).reshape(nx, nx)
        B = np.array(spec["B"], dtype=float).reshape(nx, D.shape[1])
        C = np.array(spec["C"], dtype=float).reshape(D.shape[0], nx)
    except (TypeError, ValueError) as exc:
        raise WeightError(f"{where}: matrices are not consistent numeric arrays "
                          f"({clip(str(exc))})") from exc
    if D.shape != (n, n):
        raise WeightError(f"weight {name}: D is {D.shape[0]}x{D.shape[1]}, the weights are "
                          f"{n}x{n} ({n} axes)")
    return control.ss(A, B, C, D, dt)


def weights_from_dict(d: Any, *, n_axes: int | None = None,
                      sample_time: float | None = None) -> Weights:
    """Weights from a mapping (the content of ``config/weights.yaml``).

    Parameters
    ----------
    d : dict
        Either ``{"loop_shaping": {mass_kg, crossover_hz, output_scale, boost, lead}}``
        (missing keys take :data:`DEFAULT_LOOP_SHAPING`; ``mass_kg`` one number or one per
        axis) or ``{"explicit": {"Wy": ..., "Wu": ..., "V2": ..., "V1": ...}}`` with each
        weight either ``{"diag": [zpk, ...]}`` (one per axis; continuous ``zeros_hz``,
        ``poles_hz`` as positive corner frequencies of stable real roots, high-frequency
        ``gain``; Tustin-discretised) or a discrete realization ``{"A", "B", "C", "D"}``
        at the sample time. Optional ``sample_time`` [s]: the ``dt`` of the weights.
    n_axes : int, optional
        Number of axes of the data; ``None``: from the description (``mass_kg`` list,
        ``diag`` entries, ``D``), else 2.
    sample_time : float, optional
        Sample time of the data; ``None``: the file's ``sample_time``, else
        :data:`rcrid_nodes.lti.DEFAULT_SAMPLE_TIME`.

    Returns
    -------
    Weights
        Validated weights.

    Raises
    ------
    WeightError
        Bad layout, bad numbers, a size other than ``n_axes``, or a weight that is not
        bistable (named).
    rcrid_nodes.errors.SampleTimeMismatchError
        The file's ``sample_time`` differs from ``sample_time`` (both named).
    """
    try:
        return _weights_from_dict(d, n_axes, sample_time)
    except (WeightError, SampleTimeMismatchError):
        raise
    except (TypeError, KeyError, AttributeError, OverflowError, ValueError) as exc:
        # malformed values deep in the mapping (null where a number or list belongs, ...)
        raise WeightError(f"weights: malformed specification ({type(exc).__name__}: "
                          f"{clip(str(exc))})") from exc


def _weights_sample_time(d: Mapping[str, Any], sample_time: float | None) -> float:
    """The weights' ``dt``: the file's ``sample_time`` (checked against the data's) or the data's."""
    if "sample_time" not in d:
        return DEFAULT_SAMPLE_TIME if sample_time is None else float(sample_time)
    try:
        dt = check_sample_time(d["sample_time"], "weights.sample_time")
    except SampleTimeMismatchError:
        raise
    except RcridError as exc:
        raise WeightError(str(exc)) from None
    if sample_time is not None:
        check_same_sample_time(dt, "the weights", sample_time, "the data")
    return dt


def _explicit_size(spec: Mapping[str, Any]) -> int | None:
    """Number of axes an explicit weight description implies (``None``: cannot tell)."""
    w = spec.get("Wy") if isinstance(spec, Mapping) else None
    if isinstance(w, Mapping) and isinstance(w.get("diag"), list):
        return len(w["diag"])
    if isinstance(w, Mapping) and isinstance(w.get("D"), list):
        return len(w["D"])
    return None


def _weights_from_dict(d: Any, n_axes: int | None, sample_time: float | None) -> Weights:
    if not isinstance(d, Mapping) or len(set(d) & {"loop_shaping", "explicit"}) != 1:
        raise WeightError("weights: need exactly one top-level key, 'loop_shaping' or 'explicit'")
    unknown = sorted(set(d) - {"loop_shaping", "explicit", "description", "sample_time"}, key=str)
    if unknown:
        raise WeightError(f"weights: unknown top-level keys {short_repr(unknown)}")
    dt = _weights_sample_time(d, sample_time)
    if "explicit" in d:
        spec = d["explicit"]
        if not isinstance(spec, Mapping) or set(spec) != set(WEIGHT_NAMES):
            raise WeightError(f"weights.explicit: must define exactly {list(WEIGHT_NAMES)}")
        n = n_axes or _explicit_size(spec) or 2
        return Weights(**{w: _explicit_weight(spec[w], w, n, dt) for w in WEIGHT_NAMES})
    ls = dict(DEFAULT_LOOP_SHAPING)
    given = d["loop_shaping"] or {}
    if not isinstance(given, Mapping):
        raise WeightError("weights.loop_shaping: must be a mapping")
    unknown = sorted(set(given) - set(DEFAULT_LOOP_SHAPING), key=str)
    if unknown:
        raise WeightError(f"weights.loop_shaping: unknown keys {short_repr(unknown)}; "
                          f"allowed {sorted(DEFAULT_LOOP_SHAPING)}")
    ls.update(given)
    where = "weights.loop_shaping"
    mass = ls["mass_kg"] if "mass_kg" in given else DEFAULT_LOOP_SHAPING["mass_kg"][0]
    if isinstance(mass, (int, float)):
        masses = [mass] * (n_axes or 2)
    else:
        masses = list(mass)
    n = n_axes or len(masses)
    if len(masses) != n:
        raise WeightError(f"{where}.mass_kg: one number or one per axis ({n}), got {short_repr(mass)}")
    for i, m in enumerate(masses):
        _number({"mass_kg": m}, "mass_kg", f"{where}[{i}]")
    fc = _number(ls, "crossover_hz", where)
    scale = _number(ls, "output_scale", where)
    boost = (_number(ls["boost"], "zero_hz", f"{where}.boost"),
             _number(ls["boost"], "pole_hz", f"{where}.boost"))
    lead = (_number(ls["lead"], "zero_hz", f"{where}.lead"),
            _number(ls["lead"], "pole_hz", f"{where}.lead"))
    W1 = _diag([shaping_filter(float(m), fc, scale, boost, lead, dt) for m in masses])
    W2 = control.ss([], [], [], scale * np.eye(n), dt)
    return loop_shaping_weights(W1, W2)


def default_weights(n_axes: int = 2, sample_time: float = DEFAULT_SAMPLE_TIME) -> Weights:
    """The default loop-shaping weights (90 Hz crossover of ``W2 P_nom W1``, 20 kg per axis).

    Parameters
    ----------
    n_axes : int
        Number of axes ``n``: the same per-axis weights, ``n x n`` diagonal.
    sample_time : float
        Sample time ``dt`` of the weights [s].

    Returns
    -------
    Weights
        ``weights_from_dict({"loop_shaping": {}}, n_axes=..., sample_time=...)``; for 2
        axes at 4e-4 s the same numbers as ``config/weights.yaml``.

    Examples
    --------
    >>> w = default_weights()
    >>> w.V1.ninputs, w.Wy.nstates
    (2, 0)
    >>> default_weights(3, 1e-4).V1.ninputs
    3
    """
    return weights_from_dict({"loop_shaping": {}}, n_axes=n_axes, sample_time=sample_time)
