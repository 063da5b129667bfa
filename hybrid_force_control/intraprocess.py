"""Intra-process delivery: the graph's messages between nodes of one process, past the middleware.

What rclcpp's intra-process communication is to C++ nodes, for `hfc run --composed`: a message
that a node of the process publishes on one of the hub's topics (composed mode: the graph's
topics, messages.INTRAPROCESS_TOPICS) is handed, as the
same CDR bytes, to the callbacks of the process's own subscriptions to that topic, and to the
recorder's writer, without a publish to the middleware or a take from it.
In a composed lockstep run those were about 40 % of a step's cost: 7 publishes and 6 takes a
step, and the recorder's takes of the 7 messages (README "Performance").

Every publisher and subscription is still created in the middleware, with its QoS, so the graph
looks the same from everywhere: the sim's start-up check, the mixer's match of its inputs and
the recorder's discovery see the same endpoints as in the separate-process graph. A publisher
also publishes to the middleware whenever a subscriber outside the process matches it. What the
process's own subscriptions then receive from the middleware is that copy and is dropped; a
message on such a topic from a publisher in another process is dropped with it (the node logs
a warning once): in composed mode the process's own publisher is the topic's one source. Both
are looked at every REMOTE_CHECK_S, off the per-message path.

Deliveries wait in one queue, in the order they were published, and are handed out by a task
of the executor (Executor.create_task), at most DRAIN_BUDGET of them per task, so that the
executor's timers run between them: never from within publish(), which would run a subscriber
before the publisher's callback has finished. The recorder's writer is called at once, from
publish(), with the time of the publish as the message's log and publish time.

    hub = intraprocess.install(context, topics)     # before the nodes are built
    hub.attach(executor, host_node, failed)         # before spinning
    intraprocess.uninstall(context)                 # after the nodes are destroyed
"""
from __future__ import annotations

import collections
from typing import Any, Callable, Iterable

DRAIN_BUDGET = 64  # deliveries per executor task, about 10 lockstep steps
REMOTE_CHECK_S = 0.1  # s between two looks for subscribers outside the process

_HUBS: dict[int, "IntraProcess"] = {}


def install(context, topics: Iterable[str]) -> "IntraProcess":
    """A hub that carries topics between the nodes of context built from now on."""
    hub = _HUBS[id(context)] = IntraProcess(topics)
    return hub


def uninstall(context) -> None:
    _HUBS.pop(id(context), None)


def hub_of(node) -> "IntraProcess | None":
    return _HUBS.get(id(node.context))


def create_publisher(node, kind: type, topic: str, qos):
    """node's publisher of kind on topic, through the context's hub if it has one and carries topic."""
    pub = node.create_publisher(kind, topic, qos)
    hub = hub_of(node)
    return pub if hub is None or topic not in hub.topics else hub.publisher(pub, topic)


def create_subscription(node, kind: type, topic: str, callback: Callable[[bytes], None], qos):
    """A raw subscription of node whose messages go to callback: from the context's hub if it has
    one and carries topic, from the middleware otherwise."""
    hub = hub_of(node)
    if hub is None or topic not in hub.topics:
        return node.create_subscription(kind, topic, callback, qos, raw=True)
    return hub.subscribe(node, kind, topic, callback, qos)


class LocalPublisher:
    """A publisher of the process whose messages go through its hub; everything else is the rclpy
    Publisher's (get_subscription_count, wait_for_all_acked, ...)."""

    def __init__(self, hub: "IntraProcess", pub, topic: str) -> None:
        self._hub, self._pub, self.topic = hub, pub, topic
        self.remote = False  # a subscriber outside the process matches: publish to the middleware too

    def publish(self, data: bytes) -> None:
        if self.remote:
            self._pub.publish(data)
        self._hub.deliver(self.topic, data)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._pub, name)


class IntraProcess:
    """The process's deliveries (see the module's docstring)."""

    def __init__(self, topics: Iterable[str]) -> None:
        self.topics = frozenset(topics)
        self.subscribers: dict[str, list[Callable[[bytes], None]]] = collections.defaultdict(list)
        self.writers: dict[str, list[Callable[[bytes], None]]] = collections.defaultdict(list)
        self.readers: list[tuple[Any, str, Any]] = []  # (node, topic, subscription): the process's middleware readers
        self.publishers: list[LocalPublisher] = []
        self.queue: collections.deque = collections.deque()
        self.dropped: collections.Counter = collections.Counter()  # middleware messages dropped per topic
        self.error: BaseException | None = None
        self._executor = None
        self._failed: Callable[[], None] = lambda: None
        self._scheduled = False
        self._warned: set[str] = set()

    def carries(self, topic: str) -> bool:
        """True once a publisher of the process on topic goes through the hub."""
        return self._local_publishers(topic) > 0

    def publisher(self, pub, topic: str) -> LocalPublisher:
        local = LocalPublisher(self, pub, topic)
        self.publishers.append(local)
        return local

    def subscribe(self, node, kind: type, topic: str, callback: Callable[[bytes], None], qos):
        self.subscribers[topic].append(callback)
        return self._reader(node, kind, topic, qos)

    def record(self, node, kind: type, topic: str, write: Callable[[bytes], None], qos, **kwargs: Any):
        """A subscription of the recorder node to topic: write(data) is called from each publish of
        the process's publisher on it."""
        self.writers[topic].append(write)
        return self._reader(node, kind, topic, qos, **kwargs)

    def _reader(self, node, kind: type, topic: str, qos, **kwargs: Any):
        def from_middleware(_data: bytes) -> None:
            self.dropped[topic] += 1

        sub = node.create_subscription(kind, topic, from_middleware, qos, raw=True, **kwargs)
        self.readers.append((node, topic, sub))
        return sub

    def _local_publishers(self, topic: str) -> int:
        return sum(p.topic == topic for p in self.publishers)

    def attach(self, executor, host, failed: Callable[[], None]) -> None:
        """Hand deliveries out through executor's tasks; host, a node executor spins, looks for
        subscribers outside the process every REMOTE_CHECK_S; failed() is called once a callback
        raised (the exception is in `error`)."""
        from rclpy.clock import Clock, ClockType

        self._executor, self._failed = executor, failed
        self.check_remote()
        host.create_timer(REMOTE_CHECK_S, self.check_remote, clock=Clock(clock_type=ClockType.STEADY_TIME))
        if self.queue:
            self._schedule()

    def check_remote(self) -> None:
        """Publish to the middleware where a subscriber outside the process matches; warn, once per
        topic, where a dropped message may have come from a publisher outside it."""
        readers = collections.Counter(topic for _, topic, _ in self.readers)
        for p in self.publishers:
            p.remote = p.get_subscription_count() > readers[p.topic]
        for node, topic, sub in self.readers:
            if self.dropped[topic] and topic not in self._warned and sub.get_publisher_count() > self._local_publishers(topic):
                self._warned.add(topic)
                node.get_logger().warn(
                    f"{topic} has a publisher in another process: in composed mode its messages are not delivered, "
                    "this process's own publisher is the topic's source"
                )

    def deliver(self, topic: str, data: bytes) -> None:
        for write in self.writers.get(topic, ()):
            write(data)
        callbacks = self.subscribers.get(topic)
        if callbacks:
            for callback in callbacks:  # one or two: a loop of appends, not a generator per publish
                self.queue.append((callback, data))
            if not self._scheduled and self._executor is not None:
                self._schedule()

    def _schedule(self) -> None:
        self._scheduled = True
        self._executor.create_task(self.drain)

    def drain(self) -> None:
        """Hand out up to DRAIN_BUDGET waiting deliveries, then leave the rest to a new task.

        An exception in a callback is kept in `error` and stops the deliveries: rclpy 7.1.6's
        EventsExecutor crashes the process on a task that raises. The caller looks at `error`."""
        queue = self.queue
        try:
            for _ in range(DRAIN_BUDGET):
                if not queue:
                    break
                callback, data = queue.popleft()
                callback(data)
        except BaseException as exc:  # noqa: BLE001 - kept for the caller, see the docstring
            self.error = exc
            queue.clear()
            self._executor = None
            self._failed()
            return
        if queue:
            self._executor.create_task(self.drain)  # still scheduled
        else:
            self._scheduled = False
