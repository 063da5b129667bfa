"""Helpers for tests that talk to real nodes over DDS: a probe node in the test process, and
node processes started from their installed executables, always stopped in the end."""
from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import time
from pathlib import Path
from typing import Callable, Iterator, Sequence

import rclpy
from rclpy.executors import SingleThreadedExecutor

from hybrid_force_control import messages as m
from hybrid_force_control.graph import executable, ros_environment, stop_processes
from hybrid_force_control.ros_params import take_waiting

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "config"


CALL_RETRY_S = 5.0  # s without a response after which a service request is sent again (Probe.call)
CONNECT_TIMEOUT = 20.0  # s, for discovery on a loaded machine (wait_matched)


class Probe:
    """A node in the test process with its own context, spun on demand."""

    def __init__(self, name: str = "test_probe") -> None:
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node(name, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def spin_once(self, timeout: float) -> None:
        """One turn of the executor, then every message it was not woken for, as the nodes take
        them (ros_params.take_waiting: rclpy 7.1.6's executors now and then miss one)."""
        self.executor.spin_once(timeout_sec=timeout)
        take_waiting(self.node)

    def spin_until(self, done: Callable[[], bool], timeout: float, what: str) -> None:
        """Spin until done() is true; fail the test naming `what` after timeout seconds."""
        end = time.monotonic() + timeout
        while not done():
            if time.monotonic() > end:
                raise AssertionError(f"timed out after {timeout} s waiting for {what}")
            self.spin_once(0.02)

    def call(self, client, request, timeout: float, what: str, settled: Callable[[], bool] | None = None):
        """The response of client's service to request, sent again every CALL_RETRY_S until one comes.

        rmw_fastrtps sends a response only once the client's response reader has matched the
        service's response writer, and gives up after 100 ms ("client will not receive
        response"); service_is_ready() says only that the request side has matched. On a loaded
        machine the first response can so be lost. The requests here (get, set, describe) give
        the same answer when repeated.

        A request whose lost answer hides that it acted gives settled(), true once its effect
        shows: the wait then ends with None instead of the response.
        """
        self.spin_until(client.service_is_ready, timeout, f"service {client.srv_name}")
        end = time.monotonic() + timeout
        while True:
            future = client.call_async(request)
            try:
                self.spin_until(lambda: future.done() or (settled is not None and settled()), min(CALL_RETRY_S, max(end - time.monotonic(), 0.0)), what)
            except AssertionError:
                client.remove_pending_request(future)
                if time.monotonic() >= end:
                    raise AssertionError(f"timed out after {timeout} s waiting for {what}") from None
                continue
            if future.done():
                return future.result()
            client.remove_pending_request(future)
            return None

    def spin_for(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.spin_once(0.02)

    def close(self) -> None:
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


class Inbox:
    """Messages received on one topic, in arrival order."""

    def __init__(self, node, msg_type, topic: str) -> None:
        self.msgs: list = []
        self.sub = node.create_subscription(msg_type, topic, self.msgs.append, m.QOS)

    def stamps(self, start: int = 0) -> list[int]:
        return [m.stamp_ns(x) for x in self.msgs[start:]]


def wait_matched(p: Probe, pubs, inboxes, settle: float = 0.0) -> None:
    """Wait until this side sees the node on every topic: a subscription for each of pubs, a
    publisher for each inbox; then spin `settle` s more.

    This side's view is not the node's: the node's writers may match this side's readers a
    little later, and a volatile writer does not send what it wrote before the match. A test
    whose first answer is part of what it asserts waits `settle`; one that can ask again sends
    its first message until answered (test_reliability.first_exchange).
    """
    p.spin_until(lambda: all(x.get_subscription_count() > 0 for x in pubs) and all(i.sub.get_publisher_count() > 0 for i in inboxes),
                 CONNECT_TIMEOUT, "the node to connect")
    p.spin_for(settle)


def wait_until(condition: Callable[[], bool], timeout: float, what: str, proc: subprocess.Popen | None = None) -> None:
    """Poll condition() until it is true (no spinning); fail naming `what` after timeout s, or
    as soon as proc, if given, has exited."""
    deadline = time.monotonic() + timeout
    while not condition():
        if proc is not None and proc.poll() is not None:
            raise AssertionError(f"the process {proc.args} exited with {proc.returncode} while waiting for {what}")
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}")
        time.sleep(0.02)


@contextlib.contextmanager
def probe(name: str = "test_probe") -> Iterator[Probe]:
    p = Probe(name)
    try:
        yield p
    finally:
        p.close()


def start(name: str, config: Path | None = None, *params: str, log: Path | None = None) -> subprocess.Popen:
    """Start node `name` from <prefix>/lib/hybrid_force_control/<name> with optional params file."""
    argv = [str(executable(name)), "--ros-args"]
    if config is not None:
        argv += ["--params-file", str(config)]
    for p in params:
        argv += ["-p", f"{name}:{p}"]
    out = open(log, "wb") if log else subprocess.DEVNULL
    return subprocess.Popen(argv, stdout=out, stderr=subprocess.STDOUT, env=ros_environment(), start_new_session=True)


@contextlib.contextmanager
def processes(*procs: subprocess.Popen) -> Iterator[list[subprocess.Popen]]:
    """Yield the processes; SIGINT, then SIGKILL, every one still running at the end."""
    plist = list(procs)
    try:
        yield plist
    finally:
        stop_processes(plist)


SIGINT_RUN_S = 100.0  # s of sim time: even a fast run (thousands of steps/s) is still going at the SIGINT
# The arm holds y_d = 0.5 m on the wall: with the paper's 0.007 m/s, paper_pd's arm leaves its input
# range at 24.5 s of sim time, which a fast composed run reaches before a SIGINT sent 1 s after the
# log says "graph connected" (its lines reach the file late), and then republishes a state.
SIGINT_HOLD = ("--set", "position_controller.y_d_rate=0.0")


def interrupt_run(argv: Sequence[str], logs: Path, after_s: float, while_running: Callable[[], None] | None = None) -> int:
    """Start a run (argv), SIGINT it after_s after a log under logs says "graph connected" (and
    while_running(), if given, has returned); its exit status."""
    proc = subprocess.Popen(list(argv), env=ros_environment(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        end = time.monotonic() + 120
        while not any("graph connected" in f.read_text() for f in logs.glob("*.log")):
            assert time.monotonic() < end, "the graph did not start"
            assert proc.poll() is None, proc.stderr.read()
            time.sleep(0.1)
        time.sleep(after_s)
        if while_running is not None:
            while_running()
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=60)
    finally:
        if proc.poll() is None:  # its nodes run in sessions of their own: kill them too, or they go on in this domain
            children = subprocess.run(["pgrep", "-P", str(proc.pid)], capture_output=True, text=True).stdout.split()
            proc.kill()
            proc.wait()
            for pid in map(int, children):
                with contextlib.suppress(ProcessLookupError):
                    os.kill(pid, signal.SIGKILL)
    return proc.returncode
