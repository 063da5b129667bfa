"""sim_node: integrates the plant and owns time.

Publishes /clock, /joint_states, /ft_sensor/wrench and /ee_pose for step k and applies the
torque received on /joint_torque_command.
- lockstep (default): step k is integrated only when the command stamped t_k arrives, so the
  run does not depend on CPU load and reproduces the offline engine bit for bit.
- realtime: a wall-clock timer steps the plant every dt under the latest command (zero-order
  hold), counting deadline misses and the age of the command applied.
No step runs before the graph is connected (every subscription matched).
"""
from __future__ import annotations

import sys
import time

import numpy as np
from geometry_msgs.msg import PoseStamped, WrenchStamped
from rclpy.clock import Clock as RclClock
from rclpy.clock import ClockType
from rclpy.node import Node
from rclpy.task import Future
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

from hybrid_force_control import messages as m
from hybrid_force_control.arm import ArmParams
from hybrid_force_control.ros_params import NodeParameters, run_node
from sim_node.plant import ContactParams, DisturbanceParams, Plant
from sim_node.simulator import PlantDiverged, SimNodeParams, SimParams, Simulator

# Subscribers each topic needs from the controllers and mixer before the first step.
CONTROLLER_SUBSCRIBERS = {
    m.TOPIC_JOINT_STATES: 2,
    m.TOPIC_WRENCH: 1,
    m.TOPIC_EE_POSE: 0,
    m.TOPIC_CLOCK: 0,
    m.TOPIC_TAU_P: 1,
    m.TOPIC_TAU_F: 1,
    m.TOPIC_FORCE_STATE: 0,
    m.TOPIC_COMMAND: 1,  # the sim's own subscription
}
SETTLE_S = 0.3  # s, after the graph reports every endpoint, for the last matches to complete


class SimNode(Node):
    def __init__(self) -> None:
        super().__init__("sim_node")
        self.params = NodeParameters(self, "sim_node")
        self.node_params: SimNodeParams = self.params.get(SimNodeParams)
        sim_params: SimParams = self.params.get(SimParams)
        self.sim = Simulator(self.plant_from_params(), sim_params)
        self.names = sim_params.joint_names
        self.done = Future()
        self.steady = RclClock(clock_type=ClockType.STEADY_TIME)
        self.pubs = {
            m.TOPIC_CLOCK: self.create_publisher(Clock, m.TOPIC_CLOCK, m.QOS),
            m.TOPIC_JOINT_STATES: self.create_publisher(JointState, m.TOPIC_JOINT_STATES, m.QOS),
            m.TOPIC_WRENCH: self.create_publisher(WrenchStamped, m.TOPIC_WRENCH, m.QOS),
            m.TOPIC_EE_POSE: self.create_publisher(PoseStamped, m.TOPIC_EE_POSE, m.QOS),
        }
        self.command_sub = self.create_subscription(JointState, m.TOPIC_COMMAND, self.on_command, m.QOS)
        self.latest: tuple[int, np.ndarray] | None = None  # realtime: (stamp, tau) of the newest command
        self.published_at = 0.0  # monotonic s of the last state publish (lockstep resend)
        self.resent = 0
        self.misses = 0
        self.ages_ns: list[int] = []
        self.last_tick_ns: int | None = None
        self.running = False
        self.ready_since: float | None = None
        self.waiting_since = time.monotonic()
        self.wait_timer = self.create_timer(0.02, self.wait_for_graph, clock=self.steady)
        self.get_logger().info(
            f"{self.node_params.mode} run of {sim_params.duration} s at dt = {sim_params.dt} s; waiting for the graph"
        )

    def plant_from_params(self) -> Plant:
        p = self.params
        return Plant(p.get(ArmParams), p.get(ContactParams), p.get(DisturbanceParams))

    # --- start-up -----------------------------------------------------------------------------
    def missing_endpoints(self) -> list[str]:
        """What the graph still lacks before the first step, in words."""
        extra = self.node_params.extra_subscribers
        missing = []
        for topic, need in CONTROLLER_SUBSCRIBERS.items():
            need += extra
            have = self.pubs[topic].get_subscription_count() if topic in self.pubs else self.count_subscribers(topic)
            if have < need:
                missing.append(f"{topic}: {have}/{need} subscribers")
        for topic in (m.TOPIC_TAU_P, m.TOPIC_TAU_F, m.TOPIC_COMMAND):
            if self.count_publishers(topic) < 1:
                missing.append(f"{topic}: no publisher")
        if self.command_sub.get_publisher_count() < 1:
            missing.append(f"{m.TOPIC_COMMAND}: not matched")
        return missing

    def wait_for_graph(self) -> None:
        missing = self.missing_endpoints()
        now = time.monotonic()
        if missing:
            self.ready_since = None
            if now - self.waiting_since > self.node_params.start_timeout:
                self.get_logger().error("the graph did not connect: " + "; ".join(missing))
                self.wait_timer.cancel()
                self.done.set_result(1)
            return
        if self.ready_since is None:
            self.ready_since = now
            return
        if now - self.ready_since < SETTLE_S:
            return
        self.wait_timer.cancel()
        self.get_logger().info("graph connected; starting")
        self.running = True
        self.publish_state()
        if self.node_params.mode == "lockstep":
            self.create_timer(0.05, self.resend_if_stalled, clock=self.steady)
        else:
            self.create_timer(self.sim.sim.dt, self.tick, clock=self.steady)

    # --- stepping -----------------------------------------------------------------------------
    def publish_state(self) -> None:
        s = self.sim.measure()
        self.pubs[m.TOPIC_CLOCK].publish(m.clock(s.t_ns))
        self.pubs[m.TOPIC_JOINT_STATES].publish(m.joint_state(s.t_ns, self.names, s.q, s.dq, s.tau))
        self.pubs[m.TOPIC_WRENCH].publish(m.wrench(s.t_ns, s.f))
        self.pubs[m.TOPIC_EE_POSE].publish(m.ee_pose(s.t_ns, s.r, s.q))
        self.published_at = time.monotonic()

    def advance(self, tau: np.ndarray) -> None:
        """Integrate the current step under tau, then publish the next state or finish."""
        if self.params.take_pending() is not None:
            self.sim.plant = self.plant_from_params()
        try:
            self.sim.advance(tau)
        except PlantDiverged as exc:
            self.get_logger().error(f"stopping the run: {exc}")
            self.done.set_result(1)
            return
        if self.sim.k >= self.sim.sim.steps:
            self.finish()
        else:
            self.publish_state()

    def on_command(self, msg: JointState) -> None:
        if self.done.done():
            return
        t_ns = m.stamp_ns(msg)
        tau = m.effort(msg)
        if tau.shape != (2,) or not np.all(np.isfinite(tau)):
            self.get_logger().warn(f"ignoring a command that is not two finite torques: {list(msg.effort)}", throttle_duration_sec=1.0)
            return
        if self.node_params.mode == "realtime":
            self.latest = (t_ns, tau)
        elif self.running and t_ns == self.sim.t_ns:
            self.advance(tau)

    def resend_if_stalled(self) -> None:
        if self.done.done() or time.monotonic() - self.published_at < self.params.get(SimNodeParams).resend_period:
            return
        self.resent += 1
        self.get_logger().warn(f"no command for step {self.sim.k} (t = {self.sim.t_ns} ns); publishing its state again")
        self.publish_state()

    def tick(self) -> None:
        if self.done.done():
            return
        now = self.steady.now().nanoseconds
        if self.last_tick_ns is not None and now - self.last_tick_ns > 1.5 * self.sim.dt_ns:
            self.misses += 1
        self.last_tick_ns = now
        if self.latest is None:
            tau = np.zeros(2)
        else:
            self.ages_ns.append(self.sim.t_ns - self.latest[0])
            tau = self.latest[1]
        self.advance(tau)

    def finish(self) -> None:
        log = self.get_logger()
        log.info(f"run complete: {self.sim.k} steps, t = {self.sim.t_ns / 1e9:.3f} s")
        if self.resent:
            log.warn(f"{self.resent} state(s) were published again after a stalled command")
        if self.node_params.mode == "realtime":
            ages = np.array(self.ages_ns or [0]) / 1e6
            log.info(
                f"deadline misses: {self.misses} of {self.sim.k} periods; command age p50 {np.percentile(ages, 50):.3f} ms, "
                f"p99 {np.percentile(ages, 99):.3f} ms, max {ages.max():.3f} ms"
            )
        if self.node_params.stop_at_end:
            self.done.set_result(0)


def main(args=None) -> int:
    return run_node(SimNode, args)


if __name__ == "__main__":
    sys.exit(main())
