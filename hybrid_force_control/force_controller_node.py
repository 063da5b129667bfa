"""force_controller node: /joint_states + /ft_sensor/wrench -> /force_controller/torque and /state.

The two inputs are paired by exact stamp; the law is selected by `controller: pd | rbfln_hji`.
"""
from __future__ import annotations

import sys

from geometry_msgs.msg import WrenchStamped
from rclpy.node import Node
from sensor_msgs.msg import JointState

from hybrid_force_control import messages as m
from hybrid_force_control.arm import ArmParams
from hybrid_force_control.force import ForceConfig, ForceController
from hybrid_force_control.pairing import StampPairer
from hybrid_force_control.rbfln import RanParams
from hybrid_force_control.ros_params import NodeParameters, run_node
from hybrid_force_control.timebase import ns_to_s


class ForceControllerNode(Node):
    """Runs one force-loop step per stamp for which both a joint state and a wrench arrived."""

    def __init__(self) -> None:
        super().__init__("force_controller")
        self.params = NodeParameters(self, "force_controller")
        config = self.params.get(ForceConfig)
        self.controller = ForceController(config, self.params.get(ArmParams), self.params.get(RanParams))
        self.names = config.joint_names
        self.inputs = StampPairer(2)  # 0: joint state, 1: wrench
        self.last: tuple[JointState, JointState] | None = None  # answer to inputs.last_ns
        self.pub = self.create_publisher(JointState, m.TOPIC_TAU_F, m.QOS)
        self.state_pub = self.create_publisher(JointState, m.TOPIC_FORCE_STATE, m.QOS)
        self.create_subscription(JointState, m.TOPIC_JOINT_STATES, self.on_state, m.QOS)
        self.create_subscription(WrenchStamped, m.TOPIC_WRENCH, self.on_wrench, m.QOS)

    def on_state(self, msg: JointState) -> None:
        self.arrived(0, msg)

    def on_wrench(self, msg: WrenchStamped) -> None:
        self.arrived(1, msg)

    def arrived(self, i: int, msg) -> None:
        t_ns = m.stamp_ns(msg)
        if self.inputs.is_old(t_ns):
            if i == 0 and t_ns == self.inputs.last_ns:  # the sim asked again for this step
                self.pub.publish(self.last[0])
                self.state_pub.publish(self.last[1])
            return
        pair = self.inputs.offer(i, t_ns, msg)
        if pair is not None:
            self.compute(t_ns, *pair)

    def compute(self, t_ns: int, state: JointState, wrench: WrenchStamped) -> None:
        if self.params.take_pending() is not None:
            self.controller.reconfigure(self.params.get(ForceConfig), self.params.get(ArmParams), self.params.get(RanParams))
        q, dq = m.joint_arrays(state)
        tau_f, fs = self.controller.step(ns_to_s(t_ns), q, dq, m.force_vector(wrench))
        config = self.controller.config
        out = m.torque(t_ns, self.names, tau_f)
        state_msg = m.force_state(t_ns, fs, config.controller, config.learning_law)
        self.last = (out, state_msg)
        self.pub.publish(out)
        self.state_pub.publish(state_msg)


def main(args=None) -> int:
    return run_node(ForceControllerNode, args)


if __name__ == "__main__":
    sys.exit(main())
