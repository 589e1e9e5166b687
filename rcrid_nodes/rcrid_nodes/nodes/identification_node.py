"""Identification node: experiment topics in, the model set and its bounds out (issue 5).

Subscribes (serialized, ``raw=True``) to the plan, the controller and the two block
topics (``/stage/block``: y, u; ``/excitation/block``: r2, r1; one message per 0.1 s of
samples, never the per-sample loop topics), collects the run with
:class:`~rcrid_nodes.collector.SampleCollector` (every index checked), and once the plan
is complete runs :func:`rcrid_nodes.pipeline.identify` on the resulting
:class:`~rcrid_nodes.record.ExperimentRecord` in a worker thread while the node keeps
spinning. Results go to latched topics (:mod:`rcrid_nodes.result_msgs`, documented in
``docs/results_format.md``) and to ``results_dir`` through ``Results.save``; the status is a
``diagnostic_msgs/DiagnosticArray`` on ``/rcrid/status``.

All or nothing: results are published only after the pipeline finished, every message was
built and the files were written; any failure publishes an ERROR status naming it and no
result topic at all.

Fit during the run (``fit_during_run``, default on): as soon as every sample of the
identification experiments arrived, and validation experiments are still to come, a
second worker thread runs :func:`rcrid_nodes.pipeline.identify_nominal` (steps 1-3: the
factorizations, the identification FRF and the fit) on a snapshot of the run. The
pipeline keeps that result under a digest of everything it depends on (plan, options,
Cexp and the identification samples), so :func:`~rcrid_nodes.pipeline.identify` after the
last sample takes it instead of fitting again: the same numbers, about a second sooner
(results timings: ``fit (same data as before)``). Should the early fit fail, the one
after the run repeats it and reports the error.

Parameters (``ros2 param describe`` shows the ranges): ``results_dir``, ``write_plots``,
``config``, ``source``, ``status_period``, ``exit_when_done``, ``fit_during_run``,
``live_view``, ``live_view_port``, ``live_view_decimation`` (:mod:`rcrid_nodes.live_view`).
"""

from __future__ import annotations

import threading
import time
import traceback
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.node import Node

from rcrid_nodes import result_msgs
from rcrid_nodes.collector import CONTROLLER_TOPIC, PLAN_TOPIC, SampleCollector
from rcrid_nodes.errors import RcridError
from rcrid_nodes.live_view import DEFAULT_DECIMATION, DEFAULT_PORT
from rcrid_nodes.qos import LATCHED_QOS, LISTENER_QOS, message_class
from rcrid_nodes.rawio import ParamSpec, RawLoop, RigError, StopRequest, declare_checked, node_main
from rcrid_nodes.topics import TOPICS, by_name

PARAMS = (
    ParamSpec("results_dir", "results/live", "folder the results files are written to ('' = none)"),
    ParamSpec("write_plots", True, "also write the PNG plots into results_dir"),
    ParamSpec("config", "", "pipeline configuration file (YAML/JSON; '' = defaults)"),
    ParamSpec("source", "live", "name of the data source recorded in the results"),
    ParamSpec("status_period", 0.5, "seconds between status messages", low=0.05, high=60.0),
    ParamSpec("exit_when_done", False, "exit after publishing the results (or an error)"),
    ParamSpec("fit_during_run", True, "fit the nominal model as soon as the identification "
              "experiments are complete, while the validation experiments run (same results, "
              "sooner after the last sample)"),
    ParamSpec("live_view", False, "serve the live view (Foxglove WebSocket on 127.0.0.1)"),
    ParamSpec("live_view_port", DEFAULT_PORT, "live view TCP port (0 = any free; a taken "
              "port falls back to a free one)", low=0, high=65535),
    ParamSpec("live_view_decimation", DEFAULT_DECIMATION, "live view streams every n-th "
              "sample", low=1, high=100000),
)

#: Seconds between live-view updates (10 Hz).
LIVE_PERIOD = 0.1

#: Topic -> message type of every subscription: the plan, the controller and the two
#: block topics (:data:`rcrid_nodes.topics.TOPICS`).
INPUT_TOPICS: dict[str, str] = {
    t.name: t.msgtype for t in TOPICS if t.is_block or t.name in (PLAN_TOPIC, CONTROLLER_TOPIC)
}


class IdentificationNode(Node):
    """Collect a run, identify it in a worker thread, publish results and status."""

    def __init__(self) -> None:
        super().__init__("identification", automatically_declare_parameters_from_overrides=False)
        self.params = declare_checked(self, PARAMS)
        self.config = _load_config(self.params["config"])
        self.collector = SampleCollector(self.params["source"])
        self.loop = RawLoop(self)
        for topic, msg_type in INPUT_TOPICS.items():
            qos = LISTENER_QOS if by_name(topic).is_block else LATCHED_QOS
            self.loop.subscribe(message_class(msg_type), topic, qos,
                                lambda buf, t=topic: self.on_message(t, buf))
        self.status_pub = self.create_publisher(DiagnosticArray, result_msgs.TOPIC_STATUS, LATCHED_QOS)
        self.result_pubs = {
            topic: self.create_publisher(msg_type, topic, LATCHED_QOS)
            for topic, msg_type in result_msgs.RESULT_TOPICS.items()
        }
        self.state = "waiting"  # waiting | collecting | identifying | done | error
        self.detail = "waiting for the plan on " + PLAN_TOPIC
        self.extra: dict[str, str] = {}
        self.stage = ("", 0.0)  # pipeline progress, written by the worker thread
        self.worker: threading.Thread | None = None
        self.outcome: tuple[Any, str | None] | None = None  # (results, error) from the worker
        self.early_fit: threading.Thread | None = None  # fit_during_run's worker
        self.early_fit_considered = not self.params["fit_during_run"]
        self.t_identify = 0.0
        self.live = self._start_live_view()
        self.next_live = 0.0
        self.get_logger().info(f"listening on {', '.join(INPUT_TOPICS)}; waiting for the plan")

    def _start_live_view(self) -> Any:
        """The :class:`~rcrid_nodes.live_view.LiveFeeder` (None without ``live_view``)."""
        if not self.params["live_view"]:
            return None
        from rcrid_nodes.live_view import LiveFeeder, LiveView, LiveViewError
        from rcrid_nodes.rawio import ConfigError

        try:
            view = LiveView(self.params["live_view_port"])
        except LiveViewError as exc:
            raise ConfigError(f"identification: {exc}") from None
        self.extra["live_view_url"] = view.url
        self.get_logger().info(f"live view: {view.url} (Foxglove app: {view.app_url})")
        return LiveFeeder(view, self.params["live_view_decimation"])

    def live_view(self, method: str, *args: Any) -> None:
        """Call a :class:`~rcrid_nodes.live_view.LiveFeeder` method.

        A failure of the view is logged and ends the view, never the identification.
        """
        if self.live is None:
            return
        try:
            getattr(self.live, method)(*args)
        except Exception as exc:
            self.get_logger().warning(f"live view stopped: {type(exc).__name__}: {exc}")
            self.extra["live_view_url"] = f"stopped: {type(exc).__name__}"
            self.live.view.close()
            self.live = None

    def on_message(self, topic: str, buf: bytes) -> None:
        """Hand a serialized experiment message to the collector (raw subscription handler)."""
        if self.state not in ("waiting", "collecting"):
            return
        try:
            self.collector.add(topic, buf)
        except RcridError as exc:
            self.fail(str(exc))
            return
        if self.state == "waiting" and self.collector.plan is not None:
            self.state = "collecting"
            self.publish_status()  # every state is published at least once (a block bag
            # replays in well under one status period)

    def run(self, stop: StopRequest) -> bool:
        """Spin until stopped (or until done / failed with ``exit_when_done``)."""
        next_status = 0.0
        while not stop.requested:
            self.loop.spin_once(0.05)
            if self.state == "collecting" and self.collector.complete:
                self.start_identification()
            elif self.state == "collecting" and not self.early_fit_considered:
                self.maybe_fit_early()
            if self.worker is not None and not self.worker.is_alive() and self.outcome is not None:
                self.finish_identification()
            now = time.monotonic()
            if self.live is not None and now >= self.next_live:
                self.live_view("update", self.collector, self.state)
                self.next_live = now + LIVE_PERIOD
            if now >= next_status:
                if self.state in ("waiting", "collecting"):
                    self.check_publisher_types()
                self.publish_status()
                next_status = now + self.params["status_period"]
            if self.params["exit_when_done"] and self.state in ("done", "error"):
                self.publish_status()
                self.wait_acked()
                if self.state == "error":
                    raise RigError(f"identification: {self.detail}")
                return True
        return False

    def maybe_fit_early(self) -> None:
        """Start the fit of the nominal model once the identification experiments are in.

        Only while validation experiments are still to come (else the run is about to end
        and :meth:`start_identification` fits anyway); considered once per run.
        """
        c = self.collector
        if not c.experiments_complete("identification"):
            return
        self.early_fit_considered = True
        if max(e.stop_sample for e in c.plan.by_purpose("identification")) >= c.plan.total_samples:
            return  # nothing comes after them
        try:
            record = c.snapshot()
        except RcridError:
            return
        self.get_logger().info("identification experiments complete: fitting the nominal "
                               "model while the validation experiments run")
        self.early_fit = threading.Thread(target=self.fit_early, args=(record,), daemon=True)
        self.early_fit.start()

    def fit_early(self, record: Any) -> None:
        """Worker thread of ``fit_during_run``: steps 1-3, kept by the pipeline for later."""
        try:
            from rcrid_nodes.pipeline import identify_nominal

            t0 = time.monotonic()
            identify_nominal([record], self.config)
            self.get_logger().info(f"nominal model fitted during the run in "
                                   f"{time.monotonic() - t0:.2f} s")
        except Exception as exc:  # the identification after the run repeats it and reports
            self.get_logger().info(f"fit during the run did not complete ({type(exc).__name__}: "
                                   f"{exc}); the identification after the run repeats it")

    def start_identification(self) -> None:
        """Build the record of the complete run and start the pipeline in a worker thread."""
        try:
            record = self.collector.record()
        except RcridError as exc:
            self.fail(str(exc))
            return
        self.state, self.detail = "identifying", "pipeline started"
        self.t_identify = time.monotonic()
        self.worker = threading.Thread(target=self.identify, args=(record,), daemon=True)
        self.worker.start()
        self.publish_status()

    def identify(self, record: Any) -> None:
        """Worker thread: the one pipeline function, errors caught for the status."""
        try:
            from rcrid_nodes.pipeline import identify

            if self.early_fit is not None:  # its fit is the first step's: not twice at once
                self.early_fit.join()
            results = identify([record], self.config, progress=self.on_progress)
            self.outcome = (results, None)
        except Exception as exc:  # any failure must reach the status, never kill silently
            self.get_logger().error(traceback.format_exc())
            self.outcome = (None, f"pipeline failed: {type(exc).__name__}: {exc}")

    def on_progress(self, stage: str, fraction: float) -> None:
        """Pipeline progress callback (worker thread): stored for the status, and logged."""
        self.stage = (str(stage), float(fraction))
        self.get_logger().info(f"identifying: {100 * fraction:3.0f} % {stage}")

    def finish_identification(self) -> None:
        """Convert, write and publish the results, all or nothing."""
        results, error = self.outcome
        self.worker, self.outcome = None, None
        if error is not None:
            self.fail(error)
            return
        try:
            messages = result_msgs.results_to_messages(results)
            if self.params["results_dir"]:
                paths = results.save(self.params["results_dir"], plots=self.params["write_plots"])
                self.extra["results_json"] = str(paths.get("json", ""))
        except Exception as exc:  # conversion or file errors: nothing is published
            self.fail(f"results not published: {type(exc).__name__}: {exc}")
            return
        for topic, msg in messages.items():
            self.result_pubs[topic].publish(msg)
        h = results.headline  # checked by result_messages above
        self.live_view("update", self.collector, "done")
        self.live_view("publish_results", results.summary, results.arrays)
        for key in ("gamma", "J_nominal", "J_bound", "J_wc", "order", "gamma_guaranteed",
                    "informative"):
            self.extra[key] = repr(getattr(h, key))
        warnings = h.warnings
        self.extra["warnings"] = str(len(warnings))
        for i, w in enumerate(warnings):
            self.extra[f"warning {i}"] = w
            self.get_logger().warning(w)
        self.extra["identify_seconds"] = f"{time.monotonic() - self.t_identify:.3f}"
        self.state = "done"
        self.detail = "results published on /rcrid/*" + (
            f"; {len(warnings)} warning(s): the set is "
            f"{'informative' if h.informative else 'UNINFORMATIVE'}, gamma "
            f"{'bounds' if h.gamma_guaranteed else 'is an ESTIMATE of'} ||Du||_inf"
            if warnings else "")
        self.get_logger().info(f"results published: {self.extra}")
        self.publish_status()

    def fail(self, message: str) -> None:
        """Enter the error state: ERROR status, no result published from now on."""
        self.state, self.detail = "error", message
        self.get_logger().error(message)
        self.publish_status()

    def check_publisher_types(self) -> None:
        """Fail, naming it, when an input topic is published with another message type.

        DDS never matches publishers and subscriptions of different types, so a publisher
        of another type (another rig, an old tool) would leave this node waiting without a
        word. Bags of every kind are replayed as blocks by ``player_node``.
        """
        for topic, msg_type in INPUT_TOPICS.items():
            others = sorted({i.topic_type for i in self.get_publishers_info_by_topic(topic)}
                            - {msg_type})
            if others:
                self.fail(f"{topic} is published as {others[0]}, this node takes {msg_type} "
                          "(replay a bag with player_node, which publishes blocks, or analyse "
                          "it with `rcrid analyze`)")
                return

    def publish_status(self) -> None:
        """Publish the current state on ``/rcrid/status``."""
        p = self.collector.progress()
        values = {"state": self.state, "samples_received": str(p.received),
                  "samples_total": str(p.total), "experiment": p.experiment,
                  "period": str(p.period), "steady_state": str(p.steady).lower(),
                  **{f"count {t}": str(n) for t, n in self.collector.counts().items()}}
        message = self.detail
        if self.state == "collecting":
            message = (f"collecting {p.received}/{p.total} samples: experiment {p.experiment!r} "
                       f"period {p.period} ({'steady' if p.steady else 'transient'})")
        elif self.state == "identifying":
            stage, fraction = self.stage
            message = f"identifying: {stage or 'started'} ({100 * fraction:.0f} %)"
            values.update(stage=stage, stage_fraction=f"{fraction:.3f}")
        values.update(self.extra)
        level = (DiagnosticStatus.ERROR if self.state == "error" else
                 DiagnosticStatus.WARN if self.extra.get("warnings", "0") != "0" else
                 DiagnosticStatus.OK)
        status = DiagnosticStatus(level=level, name="rcrid/identification", message=message,
                                  hardware_id="rcrid",
                                  values=[KeyValue(key=k, value=v) for k, v in values.items()])
        array = DiagnosticArray(status=[status])
        array.header.stamp = self.get_clock().now().to_msg()
        self.status_pub.publish(array)

    def wait_acked(self, timeout_s: float = 5.0) -> None:
        """Give latched messages time to reach the matched subscribers before exiting."""
        from rclpy.duration import Duration

        for pub in (self.status_pub, *self.result_pubs.values()):
            pub.wait_for_all_acked(Duration(seconds=timeout_s))

    def destroy_node(self) -> None:
        """Release the wait set before the node."""
        self.loop.close()
        if self.live is not None:
            self.live.view.close()
        super().destroy_node()


def _load_config(path: str) -> Any:
    """Pipeline configuration from ``path`` (``None`` = the pipeline's defaults)."""
    if not path:
        return None
    from rcrid_nodes.pipeline import PipelineConfig
    from rcrid_nodes.rawio import ConfigError

    try:
        return PipelineConfig.from_yaml(path)  # YAML is a superset of JSON
    except (OSError, ValueError) as exc:
        raise ConfigError(f"identification: parameter 'config' = {path!r}: {exc}") from exc


def main(args: list[str] | None = None) -> int:
    """Console script ``identification_node``."""
    return node_main(IdentificationNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
