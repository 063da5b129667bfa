"""The intra-process hub of composed mode, with real nodes on a real EventsExecutor in this process."""
from __future__ import annotations

import contextlib
from typing import Iterator

import pytest
import rclpy
from rclpy.clock import Clock, ClockType
from rclpy.experimental import EventsExecutor
from rclpy.publisher import Publisher
from rclpy.subscription import Subscription
from rclpy.task import Future
from sensor_msgs.msg import JointState

from hybrid_force_control import intraprocess
from hybrid_force_control import messages as m

TOPICS = (m.TOPIC_JOINT_STATES, m.TOPIC_COMMAND)
BACKSTOP = 100_000  # deliveries after which the ping-pong below stops by itself


@contextlib.contextmanager
def hub_nodes() -> Iterator[tuple]:
    context = rclpy.Context()
    rclpy.init(context=context)
    hub = intraprocess.install(context, TOPICS)
    a, b = (rclpy.create_node(name, context=context) for name in ("ping", "pong"))
    executor = EventsExecutor(context=context)
    try:
        yield hub, a, b, executor
    finally:
        executor.shutdown()
        for node in (a, b):
            node.destroy_node()
        rclpy.try_shutdown(context=context)
        intraprocess.uninstall(context)


def test_a_lockstep_chain_of_deliveries_leaves_the_executor_its_timers():
    """Two nodes answering each other forever, as lockstep does, through the hub: a 10 ms timer
    still fires, because each executor task hands out at most DRAIN_BUDGET deliveries; messages
    keep their order; nothing goes to the middleware without a subscriber outside the process."""
    with hub_nodes() as (hub, a, b, executor):
        to_b = intraprocess.create_publisher(a, JointState, m.TOPIC_JOINT_STATES, m.QOS)
        to_a = intraprocess.create_publisher(b, JointState, m.TOPIC_COMMAND, m.QOS)
        got: list[int] = []

        def answer(pub):
            def on_data(data: bytes) -> None:
                got.append(m.cdr_stamp_ns(data))
                if len(got) < BACKSTOP:
                    pub.publish(m.torque(len(got), ["j1", "j2"], (0.0, 0.0)))
            return on_data

        intraprocess.create_subscription(b, JointState, m.TOPIC_JOINT_STATES, answer(to_a), m.QOS)
        intraprocess.create_subscription(a, JointState, m.TOPIC_COMMAND, answer(to_b), m.QOS)
        done, fired = Future(), []

        def tick() -> None:
            fired.append(len(got))
            if len(fired) == 3:
                done.set_result(True)

        a.create_timer(0.01, tick, clock=Clock(clock_type=ClockType.STEADY_TIME))
        for node in (a, b):
            executor.add_node(node)
        hub.attach(executor, a, failed=lambda: None)
        to_b.publish(m.torque(0, ["j1", "j2"], (0.0, 0.0)))
        executor.spin_until_future_complete(done, timeout_sec=10.0)
        assert len(fired) == 3 and fired[-1] < BACKSTOP, "the timer waited for the chain to end"
        assert got[: fired[-1]] == list(range(fired[-1]))
        assert not any(p.remote for p in hub.publishers) and not hub.dropped


def test_a_callback_that_raises_stops_the_deliveries_and_is_kept():
    """The exception of a subscriber's callback is kept for the caller, and failed() is called;
    the process does not crash (rclpy's EventsExecutor would, on a task that raises)."""
    with hub_nodes() as (hub, a, b, executor):
        pub = intraprocess.create_publisher(a, JointState, m.TOPIC_JOINT_STATES, m.QOS)

        def broken(_data: bytes) -> None:
            raise ValueError("a bad callback")

        intraprocess.create_subscription(b, JointState, m.TOPIC_JOINT_STATES, broken, m.QOS)
        done = Future()
        executor.add_node(a)
        executor.add_node(b)
        hub.attach(executor, a, failed=lambda: done.set_result(True))
        pub.publish(m.torque(0, ["j1", "j2"], (0.0, 0.0)))
        pub.publish(m.torque(1, ["j1", "j2"], (0.0, 0.0)))
        executor.spin_until_future_complete(done, timeout_sec=10.0)
        assert isinstance(hub.error, ValueError) and not hub.queue


def test_without_a_hub_the_helpers_are_rclpys_own():
    """Outside composed mode (no hub installed for the context) nothing changes: an rclpy
    Publisher, a raw rclpy Subscription."""
    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        node = rclpy.create_node("plain", context=context)
        pub = intraprocess.create_publisher(node, JointState, m.TOPIC_JOINT_STATES, m.QOS)
        sub = intraprocess.create_subscription(node, JointState, m.TOPIC_JOINT_STATES, lambda _d: None, m.QOS)
        assert isinstance(pub, Publisher) and isinstance(sub, Subscription) and sub.raw
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)


@pytest.fixture(autouse=True)
def _no_hub_left():
    yield
    assert not intraprocess._HUBS
