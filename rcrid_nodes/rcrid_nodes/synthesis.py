"""Robust controller synthesis on the identified dual-Youla set: certificates and D-K iteration.

The set (13) is ``P(Du) = (N^ + Dc Du)(D^ - Nc Du)^-1``, ``||Du||_inf <= gamma``, with
``{Nc, Dc}`` the (Wu, Wy)-normalized RCF of Cexp (14). For *any* controller ``C`` the
weighted closed loop ``W T(P(Du), C) V`` of (1), (2) is the upper LFT ``Fu(H, Du)`` with
(docs/synthesis.md derives it)::

    Lambda = D^ + C N^,   E = C Dc - Nc,
    H11 = -Lambda^-1 E,                     H12 = Lambda^-1 [C V2, V1],
    H21 = W ([Dc; -Nc] - [N^; D^] Lambda^-1 E),
    H22 = W T(P^, C) V.

For ``C = Cexp`` the block ``E`` vanishes and ``H`` is the LFT of (16)
(:func:`rcrid_nodes.performance.performance_lft`). The robust-control-relevant criterion
``J_WC(P, C) = sup_Du J(P(Du), C)`` (control problem (6)) is, per frequency, the maximum
gain of ``Fu(H, Du)`` over the ball: a mu problem with two full complex blocks (``Du`` and
the performance block), computed by :func:`rcrid_nodes.gain_bounds.sup_gain`.

- :func:`certify` gives nominal stability, robust stability over the whole set (small
  gain: ``gamma ||H11||_inf < 1``, the norm enclosed over the whole unit circle by
  :func:`rcrid_nodes.performance.hinf_bound`) and ``J_WC`` with mu upper and lower bounds.
- :func:`synthesize` runs Doyle's D-K iteration on the generalized plant
  :func:`generalized_plant` (inputs ``[p; d; u_c]``, outputs ``[q; z; e]``): H-infinity
  synthesis for fixed D-scales through the bilinear transform ``s = (z - 1)/(z + 1)``
  (which keeps H-infinity norms), D-scales from rcrid's mu upper bound fitted by stable
  minimum-phase filters, repeated while ``J_WC`` falls; then balanced truncation.
"""

from __future__ import annotations

import json
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Any

import control
import numpy as np
import scipy.linalg
import scipy.optimize

from rcrid_nodes.errors import RcridError
from rcrid_nodes.gain_bounds import sup_gain
from rcrid_nodes.lti import check_same_sample_time, freqresp
from rcrid_nodes.model_set import LFT, _check_gamma
from rcrid_nodes.mu import mu_upper, sigma_max
from rcrid_nodes.performance import default_grid, hinf_bound, peak_search

__all__ = [
    "Certificate",
    "DScale",
    "HinfProblem",
    "NotCertifiedError",
    "SynthesisError",
    "SynthesisFailedError",
    "SynthesisInputError",
    "SynthesisProblem",
    "SynthesisResult",
    "balanced_truncation",
    "bilinear_c2d",
    "bilinear_d2c",
    "certify",
    "fit_dscale",
    "generalized_plant",
    "hinf_problem",
    "hinf_enclosure",
    "j_wc",
    "lower_lft",
    "save_synthesis",
    "synthesize",
    "uncertain_closed_loop",
]

#: Lines of the base grid of the certificates (as :func:`rcrid_nodes.performance.default_grid`).
CERTIFY_LINES = 2000
#: Lines of the base grid used inside the D-K iteration (the certificate is recomputed).
ITERATION_LINES = 400
#: Relative J_WC increase that a reduced-order controller may cost.
REDUCTION_RTOL = 0.01
#: Order of the D-scale filters (real poles and zeros in the bilinear plane).
DSCALE_ORDER = 2
#: The H-infinity controller is the central one this much (relative) above the optimal level.
SUBOPTIMAL = 0.02
#: Relative fall of J_WC below which the iteration stops.
STOP_RTOL = 2e-3


class SynthesisError(RcridError):
    """Base class of the synthesis errors."""


class SynthesisInputError(SynthesisError):
    """A results folder or problem cannot be used (missing models, weights that do not fit)."""


class SynthesisFailedError(SynthesisError):
    """The H-infinity step found no stabilizing controller for the scaled plant."""


class NotCertifiedError(SynthesisError):
    """The synthesized controller is not certified robustly stable or is no better than Cexp."""


# --- the problem ----------------------------------------------------------------------

def _mats(sys: control.StateSpace) -> tuple[np.ndarray, ...]:
    return tuple(np.asarray(getattr(sys, k), dtype=float) for k in "ABCD")


@dataclass(frozen=True)
class SynthesisProblem:
    """The identified model set (13) and the criterion (1) it was identified for.

    Attributes
    ----------
    N_hat, D_hat : control.StateSpace
        Coprime factors of the nominal model (12), sharing their realization.
    Nc, Dc : control.StateSpace
        (Wu, Wy)-normalized RCF of Cexp (14).
    C_exp : control.StateSpace
        The experimental controller.
    weights : rcrid_nodes.weights.Weights
        ``Wy, Wu, V2, V1`` of the criterion.
    gamma : float
        ``||Du||_inf <= gamma``.
    dt : float
        Sample time [s].
    source : str
        Where the set came from (a results folder).
    P_model : control.StateSpace, optional
        The nominal model ``P^`` as stored (minimal); default: formed from the factors.
    """

    N_hat: control.StateSpace
    D_hat: control.StateSpace
    Nc: control.StateSpace
    Dc: control.StateSpace
    C_exp: control.StateSpace
    weights: Any
    gamma: float
    dt: float
    source: str = ""
    P_model: control.StateSpace | None = None

    def __post_init__(self) -> None:
        _check_gamma(self.gamma)
        for name in ("N_hat", "D_hat", "Nc", "Dc", "C_exp"):
            sys = getattr(self, name)
            if not isinstance(sys, control.StateSpace):
                raise SynthesisInputError(f"synthesis: {name} must be a control.StateSpace, "
                                          f"got {type(sys).__name__}")
            check_same_sample_time(float(sys.dt), f"synthesis: {name}", self.dt, "the problem")
        check_same_sample_time(self.weights.dt, "synthesis: the weights", self.dt, "the problem")
        An, Bn, _, _ = _mats(self.N_hat)
        Ad, Bd, _, _ = _mats(self.D_hat)
        if An.shape != Ad.shape or not (np.array_equal(An, Ad) and np.array_equal(Bn, Bd)):
            raise SynthesisInputError("synthesis: N_hat and D_hat must share their realization "
                                      "(A, B), as rcrid_nodes.factorizations.control_relevant_rcf "
                                      "returns them")

    @property
    def n_axes(self) -> int:
        """Number of axes ``n`` (every block ``n x n``)."""
        return int(self.C_exp.ninputs)

    @classmethod
    def from_results(cls, results_dir: str | Path, weights_file: str | Path | None = None
                     ) -> SynthesisProblem:
        """The problem of a results folder (``rcrid analyze`` output).

        ``results.npz`` holds ``N_hat``, ``D_hat``, ``Nc``, ``Dc``, ``Cexp`` as state-space
        arrays; ``gamma`` and the sample time are in the summary; the weights are those of
        the pipeline configuration (``config.weights_file``, else the defaults), checked
        against the stored factors: ``[Wu Nc; Wy Dc]`` must be inner (14).

        Parameters
        ----------
        results_dir : str or pathlib.Path
            Results folder.
        weights_file : str or pathlib.Path, optional
            Weights YAML overriding the one named in the summary (e.g. when the folder was
            moved and the path was relative).

        Raises
        ------
        SynthesisInputError
            Not a results folder, a model missing, or weights that do not fit the factors.
        """
        from rcrid_nodes.results import Results, ResultsFormatError
        from rcrid_nodes.weights import Weights, default_weights

        d = Path(results_dir)
        try:
            res = Results.load(d)
            models = {n: res.model(n) for n in ("N_hat", "D_hat", "Nc", "Dc", "Cexp", "P_hat")}
            gamma = float(res.summary["gamma"])
            dt = float(res.summary["sample_time"])
        except (FileNotFoundError, ResultsFormatError, KeyError, OSError) as exc:
            raise SynthesisInputError(f"synthesis: {d} is not a usable results folder: {exc}"
                                      ) from None
        n = models["Cexp"].ninputs
        wf = weights_file or (res.summary.get("config") or {}).get("weights_file")
        if wf:
            p = Path(wf)
            if not p.is_absolute() and not p.is_file() and (d / p).is_file():
                p = d / p
            weights = Weights.from_yaml(p, n_axes=n, sample_time=dt)
        else:
            weights = default_weights(n, dt)
        problem = cls(models["N_hat"], models["D_hat"], models["Nc"], models["Dc"],
                      models["Cexp"], weights, gamma, dt, str(d), models["P_hat"])
        problem.check_weights()
        return problem

    def check_weights(self, rtol: float = 1e-6) -> None:
        """Raise :class:`SynthesisInputError` unless ``[Wu Nc; Wy Dc]`` is inner (14)."""
        f = default_grid(self.dt, 200)
        w = self.weights
        G = np.concatenate([freqresp(w.Wu, f) @ freqresp(self.Nc, f),
                            freqresp(w.Wy, f) @ freqresp(self.Dc, f)], 1)
        s = np.linalg.svd(G, compute_uv=False)
        err = float(np.max(np.abs(s - 1.0)))
        if err > rtol:
            raise SynthesisInputError(
                f"synthesis: the weights do not fit the stored controller factors: "
                f"[Wu Nc; Wy Dc] is not inner (singular values off 1 by {err:.3g}); give the "
                "weights file the identification used")

    @cached_property
    def plant_inverse(self) -> control.StateSpace:
        """``v -> [P^ v; D^^-1 v]`` from the shared realization of ``[N^; D^]``.

        With ``x+ = A x + B xi``, ``y = Cn x + Dn xi``, ``v = Cd x + Dd xi``:
        ``xi = Dd^-1 (v - Cd x)``. Its poles are the zeros of ``D^``: the poles of ``P^``
        (rigid-body poles at ``z = 1`` included) and stable ones; it is unstable, but every
        unstable mode is a mode of ``P^`` seen at ``y`` and driven by ``v``.
        """
        A, B, Cn, Dn = _mats(self.N_hat)
        _, _, Cd, Dd = _mats(self.D_hat)
        Ddi = np.linalg.inv(Dd)
        Ai = A - B @ Ddi @ Cd
        Bi = B @ Ddi
        return control.ss(Ai, Bi, np.vstack([Cn - Dn @ Ddi @ Cd, -Ddi @ Cd]),
                          np.vstack([Dn @ Ddi, Ddi]), self.dt)

    @cached_property
    def P_hat(self) -> control.StateSpace:
        """Nominal model ``P^ = N^ D^^-1`` (:attr:`P_model`, else formed from the factors)."""
        from rcrid_nodes.factorizations import exact_minreal

        if self.P_model is not None:
            return self.P_model
        A, B, C, D = _mats(self.plant_inverse)
        n = self.n_axes
        return exact_minreal(control.ss(A, B, C[:n], D[:n], self.dt))

    def to_dict(self) -> dict:
        """JSON-safe description (sizes, gamma, source)."""
        return {"source": self.source, "gamma": float(self.gamma), "dt": float(self.dt),
                "n_axes": self.n_axes, "nominal_order": int(self.P_hat.nstates),
                "cexp_order": int(self.C_exp.nstates)}


# --- the LFT for any controller --------------------------------------------------------

def _frf(sys, f: np.ndarray) -> np.ndarray:
    return freqresp(sys, f)


def uncertain_closed_loop(problem: SynthesisProblem, C: control.StateSpace,
                          f_hz: np.ndarray) -> LFT:
    """``H`` with ``W T(P(Du), C) V = Fu(H, Du)`` on the lines ``f_hz`` (module docstring).

    Parameters
    ----------
    problem : SynthesisProblem
        The set.
    C : control.StateSpace
        Any controller (input ``e = r2 - y``, output the feedback force).
    f_hz : numpy.ndarray
        Lines [Hz].

    Returns
    -------
    LFT
        Blocks ``(nf, n, n)``, ``(nf, n, 2n)``, ``(nf, 2n, n)``, ``(nf, 2n, 2n)``.
    """
    f = np.atleast_1d(np.asarray(f_hz, float))
    Nh, Dh, Nc, Dc, Cf = (_frf(x, f) for x in (problem.N_hat, problem.D_hat, problem.Nc,
                                                problem.Dc, C))
    w = problem.weights
    Wy, Wu, V2, V1 = (_frf(getattr(w, k), f) for k in ("Wy", "Wu", "V2", "V1"))
    Lam = Dh + Cf @ Nh
    E = Cf @ Dc - Nc
    LiE = np.linalg.solve(Lam, E)
    Li_in = np.linalg.solve(Lam, np.concatenate([Cf @ V2, V1], 2))
    h11 = -LiE
    h21 = np.concatenate([Wy @ (Dc - Nh @ LiE), -(Wu @ (Nc + Dh @ LiE))], 1)
    h22 = np.concatenate([Wy @ Nh @ Li_in, Wu @ Dh @ Li_in], 1)
    return LFT(h11, Li_in, h21, h22, f)


def _blockdiag(*systems: control.StateSpace) -> tuple[np.ndarray, ...]:
    mats = [_mats(s) for s in systems]
    return tuple(scipy.linalg.block_diag(*[m[k] for m in mats]) for k in range(4))


def _interconnect(blocks: list[control.StateSpace], Kx: np.ndarray, Ku: np.ndarray,
                  Lx: np.ndarray, Lu: np.ndarray, dt) -> control.StateSpace:
    """Static interconnection of block-diagonal systems (outputs ``s``, inputs ``r``).

    ``r = Kx s + Ku w`` and ``out = Lx s + Lu w`` for the external input ``w``; the
    feedthrough loop ``I - Kx Ds`` is solved exactly.
    """
    A, B, C, D = _blockdiag(*blocks)
    M = np.linalg.inv(np.eye(Kx.shape[0]) - Kx @ D)  # r = M (Kx C x + Ku w)
    Rx, Rw = M @ Kx @ C, M @ Ku
    Sx, Sw = C + D @ Rx, D @ Rw  # s = Sx x + Sw w
    return control.ss(A + B @ Rx, B @ Rw, Lx @ Sx, Lx @ Sw + Lu, dt)


def generalized_plant(problem: SynthesisProblem) -> control.StateSpace:
    """Generalized plant: inputs ``[p; d2; d1; u_c]``, outputs ``[q; zy; zu; e]``.

    ``Du`` closes ``p = Du q``; ``d = [d2; d1]`` and ``z = [zy; zu]`` are the weighted
    references and outputs of (1); the controller closes ``u_c = C e``. With
    ``u = u_c + V1 d1`` and ``v = u + Nc p``: ``q = D^^-1 v``, ``y = P^ v + Dc p``,
    ``zy = Wy y``, ``zu = Wu u``, ``e = V2 d2 - y``. Then ``Fl(G, C) = H`` of
    :func:`uncertain_closed_loop` (docs/synthesis.md); the unstable modes are those of
    ``P^`` in :attr:`SynthesisProblem.plant_inverse`.
    """
    n = problem.n_axes
    w = problem.weights
    blocks = [problem.plant_inverse, problem.Nc, problem.Dc, w.V1, w.V2, w.Wy, w.Wu]
    # block inputs r: [v, p(Nc), p(Dc), d1, d2, y, u]; outputs s: [y0, xi, ncp, dcp, v1d,
    # v2d, zy, zu]; external w: [p, d2, d1, u_c]
    I, Z = np.eye(n), np.zeros((n, n))
    s_names = ["y0", "xi", "ncp", "dcp", "v1d", "v2d", "zy", "zu"]
    w_names = ["p", "d2", "d1", "uc"]

    def row(s_terms: dict, w_terms: dict) -> tuple[np.ndarray, np.ndarray]:
        rs = np.hstack([s_terms.get(k, Z) for k in s_names])
        rw = np.hstack([w_terms.get(k, Z) for k in w_names])
        return rs, rw

    r_rows = [row({"v1d": I, "ncp": I}, {"uc": I}),  # v = u_c + V1 d1 + Nc p
              row({}, {"p": I}), row({}, {"p": I}), row({}, {"d1": I}), row({}, {"d2": I}),
              row({"y0": I, "dcp": I}, {}),  # y = y0 + Dc p
              row({"v1d": I}, {"uc": I})]  # u = u_c + V1 d1
    o_rows = [row({"xi": I}, {}), row({"zy": I}, {}), row({"zu": I}, {}),
              row({"v2d": I, "y0": -I, "dcp": -I}, {})]
    Kx, Ku = np.vstack([r[0] for r in r_rows]), np.vstack([r[1] for r in r_rows])
    Lx, Lu = np.vstack([r[0] for r in o_rows]), np.vstack([r[1] for r in o_rows])
    return _interconnect(blocks, Kx, Ku, Lx, Lu, problem.dt)


def lower_lft(G: control.StateSpace, K: control.StateSpace, nmeas: int, ncon: int
              ) -> control.StateSpace:
    """``Fl(G, K)``: ``K`` from the last ``nmeas`` outputs to the last ``ncon`` inputs.

    ``u = K y``; the states are ``G``'s, then ``K``'s.
    """
    A, B, C, D = _mats(G)
    Ak, Bk, Ck, Dk = _mats(K)
    nw, nz = B.shape[1] - ncon, C.shape[0] - nmeas
    B1, B2 = B[:, :nw], B[:, nw:]
    C1, C2 = C[:nz], C[nz:]
    D11, D12, D21, D22 = D[:nz, :nw], D[:nz, nw:], D[nz:, :nw], D[nz:, nw:]
    M = np.linalg.inv(np.eye(ncon) - Dk @ D22)  # u = M (Ck xk + Dk (C2 x + D21 w))
    Ux, Uk, Uw = M @ Dk @ C2, M @ Ck, M @ Dk @ D21
    Yx, Yk, Yw = C2 + D22 @ Ux, D22 @ Uk, D21 + D22 @ Uw
    Acl = np.block([[A + B2 @ Ux, B2 @ Uk], [Bk @ Yx, Ak + Bk @ Yk]])
    Bcl = np.vstack([B1 + B2 @ Uw, Bk @ Yw])
    Ccl = np.hstack([C1 + D12 @ Ux, D12 @ Uk])
    Dcl = D11 + D12 @ Uw
    return control.ss(Acl, Bcl, Ccl, Dcl, G.dt)


# --- certificates ---------------------------------------------------------------------

@dataclass(frozen=True)
class Certificate:
    """What a controller is proven to achieve on the set (13).

    Attributes
    ----------
    nominal_stable : bool
        ``C`` internally stabilizes ``P^``.
    spectral_radius : float
        Largest ``|z|`` of the closed-loop poles of ``(P^, C)``.
    robustly_stable : bool
        Nominally stable and ``rs_margin < 1``: ``C`` stabilizes every plant of the set
        (small-gain theorem on ``p = Du q``).
    rs_margin : float
        ``gamma`` times a proven upper bound of ``||H11||_inf`` over the whole unit circle
        (``inf`` when not nominally stable).
    h11_peak_hz : float
        Where ``sigma_max(H11)`` peaks.
    j_wc_upper, j_wc_lower : float
        ``J_WC(P, C)``: largest verified mu upper bound on the refined grid, and the gain
        of a member of the set (the attaining ``Du`` of the mu lower bound).
    j_nominal : float
        ``J(P^, C)`` on the refined grid.
    j_nominal_upper : float
        Proven upper bound of ``J(P^, C)`` over the whole circle.
    f_peak_hz : float
        Where ``J_WC`` peaks.
    grid : str
        How the grid was built.
    order : int
        Controller states.
    """

    nominal_stable: bool
    spectral_radius: float
    robustly_stable: bool
    rs_margin: float
    h11_peak_hz: float
    j_wc_upper: float
    j_wc_lower: float
    j_nominal: float
    j_nominal_upper: float
    f_peak_hz: float
    grid: str
    order: int

    def to_dict(self) -> dict:
        """JSON-safe dictionary (non-finite numbers as strings, see results format)."""
        from rcrid_nodes.results import to_jsonable

        return to_jsonable({k: getattr(self, k) for k in self.__dataclass_fields__})


def _closed_loop_H(problem: SynthesisProblem, C: control.StateSpace) -> control.StateSpace:
    return lower_lft(generalized_plant(problem), C, problem.n_axes, problem.n_axes)


def _wc_fun(problem: SynthesisProblem, C: control.StateSpace, store: dict | None = None
            ) -> Callable[[np.ndarray], np.ndarray]:
    """``f -> J_WC(f)`` (verified mu upper bound per line); stores attained gains."""
    def fun(f: np.ndarray) -> np.ndarray:
        lft = uncertain_closed_loop(problem, C, f)
        sg = sup_gain(lft, problem.gamma)
        if store is not None:
            att = sigma_max(lft.evaluate(sg.du))
            store["lower"] = max(store.get("lower", 0.0), float(np.max(att, initial=0.0)))
        return sg.beta
    return fun


def j_wc(problem: SynthesisProblem, C: control.StateSpace, f_hz: np.ndarray | None = None,
         n_base: int = ITERATION_LINES) -> float:
    """``J_WC(P, C)`` on a refined grid (the upper bound, ``inf`` if not stable)."""
    rho = _spectral_radius(problem, C)
    if not rho < 1.0:
        return float("inf")
    return peak_search(_wc_fun(problem, C), f_hz, n_base=n_base, dt=problem.dt).value


def _spectral_radius(problem: SynthesisProblem, C: control.StateSpace) -> float:
    from rcrid_nodes.factorizations import closed_loop_poles

    poles = closed_loop_poles(problem.P_hat, C)
    return float(np.max(np.abs(poles))) if poles.size else 0.0


def certify(problem: SynthesisProblem, C: control.StateSpace, f_hz: np.ndarray | None = None,
            n_base: int = CERTIFY_LINES) -> Certificate:
    """Certificates of ``C`` on the set: stability, robust stability and ``J_WC`` bounds.

    Parameters
    ----------
    problem : SynthesisProblem
        The set and criterion.
    C : control.StateSpace
        Controller.
    f_hz : numpy.ndarray, optional
        Base grid (default: ``n_base`` log-spaced lines to just below Nyquist), refined
        near the peaks as :func:`rcrid_nodes.performance.worst_case_performance` does.
    n_base : int
        Size of the default base grid.

    Returns
    -------
    Certificate
        Robust stability is guaranteed over the whole circle (``||H11||_inf`` enclosed);
        ``J_WC`` is bounded above on the lines of the refined grid (verified mu) and below
        by a member of the set.
    """
    from rcrid_nodes.errors import DimensionMismatchError

    if C.ninputs != problem.n_axes or C.noutputs != problem.n_axes:
        raise DimensionMismatchError(f"synthesis: controller is {C.noutputs}x{C.ninputs}, the "
                                     f"set has {problem.n_axes} axes")
    check_same_sample_time(float(C.dt), "synthesis: the controller", problem.dt, "the set")
    rho = _spectral_radius(problem, C)
    nominal = bool(rho < 1.0)
    inf = float("inf")
    if not nominal:
        return Certificate(False, rho, False, inf, float("nan"), inf, inf, inf, inf,
                           float("nan"), "not nominally stable", int(C.nstates))
    n = problem.n_axes
    H = _closed_loop_H(problem, C)
    A, B, Cm, D = _mats(H)
    H11 = control.ss(A, B[:, :n], Cm[:n], D[:n, :n], problem.dt)
    H22 = control.ss(A, B[:, n:], Cm[n:], D[n:, n:], problem.dt)
    store: dict = {}
    wc = peak_search(_wc_fun(problem, C, store), f_hz, n_base=n_base, dt=problem.dt)
    nom = peak_search(lambda f: sigma_max(uncertain_closed_loop(problem, C, f).h22), wc.f_hz,
                      rounds=2)
    h11_upper, h11_peak = hinf_enclosure(H11, wc.f_hz)
    h22_upper, _ = hinf_enclosure(H22, nom.f_hz)
    rs = problem.gamma * h11_upper
    return Certificate(
        nominal_stable=True, spectral_radius=rho, robustly_stable=bool(rs < 1.0),
        rs_margin=float(rs), h11_peak_hz=h11_peak, j_wc_upper=float(wc.value),
        j_wc_lower=float(store.get("lower", 0.0)), j_nominal=float(nom.value),
        j_nominal_upper=float(max(h22_upper, nom.value)), f_peak_hz=wc.f_peak_hz,
        grid=wc.grid, order=int(C.nstates))


#: SLICOT AB09AD's note (a SlycotResultWarning) that it lowered the order asked for.
_LOWERED_ORDER = r"\s*The selected order \d+ is greater"


def balanced_truncation(sys: control.StateSpace, order: int | None = None,
                        tail: float = 0.0) -> tuple[control.StateSpace, float, np.ndarray]:
    """Balanced truncation of a stable discrete system (SLICOT ``AB09AD``).

    Parameters
    ----------
    sys : control.StateSpace
        Stable discrete system.
    order : int, optional
        States kept; default: the fewest whose error bound is at most ``tail``.
    tail : float
        Allowed error bound when ``order`` is not given.

    Returns
    -------
    reduced : control.StateSpace
        The truncated system (same ``D``).
    bound : float
        ``2 * sum`` of the discarded Hankel singular values: ``||sys - reduced||_inf``
        is at most this (the discrete-time balanced-truncation bound).
    hsv : numpy.ndarray
        Hankel singular values.
    """
    from slycot import ab09ad

    A, B, C, D = _mats(sys)
    n, m, p = A.shape[0], B.shape[1], C.shape[0]
    if n == 0:
        return sys, 0.0, np.zeros(0)
    with warnings.catch_warnings():  # SLICOT notes that it lowered ``nr`` to the minimal
        # realization's order: the returned ``nr`` (and the zero Hankel values) say so
        warnings.filterwarnings("ignore", message=_LOWERED_ORDER)
        _, _, _, _, hsv = ab09ad("D", "B", "S", n, m, p, A.copy(), B.copy(), C.copy(), nr=n)
    hsv = np.asarray(hsv[:n], float)
    tails = 2.0 * np.concatenate([np.cumsum(hsv[::-1])[::-1], [0.0]])  # tails[k]: drop k..
    if order is None:
        order = int(np.flatnonzero(tails <= tail)[0])
    order = int(min(max(order, 0), n))
    if order == n:
        return sys, 0.0, hsv
    if order == 0:
        return control.ss(np.zeros((0, 0)), np.zeros((0, m)), np.zeros((p, 0)), D, sys.dt), \
            float(tails[0]), hsv
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=_LOWERED_ORDER)
        nr, Ar, Br, Cr, _ = ab09ad("D", "B", "S", n, m, p, A.copy(), B.copy(), C.copy(), nr=order)
    return (control.ss(Ar[:nr, :nr], Br[:nr], Cr[:, :nr], D, sys.dt), float(tails[nr]), hsv)


def bilinear_d2c(sys: control.StateSpace) -> control.StateSpace:
    """Continuous system ``Gc(s) = G((1 + s) / (1 - s))`` (bilinear transform, unit scaling).

    ``s = (z - 1) / (z + 1)`` maps the unit circle onto the imaginary axis
    (``z = exp(j theta)`` to ``s = j tan(theta / 2)``) and the disc onto the left half
    plane, so stability and H-infinity norms are kept exactly. Needs ``A + I`` invertible
    (no pole at ``z = -1``).
    """
    A, B, C, D = _mats(sys)
    n = A.shape[0]
    F = np.linalg.inv(A + np.eye(n)) if n else np.zeros((0, 0))
    r2 = np.sqrt(2.0)
    return control.ss(F @ (A - np.eye(n)), r2 * F @ B, r2 * C @ F, D - C @ F @ B)


def bilinear_c2d(sys: control.StateSpace, dt: float) -> control.StateSpace:
    """Inverse of :func:`bilinear_d2c`: the discrete system at sample time ``dt``."""
    A, B, C, D = _mats(sys)
    n = A.shape[0]
    F = np.linalg.inv(np.eye(n) - A) if n else np.zeros((0, 0))
    r2 = np.sqrt(2.0)
    return control.ss((np.eye(n) + A) @ F, r2 * F @ B, r2 * C @ F, D + C @ F @ B, dt)


def _norm_below(sysc: control.StateSpace, level: float) -> bool:
    """``||Gc||_inf < level`` for a stable continuous system, by the Hamiltonian test.

    ``level`` exceeds ``sigma_max(D)``; the norm reaches ``level`` iff the Hamiltonian of
    ``level^2 I - Gc^~ Gc`` has an eigenvalue on the imaginary axis (Boyd-Balakrishnan):
    a whole-axis statement, not a grid one. Eigenvalues within ``1e-8`` (relative) of the
    axis count as on it.
    """
    A, B, C, D = _mats(sysc)
    n = A.shape[0]
    if n == 0:
        return bool(sigma_max(D[None])[0] < level)
    g2 = level * level
    R = g2 * np.eye(D.shape[1]) - D.T @ D
    if np.min(np.linalg.eigvalsh(R)) <= 0:
        return False
    Ri = np.linalg.inv(R)
    Ah = A + B @ Ri @ D.T @ C
    Hm = np.block([[Ah, B @ Ri @ B.T],
                   [-C.T @ (np.eye(D.shape[0]) + D @ Ri @ D.T) @ C, -Ah.T]])
    lam = np.linalg.eigvals(Hm)
    scale = max(1.0, float(np.max(np.abs(lam))))
    return not bool(np.any(np.abs(lam.real) <= 1e-8 * scale))


def hinf_enclosure(sys: control.StateSpace, f_hz: np.ndarray) -> tuple[float, float]:
    """Upper bound of ``||sys||_inf`` over the whole unit circle, and the peak [Hz].

    Balanced truncation first removes the states that do not matter (``2 sum`` of the
    discarded Hankel singular values at most ``1e-9`` of the largest, plus ``1e-14``; the
    bound is added): the repeated poles of identical axes otherwise make the realization
    defective. The reduced system is enclosed by :func:`rcrid_nodes.performance.hinf_bound`
    (rounding included); where its modal form is too ill-conditioned for a tight enclosure
    (upper above ``1.01`` times lower), the Hamiltonian test of the bilinear transform
    proves ``||.||_inf < 1.001 * peak`` on the whole axis instead.
    """
    _, _, hsv = balanced_truncation(sys, order=sys.nstates)
    allowed = 1e-9 * (float(hsv[0]) if hsv.size else 0.0) + 1e-14
    red, tail, _ = balanced_truncation(sys, tail=allowed)
    try:
        hb = hinf_bound(red, f_hz, max_points=20_000)
        upper, lower, peak = hb.upper, hb.lower, hb.f_peak_hz
    except RcridError:
        vals = sigma_max(freqresp(red, f_hz))
        upper, lower, peak = float("inf"), float(np.max(vals)), float(f_hz[np.argmax(vals)])
    if not upper <= 1.01 * lower:
        level = 1.001 * max(lower, float(sigma_max(np.asarray(red.D, float)[None])[0]),
                            1e-300)
        sysc = bilinear_d2c(red)
        for _ in range(60):
            if _norm_below(sysc, level):
                upper = min(upper, level)
                break
            level *= 1.05
    return float(upper + tail) * (1.0 + 1e-12), peak


# --- D-K iteration --------------------------------------------------------------------

def _omega(f_hz: np.ndarray, dt: float) -> np.ndarray:
    """Bilinear-plane frequency ``tan(pi f dt)`` of the lines ``f_hz``."""
    return np.tan(np.pi * np.asarray(f_hz, float) * dt)


def _siso(zeros: np.ndarray, poles: np.ndarray, gain: float) -> control.StateSpace:
    """Continuous ``gain * prod (s + z_i) / (s + p_i)`` as a state-space system."""
    num = np.atleast_1d(np.poly(-np.asarray(zeros, float))) * gain
    den = np.atleast_1d(np.poly(-np.asarray(poles, float)))
    return control.ss(control.tf(num, den))


@dataclass(frozen=True)
class DScale:
    """A D-scale ``d(s) = k prod (s + z_i)/(s + p_i)`` in the bilinear plane.

    Stable and minimum phase since every ``z_i, p_i > 0``.
    """

    zeros: tuple[float, ...]
    poles: tuple[float, ...]
    gain: float

    @property
    def order(self) -> int:
        """Number of poles."""
        return len(self.poles)

    def magnitude(self, omega: np.ndarray) -> np.ndarray:
        """``|d(j omega)|``."""
        out = np.full(np.shape(omega), abs(self.gain), float)
        for z, p in zip(self.zeros, self.poles, strict=True):
            out *= np.sqrt((omega**2 + z * z) / (omega**2 + p * p))
        return out

    def system(self, inverse: bool = False) -> control.StateSpace:
        """``d`` (or ``1 / d``) as a continuous SISO system."""
        z, p = np.array(self.zeros), np.array(self.poles)
        return _siso(p, z, 1.0 / self.gain) if inverse else _siso(z, p, self.gain)

    def to_dict(self) -> dict:
        """JSON-safe form."""
        return {"zeros": list(self.zeros), "poles": list(self.poles), "gain": self.gain}


def fit_dscale(omega: np.ndarray, target: np.ndarray, weight: np.ndarray, order: int
               ) -> DScale:
    """Stable minimum-phase fit of ``|d(j omega)| ~ target`` in log magnitude (weighted).

    Zeros and poles are parametrized by their logarithms (so they stay positive: stable
    and minimum phase) and fitted by nonlinear least squares from a flat start.
    """
    ok = np.isfinite(target) & (target > 0) & np.isfinite(omega)
    w_, t_, x_ = weight[ok], np.log(target[ok]), omega[ok]
    k0 = float(np.sum(w_ * t_) / np.sum(w_))
    if order == 0 or x_.size < 3 * order + 2:
        return DScale((), (), float(np.exp(k0)))
    anchors = np.geomspace(max(x_.min(), 1e-8), min(x_.max(), 1e3), order + 2)[1:-1]
    x0 = np.concatenate([[k0], np.log(anchors), np.log(anchors) + 1e-3])
    sw = np.sqrt(w_)

    def resid(x: np.ndarray) -> np.ndarray:
        z, p = np.exp(x[1:1 + order]), np.exp(x[1 + order:])
        model = x[0] + 0.5 * np.sum(np.log((x_[:, None] ** 2 + z**2) / (x_[:, None] ** 2 + p**2)),
                                    axis=1)
        return sw * (model - t_)

    lo = np.concatenate([[-np.inf], np.full(2 * order, np.log(1e-9))])
    hi = np.concatenate([[np.inf], np.full(2 * order, np.log(1e4))])
    sol = scipy.optimize.least_squares(resid, np.clip(x0, lo + 1e-9, hi - 1e-9),
                                       bounds=(lo, hi), max_nfev=400)
    x = sol.x
    return DScale(tuple(np.exp(x[1:1 + order])), tuple(np.exp(x[1 + order:])),
                  float(np.exp(x[0])))


@dataclass(frozen=True)
class HinfProblem:
    """A scaled generalized plant ready for continuous H-infinity synthesis.

    Attributes
    ----------
    plant : control.StateSpace
        Continuous plant (inputs ``[p; d; u_c]``, outputs ``[q; z; e']``): the bilinear
        transform of the D-scaled :func:`generalized_plant`, frequency-scaled by ``w0``,
        the measurements ``e' = e / s_e`` in units of their feedthrough from ``d``, the
        realization balanced (SLICOT ``TB01ID``) and ``D22`` set to zero.
    n : int
        Measurements and controls.
    D22 : numpy.ndarray
        The feedthrough removed (handled by the loop shift of :meth:`controller`).
    s_e : float
        Measurement scale.
    w0 : float
        Frequency scale of the bilinear plane.
    dt : float
        Sample time of the discrete controller.
    """

    plant: control.StateSpace
    n: int
    D22: np.ndarray
    s_e: float
    w0: float
    dt: float

    def controller(self, K0: control.StateSpace) -> control.StateSpace:
        """The discrete controller (input ``e``) of a controller ``K0`` designed for :attr:`plant`.

        ``K = (I + K0 D22)^-1 K0`` (loop shift), ``1 / s_e`` on its input, the frequency
        scale undone and the inverse bilinear transform.
        """
        n = self.n
        Ak, Bk, Ck, Dk = _mats(K0)
        M = np.linalg.inv(np.eye(n) + Dk @ self.D22)  # u = (I + K0 D22)^-1 K0 y
        K = control.ss(Ak - Bk @ self.D22 @ M @ Ck, Bk - Bk @ self.D22 @ M @ Dk, M @ Ck, M @ Dk)
        Ak, Bk, Ck, Dk = _mats(K)
        K = control.ss(Ak, Bk / self.s_e, Ck, Dk / self.s_e)
        return bilinear_c2d(_frequency_scale(K, 1.0 / self.w0), self.dt)


def _bilinear_scale(dt: float) -> float:
    """Frequency scale ``w0 = tan(pi 100 Hz dt)``: 100 Hz at ``s = j`` (1 if above Nyquist)."""
    return float(_omega(np.array([100.0]), dt)[0]) if 100.0 < 0.4 / dt else 1.0


def hinf_problem(problem: SynthesisProblem, beta: float, dscale: DScale | None = None,
                 Gc: control.StateSpace | None = None) -> HinfProblem:
    """The H-infinity problem of the K-step for the level ``beta`` and a D-scale.

    Parameters
    ----------
    problem : SynthesisProblem
        The set.
    beta : float
        Performance level: the ``z`` outputs are divided by it.
    dscale : DScale, optional
        D-scale in the bilinear plane at unit frequency scale (default 1).
    Gc : control.StateSpace, optional
        The frequency-scaled bilinear transform of :func:`generalized_plant` (reused
        between iterations).

    Returns
    -------
    HinfProblem
        An H-infinity level below 1 for :attr:`HinfProblem.plant` proves ``J_WC < beta``
        with that controller (``mu(M_beta) < 1`` on the whole axis).
    """
    from slycot import tb01id

    n, dt = problem.n_axes, problem.dt
    w0 = _bilinear_scale(dt)
    if Gc is None:
        Gc = _frequency_scale(bilinear_d2c(generalized_plant(problem)), w0)
    ds = dscale or DScale((), (), 1.0)
    ds = DScale(tuple(z / w0 for z in ds.zeros), tuple(p / w0 for p in ds.poles), ds.gain)
    A, B, C, D = (m.copy() for m in _mats(_scaled_plant(Gc, n, problem.gamma, beta, ds)))
    # measurements in units of their noise feedthrough (e = V2 d2 - y is ~1e-6 m)
    s_e = float(np.linalg.svd(D[-n:, :-n], compute_uv=False)[0])
    C[-n:] /= s_e
    D[-n:] /= s_e
    # state scaling of the system matrix (SLICOT TB01ID): the Riccati solver's rank
    # tests fail on the raw realization (entries from 1e-9 to 1e8)
    _, A, B, C, _ = tb01id(A.shape[0], B.shape[1], C.shape[0], 0.0, A, B, C, job="A")
    D22 = D[-n:, -n:].copy()
    D[-n:, -n:] = 0.0
    return HinfProblem(control.ss(A, B, C, D), n, D22, s_e, w0, dt)


def _hinfsyn(hp: HinfProblem, gamma0: float = 20.0) -> tuple[control.StateSpace, float]:
    """H-infinity synthesis (SLICOT ``SB10AD``): the discrete controller and its level.

    The level is found by bisection from ``gamma0`` (python-control's ``hinfsyn`` also
    scans: minutes) and the central controller taken :data:`SUBOPTIMAL` above it (better
    conditioned than the optimal one).
    """
    from slycot import sb10ad

    A, B, C, D = _mats(hp.plant)
    N, m, p = A.shape[0], B.shape[1], C.shape[0]
    n = hp.n
    try:
        gam = sb10ad(N, m, p, n, n, gamma0, A, B, C, D, job=1, gtol=1e-3)[0]
        gam_sub = float(gam) * (1.0 + SUBOPTIMAL)
        out = sb10ad(N, m, p, n, n, gam_sub, A, B, C, D, job=4)
    except Exception as exc:  # noqa: BLE001 - slycot raises several types
        text = " ".join(str(exc).split())
        raise SynthesisFailedError(f"synthesis: the H-infinity step failed ({type(exc).__name__}"
                                   f": {text[:160]})") from None
    return hp.controller(control.ss(*out[1:5])), gam_sub


def _scaled_plant(Gc: control.StateSpace, n: int, gamma: float, beta: float,
                  dscale: DScale) -> control.StateSpace:
    """The D-K scaling ``diag(d I, I / beta, I) Gc diag(gamma / d I, I, I)``.

    Outputs ``[q; z; e]`` and inputs ``[p; d; u_c]`` of the generalized plant.
    """
    d = dscale.system()
    di = dscale.system(inverse=True)
    left = control.append(*([d] * n), control.ss([], [], [], np.eye(2 * n) / beta),
                          control.ss([], [], [], np.eye(n)))
    right = control.append(*([di * gamma] * n), control.ss([], [], [], np.eye(3 * n)))
    return control.ss(left * Gc * right)


def _frequency_scale(sys: control.StateSpace, w0: float) -> control.StateSpace:
    """``G(s w0)``: the same H-infinity norm, poles divided by ``w0``."""
    A, B, C, D = _mats(sys)
    return control.ss(A / w0, B / np.sqrt(w0), C / np.sqrt(w0), D)


@dataclass(frozen=True)
class SynthesisResult:
    """Outcome of :func:`synthesize`.

    Attributes
    ----------
    controller : control.StateSpace
        ``C_new`` (the reduced controller when the reduction was kept).
    controller_full : control.StateSpace
        The best D-K controller before reduction.
    iterations : list of dict
        Per iteration: ``iteration``, ``j_wc_upper``, ``alpha`` (H-infinity level of the
        scaled problem), ``beta``, ``dscale``, ``order``, ``seconds``, ``message``.
    certificate : Certificate
        Of ``controller``.
    certificate_exp : Certificate
        Of Cexp.
    reduction : dict
        ``full_order``, ``order``, ``j_wc_full``, ``j_wc_reduced``, ``kept``, ``reason``,
        ``hankel_bound``.
    seconds : float
        Wall time.
    problem : dict
        :meth:`SynthesisProblem.to_dict`.
    """

    controller: control.StateSpace
    controller_full: control.StateSpace
    iterations: list
    certificate: Certificate
    certificate_exp: Certificate
    reduction: dict
    seconds: float = 0.0
    problem: dict | None = None

    @property
    def improved(self) -> bool:
        """``C_new`` is certified robustly stable and ``J_WC(C_new) < J_WC(Cexp)``."""
        return bool(self.certificate.robustly_stable
                    and self.certificate.j_wc_upper < self.certificate_exp.j_wc_upper)

    def to_dict(self) -> dict:
        """JSON-safe dictionary (without the controller matrices)."""
        from rcrid_nodes.results import to_jsonable

        return to_jsonable({
            "certificate": self.certificate.to_dict(),
            "certificate_exp": self.certificate_exp.to_dict(),
            "iterations": self.iterations, "reduction": self.reduction,
            "seconds": self.seconds, "problem": self.problem or {},
            "improved": self.improved,
        })


def _dscale_step(problem: SynthesisProblem, K: control.StateSpace, beta: float,
                 f: np.ndarray, order: int) -> tuple[DScale, float]:
    """Mu upper bound of ``M_beta`` for ``K`` on ``f`` and its fitted D-scale."""
    n = problem.n_axes
    lft = uncertain_closed_loop(problem, K, f)
    g = problem.gamma
    M = np.concatenate([np.concatenate([g * lft.h11, g * lft.h12], 2),
                        np.concatenate([lft.h21 / beta, lft.h22 / beta], 2)], 1)
    ub, d = mu_upper(M, [(n, n), (2 * n, 2 * n)])
    target = 1.0 / d[:, 1]  # d multiplies the performance rows: 1/d the uncertainty rows
    weight = (ub / np.max(ub)) ** 4 + 1e-3
    return fit_dscale(_omega(f, problem.dt), target, weight, order), float(np.max(ub))


def synthesize(problem: SynthesisProblem, *, max_iterations: int = 8, order: int | None = None,
               progress: Callable[[int, float, str], None] | None = None,
               dscale_order: int = DSCALE_ORDER) -> SynthesisResult:
    """D-K iteration for ``min_C J_WC(P, C)`` over the set (13), then order reduction.

    Parameters
    ----------
    problem : SynthesisProblem
        The set and the criterion.
    max_iterations : int
        D-K iterations at most (it stops earlier when ``J_WC`` falls by less than
        :data:`STOP_RTOL`).
    order : int, optional
        Order of the reduced controller; default: the smallest order whose ``J_WC`` is
        within :data:`REDUCTION_RTOL` of the full controller's.
    progress : callable, optional
        ``progress(iteration, j_wc_upper, message)`` after each iteration.
    dscale_order : int
        Order of the D-scale filters.

    Returns
    -------
    SynthesisResult
        The best controller found (Cexp itself when nothing better was found), with
        certificates.

    Raises
    ------
    SynthesisFailedError
        Every H-infinity step failed.

    Notes
    -----
    K-step: for the D-scale ``d`` and the level ``beta`` (the best ``J_WC`` so far),
    ``min_K || diag(d, I / beta) Fl(G, K) diag(gamma / d, I) ||_inf`` on the bilinear
    transform of :func:`generalized_plant` (``control.hinfsyn``); an H-infinity level
    below 1 proves ``mu(M_beta) < 1`` on the whole axis, i.e. ``J_WC < beta``. D-step: the
    mu upper bound of ``M_beta`` (:func:`rcrid_nodes.mu.mu_upper`, exact for the two full
    blocks) gives the optimal scale per line, fitted by :func:`fit_dscale`.
    """
    t0 = time.perf_counter()
    if not (isinstance(max_iterations, int) and max_iterations >= 1):
        raise SynthesisInputError(f"synthesis: max_iterations must be a positive integer, got "
                                  f"{max_iterations!r}")
    dt = problem.dt
    f = default_grid(dt, ITERATION_LINES)
    G = generalized_plant(problem)
    Gc = _frequency_scale(bilinear_d2c(G), _bilinear_scale(dt))
    cexp_wc = j_wc(problem, problem.C_exp)
    best_K, best_j = problem.C_exp, cexp_wc
    K, beta = problem.C_exp, cexp_wc
    iterations: list[dict] = []
    failures = 0
    for it in range(1, max_iterations + 1):
        ti = time.perf_counter()
        ds, mu_peak = _dscale_step(problem, K, beta, f, dscale_order if it > 1 else 0)
        try:
            Kd, alpha = _hinfsyn(hinf_problem(problem, beta, ds, Gc))
            jw = j_wc(problem, Kd)
            msg = (f"D-K {it}: D-scale order {ds.order}, mu(M_beta) of the previous C "
                   f"{mu_peak:.4g}, H-inf level {alpha:.4g}, J_WC {jw:.6g} "
                   f"(order {Kd.nstates})")
        except (SynthesisFailedError, np.linalg.LinAlgError) as exc:
            failures += 1
            Kd, jw, alpha, msg = None, float("inf"), float("nan"), f"D-K {it}: {exc}"
        iterations.append({"iteration": it, "j_wc_upper": jw, "alpha": alpha, "beta": beta,
                           "mu_previous": mu_peak, "dscale": ds.to_dict(),
                           "order": None if Kd is None else int(Kd.nstates),
                           "seconds": time.perf_counter() - ti, "message": msg})
        if progress is not None:
            progress(it, jw, msg)
        if Kd is None or not np.isfinite(jw):
            if failures >= 2:
                break
            continue
        improved = jw < best_j * (1.0 - STOP_RTOL)
        if jw < best_j:
            best_K, best_j = Kd, jw
        K, beta = Kd, min(beta, jw)
        if not improved and it > 1:
            break
    if best_K is problem.C_exp and failures == len(iterations):
        raise SynthesisFailedError("synthesis: every H-infinity step failed: "
                                   + "; ".join(i["message"] for i in iterations))
    cert_exp = certify(problem, problem.C_exp)
    cert_full = certify(problem, best_K)
    controller, cert, reduction = _reduce(problem, best_K, cert_full, order)
    return SynthesisResult(controller=controller, controller_full=best_K, iterations=iterations,
                           certificate=cert, certificate_exp=cert_exp, reduction=reduction,
                           seconds=time.perf_counter() - t0, problem=problem.to_dict())


def _reduce(problem: SynthesisProblem, K: control.StateSpace, cert_full: Certificate,
            order: int | None) -> tuple[control.StateSpace, Certificate, dict]:
    """Balanced truncation of ``K`` (stable part; unstable poles kept), measured on J_WC."""
    info = {"full_order": int(K.nstates), "order": int(K.nstates),
            "j_wc_full": cert_full.j_wc_upper, "j_wc_reduced": cert_full.j_wc_upper,
            "kept": False, "reason": "", "tried": []}
    if K is problem.C_exp or K.nstates == 0:
        info["reason"] = "no new controller"
        return K, cert_full, info
    candidates = _reduction_candidates(K, order)
    target = cert_full.j_wc_upper * (1.0 + REDUCTION_RTOL)
    for k, Kr in candidates:
        jr = j_wc(problem, Kr)
        info["tried"].append({"order": k, "j_wc_upper": jr})
        if jr <= target:
            cr = certify(problem, Kr)
            if cr.robustly_stable and cr.j_wc_upper <= target:
                info.update(order=k, j_wc_reduced=cr.j_wc_upper, kept=True,
                            reason=f"J_WC within {REDUCTION_RTOL:.0%} of the full controller")
                return Kr, cr, info
    info["reason"] = (f"no reduced order kept J_WC within {REDUCTION_RTOL:.0%} with robust "
                      "stability certified")
    return K, cert_full, info


def _reduction_candidates(K: control.StateSpace, order: int | None
                          ) -> list[tuple[int, control.StateSpace]]:
    """Balanced truncations of ``K`` at increasing orders (unstable part kept whole)."""
    A, B, C, D = _mats(K)
    # modal split: |z| < 1 - 1e-9 stable part, the rest (integrators) kept
    As, T, ns = scipy.linalg.schur(A, output="real", sort=lambda x, y: np.hypot(x, y) < 1 - 1e-9)
    ns = int(ns)
    Bs_, Cs_ = T.T @ B, C @ T
    # decouple: solve A11 X - X A22 + A12 = 0 to block-diagonalize
    A11, A12, A22 = As[:ns, :ns], As[:ns, ns:], As[ns:, ns:]
    X = scipy.linalg.solve_sylvester(A11, -A22, -A12) if ns < A.shape[0] else np.zeros((ns, 0))
    # x1 = z1 + X z2  ->  stable z1 dynamics A11, unstable A22
    B1 = Bs_[:ns] - X @ Bs_[ns:]
    C1, C2 = Cs_[:, :ns], Cs_[:, :ns] @ X + Cs_[:, ns:]
    stable = control.ss(A11, B1, C1, np.zeros_like(D), K.dt)
    unstable = control.ss(A22, Bs_[ns:], C2, D, K.dt)
    orders = [order - unstable.nstates] if order is not None else list(range(2, ns, 2))
    out = []
    for k in orders:
        if k < 0 or k >= ns:
            continue
        red, _, _ = balanced_truncation(stable, order=k)
        Kr = control.ss(control.parallel(red, unstable))
        out.append((int(Kr.nstates), Kr))
    return out


def save_synthesis(result: SynthesisResult, path: str | Path, source: str = "") -> None:
    """Write ``controller.json``: the controller file format plus a ``"synthesis"`` object.

    :func:`rcrid_nodes.controller.load_controller` reads it (``rcrid experiment
    --controller controller.json``); ``"synthesis"`` holds the certificates of ``C_new``
    and Cexp, the iterations, the reduction and the source results folder.
    """
    from rcrid_nodes.controller import controller_to_dict

    d = controller_to_dict(result.controller, name="C_new")
    d["synthesis"] = {**result.to_dict(), "source": source or (result.problem or {}).get(
        "source", "")}
    Path(path).write_text(json.dumps(d, indent=1) + "\n")
