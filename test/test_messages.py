"""The step's messages as CDR bytes (hybrid_force_control.messages) against rclpy's own serialization."""
from __future__ import annotations

import math
import random

import pytest
from geometry_msgs.msg import PoseStamped, WrenchStamped
from rclpy.serialization import deserialize_message, serialize_message
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

from hybrid_force_control import messages as m
from hybrid_force_control.force import ForceState

T_NS = 12 * 10**9 + 345_678_901


def random_joint_state(rng: random.Random) -> JointState:
    msg = JointState()
    msg.header.stamp.sec, msg.header.stamp.nanosec = rng.randrange(-2**31, 2**31), rng.randrange(10**9)
    msg.header.frame_id = "".join(rng.choice("abcé/_") for _ in range(rng.randrange(6)))
    msg.name = ["".join(rng.choice("jointé") for _ in range(rng.randrange(8))) for _ in range(rng.randrange(4))]
    for field in ("position", "velocity", "effort"):
        setattr(msg, field, [rng.uniform(-1e3, 1e3) for _ in range(rng.randrange(4))])
    return msg


def fields(msg) -> tuple:
    h = msg.header
    return (h.stamp.sec, h.stamp.nanosec, h.frame_id, list(msg.name), list(msg.position), list(msg.velocity), list(msg.effort))


def test_joint_states_of_every_shape_read_back_as_rclpy_wrote_them():
    """Random frame ids, names and sequence lengths (including empty ones, which move the alignment)."""
    rng = random.Random(7)
    for _ in range(500):
        msg = random_joint_state(rng)
        assert fields(m.read_joint_state(serialize_message(msg))) == fields(msg)
        h = msg.header
        built = m.joint_state_cdr(h.stamp.sec * 10**9 + h.stamp.nanosec, msg.name, msg.position, msg.velocity, msg.effort, h.frame_id)
        assert fields(deserialize_message(built, JointState)) == fields(msg)


def test_the_builders_deserialize_to_the_messages_they_stand_for():
    names = ("joint1", "joint2")
    js = deserialize_message(m.joint_state(T_NS, names, (0.1, -0.2), (0.3, 0.4), (5.0, -6.0)), JointState)
    assert fields(js) == (12, 345_678_901, "", ["joint1", "joint2"], [0.1, -0.2], [0.3, 0.4], [5.0, -6.0])
    tau = deserialize_message(m.torque(T_NS, names, (1.5, math.inf)), JointState)
    assert fields(tau) == (12, 345_678_901, "", ["joint1", "joint2"], [], [], [1.5, math.inf])
    state = deserialize_message(m.force_state(T_NS, ForceState(0.5, -1.0, 2.0, 0.25, 3, True, 5.5), "rbfln_hji", "paper"), JointState)
    assert state.header.frame_id == "rbfln_hji/paper" and list(state.name) == list(m.STATE_NAMES)
    assert list(state.position) == [0.5, -1.0, 2.0, 0.25, 3.0, 1.0, 5.5]
    w = deserialize_message(m.wrench(T_NS, (5.25, -0.5)), WrenchStamped)
    assert (w.header.stamp.sec, w.header.frame_id) == (12, "world")
    assert (w.wrench.force.x, w.wrench.force.y, w.wrench.force.z, w.wrench.torque.x) == (5.25, -0.5, 0.0, 0.0)
    p = deserialize_message(m.ee_pose(T_NS, (1.6, 0.5), (0.25, -0.75)), PoseStamped)
    assert (p.pose.position.x, p.pose.position.y, p.pose.orientation.z, p.pose.orientation.w) == (1.6, 0.5, math.sin(-0.25), math.cos(-0.25))
    c = deserialize_message(m.clock(T_NS), Clock)
    assert (c.clock.sec, c.clock.nanosec) == (12, 345_678_901)


def test_a_wrench_reads_back_as_rclpy_wrote_it():
    rng = random.Random(3)
    for _ in range(200):
        msg = WrenchStamped()
        msg.header.stamp.sec, msg.header.stamp.nanosec = rng.randrange(2**31), rng.randrange(10**9)
        msg.header.frame_id = rng.choice(["world", "x" * rng.randrange(9)])  # world: the sim's frame, read by its own path
        v = [rng.uniform(-1e4, 1e4) for _ in range(6)]
        msg.wrench.force.x, msg.wrench.force.y, msg.wrench.force.z, msg.wrench.torque.x, msg.wrench.torque.y, msg.wrench.torque.z = v
        got = m.read_wrench(serialize_message(msg))
        assert (got.header.stamp.sec, got.header.stamp.nanosec, got.header.frame_id) == (msg.header.stamp.sec, msg.header.stamp.nanosec, msg.header.frame_id)
        assert [*got.wrench.force, *got.wrench.torque] == v
        assert m.stamp_ns(got) == m.stamp_ns(msg) and m.force_vector(got) == m.force_vector(msg)


def test_big_endian_cdr_is_read_too():
    """Another machine's middleware may send big-endian CDR (encapsulation 0x0000)."""
    import struct

    data = b"\x00\x00\x00\x00" + struct.pack(">iII", 3, 4, 1) + b"\x00" + b"\x00" * 3 + struct.pack(">I", 1) + struct.pack(">I", 2) + b"a\x00"
    data += b"\x00\x00" + struct.pack(">I", 0) + struct.pack(">I", 0) + struct.pack(">I", 1) + struct.pack(">d", 2.5)
    got = m.read_joint_state(data)
    assert (got.header.stamp, got.name, got.position, got.velocity, got.effort) == ((3, 4), ("a",), (), (), (2.5,))


@pytest.mark.parametrize("data", [b"", b"\x00\x01", b"\x00\x07\x00\x00" + bytes(20), m.torque(T_NS, ("j1", "j2"), (1.0, 2.0))[:-3],
                                  m.CDR_LE + bytes(8) + b"\xff\xff\xff\x7f"])
def test_bytes_that_are_not_a_joint_state_are_a_value_error(data):
    with pytest.raises(ValueError):
        m.read_joint_state(data)


def test_a_short_wrench_is_a_value_error():
    with pytest.raises(ValueError, match="truncated"):
        m.read_wrench(m.wrench(T_NS, (1.0, 2.0))[:-1])


def test_the_layout_cache_reads_what_the_full_reader_reads():
    """Messages that share a length but not a layout (other lengths per sequence, other names) read right."""
    names = ("joint1", "joint2")
    shapes = [((1.0, 2.0), (), (3.0, 4.0)), ((), (1.0, 2.0), (3.0, 4.0)), ((1.0, 2.0), (3.0, 4.0), ()), ((9.0, 8.0), (), (7.0, 6.0))]
    for _ in range(2):  # the second pass reads through the cache
        for p, v, e in shapes:
            got = m.read_joint_state(m.joint_state_cdr(5, names, p, v, e))
            assert (got.position, got.velocity, got.effort, got.name, m.stamp_ns(got)) == (p, v, e, names, 5)
        other = m.read_joint_state(m.joint_state_cdr(6, ("joint1", "joint3"), (1.0, 2.0), (), (3.0, 4.0)))
        assert other.name == ("joint1", "joint3")
        framed = m.read_joint_state(m.joint_state_cdr(7, names, (1.0, 2.0), (), (3.0, 4.0), frame_id="x"))
        assert framed.header.frame_id == "x" and framed.effort == (3.0, 4.0)
