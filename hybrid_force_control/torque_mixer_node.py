"""torque_mixer node: /position_controller/torque + /force_controller/torque -> /joint_torque_command.

Silent-controller policy: once one controller's torque for a stamp has waited partner_timeout
(wall time) for the other's, the other controller counts as silent; its last torque is held for
up to hold_steps steps, then its part is zero, until it answers again. While it is silent the
mixer no longer waits for it. Both are reported on /diagnostics as a fault.

Start-up: /joint_torque_command is advertised only once both torque subscriptions have matched
a publisher. The sim steps only after its command subscription has matched the mixer, so its
first state is never answered by a torque this node would miss (a volatile writer does not send
what it wrote before a reader matched it, and in lockstep a lost first torque stalls the run
until the sim's resend_period).
"""
from __future__ import annotations

import functools
import sys
import time
from typing import Any

from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from sensor_msgs.msg import JointState

from hybrid_force_control import intraprocess
from hybrid_force_control import messages as m
from hybrid_force_control.diagnostics import Diagnostics
from hybrid_force_control.guard import REPEAT, GuardParams, StampGuard
from hybrid_force_control.mixer import Mixer, MixerConfig
from hybrid_force_control.pairing import StampPairer
from hybrid_force_control.ros_params import NodeParameters, on_clock_reset, run_node, when_matched
from hybrid_force_control.timebase import ns_to_s, setup_pacing

INPUTS = (m.TOPIC_TAU_P, m.TOPIC_TAU_F)
SOURCES = ("position_controller", "force_controller")
CHECK_PERIOD_S = 0.005  # s, how often waiting torques are checked against partner_timeout


class TorqueMixerNode(Node):
    """Publishes tau = tau_p + tau_f, limited, for every stamp; covers for a silent controller."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("torque_mixer", **kwargs)  # kwargs: rclpy Node options, e.g. cli_args in a composed process
        self.params = NodeParameters(self, "torque_mixer", kwargs.get("cli_args"))
        self.names = self.params.get(MixerConfig).joint_names
        self.diag = Diagnostics(self)
        self.reset()
        self.pub = None  # advertised by advertise(), once both inputs have matched a publisher
        self.out_qos = m.output_qos(self)
        qos = m.input_qos(self)
        setup_pacing(self)
        self.subs = [m.subscribe(self, JointState, INPUTS[i], functools.partial(self.arrived, i), qos) for i in range(2)]
        self.match_timer = when_matched(self, lambda: all(sub.get_publisher_count() > 0 for sub in self.subs), self.advertise)
        self.create_timer(CHECK_PERIOD_S, self.cover_for_silent, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self._reset_handle = on_clock_reset(self, self.on_new_run)

    def advertise(self) -> None:
        """Create the command publisher."""
        self.match_timer.cancel()
        self.pub = intraprocess.create_publisher(self, JointState, m.TOPIC_COMMAND, self.out_qos)
        self.get_logger().info(f"both torque inputs matched; advertising {m.TOPIC_COMMAND}")

    def reset(self) -> None:
        period = m.seconds_to_ns(self.params.get(GuardParams).min_input_period)
        self.stamp_guards = [StampGuard(period), StampGuard(period)]
        self.inputs = StampPairer(2)  # 0: tau_p, 1: tau_f
        self.mixer = Mixer(self.params.get(MixerConfig))
        self.last: tuple[int, bytes] | None = None  # (stamp, command) sent last
        self.held = [(0.0, 0.0), (0.0, 0.0)]  # each controller's last torque
        self.silent_steps = [0, 0]
        self.waiting_since: dict[int, float] = {}  # stamp -> monotonic s when its first part came

    def on_new_run(self) -> None:
        self.get_logger().info("sim time went back: a new run; forgetting the last one")
        self.reset()

    def arrived(self, i: int, msg: m.JointStateData) -> None:
        reason = m.check_torque(msg, self.names, self.params.get(GuardParams))
        if reason:
            self.diag.reject(INPUTS[i], reason)
            return
        t_ns = m.stamp_ns(msg)
        verdict = self.stamp_guards[i].check(t_ns)
        if verdict == REPEAT:
            if i == 0 and self.last is not None and self.last[0] == t_ns:  # the sim asked again for this step
                self.pub.publish(self.last[1])
            return
        if verdict:
            self.diag.reject(INPUTS[i], verdict, f"stamp {t_ns} ns after {self.stamp_guards[i].last_ns} ns")
            return
        if self.inputs.is_old(t_ns):
            return  # already sent under the silent-controller policy
        self.waiting_since.setdefault(t_ns, time.monotonic())
        pair = self.inputs.offer(i, t_ns, msg)
        if pair is not None:
            self.send(t_ns, pair)

    def cover_for_silent(self) -> None:
        """Send the oldest waiting stamp without its missing part once it has waited partner_timeout."""
        t_ns = self.inputs.oldest_incomplete()
        if t_ns is None:
            return
        present = [t_ns in p for p in self.inputs.pending]
        known_silent = all(present[i] or self.silent_steps[i] > 0 for i in range(2))  # no point in waiting again
        if known_silent or time.monotonic() - self.waiting_since.get(t_ns, time.monotonic()) >= self.params.get(MixerConfig).partner_timeout:
            self.send(t_ns, self.inputs.take(t_ns))

    def send(self, t_ns: int, parts: list) -> None:
        if self.params.take_pending() is not None:
            self.mixer.config = self.params.get(MixerConfig)
        hold_steps = self.params.get(MixerConfig).hold_steps
        taus = []
        for i, msg in enumerate(parts):
            if msg is not None:
                self.held[i] = m.effort(msg)
                if self.silent_steps[i]:
                    self.diag.clear(SOURCES[i], f"{SOURCES[i]} answers again after {self.silent_steps[i]} step(s)")
                self.silent_steps[i] = 0
                taus.append(self.held[i])
                continue
            self.silent_steps[i] += 1
            holding = self.silent_steps[i] <= hold_steps
            self.diag.fault(SOURCES[i], f"{SOURCES[i]} is silent: " + ("holding its last torque" if holding else f"its part is zero after {hold_steps} held step(s)"))
            taus.append(self.held[i] if holding else (0.0, 0.0))
        for k in [k for k in self.waiting_since if k <= t_ns]:
            del self.waiting_since[k]
        out = m.torque(t_ns, self.names, self.mixer.step(ns_to_s(t_ns), taus[0], taus[1]))
        self.last = (t_ns, out)
        if self.pub is None:  # a torque came before the timer saw the match
            self.advertise()
        self.pub.publish(out)


def main(args=None) -> int:
    return run_node(TorqueMixerNode, args)


if __name__ == "__main__":
    sys.exit(main())
