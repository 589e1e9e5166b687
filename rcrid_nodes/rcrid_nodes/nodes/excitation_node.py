"""Excitation node: publishes the plan and the multisine references ``r1[k]``, ``r2[k]``.

The references are ``sensor_msgs/JointState`` with the plan's axes (``r2`` in
``position``, ``r1`` in ``effort``, stamps ``k * Ts`` with the plan's ``Ts``).

Resolves the plan YAML in ``plan_file`` (default: the packaged ``config/default_plan.yaml``),
publishes it on the latched ``/experiment/plan``, precomputes the whole reference signal
and runs ``lead`` samples ahead of the plant: ``r[0..lead-1]`` at start, then refilled
up to ``r[k+lead]`` on receipt of ``y[k]`` whenever fewer than ``lead/2`` are
outstanding.  Exits 0 once ``y[N-1]`` arrived and everything was acknowledged.
"""

from __future__ import annotations

import sys
import time

from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from rcrid_nodes.cdr import encode_string
from rcrid_nodes.experiment import config_path
from rcrid_nodes.plan import load_plan, plan_signal
from rcrid_nodes.qos import EXPERIMENT_QOS, LATCHED_QOS, TOPIC_PLAN, TOPIC_R1, TOPIC_R2, TOPIC_Y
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
    ParamSpec("lead", 100, "samples the references run ahead of the last y received", 2, 4000),
    ParamSpec("poll_period", 0.004, "sleep between batches of y (fewer wake-ups; must stay "
              "well below lead / sample rate) [s]", 0.0, 0.05),
    ParamSpec("min_subscribers", 2, "matched subscriptions of r1 and r2 (controller, "
              "recorder) before the first reference is sent", 0, 64),
    ParamSpec("stall_timeout", 10.0, "max wait for y[k] once running [s]", 0.1, 3600.0),
)


class ExcitationNode(Node):
    """Streams the plan's reference signal ahead of the plant."""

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
        self._lead = p["lead"]
        self._poll_period = p["poll_period"]
        self._min_subscribers = p["min_subscribers"]
        self._stall_timeout = p["stall_timeout"]
        self._plan_pub = self.create_publisher(String, TOPIC_PLAN, LATCHED_QOS)
        plan_text = plan.to_json()
        self._plan_pub.publish(encode_string(plan_text))
        # a different plan on /experiment/plan (another publisher) is a fault
        self._plan_seen = LatchedOnce("excitation_node", TOPIC_PLAN, expected=plan_text)
        self._peers = RigPeers(self)
        self._r1_pub = self.create_publisher(JointState, TOPIC_R1, EXPERIMENT_QOS)
        self._r2_pub = self.create_publisher(JointState, TOPIC_R2, EXPERIMENT_QOS)
        self._loop = RawLoop(self)
        self._loop.subscribe(JointState, TOPIC_Y, EXPERIMENT_QOS, self.on_y)
        self._loop.subscribe(String, TOPIC_PLAN, LATCHED_QOS, self._plan_seen.accept)
        self._next_y = 0
        self._next_r = 0
        self._streaming = False  # no reference before every subscriber is matched
        self._heartbeat = Heartbeat("excitation_node")
        self.get_logger().info(f"plan {plan.name!r} from {path}: {self._total} samples, "
                               f"axes {list(plan.axes)} at {1.0 / plan.sample_time:g} Hz")

    def _publish_until(self, stop_k: int) -> None:
        """Publish references up to (excluding) ``stop_k`` (capped at N)."""
        r1, r2, codecs = self._r1, self._r2, self._codecs
        for k in range(self._next_r, min(stop_k, self._total)):
            self._r2_pub.publish(codecs.r2.encode(k, r2[k]))
            self._r1_pub.publish(codecs.r1.encode(k, r1[k]))
            self._next_r = k + 1

    def on_y(self, raw: bytes) -> None:
        """``y[k]`` arrived: keep the references between lead/2 and lead samples ahead.

        Refilling in bursts of lead/2 (instead of one r per y) lets the controller and the
        recorder take the references in batches: fewer wake-ups on the shared cores.
        """
        k = self._codecs.y.decode(raw)[0]
        if k != self._next_y:
            raise RigError(f"excitation_node: {TOPIC_Y} delivered sample {k}, expected "
                           f"{self._next_y}")
        self._next_y = k + 1
        if self._streaming and self._next_r - self._next_y <= self._lead // 2:
            self._publish_until(self._next_y + self._lead)

    def _subscribed(self) -> bool:
        need = self._min_subscribers
        raw = min(self._r1_pub.get_subscription_count(), self._r2_pub.get_subscription_count())
        if raw < need:
            return False
        return min(self._peers.count(TOPIC_R1, raw), self._peers.count(TOPIC_R2, raw)) >= need

    def run(self, stop: StopRequest) -> bool:
        """Stream references until ``y[N-1]`` was seen; True when the run completed."""
        spin_once, beat = self._loop.spin_once, self._heartbeat.beat
        beat(-1, "start", force=True)
        while not self._subscribed():
            if stop.requested:
                return False
            spin_once(0.02)
            beat(-1, "start", ignored=self._peers.ignored)
        self._streaming = True
        self._publish_until(self._next_y + self._lead)
        idle = IdleTimer()  # a stopped terminal (Ctrl-Z) does not count as waiting
        while self._next_y < self._total:
            if stop.requested:
                self.get_logger().warning(f"interrupted at sample {self._next_y} of "
                                          f"{self._total}")
                return False
            if spin_once(0.05):
                idle.reset()
                beat(self._next_y)
                if self._poll_period:
                    time.sleep(self._poll_period)  # let y accumulate: one wake-up per batch
                continue
            beat(self._next_y, TOPIC_Y)
            if self._next_y == 0:
                continue  # plant not started yet
            if idle.waited() > self._stall_timeout:
                raise RigError(f"excitation_node: stall: no y[{self._next_y}] on {TOPIC_Y} for "
                               f"{self._stall_timeout} s")
        wait_acked((self._r1_pub, self._r2_pub, self._plan_pub), self._stall_timeout,
                   lambda: beat(self._total, "ack"), "excitation_node",
                   self._peers)
        self.get_logger().info(f"done: {self._total} samples")
        return True


def main(args: list[str] | None = None) -> None:
    """Console script ``excitation_node``."""
    sys.exit(node_main(ExcitationNode, args))


if __name__ == "__main__":
    main()
