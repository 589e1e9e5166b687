"""Small LTI helpers shared by the whole library.

Frequency responses are numpy arrays of shape ``(nf, p, m)`` evaluated at
``z = exp(j 2 pi f Ts)`` with ``f`` in Hz, so that matrix algebra over frequency is
plain broadcasting (``@``, ``np.linalg.solve``) on the leading axis.
"""

from __future__ import annotations

import hashlib
import threading
from collections import OrderedDict
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # python-control takes ~2 s to import (it loads matplotlib): nodes that
    import control  # only need the constants below (recorder, excitation) do not pay it

#: Sample time of the simulated wafer stage [s] (fs = 2.5 kHz): only the default of the
#: builders (``cexp()``, ``default_weights()``, plans without ``sample_time``). The sample
#: time of data travels with it (``Plan.sample_time``, every system's ``dt``).
DEFAULT_SAMPLE_TIME: float = 4e-4
#: Shortest accepted sample time [s] (40 kHz).
MIN_SAMPLE_TIME: float = 25e-6
#: Longest accepted sample time [s] (10 Hz).
MAX_SAMPLE_TIME: float = 0.1
#: Relative difference above which two sample times (plan, controller, weights) disagree.
SAMPLE_TIME_RTOL: float = 1e-9

#: :data:`DEFAULT_SAMPLE_TIME` in nanoseconds: the default of the stamp functions of
#: :mod:`rcrid_nodes.cdr` (every caller with data passes the data's own).
TS_NS: int = 400_000


def sample_time_ns(dt: float) -> int:
    """The sample time ``dt`` [s] in integer nanoseconds (stamps are multiples of it)."""
    return int(round(float(dt) * 1e9))


def check_sample_time(value: object, where: str = "sample_time") -> float:
    """A valid sample time [s]: a number in [25 us, 100 ms] that is whole nanoseconds.

    Parameters
    ----------
    value : object
        Candidate sample time in seconds.
    where : str
        What it is (named in the message).

    Returns
    -------
    float
        ``value`` as a float.

    Raises
    ------
    rcrid_nodes.errors.SampleTimeError
        Not a finite number, outside [:data:`MIN_SAMPLE_TIME`, :data:`MAX_SAMPLE_TIME`], or
        not an integer number of nanoseconds (ROS stamps ``k * Ts`` must be exact).
    """
    from rcrid_nodes.errors import SampleTimeError

    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise SampleTimeError(f"{where}: must be a number of seconds, got {value!r:.80}")
    dt = float(value)
    if not (np.isfinite(dt) and MIN_SAMPLE_TIME <= dt <= MAX_SAMPLE_TIME):
        raise SampleTimeError(f"{where}: must be in [{MIN_SAMPLE_TIME:g}, {MAX_SAMPLE_TIME:g}] s "
                              f"(40 kHz to 10 Hz), got {dt!r}")
    if abs(dt * 1e9 - sample_time_ns(dt)) > 1e-6:
        raise SampleTimeError(f"{where}: must be a whole number of nanoseconds, got {dt!r} s")
    return dt


def check_same_sample_time(a: float, what_a: str, b: float, what_b: str) -> None:
    """Raise unless two sample times agree (relative difference at most 1e-9).

    Raises
    ------
    rcrid_nodes.errors.SampleTimeMismatchError
        Naming both values and what they belong to.
    """
    from rcrid_nodes.errors import SampleTimeMismatchError

    a, b = float(a), float(b)
    if not abs(a - b) <= SAMPLE_TIME_RTOL * max(abs(a), abs(b)):
        raise SampleTimeMismatchError(
            f"sample times disagree: {what_a} has {a!r} s ({1 / a:g} Hz), {what_b} has "
            f"{b!r} s ({1 / b:g} Hz); plan, controller and weights need one sample time")


def unit_circle(f_hz: np.ndarray, dt: float = DEFAULT_SAMPLE_TIME) -> np.ndarray:
    """Return ``z = exp(j 2 pi f dt)`` for frequencies ``f_hz`` in Hz."""
    return np.exp(2j * np.pi * np.asarray(f_hz, dtype=float) * dt)


def freqresp(sys: control.StateSpace | control.TransferFunction, f_hz: np.ndarray) -> np.ndarray:
    """Frequency response of a discrete-time system as an ``(nf, p, m)`` array.

    Parameters
    ----------
    sys : control.StateSpace or control.TransferFunction
        Discrete-time system (``sys.dt`` is used for the unit-circle map).
    f_hz : array_like
        Frequencies in Hz, all below the Nyquist frequency ``1 / (2 dt)``.

    Returns
    -------
    numpy.ndarray
        Complex array ``G[i] = sys(exp(j 2 pi f_hz[i] dt))`` of shape ``(nf, p, m)``.

    Notes
    -----
    For state-space systems the resolvent is evaluated with one batched linear solve,
    ``C (zI - A)^-1 B + D``, which is exact to rounding and much faster than calling the
    system per frequency.

    Examples
    --------
    >>> import control
    >>> g = control.ss([[0.5]], [[1.0]], [[1.0]], [[0.0]], DEFAULT_SAMPLE_TIME)
    >>> freqresp(g, [0.0]).shape
    (1, 1, 1)

    """
    import control

    f = np.atleast_1d(np.asarray(f_hz, dtype=float))
    if not control.isdtime(sys, strict=True):
        from rcrid_nodes.errors import SampleTimeError

        raise SampleTimeError("freqresp: system must be discrete-time with a numeric dt")
    dt = float(sys.dt)
    z = unit_circle(f, dt)
    if isinstance(sys, control.TransferFunction):
        sys = control.ss(sys)
    A, B, C, D = (np.asarray(x, dtype=float) for x in (sys.A, sys.B, sys.C, sys.D))
    n = A.shape[0]
    if n == 0:
        return np.broadcast_to(D.astype(complex), (f.size,) + D.shape).copy()
    return C @ _resolvent_b(A, B, z) + D


#: Resolvent solves ``(zI - A)^-1 B`` of the last few (A, B, grid) triples, by content.
_RESOLVENT_CACHE: OrderedDict[bytes, np.ndarray] = OrderedDict()
_RESOLVENT_LOCK = threading.Lock()
#: Entries kept, and the largest solve kept [complex values]: at most 16 x 16 MB.
_RESOLVENT_ENTRIES = 16
_RESOLVENT_MAX_VALUES = 1_000_000


def _resolvent_b(A: np.ndarray, B: np.ndarray, z: np.ndarray) -> np.ndarray:
    """``X = (z I - A)^-1 B`` per point (one batched solve), reused for the same content.

    The pipeline evaluates the same realisations on the same grids several times (the
    factors ``N^``, ``D^`` share their ``A`` and ``B``, so do ``Nc``, ``Dc``; gamma, the
    performance and the diagnostics evaluate the same systems at the same lines): a solve
    is looked up by a digest of ``A``, ``B`` and ``z``, so the result is the very same
    array the solve would give. Callers get a read-only view.
    """
    h = hashlib.blake2b(digest_size=20)
    for x in (A, B, z):
        h.update(f"{x.shape}{x.dtype.str}".encode())
        h.update(np.ascontiguousarray(x).tobytes())
    key = h.digest()
    with _RESOLVENT_LOCK:
        X = _RESOLVENT_CACHE.get(key)
        if X is not None:
            _RESOLVENT_CACHE.move_to_end(key)
            return X
    n = A.shape[0]
    zI_A = z[:, None, None] * np.eye(n) - A
    X = np.linalg.solve(zI_A, np.broadcast_to(B.astype(complex), (z.size,) + B.shape))
    if X.size <= _RESOLVENT_MAX_VALUES:
        X.flags.writeable = False
        with _RESOLVENT_LOCK:
            _RESOLVENT_CACHE[key] = X
            while len(_RESOLVENT_CACHE) > _RESOLVENT_ENTRIES:
                _RESOLVENT_CACHE.popitem(last=False)
    return X


def stamp_to_index(sec: np.ndarray, nanosec: np.ndarray, dt: float = DEFAULT_SAMPLE_TIME) -> np.ndarray:
    """Sample index ``k`` from ROS stamps ``k * dt``; raise if a stamp is not a multiple of dt."""
    from rcrid_nodes.errors import SampleIndexError

    step = sample_time_ns(dt)
    ns = np.asarray(sec, dtype=np.int64) * 1_000_000_000 + np.asarray(nanosec, dtype=np.int64)
    k, rem = np.divmod(ns, step)
    if np.any(rem != 0):
        bad = int(np.flatnonzero(rem != 0)[0])
        raise SampleIndexError(f"stamp {int(ns[bad])} ns is not a multiple of Ts = {step} ns")
    return k


def index_to_stamp(k: int, dt: float = DEFAULT_SAMPLE_TIME) -> tuple[int, int]:
    """ROS stamp ``(sec, nanosec)`` of sample ``k`` at sample time ``dt`` (exact integers)."""
    ns = int(k) * sample_time_ns(dt)
    return ns // 1_000_000_000, ns % 1_000_000_000
