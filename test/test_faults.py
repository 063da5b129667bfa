"""Fault injection on the running graph: a controller killed and restarted, the sim restarted,
bad live parameter updates, and the sim on another host whose network link is cut and restored.

The nodes are started one by one from their installed executables (not through `hfc run`), so
that a test can kill and restart a single one. Every run is lockstep: its outcome does not
depend on the machine's load, a fault shows stamp by stamp in the recorded bag, and a clean run
can be compared with the offline engine message for message. (Real time at dt = 1 ms does not
keep up on these machines, README "Real-time mode", so physics asserted there would measure
the load, not the fault handling.)
"""
from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Callable, Sequence

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rcl_interfaces.srv import GetParameters, SetParameters, SetParametersAtomically
from rclpy.parameter import Parameter, parameter_value_to_python
from rosgraph_msgs.msg import Clock

from hybrid_force_control import messages as m
from hybrid_force_control.bag import BagReader, decode
from hybrid_force_control.config import load_scenario
from hybrid_force_control.diagnostics import TOPIC_DIAGNOSTICS
from hybrid_force_control.engine import run as run_offline
from hybrid_force_control.graph import executable, ros_environment
from hybrid_force_control.mixer import Mixer
from hybrid_force_control.ros_params import ACKED, NOT_ACKED
from hybrid_force_control.runbag import write_run_bag
from rosutil import CONFIG, Probe, probe

pytestmark = pytest.mark.filterwarnings("ignore:module .sre_:DeprecationWarning")  # lark, in mcap_ros2

HJI = CONFIG / "paper_rbfln_hji.yaml"
DT_NS = 1_000_000  # the configs' dt = 1 ms
LONG_RUN = "duration:=600.0"  # s of sim time: longer than any test, which stops the sim itself
START_TIMEOUT = 60.0  # s, for the processes to start and the graph to connect on a loaded 2-core machine
STEP_TIMEOUT = 60.0  # s, for the graph to cover a stretch of sim time
STOP_TIMEOUT = 10.0  # s, for a node to exit after SIGINT before it is killed
RECORDER_GRACE_S = 1.0  # s between the end of a run and stopping the recorder, as `hfc run` waits (graph.STOP_GRACE_S)
GRAPH_TOPICS = (
    m.TOPIC_CLOCK, m.TOPIC_JOINT_STATES, m.TOPIC_WRENCH, m.TOPIC_EE_POSE,
    m.TOPIC_TAU_P, m.TOPIC_TAU_F, m.TOPIC_FORCE_STATE, m.TOPIC_COMMAND,
)
ERROR = ord(DiagnosticStatus.ERROR)  # levels are bytes in rclpy


# --- processes ----------------------------------------------------------------------------------
class Nodes:
    """The node processes of one test, each logging to logs/<name>[.<n>].log.

    prefix runs them elsewhere (e.g. `ip netns exec NS`), env replaces the environment.
    A process the test killed or stopped is no longer expected to run; any other that exits
    fails the next wait. stop_all() is for `finally`: SIGINT, then SIGKILL, for every process.
    """

    def __init__(self, logs: Path, prefix: Sequence[str] = (), env: dict[str, str] | None = None) -> None:
        self.logs = logs
        self.prefix = list(prefix)
        self.env = env or ros_environment()
        self.procs: dict[str, subprocess.Popen] = {}
        self.everything: list[subprocess.Popen] = []
        self.starts: dict[str, int] = {}
        self.done_with: set[str] = set()

    def start_recorded_graph(self, bag: Path, mixer: Sequence[str], sim: Sequence[str]) -> None:
        """The recorder into bag, both controllers, the mixer and the sim (which waits for the
        recorder too), with the given mixer and sim parameters."""
        self.start("mcap_recorder", f"bag_path:={bag}")
        self.start("position_controller")
        self.start("force_controller")
        self.start("torque_mixer", *mixer)
        self.start("sim_node", "extra_subscribers:=1", *sim)

    def start(self, name: str, *params: str, config: Path = HJI) -> subprocess.Popen:
        """Start `name` with the scenario file and `-p name:key:=value` overrides."""
        n = self.starts[name] = self.starts.get(name, 0) + 1
        argv = [*self.prefix, str(executable(name, self.env)), "--ros-args", "--params-file", str(config)]
        for p in params:
            argv += ["-p", f"{name}:{p}"]
        with open(self.log_path(name, n), "wb") as log:
            proc = subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT, env=self.env, start_new_session=True)
        self.procs[name] = proc
        self.everything.append(proc)
        self.done_with.discard(name)
        return proc

    def log_path(self, name: str, n: int | None = None) -> Path:
        n = n or self.starts[name]
        return self.logs / (f"{name}.log" if n == 1 else f"{name}.{n}.log")

    def log(self, name: str, n: int | None = None) -> str:
        return self.log_path(name, n).read_text(errors="replace")

    def kill(self, name: str) -> None:
        """SIGKILL: no shutdown, no goodbye to the DDS graph, as in a crash."""
        self.done_with.add(name)
        self.procs[name].kill()
        self.procs[name].wait()

    def stop(self, name: str) -> int:
        """SIGINT, then SIGKILL after STOP_TIMEOUT; the exit status."""
        self.done_with.add(name)
        return _stop(self.procs[name])

    def exited(self) -> list[str]:
        """Processes that exited although the test did not end them."""
        return [n for n, p in self.procs.items() if n not in self.done_with and p.poll() is not None]

    def stop_all(self) -> None:
        live = [p for p in self.everything if p.poll() is None]
        for p in live:
            p.send_signal(signal.SIGINT)
        for p in live:
            _stop(p, interrupt=False)  # a second SIGINT would interrupt the node's own shutdown


def _stop(proc: subprocess.Popen, interrupt: bool = True) -> int:
    if interrupt and proc.poll() is None:
        proc.send_signal(signal.SIGINT)
    try:
        return proc.wait(timeout=STOP_TIMEOUT)
    except subprocess.TimeoutExpired:
        proc.kill()
        return proc.wait()


# --- watching the graph -------------------------------------------------------------------------
class GraphView:
    """What the test has seen of a graph: the newest /clock and every /diagnostics status."""

    def __init__(self, *nodes: Nodes) -> None:
        self.nodes = nodes
        self.t_ns = -1  # sim time of the newest /clock
        self.statuses: list[tuple[float, str, int, str]] = []  # (monotonic s, node, level, message)

    def on_status(self, name: str, level: int, message: str) -> None:
        self.statuses.append((time.monotonic(), name, level, message))

    def of(self, node: str, since: float = 0.0, until: float = float("inf")) -> list[tuple[int, str]]:
        """(level, message) of node's statuses received between monotonic times since and until."""
        return [(lvl, msg) for t, name, lvl, msg in list(self.statuses) if name == node and since <= t <= until]

    def spin(self, timeout: float) -> None:
        raise NotImplementedError

    def describe(self) -> str:
        """What the view knows of its own subscriptions, for a failure message."""
        return ""

    def wait(self, done: Callable[[], bool], timeout: float, what: str) -> None:
        """Until done(); fail naming `what` after timeout s, or as soon as a node exits unasked."""
        end = time.monotonic() + timeout
        logs = self.nodes[0].logs
        while not done():
            exited = [name for n in self.nodes for name in n.exited()]
            assert not exited, f"{', '.join(exited)} exited while waiting for {what}; logs in {logs}"
            assert time.monotonic() < end, f"timed out after {timeout} s waiting for {what} (sim time {self.t_ns / 1e9} s{self.describe()}); logs in {logs}"
            self.spin(0.02)

    def spin_for(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.spin(0.02)

    def wait_sim_time(self, t_ns: int, what: str) -> None:
        self.wait(lambda: self.t_ns >= t_ns, STEP_TIMEOUT, f"{what} (sim time {t_ns / 1e9} s)")


class ProbeView(GraphView):
    """A GraphView from a probe node in the test process (graphs on this host)."""

    def __init__(self, p: Probe, *nodes: Nodes) -> None:
        super().__init__(*nodes)
        self.p = p
        # the newest /clock only: a probe that works off a queue of them lags seconds of sim time behind the sim
        self.clock_sub = p.node.create_subscription(Clock, m.TOPIC_CLOCK, self._clock, m.NEWEST_QOS)
        p.node.create_subscription(DiagnosticArray, TOPIC_DIAGNOSTICS, self._diagnostics, 100)
        self.clocks = 0  # /clock messages received

    def _clock(self, msg: Clock) -> None:
        self.t_ns = msg.clock.sec * 10**9 + msg.clock.nanosec
        self.clocks += 1

    def _diagnostics(self, msg: DiagnosticArray) -> None:
        for s in msg.status:
            self.on_status(s.name, ord(s.level), s.message)

    def spin(self, timeout: float) -> None:
        self.p.spin_once(timeout)

    def describe(self) -> str:
        return f"; the probe's /clock reader matched {self.clock_sub.get_publisher_count()} publisher(s) and received {self.clocks} message(s)"


# --- bags and the offline reference -------------------------------------------------------------
def by_topic(bag: Path) -> dict[str, list]:
    """{topic: decoded messages in recorded order} for the graph's topics."""
    msgs: dict[str, list] = {t: [] for t in GRAPH_TOPICS}
    for rec in BagReader(bag).messages(topics=list(GRAPH_TOPICS)):
        msgs[rec.topic].append(decode(rec))
    return msgs


def by_stamp(msgs: list) -> dict[int, object]:
    """{stamp: message}; a state the sim published again replaces its identical first copy."""
    return {m.stamp_ns(x): x for x in msgs}


def offline_messages(config: Path, duration: float, tmp: Path) -> dict[str, list]:
    """The offline engine's run of config for duration s, as the messages the graph would publish."""
    sc = load_scenario(config, {"sim_node": {"duration": duration}})
    return by_topic(write_run_bag(run_offline(sc), sc, tmp / "offline"))


def assert_equal_runs(got: dict[str, list], expected: dict[str, list]) -> None:
    """Every message of every graph topic equal, field by field, bit for bit, in order."""
    for topic in GRAPH_TOPICS:
        a, b = got[topic], expected[topic]
        mismatch = [i for i, (x, y) in enumerate(zip(a, b)) if x != y]
        assert len(a) == len(b) and not mismatch, f"{topic}: {len(a)} messages against {len(b)} offline, first differing sample {mismatch[:1]}"


# For a run that must equal the offline engine's: the sim stays up after its last step (stop_at_end
# false) until the recorder has everything, since a sim that exits at once can take its last, not
# yet acknowledged states with it and a recorder that lags behind the controllers then misses them.
# A long resend_period keeps it from publishing the state after the last step again, which it would
# answer by stepping on past `duration`; with a long lockstep_timeout a stalled graph waits rather
# than steps under the safe torque.
EXACT_RUN = ("stop_at_end:=false", "resend_period:=60.0", "lockstep_timeout:=60.0")
EXACT_MIXER = ("partner_timeout:=60.0",)  # and the mixer waits for a late controller rather than covers for it


def end_recorded_run(view: GraphView, nodes: Nodes, steps: int) -> None:
    """Wait for the sim's last step and for every reader to acknowledge its last messages, give the recorder RECORDER_GRACE_S, stop it, then the sim."""
    done = f"run complete: {steps} steps"
    view.wait(lambda: done in nodes.log("sim_node"), STEP_TIMEOUT, "the run to complete")
    # A reader that missed a /clock sample holds the later ones until the writer's next heartbeat (3 s):
    # a fixed grace after the last step is the likely cause of a bag that once lacked the tail of /clock.
    view.wait(lambda: ACKED in nodes.log("sim_node") or NOT_ACKED in nodes.log("sim_node"), STEP_TIMEOUT, "the readers' acknowledgements")
    view.spin_for(RECORDER_GRACE_S)
    assert nodes.stop("mcap_recorder") == 0
    nodes.stop("sim_node")


# --- 1. a controller dies and comes back ---------------------------------------------------------
PARTNER_TIMEOUT = 0.3  # s, the mixer's wait for a torque's partner: below the sim's resend_period and lockstep_timeout
LOCKSTEP_TIMEOUT = 3.0  # s, so that the mixer's policy, not the sim's watchdog, covers a silent controller
HOLD_STEPS = 20  # steps the mixer holds a silent controller's last torque
KILL_AT_NS = 400 * DT_NS  # after the force has settled at f_d (settling 0.16 s, README)
FAULT_NS = 600 * DT_NS  # long enough for the free normal axis to lose the force (a quarter period of m_r on k_e is ~0.5 s)
RECOVER_NS = 2000 * DT_NS  # after the mixer pairs the new torques again
# N: in 29 of 30 runs the force was within 0.003-0.13 N of f_d after RECOVER_NS; how close depends
# on how long the restarted controller ran before the mixer matched it (README "Known limits").
RECOVERED_N = 0.3
BACK = r"force_controller answers again after (\d+) step"  # the mixer's log line that ends a silence
RECORDED = f"matched a publisher of {m.TOPIC_TAU_F}"  # the recorder's log line for a new force controller
RECORDER_TAIL_NS = 100 * DT_NS  # the last states of a sim that exits may not reach the recorder
WALL_X = 1.6  # m, the configs' wall
MIN_ELBOW, MAX_REACH = 0.3, 1.77  # rad, m: the README's margins from the stretched arm (l1 + l2 = 1.8 m)


def test_force_controller_killed_and_restarted_mid_run(tmp_path):
    """SIGKILL force_controller mid-run: the mixer holds then zeroes its part, the arm stays bounded and recorded; restarted, it takes the force back to f_d."""
    sc = load_scenario(HJI)
    f_d = sc.force.f_d
    bag = tmp_path / "bag"
    nodes = Nodes(tmp_path)
    try:
        with probe() as p:
            view = ProbeView(p, nodes)
            nodes.start_recorded_graph(bag, (f"partner_timeout:={PARTNER_TIMEOUT}", f"hold_steps:={HOLD_STEPS}"), (LONG_RUN, f"lockstep_timeout:={LOCKSTEP_TIMEOUT}"))
            view.wait(lambda: view.t_ns >= 0, START_TIMEOUT, "the graph to connect")
            view.wait_sim_time(KILL_AT_NS, "the force to settle")
            nodes.kill("force_controller")
            killed_at, t_kill = time.monotonic(), view.t_ns
            zeroed = f"force_controller is silent: its part is zero after {HOLD_STEPS} held step(s)"
            view.wait(lambda: any(zeroed in msg for _, msg in view.of("/torque_mixer", killed_at)), STEP_TIMEOUT, "the mixer to report the silent controller")
            view.wait_sim_time(t_kill + FAULT_NS, "the loop to run on without the force controller")
            ended = len(re.findall(BACK, nodes.log("torque_mixer")))  # silences that ended before the restart (a slow start, say)
            recorded = nodes.log("mcap_recorder").count(RECORDED)
            nodes.start("force_controller")
            view.wait(lambda: len(re.findall(BACK, nodes.log("torque_mixer"))) > ended, START_TIMEOUT, "the restarted force controller to answer")
            view.wait(lambda: nodes.log("mcap_recorder").count(RECORDED) > recorded, START_TIMEOUT, "the recorder to match the restarted force controller")
            view.wait_sim_time(view.t_ns + RECOVER_NS, "the force to settle again")
            back_at = time.monotonic()
            view.wait(lambda: any(lvl != ERROR for lvl, _ in view.of("/torque_mixer", back_at)), 10.0, "a mixer report without the fault")
            stopped_at = time.monotonic()
            nodes.stop("sim_node")  # its exit status after SIGINT is not this test's business
            view.spin_for(RECORDER_GRACE_S)
            assert nodes.stop("mcap_recorder") == 0
        mixer_log = nodes.log("torque_mixer")
    finally:
        nodes.stop_all()

    # /diagnostics and the logs say what happened (up to the end of the run: a sim stopped mid-step
    # leaves the mixer with half a step): the mixer named the silent controller, held, zeroed.
    # (A controller that is merely late under load is reported the same way, for its own steps.)
    faults = [part for lvl, msg in view.of("/torque_mixer", killed_at, stopped_at) if lvl == ERROR for part in msg.split("; ")]
    assert any(part.startswith("force_controller is silent") for part in faults)
    assert all(re.fullmatch(r"(force|position)_controller is silent: (holding its last torque|its part is zero after \d+ held step\(s\))", part) for part in faults), faults
    assert "force_controller is silent: holding its last torque" in mixer_log
    # The mixer covers long before the sim's watchdog would; the watchdog is the backstop for a
    # graph that stalls (a kill can stall the other nodes for seconds), and if it trips it must
    # name the killed controller.
    sim_faults = [msg for lvl, msg in view.of("/sim_node", killed_at, stopped_at) if lvl == ERROR]
    assert all("force_controller silent)" in msg and "safe torque" in msg for msg in sim_faults), sim_faults

    msgs = by_topic(bag)
    states, pose = by_stamp(msgs[m.TOPIC_JOINT_STATES]), by_stamp(msgs[m.TOPIC_EE_POSE])
    f = {t: m.force_vector(w)[0] for t, w in by_stamp(msgs[m.TOPIC_WRENCH]).items()}
    tau_p, tau_f = by_stamp(msgs[m.TOPIC_TAU_P]), by_stamp(msgs[m.TOPIC_TAU_F])
    command = by_stamp(msgs[m.TOPIC_COMMAND])
    # The recorder kept recording through the fault and after it: every step, none missing.
    # The sim was interrupted mid-run: its last step, and the answers to it, may be incomplete.
    stamps = sorted(set(states) & set(pose) & set(f) & set(tau_p) & set(command))
    assert stamps == [k * DT_NS for k in range(len(stamps))] and len(states) - len(stamps) <= 1
    stamps = stamps[:-1]
    # Where the fault starts and ends: the first command that is tau_p alone follows HOLD_STEPS
    # held ones; the mixer's log counts the steps it covered until it paired the new torque (the
    # first silence that ended after the restart: a slow step at another time is a silence of its own).
    assert sc.mixer.torque_rate_limit == 0.0  # so that each command depends on its own stamp's torques only
    mixer = Mixer(sc.mixer)

    def mix(t: int, p_part: np.ndarray, f_part: np.ndarray) -> np.ndarray:
        return mixer.step(t / 1e9, p_part, f_part)

    zero0 = next(t for t in stamps if np.array_equal(m.effort(command[t]), mix(t, m.effort(tau_p[t]), np.zeros(2))))
    last_old = zero0 - (HOLD_STEPS + 1) * DT_NS  # the last step with the killed controller's torque
    covered = int(re.findall(BACK, mixer_log)[ended])
    first_paired = last_old + (covered + 1) * DT_NS
    assert covered > HOLD_STEPS, "the fault was too short to see the held torque zeroed"
    assert last_old >= KILL_AT_NS - DT_NS and first_paired - last_old > FAULT_NS // 2
    # At most the killed controller's last torque, which it published but did not get to the mixer.
    assert [t for t in tau_f if last_old < t <= last_old + FAULT_NS // 2] in ([], [last_old + DT_NS]), "a torque came from the killed controller"
    assert stamps[-1] - first_paired >= RECOVER_NS - RECORDER_TAIL_NS
    first_recorded = min(t for t in tau_f if t >= first_paired)

    # The mixer's policy, bit for bit (its saturation included), for both parts of each command:
    # a controller's torque if it came for the stamp, else its last one for HOLD_STEPS steps, then
    # zero. (The position controller, too, can be late under load.) Not in the bag: the killed
    # controller's last torque (lost with it, maybe) and the new one's first (sent before the
    # recorder matched it); those commands are taken as they are.
    parts = (tau_p, tau_f)
    held: list = [None, None]
    exact, silent, kinds = [True, True], [0, 0], {}
    for t in stamps:
        got = m.effort(command[t])
        if t not in tau_f and t in tau_p and (t == last_old or first_paired <= t < first_recorded):
            held, exact, silent, kinds[t] = [m.effort(tau_p[t]), np.subtract(got, m.effort(tau_p[t]))], [True, False], [0, 0], "paired, not recorded"
            continue
        for came in ((True, True), (True, False), (False, True)):
            if any(c and t not in parts[i] for i, c in enumerate(came)):
                continue
            values = [m.effort(parts[i][t]) if c else held[i] if silent[i] < HOLD_STEPS else np.zeros(2) for i, c in enumerate(came)]
            if any(v is None for v in values):
                continue
            if all(exact[i] or c for i, c in enumerate(came)):
                match = np.array_equal(got, mix(t, *values))
            else:
                match = np.allclose(got, mix(t, *values), rtol=1e-12, atol=1e-9)
            if match:
                break
        else:
            raise AssertionError(f"command at t = {t / 1e9} s: {got}, not the mixer's policy after {silent} silent step(s)")
        for i, c in enumerate(came):
            if c:
                held[i], exact[i], silent[i] = m.effort(parts[i][t]), True, 0
            else:
                silent[i] += 1
        kinds[t] = "paired" if came[1] else "held" if silent[1] <= HOLD_STEPS else "zeroed"
    fault = [kinds[t] for t in stamps if last_old < t < first_paired]
    assert fault == ["held"] * HOLD_STEPS + ["zeroed"] * (covered - HOLD_STEPS)
    assert kinds[first_paired].startswith("paired")
    assert [kinds[t] for t in stamps[-200:]] == ["paired"] * 200, "the force part is not back in the command"

    # Bounded and safe from the kill on: finite, clear of the stretched-arm singularity (the
    # README's |q2| > 0.3 rad, |r| < 1.77 m), no faster than the healthy start, the tool at the wall.
    since = [t for t in stamps if t >= last_old]
    q = np.array([states[t].position for t in since])
    dq = np.array([states[t].velocity for t in since])
    r = np.array([(pose[t].pose.position.x, pose[t].pose.position.y) for t in since])
    assert np.isfinite(q).all() and np.isfinite(dq).all() and np.isfinite(r).all()
    # The margins are the paper's 10 s path's: past about 14 s the path itself leaves them (README
    # "Stiffness"), and the sim runs on while the controller restarts, a slow restart for seconds.
    paper = np.array(since) <= round(sc.sim.duration * 1e9)
    worst = since[int(np.argmin(np.where(paper, np.abs(q[:, 1]), np.inf)))]
    where = (f"closest to the stretched arm at t = {worst / 1e9:.3f} s (killed at {last_old / 1e9:.3f} s, paired again at "
             f"{first_paired / 1e9:.3f} s), force part {kinds.get(worst, 'paired')} there")
    assert np.abs(q[paper, 1]).min() > MIN_ELBOW and np.linalg.norm(r[paper], axis=1).max() < MAX_REACH, where
    start = np.array([states[t].velocity for t in stamps if t < KILL_AT_NS - 100 * DT_NS])
    assert np.abs(dq).max() < np.abs(start).max(), "faster than the start transient of the healthy run"
    assert WALL_X - 0.1 < r[:, 0].min() and r[:, 0].max() < WALL_X + 0.1
    before = [f[t] - f_d for t in stamps if last_old - 100 * DT_NS <= t <= last_old]
    during = [f[t] - f_d for t in stamps if last_old < t < first_paired]
    after = [f[t] - f_d for t in stamps if t >= stamps[-1] - 200 * DT_NS]
    assert max(map(abs, before)) < 0.1, "the force had not settled before the kill"
    assert max(map(abs, during)) > 1.0, "the force did not move without its controller: the test shows nothing"
    assert max(map(abs, after)) < RECOVERED_N, "the force did not come back to f_d"


# --- 2. the sim dies and a new one starts ----------------------------------------------------------
SECOND_RUN_S = 1.0  # s of sim time


def test_sim_restarted_mid_run_and_the_controllers_start_fresh(tmp_path):
    """SIGKILL sim_node mid-run, start a new one: the controllers see time go back and reset; the second run equals the offline engine's, message for message."""
    bag = tmp_path / "bag"
    nodes = Nodes(tmp_path)
    try:
        with probe() as p:
            view = ProbeView(p, nodes)
            # One recorder for both runs: matched with the controllers long before the second one.
            nodes.start_recorded_graph(bag, EXACT_MIXER, (LONG_RUN,))
            view.wait(lambda: view.t_ns >= 0, START_TIMEOUT, "the graph to connect")
            view.wait_sim_time(500 * DT_NS, "the first run to get going")  # the network has grown by now
            nodes.kill("sim_node")
            nodes.start("sim_node", f"duration:={SECOND_RUN_S}", "extra_subscribers:=1", *EXACT_RUN)
            end_recorded_run(view, nodes, round(SECOND_RUN_S * 1e9) // DT_NS)
        logs = {name: nodes.log(name) for name in ("position_controller", "force_controller", "torque_mixer")}
        second_sim_log = nodes.log("sim_node")
    finally:
        nodes.stop_all()

    for name, log in logs.items():
        assert log.count("sim time went back") == 1, f"{name} did not reset exactly once:\n{log}"
        assert "rejected" not in log, f"{name} refused a message of the new run:\n{log}"
    assert "publishing its state again" not in second_sim_log, "a state of the second run was not answered at once"
    # A command of the first run still on its way when the sim was killed can reach the new sim, which
    # refuses it for its stamp ahead of the step (seen once: stamp 2.06 s at step 0). Such a stamp cannot
    # come from the second run, whose commands answer states the new sim has published; any other refusal
    # fails the test. The refusals by reason are the new sim's own counts, in its last /diagnostics
    # report (its log names one refusal a second at most), and they must add up to its log's total.
    reports = [s for rec in BagReader(bag).messages(topics=[TOPIC_DIAGNOSTICS]) for s in decode(rec).status if s.name == "/sim_node"]
    counts = {kv.key: int(kv.value) for kv in reports[-1].values if kv.key.startswith("rejected ")}
    total = re.search(r"(\d+) command\(s\) rejected", second_sim_log)
    assert counts["rejected total"] == (int(total[1]) if total else 0), (counts, second_sim_log)
    assert counts["rejected total"] == counts.get(f"rejected {m.TOPIC_COMMAND} future_stamp", 0), counts
    first, second = {}, {}
    for topic, msgs in by_topic(bag).items():
        stamps = [x.clock.sec * 10**9 + x.clock.nanosec if topic == m.TOPIC_CLOCK else m.stamp_ns(x) for x in msgs]
        back = [i for i in range(1, len(stamps)) if stamps[i] < stamps[i - 1]]
        assert len(back) == 1 and stamps[back[0]] == 0, f"{topic}: time should go back to 0 once, at the restart"
        first[topic], second[topic] = msgs[:back[0]], msgs[back[0]:]
    assert len(first[m.TOPIC_COMMAND]) >= 500
    assert_equal_runs(second, offline_messages(HJI, SECOND_RUN_S, tmp_path))


# --- 3. bad live parameter updates ---------------------------------------------------------------
# s of sim time: 7.5 s of wall time even at 2000 steps/s, so that the updates land mid-run and the
# probe is matched first. The sim waits for the recorder's /clock reader, not the probe's; a probe
# whose announcement the sim's participant missed is matched at Fast DDS's next discovery
# heartbeat, up to 3 s later. A 5 s run (2.6 s of wall time) once ended before that: the probe had
# matched the sim's writer, the writer not the probe, and no /clock came.
PARAMS_RUN_S = 15.0
SERVICE_TIMEOUT = 20.0  # s
# (node, values set together, words the reason must contain)
BAD_UPDATES = [
    ("force_controller", {"gamma": 0.0}, ("gamma",)),  # below the range
    ("force_controller", {"alpha": 20.0}, ("(3.8)", "alpha")),  # 20 - 2 * 3^2 != beta
    ("force_controller", {"controller": "pd"}, ("read-only", "controller")),
    ("force_controller", {"pd_p": 60}, ("type",)),  # an integer for a float
    ("force_controller", {"theta": 0.3, "gamma": -1.0}, ("gamma",)),  # atomically: the good one must not stick
    ("sim_node", {"wall_stiffness": -1.0}, ("wall_stiffness",)),
    ("sim_node", {"safe_torque": "brake"}, ("safe_torque",)),
    ("sim_node", {"lockstep_timeout": 0.0}, ("lockstep_timeout",)),
    ("sim_node", {"torque_limit": [2000.0]}, ("torque_limit",)),  # one value for two joints
    ("sim_node", {"dt": 0.01}, ("read-only", "dt")),
    ("sim_node", {"mode": "realtime"}, ("read-only", "mode")),
]


def service_call(p: Probe, clients: dict, srv_type, name: str, request):
    """Call service name from the probe (one client per service, kept for the test)."""
    if name not in clients:
        clients[name] = p.node.create_client(srv_type, name)
    return p.call(clients[name], request, SERVICE_TIMEOUT, f"the answer of {name}")


def test_bad_live_updates_during_a_run_are_rejected_and_change_nothing(tmp_path):
    """Bad SetParameters calls on force_controller and sim_node mid-run: each is refused with a reason, the values stay, and the run equals the offline engine's."""
    bag = tmp_path / "run"
    nodes = Nodes(tmp_path)
    clients: dict = {}
    try:
        with probe() as p:
            view = ProbeView(p, nodes)
            nodes.start_recorded_graph(bag, EXACT_MIXER, (f"duration:={PARAMS_RUN_S}", *EXACT_RUN))
            view.wait_sim_time(100 * DT_NS, "the run to start")
            t_first = view.t_ns
            for node, values, words in BAD_UPDATES:
                names = list(values)
                get = GetParameters.Request(names=names)
                old = [parameter_value_to_python(v) for v in service_call(p, clients, GetParameters, f"/{node}/get_parameters", get).values]
                msgs = [Parameter(n, value=v).to_parameter_msg() for n, v in values.items()]
                if len(msgs) == 1:
                    (result,) = service_call(p, clients, SetParameters, f"/{node}/set_parameters", SetParameters.Request(parameters=msgs)).results
                else:
                    result = service_call(p, clients, SetParametersAtomically, f"/{node}/set_parameters_atomically", SetParametersAtomically.Request(parameters=msgs)).result
                assert not result.successful, f"{node} accepted {values}"
                for word in words:
                    assert word in result.reason, f"{node} {values}: reason {result.reason!r} does not mention {word!r}"
                now = [parameter_value_to_python(v) for v in service_call(p, clients, GetParameters, f"/{node}/get_parameters", get).values]
                assert now == old, f"{node} {values}: the values changed from {old} to {now}"
            t_last = view.t_ns
            end_recorded_run(view, nodes, round(PARAMS_RUN_S * 1e9) // DT_NS)
            for client in clients.values():
                p.node.destroy_client(client)
    finally:
        nodes.stop_all()
    assert 0 < t_first < t_last < PARAMS_RUN_S * 1e9, "the updates were not made while the run was going"
    assert_equal_runs(by_topic(bag), offline_messages(HJI, PARAMS_RUN_S, tmp_path))


# --- 4. two hosts, the link cut and restored -------------------------------------------------------
# RFC 2544 benchmarking range: never routed, and only on the test's own veth pair.
HOST_A, HOST_B = "198.18.0.1", "198.18.0.2"
PREFIX = 24
WATCHDOG_TIMEOUT = 0.3  # s, the sim's lockstep_timeout across hosts
CUT_S = 3.0  # s of wall time without the link; well below the DDS participant lease (20 s)

# A monitor on the sim's host: the newest /clock (every 50 ms) and every /diagnostics status, as JSON lines.
MONITOR = r"""
import json, sys, time
import rclpy
from rclpy.executors import SingleThreadedExecutor
from diagnostic_msgs.msg import DiagnosticArray
from rosgraph_msgs.msg import Clock
from hybrid_force_control.messages import QOS

rclpy.init()
node = rclpy.create_node("fault_monitor")
latest = [None]
def on_clock(msg):
    latest[0] = msg.clock.sec * 10**9 + msg.clock.nanosec
def on_diagnostics(msg):
    for s in msg.status:
        print(json.dumps({"name": s.name, "level": ord(s.level), "message": s.message}), flush=True)
node.create_subscription(Clock, "/clock", on_clock, QOS)
node.create_subscription(DiagnosticArray, "/diagnostics", on_diagnostics, 100)
executor = SingleThreadedExecutor()
executor.add_node(node)
shown = time.monotonic()
try:
    while rclpy.ok():
        executor.spin_once(timeout_sec=0.01)
        if latest[0] is not None and time.monotonic() - shown > 0.05:
            print(json.dumps({"clock": latest[0]}), flush=True)
            shown = time.monotonic()
except (KeyboardInterrupt, Exception):  # SIGINT: rclpy shuts the context down
    pass
"""


class MonitorView(GraphView):
    """A GraphView from the MONITOR process's output, read by a thread."""

    def __init__(self, proc: subprocess.Popen, *nodes: Nodes) -> None:
        super().__init__(*nodes)
        self.thread = threading.Thread(target=self._read, args=(proc,), daemon=True)
        self.thread.start()

    def _read(self, proc: subprocess.Popen) -> None:
        for line in proc.stdout:
            try:
                record = json.loads(line)
            except json.JSONDecodeError:
                continue  # a log line of the monitor's own
            if "clock" in record:
                self.t_ns = record["clock"]
            else:
                self.on_status(record["name"], record["level"], record["message"])

    def spin(self, timeout: float) -> None:
        time.sleep(timeout)


def ip(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    return subprocess.run(["ip", *args], capture_output=True, text=True, timeout=30, check=check)


def wait_link_up(*links: tuple[str, str], timeout: float = 10.0) -> None:
    """Until each (namespace, link) has its carrier (operstate UP).

    A DDS participant created before that leaves the link out of its locators: it then announces
    only 127.0.0.1, and the other host hears it but can never reach it.
    """
    end = time.monotonic() + timeout
    while not all("state UP" in ip("-n", ns, "-o", "link", "show", "dev", link).stdout for ns, link in links):
        assert time.monotonic() < end, f"the veth pair did not come up within {timeout} s"
        time.sleep(0.02)


@pytest.fixture
def two_hosts():
    """Two network namespaces joined by a veth pair, A = 198.18.0.1 and B = 198.18.0.2, lo up in each; removed afterwards.

    Yields (namespace A, namespace B, A's end of the link).
    """
    if shutil.which("ip") is None:
        pytest.skip("needs iproute2's `ip` to create network namespaces")
    if os.geteuid() != 0:
        pytest.skip("needs root to create network namespaces")
    tag = f"hfc{os.getpid() % 100000}"
    ns_a, ns_b, link_a, link_b = f"{tag}a", f"{tag}b", f"{tag}va", f"{tag}vb"
    made = []
    try:
        for ns in (ns_a, ns_b):
            r = ip("netns", "add", ns, check=False)
            if r.returncode != 0:
                pytest.skip(f"cannot create a network namespace here: {r.stderr.strip()}")
            made.append(ns)
        ip("link", "add", link_a, "netns", ns_a, "type", "veth", "peer", "name", link_b, "netns", ns_b)
        for ns, link, addr in ((ns_a, link_a, HOST_A), (ns_b, link_b, HOST_B)):
            ip("-n", ns, "addr", "add", f"{addr}/{PREFIX}", "dev", link)
            ip("-n", ns, "link", "set", "lo", "up")
            ip("-n", ns, "link", "set", link, "up")
        wait_link_up((ns_a, link_a), (ns_b, link_b))
        yield ns_a, ns_b, link_a
    finally:
        for ns in made:
            ip("netns", "del", ns, check=False)
        left = ip("netns", "list", check=False).stdout
        assert not any(ns in left.split() for ns in made), f"network namespaces left behind: {left}"


def host_env(peer: str) -> dict[str, str]:
    """Discovery across the veth: subnet range (multicast on the link) plus the peer as a static peer.

    UDPv4 only: Fast DDS's shared-memory transport would otherwise be free to carry data between
    the namespaces (they share /dev/shm), past the link the test cuts.
    """
    env = ros_environment()
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "SUBNET"
    env["ROS_STATIC_PEERS"] = peer
    env["FASTDDS_BUILTIN_TRANSPORTS"] = "UDPv4"
    return env


def test_sim_on_another_host_link_cut_and_restored(tmp_path, two_hosts):
    """Sim on host A, controllers and mixer on host B, DDS over UDP: the run makes progress, a cut link trips the sim's watchdog, a restored one resumes the loop."""
    ns_a, ns_b, link_a = two_hosts
    sim_host = Nodes(tmp_path, ["ip", "netns", "exec", ns_a], host_env(HOST_B))
    control_host = Nodes(tmp_path, ["ip", "netns", "exec", ns_b], host_env(HOST_A))
    try:
        monitor = subprocess.Popen(["ip", "netns", "exec", ns_a, sys.executable, "-c", MONITOR], stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                                   env=sim_host.env, text=True, start_new_session=True)
        sim_host.everything.append(monitor)
        view = MonitorView(monitor, sim_host, control_host)
        for name in ("position_controller", "force_controller", "torque_mixer"):
            control_host.start(name)
        # /clock with every step, so that the monitor counts the watchdog's single steps.
        sim_host.start("sim_node", LONG_RUN, f"lockstep_timeout:={WATCHDOG_TIMEOUT}", f"clock_period:={DT_NS / 1e9}")
        view.wait(lambda: view.t_ns >= 0, START_TIMEOUT, "the graph to connect across the hosts")
        view.wait_sim_time(300 * DT_NS, "progress across the hosts")
        assert [msg for lvl, msg in view.of("/sim_node") if lvl == ERROR] == [], "the watchdog tripped on a healthy link"

        ip("-n", ns_a, "link", "set", link_a, "down")
        cut_at = time.monotonic()
        view.wait(lambda: any(lvl == ERROR for lvl, _ in view.of("/sim_node", cut_at)), 15.0, "the sim's watchdog to report the cut")
        tripped_at, t_tripped = time.monotonic(), view.t_ns
        time.sleep(max(CUT_S - (tripped_at - cut_at), 1.0))
        faults = [msg for lvl, msg in view.of("/sim_node", cut_at) if lvl == ERROR]
        assert "safe torque" in faults[-1] and "position_controller and force_controller silent" in faults[-1], faults[-1]
        # Without commands only the watchdog steps the plant: one step per lockstep_timeout.
        safe_steps, waited = (view.t_ns - t_tripped) // DT_NS, time.monotonic() - tripped_at
        assert 1 <= safe_steps <= waited / WATCHDOG_TIMEOUT + 2, f"{safe_steps} steps in {waited:.1f} s without the link"

        ip("-n", ns_a, "link", "set", link_a, "up")
        restored_at = time.monotonic()
        # 300 steps cannot come from the watchdog (one per 0.3 s) within STEP_TIMEOUT: the loop is back.
        view.wait_sim_time(view.t_ns + 300 * DT_NS, "the loop to resume after the link came back")

        def cleared() -> bool:
            reports = view.of("/sim_node", restored_at)
            return bool(reports) and reports[-1][0] != ERROR

        view.wait(cleared, 15.0, "the sim's watchdog fault to clear")
        sim_log = sim_host.log("sim_node")
    finally:
        sim_host.stop_all()
        control_host.stop_all()
    assert "stepping under the safe torque" in sim_log and "commands are back at t = " in sim_log
