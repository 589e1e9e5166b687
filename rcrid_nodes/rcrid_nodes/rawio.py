"""Node plumbing shared by the rig's nodes: a raw WaitSet loop, checked parameters, main().

Why a WaitSet loop and not ``rclpy.spin``: on the lockstep hot path every microsecond of
Python per message costs real-time factor.  Taking serialized messages (``raw=True``) from
a reusable wait set and decoding the fixed CDR layout with ``cdr.py`` runs the two-process
ping-pong at ~5 kHz here, against ~2.3 kHz for ``spin_once`` with decoded messages.  The
loop is still callback style: each subscription has a handler method that gets the bytes.
"""

from __future__ import annotations

import os
import signal
import struct
import sys
import time
from collections.abc import Callable, Sequence
from contextlib import ExitStack
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import rclpy
import rclpy.logging
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.exceptions import (
    InvalidParameterTypeException,
    InvalidParameterValueException,
    ParameterException,
)
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.qos import QoSProfile
from rclpy.signals import SignalHandlerOptions
from rclpy.subscription import Subscription

from rcrid_nodes.cdr import decode_string
from rcrid_nodes.errors import CdrError, ParameterError, RcridError
from rcrid_nodes.runner_link import DONE_MARK, NODE_MODULES, RUN_ID_ENV, STATUS_MARK, send

#: Exit status of a node whose configuration (parameters, files) is invalid.
EXIT_CONFIG = 2
#: Exit status of a node that stopped on a runtime fault (lockstep violation, stall).
EXIT_FAULT = 1


class RigError(RuntimeError):
    """A runtime fault of a rig node (lockstep violation, stall); the message names it."""


class ConfigError(ParameterError):
    """Invalid node configuration (parameter, plan or controller file); names the culprit."""


def _never_called(_msg: Any) -> None:  # pragma: no cover - RawLoop takes messages itself
    raise AssertionError("raw subscription callback called by an executor")


#: Seconds a publisher waits for a subscription it sees in the ROS graph to be matched
#: before it starts without it (:meth:`RigPeers.count`).
LISTENER_GRACE = 5.0

#: Seconds between two looks at a node's services from :class:`RawLoop` (latency bound).
SERVICE_PERIOD = 0.05

#: Errors of decoding a received message; the loop turns them into a named :class:`RigError`.
DECODE_ERRORS = (CdrError, struct.error, UnicodeDecodeError)


class RawLoop:
    """Wait on a node's raw subscriptions and hand each serialized message to a handler.

    A message a handler cannot decode (wrong layout, off-grid stamp, bad string) stops the
    node with a :class:`RigError` naming the node, the topic and what was wrong, never
    with a traceback.

    The node's services (the parameter services ``ros2 param`` calls, and any other) are
    served by the same loop: they join the wait set at most every :data:`SERVICE_PERIOD`
    seconds, so a request waits at most that long plus one ``spin_once`` timeout while
    the hot path pays one clock read per call (issue 12 item 1). Subscriptions made with
    ``rare=True`` (the latched plan and controller) join it on the same schedule: every
    entity in the wait set costs the rmw's wait about 7 us per call (measured), and the
    hot path waits once or twice per sample.

    Parameters
    ----------
    node : rclpy.node.Node
        The node owning the subscriptions.  Never spin it with an executor as well: the
        executor would take (and drop) the messages.

    Examples
    --------
    ``loop.subscribe(PointStamped, "/stage/y", EXPERIMENT_QOS, self.on_y)`` then
    ``while ...: loop.spin_once(0.1)``.
    """

    def __init__(self, node: Node) -> None:
        self._node = node
        self._subs: list[Subscription] = []
        self._hot: list[Subscription] = []  # waited on every call (not ``rare``)
        self._handlers: dict[int, Callable[[bytes], None]] = {}
        self._stack = ExitStack()
        self._wait_set = None
        self._services: list[Any] = []
        self._next_service_check = 0.0
        self.requests_served = 0

    def subscribe(
        self,
        msg_type: type,
        topic: str,
        qos: QoSProfile,
        handler: Callable[[bytes], None],
        rare: bool = False,
    ) -> Subscription:
        """Create a raw subscription whose messages go to ``handler(serialized_bytes)``.

        ``rare``: a topic with a message or two per run (latched plan, controller), waited
        on only every :data:`SERVICE_PERIOD` seconds (so its message is handled up to that
        much later).
        """
        sub = self._node.create_subscription(msg_type, topic, _never_called, qos, raw=True)
        self._subs.append(sub)
        if not rare:
            self._hot.append(sub)
        self._handlers[sub.handle.pointer] = handler
        self._wait_set = None  # rebuilt on the next wait
        return sub

    def _build(self) -> None:
        self._stack.close()
        self._stack = ExitStack()
        for sub in self._subs:
            self._stack.enter_context(sub.handle)
        self._services = list(self._node.services)
        for srv in self._services:
            self._stack.enter_context(srv.handle)
        self._stack.enter_context(self._node.context.handle)
        self._wait_set = _rclpy.WaitSet(len(self._subs), 0, 0, 0, len(self._services), 0,
                                        self._node.context.handle)

    def spin_once(self, timeout_s: float) -> int:
        """Wait up to ``timeout_s`` for messages, hand every available one over.

        Returns
        -------
        int
            Number of messages handled (0 on timeout).
        """
        if self._wait_set is None:
            self._build()
        ws = self._wait_set
        ws.clear_entities()
        now = time.monotonic()
        serve = now >= self._next_service_check
        if serve:
            self._next_service_check = now + SERVICE_PERIOD
            if len(list(self._node.services)) != len(self._services):  # one created since
                self._build()
                ws = self._wait_set
            for srv in self._services:
                ws.add_service(srv.handle)
        subs = self._subs if serve else self._hot
        for sub in subs:
            ws.add_subscription(sub.handle)
        ws.wait(int(timeout_s * 1e9))
        if serve:
            self._serve(ws.get_ready_entities("service"))
        ready = ws.get_ready_entities("subscription")
        handled = 0
        if not ready:
            return 0
        for sub in subs:
            pointer = sub.handle.pointer
            if pointer not in ready:
                continue
            handler = self._handlers[pointer]
            take = sub.handle.take_message
            msg_type = sub.msg_type
            try:
                while True:
                    taken = take(msg_type, True)
                    if taken is None:
                        break
                    handler(taken[0])
                    handled += 1
            except DECODE_ERRORS as exc:
                raise RigError(f"{self._node.get_name()}: undecodable message on "
                               f"{sub.topic_name}: {type(exc).__name__}: {exc}") from None
        return handled

    def _serve(self, ready: Sequence[int]) -> None:
        """Answer every pending request of the ready services (as rclpy's executor does)."""
        for srv in self._services:
            if srv.handle.pointer not in ready:
                continue
            while True:
                taken = srv.handle.service_take_request(srv.srv_type.Request)
                if taken is None or taken[1] is None:
                    break
                request, header = taken
                srv.send_response(srv.callback(request, srv.srv_type.Response()), header)
                self.requests_served += 1

    def close(self) -> None:
        """Release the subscription and service handles held by the wait set."""
        self._wait_set = None
        self._stack.close()


class LatchedOnce:
    """The one message a latched topic may carry during a run (plan, controller).

    The first message is kept; identical re-publications are accepted; a different one
    is a fault (a second publisher, or a restarted node with other settings).

    Parameters
    ----------
    node : str
        Node name for messages.
    topic : str
        The latched topic.
    expected : str, optional
        The text this node published itself on ``topic`` (then even the first message
        must equal it).
    """

    def __init__(self, node: str, topic: str, expected: str | None = None) -> None:
        self.node, self.topic, self.text = node, topic, expected

    def accept(self, raw: bytes) -> str:
        """Decode ``raw``; return its text, or raise when it differs from the first.

        Raises
        ------
        RigError
            Naming the node and the topic, when the text differs from the first one.
        """
        text = decode_string(raw)
        if self.text is None:
            self.text = text
        elif text != self.text:
            raise RigError(f"{self.node}: a second, different message on the latched "
                           f"{self.topic} during the run (another publisher?): one plan and "
                           "one controller per run")
        return text


def plan_from_latched(node: str, text: str) -> Any:
    """The :class:`~rcrid_nodes.plan.Plan` of a latched ``/experiment/plan`` message text.

    Every rig node takes the axes, the sample time, the schedule and the number of
    samples from it, so they cannot disagree with the excitation node that resolved it.

    Raises
    ------
    RigError
        Naming the node when the text is not a valid resolved plan.
    """
    from rcrid_nodes.plan import Plan

    try:
        return Plan.from_json(text)
    except RcridError as exc:
        raise RigError(f"{node}: /experiment/plan is not a valid resolved plan: {exc}") from None


class IdleTimer:
    """Seconds spent waiting for a message, not counting time this process was stopped.

    Poll :meth:`waited` in the wait loop (every few tens of ms) and :meth:`reset` when a
    message came.  A gap longer than ``max_gap`` between two polls means this process did
    not run (Ctrl-Z / SIGTSTP of the terminal's process group, SIGSTOP, a suspended
    machine): waiting restarts from then, so the others are not declared stalled for a
    pause the whole rig shared.
    """

    def __init__(self, max_gap: float = 1.0) -> None:
        self._max_gap = max_gap
        self._since: float | None = None
        self._last = 0.0

    def reset(self) -> None:
        """A message arrived: no longer waiting."""
        self._since = None

    def waited(self) -> float:
        """Seconds waited so far (0 on the first poll and right after a stop)."""
        now = time.monotonic()
        if self._since is None or now - self._last > self._max_gap:
            self._since = now
        self._last = now
        return now - self._since


_EPROSIMA = b"\x01\x0f"  # Fast DDS vendor id: GUID prefix bytes 4-5 = pid & 0xffff


def _sibling_pids() -> set[int]:
    """Low 16 bits of the pids of this process's siblings (children of its parent)."""
    ppid, pids = os.getppid(), set()
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except (OSError, IndexError):
            continue
        if int(fields[1]) == ppid:
            pids.add(int(stat.parent.name) & 0xFFFF)
    return pids


class RigPeers:
    """Matched subscriptions that belong to this run: stale or foreign rig nodes left out.

    A rig node of an earlier or another run in the same ROS domain (still stopping,
    stopped with Ctrl-Z, or a second rig) has the same node names as this run's nodes,
    and its readers would count toward ``min_subscribers``: the new rig would publish
    ``y[0]`` before its own nodes are matched and stall at sample 0.  When the runner
    started this node (environment ``RCRID_RUN_ID`` set), an endpoint of a node named like
    a rig node counts only if its process (pid in the Fast DDS GUID prefix) is a sibling,
    i.e. another node of the same runner; every other node (e.g. a live identification
    node) counts as before.  Without ``RCRID_RUN_ID`` every endpoint counts.
    """

    def __init__(self, node: Node) -> None:
        self._node = node
        self.active = bool(os.environ.get(RUN_ID_ENV))
        self.ignored: list[str] = []  # rig nodes of other runs seen at the last count
        self.unmatched = ""  # listeners seen in the graph but not matched yet (last count)
        self._pending_since: dict[str, float] = {}
        self._gave_up: set[str] = set()
        self._siblings: set[int] = set()
        self._siblings_time = -1.0

    def _sibling_pids(self) -> set[int]:
        """:func:`_sibling_pids`, scanned at most every 0.25 s (start-up polls often)."""
        now = time.monotonic()
        if now - self._siblings_time > 0.25:
            self._siblings, self._siblings_time = _sibling_pids(), now
        return self._siblings

    def foreign(self, topic: str) -> list[str]:
        """Rig nodes of another run with a subscription on ``topic`` (empty if inactive)."""
        if self.active:
            self.count(topic, 1 << 30)
            return list(self.ignored)
        return []

    def count(self, topic: str, raw: int) -> int:
        """Subscriptions of ``topic`` that count (``raw``: the publisher's matched count).

        Listeners are discovered, not configured: while the ROS graph shows a subscription
        on ``topic`` that counts but is not matched yet (e.g. a live identification node
        started by hand beside the rig), the count is 0 (not ready), so no sample is
        published before every visible listener gets it. A subscription that stays
        unmatched for :data:`LISTENER_GRACE` seconds (incompatible QoS, a tool that will
        never match) is given up on with a warning naming it.
        """
        n, ignored, names = 0, [], []
        for info in self._node.get_subscriptions_info_by_topic(topic):
            gid = bytes(info.endpoint_gid)
            if self.active and info.node_name in NODE_MODULES and gid[:2] == _EPROSIMA:
                if (gid[4] | gid[5] << 8) not in self._sibling_pids():
                    ignored.append(f"{info.node_name} (pid & 0xffff = {gid[4] | gid[5] << 8})")
                    continue
            n += 1
            names.append(info.node_name)
        self.ignored = ignored
        counted = min(n, raw) if self.active else raw
        if raw >= n:
            self._pending_since.pop(topic, None)
            return counted
        now = time.monotonic()
        since = self._pending_since.setdefault(topic, now)
        if now - since < LISTENER_GRACE:
            self.unmatched = f"{topic}: {n - raw} of {n} subscriptions not matched yet ({names})"
            return 0
        if topic not in self._gave_up:
            self._gave_up.add(topic)
            self._node.get_logger().warning(
                f"{topic}: {n - raw} subscription(s) visible in the graph stayed unmatched "
                f"for {LISTENER_GRACE} s (incompatible QoS?), starting without them: {names}")
        return counted


class StopRequest:
    """SIGINT / SIGTERM turned into a flag the node's loop polls (no exception mid-write)."""

    def __init__(self) -> None:
        self.signum: int | None = None
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, self._handle)

    def _handle(self, signum: int, _frame: Any) -> None:
        self.signum = signum

    @property
    def requested(self) -> bool:
        """True once SIGINT or SIGTERM arrived."""
        return self.signum is not None


class Heartbeat:
    """Periodic ``RCRID_STATUS {json}`` line to the runner: its liveness signal.

    Sent over :mod:`rcrid_nodes.runner_link` (not stdout); without a runner, nothing.

    A node that stops beating (hung, SIGSTOP) is told apart from one that beats while it
    waits for a message, and the runner names whichever owes the lockstep loop a message.
    ``beat`` costs one clock read unless a line is due, so it can sit in the hot loop.
    """

    def __init__(self, node: str, period: float = 0.5) -> None:
        self._node = node
        self._period = period
        self._next = 0.0

    def beat(self, k: int, waiting: str = "", force: bool = False, **extra: Any) -> None:
        """Report sample ``k`` and the topic waited on (if any) when a line is due."""
        now = time.monotonic()
        if now >= self._next or force:
            self._next = now + self._period
            send(STATUS_MARK, {"node": self._node, "k": k, "waiting": waiting, **extra})


def wait_acked(pubs: Sequence[Any], timeout_s: float, beat: Callable[[], None], who: str,
               peers: RigPeers | None = None) -> None:
    """Wait until every publisher's messages are acknowledged, beating meanwhile.

    A node calls this before it exits, so that the last samples of a run are not lost
    with its writer history.  A reader of a rig node of another run (``peers``: stopped,
    lagging) may never acknowledge; with such readers matched, a timeout is a warning on
    stderr, not a fault (the runner checks that the recorder holds every sample).

    Raises
    ------
    RigError
        Naming ``who`` and the first topic not acknowledged within ``timeout_s``.
    """
    from rclpy.duration import Duration

    idle = IdleTimer()  # a stopped process group (Ctrl-Z) does not use up the timeout
    idle.waited()
    for pub in pubs:
        while not pub.wait_for_all_acked(Duration(seconds=0.2)):
            beat()
            if idle.waited() > timeout_s:
                foreign = peers.foreign(pub.topic_name) if peers is not None else []
                if not foreign:
                    raise RigError(f"{who}: {pub.topic_name} not acknowledged within "
                                   f"{timeout_s} s")
                rclpy.logging.get_logger(who).warning(
                    f"{pub.topic_name} not acknowledged within {timeout_s} s; matched "
                    f"readers of another run, not waited for: {foreign}")
                break


@dataclass(frozen=True)
class ParamSpec:
    """One node parameter: name, default (fixes the type), description and valid range.

    ``low``/``high`` apply to int and float parameters (inclusive); ``choices`` to strings.
    """

    name: str
    default: Any
    description: str
    low: float | None = None
    high: float | None = None
    choices: tuple[str, ...] | None = None

    def range_text(self) -> str:
        """Human-readable valid range."""
        if self.choices is not None:
            return f"one of {list(self.choices)}"
        if self.low is not None or self.high is not None:
            return f"{type(self.default).__name__} in [{self.low}, {self.high}]"
        return f"a {type(self.default).__name__}"

    def descriptor(self) -> ParameterDescriptor:
        """ParameterDescriptor with the range, so ``ros2 param describe`` shows it."""
        desc = ParameterDescriptor(description=f"{self.description} ({self.range_text()})")
        if isinstance(self.default, bool):
            return desc
        if isinstance(self.default, int) and (self.low is not None or self.high is not None):
            desc.integer_range = [
                IntegerRange(
                    from_value=int(self.low if self.low is not None else -(2**63)),
                    to_value=int(self.high if self.high is not None else 2**63 - 1),
                    step=0,
                )
            ]
        elif isinstance(self.default, float) and (self.low is not None or self.high is not None):
            desc.floating_point_range = [
                FloatingPointRange(
                    from_value=float(self.low if self.low is not None else -sys.float_info.max),
                    to_value=float(self.high if self.high is not None else sys.float_info.max),
                    step=0.0,
                )
            ]
        return desc


def declare_checked(node: Node, specs: Sequence[ParamSpec]) -> dict[str, Any]:
    """Declare ``specs`` on ``node``, validate overrides, refuse unknown parameters.

    Returns
    -------
    dict
        Parameter name -> value.

    Raises
    ------
    ConfigError
        Naming the node, the parameter and its valid range/type.
    """
    name = node.get_name()
    values: dict[str, Any] = {}
    for spec in specs:
        try:
            param = node.declare_parameter(spec.name, spec.default, spec.descriptor())
        except InvalidParameterTypeException as exc:
            raise ConfigError(
                f"{name}: parameter {spec.name!r} has the wrong type "
                f"(expected {spec.range_text()}): {exc}"
            ) from exc
        except (InvalidParameterValueException, ParameterException) as exc:
            raise ConfigError(
                f"{name}: parameter {spec.name!r} out of range (valid: {spec.range_text()}): "
                f"{exc}"
            ) from exc
        value = param.value
        # rclpy checks ranges already; check again so the message always has the range.
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            if (spec.low is not None and value < spec.low) or (
                spec.high is not None and value > spec.high
            ):
                raise ConfigError(
                    f"{name}: parameter {spec.name!r} = {value} out of range "
                    f"(valid: {spec.range_text()})"
                )
        if spec.choices is not None and value not in spec.choices:
            raise ConfigError(
                f"{name}: parameter {spec.name!r} = {value!r} invalid (valid: "
                f"{spec.range_text()})"
            )
        values[spec.name] = value
    declared = set(node._parameters)  # noqa: SLF001 - rclpy keeps declarations here
    unknown = sorted(set(node._parameter_overrides) - declared)  # noqa: SLF001
    if unknown:
        known = sorted(s.name for s in specs)
        raise ConfigError(f"{name}: unknown parameter(s) {unknown}; known parameters: {known}")
    return values


def wait_until(
    loop: RawLoop,
    condition: Callable[[], bool],
    timeout_s: float,
    stop: StopRequest,
    beat: Callable[[], None] | None = None,
) -> bool:
    """Spin ``loop`` until ``condition()`` holds; False on timeout or stop request."""
    deadline = time.monotonic() + timeout_s
    while not condition():
        if stop.requested or time.monotonic() > deadline:
            return False
        loop.spin_once(0.02)
        if beat is not None:
            beat()
    return True


#: ``prctl`` option that sets the calling thread's timer slack (linux/prctl.h).
_PR_SET_TIMERSLACK = 29


def tight_timer_slack(slack_ns: int = 1) -> bool:
    """Set this thread's timer slack to ``slack_ns`` (Linux; threads created later inherit it).

    Linux lets a timed wait of an ordinary thread oversleep by its timer slack, 50 us by
    default; the rmw's wait with a zero or short timeout (the raw loop's, whenever a message
    is already there, e.g. the second sample of the plant's pipeline) then costs ~60 us of
    wall time per call (measured: ``WaitSet.wait(0)`` 85 us -> 39 us with 1 ns). Call it
    before ``rclpy.init`` so the DDS threads inherit it too. No privileges are needed.

    Returns
    -------
    bool
        True if the slack was set (False elsewhere than Linux).
    """
    import ctypes

    try:
        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        return libc.prctl(_PR_SET_TIMERSLACK, int(slack_ns), 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


#: Linux PM QoS device of the system-wide CPU wake-up latency limit, in microseconds
#: (kernel Documentation/power/pm_qos_interface.rst): a limit holds while its file
#: descriptor is open and is dropped by the kernel when it is closed or the process dies.
CPU_LATENCY_DEVICE = Path("/dev/cpu_dma_latency")

#: Largest limit the kernel accepts [us] (PM_QOS_CPU_LATENCY_DEFAULT_VALUE: no limit).
CPU_LATENCY_NO_LIMIT = 2_000_000_000


class CpuWakeupLatency:
    """Hold a limit on the CPUs' wake-up latency while a lockstep run lasts (Linux PM QoS).

    An idle CPU enters an idle state; waking from it to handle the next message takes the
    state's exit latency, and on a virtual machine whose idle state halts the vCPU (e.g.
    ``haltpoll`` with halt polling off) a wake-up is a round trip through the hypervisor.
    The rig's loop wakes a process twice per sample (``y[k]`` to the controller, ``u[k]``
    back), so that latency, not CPU time, bounds its real-time factor. With a limit of
    0 us the cpuidle governor keeps idle CPUs in the polling state: a message is handled
    at once, and the idle time is spent polling (more power; a hypervisor sees the vCPU
    busy). This is the standard setting of real-time Linux measurements (rt-tests'
    ``cyclictest`` holds the same device at 0). Measured here (two-core VM, ``make bench``):
    the bare two-process ping-pong 1.6-2.0 -> 3.7-5.5 times real time.

    Opening the device needs write permission (root, or a udev rule giving a group
    access; README, "Speed"); without it nothing changes and :attr:`reason` says why.

    Parameters
    ----------
    limit_us : int
        The limit [us]; negative: request nothing.
    device : pathlib.Path, optional
        The PM QoS device (tests may pass another file).

    Examples
    --------
    ``with CpuWakeupLatency(0) as hold: run(); print(hold.held, hold.reason)``
    """

    def __init__(self, limit_us: int, device: Path = CPU_LATENCY_DEVICE) -> None:
        self.limit_us = int(limit_us)
        self.device = Path(device)
        self.reason = "not requested" if self.limit_us < 0 else ""
        self._fd: int | None = None

    @property
    def held(self) -> bool:
        """True while the limit is in force (the device is open and was written)."""
        return self._fd is not None

    def acquire(self) -> bool:
        """Open the device and write the limit; False (and :attr:`reason`) if it cannot."""
        if self.limit_us < 0 or self._fd is not None:
            return self._fd is not None
        try:
            fd = os.open(self.device, os.O_WRONLY | os.O_CLOEXEC)
        except OSError as exc:
            self.reason = f"cannot open {self.device}: {exc.strerror or exc}"
            return False
        try:
            os.write(fd, struct.pack("=i", min(self.limit_us, CPU_LATENCY_NO_LIMIT)))
        except OSError as exc:
            os.close(fd)
            self.reason = f"cannot write {self.device}: {exc.strerror or exc}"
            return False
        self._fd, self.reason = fd, ""
        return True

    def release(self) -> None:
        """Drop the limit (close the device); the kernel restores the system's default."""
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None

    def __enter__(self) -> CpuWakeupLatency:
        self.acquire()
        return self

    def __exit__(self, *_exc: object) -> None:
        self.release()


def cpu_latency_limit(device: Path = CPU_LATENCY_DEVICE) -> int | None:
    """The CPU wake-up latency limit in force now [us] (None if the device cannot be read)."""
    try:
        raw = device.read_bytes()
    except OSError:
        return None
    if len(raw) >= 4:
        return struct.unpack("=i", raw[:4])[0]
    return None


def node_main(factory: Callable[[], Node], args: list[str] | None = None) -> int:
    """Run a rig node the same way everywhere and turn failures into exit statuses.

    The node's ``run(stop)`` method holds its loop; SIGINT/SIGTERM set ``stop``. Every
    line for a person goes through ROS logging (console and ``ROS_LOG_DIR``); a completed
    run is reported to the runner (:data:`~rcrid_nodes.runner_link.DONE_MARK`).

    Returns
    -------
    int
        0 when ``run`` returned normally or was stopped by SIGINT / SIGTERM (as ROS 2
        nodes do; a stop before the plan was complete is logged as a warning),
        ``EXIT_CONFIG`` on a configuration error, ``EXIT_FAULT`` on a runtime fault.
    """
    tight_timer_slack()  # before rclpy.init: the DDS threads inherit it
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    stop = StopRequest()
    node = None
    status = 0
    name = getattr(factory, "__module__", "rcrid").rsplit(".", 1)[-1]
    logger = rclpy.logging.get_logger(name)
    try:
        node = factory()
        logger = node.get_logger()
        done = node.run(stop)
        if done:
            send(DONE_MARK, {"node": node.get_name()})
        elif stop.signum is not None:
            logger.warning(f"stopped by {signal.Signals(stop.signum).name} before its run "
                           "was complete")
    except ConfigError as exc:
        logger.error(str(exc))
        status = EXIT_CONFIG
    except RigError as exc:
        logger.error(str(exc))
        status = EXIT_FAULT
    except KeyboardInterrupt:
        logger.warning("stopped by SIGINT before its run was complete")
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return status
