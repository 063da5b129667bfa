"""force_controller node: /joint_states + /ft_sensor/wrench -> /force_controller/torque and /state.

The two inputs are paired by exact stamp; the law is selected by `controller: pd | rbfln_hji`.
The torque is published first; the network's learning, growth and pruning, which do not change
it (ForceController.adapt), and the state message come after, off the path the mixer waits on.

Start-up: the node subscribes to its inputs only once its torque publisher has matched every
subscriber the graph shows on that topic, and one of them is the mixer's: a node that also
publishes the command (/joint_torque_command), so that its first torques are applied. (Its
network's error takes the torque the plant applied from the effort of /joint_states, so the
ones that go unheard even so are not learnt as disturbance: ForceController.torque.) Any
subscriber was enough before: in a test run the restarted controller matched the sim's
watchdog subscription at once and went on, and the mixer paired it 2.9 s later (the recorder
matched it 2.7 s later, so the one was the sim's). With no mixer in the graph MIXER_WAIT_S
after the first match, the node subscribes anyway and says so.
"""
from __future__ import annotations

import functools
import sys
import time
from typing import Any

from geometry_msgs.msg import WrenchStamped
from rclpy.node import Node
from sensor_msgs.msg import JointState

from hybrid_force_control import intraprocess
from hybrid_force_control import messages as m
from hybrid_force_control.arm import ArmParams
from hybrid_force_control.diagnostics import Diagnostics
from hybrid_force_control.force import ForceConfig, ForceController
from hybrid_force_control.guard import REPEAT, GuardParams, StampGuard
from hybrid_force_control.pairing import StampPairer
from hybrid_force_control.rbfln import RanParams
from hybrid_force_control.ros_params import NodeParameters, on_clock_reset, run_node, when_matched
from hybrid_force_control.timebase import ns_to_s, setup_pacing

INPUTS = (m.TOPIC_JOINT_STATES, m.TOPIC_WRENCH)
MIXER_WAIT_S = 10.0  # s from the first match of the torque publisher to subscribing without a mixer


class ForceControllerNode(Node):
    """Runs one force-loop step per stamp for which both a valid joint state and a valid wrench arrived."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("force_controller", **kwargs)  # kwargs: rclpy Node options, e.g. cli_args in a composed process
        self.params = NodeParameters(self, "force_controller", kwargs.get("cli_args"))
        self.names = self.params.get(ForceConfig).joint_names
        self.diag = Diagnostics(self)
        self.reset()
        out = m.output_qos(self)
        self.pub = intraprocess.create_publisher(self, JointState, m.TOPIC_TAU_F, out)
        self.state_pub = intraprocess.create_publisher(self, JointState, m.TOPIC_FORCE_STATE, out)
        self.input_qos = m.input_qos(self)
        self.first_matched: float | None = None  # monotonic s of the first look at which the publisher had matched the graph's subscribers
        setup_pacing(self)
        when_matched(self, self.heard, self.subscribe_inputs)
        self._reset_handle = on_clock_reset(self, self.on_new_run)

    def heard(self) -> bool:
        """The torque publisher has matched every subscriber the graph shows on its topic, and one
        of them is the mixer's (or none has been for MIXER_WAIT_S)."""
        subscribers = self.get_subscriptions_info_by_topic(m.TOPIC_TAU_F)
        matched = self.pub.get_subscription_count()
        if matched == 0 or matched < len(subscribers):
            return False
        mixers = {(i.node_namespace, i.node_name) for i in self.get_publishers_info_by_topic(m.TOPIC_COMMAND)}
        if any((i.node_namespace, i.node_name) in mixers for i in subscribers):
            return True
        now = time.monotonic()
        self.first_matched = self.first_matched or now
        if now - self.first_matched < MIXER_WAIT_S:
            return False
        self.get_logger().warn(f"no node that publishes {m.TOPIC_COMMAND} subscribes to {m.TOPIC_TAU_F} after {MIXER_WAIT_S:g} s; "
                               "subscribing to the inputs without it")
        return True

    def subscribe_inputs(self) -> None:
        for i, kind in enumerate((JointState, WrenchStamped)):
            m.subscribe(self, kind, INPUTS[i], functools.partial(self.arrived, i), self.input_qos)
        self.get_logger().info(f"{m.TOPIC_TAU_F} matched {self.pub.get_subscription_count()} subscriber(s); subscribing to the inputs")

    def reset(self) -> None:
        """A fresh network and fresh stamp bookkeeping."""
        p = self.params
        self.controller = ForceController(p.get(ForceConfig), p.get(ArmParams), p.get(RanParams))
        period = m.seconds_to_ns(p.get(GuardParams).min_input_period)
        self.stamp_guards = [StampGuard(period), StampGuard(period)]
        self.inputs = StampPairer(2)  # 0: joint state, 1: wrench
        self.last: tuple[int, bytes, bytes] | None = None  # (stamp, torque, state) answered last

    def on_new_run(self) -> None:
        self.get_logger().info("sim time went back: a new run; starting with a fresh network")
        self.reset()

    def arrived(self, i: int, msg) -> None:
        g = self.params.get(GuardParams)
        reason = m.check_joint_state(msg, self.names, g) if i == 0 else m.check_wrench(msg, g)
        if reason:
            self.diag.reject(INPUTS[i], reason)
            return
        t_ns = m.stamp_ns(msg)
        verdict = self.stamp_guards[i].check(t_ns)
        if verdict == REPEAT:
            if i == 0 and self.last is not None and self.last[0] == t_ns:  # the sim asked again for this step
                self.pub.publish(self.last[1])
                self.state_pub.publish(self.last[2])
            return
        if verdict:
            self.diag.reject(INPUTS[i], verdict, f"stamp {t_ns} ns after {self.stamp_guards[i].last_ns} ns")
            return
        pair = self.inputs.offer(i, t_ns, msg)
        if pair is not None:
            self.compute(t_ns, *pair)

    def compute(self, t_ns: int, state: m.JointStateData, wrench: m.WrenchStampedData) -> None:
        if self.params.take_pending() is not None:
            self.controller.reconfigure(self.params.get(ForceConfig), self.params.get(ArmParams), self.params.get(RanParams))
        q, dq = m.joint_arrays(state)
        out = m.torque(t_ns, self.names, self.controller.torque(ns_to_s(t_ns), q, dq, m.force_vector(wrench), m.effort(state) or None))
        self.pub.publish(out)
        # The network's update and the state message after the torque, which they do not change: the mixer waits for the torque only.
        config = self.controller.config
        state_msg = m.force_state(t_ns, self.controller.adapt(), config.controller, config.learning_law)
        self.last = (t_ns, out, state_msg)
        self.state_pub.publish(state_msg)


def main(args=None) -> int:
    return run_node(ForceControllerNode, args)


if __name__ == "__main__":
    sys.exit(main())
