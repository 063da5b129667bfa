"""Input checks for every subscribed topic: what a node refuses to compute with, and why.

A message is rejected, with a short reason that the node counts and reports on /diagnostics,
when it has
- non-finite values (NaN, Inf)                                        -> "non_finite"
- the wrong number of values                                           -> "wrong_length"
- joint names other than the configured ones, in the configured order -> "joint_names"
- a value beyond the absurd-magnitude limits                           -> "magnitude"
- a stamp at or before the last accepted one (stale, out of order)     -> "stale_stamp"
- a stamp closer to the last accepted one than min_period              -> "too_frequent"
A stamp equal to the last accepted one is a repeat, not an error: lockstep republishes a state
whose command was lost, and the node answers it from its cache.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

from hybrid_force_control.params import param

REPEAT = "repeat"


@dataclass(frozen=True)
class GuardParams:
    """Limits beyond which an input is absurd, and the fastest plausible input rate.

    The sim applies its joint limits to its own state as well: a step that would take the arm
    beyond them ends the run (sim_node.simulator.Simulator.advance).
    """

    max_joint_position: float = param(20.0, "largest plausible |q|, rad", 0.0, 1e6)
    max_joint_velocity: float = param(100.0, "largest plausible |dq|, rad/s", 0.0, 1e6)
    max_joint_torque: float = param(1e5, "largest plausible |tau| on an input, N m", 0.0, 1e9)
    max_force: float = param(1e4, "largest plausible wrench force component, N", 0.0, 1e9)
    min_input_period: float = param(0.0005, "stamps closer than this to the last accepted one are refused, s", 0.0, 10.0)


class StampGuard:
    """Stamps must advance by at least min_period; equal to the last is a repeat."""

    def __init__(self, min_period_ns: int) -> None:
        self.min_period_ns = min_period_ns
        self.last_ns: int | None = None

    def check(self, t_ns: int) -> str | None:
        """None to accept (and remember) t_ns, REPEAT for the last stamp again, or a rejection reason."""
        if self.last_ns is not None:
            if t_ns == self.last_ns:
                return REPEAT
            if t_ns < self.last_ns:
                return "stale_stamp"
            if t_ns - self.last_ns < self.min_period_ns:
                return "too_frequent"
        self.last_ns = t_ns
        return None

    def reset(self) -> None:
        self.last_ns = None


def check_values(values: Sequence[float], length: int, limit: float) -> str | None:
    """Reason to reject a value array, or None."""
    if len(values) != length:
        return "wrong_length"
    if not all(map(math.isfinite, values)):  # map over builtins: no generator frame per message
        return "non_finite"
    if values and max(map(abs, values)) > limit:
        return "magnitude"
    return None


def check_joint_message(names: Sequence[str], expected: Sequence[str], arrays: Sequence[tuple[Sequence[float], float]]) -> str | None:
    """Reason to reject a joint message (names, then each (values, limit) array), or None."""
    if list(names) != list(expected):
        return "joint_names"
    for values, limit in arrays:
        reason = check_values(values, len(expected), limit)
        if reason:
            return reason
    return None
