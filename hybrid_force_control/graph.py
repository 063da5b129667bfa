"""Start the node graph as separate processes, the way `ros2 run` would, record it and stop it.

Each node is started from <prefix>/lib/hybrid_force_control/<name>, the executable that
`ros2 run hybrid_force_control <name>` runs, found through the ament index, with
`--ros-args --params-file CONFIG`. The recorder starts first and the sim waits until the
recorder and every controller are connected, so the bag holds the run from its first step.
A group (`hfc run --group sim_node,torque_mixer`) runs its nodes in one process, the
`container` executable (hybrid_force_control.container); its log is <a>+<b>.log.
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Sequence

from hybrid_force_control.params import ConfigError
from hybrid_force_control.timebase import realtime_environment

PACKAGE = "hybrid_force_control"
NODES = ("mcap_recorder", "position_controller", "force_controller", "torque_mixer", "sim_node")
CONTAINER = "container"
STOP_GRACE_S = 1.0  # s, for the recorder to take the last messages after the sim ends
STOP_TIMEOUT_S = 10.0  # s, for a node to exit after SIGINT before it is killed
STACKS_SIGNAL = signal.SIGUSR1  # a node writes every thread's Python stack to its log on this (ros_params.dump_stacks_on_signal)
STACKS_WAIT_S = 1.0  # s from STACKS_SIGNAL to SIGKILL


def ros_environment() -> dict[str, str]:
    """This process's environment, with the venv as ament prefix if none is set."""
    env = dict(os.environ)
    if not env.get("AMENT_PREFIX_PATH"):
        env["AMENT_PREFIX_PATH"] = sys.prefix
    return env


def mode_environment(mode: str) -> dict[str, str]:
    """What a run in `mode` adds to this process's environment, for its processes and its own
    participant: in real time, timebase.realtime_environment's variables (Fast DDS without
    shared memory)."""
    return realtime_environment(os.environ) if mode == "realtime" else {}


def set_environment(values: dict[str, str]) -> dict[str, str | None]:
    """Put values into os.environ (rclpy.init and the middleware's first participant read it);
    what they replaced, for restore_environment."""
    saved = {k: os.environ.get(k) for k in values}
    os.environ.update(values)
    return saved


def restore_environment(saved: dict[str, str | None]) -> None:
    for k, v in saved.items():
        if v is None:
            os.environ.pop(k, None)
        else:
            os.environ[k] = v


def stop_processes(procs: Sequence[subprocess.Popen], sig: int = signal.SIGINT, timeout: float = STOP_TIMEOUT_S) -> list[int]:
    """Send sig to every process still running, in order; wait for all of them together for
    up to timeout s; return their exit codes.

    A process still running then gets STACKS_SIGNAL, on which a node writes where each of its
    threads is to its log, and SIGKILL STACKS_WAIT_S later (exit code -9): the log says where
    it hung. (A process without the handler ends on STACKS_SIGNAL itself.)"""
    for p in procs:
        if p.poll() is None:
            p.send_signal(sig)
    deadline = time.monotonic() + timeout
    stuck = []
    for p in procs:
        try:
            p.wait(timeout=max(deadline - time.monotonic(), 0.1))
        except subprocess.TimeoutExpired:
            stuck.append(p)
    if stuck:
        for p in stuck:
            p.send_signal(STACKS_SIGNAL)
        time.sleep(STACKS_WAIT_S)
        for p in stuck:
            p.kill()
            p.wait()
    return [p.returncode for p in procs]


def executable(name: str, env: dict[str, str] | None = None) -> Path:
    """<prefix>/lib/hybrid_force_control/<name>, resolved as `ros2 run` resolves it."""
    env = env or ros_environment()
    for prefix in env["AMENT_PREFIX_PATH"].split(os.pathsep):
        marker = Path(prefix, "share", "ament_index", "resource_index", "packages", PACKAGE)
        if marker.is_file():
            path = Path(prefix, "lib", PACKAGE, name)
            if not os.access(path, os.X_OK):
                raise ConfigError(f"{path} is missing or not executable; reinstall the package")
            return path
    raise ConfigError(f"package {PACKAGE} is not in the ament index of AMENT_PREFIX_PATH={env['AMENT_PREFIX_PATH']}")


def node_arguments(name: str, params_file: Path, overrides: Sequence[str] = (), ros_args: Sequence[str] = ()) -> list[str]:
    """The ROS arguments node `name` is started with: the parameter file, further ROS
    arguments such as remaps, and `-p name:key:=value` overrides. The same list is a process's
    command line (the graph) or a node's cli_args (composed mode)."""
    argv = ["--ros-args", "--params-file", str(params_file), *ros_args]
    for o in overrides:
        argv += ["-p", f"{name}:{o}"]  # node-qualified, so it wins over the file's node block
    return argv


LOOP_NODES = ("position_controller", "force_controller", "torque_mixer", "sim_node")  # the nodes that declare PacingParams


def run_overrides(overrides: dict[str, list[str]], mode: str, extra_subscribers: int) -> dict[str, list[str]]:
    """Each loop node's overrides for a run, sim last: the user's, then the pacing, and for the sim
    the recorder's subscriptions."""
    out = {name: [*overrides.get(name, []), f"mode:={mode}"] for name in LOOP_NODES}
    out["sim_node"].append(f"extra_subscribers:={extra_subscribers}")
    return out


RECORDER_REALTIME_PRIORITY = 40  # the recorder's SCHED_FIFO priority in real time: below the loop nodes' 50


def recorder_overrides(mode: str) -> list[str]:
    """The recorder's overrides for a run in pacing `mode`, before the user's: in real time a
    priority below the loop's. At the loop's own priority, three 5 s runs across processes missed
    5, 68 and 6 periods of 5000 (jitter p99 0.29-0.69 ms), against 0, 4 and 2 (0.09-0.13 ms) at
    40; in lockstep a recorder below the loop lost 27 messages of one topic in a CI run of the
    force controller's kill test."""
    return [f"thread_priority:={RECORDER_REALTIME_PRIORITY}"] if mode == "realtime" else []


@dataclass
class GraphRun:
    """Outcome of one graph run."""

    bag: Path
    logs: Path
    returncodes: dict[str, int] = field(default_factory=dict)
    wall_s: float = 0.0
    warnings: list[str] = field(default_factory=list)  # nodes that did not stop cleanly


class Graph:
    """The node processes of one run; a context manager that never leaves one behind."""

    def __init__(self, config: Path, logs: Path, env: dict[str, str] | None = None) -> None:
        self.config = config
        self.logs = logs
        self.env = env or ros_environment()
        self.procs: dict[str, subprocess.Popen] = {}  # by process label: the node name, or a group's names joined by '+'
        self.members: dict[str, tuple[str, ...]] = {}  # the nodes of each process

    def start(self, name: str, overrides: Sequence[str] = (), ros_args: Sequence[str] = (), params_file: Path | None = None) -> subprocess.Popen:
        """Start node `name` with the scenario file (or params_file), `-p name:key:=value`
        overrides and further ROS arguments such as remaps."""
        argv = [str(executable(name, self.env)), *node_arguments(name, params_file or self.config, overrides, ros_args)]
        return self._spawn((name,), argv)

    def start_group(self, overrides: dict[str, Sequence[str]]) -> subprocess.Popen:
        """Start the nodes that are the keys of overrides in one container process, each with its overrides."""
        names = tuple(overrides)
        argv = [str(executable(CONTAINER, self.env)), "--nodes", ",".join(names), *node_arguments(names[0], self.config, overrides[names[0]])]
        for name in names[1:]:
            argv += [arg for o in overrides[name] for arg in ("-p", f"{name}:{o}")]
        return self._spawn(names, argv)

    def _spawn(self, names: tuple[str, ...], argv: list[str]) -> subprocess.Popen:
        label = "+".join(names)
        log = open(self.logs / f"{label}.log", "wb")
        self.procs[label] = subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT, env=self.env, start_new_session=True)
        self.members[label] = names
        log.close()
        return self.procs[label]

    def log_of(self, name: str) -> Path:
        """The log file of the process that runs node `name`."""
        return self.logs / f"{next(label for label, names in self.members.items() if name in names)}.log"

    def stop(self) -> dict[str, int]:
        """SIGINT every node still running, wait, kill what does not exit; return exit codes."""
        codes = stop_processes(list(self.procs.values()))
        return {n: code for label, code in zip(self.procs, codes) for n in self.members[label]}

    def __enter__(self) -> Graph:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


def run_graph(
    config: str | Path,
    bag: str | Path,
    mode: str = "lockstep",
    progress: Callable[[float], None] | None = None,
    overrides: dict[str, list[str]] | None = None,
    groups: Sequence[Sequence[str]] = (),
) -> GraphRun:
    """Run the scenario file through the graph, recording every topic to `bag`.

    progress(t) is called with the sim time in seconds as /clock advances. overrides holds
    extra `key:=value` parameter assignments per node. Each of groups names nodes that share
    one process (check_groups); every other node has a process of its own.
    Raises ConfigError if the sim does not finish cleanly; the node logs say why.
    """
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions
    from rosgraph_msgs.msg import Clock

    from hybrid_force_control.messages import QOS, TOPIC_CLOCK

    groups = check_groups(groups)
    config, bag = Path(config).resolve(), Path(bag).resolve()
    if bag.exists():
        raise ConfigError(f"bag {bag} already exists")
    logs = bag.parent / f"{bag.name}.logs"
    logs.mkdir(parents=True, exist_ok=True)
    result = GraphRun(bag=bag, logs=logs)
    started = time.monotonic()
    overrides = overrides or {}
    # The mode's variables go into this process's environment, for its own participant (the
    # monitor's) and, through ros_environment(), for the processes it starts: in real time no
    # participant of the run maps a shared-memory port.
    saved_environment = set_environment(mode_environment(mode))
    env = ros_environment()
    context = rclpy.Context()
    try:
        # No rclpy signal handlers here: Ctrl-C must raise KeyboardInterrupt so the nodes get stopped.
        rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)
        monitor = rclpy.create_node("hfc_run_monitor", context=context)
        if progress is not None:
            monitor.create_subscription(Clock, TOPIC_CLOCK, lambda msg: progress(msg.clock.sec + msg.clock.nanosec * 1e-9), QOS)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(monitor)
        with Graph(config, logs, env=env) as graph:
            graph.start("mcap_recorder", [*recorder_overrides(mode), *overrides.get("mcap_recorder", []), f"bag_path:={bag}"])
            node_overrides = run_overrides(overrides, mode, extra_subscribers=1)  # the sim last: its process starts the run
            grouped = {name: group for group in groups for name in group}
            sim = None
            for name in node_overrides:
                if name not in grouped:
                    proc = graph.start(name, node_overrides[name])
                elif name == grouped[name][-1]:  # a group starts with its last member's turn
                    proc = graph.start_group({n: node_overrides[n] for n in grouped[name]})
                else:
                    continue
                if name == "sim_node" or "sim_node" in grouped.get(name, ()):
                    sim = proc
            while sim.poll() is None:
                executor.spin_once(timeout_sec=0.1)
                dead = [n for n, p in graph.procs.items() if p.poll() is not None and p is not sim]
                if dead:
                    raise ConfigError(f"{', '.join(dead)} exited during the run; see {logs}")
            end = time.monotonic() + STOP_GRACE_S
            while time.monotonic() < end:
                executor.spin_once(timeout_sec=0.05)
            result.returncodes = graph.stop()
        monitor.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)
        restore_environment(saved_environment)
    result.wall_s = time.monotonic() - started
    for label, names in graph.members.items():  # the run is in the bag; a node that did not stop cleanly is worth a word
        code, log = result.returncodes.get(names[0]), graph.logs / f"{label}.log"
        if code in (-signal.SIGKILL, -STACKS_SIGNAL):  # the latter: it had no handler left, so it was exiting
            result.warnings.append(f"{label} did not exit within {STOP_TIMEOUT_S:g} s of SIGINT and was killed; see {log}"
                                   + (", which ends with where its threads were" if code == -signal.SIGKILL else ""))
        elif code and "sim_node" not in names:
            result.warnings.append(f"{label} exited with status {code}; see {log}")
    result.warnings += recorder_warnings(graph.log_of("mcap_recorder"))
    if result.returncodes.get("sim_node") != 0:
        log = graph.log_of("sim_node")
        raise ConfigError(f"sim_node exited with status {result.returncodes.get('sim_node')}{last_error(log)}; see {log}")
    return result


def recorder_warnings(log: Path) -> list[str]:
    """Warnings of what the recorder's log says the bag lacks: the messages the middleware lost
    (dropped from their publisher's history before the recorder took them), and the recorder's
    stalls, after which some messages may have been lost without a report."""
    from hybrid_force_control.mcap_recorder_node import STALL_S, losses_in_log, stalls_in_log

    try:
        text = log.read_text(errors="replace")
    except OSError:
        return []
    warnings = []
    lost, stalls = losses_in_log(text), stalls_in_log(text)
    if lost:
        topics = ", ".join(f"{topic} {n}" for topic, n in lost.items())
        warnings.append(f"the bag lacks {sum(lost.values())} messages that the middleware lost before the recorder took them ({topics}); see {log}")
    if stalls:
        warnings.append(f"the recorder's process stalled {stalls[0]} time(s) for over {STALL_S:g} s, the longest for {stalls[1]:.1f} s: after such a "
                        f"stall the middleware may deliver a publisher's messages to it no more, unreported (README \"Recording\"); see {log}")
    return warnings


def last_error(log: Path) -> str:
    """': <message>' of the sim's last ERROR line in log (the reason it stopped), or ''."""
    try:
        lines = log.read_text(errors="replace").splitlines()
    except OSError:
        return ""
    errors = [line.split("[sim_node]: ", 1)[1] for line in lines if line.startswith("[ERROR]") and "[sim_node]: " in line]
    return f": {errors[-1]}" if errors else ""


def check_groups(groups: Sequence[Sequence[str]]) -> list[tuple[str, ...]]:
    """groups as tuples in the graph's start order, checked: the nodes a container holds, each in one group."""
    from hybrid_force_control.container import node_classes

    known, seen, out = tuple(node_classes()), set(), []
    for group in groups:
        unknown = [n for n in group if n not in known]
        if unknown:
            raise ConfigError(f"--group: unknown node {', '.join(unknown)} (a group holds some of {', '.join(known)}; the recorder has its own process)")
        if len(group) < 2 or seen & set(group) or len(set(group)) != len(group):
            raise ConfigError(f"--group {','.join(group)}: a group needs two or more nodes, each in one group only")
        seen |= set(group)
        out.append(tuple(n for n in known if n in group))
    return out
