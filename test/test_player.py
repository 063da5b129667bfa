"""The bag_player node and `hfc play` end to end: the player is a separate process (its installed
executable, or `python -m hybrid_force_control.play` as `hfc play` runs it), a probe node in the
test process receives what it publishes, and the bags are made by the offline engine, by
BagWriter and by mcap-ros2-support's writer (independent of this project's code).

Every player starts paused; the test resumes it once its subscriptions are matched, so no
message is lost to discovery (the player, like `ros2 bag play`, does not wait for subscribers).
"""
from __future__ import annotations

import signal
import statistics
import subprocess
import sys
from pathlib import Path
from typing import Callable

import pytest
import rclpy
from geometry_msgs.msg import WrenchStamped
from mcap.writer import Writer as McapWriter
from mcap_ros2.writer import Writer as Ros2McapWriter
from rclpy.parameter import Parameter
from rclpy.qos import QoSDurabilityPolicy, QoSHistoryPolicy, QoSProfile, QoSReliabilityPolicy
from rclpy.serialization import deserialize_message
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from std_srvs.srv import SetBool, Trigger

from hybrid_force_control.bag import BagReader, BagWriter, message_definition, qos_profiles_yaml
from hybrid_force_control.graph import executable, ros_environment
from hybrid_force_control.messages import stamp_ns
from hybrid_force_control.ros_params import ACK_TIMEOUT_S, ACKED, NOT_ACKED
from rosutil import CONFIG, Probe, probe, processes

pytestmark = pytest.mark.filterwarnings("ignore:module .sre_:DeprecationWarning")  # lark, via rosidl_parser

TIMEOUT = 20.0  # s, for discovery, service answers and the player's start-up on a loaded machine (more than ACK_TIMEOUT_S)
SERVICE_SETTLE_S = 0.5  # s between the services being up and the first request (Player.services_up)
QUIET = 0.4  # s, how long nothing must arrive to count as "nothing is published"
MS = 1_000_000  # ns
DATA = "/hfc_play/data"
# The recorded gaps between messages, ms: irregular, so that replaying at a fixed pace would fail.
GAPS_MS = (20, 70, 35, 50, 10, 90, 45, 60)
N_DATA = 30
SPAN_REL, SPAN_ABS_NS = 0.10, 50 * MS  # the arrivals' drift over a run (drift_ns): within 10 % of its span / rate + 50 ms
GAP_MEDIAN_NS = 5 * MS  # median error of the inter-arrival times
RX_QOS = QoSProfile(history=QoSHistoryPolicy.KEEP_LAST, depth=10000, reliability=QoSReliabilityPolicy.RELIABLE)
LATCHED_QOS = QoSProfile(depth=1, durability=QoSDurabilityPolicy.TRANSIENT_LOCAL)


# ----------------------------------------------------------------------------- bags


def data_msg(k: int) -> JointState:
    msg = JointState(name=["joint1"], position=[float(k)])
    msg.header.stamp.sec, msg.header.stamp.nanosec = k, 7 * k
    return msg


def write_data_bag(path: Path, gaps_ms=GAPS_MS, n: int = N_DATA) -> Path:
    """n JointStates on DATA at irregular recorded gaps, epoch log times (as the recorder writes)."""
    t = 1_700_000_000 * 10**9
    with BagWriter(path) as bag:
        for k in range(n):
            bag.write_message(DATA, data_msg(k), t)
            t += gaps_ms[k % len(gaps_ms)] * MS
    return path


@pytest.fixture(scope="module")
def offline_bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """0.5 s of paper_pd through the offline engine: 500 steps on each of the graph's 8 topics."""
    bag = tmp_path_factory.mktemp("offline") / "paper_pd"
    cmd = [sys.executable, "-m", "hybrid_force_control.cli", "run", str(CONFIG / "paper_pd.yaml"), "--offline", "--bag", str(bag), "--duration", "0.5"]
    subprocess.run(cmd, check=True, capture_output=True, env=ros_environment(), timeout=120)
    return bag


def records(bag: Path, topic: str) -> list:
    with BagReader(bag) as reader:
        return list(reader.messages(topic))


# ----------------------------------------------------------------------------- processes


def play(log: Path, *args: object) -> subprocess.Popen:
    """`hfc play ARGS` as a process (python -m hybrid_force_control.play), output to log."""
    with open(log, "wb") as out:
        return subprocess.Popen([sys.executable, "-m", "hybrid_force_control.play", *map(str, args)], stdout=out, stderr=subprocess.STDOUT, env=ros_environment(), start_new_session=True)


def player(log: Path, *params: str) -> subprocess.Popen:
    """The installed bag_player executable with `-p` parameters, output to log."""
    argv = [str(executable("bag_player")), "--ros-args"]
    for p in params:
        argv += ["-p", p]
    with open(log, "wb") as out:
        return subprocess.Popen(argv, stdout=out, stderr=subprocess.STDOUT, env=ros_environment(), start_new_session=True)


class Raw:
    """Serialized messages received on one topic, with their DDS reception times (ns)."""

    def __init__(self, node, msg_type, topic: str, qos: QoSProfile = RX_QOS) -> None:
        self.data: list[bytes] = []
        self.received_ns: list[int] = []
        self.sub = node.create_subscription(msg_type, topic, self._on, qos, raw=True)

    def _on(self, data: bytes, info) -> None:
        self.data.append(bytes(data))
        self.received_ns.append(info["received_timestamp"])


class Player:
    """The player's services, called from the probe; fails naming the log if the player died."""

    SERVICES = {"pause": Trigger, "resume": Trigger, "toggle_paused": Trigger, "play_next": Trigger, "set_paused": SetBool}
    REPEATABLE = {"pause"}  # playback starts through resume(), which watches for it

    def __init__(self, p: Probe, proc: subprocess.Popen, log: Path) -> None:
        self.p, self.proc, self.log = p, proc, log
        self.clients = {name: p.node.create_client(srv, f"/bag_player/{name}") for name, srv in self.SERVICES.items()}

    def alive(self) -> bool:
        if self.proc.poll() is not None and self.proc.returncode != 0:
            raise AssertionError(f"player exited with {self.proc.returncode}: {self.log.read_text()}")
        return self.proc.poll() is None

    def until(self, done, what: str, timeout: float = TIMEOUT) -> None:
        def check() -> bool:
            self.alive()
            return done()

        self.p.spin_until(check, timeout, what)

    def connect(self, *rx: Raw) -> None:
        """Wait until every receiver is matched with the player and every service is up."""
        self.until(lambda: all(r.sub.get_publisher_count() > 0 for r in rx), "the player's publishers")
        self.services_up()

    def services_up(self) -> None:
        """Wait until every service is up, then SERVICE_SETTLE_S more: service_is_ready() says that
        this side has matched the player's endpoints, and the player answers only a client whose
        response reader it has matched too (Probe.call); a request sent at once is the one whose
        answer is most likely dropped, and play_next and toggle_paused are not sent again."""
        self.until(lambda: all(c.service_is_ready() for c in self.clients.values()), "the player's services")
        self.p.spin_for(SERVICE_SETTLE_S)

    def call(self, name: str):
        """The player's answer. A request that gives the same state and answer when repeated is sent
        again until answered (Probe.call: rmw_fastrtps may drop a new client's first response);
        play_next and toggle_paused would act twice, so they are sent once."""
        request = self.SERVICES[name].Request()
        if name in self.REPEATABLE:
            return self._repeated(name, request)
        future = self.clients[name].call_async(request)
        self.until(future.done, f"the answer of ~/{name}")
        return future.result()

    def _repeated(self, name: str, request, settled: Callable[[], bool] | None = None):
        """Probe.call on the player's service `name`; a dead player says so, with its log."""
        try:
            return self.p.call(self.clients[name], request, TIMEOUT, f"the answer of ~/{name}", settled)
        except AssertionError:
            self.alive()
            raise

    def resume(self, started: Callable[[], bool], name: str = "resume") -> None:
        """Start playback with ~/resume (or set_paused(false)), sent again until it is answered
        with success or playback shows: started() is true, or the player finished the bag.

        A request whose answer rmw_fastrtps dropped (Probe.call) has still resumed the player,
        which can play a short bag to its end and exit before a second request is sent; what
        the test then sees is the playback itself."""
        request = self.SERVICES[name].Request()
        if name == "set_paused":
            request.data = False
        answer = self._repeated(name, request, lambda: started() or self.proc.poll() == 0)
        assert answer is None or answer.success, answer.message

    def finish(self, acked: bool = True) -> None:
        """Wait for the player to reach the end of the bag and exit with status 0, having logged
        that every subscriber acknowledged what it sent (or, with acked false, that one did not)."""
        self.p.spin_until(lambda: self.proc.poll() is not None, TIMEOUT, "the player to finish the bag")
        log = self.log.read_text()
        assert self.proc.returncode == 0, log
        assert (ACKED in log) == acked and (NOT_ACKED in log) != acked, log


def drift_ns(actual: list[float], expected: list[float]) -> float:
    """How much later the last quarter of the arrivals is than the first, against the expected
    times, by medians: a rate error shows over the whole run, one callback that a loaded
    executor ran late does not."""
    lag = [a - e for a, e in zip(actual, expected)]
    quarter = max(1, len(lag) // 4)
    return statistics.median(lag[-quarter:]) - statistics.median(lag[:quarter])


# ----------------------------------------------------------------------------- tests


@pytest.mark.parametrize("rate", [1.0, 2.0])
def test_timing_follows_the_recording_scaled_by_rate(tmp_path: Path, rate: float) -> None:
    """Arrivals keep the recorded log-time gaps divided by the rate (drift over the run within 10 % + 50 ms, median gap error < 5 ms), bytes unchanged."""
    bag = write_data_bag(tmp_path / "bag")
    recorded = records(bag, DATA)
    with probe() as p:
        rx = Raw(p.node, JointState, DATA)
        with processes(play(tmp_path / "play.log", bag, "--rate", rate, "--start-paused")) as procs:
            pl = Player(p, procs[0], tmp_path / "play.log")
            pl.connect(rx)
            pl.resume(lambda: len(rx.data) > 0)
            pl.finish()
            p.spin_until(lambda: len(rx.data) == N_DATA, 5.0, "every message")
    assert rx.data == [r.data for r in recorded]
    expected = [(r.log_time_ns - recorded[0].log_time_ns) / rate for r in recorded]
    actual = [t - rx.received_ns[0] for t in rx.received_ns]
    assert abs(drift_ns(actual, expected)) <= SPAN_REL * expected[-1] + SPAN_ABS_NS, (actual[-1], expected[-1])
    gap_errors = [abs((a1 - a0) - (e1 - e0)) for a0, a1, e0, e1 in zip(actual, actual[1:], expected, expected[1:])]
    assert statistics.median(gap_errors) <= GAP_MEDIAN_NS, sorted(gap_errors)


def test_clock_drives_a_sim_time_node(tmp_path: Path, offline_bag: Path) -> None:
    """With --clock, a use_sim_time node's clock follows bag time, and the player is the one /clock source."""
    stamps = {r.log_time_ns for r in records(offline_bag, "/joint_states")}
    first, last = min(stamps), max(stamps)
    with probe() as p:
        sim = rclpy.create_node("sim_time_probe", context=p.context, parameter_overrides=[Parameter("use_sim_time", value=True)])
        try:
            p.executor.add_node(sim)
            seen: list[tuple[int, int]] = []  # (stamp of the joint state, the sim node's time on receipt)
            joints = sim.create_subscription(JointState, "/joint_states", lambda m: seen.append((stamp_ns(m), sim.get_clock().now().nanoseconds)), RX_QOS)
            clock = Raw(p.node, Clock, "/clock", QoSProfile(depth=1000))
            with processes(play(tmp_path / "play.log", offline_bag, "--clock", "--start-paused")) as procs:
                pl = Player(p, procs[0], tmp_path / "play.log")
                pl.connect(clock)
                pl.until(lambda: joints.get_publisher_count() > 0, "the /joint_states publisher")
                pl.until(lambda: len(clock.data) > 0, "/clock while paused")
                assert p.node.count_publishers("/clock") == 1  # the recorded /clock is not replayed
                # Paused at the start: /clock holds the bag's start time (offline bags start at 0).
                assert deserialize_message(clock.data[-1], Clock).clock.sec == 0 == deserialize_message(clock.data[-1], Clock).clock.nanosec
                pl.resume(lambda: len(seen) > 0)
                pl.finish()
                p.spin_until(lambda: len(seen) == len(stamps), 5.0, "every joint state")
                p.spin_for(0.2)  # the final /clock
            final = sim.get_clock().now().nanoseconds
        finally:
            sim.destroy_node()
    errors = sorted(abs(now - stamp) for stamp, now in seen)
    assert statistics.median(errors) <= 20 * MS, errors[len(errors) // 2]  # clock_period 10 ms + delivery
    nows = [now for _, now in seen]
    assert nows == sorted(nows)
    # Over the run the node's clock gains on bag time no more than the tolerance (a failing run
    # had only its last state's clock 114 ms late).
    assert abs(drift_ns([now for _, now in seen], [stamp for stamp, _ in seen])) <= SPAN_REL * (last - first) + SPAN_ABS_NS
    assert last <= final <= last + SPAN_ABS_NS


def test_topic_filter_and_remap(tmp_path: Path, offline_bag: Path) -> None:
    """--topics plays only the listed topics, --remap renames one; bytes and order are the recording's."""
    joints = [r.data for r in records(offline_bag, "/joint_states")]
    wrenches = [r.data for r in records(offline_bag, "/ft_sensor/wrench")]
    with probe() as p:
        rx_joints = Raw(p.node, JointState, "/joint_states")
        rx_remapped = Raw(p.node, WrenchStamped, "/hfc_play/wrench")
        rx_original = Raw(p.node, WrenchStamped, "/ft_sensor/wrench")
        rx_pose = Raw(p.node, JointState, "/ee_pose")
        args = ("--topics", "/joint_states", "/ft_sensor/wrench", "--remap", "/ft_sensor/wrench:=/hfc_play/wrench", "--rate", 2.0, "--start-paused")
        with processes(play(tmp_path / "play.log", offline_bag, *args)) as procs:
            pl = Player(p, procs[0], tmp_path / "play.log")
            pl.connect(rx_joints, rx_remapped)
            assert p.node.count_publishers("/ft_sensor/wrench") == 0 and p.node.count_publishers("/ee_pose") == 0
            pl.resume(lambda: len(rx_joints.data) > 0)
            pl.finish()
            p.spin_until(lambda: len(rx_joints.data) == len(joints) and len(rx_remapped.data) == len(wrenches), 5.0, "every message")
    assert rx_joints.data == joints
    assert rx_remapped.data == wrenches
    assert rx_original.data == [] and rx_pose.data == []


# A subscriber in a process of its own that counts what it receives, a character per message, in
# a file; it writes "matched" first, once it has matched a publisher.
COUNTING_READER = """
import sys
import rclpy
from rclpy.node import Node
from sensor_msgs.msg import JointState
rclpy.init()
node = Node("hfc_play_counting_reader")
out = open(sys.argv[1], "w")
sub = node.create_subscription(JointState, sys.argv[2], lambda _msg: (out.write("."), out.flush()), 10)

def matched():
    if sub.get_publisher_count() > 0:
        out.write("matched"), out.flush()
        timer.cancel()

timer = node.create_timer(0.01, matched)
try:
    rclpy.spin(node)
except KeyboardInterrupt:
    pass
"""


def test_a_subscriber_that_stops_acknowledging_is_named_and_the_others_get_everything(tmp_path: Path) -> None:
    """A reliable subscriber whose process is stopped mid-playback never acknowledges the rest: the
    player waits ACK_TIMEOUT_S at the end, warns naming its topic and exits 0, and a live
    subscriber of the same topic gets every message."""
    bag = write_data_bag(tmp_path / "bag", n=2 * N_DATA)  # about 3 s of playback
    got = tmp_path / "stopped_reader.txt"
    reader = subprocess.Popen([sys.executable, "-c", COUNTING_READER, str(got), DATA], env=ros_environment(), start_new_session=True)
    with probe() as p:
        rx = Raw(p.node, JointState, DATA)
        with processes(reader, play(tmp_path / "play.log", bag, "--start-paused")) as procs:
            pl = Player(p, procs[1], tmp_path / "play.log")
            pl.connect(rx)
            pl.until(lambda: got.exists() and got.read_text() == "matched", "the other subscriber to match the player")
            pl.resume(lambda: len(got.read_text()) > len("matched"))
            pl.until(lambda: len(got.read_text()) > len("matched"), "the other subscriber's first message")
            reader.send_signal(signal.SIGSTOP)
            try:
                pl.finish(acked=False)
            finally:
                reader.send_signal(signal.SIGCONT)
            p.spin_until(lambda: len(rx.data) == 2 * N_DATA, 5.0, "every message")
    assert len(got.read_text()) < len("matched") + 2 * N_DATA
    warning = next(line for line in (tmp_path / "play.log").read_text().splitlines() if NOT_ACKED in line)
    assert f"within {ACK_TIMEOUT_S:g} s: {DATA}" in warning
    assert rx.data == [r.data for r in records(bag, DATA)]


def test_start_offset_skips_the_first_part_of_an_independent_mcap(tmp_path: Path) -> None:
    """start_offset 0.475 s plays exactly the messages logged from 0.5 s on, from a bare .mcap that mcap-ros2-support wrote."""
    path = tmp_path / "independent.mcap"
    t0 = 1_700_000_000 * 10**9
    with open(path, "wb") as f:
        writer = Ros2McapWriter(f)
        schema = writer.register_msgdef("std_msgs/msg/String", message_definition("std_msgs/msg/String"))
        for k in range(20):
            writer.write_message("/hfc_play/text", schema, {"data": f"m{k}"}, log_time=t0 + k * 50 * MS)
        writer.finish()
    with probe() as p:
        rx = Raw(p.node, String, "/hfc_play/text")
        with processes(player(tmp_path / "player.log", f"bag_path:={path}", "start_offset:=0.475", "start_paused:=true")) as procs:
            pl = Player(p, procs[0], tmp_path / "player.log")
            pl.connect(rx)
            pl.resume(lambda: len(rx.data) > 0)
            pl.finish()
            p.spin_until(lambda: len(rx.data) >= 10, 5.0, "the messages after the offset")
    assert [deserialize_message(d, String).data for d in rx.data] == [f"m{k}" for k in range(10, 20)]


def test_pause_resume_and_play_next_through_the_services(tmp_path: Path) -> None:
    """Paused plays nothing, play_next steps one message, pause freezes bag time and set_paused(false) continues with the recorded gaps."""
    gaps_ms, n = (60,), 25
    bag = write_data_bag(tmp_path / "bag", gaps_ms, n)
    recorded = records(bag, DATA)
    with probe() as p:
        rx = Raw(p.node, JointState, DATA)
        with processes(player(tmp_path / "player.log", f"bag_path:={bag}", "start_paused:=true")) as procs:
            pl = Player(p, procs[0], tmp_path / "player.log")
            pl.connect(rx)
            p.spin_for(QUIET)
            assert rx.data == [], "a paused player published"
            for k in range(2):
                assert pl.call("play_next").success
                pl.until(lambda: len(rx.data) == k + 1, f"message {k} from play_next")
            p.spin_for(QUIET)
            assert len(rx.data) == 2, "play_next published more than one message"
            toggled = pl.call("toggle_paused")
            assert toggled.success and toggled.message.startswith("resumed"), toggled.message
            assert not pl.call("play_next").success, "play_next is for a paused player"
            pl.until(lambda: len(rx.data) >= 6, "playback after toggle_paused")
            assert pl.call("pause").success
            p.spin_for(0.1)  # what was on the wire before the pause
            at_pause = len(rx.data)
            p.spin_for(2 * QUIET)
            assert len(rx.data) == at_pause < n, "messages arrived while paused"
            pl.resume(lambda: len(rx.data) > at_pause, "set_paused")
            pl.finish()
            p.spin_until(lambda: len(rx.data) == n, 5.0, "every message")
    assert rx.data == [r.data for r in recorded]
    # Bag time was frozen: after the pause the rest keeps its recorded spacing (no catch-up burst).
    expected = [r.log_time_ns - recorded[at_pause].log_time_ns for r in recorded[at_pause:]]
    actual = [t - rx.received_ns[at_pause] for t in rx.received_ns[at_pause:]]
    assert abs(drift_ns(actual, expected)) <= SPAN_REL * expected[-1] + SPAN_ABS_NS, (actual[-1], expected[-1])


def test_transient_local_only_where_every_offer_was_and_ctrl_c_stops_cleanly(tmp_path: Path) -> None:
    """A topic whose every recorded offer was transient local is replayed latched (a late subscriber gets it), the others volatile; SIGINT exits 0."""
    volatile = QoSProfile(depth=10)
    offers = {"/hfc_play/latched": [LATCHED_QOS, LATCHED_QOS], "/hfc_play/mixed": [LATCHED_QOS, volatile], "/hfc_play/plain": [volatile]}
    t0 = 1_700_000_000 * 10**9
    with BagWriter(tmp_path / "bag") as bag:
        for k, (topic, qos) in enumerate(offers.items()):
            bag.add_topic(topic, "sensor_msgs/msg/JointState", qos=qos_profiles_yaml(qos))
            bag.write_message(topic, data_msg(k), t0 + k * MS)
        bag.write_message(DATA, data_msg(9), t0 + 60 * 10**9)  # keeps the player busy for a minute
    with probe() as p:
        with processes(play(tmp_path / "play.log", tmp_path / "bag", "--start-paused")) as procs:
            pl = Player(p, procs[0], tmp_path / "play.log")
            pl.until(lambda: all(p.node.count_publishers(t) for t in offers), "the player's publishers")
            pl.services_up()
            durability = {t: p.node.get_publishers_info_by_topic(t)[0].qos_profile.durability for t in offers}
            assert durability == {"/hfc_play/latched": QoSDurabilityPolicy.TRANSIENT_LOCAL, "/hfc_play/mixed": QoSDurabilityPolicy.VOLATILE, "/hfc_play/plain": QoSDurabilityPolicy.VOLATILE}
            for _ in offers:
                assert pl.call("play_next").success
            late = Raw(p.node, JointState, "/hfc_play/latched", LATCHED_QOS)  # subscribes after the publish
            pl.until(lambda: len(late.data) == 1, "the latched message")
            assert deserialize_message(late.data[0], JointState) == data_msg(0)
            procs[0].send_signal(signal.SIGINT)
            assert procs[0].wait(timeout=TIMEOUT) == 0, (tmp_path / "play.log").read_text()


def _truncated(tmp: Path) -> Path:
    bag = write_data_bag(tmp / "truncated")
    mcap = bag / "truncated_0.mcap"
    mcap.write_bytes(mcap.read_bytes()[: mcap.stat().st_size // 2])
    return bag


def _bare_mcap(tmp: Path, schema_name: str | None, message_encoding: str = "cdr") -> Path:
    """A ros2-profile .mcap with one channel; schema_name None registers no schema at all."""
    path = tmp / "bad.mcap"
    with open(path, "wb") as f:
        writer = McapWriter(f)
        writer.start(profile="ros2", library="test")
        schema_id = 0
        if schema_name is not None:
            schema_id = writer.register_schema(schema_name, "ros2msg", b"string data")
        channel = writer.register_channel("/hfc_play/text", message_encoding, schema_id)
        writer.add_message(channel, log_time=1, data=b"\x00\x01\x00\x00\x02\x00\x00\x00a\x00", publish_time=1)
        writer.finish()
    return path


UNREADABLE = {
    "missing": (lambda tmp: tmp / "no_such_bag", "no such bag"),
    "truncated": (_truncated, "truncated"),
    "missing_schema": (lambda tmp: _bare_mcap(tmp, None), "schema"),
    "unknown_encoding": (lambda tmp: _bare_mcap(tmp, "std_msgs/msg/String", "json"), "encoding 'json'"),
    "type_not_installed": (lambda tmp: _bare_mcap(tmp, "hfc_missing_msgs/msg/Nothing"), "not installed"),
}


@pytest.mark.parametrize("case", list(UNREADABLE))
def test_unreadable_bag_exits_2_with_one_line(tmp_path: Path, case: str) -> None:
    """A bag that cannot be played gives exit status 2 and one stderr line naming the problem, no traceback."""
    make, words = UNREADABLE[case]
    bag = make(tmp_path)
    result = subprocess.run([sys.executable, "-m", "hybrid_force_control.play", str(bag)], capture_output=True, text=True, env=ros_environment(), timeout=60)
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert result.returncode == 2, result.stderr
    assert "Traceback" not in result.stderr + result.stdout
    assert len(lines) == 1 and words in lines[0], lines
    assert result.stdout == ""
