"""Conversions between ROS messages and the core's numpy arrays; the only place that does them.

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

import math
import struct
from typing import Sequence

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import PoseStamped, WrenchStamped
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

from hybrid_force_control.force import ForceState
from hybrid_force_control.guard import GuardParams, check_joint_message, check_values
from hybrid_force_control.timebase import stamp_to_ns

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

WORLD_FRAME = "world"
STATE_NAMES = ("e_f", "de_f", "x2", "nn_output", "n_units", "in_contact", "U")


def to_time(t_ns: int) -> Time:
    return Time(sec=t_ns // 1_000_000_000, nanosec=t_ns % 1_000_000_000)


def stamp_ns(msg) -> int:
    """The header stamp of msg in integer nanoseconds."""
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


def clock(t_ns: int) -> Clock:
    return Clock(clock=to_time(t_ns))


def joint_state(t_ns: int, names: Sequence[str], q: np.ndarray, dq: np.ndarray, tau: np.ndarray) -> JointState:
    msg = JointState()
    msg.header.stamp = to_time(t_ns)
    msg.name = list(names)
    msg.position = [float(q[0]), float(q[1])]
    msg.velocity = [float(dq[0]), float(dq[1])]
    msg.effort = [float(tau[0]), float(tau[1])]
    return msg


def torque(t_ns: int, names: Sequence[str], tau: np.ndarray) -> JointState:
    """A torque command: JointState with only effort filled."""
    msg = JointState()
    msg.header.stamp = to_time(t_ns)
    msg.name = list(names)
    msg.effort = [float(tau[0]), float(tau[1])]
    return msg


def wrench(t_ns: int, f: np.ndarray) -> WrenchStamped:
    msg = WrenchStamped()
    msg.header.stamp = to_time(t_ns)
    msg.header.frame_id = WORLD_FRAME
    msg.wrench.force.x, msg.wrench.force.y = float(f[0]), float(f[1])
    return msg


def ee_pose(t_ns: int, r: np.ndarray, q: np.ndarray) -> PoseStamped:
    msg = PoseStamped()
    msg.header.stamp = to_time(t_ns)
    msg.header.frame_id = WORLD_FRAME
    msg.pose.position.x, msg.pose.position.y = float(r[0]), float(r[1])
    yaw = float(q[0] + q[1])
    msg.pose.orientation.z, msg.pose.orientation.w = math.sin(yaw / 2.0), math.cos(yaw / 2.0)
    return msg


def force_state(t_ns: int, s: ForceState, controller: str, learning_law: str) -> JointState:
    msg = JointState()
    msg.header.stamp = to_time(t_ns)
    msg.header.frame_id = f"{controller}/{learning_law}"
    msg.name = list(STATE_NAMES)
    msg.position = [float(getattr(s, n)) for n in STATE_NAMES]
    return msg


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
    """Reason to reject a /joint_states message, or None."""
    return check_joint_message(msg.name, names, [(msg.position, g.max_joint_position), (msg.velocity, g.max_joint_velocity), (msg.effort, g.max_joint_torque)])


def check_torque(msg: JointState, names: Sequence[str], g: GuardParams) -> str | None:
    """Reason to reject a torque message (effort only), or None."""
    return check_joint_message(msg.name, names, [(msg.effort, g.max_joint_torque)])


def check_wrench(msg: WrenchStamped, g: GuardParams) -> str | None:
    """Reason to reject a wrench, or None."""
    f, t = msg.wrench.force, msg.wrench.torque
    return check_values([f.x, f.y, f.z], 3, g.max_force) or check_values([t.x, t.y, t.z], 3, g.max_force)
