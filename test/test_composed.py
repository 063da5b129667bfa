"""Composed mode (`hfc run --composed`): every node in one process on one executor, on an isolated domain.

The lockstep run must give the same bag as the offline engine, message for message, with
either executor, and keep the separate-process graph's parameter handling and bag layout.
"""
from __future__ import annotations

import json

import pytest
import yaml
from mcap.reader import make_reader
from sensor_msgs.msg import JointState

from hybrid_force_control import messages as m
from hybrid_force_control.bag import BagReader, decode
from hybrid_force_control.composed import EXECUTORS, LOG_FILE
from hybrid_force_control.config import read_parameter_file
from hybrid_force_control.timebase import NO_SHARED_MEMORY
from rosutil import SIGINT_HOLD, SIGINT_RUN_S, Inbox, interrupt_run, probe
from test_graph import GRAPH_TOPICS, HFC, PAPER, REALTIME_SOFT, by_topic, count_of, hfc

pytestmark = pytest.mark.filterwarnings("ignore:module .sre_:DeprecationWarning")  # lark, in mcap_ros2

DURATION = "1.0"  # s of sim time: 1000 lockstep steps
STEPS = 1000

# A per-node override on a gain that shapes the closed loop: had it not reached the position
# controller, the bag would differ from the offline engine's, which applies it too.
OVERRIDE = ["--set", "position_controller.kv=[140.0, 140.0]"]


@pytest.fixture(scope="module")
def offline(tmp_path_factory) -> dict:
    """The offline engine's bag and metrics for the paper RBFLN-HJI run with the override."""
    bag = tmp_path_factory.mktemp("composed") / "offline"
    r = hfc("run", str(PAPER["rbfln_hji"]), "--offline", "--duration", DURATION, *OVERRIDE, "--bag", str(bag), "--json")
    assert r.returncode == 0, r.stderr
    return {"bag": bag, "metrics": json.loads(r.stdout), "messages": by_topic(bag)}


@pytest.mark.parametrize("executor", EXECUTORS)
def test_composed_lockstep_bag_equals_offline_bag(tmp_path, offline, executor):
    """One process, one executor: every graph topic's messages equal the offline engine's, bit for bit,
    and the bag directory is laid out as a graph run's (metadata, scenario.yaml, logs beside it)."""
    bag = tmp_path / f"composed_{executor}"
    r = hfc("run", str(PAPER["rbfln_hji"]), "--composed", "--executor", executor, "--duration", DURATION, *OVERRIDE, "--bag", str(bag), "--json")
    assert r.returncode == 0, r.stderr
    assert f"composed lockstep run ({executor} executor" in r.stderr
    got = by_topic(bag)
    for topic, expected in offline["messages"].items():
        assert len(got[topic]) == len(expected) == count_of(topic, STEPS), topic
        mismatch = [i for i, (a, b) in enumerate(zip(got[topic], expected)) if a != b]
        assert mismatch == [], f"{executor} {topic}: first differing sample {mismatch[:1]}"
    assert [m.stamp_ns(s) for s in got[m.TOPIC_JOINT_STATES]] == [k * 1_000_000 for k in range(STEPS)]
    assert json.loads(r.stdout) == offline["metrics"]
    # Like the graph's recorder: rosout, parameter events and diagnostics are in the bag too.
    assert set(GRAPH_TOPICS) | {"/rosout", "/parameter_events", "/diagnostics"} <= set(got)
    # The graph's topics reach the recorder within the process (intraprocess): each message is
    # written at its publish, which is its log and its publish time, in the order published.
    records = list(BagReader(bag).messages(topics=[m.TOPIC_JOINT_STATES, m.TOPIC_COMMAND]))
    assert all(0 < r.publish_time_ns == r.log_time_ns for r in records)
    assert [(r.topic, m.cdr_stamp_ns(r.data)) for r in records] == [
        (topic, k * 1_000_000) for k in range(STEPS) for topic in (m.TOPIC_JOINT_STATES, m.TOPIC_COMMAND)
    ]
    # What comes through the middleware, like the graph's recorder: publish_time is the publisher's
    # source timestamp, log_time the middleware's receive time.
    diagnostics = list(BagReader(bag).messages(topics=["/diagnostics"]))
    assert diagnostics and all(0 < r.publish_time_ns < r.log_time_ns < r.publish_time_ns + 10**9 for r in diagnostics)
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    counts = {t["topic_metadata"]["name"]: t["message_count"] for t in meta["topics_with_message_count"]}
    assert {t: counts[t] for t in GRAPH_TOPICS} == {t: count_of(t, STEPS) for t in GRAPH_TOPICS}
    scenario = read_parameter_file(bag / "scenario.yaml")
    assert scenario["position_controller"]["kv"] == [140.0, 140.0] and scenario["sim_node"]["duration"] == 1.0
    log = (tmp_path / f"composed_{executor}.logs" / LOG_FILE).read_text()
    for node in ("sim_node", "mcap_recorder"):
        assert f"[{node}]" in log
    assert "run complete: 1000 steps" in log


def test_composed_realtime_records_without_chunks_unless_told_otherwise(tmp_path):
    """In real time the recorder shares the loop's thread and writes rosbag2's fastwrite layout (no
    chunk to close mid-run); the bag reads like any other, and a --set of the preset is obeyed."""
    for preset, chunked in ((None, False), ("default", True)):
        bag = tmp_path / f"rt_{preset}"
        extra = ["--set", f"mcap_recorder.storage_preset_profile={preset}"] if preset else []
        r = hfc("run", str(PAPER["pd"]), "--composed", "--mode", "realtime", "--duration", "0.5", "--bag", str(bag), *REALTIME_SOFT, *extra)
        assert r.returncode == 0, r.stderr
        with open(next(bag.glob("*.mcap")), "rb") as f:
            assert bool(make_reader(f).get_summary().chunk_indexes) is chunked, preset
        assert [m.stamp_ns(s) for s in by_topic(bag)[m.TOPIC_JOINT_STATES]] == [k * 10_000_000 for k in range(50)]
        log = (tmp_path / f"{bag.name}.logs" / LOG_FILE).read_text()
        assert log.count(NO_SHARED_MEMORY) == 4  # the four loop nodes


def test_composed_without_a_bag_runs_no_recorder():
    """Without --bag nothing is recorded; the run reports its steps and its speed."""
    r = hfc("run", str(PAPER["pd"]), "--composed", "--duration", "0.5", "--json")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert out["steps"] == 500 and out["steps_per_s"] > 0
    assert "no bag" in r.stderr


def test_composed_refuses_offline_and_a_bad_override():
    """--composed with --offline is refused; an unknown parameter is refused in one line with status 2, as the graph does."""
    r = hfc("run", str(PAPER["pd"]), "--composed", "--offline")
    assert r.returncode == 2 and "exclude each other" in r.stderr
    r = hfc("run", str(PAPER["pd"]), "--composed", "--set", "torque_mixer.no_such_gain=1.0")
    assert r.returncode == 2 and "no_such_gain" in r.stderr and "Traceback" not in r.stderr


def test_sigint_ends_the_run_and_leaves_a_readable_bag(tmp_path):
    """SIGINT mid-run: the sim stops, the recorder finalizes the bag, hfc exits 130 as for the graph."""
    bag = tmp_path / "interrupted"
    status = interrupt_run([*HFC, "run", str(PAPER["pd"]), "--composed", "--bag", str(bag), "--duration", str(SIGINT_RUN_S), *SIGINT_HOLD],
                           tmp_path / "interrupted.logs", 1.0)
    assert status == 130
    states = [m.stamp_ns(decode(r)) for r in BagReader(bag).messages(topics=[m.TOPIC_JOINT_STATES])]
    assert 0 < len(states) < round(SIGINT_RUN_S * 1000)
    assert states == [k * 1_000_000 for k in range(len(states))]


SETTLED = 10  # messages a late-joining reader takes to be matched for good


def test_another_process_sees_the_composed_topics_and_cannot_publish_into_them(tmp_path):
    """The nodes hand each other their messages within the process (intraprocess); a subscriber
    in another process still gets them from the middleware, the same messages the bag has. A
    publisher in another process on one of the graph's topics is not heard, and the log says so."""
    bag = tmp_path / "watched"
    seen: list = []

    def watch_and_intrude() -> None:
        with probe("composed_watcher") as p:
            states = Inbox(p.node, JointState, m.TOPIC_JOINT_STATES)
            intruder = p.node.create_publisher(JointState, m.TOPIC_COMMAND, m.QOS)
            p.spin_until(lambda: len(states.msgs) >= 200, 30.0, "states from the composed run")
            for _ in range(20):
                intruder.publish(JointState(name=["joint1", "joint2"], effort=[1.0e3, 1.0e3]))
                p.spin_for(0.05)
            seen.extend(states.msgs)

    status = interrupt_run([*HFC, "run", str(PAPER["pd"]), "--composed", "--bag", str(bag), "--duration", str(SIGINT_RUN_S), *SIGINT_HOLD],
                           tmp_path / "watched.logs", 0.0, watch_and_intrude)
    assert status == 130
    recorded = {m.stamp_ns(s): s for s in by_topic(bag)[m.TOPIC_JOINT_STATES]}
    # Gap-free from the reader's SETTLED-th message on: a reader that joins a running writer can
    # miss a few of the states published while the two were still matching (seen once: t = 35.180
    # s, then 35.184 s).
    stamps = [m.stamp_ns(s) for s in seen][SETTLED:]
    assert stamps == list(range(stamps[0], stamps[0] + 1_000_000 * len(stamps), 1_000_000)), "a gap or a repeat"
    assert all(list(s.position) == list(recorded[m.stamp_ns(s)].position) for s in seen)
    assert all(list(s.velocity) == list(recorded[m.stamp_ns(s)].velocity) for s in seen)
    log = (tmp_path / "watched.logs" / LOG_FILE).read_text()
    assert f"{m.TOPIC_COMMAND} has a publisher in another process" in log
    # The intruder's commands (stamp 0) never reached the sim: it would have rejected them as stale, and said so.
    assert f"rejected a message on {m.TOPIC_COMMAND}" not in log
