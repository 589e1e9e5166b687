"""Identification results as standard ROS 2 messages, and back (docs/results_format.md).

The identification node publishes a :class:`~rcrid_nodes.results.Results` on latched
(reliable, transient-local) topics with message types from ``std_msgs`` only, so any ROS 2
client reads them without this package:

==============================  ===========================  =====================================
topic                           type                         content
==============================  ===========================  =====================================
``/rcrid/gamma``                ``std_msgs/Float64``         gamma (uncertainty bound of the set)
``/rcrid/J_nominal``            ``std_msgs/Float64``         J(P^, Cexp)
``/rcrid/J_bound``              ``std_msgs/Float64``         J(P^, Cexp) + gamma (Theorem 6)
``/rcrid/J_wc``                 ``std_msgs/Float64``         J_WC(P, Cexp) (mu)
``/rcrid/model/<name>``         ``std_msgs/Float64MultiArray``  state space, layout below
``/rcrid/bounds/<name>``        ``std_msgs/Float64MultiArray``  n-D array, layout below
``/rcrid/summary``              ``std_msgs/String``          JSON of ``Results.summary``; last
==============================  ===========================  =====================================

Array layout (``MultiArrayLayout`` used as ROS documents it): an array of shape
``(d0, ..., dk)`` is ``data = a.ravel(order="C")`` with ``data_offset = 0`` and one
``MultiArrayDimension(label, size=d_i, stride=d_i * ... * dk)`` per axis; the labels name
the axes (``frequency``, ``output``, ``input``, ...). Complex arrays get a last axis
``re_im`` of size 2 (real part, imaginary part).

State-space layout: ``data_offset = 4`` and ``data[0:4] = [dt, n_states, n_inputs,
n_outputs]``; from ``data[4]`` on, the row-major system matrix ``[[A, B], [C, D]]`` of shape
``(n + p, n + m)`` with dimensions labelled ``state+output`` and ``state+input``. A reader
that ignores the four header values still gets the system matrix right from the layout.

Every value is a float64 copied bit for bit, so a published result equals the offline one
exactly. ``/rcrid/summary`` is published last and holds ``"complete": true`` and the list of
result topics: once it is received, every other result topic of the run is latched.
Non-finite summary values are written as the strings ``"inf"``, ``"-inf"``, ``"nan"``
(strict JSON, the convention of ``results.json``).
"""

from __future__ import annotations

import array
import json
import math
from collections.abc import Mapping
from typing import Any

import numpy as np
from std_msgs.msg import Float64, Float64MultiArray, MultiArrayDimension, MultiArrayLayout, String

from rcrid_nodes.errors import RcridError
from rcrid_nodes.results import ResultsFormatError, from_jsonable, to_jsonable

NAMESPACE = "/rcrid"
TOPIC_STATUS = f"{NAMESPACE}/status"
TOPIC_SUMMARY = f"{NAMESPACE}/summary"

#: Scalar result topics: topic -> field of :class:`rcrid_nodes.results.Headline`.
SCALAR_TOPICS: dict[str, str] = {
    f"{NAMESPACE}/gamma": "gamma",
    f"{NAMESPACE}/J_nominal": "J_nominal",
    f"{NAMESPACE}/J_bound": "J_bound",
    f"{NAMESPACE}/J_wc": "J_wc",
}

#: State-space result topics: topic -> model name (arrays ``<name>_A`` ... ``<name>_D``).
MODEL_TOPICS: dict[str, str] = {
    f"{NAMESPACE}/model/{name}": name for name in ("P_hat", "N_hat", "D_hat", "Nc", "Dc")
}

#: Array result topics: topic -> (key of ``Results.arrays``, axis labels).
ARRAY_TOPICS: dict[str, tuple[str, tuple[str, ...]]] = {
    f"{NAMESPACE}/bounds/f_grid": ("f_grid", ("frequency",)),
    f"{NAMESPACE}/bounds/alpha_elem": ("alpha_elem", ("frequency", "output", "input")),
    f"{NAMESPACE}/bounds/beta_elem": ("beta_elem", ("frequency", "output", "input")),
    f"{NAMESPACE}/bounds/alpha_sv": ("alpha_sv", ("frequency",)),
    f"{NAMESPACE}/bounds/beta_sv": ("beta_sv", ("frequency",)),
    f"{NAMESPACE}/bounds/sv_nominal": ("sv_nominal", ("frequency", "singular_value")),
    f"{NAMESPACE}/bounds/P_nominal": ("P_nominal", ("frequency", "output", "input")),
    f"{NAMESPACE}/frf/f": ("frf_f", ("frequency",)),
    f"{NAMESPACE}/frf/P": ("frf_P", ("frequency", "output", "input")),
}

#: Every result topic with its message type, in publication order (summary last).
RESULT_TOPICS: dict[str, type] = {
    **dict.fromkeys(SCALAR_TOPICS, Float64),
    **dict.fromkeys(MODEL_TOPICS, Float64MultiArray),
    **dict.fromkeys(ARRAY_TOPICS, Float64MultiArray),
    TOPIC_SUMMARY: String,
}

#: Header values in front of a state-space message (``data_offset``).
SS_HEADER = ("dt", "n_states", "n_inputs", "n_outputs")


class ResultMessageError(RcridError):
    """Results cannot be converted to messages, or a message breaks the documented layout."""


def _float64_data(a: np.ndarray) -> array.array:
    out = array.array("d")
    out.frombytes(np.ascontiguousarray(a, dtype="<f8").tobytes())
    return out


def array_to_multiarray(a: np.ndarray, labels: tuple[str, ...]) -> Float64MultiArray:
    """Pack a real or complex numpy array into a ``Float64MultiArray``.

    Parameters
    ----------
    a : numpy.ndarray
        Array of any shape; complex arrays get a trailing ``re_im`` axis of size 2.
    labels : tuple of str
        One label per axis of ``a``.

    Returns
    -------
    std_msgs.msg.Float64MultiArray
        Row-major data with a standard layout (``data_offset = 0``).

    Raises
    ------
    ResultMessageError
        If the number of labels differs from ``a.ndim``.

    Examples
    --------
    >>> m = array_to_multiarray(np.arange(6.0).reshape(3, 2), ("frequency", "channel"))
    >>> [(d.label, d.size, d.stride) for d in m.layout.dim]
    [('frequency', 3, 6), ('channel', 2, 2)]
    >>> multiarray_to_array(m).shape
    (3, 2)

    """
    a = np.asarray(a)
    if len(labels) != a.ndim:
        raise ResultMessageError(f"array of shape {a.shape} needs {a.ndim} axis labels, got {labels}")
    if np.iscomplexobj(a):
        a = np.stack([a.real, a.imag], axis=-1)
        labels = (*labels, "re_im")
    msg = Float64MultiArray()
    msg.layout = MultiArrayLayout(dim=_dims(a.shape, labels), data_offset=0)
    msg.data = _float64_data(a)
    return msg


def _dims(shape: tuple[int, ...], labels: tuple[str, ...]) -> list[MultiArrayDimension]:
    strides = [int(np.prod(shape[i:], dtype=np.int64)) for i in range(len(shape))]
    return [
        MultiArrayDimension(label=lab, size=int(n), stride=s)
        for lab, n, s in zip(labels, shape, strides, strict=True)
    ]


def multiarray_to_array(msg: Float64MultiArray, where: str = "Float64MultiArray") -> np.ndarray:
    """Unpack a ``Float64MultiArray`` with the standard layout into a numpy array.

    Parameters
    ----------
    msg : std_msgs.msg.Float64MultiArray
        Message written by :func:`array_to_multiarray` (or any row-major layout).
    where : str
        Name for error messages (the topic).

    Returns
    -------
    numpy.ndarray
        float64 array; complex when the last axis is labelled ``re_im``.

    Raises
    ------
    ResultMessageError
        If the strides are not row-major or the data is shorter than the layout says.

    """
    dims = list(msg.layout.dim)
    shape = tuple(int(d.size) for d in dims)
    expected = _dims(shape, tuple(d.label for d in dims))
    if [d.stride for d in dims] != [d.stride for d in expected]:
        raise ResultMessageError(
            f"{where}: strides {[d.stride for d in dims]} are not row-major for shape {shape}"
        )
    offset = int(msg.layout.data_offset)
    count = int(np.prod(shape, dtype=np.int64))
    data = np.frombuffer(memoryview(msg.data), dtype=np.float64) if len(msg.data) else np.empty(0)
    if data.size < offset + count:
        raise ResultMessageError(
            f"{where}: layout needs {offset} + {count} values, message has {data.size}"
        )
    a = data[offset : offset + count].reshape(shape).copy()
    if dims and dims[-1].label == "re_im":
        if shape[-1] != 2:
            raise ResultMessageError(f"{where}: axis re_im has size {shape[-1]}, expected 2")
        a = a[..., 0] + 1j * a[..., 1]
    return a


def statespace_to_multiarray(
    A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray, dt: float
) -> Float64MultiArray:
    """Pack a discrete state-space system into a ``Float64MultiArray``.

    Parameters
    ----------
    A, B, C, D : numpy.ndarray
        Real matrices of shapes ``(n, n)``, ``(n, m)``, ``(p, n)``, ``(p, m)``.
    dt : float
        Sample time in seconds.

    Returns
    -------
    std_msgs.msg.Float64MultiArray
        ``data_offset = 4``: header ``[dt, n, m, p]``, then ``[[A, B], [C, D]]`` row-major.

    Raises
    ------
    ResultMessageError
        If the matrix shapes do not fit together.

    """
    A, B, C, D = (np.atleast_2d(np.asarray(x, dtype=float)) for x in (A, B, C, D))
    n, m, p = A.shape[0], D.shape[1], D.shape[0]
    if A.shape != (n, n) or B.shape != (n, m) or C.shape != (p, n):
        raise ResultMessageError(
            f"state-space shapes do not fit: A {A.shape}, B {B.shape}, C {C.shape}, D {D.shape}"
        )
    S = np.block([[A, B], [C, D]]) if n else D
    msg = Float64MultiArray()
    msg.layout = MultiArrayLayout(dim=_dims(S.shape, ("state+output", "state+input")), data_offset=4)
    msg.data = _float64_data(np.concatenate([[float(dt), n, m, p], S.ravel()]))
    return msg


def multiarray_to_statespace(
    msg: Float64MultiArray, where: str = "state space"
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, float]:
    """Unpack a message written by :func:`statespace_to_multiarray`.

    Parameters
    ----------
    msg : std_msgs.msg.Float64MultiArray
        The message.
    where : str
        Name for error messages (the topic).

    Returns
    -------
    A, B, C, D : numpy.ndarray
        The matrices.
    dt : float
        Sample time.

    Raises
    ------
    ResultMessageError
        If the header is missing or disagrees with the layout.

    """
    if int(msg.layout.data_offset) != len(SS_HEADER) or len(msg.data) < len(SS_HEADER):
        raise ResultMessageError(
            f"{where}: expected data_offset {len(SS_HEADER)} holding {list(SS_HEADER)}, "
            f"got data_offset {msg.layout.data_offset}"
        )
    dt, n, m, p = (float(v) for v in msg.data[:4])
    n, m, p = int(n), int(m), int(p)
    S = multiarray_to_array(msg, where)
    if S.shape != (n + p, n + m):
        raise ResultMessageError(
            f"{where}: header says n={n}, m={m}, p={p} but the matrix is {S.shape}"
        )
    return S[:n, :n], S[:n, n:], S[n:, :n], S[n:, n:], dt


def results_to_messages(results: Any) -> dict[str, Any]:
    """Convert a complete :class:`~rcrid_nodes.results.Results` into result messages.

    Parameters
    ----------
    results : rcrid_nodes.results.Results
        Results of :func:`rcrid_nodes.pipeline.identify`.

    Returns
    -------
    dict of str to message
        Topic -> message, in the order of :data:`RESULT_TOPICS` (summary last).

    Raises
    ------
    ResultMessageError
        If a value the topics promise is missing from the results (named by key), so that
        incomplete results are never published.

    """
    summary, arrays = results.summary, results.arrays
    try:
        headline = results.headline
    except ResultsFormatError as exc:
        raise ResultMessageError(f"{exc} (needed for the result topics)") from None
    out: dict[str, Any] = {}
    for topic, key in SCALAR_TOPICS.items():
        out[topic] = Float64(data=float(getattr(headline, key)))
    dt = headline.sample_time
    if not math.isfinite(dt):
        raise ResultMessageError("results summary lacks 'sample_time' needed for the models")
    for topic, name in MODEL_TOPICS.items():
        missing = [f"{name}_{x}" for x in "ABCD" if f"{name}_{x}" not in arrays]
        if missing:
            raise ResultMessageError(f"results arrays lack {missing} needed for {topic}")
        out[topic] = statespace_to_multiarray(*(arrays[f"{name}_{x}"] for x in "ABCD"), dt)
    for topic, (key, labels) in ARRAY_TOPICS.items():
        if key not in arrays:
            raise ResultMessageError(f"results arrays lack {key!r} needed for {topic}")
        try:
            out[topic] = array_to_multiarray(arrays[key], labels)
        except ResultMessageError as exc:
            raise ResultMessageError(f"{topic}: {exc}") from None
    doc = dict(summary)
    doc["complete"] = True
    doc["result_topics"] = list(RESULT_TOPICS)
    out[TOPIC_SUMMARY] = String(data=json.dumps(to_jsonable(doc), sort_keys=True))
    return out


def messages_to_results(messages: Mapping[str, Any]) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """Rebuild ``(summary, arrays)`` of a Results from received result messages.

    Parameters
    ----------
    messages : mapping of str to message
        Topic -> last message received on it (every topic of :data:`RESULT_TOPICS`).

    Returns
    -------
    summary : dict
        ``Results.summary`` (plus ``complete`` and ``result_topics``).
    arrays : dict of str to numpy.ndarray
        The published arrays, models as ``<name>_A`` ... ``<name>_D``.

    Raises
    ------
    ResultMessageError
        If a topic is missing or the summary is not marked complete.

    """
    missing = [t for t in RESULT_TOPICS if t not in messages]
    if missing:
        raise ResultMessageError(f"result topics not received: {missing}")
    summary = from_jsonable(json.loads(messages[TOPIC_SUMMARY].data))
    if summary.get("complete") is not True:
        raise ResultMessageError(f"{TOPIC_SUMMARY}: results are not marked complete")
    for topic, key in SCALAR_TOPICS.items():
        value = float(messages[topic].data)
        if not (value == summary[key] or (math.isnan(value) and math.isnan(summary[key]))):
            raise ResultMessageError(f"{topic} = {value!r} disagrees with summary {key} = {summary[key]!r}")
    arrays: dict[str, np.ndarray] = {}
    for topic, name in MODEL_TOPICS.items():
        A, B, C, D, _ = multiarray_to_statespace(messages[topic], topic)
        arrays.update({f"{name}_A": A, f"{name}_B": B, f"{name}_C": C, f"{name}_D": D})
    for topic, (key, _labels) in ARRAY_TOPICS.items():
        arrays[key] = multiarray_to_array(messages[topic], topic)
    return summary, arrays
