"""The mcap_recorder node end to end: a separate process, as a user starts it, and in-process.

The test publishes from its own rclpy context on two topics, one created only after the
recorder is running, stops the recorder with a signal and checks the bag message by message.
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Callable, Iterator

import pytest
import rclpy
import yaml
from geometry_msgs.msg import WrenchStamped
from rclpy.context import Context
from rclpy.duration import Duration
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile
from rclpy.signals import SignalHandlerOptions
from sensor_msgs.msg import JointState

from hybrid_force_control.bag import BagReader, decode
from hybrid_force_control.mcap_recorder_node import McapRecorder
from rosutil import wait_until

pytestmark = pytest.mark.filterwarnings("ignore:module .sre_:DeprecationWarning")  # lark, via rosidl_parser

REPO = Path(__file__).resolve().parents[1]
N = 50  # messages per topic
MATCH_TIMEOUT = 20.0  # s, for discovery plus the recorder's start-up
ACK_TIMEOUT = 10.0  # s, for the recorder to acknowledge every reliable message
EXIT_TIMEOUT = 20.0  # s, for the recorder to finalize the bag and exit
# Acknowledged means in the recorder's DDS reader, not yet taken by its executor; leave it
# time to write them before the signal stops the executor.
SETTLE = 0.5  # s
JOINTS = "/hfc_test/joint_states"
WRENCH = "/hfc_test/wrench"
PUB_QOS = QoSProfile(depth=N)  # reliable, volatile; deep enough that no sample is overwritten


def joint_state(k: int) -> JointState:
    msg = JointState(name=["joint1", "joint2"], position=[0.01 * k, -0.02 * k], velocity=[1.0 * k, 0.5])
    msg.effort = [0.25 * k, -1.0]
    msg.header.stamp.sec, msg.header.stamp.nanosec = k, 1000 * k
    msg.header.frame_id = "base"
    return msg


def wrench(k: int) -> WrenchStamped:
    msg = WrenchStamped()
    msg.header.stamp.sec = 10 + k
    msg.header.frame_id = "tool"
    msg.wrench.force.x, msg.wrench.force.y = 5.0 + k, -0.5 * k
    msg.wrench.torque.z = 0.125 * k
    return msg


@pytest.fixture
def context() -> Iterator[Context]:
    """An rclpy context of the test's own that leaves the test process's signals alone."""
    ctx = Context()
    rclpy.init(context=ctx, signal_handler_options=SignalHandlerOptions.NO)
    try:
        yield ctx
    finally:
        rclpy.try_shutdown(context=ctx)


@pytest.fixture
def test_node(context: Context) -> Iterator[Node]:
    node = Node("recorder_test_publisher", context=context)
    try:
        yield node
    finally:
        node.destroy_node()


def check_bag(bag: Path) -> None:
    """N messages on each test topic, equal field by field to what was published, in order."""
    with BagReader(bag) as reader:
        topics = {t.name: t for t in reader.topics()}
        assert topics[JOINTS].type_name == "sensor_msgs/msg/JointState"
        assert topics[WRENCH].type_name == "geometry_msgs/msg/WrenchStamped"
        assert (topics[JOINTS].message_count, topics[WRENCH].message_count) == (N, N)
        joints = list(reader.messages(JOINTS))
        wrenches = list(reader.messages(WRENCH))
        everything = list(reader.messages())
    assert [decode(r) for r in joints] == [joint_state(k) for k in range(N)]
    assert [decode(r) for r in wrenches] == [wrench(k) for k in range(N)]
    log_times = [r.log_time_ns for r in everything]
    assert log_times == sorted(log_times)
    # publish_time is the publisher's source timestamp, log_time the middleware's receive time, just after it
    assert all(0 < r.publish_time_ns <= r.log_time_ns < r.publish_time_ns + 10**9 for r in joints + wrenches)
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    counts = {t["topic_metadata"]["name"]: t["message_count"] for t in meta["topics_with_message_count"]}
    assert (counts[JOINTS], counts[WRENCH]) == (N, N)
    assert meta["message_count"] == len(everything)
    offered = {t["topic_metadata"]["name"]: t["topic_metadata"]["offered_qos_profiles"] for t in meta["topics_with_message_count"]}
    assert offered[JOINTS][0]["reliability"] == "reliable"


@pytest.mark.parametrize("stop_signal", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_recorder_process_records_and_finalizes_on_signal(tmp_path: Path, test_node: Node, stop_signal: int) -> None:
    bag = tmp_path / "bag"
    joints_pub = test_node.create_publisher(JointState, JOINTS, PUB_QOS)
    stderr = open(tmp_path / "recorder.log", "w+")
    proc = subprocess.Popen(
        [sys.executable, "-m", "hybrid_force_control.mcap_recorder_node", "--ros-args", "-p", f"bag_path:={bag}"],
        cwd=REPO,
        stdout=stderr,
        stderr=subprocess.STDOUT,
    )
    try:
        wait_until(lambda: joints_pub.get_subscription_count() > 0, MATCH_TIMEOUT, f"the recorder on {JOINTS}", proc)
        # A topic that appears only while the recorder runs is picked up by its graph poll.
        wrench_pub = test_node.create_publisher(WrenchStamped, WRENCH, PUB_QOS)
        wait_until(lambda: wrench_pub.get_subscription_count() > 0, MATCH_TIMEOUT, f"the recorder on {WRENCH}", proc)
        for k in range(N):
            joints_pub.publish(joint_state(k))
            wrench_pub.publish(wrench(k))
        assert joints_pub.wait_for_all_acked(Duration(seconds=ACK_TIMEOUT))
        assert wrench_pub.wait_for_all_acked(Duration(seconds=ACK_TIMEOUT))
        test_node.destroy_publisher(wrench_pub)  # the recorder logs each publisher it matches and loses
        gone = f"a publisher of {WRENCH} went away (0 now)"
        wait_until(lambda: gone in (tmp_path / "recorder.log").read_text(), MATCH_TIMEOUT, "the recorder to see the wrench publisher go", proc)
        time.sleep(SETTLE)
        proc.send_signal(stop_signal)
        assert proc.wait(timeout=EXIT_TIMEOUT) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        stderr.seek(0)
        log = stderr.read()
        stderr.close()
    assert f"recording to {bag}" in log, log
    assert f"{JOINTS}: {N}" in log and f"{WRENCH}: {N}" in log, log
    assert f"matched a publisher of {JOINTS} (1 now)" in log and f"matched a publisher of {WRENCH} (1 now)" in log, log
    assert "lost" not in log, log
    check_bag(bag)


def schedulers(pid: int) -> set[tuple[int, int]]:
    """(policy, priority) of every thread of process pid."""
    out = set()
    for tid in os.listdir(f"/proc/{pid}/task"):
        try:
            out.add((os.sched_getscheduler(int(tid)), os.sched_getparam(int(tid)).sched_priority))
        except ProcessLookupError:  # a thread that ended since the listing
            continue
    return out


@pytest.mark.parametrize("params, logged, expected", [
    ((), "recorder: SCHED_FIFO priority 50 for the", {(os.SCHED_FIFO, 50)}),
    (("-p", "thread_priority:=40"), "recorder: SCHED_FIFO priority 40 for the", {(os.SCHED_FIFO, 40)}),
    (("-p", "thread_priority:=0"), "recording to", {(os.SCHED_OTHER, 0)}),
], ids=["default", "real time's", "zero"])
def test_recorder_process_runs_under_fifo_or_says_why_not(tmp_path: Path, params: tuple, logged: str, expected: set) -> None:
    """Every thread of the recorder's process under SCHED_FIFO at thread_priority (the loop nodes' 50
    by default, 40 as hfc run gives it in real time), where the machine allows it; 0 keeps the
    default scheduler."""
    log = tmp_path / "recorder.log"
    with open(log, "w") as out:
        proc = subprocess.Popen([sys.executable, "-m", "hybrid_force_control.mcap_recorder_node", "--ros-args", "-p", f"bag_path:={tmp_path / 'bag'}", *params],
                                cwd=REPO, stdout=out, stderr=subprocess.STDOUT)
    try:
        refused = "recorder: cannot set SCHED_FIFO priority "
        wait_until(lambda: logged in log.read_text() or refused in log.read_text(), MATCH_TIMEOUT, f"'{logged}' in the recorder's log", proc)
        time.sleep(SETTLE)  # "recording to" comes before main() sets the scheduler: a priority 0 that set one would show by now
        got = schedulers(proc.pid)
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=EXIT_TIMEOUT) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    if refused in log.read_text():  # a machine without CAP_SYS_NICE or an rtprio limit
        assert "default scheduler" in log.read_text() and got == {(os.SCHED_OTHER, 0)}
    else:
        assert got == expected, log.read_text()


@pytest.mark.parametrize("args, words", [
    ((), "bag_path is required"),
    (("--ros-args", "-p", "bag_path:=/proc/hfc_bag"), "cannot create the bag /proc/hfc_bag: No such file or directory"),  # /proc refuses even root
])
def test_recorder_without_a_bag_it_can_write_exits_with_error(tmp_path: Path, args: tuple, words: str) -> None:
    proc = subprocess.Popen(
        [sys.executable, "-m", "hybrid_force_control.mcap_recorder_node", *args],
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        out, _ = proc.communicate(timeout=EXIT_TIMEOUT)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 2  # a configuration error, as for every node
    assert words in out and "Traceback" not in out, out


def test_recorder_in_process_with_executor(tmp_path: Path, context: Context, test_node: Node) -> None:
    """The same node as a library: spun in the test's executor, stopped by close()."""
    bag = tmp_path / "bag"
    recorder = McapRecorder(
        context=context,
        parameter_overrides=[Parameter("bag_path", value=str(bag)), Parameter("topics", value=[JOINTS, WRENCH])],
    )
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(recorder)
    try:
        joints_pub = test_node.create_publisher(JointState, JOINTS, PUB_QOS)
        wrench_pub = test_node.create_publisher(WrenchStamped, WRENCH, PUB_QOS)

        def spin_until(condition: Callable[[], bool], timeout: float, what: str) -> None:
            def spun() -> bool:
                executor.spin_once(timeout_sec=0.01)
                return condition()

            wait_until(spun, timeout, what)

        spin_until(lambda: joints_pub.get_subscription_count() > 0 and wrench_pub.get_subscription_count() > 0, MATCH_TIMEOUT, "the recorder to subscribe")
        for k in range(N):
            joints_pub.publish(joint_state(k))
            wrench_pub.publish(wrench(k))
        spin_until(lambda: recorder.writer.counts == {JOINTS: N, WRENCH: N}, ACK_TIMEOUT, f"{N} messages per topic")
        assert recorder.close() == {JOINTS: N, WRENCH: N}  # the topics filter leaves out /rosout
    finally:
        recorder.close()
        executor.remove_node(recorder)
        recorder.destroy_node()
        executor.shutdown()
    check_bag(bag)
