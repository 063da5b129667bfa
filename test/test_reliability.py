"""Reliability of the nodes and the recorder under bad input and a hard kill.

Each node runs as its own process, started from its installed executable. The test feeds its
inputs from a probe node and checks three things. A bad input gets no answer and leaves no
trace in the state: a valid message that follows gets exactly one answer, so an answer to the
bad message would show up first. The node stays alive. /diagnostics counts every rejection
under "rejected <topic> <reason>". A hypothesis fuzz test cross-checks the counts against an
oracle built from hybrid_force_control.guard and messages.check_*. A SIGKILLed recorder leaves
a bag that bag.recover cuts back to its last complete chunk.
"""
from __future__ import annotations

import argparse
import math
import os
import signal
import string
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PoseStamped, WrenchStamped
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

from hybrid_force_control import bagtools
from hybrid_force_control import messages as m
from hybrid_force_control.bag import BagError, BagFormatError, BagReader, BagWriter, decode, recover
from hybrid_force_control.config import load_scenario
from hybrid_force_control.guard import REPEAT, GuardParams, StampGuard
from hybrid_force_control.position import PositionController
from hybrid_force_control.timebase import ns_to_s
from rosutil import CONFIG, Inbox, probe, processes, start, wait_matched
from sim_node.simulator import Simulator

pytestmark = pytest.mark.filterwarnings("ignore:module .sre_:DeprecationWarning")  # lark, via rosidl_parser

PAPER = CONFIG / "paper_rbfln_hji.yaml"
NAMES = ("joint1", "joint2")
DT_NS = 1_000_000  # ns, one sim step at dt = 1 ms
GUARD = GuardParams()  # the configs keep the default limits
MIN_PERIOD_NS = m.seconds_to_ns(GUARD.min_input_period)  # 0.5 ms
FLOOD_STEP_NS = MIN_PERIOD_NS // 5  # a flood at 5x the fastest accepted rate
FLOOD = 20  # messages per flood: 4 of them are MIN_PERIOD_NS apart and accepted
T0_NS = 1_000 * 10**9  # ns, controller tests start here so that stale stamps stay positive
TIMEOUT = 20.0  # s, for discovery and answers on a loaded machine
ANSWER_RETRY_S = 2.0  # s without an answer after which first_exchange sends its message again
SETTLE_S = 0.5  # s that first_exchange waits for copies of an answer it asked for twice
NAN, INF = math.nan, math.inf
Q, DQ, EFFORT = (0.45, -1.05), (0.1, -0.2), (1.0, -2.0)
OK, WARN = DiagnosticStatus.OK, DiagnosticStatus.WARN
# The sim: lockstep, long enough never to end during a test, and no resend or watchdog step.
SIM_PARAMS = ("duration:=60.0", "resend_period:=60.0", "lockstep_timeout:=3600.0")
# The mixer: no silent-controller cover-up while a test's pair is half sent.
MIXER_PARAMS = ("partner_timeout:=60.0",)


# ----------------------------------------------------------------------------- helpers


class DiagnosticsInbox:
    """Every DiagnosticStatus published on /diagnostics, in arrival order."""

    def __init__(self, node) -> None:
        self.reports: list[DiagnosticStatus] = []
        self.sub = node.create_subscription(DiagnosticArray, "/diagnostics", lambda a: self.reports.extend(a.status), 10)


def rejections(status: DiagnosticStatus) -> dict[str, int]:
    """The "rejected ..." key/values of a report, as counts."""
    return {kv.key: int(kv.value) for kv in status.values if kv.key.startswith("rejected ")}


def expected_keys(counts: dict[tuple[str, str], int]) -> dict[str, int]:
    keys = {f"rejected {topic} {reason}": n for (topic, reason), n in counts.items() if n}
    keys["rejected total"] = sum(counts.values())
    return keys


def settled_report(p, diag: DiagnosticsInbox, total: int) -> dict[str, int]:
    """The rejection counts once the node has reported `total` (or more), or after three more reports.

    Call it after the node answered the last message. A report published just before that answer
    may still arrive after it (another topic), so the first new report alone is not enough.
    """
    n = len(diag.reports)
    p.spin_until(
        lambda: any(rejections(s)["rejected total"] >= total for s in diag.reports[n:]) or len(diag.reports) >= n + 3,
        TIMEOUT,
        "the diagnostics report of the last rejections",
    )
    return rejections(diag.reports[-1])


def assert_diagnostics(p, diag: DiagnosticsInbox, node_name: str, counts: dict[tuple[str, str], int]) -> None:
    """The node reports exactly `counts`; reports that counted new rejections were WARN,
    the first quiet one after them is OK, and every report names the node."""
    want = expected_keys(counts)
    assert settled_report(p, diag, want["rejected total"]) == want
    # Counts only grow, so the first report with the final total is the one after the last rejection.
    p.spin_until(lambda: any(s.level == OK and rejections(s)["rejected total"] == want["rejected total"] for s in diag.reports), TIMEOUT, "an OK report once the rejections stopped")
    previous = 0
    for s in diag.reports:
        assert s.name == node_name
        total = rejections(s)["rejected total"]
        assert s.level == (WARN if total > previous else OK), f"report {s.message!r} after {previous} -> {total} rejections"
        previous = total


def exchange(p, inbox: Inbox, send: Callable[[], None], expect: list[int], what: str) -> list:
    """send(), then wait for exactly len(expect) new messages on inbox, stamped `expect`.

    The last expected answer is to a valid message sent last. One publisher and one
    subscription deliver in order, and the node answers in order, so an answer to any earlier
    (bad) message would arrive before it and show up as an extra stamp.
    """
    start_len = len(inbox.msgs)
    send()
    p.spin_until(lambda: len(inbox.msgs) >= start_len + len(expect), TIMEOUT, f"the answer after {what}")
    assert inbox.stamps(start_len) == expect, what
    return inbox.msgs[start_len:]


def first_exchange(p, inbox: Inbox, send: Callable[[], None], stamp: int, what: str):
    """The answer, stamped `stamp`, to the first valid message: send() publishes it again every
    ANSWER_RETRY_S until the answer comes.

    wait_matched sees the node's publisher from this side only, so the node's first answer can be
    lost (see rosutil.wait_matched; a service's first response likewise, rosutil.Probe.call). A
    node answers a repeated stamp with the answer it sent, so the same message is sent again.
    Copies of the answer still on the way are waited out, so that the next exchange counts from
    a quiet inbox.
    """
    start_len = len(inbox.msgs)
    deadline = time.monotonic() + TIMEOUT
    sent = 0
    while len(inbox.msgs) == start_len:
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {TIMEOUT} s waiting for the answer after {what}")
        send()
        sent += 1
        retry = min(time.monotonic() + ANSWER_RETRY_S, deadline)
        while len(inbox.msgs) == start_len and time.monotonic() < retry:
            p.spin_once(0.02)
    if sent > 1:
        p.spin_for(SETTLE_S)
    assert set(inbox.stamps(start_len)) == {stamp}, what
    return inbox.msgs[start_len]


def joint_state(t_ns: int, names=NAMES, q=Q, dq=DQ, effort=EFFORT) -> JointState:
    msg = JointState(name=list(names), position=list(q), velocity=list(dq), effort=list(effort))
    msg.header.stamp = m.to_time(t_ns)
    return msg


def torque(t_ns: int, effort=EFFORT, names=NAMES) -> JointState:
    msg = JointState(name=list(names), effort=list(effort))
    msg.header.stamp = m.to_time(t_ns)
    return msg


def wrench(t_ns: int, force=(4.2, 0.1, 0.0), moment=(0.0, 0.0, 0.0)) -> WrenchStamped:
    msg = WrenchStamped()
    msg.header.stamp = m.to_time(t_ns)
    msg.header.frame_id = m.WORLD_FRAME
    msg.wrench.force.x, msg.wrench.force.y, msg.wrench.force.z = force
    msg.wrench.torque.x, msg.wrench.torque.y, msg.wrench.torque.z = moment
    return msg


def alive(proc: subprocess.Popen) -> None:
    assert proc.poll() is None, f"the node exited with status {proc.returncode}"


# Bad contents, each with the reason the guard gives. Every case carries a good stamp.
JOINT_STATE_CASES = [
    ("NaN position", dict(q=(NAN, 0.1)), "non_finite"),
    ("Inf velocity", dict(dq=(0.0, INF)), "non_finite"),
    ("-Inf effort", dict(effort=(-INF, 0.0)), "non_finite"),
    ("3 positions", dict(q=(0.1, 0.2, 0.3)), "wrong_length"),
    ("1 velocity", dict(dq=(0.1,)), "wrong_length"),
    ("1 effort", dict(effort=(1.0,)), "wrong_length"),  # empty is allowed (test_controllers_answer_a_joint_state_without_effort)
    ("unknown joint names", dict(names=("shoulder", "elbow")), "joint_names"),
    ("reordered joint names", dict(names=("joint2", "joint1")), "joint_names"),
    ("absurd position", dict(q=(1e3, 0.0)), "magnitude"),
    ("absurd velocity", dict(dq=(0.0, -1e4)), "magnitude"),
    ("absurd effort", dict(effort=(1e7, 0.0)), "magnitude"),
]
TORQUE_CASES = [
    ("NaN effort", dict(effort=(NAN, 1.0)), "non_finite"),
    ("Inf effort", dict(effort=(1.0, INF)), "non_finite"),
    ("1 effort", dict(effort=(1.0,)), "wrong_length"),
    ("3 efforts", dict(effort=(1.0, 2.0, 3.0)), "wrong_length"),
    ("unknown joint names", dict(names=("a", "b")), "joint_names"),
    ("reordered joint names", dict(names=("joint2", "joint1")), "joint_names"),
    ("no joint names", dict(names=()), "joint_names"),
    ("absurd effort", dict(effort=(-1e6, 0.0)), "magnitude"),
]
WRENCH_CASES = [
    ("NaN force", dict(force=(NAN, 0.0, 0.0)), "non_finite"),
    ("Inf moment", dict(moment=(0.0, 0.0, INF)), "non_finite"),
    ("absurd force", dict(force=(0.0, 1e6, 0.0)), "magnitude"),
    ("absurd moment", dict(moment=(-1e9, 0.0, 0.0)), "magnitude"),
]


def count_cases(cases, topic: str, counts: dict) -> None:
    for _label, _kwargs, reason in cases:
        counts[(topic, reason)] = counts.get((topic, reason), 0) + 1


def flood_stamps(t_ns: int) -> tuple[list[int], list[int]]:
    """(all, accepted) stamps of a flood after t_ns: FLOOD_STEP_NS apart; every MIN_PERIOD_NS one passes."""
    stamps = [t_ns + i * FLOOD_STEP_NS for i in range(1, FLOOD + 1)]
    return stamps, [s for s in stamps if (s - t_ns) % MIN_PERIOD_NS == 0]


# ----------------------------------------------------------------------------- bad input, case by case


@pytest.mark.parametrize("node, answer", [("position_controller", m.TOPIC_TAU_P), ("force_controller", m.TOPIC_TAU_F)])
def test_controllers_answer_a_joint_state_without_effort(node, answer):
    """sensor_msgs/JointState allows an empty array, and robot drivers often leave effort empty: each
    controller answers such a /joint_states as it answers one with its effort filled."""
    with processes(start(node, PAPER)), probe() as p:
        js = p.node.create_publisher(JointState, m.TOPIC_JOINT_STATES, m.QOS)
        wr = p.node.create_publisher(WrenchStamped, m.TOPIC_WRENCH, m.QOS)
        tau = Inbox(p.node, JointState, answer)
        p.node.create_publisher(JointState, m.TOPIC_COMMAND, m.QOS)  # as the mixer, whom the force controller waits for
        inputs = [js] if node == "position_controller" else [js, wr]  # the force loop needs the wrench too
        wait_matched(p, inputs, [tau])

        def send(t_ns: int, **kwargs) -> None:
            js.publish(joint_state(t_ns, **kwargs))
            if wr in inputs:
                wr.publish(wrench(t_ns))

        first_exchange(p, tau, lambda: send(T0_NS), T0_NS, "a state with effort")
        answered = exchange(p, tau, lambda: send(T0_NS + DT_NS, effort=()), [T0_NS + DT_NS], "a state without effort")
        assert np.isfinite(m.effort(answered[0])).all()


def test_position_controller_rejects_each_bad_joint_state_and_counts_it():
    """Each bad /joint_states gets no torque and is counted by reason; a repeat is answered from the cache."""
    topic = m.TOPIC_JOINT_STATES
    with processes(start("position_controller", PAPER)) as procs, probe() as p:
        js = p.node.create_publisher(JointState, topic, m.QOS)
        tau = Inbox(p.node, JointState, m.TOPIC_TAU_P)
        diag = DiagnosticsInbox(p.node)
        wait_matched(p, [js], [tau, diag])
        t = T0_NS
        first = first_exchange(p, tau, lambda: js.publish(joint_state(t)), t, "the first state")
        counts: dict[tuple[str, str], int] = {}
        for label, kwargs, _reason in JOINT_STATE_CASES:  # the bad one and a good one share a stamp
            t += DT_NS
            exchange(p, tau, lambda: (js.publish(joint_state(t, **kwargs)), js.publish(joint_state(t))), [t], label)
        count_cases(JOINT_STATE_CASES, topic, counts)
        # Bytes that are no JointState (a serialized one cut short): rejected as malformed, no torque.
        t += DT_NS
        cut = m.joint_state(t, NAMES, Q, DQ, EFFORT)[:-5]
        exchange(p, tau, lambda: (js.publish(cut), js.publish(joint_state(t))), [t], "a cut message")
        counts[(topic, "malformed")] = 1
        # A stale stamp, long before the last accepted one.
        exchange(p, tau, lambda: (js.publish(joint_state(t - 10**9)), js.publish(joint_state(t + DT_NS))), [t + DT_NS], "a stale stamp")
        t += DT_NS
        # Out of order: a later state overtakes an earlier one; the earlier is refused.
        exchange(p, tau, lambda: (js.publish(joint_state(t + 2 * DT_NS)), js.publish(joint_state(t + DT_NS)), js.publish(joint_state(t + 3 * DT_NS))), [t + 2 * DT_NS, t + 3 * DT_NS], "an out-of-order stamp")
        t += 3 * DT_NS
        counts[(topic, "stale_stamp")] = 2
        # A repeat of the last stamp is answered from the cache, even with other contents: not recomputed, not counted.
        last = tau.msgs[-1]
        repeat = exchange(p, tau, lambda: js.publish(joint_state(t, q=(0.3, -0.9))), [t], "a repeated stamp")[0]
        assert list(repeat.effort) == list(last.effort)
        # A flood at 5x the allowed rate: only stamps min_input_period apart are answered.
        stamps, accepted = flood_stamps(t)
        exchange(p, tau, lambda: [js.publish(joint_state(s)) for s in stamps], accepted, "a flood")
        t = stamps[-1]
        counts[(topic, "too_frequent")] = FLOOD - len(accepted)
        # Still alive, still the same law: the answer to a good state is the core's (2.2).
        again = exchange(p, tau, lambda: js.publish(joint_state(T0_NS + 10**9)), [T0_NS + 10**9], "a good state")[0]
        ref = PositionController(load_scenario(PAPER).position)
        assert list(again.effort) == list(ref.step(ns_to_s(T0_NS + 10**9), tuple(Q), tuple(DQ)))
        assert list(first.effort) == list(ref.step(ns_to_s(T0_NS), tuple(Q), tuple(DQ)))
        alive(procs[0])
        assert_diagnostics(p, diag, "/position_controller", counts)
        alive(procs[0])


def test_force_controller_rejects_each_bad_input_and_counts_it():
    """A bad joint state or wrench never pairs with its good partner, is counted per topic and reason; a repeat is answered from the cache."""
    with processes(start("force_controller", PAPER)) as procs, probe() as p:
        js = p.node.create_publisher(JointState, m.TOPIC_JOINT_STATES, m.QOS)
        wr = p.node.create_publisher(WrenchStamped, m.TOPIC_WRENCH, m.QOS)
        tau = Inbox(p.node, JointState, m.TOPIC_TAU_F)
        state = Inbox(p.node, JointState, m.TOPIC_FORCE_STATE)
        p.node.create_publisher(JointState, m.TOPIC_COMMAND, m.QOS)  # as the mixer, whom the controller waits for
        diag = DiagnosticsInbox(p.node)
        wait_matched(p, [js, wr], [tau, state, diag])

        def pair(t_ns: int) -> None:
            js.publish(joint_state(t_ns))
            wr.publish(wrench(t_ns))

        t = T0_NS
        first_exchange(p, tau, lambda: pair(t), t, "the first pair")
        counts: dict[tuple[str, str], int] = {}
        for label, kwargs, _reason in JOINT_STATE_CASES:  # bad state, its good wrench, then the good state
            t += DT_NS
            exchange(p, tau, lambda: (js.publish(joint_state(t, **kwargs)), wr.publish(wrench(t)), js.publish(joint_state(t))), [t], f"/joint_states: {label}")
        count_cases(JOINT_STATE_CASES, m.TOPIC_JOINT_STATES, counts)
        for label, kwargs, _reason in WRENCH_CASES:  # bad wrench, its good state, then the good wrench
            t += DT_NS
            exchange(p, tau, lambda: (wr.publish(wrench(t, **kwargs)), js.publish(joint_state(t)), wr.publish(wrench(t))), [t], f"/ft_sensor/wrench: {label}")
        count_cases(WRENCH_CASES, m.TOPIC_WRENCH, counts)
        for topic, send in ((m.TOPIC_JOINT_STATES, lambda s: js.publish(joint_state(s))), (m.TOPIC_WRENCH, lambda s: wr.publish(wrench(s)))):
            exchange(p, tau, lambda: (send(t - 10**9), pair(t + DT_NS)), [t + DT_NS], f"{topic}: a stale stamp")
            t += DT_NS
            exchange(p, tau, lambda: (pair(t + 2 * DT_NS), send(t + DT_NS), pair(t + 3 * DT_NS)), [t + 2 * DT_NS, t + 3 * DT_NS], f"{topic}: an out-of-order stamp")
            t += 3 * DT_NS
            counts[(topic, "stale_stamp")] = 2
        # A repeated state for the last step is answered from the cache (torque and state) ...
        p.spin_until(lambda: len(state.msgs) == len(tau.msgs), TIMEOUT, "the force-loop state of the last step")
        last_tau, last_state = tau.msgs[-1], state.msgs[-1]
        n_state = len(state.msgs)
        repeat = exchange(p, tau, lambda: js.publish(joint_state(t, q=(0.3, -0.9))), [t], "a repeated joint state")[0]
        assert list(repeat.effort) == list(last_tau.effort)
        p.spin_until(lambda: len(state.msgs) == n_state + 1, TIMEOUT, "the repeated force-loop state")
        assert list(state.msgs[-1].position) == list(last_state.position)
        # ... a repeated wrench gets nothing, and neither counts as a rejection.
        exchange(p, tau, lambda: (wr.publish(wrench(t, force=(9.0, 0.0, 0.0))), pair(t + DT_NS)), [t + DT_NS], "a repeated wrench")
        t += DT_NS
        stamps, accepted = flood_stamps(t)
        exchange(p, tau, lambda: [pair(s) for s in stamps], accepted, "a flood of pairs")
        t = stamps[-1]
        counts[(m.TOPIC_JOINT_STATES, "too_frequent")] = counts[(m.TOPIC_WRENCH, "too_frequent")] = FLOOD - len(accepted)
        exchange(p, tau, lambda: pair(t + DT_NS), [t + DT_NS], "a good pair at the end")
        p.spin_until(lambda: len(state.msgs) == len(tau.msgs), TIMEOUT, "a force-loop state for every torque")
        assert state.stamps() == tau.stamps()
        assert all(np.isfinite(x.effort).all() for x in tau.msgs)
        alive(procs[0])
        assert_diagnostics(p, diag, "/force_controller", counts)
        alive(procs[0])


def test_torque_mixer_rejects_each_bad_torque_and_counts_it():
    """A bad tau_p or tau_f never reaches the command; it is counted per topic and reason; a repeated tau_p is answered from the cache."""
    tau_p, tau_f = np.array([1.5, -2.0]), np.array([0.25, 0.5])
    with processes(start("torque_mixer", PAPER, *MIXER_PARAMS)) as procs, probe() as p:
        tp = p.node.create_publisher(JointState, m.TOPIC_TAU_P, m.QOS)
        tf = p.node.create_publisher(JointState, m.TOPIC_TAU_F, m.QOS)
        cmd = Inbox(p.node, JointState, m.TOPIC_COMMAND)
        diag = DiagnosticsInbox(p.node)
        wait_matched(p, [tp, tf], [cmd, diag])
        pubs = {m.TOPIC_TAU_P: (tp, tau_p), m.TOPIC_TAU_F: (tf, tau_f)}

        def pair(t_ns: int) -> None:
            tp.publish(torque(t_ns, tau_p))
            tf.publish(torque(t_ns, tau_f))

        t = T0_NS
        first_exchange(p, cmd, lambda: pair(t), t, "the first pair")
        counts: dict[tuple[str, str], int] = {}
        for topic, (pub, good) in pubs.items():
            for label, kwargs, _reason in TORQUE_CASES:  # the bad torque, then a good pair with its stamp
                t += DT_NS
                out = exchange(p, cmd, lambda: (pub.publish(torque(t, **{"effort": good, **kwargs})), pair(t)), [t], f"{topic}: {label}")
                assert list(out[0].effort) == (tau_p + tau_f).tolist()
            count_cases(TORQUE_CASES, topic, counts)
            exchange(p, cmd, lambda: (pub.publish(torque(t - 10**9, good)), pair(t + DT_NS)), [t + DT_NS], f"{topic}: a stale stamp")
            t += DT_NS
            exchange(p, cmd, lambda: (pair(t + 2 * DT_NS), pub.publish(torque(t + DT_NS, good)), pair(t + 3 * DT_NS)), [t + 2 * DT_NS, t + 3 * DT_NS], f"{topic}: an out-of-order stamp")
            t += 3 * DT_NS
            counts[(topic, "stale_stamp")] = 2
        # A repeated tau_p for the last stamp gets the last command again; a repeated tau_f gets nothing.
        last = cmd.msgs[-1]
        repeat = exchange(p, cmd, lambda: tp.publish(torque(t, (100.0, 100.0))), [t], "a repeated tau_p")[0]
        assert list(repeat.effort) == list(last.effort)
        exchange(p, cmd, lambda: (tf.publish(torque(t, (100.0, 100.0))), pair(t + DT_NS)), [t + DT_NS], "a repeated tau_f")
        t += DT_NS
        stamps, accepted = flood_stamps(t)
        exchange(p, cmd, lambda: [pair(s) for s in stamps], accepted, "a flood of pairs")
        t = stamps[-1]
        counts[(m.TOPIC_TAU_P, "too_frequent")] = counts[(m.TOPIC_TAU_F, "too_frequent")] = FLOOD - len(accepted)
        out = exchange(p, cmd, lambda: pair(t + DT_NS), [t + DT_NS], "a good pair at the end")
        assert list(out[0].effort) == (tau_p + tau_f).tolist()
        alive(procs[0])
        assert_diagnostics(p, diag, "/torque_mixer", counts)
        alive(procs[0])


class SimHarness:
    """The sim's graph as the probe fakes it: two state readers, a mixer's subscriptions and a command publisher."""

    def __init__(self, p) -> None:
        self.states = Inbox(p.node, JointState, m.TOPIC_JOINT_STATES)
        self.extra = [Inbox(p.node, JointState, m.TOPIC_JOINT_STATES), Inbox(p.node, WrenchStamped, m.TOPIC_WRENCH)]
        self.extra += [Inbox(p.node, PoseStamped, m.TOPIC_EE_POSE), Inbox(p.node, Clock, m.TOPIC_CLOCK)]
        for topic in (m.TOPIC_TAU_P, m.TOPIC_TAU_F):  # stand in for the mixer's subscriptions and the controllers' publishers
            self.extra.append(Inbox(p.node, JointState, topic))
            p.node.create_publisher(JointState, topic, m.QOS)
        self.cmd = p.node.create_publisher(JointState, m.TOPIC_COMMAND, m.QOS)
        p.spin_until(lambda: len(self.states.msgs) == 1, TIMEOUT, "the sim's first state")


def sim_reference() -> Simulator:
    sc = load_scenario(PAPER)
    return Simulator(sc.plant, sc.sim)


def assert_state_is(msg: JointState, ref: Simulator) -> None:
    assert m.stamp_ns(msg) == ref.t_ns
    assert list(msg.position) == list(ref.q) and list(msg.velocity) == list(ref.dq)


def test_sim_node_never_integrates_a_rejected_command():
    """Lockstep: a bad command does not step the plant, is counted by reason, and the states stay finite and exact."""
    topic = m.TOPIC_COMMAND
    good = np.array([1.0, -0.5])
    with processes(start("sim_node", PAPER, *SIM_PARAMS)) as procs, probe() as p:
        diag = DiagnosticsInbox(p.node)
        sim = SimHarness(p)
        ref = sim_reference()
        assert_state_is(sim.states.msgs[0], ref)

        def step(label: str, send: Callable[[], None], taus: list[np.ndarray]) -> None:
            """send(); the sim must take exactly the steps the reference takes under taus."""
            expect = [ref.t_ns + (i + 1) * DT_NS for i in range(len(taus))]
            new = exchange(p, sim.states, send, expect, label)
            for msg, tau in zip(new, taus):
                ref.advance(tau)
                assert_state_is(msg, ref)
                assert list(msg.effort) == tau.tolist()

        counts: dict[tuple[str, str], int] = {}
        for label, kwargs, _reason in TORQUE_CASES:  # the bad command, then a good one for the same step
            step(label, lambda: (sim.cmd.publish(torque(ref.t_ns, **{"effort": good, **kwargs})), sim.cmd.publish(torque(ref.t_ns, good))), [good])
        count_cases(TORQUE_CASES, topic, counts)
        step("a stale stamp", lambda: (sim.cmd.publish(torque(ref.t_ns - 3 * DT_NS, -good)), sim.cmd.publish(torque(ref.t_ns, good))), [good])
        # A repeat of the command just applied (the mixer answers a resent state again) is ignored:
        # not integrated twice, and not counted as an error.
        step("a duplicate of the last command", lambda: (sim.cmd.publish(torque(ref.t_ns - DT_NS, good)), sim.cmd.publish(torque(ref.t_ns, good))), [good])
        # A command for the next step, out of order before this one's, is refused and not kept for later.
        step("an early command", lambda: (sim.cmd.publish(torque(ref.t_ns + DT_NS, -good)), sim.cmd.publish(torque(ref.t_ns, good))), [good])
        step("the next step", lambda: sim.cmd.publish(torque(ref.t_ns, 2 * good)), [2 * good])
        # A flood every 0.1 ms: only the commands that hit the current step are taken.
        taus = [np.array([0.1 * i, -0.1 * i]) for i in range(FLOOD)]
        stamps = [ref.t_ns + i * FLOOD_STEP_NS for i in range(FLOOD)]
        taken = [taus[i] for i in range(FLOOD) if (stamps[i] - stamps[0]) % DT_NS == 0]
        step("a flood", lambda: [sim.cmd.publish(torque(s, tau)) for s, tau in zip(stamps, taus)], taken)
        counts[(topic, "stale_stamp")] = 1 + FLOOD - len(taken)
        counts[(topic, "future_stamp")] = 1
        step("a good command at the end", lambda: sim.cmd.publish(torque(ref.t_ns, good)), [good])
        assert all(np.isfinite(list(s.position) + list(s.velocity) + list(s.effort)).all() for s in sim.states.msgs)
        alive(procs[0])
        assert_diagnostics(p, diag, "/sim_node", counts)
        alive(procs[0])


def test_sim_node_in_realtime_never_applies_a_non_finite_command():
    """Realtime: NaN/Inf commands with good stamps are refused and counted; the plant runs on under zero torque, then the one good command, and stays finite."""
    topic = m.TOPIC_COMMAND
    good = np.array([3.0, -1.5])
    bad = [(NAN, 0.0), (0.0, INF), (-INF, NAN)] * 5
    # A long command timeout, so that a loaded machine's late tick still applies the good command.
    params = ("mode:=realtime", "dt:=0.01", "duration:=2.0", "safe_torque:=zero", "command_timeout:=1.0")
    with processes(start("sim_node", PAPER, *params)) as procs, probe() as p:
        diag = DiagnosticsInbox(p.node)
        sim = SimHarness(p)
        for effort in bad:  # each stamped like the newest state: only its values are wrong
            p.spin_for(0.02)
            sim.cmd.publish(torque(sim.states.stamps()[-1], effort))
        n_before = len(sim.states.msgs)
        sim.cmd.publish(torque(sim.states.stamps()[-1], good))
        p.spin_until(lambda: procs[0].poll() is not None, TIMEOUT, "the sim to finish its run")
        assert procs[0].returncode == 0
        p.spin_for(0.3)  # the final report goes out as the run ends
        states = sim.states.msgs
        assert len(states) >= n_before + 10
        assert all(np.isfinite(list(s.position) + list(s.velocity) + list(s.effort)).all() for s in states)
        efforts = [tuple(s.effort) for s in states]
        assert set(efforts[:n_before]) == {(0.0, 0.0)}, "a torque was applied before the first good command"
        assert set(efforts) == {(0.0, 0.0), tuple(good)}, "applied something other than zero or the good command"
        # In real time the sim takes the newest command only (messages.NEWEST_QOS): one overwritten
        # by the next before it was taken is neither applied nor counted.
        counted = rejections(diag.reports[-1])
        assert set(counted) == set(expected_keys({(topic, "non_finite"): 1}))
        assert 0 < counted[f"rejected {topic} non_finite"] == counted["rejected total"] <= len(bad)
        assert all(s.name == "/sim_node" for s in diag.reports)


def test_sim_node_in_realtime_applies_no_command_older_than_command_timeout():
    """Realtime: a command is as old as the state it answers. One that arrives now but answers a
    state older than command_timeout (a late answer after a stall) is not applied: the safe torque
    is. One that answers a recent state is applied."""
    late, fresh = np.array([4.0, -2.0]), np.array([3.0, -1.5])
    params = ("mode:=realtime", "dt:=0.01", "duration:=3.0", "safe_torque:=zero", "command_timeout:=0.2")
    with processes(start("sim_node", PAPER, *params)) as procs, probe() as p:
        sim = SimHarness(p)
        p.spin_until(lambda: len(sim.states.msgs) >= 60, TIMEOUT, "0.6 s of states")
        sim.cmd.publish(torque(sim.states.stamps()[0], late))  # answers t = 0, at least 0.6 s ago
        p.spin_for(0.3)
        n_late = len(sim.states.msgs)
        sim.cmd.publish(torque(sim.states.stamps()[-1], fresh))
        p.spin_until(lambda: procs[0].poll() is not None, TIMEOUT, "the sim to finish its run")
        assert procs[0].returncode == 0
        efforts = [tuple(s.effort) for s in sim.states.msgs]
        assert tuple(late) not in efforts, "a command older than command_timeout was applied"
        assert set(efforts[:n_late]) == {(0.0, 0.0)}
        assert tuple(fresh) in efforts[n_late:]


# ----------------------------------------------------------------------------- fuzzing

FUZZ_EXAMPLES = 150  # per node; each costs one round trip
FUZZ_SETTINGS = settings(
    derandomize=True,
    max_examples=FUZZ_EXAMPLES,
    deadline=None,
    database=None,
    phases=(Phase.generate,),  # no shrinking: the node under test keeps its state between examples
    suppress_health_check=list(HealthCheck),
)
ODD_FLOATS = st.sampled_from([NAN, INF, -INF, 1e6, -1e9, 1e300, -5e-324, 0.0, 20.0, 20.000001, 1e5, 1e4])
ANY_FLOAT = st.one_of(st.floats(-30.0, 30.0), ODD_FLOATS, st.floats(allow_nan=True, allow_infinity=True))
ANY_ARRAY = st.one_of(st.lists(ANY_FLOAT, min_size=2, max_size=2), st.lists(ANY_FLOAT, max_size=4))
GOOD_ARRAY = st.lists(st.floats(-10.0, 10.0), min_size=2, max_size=2)
BAD_NAMES = st.one_of(
    st.sampled_from([("joint2", "joint1"), ("joint1",), (), ("joint1", "joint2", "joint3"), ("joint1", "joint1"), ("Joint1", "joint2")]),
    st.lists(st.text(string.ascii_letters + string.digits + "_", max_size=6), max_size=3).map(tuple),
)
# Mostly the right names, so that the checks behind the name check are reached too.
ANY_NAMES = st.sampled_from([True, True, True, False]).flatmap(lambda right: st.just(NAMES) if right else BAD_NAMES)
# A stamp is an offset from the last stamp the node accepted on that input, or raw header fields.
STAMP = st.one_of(
    st.tuples(st.just("offset"), st.sampled_from([0, 1, -1, MIN_PERIOD_NS - 1, MIN_PERIOD_NS, DT_NS, -DT_NS, 10**9, -(10**12)])),
    st.tuples(st.just("offset"), st.integers(-3 * DT_NS, 3 * DT_NS)),
    st.tuples(st.just("raw"), st.integers(-5, 3000), st.integers(0, 2**32 - 1)),
)


@dataclass
class Spec:
    """One fuzzed message: which input, its stamp and its contents, resolved when it is sent."""

    input: int
    stamp: tuple
    names: tuple = NAMES
    arrays: tuple = ()


def joint_specs(i: int) -> st.SearchStrategy:
    any_js = st.builds(lambda n, a, b, c, s: Spec(i, s, n, (a, b, c)), ANY_NAMES, ANY_ARRAY, ANY_ARRAY, ANY_ARRAY, STAMP)
    good_js = st.builds(lambda a, b, c, s: Spec(i, s, NAMES, (a, b, c)), GOOD_ARRAY, GOOD_ARRAY, GOOD_ARRAY, STAMP)
    return st.one_of(any_js, good_js)


def wrench_specs(i: int) -> st.SearchStrategy:
    six = st.one_of(st.lists(ANY_FLOAT, min_size=6, max_size=6), st.lists(st.floats(-50.0, 50.0), min_size=6, max_size=6))
    return st.builds(lambda a, s: Spec(i, s, (), (a,)), six, STAMP)


def torque_specs(i: int, good_limit: float = 1e3) -> st.SearchStrategy:
    any_tau = st.builds(lambda n, a, s: Spec(i, s, n, (a,)), ANY_NAMES, ANY_ARRAY, STAMP)
    good_tau = st.builds(lambda a, s: Spec(i, s, NAMES, (a,)), st.lists(st.floats(-good_limit, good_limit), min_size=2, max_size=2), STAMP)
    return st.one_of(any_tau, good_tau)


class Oracle:
    """What the node under test must do with each message, from the guard functions alone."""

    def __init__(self, topics: tuple[str, ...], check: Callable[[int, object], str | None]) -> None:
        self.topics = topics
        self.check = check
        self.guards = [StampGuard(MIN_PERIOD_NS) for _ in topics]
        self.counts: dict[tuple[str, str], int] = {}

    def base(self, i: int) -> int:
        return T0_NS if self.guards[i].last_ns is None else self.guards[i].last_ns

    def offer(self, i: int, msg) -> str | None:
        """None if accepted, REPEAT, or the rejection reason (counted)."""
        reason = self.check(i, msg) or self.guards[i].check(m.stamp_ns(msg))
        if reason and reason != REPEAT:
            self.counts[(self.topics[i], reason)] = self.counts.get((self.topics[i], reason), 0) + 1
        return reason

    def ping_stamp(self) -> int:
        return max(self.base(i) for i in range(len(self.topics))) + DT_NS


def stamp_of(spec: Spec, base_ns: int):
    if spec.stamp[0] == "raw":
        msg_stamp = m.to_time(0)
        msg_stamp.sec, msg_stamp.nanosec = spec.stamp[1], spec.stamp[2]
        return msg_stamp
    return m.to_time(base_ns + spec.stamp[1])


def js_message(spec: Spec, base_ns: int) -> JointState:
    msg = JointState(name=list(spec.names), position=spec.arrays[0], velocity=spec.arrays[1], effort=spec.arrays[2])
    msg.header.stamp = stamp_of(spec, base_ns)
    return msg


def torque_message(spec: Spec, base_ns: int) -> JointState:
    msg = JointState(name=list(spec.names), effort=spec.arrays[0])
    msg.header.stamp = stamp_of(spec, base_ns)
    return msg


def wrench_message(spec: Spec, base_ns: int) -> WrenchStamped:
    msg = wrench(0, tuple(spec.arrays[0][:3]), tuple(spec.arrays[0][3:]))
    msg.header.stamp = stamp_of(spec, base_ns)
    return msg


@dataclass
class FuzzTarget:
    """A controller under fuzz: its inputs, their message builders and checks, and its answer topic."""

    node: str
    params: tuple
    inputs: tuple  # (topic, msg type, strategy, builder, check)
    output: str


TARGETS = {
    "position_controller": FuzzTarget(
        "position_controller", (), ((m.TOPIC_JOINT_STATES, JointState, joint_specs(0), js_message, lambda msg: m.check_joint_state(msg, NAMES, GUARD)),), m.TOPIC_TAU_P
    ),
    "force_controller": FuzzTarget(
        "force_controller",
        (),
        (
            (m.TOPIC_JOINT_STATES, JointState, joint_specs(0), js_message, lambda msg: m.check_joint_state(msg, NAMES, GUARD)),
            (m.TOPIC_WRENCH, WrenchStamped, wrench_specs(1), wrench_message, lambda msg: m.check_wrench(msg, GUARD)),
        ),
        m.TOPIC_TAU_F,
    ),
    "torque_mixer": FuzzTarget(
        "torque_mixer",
        MIXER_PARAMS,
        (
            (m.TOPIC_TAU_P, JointState, torque_specs(0), torque_message, lambda msg: m.check_torque(msg, NAMES, GUARD)),
            (m.TOPIC_TAU_F, JointState, torque_specs(1), torque_message, lambda msg: m.check_torque(msg, NAMES, GUARD)),
        ),
        m.TOPIC_COMMAND,
    ),
}


@pytest.mark.parametrize("name", sorted(TARGETS))
def test_fuzzed_inputs_leave_the_controller_alive_and_are_counted(name):
    """Random JointState/WrenchStamped contents and stamps: the node survives, answers a good message after each batch, and counts exactly the oracle's rejections."""
    target = TARGETS[name]
    topics = tuple(inp[0] for inp in target.inputs)
    oracle = Oracle(topics, lambda i, msg: target.inputs[i][4](msg))
    with processes(start(target.node, PAPER, *target.params)) as procs, probe() as p:
        pubs = [p.node.create_publisher(inp[1], inp[0], m.QOS) for inp in target.inputs]
        out = Inbox(p.node, JointState, target.output)
        diag = DiagnosticsInbox(p.node)
        wait_matched(p, pubs, [out, diag])
        good = {m.TOPIC_JOINT_STATES: lambda t: joint_state(t), m.TOPIC_WRENCH: lambda t: wrench(t), m.TOPIC_TAU_P: lambda t: torque(t), m.TOPIC_TAU_F: lambda t: torque(t)}
        # The node's first answer can be lost before its writer matches (first_exchange): one good
        # message on every input, sent again until answered; the node takes the copies as repeats.
        first = oracle.ping_stamp()
        for i, (topic, *_rest) in enumerate(target.inputs):
            assert oracle.offer(i, good[topic](first)) is None
        first_exchange(p, out, lambda: [pub.publish(good[inp[0]](first)) for pub, inp in zip(pubs, target.inputs)], first, "the first good message")
        sent = {"messages": len(pubs)}

        @FUZZ_SETTINGS
        @given(batch=st.lists(st.one_of(*[inp[2] for inp in target.inputs]), min_size=1, max_size=6))
        def run(batch):
            start_len = len(out.msgs)
            answerable = set()
            for spec in batch:
                topic, _type, _strategy, make, _check = target.inputs[spec.input]
                msg = make(spec, oracle.base(spec.input))
                verdict = oracle.offer(spec.input, msg)
                if verdict in (None, REPEAT):
                    answerable.add(m.stamp_ns(msg))
                pubs[spec.input].publish(msg)
            ping = oracle.ping_stamp()
            for i, (topic, *_rest) in enumerate(target.inputs):
                msg = good[topic](ping)
                assert oracle.offer(i, msg) is None
                pubs[i].publish(msg)
            sent["messages"] += len(batch) + len(pubs)
            p.spin_until(lambda: len(out.msgs) > start_len and m.stamp_ns(out.msgs[-1]) == ping, TIMEOUT, f"the answer to a good message after {batch}")
            assert set(out.stamps(start_len)) <= answerable | {ping}, "answered a stamp that no accepted message carried"
            alive(procs[0])

        run()
        want = expected_keys(oracle.counts)
        got = settled_report(p, diag, want["rejected total"])
        assert got["rejected total"] == want["rejected total"], f"{sent['messages']} messages sent"
        assert got == want
        assert all(s.name == f"/{target.node}" for s in diag.reports)
        alive(procs[0])


def test_fuzzed_commands_leave_the_sim_alive_exact_and_finite():
    """Random commands to the lockstep sim: it steps exactly on the oracle's accepted ones, its states match the reference plant and stay finite, and it counts the rest."""
    topic = m.TOPIC_COMMAND
    with processes(start("sim_node", PAPER, *SIM_PARAMS)) as procs, probe() as p:
        diag = DiagnosticsInbox(p.node)
        sim = SimHarness(p)
        ref = sim_reference()
        counts: dict[tuple[str, str], int] = {}

        def offer(msg: JointState) -> bool:
            """The sim's rule: guard checks, then the stamp must be the current step's; a repeat of the one just applied is ignored."""
            t_ns = m.stamp_ns(msg)
            reason = m.check_torque(msg, NAMES, GUARD)
            if not reason and ref.k > 0 and t_ns == ref.t_ns - ref.dt_ns:
                return False
            reason = reason or ("stale_stamp" if t_ns < ref.t_ns else "future_stamp" if t_ns > ref.t_ns else None)
            if reason:
                counts[(topic, reason)] = counts.get((topic, reason), 0) + 1
                return False
            ref.advance(np.array(msg.effort))
            return True

        # Good torques stay well inside the plant's saturation, so that the arm does not run away.
        @FUZZ_SETTINGS
        @given(batch=st.lists(torque_specs(0, good_limit=50.0), min_size=1, max_size=6))
        def run(batch):
            start_len = len(sim.states.msgs)
            expect = []
            for spec in batch:
                msg = torque_message(spec, ref.t_ns)
                if offer(msg):
                    expect.append(ref.t_ns)
                sim.cmd.publish(msg)
            ping = torque(ref.t_ns, (0.5, -0.5))
            assert offer(ping)
            sim.cmd.publish(ping)
            expect.append(ref.t_ns)
            p.spin_until(lambda: len(sim.states.msgs) >= start_len + len(expect), TIMEOUT, f"the sim's state after {batch}")
            assert sim.states.stamps(start_len) == expect
            assert_state_is(sim.states.msgs[-1], ref)
            alive(procs[0])

        run()
        assert all(np.isfinite(list(s.position) + list(s.velocity)).all() for s in sim.states.msgs)
        want = expected_keys(counts)
        assert settled_report(p, diag, want["rejected total"]) == want
        assert all(s.name == "/sim_node" for s in diag.reports)
        alive(procs[0])


# ----------------------------------------------------------------------------- bag recovery

CUT_TOPICS = ("/joint_states", "/ft_sensor/wrench")
CUT_MESSAGES = 200
CUT_CHUNK = 3000  # bytes: small chunks, so that a short bag has many


def write_cut_source(path: Path) -> Path:
    """A finished bag with many small chunks; log_time_ns = k + 1 orders the messages, the wrench topic appears late."""
    with BagWriter(path, chunk_size=CUT_CHUNK) as w:
        for k in range(CUT_MESSAGES):
            if k % 2 == 0 or k < 50:
                w.write_message(CUT_TOPICS[0], joint_state(T0_NS + k * DT_NS, q=(0.01 * k, -1.0)), k + 1, 10**9 + k)
            else:
                w.write_message(CUT_TOPICS[1], wrench(T0_NS + k * DT_NS, force=(0.5 * k, 0.0, 0.0)), k + 1, 10**9 + k)
    return path / f"{path.name}_0.mcap"


def mcap_contents(file: Path):
    """(schemas by name, channels by topic, messages) of a finished MCAP file, read by the mcap library."""
    with open(file, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        messages = [(c.topic, x.log_time, x.publish_time, x.sequence, bytes(x.data)) for _s, c, x in reader.iter_messages()]
    schemas = {s.name: (s.encoding, bytes(s.data)) for s in summary.schemas.values()}
    channels = {c.topic: (c.message_encoding, summary.schemas[c.schema_id].name, dict(c.metadata)) for c in summary.channels.values()}
    return schemas, channels, messages, summary


def test_recover_keeps_exactly_the_complete_chunks_of_a_cut_file(tmp_path):
    """A file cut at any byte recovers to the messages of the chunks that end before the cut, with their schemas and channels unchanged."""
    source = write_cut_source(tmp_path / "source")
    data = source.read_bytes()
    schemas, channels, messages, summary = mcap_contents(source)
    chunks = sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
    assert len(chunks) > 10
    # Every chunk end, the byte before it, the first chunk's start, a cut in the summary, and some spread between.
    cuts = {c.chunk_start_offset + c.chunk_length + d for c in chunks for d in (0, -1)} | {chunks[0].chunk_start_offset, len(data) - 20}
    cuts |= set(range(0, len(data), len(data) // 17))
    for i, cut in enumerate(sorted(cuts)):
        cut_dir = tmp_path / f"cut{i}"
        cut_dir.mkdir()
        (cut_dir / f"cut{i}_0.mcap").write_bytes(data[:cut])
        (cut_dir / "scenario.yaml").write_text("/**: {}\n")
        complete = [c for c in chunks if c.chunk_start_offset + c.chunk_length <= cut]
        if not complete:
            with pytest.raises(BagError):
                recover(cut_dir)
            assert not (tmp_path / f"cut{i}_recovered").exists()
            continue
        last_log_time = max(c.message_end_time for c in complete)
        out = recover(cut_dir)
        assert out == tmp_path / f"cut{i}_recovered"
        got_schemas, got_channels, got, _ = mcap_contents(out / f"{out.name}_0.mcap")
        assert got == [x for x in messages if x[1] <= last_log_time], f"cut at {cut} of {len(data)} bytes"
        assert {k: v for k, v in got_schemas.items()} == {k: schemas[k] for k in got_schemas}
        assert got_channels == {t: channels[t] for t in {x[0] for x in got}}
        with BagReader(out) as reader:  # a finalized bag: metadata.yaml and summary agree
            assert {t.name: t.message_count for t in reader.topics()} == {t: sum(x[0] == t for x in got) for t in got_channels}
            assert reader.metadata["custom_data"]["original_bytes"] == str(cut)
        assert (out / "scenario.yaml").read_text() == "/**: {}\n"


def test_recover_refuses_what_it_cannot_recover(tmp_path):
    """Not MCAP, nothing complete, or an existing output: BagError with the reason, and no output bag."""
    not_mcap = tmp_path / "text.mcap"
    not_mcap.write_text("hello")
    with pytest.raises(BagFormatError, match="not an MCAP file"):
        recover(not_mcap)
    source = write_cut_source(tmp_path / "source")
    header_only = tmp_path / "header_only.mcap"
    header_only.write_bytes(source.read_bytes()[:200])
    with pytest.raises(BagError, match="nothing to recover"):
        recover(header_only)
    assert not (tmp_path / "header_only_recovered").exists()
    with pytest.raises(BagError, match="no such bag"):
        recover(tmp_path / "missing")
    (tmp_path / "taken").mkdir()
    with pytest.raises(BagError, match="exists already"):
        recover(source, tmp_path / "taken")


KILL_TOPIC = "/hfc_test/kill/joint_states"
KILL_WIDTH = 1000  # doubles per message: 8 kB, so a 1 MiB chunk fills within a second
KILL_ON_DISK = 2.2 * 2**20  # bytes on disk before the kill: at least two complete chunks
KEEP_ALL = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE)


def big_state(k: int, rng: np.random.Generator) -> JointState:
    msg = JointState(name=["k"], position=[float(k)] + rng.standard_normal(KILL_WIDTH - 1).tolist())
    msg.header.stamp = m.to_time(T0_NS + k * DT_NS)
    return msg


def complete_chunk_messages(file: Path) -> int:
    """Messages in the leading chunks of a cut file that mcap's own StreamReader reads without error."""
    from mcap.records import Chunk
    from mcap.stream_reader import StreamReader, breakup_chunk

    count = 0
    with open(file, "rb") as f:
        try:
            for record in StreamReader(f, emit_chunks=True, validate_crcs=True).records:
                if isinstance(record, Chunk):
                    count += sum(type(r).__name__ == "Message" for r in breakup_chunk(record, validate_crc=True))
        except Exception:  # noqa: BLE001 - the cut: whatever the reader raises there ends the file
            pass
    return count


def test_sigkilled_recorder_leaves_a_bag_that_recovers_to_a_prefix(tmp_path, capsys):
    """SIGKILL the recorder mid-recording: the bag is unreadable as is, and recover keeps a prefix of what was published, up to its last complete chunk."""
    bag = tmp_path / "killed"
    rng = np.random.default_rng(7)
    published: list[JointState] = []
    recorder = start("mcap_recorder", None, f"bag_path:={bag}", f"topics:=[{KILL_TOPIC}]", log=tmp_path / "recorder.log")
    with processes(recorder), probe() as p:
        pub = p.node.create_publisher(JointState, KILL_TOPIC, KEEP_ALL)
        p.spin_until(lambda: pub.get_subscription_count() > 0, TIMEOUT, "the recorder to subscribe")
        file = bag / f"{bag.name}_0.mcap"
        end = time.monotonic() + TIMEOUT
        while file.stat().st_size < KILL_ON_DISK:
            assert time.monotonic() < end, f"the recorder wrote only {file.stat().st_size} bytes"
            published.append(big_state(len(published), rng))
            pub.publish(published[-1])
            time.sleep(0.002)
        for _ in range(40):  # into the next chunk, which is still in the recorder's memory
            published.append(big_state(len(published), rng))
            pub.publish(published[-1])
            time.sleep(0.002)
        os.kill(recorder.pid, signal.SIGKILL)
        assert recorder.wait(timeout=TIMEOUT) == -signal.SIGKILL
    assert not (bag / "metadata.yaml").exists()
    with pytest.raises(BagFormatError):
        BagReader(bag)
    out = recover(bag)
    with BagReader(out) as reader:
        records = list(reader.messages())
        assert [t.name for t in reader.topics()] == [KILL_TOPIC]
    n = len(records)
    assert n == complete_chunk_messages(file)
    per_chunk = 2**20 // (8 * KILL_WIDTH + 100)
    assert per_chunk <= n < len(published)
    for record, sent in zip(records, published):
        msg = decode(record)
        assert m.stamp_ns(msg) == m.stamp_ns(sent)
        assert list(msg.position) == list(sent.position)
    assert [r.sequence for r in records] == list(range(n))
    # The same through the CLI subcommand, as `hfc bag-recover` will run it.
    parser = argparse.ArgumentParser()
    bagtools.add_parser(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(["bag-recover", str(bag), "--out", str(tmp_path / "via_cli")])
    assert args.func(args) == 0
    assert f"{KILL_TOPIC}: {n}" in capsys.readouterr().out
    assert args.func(args) == 2  # the output exists now: refused, not overwritten
    assert "exists already" in capsys.readouterr().err
    run = subprocess.run([sys.executable, "-m", "hybrid_force_control.bagtools", "bag-recover", str(file), "--out", str(tmp_path / "via_module")], capture_output=True, text=True, timeout=60)
    assert run.returncode == 0, run.stderr
    assert f"recovered {n} messages on 1 topics" in run.stdout
    refused = subprocess.run([sys.executable, "-m", "hybrid_force_control.bagtools", "bag-recover", str(tmp_path / "no_such_bag")], capture_output=True, text=True, timeout=60)
    assert refused.returncode == 2  # input refused, as every hfc subcommand refuses it
    assert refused.stderr.count("\n") == 1 and "no such bag" in refused.stderr
    # An rclpy-free decoder reads the recovered bag too.
    from mcap_ros2.decoder import DecoderFactory

    with open(tmp_path / "via_module" / "via_module_0.mcap", "rb") as f:
        decoded = make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages()
        assert [msg.position[0] for _s, _c, _x, msg in decoded] == [float(k) for k in range(n)]
