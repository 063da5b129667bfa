"""A node's health on /diagnostics: rejected inputs per topic and reason, and active faults.

Level: ERROR while a fault is active (e.g. the sim's command watchdog), WARN if inputs were
rejected since the last report, OK otherwise. Reports go out once a second on a steady clock,
so they keep coming when sim time stands still.
"""
from __future__ import annotations

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.clock import Clock, ClockType
from rclpy.node import Node

TOPIC_DIAGNOSTICS = "/diagnostics"
HARDWARE_ID = "hybrid_force_control"


class Diagnostics:
    def __init__(self, node: Node, period_s: float = 1.0) -> None:
        self.node = node
        self.pub = node.create_publisher(DiagnosticArray, TOPIC_DIAGNOSTICS, 10)
        self.rejected: dict[tuple[str, str], int] = {}  # (topic, reason) -> count
        self.faults: dict[str, str] = {}  # name -> what is wrong, while active
        self.values: dict[str, str] = {}  # further key/values to report
        self.new_rejections = 0
        node.create_timer(period_s, self.publish, clock=Clock(clock_type=ClockType.STEADY_TIME))

    def reject(self, topic: str, reason: str, detail: str = "") -> None:
        """Count one rejected message and log why (at most once a second)."""
        key = (topic, reason)
        self.rejected[key] = self.rejected.get(key, 0) + 1
        self.new_rejections += 1
        self.node.get_logger().warn(f"rejected a message on {topic}: {reason}{' (' + detail + ')' if detail else ''}", throttle_duration_sec=1.0)

    @property
    def total_rejected(self) -> int:
        return sum(self.rejected.values())

    def fault(self, name: str, message: str) -> None:
        """Raise (or update) an active fault; logged as an error when it first appears."""
        if name not in self.faults:
            self.node.get_logger().error(message)
        self.faults[name] = message

    def clear(self, name: str, message: str = "") -> None:
        if self.faults.pop(name, None) is not None and message:
            self.node.get_logger().info(message)

    def status(self) -> DiagnosticStatus:
        if self.faults:
            level, message = DiagnosticStatus.ERROR, "; ".join(self.faults.values())
        elif self.new_rejections:
            level, message = DiagnosticStatus.WARN, f"{self.new_rejections} input message(s) rejected in the last period"
        else:
            level, message = DiagnosticStatus.OK, "ok"
        values = [KeyValue(key=f"rejected {topic} {reason}", value=str(n)) for (topic, reason), n in sorted(self.rejected.items())]
        values.append(KeyValue(key="rejected total", value=str(self.total_rejected)))
        values += [KeyValue(key=k, value=v) for k, v in self.values.items()]
        return DiagnosticStatus(level=level, name=self.node.get_fully_qualified_name(), message=message, hardware_id=HARDWARE_ID, values=values)

    def publish(self) -> None:
        msg = DiagnosticArray(status=[self.status()])
        msg.header.stamp = self.node.get_clock().now().to_msg()
        self.pub.publish(msg)
        self.new_rejections = 0
