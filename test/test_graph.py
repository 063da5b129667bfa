"""The whole graph as separate processes, the way a user runs it (`hfc run`), on an isolated domain.

One lockstep run of each paper config is recorded (module fixture); the tests read the bags.
The PD run has every node in its own process; the RBFLN-HJI run has sim_node, torque_mixer and
position_controller in one container process (`--group`), the rest in their own.
"""
from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from hybrid_force_control import messages as m
from hybrid_force_control.bag import BagReader, decode
from hybrid_force_control.config import load_scenario
from hybrid_force_control.engine import run as run_offline
from hybrid_force_control.graph import CONTAINER, NODES, PACKAGE, STACKS_SIGNAL, executable, ros_environment, stop_processes
from hybrid_force_control.metrics import compute
from hybrid_force_control.runbag import signals_from_bag
from hybrid_force_control.timebase import NO_SHARED_MEMORY
from rosutil import CONFIG, SIGINT_HOLD, SIGINT_RUN_S, interrupt_run, probe, processes, start, wait_until

pytestmark = pytest.mark.filterwarnings("ignore:module .sre_:DeprecationWarning")  # lark, in mcap_ros2

HFC = [sys.executable, "-m", "hybrid_force_control.cli"]
RUN_TIMEOUT = 600  # s, for a 10 s lockstep run on a slow, shared machine
GRAPH_TOPICS = {
    m.TOPIC_CLOCK: "rosgraph_msgs/msg/Clock",
    m.TOPIC_JOINT_STATES: "sensor_msgs/msg/JointState",
    m.TOPIC_WRENCH: "geometry_msgs/msg/WrenchStamped",
    m.TOPIC_EE_POSE: "geometry_msgs/msg/PoseStamped",
    m.TOPIC_TAU_P: "sensor_msgs/msg/JointState",
    m.TOPIC_TAU_F: "sensor_msgs/msg/JointState",
    m.TOPIC_FORCE_STATE: "sensor_msgs/msg/JointState",
    m.TOPIC_COMMAND: "sensor_msgs/msg/JointState",
}
PAPER = {"pd": CONFIG / "paper_pd.yaml", "rbfln_hji": CONFIG / "paper_rbfln_hji.yaml"}
GROUPS = {"pd": [], "rbfln_hji": ["--group", "sim_node,torque_mixer,position_controller"]}
STEPS = 10_000
CLOCK_EVERY = 10  # steps between two /clock messages (clock_period 10 ms at dt 1 ms)


def count_of(topic: str, steps: int = STEPS) -> int:
    """Messages a lockstep run of `steps` steps (10 s by default) publishes on topic."""
    return steps // CLOCK_EVERY if topic == m.TOPIC_CLOCK else steps


def hfc(*args: str, timeout: float = RUN_TIMEOUT) -> subprocess.CompletedProcess:
    return subprocess.run([*HFC, *args], capture_output=True, text=True, timeout=timeout, env=ros_environment())


@pytest.fixture(scope="module")
def recorded(tmp_path_factory) -> dict[str, dict]:
    """{controller: {bag, offline_bag, metrics}} for one lockstep graph run and one offline run per paper config."""
    out = {}
    root = tmp_path_factory.mktemp("graph")
    for controller, config in PAPER.items():
        bag, offline = root / f"{controller}_graph", root / f"{controller}_offline"
        graph = hfc("run", str(config), "--bag", str(bag), "--json", *GROUPS[controller])
        assert graph.returncode == 0, graph.stderr
        off = hfc("run", str(config), "--offline", "--bag", str(offline), "--json")
        assert off.returncode == 0, off.stderr
        out[controller] = {"bag": bag, "offline_bag": offline, "metrics": json.loads(graph.stdout), "offline": json.loads(off.stdout)}
    return out


def by_topic(bag: Path) -> dict[str, list]:
    msgs: dict[str, list] = {}
    for rec in BagReader(bag).messages():
        msgs.setdefault(rec.topic, []).append(decode(rec))
    return msgs


def test_paper_outcome_from_the_recorded_bags(recorded):
    """From the graph's bags: both laws hold 5 N, RBFLN-HJI settles faster, overshoots less, has lower IAE and x error."""
    pd, nn = (recorded[c]["metrics"] for c in ("pd", "rbfln_hji"))
    for r in (pd, nn):
        assert r["final_force_error_N"] < 0.1
        assert r["y_rms_error_m"] < 0.005
    assert nn["settling_time_s"] < pd["settling_time_s"]
    assert nn["overshoot_pct"] < pd["overshoot_pct"]
    assert nn["iae"] < pd["iae"]
    assert nn["x_rms_error_m"] < pd["x_rms_error_m"]
    # hfc's table is the metrics recomputed from the bag, not from the offline engine.
    sc = load_scenario(PAPER["rbfln_hji"])
    recomputed = compute(signals_from_bag(recorded["rbfln_hji"]["bag"], sc))
    assert all(nn[k] == v for k, v in recomputed.items())


def test_lockstep_bag_equals_offline_bag_sample_for_sample(recorded):
    """Every message of every graph topic in the lockstep bag equals the offline engine's, field by field, bit for bit."""
    for controller in PAPER:
        graph, offline = by_topic(recorded[controller]["bag"]), by_topic(recorded[controller]["offline_bag"])
        assert set(offline) == set(GRAPH_TOPICS)
        for topic, expected in offline.items():
            got = graph[topic]
            assert len(got) == len(expected) == count_of(topic), topic
            mismatch = [i for i, (a, b) in enumerate(zip(got, expected)) if a != b]
            assert mismatch == [], f"{controller} {topic}: first differing sample {mismatch[:1]}"
        assert recorded[controller]["metrics"] == recorded[controller]["offline"]


def test_recorded_bag_read_by_an_independent_reader(recorded):
    """mcap-ros2-support, with no rclpy, decodes every topic with the stored schemas; types and counts as recorded."""
    from mcap_ros2.reader import read_ros2_messages

    bag = recorded["rbfln_hji"]["bag"]
    counts: dict[str, int] = {}
    types: dict[str, str] = {}
    stamps = []
    for msg in read_ros2_messages(str(next(bag.glob("*.mcap")))):
        counts[msg.channel.topic] = counts.get(msg.channel.topic, 0) + 1
        types[msg.channel.topic] = msg.schema.name
        if msg.channel.topic == m.TOPIC_JOINT_STATES:
            stamps.append(msg.ros_msg.header.stamp.sec * 10**9 + msg.ros_msg.header.stamp.nanosec)
    for topic, type_name in GRAPH_TOPICS.items():
        assert types[topic] == type_name.replace("/msg/", "/msg/")
        assert counts[topic] == count_of(topic), topic
    assert stamps == [k * 1_000_000 for k in range(STEPS)]
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    recorded_counts = {t["topic_metadata"]["name"]: t["message_count"] for t in meta["topics_with_message_count"]}
    assert {t: recorded_counts[t] for t in GRAPH_TOPICS} == {t: counts[t] for t in GRAPH_TOPICS}
    assert meta["storage_identifier"] == "mcap"


def test_ros2_run_finds_every_executable():
    """`ros2 run hybrid_force_control NAME` resolution: the ament index marker and an executable in lib/PACKAGE/."""
    from ament_index_python.packages import get_package_prefix

    env = ros_environment()
    os.environ.setdefault("AMENT_PREFIX_PATH", env["AMENT_PREFIX_PATH"])
    prefix = Path(get_package_prefix(PACKAGE))
    assert (prefix / "share" / "ament_index" / "resource_index" / "packages" / PACKAGE).is_file()
    assert (prefix / "share" / PACKAGE / "package.xml").is_file()
    assert (prefix / "share" / PACKAGE / "config" / "paper_rbfln_hji.yaml").is_file()
    for name in (*NODES, CONTAINER, "hfc"):
        path = executable(name)
        assert path == prefix / "lib" / PACKAGE / name and os.access(path, os.X_OK)
    help_text = subprocess.run([str(executable("hfc")), "--help"], capture_output=True, text=True, env=env, timeout=60)
    assert help_text.returncode == 0 and "run" in help_text.stdout


def test_grouped_run_has_one_process_and_one_log_for_the_group(recorded):
    """--group sim_node,torque_mixer,position_controller: one log file for the group (the process's), named after its nodes."""
    logs = recorded["rbfln_hji"]["bag"].with_name("rbfln_hji_graph.logs")
    group_log = "position_controller+torque_mixer+sim_node.log"
    assert sorted(p.name for p in logs.glob("*.log")) == ["force_controller.log", "mcap_recorder.log", group_log]
    log = (logs / group_log).read_text()
    assert "[sim_node]: run complete: 10000 steps" in log


@pytest.mark.parametrize("group, reason", [
    ("sim_node,mcap_recorder", "unknown node mcap_recorder"),
    ("sim_node", "two or more nodes"),
    ("sim_node,sim_node", "two or more nodes, each in one group only"),
])
def test_bad_group_is_refused_in_one_line(group, reason, tmp_path):
    r = hfc("run", str(PAPER["pd"]), "--bag", str(tmp_path / "b"), "--group", group, timeout=60)
    assert r.returncode == 2 and reason in r.stderr and "Traceback" not in r.stderr, r.stderr
    assert not (tmp_path / "b").exists()


def test_container_refuses_an_unknown_node():
    r = subprocess.run([str(executable(CONTAINER)), "--nodes", "sim_node,planner", "--ros-args"], capture_output=True, text=True, timeout=60, env=ros_environment())
    assert r.returncode == 2 and "unknown node planner" in r.stderr, r.stderr


def node_pids(bag: Path) -> list[int]:
    """Processes still running whose command line names this bag (the recorder's) or the config."""
    out = subprocess.run(["pgrep", "-f", str(bag)], capture_output=True, text=True)
    return [int(p) for p in out.stdout.split()]


def test_sigint_stops_every_node_and_leaves_a_readable_bag(tmp_path):
    """SIGINT to `hfc run` mid-run: all node processes exit without a traceback, and the bag is finalized and readable."""
    bag = tmp_path / "interrupted"
    logs = tmp_path / "interrupted.logs"
    status = interrupt_run([*HFC, "run", str(PAPER["pd"]), "--bag", str(bag), "--duration", str(SIGINT_RUN_S), *SIGINT_HOLD], logs, 2.0)
    assert status == 130
    assert node_pids(bag) == []
    # The signal lands in the middle of callbacks that publish: none of them may fail on a context already shut down.
    for log in logs.glob("*.log"):
        text = log.read_text()
        assert "Traceback" not in text and "[FATAL]" not in text and "context is invalid" not in text, f"{log.name}:\n{text}"
    states = [r for r in BagReader(bag).messages(topics=[m.TOPIC_JOINT_STATES])]
    assert 0 < len(states) < round(SIGINT_RUN_S * 1000)
    assert [m.stamp_ns(decode(r)) for r in states] == [k * 1_000_000 for k in range(len(states))]


HANGS_ON_STOP = """
import signal, time
from hybrid_force_control.ros_params import dump_stacks_on_signal
signal.signal(signal.SIGINT, signal.SIG_IGN)  # a node that does not stop
dump_stacks_on_signal()
def waiting_forever():
    print("ready", flush=True)
    while True:
        time.sleep(0.05)
waiting_forever()
"""


def test_a_process_that_does_not_stop_is_killed_after_writing_where_it_hung(tmp_path):
    """stop_processes: a process still running after the timeout writes its threads' stacks (the
    stacks signal, as every node registers it) and is then killed."""
    log = tmp_path / "hangs.log"
    with open(log, "wb") as out:
        proc = subprocess.Popen([sys.executable, "-c", HANGS_ON_STOP], stdout=out, stderr=subprocess.STDOUT, env=ros_environment())
    with processes(proc):
        wait_until(lambda: "ready" in log.read_text(), 30.0, "the process to start", proc)
        assert stop_processes([proc], timeout=0.5) == [-signal.SIGKILL]
    text = log.read_text()
    assert "most recent call first" in text and "in waiting_forever" in text, text


STACKS_RESEND_S = 1.0  # s between two stacks signals while the node's stacks do not show it spinning


def test_a_node_writes_its_threads_stacks_on_the_stacks_signal_and_runs_on(tmp_path):
    """The stacks signal makes a running node write where its threads are to its log; it keeps running and stops on SIGINT with status 0.

    The node's name is in the graph before its constructor has returned: a signal that comes then
    shows the constructor (in a CI run, its log line of the scheduler it took), so the test signals
    again, every STACKS_RESEND_S, until the stacks show the main thread in ros_params.spin_until."""
    log = tmp_path / "torque_mixer.log"
    with probe() as p, processes(start("torque_mixer", CONFIG / "paper_pd.yaml", log=log)) as procs:
        p.spin_until(lambda: "torque_mixer" in p.node.get_node_names(), 30.0, "the torque_mixer node")
        sent = [float("-inf")]

        def spinning_stacks() -> bool:
            if "in spin_until" in log.read_text():
                return True
            if time.monotonic() - sent[0] >= STACKS_RESEND_S:
                procs[0].send_signal(STACKS_SIGNAL)
                sent[0] = time.monotonic()
            return False

        wait_until(spinning_stacks, 30.0, "the node's stacks", procs[0])
        assert procs[0].poll() is None
        assert stop_processes(procs) == [0]


RECORDER_STOPPED_S = 3.0  # s: more steps than the publishers' history of 1000 at any rate above 333 steps/s
LOSS_RUN_S = 8.0  # s of sim time: a run still going when the recorder resumes


def test_a_run_whose_recorder_fell_behind_says_what_the_bag_lacks(tmp_path):
    """A recorder held still (SIGSTOP) for longer than the publishers' history lasts: the loop
    runs on (or stalls and publishes a state again) and hfc run exits 1, naming how many messages of each topic that makes a step the
    bag holds. It names the recorder's stall, after which the middleware may deliver no more of
    some publishers' messages to the recorder, with no report (README "Recording"). Where the
    middleware reported the messages it dropped, hfc names those too, and they are the ones the
    bag lacks: recorded + lost = published, topic by topic."""
    bag, logs = tmp_path / "behind", tmp_path / "behind.logs"
    proc = subprocess.Popen([*HFC, "run", str(PAPER["pd"]), "--bag", str(bag), "--duration", str(LOSS_RUN_S)],
                            env=ros_environment(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        sim_log = logs / "sim_node.log"
        wait_until(lambda: sim_log.exists() and "graph connected" in sim_log.read_text(), 120.0, "the run to start", proc)
        recorder = next(pid for pid in map(int, subprocess.run(["pgrep", "-P", str(proc.pid)], capture_output=True, text=True).stdout.split())
                        if "mcap_recorder" in Path(f"/proc/{pid}/cmdline").read_text(errors="replace"))
        time.sleep(0.5)
        os.kill(recorder, signal.SIGSTOP)
        time.sleep(RECORDER_STOPPED_S)
        os.kill(recorder, signal.SIGCONT)
        _, stderr = proc.communicate(timeout=RUN_TIMEOUT)
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)  # hfc stops every node it started
            proc.communicate(timeout=60)
    assert proc.returncode == 1, stderr
    steps = load_scenario(PAPER["pd"], {"sim_node": {"duration": LOSS_RUN_S}}).sim.steps
    recorded = {topic: len(msgs) for topic, msgs in by_topic(bag).items()}
    holds = re.search(rf"hfc: the bag holds \d+ complete steps, expected {steps} \(messages in it: ([^)]*)\)", stderr)
    assert holds, stderr
    assert dict(item.rsplit(" ", 1) for item in holds[1].split(", ")) == {t: str(recorded.get(t, 0)) for t in (m.TOPIC_WRENCH, m.TOPIC_EE_POSE, m.TOPIC_COMMAND)}
    # The stop is the longest stall. The catching up after it may hold the recorder again: in one CI run it stalled
    # twice more, for 1.5 and 2.0 s, while the loop's commands stalled too (the sim published a state again 6 times).
    stalled = re.search(r"hfc: warning: the recorder's process stalled (\d+) time\(s\) for over 1 s, the longest for ([\d.]+) s: ", stderr)
    assert stalled and RECORDER_STOPPED_S - 0.1 <= float(stalled[2]) < RECORDER_STOPPED_S + 1.0, stderr
    warning = re.search(r"hfc: warning: the bag lacks (\d+) messages that the middleware lost before the recorder took them \(([^)]*)\)", stderr)
    log = (logs / "mcap_recorder.log").read_text()
    assert (warning is not None) == ("lost by the middleware" in log), stderr
    if warning:
        lost = {topic: int(n) for topic, n in (item.rsplit(" ", 1) for item in warning[2].split(", "))}
        assert sum(lost.values()) == int(warning[1])
        # A state the sim published again, after a command that came late in the stall, goes out again on the sim's
        # state topics; /clock goes out again only on a step of its period, and a node answers the state again only if
        # it had answered it already (from its cache), once otherwise.
        again = re.search(r"(\d+) state\(s\) were published again", sim_log.read_text())
        extra = int(again[1]) if again else 0
        for topic, n in lost.items():
            sent, lo = recorded[topic] + n, count_of(topic, steps)
            hi = lo + extra
            if topic in (m.TOPIC_JOINT_STATES, m.TOPIC_WRENCH, m.TOPIC_EE_POSE):
                lo = hi
            assert n > 0 and lo <= sent <= hi, (topic, recorded[topic], n, lo, hi)


def test_graph_run_stops_where_the_state_leaves_the_guards_range(tmp_path):
    """A lockstep run whose arm goes beyond the sim's input limits stops at once, at the offline
    engine's step, with the reason in the sim's log; the bag holds every state up to there, each
    equal to the offline engine's."""
    bag = tmp_path / "fast"
    cap = ("--set", "sim_node.max_joint_velocity=5.0")
    r = hfc("run", str(PAPER["rbfln_hji"]), "--bag", str(bag), *cap, timeout=120)
    offline = subprocess.run([*HFC, "run", str(PAPER["rbfln_hji"]), "--offline", *cap], capture_output=True, text=True, timeout=60)
    reason = offline.stderr.strip().removeprefix("hfc: ")
    assert r.returncode == 2 and f"sim_node exited with status 1: stopping the run: {reason}; see " in r.stderr, r.stderr
    assert f"stopping the run: {reason}" in (tmp_path / "fast.logs" / "sim_node.log").read_text()
    t_stop = float(reason.split("t = ")[1].split(" s")[0])
    states = [decode(x) for x in BagReader(bag).messages(topics=[m.TOPIC_JOINT_STATES])]
    assert [m.stamp_ns(x) for x in states] == [k * 1_000_000 for k in range(round(t_stop * 1000) + 1)]
    sc = load_scenario(PAPER["rbfln_hji"], {"sim_node": {"duration": t_stop + 0.001}})
    ref = run_offline(sc)
    assert [tuple(x.position) for x in states] == [tuple(q) for q in ref.q.tolist()]


# A real-time loop tolerant of late commands: dt = 10 ms, soft gains, at rest on the path with
# f = f_d; a long command timeout keeps the watchdog out of it, so every applied torque is a command.
REALTIME_SOFT = [a for s in ("sim_node.dt=0.01", "sim_node.command_timeout=2.0", "sim_node.start_y=0.5", "sim_node.start_x=1.6667",
                             "position_controller.kp=[200.0, 200.0]", "position_controller.kv=[30.0, 30.0]", "force_controller.pd_p=5.0",
                             "force_controller.pd_d=0.5") for a in ("--set", s)]


def test_realtime_mode_runs_on_the_wall_clock(tmp_path):
    """Real time: the sim steps on its timer under the latest command (zero-order hold) and reports misses and age.

    The loop is made tolerant of late commands (soft gains, starting at rest on the path with
    f = f_d), so that the test checks the mode's mechanics whatever the machine's load; how
    late commands are on this machine is a benchmark's business (README, "Real-time mode").
    """
    bag = tmp_path / "rt"
    r = hfc("run", str(PAPER["pd"]), "--bag", str(bag), "--mode", "realtime", "--duration", "2.0", "--json", *REALTIME_SOFT)
    assert r.returncode == 0, r.stderr
    log = (tmp_path / "rt.logs" / "sim_node.log").read_text()
    assert "realtime run of 2.0 s at dt = 0.01 s" in log and "command age p50" in log
    # The periods from the timer's first call to its last: the 200 steps and any it skipped, each a missed deadline.
    misses, periods = map(int, re.search(r"deadline misses: (\d+) of (\d+) periods", log).groups())
    assert periods >= 200 and periods - 200 <= misses <= periods
    for node in ("sim_node", "position_controller", "force_controller", "torque_mixer"):  # hfc run --mode reaches every node
        text = (tmp_path / "rt.logs" / f"{node}.log").read_text()
        assert "real time: each input keeps its newest message only" in text, node
        assert f"real time: each output keeps its last {m.OUTPUT_QOS_REALTIME.depth} messages for resending" in text, node
        assert NO_SHARED_MEMORY in text, node  # hfc run's choice for real time (timebase.realtime_environment), as the process maps it
        # SCHED_FIFO at the default priority, or the reason the machine refused it
        assert re.search(r"real time: (SCHED_FIFO priority 50 for the \d+ threads|cannot set SCHED_FIFO priority 50 \()", text), node
    # the recorder below the loop in real time (graph.recorder_overrides)
    recorder_log = (tmp_path / "rt.logs" / "mcap_recorder.log").read_text()
    assert re.search(r"recorder: (SCHED_FIFO priority 40 for the \d+ threads|cannot set SCHED_FIFO priority 40 \()", recorder_log)
    msgs = by_topic(bag)
    assert [m.stamp_ns(s) for s in msgs[m.TOPIC_JOINT_STATES]] == [k * 10_000_000 for k in range(200)]
    # Zero-order hold: each state's effort is one of the commands the mixer sent, or zero before the first.
    sent = {tuple(c.effort) for c in msgs[m.TOPIC_COMMAND]} | {(0.0, 0.0)}
    assert all(tuple(s.effort) in sent for s in msgs[m.TOPIC_JOINT_STATES])
    assert (bag / "scenario.yaml").is_file()
