"""Composed mode: every node of the graph in one process, spun by one executor (`hfc run --composed`).

The nodes are the same classes that the executables run (sim_node, position_controller,
force_controller, torque_mixer and, when a bag is asked for, mcap_recorder), built in the
graph's start order in one rclpy context. Each node gets, as its own `cli_args`, exactly the
ROS arguments its process would get in the separate-process graph (graph.node_arguments):
`--ros-args --params-file CONFIG -p NODE:KEY:=VALUE`, so rclpy loads the same parameter file,
the same overrides win, and the node names and topics are the same. One executor loop instead
of five, and no middleware between the nodes: they hand each other the graph's messages within
the process (hybrid_force_control.intraprocess, what rclcpp's intra-process communication is to
C++ nodes), and publish to the middleware only for subscribers in other processes. In lockstep
the executor spins every node but the recorder: the graph's messages reach its writer at their
publish, and what it takes from the middleware (/rosout, /parameter_events, /diagnostics,
/clock) a timer takes in batches (_take_in_batches).

The sim ends the run (stop_at_end); the recorder then takes what is still queued and
finalizes the bag, as it does on SIGINT when it is a process of its own. SIGINT or SIGTERM
cancel the sim's run the same way: the bag is finalized, then KeyboardInterrupt is raised.
"""
from __future__ import annotations

import os
import signal
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from hybrid_force_control import intraprocess
from hybrid_force_control.graph import LOOP_NODES, mode_environment, node_arguments, restore_environment, run_overrides, set_environment
from hybrid_force_control.messages import INTRAPROCESS_TOPICS
from hybrid_force_control.params import ConfigError
from hybrid_force_control.ros_params import take_waiting

# The default executor, measured with benchmarks/composed_executors.py on this project's 2-core
# machine (shared, load average 0.6-0.8 during the measurement): paper scenario
# config/paper_rbfln_hji.yaml, 10 s, 10 000 lockstep steps, steps/s, median (range) of 3 runs,
# with the nodes' messages handed over within the process (intraprocess):
#   executor                       no bag              --bag (recorder in the loop)
#   events  (EventsExecutor)       6421 (6368-6532)    4798 (4649-4900)
#   single  (SingleThreaded)       3979 (3888-4074)    3297 (3278-3341)
# The EventsExecutor is 1.5-1.6x faster. With either, the recorded bag equals the offline engine's
# message for message (test/test_composed.py). The SingleThreadedExecutor rebuilds its wait set
# of every entity of the five nodes (parameter services, /clock subscriptions, timers) at every
# wait; the hub's tasks hand out up to 64 messages per wait, but its timers and the middleware's
# topics (/clock, /rosout, /parameter_events, /diagnostics) still wake it. Before the hub, when it
# also woke for each of the graph's messages, it ran 680 and 422 steps/s against the
# EventsExecutor's 6046 and 3744 (the same measurement). The SingleThreadedExecutor has also
# missed wake-ups (see ros_params.take_waiting): in an earlier measurement a command once sat
# unseen until the sim's resend_period (0.5 s) ran out.
EXECUTORS = ("events", "single")
DEFAULT_EXECUTOR = "events"
SPIN_SLICE_S = 0.1  # s of wall time between progress reports, and per spin call of the SingleThreadedExecutor
MONITOR = "hfc_run_monitor"
INTERRUPTED = 130  # the sim's status when SIGINT or SIGTERM ended its run, as hfc's exit status
LOG_FILE = "composed.log"  # in <bag>.logs/, all nodes' logs (the graph has one file per node there)


@dataclass
class ComposedRun:
    """Outcome of one composed run."""

    bag: Path | None
    logs: Path | None
    executor: str
    steps: int = 0  # steps the sim integrated
    returncodes: dict[str, int] = field(default_factory=dict)
    wall_s: float = 0.0  # s, from the first node's construction to the finalized bag
    stepping_s: float = 0.0  # s, from the sim's start (graph connected) to its end

    @property
    def steps_per_s(self) -> float:
        return self.steps / self.stepping_s if self.stepping_s > 0 else 0.0


def make_executor(name: str, context):
    """The executor called `name` (see EXECUTORS) for context."""
    if name == "events":
        from rclpy.experimental import EventsExecutor

        return EventsExecutor(context=context)
    if name == "single":
        from rclpy.executors import SingleThreadedExecutor

        return SingleThreadedExecutor(context=context)
    raise ConfigError(f"unknown executor {name!r} (known: {', '.join(EXECUTORS)})")


def _take_in_batches(host, recorder) -> None:
    """Lockstep: drive the recorder from steady-clock timers of host, a node the executor spins,
    instead of spinning the recorder itself.

    Spun, the recorder gets a callback of its own for every message, 8 per lockstep step. Its
    messages now wait in their queues and are taken every BATCH_S in one go
    (ros_params.take_waiting), as the recorder's own process takes them, with their MessageInfo,
    so the bag has the publishers' source timestamps. The recorder's discovery timer moves to
    host with it. Not in real time: a batch holds the sim's timer (with 10 ms batches, 273 of
    5000 periods were late, against 28 per message; with 1 ms batches 35-776 against 24-185 in
    6 alternating runs; under SCHED_FIFO, two alternating runs each: 10 ms batches 176 and 468,
    2 ms batches 39 and 161, per message 0 and 125).
    """
    from rclpy.clock import Clock, ClockType

    from hybrid_force_control.mcap_recorder_node import BATCH_S

    clock = Clock(clock_type=ClockType.STEADY_TIME)
    host.create_timer(BATCH_S, lambda: take_waiting(recorder), clock=clock)
    host.create_timer(recorder.discovery_period, recorder.discover, clock=clock)


def _recorder_for(executor: str, mode: str) -> type:
    """The recorder node class for `executor` in `mode`.

    In real time the executor spins the recorder. rclpy 7.1.6's EventsExecutor fails
    (SystemError: null argument to internal routine, before the callback runs) on any
    subscription whose callback takes the MessageInfo, which the recorder's does, for the
    publisher's source timestamp. Under it the recorder's callbacks then take the message only;
    the bag's publish_time is the receive time, as the bag writer does for any message without
    a source timestamp. Everything else is the recorder's own.
    """
    from hybrid_force_control.mcap_recorder_node import McapRecorder

    if mode == "lockstep" or executor != "events":
        return McapRecorder

    from rclpy.subscription import Subscription

    class MessageOnlyRecorder(McapRecorder):
        def create_subscription(self, *args, **kwargs) -> Subscription:
            sub = super().create_subscription(*args, **kwargs)
            if sub._callback_type is Subscription.CallbackType.WithMessageInfo:  # rclpy's own check of the signature
                takes_info = sub.callback
                sub.callback = lambda data: takes_info(data, {})
            return sub

    return MessageOnlyRecorder


def _node_classes(executor: str, mode: str) -> dict[str, Callable]:
    from hybrid_force_control.container import node_classes

    return {"mcap_recorder": _recorder_for(executor, mode), **node_classes()}


def _logging_arguments(logs: Path | None) -> list[str]:
    """Process-wide ROS arguments for logging: with a bag, every node logs to one file in its
    .logs directory and not to the terminal (the graph's nodes log to their files there);
    without, warnings and errors go to the terminal."""
    if logs is not None:
        return ["--ros-args", "--disable-stdout-logs"]
    return ["--ros-args", "--log-level", "warn"]


def _name_log_file(logs: Path) -> None:
    """rcl names its log file <executable>_<pid>_<ms>.log; call it LOG_FILE once it is closed."""
    files = sorted(logs.glob(f"*_{os.getpid()}_*.log"), key=lambda p: p.stat().st_mtime)
    if files:
        files[-1].replace(logs / LOG_FILE)


def run_composed(
    config: str | Path,
    bag: str | Path | None = None,
    mode: str = "lockstep",
    progress: Callable[[float], None] | None = None,
    overrides: dict[str, list[str]] | None = None,
    executor: str = DEFAULT_EXECUTOR,
) -> ComposedRun:
    """Run the scenario file with every node in this process, recording to `bag` if given.

    overrides holds extra `key:=value` parameter assignments per node, as for graph.run_graph.
    progress(t) is called with the sim time in seconds about every SPIN_SLICE_S of wall time.
    Raises ConfigError if a node refuses its parameters or the sim does not finish cleanly,
    KeyboardInterrupt on SIGINT or SIGTERM (after the bag is finalized).
    """
    import rclpy
    from rclpy.signals import SignalHandlerOptions

    if executor not in EXECUTORS:
        raise ConfigError(f"unknown executor {executor!r} (known: {', '.join(EXECUTORS)})")
    config = Path(config).resolve()
    bag = Path(bag).resolve() if bag is not None else None
    logs = None
    if bag is not None:
        if bag.exists():
            raise ConfigError(f"bag {bag} already exists")
        logs = bag.parent / f"{bag.name}.logs"
        logs.mkdir(parents=True, exist_ok=True)
    overrides = overrides or {}
    loop = run_overrides(overrides, mode, extra_subscribers=int(bag is not None))
    args = {name: node_arguments(name, config, loop[name]) for name in LOOP_NODES}  # the sim last
    if bag is not None:
        # In real time the recorder writes rosbag2's fastwrite preset unless told otherwise: on the
        # loop's thread, each close of a 1 MiB zstd chunk (11-16 ms) was a missed deadline.
        preset = ["storage_preset_profile:=fastwrite"] if mode == "realtime" else []
        recorder_args = [*preset, *overrides.get("mcap_recorder", []), f"bag_path:={bag}"]
        args = {"mcap_recorder": node_arguments("mcap_recorder", config, recorder_args), **args}
    classes = _node_classes(executor, mode)
    result = ComposedRun(bag=bag, logs=logs, executor=executor)

    # Like the recorder's own main, a stop signal does not tear the nodes down at once: it ends
    # the sim's run (its `done`, which stops its stepping), and the recorder still takes what is
    # queued. Not Future.cancel(): in rclpy 7.1.6 a cancelled future is not done().
    nodes: dict = {}
    interrupted = threading.Event()

    def on_signal(*_: object) -> None:
        interrupted.set()
        sim = nodes.get("sim_node")
        if sim is not None and not sim.done.done():
            sim.done.set_result(INTERRUPTED)

    previous = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
    # The logs' directory and the mode's variables (graph.mode_environment), for this run only:
    # rclpy.init reads them.
    environment = {**({"ROS_LOG_DIR": str(logs)} if logs is not None else {}), **mode_environment(mode)}
    saved_environment = set_environment(environment)
    context = rclpy.Context()
    started = time.monotonic()
    try:
        rclpy.init(args=_logging_arguments(logs), context=context, signal_handler_options=SignalHandlerOptions.NO)
        hub = intraprocess.install(context, INTRAPROCESS_TOPICS)
        for name, cli_args in args.items():
            if interrupted.is_set():
                raise KeyboardInterrupt
            try:
                nodes[name] = classes[name](context=context, cli_args=cli_args)
            except ConfigError as exc:
                raise ConfigError(f"{name}: {exc}") from exc
        sim, recorder = nodes["sim_node"], nodes.get("mcap_recorder")
        monitor = _Monitor(rclpy.create_node(MONITOR, context=context), sim, progress)
        nodes[MONITOR] = monitor.node
        spinner = make_executor(executor, context)
        batched = recorder is not None and mode == "lockstep"
        for node in nodes.values():
            if not (batched and node is recorder):
                spinner.add_node(node)
        if batched:
            _take_in_batches(monitor.node, recorder)
        hub.attach(spinner, monitor.node, failed=lambda: sim.done.done() or sim.done.set_result(1))
        # The EventsExecutor returns only once the future is done, whatever the timeout, while
        # callbacks keep coming; the slices matter for the SingleThreadedExecutor.
        while not sim.done.done():
            spinner.spin_until_future_complete(sim.done, timeout_sec=SPIN_SLICE_S)
        if hub.error is not None:
            raise hub.error
        ended = time.monotonic()
        if monitor.stepping_since is not None:
            result.stepping_s = ended - monitor.stepping_since
        if progress is not None:
            progress(sim.sim.t_ns / 1e9)
        if recorder is not None:
            from hybrid_force_control.mcap_recorder_node import DRAIN_LIMIT_S, DRAIN_QUIET_S

            drain_from = time.monotonic()  # quiet counts from here, even if a callback held the executor
            deadline = drain_from + DRAIN_LIMIT_S
            while time.monotonic() - max(recorder.last_message_at, drain_from) < DRAIN_QUIET_S and time.monotonic() < deadline:
                spinner.spin_once(timeout_sec=0.02)
            take_waiting(recorder)  # what came after the timer's last take
        spinner.shutdown()
        result.steps = sim.sim.k
        result.returncodes = {name: 0 for name in nodes if name != MONITOR}
        result.returncodes["sim_node"] = int(sim.done.result() or 0)
    finally:
        recorder = nodes.get("mcap_recorder")
        if recorder is not None:
            recorder.close()
            log = recorder.get_logger().warn if any(recorder.lost.values()) else recorder.get_logger().info
            for line in recorder.summary():
                log(line)
        for node in reversed(list(nodes.values())):
            node.destroy_node()
        rclpy.try_shutdown(context=context)
        intraprocess.uninstall(context)
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        restore_environment(saved_environment)
        if logs is not None:
            _name_log_file(logs)
    result.wall_s = time.monotonic() - started
    if interrupted.is_set():
        raise KeyboardInterrupt
    if result.returncodes["sim_node"] != 0:
        where = f"; see {logs / LOG_FILE}" if logs is not None else ""
        raise ConfigError(f"sim_node ended with status {result.returncodes['sim_node']}{where}")
    return result


class _Monitor:
    """hfc's own node in the run (run_graph has one too): notes when the sim starts stepping and
    reports progress, on steady-clock timers, never on a topic, so it adds nothing to the loop."""

    START_POLL_S = 0.002  # s, how closely the start of stepping is timed

    def __init__(self, node, sim, progress: Callable[[float], None] | None) -> None:
        from rclpy.clock import Clock, ClockType

        self.node, self.sim, self.progress = node, sim, progress
        self.clock = Clock(clock_type=ClockType.STEADY_TIME)
        self.stepping_since: float | None = None
        self.timer = node.create_timer(self.START_POLL_S, self.wait_for_start, clock=self.clock)

    def wait_for_start(self) -> None:
        if not self.sim.running:
            return
        self.stepping_since = time.monotonic()
        self.timer.cancel()
        if self.progress is not None:
            self.node.create_timer(SPIN_SLICE_S, lambda: self.progress(self.sim.sim.t_ns / 1e9), clock=self.clock)
