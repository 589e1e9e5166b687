"""The dual-Youla-Kucera model set (13), its LFT form (17), and the uncertainty bound gamma.

Frequency responses are ``(nf, p, m)`` arrays (docs/design.md). With ``ny`` outputs and
``nu`` inputs: ``N^`` is ``ny x nu``, ``D^`` is ``nu x nu``, ``Nc`` is ``nu x ny``, ``Dc``
is ``ny x ny`` and the perturbation ``Du`` is ``ny x nu``.

- Model set (13): ``P(Du) = (N^ + Dc Du) (D^ - Nc Du)^-1``, ``||Du||_inf <= gamma``.
- LFT (5), (17): ``H11 = D^^-1 Nc``, ``H12 = D^^-1``, ``H21 = Dc + P^ Nc``, ``H22 = P^``,
  ``P = Fu(H, Du) = H22 + H21 Du (I - H11 Du)^-1 H12``.
- The perturbation that reproduces a plant: ``Du = (Dc + P Nc)^-1 (P D^ - N^)``; from any
  right coprime factors ``[No; Do]`` of the plant (closed-loop data, Theorem 3), without
  inverting the plant: ``[No; Do] = Lambda [Q; Du Q]`` with ``Lambda = [N^, Dc; D^, -Nc]``,
  so ``[a; b] = Lambda^-1 [No; Do]`` and ``Du = b a^-1``.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
import scipy.stats

from rcrid_nodes.errors import RcridError

__all__ = [
    "LFT",
    "ControllerMismatchError",
    "GammaResult",
    "IllPosedSetError",
    "ModelSetError",
    "ShapeMismatchError",
    "SingularH22Error",
    "ValidationData",
    "check_well_posed",
    "confidence_quantile",
    "du_covariance",
    "du_radius",
    "dual_youla_lft",
    "estimate_gamma",
    "model_from_perturbation",
    "perturbation_from_factors",
    "perturbation_from_plant",
]


class ModelSetError(RcridError):
    """Base class of the model-set errors."""


class ShapeMismatchError(ModelSetError):
    """Frequency-response arrays have inconsistent shapes."""


class IllPosedSetError(ModelSetError):
    """The LFT is not well-posed for the given gamma (``I - H11 Du`` can be singular)."""


class SingularH22Error(ModelSetError):
    """``H22`` (the nominal model) is singular where its inverse is needed."""


class ControllerMismatchError(ModelSetError):
    """A validation record was taken with a different controller than the model set's."""


def _stack(x: np.ndarray, name: str) -> np.ndarray:
    a = np.asarray(x, dtype=complex)
    if a.ndim == 0:
        a = a.reshape(1, 1, 1)
    elif a.ndim == 2:
        a = a[None]
    if a.ndim != 3:
        raise ShapeMismatchError(f"{name} must have shape (nf, p, m), got {np.shape(x)}")
    if not np.all(np.isfinite(a)):
        bad = int(np.flatnonzero(~np.all(np.isfinite(a), axis=(1, 2)))[0])
        raise ShapeMismatchError(f"{name} has a non-finite value at frequency line {bad}")
    return a


def _herm(X: np.ndarray) -> np.ndarray:
    return np.conj(np.swapaxes(X, -1, -2))


@dataclass(frozen=True)
class LFT:
    """Upper LFT ``P = Fu(H, Du) = H22 + H21 Du (I - H11 Du)^-1 H12`` over frequency (5).

    Attributes
    ----------
    h11, h12, h21, h22 : numpy.ndarray
        ``(nf, k_in, k_out)``, ``(nf, k_in, m)``, ``(nf, p, k_out)``, ``(nf, p, m)``; the
        perturbation ``Du`` is ``k_out x k_in``.
    f_hz : numpy.ndarray or None
        Frequencies of the lines (Hz), if known.
    """

    h11: np.ndarray
    h12: np.ndarray
    h21: np.ndarray
    h22: np.ndarray
    f_hz: np.ndarray | None = field(default=None)

    def __post_init__(self) -> None:
        names = ("h11", "h12", "h21", "h22")
        arrs = [_stack(getattr(self, n), n) for n in names]
        nf = max(a.shape[0] for a in arrs)
        arrs = [np.broadcast_to(a, (nf,) + a.shape[1:]).copy() if a.shape[0] == 1 else a
                for a in arrs]
        h11, h12, h21, h22 = arrs
        if {a.shape[0] for a in arrs} != {nf}:
            raise ShapeMismatchError(
                f"LFT: blocks have different numbers of frequency lines "
                f"{[a.shape[0] for a in arrs]}"
            )
        k_in, k_out = h11.shape[1:]
        p, m = h22.shape[1:]
        if h12.shape[1:] != (k_in, m) or h21.shape[1:] != (p, k_out):
            raise ShapeMismatchError(
                f"LFT: block sizes do not fit: H11 {h11.shape[1:]}, H12 {h12.shape[1:]}, "
                f"H21 {h21.shape[1:]}, H22 {h22.shape[1:]} (need H12 = ({k_in}, {m}), "
                f"H21 = ({p}, {k_out}))"
            )
        for n, a in zip(names, arrs, strict=True):
            object.__setattr__(self, n, a)
        if self.f_hz is not None:
            f = np.atleast_1d(np.asarray(self.f_hz, dtype=float))
            if f.shape != (nf,):
                raise ShapeMismatchError(f"LFT: f_hz has {f.size} lines, blocks have {nf}")
            object.__setattr__(self, "f_hz", f)

    @property
    def nf(self) -> int:
        """Number of frequency lines."""
        return self.h11.shape[0]

    @property
    def delta_shape(self) -> tuple[int, int]:
        """Shape ``(k_out, k_in)`` of the perturbation ``Du``."""
        return self.h11.shape[2], self.h11.shape[1]

    @property
    def matrix(self) -> np.ndarray:
        """The full ``H`` of shape ``(nf, k_in + p, k_out + m)``."""
        return np.concatenate(
            [np.concatenate([self.h11, self.h12], 2), np.concatenate([self.h21, self.h22], 2)], 1
        )

    def evaluate(self, Du: np.ndarray) -> np.ndarray:
        """Plant response ``Fu(H, Du)`` for perturbations ``Du`` of shape ``(nf, k_out, k_in)``.

        Raises
        ------
        IllPosedSetError
            If ``I - H11 Du`` is singular at some line.
        """
        Du = np.asarray(Du, dtype=complex)
        if Du.shape[-2:] != self.delta_shape:
            raise ShapeMismatchError(
                f"LFT.evaluate: Du must be {self.delta_shape}, got {Du.shape[-2:]}"
            )
        k_in = self.h11.shape[1]
        I_H = np.eye(k_in) - self.h11 @ Du
        cond = np.linalg.cond(I_H)
        if np.any(~np.isfinite(cond) | (cond > 1e14)):
            bad = int(np.flatnonzero(~np.isfinite(cond) | (cond > 1e14))[0])
            raise IllPosedSetError(
                f"LFT.evaluate: I - H11 Du is singular at frequency line {bad}"
                + (f" ({self.f_hz[bad]:.6g} Hz)" if self.f_hz is not None else "")
            )
        return self.h22 + self.h21 @ Du @ np.linalg.solve(I_H, self.h12)

    def element(self, i: int, j: int) -> LFT:
        """The SISO LFT of ``P_ij`` (paper (22), Corollaries 11 and 15)."""
        return LFT(
            self.h11, self.h12[:, :, j : j + 1], self.h21[:, i : i + 1, :],
            self.h22[:, i : i + 1, j : j + 1], self.f_hz,
        )

    def select(self, lines: np.ndarray) -> LFT:
        """The LFT at a subset of the frequency lines."""
        f = None if self.f_hz is None else self.f_hz[lines]
        return LFT(self.h11[lines], self.h12[lines], self.h21[lines], self.h22[lines], f)

    def inverse(self, singular_tol: float = 1e-12) -> LFT:
        """LFT of the inverse system, ``P^-1 = Fu(Hinv, Du)`` (Remark 13).

        ``Hinv = [H11 - H12 H22^-1 H21, H12 H22^-1; -H22^-1 H21, H22^-1]``.

        Raises
        ------
        SingularH22Error
            If ``H22`` is not square or ``sigma_min(H22) <= singular_tol sigma_max(H22)``
            at some line.
        """
        p, m = self.h22.shape[1:]
        if p != m:
            raise SingularH22Error(f"LFT.inverse: H22 is {p} x {m}, not square")
        s = np.linalg.svd(self.h22, compute_uv=False)
        bad = np.flatnonzero(s[:, -1] <= singular_tol * np.maximum(s[:, 0], 1e-300))
        if bad.size:
            where = f"line {int(bad[0])}"
            if self.f_hz is not None:
                where += f" ({self.f_hz[bad[0]]:.6g} Hz)"
            raise SingularH22Error(
                f"LFT.inverse: H22 (the nominal model) is singular at {bad.size} line(s), "
                f"first at {where}"
            )
        inv22 = np.linalg.inv(self.h22)
        return LFT(
            self.h11 - self.h12 @ inv22 @ self.h21, self.h12 @ inv22, -inv22 @ self.h21, inv22,
            self.f_hz,
        )


def dual_youla_lft(
    N_hat: np.ndarray, D_hat: np.ndarray, Nc: np.ndarray, Dc: np.ndarray,
    f_hz: np.ndarray | None = None,
) -> LFT:
    """LFT matrix ``H^`` (17) of the dual-Youla-Kucera model set (13).

    Parameters
    ----------
    N_hat, D_hat : numpy.ndarray
        ``(nf, ny, nu)`` and ``(nf, nu, nu)``: right coprime factors of the nominal model.
    Nc, Dc : numpy.ndarray
        ``(nf, nu, ny)`` and ``(nf, ny, ny)``: right coprime factors of Cexp.
    f_hz : numpy.ndarray, optional
        Frequencies of the lines (for messages).

    Returns
    -------
    LFT
        ``H11 = D^^-1 Nc``, ``H12 = D^^-1``, ``H21 = Dc + P^ Nc``, ``H22 = P^``.

    Raises
    ------
    ShapeMismatchError
        Inconsistent sizes.
    ModelSetError
        ``D^`` singular at some line.

    Examples
    --------
    >>> H = dual_youla_lft(3.0, 1.0, -2.5, 2.25)
    >>> complex(H.h21[0, 0, 0])
    (-5.25+0j)
    """
    N_hat, D_hat, Nc, Dc = (_stack(x, n) for x, n in
                            ((N_hat, "N_hat"), (D_hat, "D_hat"), (Nc, "Nc"), (Dc, "Dc")))
    _check_factor_shapes(N_hat, D_hat, Nc, Dc)
    cond = np.linalg.cond(D_hat)
    if np.any(~np.isfinite(cond) | (cond > 1e14)):
        bad = int(np.flatnonzero(~np.isfinite(cond) | (cond > 1e14))[0])
        raise ModelSetError(f"dual_youla_lft: D_hat is singular at frequency line {bad}")
    inv_D = np.linalg.inv(D_hat)
    P_hat = N_hat @ inv_D
    return LFT(inv_D @ Nc, inv_D, Dc + P_hat @ Nc, P_hat, f_hz)


def _check_factor_shapes(N_hat, D_hat, Nc, Dc) -> None:
    nf = N_hat.shape[0]
    ny, nu = N_hat.shape[1:]
    want = {"N_hat": (ny, nu), "D_hat": (nu, nu), "Nc": (nu, ny), "Dc": (ny, ny)}
    for name, a in zip(want, (N_hat, D_hat, Nc, Dc), strict=True):
        if a.shape[1:] != want[name] or a.shape[0] != nf:
            raise ShapeMismatchError(
                f"{name} must have shape ({nf}, {want[name][0]}, {want[name][1]}) to match "
                f"N_hat {N_hat.shape}, got {a.shape}"
            )


def model_from_perturbation(
    Du: np.ndarray, N_hat: np.ndarray, D_hat: np.ndarray, Nc: np.ndarray, Dc: np.ndarray
) -> np.ndarray:
    """Plant response ``P(Du) = (N^ + Dc Du)(D^ - Nc Du)^-1`` of the model set (13).

    Parameters
    ----------
    Du : numpy.ndarray
        ``(nf, ny, nu)`` perturbation.
    N_hat, D_hat, Nc, Dc : numpy.ndarray
        Factor responses as in :func:`dual_youla_lft`.

    Returns
    -------
    numpy.ndarray
        ``(nf, ny, nu)`` plant response.

    Raises
    ------
    IllPosedSetError
        ``D^ - Nc Du`` singular at some line (the perturbed plant has a pole there).
    """
    Du, N_hat, D_hat, Nc, Dc = (_stack(x, n) for x, n in
                                ((Du, "Du"), (N_hat, "N_hat"), (D_hat, "D_hat"), (Nc, "Nc"),
                                 (Dc, "Dc")))
    _check_factor_shapes(N_hat, D_hat, Nc, Dc)
    if Du.shape != N_hat.shape:
        raise ShapeMismatchError(f"Du must have shape {N_hat.shape}, got {Du.shape}")
    den = D_hat - Nc @ Du
    cond = np.linalg.cond(den)
    if np.any(~np.isfinite(cond) | (cond > 1e14)):
        bad = int(np.flatnonzero(~np.isfinite(cond) | (cond > 1e14))[0])
        raise IllPosedSetError(
            f"model_from_perturbation: D_hat - Nc Du is singular at frequency line {bad}"
        )
    num = N_hat + Dc @ Du
    # P = num den^-1  <=>  P^T = den^-T num^T
    return np.swapaxes(np.linalg.solve(np.swapaxes(den, 1, 2), np.swapaxes(num, 1, 2)), 1, 2)


def perturbation_from_plant(
    P: np.ndarray, N_hat: np.ndarray, D_hat: np.ndarray, Nc: np.ndarray, Dc: np.ndarray
) -> np.ndarray:
    """Perturbation ``Du = (Dc + P Nc)^-1 (P D^ - N^)`` that reproduces a plant response.

    Parameters
    ----------
    P : numpy.ndarray
        ``(nf, ny, nu)`` plant response.
    N_hat, D_hat, Nc, Dc : numpy.ndarray
        Factor responses as in :func:`dual_youla_lft`.

    Returns
    -------
    numpy.ndarray
        ``(nf, ny, nu)`` with ``P = P(Du)`` in (13).

    Notes
    -----
    ``Dc + P Nc = (I + P C) Dc`` is invertible when Cexp stabilises ``P`` (Theorem 4).
    """
    P, N_hat, D_hat, Nc, Dc = (_stack(x, n) for x, n in
                               ((P, "P"), (N_hat, "N_hat"), (D_hat, "D_hat"), (Nc, "Nc"),
                                (Dc, "Dc")))
    _check_factor_shapes(N_hat, D_hat, Nc, Dc)
    if P.shape != N_hat.shape:
        raise ShapeMismatchError(f"P must have shape {N_hat.shape}, got {P.shape}")
    return np.linalg.solve(Dc + P @ Nc, P @ D_hat - N_hat)


def _lambda(N_hat, D_hat, Nc, Dc) -> np.ndarray:
    """``Lambda = [N^, Dc; D^, -Nc]``, invertible iff Cexp stabilises P^ (Bezout)."""
    return np.concatenate(
        [np.concatenate([N_hat, Dc], 2), np.concatenate([D_hat, -Nc], 2)], 1
    )


def perturbation_from_factors(
    No: np.ndarray, Do: np.ndarray, N_hat: np.ndarray, D_hat: np.ndarray, Nc: np.ndarray,
    Dc: np.ndarray,
) -> np.ndarray:
    """Perturbation ``Du`` from right coprime factors ``[No; Do]`` of a plant (Theorem 3).

    Parameters
    ----------
    No, Do : numpy.ndarray
        ``(nf, ny, nu)`` and ``(nf, nu, nu)``: any right coprime factors of the plant, e.g.
        ``[No; Do] = T(Po, Cexp) V Ne~^*`` from closed-loop data.
    N_hat, D_hat, Nc, Dc : numpy.ndarray
        Factor responses as in :func:`dual_youla_lft`.

    Returns
    -------
    numpy.ndarray
        ``(nf, ny, nu)``: ``[a; b] = Lambda^-1 [No; Do]``, ``Du = b a^-1``.

    Notes
    -----
    ``[No; Do] = [N^ + Dc Du; D^ - Nc Du] Q = Lambda [Q; Du Q]`` for some invertible ``Q``,
    so the plant is never inverted; ``Q`` cancels, so any RCF of the plant gives the same
    ``Du``.
    """
    No, Do, N_hat, D_hat, Nc, Dc = (_stack(x, n) for x, n in
                                    ((No, "No"), (Do, "Do"), (N_hat, "N_hat"),
                                     (D_hat, "D_hat"), (Nc, "Nc"), (Dc, "Dc")))
    _check_factor_shapes(N_hat, D_hat, Nc, Dc)
    if No.shape != N_hat.shape or Do.shape != D_hat.shape:
        raise ShapeMismatchError(
            f"No, Do must have shapes {N_hat.shape}, {D_hat.shape}, got {No.shape}, {Do.shape}"
        )
    nu = D_hat.shape[1]
    ab = np.linalg.solve(_lambda(N_hat, D_hat, Nc, Dc), np.concatenate([No, Do], 1))
    a, b = ab[:, :nu], ab[:, nu:]
    return np.swapaxes(np.linalg.solve(np.swapaxes(a, 1, 2), np.swapaxes(b, 1, 2)), 1, 2)


def du_covariance(
    No: np.ndarray, Do: np.ndarray, cov: np.ndarray, N_hat: np.ndarray, D_hat: np.ndarray,
    Nc: np.ndarray, Dc: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Perturbation ``Du`` from factors and its covariance by linearised propagation.

    Parameters
    ----------
    No, Do : numpy.ndarray
        Estimated factors, shapes as in :func:`perturbation_from_factors`.
    cov : numpy.ndarray
        ``(nf, k, k)`` covariance ``E[e e^H]`` of the estimation error ``e`` of
        ``vec([No; Do])`` with columns stacked (the convention of
        :class:`rcrid_nodes.frf.CoprimeFactorFRF`), ``k = (ny + nu) nu``.
    N_hat, D_hat, Nc, Dc : numpy.ndarray
        Factor responses as in :func:`dual_youla_lft`.

    Returns
    -------
    Du : numpy.ndarray
        ``(nf, ny, nu)``.
    cov_du : numpy.ndarray
        ``(nf, ny nu, ny nu)`` covariance of ``vec(Du)`` (columns stacked).

    Notes
    -----
    ``dDu = (db - Du da) a^-1 = L dX R`` with ``L = [-Du, I] Lambda^-1`` and ``R = a^-1``;
    ``vec(L dX R) = (R^T kron L) vec(dX)``.
    """
    No, Do, N_hat, D_hat, Nc, Dc = (_stack(x, n) for x, n in
                                    ((No, "No"), (Do, "Do"), (N_hat, "N_hat"),
                                     (D_hat, "D_hat"), (Nc, "Nc"), (Dc, "Dc")))
    _check_factor_shapes(N_hat, D_hat, Nc, Dc)
    nf, ny, nu = N_hat.shape
    k = (ny + nu) * nu
    cov = np.asarray(cov, dtype=complex)
    if cov.shape != (nf, k, k):
        raise ShapeMismatchError(
            f"cov must have shape ({nf}, {k}, {k}) (vec of [No; Do]), got {cov.shape}"
        )
    inv_L = np.linalg.inv(_lambda(N_hat, D_hat, Nc, Dc))
    ab = inv_L @ np.concatenate([No, Do], 1)
    a, b = ab[:, :nu], ab[:, nu:]
    R = np.linalg.inv(a)
    Du = b @ R
    L = np.concatenate([-Du, np.broadcast_to(np.eye(ny), (nf, ny, ny))], 2) @ inv_L
    J = np.einsum("nij,nkl->nikjl", np.swapaxes(R, 1, 2), L).reshape(nf, nu * ny, k)
    return Du, J @ cov @ _herm(J)


def check_well_posed(lft: LFT, gamma: float) -> None:
    """Raise unless ``sigma_max(gamma H11) < 1`` at every line (the set (5) is well-posed).

    Raises
    ------
    IllPosedSetError
        Names the first offending line and the largest ``gamma`` that would be well-posed.
    """
    gamma = _check_gamma(gamma)
    s = np.linalg.svd(lft.h11, compute_uv=False)[:, 0]
    bad = np.flatnonzero(gamma * s >= 1.0)
    if bad.size:
        i = int(bad[np.argmax(s[bad])])
        where = f"line {i}" + (f" ({lft.f_hz[i]:.6g} Hz)" if lft.f_hz is not None else "")
        raise IllPosedSetError(
            f"gamma = {gamma:.6g} makes the model set ill-posed at {bad.size} line(s) "
            f"(sigma_max(gamma H11) = {gamma * s[i]:.6g} >= 1 at {where}); the largest "
            f"well-posed gamma is {1.0 / s.max():.6g}"
        )


def _check_gamma(gamma: float) -> float:
    g = float(gamma)
    if not np.isfinite(g) or g < 0:
        raise ModelSetError(f"gamma must be finite and >= 0, got {gamma!r}")
    return g


@dataclass(frozen=True)
class ValidationData:
    """Closed-loop validation data: coprime factors of the true plant on some lines.

    Attributes
    ----------
    name : str
        Experiment / bag name (used in messages).
    f_hz : numpy.ndarray
        ``(nf,)`` measured lines.
    No, Do : numpy.ndarray
        ``(nf, ny, nu)``, ``(nf, nu, nu)``: ``[No; Do] = T(Po, C) V Ne~^*`` estimated from data.
    cov : numpy.ndarray or None
        ``(nf, k, k)`` covariance of ``vec([No; Do])`` (columns stacked; the covariance of
        the estimate, i.e. of the period mean), ``k = (ny + nu) nu``; ``None``: noise-free.
    dof : int or None
        Degrees of freedom of ``cov`` (number of periods - 1) when it is a sample
        covariance; ``None``: treated as known (chi-square quantile).
    controller_frf : numpy.ndarray or None
        ``(nf, nu, ny)`` response of the controller the data were taken with.
    condition : str
        Operating condition label.
    """

    name: str
    f_hz: np.ndarray
    No: np.ndarray
    Do: np.ndarray
    cov: np.ndarray | None = None
    dof: int | None = None
    controller_frf: np.ndarray | None = None
    condition: str = ""

    @classmethod
    def from_frf(cls, name: str, frf, factors) -> ValidationData:
        """Validation data from :mod:`rcrid_nodes.frf` estimates.

        Parameters
        ----------
        name : str
            Record name for messages.
        frf : rcrid_nodes.frf.ClosedLoopFRF
            Closed-loop estimate (gives the controller response and the condition).
        factors : rcrid_nodes.frf.CoprimeFactorFRF
            ``[No; Do]`` with covariance from ``frf``.
        """
        nu = factors.NoDo.shape[2]
        ny = factors.NoDo.shape[1] - nu
        return cls(
            name=name, f_hz=np.asarray(factors.f, float), No=factors.NoDo[:, :ny],
            Do=factors.NoDo[:, ny:], cov=factors.cov, dof=int(factors.dof),
            controller_frf=frf.controller, condition=str(frf.condition),
        )


@dataclass(frozen=True)
class GammaResult:
    """Uncertainty bound from validation data.

    Attributes
    ----------
    gamma : float
        Bound used for the model set: ``max over lines of sigma_max(Du_est) + r``.
    gamma_unfalsified : float
        Smallest bound not invalidated: ``max over lines of max(0, sigma_max(Du_est) - r)``.
    confidence : float
        Confidence level of each radius ``r``.
    per_record : tuple of dict
        Per validation record: name, condition, number of lines, max ``sigma(Du_est)``,
        max ``r``, the frequency of the largest upper value.
    f_hz, sigma, radius, record : numpy.ndarray
        Concatenated over records: line frequencies, ``sigma_max(Du_est)``, ``r``, record
        index.
    """

    gamma: float
    gamma_unfalsified: float
    confidence: float
    per_record: tuple
    f_hz: np.ndarray
    sigma: np.ndarray
    radius: np.ndarray
    record: np.ndarray


FactorSource = Callable[[np.ndarray], np.ndarray]


def confidence_quantile(k: int, confidence: float, dof: int | None) -> float:
    """Quantile ``q`` with ``P(e^H Sigma^-1 e <= q) = confidence`` for ``k`` complex dims.

    For a circular complex Gaussian error with known covariance, ``2 e^H Sigma^-1 e`` is
    chi-square with ``2k`` degrees of freedom; with a sample covariance of ``dof`` degrees of
    freedom, ``e^H S^-1 e`` is ``dof k / (dof - k + 1) F(2k, 2(dof - k + 1))`` (complex
    Hotelling T^2).
    """
    if not 0.0 < confidence < 1.0:
        raise ModelSetError(f"confidence must be in (0, 1), got {confidence!r}")
    if dof is None:
        return float(scipy.stats.chi2.ppf(confidence, 2 * k) / 2.0)
    if dof - k + 1 <= 0:
        raise ModelSetError(
            f"a sample covariance with {dof} degrees of freedom cannot bound {k} complex "
            f"parameters (need at least {k} + 1 periods... dof >= {k})"
        )
    return float(dof * k / (dof - k + 1) * scipy.stats.f.ppf(confidence, 2 * k,
                                                              2 * (dof - k + 1)))


def du_radius(cov_du: np.ndarray, confidence: float, dof: int | None) -> np.ndarray:
    """Radius ``r`` with ``sigma_max(Du_est - Du) <= r`` at the confidence level, per line.

    Parameters
    ----------
    cov_du : numpy.ndarray
        ``(nf, k, k)`` covariance of ``vec(Du_est)`` (:func:`du_covariance`).
    confidence : float
        Level in (0, 1).
    dof : int or None
        Degrees of freedom of the covariance estimate (``None``: known covariance).

    Returns
    -------
    numpy.ndarray
        ``(nf,)`` radii.

    Notes
    -----
    ``sigma_max(E) <= ||E||_F``. With a known covariance, or a sample covariance with
    ``dof >= k``, the joint ellipsoid ``e^H Sigma^-1 e <= q`` (:func:`confidence_quantile`)
    gives ``||E||_F <= sqrt(q lambda_max(Sigma))``. With fewer degrees of freedom (e.g. 4
    periods for a 2 x 2 ``Du``) the joint T^2 does not exist, and each element is bounded
    instead at the Bonferroni level ``1 - (1 - confidence) / k`` with the per-element
    ``F(2, 2 dof)`` quantile (as :func:`rcrid_nodes.frf.band_radius`):
    ``||E||_F <= sqrt(sum_i F var_i)``.
    """
    cov_du = np.asarray(cov_du, dtype=complex)
    k = cov_du.shape[-1]
    if dof is None or dof >= k:
        q = confidence_quantile(k, confidence, dof)
        return np.sqrt(q * np.maximum(np.linalg.eigvalsh(cov_du)[:, -1], 0.0))
    if dof < 1:
        raise ModelSetError(f"a covariance estimate needs dof >= 1, got {dof}")
    level = 1.0 - (1.0 - confidence) / k
    fq = scipy.stats.f.ppf(level, 2, 2 * dof)
    var = np.maximum(np.real(np.diagonal(cov_du, axis1=1, axis2=2)), 0.0)
    return np.sqrt(fq * var.sum(axis=1))


def _evaluate(src, f: np.ndarray, name: str) -> np.ndarray:
    """Response at ``f``: python-control systems through :func:`freqresp`, else a callable."""
    import control

    from rcrid_nodes.lti import freqresp

    if isinstance(src, control.LTI):
        return _stack(freqresp(src, f), name)
    if callable(src):
        return _stack(src(f), name)
    raise ModelSetError(f"{name} must be a python-control system or a callable f_hz -> FRF")


def estimate_gamma(
    validation: Sequence[ValidationData],
    N_hat, D_hat, Nc, Dc,
    controller=None,
    confidence: float = 0.95,
    simultaneous: bool = False,
    controller_rtol: float = 1e-6,
) -> GammaResult:
    """Uncertainty bound gamma from validation experiments ([16], Section V-C).

    Parameters
    ----------
    validation : sequence of ValidationData
        Closed-loop experiments on other lines and other operating conditions than the
        identification experiment.
    N_hat, D_hat, Nc, Dc : StateSpace or callable
        Nominal and controller factors: python-control systems or callables
        ``f_hz -> (nf, p, m)`` response.
    controller : StateSpace or callable, optional
        Cexp; when given, every record's ``controller_frf`` is compared with it (and with
        ``Nc Dc^-1``).
    confidence : float
        Confidence level of the per-line radius.
    simultaneous : bool
        Bonferroni-correct the level over all lines (a simultaneous statement) instead of
        per line.
    controller_rtol : float
        Relative tolerance of the controller comparison.

    Returns
    -------
    GammaResult
        ``gamma`` (used for the set) and ``gamma_unfalsified``.

    Raises
    ------
    ControllerMismatchError
        A record was taken with a different controller.
    ShapeMismatchError
        Sizes of a record do not match the factors.

    Notes
    -----
    Decision (lead, issue 4). For every validation line ``Du_est = b a^-1`` from the
    measured ``[No; Do]`` (:func:`perturbation_from_factors`), and its covariance by
    linearised propagation (:func:`du_covariance`). The confidence region of the error is
    the ellipsoid ``e^H Sigma^-1 e <= q`` (:func:`confidence_quantile`), in which
    ``sigma_max(dDu) <= ||dDu||_F <= r = sqrt(q lambda_max(Sigma))``. Then

    - ``gamma_unfalsified = max_lines max(0, sigma_max(Du_est) - r)``: no smaller bound is
      consistent with the data at that confidence (the model set with a smaller gamma is
      invalidated, [16]);
    - ``gamma = max_lines (sigma_max(Du_est) + r)``: the bound used, so that the true
      ``Du`` at every validation line lies in the set with the stated confidence
      (per line, or simultaneously when ``simultaneous``).

    Theorem 6 then gives ``J_WC <= J(P^, Cexp) + gamma``.
    """
    if not validation:
        raise ModelSetError("estimate_gamma: no validation records given")
    f_all, s_all, r_all, rec_all, per = [], [], [], [], []
    total_lines = sum(np.size(v.f_hz) for v in validation)
    level = 1.0 - (1.0 - confidence) / total_lines if simultaneous else confidence
    for idx, v in enumerate(validation):
        f = np.atleast_1d(np.asarray(v.f_hz, dtype=float))
        Nh, Dh, nc, dc = (_evaluate(s, f, n) for s, n in
                          ((N_hat, "N_hat"), (D_hat, "D_hat"), (Nc, "Nc"), (Dc, "Dc")))
        No = _stack(v.No, f"{v.name}: No")
        Do = _stack(v.Do, f"{v.name}: Do")
        if No.shape != Nh.shape or Do.shape != Dh.shape:
            raise ShapeMismatchError(
                f"validation record {v.name!r}: No {No.shape}, Do {Do.shape} do not match "
                f"{f.size} lines of a {Nh.shape[1]} x {Nh.shape[2]} model"
            )
        if v.controller_frf is not None:
            Cv = _stack(v.controller_frf, f"{v.name}: controller_frf")
            refs = [("Nc Dc^-1 of the model set",
                     np.swapaxes(np.linalg.solve(np.swapaxes(dc, 1, 2),
                                                 np.swapaxes(nc, 1, 2)), 1, 2))]
            if controller is not None:
                refs.insert(0, ("Cexp", _evaluate(controller, f, "controller")))
            for what, Cref in refs:
                if Cv.shape != Cref.shape:
                    raise ControllerMismatchError(
                        f"validation record {v.name!r}: controller is {Cv.shape[1:]}, "
                        f"{what} is {Cref.shape[1:]}"
                    )
                err = np.linalg.norm(Cv - Cref, axis=(1, 2)) / np.maximum(
                    np.linalg.norm(Cref, axis=(1, 2)), 1e-300)
                if np.max(err) > controller_rtol:
                    i = int(np.argmax(err))
                    raise ControllerMismatchError(
                        f"validation record {v.name!r} was taken with a different controller "
                        f"than {what}: relative difference {err[i]:.3g} at {f[i]:.6g} Hz "
                        f"(tolerance {controller_rtol:g}); gamma is only defined for the "
                        f"controller whose factors span the set"
                    )
        if v.cov is None:
            Du = perturbation_from_factors(No, Do, Nh, Dh, nc, dc)
            r = np.zeros(f.size)
        else:
            Du, cdu = du_covariance(No, Do, v.cov, Nh, Dh, nc, dc)
            r = du_radius(cdu, level, v.dof)
        s = np.linalg.svd(Du, compute_uv=False)[:, 0]
        f_all.append(f)
        s_all.append(s)
        r_all.append(r)
        rec_all.append(np.full(f.size, idx))
        i = int(np.argmax(s + r))
        per.append({
            "name": v.name, "condition": v.condition, "lines": int(f.size),
            "max_sigma": float(s.max()), "max_radius": float(r.max()),
            "upper": float(s[i] + r[i]), "f_at_upper_hz": float(f[i]),
        })
    s = np.concatenate(s_all)
    r = np.concatenate(r_all)
    return GammaResult(
        gamma=float(np.max(s + r)),
        gamma_unfalsified=float(np.max(np.maximum(s - r, 0.0))),
        confidence=float(level),
        per_record=tuple(per),
        f_hz=np.concatenate(f_all),
        sigma=s,
        radius=r,
        record=np.concatenate(rec_all),
    )
