"""Zero-compute lockstep floor: the stack's topology and message types with empty callbacks.

A sim publishes /joint_states, /ft_sensor/wrench and /ee_pose for step k, and /clock every
clock_period (as the stack's sim, SimParams.clock_at); every node runs on use_sim_time, so
takes /clock as the stack's nodes do; a position
responder answers /joint_states with a JointState torque on /position_controller/torque; a
force responder answers with /force_controller/torque and /force_controller/state once it has
both the state and the wrench of step k; a mixer pairs the two torques by stamp and publishes
/joint_torque_command; the sim publishes step k+1 when the command of step k arrives. An
optional recorder subscribes to all eight topics and drops what it takes; the sim's process also
holds the stack's unspun watchdog subscriptions to both torques. Nothing is computed:
what is left is rclpy, serialisation and DDS, the floor that the stack's own rate is divided by.

    floor.py run [--steps N] [--composed] [--executor single|events] [--recorder] [--with-sim mixer] [--bag PATH]   # prints JSON

--composed runs every role in one process, where they hand each other their messages as the
stack's composed nodes do (hybrid_force_control.intraprocess; a subscriber in another process
would still get them through the middleware).
The nodes spin the executor the stack's nodes use (events: the EventsExecutor, always with a
finite timeout), the recorder a SingleThreadedExecutor that takes its messages in batches, like
the stack's recorder; every process under the scheduler of the stack's in lockstep (SCHED_FIFO at
the default thread_priority, where the machine allows it). --with-sim
mixer runs the mixer in the sim's process, the floor of `hfc run --group sim_node,torque_mixer`.
--bag PATH records the floor with the stack's own mcap_recorder in place of the recorder that
drops, for the publish times of its messages (benchmarks/suite.py, the step by segment).
    floor.py role NAME [--steps N]                                                  # one process
"""
from __future__ import annotations

import argparse
import json
import signal
import subprocess
import sys
import threading
import time

import installed  # benchmarks/installed.py: this script's directory is on the path

ROLES = ("recorder", "position", "force", "mixer", "sim")
WARMUP = 200  # steps before the clock starts


def build(role: str, context, steps: int, done):
    """The node of one role; the sim resolves `done` with its measured steps/s."""
    from geometry_msgs.msg import PoseStamped, WrenchStamped
    from rclpy.node import Node
    from rclpy.parameter import Parameter
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState

    from hybrid_force_control import intraprocess
    from hybrid_force_control import messages as m
    from sim_node.simulator import SimParams

    node = Node(f"floor_{role}", context=context, parameter_overrides=[Parameter("use_sim_time", value=True)])
    clock_at = SimParams().clock_at
    qos, out = m.QOS, m.OUTPUT_QOS  # the loop nodes' input and output QoS in lockstep
    names = ["joint1", "joint2"]

    zeros, state_zeros = (0.0, 0.0), [0.0] * len(m.STATE_NAMES)
    # Messages go as the stack sends them: built as CDR bytes, taken raw, read for the stamp only.
    if role == "position":
        pub = intraprocess.create_publisher(node, JointState, m.TOPIC_TAU_P, out)
        intraprocess.create_subscription(node, JointState, m.TOPIC_JOINT_STATES, lambda data: pub.publish(m.torque(m.cdr_stamp_ns(data), names, zeros)), qos)
    elif role == "force":
        pub = intraprocess.create_publisher(node, JointState, m.TOPIC_TAU_F, out)
        state_pub = intraprocess.create_publisher(node, JointState, m.TOPIC_FORCE_STATE, out)
        pending: dict = {}

        def take(kind: str, data: bytes) -> None:
            t_ns = m.cdr_stamp_ns(data)
            pending.setdefault(t_ns, set()).add(kind)
            if len(pending[t_ns]) == 2:
                del pending[t_ns]
                pub.publish(m.torque(t_ns, names, zeros))
                state_pub.publish(m.joint_state_cdr(t_ns, m.STATE_NAMES, state_zeros, (), ()))

        intraprocess.create_subscription(node, JointState, m.TOPIC_JOINT_STATES, lambda data: take("q", data), qos)
        intraprocess.create_subscription(node, WrenchStamped, m.TOPIC_WRENCH, lambda data: take("f", data), qos)
    elif role == "mixer":
        pub = intraprocess.create_publisher(node, JointState, m.TOPIC_COMMAND, out)
        halves: set = set()

        def pair(data: bytes) -> None:
            t_ns = m.cdr_stamp_ns(data)
            if t_ns in halves:
                halves.discard(t_ns)
                pub.publish(m.torque(t_ns, names, zeros))
            else:
                halves.add(t_ns)

        intraprocess.create_subscription(node, JointState, m.TOPIC_TAU_P, pair, qos)
        intraprocess.create_subscription(node, JointState, m.TOPIC_TAU_F, pair, qos)
    elif role == "recorder":
        for topic, kind in ((m.TOPIC_CLOCK, Clock), (m.TOPIC_JOINT_STATES, JointState), (m.TOPIC_WRENCH, WrenchStamped),
                            (m.TOPIC_EE_POSE, PoseStamped), (m.TOPIC_TAU_P, JointState), (m.TOPIC_TAU_F, JointState),
                            (m.TOPIC_FORCE_STATE, JointState), (m.TOPIC_COMMAND, JointState)):
            hub = intraprocess.hub_of(node)
            if hub is not None and topic in hub.topics:  # as the stack's recorder: written at each publish
                hub.record(node, kind, topic, lambda _data: None, qos)
            else:
                node.create_subscription(kind, topic, lambda _msg: None, qos, raw=True)
    elif role == "sim":
        pubs = {t: intraprocess.create_publisher(node, k, t, out) for t, k in ((m.TOPIC_CLOCK, Clock), (m.TOPIC_JOINT_STATES, JointState),
                                                                  (m.TOPIC_WRENCH, WrenchStamped), (m.TOPIC_EE_POSE, PoseStamped))}
        state = {"k": 0, "t0": None}
        # The stack's sim watches both torques from a node that no executor spins (sim_node.node.WATCH_QOS).
        from sim_node.node import WATCH_QOS

        node.watch = Node("watchdog", namespace="/floor_sim", context=context, start_parameter_services=False)  # type: ignore[attr-defined]
        for topic in (m.TOPIC_TAU_P, m.TOPIC_TAU_F):
            intraprocess.create_subscription(node.watch, JointState, topic, lambda _data: None, WATCH_QOS)  # type: ignore[attr-defined]

        def publish(k: int) -> None:
            t_ns = k * 1_000_000
            if clock_at(k):
                pubs[m.TOPIC_CLOCK].publish(m.clock(t_ns))
            pubs[m.TOPIC_JOINT_STATES].publish(m.joint_state(t_ns, names, zeros, zeros, zeros))
            pubs[m.TOPIC_WRENCH].publish(m.wrench(t_ns, zeros))
            pubs[m.TOPIC_EE_POSE].publish(m.ee_pose(t_ns, zeros, zeros))

        def command(data: bytes) -> None:
            k = state["k"] + 1
            if m.cdr_stamp_ns(data) != state["k"] * 1_000_000:
                return
            state["k"] = k
            if k == WARMUP:
                state["t0"] = time.perf_counter()
            if k == WARMUP + steps:
                done.set_result(steps / (time.perf_counter() - state["t0"]))
                return
            publish(k)

        intraprocess.create_subscription(node, JointState, m.TOPIC_COMMAND, command, qos)
        seen = {"k": -1}

        def resend() -> None:  # a step lost while discovery settles is published again
            if state["t0"] is None and seen["k"] == state["k"]:
                publish(state["k"])
            seen["k"] = state["k"]

        node.create_timer(0.5, resend)
        node.publish_first = lambda: publish(0)  # type: ignore[attr-defined]
        node.pubs = pubs  # type: ignore[attr-defined]
    return node


def subscribers_ready(sim, expected: int) -> bool:
    from hybrid_force_control import messages as m

    return all(sim.pubs[t].get_subscription_count() >= n for t, n in ((m.TOPIC_JOINT_STATES, expected), (m.TOPIC_WRENCH, 1 + (expected - 2))))


def executor_of(name: str, context):
    if name == "events":
        from rclpy.experimental import EventsExecutor

        return EventsExecutor(context=context)
    from rclpy.executors import SingleThreadedExecutor

    return SingleThreadedExecutor(context=context)


def spin(roles: list[str], executor: str, steps: int, recorder: bool, composed: bool = False) -> float | None:
    """Run the roles in this process until the sim (if here) finishes; its steps/s, or None.
    composed: every role is here, and they hand each other their messages in the process, as
    `hfc run --composed` does (hybrid_force_control.intraprocess)."""
    import rclpy
    from rclpy.clock import Clock, ClockType
    from rclpy.signals import SignalHandlerOptions
    from rclpy.task import Future

    from hybrid_force_control import intraprocess
    from hybrid_force_control import messages as m
    from hybrid_force_control.timebase import PacingParams, take_priority

    # The processes without the sim run until run() stops them with SIGTERM. As the stack's nodes
    # do (ros_params.run_node), a signal there only ends the loop, and the nodes are destroyed
    # before the context shuts down: shut down by rclpy's own handlers, each such process left its
    # middleware's shared-memory segment in /dev/shm. The sim's process ends by itself.
    context = rclpy.Context()
    own_end = "sim" in roles
    rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.ALL if own_end else SignalHandlerOptions.NO)
    stop, stopped = threading.Event(), Future()
    previous = {} if own_end else {sig: signal.signal(sig, lambda *_: stop.set()) for sig in (signal.SIGINT, signal.SIGTERM)}
    nodes: dict = {}
    try:
        done = Future()
        hub = intraprocess.install(context, m.INTRAPROCESS_TOPICS) if composed else None
        for r in roles:
            nodes[r] = build(r, context, steps, done)
        take_priority(nodes[roles[0]], PacingParams().thread_priority, "floor")  # the scheduler of the stack's processes in lockstep
        ex = executor_of(executor, context)
        for n in nodes.values():
            ex.add_node(n)
        if hub is not None:
            hub.attach(ex, nodes["sim"], failed=lambda: done.done() or done.set_result(0.0))
        if "sim" in nodes:
            sim = nodes["sim"]
            expected = 2 + (1 if recorder else 0)  # /joint_states readers: position, force (+ recorder)
            deadline = time.monotonic() + 30.0
            while not subscribers_ready(sim, expected) or sim.count_publishers("/joint_torque_command") < 1:
                ex.spin_once(timeout_sec=0.05)
                if time.monotonic() > deadline:
                    raise RuntimeError("floor graph did not connect within 30 s")
            end = time.monotonic() + 0.3
            while time.monotonic() < end:
                ex.spin_once(timeout_sec=0.05)
            sim.publish_first()
            while not done.done():  # finite timeouts: see hybrid_force_control.ros_params.spin_until
                ex.spin_until_future_complete(done, timeout_sec=3600.0)
            if hub is not None and hub.error is not None:
                raise hub.error
            return done.result()
        if roles == ["recorder"]:  # as the stack's recorder process takes its messages
            from hybrid_force_control.mcap_recorder_node import take_batch

            while not stop.is_set():
                take_batch(ex, nodes["recorder"])
            return None
        # A timer looks at stop between callbacks (see ros_params.spin_until).
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        next(iter(nodes.values())).create_timer(0.05, lambda: stop.is_set() and not stopped.done() and stopped.set_result(True), clock=steady)
        while not stopped.done():
            ex.spin_until_future_complete(stopped, timeout_sec=3600.0)
        return None
    finally:
        for node in nodes.values():
            node.destroy_node()
        rclpy.try_shutdown(context=context)
        intraprocess.uninstall(context)
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def run(steps: int, composed: bool, executor: str, recorder: bool, with_sim: tuple[str, ...] = (), bag: str | None = None) -> float:
    """Steps per second of the floor graph: one process per node (those in with_sim in the sim's),
    or all in this one; with bag, recorded there by the stack's mcap_recorder."""
    from hybrid_force_control.graph import executable, ros_environment, stop_processes

    recorder = recorder or bag is not None
    roles = [r for r in ROLES if recorder or r != "recorder"]
    if composed:
        return spin(roles, executor, steps, recorder, composed=True)
    env = ros_environment()
    # The stack's recorder spins a SingleThreadedExecutor whatever the nodes use; so does the floor's.
    procs = [subprocess.Popen([sys.executable, __file__, "role", r, "--executor", "single" if r == "recorder" else executor], env=env)
             for r in roles if r != "sim" and r not in with_sim and not (bag and r == "recorder")]
    if bag:
        procs.insert(0, subprocess.Popen([str(executable("mcap_recorder", env)), "--ros-args", "-p", f"bag_path:={bag}", "-p", "use_sim_time:=true"],
                                         env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
    try:
        out = subprocess.run([sys.executable, __file__, "role", "sim", *with_sim, "--steps", str(steps), "--executor", executor,
                              *(["--recorder"] if recorder else [])], env=env, capture_output=True, text=True, timeout=600, check=True)
        return float(out.stdout.strip().splitlines()[-1])
    finally:
        stop_processes(procs, signal.SIGTERM, timeout=5)  # the recorder finalizes its bag on SIGTERM too


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run")
    r.add_argument("--steps", type=int, default=3000)
    r.add_argument("--composed", action="store_true")
    r.add_argument("--executor", choices=("single", "events"), default="single")
    r.add_argument("--recorder", action="store_true")
    r.add_argument("--with-sim", action="append", default=[], choices=[x for x in ROLES if x not in ("sim", "recorder")], help="a role that runs in the sim's process")
    r.add_argument("--bag", help="record with the stack's mcap_recorder into this bag (implies --recorder)")
    one = sub.add_parser("role")
    one.add_argument("role", nargs="+", choices=ROLES)
    one.add_argument("--steps", type=int, default=3000)
    one.add_argument("--executor", choices=("single", "events"), default="single")
    one.add_argument("--recorder", action="store_true")
    args = parser.parse_args(argv)
    if args.cmd == "run":
        installed.check()
        print(json.dumps({"steps_per_s": run(args.steps, args.composed, args.executor, args.recorder, tuple(args.with_sim), args.bag)}))
        return 0
    try:
        rate = spin(args.role, args.executor, args.steps, args.recorder)
    except KeyboardInterrupt:
        return 0
    if rate is not None:
        print(rate)
    return 0


if __name__ == "__main__":
    sys.exit(main())
