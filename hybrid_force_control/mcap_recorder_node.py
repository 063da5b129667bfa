"""MCAP recorder node `mcap_recorder`: `ros2 bag record -a` (storage mcap) built on rclpy.

Every discovery_period it polls the graph and subscribes to each topic that has a publisher
and that it does not record yet, so topics that appear later are recorded too; its log names
each publisher its subscriptions match or lose (so a restarted node is seen recorded again). Like rosbag2
it records /rosout and /parameter_events, skips hidden topics (a name part starting with '_')
unless they are listed in `topics`, and adapts its request to the publishers' offers:
reliable unless a publisher is best effort, transient local only if every publisher is.
Messages are taken with raw=True and written unchanged: log_time is the time the middleware
received the message (its received_timestamp; time.time_ns() at the callback under an executor
that gives no message info), publish_time the publisher's source timestamp; in composed mode
the graph's messages come from their publish within the process (intraprocess), and both
times are that publish's. The bag is finalized on SIGINT and SIGTERM, after the messages
already queued are written.

The process takes its messages in batches: after each wake-up it waits BATCH_S, then takes
everything queued. The SingleThreadedExecutor rebuilds its wait set of every entity of the node
for each wake-up; woken once per message, as it is when it keeps up, the recorder used more
CPU than any node of a 5-process lockstep graph on a 2-core machine. Since log_time comes from
the middleware, waiting changes no time in the bag; the topics' queues (queue_depth) hold the
batch. storage_preset_profile fastwrite (rosbag2's preset) writes no chunks: nothing is
compressed mid-recording, for a recorder that shares a real-time loop's thread.

Its process runs under SCHED_FIFO at thread_priority, the loop nodes' 50: under the default
scheduler, beside a lockstep loop under FIFO and a busy process of the host, the recorder fell
behind by more than the publishers' history and lost messages, and below the loop (40) it lost
some once. In real time `hfc run` gives it 40, below the loop, whose timer it would otherwise
delay (README "`ros2 run` and the nodes").

    mcap_recorder --ros-args -p bag_path:=bags/run1 [-p "topics:=[/joint_states]"] [-p storage_preset_profile:=fastwrite]
"""
from __future__ import annotations

import functools
import re
import signal
import threading
import time
from typing import Any

import rclpy
from rclpy.clock import Clock as RclClock
from rclpy.clock import ClockType
from rclpy.event_handler import QoSMessageLostInfo, SubscriptionEventCallbacks
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions
from rclpy.qos import QoSDurabilityPolicy, QoSHistoryPolicy, QoSProfile, QoSReliabilityPolicy
from rclpy.subscription import Subscription

from hybrid_force_control import intraprocess
from hybrid_force_control.bag import BagError, BagWriter, message_class, qos_profiles_yaml
from hybrid_force_control.config import RecorderConfig
from hybrid_force_control.params import ConfigError
from hybrid_force_control.ros_params import NodeParameters, dump_stacks_on_signal, take_waiting
from hybrid_force_control.timebase import take_priority

BATCH_S = 0.01  # s between a wake-up and the take of everything queued
DRAIN_QUIET_S = 0.2  # s without a message that ends the drain after a stop signal
DRAIN_LIMIT_S = 5.0  # s, the longest the drain may take
LOST = "lost by the middleware"  # summary()'s words for the messages the middleware reported lost
# A wake-up whose wall time exceeds its CPU time by more than this is a stall of the process (not
# scheduled, stopped, swapped out): longer than the publishers' history of 1000 lasts at 1000 steps/s.
STALL_S = 1.0
STALLED = "recorder stalled"  # summary()'s words for the stalls
NO_INFO: dict[str, Any] = {}  # the message info of a message that did not come through the middleware


def _publishers(n: int) -> str:
    return "a publisher" if n == 1 else f"{n} publishers"


def is_hidden(topic: str) -> bool:
    """True for topics that ROS tools hide, e.g. /foo/_action/status."""
    return any(part.startswith("_") for part in topic.split("/"))


class McapRecorder(Node):
    """Records topics of the ROS graph into one rosbag2 MCAP bag.

    Library use: construct it (parameter_overrides=[Parameter('bag_path', value=...)]), spin
    it in any executor, then call close(), which finalizes the bag and returns the counts;
    summary() gives the lines that main() logs at the end.
    """

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("mcap_recorder", **kwargs)
        config: RecorderConfig = NodeParameters(self, "mcap_recorder", kwargs.get("cli_args")).get(RecorderConfig)
        bag_path, topics, period = config.bag_path, config.topics, config.discovery_period
        self.queue_depth = config.queue_depth
        self.thread_priority = config.thread_priority
        self.discovery_period = period  # s
        if not bag_path:
            raise ConfigError("parameter bag_path is required: --ros-args -p bag_path:=PATH")
        self.only_topics = frozenset(topics)
        self.writer = BagWriter(bag_path, chunked=config.storage_preset_profile != "fastwrite")
        self.lost: dict[str, int] = {}  # messages the middleware reported lost, per topic
        self.stalls: list[float] = []  # s, each stall of the process (note_wakeup)
        self._recorded: dict[str, Subscription] = {}
        self._matched: dict[str, int] = {}  # publishers each recorded topic's subscription has matched, as last logged
        self._ignored: set[str] = set()  # topics already warned about
        self.last_message_at = time.monotonic()
        self.get_logger().info(f"recording to {self.writer.path} ({self.writer.file_path.name})")
        self.discover()
        # A steady clock: under use_sim_time a ROS-time timer would wait for /clock, i.e. for the sim.
        self._timer = self.create_timer(period, self.discover, clock=RclClock(clock_type=ClockType.STEADY_TIME))

    def discover(self) -> list[str]:
        """Subscribe to every new topic that has a publisher; return the new topic names."""
        new = []
        for name, types in self.get_topic_names_and_types():
            if name in self._recorded or name in self._ignored:
                continue
            if self.only_topics and name not in self.only_topics:
                continue
            if not self.only_topics and is_hidden(name):
                continue
            offers = [info.qos_profile for info in self.get_publishers_info_by_topic(name)]
            if not offers:
                continue  # nothing to record yet, and no offer to adapt the request to
            if len(types) != 1:
                self._ignore(name, f"has {len(types)} types ({', '.join(types)})")
                continue
            try:
                msg_type = message_class(types[0])
                self.writer.add_topic(name, types[0], qos=qos_profiles_yaml(offers))
            except BagError as exc:
                self._ignore(name, str(exc))
                continue
            events = SubscriptionEventCallbacks(message_lost=functools.partial(self._on_lost, name))
            hub = intraprocess.hub_of(self)
            if hub is not None and hub.carries(name):  # composed: written from each publish
                self._recorded[name] = hub.record(self, msg_type, name, functools.partial(self._on_local, name),
                                                  self._request_qos(offers), event_callbacks=events)
            else:
                self._recorded[name] = self.create_subscription(msg_type, name, functools.partial(self._on_message, name),
                                                                self._request_qos(offers), raw=True, event_callbacks=events)
            new.append(name)
            self.get_logger().info(f"subscribed to {name} [{types[0]}]")
        self.log_publishers()
        return new

    def _request_qos(self, offers: list[QoSProfile]) -> QoSProfile:
        """rosbag2's adapt_request_to_offers with keep-last queue_depth."""
        reliable = all(q.reliability == QoSReliabilityPolicy.RELIABLE for q in offers)
        latched = all(q.durability == QoSDurabilityPolicy.TRANSIENT_LOCAL for q in offers)
        return QoSProfile(
            history=QoSHistoryPolicy.KEEP_LAST,
            depth=self.queue_depth,
            reliability=QoSReliabilityPolicy.RELIABLE if reliable else QoSReliabilityPolicy.BEST_EFFORT,
            durability=QoSDurabilityPolicy.TRANSIENT_LOCAL if latched else QoSDurabilityPolicy.VOLATILE,
        )

    def _ignore(self, name: str, reason: str) -> None:
        self._ignored.add(name)
        self.get_logger().warn(f"not recording {name}: {reason}")

    def _on_message(self, topic: str, data: bytes, info: dict[str, Any]) -> None:
        if self.writer.closed:
            return
        self.last_message_at = time.monotonic()
        self.writer.write(topic, data, info.get("received_timestamp") or time.time_ns(), info.get("source_timestamp") or None)

    def _on_local(self, topic: str, data: bytes) -> None:
        """A message from a publisher of this process (intraprocess): log and publish time are now."""
        self._on_message(topic, data, NO_INFO)

    def log_publishers(self) -> None:
        """Log each change in the publishers a recorded topic's subscription has matched: a node
        that started or restarted is recorded from here on; one that exits is gone at once, one
        that died once the middleware's lease on it expires. Polled from discover(): rclpy 7.1.6
        now and then never called the `matched` event of a subscription made on a running graph."""
        for name, sub in self._recorded.items():
            now, before = sub.get_publisher_count(), self._matched.get(name, 0)
            if now > before:
                self.get_logger().info(f"matched {_publishers(now - before)} of {name} ({now} now)")
            elif now < before:
                self.get_logger().info(f"{_publishers(before - now)} of {name} went away ({now} now)")
            self._matched[name] = now

    def _on_lost(self, topic: str, event: QoSMessageLostInfo) -> None:
        self.lost[topic] = self.lost.get(topic, 0) + event.total_count_change

    def note_wakeup(self, stalled_s: float) -> None:
        """Count a stall: one wake-up of main()'s loop whose wall time exceeded its thread's CPU
        time by stalled_s, when that is more than STALL_S. After a stall of 2-4 s Fast DDS 2.14.5
        at times delivered no more messages of one publishing process's topics to the recorder,
        and reported no loss (README "Recording"), so a stall is a warning."""
        if stalled_s > STALL_S:
            self.stalls.append(stalled_s)
            self.get_logger().warn(f"{STALLED}: the process was not run for {stalled_s:.1f} s; the bag may lack messages from here on")

    def close(self) -> dict[str, int]:
        """Finalize the bag (idempotent) and return the messages written per topic."""
        self.writer.close()
        return self.writer.counts

    def summary(self) -> list[str]:
        """Log lines: the bag, per-topic counts, any messages the middleware lost, and the stalls."""
        counts = self.writer.counts
        lines = [f"bag {self.writer.path}: {sum(counts.values())} messages on {len(counts)} topics"]
        for name, count in counts.items():
            lost = self.lost.get(name, 0)
            lines.append(f"  {name}: {count}" + (f" ({lost} {LOST})" if lost else ""))
        if self.stalls:
            lines.append(f"{STALLED} {len(self.stalls)} time(s), the longest for {max(self.stalls):.1f} s")
        return lines


def losses_in_log(text: str) -> dict[str, int]:
    """{topic: messages lost} from the summary() lines in a recorder's log text."""
    return {m[1]: int(m[2]) for m in re.finditer(rf"\s(/\S*): \d+ \((\d+) {LOST}\)$", text, re.MULTILINE)}


def stalls_in_log(text: str) -> tuple[int, float] | None:
    """(stalls, the longest in s) from the summary() lines in a recorder's log text, or None."""
    m = re.search(rf"\]: {STALLED} (\d+) time\(s\), the longest for ([\d.]+) s$", text, re.MULTILINE)
    return (int(m[1]), float(m[2])) if m else None


def take_batch(executor, node: Node) -> None:
    """One wake-up of the recorder's process: wait for a message (at most 0.05 s), BATCH_S more,
    then take everything queued in one go."""
    executor.spin_once(timeout_sec=0.05)
    time.sleep(BATCH_S)
    take_waiting(node)


def main(args: list[str] | None = None) -> int:
    # rclpy's own handlers would shut the context down at once and drop what is still queued;
    # these only ask the loop to stop, so the queues are drained into the bag first.
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    dump_stacks_on_signal()
    node = None
    logger = rclpy.logging.get_logger("mcap_recorder")
    try:
        node = McapRecorder()
        take_priority(node, node.thread_priority, "recorder")  # the process's scheduler; in a composed process the loop nodes set it
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        off_cpu = time.monotonic() - time.thread_time()  # grows by the time the loop's thread does not run
        while not stop.is_set():
            take_batch(executor, node)
            before, off_cpu = off_cpu, time.monotonic() - time.thread_time()
            node.note_wakeup(off_cpu - before)
        deadline = time.monotonic() + DRAIN_LIMIT_S
        while time.monotonic() - node.last_message_at < DRAIN_QUIET_S and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.02)
            take_waiting(node)  # the backlog of this wake-up, in one go
    except (ConfigError, BagError) as exc:
        logger.error(str(exc))
        return 2
    finally:
        if node is not None:
            node.close()
            log = logger.warn if any(node.lost.values()) or node.stalls else logger.info
            for line in node.summary():
                log(line)
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
