"""Controller node: ``u[k] = r1[k] + C (r2[k] - y[k])`` in lockstep, state kept exactly.

Loads the discrete state-space controller in the ``controller_file`` parameter, or Cexp
(``controller.cexp()`` for the plan's axes and sample time), checks that it is ``n x n``
at the plan's ``Ts``, publishes its realization on the latched ``/controller/cexp`` and
answers every ``y[k]`` (``/stage/y``, one JointState per sample) with ``u[k]`` (``/stage/u``)
as soon as ``r1[k]`` and ``r2[k]`` are there: they come ahead of the loop in the
excitation's blocks (``/excitation/block``), which the node buffers.  Every B samples it
publishes the block of ``y`` and ``u`` it completed on ``/stage/block`` (docs/design.md,
"Topics"): what the recorder, the identification node and the excitation's pacing take.
The axes, ``Ts`` and the number of samples come from the latched ``/experiment/plan``: the
controller is published once the plan arrived.  After ``u[N-1]`` and its block the node
waits until its messages are acknowledged and exits 0.
"""

from __future__ import annotations

import sys
from collections import deque

import numpy as np
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from trajectory_msgs.msg import JointTrajectory

from rcrid_nodes.cdr import encode_string
from rcrid_nodes.controller import (
    NOMINAL_MASS,
    DiscreteController,
    cexp,
    check_stabilizes_nominal,
    controller_to_json,
    load_controller,
    validate_controller,
)
from rcrid_nodes.qos import (
    EXPERIMENT_QOS,
    LATCHED_QOS,
    TOPIC_CEXP,
    TOPIC_EXCITATION_BLOCK,
    TOPIC_PLAN,
    TOPIC_STAGE_BLOCK,
    TOPIC_U,
    TOPIC_Y,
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
    plan_from_latched,
    wait_acked,
)
from rcrid_nodes.rig_messages import SampleCodecs

PARAMETERS = (
    ParamSpec("controller_file", "", "discrete state-space controller (.json/.yaml/.npz); "
              "empty: Cexp from controller.cexp()"),
    ParamSpec("nominal_mass", NOMINAL_MASS, "moving mass per axis of the nominal rigid-body model "
              "(ZOH of 1/(m s^2), one sample delay) the controller must stabilise, and Cexp "
              "is designed on [kg]; 0: no check", 0.0, 1e6),
    ParamSpec("min_subscribers", 2, "matched /stage/block subscriptions (recorder, excitation) "
              "before the first u is sent (and /stage/u needs the plant)", 0, 64),
    ParamSpec("stall_timeout", 10.0, "max wait for y[k] / r[k] once running [s]", 0.1, 3600.0),
)


class ControllerNode(Node):
    """Runs the feedback controller once per sample; buffers r blocks, publishes y/u blocks."""

    def __init__(self) -> None:
        super().__init__("controller_node")
        p = declare_checked(self, PARAMETERS)
        self._path = p["controller_file"]
        self._mass = p["nominal_mass"]
        self._file_controller = None
        if self._path:  # checked on its own now; against the plan once that arrived
            try:
                self._file_controller = load_controller(self._path)
                validate_controller(self._file_controller)
                if self._mass:
                    check_stabilizes_nominal(self._file_controller, self._mass)
            except (ValueError, OSError) as exc:
                raise ConfigError(f"controller_node: parameter 'controller_file' = "
                                  f"{self._path!r}: {exc}") from exc
        self._controller: DiscreteController | None = None
        self._min_subscribers = p["min_subscribers"]
        self._stall_timeout = p["stall_timeout"]
        self._cexp_pub = self.create_publisher(String, TOPIC_CEXP, LATCHED_QOS)
        # a different controller on /controller/cexp (another publisher) is a fault; the
        # expected text is set once this node published its own (after the plan)
        self._cexp = LatchedOnce("controller_node", TOPIC_CEXP)
        self._plan = LatchedOnce("controller_node", TOPIC_PLAN)
        self._peers = RigPeers(self)
        self._u_pub = self.create_publisher(JointState, TOPIC_U, EXPERIMENT_QOS)
        self._block_pub = self.create_publisher(JointTrajectory, TOPIC_STAGE_BLOCK, EXPERIMENT_QOS)
        self._loop = RawLoop(self)
        self._loop.subscribe(String, TOPIC_PLAN, LATCHED_QOS, self.on_plan, rare=True)
        self._loop.subscribe(String, TOPIC_CEXP, LATCHED_QOS, self.on_cexp, rare=True)
        self._loop.subscribe(JointState, TOPIC_Y, EXPERIMENT_QOS, self.on_y)
        self._loop.subscribe(JointTrajectory, TOPIC_EXCITATION_BLOCK, EXPERIMENT_QOS,
                             self.on_excitation_block)
        self._codecs: SampleCodecs | None = None
        self._total: int | None = None
        self._y: deque[tuple[int, tuple[float, ...]]] = deque()  # y[k] not answered yet
        self._r: deque[tuple[int, np.ndarray, np.ndarray]] = deque()  # (k0, r2, r1) blocks
        self._r_k0, self._r_k1 = 0, 0  # samples of the reference block in use
        self._r2 = self._r1 = np.zeros((0, 0))
        self._foreign_cexp: list[bytes] = []  # /controller/cexp before our own was out
        self._early: list[tuple[str, bytes]] = []  # samples before the plan (other topic)
        self._next_y = 0  # index the next y must carry
        self._next_r = 0  # first sample of the next reference block expected
        self._k = 0  # next u to compute
        self._heartbeat = Heartbeat("controller_node")

    def on_plan(self, raw: bytes) -> None:
        """Axes, Ts and number of samples from the resolved plan (a different second: fault).

        Builds the controller for the plan (Cexp of the plan's axes and ``Ts``, or the
        file's, which must fit them) and publishes it on ``/controller/cexp``.

        Raises
        ------
        ConfigError
            Naming the file and both values when the controller does not fit the plan
            (``n x n``, ``dt``).
        """
        first = self._plan.text is None
        text = self._plan.accept(raw)
        if not first:
            return
        plan = plan_from_latched("controller_node", text)
        if self._file_controller is not None:
            sys_c = self._file_controller
            try:
                validate_controller(sys_c, n_axes=plan.n_axes, sample_time=plan.sample_time)
            except ValueError as exc:
                raise ConfigError(f"controller_node: parameter 'controller_file' = "
                                  f"{self._path!r} does not fit the plan {plan.name!r} "
                                  f"(axes {list(plan.axes)}): {exc}") from exc
        else:
            sys_c = cexp(self._mass or NOMINAL_MASS, n_axes=plan.n_axes, sample_time=plan.sample_time)
        self._controller = DiscreteController(sys_c)
        self._codecs, self._total = SampleCodecs(plan), plan.total_samples
        b, n = self._codecs.block_samples, plan.n_axes
        self._y_block, self._u_block = np.empty((b, n)), np.empty((b, n))
        cexp_text = controller_to_json(sys_c, name=self._path or "Cexp")
        self._cexp.text = cexp_text
        self._cexp_pub.publish(encode_string(cexp_text))
        for other in self._foreign_cexp:
            self._cexp.accept(other)
        early, self._early = self._early, []
        for topic, buf in early:  # samples that overtook the plan: decodable now
            (self.on_y if topic == TOPIC_Y else self.on_excitation_block)(buf)

    def on_cexp(self, raw: bytes) -> None:
        """``/controller/cexp``: only our own controller may be there (else a fault)."""
        if self._cexp.text is None:
            self._foreign_cexp.append(bytes(raw))  # checked once ours is out
            return
        self._cexp.accept(raw)

    def on_y(self, raw: bytes) -> None:
        """Measured position ``y[k]``: the next index, queued until answered."""
        if self._codecs is None:  # the layout (axes, Ts) comes with the plan
            self._early.append((TOPIC_Y, bytes(raw)))
            return
        k, values = self._codecs.y.decode(raw)
        if k != self._next_y:
            what = "duplicate or late" if k < self._next_y else "gap: samples missing"
            raise RigError(f"controller_node: {TOPIC_Y} delivered sample {k}, expected "
                           f"{self._next_y} ({what})")
        self._next_y = k + 1
        self._y.append((k, values))

    def on_excitation_block(self, raw: bytes) -> None:
        """A block of references ``r2`` (positions), ``r1`` (effort): buffered in order."""
        if self._codecs is None:
            self._early.append((TOPIC_EXCITATION_BLOCK, bytes(raw)))
            return
        k0, r2, r1 = self._codecs.block.decode(raw)
        if k0 != self._next_r:
            what = "duplicate or late" if k0 < self._next_r else "gap: samples missing"
            raise RigError(f"controller_node: {TOPIC_EXCITATION_BLOCK} delivered a block from "
                           f"sample {k0}, expected {self._next_r} ({what})")
        self._next_r = k0 + len(r2)
        self._r.append((k0, r2, r1))

    def _subscribed(self) -> bool:
        """``/stage/u`` has the plant and ``/stage/block`` its listeners (this run's)."""
        raw_u = self._u_pub.get_subscription_count()
        raw_b = self._block_pub.get_subscription_count()
        if raw_u < 1 or raw_b < self._min_subscribers:
            return False
        return (self._peers.count(TOPIC_U, raw_u) >= 1
                and self._peers.count(TOPIC_STAGE_BLOCK, raw_b) >= self._min_subscribers)

    def _compute_ready(self) -> None:
        """Answer every queued ``y[k]`` whose references are there (in order)."""
        k, ys = self._k, self._y
        step, encode_u, publish = self._controller.step, self._codecs.u.encode, self._u_pub.publish
        b = self._codecs.block_samples
        y_block, u_block = self._y_block, self._u_block
        while ys:
            if k >= self._r_k1:
                if not self._r:
                    break  # references not there yet
                self._r_k0, self._r2, self._r1 = self._r.popleft()
                self._r_k1 = self._r_k0 + len(self._r2)
            i = k - self._r_k0
            y = np.array(ys.popleft()[1])
            u = self._r1[i] + step(self._r2[i] - y)
            publish(encode_u(k, u))
            j = k % b
            y_block[j], u_block[j] = y, u
            k += 1
            if j == b - 1 or k == self._total:
                k0 = k - j - 1
                self._block_pub.publish(self._codecs.block.encode(k0, y_block[:j + 1],
                                                                  u_block[:j + 1]))
        self._k = k

    def _waiting_for(self) -> str:
        """Topics whose sample ``k`` has not arrived (comma separated)."""
        waiting = [TOPIC_Y] if self._next_y <= self._k else []
        if self._next_r <= self._k:
            waiting.append(TOPIC_EXCITATION_BLOCK)
        return ",".join(waiting)

    def run(self, stop: StopRequest) -> bool:
        """Serve samples until ``u[N-1]`` is out; True when the run completed."""
        spin_once, beat = self._loop.spin_once, self._heartbeat.beat
        beat(-1, "start", force=True)
        while self._total is None or not self._subscribed():
            if stop.requested:
                return False
            spin_once(0.02)  # y, r are queued (not lost) meanwhile
            beat(-1, "start", ignored=self._peers.ignored)
        idle = IdleTimer()  # a stopped terminal (Ctrl-Z) does not count as waiting
        self._compute_ready()  # samples may have arrived while waiting for the subscribers
        while self._k < self._total:
            if stop.requested:
                self.get_logger().warning(f"interrupted at sample {self._k} of {self._total}")
                return False
            if spin_once(0.05):
                idle.reset()
                self._compute_ready()
                beat(self._k)
                continue
            beat(self._k, self._waiting_for())
            if self._next_y == 0:
                continue  # plant not started yet: no stall before the first sample
            if idle.waited() > self._stall_timeout:
                raise RigError(f"controller_node: stall: waiting {self._stall_timeout} s for "
                               f"sample {self._k} on {self._waiting_for()}")
        wait_acked((self._u_pub, self._block_pub, self._cexp_pub), self._stall_timeout,
                   lambda: beat(self._total, "ack"), "controller_node",
                   self._peers)
        self.get_logger().info(f"done: {self._total} samples")
        return True


def main(args: list[str] | None = None) -> None:
    """Console script ``controller_node``."""
    sys.exit(node_main(ControllerNode, args))


if __name__ == "__main__":
    main()
