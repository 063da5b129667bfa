"""Runs as bags: the offline engine's run written with the graph's topics, and bags read back as signals.

An offline bag holds exactly the messages the lockstep graph publishes, in the order it
publishes them, stamped with sim time; its log times are the stamps, since no message was
received. Reading works on any bag of the graph (offline or recorded).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from hybrid_force_control import messages as m
from hybrid_force_control.bag import BagReader, BagWriter, decode
from hybrid_force_control.engine import Run, Scenario
from hybrid_force_control.force import ForceState
from hybrid_force_control.metrics import Signals
from hybrid_force_control.position import PositionController
from hybrid_force_control.timebase import ns_to_s

SCENARIO_FILE = "scenario.yaml"  # a run's effective parameter file, kept in its bag directory


def write_run_bag(run: Run, scenario: Scenario, path: str | Path) -> Path:
    """Write run to a new bag directory at path, topic for topic as the graph would publish it."""
    names = scenario.sim.joint_names
    force = scenario.force
    with BagWriter(path) as bag:
        for topic, type_name in m.TOPIC_TYPES.items():
            bag.add_topic(topic, type_name)
        for k, t_ns in enumerate(run.t_ns.tolist()):
            fs = ForceState(*(getattr(run, n)[k].item() for n in ForceState._fields))
            if scenario.sim.clock_at(k):
                bag.write(m.TOPIC_CLOCK, m.clock(t_ns), t_ns)
            for topic, data in (
                (m.TOPIC_JOINT_STATES, m.joint_state(t_ns, names, run.q[k], run.dq[k], run.tau[k - 1] if k else np.zeros(2))),
                (m.TOPIC_WRENCH, m.wrench(t_ns, run.f[k])),
                (m.TOPIC_EE_POSE, m.ee_pose(t_ns, run.r[k], run.q[k])),
                (m.TOPIC_TAU_P, m.torque(t_ns, names, run.tau_p[k])),
                (m.TOPIC_TAU_F, m.torque(t_ns, names, run.tau_f[k])),
                (m.TOPIC_FORCE_STATE, m.force_state(t_ns, fs, force.controller, force.learning_law)),
                (m.TOPIC_COMMAND, m.torque(t_ns, names, run.tau[k])),
            ):
                bag.write(topic, data, t_ns)
    return Path(path)


def read_topics(path: str | Path, topics: list[str]) -> dict[str, list]:
    """{topic: decoded messages in log-time order} for the given topics, in one pass."""
    out: dict[str, list] = {t: [] for t in topics}
    with BagReader(path) as reader:
        for rec in reader.messages(topics=topics):
            out[rec.topic].append(decode(rec))
    return out


STEP_TOPICS = (m.TOPIC_WRENCH, m.TOPIC_EE_POSE, m.TOPIC_COMMAND)  # a step is complete in a bag that holds its message on each


def step_topic_counts(path: str | Path) -> dict[str, int]:
    """{topic: messages in the bag} for STEP_TOPICS, from the bag's summary."""
    with BagReader(path) as reader:
        counts = {t.name: t.message_count for t in reader.topics()}
    return {topic: counts.get(topic, 0) for topic in STEP_TOPICS}


def signals_from_bag(path: str | Path, scenario: Scenario) -> Signals:
    """The metrics' signals from a bag of the graph; y_d and x_d come from the scenario."""
    msgs = read_topics(path, [m.TOPIC_WRENCH, m.TOPIC_EE_POSE, m.TOPIC_COMMAND, m.TOPIC_FORCE_STATE])
    wrench = {m.stamp_ns(w): m.force_vector(w)[0] for w in msgs[m.TOPIC_WRENCH]}
    pose = {m.stamp_ns(p): (p.pose.position.x, p.pose.position.y) for p in msgs[m.TOPIC_EE_POSE]}
    command = {m.stamp_ns(c): m.effort(c) for c in msgs[m.TOPIC_COMMAND]}
    units = {m.stamp_ns(s): s.position[m.STATE_NAMES.index("n_units")] for s in msgs[m.TOPIC_FORCE_STATE]}
    t_ns = np.array(sorted(t for t in command if t in wrench and t in pose))  # the completed steps (STEP_TOPICS)
    t_s = ns_to_s(t_ns)
    position = PositionController(scenario.position)
    contact = scenario.plant.contact
    f_d = scenario.force.f_d
    return Signals(
        t=t_s,
        f=np.array([wrench[t] for t in t_ns]),
        r=np.array([pose[t] for t in t_ns]),
        y_d=position.desired(t_s)[0][1],
        tau=np.array([command[t] for t in t_ns]),
        n_units=np.array([units.get(t, 0) for t in t_ns]),
        f_d=f_d,
        x_d=contact.wall_x + f_d / contact.wall_stiffness,
    )
