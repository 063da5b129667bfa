"""timebase.realtime_priority: a loop node's process under SCHED_FIFO in real time, and only then.

Each case runs in a child process, so that this test process keeps its scheduler.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

CHILD = r"""
import json, os, resource, sys, threading
from types import SimpleNamespace
from hybrid_force_control.timebase import PacingParams, realtime_priority

mode, priority, drop = sys.argv[1], int(sys.argv[2]), sys.argv[3] == "drop"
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
realtime_priority(node)
threads = [(os.sched_getscheduler(int(t)), os.sched_getparam(int(t)).sched_priority) for t in os.listdir("/proc/self/task")]
started.set()
print(json.dumps({"logged": logged, "threads": threads}))
"""


def child(mode: str, priority: int, drop: bool = False) -> dict:
    r = subprocess.run([sys.executable, "-c", CHILD, mode, str(priority), "drop" if drop else "keep"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout)


def test_realtime_puts_every_thread_under_fifo_or_says_why_not():
    out = child("realtime", 7)
    assert len(out["logged"]) == 1
    level, text = out["logged"][0]
    if level == "info":  # the machine allows it (root, CAP_SYS_NICE or an rtprio limit)
        assert text == f"real time: SCHED_FIFO priority 7 for the {len(out['threads'])} threads of this process"
        assert len(out["threads"]) >= 2 and all(t == [os.SCHED_FIFO, 7] for t in out["threads"])
    else:
        assert text.startswith("real time: cannot set SCHED_FIFO priority 7 (") and "default scheduler" in text
        assert all(t[0] == os.SCHED_OTHER for t in out["threads"])


@pytest.mark.parametrize("mode, priority", [("lockstep", 50), ("realtime", 0)])
def test_lockstep_or_priority_zero_keeps_the_scheduler(mode, priority):
    out = child(mode, priority)
    assert out["logged"] == [] and all(t[0] == os.SCHED_OTHER for t in out["threads"])


@pytest.mark.skipif(os.geteuid() != 0, reason="dropping to an unprivileged user needs root")
def test_refused_priority_is_a_warning_and_the_run_goes_on():
    out = child("realtime", 50, drop=True)
    assert [level for level, _ in out["logged"]] == ["warn"]
    assert "Operation not permitted" in out["logged"][0][1]
    assert all(t[0] == os.SCHED_OTHER for t in out["threads"])
