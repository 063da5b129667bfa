"""position_controller node: /joint_states -> /position_controller/torque, the PD of (2.2)."""
from __future__ import annotations

import sys
from typing import Any

from rclpy.node import Node
from sensor_msgs.msg import JointState

from hybrid_force_control import intraprocess
from hybrid_force_control import messages as m
from hybrid_force_control.diagnostics import Diagnostics
from hybrid_force_control.guard import REPEAT, GuardParams, StampGuard
from hybrid_force_control.position import PositionConfig, PositionController
from hybrid_force_control.ros_params import NodeParameters, on_clock_reset, run_node
from hybrid_force_control.timebase import ns_to_s, setup_pacing


class PositionControllerNode(Node):
    """Answers every valid joint state with tau_p stamped like it; a repeated stamp gets the same answer."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("position_controller", **kwargs)  # kwargs: rclpy Node options, e.g. cli_args in a composed process
        self.params = NodeParameters(self, "position_controller", kwargs.get("cli_args"))
        self.controller = PositionController(self.params.get(PositionConfig))
        self.names = self.controller.config.joint_names
        self.diag = Diagnostics(self)
        self.reset()
        self.pub = intraprocess.create_publisher(self, JointState, m.TOPIC_TAU_P, m.output_qos(self))
        m.subscribe(self, JointState, m.TOPIC_JOINT_STATES, self.on_state, m.input_qos(self))
        setup_pacing(self)
        self._reset_handle = on_clock_reset(self, self.on_new_run)

    def reset(self) -> None:
        self.stamp_guard = StampGuard(m.seconds_to_ns(self.params.get(GuardParams).min_input_period))
        self.last: bytes | None = None  # the answer to guard.last_ns

    def on_new_run(self) -> None:
        self.get_logger().info("sim time went back: a new run; forgetting the last one")
        self.reset()

    def on_state(self, msg: m.JointStateData) -> None:
        reason = m.check_joint_state(msg, self.names, self.params.get(GuardParams))
        if reason:
            self.diag.reject(m.TOPIC_JOINT_STATES, reason)
            return
        t_ns = m.stamp_ns(msg)
        verdict = self.stamp_guard.check(t_ns)
        if verdict == REPEAT:
            self.pub.publish(self.last)  # the sim asked again for this step
            return
        if verdict:
            self.diag.reject(m.TOPIC_JOINT_STATES, verdict, f"stamp {t_ns} ns after {self.stamp_guard.last_ns} ns")
            return
        if self.params.take_pending() is not None:
            self.controller = PositionController(self.params.get(PositionConfig))
        q, dq = m.joint_arrays(msg)
        self.last = m.torque(t_ns, self.names, self.controller.step(ns_to_s(t_ns), q, dq))
        self.pub.publish(self.last)


def main(args=None) -> int:
    return run_node(PositionControllerNode, args)


if __name__ == "__main__":
    sys.exit(main())
