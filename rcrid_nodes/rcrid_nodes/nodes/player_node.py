"""Player node: replay a recorded bag onto the rig's topics, in blocks, without loss (issue 5).

A bag of the block rig (``/stage/block``, ``/excitation/block``) is read with
:func:`rcrid_nodes.bag.iter_raw_messages` and each message's recorded CDR bytes are
published unchanged (``Publisher.publish(bytes)``), in log-time order, with the QoS the rig
published it with (:data:`rcrid_nodes.qos.TOPIC_QOS`: plan and controller latched, streams
reliable depth 5000). A per-sample bag (JointState of issue 11, or PointStamped /
Vector3Stamped of before) is read with :func:`rcrid_nodes.bag.read_bag` (every index
checked; a bag that breaks the contract is refused naming the error) and published as the
rig publishes it today: the plan and the controller (their recorded bytes), then the
blocks of :func:`rcrid_nodes.topics.block_samples` samples, so the identification node and
the live view take any bag. The recorded ``/clock`` is replayed too, so nodes with
``use_sim_time`` follow the bag's sim time (a bag without ``/clock`` gets one synthesized
from the log times).

No loss: before starting, the player waits until every stream topic has
``wait_for_subscribers`` matched subscriptions. Each stream publisher is reliable with a
history as deep as its topic's message count in the bag (at least the rig's 5000), i.e.
keep-all for the replay: the writer never discards a message before every matched
subscription has acknowledged it, and a subscriber whose queue is full is served again by
the reliable protocol once it has taken messages (measured: a subscriber blocked for 3 s
while 100 000 messages were published at full speed still received every one). At the end
the player waits until every message is acknowledged (``wait_for_all_acked``), then exits 0.
Acknowledgment waits are not used between messages: Fast DDS readers acknowledge on the
writer's periodic heartbeat (3 s), which would cap the replay far below real time.

``rate`` = 1.0 replays in real time (sim time follows wall time), 2.0 twice as fast, 0 as
fast as the publishers and the reliable protocol go.

Parameters: ``bag``, ``rate``, ``wait_for_subscribers``, ``wait_timeout``, ``ack_timeout``.
"""

from __future__ import annotations

import time
from collections.abc import Iterator

import numpy as np
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.publisher import Publisher
from rclpy.qos import QoSProfile
from rosgraph_msgs.msg import Clock

from rcrid_nodes.bag import bag_info, iter_raw_messages, read_bag
from rcrid_nodes.bag_writer import BLOCK_ORDER, record_blocks
from rcrid_nodes.cdr import BlockCodec, encode_clock, sample_time_ns
from rcrid_nodes.errors import BagError
from rcrid_nodes.qos import EXPERIMENT_QOS, LATCHED_QOS, TOPIC_CLOCK, TOPIC_QOS, message_class
from rcrid_nodes.rawio import ConfigError, ParamSpec, RigError, StopRequest, declare_checked, node_main
from rcrid_nodes.recording import (
    BLOCK_TOPICS,
    CONTROLLER_TOPIC,
    PLAN_TOPIC,
    SAMPLE_TOPICS,
    is_block_bag,
)
from rcrid_nodes.topics import block_samples, by_name

PARAMS = (
    ParamSpec("bag", "", "bag directory (or .mcap file) to replay"),
    ParamSpec("rate", 1.0, "replay speed factor; 0 = as fast as possible, still lossless", 0.0, 1000.0),
    ParamSpec("wait_for_subscribers", 1, "matched subscriptions each stream topic needs before "
              "playing starts", 0, 1000),
    ParamSpec("wait_timeout", 30.0, "seconds to wait for the subscribers", 0.0, 3600.0),
    ParamSpec("ack_timeout", 30.0, "seconds a subscriber may take to acknowledge", 0.1, 3600.0),
)


class PlayerNode(Node):
    """Publish a bag's serialized messages on their topics, paced and acknowledged."""

    def __init__(self) -> None:
        super().__init__("player", automatically_declare_parameters_from_overrides=False)
        self.params = declare_checked(self, PARAMS)
        bag = self.params["bag"]
        if not bag:
            raise ConfigError("player: parameter 'bag' is required (bag directory or .mcap file)")
        try:
            self.info = bag_info(bag)
        except (BagError, OSError) as exc:
            raise ConfigError(f"player: parameter 'bag' = {bag!r}: {exc}") from exc
        self.publishers_by_topic: dict[str, Publisher] = {}
        latched: set[str] = set()
        self.record = None  # a per-sample bag, replayed as blocks
        topics = self.info["topics"]
        if not is_block_bag(topics):
            try:
                self.record = read_bag(bag, check_excitation=False)
            except (BagError, OSError) as exc:
                raise ConfigError(f"player: parameter 'bag' = {bag!r}: {exc}") from exc
            n_blocks = -(-self.record.n_samples // block_samples(self.record.sample_time))
            topics = {t: {"type": topics[t]["type"], "count": topics[t]["count"]}
                      for t in (PLAN_TOPIC, CONTROLLER_TOPIC)}
            topics |= {t: {"type": by_name(t).msgtype, "count": n_blocks} for t in BLOCK_TOPICS}
            if TOPIC_CLOCK in self.info["topics"]:
                topics[TOPIC_CLOCK] = {"type": by_name(TOPIC_CLOCK).msgtype, "count": n_blocks + 1}
        for topic, entry in topics.items():
            try:
                msg_type = message_class(entry["type"])
            except ValueError as exc:
                raise ConfigError(f"player: bag {bag}: topic {topic}: {exc}") from exc
            qos = TOPIC_QOS.get(topic, LATCHED_QOS if entry["type"] == "std_msgs/msg/String"
                                else EXPERIMENT_QOS)
            if qos is not LATCHED_QOS:
                qos = _keep_all_like(qos, int(entry["count"]))
            self.publishers_by_topic[topic] = self.create_publisher(msg_type, topic, qos)
            if qos is LATCHED_QOS:
                latched.add(topic)
        self.synth_clock = TOPIC_CLOCK not in self.publishers_by_topic
        if self.synth_clock:
            depth = max(int(e["count"]) for e in topics.values()) if topics else 1
            self.publishers_by_topic[TOPIC_CLOCK] = self.create_publisher(
                Clock, TOPIC_CLOCK, _keep_all_like(EXPERIMENT_QOS, depth))
        # latched topics reach late joiners anyway; /clock is for whoever wants sim time
        self.stream_topics = [t for t in self.publishers_by_topic if t not in latched and t != TOPIC_CLOCK]
        self.published = 0

    def run(self, stop: StopRequest) -> bool:
        """Wait for subscribers, replay every message, wait for the last acknowledgments."""
        if not self.wait_for_subscribers(stop):
            return False
        rate = self.params["rate"]
        t_wall0 = time.monotonic()
        t_log0 = None
        last_clock = -1
        for topic, log_ns, data in self.messages():
            if stop.requested:
                return False
            if t_log0 is None:
                t_log0 = log_ns
            if rate > 0.0:
                delay = t_wall0 + (log_ns - t_log0) * 1e-9 / rate - time.monotonic()
                if delay > 0.0005:
                    time.sleep(delay)
            if self.synth_clock and log_ns != last_clock:
                # a Clock at the log time itself (any sample time: a grid of 1 ns)
                self.publishers_by_topic[TOPIC_CLOCK].publish(encode_clock(log_ns, 1))
                last_clock = log_ns
            self.publishers_by_topic[topic].publish(data)
            self.published += 1
        self.wait_acked()
        elapsed = time.monotonic() - t_wall0
        span = (self.info["duration_ns"] or 0) * 1e-9
        self.get_logger().info(
            f"replayed {self.published} messages of {self.params['bag']} in {elapsed:.2f} s "
            f"({self.published / max(elapsed, 1e-9):.0f} msg/s, {span / max(elapsed, 1e-9):.2f} x real time)"
        )
        print(f"RCRID_PLAYER_DONE {self.published} {elapsed:.3f}", flush=True)
        return True

    def messages(self) -> Iterator[tuple[str, int, bytes]]:
        """``(topic, log time, CDR bytes)`` to publish, in log-time order.

        A block bag's recorded messages; for a per-sample bag the recorded plan and
        controller, then per block the excitation's block (r2, r1), the controller's
        (y, u) and, if the bag has ``/clock``, a clock at the block's first sample (and
        one at the end).
        """
        if self.record is None:
            yield from iter_raw_messages(self.params["bag"])
            return
        yield from iter_raw_messages(self.params["bag"], topics=[PLAN_TOPIC, CONTROLLER_TOPIC])
        rec = self.record
        ts = sample_time_ns(rec.sample_time)
        codec, b = BlockCodec(tuple(rec.plan.axes), ts), block_samples(rec.sample_time)
        signals = {t: np.asarray(getattr(rec, field)) for t, (_, field) in SAMPLE_TOPICS.items()}
        clock = not self.synth_clock
        n = rec.n_samples
        for k0, topic, data in record_blocks(signals, n, codec, b):
            if clock and topic == BLOCK_ORDER[0]:
                yield TOPIC_CLOCK, k0 * ts, encode_clock(k0, ts)
            yield topic, k0 * ts, data
        if clock:
            yield TOPIC_CLOCK, n * ts, encode_clock(n, ts)

    def wait_for_subscribers(self, stop: StopRequest) -> bool:
        """Block until each stream topic has ``wait_for_subscribers`` matched subscriptions."""
        need = self.params["wait_for_subscribers"]
        deadline = time.monotonic() + self.params["wait_timeout"]
        while True:
            short = {t: self.publishers_by_topic[t].get_subscription_count() for t in self.stream_topics}
            short = {t: n for t, n in short.items() if n < need}
            if not short:
                return True
            if stop.requested:
                return False
            if time.monotonic() > deadline:
                raise RigError(
                    f"player: after {self.params['wait_timeout']} s these topics have fewer than "
                    f"{need} matched subscriptions (parameter 'wait_for_subscribers'): {short}"
                )
            time.sleep(0.02)

    def wait_acked(self) -> None:
        """Wait until every matched subscription acknowledged everything published."""
        timeout = Duration(seconds=self.params["ack_timeout"])
        for topic, pub in self.publishers_by_topic.items():
            if not pub.wait_for_all_acked(timeout):
                raise RigError(
                    f"player: subscribers of {topic} did not acknowledge within "
                    f"{self.params['ack_timeout']} s (parameter 'ack_timeout') after "
                    f"{self.published} messages"
                )


def _keep_all_like(qos: QoSProfile, count: int) -> QoSProfile:
    """``qos`` with a history deep enough for every message of the topic in the bag."""
    return QoSProfile(history=qos.history, depth=max(qos.depth, count + 1),
                      reliability=qos.reliability, durability=qos.durability)


def main(args: list[str] | None = None) -> int:
    """Console script ``player_node``."""
    return node_main(PlayerNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
