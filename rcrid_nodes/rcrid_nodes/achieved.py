"""Achieved performance ``J(Po, C)`` of a controller from a closed-loop experiment run with it.

The criterion (1) of the paper, ``J(P, C) = || W T(P, C) V ||_inf``, evaluated on the true
system ``Po`` needs no model: an experiment run with ``C`` as the experimental controller
measures ``T(Po, C)`` (2) at its excited lines (:func:`rcrid_nodes.frf.closed_loop_frf`,
``T = T_r1 [C I]``), so

    J_lines = max_k sigma_max( W(w_k) T^(w_k) V(w_k) )

over the lines ``w_k`` is the measured achieved performance. It is compared with the
J_WC(C) a synthesis certified over the model set: the set claims to hold ``Po``, so
``J(Po, C) <= J_WC(C)`` must hold whenever the set does.

Confidence interval (assumptions stated, as :mod:`rcrid_nodes.frf` makes them):

- the noise is stationary, independent of the excitation and from period to period; after
  the transient periods the response is periodic (transients decayed). The FRF error is
  then circular complex Gaussian with the covariance estimated from the period-to-period
  variation with ``dof = periods - 1`` degrees of freedom, so every element ``e`` of the
  error ``E_k = W (T^ - T) V`` at line ``k`` has ``|e|^2 / var^(e) ~ F(2, 2 dof)`` (exact
  for an element formed from one experiment, an approximation for combinations);
- Bonferroni over the ``4 n^2`` elements and all ``nf`` lines: at per-element level
  ``1 - (1 - q) / (4 n^2 nf)`` every element lies in its disc with probability at least
  ``q`` simultaneously, and then ``|sigma_max(G^_k) - sigma_max(G_k)| <= ||E_k||_2 <=
  ||E_k||_F <= R_k = sqrt(F sum var^)`` at every line (Weyl), so
  ``[max_k (s^_k - R_k), max_k (s^_k + R_k)]`` holds ``max_k sigma_max(W T(Po, C) V)`` with
  probability at least ``q``.

What is not measured: the supremum *between* the lines. ``J(Po, C) >= J_lines`` (truth);
``J(Po, C)`` itself can be larger where a lightly damped resonance peaks between lines.
The interval is for the value at the lines only (:attr:`AchievedPerformance.lines_only`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.stats

from rcrid_nodes.errors import ParameterError, RcridError
from rcrid_nodes.lti import freqresp

__all__ = [
    "AchievedPerformance",
    "AchievedPerformanceError",
    "achieved_performance",
    "frf_groups",
    "weighted_closed_loop_frf",
]


class AchievedPerformanceError(RcridError):
    """The record cannot give the achieved performance (no experiment on the condition, ...)."""


@dataclass(frozen=True)
class AchievedPerformance:
    """Measured ``J(Po, C)`` at the excited lines with a simultaneous confidence interval.

    Attributes
    ----------
    j_measured : float
        ``max_k sigma_max(W T^ V)`` over the lines.
    lower, upper : float
        Confidence interval of ``max_k sigma_max(W T(Po, C) V)`` at level ``confidence``.
    confidence : float
        Simultaneous level over all lines.
    f_peak_hz : float
        Line of ``j_measured``.
    f_hz : numpy.ndarray
        ``(nf,)`` lines of all groups (not merged: a line measured twice appears twice).
    sigma : numpy.ndarray
        ``(nf,)`` ``sigma_max(W T^ V)`` per line.
    radius : numpy.ndarray
        ``(nf,)`` ``R_k``: ``|sigma^_k - sigma_k| <= R_k`` at every line simultaneously.
    dof : int
        Smallest degrees of freedom of the noise estimates.
    condition : str
        Operating condition of the experiments used.
    experiments : tuple of str
        Experiments used.
    source : str
        The record's source.
    """

    j_measured: float
    lower: float
    upper: float
    confidence: float
    f_peak_hz: float
    f_hz: np.ndarray
    sigma: np.ndarray
    radius: np.ndarray
    dof: int
    condition: str
    experiments: tuple[str, ...]
    source: str

    #: The interval bounds the maximum over the lines, not the supremum between them.
    lines_only: bool = True

    @property
    def half_width(self) -> float:
        """Largest distance of the interval's ends from ``j_measured``."""
        return max(self.j_measured - self.lower, self.upper - self.j_measured)

    def contains(self, value: float) -> bool:
        """``lower <= value <= upper``."""
        return self.lower <= value <= self.upper

    def to_dict(self) -> dict[str, Any]:
        """JSON-safe summary (no per-line arrays)."""
        return {
            "j_measured": float(self.j_measured), "lower": float(self.lower),
            "upper": float(self.upper), "confidence": float(self.confidence),
            "f_peak_hz": float(self.f_peak_hz), "n_lines": int(self.f_hz.size),
            "f_min_hz": float(self.f_hz.min()), "f_max_hz": float(self.f_hz.max()),
            "dof": int(self.dof), "condition": self.condition,
            "experiments": list(self.experiments), "source": self.source,
            "lines_only": True,
        }

    def describe(self) -> str:
        """One line: ``J = x [lo, hi] (q, n lines f0-f1 Hz, peak at f Hz)``."""
        return (f"{self.j_measured:.4g} [{self.lower:.4g}, {self.upper:.4g}] "
                f"({100 * self.confidence:g} % simultaneous, {self.f_hz.size} lines "
                f"{self.f_hz.min():.3g}-{self.f_hz.max():.5g} Hz on {self.condition!r}, "
                f"peak at {self.f_peak_hz:.5g} Hz; between the lines not measured)")


def frf_groups(record: Any, condition: str | None = None) -> list[Any]:
    """Closed-loop FRFs of every experiment group of ``record`` on one operating condition.

    A group is the experiments of one purpose, condition and period length (one frequency
    grid); the identification experiments and the validation experiments of that condition
    both measure ``T(Po, C)``.

    Parameters
    ----------
    record : rcrid_nodes.record.ExperimentRecord
        The run.
    condition : str, optional
        Condition to use; default: that of the identification experiments (else the first
        experiment's).

    Returns
    -------
    list of rcrid_nodes.frf.ClosedLoopFRF
        One per group.

    Raises
    ------
    AchievedPerformanceError
        No experiment on ``condition`` (the conditions present are named).
    rcrid_nodes.frf.FrfError
        A group does not make the response identifiable, too few periods, ...
    """
    from rcrid_nodes.frf import closed_loop_frf

    exps = list(record.plan.experiments)
    if condition is None:
        ident = [e for e in exps if e.purpose == "identification"] or exps
        condition = ident[0].condition
    groups: dict[tuple[str, int], list[str]] = {}
    for e in exps:
        if e.condition == condition:
            groups.setdefault((e.purpose, e.period_samples), []).append(e.name)
    if not groups:
        have = sorted({e.condition for e in exps})
        raise AchievedPerformanceError(
            f"{record.source}: no experiment on condition {condition!r} (the plan has {have})")
    return [closed_loop_frf(record, experiments=names) for names in groups.values()]


def weighted_closed_loop_frf(frf: Any, weights: Any) -> tuple[np.ndarray, np.ndarray]:
    """``W T^ V`` at the lines of ``frf`` and the variance of each of its elements.

    Parameters
    ----------
    frf : rcrid_nodes.frf.ClosedLoopFRF
        Closed-loop estimate (with its controller's response).
    weights : rcrid_nodes.weights.Weights
        ``W = diag(Wy, Wu)``, ``V = diag(V2, V1)`` of criterion (1).

    Returns
    -------
    G : numpy.ndarray
        ``(nf, 2n, 2n)`` ``W T^ V``.
    var : numpy.ndarray
        ``(nf, 2n, 2n)`` variance of each element: ``vec(W dT_r1 K) = (K^T kron W)
        vec(dT_r1)`` with ``K = [C I] V``, so the covariance of ``T_r1`` propagates linearly.
    """
    f = frf.f
    nf, n = f.size, frf.controller.shape[1]
    W = np.zeros((nf, 2 * n, 2 * n), dtype=complex)
    V = np.zeros_like(W)
    W[:, :n, :n], W[:, n:, n:] = freqresp(weights.Wy, f), freqresp(weights.Wu, f)
    V[:, :n, :n], V[:, n:, n:] = freqresp(weights.V2, f), freqresp(weights.V1, f)
    CI = np.concatenate([frf.controller, np.broadcast_to(np.eye(n), (nf, n, n))], axis=2)
    K = CI @ V  # (nf, n, 2n)
    G = W @ frf.T_r1 @ K
    L = np.einsum("kjm,kab->kmajb", K, W).reshape(nf, 4 * n * n, 2 * n * n)  # K^T kron W
    var = np.real(np.einsum("kij,kjl,kil->ki", L, frf.T_r1_cov, L.conj()))
    return G, np.maximum(var, 0.0).reshape(nf, 2 * n, 2 * n, order="F")


def achieved_performance(record: Any, weights: Any, C: Any = None, *,
                         confidence: float = 0.95, condition: str | None = None,
                         groups: Sequence[Any] | None = None) -> AchievedPerformance:
    """Measured achieved performance ``J(Po, C)`` of the controller an experiment ran with.

    Parameters
    ----------
    record : rcrid_nodes.record.ExperimentRecord
        A run with ``C`` as its controller (the bag's ``/controller/cexp``).
    weights : rcrid_nodes.weights.Weights
        The weights of criterion (1) (those of the identification and synthesis).
    C : control.StateSpace, optional
        The controller the caller means; checked equal to the record's (a different one
        is refused: the data measure ``T(Po, C_record)`` only).
    confidence : float
        Simultaneous confidence level ``q`` in (0, 1).
    condition : str, optional
        Operating condition whose experiments are used (default: the identification one).
    groups : sequence of rcrid_nodes.frf.ClosedLoopFRF, optional
        FRFs already computed (default :func:`frf_groups`).

    Returns
    -------
    AchievedPerformance
        ``J`` at the lines and its interval (module docstring: assumptions).

    Raises
    ------
    ParameterError
        ``confidence`` outside (0, 1).
    AchievedPerformanceError
        ``C`` differs from the record's controller; no experiment on ``condition``.
    rcrid_nodes.errors.DimensionMismatchError
        Weights of another size than the record's axes.
    """
    from rcrid_nodes.errors import DimensionMismatchError
    from rcrid_nodes.lti import check_same_sample_time

    if not 0.0 < float(confidence) < 1.0:
        raise ParameterError(f"achieved_performance: confidence must be in (0, 1), got {confidence}")
    rc = record.controller
    if C is not None and not (
            np.shape(C.A) == np.shape(rc.A) and float(C.dt) == float(rc.dt)
            and all(np.allclose(np.asarray(getattr(C, m), float), np.asarray(getattr(rc, m), float),
                                rtol=1e-12, atol=0.0) for m in "ABCD")):
        raise AchievedPerformanceError(
            f"{record.source}: the experiment ran with another controller ({rc.nstates} states) "
            f"than the one given ({C.nstates} states); its data measure T(Po, C) of the "
            "recorded controller only")
    if weights.n_axes != record.n_axes:
        raise DimensionMismatchError(f"achieved_performance: weights are {weights.n_axes} x "
                                     f"{weights.n_axes} but {record.source} has {record.n_axes} axes")
    check_same_sample_time(weights.dt, "the weights", record.sample_time, "the record")
    frfs = list(groups) if groups is not None else frf_groups(record, condition)
    sig, var_sum, f, dofs, names = [], [], [], [], []
    for g in frfs:
        G, var = weighted_closed_loop_frf(g, weights)
        sig.append(np.linalg.svd(G, compute_uv=False)[:, 0])
        var_sum.append(var.sum(axis=(1, 2)))
        f.append(g.f)
        dofs.append(g.dof)
        names += list(g.experiments)
    sigma, f_all = np.concatenate(sig), np.concatenate(f)
    n_el = 4 * record.n_axes ** 2
    per_element = 1.0 - (1.0 - float(confidence)) / (n_el * f_all.size)
    # groups of different dof: the quantile of each group's own F distribution
    radius = np.concatenate([
        np.sqrt(scipy.stats.f.ppf(per_element, 2, 2 * d) * v) for d, v in zip(dofs, var_sum, strict=True)])
    k = int(np.argmax(sigma))
    return AchievedPerformance(
        j_measured=float(sigma[k]), lower=float(max(np.max(sigma - radius), 0.0)),
        upper=float(np.max(sigma + radius)), confidence=float(confidence),
        f_peak_hz=float(f_all[k]), f_hz=f_all, sigma=sigma, radius=radius, dof=int(min(dofs)),
        condition=str(frfs[0].condition), experiments=tuple(names), source=str(record.source))
