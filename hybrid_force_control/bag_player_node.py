"""Bag player node `bag_player`: `ros2 bag play` (storage mcap) built on rclpy.

Each recorded message is published again as its recorded CDR bytes, unchanged, with its
recorded type, in log-time order. Message k of the bag goes out at wall time

    wall_k = wall_0 + (t_k - t_0) / rate

on the steady clock, where t_k is its log time and (t_0, wall_0) is the anchor taken when
playback starts, resumes or changes rate. Pausing freezes bag time; resuming continues from
where it stopped. With `clock`, /clock carries bag time every `clock_period` of wall time (also
while paused, frozen), and a recorded /clock is not replayed, so there is one clock source.

Publishers are reliable and keep-last `queue_depth`; transient local where every recorded offer
(the channel metadata `offered_qos_profiles`) was. Like `ros2 bag play`, the player does not wait
for subscribers: whoever is not yet matched misses the first messages. To play to a known
audience, start paused, let the subscribers connect, then resume. At the end of the bag the
player waits (at most ros_params.ACK_TIMEOUT_S) until reliable subscribers have acknowledged
what it sent, logs whether they all did (ros_params.ACKED, or a warning naming the topics
that were not), then exits with status 0, or starts over at `start_offset` with `loop`.

Services (std_srvs): ~/pause, ~/resume, ~/toggle_paused, ~/play_next (publish the next message
while paused) as Trigger, ~/set_paused as SetBool. A bag that cannot be played gives one line
naming the problem and exit status 2.

    bag_player --ros-args -p bag_path:=bags/run1 [-p rate:=2.0] [-p clock:=true] \\
        [-p "topics:=[/joint_states]"] [-p "remap:=['/joint_states:=/replay/joint_states']"]
"""
from __future__ import annotations

import array
import signal
import sys
import threading
import time
from typing import Any, Iterator

import rclpy
import yaml
from rclpy.duration import Duration
from rclpy.exceptions import InvalidTopicNameException
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.publisher import Publisher
from rclpy.qos import QoSDurabilityPolicy, QoSHistoryPolicy, QoSProfile, QoSReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from rosgraph_msgs.msg import Clock
from std_srvs.srv import SetBool, Trigger

from hybrid_force_control.bag import SERIALIZATION_FORMAT, BagError, BagReader, BagRecord, message_class
from hybrid_force_control.config import PlayerConfig
from hybrid_force_control.messages import TOPIC_CLOCK, to_time
from hybrid_force_control.params import ConfigError
from hybrid_force_control.ros_params import ACK_TIMEOUT_S, NodeParameters, dump_stacks_on_signal, log_acknowledgements

NODE_NAME = "bag_player"
MAX_WAIT_S = 0.05  # s, the longest the loop sleeps, so that signals are seen promptly
BATCH_S = 0.01  # s of publishing, when behind schedule, before requests are served again
CLOCK_QOS = QoSProfile(history=QoSHistoryPolicy.KEEP_LAST, depth=10, reliability=QoSReliabilityPolicy.RELIABLE)


def absolute(topic: str) -> str:
    """A topic name as a bag stores it: recorded names are fully qualified."""
    return topic if topic.startswith("/") else "/" + topic


def _durability(value: Any) -> str:
    """Durability of one rosbag2 QoS profile: a string in Jazzy, rmw's enum number before Iron."""
    if isinstance(value, int) and not isinstance(value, bool):
        return {1: "transient_local", 2: "volatile"}.get(value, "system_default")
    return str(value).lower()


def playback_qos(offered_qos_profiles: str, depth: int) -> QoSProfile:
    """Reliable keep-last depth; transient local if every recorded offer was.

    offered_qos_profiles : rosbag2's YAML list of the offers seen when recording; an empty or
    unreadable value means no known offer, and gives volatile.
    """
    try:
        offers = yaml.safe_load(offered_qos_profiles) if offered_qos_profiles else []
    except yaml.YAMLError:
        offers = []
    if not isinstance(offers, list):
        offers = []
    latched = bool(offers) and all(isinstance(o, dict) and _durability(o.get("durability")) == "transient_local" for o in offers)
    return QoSProfile(
        history=QoSHistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability=QoSReliabilityPolicy.RELIABLE,
        durability=QoSDurabilityPolicy.TRANSIENT_LOCAL if latched else QoSDurabilityPolicy.VOLATILE,
    )


class BagPlayer(Node):
    """Replays one rosbag2 MCAP bag onto the ROS graph with its recorded timing.

    Library use: construct it (parameter_overrides=[Parameter('bag_path', value=...)]; raises
    BagError or ConfigError for a bag or parameters it cannot play), then alternate
    `wait = player.poll()` with `executor.spin_once(timeout_sec=wait)` until `player.finished`.
    """

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **kwargs)
        self._params = NodeParameters(self, NODE_NAME)
        config: PlayerConfig = self._params.get(PlayerConfig)
        if not config.bag_path:
            raise ConfigError("parameter bag_path is required: --ros-args -p bag_path:=PATH")
        self.config = config
        self.rate = config.rate
        self.reader = BagReader(config.bag_path)
        try:
            self._setup()
        except BaseException:
            self.reader.close()
            raise

    # ------------------------------------------------------------------ set-up

    def _setup(self) -> None:
        config, log = self.config, self.get_logger()
        infos = {t.name: t for t in self.reader.topics()}
        wanted = [absolute(t) for t in config.topics]
        remap = {absolute(old): new for old, new in config.remappings().items()}
        selected = [name for name in infos if not wanted or name in wanted]
        if wanted and not selected:
            raise BagError(f"{self.reader.path}: none of the topics {', '.join(wanted)} is in the bag (it has {', '.join(infos) or 'none'})")
        for name in wanted:
            if name not in infos:
                log.warn(f"topic {name} is not in the bag")
        for name in remap:
            if name not in infos:
                log.warn(f"remap: topic {name} is not in the bag")
        self._pubs: dict[str, Publisher] = {}
        self._silent: set[str] = set()  # iterated for their timing only: a recorded /clock under `clock`
        for name in selected:
            info = infos[name]
            out = remap.get(name, name)
            if config.clock and absolute(out) == TOPIC_CLOCK:
                log.info(f"not replaying the recorded {name}: /clock comes from bag time (clock:=true)")
                self._silent.add(name)
                continue
            if info.serialization_format != SERIALIZATION_FORMAT:
                raise BagError(
                    f"{self.reader.path}: topic {name}: message encoding {info.serialization_format!r} "
                    f"is not supported (only {SERIALIZATION_FORMAT!r})"
                )
            msg_type = message_class(info.type_name)
            try:
                self._pubs[name] = self.create_publisher(msg_type, out, playback_qos(info.offered_qos_profiles, config.queue_depth))
            except InvalidTopicNameException as exc:
                raise ConfigError(f"remap: {out!r} is not a valid topic name ({exc})") from exc
            if out != name:
                log.info(f"playing {name} as {self._pubs[name].topic_name}")
        self._clock_pub = self.create_publisher(Clock, TOPIC_CLOCK, CLOCK_QOS) if config.clock else None
        self.played: dict[str, int] = dict.fromkeys(self._pubs, 0)
        self.lateness_ns = array.array("q")  # publish time minus due time, per message
        self.finished = False
        self.loops = 0
        self._records: Iterator[BagRecord] | None = None
        self._next: BagRecord | None = None
        self.paused = config.start_paused
        self._started = False
        first = self._first_log_time()
        if first is None:
            log.warn(f"{self.reader.path}: the bag holds no messages; nothing to play")
            self.finished = True
            return
        self.bag_start_ns = first  # bag time 0, from which start_offset counts
        self.start_ns = first + round(config.start_offset * 1e9)
        self._rewind()
        if self._next is None:
            log.warn(f"{self.reader.path}: no message of the selected topics after start_offset {config.start_offset} s; nothing to play")
            self.finished = True
            return
        for name, kind, callback in (
            ("~/pause", Trigger, self._on_pause),
            ("~/resume", Trigger, self._on_resume),
            ("~/toggle_paused", Trigger, self._on_toggle),
            ("~/play_next", Trigger, self._on_play_next),
            ("~/set_paused", SetBool, self._on_set_paused),
        ):
            self.create_service(kind, name, callback)
        self._next_clock_ns = time.monotonic_ns()
        total = sum(t.message_count for n, t in infos.items() if n in self._pubs)
        log.info(
            f"playing {self.reader.path}: {total} messages on {len(self._pubs)} topic(s) at rate {self.rate:g}"
            + (f", from {config.start_offset:g} s" if config.start_offset else "")
            + (", publishing /clock" if config.clock else "")
            + (", looping" if config.loop else "")
            + ("; paused: call ~/resume to start" if self.paused else "")
        )

    def _first_log_time(self) -> int | None:
        """Log time of the bag's first message on any topic: bag time 0 of start_offset."""
        records = self.reader.messages()
        try:
            return next(records).log_time_ns
        except StopIteration:
            return None
        finally:
            records.close()  # one reader stream: close before the next iteration starts

    def _rewind(self) -> None:
        """Go to start_offset: the next record is the first one at or after it."""
        if self._records is not None:
            self._records.close()
        self._records = self.reader.messages(topics=[*self._pubs, *self._silent])
        self._anchor(self.start_ns)
        self._advance()
        while self._next is not None and self._next.log_time_ns < self.start_ns:
            self._advance()

    def _advance(self) -> None:
        assert self._records is not None
        self._next = next(self._records, None)

    # ------------------------------------------------------------------ time

    def _anchor(self, bag_ns: int) -> None:
        self._anchor_bag_ns = bag_ns
        self._anchor_wall_ns = time.monotonic_ns()

    def bag_time_ns(self, now_ns: int | None = None) -> int:
        """Bag time now (log-time scale, ns); frozen while paused."""
        if self.paused:
            return self._anchor_bag_ns
        now_ns = time.monotonic_ns() if now_ns is None else now_ns
        return self._anchor_bag_ns + round((now_ns - self._anchor_wall_ns) * self.rate)

    def _due_ns(self, log_time_ns: int) -> int:
        """Steady-clock time at which a message of that log time is due."""
        return self._anchor_wall_ns + round((log_time_ns - self._anchor_bag_ns) / self.rate)

    def _take_rate(self) -> None:
        """A live change of `rate` re-anchors bag time, so playback continues from here."""
        pending = self._params.take_pending()
        if pending is not None and pending[PlayerConfig].rate != self.rate:
            self._anchor(self.bag_time_ns())
            self.rate = pending[PlayerConfig].rate
            self.get_logger().info(f"rate {self.rate:g}")

    # ------------------------------------------------------------------ playing

    def _publish(self, record: BagRecord) -> None:
        if record.topic in self._pubs:
            self._pubs[record.topic].publish(record.data)
            self.played[record.topic] += 1

    def _publish_clock(self, bag_ns: int) -> None:
        if self._clock_pub is not None:
            self._clock_pub.publish(Clock(clock=to_time(max(bag_ns, 0))))

    def poll(self) -> float:
        """Publish every message that is due (and /clock); return seconds until the next is due."""
        if self.finished:
            return 0.0
        if not self._started:  # the schedule starts at the first poll, not at construction
            self._started = True
            self._anchor(self._anchor_bag_ns)
        self._take_rate()
        now = time.monotonic_ns()
        budget_end = now + round(BATCH_S * 1e9)
        while not self.paused and self._next is not None:
            due = self._due_ns(self._next.log_time_ns)
            if due > now:
                break
            self._publish(self._next)
            self.lateness_ns.append(now - due)
            self._advance()
            now = time.monotonic_ns()
            if now > budget_end:
                break
        if self._next is None and not self.paused:
            self._end_of_bag()
            if self.finished:
                return 0.0
        wait_ns = round(MAX_WAIT_S * 1e9)
        if self._clock_pub is not None:
            if now >= self._next_clock_ns:
                self._publish_clock(self.bag_time_ns(now))
                self._next_clock_ns = max(self._next_clock_ns + round(self.config.clock_period * 1e9), now)
            wait_ns = min(wait_ns, self._next_clock_ns - now)
        if not self.paused and self._next is not None:
            wait_ns = min(wait_ns, self._due_ns(self._next.log_time_ns) - now)
        return max(wait_ns, 0) / 1e9

    def _end_of_bag(self) -> None:
        if self.config.loop:
            self.loops += 1
            self._rewind()
            self._publish_clock(self.start_ns)
            return
        self._publish_clock(self.bag_time_ns())
        self.finished = True

    def play_next(self) -> BagRecord | None:
        """While paused: publish the next message, with bag time moved to it; None at the end."""
        if self._next is None and self.config.loop:
            self._end_of_bag()
        record = self._next
        if record is None:
            return None
        self._anchor(record.log_time_ns)
        self._publish_clock(record.log_time_ns)
        self._publish(record)
        self._advance()
        return record

    def set_paused(self, paused: bool) -> None:
        if paused == self.paused:
            return
        self._anchor(self.bag_time_ns())  # freeze (or continue from) the bag time of now
        self.paused = paused
        self._next_clock_ns = time.monotonic_ns()

    def wait_for_acks(self, timeout_s: float = ACK_TIMEOUT_S) -> list[str]:
        """Wait until reliable subscribers acknowledged everything sent, at most timeout_s in all;
        the topics whose subscribers did not."""
        deadline = time.monotonic() + timeout_s
        pending = []
        for pub in [*self._pubs.values(), *([self._clock_pub] if self._clock_pub else [])]:
            left = max(deadline - time.monotonic(), 0.0)
            if not pub.wait_for_all_acked(Duration(nanoseconds=round(left * 1e9))):
                pending.append(pub.topic_name)
        return pending

    # ------------------------------------------------------------------ services

    def _where(self) -> str:
        return f"bag time {(self.bag_time_ns() - self.bag_start_ns) / 1e9:.3f} s"

    def _on_pause(self, _request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        was = self.paused
        self.set_paused(True)
        response.success, response.message = True, ("already paused at " if was else "paused at ") + self._where()
        return response

    def _on_resume(self, _request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        was = self.paused
        self.set_paused(False)
        response.success, response.message = True, ("resumed at " if was else "already playing at ") + self._where()
        return response

    def _on_toggle(self, _request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        self.set_paused(not self.paused)
        response.success, response.message = True, ("paused at " if self.paused else "resumed at ") + self._where()
        return response

    def _on_set_paused(self, request: SetBool.Request, response: SetBool.Response) -> SetBool.Response:
        self.set_paused(bool(request.data))
        response.success, response.message = True, ("paused at " if self.paused else "playing at ") + self._where()
        return response

    def _on_play_next(self, _request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        if not self.paused:
            response.success, response.message = False, "not paused: play_next steps only a paused player"
            return response
        record = self.play_next()
        if record is None:
            response.success, response.message = False, "end of the bag: nothing left to play"
        else:
            response.success, response.message = True, f"published {record.topic} at {self._where()}"
        return response

    # ------------------------------------------------------------------ the end

    def summary(self) -> list[str]:
        """Log lines: messages played per topic and how late they went out."""
        lines = [f"played {sum(self.played.values())} messages" + (f" ({self.loops} loops)" if self.loops else "")]
        lines += [f"  {self._pubs[name].topic_name}: {count}" for name, count in self.played.items() if count]
        if self.lateness_ns:
            late = sorted(self.lateness_ns)
            pick = lambda q: late[min(int(q * len(late)), len(late) - 1)] / 1e6  # noqa: E731
            lines.append(f"  lateness p50 {pick(0.5):.2f} ms, p99 {pick(0.99):.2f} ms, max {late[-1] / 1e6:.2f} ms")
        return lines

    def close(self) -> None:
        """Close the bag (idempotent)."""
        if self._records is not None:
            self._records.close()
            self._records = None
        self.reader.close()


def main(args: list[str] | None = None) -> int:
    # rclpy's handlers would shut the context down under the loop; these only ask it to stop.
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    dump_stacks_on_signal()
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    node = None
    status = 0
    try:
        node = BagPlayer()
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        while not stop.is_set() and not node.finished:
            executor.spin_once(timeout_sec=node.poll())
        if node.finished:
            log_acknowledgements(node.get_logger(), node.wait_for_acks())
    except (ConfigError, BagError) as exc:
        print(f"{NODE_NAME}: {exc}", file=sys.stderr)
        status = 2
    finally:
        if node is not None:
            if status == 0:
                for line in node.summary():
                    node.get_logger().info(line)
            node.close()
            node.destroy_node()
        rclpy.try_shutdown()
    return status


if __name__ == "__main__":
    raise SystemExit(main())
