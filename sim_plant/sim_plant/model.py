"""The true system: by default a simulated two-axis wafer stage sampled at 2.5 kHz.

This module is the only holder of the truth (BRIEF section 5). Nothing in
``rcrid_nodes`` imports it; tests and benchmarks may, to compare estimates with it.

A plant is data, one of two kinds (:data:`Stage`):

- a :class:`ModalStage` (masses, rigid-body coupling, a table of :class:`FlexibleMode`
  rows, computational delay, sample time and the named :class:`OperatingCondition`
  rows), two axes ``x, y``; the default :data:`WAFER_STAGE` is documented here and
  :mod:`sim_plant.zoo` holds other stages built the same way;
- a :class:`StateSpaceStage`: ``n`` axes (1 to :data:`MAX_AXES`) at any sample time
  (25 us to 100 ms), given by its discrete matrices ``A, B, C, D`` per operating
  condition, e.g. a user's plant file (:mod:`sim_plant.plant_file`) or the ``n``-axis
  examples of :mod:`sim_plant.zoo` (:func:`sim_plant.zoo.modal_matrix_stage`).

Every function below takes ``stage=WAFER_STAGE`` and accepts either kind; the simulators
work with ``n = stage.n_axes`` inputs and outputs (references ``r = [r2; r1]`` of ``2 n``
columns). Invalid input raises :class:`PlantError` (an ``RcridError``, so a
``ValueError``).

Model
-----
Continuous-time modal model from force ``u = [u_x, u_y]`` (N) to position
``y = [y_x, y_y]`` (m)::

    P(s) = Minv / s^2 + sum_i  c_i b_i^T / (s^2 + 2 zeta_i w_i s + w_i^2)

discretised with a zero-order hold at ``Ts = 0.4 ms``, followed by one sample of
computational delay on the input (``u`` reaches the amplifier one sample after it
was computed). Every flexible mode is rank one (output shape ``c_i``, input shape
``b_i``), so the McMillan degree is exactly the number of states.

Mode table of :data:`WAFER_STAGE` (nominal condition; ``g`` is the residue gain
``|c_i| |b_i|`` in 1/kg, the angles give the directions of ``c_i`` and ``b_i`` in the
x-y plane)

=========  ==========  ======  =========  ========  ========  ======================
mode       f [Hz]      zeta    g [1/kg]   c angle   b angle   role
=========  ==========  ======  =========  ========  ========  ======================
rigid x,y  0           --      Minv       --        --        moving mass 20 / 22 kg
flex 1     196         0.012   0.0040     25 deg    25 deg    in-plane bending
flex 2     214         0.010   0.0035     -60 deg   -60 deg   torsion / bending
high 1     530         0.015   0.0040     10 deg    10 deg    left out by order 8
high 2     680         0.015   0.0030     80 deg    80 deg
high 3     850         0.020   0.0040     -30 deg   -30 deg
high 4     1010        0.020   0.0030     45 deg    45 deg
high 5     1160        0.020   0.0040     -80 deg   -80 deg
=========  ==========  ======  =========  ========  ========  ======================

The rigid body is ``Minv = [[1/20, k], [k, 1/22]] 1/kg`` with a coupling
``k = 0.02 / 21`` (2 % of the mean inverse mass, centre-of-mass offset).

Operating conditions (stage positions, :data:`CONDITIONS`) scale the flexible-mode
frequencies (the two 200 Hz modes by 0.15-0.25 %, the higher modes by 1-3 %; a
0.2 % shift of a mode with zeta = 0.01 already moves its peak by a fifth of its
half-power bandwidth, which is what the validation experiments see), rotate the input
shapes ``b_i`` by up to a degree (200 Hz modes) or a few degrees (higher modes)
(the actuator lever arm changes with position) and change the rigid-body coupling
``k``; the output shapes ``c_i`` (sensor positions) and the masses stay put. See
:data:`_CONDITION_PARAMETERS` for the exact numbers. A condition may also scale the
modal damping (:attr:`OperatingCondition.zeta_scale`); the default stage does not.

State coordinates (identical for every condition, so a condition switch keeps the
state vector): ``x = 1e3 * [p_x, p_y, v_x / w_r, v_y / w_r, q_1, q_1' / w_1, ...,
q_7, q_7' / w_7]`` followed by the two delay states ``u[k-1]`` (N). ``p`` and ``v``
are rigid-body position and velocity (``w_r = 2 pi 40 rad/s``), ``q_i`` the modal
displacements with ``w_i`` the *nominal* mode frequency. The factor 1e3 (states in
mm) balances ``B`` and ``C`` so that no matrix entry is of order 1e-10; inputs and
outputs stay in N and m. Order: 4 rigid + 14 flexible + 2 delay = 20 (in general
``4 + 2 n_modes + 2 delay_samples``; with ``d`` delay samples the delay states are
``u[k-d], ..., u[k-1]``).

Noise (:class:`NoiseConfig`, :class:`NoiseSource`): white Gaussian measurement noise on each ``y``
channel and white Gaussian input disturbance added to each force channel, drawn in
fixed blocks from ``np.random.default_rng([seed, block])`` so any random access
pattern gives identical numbers.
"""

from __future__ import annotations

import functools
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import control
import numpy as np
import scipy.linalg

from rcrid_nodes import lti
from rcrid_nodes.errors import RcridError
from rcrid_nodes.lti import MAX_SAMPLE_TIME, MIN_SAMPLE_TIME  # noqa: F401 - the limits, re-exported
from rcrid_nodes.plan import MAX_AXES

#: Sample time [s] of the default stage (fs = 2.5 kHz).
SAMPLE_TIME: float = 4e-4
#: Most states of a plant given as matrices (:class:`StateSpaceStage`).
MAX_PLANT_STATES: int = 200
#: Most operating conditions of a plant given as matrices.
MAX_CONDITIONS: int = 32

#: Samples per noise block (random access granularity of :class:`NoiseSource`).
NOISE_BLOCK: int = 4096

_STATE_SCALE = 1e3  # states in mm: balances B ~ 1e-4 against C ~ 1e-4
_W_RIGID = 2 * np.pi * 40.0  # velocity scaling of the rigid-body states [rad/s]
_MASS = (20.0, 22.0)  # moving mass per axis [kg]
_COUPLING = 0.02 / 21.0  # rigid-body inverse-mass coupling [1/kg]

# Flexible modes of the nominal condition: (f [Hz], zeta, gain [1/kg], c angle, b angle [deg]).
_MODES: tuple[tuple[float, float, float, float, float], ...] = (
    (196.0, 0.012, 0.0040, 25.0, 25.0),
    (214.0, 0.010, 0.0035, -60.0, -60.0),
    (530.0, 0.015, 0.0040, 10.0, 10.0),
    (680.0, 0.015, 0.0030, 80.0, 80.0),
    (850.0, 0.020, 0.0040, -30.0, -30.0),
    (1010.0, 0.020, 0.0030, 45.0, 45.0),
    (1160.0, 0.020, 0.0040, -80.0, -80.0),
)

# Per condition: frequency scale of each flexible mode, rotation of each input
# shape b_i [deg], and the rigid-body coupling as a multiple of the nominal one.
_CONDITION_PARAMETERS: dict[str, dict[str, tuple[float, ...] | float]] = {
    "nominal": {
        "freq_scale": (1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0),
        "b_rotation": (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
        "coupling_scale": 1.0,
    },
    "x_far": {
        "freq_scale": (0.998, 1.0015, 0.98, 1.01, 0.99, 1.02, 0.99),
        "b_rotation": (0.6, -0.4, 5.0, 3.0, -5.0, 4.0, 2.0),
        "coupling_scale": 1.6,
    },
    "y_far": {
        "freq_scale": (1.002, 0.9985, 1.02, 0.98, 1.01, 0.98, 1.01),
        "b_rotation": (-0.5, 0.6, -3.0, -4.0, 4.0, -3.0, -2.0),
        "coupling_scale": 0.5,
    },
    "corner": {
        "freq_scale": (0.9975, 0.998, 0.97, 1.02, 1.02, 0.99, 0.98),
        "b_rotation": (0.8, 0.7, 6.0, -5.0, 5.0, 5.0, -4.0),
        "coupling_scale": 2.2,
    },
}


class PlantError(RcridError):
    """A true plant, its operating condition, schedule, noise or simulator input is invalid."""


_AXIS_NAME = re.compile(r"[A-Za-z0-9_]+")


def check_sample_time(sample_time: float, where: str) -> float:
    """Check a sample time: whole nanoseconds within [MIN_SAMPLE_TIME, MAX_SAMPLE_TIME].

    :func:`rcrid_nodes.lti.check_sample_time` (the rule every part of rcrid applies), its
    error as a :class:`PlantError`.

    Parameters
    ----------
    sample_time : float
        Sample time [s].
    where : str
        What the message names (``"stage 'siso'"``).

    Returns
    -------
    float
        The sample time as a float.

    Raises
    ------
    PlantError
        If it is not a finite number in range or not a whole number of nanoseconds.

    """
    try:
        return lti.check_sample_time(sample_time, f"{where}: sample_time")
    except RcridError as exc:
        raise PlantError(str(exc)) from None


def check_axes(axes: Sequence[str], where: str) -> tuple[str, ...]:
    """Check axis names: 1 to :data:`MAX_AXES` distinct names of ``[A-Za-z0-9_]+``.

    Raises
    ------
    PlantError
        If the list is empty, too long, has duplicates or a malformed name.

    """
    if isinstance(axes, str) or not isinstance(axes, Sequence):
        raise PlantError(f"{where}: axes must be a list of names, got {type(axes).__name__}")
    names = tuple(axes)
    if not 1 <= len(names) <= MAX_AXES:
        raise PlantError(f"{where}: axes must name 1 to {MAX_AXES} axes (MAX_AXES), got {len(names)}")
    for a in names:
        if not isinstance(a, str) or not _AXIS_NAME.fullmatch(a):
            raise PlantError(f"{where}: axis name {a!r} must match [A-Za-z0-9_]+")
    if len(set(names)) != len(names):
        raise PlantError(f"{where}: axis names must be distinct, got {list(names)}")
    return names


def _find_condition(conditions: Sequence[OperatingCondition | StateSpaceCondition], name: str,
                    stage_name: str) -> OperatingCondition | StateSpaceCondition:
    """The condition called ``name``; :class:`PlantError` naming the known ones otherwise."""
    for cond in conditions:
        if cond.name == name:
            return cond
    known = tuple(c.name for c in conditions)
    raise PlantError(f"unknown operating condition {name!r}; known: {known}"
                     + ("" if stage_name == "wafer_stage" else f" (stage {stage_name!r})"))


@dataclass(frozen=True)
class FlexibleMode:
    """One rank-one flexible mode ``c b^T / (s^2 + 2 zeta w s + w^2)`` (nominal condition).

    Parameters
    ----------
    frequency_hz : float
        Undamped natural frequency ``w / (2 pi)`` [Hz], positive.
    zeta : float
        Modal damping ratio, in ``(0, 1)``.
    gain : float
        Residue gain ``|c| |b|`` [1/kg], positive.
    c_angle_deg : float
        Direction of the output shape ``c`` in the x-y plane [deg] (sensor side).
    b_angle_deg : float
        Direction of the input shape ``b`` in the x-y plane [deg] (actuator side).

    Raises
    ------
    PlantError
        If a value is out of range or not finite.

    """

    frequency_hz: float
    zeta: float
    gain: float
    c_angle_deg: float
    b_angle_deg: float

    def __post_init__(self) -> None:
        for name in ("frequency_hz", "zeta", "gain", "c_angle_deg", "b_angle_deg"):
            if not np.isfinite(getattr(self, name)):
                raise PlantError(f"FlexibleMode.{name} must be finite, got {getattr(self, name)!r}")
        if self.frequency_hz <= 0 or self.gain <= 0:
            raise PlantError(f"FlexibleMode: frequency_hz and gain must be positive, got {self}")
        if not 0 < self.zeta < 1:
            raise PlantError(f"FlexibleMode.zeta must lie in (0, 1), got {self.zeta!r}")


@dataclass(frozen=True)
class OperatingCondition:
    """How one operating condition (stage position, temperature) changes the modes.

    Parameters
    ----------
    name : str
        Condition name as used in experiment plans and schedules.
    freq_scale : tuple of float
        Per flexible mode: natural frequency as a multiple of the nominal one.
    b_rotation_deg : tuple of float
        Per flexible mode: rotation of the input shape ``b`` [deg].
    coupling_scale : float
        Rigid-body inverse-mass coupling as a multiple of the stage's nominal one.
    zeta_scale : tuple of float or None
        Per flexible mode: damping ratio as a multiple of the nominal one; ``None``
        keeps the nominal damping.

    Raises
    ------
    PlantError
        If a scale is not positive and finite or a rotation is not finite.

    """

    name: str
    freq_scale: tuple[float, ...]
    b_rotation_deg: tuple[float, ...]
    coupling_scale: float = 1.0
    zeta_scale: tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        scales = list(self.freq_scale) + list(self.zeta_scale or ()) + [self.coupling_scale]
        if not all(np.isfinite(v) and v > 0 for v in scales):
            raise PlantError(f"OperatingCondition {self.name!r}: scales must be positive and finite")
        if not all(np.isfinite(v) for v in self.b_rotation_deg):
            raise PlantError(f"OperatingCondition {self.name!r}: rotations must be finite")

    @property
    def frequency_shift(self) -> np.ndarray:
        """Relative shift ``|freq_scale - 1|`` of every flexible mode (array)."""
        return np.abs(np.asarray(self.freq_scale, dtype=float) - 1.0)


@dataclass(frozen=True)
class ModalStage:
    """A two-axis modal stage: the whole truth of one plant, as data.

    The state-space model is built from these numbers by :func:`continuous_plant` and
    :func:`true_plant` (module docstring, "Model").

    Parameters
    ----------
    name : str
        Name of the stage (for messages).
    mass : tuple of float
        Moving mass of the x and y axis [kg].
    coupling : float
        Off-diagonal entry ``k`` of the rigid-body inverse mass
        ``Minv = [[1/m_x, k], [k, 1/m_y]]`` [1/kg] at the nominal condition.
    modes : tuple of FlexibleMode
        Flexible modes, nominal condition.
    conditions : tuple of OperatingCondition
        Named operating conditions; the first must be ``"nominal"`` with all scales 1
        and no rotation.
    delay_samples : int
        Computational delay on the input [samples], default 1.
    sample_time : float
        Sample time of the ZOH discretisation [s], default :data:`SAMPLE_TIME`.

    Raises
    ------
    PlantError
        If the tables are inconsistent (a condition's length differs from the number of
        modes, duplicate names, no neutral ``nominal`` first), ``Minv`` is not positive
        definite under some condition, or a value is out of range.

    """

    name: str
    mass: tuple[float, float]
    coupling: float
    modes: tuple[FlexibleMode, ...]
    conditions: tuple[OperatingCondition, ...]
    delay_samples: int = 1
    sample_time: float = SAMPLE_TIME

    def __post_init__(self) -> None:
        where = f"ModalStage {self.name!r}"
        # tuples (not lists) so the stage stays hashable: the ZOH is cached per stage
        object.__setattr__(self, "mass", tuple(float(m) for m in self.mass))
        object.__setattr__(self, "modes", tuple(self.modes))
        object.__setattr__(self, "conditions", tuple(self.conditions))
        if len(self.mass) != 2 or not all(np.isfinite(m) and m > 0 for m in self.mass):
            raise PlantError(f"{where}: mass must be two positive finite values, got {self.mass!r}")
        if not np.isfinite(self.coupling):
            raise PlantError(f"{where}: coupling must be finite, got {self.coupling!r}")
        if int(self.delay_samples) != self.delay_samples or self.delay_samples < 0:
            raise PlantError(f"{where}: delay_samples must be an integer >= 0")
        object.__setattr__(self, "sample_time", check_sample_time(self.sample_time, where))
        nyquist = 0.5 / self.sample_time
        for mode in self.modes:
            if mode.frequency_hz >= nyquist:
                raise PlantError(f"{where}: mode at {mode.frequency_hz} Hz is not below Nyquist")
        names = self.condition_names
        if not names or names[0] != "nominal" or len(set(names)) != len(names):
            raise PlantError(f"{where}: conditions need unique names, 'nominal' first, got {names}")
        n_modes = len(self.modes)
        for cond in self.conditions:
            lengths = {len(cond.freq_scale), len(cond.b_rotation_deg),
                       n_modes if cond.zeta_scale is None else len(cond.zeta_scale)}
            if lengths != {n_modes}:
                raise PlantError(f"{where}: condition {cond.name!r} must give one value per mode "
                                 f"({n_modes})")
            k = self.coupling * cond.coupling_scale
            if k * k >= 1.0 / (self.mass[0] * self.mass[1]):
                raise PlantError(f"{where}: condition {cond.name!r}: rigid-body inverse mass is not "
                                 f"positive definite (coupling {k!r} 1/kg too large)")
        nominal = self.conditions[0]
        if (np.any(nominal.frequency_shift != 0) or any(r != 0 for r in nominal.b_rotation_deg)
                or nominal.coupling_scale != 1 or (nominal.zeta_scale is not None
                                                   and any(v != 1 for v in nominal.zeta_scale))):
            raise PlantError(f"{where}: condition 'nominal' must leave every parameter unchanged")

    @property
    def condition_names(self) -> tuple[str, ...]:
        """Names of the operating conditions, ``"nominal"`` first."""
        return tuple(c.name for c in self.conditions)

    def condition(self, name: str) -> OperatingCondition:
        """The operating condition called ``name``.

        Parameters
        ----------
        name : str
            Condition name.

        Returns
        -------
        OperatingCondition
            The condition's parameters.

        Raises
        ------
        PlantError
            If the stage has no condition of that name.

        """
        return _find_condition(self.conditions, name, self.name)

    @property
    def nstates(self) -> int:
        """Number of states of :func:`true_plant` (rigid, flexible and delay states)."""
        return 4 + 2 * len(self.modes) + 2 * int(self.delay_samples)

    @property
    def axes(self) -> tuple[str, ...]:
        """Axis names ``("x", "y")``: a modal stage has two axes."""
        return ("x", "y")

    @property
    def n_axes(self) -> int:
        """Number of axes (inputs = outputs), 2."""
        return 2


def modal_stage(
    name: str,
    mass: Sequence[float],
    coupling: float,
    modes: Sequence[Sequence[float]],
    conditions: Mapping[str, Mapping[str, float | Sequence[float]]],
    delay_samples: int = 1,
    sample_time: float = SAMPLE_TIME,
) -> ModalStage:
    """Build a :class:`ModalStage` from plain tables (the one builder of every stage).

    Parameters
    ----------
    name : str
        Name of the stage.
    mass : sequence of float
        Moving mass of the x and y axis [kg].
    coupling : float
        Rigid-body inverse-mass coupling [1/kg] at the nominal condition.
    modes : sequence of 5-sequences
        One row ``(f [Hz], zeta, gain [1/kg], c angle [deg], b angle [deg])`` per mode.
    conditions : mapping of str to mapping
        Per condition name, ``"freq_scale"``, ``"b_rotation"`` and optionally
        ``"zeta_scale"`` (each a sequence with one value per mode, or one number for all
        modes) and ``"coupling_scale"`` (a number, default 1). A missing ``"nominal"``
        entry is added (all scales 1) in front; a given one must be neutral.
    delay_samples : int
        Computational delay [samples].
    sample_time : float
        Sample time [s].

    Returns
    -------
    ModalStage
        The stage.

    Raises
    ------
    PlantError
        If a table entry is missing, of the wrong length or out of range (see
        :class:`ModalStage`).

    Examples
    --------
    >>> st = modal_stage("one_mode", (20.0, 20.0), 0.0, [(200.0, 0.01, 0.004, 0.0, 0.0)],
    ...                  {"x_far": {"freq_scale": 0.998, "b_rotation": 0.0}})
    >>> st.condition_names, st.nstates
    (('nominal', 'x_far'), 8)

    """
    n_modes = len(modes)

    def per_mode(value: float | Sequence[float], key: str, cond: str) -> tuple[float, ...]:
        if np.ndim(value) == 0:
            return (float(value),) * n_modes
        out = tuple(float(v) for v in value)
        if len(out) != n_modes:
            raise PlantError(f"modal_stage {name!r}: condition {cond!r}: {key} needs {n_modes} "
                             f"values, got {len(out)}")
        return out

    table = dict(conditions)
    if "nominal" not in table:
        table = {"nominal": {"freq_scale": 1.0, "b_rotation": 0.0}, **table}
    elif next(iter(table)) != "nominal":
        table = {"nominal": table["nominal"], **{k: v for k, v in table.items() if k != "nominal"}}
    conds = []
    for cname, par in table.items():
        unknown = set(par) - {"freq_scale", "b_rotation", "zeta_scale", "coupling_scale"}
        if unknown or "freq_scale" not in par or "b_rotation" not in par:
            raise PlantError(f"modal_stage {name!r}: condition {cname!r} needs freq_scale and "
                             f"b_rotation (optional zeta_scale, coupling_scale), got {sorted(par)}")
        zeta = par.get("zeta_scale")
        conds.append(OperatingCondition(
            name=str(cname),
            freq_scale=per_mode(par["freq_scale"], "freq_scale", cname),
            b_rotation_deg=per_mode(par["b_rotation"], "b_rotation", cname),
            coupling_scale=float(par.get("coupling_scale", 1.0)),
            zeta_scale=None if zeta is None else per_mode(zeta, "zeta_scale", cname),
        ))
    rows = []
    for row in modes:
        if len(row) != 5:
            raise PlantError(f"modal_stage {name!r}: a mode row is (f, zeta, gain, c angle, "
                             f"b angle), got {tuple(row)!r}")
        rows.append(FlexibleMode(*(float(v) for v in row)))
    return ModalStage(name=name, mass=(float(mass[0]), float(mass[1])), coupling=float(coupling),
                      modes=tuple(rows), conditions=tuple(conds), delay_samples=int(delay_samples),
                      sample_time=float(sample_time))


#: The default two-axis wafer stage (mode table in the module docstring).
WAFER_STAGE: ModalStage = modal_stage("wafer_stage", _MASS, _COUPLING, _MODES, _CONDITION_PARAMETERS)

#: Named operating conditions (stage positions) of :data:`WAFER_STAGE`.
CONDITIONS: tuple[str, ...] = WAFER_STAGE.condition_names


@dataclass(frozen=True)
class NoiseConfig:
    """Levels and seed of the measurement noise and input disturbance.

    Parameters
    ----------
    measurement_std : float
        Standard deviation [m] of the white measurement noise on each ``y`` channel.
        Default 2 nm (interferometer noise floor).
    disturbance_std : float
        Standard deviation [N] of the white force disturbance added to each input
        channel. Default 0.02 N (amplifier noise, cable forces).
    seed : int
        Seed of the noise streams (non-negative).

    """

    measurement_std: float = 2e-9
    disturbance_std: float = 0.02
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("measurement_std", "disturbance_std"):
            value = getattr(self, name)
            if not np.isfinite(value) or value < 0:
                raise PlantError(f"NoiseConfig.{name} must be finite and >= 0, got {value!r}")
        if int(self.seed) != self.seed or self.seed < 0:
            raise PlantError(f"NoiseConfig.seed must be a non-negative integer, got {self.seed!r}")


@dataclass(frozen=True, eq=False)
class StateSpaceCondition:
    """One operating condition of a :class:`StateSpaceStage`: its discrete matrices.

    ``x[k+1] = A x[k] + B u[k]``, ``y[k] = C x[k] + D u[k]``, ``u`` force-like inputs and
    ``y`` the measured outputs, one per axis. Arrays are stored as read-only float copies.

    Parameters
    ----------
    name : str
        Condition name as used in experiment plans and schedules.
    A, B, C, D : numpy.ndarray
        ``nx x nx``, ``nx x n``, ``n x nx`` and ``n x n``; checked by the stage.

    """

    name: str
    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray


@dataclass(frozen=True, eq=False)
class StateSpaceStage:
    """A true plant given by its discrete state-space matrices per operating condition.

    Usable wherever a :class:`ModalStage` is (``stage=`` of :func:`true_plant`,
    :func:`true_plant_frf`, :class:`PlantSimulator`, :func:`simulate_closed_loop`): it
    has ``name``, ``axes``, ``n_axes``, ``sample_time``, ``condition_names``,
    ``condition(name)`` and ``nstates``. All conditions share the state coordinates
    (the state is kept across a switch). A plant file (:mod:`sim_plant.plant_file`)
    holds exactly these numbers.

    Parameters
    ----------
    name : str
        Name of the plant (for messages).
    axes : sequence of str
        Axis names, 1 to :data:`MAX_AXES`; ``n = len(axes)`` inputs and outputs.
    sample_time : float
        Sample time [s], whole nanoseconds in ``[MIN_SAMPLE_TIME, MAX_SAMPLE_TIME]``.
    conditions : sequence of StateSpaceCondition
        ``"nominal"`` first, unique names, at most :data:`MAX_CONDITIONS`; all with the
        same ``nx`` (1 to :data:`MAX_PLANT_STATES`), finite matrices and ``D = 0`` (the
        rig measures ``y[k]`` before ``u[k]`` is computed: the plant is strictly proper).
    noise : NoiseConfig or None
        The plant's own noise levels (a default for its users), ``None``: not given.
    description : str
        Free text (what the plant is, where the numbers come from).

    Raises
    ------
    PlantError
        Naming the stage, the condition and the matrix that is wrong.

    """

    name: str
    axes: tuple[str, ...]
    sample_time: float
    conditions: tuple[StateSpaceCondition, ...]
    noise: NoiseConfig | None = None
    description: str = ""

    def __post_init__(self) -> None:
        where = f"stage {self.name!r}"
        object.__setattr__(self, "axes", check_axes(self.axes, where))
        object.__setattr__(self, "sample_time", check_sample_time(self.sample_time, where))
        conds = tuple(self.conditions)
        names = [c.name for c in conds]
        if not conds or names[0] != "nominal" or len(set(names)) != len(names):
            raise PlantError(f"{where}: conditions need unique names, 'nominal' first, got {names}")
        if len(conds) > MAX_CONDITIONS:
            raise PlantError(f"{where}: {len(conds)} conditions, more than the limit of "
                             f"{MAX_CONDITIONS} (MAX_CONDITIONS)")
        n = len(self.axes)
        nx = None
        checked = []
        for cond in conds:
            if not isinstance(cond.name, str) or not _AXIS_NAME.fullmatch(cond.name):
                raise PlantError(f"{where}: condition name {cond.name!r} must match [A-Za-z0-9_]+")
            cw = f"{where}: condition {cond.name!r}"
            mats = {}
            for key in "ABCD":
                try:
                    m = np.array(getattr(cond, key), dtype=float)
                except (TypeError, ValueError) as exc:
                    raise PlantError(f"{cw}: {key} is not a matrix of numbers ({exc})") from None
                if m.ndim != 2:
                    raise PlantError(f"{cw}: {key} must be a matrix (list of rows), got {m.ndim} "
                                     f"dimension(s)")
                if not np.all(np.isfinite(m)):
                    i, j = (int(v) for v in np.argwhere(~np.isfinite(m))[0])
                    raise PlantError(f"{cw}: {key}[{i}][{j}] is not finite ({m[i, j]!r})")
                m.flags.writeable = False
                mats[key] = m
            A, B, C, D = mats["A"], mats["B"], mats["C"], mats["D"]
            if nx is None:
                nx = A.shape[0]
                if not 1 <= nx <= MAX_PLANT_STATES:
                    raise PlantError(f"{cw}: A has {nx} states, need 1 to {MAX_PLANT_STATES} "
                                     f"(MAX_PLANT_STATES)")
            expected = {"A": (nx, nx), "B": (nx, n), "C": (n, nx), "D": (n, n)}
            for key, shape in expected.items():
                if mats[key].shape != shape:
                    raise PlantError(f"{cw}: {key} has shape {mats[key].shape[0]} x "
                                     f"{mats[key].shape[1]}, need {shape[0]} x {shape[1]} ({nx} "
                                     f"states as in 'nominal', {n} axes)")
            if np.any(D != 0):
                raise PlantError(f"{cw}: D must be zero: y[k] is measured before u[k] is computed "
                                 f"(a sampled plant with a zero-order hold is strictly proper)")
            checked.append(StateSpaceCondition(cond.name, A, B, C, D))
        object.__setattr__(self, "conditions", tuple(checked))
        if self.noise is not None and not isinstance(self.noise, NoiseConfig):
            raise PlantError(f"{where}: noise must be a NoiseConfig or None")

    @property
    def condition_names(self) -> tuple[str, ...]:
        """Names of the operating conditions, ``"nominal"`` first."""
        return tuple(c.name for c in self.conditions)

    def condition(self, name: str) -> StateSpaceCondition:
        """The operating condition called ``name`` (raises :class:`PlantError` if unknown)."""
        return _find_condition(self.conditions, name, self.name)

    @property
    def n_axes(self) -> int:
        """Number of axes (inputs = outputs)."""
        return len(self.axes)

    @property
    def nstates(self) -> int:
        """Number of states ``nx``."""
        return int(self.conditions[0].A.shape[0])


#: A true plant: modal (built from physical parameters) or given by its matrices.
Stage = ModalStage | StateSpaceStage


def _unit(angle_deg: float) -> np.ndarray:
    a = np.deg2rad(angle_deg)
    return np.array([np.cos(a), np.sin(a)])


def continuous_plant(condition: str = "nominal", *, stage: ModalStage = WAFER_STAGE) -> control.StateSpace:
    """Continuous-time modal model of the stage (without ZOH and delay).

    Parameters
    ----------
    condition : str
        Operating condition, one of ``stage.condition_names`` (:data:`CONDITIONS` for
        the default stage).
    stage : ModalStage
        The plant, default :data:`WAFER_STAGE`.

    Returns
    -------
    control.StateSpace
        ``4 + 2 n_modes``-state continuous model (18 for the default stage), input force
        [N], output position [m], states as in the module docstring (without the delay
        states).

    Raises
    ------
    PlantError
        If ``condition`` is unknown.

    """
    par = stage.condition(condition)
    n_modes = len(stage.modes)
    k = stage.coupling * float(par.coupling_scale)
    Minv = np.array([[1.0 / stage.mass[0], k], [k, 1.0 / stage.mass[1]]])
    zeta_scale = par.zeta_scale or (1.0,) * n_modes
    rows = []
    for i, mode in enumerate(stage.modes):
        wr = 2 * np.pi * mode.frequency_hz  # nominal frequency fixes the state scaling
        g = np.sqrt(mode.gain)
        rows.append((wr, wr * float(par.freq_scale[i]), mode.zeta * zeta_scale[i],
                     g * _unit(mode.c_angle_deg),
                     g * _unit(mode.b_angle_deg + float(par.b_rotation_deg[i]))))
    A, B, C = modal_continuous(Minv, rows)
    return control.ss(A, B, C, np.zeros((2, 2)))


def modal_continuous(
    inverse_mass: np.ndarray,
    modes: Sequence[tuple[float, float, float, np.ndarray, np.ndarray]],
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Continuous modal model of an ``n``-axis stage, ``(A, B, C)`` (module docstring, "Model").

    ``P(s) = Minv / s^2 + sum_i c_i b_i^T / (s^2 + 2 zeta_i w_i s + w_i^2)`` in the
    scaled coordinates ``x = 1e3 * [p, v / w_r, q_1, q_1' / wr_1, ...]`` (``p``, ``v``
    one entry per axis).

    Parameters
    ----------
    inverse_mass : numpy.ndarray
        Rigid-body inverse mass ``Minv`` [1/kg], ``n x n``.
    modes : sequence of (wr, w, zeta, c, b)
        Per flexible mode: the frequency fixing the state scaling ``wr`` (the nominal
        one, so every condition shares the coordinates) [rad/s], the natural frequency
        ``w`` [rad/s], the damping ratio, the output shape ``c`` and input shape ``b``
        (``n`` entries each; the residue is ``c b^T`` [1/kg]).

    Returns
    -------
    tuple of numpy.ndarray
        ``A`` (``2 n + 2 m`` square), ``B`` (``2 n + 2 m`` x ``n``), ``C`` (``n`` x
        ``2 n + 2 m``); ``D = 0``.

    """
    Minv = np.asarray(inverse_mass, dtype=float)
    n = Minv.shape[0]
    nx = 2 * n + 2 * len(modes)
    A = np.zeros((nx, nx))
    B = np.zeros((nx, n))
    C = np.zeros((n, nx))
    # Rigid body in physical coordinates: p' = w_r (v / w_r), (v / w_r)' = Minv u / w_r.
    A[0:n, n:2 * n] = _W_RIGID * np.eye(n)
    B[n:2 * n, :] = Minv / _W_RIGID
    C[:, 0:n] = np.eye(n)
    for i, (wr, w, zeta, c, b) in enumerate(modes):
        j = 2 * n + 2 * i
        # q' = wr (q' / wr);  (q' / wr)' = (-w^2 q - 2 zeta w q' + b^T u) / wr
        A[j, j + 1] = wr
        A[j + 1, j] = -(w**2) / wr
        A[j + 1, j + 1] = -2 * zeta * w
        B[j + 1, :] = np.asarray(b, dtype=float) / wr
        C[:, j] = np.asarray(c, dtype=float)
    s = _STATE_SCALE
    return A, B * s, C / s


@functools.lru_cache(maxsize=256)
def _zoh(condition: str, stage: ModalStage) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(Phi, Gamma, C)``: exact ZOH of :func:`continuous_plant` (no delay), read-only.

    Cached per (condition, stage) (a stage is frozen, so hashable): ``expm`` is the one
    costly step of building a plant (milliseconds when BLAS threads contend).
    """
    pc = continuous_plant(condition, stage=stage)
    out = (*zoh(np.asarray(pc.A), np.asarray(pc.B), stage.sample_time), np.array(pc.C, dtype=float))
    for m in out:
        m.flags.writeable = False
    return out


def zoh(A: np.ndarray, B: np.ndarray, sample_time: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretisation ``(Phi, Gamma)`` of ``x' = A x + B u``.

    Through the matrix exponential of ``[[A, B], [0, 0]] Ts``.
    """
    n, m = B.shape
    M = np.zeros((n + m, n + m))
    M[:n, :n] = A
    M[:n, n:] = B
    E = scipy.linalg.expm(M * sample_time)
    return E[:n, :n].copy(), E[:n, n:].copy()


def with_input_delay(Phi: np.ndarray, Gamma: np.ndarray, C: np.ndarray,
                     delay_samples: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Discrete ``(A, B, C, D)`` of ``(Phi, Gamma, C)`` behind ``d`` samples of input delay.

    The force computed at ``k`` acts from ``k + d`` on. Delay states ``[u[k-d], ...,
    u[k-1]]`` follow the model's states: the first drives ``Gamma``, the last is loaded
    with ``u[k]``. With ``d >= 1`` the input rows and the output columns of the result
    are disjoint (``C B = 0`` exactly, see :attr:`PlantSimulator.input_delayed`).
    """
    n = Phi.shape[0]
    m = Gamma.shape[1]
    nd = m * int(delay_samples)
    Ad = np.zeros((n + nd, n + nd))
    Ad[:n, :n] = Phi
    Bd = np.zeros((n + nd, m))
    if nd:
        Ad[:n, n:n + m] = Gamma
        Ad[n:n + nd - m, n + m:] = np.eye(nd - m)
        Bd[n + nd - m:, :] = np.eye(m)
    else:
        Bd[:n, :] = Gamma
    Cd = np.zeros((C.shape[0], n + nd))
    Cd[:, :n] = C
    return Ad, Bd, Cd, np.zeros((C.shape[0], m))


def _modal_blocks(stage: ModalStage) -> np.ndarray:
    """Index pairs ``(nb, 2)`` of the 2 x 2 diagonal blocks of ``Phi`` (rigid axes, modes).

    ``continuous_plant`` is block diagonal in these pairs (rigid body ``(p_x, v_x)``,
    ``(p_y, v_y)``, every mode ``(q_i, q_i')``), so its ZOH ``Phi`` is too; ``Gamma`` and
    ``C`` couple the blocks.
    """
    rigid = [(0, 2), (1, 3)]
    flex = [(4 + 2 * i, 5 + 2 * i) for i in range(len(stage.modes))]
    return np.array(rigid + flex, dtype=int)


def true_plant(condition: str = "nominal", *, stage: Stage = WAFER_STAGE) -> control.StateSpace:
    """Discrete-time true plant: ZOH model plus the computational input delay.

    Parameters
    ----------
    condition : str
        Operating condition, one of ``stage.condition_names`` (:data:`CONDITIONS` for
        the default stage).
    stage : ModalStage or StateSpaceStage
        The plant, default :data:`WAFER_STAGE`.

    Returns
    -------
    control.StateSpace
        ``stage.nstates``-state discrete system (20 states and ``dt = SAMPLE_TIME`` for
        the default stage), 2 inputs (force [N]), 2 outputs (position [m]), ``D = 0``.
        All conditions share the state coordinates. For a :class:`StateSpaceStage` its
        matrices of ``condition`` as given (``n`` inputs and outputs).

    Raises
    ------
    PlantError
        If ``condition`` is unknown.

    Examples
    --------
    >>> P = true_plant("nominal")
    >>> P.nstates, P.dt
    (20, 0.0004)

    """
    if isinstance(stage, StateSpaceStage):
        c = stage.condition(condition)
        return control.ss(c.A, c.B, c.C, c.D, stage.sample_time)
    Phi, Gamma, Cc = _zoh(condition, stage)
    # Computational delay: the force computed at k acts from k+d on.
    return control.ss(*with_input_delay(Phi, Gamma, Cc, stage.delay_samples), stage.sample_time)


def true_plant_frf(f_hz: np.ndarray, condition: str = "nominal", *,
                   stage: Stage = WAFER_STAGE) -> np.ndarray:
    """Frequency response of :func:`true_plant` at ``z = exp(j 2 pi f Ts)``.

    Parameters
    ----------
    f_hz : array_like
        Frequencies in Hz (``0 < f <= fs/2``, 1250 Hz for the default stage; ``f = 0``
        is a pole).
    condition : str
        Operating condition, one of ``stage.condition_names``.
    stage : ModalStage or StateSpaceStage
        The plant, default :data:`WAFER_STAGE`.

    Returns
    -------
    numpy.ndarray
        Complex array of shape ``(nf, n, n)`` (``n = stage.n_axes``).

    Raises
    ------
    PlantError
        If ``condition`` is unknown or a frequency is not in ``(0, fs/2]``.

    Notes
    -----
    ``Phi`` is block diagonal in 2 x 2 blocks (:func:`_modal_blocks`), so
    ``C (zI - Phi)^-1 Gamma = sum_b C_b adj(zI - Phi_b) Gamma_b / det(zI - Phi_b)`` with
    ``adj(zI - Phi_b) = z I - adj(Phi_b)`` and ``det(zI - Phi_b) = (z - l1)(z - l2)``
    from the block's eigenvalues; the delay is the factor ``z^-d``. This costs
    ``O(nf n_blocks)`` instead of one ``n x n`` solve per frequency (50,000 frequencies
    of the 20-state default stage in a few milliseconds) and agrees with the resolvent
    of :func:`true_plant` to rounding. A :class:`StateSpaceStage` is evaluated through
    :func:`ss_frf` (complex Schur form of ``A``).

    """
    f = np.atleast_1d(np.asarray(f_hz, dtype=float))
    nyquist = 0.5 / stage.sample_time
    if np.any(~np.isfinite(f)) or np.any(f <= 0) or np.any(f > nyquist):
        raise PlantError(f"true_plant_frf: frequencies must lie in (0, {nyquist:g}] Hz")
    if isinstance(stage, StateSpaceStage):
        c = stage.condition(condition)
        return ss_frf(c.A, c.B, c.C, c.D, np.exp(2j * np.pi * f * stage.sample_time))
    Phi, Gamma, Cc = _zoh(condition, stage)
    blocks = _modal_blocks(stage)
    Pb = Phi[blocks[:, :, None], blocks[:, None, :]]  # (nb, 2, 2) diagonal blocks
    # adj(Phi_b) = [[d, -b], [-c, a]] for Phi_b = [[a, b], [c, d]]
    adj = np.stack([np.stack([Pb[:, 1, 1], -Pb[:, 0, 1]], -1),
                    np.stack([-Pb[:, 1, 0], Pb[:, 0, 0]], -1)], -2)
    Cb = np.moveaxis(Cc[:, blocks], 1, 0)  # (nb, 2 out, 2 block states)
    Gb = Gamma[blocks, :]  # (nb, 2 block states, 2 in)
    R1 = Cb @ Gb
    R0 = Cb @ adj @ Gb
    lam = np.linalg.eigvals(Pb)  # (nb, 2)
    z = np.exp(2j * np.pi * f * stage.sample_time)
    den = (z[:, None] - lam[None, :, 0]) * (z[:, None] - lam[None, :, 1])  # (nf, nb)
    G = np.einsum("fb,bij->fij", z[:, None] / den, R1) - np.einsum("fb,bij->fij", 1.0 / den, R0)
    return G * (z ** -int(stage.delay_samples))[:, None, None]


def ss_frf(A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray, z: np.ndarray) -> np.ndarray:
    """``C (zI - A)^-1 B + D`` of a discrete state-space system, shape ``(nf, p, m)``.

    Through the complex Schur form ``A = U T U^H``: ``(zI - T)`` is triangular, so the
    solve is a back substitution vectorised over ``z`` (backward stable also for the
    Jordan blocks of rigid-body poles at ``z = 1``, no ``n x n`` matrix per frequency).
    """
    A, B, C, D = (np.asarray(m, float) for m in (A, B, C, D))
    z = np.atleast_1d(np.asarray(z, dtype=complex))
    n = A.shape[0]
    if n == 0:
        return np.broadcast_to(D.astype(complex), (z.size,) + D.shape).copy()
    T, U = scipy.linalg.schur(A, output="complex")
    Bt = U.conj().T @ B
    X = np.empty((z.size, n, B.shape[1]), dtype=complex)
    for i in range(n - 1, -1, -1):
        rhs = Bt[i][None, :] + np.einsum("j,fjm->fm", T[i, i + 1:], X[:, i + 1:, :])
        X[:, i, :] = rhs / (z - T[i, i])[:, None]
    return np.einsum("pi,fim->fpm", C @ U, X) + D


class NoiseSource:
    """Deterministic, randomly accessible noise streams for ``n`` axes.

    Sample ``k`` has the row ``[ny_1, ..., ny_n, d_1, ..., d_n]``: measurement noise
    [m] and input disturbance [N] (``[ny_x, ny_y, d_x, d_y]`` for two axes). Block ``b``
    holds samples ``b * NOISE_BLOCK`` to ``(b + 1) * NOISE_BLOCK - 1`` and is drawn from
    ``np.random.default_rng([seed, b])`` as a standard normal ``(NOISE_BLOCK, 2 n)``
    array scaled per column, so every access pattern returns identical numbers.

    Parameters
    ----------
    noise : NoiseConfig
        Levels and seed.
    n_axes : int
        Number of axes ``n`` (1 to :data:`MAX_AXES`), default 2.

    Raises
    ------
    PlantError
        If ``n_axes`` is out of range.

    """

    def __init__(self, noise: NoiseConfig = NoiseConfig(), n_axes: int = 2) -> None:
        if isinstance(n_axes, bool) or int(n_axes) != n_axes or not 1 <= n_axes <= MAX_AXES:
            raise PlantError(f"NoiseSource: n_axes must be an integer from 1 to {MAX_AXES}, got {n_axes!r}")
        self.noise = noise
        self.n_axes = int(n_axes)
        self._scale = np.array([noise.measurement_std] * self.n_axes + [noise.disturbance_std] * self.n_axes)
        self._cache: dict[int, np.ndarray] = {}

    def _block(self, b: int) -> np.ndarray:
        blk = self._cache.get(b)
        if blk is None:
            rng = np.random.default_rng([int(self.noise.seed), int(b)])
            blk = rng.standard_normal((NOISE_BLOCK, 2 * self.n_axes)) * self._scale
            if len(self._cache) >= 4:
                self._cache.pop(next(iter(self._cache)))
            self._cache[b] = blk
        return blk

    def values(self, k0: int, count: int) -> np.ndarray:
        """Noise rows of samples ``k0 .. k0 + count - 1``.

        Parameters
        ----------
        k0 : int
            First sample index (>= 0).
        count : int
            Number of samples (>= 0).

        Returns
        -------
        numpy.ndarray
            Array of shape ``(count, 2 n)``: ``[ny_1, ..., ny_n, d_1, ..., d_n]``.

        Raises
        ------
        PlantError
            If ``k0`` or ``count`` is negative.

        """
        k0, count = int(k0), int(count)
        if k0 < 0 or count < 0:
            raise PlantError(f"NoiseSource.values: need k0 >= 0 and count >= 0, got {k0}, {count}")
        out = np.empty((count, 2 * self.n_axes))
        k, done = k0, 0
        while done < count:
            b, off = divmod(k, NOISE_BLOCK)
            take = min(NOISE_BLOCK - off, count - done)
            out[done:done + take] = self._block(b)[off:off + take]
            done += take
            k += take
        return out

    def row(self, k: int) -> np.ndarray:
        """Noise row of sample ``k`` (shape ``(2 n,)``), fast path for per-sample use."""
        b, off = divmod(int(k), NOISE_BLOCK)
        return self._block(b)[off]


def _check_schedule(schedule: Sequence[tuple[int, str]], stage: Stage) -> list[tuple[int, str]]:
    sched = [(int(k), str(c)) for k, c in schedule]
    if not sched or sched[0][0] != 0:
        raise PlantError("schedule must start at sample 0, e.g. ((0, 'nominal'),)")
    for (k_prev, _), (k_next, _) in zip(sched, sched[1:], strict=False):
        if k_next <= k_prev:
            raise PlantError(f"schedule start samples must increase strictly, got {k_prev}, {k_next}")
    for _, c in sched:
        stage.condition(c)
    return sched


class PlantSimulator:
    """Per-sample simulation of the true plant under an operating-condition schedule.

    ``y[k] = C x[k] + ny[k]`` and ``x[k+1] = A x[k] + B (u[k] + d[k])`` with the matrices
    of the condition active at sample ``k``; the state vector is kept when the condition
    switches (all conditions share the state coordinates).

    Parameters
    ----------
    schedule : sequence of (int, str)
        ``(start_sample, condition)`` pairs, first start 0, strictly increasing.
    noise : NoiseConfig
        Noise levels and seed (:class:`NoiseSource` with ``stage.n_axes`` channels).
    stage : ModalStage or StateSpaceStage
        The plant, default :data:`WAFER_STAGE`; ``n = stage.n_axes`` inputs and outputs.

    Raises
    ------
    PlantError
        If the schedule is malformed or names a condition the stage does not have.

    Attributes
    ----------
    k : int
        Current sample index.
    condition : str
        Condition active at sample ``k``.

    """

    def __init__(
        self,
        schedule: Sequence[tuple[int, str]] = ((0, "nominal"),),
        noise: NoiseConfig = NoiseConfig(),
        *,
        stage: Stage = WAFER_STAGE,
    ) -> None:
        self.stage = stage
        self.n_axes = stage.n_axes
        self._schedule = _check_schedule(schedule, stage)
        self._systems = {c: true_plant(c, stage=stage) for _, c in self._schedule}
        self._noise = NoiseSource(noise, self.n_axes)
        self._starts = {k: c for k, c in self._schedule}
        self.k = 0
        self.x = np.zeros(self._systems[self._schedule[0][1]].nstates)
        self._set_condition(self._schedule[0][1])

    def _set_condition(self, condition: str) -> None:
        self.condition = condition
        sys = self._systems[condition]
        self._A = np.asarray(sys.A)
        self._B = np.asarray(sys.B)
        self._C = np.asarray(sys.C)

    def output(self) -> np.ndarray:
        """Measured position ``y[k]`` [m], shape ``(n,)``."""
        return self._C @ self.x + self._noise.row(self.k)[:self.n_axes]

    @property
    def input_delayed(self) -> bool:
        """True when ``y[k+1]`` does not depend on ``u[k]``, and :meth:`next_output` is exact.

        No state is both driven by the input and read by the output: the nonzero rows of
        every ``B_j`` and the nonzero columns of every ``C_i`` of the schedule's conditions
        (a switch at ``k + 1`` included) are disjoint. Then ``C_i B_j = 0`` exactly (a
        one-sample input delay) and, which a product that merely cancels to zero would
        not give, ``C (A x + B v)`` equals ``C (A x)`` bit for bit.
        """
        systems = list(self._systems.values())
        driven = np.any([np.any(np.asarray(s.B) != 0, axis=1) for s in systems], axis=0)
        read = np.any([np.any(np.asarray(s.C) != 0, axis=0) for s in systems], axis=0)
        return not np.any(driven & read)

    def next_output(self) -> np.ndarray:
        """``y[k+1]`` [m] before ``u[k]`` is known (requires :attr:`input_delayed`).

        ``x[k+1] = A x[k] + B (u[k] + d[k])`` and ``C B = 0``, so ``y[k+1] = C x[k+1] +
        ny[k+1]`` is ``C (A x[k]) + ny[k+1]``; evaluated with the same operations on the
        same numbers as :meth:`output` after :meth:`step` (the columns of ``C`` that meet
        ``B`` are exact zeros), so it is bit-identical to it. This lets the plant node run
        a pipeline of depth two: ``y[k+1]`` goes out while ``u[k]`` is on its way.
        """
        nxt = self._starts.get(self.k + 1)
        C = np.asarray(self._systems[nxt].C) if nxt is not None else self._C
        n = self.n_axes
        return C @ (self._A @ self.x + self._B @ np.zeros(n)) + self._noise.row(self.k + 1)[:n]

    def step(self, u: np.ndarray) -> None:
        """Apply the force ``u[k]`` [N] and advance to sample ``k + 1``.

        Parameters
        ----------
        u : array_like
            Force of sample ``k``, shape ``(n,)``.

        Raises
        ------
        PlantError
            If ``u`` does not have ``n`` finite entries.

        """
        n = self.n_axes
        u = np.asarray(u, dtype=float).reshape(-1)
        if u.shape != (n,) or not np.all(np.isfinite(u)):
            raise PlantError(f"PlantSimulator.step: u[{self.k}] must be {n} finite forces, got {u}")
        d = self._noise.row(self.k)[n:]
        self.x = self._A @ self.x + self._B @ (u + d)
        self.k += 1
        nxt = self._starts.get(self.k)
        if nxt is not None:
            self._set_condition(nxt)


def _closed_loop(plant: control.StateSpace, controller: control.StateSpace) -> control.StateSpace:
    """Closed loop from ``[r2, r1, d, ny]`` (4 n) to ``[y, u]`` (2 n), plant states first."""
    n = plant.ninputs

    def sig(name: str) -> list[str]:
        return [f"{name}[{i}]" for i in range(n)]

    p_aug = control.ss(plant.A, np.hstack([plant.B, plant.B]), plant.C, np.zeros((n, 2 * n)),
                       plant.dt, inputs=sig("u") + sig("d"), outputs=sig("yc"),
                       states=[f"p{i}" for i in range(plant.nstates)], name="plant")
    ctrl = control.ss(controller.A, controller.B, controller.C, controller.D, plant.dt,
                      inputs=sig("e"), outputs=sig("v"), name="ctrl")
    y_sum = control.summing_junction(["yc", "n"], "y", dimension=n, dt=plant.dt, name="ysum")
    e_sum = control.summing_junction(["r2", "-y"], "e", dimension=n, dt=plant.dt, name="esum")
    u_sum = control.summing_junction(["r1", "v"], "u", dimension=n, dt=plant.dt, name="usum")
    return control.interconnect(
        [p_aug, ctrl, y_sum, e_sum, u_sum],
        inplist=sig("r2") + sig("r1") + sig("d") + sig("n"),
        outlist=sig("y") + sig("u"),
        dt=plant.dt,
    )


def _block_forced_response(sys: control.StateSpace, w: np.ndarray, x0: np.ndarray,
                           block: int = 64) -> tuple[np.ndarray, np.ndarray]:
    """Outputs of ``x[k+1] = A x[k] + B w[k]``, ``y[k] = C x[k] + D w[k]`` and the final state.

    The samples are cut into blocks of ``L = block``: within a block ``y = O x_b + T w_b``
    with ``O = [C; C A; ...; C A^(L-1)]`` and the block-Toeplitz ``T`` of the Markov
    parameters ``D, C B, C A B, ...``, so the forced part of every block is one matrix
    product, and only the block states ``x_(b+1) = A^L x_b + R w_b`` are stepped one after
    another (``N / L`` small products instead of ``N``).
    """
    A, B, C, D = (np.asarray(m, float) for m in (sys.A, sys.B, sys.C, sys.D))
    n, m, p, L = A.shape[0], B.shape[1], C.shape[0], int(block)
    N = w.shape[0]
    powers = [np.eye(n)]
    for _ in range(L):
        powers.append(A @ powers[-1])
    O = np.concatenate([C @ powers[i] for i in range(L)])                     # (L p, n)
    markov = [D] + [C @ powers[i] @ B for i in range(L - 1)]
    T = np.zeros((L * p, L * m))
    for i in range(L):
        for j in range(i + 1):
            T[i * p:(i + 1) * p, j * m:(j + 1) * m] = markov[i - j]
    R = np.concatenate([powers[L - 1 - j] @ B for j in range(L)], axis=1)      # (n, L m)
    nb = -(-N // L)
    W = np.zeros((nb * L, m))
    W[:N] = w
    Wb = W.reshape(nb, L * m)
    RW = Wb @ R.T                                                               # (nb, n)
    AL = powers[L]
    xb = np.empty((nb, n))
    x = np.asarray(x0, float)
    for b in range(nb):
        xb[b] = x
        x = AL @ x + RW[b]
    Y = (Wb @ T.T + xb @ O.T).reshape(nb * L, p)[:N]
    x = xb[-1]
    for k in range((nb - 1) * L, N):  # the state after the last sample
        x = A @ x + B @ w[k]
    return Y, x


def simulate_closed_loop(
    controller: control.StateSpace,
    r: np.ndarray,
    schedule: Sequence[tuple[int, str]] = ((0, "nominal"),),
    noise: NoiseConfig = NoiseConfig(),
    *,
    stage: Stage = WAFER_STAGE,
    method: str = "dlsim",
) -> dict[str, np.ndarray]:
    """Offline closed-loop simulation ``u = r1 + C (r2 - y)``, ``y = P (u + d) + ny``.

    Independent of :class:`PlantSimulator`: the closed-loop interconnection is built with
    ``control.interconnect`` and simulated with ``control.forced_response`` piecewise per
    schedule segment, carrying the state across condition switches.
    ``method="blocks"`` simulates the same interconnection by blocks of samples
    (:func:`_block_forced_response`): the same samples to rounding (1e-12 relative,
    tested), several times faster on long plans; the default ``"dlsim"`` is the
    reference every pinned number was computed with.

    Parameters
    ----------
    controller : control.StateSpace
        Discrete feedback controller (``dt = stage.sample_time``), input ``e = r2 - y``
        (``n``), output the feedback force (``n``).
    r : numpy.ndarray
        References, shape ``(N, 2 n)``, columns ``[r2; r1]`` per axis
        (``[r2_x, r2_y, r1_x, r1_y]`` for two axes).
    schedule : sequence of (int, str)
        ``(start_sample, condition)`` pairs as for :class:`PlantSimulator`.
    noise : NoiseConfig
        Noise levels and seed (same streams as :class:`PlantSimulator`).
    stage : ModalStage or StateSpaceStage
        The plant, default :data:`WAFER_STAGE`; ``n = stage.n_axes``.
    method : {"dlsim", "blocks"}
        ``control.forced_response`` (the reference) or the block simulation.

    Returns
    -------
    dict of str to numpy.ndarray
        ``{"y": (N, n), "u": (N, n)}``; ``u`` is the commanded force before the
        disturbance is added.

    Raises
    ------
    PlantError
        If ``r`` has the wrong shape, the controller is not an ``n x n`` system at the
        stage's sample time, or the schedule is malformed.

    """
    n = stage.n_axes
    r = np.asarray(r, dtype=float)
    if r.ndim != 2 or r.shape[1] != 2 * n:
        raise PlantError(f"simulate_closed_loop: r must have shape (N, {2 * n}), got {r.shape}")
    if controller.ninputs != n or controller.noutputs != n:
        raise PlantError(f"simulate_closed_loop: controller must be {n}x{n} (stage {stage.name!r}), "
                         f"got {controller.noutputs}x{controller.ninputs}")
    ts = stage.sample_time
    if not control.isdtime(controller, strict=True) or not np.isclose(controller.dt, ts):
        raise PlantError(f"simulate_closed_loop: controller dt must be {ts}")
    if method not in ("dlsim", "blocks"):
        raise PlantError(f"simulate_closed_loop: method must be 'dlsim' or 'blocks', got {method!r}")
    sched = _check_schedule(schedule, stage)
    n_total = r.shape[0]
    nz = NoiseSource(noise, n).values(0, n_total)
    # Closed-loop inputs [r2, r1, d, ny]
    w = np.hstack([r, nz[:, n:], nz[:, :n]])
    y = np.empty((n_total, n))
    u = np.empty((n_total, n))
    x0 = None
    bounds = [k for k, _ in sched if k < n_total] + [n_total]
    for (k0, cond), k1 in zip(sched, bounds[1:], strict=False):
        cl = _closed_loop(true_plant(cond, stage=stage), controller)
        if x0 is None:
            x0 = np.zeros(cl.nstates)
        if method == "blocks":
            out, x0 = _block_forced_response(cl, w[k0:k1], x0)
            y[k0:k1], u[k0:k1] = out[:, :n], out[:, n:]
            continue
        # One extra input sample so the state at k1 (which does not depend on w[k1]) comes out.
        k_end = min(k1 + 1, n_total)
        seg = w[k0:k_end]
        if k_end == k1:  # last segment: pad with zeros, the padded output is discarded
            seg = np.vstack([seg, np.zeros((1, 4 * n))])
        t = np.arange(seg.shape[0]) * ts
        resp = control.forced_response(cl, T=t, U=seg.T, X0=x0, return_x=True)
        out = np.asarray(resp.outputs).T
        y[k0:k1] = out[: k1 - k0, :n]
        u[k0:k1] = out[: k1 - k0, n:]
        x0 = np.asarray(resp.states)[:, k1 - k0]
    return {"y": y, "u": u}


def simulated_record(plan: Any, noise: NoiseConfig | None = None,
                     controller: control.StateSpace | None = None, source: str = "simulated",
                     stage: Stage | None = None, method: str = "dlsim") -> Any:
    """The :class:`~rcrid_nodes.record.ExperimentRecord` a rig run of ``plan`` would record.

    :func:`simulate_closed_loop` of the true plant with Cexp (or ``controller``), the plan's
    excitation (:func:`rcrid_nodes.plan.plan_signal`) and its operating-condition schedule.

    Parameters
    ----------
    plan : rcrid_nodes.plan.Plan
        The resolved plan.
    noise : NoiseConfig, optional
        Noise levels and seed (default :class:`NoiseConfig()`).
    controller : control.StateSpace, optional
        The controller closing the loop (default :func:`rcrid_nodes.controller.cexp` for the
        plan's axes and sample time).
    source : str
        ``ExperimentRecord.source``.
    stage : Stage, optional
        The true plant (default the wafer stage; e.g. ``sim_plant.zoo.ZOO[i].stage``).
    method : str
        :func:`simulate_closed_loop`'s ``method``.
    """
    from rcrid_nodes.controller import cexp
    from rcrid_nodes.plan import plan_signal
    from rcrid_nodes.record import ExperimentRecord

    n = plan.n_axes
    C = cexp(n_axes=n, sample_time=plan.sample_time) if controller is None else controller
    r = plan_signal(plan)  # [r2, r1], n columns each
    sim = simulate_closed_loop(C, r, plan.conditions, NoiseConfig() if noise is None else noise,
                               stage=WAFER_STAGE if stage is None else stage, method=method)
    return ExperimentRecord(plan=plan, controller=C, k=np.arange(r.shape[0]), y=sim["y"],
                            u=sim["u"], r1=r[:, n:], r2=r[:, :n], source=source)
