"""Coprime factorizations of paper Section III, all from one discrete Riccati routine.

* :func:`inner_rcf`: for a tall system ``G`` (``D`` full column rank, ``G`` full column
  rank on the unit circle) the right coprime factorization ``G = N M^-1`` with inner
  numerator ``N^* N = I``, from the DARE with ``Q = C'C``, ``S = C'D``, ``R = D'D``.
* :func:`coinner_lcf`: ``{Ne~, De~}``, the left coprime factorization of the wide
  ``[C V2, V1] = De~^-1 Ne~`` with co-inner numerator ``Ne~ Ne~^* = I`` (Theorem 3), as
  the transpose of the inner-numerator RCF of ``[C V2, V1]^T``.
* :func:`weighted_normalized_rcf`: ``{Nc, Dc}``, the (Wu, Wy)-normalized RCF of ``C`` (14):
  ``{Nw, Dw}`` = normalized RCF of ``Wu C Wy^-1`` (the inner-numerator RCF of
  ``[Wu C Wy^-1; I]``), then ``Nc = Wu^-1 Nw``, ``Dc = Wy^-1 Dw``.
* :func:`control_relevant_rcf`: ``[N^; D^] = [P^; I] (De~ + Ne~2 V2^-1 P^)^-1`` (12), the
  coprime factors of a model in which the nominal model is identified (Theorem 3).

The controller has integrators (poles at ``z = 1``). The DARE needs ``(A, B)``
stabilizable and no unobservable mode of ``(C, A)`` on the unit circle, i.e. ``G``
without unit-circle zeros; for ``[K; I]`` and ``[C V2, V1]^T`` with bistable weights
this holds whenever the realization is minimal, so it is made minimal first (only when
that reduction is exact on a test grid) and the stabilizing solution is checked.
"""

from __future__ import annotations

from dataclasses import dataclass

import control
import numpy as np
import scipy.linalg

from rcrid_nodes.errors import DimensionMismatchError, RcridError
from rcrid_nodes.lti import check_same_sample_time, freqresp
from rcrid_nodes.weights import Weights, inverse

_EXACT_RTOL = 1e-10


def _check_grid(dt: float) -> np.ndarray:
    """Frequencies [Hz] on which a model reduction must reproduce the response exactly."""
    return np.geomspace(0.05, 0.5 / dt * 0.999, 97)


class FactorizationError(RcridError):
    """A coprime factorization does not exist or is numerically unreliable."""


class NotStabilizingError(FactorizationError):
    """The controller does not internally stabilize the model (closed loop unstable)."""


def _mats(sys: control.StateSpace) -> tuple[np.ndarray, ...]:
    return tuple(np.asarray(m, dtype=float) for m in (sys.A, sys.B, sys.C, sys.D))


def _rel_error(a: np.ndarray, b: np.ndarray) -> float:
    scale = max(float(np.max(np.abs(b))), 1e-300)
    return float(np.max(np.abs(a - b))) / scale


def exact_minreal(sys: control.StateSpace) -> control.StateSpace:
    """Minimal realization of ``sys`` if the reduction is exact, else ``sys`` unchanged.

    Parameters
    ----------
    sys : control.StateSpace
        Discrete system.

    Returns
    -------
    control.StateSpace
        ``control.minreal(sys)`` when its frequency response equals that of ``sys`` to a
        relative ``1e-10`` on a log grid up to Nyquist, else ``sys``.
    """
    if sys.nstates == 0:
        return sys
    try:
        red = control.minreal(sys, verbose=False)
    except Exception:  # noqa: BLE001 - a failed reduction just keeps the realization
        return sys
    red = control.ss(*_mats(red), sys.dt)
    if red.nstates == sys.nstates:
        return sys
    grid = _check_grid(float(sys.dt))
    if _rel_error(freqresp(red, grid), freqresp(sys, grid)) > _EXACT_RTOL:
        return sys
    return red


def inner_rcf(G: control.StateSpace, name: str = "G") -> tuple[control.StateSpace,
                                                                control.StateSpace]:
    """Right coprime factorization ``G = N M^-1`` with inner numerator (``N^* N = I``).

    Parameters
    ----------
    G : control.StateSpace
        Discrete tall system (``p >= m``), ``D`` of full column rank, ``G(e^jw)`` of full
        column rank for all ``w``, ``(A, B)`` stabilizable.
    name : str
        Name of ``G`` for error messages.

    Returns
    -------
    N, M : control.StateSpace
        ``N = [A+BF, B Rt^-1/2; C+DF, D Rt^-1/2]`` (inner) and
        ``M = [A+BF, B Rt^-1/2; F, Rt^-1/2]``, both stable, sharing their states.

    Raises
    ------
    FactorizationError
        If ``D`` is rank deficient, the DARE has no stabilizing solution, or ``A + BF``
        is not stable.

    Notes
    -----
    ``X`` solves the DARE ``A'XA - X - (A'XB + S) Rt^-1 (B'XA + S') + Q = 0`` with
    ``Q = C'C``, ``S = C'D``, ``R = D'D``, ``Rt = R + B'XB`` and
    ``F = -Rt^-1 (B'XA + S')``. This is the spectral factorization
    ``G^* G = M^-* M^-1`` used for the co-inner LCF of Theorem 3 and the normalized RCF
    of Definition 5 (paper eq. (14)).
    """
    A, B, C, D = _mats(G)
    p, m = D.shape
    if p < m or np.linalg.matrix_rank(D) < m:
        raise FactorizationError(
            f"inner_rcf({name}): D must have full column rank ({m}), got rank "
            f"{np.linalg.matrix_rank(D)} of a {p}x{m} matrix"
        )
    Q = C.T @ C
    S = C.T @ D
    R = D.T @ D
    try:
        X = scipy.linalg.solve_discrete_are(A, B, Q, R, s=S)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise FactorizationError(
            f"inner_rcf({name}): the Riccati equation has no stabilizing solution "
            f"({exc}); {name} must be stabilizable and free of unit-circle zeros"
        ) from exc
    Rt = R + B.T @ X @ B
    F = -np.linalg.solve(Rt, B.T @ X @ A + S.T)
    AF = A + B @ F
    rho = max(np.abs(np.linalg.eigvals(AF)), default=0.0)
    if not rho < 1.0 - 1e-12:
        raise FactorizationError(
            f"inner_rcf({name}): closed-loop Riccati matrix A + BF has spectral radius "
            f"{rho:.12g} >= 1 (no stabilizing solution)"
        )
    lam, U = np.linalg.eigh(0.5 * (Rt + Rt.T))
    Rt_isqrt = U @ np.diag(lam**-0.5) @ U.T
    N = control.ss(AF, B @ Rt_isqrt, C + D @ F, D @ Rt_isqrt, G.dt)
    M = control.ss(AF, B @ Rt_isqrt, F, Rt_isqrt, G.dt)
    return N, M


def _transpose(sys: control.StateSpace) -> control.StateSpace:
    A, B, C, D = _mats(sys)
    return control.ss(A.T, C.T, B.T, D.T, sys.dt)


@dataclass(frozen=True)
class CoinnerLCF:
    """Left coprime factorization ``[C V2, V1] = De~^-1 Ne~`` with co-inner ``Ne~``.

    Attributes
    ----------
    Ne : control.StateSpace
        ``Ne~`` (n x 2n), ``Ne~ Ne~^* = I`` on the unit circle, columns ``[Ne~2, Ne~1]``.
    De : control.StateSpace
        ``De~`` (n x n), stable, ``De~ = M^T`` of :func:`inner_rcf` of the transpose.
    """

    Ne: control.StateSpace
    De: control.StateSpace

    @property
    def Ne2(self) -> control.StateSpace:
        """``Ne~2``: the columns of ``Ne~`` multiplying ``V2^-1 r2`` (first n)."""
        A, B, C, D = _mats(self.Ne)
        n = self.De.ninputs
        return control.ss(A, B[:, :n], C, D[:, :n], self.Ne.dt)

    @property
    def Ne1(self) -> control.StateSpace:
        """``Ne~1``: the columns of ``Ne~`` multiplying ``V1^-1 r1`` (last n)."""
        A, B, C, D = _mats(self.Ne)
        n = self.De.ninputs
        return control.ss(A, B[:, n:], C, D[:, n:], self.Ne.dt)


def _check_square(sys: control.StateSpace, name: str, weights: Weights) -> None:
    """``sys`` is discrete, ``n x n`` and at the weights' ``dt`` (``n`` of the weights)."""
    if not isinstance(sys, control.StateSpace):
        raise FactorizationError(f"{name} must be a control.StateSpace, got {type(sys).__name__}")
    if not control.isdtime(sys, strict=True) or sys.dt is True:
        raise FactorizationError(f"{name} must be discrete-time with a numeric dt, got {sys.dt}")
    check_same_sample_time(float(sys.dt), name, weights.dt, "the weights")
    n = weights.n_axes
    if sys.ninputs != n or sys.noutputs != n:
        raise DimensionMismatchError(f"{name} must be {n}x{n} like the weights, got "
                                     f"{sys.noutputs}x{sys.ninputs}")


def coinner_lcf(C: control.StateSpace, weights: Weights) -> CoinnerLCF:
    """Co-inner-numerator LCF ``{Ne~, De~}`` of ``[C V2, V1]`` (paper Theorem 3).

    Parameters
    ----------
    C : control.StateSpace
        The experimental controller Cexp (n x n discrete, input ``r2 - y``).
    weights : Weights
        Input weights ``V2``, ``V1`` are used.

    Returns
    -------
    CoinnerLCF
        ``De~^-1 Ne~ = [C V2, V1]``, ``Ne~ Ne~^* = I``, ``Ne~`` and ``De~`` stable.

    Raises
    ------
    FactorizationError
        If ``C`` is not discrete or the Riccati equation has no stabilizing solution.
    rcrid_nodes.errors.DimensionMismatchError, rcrid_nodes.errors.SampleTimeMismatchError
        ``C`` and the weights differ in size or ``dt``.

    Notes
    -----
    ``G = [C V2, V1]^T`` is tall with ``D_G = [(D_C D_V2)^T; D_V1^T]`` of full column
    rank because ``V1`` is biproper, and ``G(e^jw)`` has full column rank at every
    frequency because ``V1`` is invertible there. With ``G = N M^-1`` inner-numerator
    (:func:`inner_rcf`), ``[C V2, V1] = M^-T N^T``: ``De~ = M^T``, ``Ne~ = N^T``, and
    ``N^T (N^T)^* = (N^* N)^T = I`` on the unit circle.
    """
    _check_square(C, "controller C", weights)
    n = C.ninputs
    wide = control.ss(control.append(control.series(weights.V2, C), weights.V1))
    # [C V2, V1] as one system: inputs [w2; w1] -> C V2 w2 + V1 w1
    sum_out = control.ss([], [], [], np.hstack([np.eye(n), np.eye(n)]), C.dt)
    wide = exact_minreal(control.series(wide, sum_out))
    N, M = inner_rcf(_transpose(wide), name="[C V2, V1]^T")
    return CoinnerLCF(Ne=_transpose(N), De=_transpose(M))


@dataclass(frozen=True)
class NormalizedRCF:
    """(Wu, Wy)-normalized right coprime factorization ``C = Nc Dc^-1`` (Definition 5).

    Attributes
    ----------
    Nc : control.StateSpace
        ``Nc = Wu^-1 Nw`` (n x n, stable).
    Dc : control.StateSpace
        ``Dc = Wy^-1 Dw`` (n x n, stable).
    """

    Nc: control.StateSpace
    Dc: control.StateSpace


def weighted_normalized_rcf(C: control.StateSpace, weights: Weights) -> NormalizedRCF:
    """(Wu, Wy)-normalized RCF ``{Nc, Dc}`` of the controller, paper eq. (14).

    Parameters
    ----------
    C : control.StateSpace
        The controller (n x n discrete).
    weights : Weights
        ``Wu`` and ``Wy`` are used.

    Returns
    -------
    NormalizedRCF
        ``Nc Dc^-1 = C`` and ``[Wu Nc; Wy Dc]^* [Wu Nc; Wy Dc] = I``, both stable.

    Raises
    ------
    FactorizationError
        If ``C`` is not discrete or the Riccati equation has no stabilizing solution.
    rcrid_nodes.errors.DimensionMismatchError, rcrid_nodes.errors.SampleTimeMismatchError
        ``C`` and the weights differ in size or ``dt``.

    Notes
    -----
    ``K = Wu C Wy^-1``; the inner-numerator RCF of ``[K; I]`` (:func:`inner_rcf`) is
    ``[K; I] = [Nw; Dw] M^-1`` whose bottom block gives ``M = Dw``. Hence
    ``K = Nw Dw^-1`` with ``[Nw; Dw]`` inner (the normalized RCF), and
    ``Nc = Wu^-1 Nw``, ``Dc = Wy^-1 Dw`` satisfy (14) and ``Nc Dc^-1 = Wu^-1 K Wy = C``.
    """
    _check_square(C, "controller C", weights)
    n = C.ninputs
    K = exact_minreal(control.series(inverse(weights.Wy), C, weights.Wu))
    A, B, Ck, Dk = _mats(K)
    G = control.ss(A, B, np.vstack([Ck, np.zeros((n, A.shape[0]))]),
                   np.vstack([Dk, np.eye(n)]), C.dt)
    N, _ = inner_rcf(G, name="[Wu C Wy^-1; I]")
    An, Bn, Cn, Dn = _mats(N)
    Nw = control.ss(An, Bn, Cn[:n], Dn[:n], C.dt)
    Dw = control.ss(An, Bn, Cn[n:], Dn[n:], C.dt)
    Nc = exact_minreal(control.series(Nw, inverse(weights.Wu)))
    Dc = exact_minreal(control.series(Dw, inverse(weights.Wy)))
    return NormalizedRCF(Nc=Nc, Dc=Dc)


def closed_loop(P: control.StateSpace, C: control.StateSpace) -> control.StateSpace:
    """``T(P, C)`` (2) as one state-space system: ``[r2; r1] -> [y; u]`` of Fig. 1.

    Parameters
    ----------
    P, C : control.StateSpace
        Plant (strictly proper or with ``I + D_C D_P`` invertible) and controller.

    Returns
    -------
    control.StateSpace
        States: the plant's, then the controller's; the state matrix has exactly the
        closed-loop poles (the integrators of ``P`` and ``C`` appear only through the
        loop, no unobservable copies).

    Notes
    -----
    ``u = r1 + C (r2 - y)``, ``y = P u``: with ``E = I + D_C D_P``,
    ``u = E^-1 (r1 + D_C r2 + C_C x_c - D_C C_P x_p)``.
    """
    Ap, Bp, Cp, Dp = _mats(P)
    Ac, Bc, Cc, Dc = _mats(C)
    nu, ny = Bp.shape[1], Cp.shape[0]
    E = np.eye(nu) + Dc @ Dp
    Ku = np.linalg.solve(E, np.hstack([-Dc @ Cp, Cc]))  # u from the states
    Kr = np.linalg.solve(E, np.hstack([Dc, np.eye(nu)]))  # u from [r2; r1]
    np_, nc = Ap.shape[0], Ac.shape[0]
    Yx = np.hstack([Cp, np.zeros((ny, nc))]) + Dp @ Ku
    Yr = Dp @ Kr
    A = np.zeros((np_ + nc, np_ + nc))
    A[:np_, :np_], A[np_:, np_:] = Ap, Ac
    A[:np_] += Bp @ Ku
    A[np_:] -= Bc @ Yx
    B = np.vstack([Bp @ Kr, np.hstack([Bc, np.zeros((nc, nu))]) - Bc @ Yr])
    return control.ss(A, B, np.vstack([Yx, Ku]), np.vstack([Yr, Kr]), P.dt)


def closed_loop_poles(P: control.StateSpace, C: control.StateSpace) -> np.ndarray:
    """Poles of the feedback loop ``u = r1 + C (r2 - y)``, ``y = P u`` (Fig. 1).

    Parameters
    ----------
    P, C : control.StateSpace
        Plant (strictly proper or with ``I + D_C D_P`` invertible) and controller.

    Returns
    -------
    numpy.ndarray
        Eigenvalues of the closed-loop state matrix (plant states first), see
        :func:`closed_loop`.
    """
    return np.linalg.eigvals(np.asarray(closed_loop(P, C).A))


def control_relevant_rcf(
    P_hat: control.StateSpace, lcf: CoinnerLCF, weights: Weights, C: control.StateSpace
) -> tuple[control.StateSpace, control.StateSpace]:
    """Coprime factors ``[N^; D^] = [P^; I] (De~ + Ne~2 V2^-1 P^)^-1`` of a model, eq. (12).

    Parameters
    ----------
    P_hat : control.StateSpace
        Model (n x n discrete), stabilized by ``C``.
    lcf : CoinnerLCF
        ``{Ne~, De~}`` of ``[C V2, V1]`` from :func:`coinner_lcf`.
    weights : Weights
        ``V2`` is used.
    C : control.StateSpace
        The controller the LCF was computed for (used for the stability check).

    Returns
    -------
    N_hat, D_hat : control.StateSpace
        Stable RCF of ``P^`` with ``N^ D^^-1 = P^`` (realised jointly, then made minimal
        where exact).

    Raises
    ------
    NotStabilizingError
        If ``C`` does not stabilize ``P^``: then ``[N^; D^]`` is not stable (Theorem 3
        requires an internally stabilized model).

    Notes
    -----
    With ``w = V2^-1 P^ u`` and the shared realization ``[Ne~ De~] = [Ae, [Bn2 Bn1 Bd],
    Ce, [Dn2 Dn1 Dd]]`` the factor ``D^`` maps ``v -> u`` through
    ``Ce xe + Dd u + Dn2 w = v``, solved for ``u``. Since ``De~ + Ne~2 V2^-1 P^ =
    De~ (I + C P^)``, the poles are those of the loop ``(P^, C)`` plus the stable poles
    of ``V1``, ``V2`` and ``V2^-1``.
    """
    _check_square(P_hat, "model P_hat", weights)
    n, dt = P_hat.ninputs, float(P_hat.dt)
    poles = closed_loop_poles(P_hat, C)
    worst = poles[np.argmax(np.abs(poles))]
    if abs(worst) >= 1.0:
        raise NotStabilizingError(
            f"the controller does not stabilize the model: closed-loop pole at z = {worst:.6g} "
            f"(|z| = {abs(worst):.6g}); the coprime factors (12) would be unstable"
        )
    # w = V2^-1 P^ u, states [xp; xv]
    Ap, Bp, Cp, Dp = _mats(P_hat)
    Av, Bv, Cv, Dv = _mats(inverse(weights.V2))
    npl, nv = Ap.shape[0], Av.shape[0]
    Aw = np.block([[Ap, np.zeros((npl, nv))], [Bv @ Cp, Av]])
    Bw = np.vstack([Bp, Bv @ Dp])
    Cw = np.hstack([Dv @ Cp, Cv])
    Dw = Dv @ Dp
    Cy = np.hstack([Cp, np.zeros((Cp.shape[0], nv))])  # y = P^ u = Cy xw + Dp u
    Ae, Be, Ce, De = _mats(control.ss(np.asarray(lcf.Ne.A), np.hstack([lcf.Ne.B, lcf.De.B]),
                                      lcf.Ne.C, np.hstack([lcf.Ne.D, lcf.De.D]), dt))
    if not np.allclose(np.asarray(lcf.Ne.A), np.asarray(lcf.De.A), rtol=0, atol=0):
        raise FactorizationError("control_relevant_rcf: Ne~ and De~ must share their realization")
    Bn2, Bd = Be[:, :n], Be[:, 2 * n:]
    Dn2, Dd = De[:, :n], De[:, 2 * n:]
    ne, nw = Ae.shape[0], Aw.shape[0]
    # Ce xe + Dn2 (Cw xw + Dw u) + Dd u = v  ->  u = E^-1 (v - Ce xe - Dn2 Cw xw)
    E = Dd + Dn2 @ Dw
    Ei = np.linalg.inv(E)
    Kx = -Ei @ np.hstack([Ce, Dn2 @ Cw])  # u = Kx x + Ei v, x = [xe; xw]
    A = np.zeros((ne + nw, ne + nw))
    A[:ne, :ne] = Ae
    A[:ne, ne:] = Bn2 @ Cw
    A[ne:, ne:] = Aw
    Bu = np.vstack([Bd + Bn2 @ Dw, Bw])
    A = A + Bu @ Kx
    B = Bu @ Ei
    y_x = np.hstack([np.zeros((n, ne)), Cy]) + Dp @ Kx
    y_v = Dp @ Ei
    Cout = np.vstack([y_x, Kx])
    Dout = np.vstack([y_v, Ei])
    ND = control.ss(A, B, Cout, Dout, dt)
    rho = max(np.abs(np.linalg.eigvals(A)), default=0.0)
    if rho >= 1.0:
        raise NotStabilizingError(
            f"control_relevant_rcf: realization of [N^; D^] has spectral radius {rho:.6g} >= 1"
        )
    ND = exact_minreal(ND)
    A2, B2, C2, D2 = _mats(ND)
    N_hat = control.ss(A2, B2, C2[:n], D2[:n], dt)
    D_hat = control.ss(A2, B2, C2[n:], D2[n:], dt)
    return N_hat, D_hat
