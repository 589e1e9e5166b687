"""Lockstep plant node: the simulated stage on the ROS graph.

Publishes ``y[k]`` on ``/stage/y``, waits for ``u[k]`` on ``/stage/u`` and only then steps
the plant to ``k + 1`` (docs/design.md, "Lockstep protocol"); ``/clock`` (sim time
``k * Ts``) goes out once per block of B samples (:func:`rcrid_nodes.topics.block_samples`)
for ``use_sim_time`` listeners, not per sample: the loop carries only y and u.
The axes, the sample time ``Ts``, the condition schedule and the number of
samples come from the latched ``/experiment/plan``; the samples are
``sensor_msgs/JointState`` (docs/any_stage.md, "Messages of the rig").  The plant is the
built-in wafer stage, or the user's plant file in the parameter ``plant_file``
(:func:`sim_plant.plant_file.load_plant_file`), whose sample time and axes must be the
plan's.  Exits 0 after the last sample, 1 on a lockstep fault (late, duplicated or missing
``u``), 2 on a bad parameter or a plant that does not fit the plan.
"""

from __future__ import annotations

import sys
import time
from collections import deque

from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from rcrid_nodes.cdr import encode_clock
from rcrid_nodes.errors import SampleTimeMismatchError
from rcrid_nodes.lti import check_same_sample_time
from rcrid_nodes.plan import Plan
from rcrid_nodes.qos import EXPERIMENT_QOS, LATCHED_QOS, TOPIC_CLOCK, TOPIC_PLAN, TOPIC_U, TOPIC_Y
from rcrid_nodes.rawio import (
    ConfigError,
    CpuWakeupLatency,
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
    plan_from_latched,
    wait_acked,
    wait_until,
)
from rcrid_nodes.rig_messages import SampleCodecs
from rcrid_nodes.ros_env import remove_stale_shm_segments
from sim_plant.model import WAFER_STAGE, NoiseConfig, PlantSimulator, Stage

PARAMETERS = (
    ParamSpec("plant_file", "", "plant file (YAML: sample_time, axes, A B C D per operating "
              "condition); empty: the built-in wafer stage"),
    ParamSpec("measurement_std", 2e-9, "std of the white measurement noise on y [m]; a "
              "plant file's own noise levels replace it", 0.0, 1e-3),
    ParamSpec("disturbance_std", 0.02, "std of the white input force disturbance [N]; a "
              "plant file's own noise levels replace it", 0.0, 100.0),
    ParamSpec("seed", 0, "seed of the noise streams", 0, 2**31 - 1),
    ParamSpec("min_subscribers", 1, "matched /stage/y subscriptions (the controller) before y[0] "
              "is sent", 0, 64),
    ParamSpec("stall_timeout", 10.0, "max wait for u[k] before giving up [s]", 0.1, 3600.0),
    ParamSpec("start_timeout", 60.0, "max wait for the plan and the subscribers [s]", 0.1, 3600.0),
    ParamSpec("pipeline", True, "send y[k+1] before u[k] arrives when the plant has a one-sample "
              "input delay (C B = 0): a lockstep pipeline of depth two, same samples"),
    ParamSpec("wakeup_latency_us", 0, "CPU wake-up latency limit held while the run lasts "
              "(Linux PM QoS, /dev/cpu_dma_latency; idle CPUs poll at 0, so every sample is "
              "handled at once); -1: leave the system's idle states alone", -1, 1_000_000),
)


class PlantMismatchError(ConfigError):
    """The plant (file) does not fit the plan: another sample time or other axes."""


def load_stage(path: str) -> Stage:
    """The plant of the parameter ``plant_file``: the wafer stage, or the file's plant.

    Raises
    ------
    ConfigError
        Naming the parameter and the file when it cannot be read or is not a plant file.
    """
    if not path:
        return WAFER_STAGE
    from sim_plant.plant_file import load_plant_file

    try:
        return load_plant_file(path)
    except (ValueError, OSError) as exc:  # every RcridError is a ValueError
        raise ConfigError(f"plant_node: parameter 'plant_file' = {path!r}: {exc}") from exc


def check_stage_fits(stage: Stage, plan: Plan, where: str) -> None:
    """The plant's sample time and axes must be the plan's (docs/any_stage.md).

    Sample times agree when their relative difference is at most 1e-9
    (:func:`rcrid_nodes.lti.check_same_sample_time`); the axes must be the same names in
    the same order.

    Raises
    ------
    PlantMismatchError
        Naming both sample times, or both axis lists, and ``where`` the plant came from.
    """
    try:
        check_same_sample_time(stage.sample_time, where, plan.sample_time,
                               f"the plan {plan.name!r}")
    except SampleTimeMismatchError as exc:
        raise PlantMismatchError(f"plant_node: {exc}") from None
    if tuple(stage.axes) != tuple(plan.axes):
        raise PlantMismatchError(f"plant_node: {where} has axes {list(stage.axes)} but the "
                                 f"plan {plan.name!r} has {list(plan.axes)}")


def plant_noise(stage: Stage, p: dict[str, object]) -> NoiseConfig:
    """Noise of the simulation: a plant file's own levels, else the node's parameters.

    The levels are the plant file's ``noise`` when it has one, else the parameters
    ``measurement_std`` and ``disturbance_std``; the seed is always the parameter ``seed``.

    Raises
    ------
    ConfigError
        If the levels are invalid.
    """
    own = getattr(stage, "noise", None)
    levels = ((own.measurement_std, own.disturbance_std) if own is not None
              else (p["measurement_std"], p["disturbance_std"]))
    try:
        return NoiseConfig(*levels, p["seed"])
    except ValueError as exc:
        raise ConfigError(f"plant_node: {exc}") from exc


class PlantNode(Node):
    """Simulated plant stepping once per received ``u[k]``."""

    def __init__(self) -> None:
        super().__init__("plant_node")
        p = declare_checked(self, PARAMETERS)
        self._plant_file = p["plant_file"]
        self._stage = load_stage(self._plant_file)
        self._noise = plant_noise(self._stage, p)
        self._min_subscribers = p["min_subscribers"]
        self._stall_timeout = p["stall_timeout"]
        self._pipeline = bool(p["pipeline"])
        self._start_timeout = p["start_timeout"]
        self._wakeup_latency_us = p["wakeup_latency_us"]
        stale = remove_stale_shm_segments()  # every rig has one plant: however it is started
        if stale.segments:
            self.get_logger().info(f"removed {stale.segments} shared-memory segment(s) of DDS "
                                   f"processes that died ({stale.bytes_freed / 2**20:.0f} MiB)")
        self._y_pub = self.create_publisher(JointState, TOPIC_Y, EXPERIMENT_QOS)
        self._clock_pub = self.create_publisher(Clock, TOPIC_CLOCK, EXPERIMENT_QOS)
        self._loop = RawLoop(self)
        self._loop.subscribe(String, TOPIC_PLAN, LATCHED_QOS, self.on_plan, rare=True)
        self._u_sub = self._loop.subscribe(JointState, TOPIC_U, EXPERIMENT_QOS, self.on_u)
        self._plan_obj: Plan | None = None
        self._codecs: SampleCodecs | None = None
        self._schedule: list[tuple[int, str]] | None = None
        self._total = 0
        self._k = 0
        self._u: deque[tuple[float, ...]] = deque()  # u[k], u[k+1] (pipeline) received
        self._next_u = 0  # index the next u must carry
        self._heartbeat = Heartbeat("plant_node")
        self._plan = LatchedOnce("plant_node", TOPIC_PLAN)
        self._peers = RigPeers(self)

    def on_plan(self, raw: bytes) -> None:
        """Take axes, Ts, condition schedule and sample count from the resolved plan.

        Identical re-publications are ignored; a different plan is a fault (LatchedOnce).
        A plant whose sample time or axes differ from the plan's is refused
        (:class:`PlantMismatchError`).
        """
        first = self._plan.text is None
        text = self._plan.accept(raw)
        if not first:
            return
        plan = plan_from_latched("plant_node", text)
        check_stage_fits(self._stage, plan, f"plant_file {self._plant_file!r}"
                         if self._plant_file else "the built-in wafer stage")
        self._plan_obj, self._codecs = plan, SampleCodecs(plan)
        self._schedule, self._total = plan.conditions, plan.total_samples

    def on_u(self, raw: bytes) -> None:
        """Accept ``u`` samples in order; anything else is a fault.

        ``u[k]`` while ``y[k]`` is being answered, and with the pipeline also ``u[k+1]``
        (``y[k+1]`` is out before ``u[k]`` is consumed).
        """
        if self._codecs is None:
            raise RigError(f"plant_node: {TOPIC_U} delivered a sample before the plan on "
                           f"{TOPIC_PLAN} (a controller of another run?)")
        k, u = self._codecs.u.decode(raw)
        if k != self._next_u or k > self._k + 1:
            what = "duplicate or late" if k < self._next_u else "early"
            raise RigError(
                f"plant_node: {TOPIC_U} delivered sample {k} ({what}) while waiting for "
                f"u[{self._next_u}]"
            )
        self._u.append(u)
        self._next_u = k + 1

    def _y_subscribers(self) -> int:
        """Matched ``/stage/y`` readers of this run (stale rig nodes left out)."""
        raw = self._y_pub.get_subscription_count()
        return raw if raw < self._min_subscribers else self._peers.count(TOPIC_Y, raw)

    def _ready(self) -> bool:
        return (
            self._schedule is not None
            and self._y_subscribers() >= self._min_subscribers
            and self._u_sub.get_publisher_count() >= 1
        )

    def run(self, stop: StopRequest) -> bool:
        """Wait for the plan and the subscribers, then run the lockstep loop to the end.

        Returns
        -------
        bool
            True when every sample of the plan was simulated.
        """
        beat = self._heartbeat.beat
        beat(-1, "start", force=True)
        if not wait_until(self._loop, self._ready, self._start_timeout, stop,
                          lambda: beat(-1, "start", ignored=self._peers.ignored)):
            if stop.requested:
                return False
            raise RigError(
                f"plant_node: not ready after {self._start_timeout} s: plan received = "
                f"{self._schedule is not None}, {TOPIC_Y} subscribers = "
                f"{self._y_subscribers()} (need {self._min_subscribers}; rig nodes of another "
                f"run ignored: {self._peers.ignored or 'none'}), "
                f"{TOPIC_U} publishers = {self._u_sub.get_publisher_count()} (need 1)"
            )
        try:
            sim = PlantSimulator(self._schedule, self._noise, stage=self._stage)
        except ValueError as exc:
            raise ConfigError(f"plant_node: plan from {TOPIC_PLAN} rejected: {exc}") from exc
        pipelined = self._pipeline and sim.input_delayed
        plan = self._plan_obj
        self.get_logger().info(
            f"lockstep start: {self._total} samples, axes {list(plan.axes)} at "
            f"{1.0 / plan.sample_time:g} Hz, {self._schedule}, plant "
            f"{self._plant_file or 'wafer stage'}{', pipeline depth 2' if pipelined else ''}")
        with CpuWakeupLatency(self._wakeup_latency_us) as latency:
            if latency.held:
                self.get_logger().info(f"CPU wake-up latency limited to {latency.limit_us} us "
                                       f"while the run lasts ({latency.device})")
            elif self._wakeup_latency_us >= 0:
                self.get_logger().warning(
                    f"CPU wake-up latency not limited ({latency.reason}): the rig runs, "
                    "slower where idle CPUs sleep deeply (README, 'Speed'); "
                    "wakeup_latency_us:=-1 asks for nothing")
            return self._lockstep(sim, pipelined, stop)

    def _lockstep(self, sim: PlantSimulator, pipelined: bool, stop: StopRequest) -> bool:
        """The lockstep loop over every sample of the plan (:meth:`run`)."""
        plan, codecs, beat = self._plan_obj, self._codecs, self._heartbeat.beat
        encode_y, ts_ns, b = codecs.y.encode, codecs.sample_time_ns, codecs.block_samples
        publish_y, publish_clock = self._y_pub.publish, self._clock_pub.publish
        spin_once, stall = self._loop.spin_once, self._stall_timeout
        t_loop = time.perf_counter()
        idle = IdleTimer()
        y = sim.output()
        for k in range(self._total):
            if stop.requested:
                self.get_logger().warning(f"interrupted at sample {k} of {self._total}")
                return False
            self._k = k
            beat(k)
            if k == 0 or not pipelined:
                publish_y(encode_y(k, y))
                if k % b == 0:
                    publish_clock(encode_clock(k, ts_ns))
            if pipelined and k + 1 < self._total:
                # y[k+1] does not depend on u[k] (one-sample input delay): out before u[k]
                # arrives, so controller and plant work on two samples at once
                y = sim.next_output()
                publish_y(encode_y(k + 1, y))
                if (k + 1) % b == 0:
                    publish_clock(encode_clock(k + 1, ts_ns))
            idle.reset()
            while not self._u:
                if spin_once(0.05) == 0:
                    waited = idle.waited()  # a stopped terminal (Ctrl-Z) does not count
                    beat(k, TOPIC_U)
                    if stop.requested:
                        self.get_logger().warning(f"interrupted at sample {k} of {self._total}")
                        return False
                    # u[0] may wait for the controller's own discovery: start-up time
                    limit = self._start_timeout if k == 0 else stall
                    if waited > limit:
                        raise RigError(
                            f"plant_node: stall: no u[{k}] on {TOPIC_U} for {limit} s "
                            f"(controller_node not answering)"
                        )
            sim.step(self._u.popleft())
            if not pipelined:
                y = sim.output()
            if k == 0:  # time the lockstep rate from u[0] on: start-up discovery excluded
                t_loop = time.perf_counter()
        publish_clock(encode_clock(self._total, ts_ns))
        loop_s = time.perf_counter() - t_loop  # for samples 1..N-1
        beat(self._total, "done", force=True, loop_s=loop_s, loop_samples=self._total - 1)
        wait_acked((self._y_pub, self._clock_pub), stall, lambda: beat(self._total, "ack"),
                   "plant_node", self._peers)
        self.get_logger().info(f"done: {self._total} samples, lockstep RTF "
                               f"{(self._total - 1) * plan.sample_time / max(loop_s, 1e-9):.2f}")
        return True


def main(args: list[str] | None = None) -> None:
    """Console script ``plant_node``."""
    sys.exit(node_main(PlantNode, args))


if __name__ == "__main__":
    main()
