"""Offline closed-loop engine: plant -> position loop + force loop -> mixer -> plant, without ROS.

It drives the very objects the nodes wrap (Simulator, PositionController, ForceController,
Mixer), in the order the lockstep graph runs them, so a lockstep run over DDS reproduces its
numbers bit for bit.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from hybrid_force_control.arm import ArmParams
from hybrid_force_control.force import ForceConfig, ForceController
from hybrid_force_control.metrics import Signals
from hybrid_force_control.mixer import Mixer, MixerConfig
from hybrid_force_control.position import PositionConfig, PositionController
from hybrid_force_control.rbfln import RanParams
from hybrid_force_control.timebase import ns_to_s
from sim_node.plant import Plant
from sim_node.simulator import SimParams, Simulator


@dataclass(frozen=True)
class Scenario:
    """Everything one closed-loop run needs, as each node would configure itself."""

    plant: Plant
    sim: SimParams
    position: PositionConfig
    force: ForceConfig
    force_arm: ArmParams  # the force controller's nominal model
    ran: RanParams
    mixer: MixerConfig


@dataclass
class Run:
    """Every signal of a run, one row per control period k (t_k = k dt)."""

    t_ns: np.ndarray  # (N,) int64
    q: np.ndarray  # (N, 2) rad
    dq: np.ndarray  # (N, 2) rad/s
    r: np.ndarray  # (N, 2) m
    f: np.ndarray  # (N, 2) N, force of the tool on the wall
    r_d: np.ndarray  # (N, 2) m
    tau_p: np.ndarray  # (N, 2) N m
    tau_f: np.ndarray  # (N, 2) N m
    tau: np.ndarray  # (N, 2) N m, applied over [t_k, t_k+1)
    e_f: np.ndarray  # (N,) N
    de_f: np.ndarray  # (N,) N/s
    x2: np.ndarray  # (N,) N/s
    nn_output: np.ndarray  # (N,) N
    n_units: np.ndarray  # (N,) int
    in_contact: np.ndarray  # (N,) bool
    U: np.ndarray  # (N,) N, normal force the force loop commands

    @property
    def t(self) -> np.ndarray:
        return self.t_ns / 1e9


class ClosedLoop:
    """The four parts of the graph, built from a scenario."""

    def __init__(self, scenario: Scenario) -> None:
        self.scenario = scenario
        self.sim = Simulator(scenario.plant, scenario.sim)
        self.position = PositionController(scenario.position)
        self.force = ForceController(scenario.force, scenario.force_arm, scenario.ran)
        self.mixer = Mixer(scenario.mixer)


def run(scenario: Scenario, progress: Callable[[int, int], None] | None = None) -> Run:
    """Run the scenario for sim.duration and return every signal."""
    loop = ClosedLoop(scenario)
    n = scenario.sim.steps
    cols: dict[str, list] = {k: [] for k in Run.__dataclass_fields__}
    for k in range(n):
        m = loop.sim.measure()
        t = ns_to_s(m.t_ns)
        tau_p = loop.position.step(t, m.q, m.dq)
        tau_f, fs = loop.force.step(t, m.q, m.dq, m.f)
        tau = loop.mixer.step(t, tau_p, tau_f)
        for name, value in (
            ("t_ns", m.t_ns), ("q", m.q), ("dq", m.dq), ("r", m.r), ("f", m.f),
            ("r_d", loop.position.desired(t)[0]), ("tau_p", tau_p), ("tau_f", tau_f), ("tau", tau),
            ("e_f", fs.e_f), ("de_f", fs.de_f), ("x2", fs.x2), ("nn_output", fs.nn_output),
            ("n_units", fs.n_units), ("in_contact", fs.in_contact), ("U", fs.U),
        ):
            cols[name].append(value)
        loop.sim.advance(tau)
        if progress is not None:
            progress(k + 1, n)
    return Run(**{k: np.asarray(v) for k, v in cols.items()})


def signals(run: Run, scenario: Scenario) -> Signals:
    """The metrics' view of a run; x_d uses the true wall, where the force really equals f_d."""
    contact = scenario.plant.contact
    f_d = scenario.force.f_d
    return Signals(
        t=run.t, f=run.f[:, 0], r=run.r, y_d=run.r_d[:, 1], tau=run.tau, n_units=run.n_units,
        f_d=f_d, x_d=contact.wall_x + f_d / contact.wall_stiffness,
    )
