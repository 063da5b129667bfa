"""Torque mixer: the hybrid command tau = tau_p + tau_f that (2.1) applies at the joints, made safe.

    tau = sat(tau_prev + clip(tau_p + tau_f - tau_prev, -r dt, r dt), -tau_max, tau_max)

with the per-joint saturation tau_max and the optional rate limit r (0: off), dt being the
time since the last command.
"""
from __future__ import annotations

from dataclasses import dataclass

from hybrid_force_control.lanes import SCALAR, Ops, clip
from hybrid_force_control.params import param


@dataclass(frozen=True)
class MixerConfig:
    """The mixer's parameters."""

    joint_names: tuple = param(("joint1", "joint2"), "names of the two joints, base first", read_only=True)
    torque_limit: tuple = param((2000.0, 2000.0), "per-joint saturation of the command, N m (the paper runs peak near 1 kN m)", 0.0, 1e7)
    torque_rate_limit: float = param(0.0, "largest change of the command per second, N m/s; 0 turns the limit off", 0.0, 1e9)
    partner_timeout: float = param(1.0, "wall time to wait for one controller's torque once the other's has come, s; long, so that lockstep results never depend on load (lower it for real time)", 0.001, 60.0)
    hold_steps: int = param(10, "steps a silent controller's last torque is held before its part is zeroed", 0, 10**6)


class Mixer:
    """Sums the two torques and applies the limits; remembers the last command for the rate limit."""

    def __init__(self, config: MixerConfig, ops: Ops = SCALAR) -> None:
        self.config = config
        self.ops = ops
        self.tau_prev: tuple | None = None
        self.t_prev: float | None = None

    def step(self, t: float, tau_p: tuple, tau_f: tuple) -> tuple:
        """tau = (tau1, tau2), N m, for time t (s)."""
        ops = self.ops
        tau1, tau2 = tau_p[0] + tau_f[0], tau_p[1] + tau_f[1]
        rate = self.config.torque_rate_limit
        if rate > 0.0 and self.tau_prev is not None and t > self.t_prev:
            step = rate * (t - self.t_prev)
            prev1, prev2 = self.tau_prev
            tau1, tau2 = prev1 + clip(ops, tau1 - prev1, -step, step), prev2 + clip(ops, tau2 - prev2, -step, step)
        lim1, lim2 = self.config.torque_limit
        tau = (clip(ops, tau1, -lim1, lim1), clip(ops, tau2, -lim2, lim2))
        self.tau_prev, self.t_prev = tau, t
        return tau
