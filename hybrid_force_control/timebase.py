"""Time as integer nanoseconds, the way ROS stamps carry it, its one conversion to seconds, and
how the loop's time is paced."""
from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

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


# Real time keeps Fast DDS off shared memory: its shared-memory transport checks a port's
# listeners when it opens one and can sleep a third of its health-check timeout (333 ms by
# default) doing so, holding locks that publish() and take() need in every process of the graph
# (Fast DDS issue 6535; README "Real-time mode"). FASTDDS_BUILTIN_TRANSPORTS=UDPv4 does that,
# except under ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST (or the older ROS_LOCALHOST_ONLY=1):
# rmw_fastrtps (8.4.3) then sets the transports itself, shared memory and UDP on 127.0.0.1,
# whatever that variable or a profile says. There, real time leaves discovery to the middleware's
# own settings (SYSTEM_DEFAULT) and gives it UDP_LOCALHOST_PROFILE, the same reach without shared
# memory. hfc run sets these for the processes it starts and for its own.
UDP_LOCALHOST_PROFILE = Path(__file__).with_name("fastdds_udp_localhost.xml")
NO_SHARED_MEMORY = "real time: Fast DDS without shared memory"  # check_transports's line when the process maps none


def localhost_only(env: Mapping[str, str]) -> bool:
    """Whether rmw_fastrtps sets its own transports, shared memory among them, under env."""
    return env.get("ROS_LOCALHOST_ONLY") == "1" or env.get("ROS_AUTOMATIC_DISCOVERY_RANGE") == "LOCALHOST"


def realtime_environment(env: Mapping[str, str]) -> dict[str, str]:
    """The variables that a real-time process started with env needs on top of it for Fast DDS
    without shared memory ({} where env names its own transports or profile)."""
    if localhost_only(env):
        if env.get("FASTRTPS_DEFAULT_PROFILES_FILE"):  # the user's own profile; check_transports says what it gives
            return {}
        unset_localhost_only = {"ROS_LOCALHOST_ONLY": ""} if env.get("ROS_LOCALHOST_ONLY") == "1" else {}  # rcl reads "" as not set
        return {**unset_localhost_only, "ROS_AUTOMATIC_DISCOVERY_RANGE": "SYSTEM_DEFAULT", "FASTRTPS_DEFAULT_PROFILES_FILE": str(UDP_LOCALHOST_PROFILE)}
    return {} if env.get("FASTDDS_BUILTIN_TRANSPORTS") else {"FASTDDS_BUILTIN_TRANSPORTS": "UDPv4"}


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
    and in real time check that Fast DDS runs without shared memory (realtime_environment).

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


def shared_memory_ports() -> list[str] | None:
    """The Fast DDS shared-memory ports that this process maps (/dev/shm/fastrtps_port*, one a
    participant listens on and one each it sends to), or None where /proc/self/maps is unreadable."""
    try:
        with open("/proc/self/maps", encoding="utf-8", errors="replace") as maps:
            return sorted({line.split()[-1] for line in maps if "/dev/shm/fastrtps_port" in line})
    except OSError:
        return None


def check_transports(node) -> None:
    """Log whether node's process runs Fast DDS with shared memory, as the segments it maps show
    (its participant exists once the node does); a warning if it does, or if it cannot tell."""
    ports = shared_memory_ports()
    if ports == []:
        node.get_logger().info(f"{NO_SHARED_MEMORY} (no /dev/shm/fastrtps_port* mapped)")
        return
    seen = f"this process maps {ports[0]}" if ports else "/proc/self/maps is unreadable, so this is not known"
    node.get_logger().warn(f"real time: Fast DDS may use shared memory ({seen}), whose port health check can hold a publish for 333 ms "
                           "(Fast DDS issue 6535); start every node of the graph without it, as hfc run --mode realtime does: "
                           "FASTDDS_BUILTIN_TRANSPORTS=UDPv4, or under ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST (which adds shared memory "
                           f"whatever that variable says) ROS_AUTOMATIC_DISCOVERY_RANGE=SYSTEM_DEFAULT FASTRTPS_DEFAULT_PROFILES_FILE={UDP_LOCALHOST_PROFILE} "
                           "(README 'Real-time mode')")
