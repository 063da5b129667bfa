"""timebase.setup_pacing: a loop node's process under SCHED_FIFO in either pacing mode, and its
transports checked in real time and only then; timebase.missed_periods and deadline_misses, how the sim and the
benchmark's sleep loop count their late periods.

Each case runs in a child process, so that this test process keeps its scheduler.
"""
from __future__ import annotations

import json
import os
import re
import subprocess
import sys

import pytest

from hybrid_force_control.timebase import NO_SHARED_MEMORY, UDP_LOCALHOST_PROFILE, deadline_misses, missed_periods, realtime_environment

CHILD = r"""
import json, os, resource, sys, threading
from types import SimpleNamespace
from hybrid_force_control.timebase import PacingParams, setup_pacing

mode, priority, drop, participant = sys.argv[1], int(sys.argv[2]), sys.argv[3] == "drop", sys.argv[4] == "participant"
if participant:  # a real node, so that the process has the middleware's participant and its transports
    import rclpy
    rclpy.init()
    real = rclpy.create_node("realtime_setup_probe")
if drop:  # an unprivileged user without an rtprio limit (everything is imported before: it may not read the interpreter's files)
    resource.setrlimit(resource.RLIMIT_RTPRIO, (0, 0))
    os.setgid(65534)
    os.setuid(65534)
logged = []
logger = SimpleNamespace(info=lambda text: logged.append(("info", text)), warn=lambda text: logged.append(("warn", text)))
node = SimpleNamespace(params=SimpleNamespace(get=lambda cls: PacingParams(mode=mode, thread_priority=priority)), get_logger=lambda: logger)
started = threading.Event()
worker = threading.Thread(target=started.wait, daemon=True)  # a thread that exists before the call, as the middleware's do
worker.start()
setup_pacing(node)
threads = [(os.sched_getscheduler(int(t)), os.sched_getparam(int(t)).sched_priority) for t in os.listdir("/proc/self/task")]
started.set()
if participant:
    real.destroy_node()
    rclpy.shutdown()
print(json.dumps({"logged": logged, "threads": threads}))
"""

NO_SHM = ["info", f"{NO_SHARED_MEMORY} (no /dev/shm/fastrtps_port* mapped)"]  # a process without a participant maps none either


def child(mode: str, priority: int, drop: bool = False, env: dict[str, str | None] | None = None) -> dict:
    """CHILD's logged lines and threads; with env (the variables to set on top of this process's,
    or with None to unset), it creates a node first, under env."""
    participant = env is not None
    environment = {**os.environ, **(env or {})}
    r = subprocess.run([sys.executable, "-c", CHILD, mode, str(priority), "drop" if drop else "keep", "participant" if participant else "none"],
                       capture_output=True, text=True, timeout=60, env={k: v for k, v in environment.items() if v is not None})
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout)


@pytest.mark.parametrize("mode, prefix, transports", [("realtime", "real time", [NO_SHM]), ("lockstep", "lockstep", [])])
def test_either_mode_puts_every_thread_under_fifo_or_says_why_not(mode, prefix, transports):
    out = child(mode, 7)
    assert len(out["logged"]) == len(transports) + 1 and out["logged"][:-1] == transports
    level, text = out["logged"][-1]
    if level == "info" and "cannot" not in text:  # the machine allows it (root, CAP_SYS_NICE or an rtprio limit)
        assert text == f"{prefix}: SCHED_FIFO priority 7 for the {len(out['threads'])} threads of this process"
        assert len(out["threads"]) >= 2 and all(t == [os.SCHED_FIFO, 7] for t in out["threads"])
    else:
        assert text.startswith(f"{prefix}: cannot set SCHED_FIFO priority 7 (") and "default scheduler" in text
        assert all(t[0] == os.SCHED_OTHER for t in out["threads"])


@pytest.mark.parametrize("mode, logged", [("lockstep", []), ("realtime", [NO_SHM])])
def test_priority_zero_keeps_the_scheduler(mode, logged):
    out = child(mode, 0)
    assert out["logged"] == logged and all(t[0] == os.SCHED_OTHER for t in out["threads"])


# The discovery settings of the cases; None unsets a variable of this process's environment.
LOCALHOST = {"ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST", "ROS_LOCALHOST_ONLY": None, "FASTRTPS_DEFAULT_PROFILES_FILE": None, "FASTDDS_BUILTIN_TRANSPORTS": None}
SUBNET = {**LOCALHOST, "ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET"}
LOCALHOST_ONLY = {**LOCALHOST, "ROS_AUTOMATIC_DISCOVERY_RANGE": None, "ROS_LOCALHOST_ONLY": "1"}  # the older variable


@pytest.mark.parametrize("base", [LOCALHOST, SUBNET, LOCALHOST_ONLY])
def test_hfc_runs_real_time_without_shared_memory_whatever_the_discovery_range(base):
    """The variables hfc run gives a real-time process (realtime_environment) leave its participant
    without a shared-memory port, and the node says so."""
    env = {**base, **realtime_environment({k: v for k, v in base.items() if v is not None})}
    assert child("realtime", 0, env=env)["logged"] == [NO_SHM]


@pytest.mark.parametrize("env", [
    {**LOCALHOST, "FASTDDS_BUILTIN_TRANSPORTS": "UDPv4"},  # rmw_fastrtps adds shared memory under LOCALHOST whatever this says
    SUBNET,  # Fast DDS's default transports
    {**SUBNET, "FASTDDS_BUILTIN_TRANSPORTS": "SHM"},
])
def test_realtime_warns_of_shared_memory(env):
    [(level, text)] = child("realtime", 0, env=env)["logged"]
    assert level == "warn" and "this process maps /dev/shm/fastrtps_port" in text and "333 ms" in text
    assert re.search(rf"FASTRTPS_DEFAULT_PROFILES_FILE=\S+/{UDP_LOCALHOST_PROFILE.name} ", text) and "FASTDDS_BUILTIN_TRANSPORTS=UDPv4" in text


@pytest.mark.parametrize("env, added", [
    ({"ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}, {"ROS_AUTOMATIC_DISCOVERY_RANGE": "SYSTEM_DEFAULT", "FASTRTPS_DEFAULT_PROFILES_FILE": str(UDP_LOCALHOST_PROFILE)}),
    ({"ROS_LOCALHOST_ONLY": "1"}, {"ROS_LOCALHOST_ONLY": "", "ROS_AUTOMATIC_DISCOVERY_RANGE": "SYSTEM_DEFAULT", "FASTRTPS_DEFAULT_PROFILES_FILE": str(UDP_LOCALHOST_PROFILE)}),
    ({"ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST", "FASTRTPS_DEFAULT_PROFILES_FILE": "/etc/mine.xml"}, {}),  # the user's own profile
    ({"ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET"}, {"FASTDDS_BUILTIN_TRANSPORTS": "UDPv4"}),
    ({}, {"FASTDDS_BUILTIN_TRANSPORTS": "UDPv4"}),
    ({"ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET", "FASTDDS_BUILTIN_TRANSPORTS": "SHM"}, {}),  # the user's own transports
])
def test_realtime_environment_keeps_what_the_user_set(env, added):
    assert realtime_environment(env) == added


def test_lockstep_says_nothing_of_transports():
    assert child("lockstep", 0, env=LOCALHOST)["logged"] == []


@pytest.mark.parametrize("interval_dt, missed", [(1.0, 0), (0.3, 0), (1.5, 0), (1.6, 1), (2.4, 1), (2.6, 2), (333.2, 332)])
def test_missed_periods_counts_every_deadline_a_stall_skipped(interval_dt, missed):
    dt_ns = 1_000_000
    assert missed_periods(round(interval_dt * dt_ns), dt_ns) == missed


@pytest.mark.skipif(os.geteuid() != 0, reason="dropping to an unprivileged user needs root")
@pytest.mark.parametrize("mode, level", [("realtime", "warn"), ("lockstep", "info")])
def test_refused_priority_is_said_and_the_run_goes_on(mode, level):
    """A refusal is a warning in real time, where the timer's periods depend on it, and a line of
    information in lockstep, which only runs slower."""
    out = child(mode, 50, drop=True)
    assert [lvl for lvl, _ in out["logged"]] == (["info"] if mode == "realtime" else []) + [level]
    assert "Operation not permitted" in out["logged"][-1][1]
    assert all(t[0] == os.SCHED_OTHER for t in out["threads"])


@pytest.mark.parametrize("intervals_dt, misses, periods", [
    ([1.0, 1.0, 1.0], 0, 4),
    ([1.6, 0.4, 1.0], 1, 4),  # one call late, the next on its deadline: no period skipped
    ([1.0, 333.2, 1.0], 332, 336),  # a stall: the timer skipped 332 calls
    ([333.0, 0.0, 0.0], 332, 334),  # a loop that catches up after the stall instead
    ([0.4, 1.0, 1.0], 0, 4),  # a late first call shortens the span, not the periods
])
def test_deadline_misses_of_a_timers_intervals(intervals_dt, misses, periods):
    dt_ns = 1_000_000
    assert deadline_misses([round(i * dt_ns) for i in intervals_dt], dt_ns) == (misses, periods)
