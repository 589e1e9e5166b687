"""Node plumbing shared by the rig's nodes: a raw WaitSet loop, checked parameters, main().

Why a WaitSet loop and not ``rclpy.spin``: on the lockstep hot path every microsecond of
Python per message costs real-time factor.  Taking serialized messages (``raw=True``) from
a reusable wait set and decoding the fixed CDR layout with ``cdr.py`` runs the two-process
ping-pong at ~5 kHz here, against ~2.3 kHz for ``spin_once`` with decoded messages.  The
loop is still callback style: each subscription has a handler method that gets the bytes.
"""

from __future__ import annotations

import json
import signal
import sys
import time
from collections.abc import Callable, Sequence
from contextlib import ExitStack
from dataclasses import dataclass
from typing import Any

import rclpy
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

from rcrid_nodes.experiment import STATUS_MARK

#: Exit status of a node whose configuration (parameters, files) is invalid.
EXIT_CONFIG = 2
#: Exit status of a node that stopped on a runtime fault (lockstep violation, stall).
EXIT_FAULT = 1


class RigError(RuntimeError):
    """A runtime fault of a rig node (lockstep violation, stall); the message names it."""


class ConfigError(ValueError):
    """Invalid node configuration (parameter, plan or controller file); names the culprit."""


def _never_called(_msg: Any) -> None:  # pragma: no cover - RawLoop takes messages itself
    raise AssertionError("raw subscription callback called by an executor")


class RawLoop:
    """Wait on a node's raw subscriptions and hand each serialized message to a handler.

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
        self._handlers: dict[int, Callable[[bytes], None]] = {}
        self._stack = ExitStack()
        self._wait_set = None

    def subscribe(
        self,
        msg_type: type,
        topic: str,
        qos: QoSProfile,
        handler: Callable[[bytes], None],
    ) -> Subscription:
        """Create a raw subscription whose messages go to ``handler(serialized_bytes)``."""
        sub = self._node.create_subscription(msg_type, topic, _never_called, qos, raw=True)
        self._subs.append(sub)
        self._handlers[sub.handle.pointer] = handler
        self._wait_set = None  # rebuilt on the next wait
        return sub

    def _build(self) -> None:
        self._stack.close()
        self._stack = ExitStack()
        for sub in self._subs:
            self._stack.enter_context(sub.handle)
        self._stack.enter_context(self._node.context.handle)
        self._wait_set = _rclpy.WaitSet(len(self._subs), 0, 0, 0, 0, 0, self._node.context.handle)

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
        for sub in self._subs:
            ws.add_subscription(sub.handle)
        ws.wait(int(timeout_s * 1e9))
        ready = ws.get_ready_entities("subscription")
        handled = 0
        if not ready:
            return 0
        for sub in self._subs:
            pointer = sub.handle.pointer
            if pointer not in ready:
                continue
            handler = self._handlers[pointer]
            take = sub.handle.take_message
            msg_type = sub.msg_type
            while True:
                taken = take(msg_type, True)
                if taken is None:
                    break
                handler(taken[0])
                handled += 1
        return handled

    def close(self) -> None:
        """Release the subscription handles held by the wait set."""
        self._wait_set = None
        self._stack.close()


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
    """Periodic ``RCRID_STATUS {json}`` line on stdout: the runner's liveness signal.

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
            line = json.dumps({"node": self._node, "k": k, "waiting": waiting, **extra})
            print(f"{STATUS_MARK} {line}", flush=True)


def wait_acked(pubs: Sequence[Any], timeout_s: float, beat: Callable[[], None], who: str) -> None:
    """Wait until every publisher's messages are acknowledged, beating meanwhile.

    A node calls this before it exits, so that the last samples of a run are not lost
    with its writer history.

    Raises
    ------
    RigError
        Naming ``who`` and the first topic not acknowledged within ``timeout_s``.
    """
    from rclpy.duration import Duration

    deadline = time.monotonic() + timeout_s
    for pub in pubs:
        while not pub.wait_for_all_acked(Duration(seconds=0.2)):
            beat()
            if time.monotonic() > deadline:
                raise RigError(f"{who}: {pub.topic_name} not acknowledged within {timeout_s} s")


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


def node_main(factory: Callable[[], Node], args: list[str] | None = None) -> int:
    """Run a rig node the same way everywhere and turn failures into exit statuses.

    The node's ``run(stop)`` method holds its loop; SIGINT/SIGTERM set ``stop``.

    Returns
    -------
    int
        0 when ``run`` returned normally, ``EXIT_CONFIG`` on a configuration error,
        ``EXIT_FAULT`` on a runtime fault, ``128 + signal`` if interrupted before done.
    """
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    stop = StopRequest()
    node = None
    status = 0
    try:
        node = factory()
        done = node.run(stop)
        if not done and stop.signum is not None:
            status = 128 + stop.signum
    except ConfigError as exc:
        print(f"[ERROR] {exc}", file=sys.stderr, flush=True)
        status = EXIT_CONFIG
    except RigError as exc:
        print(f"[ERROR] {exc}", file=sys.stderr, flush=True)
        status = EXIT_FAULT
    except KeyboardInterrupt:
        status = 128 + signal.SIGINT
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return status
