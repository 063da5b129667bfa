"""Time as integer nanoseconds, the way ROS stamps carry it, its one conversion to seconds, and
how the loop's time is paced."""
from __future__ import annotations

from dataclasses import dataclass

from hybrid_force_control.params import param


def ns_to_s(t_ns: int) -> float:
    """Seconds from integer nanoseconds; every node and the offline engine convert stamps with this."""
    return t_ns / 1e9


def stamp_to_ns(sec: int, nanosec: int) -> int:
    """Integer nanoseconds from a builtin_interfaces/Time's fields."""
    return sec * 1_000_000_000 + nanosec


@dataclass(frozen=True)
class PacingParams:
    """How the loop is paced. Every node of the control loop declares it (`hfc run --mode` sets it
    for all of them; by hand, put it in the file's `/**` block)."""

    mode: str = param("lockstep", "lockstep: the sim steps once the command for the step arrives, and every node takes each input message in order; "
                      "realtime: the sim steps on a wall-clock timer under the latest command, and every node takes the newest message of an input only",
                      choices=("lockstep", "realtime"), read_only=True)
