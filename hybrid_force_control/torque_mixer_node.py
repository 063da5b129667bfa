"""torque_mixer node: /position_controller/torque + /force_controller/torque -> /joint_torque_command."""
from __future__ import annotations

import sys

from rclpy.node import Node
from sensor_msgs.msg import JointState

from hybrid_force_control import messages as m
from hybrid_force_control.mixer import MixerConfig, mix
from hybrid_force_control.pairing import StampPairer
from hybrid_force_control.ros_params import NodeParameters, run_node


class TorqueMixerNode(Node):
    """Publishes tau = tau_p + tau_f for every stamp that both torques arrived for."""

    def __init__(self) -> None:
        super().__init__("torque_mixer")
        self.params = NodeParameters(self, "torque_mixer")
        self.names = self.params.get(MixerConfig).joint_names
        self.inputs = StampPairer(2)  # 0: tau_p, 1: tau_f
        self.last: JointState | None = None  # answer to inputs.last_ns
        self.pub = self.create_publisher(JointState, m.TOPIC_COMMAND, m.QOS)
        self.create_subscription(JointState, m.TOPIC_TAU_P, lambda msg: self.arrived(0, msg), m.QOS)
        self.create_subscription(JointState, m.TOPIC_TAU_F, lambda msg: self.arrived(1, msg), m.QOS)

    def arrived(self, i: int, msg: JointState) -> None:
        t_ns = m.stamp_ns(msg)
        if self.inputs.is_old(t_ns):
            if i == 0 and t_ns == self.inputs.last_ns:  # the sim asked again for this step
                self.pub.publish(self.last)
            return
        pair = self.inputs.offer(i, t_ns, msg)
        if pair is not None:
            self.last = m.torque(t_ns, self.names, mix(m.effort(pair[0]), m.effort(pair[1])))
            self.pub.publish(self.last)


def main(args=None) -> int:
    return run_node(TorqueMixerNode, args)


if __name__ == "__main__":
    sys.exit(main())
