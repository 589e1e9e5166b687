"""Excitation node: publishes the plan and the multisine references in blocks, ahead of the loop.

The references go out on ``/excitation/block`` (``trajectory_msgs/JointTrajectory``, one
message per block of B samples, :func:`rcrid_nodes.topics.block_samples`): ``positions`` =
r2, ``effort`` = r1, ``joint_names`` = the plan's axes, ``header.stamp = k0 * Ts`` of the
block's first sample, ``time_from_start = i * Ts`` (docs/design.md, "Topics").

Resolves the plan YAML in ``plan_file`` (default: the packaged ``config/default_plan.yaml``),
publishes it on the latched ``/experiment/plan``, precomputes the whole reference signal
(it is fully determined by the plan) and keeps ``lead_blocks`` blocks ahead of the
controller's progress, which it learns from ``/stage/block`` (the controller's blocks of
y and u): ``lead_blocks`` blocks at start, then one more per block the controller
completes. Exits 0 once the controller's block holding sample N-1 arrived and everything
was acknowledged.
"""

from __future__ import annotations

import sys

from rclpy.node import Node
from std_msgs.msg import String
from trajectory_msgs.msg import JointTrajectory

from rcrid_nodes.cdr import encode_string
from rcrid_nodes.experiment import config_path
from rcrid_nodes.plan import load_plan, plan_signal
from rcrid_nodes.qos import (
    EXPERIMENT_QOS,
    LATCHED_QOS,
    TOPIC_EXCITATION_BLOCK,
    TOPIC_PLAN,
    TOPIC_STAGE_BLOCK,
)
from rcrid_nodes.rawio import (
    ConfigError,
    Heartbeat,
    IdleTimer,
    LatchedOnce,
    ParamSpec,
    RawLoop,
    RigError,
    RigPeers,
    StopRequest,
    declare_checked,
    node_main,
    wait_acked,
)
from rcrid_nodes.rig_messages import SampleCodecs

PARAMETERS = (
    ParamSpec("plan_file", "", "experiment plan YAML; empty: config/default_plan.yaml"),
    ParamSpec("lead_blocks", 4, "blocks the references run ahead of the controller's last "
              "/stage/block", 2, 1000),
    ParamSpec("min_subscribers", 2, "matched /excitation/block subscriptions (controller, "
              "recorder) before the first block is sent", 0, 64),
    ParamSpec("stall_timeout", 10.0, "max wait for the controller's next /stage/block once "
              "running [s]", 0.1, 3600.0),
)


class ExcitationNode(Node):
    """Streams the plan's reference signal in blocks ahead of the controller."""

    def __init__(self) -> None:
        super().__init__("excitation_node")
        p = declare_checked(self, PARAMETERS)
        path = p["plan_file"] or str(config_path("default_plan.yaml"))
        try:
            plan = load_plan(path)
        except (ValueError, OSError) as exc:
            raise ConfigError(f"excitation_node: parameter 'plan_file' = {path!r}: {exc}") from exc
        try:
            self._codecs = SampleCodecs(plan)
        except ValueError as exc:
            raise ConfigError(f"excitation_node: parameter 'plan_file' = {path!r}: {exc}") from exc
        n = plan.n_axes
        signal = plan_signal(plan)  # (N, 2n): r2 of every axis, then r1 (Plan.channels)
        self._r2, self._r1 = signal[:, :n], signal[:, n:]
        self._total = plan.total_samples
        self._block = self._codecs.block_samples
        self._lead = p["lead_blocks"]
        self._min_subscribers = p["min_subscribers"]
        self._stall_timeout = p["stall_timeout"]
        self._plan_pub = self.create_publisher(String, TOPIC_PLAN, LATCHED_QOS)
        plan_text = plan.to_json()
        self._plan_pub.publish(encode_string(plan_text))
        # a different plan on /experiment/plan (another publisher) is a fault
        self._plan_seen = LatchedOnce("excitation_node", TOPIC_PLAN, expected=plan_text)
        self._peers = RigPeers(self)
        self._block_pub = self.create_publisher(JointTrajectory, TOPIC_EXCITATION_BLOCK,
                                                EXPERIMENT_QOS)
        self._loop = RawLoop(self)
        self._loop.subscribe(JointTrajectory, TOPIC_STAGE_BLOCK, EXPERIMENT_QOS, self.on_stage_block)
        self._loop.subscribe(String, TOPIC_PLAN, LATCHED_QOS, self._plan_seen.accept, rare=True)
        self._done = 0  # samples the controller completed (its /stage/block so far)
        self._next_r = 0  # first sample of the next reference block
        self._streaming = False  # no reference before every subscriber is matched
        self._heartbeat = Heartbeat("excitation_node")
        self.get_logger().info(f"plan {plan.name!r} from {path}: {self._total} samples, "
                               f"axes {list(plan.axes)} at {1.0 / plan.sample_time:g} Hz, "
                               f"blocks of {self._block} samples")

    def _publish_until(self, stop_k: int) -> None:
        """Publish the reference blocks that start before ``stop_k`` (capped at N)."""
        encode, publish, b = self._codecs.block.encode, self._block_pub.publish, self._block
        while self._next_r < min(stop_k, self._total):
            k0 = self._next_r
            k1 = min(k0 + b, self._total)
            publish(encode(k0, self._r2[k0:k1], self._r1[k0:k1]))
            self._next_r = k1

    def on_stage_block(self, raw: bytes) -> None:
        """The controller completed a block: keep ``lead_blocks`` blocks ahead of it."""
        k0, m = self._codecs.block.span(raw)
        if k0 != self._done:
            raise RigError(f"excitation_node: {TOPIC_STAGE_BLOCK} delivered samples {k0}.."
                           f"{k0 + m - 1}, expected a block from sample {self._done}")
        self._done = k0 + m
        if self._streaming:
            self._publish_until(self._done + self._lead * self._block)

    def _subscribed(self) -> bool:
        need = self._min_subscribers
        raw = self._block_pub.get_subscription_count()
        if raw < need:
            return False
        return self._peers.count(TOPIC_EXCITATION_BLOCK, raw) >= need

    def run(self, stop: StopRequest) -> bool:
        """Stream references until the controller's last block was seen; True when complete."""
        spin_once, beat = self._loop.spin_once, self._heartbeat.beat
        beat(-1, "start", force=True)
        while not self._subscribed():
            if stop.requested:
                return False
            spin_once(0.02)
            beat(-1, "start", ignored=self._peers.ignored)
        self._streaming = True
        self._publish_until(self._done + self._lead * self._block)
        idle = IdleTimer()  # a stopped terminal (Ctrl-Z) does not count as waiting
        while self._done < self._total:
            if stop.requested:
                self.get_logger().warning(f"interrupted at sample {self._done} of "
                                          f"{self._total}")
                return False
            if spin_once(0.05):
                idle.reset()
                beat(self._done)
                continue
            beat(self._done, TOPIC_STAGE_BLOCK)
            if self._done == 0:
                continue  # the loop has not completed its first block yet (start-up)
            if idle.waited() > self._stall_timeout:
                raise RigError(f"excitation_node: stall: no {TOPIC_STAGE_BLOCK} from sample "
                               f"{self._done} for {self._stall_timeout} s")
        wait_acked((self._block_pub, self._plan_pub), self._stall_timeout,
                   lambda: beat(self._total, "ack"), "excitation_node",
                   self._peers)
        self.get_logger().info(f"done: {self._total} samples")
        return True


def main(args: list[str] | None = None) -> None:
    """Console script ``excitation_node``."""
    sys.exit(node_main(ExcitationNode, args))


if __name__ == "__main__":
    main()
