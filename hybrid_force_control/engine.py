"""Offline closed-loop engine: plant -> position loop + force loop -> mixer -> plant, without ROS.

It drives the very objects the nodes wrap (Simulator, PositionController, ForceController,
Mixer), in the order the lockstep graph runs them, so a lockstep run over DDS reproduces its
numbers bit for bit.
"""
from __future__ import annotations

from array import array
from dataclasses import dataclass
from typing import Callable

import numpy as np

from hybrid_force_control.arm import ArmParams, vec2
from hybrid_force_control.force import ForceConfig, ForceController, ForceState
from hybrid_force_control.guard import GuardParams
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
    sim_guard: GuardParams = GuardParams()  # the sim's input limits: a state beyond them ends a run (Simulator.advance)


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


@dataclass
class ClosedLoop:
    """The four parts of the graph; step() runs one control period in the lockstep graph's order."""

    sim: Simulator
    position: PositionController
    force: ForceController
    mixer: Mixer

    @classmethod
    def of(cls, scenario: Scenario) -> ClosedLoop:
        return cls(Simulator(scenario.plant, scenario.sim, limits=scenario.sim_guard), PositionController(scenario.position),
                   ForceController(scenario.force, scenario.force_arm, scenario.ran), Mixer(scenario.mixer))

    def command(self) -> tuple:
        """Measure, both loops, mix; (measurement, t, tau_p, tau_f, tau, force state). The plant
        has not moved: step() applies tau, a study of late commands (benchmarks/latency.py) another.
        Both loops take the sines and cosines of q that the sensors computed, where each node of
        the graph computes them from the q it receives: the same values, computed once."""
        m = self.sim.measure()
        t = ns_to_s(m.t_ns)
        tau_p = self.position.step(t, m.q, m.dq, m.sines)
        tau_f = self.force.torque(t, m.q, m.dq, m.f, m.tau, m.sines)
        return m, t, tau_p, tau_f, self.mixer.step(t, tau_p, tau_f), self.force.adapt()

    def step(self) -> tuple:
        """command(), then integrate the period under its tau (from the sensors' sines, as the loops)."""
        out = self.command()
        self.sim.advance(out[4], out[0].sines)
        return out


PROGRESS_EVERY = 100  # steps between two progress calls

# One row of floats per step, in this order: pairs, then the force loop's signals (ForceState order).
PAIRS = ("q", "dq", "r", "f", "tau_p", "tau_f", "tau")
SCALARS = ForceState._fields
WIDTH = 2 * len(PAIRS) + len(SCALARS)


def run(scenario: Scenario, progress: Callable[[int, int], None] | None = None) -> Run:
    """Run the scenario for sim.duration and return every signal.

    Each step's signals go into a row of one preallocated table of floats as they come, not into
    tuples kept to the end, which the garbage collector would walk again and again and which
    would then need converting one by one. numpy fills a row from a tuple in one call, with
    fewer instructions than array("d").extend, which parses each value on its own (3.1k fewer
    a step of the paper scenario, of 208k, counted by callgrind). Every value is a float, an
    int below 2^53 (n_units) or a bool, so the table holds each exactly.
    """
    loop = ClosedLoop.of(scenario)
    n = scenario.sim.steps
    table, stamps = np.empty((n, WIDTH)), array("q")
    stamp = stamps.append
    for k in range(n):
        m, t, tau_p, tau_f, tau, fs = loop.step()
        stamp(m.t_ns)
        table[k] = (*m.q, *m.dq, *m.r, *m.f, *tau_p, *tau_f, *tau, *fs)
        if progress is not None and ((k + 1) % PROGRESS_EVERY == 0 or k + 1 == n):
            progress(k + 1, n)
    pairs = {name: table[:, 2 * i:2 * i + 2].copy() for i, name in enumerate(PAIRS)}
    column = {name: table[:, 2 * len(PAIRS) + i].copy() for i, name in enumerate(SCALARS)}
    column["n_units"], column["in_contact"] = column["n_units"].astype(np.int64), column["in_contact"].astype(bool)
    t_ns = np.frombuffer(stamps, dtype=np.int64).copy()
    (x_d, y_d), _ = loop.position.desired(ns_to_s(t_ns))  # the path at every t_k at once (the same floats)
    return Run(t_ns=t_ns, r_d=vec2(x_d, y_d), **pairs, **column)


def signals(run: Run, scenario: Scenario) -> Signals:
    """The metrics' view of a run; x_d uses the true wall, where the force really equals f_d."""
    contact = scenario.plant.contact
    f_d = scenario.force.f_d
    return Signals(
        t=run.t, f=run.f[:, 0], r=run.r, y_d=run.r_d[:, 1], tau=run.tau, n_units=run.n_units,
        f_d=f_d, x_d=contact.wall_x + f_d / contact.wall_stiffness,
    )
