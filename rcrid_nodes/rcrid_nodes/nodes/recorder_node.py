"""Recorder node: the experiment's block topics, serialized as received, into a rosbag2 MCAP bag.

Subscribes raw (``raw=True``) to the two block topics ``/stage/block`` (y, u) and
``/excitation/block`` (r2, r1) with ``LISTENER_QOS`` (reliable, keep-all: a lagging
recorder is never overwritten, the writers resend) and to the latched
``/experiment/plan`` and ``/controller/cexp`` (:data:`rcrid_nodes.topics.RECORDED`); the
per-sample loop topics ``/stage/y`` and ``/stage/u`` are not recorded (the blocks carry
the same samples). Writes with :class:`rcrid_nodes.bag.BagWriter` to
``<output_dir>/<bag_name>/``, each block logged at its stamp ``k0 * Ts``.  The sample
indices of every block are checked (its first index on the grid ``k * Ts`` of the plan's
``Ts``, from the latched plan, following the previous block without a gap; blocks that
come before the plan are checked once it is there), so a dropped, duplicated or
reordered block is counted and reported (``/recorder/status``, the runner's status
line), never silent.  SIGINT / SIGTERM finalise the bag (summary,
``metadata.yaml``); chunks are flushed at least every second, so a SIGKILL loses at most the last second.

The runner gets one machine-readable line per status tick (:mod:`rcrid_nodes.runner_link`,
not stdout): ``RCRID_READY {json}`` once, then ``RCRID_STATUS {json}``.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from datetime import datetime
from pathlib import Path

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.node import Node
from rclpy.qos import ReliabilityPolicy

from rcrid_nodes.bag import BagWriter
from rcrid_nodes.cdr import block_span, decode_string, sample_time_ns
from rcrid_nodes.errors import BagError, CdrError, RcridError
from rcrid_nodes.qos import (
    READER_QOS,
    RECORDED_TOPICS,
    STATUS_QOS,
    TOPIC_PLAN,
    TOPIC_QOS,
    TOPIC_STATUS,
    message_class,
)
from rcrid_nodes.rawio import (
    ConfigError,
    ParamSpec,
    RawLoop,
    StopRequest,
    declare_checked,
    node_main,
)
from rcrid_nodes.runner_link import READY_MARK, STATUS_MARK, send
from rcrid_nodes.topics import RECORDED

PARAMETERS = (
    ParamSpec("output_dir", "bags", "directory the bag directory is created in"),
    ParamSpec("bag_name", "", "bag directory name; empty: rcrid_<date>_<time>"),
    ParamSpec("status_period", 0.5, "period of /recorder/status and of chunk flushes [s]",
              0.05, 10.0),
    ParamSpec("poll_period", 0.02, "sleep between batches of messages (DDS queues them; "
              "fewer wake-ups on the lockstep cores) [s]", 0.0, 0.1),
    ParamSpec("compression", "zstd", "MCAP chunk compression", choices=("zstd", "lz4", "none")),
)

_LATCHED = tuple(t.name for t in RECORDED if t.is_latched)  # plan, controller
#: Smallest sample-topic subscription depth accepted: 1 s of lag at 2.5 kHz.
MIN_DEPTH = 2500


class TopicTally:
    """Count and index check of one recorded topic.

    ``count`` is the samples received (a block counts its points), ``last`` the last
    sample index. The index of a stamp needs the plan's ``Ts``: stamps seen before it are
    kept (``pending``) and checked by :meth:`set_sample_time`.
    """

    __slots__ = ("count", "last", "faults", "first_fault", "conflict", "ts_ns", "pending")

    def __init__(self) -> None:
        self.count = 0
        self.last = -1
        self.faults = 0
        self.first_fault = ""
        self.conflict = ""  # latched topics: a second, different message (named)
        self.ts_ns = 0  # the plan's Ts [ns]; 0 before the plan arrived
        self.pending: list[int] = []

    def stamp(self, t_ns: int, points: int = 1) -> None:
        """Check a stamp of ``points`` samples: first index ``last + 1`` on the ``Ts`` grid."""
        self.count += points
        if not self.ts_ns:
            self.pending.append((t_ns, points))
            return
        k, rem = divmod(t_ns, self.ts_ns)
        if rem or k != self.last + 1:
            self.faults += 1
            if not self.first_fault:
                self.first_fault = (f"sample {k} after {self.last}" if not rem else
                                    f"stamp {t_ns} ns off the Ts grid ({self.ts_ns} ns)")
        self.last = k + points - 1

    def fault(self, what: str) -> None:
        """Count a message that could not be checked (named in ``first_fault``)."""
        self.faults += 1
        if not self.first_fault:
            self.first_fault = what

    def set_sample_time(self, ts_ns: int) -> None:
        """The plan's ``Ts`` arrived: check the stamps seen so far."""
        self.ts_ns = ts_ns
        pending, self.pending = self.pending, []
        self.count -= sum(m for _, m in pending)
        for t_ns, m in pending:
            self.stamp(t_ns, m)

    def as_dict(self) -> dict[str, object]:
        """JSON-safe summary."""
        return {"count": self.count, "last": self.last, "faults": self.faults,
                "first_fault": self.first_fault, "conflict": self.conflict}


def bag_directory(output_dir: str, bag_name: str) -> Path:
    """Bag directory ``output_dir/bag_name`` (timestamped name if empty), name checked.

    Raises
    ------
    ConfigError
        If the name is not a plain directory name (no path separators, not ``.``/``..``).
    """
    name = bag_name or datetime.now().strftime("rcrid_%Y%m%d_%H%M%S")
    if "/" in name or "\\" in name or name in (".", "..") or name.startswith("."):
        raise ConfigError(f"recorder_node: parameter 'bag_name' = {name!r} must be a plain "
                          "directory name (no '/', not starting with '.')")
    return Path(output_dir) / name


class RecorderNode(Node):
    """Writes the experiment topics to an MCAP bag and reports what it has."""

    def __init__(self) -> None:
        super().__init__("recorder_node")
        p = declare_checked(self, PARAMETERS)
        self.bag_dir = bag_directory(p["output_dir"], p["bag_name"])
        qos_names = {t: ("latched" if t in _LATCHED else "experiment") for t in RECORDED_TOPICS}
        try:
            self._writer = BagWriter(self.bag_dir, dict(RECORDED_TOPICS), qos_names,
                                     compression=None if p["compression"] == "none"
                                     else p["compression"])
        except (BagError, OSError) as exc:
            raise ConfigError(f"recorder_node: cannot create bag {self.bag_dir}: {exc}") from exc
        self._status_period = p["status_period"]
        self._poll_period = p["poll_period"]
        self._tally = {topic: TopicTally() for topic in RECORDED_TOPICS}
        self._status_pub = self.create_publisher(DiagnosticArray, TOPIC_STATUS, STATUS_QOS)
        self._loop = RawLoop(self)
        for topic, type_name in RECORDED_TOPICS.items():
            handler = (self._latched_handler(topic) if topic in _LATCHED
                       else self._sample_handler(topic))
            self._loop.subscribe(message_class(type_name), topic, READER_QOS[topic], handler)
        for topic in RECORDED_TOPICS:  # lossless by construction, checked here
            qos = TOPIC_QOS[topic]
            if qos.reliability != ReliabilityPolicy.RELIABLE or (
                    topic not in _LATCHED and qos.depth < MIN_DEPTH):
                raise ConfigError(f"recorder_node: {topic}: subscription QoS must be reliable "
                                  f"with depth >= {MIN_DEPTH}, got {qos}")
        self._qos_checked: set[str] = set()
        self.get_logger().info(f"recording {len(RECORDED_TOPICS)} topics to {self.bag_dir}")

    def _sample_handler(self, topic: str) -> Callable[[bytes], None]:
        tally, write = self._tally[topic], self._writer.write

        def on_block(raw: bytes) -> None:
            # log time = the block's own stamp k0*Ts: the bag is in sim time, deterministic
            try:
                sec, nanosec, points = block_span(raw)
            except CdrError as exc:
                tally.fault(f"undecodable block: {exc}")
                return
            t_ns = sec * 1_000_000_000 + nanosec
            write(topic, t_ns, raw)
            tally.stamp(t_ns, points)

        return on_block

    def _latched_handler(self, topic: str) -> Callable[[bytes], None]:
        """Plan / controller: recorded; a second, different message is a named conflict.

        The bag then holds both (evidence; ``read_bag`` refuses it) and the status line
        carries ``conflict`` for the runner, which fails the run naming the topic.
        Identical re-publications (a node's own latched message seen again) are fine.
        """
        tally = self._tally[topic]
        first: list[str] = []

        def on_latched(raw: bytes) -> None:
            text = decode_string(raw)
            self._writer.write(topic, 0, raw)  # describes the run: before sample 0
            tally.count += 1
            tally.last = 0
            if not first:
                first.append(text)
                if topic == TOPIC_PLAN:
                    self._plan_arrived(text)
            elif text != first[0] and not tally.conflict:
                tally.conflict = (f"a second, different message on the latched {topic} "
                                  f"(message {tally.count}: {len(text)} characters, the first "
                                  f"{len(first[0])}): one plan and one controller per bag")
                self.get_logger().error(f"recorder_node: {tally.conflict}")

        return on_latched

    def _plan_arrived(self, text: str) -> None:
        """The first plan: its ``Ts`` is the stamp grid of every sample topic.

        A plan that does not parse is recorded all the same (the bag is the evidence)
        and named as the plan topic's conflict, which fails the run.
        """
        from rcrid_nodes.plan import Plan

        try:
            ts_ns = sample_time_ns(Plan.from_json(text).sample_time)
        except RcridError as exc:
            self._tally[TOPIC_PLAN].conflict = f"not a valid resolved plan: {exc}"
            return
        for topic, tally in self._tally.items():
            if topic not in _LATCHED:
                tally.set_sample_time(ts_ns)

    def check_publishers(self) -> None:
        """Once per topic: every publisher must offer reliable QoS (else samples may drop)."""
        for topic, tally in self._tally.items():
            if topic in self._qos_checked:
                continue
            infos = self.get_publishers_info_by_topic(topic)
            if not infos:
                continue
            self._qos_checked.add(topic)
            for info in infos:
                if info.qos_profile.reliability != ReliabilityPolicy.RELIABLE:
                    tally.faults += 1
                    tally.first_fault = (f"publisher {info.node_name} offers "
                                         f"{info.qos_profile.reliability.name} QoS")

    def status(self, final: bool = False) -> dict[str, object]:
        """Counts, last index and index faults per topic (the runner's progress source)."""
        return {"node": self.get_name(), "bag": str(self.bag_dir), "final": final,
                "time": time.time(),
                "topics": {t: tally.as_dict() for t, tally in self._tally.items()}}

    def publish_status(self, final: bool = False) -> None:
        """Publish ``/recorder/status`` and print the status line for the runner."""
        st = self.status(final)
        faults = sum(t.faults for t in self._tally.values())
        msg = DiagnosticArray()
        msg.header.stamp = self.get_clock().now().to_msg()
        values = [KeyValue(key="bag", value=str(self.bag_dir))]
        for topic, tally in self._tally.items():
            values += [KeyValue(key=f"{topic} count", value=str(tally.count)),
                       KeyValue(key=f"{topic} last", value=str(tally.last)),
                       KeyValue(key=f"{topic} faults", value=str(tally.faults))]
        msg.status = [DiagnosticStatus(
            level=DiagnosticStatus.OK if faults == 0 else DiagnosticStatus.ERROR,
            name="recorder_node", hardware_id="rcrid",
            message=("finalised" if final else "recording") +
                    ("" if faults == 0 else f"; {faults} sample index faults"),
            values=values)]
        self._status_pub.publish(msg)
        send(STATUS_MARK, st)

    def run(self, stop: StopRequest) -> bool:
        """Record until SIGINT / SIGTERM, then finalise the bag; True when finalised."""
        send(READY_MARK, self.status())
        spin_once = self._loop.spin_once
        next_tick = time.monotonic()
        written = 0
        try:
            while not stop.requested:
                n = spin_once(0.05)
                written += n
                if n and self._poll_period:
                    time.sleep(self._poll_period)  # the reader queues (depth 5000) meanwhile
                now = time.monotonic()
                if now >= next_tick:
                    next_tick = now + self._status_period
                    if written:
                        self._writer.flush()  # a completed chunk survives a SIGKILL
                        written = 0
                    self.check_publishers()
                    self.publish_status()
            while spin_once(0.0):  # what is already queued still goes in
                pass
        finally:
            self._writer.close()
            self._loop.close()
        self.publish_status(final=True)
        self.get_logger().info(f"bag finalised: {self.bag_dir}")
        return True


def main(args: list[str] | None = None) -> None:
    """Console script ``recorder_node``."""
    sys.exit(node_main(RecorderNode, args))


if __name__ == "__main__":
    main()
