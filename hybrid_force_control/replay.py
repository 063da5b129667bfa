"""`hfc replay-check BAG`: open-loop regression of the controllers against a recorded run.

The recorded /joint_states and /ft_sensor/wrench are fed, in stamp order and one step at a
time, through real position_controller and force_controller nodes (separate processes, started
as `ros2 run` would, on topics and node names of their own so that a graph running beside them
is not disturbed). The torques they publish are compared with the recorded ones, per topic.
With the recorded parameters (BAG/scenario.yaml) they must match exactly; with a changed
parameter file the difference says how much the change moves the commands, without re-running
the plant.
"""
from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hybrid_force_control import messages as m
from hybrid_force_control.bag import BagError
from hybrid_force_control.config import read_parameter_file, write_parameter_file
from hybrid_force_control.graph import Graph
from hybrid_force_control.params import ConfigError
from hybrid_force_control.runbag import SCENARIO_FILE, read_topics

CONTROLLERS = {"position_controller": m.TOPIC_TAU_P, "force_controller": m.TOPIC_TAU_F}
ANSWER_TIMEOUT_S = 30.0  # s, for the first answer (discovery) and every later one


@dataclass
class TopicDiff:
    """How far one controller's replayed torques are from the recorded ones."""

    topic: str
    steps: int
    max_abs: float  # N m
    rms: float  # N m


def _isolated_params(params_file: Path, node: str, directory: Path) -> Path:
    """A parameter file holding only `node`'s values under '/**', for a node in another namespace."""
    values = read_parameter_file(params_file)[node]
    return write_parameter_file({"/**": values}, directory / f"{node}.yaml")


def replay_check(bag: Path, params_file: Path | None = None, progress=None) -> list[TopicDiff]:
    """Replay bag's inputs through the controllers; one TopicDiff per controller topic."""
    import rclpy
    from geometry_msgs.msg import WrenchStamped
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions
    from sensor_msgs.msg import JointState

    bag = Path(bag)
    params_file = Path(params_file) if params_file else bag / SCENARIO_FILE
    if not params_file.is_file():
        raise ConfigError(f"{params_file} not found: pass --params-file with the parameters of the recorded run")
    topics = [m.TOPIC_JOINT_STATES, m.TOPIC_WRENCH, *CONTROLLERS.values()]
    recorded = read_topics(bag, topics)
    wrench = {m.stamp_ns(w): w for w in recorded[m.TOPIC_WRENCH]}
    expected = {t: {m.stamp_ns(x): m.effort(x) for x in recorded[t]} for t in CONTROLLERS.values()}
    steps = [s for s in recorded[m.TOPIC_JOINT_STATES] if m.stamp_ns(s) in wrench and all(m.stamp_ns(s) in e for e in expected.values())]
    if not steps:
        raise ConfigError(f"{bag} holds no step with a joint state, a wrench and both recorded torques")
    ns = f"/hfc_replay_{os.getpid()}"
    remap = {t: f"{ns}{t}" for t in topics}
    got: dict[str, dict[int, np.ndarray]] = {t: {} for t in CONTROLLERS.values()}
    context = rclpy.Context()
    rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)
    try:
        node = rclpy.create_node("hfc_replay_check", context=context)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        pub_state = node.create_publisher(JointState, remap[m.TOPIC_JOINT_STATES], m.QOS)
        pub_wrench = node.create_publisher(WrenchStamped, remap[m.TOPIC_WRENCH], m.QOS)
        for t in CONTROLLERS.values():
            node.create_subscription(JointState, remap[t], lambda msg, t=t: got[t].__setitem__(m.stamp_ns(msg), m.effort(msg)), m.QOS)
        with tempfile.TemporaryDirectory() as tmp, Graph(params_file, Path(tmp)) as graph:
            for name in CONTROLLERS:
                remaps = ["-r", f"__ns:={ns}", *(a for old, new in remap.items() for a in ("-r", f"{old}:={new}"))]
                graph.start(name, ros_args=remaps, params_file=_isolated_params(params_file, name, Path(tmp)))
            _spin_until(executor, lambda: pub_state.get_subscription_count() >= 2 and pub_wrench.get_subscription_count() >= 1
                        and all(node.count_publishers(remap[t]) >= 1 for t in CONTROLLERS.values()), graph, "the controllers to connect")
            time.sleep(0.3)  # let the controllers' publishers match our subscriptions too
            for i, state in enumerate(steps):
                t_ns = m.stamp_ns(state)
                pub_state.publish(state)
                pub_wrench.publish(wrench[t_ns])
                _spin_until(executor, lambda: all(t_ns in g for g in got.values()), graph, f"the torques for stamp {t_ns} ns")
                if progress is not None:
                    progress(i + 1, len(steps))
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)
    diffs = []
    for t in CONTROLLERS.values():
        d = np.array([np.subtract(got[t][m.stamp_ns(s)], expected[t][m.stamp_ns(s)]) for s in steps])
        diffs.append(TopicDiff(t, len(steps), float(np.max(np.abs(d))), float(np.sqrt(np.mean(d**2)))))
    return diffs


def _spin_until(executor, done, graph: Graph, what: str) -> None:
    end = time.monotonic() + ANSWER_TIMEOUT_S
    while not done():
        dead = [n for n, p in graph.procs.items() if p.poll() is not None]
        if dead:
            raise ConfigError(f"{', '.join(dead)} exited while waiting for {what}")
        if time.monotonic() > end:
            raise ConfigError(f"timed out after {ANSWER_TIMEOUT_S} s waiting for {what}")
        executor.spin_once(timeout_sec=0.01)


def cmd_replay_check(args: argparse.Namespace) -> int:
    from hybrid_force_control.cli import Progress

    bar = Progress(Path(args.bag).name, 1.0) if sys.stderr.isatty() else None
    try:
        diffs = replay_check(Path(args.bag), Path(args.params_file) if args.params_file else None, progress=bar)
    except BagError as exc:
        raise ConfigError(str(exc)) from exc
    print("| topic | steps | max abs diff N m | RMS diff N m |\n|---|---|---|---|")
    for d in diffs:
        print(f"| {d.topic} | {d.steps} | {d.max_abs:.6g} | {d.rms:.6g} |")
    worst = max(d.max_abs for d in diffs)
    if worst > args.tolerance:
        print(f"hfc: replayed torques differ from the recorded ones by up to {worst:.6g} N m (tolerance {args.tolerance:g})", file=sys.stderr)
        return 1
    return 0


def add_parser(sub) -> None:
    p = sub.add_parser("replay-check", help="replay a bag's inputs through the controllers and compare their torques with the recorded ones")
    p.add_argument("bag", help="bag directory recorded by hfc run")
    p.add_argument("--params-file", help="controller parameters to check (default: the bag's scenario.yaml)")
    p.add_argument("--tolerance", type=float, default=0.0, help="largest accepted torque difference, N m (default 0: exact)")
    p.set_defaults(func=cmd_replay_check)
