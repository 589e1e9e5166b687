"""The experimental controller Cexp and serialisation of discrete state-space controllers.

Cexp (paper Section V-A: "an initial Cexp, achieving a bandwidth of 40 Hz") is a
decentralized motion controller, the same per axis: PID (integrator) + lead + second
order low-pass, designed from the nominal rigid-body mass only (no knowledge of the
flexible modes), the way a motion engineer tunes a first controller. Its input is the
servo error ``e = r2 - y`` [m], its output the feedback force [N]; the controller node
adds ``r1``.

Controllers travel as JSON/YAML objects ``{"name", "dt", "A", "B", "C", "D"}`` with
floats written by ``repr`` so a round trip is bit exact (docs/design.md). They are read
through :mod:`rcrid_nodes.config_io` (size, nesting and alias limits) and may have at most
:data:`MAX_CONTROLLER_STATES` states; every problem is a :class:`ControllerError` (a
``ValueError``).
"""

from __future__ import annotations

import json
import zipfile
from pathlib import Path

import control
import numpy as np

from rcrid_nodes import schema
from rcrid_nodes.config_io import clip, load_yaml_file, parse_json_text, read_text_file, short_repr
from rcrid_nodes.errors import ControllerError, DimensionMismatchError, RcridError
from rcrid_nodes.lti import DEFAULT_SAMPLE_TIME, check_same_sample_time, check_sample_time
from rcrid_nodes.plan import MAX_AXES

__all__ = [
    "MAX_CONTROLLER_BYTES", "MAX_CONTROLLER_STATES", "ControllerError", "DiscreteController",
    "cexp", "check_stabilizes_nominal", "controller_from_dict", "controller_from_json",
    "controller_to_dict", "controller_to_json", "load_controller", "save_controller",
    "validate_controller",
]

#: Most states a controller may have. Cexp has 8; a 200-state controller already costs
#: the analysis a 200 x 200 eigenproblem per factorization and a 1 MB JSON message, while
#: 4000 states asked ``analyze`` for 23 GiB.
MAX_CONTROLLER_STATES = 200
#: Largest controller file or JSON text [bytes] (for ``.npz``: the uncompressed members).
#: A 200-state controller written by :func:`save_controller` takes about 1 MB as JSON.
MAX_CONTROLLER_BYTES = 4_000_000

#: Default design parameters of Cexp (ratios to the crossover frequency).
_INTEGRATOR_RATIO = 0.125  # integrator corner at bandwidth / 8
_LEAD_RATIO = 4.0  # lead zero at bandwidth / 4, pole at bandwidth * 4 (62 deg)
_LOWPASS_RATIO = 6.0  # 2nd-order low-pass at 6 x bandwidth
_LOWPASS_ZETA = 0.6


def _axis_controller_ct(bandwidth_hz: float) -> control.TransferFunction:
    """Unnormalised continuous PID-lead-low-pass shape of one axis (gain 1 at DC of PD)."""
    wc = 2 * np.pi * bandwidth_hz
    s = control.tf("s")
    wi = _INTEGRATOR_RATIO * wc
    wz = wc / _LEAD_RATIO
    wp = wc * _LEAD_RATIO
    wl = _LOWPASS_RATIO * wc
    integrator = (s + wi) / s
    lead = (s / wz + 1) / (s / wp + 1)
    lowpass = wl**2 / (s**2 + 2 * _LOWPASS_ZETA * wl * s + wl**2)
    return integrator * lead * lowpass


def _rigid_body_model(mass: float, dt: float) -> control.StateSpace:
    """Nominal design model: ZOH (sample time ``dt``) of 1/(m s^2) plus one sample of delay."""
    g = control.ss([[0.0, 1.0], [0.0, 0.0]], [[0.0], [1.0 / mass]], [[1.0, 0.0]], [[0.0]])
    gd = control.c2d(g, dt, method="zoh")
    delay = control.ss([[0.0]], [[1.0]], [[1.0]], [[0.0]], dt)
    return control.series(delay, gd)


def _block_diagonal(axis: control.StateSpace, n_axes: int) -> control.StateSpace:
    """``diag(axis, ..., axis)`` with ``n_axes`` blocks, states grouped per axis."""
    def blocks(m: np.ndarray) -> np.ndarray:
        m = np.asarray(m, dtype=float)
        out = np.zeros((n_axes * m.shape[0], n_axes * m.shape[1]))
        for i in range(n_axes):
            out[i * m.shape[0]:(i + 1) * m.shape[0], i * m.shape[1]:(i + 1) * m.shape[1]] = m
        return out

    return control.ss(*(blocks(m) for m in (axis.A, axis.B, axis.C, axis.D)), axis.dt)


#: Moving mass per axis of the nominal rigid-body model Cexp is designed on and every
#: controller is checked against [kg] (the controller node's ``nominal_mass`` default).
NOMINAL_MASS = 20.0


def check_stabilizes_nominal(sys: control.StateSpace, mass: float = NOMINAL_MASS) -> None:
    """Raise :class:`ControllerError` if ``sys`` does not stabilise the nominal rigid-body stage.

    The nominal model is the engineering one Cexp is designed on: per axis the ZOH of
    ``1/(m s^2)`` with one sample of computational delay (no knowledge of the true plant).
    A controller that cannot stabilise this model will not stabilise the stage.
    The number of axes and the sample time are those of ``sys``.
    """
    n = sys.ninputs
    P = _block_diagonal(_rigid_body_model(mass, float(sys.dt)), n)
    loop = control.feedback(control.series(sys, P), np.eye(n))
    radius = float(np.max(np.abs(np.linalg.eigvals(np.asarray(loop.A))))) if loop.nstates else 0.0
    if not radius < 1.0:
        raise ControllerError(
            f"controller does not stabilise the nominal model (rigid body {mass:g} kg per axis "
            f"with ZOH and one sample delay): closed-loop spectral radius {radius:.6g} >= 1")


def cexp(mass: float = NOMINAL_MASS, bandwidth_hz: float = 40.0, *, n_axes: int = 2,
         sample_time: float = DEFAULT_SAMPLE_TIME) -> control.StateSpace:
    """Experimental controller Cexp: decentralized PID + lead + low-pass, discrete.

    Per axis ``C(s) = K (s + wi)/s * (s/wz + 1)/(s/wp + 1) * wl^2/(s^2 + 2 zeta wl s + wl^2)``
    with ``wi = wc/5``, ``wz = wc/3``, ``wp = 3 wc``, ``wl = 6 wc``, ``zeta = 0.6``,
    discretised with the Tustin transform prewarped at the crossover ``wc``. The gain
    ``K`` makes the loop gain with the nominal rigid-body model (ZOH of ``1/(m s^2)``
    with one sample of computational delay) exactly 1 at ``bandwidth_hz``.

    Parameters
    ----------
    mass : float
        Nominal moving mass per axis [kg] the design assumes.
    bandwidth_hz : float
        Crossover frequency of the loop gain [Hz], below Nyquist / 10.
    n_axes : int
        Number of axes ``n`` (1 to 8); the controller is ``n x n`` block diagonal.
    sample_time : float
        Sample time ``dt`` [s] (25 us to 100 ms, whole nanoseconds).

    Returns
    -------
    control.StateSpace
        Discrete ``n``-input ``n``-output controller (``dt = sample_time``), block
        diagonal, 4 states per axis, input ``e = r2 - y`` [m], output force [N].

    Raises
    ------
    ControllerError
        If ``mass`` or ``bandwidth_hz`` is not positive and finite, the bandwidth is too
        high for the sample rate, ``n_axes`` is not in 1..8 or ``sample_time`` is invalid.

    Examples
    --------
    >>> C = cexp()
    >>> C.nstates, C.ninputs, C.noutputs
    (8, 2, 2)
    >>> cexp(n_axes=3, sample_time=1e-4).ninputs
    3

    """
    if isinstance(n_axes, bool) or not isinstance(n_axes, (int, np.integer)) or not (
            1 <= n_axes <= MAX_AXES):
        raise ControllerError(f"cexp: n_axes must be an integer in [1, {MAX_AXES}], "
                              f"got {short_repr(n_axes)}")
    try:
        dt = check_sample_time(sample_time, "cexp: sample_time")
    except RcridError as exc:
        raise ControllerError(str(exc)) from None
    if not np.isfinite(mass) or mass <= 0:
        raise ControllerError(f"cexp: mass must be positive and finite, got {short_repr(mass)}")
    if not np.isfinite(bandwidth_hz) or bandwidth_hz <= 0 or bandwidth_hz > 0.1 / dt / 2:
        raise ControllerError(f"cexp: bandwidth_hz must be in (0, {0.05 / dt}] Hz "
                              f"(Nyquist / 10 at dt = {dt:g} s), got {short_repr(bandwidth_hz)}")
    wc = 2 * np.pi * bandwidth_hz
    shape_d = control.c2d(control.ss(_axis_controller_ct(bandwidth_hz)), dt, method="tustin",
                          prewarp_frequency=wc)
    z = np.exp(1j * wc * dt)
    loop = _evaluate(shape_d, z) * _evaluate(_rigid_body_model(mass, dt), z)
    k = 1.0 / abs(loop)
    axis = control.ss(shape_d.A, shape_d.B, shape_d.C * k, shape_d.D * k, dt)
    return _block_diagonal(axis, int(n_axes))


def _evaluate(sys: control.StateSpace, z: complex) -> complex:
    """SISO discrete state-space response at one point ``z``."""
    A, B, C, D = (np.asarray(m, dtype=float) for m in (sys.A, sys.B, sys.C, sys.D))
    n = A.shape[0]
    return complex((C @ np.linalg.solve(z * np.eye(n) - A, B) + D)[0, 0])


class DiscreteController:
    """Exact per-sample stepping of a discrete state-space controller.

    ``v[k] = C x[k] + D e[k]``, then ``x[k+1] = A x[k] + B e[k]``; the state is kept
    across calls.

    Parameters
    ----------
    sys : control.StateSpace
        Discrete controller; checked with :func:`validate_controller`.

    """

    def __init__(self, sys: control.StateSpace) -> None:
        validate_controller(sys)
        self.sys = sys
        self._A = np.array(sys.A, dtype=float)
        self._B = np.array(sys.B, dtype=float)
        self._C = np.array(sys.C, dtype=float)
        self._D = np.array(sys.D, dtype=float)
        self.x = np.zeros(self._A.shape[0])

    def step(self, e: np.ndarray) -> np.ndarray:
        """Controller output for error ``e[k]`` (shape ``(n,)``); advances the state.

        Parameters
        ----------
        e : array_like
            Servo error ``r2[k] - y[k]`` [m], shape ``(n,)``.

        Returns
        -------
        numpy.ndarray
            Feedback force ``v[k]`` [N], shape ``(n,)``.

        """
        e = np.asarray(e, dtype=float).reshape(-1)
        v = self._C @ self.x + self._D @ e
        self.x = self._A @ self.x + self._B @ e
        return v

    def reset(self) -> None:
        """Set the state back to zero."""
        self.x = np.zeros(self._A.shape[0])


def validate_controller(sys: control.StateSpace, *, n_axes: int | None = None,
                        sample_time: float | None = None) -> None:
    """Check that ``sys`` can run on a rig: square ``n x n``, discrete at a valid ``dt``.

    Parameters
    ----------
    sys : control.StateSpace
        Candidate controller.
    n_axes : int, optional
        Required number of axes ``n`` (e.g. the plan's); ``None``: any ``n`` in 1..8.
    sample_time : float, optional
        Required sample time (e.g. the plan's); ``None``: any valid sample time.

    Raises
    ------
    ControllerError
        ``"not a state-space system"``, ``"not discrete-time"``, ``"dt ... must be in"``
        (25 us to 100 ms), ``"must be square"``, ``"more than MAX_CONTROLLER_STATES"``,
        ``"non-finite"`` (NaN/Inf entries) or ``"not proper"`` (a transfer function with
        numerator degree above the denominator's).
    rcrid_nodes.errors.DimensionMismatchError
        ``n_axes`` given and the controller has another size (both named).
    rcrid_nodes.errors.SampleTimeMismatchError
        ``sample_time`` given and the controller's ``dt`` differs (both named).

    """
    if isinstance(sys, control.TransferFunction):
        num_deg = max(len(np.trim_zeros(np.atleast_1d(n), "f")) for row in sys.num for n in row)
        den_deg = min(len(np.trim_zeros(np.atleast_1d(d), "f")) for row in sys.den for d in row)
        if num_deg > den_deg:
            raise ControllerError("controller is not proper (numerator degree exceeds denominator)")
        raise ControllerError("controller is not a state-space system (convert with control.ss)")
    if not isinstance(sys, control.StateSpace):
        raise ControllerError(f"controller is not a state-space system: {type(sys).__name__}")
    if not control.isdtime(sys, strict=True) or sys.dt is True:
        raise ControllerError("controller is not discrete-time (needs a numeric dt, the sample time)")
    try:
        check_sample_time(float(sys.dt), "controller dt")
    except RcridError as exc:
        raise ControllerError(str(exc)) from None
    if sys.ninputs != sys.noutputs or not 1 <= sys.ninputs <= MAX_AXES:
        raise ControllerError(f"controller must be square n x n with 1 <= n <= {MAX_AXES} "
                              f"(inputs: the servo error per axis), got {sys.noutputs}x{sys.ninputs}")
    if n_axes is not None and sys.ninputs != n_axes:
        raise DimensionMismatchError(f"controller is {sys.noutputs}x{sys.ninputs} but the plan "
                                     f"has {n_axes} axes (needs {n_axes}x{n_axes})")
    if sample_time is not None:
        check_same_sample_time(float(sys.dt), "the controller", sample_time, "the plan")
    if sys.nstates > MAX_CONTROLLER_STATES:
        raise ControllerError(f"controller has {sys.nstates} states, more than the limit of "
                              f"{MAX_CONTROLLER_STATES} (MAX_CONTROLLER_STATES)")
    for name in ("A", "B", "C", "D"):
        if not np.all(np.isfinite(np.asarray(getattr(sys, name), dtype=float))):
            raise ControllerError(f"controller matrix {name} has non-finite (NaN/Inf) entries")


def _matrix_to_list(m: np.ndarray) -> list[list[float]]:
    return [[float(v) for v in row] for row in np.asarray(m, dtype=float)]


def _matrix_from(obj: object, name: str, shape: tuple[int | None, int | None]) -> np.ndarray:
    limit = MAX_CONTROLLER_STATES + MAX_AXES  # states, or the n inputs / outputs
    if isinstance(obj, (list, tuple)) and (len(obj) > limit or any(
            isinstance(row, (list, tuple)) and len(row) > limit for row in obj)):
        raise ControllerError(f"controller field {name!r} has more than {limit} rows or "
                              f"columns: more than {MAX_CONTROLLER_STATES} states "
                              "(MAX_CONTROLLER_STATES)")
    m = schema.matrix(obj, f"controller field {name!r}", ControllerError, allow_empty=True)
    if m.size == 0:
        m = m.reshape(tuple(0 if s is None else s for s in shape))
    return m


def controller_to_dict(sys: control.StateSpace, name: str = "Cexp") -> dict:
    """JSON-safe dictionary of a controller realisation.

    Parameters
    ----------
    sys : control.StateSpace
        Discrete n x n controller.
    name : str
        Name stored with the realisation.

    Returns
    -------
    dict
        ``{"name", "dt", "A", "B", "C", "D"}``, matrices as nested lists of Python floats
        (exact under ``repr`` / ``json``).

    Raises
    ------
    ControllerError
        If ``sys`` fails :func:`validate_controller`.

    """
    validate_controller(sys)
    return {
        "name": str(name),
        "dt": float(sys.dt),
        "A": _matrix_to_list(sys.A),
        "B": _matrix_to_list(sys.B),
        "C": _matrix_to_list(sys.C),
        "D": _matrix_to_list(sys.D),
    }


def controller_from_dict(d: dict, *, n_axes: int | None = None,
                         sample_time: float | None = None) -> control.StateSpace:
    """Controller from the dictionary of :func:`controller_to_dict`.

    Parameters
    ----------
    d : dict
        Mapping with keys ``dt``, ``A``, ``B``, ``C``, ``D`` (``name`` optional).
    n_axes, sample_time : optional
        Required size and sample time (see :func:`validate_controller`).

    Returns
    -------
    control.StateSpace
        The discrete controller.

    Raises
    ------
    ControllerError
        If a key is missing, matrix sizes are inconsistent, there are more than
        :data:`MAX_CONTROLLER_STATES` states, or the controller fails
        :func:`validate_controller`.

    """
    if not isinstance(d, dict):
        raise ControllerError(f"controller description must be a mapping, got {type(d).__name__}")
    missing = [k for k in ("dt", "A", "B", "C", "D") if k not in d]
    if missing:
        raise ControllerError(f"controller description misses keys {missing}")
    D = _matrix_from(d["D"], "D", (None, None))
    p, m = D.shape
    A = _matrix_from(d["A"], "A", (0, 0))
    n = A.shape[0]
    if n > MAX_CONTROLLER_STATES:
        raise ControllerError(f"controller has {n} states, more than the limit of "
                              f"{MAX_CONTROLLER_STATES} (MAX_CONTROLLER_STATES)")
    B = _matrix_from(d["B"], "B", (n, m))
    C = _matrix_from(d["C"], "C", (p, n))
    if A.shape != (n, n) or B.shape != (n, m) or C.shape != (p, n):
        raise ControllerError(
            f"controller matrix sizes inconsistent: A {A.shape}, B {B.shape}, C {C.shape}, "
            f"D {D.shape}"
        )
    try:
        dt = float(d["dt"])
    except (TypeError, ValueError, OverflowError) as exc:
        raise ControllerError(f"controller dt is not a number: {short_repr(d['dt'])}") from exc
    if not np.isfinite(dt) or dt <= 0:
        raise ControllerError(f"controller is not discrete-time: dt = {short_repr(d['dt'])}")
    sys = control.ss(A, B, C, D, dt)
    validate_controller(sys, n_axes=n_axes, sample_time=sample_time)
    return sys


def controller_to_json(sys: control.StateSpace, name: str = "Cexp") -> str:
    """JSON text of :func:`controller_to_dict` (floats exact under round trip)."""
    return json.dumps(controller_to_dict(sys, name))


def controller_from_json(s: str) -> control.StateSpace:
    """Controller from JSON text (see :func:`controller_from_dict`).

    Raises
    ------
    ControllerError
        If the text is larger than :data:`MAX_CONTROLLER_BYTES`, nested too deeply, not
        valid JSON or not a valid controller description.

    """
    d = parse_json_text(s, ControllerError, "controller JSON is invalid", MAX_CONTROLLER_BYTES,
                        "MAX_CONTROLLER_BYTES")
    return controller_from_dict(d)


def save_controller(sys: control.StateSpace, path: str | Path, name: str = "Cexp") -> None:
    """Write a controller to ``.json``, ``.yaml``/``.yml`` or ``.npz``.

    Parameters
    ----------
    sys : control.StateSpace
        Discrete n x n controller.
    path : str or pathlib.Path
        Target file; the suffix selects the format.
    name : str
        Name stored with the realisation.

    Raises
    ------
    ControllerError
        If the suffix is unsupported or the controller is invalid.

    """
    path = Path(path)
    suffix = path.suffix.lower()
    d = controller_to_dict(sys, name)
    if suffix == ".json":
        path.write_text(json.dumps(d, indent=1) + "\n")
    elif suffix in (".yaml", ".yml"):
        import yaml

        # PyYAML writes floats with repr, so the round trip is exact.
        path.write_text(yaml.safe_dump(d, sort_keys=False))
    elif suffix == ".npz":
        np.savez(path, name=np.array(d["name"]), dt=np.array(d["dt"]),
                 A=np.asarray(sys.A, dtype=float), B=np.asarray(sys.B, dtype=float),
                 C=np.asarray(sys.C, dtype=float), D=np.asarray(sys.D, dtype=float))
    else:
        raise ControllerError(f"controller file {path}: unsupported suffix {suffix!r} "
                         "(use .json, .yaml or .npz)")


def _read_npz(path: Path) -> dict:
    """Fields of a controller ``.npz`` (uncompressed size checked before loading)."""
    try:
        with zipfile.ZipFile(path) as zf:
            size = sum(info.file_size for info in zf.infolist())
        if size > MAX_CONTROLLER_BYTES:
            raise ControllerError(f"holds {size} bytes uncompressed, more than the limit of "
                                  f"{MAX_CONTROLLER_BYTES} bytes (MAX_CONTROLLER_BYTES)")
        with np.load(path, allow_pickle=False) as f:
            d = {k: f[k] for k in f.files}
    except ControllerError:
        raise
    except (zipfile.BadZipFile, ValueError, OSError, EOFError, KeyError) as exc:
        raise ControllerError(f"not a valid .npz archive ({type(exc).__name__}: "
                              f"{clip(str(exc))})") from None
    out: dict = {}
    for k, v in d.items():
        if k == "name":
            out[k] = str(v) if v.dtype.kind in "US" and v.size == 1 else "controller"
        elif v.dtype.kind not in "biuf":
            raise ControllerError(f"field {short_repr(k)} is not numeric (dtype {v.dtype})")
        else:
            out[k] = v.tolist()
    return out


def load_controller(path: str | Path) -> control.StateSpace:
    """Read a controller written by :func:`save_controller` (or by hand in that format).

    Parameters
    ----------
    path : str or pathlib.Path
        ``.json``, ``.yaml``/``.yml`` or ``.npz`` file with ``dt, A, B, C, D``.

    Returns
    -------
    control.StateSpace
        The discrete controller.

    Raises
    ------
    ControllerError
        If the file is missing, has an unsupported suffix, is larger than
        :data:`MAX_CONTROLLER_BYTES`, does not parse (malformed JSON, YAML or ``.npz``,
        YAML aliases, too deep) or holds an invalid controller (the message names the file).

    """
    path = Path(path)
    suffix = path.suffix.lower()
    if not path.is_file():
        raise ControllerError(f"controller file {path} does not exist")
    what = f"controller file {path}"
    limits = (MAX_CONTROLLER_BYTES, "MAX_CONTROLLER_BYTES")
    if suffix == ".json":
        text = read_text_file(path, ControllerError, "controller file", *limits)
        d = parse_json_text(text, ControllerError, f"{what}: controller JSON is invalid", *limits)
    elif suffix in (".yaml", ".yml"):
        d = load_yaml_file(path, ControllerError, "controller file", *limits)
    elif suffix == ".npz":
        try:
            d = _read_npz(path)
        except ControllerError as exc:
            raise ControllerError(f"{what}: {exc}") from None
    else:
        raise ControllerError(f"{what}: unsupported suffix {short_repr(suffix)} "
                              "(use .json, .yaml or .npz)")
    try:
        return controller_from_dict(d)
    except ValueError as exc:
        raise ControllerError(f"{what}: {exc}") from exc
