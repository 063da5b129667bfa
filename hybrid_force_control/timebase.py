"""Time as integer nanoseconds, the way ROS stamps carry it, its one conversion to seconds, and
how the loop's time is paced."""
from __future__ import annotations

import os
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
    thread_priority: int = param(50, "SCHED_FIFO priority (1-99) of every thread of the node's process, as ros2_control's "
                                 "controller_manager sets its own (also 50 by default); 0 keeps the default scheduler. Needs CAP_SYS_NICE "
                                 "or an rtprio limit (README '`ros2 run` and the nodes')", 0, 99, read_only=True)


# Real time runs Fast DDS on UDP only: its shared-memory transport checks a port's listeners
# when it opens one and can sleep a third of its health-check timeout (333 ms by default) doing
# so, holding locks that publish() and take() need in every process of the graph (Fast DDS issue
# 6535; README "Real-time mode"). hfc run sets this for the processes it starts, unless the
# variable is set already.
REALTIME_ENVIRONMENT = {"FASTDDS_BUILTIN_TRANSPORTS": "UDPv4"}
SHM_FREE_TRANSPORTS = ("UDPv4", "UDPv6")


def missed_periods(interval_ns: int, dt_ns: int) -> int:
    """Deadlines a timer of period dt missed in one interval between two of its calls: none
    within 1.5 dt; else the periods the interval spans less the one the call ran in. A call 0.6 dt
    late misses one deadline; a stall of 333 periods misses 332, because the timer does not run
    the calls it skipped."""
    return round(interval_ns / dt_ns) - 1 if interval_ns > 1.5 * dt_ns else 0


def deadline_misses(intervals_ns, dt_ns: int) -> tuple[int, int]:
    """(missed deadlines, periods) of a timer of period dt from the intervals between its calls:
    missed_periods of each interval, and the periods from its first call to its last, the
    skipped ones included; never fewer than the calls (a late first call shortens the span)."""
    misses = sum(missed_periods(i, dt_ns) for i in intervals_ns)
    return misses, max(len(intervals_ns) + 1, round(sum(intervals_ns) / dt_ns) + 1)


def realtime(node) -> bool:
    """Whether `node`, a node of the loop (its `params` declare PacingParams), runs in real time."""
    return node.params.get(PacingParams).mode == "realtime"


def set_fifo(priority: int) -> int:
    """Put every thread of this process under SCHED_FIFO at priority; how many there were.

    OSError (PermissionError without CAP_SYS_NICE or an rtprio limit) if the scheduler refuses.
    Threads started later inherit the policy of the thread that starts them.
    """
    param = os.sched_param(priority)
    count = 0
    for tid in os.listdir("/proc/self/task"):
        try:
            os.sched_setscheduler(int(tid), os.SCHED_FIFO, param)
        except ProcessLookupError:  # a thread that ended since the listing
            continue
        count += 1
    return count


def setup_pacing(node) -> None:
    """Run node's process under SCHED_FIFO at its thread_priority (PacingParams) in either mode,
    and in real time check its Fast DDS transports (REALTIME_ENVIRONMENT).

    Under the default scheduler a woken node waits for whatever else holds a core: in real time
    the sim's timer came late in 3-5 % of 1 kHz periods with the 2 cores shared by five
    processes, and in lockstep each hop of a step waited too (README "Real-time mode",
    "Performance").
    """
    rt = realtime(node)
    if rt:
        check_transports(node)
    take_priority(node, node.params.get(PacingParams).thread_priority, "real time" if rt else "lockstep", warn=rt)


def take_priority(node, priority: int, label: str, warn: bool = False) -> None:
    """Every thread of node's process under SCHED_FIFO at priority; 0 keeps the scheduler. The
    log says what it got, or why not: a warning if warn, else a line of information."""
    if priority == 0:
        return
    try:
        threads = set_fifo(priority)
    except OSError as exc:
        (node.get_logger().warn if warn else node.get_logger().info)(
            f"{label}: cannot set SCHED_FIFO priority {priority} ({exc}); the process keeps the default scheduler "
            "(README '`ros2 run` and the nodes')")
        return
    node.get_logger().info(f"{label}: SCHED_FIFO priority {priority} for the {threads} threads of this process")


def check_transports(node) -> None:
    """Log the Fast DDS transports of node's process; a warning if shared memory may be among them."""
    value = os.environ.get("FASTDDS_BUILTIN_TRANSPORTS", "")
    if value.split("?")[0] in SHM_FREE_TRANSPORTS:
        node.get_logger().info(f"real time: Fast DDS transports FASTDDS_BUILTIN_TRANSPORTS={value}")
        return
    node.get_logger().warn(f"real time: Fast DDS may use shared memory (FASTDDS_BUILTIN_TRANSPORTS={value or 'unset'}), whose port "
                           "health check can hold a publish for 333 ms (Fast DDS issue 6535); across processes set "
                           "FASTDDS_BUILTIN_TRANSPORTS=UDPv4 for every node, as hfc run does (README 'Real-time mode')")
