"""A zoo of true plants, and the truth-side helpers tests need to judge a model set.

The identification method has to be trustworthy on plants it was not tuned on. Each
:class:`ZooVariant` is a :class:`~sim_plant.model.ModalStage` built by the same builder
as the default stage (:func:`sim_plant.model.modal_stage`), with its operating
conditions, the validation conditions a test should use, the recommended McMillan degree
of the nominal model and the noise levels. Every stage has the conditions ``nominal``,
``x_far`` and ``corner`` (the ones ``rcrid_nodes/config/default_plan.yaml`` validates on),
some also ``y_far``; what a condition does differs per variant (see each row of
:data:`ZOO`).

Together the variants span (asserted from the data in ``tests/test_zoo.py``):

- modal damping of the modelled modes from 0.003 to 0.05,
- mode frequencies and spacing: one mode, a 150/160 Hz pair, a 200/204 Hz pair, modes
  at 300-400 Hz, a lightly damped mode at 75 Hz near the 40 Hz crossover of Cexp,
- operating-condition shifts of the modelled resonances from 0.1 % to 2 % (some
  variants shift only in one condition), input-shape rotations, damping changes and
  rigid-body coupling changes,
- masses from 15 to 30 kg and strong rigid-body cross-coupling,
- higher modes (500-1200 Hz) that the recommended order leaves out, in most variants.

Every variant is stabilised by ``rcrid_nodes.controller.cexp()`` under each of its
conditions, with a stability margin and a modulus margin (:func:`loop_margins`). This
module does not import ``rcrid_nodes``' controller: it is an argument.

Plants of any size and rate: :func:`modal_matrix_stage` builds an ``n``-axis modal plant
(rigid body plus flexible modes, ZOH at any sample time, input delay) as a
:class:`~sim_plant.model.StateSpaceStage`; :data:`SISO_1KHZ` (one axis at 1 kHz) and
:data:`THREE_AXIS_10KHZ` (three coupled axes at 10 kHz) are built with it and shipped as
plant files in ``examples/plants/`` (:data:`EXAMPLE_PLANTS`, :mod:`sim_plant.plant_file`).

Truth-side helpers, for any stage and ``n x n`` controller: :func:`plant_poles`,
:func:`closed_loop_poles`, :func:`dense_frequency_grid` (log + linear grid refined at
every lightly damped pole), :func:`output_sensitivity_frf` and :func:`loop_margins`. All
are numpy-vectorised and ROS-free.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import control
import numpy as np

from sim_plant.model import (
    SAMPLE_TIME,
    WAFER_STAGE,
    FlexibleMode,
    ModalStage,
    NoiseConfig,
    PlantError,
    Stage,
    StateSpaceCondition,
    StateSpaceStage,
    _modal_blocks,
    _zoh,
    check_axes,
    check_sample_time,
    modal_continuous,
    modal_stage,
    ss_frf,
    true_plant,
    true_plant_frf,
    with_input_delay,
    zoh,
)

#: Refinement of :func:`dense_frequency_grid`: points spaced ``d / REFINE_DIVISOR`` in angle...
REFINE_DIVISOR: int = 20
#: ...over ``+- REFINE_HALF_WIDTH * d`` around a pole at distance ``d`` from the unit circle.
REFINE_HALF_WIDTH: int = 30
#: Distance from the unit circle below which a pole is refined as if it were this close.
D_MIN: float = 1e-10


@dataclass(frozen=True)
class ZooVariant:
    """One true plant of the zoo with what a chain test needs to run it.

    Parameters
    ----------
    name : str
        Short identifier (the stage's own name unless the variant reuses a stage, as
        ``noisy`` reuses :data:`~sim_plant.model.WAFER_STAGE`).
    description : str
        One line: what the variant probes.
    stage : ModalStage
        The true plant with its operating conditions.
    conditions : tuple of str
        Operating conditions of the validation experiments, ``"nominal"`` first, then
        2 or 3 others; all are conditions of ``stage``.
    order : int
        Recommended McMillan degree of the nominal model: 4 rigid-body states plus 2 per
        flexible mode that should be modelled (the first ``(order - 4) / 2`` modes of
        ``stage.modes`` by frequency).
    noise : NoiseConfig
        Noise levels of the experiments (the default levels unless the variant is about
        noise).

    Raises
    ------
    ValueError
        If the conditions are not ``nominal`` plus 2-3 conditions of the stage, or the
        order is not ``4 + 2 m`` with ``0 <= m <= len(stage.modes)``.

    """

    name: str
    description: str
    stage: ModalStage
    conditions: tuple[str, ...]
    order: int
    noise: NoiseConfig = field(default_factory=NoiseConfig)

    def __post_init__(self) -> None:
        where = f"ZooVariant {self.name!r}"
        if not self.conditions or self.conditions[0] != "nominal" or not 3 <= len(self.conditions) <= 4:
            raise ValueError(f"{where}: conditions must be 'nominal' then 2-3 others, got "
                             f"{self.conditions}")
        for c in self.conditions:
            self.stage.condition(c)  # raises for an unknown one
        if len(set(self.conditions)) != len(self.conditions):
            raise ValueError(f"{where}: duplicate condition in {self.conditions}")
        m, rem = divmod(self.order - 4, 2)
        if rem or not 0 <= m <= len(self.stage.modes):
            raise ValueError(f"{where}: order {self.order} is not 4 + 2 m for 0 <= m <= "
                             f"{len(self.stage.modes)} modes")

    @property
    def modelled_modes(self) -> tuple[int, ...]:
        """Indices into ``stage.modes`` of the modes the recommended order models (lowest first)."""
        freqs = [mode.frequency_hz for mode in self.stage.modes]
        return tuple(int(i) for i in np.argsort(freqs, kind="stable")[: (self.order - 4) // 2])


# ---------------------------------------------------------------------------------------
# Truth-side helpers
# ---------------------------------------------------------------------------------------


def plant_poles(stage: Stage = WAFER_STAGE, condition: str = "nominal") -> np.ndarray:
    """Discrete-time poles of :func:`~sim_plant.model.true_plant` (all of them).

    Parameters
    ----------
    stage : ModalStage or StateSpaceStage
        The plant.
    condition : str
        One of ``stage.condition_names``.

    Returns
    -------
    numpy.ndarray
        Complex array of ``stage.nstates`` poles: the four rigid-body poles (exactly 1),
        the conjugate pairs of the flexible modes and ``2 delay_samples`` poles at 0.

    Raises
    ------
    ValueError
        If ``condition`` is unknown.

    Notes
    -----
    Computed from the 2 x 2 diagonal blocks of the ZOH transition matrix, not from the
    eigenvalues of the whole ``A`` (whose Jordan blocks at ``z = 1`` would scatter the
    rigid-body poles by ``sqrt(eps)``). A :class:`~sim_plant.model.StateSpaceStage` has
    no known structure: its poles are the eigenvalues of ``A`` (rigid-body poles
    scattered by about ``sqrt(eps)`` around 1).

    """
    if isinstance(stage, StateSpaceStage):
        return np.linalg.eigvals(stage.condition(condition).A).astype(complex)
    Phi, _, _ = _zoh(condition, stage)
    blocks = _modal_blocks(stage)
    lam = np.linalg.eigvals(Phi[blocks[:, :, None], blocks[:, None, :]]).ravel()
    return np.concatenate([lam.astype(complex), np.zeros(2 * int(stage.delay_samples), complex)])


def _check_controller(controller: control.StateSpace, stage: Stage) -> None:
    n = stage.n_axes
    if controller.ninputs != n or controller.noutputs != n:
        raise PlantError(f"controller must be {n}x{n} (input e = r2 - y, output force), got "
                         f"{controller.noutputs}x{controller.ninputs}")
    if not control.isdtime(controller, strict=True) or not np.isclose(controller.dt, stage.sample_time):
        raise PlantError(f"controller must be discrete with dt = {stage.sample_time}")


def closed_loop_poles(stage: Stage, condition: str, controller: control.StateSpace) -> np.ndarray:
    """Poles of the feedback loop ``u = C (r2 - y)``, ``y = P u`` (plant states first).

    Parameters
    ----------
    stage : ModalStage or StateSpaceStage
        The plant.
    condition : str
        One of ``stage.condition_names``.
    controller : control.StateSpace
        Discrete ``n x n`` controller at the stage's sample time (e.g. ``cexp()``), input
        the servo error, output the feedback force.

    Returns
    -------
    numpy.ndarray
        Complex array of ``stage.nstates + controller.nstates`` closed-loop poles.

    Raises
    ------
    ValueError
        If ``condition`` is unknown or the controller is not ``n x n`` at the sample time.

    Notes
    -----
    With ``D_P = 0``: ``A_cl = [[A_P - B_P D_C C_P, B_P C_C], [-B_C C_P, A_C]]``.

    """
    _check_controller(controller, stage)
    P = true_plant(condition, stage=stage)
    Ap, Bp, Cp = (np.asarray(m, float) for m in (P.A, P.B, P.C))
    Ac, Bc, Cc, Dc = (np.asarray(m, float) for m in (controller.A, controller.B, controller.C,
                                                      controller.D))
    Acl = np.block([[Ap - Bp @ Dc @ Cp, Bp @ Cc], [-Bc @ Cp, Ac]])
    return np.linalg.eigvals(Acl)


def dense_frequency_grid(
    poles: Sequence[complex] | np.ndarray = (),
    n_base: int = 50_000,
    f_min: float = 0.1,
    f_max: float | None = None,
    sample_time: float = SAMPLE_TIME,
) -> np.ndarray:
    """Frequency grid dense enough to resolve every given lightly damped pole.

    Parameters
    ----------
    poles : array_like of complex
        Discrete-time poles to refine at (e.g. of the true plants under every condition,
        of their closed loops with Cexp, of an identified model). Conjugates, poles far
        from the unit circle and duplicates are fine.
    n_base : int
        Number of base points: ``n_base // 2`` log-spaced plus the rest linearly spaced
        in ``[f_min, f_max]`` (>= 4).
    f_min : float
        Lowest frequency [Hz], ``0 < f_min < f_max``. Default 0.1 Hz.
    f_max : float or None
        Highest frequency [Hz], below Nyquist; ``None`` is Nyquist ``(1 - 1e-6)``.
    sample_time : float
        Sample time [s] of the poles' ``z``-domain.

    Returns
    -------
    numpy.ndarray
        Sorted unique frequencies [Hz] in ``[f_min, f_max]``: the ``n_base`` base points
        (fewer only if a log-spaced point equals a linearly spaced one exactly, which
        does not happen for the defaults) plus the refinement.

    Raises
    ------
    ValueError
        If a range or count is invalid or a pole is not finite.

    Notes
    -----
    A pole ``p = |p| exp(j phi)`` at distance ``d = |1 - |p||`` from the unit circle
    (floored at :data:`D_MIN`) gives a peak of half-width about ``d`` in angle
    ``theta = 2 pi f Ts``. Around it the grid gets points spaced ``d / 20`` over
    ``phi +- 30 d`` (``theta`` units), unless the linear part of the base grid is
    already at least that dense (then the pole is resolved without refinement). So the
    spacing is at most ``d / 20`` within ``+- 30 d`` of every pole, inside
    ``[f_min, f_max]``; each refined pole adds at most 1201 points.

    """
    ts = float(sample_time)
    if not np.isfinite(ts) or ts <= 0:
        raise ValueError(f"dense_frequency_grid: sample_time must be positive, got {sample_time!r}")
    nyquist = 0.5 / ts
    hi = nyquist * (1 - 1e-6) if f_max is None else float(f_max)
    lo = float(f_min)
    if not (np.isfinite(lo) and np.isfinite(hi) and 0 < lo < hi < nyquist):
        raise ValueError(f"dense_frequency_grid: need 0 < f_min < f_max < {nyquist:g} Hz, "
                         f"got {lo!r}, {hi!r}")
    if int(n_base) != n_base or n_base < 4:
        raise ValueError(f"dense_frequency_grid: n_base must be an integer >= 4, got {n_base!r}")
    p = np.atleast_1d(np.asarray(poles, dtype=complex)).ravel()
    if not np.all(np.isfinite(p)):
        raise ValueError("dense_frequency_grid: poles must be finite")
    n_log = int(n_base) // 2
    n_lin = int(n_base) - n_log
    # geomspace and linspace keep the end points exact; the linear part has n_lin interior points.
    parts = [np.geomspace(lo, hi, n_log), np.linspace(lo, hi, n_lin + 2)]
    dtheta_lin = 2 * np.pi * ts * (hi - lo) / (n_lin + 1)
    phi = np.abs(np.angle(p))
    d = np.maximum(np.abs(1.0 - np.abs(p)), D_MIN)
    need = d / REFINE_DIVISOR < dtheta_lin
    steps = np.arange(-REFINE_DIVISOR * REFINE_HALF_WIDTH, REFINE_DIVISOR * REFINE_HALF_WIDTH + 1)
    for phi_i, d_i in set(zip(phi[need].tolist(), d[need].tolist(), strict=True)):
        f = (phi_i + (d_i / REFINE_DIVISOR) * steps) / (2 * np.pi * ts)
        parts.append(f[(f >= lo) & (f <= hi)])
    return np.unique(np.concatenate(parts))


def _controller_frf(controller: control.StateSpace, z: np.ndarray) -> np.ndarray:
    """``C (zI - A)^-1 B + D`` of the controller, shape ``(nf, p, m)`` (:func:`ss_frf`)."""
    return ss_frf(controller.A, controller.B, controller.C, controller.D, z)


def _inv_2x2(M: np.ndarray) -> np.ndarray:
    """Inverse of a stack ``(nf, 2, 2)`` through the adjugate."""
    det = M[:, 0, 0] * M[:, 1, 1] - M[:, 0, 1] * M[:, 1, 0]
    adj = np.stack([np.stack([M[:, 1, 1], -M[:, 0, 1]], -1), np.stack([-M[:, 1, 0], M[:, 0, 0]], -1)], -2)
    return adj / det[:, None, None]


def sigma_max_2x2(M: np.ndarray) -> np.ndarray:
    """Largest singular value of every matrix of a stack ``(nf, 2, 2)``.

    Parameters
    ----------
    M : numpy.ndarray
        Complex array ``(nf, 2, 2)``.

    Returns
    -------
    numpy.ndarray
        ``(nf,)`` array of ``sigma_max``.

    Notes
    -----
    With ``M M^H = [[p, q], [conj(q), r]]``: ``sigma_max^2 = (p + r) / 2 +
    sqrt(((p - r) / 2)^2 + |q|^2)``, a sum of non-negative terms, so there is no
    cancellation (also not when both singular values are nearly equal).

    """
    p = np.abs(M[:, 0, 0]) ** 2 + np.abs(M[:, 0, 1]) ** 2
    r = np.abs(M[:, 1, 0]) ** 2 + np.abs(M[:, 1, 1]) ** 2
    q = M[:, 0, 0] * np.conj(M[:, 1, 0]) + M[:, 0, 1] * np.conj(M[:, 1, 1])
    return np.sqrt(0.5 * (p + r) + np.hypot(0.5 * (p - r), np.abs(q)))


def sigma_max(M: np.ndarray) -> np.ndarray:
    """Largest singular value of every matrix of a stack ``(nf, n, n)``.

    :func:`sigma_max_2x2` for ``n = 2``, ``|M|`` for ``n = 1``, the SVD otherwise.
    """
    n = M.shape[-1]
    if n == 2:
        return sigma_max_2x2(M)
    if n == 1:
        return np.abs(M[:, 0, 0])
    return np.linalg.svd(M, compute_uv=False)[:, 0]


def output_sensitivity_frf(stage: Stage, condition: str, controller: control.StateSpace,
                           f_hz: np.ndarray) -> np.ndarray:
    """Output sensitivity ``S_o = (I + P C)^-1`` of the true plant with ``controller``.

    Parameters
    ----------
    stage : ModalStage or StateSpaceStage
        The plant.
    condition : str
        One of ``stage.condition_names``.
    controller : control.StateSpace
        Discrete ``n x n`` controller at the stage's sample time.
    f_hz : array_like
        Frequencies [Hz] in ``(0, fs/2]``.

    Returns
    -------
    numpy.ndarray
        Complex array ``(nf, n, n)``.

    Raises
    ------
    ValueError
        If ``condition`` is unknown, a frequency is out of range or the controller is not
        ``n x n`` at the sample time.

    """
    _check_controller(controller, stage)
    f = np.atleast_1d(np.asarray(f_hz, dtype=float))
    P = true_plant_frf(f, condition, stage=stage)
    K = _controller_frf(controller, np.exp(2j * np.pi * f * stage.sample_time))
    L = np.eye(stage.n_axes) + np.einsum("fij,fjk->fik", P, K)
    return _inv_2x2(L) if stage.n_axes == 2 else np.linalg.inv(L)


@dataclass(frozen=True)
class LoopMargins:
    """Stability and modulus margin of the true plant in closed loop with a controller.

    Attributes
    ----------
    spectral_radius : float
        ``max |pole|`` of the closed loop (< 1: stable).
    stability_margin : float
        ``1 - spectral_radius``.
    ms : float
        Modulus margin peak ``max_f sigma_max(S_o(f))`` on the grid.
    f_ms : float
        Frequency [Hz] of that peak.
    n_grid : int
        Number of grid points the peak was taken over (:func:`dense_frequency_grid`
        refined at the plant's and the closed loop's poles).

    """

    spectral_radius: float
    stability_margin: float
    ms: float
    f_ms: float
    n_grid: int


def loop_margins(stage: Stage, condition: str, controller: control.StateSpace,
                 n_base: int = 50_000) -> LoopMargins:
    """Closed-loop stability margin and output-sensitivity peak of one condition.

    Parameters
    ----------
    stage : ModalStage or StateSpaceStage
        The plant.
    condition : str
        One of ``stage.condition_names``.
    controller : control.StateSpace
        Discrete ``n x n`` controller at the stage's sample time (e.g. ``cexp()``).
    n_base : int
        Base points of the frequency grid (:func:`dense_frequency_grid`).

    Returns
    -------
    LoopMargins
        Spectral radius, ``1 - radius``, ``Ms`` and where it peaks, grid size.

    Raises
    ------
    ValueError
        As :func:`closed_loop_poles` and :func:`output_sensitivity_frf`.

    """
    cl = closed_loop_poles(stage, condition, controller)
    f = dense_frequency_grid(np.concatenate([cl, plant_poles(stage, condition)]), n_base=n_base,
                             sample_time=stage.sample_time)
    sv = sigma_max(output_sensitivity_frf(stage, condition, controller, f))
    i = int(np.argmax(sv))
    radius = float(np.max(np.abs(cl)))
    return LoopMargins(radius, 1.0 - radius, float(sv[i]), float(f[i]), int(f.size))


# ---------------------------------------------------------------------------------------
# The zoo
# ---------------------------------------------------------------------------------------

ModeRow = tuple[float, float, float, float, float]  # (f [Hz], zeta, gain [1/kg], c angle, b angle)


def _rows(modes: Sequence[FlexibleMode]) -> tuple[ModeRow, ...]:
    return tuple((m.frequency_hz, m.zeta, m.gain, m.c_angle_deg, m.b_angle_deg) for m in modes)


def _per_mode(condition: str, key: str, modes: slice) -> tuple[float, ...]:
    cond = WAFER_STAGE.condition(condition)
    value = {"freq_scale": cond.freq_scale, "b_rotation": cond.b_rotation_deg}[key]
    return value[modes]


# The default stage's table, reused: its two modelled modes near 200 Hz, its higher modes
# (500-1200 Hz, left out by order 8) and what x_far / y_far / corner do to them.
_N_WAFER = 2
_WAFER_MODELLED: tuple[ModeRow, ...] = _rows(WAFER_STAGE.modes[:_N_WAFER])
_HIGH: tuple[ModeRow, ...] = _rows(WAFER_STAGE.modes[_N_WAFER:])
_HIGH_CONDITIONS: dict[str, dict[str, tuple[float, ...]]] = {
    c: {key: _per_mode(c, key, slice(_N_WAFER, None)) for key in ("freq_scale", "b_rotation")}
    for c in WAFER_STAGE.condition_names[1:]
}
_WAFER_CONDITIONS: dict[str, dict[str, float | tuple[float, ...]]] = {
    c: {"freq_scale": _per_mode(c, "freq_scale", slice(0, _N_WAFER)),
        "b_rotation": _per_mode(c, "b_rotation", slice(0, _N_WAFER)),
        "coupling_scale": WAFER_STAGE.condition(c).coupling_scale}
    for c in ("x_far", "corner")
}
_MEAN_INVERSE_MASS = 1.0 / 21.0


def _variant(
    name: str,
    description: str,
    modes: Sequence[ModeRow],
    conditions: Mapping[str, Mapping[str, float | Sequence[float]]],
    *,
    mass: tuple[float, float] = WAFER_STAGE.mass,
    coupling: float = WAFER_STAGE.coupling,
    high: Sequence[int] = range(len(_HIGH)),
    noise: NoiseConfig | None = None,
) -> ZooVariant:
    """Zoo row: the modelled ``modes`` plus the higher modes ``_HIGH[i] for i in high``.

    ``conditions`` gives, per condition (``x_far``, ``y_far`` or ``corner``),
    ``freq_scale`` / ``b_rotation`` / ``zeta_scale`` of the modelled modes (one number or
    one per mode; defaults 1, 0, 1) and ``coupling_scale``; the higher modes get the
    default stage's entries (:data:`_HIGH_CONDITIONS`, no damping change). The
    recommended order models exactly the modelled modes; all conditions are validated.
    """
    high = tuple(high)
    defaults = {"freq_scale": 1.0, "b_rotation": 0.0, "zeta_scale": 1.0}
    table: dict[str, dict[str, float | tuple[float, ...]]] = {}
    for cname, par in conditions.items():
        row: dict[str, float | tuple[float, ...]] = {"coupling_scale": float(par.get("coupling_scale", 1.0))}
        for key, default in defaults.items():
            v = par.get(key, default)
            own = (float(v),) * len(modes) if np.ndim(v) == 0 else tuple(float(x) for x in v)
            rest = _HIGH_CONDITIONS[cname].get(key, (default,) * len(_HIGH))
            row[key] = own + tuple(rest[i] for i in high)
        table[cname] = row
    stage = modal_stage(name, mass, coupling, tuple(modes) + tuple(_HIGH[i] for i in high), table)
    return ZooVariant(name=name, description=description, stage=stage,
                      conditions=stage.condition_names, order=4 + 2 * len(modes),
                      noise=NoiseConfig() if noise is None else noise)


_X, _C = _WAFER_CONDITIONS["x_far"], _WAFER_CONDITIONS["corner"]

#: The zoo: named true plants for the whole-chain tests (see the module docstring).
ZOO: tuple[ZooVariant, ...] = (
    ZooVariant(
        name="wafer_stage",
        description="the default stage the project was tuned on (two modes near 200 Hz, zeta 0.01)",
        stage=WAFER_STAGE, conditions=WAFER_STAGE.condition_names, order=8),
    _variant(
        "light_damping", "very light damping: zeta 0.003 at 205 Hz (half-power band 1.2 Hz, "
        "about the 1 Hz line spacing)",
        [(205.0, 0.003, 0.0012, 25.0, 25.0), (228.0, 0.006, 0.0025, -60.0, -60.0)],
        {"x_far": {"freq_scale": (0.998, 1.0015), "b_rotation": (0.5, -0.4), "coupling_scale": 1.5},
         "corner": {"freq_scale": (1.002, 0.998), "b_rotation": (-0.6, 0.6), "coupling_scale": 0.6}}),
    _variant(
        "heavy_damping", "well damped modes (zeta 0.05) at 190 / 240 Hz: broad resonances "
        "shifting 1-2 %",
        [(190.0, 0.05, 0.0060, 25.0, 25.0), (240.0, 0.05, 0.0050, -60.0, -60.0)],
        {"x_far": {"freq_scale": (0.99, 1.01), "b_rotation": (1.0, -1.0), "coupling_scale": 1.6},
         "corner": {"freq_scale": (1.02, 0.98), "b_rotation": (-1.0, 1.0), "coupling_scale": 2.0}}),
    _variant(
        "pair_150_160", "two modes at 150 / 160 Hz (zeta 0.008), closer to the crossover",
        [(150.0, 0.008, 0.0020, 30.0, 30.0), (160.0, 0.008, 0.0018, -55.0, -55.0)],
        {"x_far": {"freq_scale": (0.998, 1.002), "b_rotation": (0.6, -0.5)},
         "y_far": {"freq_scale": (1.002, 0.998), "b_rotation": (-0.5, 0.5), "coupling_scale": 0.5},
         "corner": {"freq_scale": (0.997, 0.997), "b_rotation": (0.8, 0.8), "coupling_scale": 2.0}}),
    _variant(
        "close_pair_200_204", "closely spaced pair 200 / 204 Hz (zeta 0.006) shifting only 0.1 %",
        [(200.0, 0.006, 0.0020, 20.0, 20.0), (204.0, 0.006, 0.0018, -70.0, -70.0)],
        {"x_far": {"freq_scale": (0.999, 1.001), "b_rotation": (0.4, -0.4), "coupling_scale": 1.5},
         "corner": {"freq_scale": (1.001, 0.999), "b_rotation": (-0.4, 0.4), "coupling_scale": 0.5}}),
    _variant(
        "single_mode", "one flexible mode at 215 Hz (zeta 0.01), order 6; only x_far shifts it "
        "(0.2 %)",
        [(215.0, 0.010, 0.0040, 40.0, 40.0)],
        {"x_far": {"freq_scale": 0.998, "b_rotation": 0.6, "coupling_scale": 1.6},
         "corner": {"freq_scale": 1.0, "b_rotation": -0.8, "coupling_scale": 2.2}}),
    _variant(
        "modes_300_400", "modes at 310 / 390 Hz (zeta 0.01) shifting 2 % between conditions",
        [(310.0, 0.010, 0.0050, 25.0, 25.0), (390.0, 0.010, 0.0040, -60.0, -60.0)],
        {"x_far": {"freq_scale": (0.98, 1.02), "b_rotation": (1.0, -1.0), "coupling_scale": 1.6},
         "corner": {"freq_scale": (1.02, 0.98), "b_rotation": (-1.0, 1.0), "coupling_scale": 0.5}}),
    _variant(
        "strong_coupling", "the default modes with strong rigid-body cross-coupling "
        "(k = 25 % of the mean inverse mass, 0.7-1.3 x between conditions)",
        _WAFER_MODELLED,
        {"x_far": {**_X, "coupling_scale": 1.3}, "corner": {**_C, "coupling_scale": 0.7}},
        coupling=0.25 * _MEAN_INVERSE_MASS),
    _variant(
        "heavy_stage", "heavier stage (28 / 30 kg) than Cexp is tuned for (20 kg): crossover "
        "near 33 Hz",
        [(180.0, 0.010, 0.0030, 25.0, 25.0), (205.0, 0.010, 0.0025, -60.0, -60.0)],
        {"x_far": {**_X, "freq_scale": (0.998, 1.0015)}, "corner": {**_C, "freq_scale": (0.9975, 0.998)}},
        mass=(28.0, 30.0), coupling=0.02 / 29.0),
    _variant(
        "light_stage", "lighter stage (15 / 16 kg) than Cexp is tuned for (20 kg): crossover "
        "near 46 Hz",
        [(210.0, 0.010, 0.0040, 25.0, 25.0), (232.0, 0.010, 0.0035, -60.0, -60.0)],
        {"x_far": _X, "corner": _C},
        mass=(15.0, 16.0), coupling=0.02 / 15.5),
    _variant(
        "crossover_mode", "lightly damped mode at 75 Hz (zeta 0.01) near the 40 Hz crossover, "
        "plus the default pair near 200 Hz, order 10",
        [(75.0, 0.010, 0.0030, 30.0, 30.0), *_WAFER_MODELLED],
        {"x_far": {"freq_scale": (0.997, *_X["freq_scale"]), "b_rotation": (1.0, *_X["b_rotation"])},
         "corner": {"freq_scale": (1.003, *_C["freq_scale"]), "b_rotation": (-1.0, *_C["b_rotation"]),
                    "coupling_scale": 2.0}}),
    _variant(
        "one_condition_shifts", "only x_far shifts the modes near 200 Hz (0.2 %); corner changes "
        "the coupling and input shapes only",
        [(198.0, 0.008, 0.0035, 25.0, 25.0), (218.0, 0.008, 0.0030, -60.0, -60.0)],
        {"x_far": {"freq_scale": (0.998, 1.002), "b_rotation": 0.0},
         "corner": {"freq_scale": 1.0, "b_rotation": (1.0, -1.0), "coupling_scale": 2.0}}),
    _variant(
        "damping_drift", "modal damping changes with the condition (x 0.6 / x 1.5: temperature, "
        "preload) besides 0.2 % shifts",
        [(196.0, 0.010, 0.0030, 25.0, 25.0), (214.0, 0.010, 0.0030, -60.0, -60.0)],
        {"x_far": {**_X, "freq_scale": (0.998, 1.0015), "zeta_scale": 0.6},
         "corner": {**_C, "freq_scale": (1.002, 0.998), "zeta_scale": 1.5}}),
    _variant(
        "non_collocated", "non-collocated modes: input shapes 90-100 deg from the output shapes, "
        "a negative diagonal residue per mode (opposite phase at resonance)",
        [(196.0, 0.012, 0.0030, 25.0, 115.0), (214.0, 0.010, 0.0030, -60.0, 40.0)],
        {"x_far": {**_X, "b_rotation": (1.0, -1.0)}, "corner": {**_C, "b_rotation": (-1.0, 1.0)}}),
    ZooVariant(
        name="noisy", description="the default stage with 5 x the measurement noise (10 nm) and "
        "force disturbance (0.1 N)",
        stage=WAFER_STAGE, conditions=("nominal", "x_far", "corner"), order=8,
        noise=NoiseConfig(measurement_std=1e-8, disturbance_std=0.1)),
    _variant(
        "no_high_modes", "the default modes near 200 Hz and nothing above: order 8 contains the "
        "truth",
        _WAFER_MODELLED, {"x_far": _X, "corner": _C}, high=()),
)


# ---------------------------------------------------------------------------------------
# n-axis plants at any sample time, given by their matrices
# ---------------------------------------------------------------------------------------

#: One flexible mode of an ``n``-axis plant: ``(f [Hz], zeta, c, b)``, residue ``c b^T`` [1/kg].
AxisModeRow = tuple[float, float, Sequence[float], Sequence[float]]


def modal_matrix_stage(
    name: str,
    axes: Sequence[str],
    inverse_mass: Sequence[Sequence[float]],
    modes: Sequence[AxisModeRow],
    conditions: Mapping[str, Mapping[str, object]],
    *,
    sample_time: float,
    delay_samples: int = 1,
    description: str = "",
    noise: NoiseConfig | None = None,
) -> StateSpaceStage:
    """An ``n``-axis modal plant as a :class:`~sim_plant.model.StateSpaceStage`.

    Per condition the continuous model ``P(s) = Minv / s^2 + sum_i c_i b_i^T / (s^2 + 2
    zeta_i w_i s + w_i^2)`` (:func:`~sim_plant.model.modal_continuous`, states scaled by
    the nominal frequencies so all conditions share them) is discretised with a
    zero-order hold at ``sample_time`` and put behind ``delay_samples`` samples of input
    delay (:func:`~sim_plant.model.with_input_delay`): the construction of the default
    stage, for any ``n`` and any sample time.

    Parameters
    ----------
    name : str
        Name of the plant.
    axes : sequence of str
        Axis names (``n`` of them).
    inverse_mass : n x n array_like
        Rigid-body inverse mass ``Minv`` [1/kg] at the nominal condition (symmetric
        positive definite).
    modes : sequence of (f, zeta, c, b)
        Nominal flexible modes: frequency [Hz] below Nyquist, damping in (0, 1), output and
        input shapes (``n`` entries each).
    conditions : mapping of str to mapping
        Per further condition: ``freq_scale`` and ``zeta_scale`` (one number or one per
        mode, default 1) and ``inverse_mass`` (n x n, default the nominal one). A
        ``"nominal"`` condition is added in front.
    sample_time : float
        Sample time [s].
    delay_samples : int
        Input delay [samples] (1: ``C B = 0``, the rig's pipeline applies).
    description : str
        Text stored with the plant.
    noise : NoiseConfig or None
        The plant's noise levels.

    Returns
    -------
    StateSpaceStage
        ``2 n + 2 m + n delay_samples`` states.

    Raises
    ------
    PlantError
        If a table has the wrong size or a value is out of range.

    """
    where = f"modal_matrix_stage {name!r}"
    n = len(check_axes(axes, where))
    minv0 = np.asarray(inverse_mass, dtype=float)
    nyquist = 0.5 / check_sample_time(sample_time, where)
    for f, zeta, c, b in modes:
        if not (0 < f < nyquist and 0 < zeta < 1 and len(c) == n and len(b) == n):
            raise PlantError(f"{where}: mode ({f}, {zeta}, ...) needs 0 < f < {nyquist:g} Hz, "
                             f"0 < zeta < 1 and {n} entries per shape")

    def per_mode(value: object, key: str, cond: str) -> np.ndarray:
        v = np.broadcast_to(np.asarray(value, dtype=float), (len(modes),)) if np.ndim(value) == 0 \
            else np.asarray(value, dtype=float)
        if v.shape != (len(modes),) or not np.all(np.isfinite(v) & (v > 0)):
            raise PlantError(f"{where}: condition {cond!r}: {key} needs {len(modes)} positive values")
        return v

    built = []
    for cname, par in {"nominal": {}, **conditions}.items():
        unknown = set(par) - {"freq_scale", "zeta_scale", "inverse_mass"}
        if unknown:
            raise PlantError(f"{where}: condition {cname!r}: unknown keys {sorted(unknown)}")
        minv = np.asarray(par.get("inverse_mass", minv0), dtype=float)
        if minv.shape != (n, n) or not np.allclose(minv, minv.T) or np.linalg.eigvalsh(minv).min() <= 0:
            raise PlantError(f"{where}: condition {cname!r}: inverse_mass must be a symmetric "
                             f"positive definite {n} x {n} matrix")
        fs = per_mode(par.get("freq_scale", 1.0), "freq_scale", cname)
        zs = per_mode(par.get("zeta_scale", 1.0), "zeta_scale", cname)
        rows = [(2 * np.pi * f, 2 * np.pi * f * fs[i], zeta * zs[i], np.asarray(c, float),
                 np.asarray(b, float)) for i, (f, zeta, c, b) in enumerate(modes)]
        A, B, C = modal_continuous(minv, rows)
        Phi, Gamma = zoh(A, B, sample_time)
        built.append(StateSpaceCondition(cname, *with_input_delay(Phi, Gamma, C, delay_samples)))
    return StateSpaceStage(name=name, axes=tuple(axes), sample_time=sample_time,
                           conditions=tuple(built), noise=noise, description=description)


def _shape(gain: float, direction: Sequence[float]) -> tuple[float, ...]:
    """``sqrt(gain)`` times the unit vector along ``direction``: ``c = b`` gives residue ``gain``."""
    d = np.asarray(direction, dtype=float)
    return tuple(float(v) for v in np.sqrt(gain) * d / np.linalg.norm(d))


#: One axis at 1 kHz: rigid body ``1 / (m s^2)`` with m = 2 kg, two lightly damped
#: collocated modes (120 Hz, zeta 0.01; 310 Hz, zeta 0.008), one sample of input delay;
#: condition ``shifted`` moves them by -1.5 % / +1 % and the mass to 2.1 kg.
SISO_1KHZ: StateSpaceStage = modal_matrix_stage(
    "siso_1khz", ("x",), [[1.0 / 2.0]],
    [(120.0, 0.010, _shape(0.04, [1.0]), _shape(0.04, [1.0])),
     (310.0, 0.008, _shape(0.03, [1.0]), _shape(0.03, [1.0]))],
    {"shifted": {"freq_scale": (0.985, 1.01), "inverse_mass": [[1.0 / 2.1]]}},
    sample_time=1e-3,
    description="one axis at 1 kHz: rigid body 1/(m s^2), m = 2 kg, plus two lightly damped "
                "collocated modes (120 Hz zeta 0.01 residue 0.04 1/kg; 310 Hz zeta 0.008 "
                "residue 0.03 1/kg), ZOH, one sample of input delay. Condition 'shifted': modes "
                "x0.985 / x1.01, m = 2.1 kg. Built by sim_plant.zoo.SISO_1KHZ.",
    noise=NoiseConfig(measurement_std=2e-9, disturbance_std=0.02),
)

_M3 = (8.0, 10.0, 12.0)  # moving mass per axis [kg] of THREE_AXIS_10KHZ
_K3 = 0.02 / 10.0  # rigid-body inverse-mass coupling between neighbouring axes [1/kg]


def _minv3(coupling_scale: float) -> list[list[float]]:
    k = _K3 * coupling_scale
    return [[1.0 / _M3[0], k, 0.0], [k, 1.0 / _M3[1], k], [0.0, k, 1.0 / _M3[2]]]


#: Three coupled axes at 10 kHz: rigid body per axis (8 / 10 / 12 kg, neighbour coupling
#: 2 % of the mean inverse mass), four flexible modes coupling the axes (650, 820, 1600,
#: 3100 Hz), one sample of input delay; condition ``shifted`` moves the modes by 1-2 % and
#: doubles the coupling.
THREE_AXIS_10KHZ: StateSpaceStage = modal_matrix_stage(
    "three_axis_10khz", ("x", "y", "z"), _minv3(1.0),
    [(650.0, 0.010, _shape(0.008, [1.0, 0.6, 0.2]), _shape(0.008, [1.0, 0.6, 0.2])),
     (820.0, 0.012, _shape(0.006, [-0.3, 1.0, 0.5]), _shape(0.006, [-0.3, 1.0, 0.5])),
     (1600.0, 0.020, _shape(0.006, [0.4, -0.5, 1.0]), _shape(0.006, [0.4, -0.5, 1.0])),
     (3100.0, 0.020, _shape(0.005, [1.0, 1.0, -1.0]), _shape(0.005, [1.0, 1.0, -1.0]))],
    {"shifted": {"freq_scale": (0.985, 1.012, 0.98, 1.02), "inverse_mass": _minv3(2.0)}},
    sample_time=1e-4,
    description="three coupled axes x, y, z at 10 kHz: rigid body per axis (8 / 10 / 12 kg, "
                "neighbour coupling 0.002 1/kg), collocated flexible modes at 650 Hz (zeta 0.01), "
                "820 Hz (0.012), 1600 Hz (0.02), 3100 Hz (0.02) coupling the axes, ZOH, one "
                "sample of input delay. Condition 'shifted': modes x0.985 / x1.012 / x0.98 / "
                "x1.02, coupling doubled. Built by sim_plant.zoo.THREE_AXIS_10KHZ.",
    noise=NoiseConfig(measurement_std=2e-9, disturbance_std=0.02),
)

#: The example plants shipped as files in ``examples/plants/`` (name -> plant).
EXAMPLE_PLANTS: dict[str, StateSpaceStage] = {p.name: p for p in (SISO_1KHZ, THREE_AXIS_10KHZ)}
