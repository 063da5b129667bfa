"""ROS parameters for the core's configuration dataclasses: declaration, validation, live updates.

A node lists the dataclasses it owns (config.NODE_PARAMS). Every field becomes a parameter
with a ParameterDescriptor (description, range, read-only). The parameter files the node was
started with are checked by the same rules as the offline engine (unknown keys and wrong types
are errors). Live updates are validated by rebuilding the dataclasses: a bad value is rejected
with the reason and the old one kept; accepted values wait in `pending` until the node takes
them at its next step boundary.
"""
from __future__ import annotations

import array
import dataclasses
import faulthandler
import functools
import signal
import sys
import threading
from typing import Any, Callable, Sequence

import rclpy
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException, ParameterUninitializedException
from rclpy.clock import Clock, ClockType, JumpThreshold
from rclpy.duration import Duration
from rclpy.executors import ExternalShutdownException
from rclpy.experimental import EventsExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.signals import SignalHandlerOptions
from rclpy.subscription import Subscription
from rclpy.task import Future

from hybrid_force_control.config import NODE_PARAMS, ROS_BUILTIN, build_node_config, node_parameter_names, read_parameter_file
from hybrid_force_control.graph import STACKS_SIGNAL
from hybrid_force_control.params import ConfigError, kind


def descriptor(field: dataclasses.Field) -> ParameterDescriptor:
    """The ParameterDescriptor of one dataclass field."""
    meta = field.metadata
    d = ParameterDescriptor(description=meta["description"], read_only=meta["read_only"])
    if meta["choices"]:
        d.additional_constraints = "one of: " + ", ".join(meta["choices"])
    k = kind(field.default)
    if k == "float" and (meta["low"] is not None or meta["high"] is not None):
        d.floating_point_range = [FloatingPointRange(from_value=float(meta["low"]), to_value=float(meta["high"]), step=0.0)]
    elif k == "int" and (meta["low"] is not None or meta["high"] is not None):
        d.integer_range = [IntegerRange(from_value=int(meta["low"]), to_value=int(meta["high"]), step=0)]
    elif k == "float_array" and meta["low"] is not None:
        d.additional_constraints = f"each value in [{meta['low']}, {meta['high']}]"
    return d


def plain(value: Any) -> Any:
    """A parameter value as the dataclasses take it: arrays become tuples, an unset array ()."""
    if value is None:
        return ()
    if isinstance(value, (list, tuple, array.array)):
        return tuple(value)
    return value


def _value(node: Node, name: str) -> Any:
    """A declared parameter's value; None for an array declared by type that nothing set."""
    try:
        return node.get_parameter(name).value
    except ParameterUninitializedException:
        return None


def params_files(argv: Sequence[str]) -> list[str]:
    """The --params-file arguments of a ROS command line."""
    return [argv[i + 1] for i, a in enumerate(argv[:-1]) if a == "--params-file"]


class NodeParameters:
    """Declares, validates and holds the configuration dataclasses of one node."""

    def __init__(self, node: Node, node_name: str, cli_args: Sequence[str] | None = None) -> None:
        """cli_args: the node's own ROS arguments (rclpy Node(cli_args=...)), checked like the process's."""
        self.node = node
        self.node_name = node_name
        self.classes = NODE_PARAMS[node_name]
        for path in params_files(sys.argv) + params_files(cli_args or ()):  # the offline engine's rules, before rclpy's own
            values = read_parameter_file(path)[node_name]
            core = {k: v for k, v in values.items() if k not in ROS_BUILTIN}
            try:
                for cls in self.classes:
                    build_node_config(node_name, cls, core)
            except ConfigError as exc:
                raise ConfigError(f"{path}: {exc}") from exc
        for cls in self.classes:
            for f in dataclasses.fields(cls):
                if f.default == ():
                    default = Parameter.Type.STRING_ARRAY  # rclpy cannot infer the type of []
                else:
                    default = list(f.default) if isinstance(f.default, tuple) else f.default
                try:
                    node.declare_parameter(f.name, default, descriptor(f))
                except (InvalidParameterTypeException, InvalidParameterValueException) as exc:
                    raise ConfigError(str(exc).replace("\n", " ")) from exc  # e.g. a bad -p value
        known = node_parameter_names(node_name)
        unknown = sorted(set(node._parameter_overrides) - known - _all_names())
        if unknown:
            raise ConfigError(f"unknown parameter(s) for {node_name}: {', '.join(unknown)}")
        self.values = {n: plain(_value(node, n)) for n in known - ROS_BUILTIN}
        self.configs = self._build(self.values)
        self.pending: dict[type, Any] | None = None
        node.add_on_set_parameters_callback(self._on_set)

    def _build(self, values: dict[str, Any]) -> dict[type, Any]:
        return {cls: build_node_config(self.node_name, cls, values) for cls in self.classes}

    def get(self, cls: type) -> Any:
        return self.configs[cls]

    def _on_set(self, params: list[Parameter]) -> SetParametersResult:
        candidate = dict(self.values)
        for p in params:
            if p.name in ROS_BUILTIN:
                continue
            candidate[p.name] = plain(p.value)
        try:
            configs = self._build(candidate)
        except ConfigError as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        self.values = candidate
        self.pending = configs
        return SetParametersResult(successful=True)

    def take_pending(self) -> dict[type, Any] | None:
        """The configurations accepted since the last call, or None; call at a step boundary."""
        pending, self.pending = self.pending, None
        if pending is not None:
            self.configs = pending
        return pending


def _all_names() -> frozenset[str]:
    """Every parameter any node of the package declares ('/**' entries reach every node)."""
    return frozenset().union(*(node_parameter_names(n) for n in NODE_PARAMS))


SPIN_SLICE_S = 3600.0  # s; any finite timeout will do, see spin_until
TAKE_WAITING_S = 0.1  # s between two looks for messages the executor was not woken for
STOP_POLL_S = 0.05  # s between two looks for a stop signal
# A node that exits drops whatever DDS has not delivered yet, so the sim and the bag player wait
# for their reliable readers' acknowledgements first, and log the outcome with these lines. A
# reader acknowledges at the writer's heartbeat (Fast DDS: every 3 s), and gets a sample it
# missed only then, so the wait takes up to that long.
ACK_TIMEOUT_S = 10.0  # s, the longest wait for the acknowledgements
ACKED = "every subscriber has acknowledged the last messages"  # the log line once they have
NOT_ACKED = "not every subscriber acknowledged the last messages"  # ... and once the wait gives up


def log_acknowledgements(logger, pending: list[str]) -> None:
    """The outcome of the end-of-run wait: ACKED, or a warning naming the topics still pending."""
    if pending:
        logger.warn(f"{NOT_ACKED} within {ACK_TIMEOUT_S:g} s: {', '.join(pending)}")
    else:
        logger.info(ACKED)


def take_waiting(node: Node) -> dict[str, int]:
    """Hand every message waiting in node's subscriptions to its callback; {topic: count taken}.

    rclpy 7.1.6's executors now and then leave a message in a subscription without waking up
    for it (seen with both the SingleThreadedExecutor and the EventsExecutor: a controller that
    never answered one state, a recorder that missed the last messages of a run). Lockstep
    would stall on such a message; this look, a few times a second, takes it. The executor's
    own event for a message taken here then finds the subscription empty and does nothing.
    The SingleThreadedExecutor also rebuilds its wait set for every message it hands out, so a
    node that takes many messages (the recorder) calls this after each wake-up to take its
    backlog in one go. Each subscription's backlog is taken first, then handed to its callback
    message by message, in order.
    """
    taken: dict[str, int] = {}
    for sub in list(node.subscriptions):
        with sub.handle:  # each subscription's backlog in one go, then its callbacks
            backlog = list(iter(functools.partial(sub.handle.take_message, sub.msg_type, sub.raw), None))
        if not backlog:
            continue
        callback = sub.callback
        if sub._callback_type is Subscription.CallbackType.MessageOnly:
            for msg, _ in backlog:
                callback(msg)
        else:
            for msg, info in backlog:
                callback(msg, info)
        taken[sub.topic_name] = len(backlog)
    return taken


def spin_until(nodes: Sequence[Node], done: Future, stop: threading.Event) -> None:
    """Spin nodes (of one context) on one EventsExecutor until done completes or rclpy shuts down;
    once stop is set, done completes with 0.

    The EventsExecutor is the fastest executor here across processes: the lockstep floor of four
    processes measured about 2x that of the SingleThreadedExecutor (benchmarks/floor.py, README
    "Performance"). In rclpy 7.1.6 its spin(), and spin_once() or spin_until_future_complete()
    without a timeout, wait on an infinite deadline that returns at once: the loop then holds the
    event queue's lock and starves the DDS and timer threads, so nothing from another process
    ever arrives. Every call here therefore has a finite timeout.

    stop is looked at by a timer, between callbacks: a signal handler that set the Future itself
    could interrupt the Future's own lock.
    """
    context = nodes[0].context
    executor = EventsExecutor(context=context)
    steady = Clock(clock_type=ClockType.STEADY_TIME)
    for node in nodes:
        executor.add_node(node)
        node.create_timer(TAKE_WAITING_S, functools.partial(take_waiting, node), clock=steady)
    nodes[0].create_timer(STOP_POLL_S, lambda: stop.is_set() and not done.done() and done.set_result(0), clock=steady)
    try:
        while context.ok() and not done.done():
            executor.spin_until_future_complete(done, timeout_sec=SPIN_SLICE_S)
    finally:
        executor.shutdown(timeout_sec=1.0)


def dump_stacks_on_signal() -> None:
    """Write every thread's Python stack to stderr (the node's log) on graph.STACKS_SIGNAL, which a
    node gets when it has not exited in time after SIGINT, just before it is killed."""
    faulthandler.register(STACKS_SIGNAL, all_threads=True)


def run_node(factory: Callable[[], Node], args: Sequence[str] | None = None) -> int:
    """Init rclpy, spin the node that factory builds, and shut down cleanly (Jazzy-safe)."""
    return run_nodes([factory], args)


def run_nodes(factories: Sequence[Callable[[], Node]], args: Sequence[str] | None = None) -> int:
    """Init rclpy, build a node with each factory, spin them all on one executor, shut down cleanly.

    When a node has a `done` Future (the sim), the process spins until it completes and exits
    with its result; otherwise until SIGINT or SIGTERM, after which it exits with 0. A
    configuration error is printed as one line and gives exit status 2, not a traceback.

    rclpy's own signal handlers would shut the context down at once, under a callback that may be
    publishing: the callback then fails ("publisher's context is invalid") with a FATAL log and a
    traceback. These only ask the spin loop to stop; the nodes are destroyed between callbacks.
    """
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    stop = threading.Event()
    previous = {sig: signal.signal(sig, lambda *_: stop.set()) for sig in (signal.SIGINT, signal.SIGTERM)}
    dump_stacks_on_signal()
    nodes: list[Node] = []
    try:
        for factory in factories:
            try:
                nodes.append(factory())
            except ConfigError as exc:
                print(f"{factory.__name__}: {exc}", file=sys.stderr)
                return 2
        done = next((n.done for n in nodes if getattr(n, "done", None) is not None), None) or Future()  # a node that ends by itself
        spin_until(nodes, done, stop)
        return int(done.result() or 0)  # None if rclpy was shut down from outside
    except ExternalShutdownException:
        pass
    finally:
        for node in nodes:
            node.destroy_node()
        rclpy.try_shutdown()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    return 0


MATCH_PERIOD_S = 0.02  # s between two looks at a start-up condition on the graph (when_matched)


def when_matched(node: Node, matched: Callable[[], bool], then: Callable[[], None]):
    """Call then() once, at the first look (every MATCH_PERIOD_S, on the steady clock) at which
    matched() holds; returns the timer, which the caller may cancel sooner."""
    def look() -> None:
        if matched():
            timer.cancel()
            then()

    timer = node.create_timer(MATCH_PERIOD_S, look, clock=Clock(clock_type=ClockType.STEADY_TIME))
    return timer


def on_clock_reset(node: Node, callback: Callable[[], None]) -> object:
    """Call callback when the node's ROS clock jumps back (a new sim run restarts /clock).

    Returns the handle, which must be kept alive.
    """
    threshold = JumpThreshold(min_forward=None, min_backward=Duration(nanoseconds=-1), on_clock_change=False)
    return node.get_clock().create_jump_callback(threshold, post_callback=lambda _jump: callback())
