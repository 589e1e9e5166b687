"""Live view of a run in Foxglove: signals, progress, the FRF as it forms, the final bounds.

A Foxglove WebSocket server (the ``foxglove-sdk`` package) bound to 127.0.0.1 only, fed by
the identification node from the samples it collects anyway (issue 12 item 4): the rig's
blocks (``/stage/block``, ``/excitation/block``, 0.1 s each), unpacked by the collector into
the four signals; the view adds no subscription of its own. Open the
printed URL in Foxglove (``Open connection`` -> ``Foxglove WebSocket`` -> the URL, or the
printed app link). Channels (JSON encoding, one JSON schema each; :data:`CHANNELS`):

======================  ================================================================
channel                 content
======================  ================================================================
``/live/stage/y``       ``{k, t, values: [y_1, ..., y_n]}`` every ``decimation``-th sample
                        (one value per axis of the plan, ``t = k Ts`` with the plan's Ts)
``/live/stage/u``       the same for u (and ``/live/excitation/r1``, ``/live/excitation/r2``)
``/live/progress``      samples complete on every topic, experiment, period, state
``/live/frf``           plant FRF ``P = T_r1 [C I]`` of each experiment group once its
                        samples are complete: ``axes``, ``f_hz`` and ``P<i><j>_db`` for
                        output ``i`` and input ``j`` in ``1 .. n`` (closed-loop estimate of
                        :func:`rcrid_nodes.frf.closed_loop_frf`)
``/live/bounds``        the set's guaranteed gain bounds ``alpha_sv_db``, ``beta_sv_db`` and
                        the nominal singular values over ``f_hz`` (published once)
``/live/summary``       gamma, J, J_bound, J_wc, guaranteed, informative, warnings
======================  ================================================================

Sample messages carry the experiment time ``t = k Ts`` as their log time, so Foxglove's plot
panel shows the signals on the experiment's own time axis. The view never holds up the rig:
it reads what the collector already has, and a client that connects late misses what was
sent before (the server keeps no backlog).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from rcrid_nodes.topics import SAMPLES

#: The only interface the server binds (DDS and the live view stay on this machine).
HOST = "127.0.0.1"
#: Foxglove's default WebSocket port; 0 asks the system for a free one.
DEFAULT_PORT = 8765
#: Every ``DEFAULT_DECIMATION``-th sample is streamed (100 Hz of a 2.5 kHz rig).
DEFAULT_DECIMATION = 25
#: Most frequency points of a bounds message (the envelope is subsampled beyond).
MAX_BOUND_POINTS = 4000
#: Most axes of a plan (docs/any_stage.md): the FRF schema names ``P11_db`` .. ``P88_db``.
MAX_AXES = 8

_NUM = {"type": "number"}
_NUMS = {"type": "array", "items": _NUM}
_SAMPLE = {"type": "object", "properties": {"k": {"type": "integer"}, "t": _NUM,
                                             "values": _NUMS}}
#: Rig sample topic -> live channel (``/live`` + the topic, :data:`rcrid_nodes.topics.SAMPLES`).
SAMPLE_CHANNELS: dict[str, str] = {t.name: f"/live{t.name}" for t in SAMPLES}

#: Channel topic -> JSON schema.
CHANNELS: dict[str, dict[str, Any]] = {
    **dict.fromkeys(SAMPLE_CHANNELS.values(), _SAMPLE),
    "/live/progress": {"type": "object", "properties": {
        "received": {"type": "integer"}, "total": {"type": "integer"}, "fraction": _NUM,
        "experiment": {"type": "string"}, "period": {"type": "integer"},
        "steady": {"type": "boolean"}, "state": {"type": "string"}}},
    "/live/frf": {"type": "object", "properties": {
        "experiments": {"type": "array", "items": {"type": "string"}},
        "purpose": {"type": "string"}, "condition": {"type": "string"},
        "axes": {"type": "array", "items": {"type": "string"}}, "f_hz": _NUMS,
        **{f"P{i}{j}_db": _NUMS for i in range(1, MAX_AXES + 1)
           for j in range(1, MAX_AXES + 1)}}},
    "/live/bounds": {"type": "object", "properties": {
        "f_hz": _NUMS, "alpha_sv_db": _NUMS, "beta_sv_db": _NUMS,
        "nominal_sv_max_db": _NUMS, "nominal_sv_min_db": _NUMS}},
    "/live/summary": {"type": "object"},
}

_SUMMARY_KEYS = ("gamma", "gamma_lines", "gamma_guaranteed", "informative", "J_nominal",
                 "J_bound", "J_wc", "order", "warnings")


class LiveViewError(RuntimeError):
    """The live-view server could not start (port taken, foxglove-sdk missing)."""


def _db(x: np.ndarray) -> list[float | None]:
    """20 log10 |x|, with None (JSON null) where it is not finite (0 or inf)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        d = 20.0 * np.log10(np.abs(np.asarray(x)).astype(float))
    return [float(v) if math.isfinite(v) else None for v in d.ravel()]


def _finite(x: Any) -> Any:
    """A summary value as strict JSON (non-finite floats as strings, like results.json)."""
    if isinstance(x, float) and not math.isfinite(x):
        return str(x)
    if isinstance(x, (list, tuple)):
        return [_finite(v) for v in x]
    return x


class LiveView:
    """A Foxglove WebSocket server on 127.0.0.1 with rcrid's live channels.

    Parameters
    ----------
    port : int
        TCP port; 0 lets the system choose. If ``port`` is taken, a free port is used
        instead (``port_fallback``) and :attr:`port` says which.
    name : str
        Server name shown by Foxglove.
    port_fallback : bool
        Use a free port when ``port`` is taken (default) instead of raising.

    Raises
    ------
    LiveViewError
        When no server could be started.
    """

    def __init__(self, port: int = DEFAULT_PORT, name: str = "rcrid",
                 port_fallback: bool = True) -> None:
        try:
            import foxglove
        except ImportError as exc:  # pinned in requirements.txt; a partial install
            raise LiveViewError(f"live view needs the foxglove-sdk package: {exc}") from None
        if not 0 <= int(port) <= 65535:
            raise LiveViewError(f"live view port must be in 0..65535, got {port}")
        self._ctx = foxglove.Context()
        try:
            self._server = foxglove.start_server(name=name, host=HOST, port=int(port),
                                                 context=self._ctx)
        except Exception as exc:
            if not port_fallback or port == 0:
                raise LiveViewError(f"live view: cannot serve on {HOST}:{port}: {exc}") from None
            self._server = foxglove.start_server(name=name, host=HOST, port=0, context=self._ctx)
        self.port = int(self._server.port)
        self._channels = {t: foxglove.Channel(t, schema=s, context=self._ctx)
                          for t, s in CHANNELS.items()}

    @property
    def url(self) -> str:
        """``ws://127.0.0.1:<port>``, the address a Foxglove client connects to."""
        return f"ws://{HOST}:{self.port}"

    @property
    def app_url(self) -> str:
        """Link that opens this server in the Foxglove app."""
        return str(self._server.app_url())

    def log(self, channel: str, message: Mapping[str, Any], t: float | None = None) -> None:
        """Send ``message`` on ``channel`` (log time ``t`` in seconds, default now)."""
        kw = {} if t is None else {"log_time": int(round(t * 1e9))}
        self._channels[channel].log(dict(message), **kw)

    def log_samples(self, topic: str, k0: int, values: np.ndarray, decimation: int,
                    sample_time: float) -> None:
        """Stream every ``decimation``-th sample of ``topic`` (exact values, as recorded).

        ``values`` holds the samples ``k0 .. k0 + len(values) - 1`` (one column per axis);
        those whose index is a multiple of ``decimation`` are sent, at ``t = k *
        sample_time``.
        """
        channel = SAMPLE_CHANNELS[topic]
        first = -(-k0 // decimation) * decimation
        for k in range(first, k0 + len(values), decimation):
            t = k * sample_time
            self.log(channel, {"k": k, "t": t, "values": [float(v) for v in values[k - k0]]},
                     t=t)

    #: Seconds :meth:`close` leaves the server to send what was logged last (the final
    #: bounds and summary; the identification node closes right after logging them).
    DRAIN_SECONDS = 0.3

    def close(self) -> None:
        """Stop the server, after letting it send the messages logged last."""
        import time

        time.sleep(self.DRAIN_SECONDS)
        self._server.stop()


@dataclass
class LiveFeeder:
    """Feeds a :class:`LiveView` from a :class:`~rcrid_nodes.collector.SampleCollector`.

    Call :meth:`update` periodically (the identification node does, at its status rate or
    faster): it streams the new samples (decimated), the progress and, once every sample of
    an experiment group is in, the group's plant FRF. :meth:`publish_results` sends the
    bounds and the summary at the end.
    """

    view: LiveView
    decimation: int = DEFAULT_DECIMATION
    sent: dict[str, int] = field(default_factory=dict)
    frf_done: set[tuple[str, ...]] = field(default_factory=set)
    frf_errors: dict[tuple[str, ...], str] = field(default_factory=dict)

    def update(self, collector: Any, state: str) -> None:
        """Stream what arrived since the last call."""
        counts = collector.counts()
        plan = collector.plan
        if plan is not None:
            for topic, n in counts.items():
                k0 = self.sent.get(topic, 0)
                if n > k0:
                    self.view.log_samples(topic, k0, collector.values(topic)[k0:n],
                                          self.decimation, plan.sample_time)
                    self.sent[topic] = n
        p = collector.progress()
        self.view.log("/live/progress", {
            "received": p.received, "total": p.total, "fraction": p.fraction,
            "experiment": p.experiment, "period": p.period, "steady": p.steady, "state": state})
        if plan is not None and collector.controller is not None:
            self._frfs(collector, p.received)

    def _frfs(self, collector: Any, received: int) -> None:
        """Send the plant FRF of every experiment group complete in ``received`` samples.

        Groups as the pipeline forms them: purpose, condition, period length.
        """
        from types import SimpleNamespace

        from rcrid_nodes.collector import SAMPLE_FIELDS
        from rcrid_nodes.errors import RcridError
        from rcrid_nodes.frf import closed_loop_frf

        groups: dict[tuple[str, str, int], list[Any]] = {}
        for e in collector.plan.experiments:
            groups.setdefault((e.purpose, e.condition, e.period_samples), []).append(e)
        for (purpose, condition, _), exps in groups.items():
            names = tuple(e.name for e in exps)
            if names in self.frf_done or max(e.stop_sample for e in exps) > received:
                continue
            self.frf_done.add(names)
            plan = collector.plan
            record = SimpleNamespace(
                plan=plan, controller=collector.controller, source=collector.source,
                sample_time=plan.sample_time, n_axes=plan.n_axes,
                **{f: collector.values(t) for t, f in SAMPLE_FIELDS.items()})
            try:
                frf = closed_loop_frf(record, experiments=names)
            except RcridError as exc:  # e.g. one experiment alone is not identifiable
                self.frf_errors[names] = str(exc)
                continue
            P = frf.plant
            self.view.log("/live/frf", {
                "experiments": list(names), "purpose": purpose, "condition": condition,
                "axes": list(plan.axes), "f_hz": frf.f.tolist(),
                **{f"P{i + 1}{j + 1}_db": _db(P[:, i, j]) for i in range(P.shape[1])
                   for j in range(P.shape[2])}})

    def publish_results(self, summary: Mapping[str, Any], arrays: Mapping[str, np.ndarray]) -> None:
        """Send the set's guaranteed gain bounds and the summary (end of the run)."""
        f = np.asarray(arrays["f_grid"], dtype=float)
        idx = np.arange(f.size)
        if f.size > MAX_BOUND_POINTS:
            idx = np.unique(np.linspace(0, f.size - 1, MAX_BOUND_POINTS).round().astype(int))
        sv = np.asarray(arrays["sv_nominal"], dtype=float)[idx]
        self.view.log("/live/bounds", {
            "f_hz": f[idx].tolist(),
            "alpha_sv_db": _db(np.asarray(arrays["alpha_sv"])[idx]),
            "beta_sv_db": _db(np.asarray(arrays["beta_sv"])[idx]),
            "nominal_sv_max_db": _db(sv[:, 0]), "nominal_sv_min_db": _db(sv[:, -1])})
        self.view.log("/live/summary", {k: _finite(summary[k]) for k in _SUMMARY_KEYS
                                        if k in summary})
