"""Each node alone, as a separate process over DDS: the test feeds its inputs and checks its outputs,
including stamp matching, against the core computed in the test process."""
from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
import time

import numpy as np
import pytest
from geometry_msgs.msg import PoseStamped, WrenchStamped
from rcl_interfaces.srv import SetParameters
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

from hybrid_force_control import messages as m
from hybrid_force_control.config import load_scenario
from hybrid_force_control.force import ForceController
from hybrid_force_control.force_controller_node import MIXER_WAIT_S
from hybrid_force_control.position import PositionController
from hybrid_force_control.timebase import ns_to_s
from rosutil import CONFIG, Inbox, probe, processes, start, wait_matched
from sim_node.simulator import Simulator

PAPER = CONFIG / "paper_rbfln_hji.yaml"
NAMES = ("joint1", "joint2")
DT_NS = 1_000_000
TIMEOUT = 20.0  # s, for discovery and answers on a loaded machine
QUIET = 0.5  # s, how long silence must last to count as "no answer"


def state_msg(k: int, q, dq) -> JointState:
    return m.joint_state(k * DT_NS, NAMES, np.asarray(q), np.asarray(dq), np.zeros(2))


Q = (0.45, -1.05)
DQ = (0.1, -0.2)


def test_force_controller_pairs_state_and_wrench_by_exact_stamp():
    """A torque comes only for a stamp with both inputs, carries that stamp, and equals the core's (3.7)."""
    sc = load_scenario(PAPER)
    ref = ForceController(sc.force, sc.force_arm, sc.ran)
    with processes(start("force_controller", PAPER)), probe() as p:
        js = p.node.create_publisher(JointState, m.TOPIC_JOINT_STATES, m.QOS)
        wr = p.node.create_publisher(WrenchStamped, m.TOPIC_WRENCH, m.QOS)
        tau = Inbox(p.node, JointState, m.TOPIC_TAU_F)
        state = Inbox(p.node, JointState, m.TOPIC_FORCE_STATE)
        p.node.create_publisher(JointState, m.TOPIC_COMMAND, m.QOS)  # as the mixer, whom the controller waits for
        wait_matched(p, [js, wr], [tau, state], settle=QUIET)
        f = np.array([4.2, 0.0])
        js.publish(state_msg(0, Q, DQ))
        p.spin_for(QUIET)
        assert tau.msgs == [], "answered a joint state without its wrench"
        wr.publish(m.wrench(0, f))
        p.spin_until(lambda: len(tau.msgs) == 1, TIMEOUT, "the torque for stamp 0")
        expected, fs = ref.step(0.0, tuple(Q), tuple(DQ), tuple(f), (0.0, 0.0))  # state_msg's effort
        assert tau.stamps() == [0]
        assert list(m.effort(tau.msgs[0])) == list(expected)
        assert tau.msgs[0].name == list(NAMES)
        p.spin_until(lambda: len(state.msgs) == 1, TIMEOUT, "the force-loop state")
        assert dict(zip(state.msgs[0].name, state.msgs[0].position))["e_f"] == fs.e_f
        assert state.msgs[0].header.frame_id == "rbfln_hji/paper"
        # Mismatched stamps never pair; the matching state then completes step 2, and step 1 stays unanswered.
        js.publish(state_msg(1, Q, DQ))
        wr.publish(m.wrench(2 * DT_NS, f))
        p.spin_for(QUIET)
        assert tau.stamps() == [0]
        js.publish(state_msg(2, Q, DQ))
        p.spin_until(lambda: len(tau.msgs) == 2, TIMEOUT, "the torque for stamp 2")
        expected, _ = ref.step(ns_to_s(2 * DT_NS), tuple(Q), tuple(DQ), tuple(f), (0.0, 0.0))
        assert tau.stamps() == [0, 2 * DT_NS]
        assert list(m.effort(tau.msgs[1])) == list(expected)
        # A wrench older than the last paired stamp is out of order: refused, no answer.
        wr.publish(m.wrench(DT_NS, f))
        p.spin_for(QUIET)
        assert tau.stamps() == [0, 2 * DT_NS]
        # A repeated request for the last step gets the same answer; the network is not stepped twice.
        js.publish(state_msg(2, Q, DQ))
        p.spin_until(lambda: len(tau.msgs) == 3, TIMEOUT, "the repeated answer")
        assert list(m.effort(tau.msgs[2])) == list(expected)


def test_position_controller_answers_each_state_with_its_stamp():
    """tau_p carries the stamp of the joint state it answers and equals the core's (2.2) with selection."""
    sc = load_scenario(PAPER)
    ref = PositionController(sc.position)
    with processes(start("position_controller", PAPER)), probe() as p:
        js = p.node.create_publisher(JointState, m.TOPIC_JOINT_STATES, m.QOS)
        tau = Inbox(p.node, JointState, m.TOPIC_TAU_P)
        wait_matched(p, [js], [tau], settle=QUIET)
        for k in (0, 1, 5):
            js.publish(state_msg(k, Q, DQ))
        p.spin_until(lambda: len(tau.msgs) == 3, TIMEOUT, "three torques")
        assert tau.stamps() == [0, DT_NS, 5 * DT_NS]
        for k, msg in zip((0, 1, 5), tau.msgs):
            assert list(m.effort(msg)) == list(ref.step(ns_to_s(k * DT_NS), tuple(Q), tuple(DQ)))


BURST = 300  # states published back to back, faster than a node answers them


def burst_answers(mode: str) -> list[int]:
    """The stamps the position controller, in pacing `mode`, answers of BURST states sent at once.

    It runs under the default scheduler (thread_priority 0), as this test's publisher does: under
    SCHED_FIFO it preempts the publisher and takes each state as it comes, and does not fall behind.
    """
    with processes(start("position_controller", PAPER, f"mode:={mode}", "thread_priority:=0")), probe() as p:
        js = p.node.create_publisher(JointState, m.TOPIC_JOINT_STATES, m.QOS)
        tau = Inbox(p.node, JointState, m.TOPIC_TAU_P)
        wait_matched(p, [js], [tau], settle=QUIET)
        data = [m.joint_state_cdr(k * DT_NS, NAMES, Q, DQ, ()) for k in range(BURST)]
        for d in data:
            js.publish(d)
        last = (BURST - 1) * DT_NS
        p.spin_until(lambda: last in tau.stamps(), TIMEOUT, "the answer to the last state")
        p.spin_for(QUIET)
        return tau.stamps()


def test_controller_in_lockstep_answers_every_state_of_a_burst_in_order():
    assert burst_answers("lockstep") == [k * DT_NS for k in range(BURST)]


def test_controller_in_realtime_answers_the_newest_state_and_drops_the_older():
    """Real time: a node that falls behind takes the newest input only (messages.NEWEST_QOS), so
    of a burst it answers the last state and skips most of the others; what it answers is in order."""
    stamps = burst_answers("realtime")
    assert stamps[-1] == (BURST - 1) * DT_NS
    assert stamps == sorted(set(stamps))
    assert len(stamps) < BURST / 2


def test_torque_mixer_sums_torques_of_the_same_stamp_only():
    """The command is tau_p + tau_f for a stamp both arrived for, and nothing for an unpaired stamp."""
    with processes(start("torque_mixer", PAPER)), probe() as p:
        tp = p.node.create_publisher(JointState, m.TOPIC_TAU_P, m.QOS)
        tf = p.node.create_publisher(JointState, m.TOPIC_TAU_F, m.QOS)
        cmd = Inbox(p.node, JointState, m.TOPIC_COMMAND)
        wait_matched(p, [tp, tf], [cmd], settle=QUIET)
        tp.publish(m.torque(0, NAMES, np.array([1.5, -2.0])))
        tf.publish(m.torque(DT_NS, NAMES, np.array([10.0, 20.0])))
        p.spin_for(QUIET)
        assert cmd.msgs == []
        tp.publish(m.torque(DT_NS, NAMES, np.array([0.25, 0.5])))
        p.spin_until(lambda: len(cmd.msgs) == 1, TIMEOUT, "the command for stamp 1")
        assert cmd.stamps() == [DT_NS]
        assert list(m.effort(cmd.msgs[0])) == [10.25, 20.5]
        # The older, never-completed stamp 0 stays unanswered even when its partner comes late.
        tf.publish(m.torque(0, NAMES, np.array([1.0, 1.0])))
        p.spin_for(QUIET)
        assert cmd.stamps() == [DT_NS]


def test_torque_mixer_advertises_its_command_once_both_torques_are_matched():
    """No /joint_torque_command publisher while one controller's torque is unmatched: the sim,
    which waits for that match, cannot step before the mixer hears both controllers."""
    with processes(start("torque_mixer", PAPER)), probe() as p:
        cmd = Inbox(p.node, JointState, m.TOPIC_COMMAND)
        tp = p.node.create_publisher(JointState, m.TOPIC_TAU_P, m.QOS)
        p.spin_until(lambda: tp.get_subscription_count() > 0, TIMEOUT, "the mixer to match /position_controller/torque")
        p.spin_for(QUIET)
        assert p.node.count_publishers(m.TOPIC_COMMAND) == 0 and cmd.sub.get_publisher_count() == 0
        tf = p.node.create_publisher(JointState, m.TOPIC_TAU_F, m.QOS)
        wait_matched(p, [tp, tf], [cmd])
        assert p.node.count_publishers(m.TOPIC_COMMAND) == 1


def test_force_controller_subscribes_to_its_inputs_once_the_mixer_hears_its_torque():
    """No subscription to /joint_states or the wrench while nothing subscribes to the force
    torque, nor while only a node that is not the mixer does (the sim's watchdog, the recorder):
    a restarted controller does not learn from steps whose torque nobody applies. The mixer is
    the subscriber that also publishes the command."""
    with processes(start("force_controller", PAPER)), probe() as p:
        p.spin_until(lambda: p.node.count_publishers(m.TOPIC_TAU_F) == 1, TIMEOUT, "the force controller to start")
        p.spin_for(QUIET)
        assert p.node.count_subscribers(m.TOPIC_JOINT_STATES) == 0 and p.node.count_subscribers(m.TOPIC_WRENCH) == 0
        tau = Inbox(p.node, JointState, m.TOPIC_TAU_F)  # as the sim's watchdog
        p.spin_until(lambda: tau.sub.get_publisher_count() == 1, TIMEOUT, "the probe to match the force torque")
        p.spin_for(QUIET)
        assert p.node.count_subscribers(m.TOPIC_JOINT_STATES) == 0 and p.node.count_subscribers(m.TOPIC_WRENCH) == 0
        p.node.create_publisher(JointState, m.TOPIC_COMMAND, m.QOS)  # now the probe's node is the mixer
        p.spin_until(lambda: p.node.count_subscribers(m.TOPIC_JOINT_STATES) == 1 and p.node.count_subscribers(m.TOPIC_WRENCH) == 1,
                     TIMEOUT, "the force controller to subscribe to its inputs")


def test_force_controller_without_a_mixer_subscribes_after_the_wait_and_says_so(tmp_path):
    """A graph with no node that publishes the command (a mixer of the user's own, say) does not
    leave the controller waiting for ever: MIXER_WAIT_S after its torque is matched, it
    subscribes to its inputs, with a warning in its log."""
    log = tmp_path / "force_controller.log"
    with processes(start("force_controller", PAPER, log=log)), probe() as p:
        tau = Inbox(p.node, JointState, m.TOPIC_TAU_F)
        p.spin_until(lambda: tau.sub.get_publisher_count() == 1, TIMEOUT, "the probe to match the force torque")
        matched_at = time.monotonic()
        p.spin_until(lambda: p.node.count_subscribers(m.TOPIC_JOINT_STATES) == 1 and p.node.count_subscribers(m.TOPIC_WRENCH) == 1,
                     MIXER_WAIT_S + TIMEOUT, "the force controller to subscribe to its inputs without a mixer")
        assert time.monotonic() - matched_at > MIXER_WAIT_S / 2  # the node's side of the match may come before the probe's, by seconds at worst
    assert f"no node that publishes {m.TOPIC_COMMAND} subscribes to {m.TOPIC_TAU_F} after {MIXER_WAIT_S:g} s" in log.read_text()


def stand_in_for_the_graph(p):
    """The probe subscribes and publishes where the controllers and the mixer would, so that a
    lone sim_node starts; ([two /joint_states inboxes], wrench inbox, command publisher)."""
    js = [Inbox(p.node, JointState, m.TOPIC_JOINT_STATES) for _ in range(2)]  # as two controllers
    wrench = Inbox(p.node, WrenchStamped, m.TOPIC_WRENCH)
    Inbox(p.node, PoseStamped, m.TOPIC_EE_POSE)
    Inbox(p.node, Clock, m.TOPIC_CLOCK)
    for topic in (m.TOPIC_TAU_P, m.TOPIC_TAU_F):  # stand in for the mixer's subscriptions
        Inbox(p.node, JointState, topic)
        p.node.create_publisher(JointState, topic, m.QOS)
    return js, wrench, p.node.create_publisher(JointState, m.TOPIC_COMMAND, m.QOS)


def test_sim_node_applies_a_live_torque_limit_at_the_next_step():
    """torque_limit set on a running sim_node saturates the torque it integrates from the next step on."""
    sc = load_scenario(PAPER)
    limit = [3.0, 1.5]
    ref = Simulator(sc.plant, dataclasses.replace(sc.sim, torque_limit=tuple(limit)))
    with processes(start("sim_node", PAPER, "duration:=0.002", "resend_period:=30.0")), probe() as p:
        js, _, cmd = stand_in_for_the_graph(p)
        p.spin_until(lambda: len(js[0].msgs) == 1, TIMEOUT, "the first state")
        client = p.node.create_client(SetParameters, "/sim_node/set_parameters")
        result = p.call(client, SetParameters.Request(parameters=[Parameter("torque_limit", value=limit).to_parameter_msg()]), TIMEOUT, "the answer of set_parameters")
        assert result.results[0].successful, result.results[0].reason
        tau = (100.0, -100.0)  # far above the new limit, far below the config's 2000 N m
        cmd.publish(m.torque(0, NAMES, tau))
        ref.advance(tau)
        p.spin_until(lambda: len(js[0].msgs) == 2, TIMEOUT, "the second state")
        assert list(js[0].msgs[1].effort) == [3.0, -1.5] == list(ref.tau)
        assert list(js[0].msgs[1].position) == list(ref.q)


def test_sim_node_steps_only_on_the_command_for_its_current_stamp():
    """Lockstep: the sim waits for its graph, publishes state k, and integrates only on the command stamped t_k."""
    sc = load_scenario(PAPER)
    ref = Simulator(sc.plant, sc.sim)
    steps = 3
    with processes(start("sim_node", PAPER, f"duration:={steps * 0.001}", "resend_period:=30.0")) as procs, probe() as p:
        js, wrench, cmd = stand_in_for_the_graph(p)
        p.spin_until(lambda: len(js[0].msgs) == 1 and len(wrench.msgs) == 1, TIMEOUT, "the first state")
        first = js[0].msgs[0]
        assert m.stamp_ns(first) == 0 and list(first.position) == list(ref.q)
        assert list(m.force_vector(wrench.msgs[0])) == list(ref.measure().f)
        cmd.publish(m.torque(5 * DT_NS, NAMES, np.array([9.0, 9.0])))  # not the current stamp: ignored
        p.spin_for(QUIET)
        assert len(js[0].msgs) == 1
        for k in range(steps):
            tau = np.array([1.0 + k, -2.0])
            cmd.publish(m.torque(k * DT_NS, NAMES, tau))
            ref.advance(tau)
            if k + 1 < steps:
                p.spin_until(lambda: len(js[0].msgs) == k + 2, TIMEOUT, f"state {k + 1}")
                s = js[0].msgs[k + 1]
                assert m.stamp_ns(s) == (k + 1) * DT_NS
                assert list(s.position) == list(ref.q) and list(s.velocity) == list(ref.dq)
                assert list(s.effort) == list(ref.tau)
        p.spin_until(lambda: procs[0].poll() is not None, TIMEOUT, "the sim to exit at the end of the run")
        assert procs[0].returncode == 0


QOS_CHILD = r"""
import json, sys
from pathlib import Path
import rclpy
from hybrid_force_control.container import node_classes
from hybrid_force_control.graph import LOOP_NODES, node_arguments

config, mode = Path(sys.argv[1]), sys.argv[2]
rclpy.init()
depths = {}
for name in LOOP_NODES:
    node = node_classes()[name](cli_args=node_arguments(name, config, [f"mode:={mode}", "thread_priority:=0"]))
    if name == "torque_mixer":
        node.advertise()  # as it does once its torque inputs have matched
    depths.update({pub.topic_name: pub.qos_profile.depth for pub in node.publishers})
    node.destroy_node()
rclpy.shutdown()
print(json.dumps(depths))
"""
LOOP_TOPICS = (m.TOPIC_CLOCK, m.TOPIC_JOINT_STATES, m.TOPIC_WRENCH, m.TOPIC_EE_POSE, m.TOPIC_TAU_P, m.TOPIC_TAU_F, m.TOPIC_FORCE_STATE, m.TOPIC_COMMAND)


@pytest.mark.parametrize("mode, depth", [("lockstep", m.OUTPUT_QOS.depth), ("realtime", m.OUTPUT_QOS_REALTIME.depth)])
def test_loop_nodes_publish_with_the_history_of_their_mode(mode, depth):
    """Each loop topic's publisher, in the nodes as they are built: 1000 messages in lockstep, 100 in real time."""
    r = subprocess.run([sys.executable, "-c", QOS_CHILD, str(PAPER), mode], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    depths = json.loads(r.stdout)
    assert {t: depths[t] for t in LOOP_TOPICS} == {t: depth for t in LOOP_TOPICS}
