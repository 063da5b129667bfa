"""sim_node: integrates the plant and owns time.

Publishes /clock, /joint_states, /ft_sensor/wrench and /ee_pose for step k and applies the
torque received on /joint_torque_command.
- lockstep (default): step k is integrated only when the command stamped t_k arrives, so the
  run does not depend on CPU load and reproduces the offline engine bit for bit. A state
  whose command does not come within resend_period is published again; after
  lockstep_timeout the step runs under the safe torque, and the log names the silent node.
- realtime: a wall-clock timer steps the plant every dt under the latest command (zero-order
  hold), counting deadline misses (timebase.deadline_misses: a stall counts every period it
  skipped) and the age of the newest command. A command is as old as
  the state it answers (the sim's time less its stamp, not the time since it arrived): one
  older than command_timeout is replaced by the safe torque (the watchdog) until fresher
  commands come, so a burst of late answers after a stall is not applied as if it were new.
No step runs before the graph is connected (every subscription matched). Commands that fail
the input checks (hybrid_force_control.guard) are rejected and counted on /diagnostics.
"""
from __future__ import annotations

import sys
import time
from typing import Any

import numpy as np
import rclpy
from geometry_msgs.msg import PoseStamped, WrenchStamped
from rclpy.clock import Clock as RclClock
from rclpy.clock import ClockType
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.task import Future
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

from hybrid_force_control import intraprocess
from hybrid_force_control import messages as m
from hybrid_force_control.arm import ArmParams
from hybrid_force_control.diagnostics import Diagnostics
from hybrid_force_control.guard import GuardParams
from hybrid_force_control.ros_params import ACK_TIMEOUT_S, NodeParameters, log_acknowledgements, run_node, take_waiting
from hybrid_force_control.timebase import PacingParams, deadline_misses, setup_pacing
from sim_node.plant import ContactParams, DisturbanceParams, Plant
from sim_node.simulator import PlantDiverged, SimNodeParams, SimParams, Simulator, safe_torque

# Subscribers each topic needs from the controllers, the mixer and the sim before the first step.
CONTROLLER_SUBSCRIBERS = {
    m.TOPIC_JOINT_STATES: 2,
    m.TOPIC_WRENCH: 1,
    m.TOPIC_EE_POSE: 0,
    m.TOPIC_CLOCK: 0,
    m.TOPIC_TAU_P: 2,  # the mixer and the sim's watchdog
    m.TOPIC_TAU_F: 2,
    m.TOPIC_FORCE_STATE: 0,
    m.TOPIC_COMMAND: 1,  # the sim's own subscription
}
SETTLE_S = 0.3  # s, after the graph reports every endpoint, for the last matches to complete
WATCHDOG = "watchdog"

WATCH_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE)  # the newest torque only
ACK_POLL_S = 0.01  # s, how often the sim checks for its subscribers' acknowledgements (ros_params.ACKED)


class SimNode(Node):
    def __init__(self, **kwargs: Any) -> None:
        super().__init__("sim_node", **kwargs)  # kwargs: rclpy Node options, e.g. cli_args in a composed process
        self.params = NodeParameters(self, "sim_node", kwargs.get("cli_args"))
        self.node_params: SimNodeParams = self.params.get(SimNodeParams)
        self.mode = self.params.get(PacingParams).mode  # read-only
        sim_params: SimParams = self.params.get(SimParams)
        self.sim = Simulator(self.plant_from_params(), sim_params, limits=self.params.get(GuardParams))
        self.names = sim_params.joint_names
        self.done = Future()
        self.steady = RclClock(clock_type=ClockType.STEADY_TIME)
        self.diag = Diagnostics(self)
        out = m.output_qos(self)
        self.pubs = {
            m.TOPIC_CLOCK: self.create_publisher(Clock, m.TOPIC_CLOCK, out),
            m.TOPIC_JOINT_STATES: intraprocess.create_publisher(self, JointState, m.TOPIC_JOINT_STATES, out),
            m.TOPIC_WRENCH: intraprocess.create_publisher(self, WrenchStamped, m.TOPIC_WRENCH, out),
            m.TOPIC_EE_POSE: intraprocess.create_publisher(self, PoseStamped, m.TOPIC_EE_POSE, out),
        }
        self.command_sub = m.subscribe(self, JointState, m.TOPIC_COMMAND, self.on_command, m.input_qos(self))
        setup_pacing(self)
        # The watchdog watches the controllers' torques too, to say who is silent. Their
        # subscriptions belong to a node of their own, /sim_node/watchdog, that no executor spins:
        # the middleware keeps the newest torque of each (depth 1), and silent_node() takes it
        # only when a command is missing, instead of two wake-ups and callbacks every step. In
        # composed mode the torques come within the process (intraprocess): each is one call here.
        self.answered: dict[str, int] = {"position_controller": -1, "force_controller": -1}
        self.watch = rclpy.create_node("watchdog", namespace="/sim_node", context=self.context, start_parameter_services=False)
        for topic, who in ((m.TOPIC_TAU_P, "position_controller"), (m.TOPIC_TAU_F, "force_controller")):
            intraprocess.create_subscription(self.watch, JointState, topic,
                                             lambda data, who=who: self.answered.__setitem__(who, m.cdr_stamp_ns(data)), WATCH_QOS)
        self.latest: tuple[int, np.ndarray] | None = None  # realtime: (stamp, tau) of the newest command
        self.published_at = 0.0  # monotonic s of the last state publication (lockstep)
        self.step_published_at = 0.0  # monotonic s of the current step's first publication
        self.resent = 0
        self.safe_steps = 0
        self.ages_ns: list[int] = []
        self.intervals_ns: list[int] = []  # realtime: steady ns between each two timer calls
        self.first_state_at: float | None = None  # monotonic s of the first published state
        self.last_tick_ns: int | None = None
        self.running = False
        self.ready_since: float | None = None
        self.waiting_since = time.monotonic()
        self.wait_timer = self.create_timer(0.02, self.wait_for_graph, clock=self.steady)
        self.get_logger().info(
            f"{self.mode} run of {sim_params.duration} s at dt = {sim_params.dt} s; waiting for the graph"
        )

    def destroy_node(self) -> None:
        self.watch.destroy_node()
        super().destroy_node()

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
        if self.mode == "lockstep":
            self.create_timer(0.05, self.lockstep_watchdog, clock=self.steady)
        else:
            self.create_timer(self.sim.sim.dt, self.tick, clock=self.steady)

    # --- stepping -----------------------------------------------------------------------------
    def publish_state(self, again: bool = False) -> None:
        """Publish the current step's state; again=True for a repeat of the same step."""
        if self.first_state_at is None:
            self.first_state_at = time.monotonic()
        s = self.sim.measure()
        if self.sim.sim.clock_at(self.sim.k):
            self.pubs[m.TOPIC_CLOCK].publish(m.clock(s.t_ns))
        self.pubs[m.TOPIC_JOINT_STATES].publish(m.joint_state(s.t_ns, self.names, s.q, s.dq, s.tau))
        self.pubs[m.TOPIC_WRENCH].publish(m.wrench(s.t_ns, s.f))
        self.pubs[m.TOPIC_EE_POSE].publish(m.ee_pose(s.t_ns, s.r, s.q))
        self.published_at = time.monotonic()
        if not again:
            self.step_published_at = self.published_at

    def advance(self, tau: np.ndarray) -> None:
        """Integrate the current step under tau, then publish the next state or finish."""
        if self.params.take_pending() is not None:
            self.node_params = self.params.get(SimNodeParams)
            self.sim.sim = self.params.get(SimParams)  # only torque_limit can change: the rest is read-only
            self.sim.plant = self.plant_from_params()
            self.sim.limits = self.params.get(GuardParams)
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

    def silent_node(self) -> str:
        """Which node the missing command waits for, judged from the torques seen for this step."""
        take_waiting(self.watch)
        t = self.latest[0] if self.mode == "realtime" and self.latest else self.sim.t_ns
        silent = [who for who, stamp in self.answered.items() if stamp < t]
        return " and ".join(silent) if silent else "torque_mixer"

    def on_command(self, msg: m.JointStateData) -> None:
        if self.done.done() or not self.running:
            return
        reason = m.check_torque(msg, self.names, self.params.get(GuardParams))
        t_ns = m.stamp_ns(msg)
        if not reason and self.mode == "realtime":
            if self.latest and t_ns == self.latest[0]:
                return  # a repeat of the newest command
            min_period = m.seconds_to_ns(self.params.get(GuardParams).min_input_period)
            if self.latest and t_ns < self.latest[0]:
                reason = "stale_stamp"
            elif self.latest and t_ns - self.latest[0] < min_period:
                reason = "too_frequent"
            elif t_ns > self.sim.t_ns:
                reason = "future_stamp"
        elif not reason:
            if self.sim.k > 0 and t_ns == self.sim.t_ns - self.sim.dt_ns:
                return  # a repeat of the command just applied (its state was published again)
            reason = "stale_stamp" if t_ns < self.sim.t_ns else ("future_stamp" if t_ns > self.sim.t_ns else None)
        if reason:
            self.diag.reject(m.TOPIC_COMMAND, reason, f"stamp {t_ns} ns at step {self.sim.t_ns} ns")
            return
        tau = m.effort(msg)
        if self.mode == "realtime":
            self.latest = (t_ns, tau)
            return
        self.diag.clear(WATCHDOG, f"commands are back at t = {t_ns / 1e9:.3f} s")
        self.advance(tau)

    def lockstep_watchdog(self) -> None:
        if self.done.done() or not self.running:
            return
        now = time.monotonic()
        if now - self.step_published_at >= self.node_params.lockstep_timeout:
            self.safe_steps += 1
            self.diag.fault(WATCHDOG, f"no valid command for t = {self.sim.t_ns / 1e9:.3f} s within {self.node_params.lockstep_timeout} s "
                            f"({self.silent_node()} silent): stepping under the safe torque ({self.node_params.safe_torque})")
            self.advance(safe_torque(self.node_params, self.sim.dq))
        elif now - self.published_at >= self.node_params.resend_period:
            self.resent += 1
            self.get_logger().warn(f"no command for step {self.sim.k} (t = {self.sim.t_ns} ns); publishing its state again")
            self.publish_state(again=True)

    def tick(self) -> None:
        if self.done.done() or not self.running:
            return
        now = self.steady.now().nanoseconds
        if self.last_tick_ns is not None:
            self.intervals_ns.append(now - self.last_tick_ns)
        self.last_tick_ns = now
        if self.latest is None:
            tau = (0.0, 0.0)  # before the first command
        else:
            age_ns = self.sim.t_ns - self.latest[0]
            self.ages_ns.append(age_ns)
            if age_ns <= m.seconds_to_ns(self.node_params.command_timeout):
                self.diag.clear(WATCHDOG, f"commands are back at t = {self.sim.t_ns / 1e9:.3f} s")
                tau = self.latest[1]
            else:
                self.safe_steps += 1
                self.diag.fault(WATCHDOG, f"the newest command answers t = {self.latest[0] / 1e9:.3f} s, older than command_timeout = "
                                f"{self.node_params.command_timeout} s ({self.silent_node()} silent): applying the safe torque ({self.node_params.safe_torque})")
                tau = safe_torque(self.node_params, self.sim.dq)
        self.advance(tau)

    def finish(self) -> None:
        self.running = False  # the run is over: no more steps, resends or watchdog steps
        log = self.get_logger()
        wall = time.monotonic() - self.first_state_at if self.first_state_at is not None else 0.0
        rate = f", {self.sim.k / wall:.0f} steps/s" if wall > 0.0 else ""
        log.info(f"run complete: {self.sim.k} steps, t = {self.sim.t_ns / 1e9:.3f} s, in {wall:.3f} s wall{rate}")
        if self.resent:
            log.warn(f"{self.resent} state(s) were published again after a stalled command")
        if self.safe_steps:
            log.warn(f"{self.safe_steps} step(s) ran under the safe torque")
        if self.diag.total_rejected:
            log.warn(f"{self.diag.total_rejected} command(s) rejected")
        if self.mode == "realtime":
            ages = np.array(self.ages_ns or [0]) / 1e6
            jitter = np.abs(np.array(self.intervals_ns or [self.sim.dt_ns]) - self.sim.dt_ns) / 1e6
            misses, periods = deadline_misses(self.intervals_ns, self.sim.dt_ns) if self.last_tick_ns is not None else (0, 0)
            log.info(
                f"deadline misses: {misses} of {periods} periods; command age p50 {np.percentile(ages, 50):.3f} ms, "
                f"p99 {np.percentile(ages, 99):.3f} ms, max {ages.max():.3f} ms; cycle jitter p50 {np.percentile(jitter, 50):.3f} ms, "
                f"p99 {np.percentile(jitter, 99):.3f} ms, max {jitter.max():.3f} ms"
            )
        self.diag.values.update(steps=str(self.sim.k), resent=str(self.resent), safe_steps=str(self.safe_steps))
        self.diag.publish()
        # Exiting drops whatever DDS has not delivered yet: let every reader (the recorder's too,
        # which may lag behind a fast graph) acknowledge the last states first. Polled from a
        # timer, so that readers in this process (composed mode) keep being served. A sim that
        # stays up (stop_at_end false) logs the same outcome, for whoever stops the recorder: a
        # reader that missed a sample of a low-rate topic such as /clock gets it again only at the
        # writer's next heartbeat (Fast DDS: every 3 s), and holds the samples after it until then.
        deadline = time.monotonic() + ACK_TIMEOUT_S

        def when_acked() -> None:
            pending = [pub.topic_name for pub in self.pubs.values() if not pub.wait_for_all_acked(Duration(seconds=0))]
            if pending and time.monotonic() < deadline:
                return
            log_acknowledgements(log, pending)
            self.ack_timer.cancel()
            if self.node_params.stop_at_end and not self.done.done():
                self.done.set_result(0)

        self.ack_timer = self.create_timer(ACK_POLL_S, when_acked, clock=self.steady)


def main(args=None) -> int:
    return run_node(SimNode, args)


if __name__ == "__main__":
    sys.exit(main())
