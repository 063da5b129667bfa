"""Test session setup: an isolated ROS 2 domain with localhost-only discovery, and SIGINT not ignored.

Every test that starts ROS processes inherits these variables, so two test sessions on one
machine never see each other's graphs.
"""
import os
import signal
import warnings
from pathlib import Path

import pytest

# Fixed per session (derived from the pid) and inside the safe range 1..100.
os.environ["ROS_DOMAIN_ID"] = os.environ.get("HFC_TEST_DOMAIN_ID", str(os.getpid() % 100 + 1))
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.setdefault("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")

# A session started in the background of a non-interactive shell (`pytest &`) has SIGINT
# ignored, and every process it starts would inherit that: `hfc run` would then ignore the
# tests' SIGINT. A handler of this process's own is reset to the default in each child.
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)


def _left_behind() -> list[int]:
    """Processes of this package that carry this session's ROS_DOMAIN_ID: nodes a failed test left."""
    mark = f"ROS_DOMAIN_ID={os.environ['ROS_DOMAIN_ID']}".encode()
    pids = []
    for proc in Path("/proc").iterdir():
        if not proc.name.isdigit() or int(proc.name) == os.getpid():
            continue
        try:
            if b"hybrid_force_control" in (proc / "cmdline").read_bytes() and mark in (proc / "environ").read_bytes().split(b"\0"):
                pids.append(int(proc.name))
        except OSError:  # gone meanwhile, or not ours to read
            continue
    return pids


@pytest.fixture(autouse=True, scope="session")
def no_process_left_behind():
    """A test that fails while waiting on `hfc run` kills hfc, not the node processes it started
    (each in a session of its own): SIGKILL whatever of this session's graph is still running."""
    yield
    left = _left_behind()
    for pid in left:
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    if left:
        warnings.warn(f"killed {len(left)} node process(es) left running by a test: {left}")
