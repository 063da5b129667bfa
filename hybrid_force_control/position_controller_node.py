"""position_controller node: /joint_states -> /position_controller/torque, the PD of (2.2)."""
from __future__ import annotations

import sys

from rclpy.node import Node
from sensor_msgs.msg import JointState

from hybrid_force_control import messages as m
from hybrid_force_control.position import PositionConfig, PositionController
from hybrid_force_control.ros_params import NodeParameters, run_node
from hybrid_force_control.timebase import ns_to_s


class PositionControllerNode(Node):
    """Answers every joint state with tau_p stamped like it; a repeated stamp gets the same answer."""

    def __init__(self) -> None:
        super().__init__("position_controller")
        self.params = NodeParameters(self, "position_controller")
        self.controller = PositionController(self.params.get(PositionConfig))
        self.names = self.controller.config.joint_names
        self.last: tuple[int, JointState] | None = None
        self.pub = self.create_publisher(JointState, m.TOPIC_TAU_P, m.QOS)
        self.create_subscription(JointState, m.TOPIC_JOINT_STATES, self.on_state, m.QOS)

    def on_state(self, msg: JointState) -> None:
        t_ns = m.stamp_ns(msg)
        if self.last is not None and t_ns <= self.last[0]:
            if t_ns == self.last[0]:
                self.pub.publish(self.last[1])  # the sim asked again for this step
            return
        if self.params.take_pending() is not None:
            self.controller = PositionController(self.params.get(PositionConfig))
        q, dq = m.joint_arrays(msg)
        out = m.torque(t_ns, self.names, self.controller.step(ns_to_s(t_ns), q, dq))
        self.last = (t_ns, out)
        self.pub.publish(out)


def main(args=None) -> int:
    return run_node(PositionControllerNode, args)


if __name__ == "__main__":
    sys.exit(main())
