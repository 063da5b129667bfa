"""Conversions between ROS messages and the core's values; the only place that does them.

Topics of the graph and their types:
    /clock                      rosgraph_msgs/Clock
    /joint_states               sensor_msgs/JointState     q, dq, effort = torque applied last period
    /ft_sensor/wrench           geometry_msgs/WrenchStamped force of the tool on the wall, frame world
    /ee_pose                    geometry_msgs/PoseStamped   tool position, yaw q1 + q2, frame world
    /position_controller/torque sensor_msgs/JointState      effort = tau_p
    /force_controller/torque    sensor_msgs/JointState      effort = tau_f
    /force_controller/state     sensor_msgs/JointState      named signals of the force loop (STATE_NAMES)
    /joint_torque_command       sensor_msgs/JointState      effort = tau_p + tau_f
Every torque message carries the stamp of the state it answers; lockstep pairs them by it.
/force_controller/state uses JointState as a stamped, named vector so that any plotting tool
shows its fields; its frame_id says "controller/learning_law".
"""
from __future__ import annotations

import functools
import math
import struct
from typing import Any, Callable, NamedTuple, Sequence

from builtin_interfaces.msg import Time
from geometry_msgs.msg import WrenchStamped
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState

from hybrid_force_control import intraprocess
from hybrid_force_control.force import ForceState
from hybrid_force_control.guard import GuardParams, check_joint_message, check_values
from hybrid_force_control.timebase import realtime, stamp_to_ns

TOPIC_CLOCK = "/clock"
TOPIC_JOINT_STATES = "/joint_states"
TOPIC_WRENCH = "/ft_sensor/wrench"
TOPIC_EE_POSE = "/ee_pose"
TOPIC_TAU_P = "/position_controller/torque"
TOPIC_TAU_F = "/force_controller/torque"
TOPIC_FORCE_STATE = "/force_controller/state"
TOPIC_COMMAND = "/joint_torque_command"

# Every topic of the graph: reliable, so lockstep never loses a step, and deep enough that a recorder
# falling behind a fast lockstep graph (it shares the cores) catches up instead of losing messages.
QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10000, reliability=ReliabilityPolicy.RELIABLE)
# The inputs of the control loop's nodes in real time: the newest message of each topic only. A
# node that fell behind answers the newest state instead of working off a queue of old ones, each
# answer later than the last (README "Real-time mode").
NEWEST_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE)


# The outputs of the loop's nodes. A reliable writer keeps every sample it sent until each reader
# has acknowledged it, to resend it on request; the depth bounds that. Neither mode keeps QOS's 10000:
# - A restarted node. A killed reader keeps the samples written after its death in the writers'
#   histories until its lease expires (20 s), and Fast DDS 2.14.5 was late by seconds with a new
#   reader's first sample when the history was deep. With a depth of 10000 the mixer paired a
#   restarted force controller's torques 8.7 s to over 60 s after its start; with 1000 in
#   0.8-3.4 s, with 100 in 0.4-3.5 s (README "Known limits").
# - A reader that falls behind, the recorder above all, has a sample resent only while it is in
#   the history. Lockstep keeps 1000 (about 0.8 s of the graph at its speed): a recorder stopped
#   for 0.6 s under two publishers of 1200 messages/s each lost none of 7200 messages with it, 766
#   with 100 (benchmarks/flood.py --freeze; README "Known limits").
OUTPUT_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000, reliability=ReliabilityPolicy.RELIABLE)
# - Real time keeps 100. Readers acknowledge hundreds of samples at once, and Fast DDS then removes
#   each of them from the writer's history under the lock that publish() takes: with a depth of
#   10000, a publish() of the sim waited 1-3 ms behind that several times a second, and those waits
#   were its missed periods; 1000 missed as many (README "Real-time mode"). A late reader of a
#   real-time loop loses what is older than the last 100 samples of a topic (0.1 s at 1 kHz).
OUTPUT_QOS_REALTIME = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.RELIABLE)


def input_qos(node) -> QoSProfile:
    """The QoS `node`, a node of the loop, subscribes its inputs with in its pacing mode; in real time its log says so."""
    if not realtime(node):
        return QOS
    node.get_logger().info("real time: each input keeps its newest message only")
    return NEWEST_QOS


def output_qos(node) -> QoSProfile:
    """The QoS `node`, a node of the loop, publishes its outputs with in its pacing mode; in real time its log says so."""
    if not realtime(node):
        return OUTPUT_QOS
    node.get_logger().info(f"real time: each output keeps its last {OUTPUT_QOS_REALTIME.depth} messages for resending")
    return OUTPUT_QOS_REALTIME


WORLD_FRAME = "world"
STATE_NAMES = ("e_f", "de_f", "x2", "nn_output", "n_units", "in_contact", "U")


def to_time(t_ns: int) -> Time:
    return Time(sec=t_ns // 1_000_000_000, nanosec=t_ns % 1_000_000_000)


def stamp_ns(msg) -> int:
    """The header stamp of msg (an rclpy message or a decoded one) in integer nanoseconds."""
    s = msg.header.stamp
    return stamp_to_ns(s.sec, s.nanosec)


def cdr_stamp_ns(data: bytes) -> int:
    """header.stamp, ns, of a serialized message whose first field is a std_msgs/Header, read
    straight from the CDR bytes (4-byte encapsulation, then int32 sec and uint32 nanosec) without
    building the message: for subscriptions that need only the stamp. -1 for bytes too short."""
    if len(data) < 12:
        return -1
    sec, nanosec = struct.unpack_from("<iI" if data[1] & 1 else ">iI", data, 4)
    return sec * 1_000_000_000 + nanosec


# --- The step's messages as CDR bytes ------------------------------------------------------------
# The nodes publish the messages of every step as serialized bytes built here, and read the ones
# they take from the raw bytes (subscriptions with raw=True), instead of through rclpy's message
# classes (benchmarks/suite.py measures both ways, README "Performance"). The layout is XCDR1
# (the ROS 2 default): a 4-byte encapsulation header, then the fields, each aligned to its size
# counted from the end of that header.
# test_messages checks both directions against rclpy's own serialization.
CDR_LE = b"\x00\x01\x00\x00"  # encapsulation: plain CDR, little endian
_STAMP = struct.Struct("<iI")


def _stamp(t_ns: int) -> bytes:
    return _STAMP.pack(t_ns // 1_000_000_000, t_ns % 1_000_000_000)


def _cdr_string(s: str) -> bytes:
    """A string at a 4-aligned offset: uint32 length with the NUL, the bytes, the NUL."""
    b = s.encode()
    return struct.pack("<I", len(b) + 1) + b + b"\x00"


def _pad(offset: int, n: int) -> bytes:
    return b"\x00" * (-offset % n)


@functools.lru_cache(maxsize=256)
def _joint_state_layout(frame_id: str, names: tuple, counts: tuple) -> tuple[bytes, struct.Struct]:
    """(the bytes from frame_id to the last name, the Struct of the three double sequences after them)."""
    head = _cdr_string(frame_id)
    head += _pad(8 + len(head), 4) + struct.pack("<I", len(names))
    for name in names:
        head += _pad(8 + len(head), 4) + _cdr_string(name)
    offset, fmt = 8 + len(head), "<"
    for n in counts:
        fmt += "x" * (-offset % 4) + "I"
        offset += -offset % 4 + 4
        if n:
            fmt += "x" * (-offset % 8) + f"{n}d"
            offset += -offset % 8 + 8 * n
    return head, struct.Struct(fmt)


def joint_state_cdr(t_ns: int, names: Sequence[str], position: Sequence[float], velocity: Sequence[float], effort: Sequence[float], frame_id: str = "") -> bytes:
    """sensor_msgs/JointState, serialized."""
    head, tail = _joint_state_layout(frame_id, tuple(names), (len(position), len(velocity), len(effort)))
    return b"".join((CDR_LE, _stamp(t_ns), head, tail.pack(len(position), *position, len(velocity), *velocity, len(effort), *effort)))


_WORLD_HEAD = _cdr_string(WORLD_FRAME)
_WORLD_PAD = _pad(8 + len(_WORLD_HEAD), 8)
_SIX = struct.Struct("<6d")
_WORLD_WRENCH_LEN = 12 + len(_WORLD_HEAD) + len(_WORLD_PAD) + _SIX.size
_SEVEN = struct.Struct("<7d")


def clock(t_ns: int) -> bytes:
    """rosgraph_msgs/Clock, serialized."""
    return CDR_LE + _stamp(t_ns)


def joint_state(t_ns: int, names: Sequence[str], q: Sequence[float], dq: Sequence[float], tau: Sequence[float]) -> bytes:
    return joint_state_cdr(t_ns, names, (float(q[0]), float(q[1])), (float(dq[0]), float(dq[1])), (float(tau[0]), float(tau[1])))


def torque(t_ns: int, names: Sequence[str], tau: Sequence[float]) -> bytes:
    """A torque command: JointState with only effort filled."""
    return joint_state_cdr(t_ns, names, (), (), (float(tau[0]), float(tau[1])))


def wrench(t_ns: int, f: Sequence[float]) -> bytes:
    """geometry_msgs/WrenchStamped in frame world: force (f_x, f_y, 0), no torque."""
    return b"".join((CDR_LE, _stamp(t_ns), _WORLD_HEAD, _WORLD_PAD, _SIX.pack(float(f[0]), float(f[1]), 0.0, 0.0, 0.0, 0.0)))


def ee_pose(t_ns: int, r: Sequence[float], q: Sequence[float]) -> bytes:
    """geometry_msgs/PoseStamped in frame world: the tool at (x, y, 0), yaw q1 + q2."""
    yaw = float(q[0] + q[1])
    pose = _SEVEN.pack(float(r[0]), float(r[1]), 0.0, 0.0, 0.0, math.sin(yaw / 2.0), math.cos(yaw / 2.0))
    return b"".join((CDR_LE, _stamp(t_ns), _WORLD_HEAD, _WORLD_PAD, pose))


def force_state(t_ns: int, s: ForceState, controller: str, learning_law: str) -> bytes:
    return joint_state_cdr(t_ns, STATE_NAMES, [float(getattr(s, n)) for n in STATE_NAMES], (), (), frame_id=f"{controller}/{learning_law}")


class Stamp(NamedTuple):
    sec: int
    nanosec: int


class Header(NamedTuple):
    stamp: Stamp
    frame_id: str


class JointStateData(NamedTuple):
    """A sensor_msgs/JointState read from CDR: the fields the nodes use, under rclpy's names."""

    header: Header
    name: tuple
    position: tuple
    velocity: tuple
    effort: tuple


class Vector3(NamedTuple):
    x: float
    y: float
    z: float


class Wrench(NamedTuple):
    force: Vector3
    torque: Vector3


class WrenchStampedData(NamedTuple):
    header: Header
    wrench: Wrench


class _CdrReader:
    """Reads XCDR1 fields in order; raises ValueError for bytes that are not such a message."""

    def __init__(self, data: bytes) -> None:
        if len(data) < 4 or data[1] not in (0, 1):
            raise ValueError("not CDR: bad encapsulation header")
        self.data, self.pos, self.end = data, 4, "<" if data[1] else ">"

    def _take(self, fmt: str, size: int, align: int):
        pos = self.pos + (-(self.pos - 4) % align)
        try:
            values = struct.unpack_from(self.end + fmt, self.data, pos)
        except struct.error:
            raise ValueError("truncated CDR message") from None
        self.pos = pos + size
        return values

    def u32(self) -> int:
        return self._take("I", 4, 4)[0]

    def string(self) -> str:
        n = self.u32()
        if n < 1 or self.pos + n > len(self.data):
            raise ValueError("truncated CDR message")
        raw = self.data[self.pos:self.pos + n - 1]
        self.pos += n
        try:
            return raw.decode()
        except UnicodeDecodeError:
            raise ValueError("a string that is not UTF-8") from None

    def doubles(self, n: int | None = None) -> tuple:
        if n is None:
            n = self.u32()
            if n == 0:
                return ()
        if 8 * n > len(self.data):
            raise ValueError("truncated CDR message")
        return self._take(f"{n}d", 8 * n, 8)

    def header(self) -> Header:
        sec, nanosec = self._take("iI", 8, 4)
        return Header(Stamp(sec, nanosec), self.string())


def read_joint_state(data: bytes) -> JointStateData:
    """A serialized sensor_msgs/JointState, read; ValueError if it is not one.

    A topic's messages mostly share one layout (the same frame_id, names and lengths): once one
    is read, the next message of that length whose bytes from frame_id to the last name are the
    same is read with that layout's Struct in one call.
    """
    known = _LAYOUTS.get(len(data))
    if known is not None and data[1] == 1 and data.startswith(known[0], 12):
        head, tail, counts, frame_id, names = known
        v = tail.unpack_from(data, 12 + len(head))
        n0, n1 = counts[0], counts[1]
        if (v[0], v[1 + n0], v[2 + n0 + n1]) == counts:
            sec, nanosec = _STAMP.unpack_from(data, 4)
            return JointStateData(Header(Stamp(sec, nanosec), frame_id), names, v[1:1 + n0], v[2 + n0:2 + n0 + n1], v[3 + n0 + n1:])
    r = _CdrReader(data)
    header = r.header()
    n = r.u32()
    if 4 * n > len(data):
        raise ValueError("truncated CDR message")
    msg = JointStateData(header, tuple(r.string() for _ in range(n)), r.doubles(), r.doubles(), r.doubles())
    counts = (len(msg.position), len(msg.velocity), len(msg.effort))
    head, tail = _joint_state_layout(header.frame_id, msg.name, counts)
    if data[1] == 1 and len(_LAYOUTS) < 64 and 12 + len(head) + tail.size == len(data) and data.startswith(head, 12):
        _LAYOUTS[len(data)] = (head, tail, counts, header.frame_id, msg.name)
    return msg


_LAYOUTS: dict[int, tuple] = {}  # message length -> (head, tail Struct, counts, frame_id, names) of a JointState read


def read_wrench(data: bytes) -> WrenchStampedData:
    """A serialized geometry_msgs/WrenchStamped, read; ValueError if it is not one."""
    if len(data) == _WORLD_WRENCH_LEN and data[1] == 1 and data.startswith(_WORLD_HEAD, 12):  # the sim's: frame world
        sec, nanosec = _STAMP.unpack_from(data, 4)
        v = _SIX.unpack_from(data, _WORLD_WRENCH_LEN - _SIX.size)
        return WrenchStampedData(Header(Stamp(sec, nanosec), WORLD_FRAME), Wrench(Vector3(*v[:3]), Vector3(*v[3:])))
    r = _CdrReader(data)
    header = r.header()
    v = r.doubles(6)
    return WrenchStampedData(header, Wrench(Vector3(*v[:3]), Vector3(*v[3:])))


READERS = {JointState: read_joint_state, WrenchStamped: read_wrench}


def subscribe(node, kind: type, topic: str, callback: Callable[[Any], None], qos: QoSProfile = QOS):
    """A raw subscription of node to topic whose bytes are read (READERS[kind]) and handed to
    callback; bytes that are no such message are counted on the node's diagnostics as
    `malformed`, with the reason."""
    read = READERS[kind]

    def on_data(data: bytes) -> None:
        try:
            msg = read(data)
        except ValueError as exc:
            node.diag.reject(topic, "malformed", str(exc))
            return
        callback(msg)

    return intraprocess.create_subscription(node, kind, topic, on_data, qos)


TOPIC_TYPES = {  # the graph's topics and the types of their messages
    TOPIC_CLOCK: "rosgraph_msgs/msg/Clock",
    TOPIC_JOINT_STATES: "sensor_msgs/msg/JointState",
    TOPIC_WRENCH: "geometry_msgs/msg/WrenchStamped",
    TOPIC_EE_POSE: "geometry_msgs/msg/PoseStamped",
    TOPIC_TAU_P: "sensor_msgs/msg/JointState",
    TOPIC_TAU_F: "sensor_msgs/msg/JointState",
    TOPIC_FORCE_STATE: "sensor_msgs/msg/JointState",
    TOPIC_COMMAND: "sensor_msgs/msg/JointState",
}


# What composed mode hands over within its process (intraprocess): every topic of the graph but
# /clock, which rclpy's time source reads from the middleware.
INTRAPROCESS_TOPICS = frozenset(TOPIC_TYPES) - {TOPIC_CLOCK}


def joint_arrays(msg: JointState) -> tuple[tuple, tuple]:
    """(q, dq) : (2,) each, from a JointState, in the message's joint order."""
    return tuple(msg.position), tuple(msg.velocity)


def effort(msg: JointState) -> tuple:
    return tuple(msg.effort)


def force_vector(msg: WrenchStamped) -> tuple:
    """f : (2,), N, the planar force of a WrenchStamped."""
    return (msg.wrench.force.x, msg.wrench.force.y)


def seconds_to_ns(s: float) -> int:
    return int(round(s * 1e9))


def check_joint_state(msg: JointState, names: Sequence[str], g: GuardParams) -> str | None:
    """Reason to reject a /joint_states message, or None. Its effort may be empty, as
    sensor_msgs/JointState allows and robot drivers often send: the controllers read q and dq only."""
    arrays = [(msg.position, g.max_joint_position), (msg.velocity, g.max_joint_velocity)]
    if len(msg.effort):
        arrays.append((msg.effort, g.max_joint_torque))
    return check_joint_message(msg.name, names, arrays)


def check_torque(msg: JointState, names: Sequence[str], g: GuardParams) -> str | None:
    """Reason to reject a torque message (effort only), or None."""
    return check_joint_message(msg.name, names, [(msg.effort, g.max_joint_torque)])


def check_wrench(msg: WrenchStamped, g: GuardParams) -> str | None:
    """Reason to reject a wrench, or None."""
    f, t = msg.wrench.force, msg.wrench.torque
    return check_values([f.x, f.y, f.z], 3, g.max_force) or check_values([t.x, t.y, t.z], 3, g.max_force)
