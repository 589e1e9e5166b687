"""The true system: a simulated two-axis wafer stage sampled at 2.5 kHz.

This module is the only holder of the truth (BRIEF section 5). Nothing in
``rcrid_nodes`` imports it; tests and benchmarks may, to compare estimates with it.

Model
-----
Continuous-time modal model from force ``u = [u_x, u_y]`` (N) to position
``y = [y_x, y_y]`` (m)::

    P(s) = Minv / s^2 + sum_i  c_i b_i^T / (s^2 + 2 zeta_i w_i s + w_i^2)

discretised with a zero-order hold at ``Ts = 0.4 ms``, followed by one sample of
computational delay on the input (``u`` reaches the amplifier one sample after it
was computed). Every flexible mode is rank one (output shape ``c_i``, input shape
``b_i``), so the McMillan degree is exactly the number of states.

Mode table (nominal condition; ``g`` is the residue gain ``|c_i| |b_i|`` in 1/kg,
the angles give the directions of ``c_i`` and ``b_i`` in the x-y plane)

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
:data:`_CONDITION_PARAMETERS` for the exact numbers.

State coordinates (identical for every condition, so a condition switch keeps the
state vector): ``x = 1e3 * [p_x, p_y, v_x / w_r, v_y / w_r, q_1, q_1' / w_1, ...,
q_7, q_7' / w_7]`` followed by the two delay states ``u[k-1]`` (N). ``p`` and ``v``
are rigid-body position and velocity (``w_r = 2 pi 40 rad/s``), ``q_i`` the modal
displacements with ``w_i`` the *nominal* mode frequency. The factor 1e3 (states in
mm) balances ``B`` and ``C`` so that no matrix entry is of order 1e-10; inputs and
outputs stay in N and m. Order: 4 rigid + 14 flexible + 2 delay = 20.

Noise (:class:`NoiseConfig`): white Gaussian measurement noise on each ``y``
channel and white Gaussian input disturbance added to each force channel, drawn in
fixed blocks from ``np.random.default_rng([seed, block])`` so any random access
pattern gives identical numbers.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import control
import numpy as np
import scipy.linalg

#: Sample time [s] (fs = 2.5 kHz).
SAMPLE_TIME: float = 4e-4

#: Named operating conditions (stage positions).
CONDITIONS: tuple[str, ...] = ("nominal", "x_far", "y_far", "corner")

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
                raise ValueError(f"NoiseConfig.{name} must be finite and >= 0, got {value!r}")
        if int(self.seed) != self.seed or self.seed < 0:
            raise ValueError(f"NoiseConfig.seed must be a non-negative integer, got {self.seed!r}")


def _check_condition(condition: str) -> None:
    if condition not in CONDITIONS:
        raise ValueError(f"unknown operating condition {condition!r}; known: {CONDITIONS}")


def _unit(angle_deg: float) -> np.ndarray:
    a = np.deg2rad(angle_deg)
    return np.array([np.cos(a), np.sin(a)])


def continuous_plant(condition: str = "nominal") -> control.StateSpace:
    """Continuous-time modal model of the stage (without ZOH and delay).

    Parameters
    ----------
    condition : str
        Operating condition, one of :data:`CONDITIONS`.

    Returns
    -------
    control.StateSpace
        18-state continuous model, input force [N], output position [m], states as in
        the module docstring (without the delay states).

    Raises
    ------
    ValueError
        If ``condition`` is unknown.

    """
    _check_condition(condition)
    par = _CONDITION_PARAMETERS[condition]
    n_modes = len(_MODES)
    n = 4 + 2 * n_modes
    A = np.zeros((n, n))
    B = np.zeros((n, 2))
    C = np.zeros((2, n))
    # Rigid body in physical coordinates: p' = w_r (v / w_r), (v / w_r)' = Minv u / w_r.
    k = _COUPLING * float(par["coupling_scale"])
    Minv = np.array([[1.0 / _MASS[0], k], [k, 1.0 / _MASS[1]]])
    A[0:2, 2:4] = _W_RIGID * np.eye(2)
    B[2:4, :] = Minv / _W_RIGID
    C[:, 0:2] = np.eye(2)
    for i, (f0, zeta, gain, c_ang, b_ang) in enumerate(_MODES):
        wr = 2 * np.pi * f0  # nominal frequency fixes the state scaling
        w = wr * float(par["freq_scale"][i])
        j = 4 + 2 * i
        # q' = wr (q' / wr);  (q' / wr)' = (-w^2 q - 2 zeta w q' + b^T u) / wr
        A[j, j + 1] = wr
        A[j + 1, j] = -(w**2) / wr
        A[j + 1, j + 1] = -2 * zeta * w
        g = np.sqrt(gain)
        B[j + 1, :] = g * _unit(b_ang + float(par["b_rotation"][i])) / wr
        C[:, j] = g * _unit(c_ang)
    s = _STATE_SCALE
    return control.ss(A, B * s, C / s, np.zeros((2, 2)))


def true_plant(condition: str = "nominal") -> control.StateSpace:
    """Discrete-time true plant at ``SAMPLE_TIME``: ZOH model plus one-sample input delay.

    Parameters
    ----------
    condition : str
        Operating condition, one of :data:`CONDITIONS`.

    Returns
    -------
    control.StateSpace
        20-state discrete system (``dt = SAMPLE_TIME``), 2 inputs (force [N]),
        2 outputs (position [m]), ``D = 0``. All conditions share the state
        coordinates.

    Raises
    ------
    ValueError
        If ``condition`` is unknown.

    Examples
    --------
    >>> P = true_plant("nominal")
    >>> P.nstates, P.dt
    (20, 0.0004)

    """
    pc = continuous_plant(condition)
    n = pc.nstates
    # Exact ZOH through the matrix exponential of [[A, B], [0, 0]].
    M = np.zeros((n + 2, n + 2))
    M[:n, :n] = pc.A
    M[:n, n:] = pc.B
    E = scipy.linalg.expm(M * SAMPLE_TIME)
    Phi, Gamma = E[:n, :n], E[:n, n:]
    # Computational delay: the force computed at k acts from k+1 on (states u[k-1]).
    Ad = np.zeros((n + 2, n + 2))
    Ad[:n, :n] = Phi
    Ad[:n, n:] = Gamma
    Bd = np.zeros((n + 2, 2))
    Bd[n:, :] = np.eye(2)
    Cd = np.zeros((2, n + 2))
    Cd[:, :n] = pc.C
    return control.ss(Ad, Bd, Cd, np.zeros((2, 2)), SAMPLE_TIME)


def true_plant_frf(f_hz: np.ndarray, condition: str = "nominal") -> np.ndarray:
    """Frequency response of :func:`true_plant` at ``z = exp(j 2 pi f Ts)``.

    Parameters
    ----------
    f_hz : array_like
        Frequencies in Hz (``0 < f < 1250``; ``f = 0`` is a pole).
    condition : str
        Operating condition, one of :data:`CONDITIONS`.

    Returns
    -------
    numpy.ndarray
        Complex array of shape ``(nf, 2, 2)``.

    Raises
    ------
    ValueError
        If ``condition`` is unknown or a frequency is not in ``(0, fs/2]``.

    """
    f = np.atleast_1d(np.asarray(f_hz, dtype=float))
    if np.any(~np.isfinite(f)) or np.any(f <= 0) or np.any(f > 0.5 / SAMPLE_TIME):
        raise ValueError("true_plant_frf: frequencies must lie in (0, 1250] Hz")
    P = true_plant(condition)
    z = np.exp(2j * np.pi * f * SAMPLE_TIME)
    n = P.nstates
    X = np.linalg.solve(z[:, None, None] * np.eye(n) - P.A, np.broadcast_to(P.B, (f.size, n, 2)))
    return P.C @ X + P.D


class NoiseSource:
    """Deterministic, randomly accessible noise streams.

    Sample ``k`` has the row ``[ny_x, ny_y, d_x, d_y]``: measurement noise [m] and
    input disturbance [N]. Block ``b`` holds samples ``b * NOISE_BLOCK`` to
    ``(b + 1) * NOISE_BLOCK - 1`` and is drawn from ``np.random.default_rng([seed, b])``
    as a standard normal ``(NOISE_BLOCK, 4)`` array scaled per column, so every
    access pattern returns identical numbers.

    Parameters
    ----------
    noise : NoiseConfig
        Levels and seed.

    """

    def __init__(self, noise: NoiseConfig = NoiseConfig()) -> None:
        self.noise = noise
        self._scale = np.array(
            [noise.measurement_std, noise.measurement_std, noise.disturbance_std,
             noise.disturbance_std]
        )
        self._cache: dict[int, np.ndarray] = {}

    def _block(self, b: int) -> np.ndarray:
        blk = self._cache.get(b)
        if blk is None:
            rng = np.random.default_rng([int(self.noise.seed), int(b)])
            blk = rng.standard_normal((NOISE_BLOCK, 4)) * self._scale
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
            Array of shape ``(count, 4)``: ``[ny_x, ny_y, d_x, d_y]``.

        Raises
        ------
        ValueError
            If ``k0`` or ``count`` is negative.

        """
        k0, count = int(k0), int(count)
        if k0 < 0 or count < 0:
            raise ValueError(f"NoiseSource.values: need k0 >= 0 and count >= 0, got {k0}, {count}")
        out = np.empty((count, 4))
        k, done = k0, 0
        while done < count:
            b, off = divmod(k, NOISE_BLOCK)
            take = min(NOISE_BLOCK - off, count - done)
            out[done:done + take] = self._block(b)[off:off + take]
            done += take
            k += take
        return out

    def row(self, k: int) -> np.ndarray:
        """Noise row of sample ``k`` (shape ``(4,)``), fast path for per-sample use."""
        b, off = divmod(int(k), NOISE_BLOCK)
        return self._block(b)[off]


def _check_schedule(schedule: Sequence[tuple[int, str]]) -> list[tuple[int, str]]:
    sched = [(int(k), str(c)) for k, c in schedule]
    if not sched or sched[0][0] != 0:
        raise ValueError("schedule must start at sample 0, e.g. ((0, 'nominal'),)")
    for (k_prev, _), (k_next, _) in zip(sched, sched[1:], strict=False):
        if k_next <= k_prev:
            raise ValueError(f"schedule start samples must increase strictly, got {k_prev}, {k_next}")
    for _, c in sched:
        _check_condition(c)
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
        Noise levels and seed.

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
    ) -> None:
        self._schedule = _check_schedule(schedule)
        self._systems = {c: true_plant(c) for _, c in self._schedule}
        self._noise = NoiseSource(noise)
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
        """Measured position ``y[k]`` [m], shape ``(2,)``."""
        return self._C @ self.x + self._noise.row(self.k)[:2]

    def step(self, u: np.ndarray) -> None:
        """Apply the force ``u[k]`` [N] and advance to sample ``k + 1``.

        Parameters
        ----------
        u : array_like
            Force of sample ``k``, shape ``(2,)``.

        Raises
        ------
        ValueError
            If ``u`` does not have two finite entries.

        """
        u = np.asarray(u, dtype=float).reshape(-1)
        if u.shape != (2,) or not np.all(np.isfinite(u)):
            raise ValueError(f"PlantSimulator.step: u[{self.k}] must be 2 finite forces, got {u}")
        d = self._noise.row(self.k)[2:]
        self.x = self._A @ self.x + self._B @ (u + d)
        self.k += 1
        nxt = self._starts.get(self.k)
        if nxt is not None:
            self._set_condition(nxt)


def _closed_loop(plant: control.StateSpace, controller: control.StateSpace) -> control.StateSpace:
    """Closed loop from ``[r2, r1, d, ny]`` (8) to ``[y, u]`` (4), plant states first."""
    n = plant.nstates
    p_aug = control.ss(plant.A, np.hstack([plant.B, plant.B]), plant.C, np.zeros((2, 4)),
                       plant.dt, inputs=["u[0]", "u[1]", "d[0]", "d[1]"], outputs=["yc[0]", "yc[1]"],
                       states=[f"p{i}" for i in range(n)], name="plant")
    ctrl = control.ss(controller.A, controller.B, controller.C, controller.D, plant.dt,
                      inputs=["e[0]", "e[1]"], outputs=["v[0]", "v[1]"], name="ctrl")
    y_sum = control.summing_junction(["yc", "n"], "y", dimension=2, dt=plant.dt, name="ysum")
    e_sum = control.summing_junction(["r2", "-y"], "e", dimension=2, dt=plant.dt, name="esum")
    u_sum = control.summing_junction(["r1", "v"], "u", dimension=2, dt=plant.dt, name="usum")
    return control.interconnect(
        [p_aug, ctrl, y_sum, e_sum, u_sum],
        inplist=["r2[0]", "r2[1]", "r1[0]", "r1[1]", "d[0]", "d[1]", "n[0]", "n[1]"],
        outlist=["y[0]", "y[1]", "u[0]", "u[1]"],
        dt=plant.dt,
    )


def simulate_closed_loop(
    controller: control.StateSpace,
    r: np.ndarray,
    schedule: Sequence[tuple[int, str]] = ((0, "nominal"),),
    noise: NoiseConfig = NoiseConfig(),
) -> dict[str, np.ndarray]:
    """Offline closed-loop simulation ``u = r1 + C (r2 - y)``, ``y = P (u + d) + ny``.

    Independent of :class:`PlantSimulator`: the closed-loop interconnection is built with
    ``control.interconnect`` and simulated with ``control.forced_response`` piecewise per
    schedule segment, carrying the state across condition switches.

    Parameters
    ----------
    controller : control.StateSpace
        Discrete feedback controller (``dt = SAMPLE_TIME``), input ``e = r2 - y`` (2),
        output the feedback force (2).
    r : numpy.ndarray
        References, shape ``(N, 4)``, columns ``[r2_x, r2_y, r1_x, r1_y]``.
    schedule : sequence of (int, str)
        ``(start_sample, condition)`` pairs as for :class:`PlantSimulator`.
    noise : NoiseConfig
        Noise levels and seed (same streams as :class:`PlantSimulator`).

    Returns
    -------
    dict of str to numpy.ndarray
        ``{"y": (N, 2), "u": (N, 2)}``; ``u`` is the commanded force before the
        disturbance is added.

    Raises
    ------
    ValueError
        If ``r`` has the wrong shape or the controller is not a 2x2 system at
        ``SAMPLE_TIME``.

    """
    r = np.asarray(r, dtype=float)
    if r.ndim != 2 or r.shape[1] != 4:
        raise ValueError(f"simulate_closed_loop: r must have shape (N, 4), got {r.shape}")
    if controller.ninputs != 2 or controller.noutputs != 2:
        raise ValueError("simulate_closed_loop: controller must be 2x2")
    if not control.isdtime(controller, strict=True) or not np.isclose(controller.dt, SAMPLE_TIME):
        raise ValueError(f"simulate_closed_loop: controller dt must be {SAMPLE_TIME}")
    sched = _check_schedule(schedule)
    n_total = r.shape[0]
    nz = NoiseSource(noise).values(0, n_total)
    # Closed-loop inputs [r2, r1, d, ny]
    w = np.hstack([r, nz[:, 2:], nz[:, :2]])
    y = np.empty((n_total, 2))
    u = np.empty((n_total, 2))
    x0 = None
    bounds = [k for k, _ in sched if k < n_total] + [n_total]
    for (k0, cond), k1 in zip(sched, bounds[1:], strict=False):
        cl = _closed_loop(true_plant(cond), controller)
        if x0 is None:
            x0 = np.zeros(cl.nstates)
        # One extra input sample so the state at k1 (which does not depend on w[k1]) comes out.
        k_end = min(k1 + 1, n_total)
        seg = w[k0:k_end]
        if k_end == k1:  # last segment: pad with zeros, the padded output is discarded
            seg = np.vstack([seg, np.zeros((1, 8))])
        t = np.arange(seg.shape[0]) * SAMPLE_TIME
        resp = control.forced_response(cl, T=t, U=seg.T, X0=x0, return_x=True)
        out = np.asarray(resp.outputs).T
        y[k0:k1] = out[: k1 - k0, :2]
        u[k0:k1] = out[: k1 - k0, 2:]
        x0 = np.asarray(resp.states)[:, k1 - k0]
    return {"y": y, "u": u}
