"""The plant simulator's stepping state: time in integer nanoseconds, (q, dq), the applied torque.

The sim node and the offline engine both drive this class, so both produce the same numbers:
measure() gives the state of step k at t_k = k dt, advance(tau) integrates step k under tau.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from math import isfinite
from typing import NamedTuple

import numpy as np

from hybrid_force_control.arm import ArmParams, elbow_sign, ik
from hybrid_force_control.guard import GuardParams
from hybrid_force_control.lanes import SCALAR, Ops, clip
from hybrid_force_control.params import ConfigError, param
from hybrid_force_control.timebase import ns_to_s
from sim_node.plant import Plant, dynamics


class PlantDiverged(ValueError):
    """The plant cannot be integrated on: a non-finite torque or a non-finite result."""

    def __init__(self, message: str, t: float) -> None:
        super().__init__(message)
        self.t = t  # s, start of the step that failed


class OutOfRange(PlantDiverged):
    """The plant's next state is beyond the controllers' input limits (Simulator.limits)."""


@dataclass(frozen=True)
class SimParams:
    """Time base and initial condition of a run."""

    joint_names: tuple = param(("joint1", "joint2"), "names of the two joints, base first", read_only=True)
    dt: float = param(0.001, "integration and control period, s (convergence check in the README)", 1e-6, 1.0, read_only=True)
    substeps: int = param(1, "RK4 sub-steps per period, for stiff contact", 1, 1000, read_only=True)
    duration: float = param(10.0, "length of the run (paper: t in [0, 10]), s", 0.0, 1e6, read_only=True)
    start_x: float = param(1.5, "initial tool x (paper: r0 = [1.5, 0]), m", -10.0, 10.0, read_only=True)
    start_y: float = param(0.0, "initial tool y (paper: r0 = [1.5, 0]), m", -10.0, 10.0, read_only=True)
    elbow: str = param("up", "inverse-kinematics branch of the initial pose: up (q2 <= 0) or down", choices=("up", "down"), read_only=True)
    torque_limit: tuple = param((2000.0, 2000.0), "per-joint saturation of the applied torque, N m", 0.0, 1e7)
    clock_period: float = param(0.01, "sim time between two /clock messages, a whole multiple of dt (README 'Sim time'), s", 1e-6, 3600.0, read_only=True)

    def __post_init__(self) -> None:
        if abs(round(self.dt * 1e9) - self.dt * 1e9) > 1e-6:
            raise ConfigError("dt must be a whole number of nanoseconds")
        every = self.clock_period / self.dt
        if round(every) < 1 or abs(round(every) - every) > 1e-9 * every:
            raise ConfigError(f"clock_period = {self.clock_period} s must be a whole multiple of dt = {self.dt} s")
        object.__setattr__(self, "clock_every", round(every))  # steps from one /clock message to the next

    @property
    def dt_ns(self) -> int:
        return int(round(self.dt * 1e9))

    def clock_at(self, k: int) -> bool:
        """Whether step k's state comes with a /clock message: every clock_period, from step 0."""
        return k % self.clock_every == 0

    @property
    def steps(self) -> int:
        """Number of control periods in the run."""
        return int(round(self.duration / self.dt))


@dataclass(frozen=True)
class SimNodeParams:
    """How the sim node paces the run; the offline engine has no use for these."""

    stop_at_end: bool = param(True, "exit after `duration` of simulated time", read_only=True)
    extra_subscribers: int = param(0, "subscribers (e.g. a recorder) that every sim topic needs, beyond the controllers, before the first step", 0, 100, read_only=True)
    start_timeout: float = param(30.0, "how long to wait for the graph to connect before giving up, s", 0.1, 3600.0, read_only=True)
    resend_period: float = param(0.5, "lockstep: republish the current state if no command came for this long, s", 0.01, 60.0)
    lockstep_timeout: float = param(5.0, "lockstep: wall time without a command after which the step runs under the safe torque, s", 0.01, 3600.0)
    command_timeout: float = param(0.05, "realtime: age of the newest command (sim time less the stamp of the state it answers) beyond which the safe torque applies, s", 0.001, 60.0)
    safe_torque: str = param("damping", "what the watchdog applies: zero, or joint damping -safe_damping dq", choices=("zero", "damping"))
    safe_damping: float = param(20.0, "joint damping of the safe torque, N m s/rad", 0.0, 1e5)


class Measurement(NamedTuple):
    """What the sim publishes for step k: pairs of floats (arrays over the lanes for a batch)."""

    t_ns: int
    q: tuple  # (q1, q2) rad
    dq: tuple  # (dq1, dq2) rad/s
    r: tuple  # (x, y) m, tool position
    f: tuple  # (f_x, f_y) N, force of the tool on the wall
    tau: tuple  # (tau1, tau2) N m, torque applied over the previous period
    sines: tuple  # (sin q1, cos q1, sin(q1 + q2), cos(q1 + q2)), which the engine hands the controllers


def start_joints(arm: ArmParams, sim: SimParams, ops: Ops = SCALAR, lanes: int | None = None) -> tuple:
    """(q1, q2), rad: the joints that put the tool at (start_x, start_y) on the elbow branch; on a
    batch of `lanes`, arrays (an arm that cannot reach the start gives NaN lanes). On floats,
    raises ConfigError when the start is out of the arm's reach."""
    start = (sim.start_x, sim.start_y) if lanes is None else (np.full(lanes, sim.start_x), np.full(lanes, sim.start_y))
    try:
        return ik(arm, *start, elbow_sign(sim.elbow), ops)
    except ValueError:
        raise ConfigError(f"start_x, start_y = ({sim.start_x}, {sim.start_y}) m is out of the arm's reach: its tool reaches "
                          f"{abs(arm.l1 - arm.l2):g} to {arm.l1 + arm.l2:g} m from the base (l1 = {arm.l1:g} m, l2 = {arm.l2:g} m)") from None


class Simulator:
    """Mutable plant state; starts at rest at the configured tool position.

    With ops = VECTOR and a plant whose numbers are arrays over `lanes` runs (hybrid_force_control.
    batch), one instance steps the whole batch; a lane that diverges turns NaN instead of raising.

    limits (one run only; a batch lane runs on) are the controllers' input guards as the sim node
    is configured with them: a step whose result they would reject as absurd ends the run (advance).
    """

    def __init__(self, plant: Plant, sim: SimParams, ops: Ops = SCALAR, lanes: int | None = None, limits: GuardParams | None = None) -> None:
        self.ops = ops
        self.plant = plant
        self.sim = sim
        self.limits = limits
        self.dt_ns = sim.dt_ns
        self._dt = ns_to_s(self.dt_ns)  # s
        self.k = 0
        self.t_ns = 0  # ns, k dt: kept with k (read at every step by measure() and advance())
        q1, q2 = start_joints(plant.arm, sim, ops, lanes)
        zero = 0.0 if lanes is None else np.zeros(lanes)
        self.q = (q1, q2)
        self.dq = (zero, zero)
        self.tau = (zero, zero)

    @property
    def plant(self) -> Plant:
        return self._plant

    @plant.setter
    def plant(self, plant: Plant) -> None:
        self._plant = plant
        self._dynamics = dynamics(plant, self.ops)

    def measure(self) -> Measurement:
        r, f, sines = self._dynamics.measure(*self.q, *self.dq)
        return Measurement(self.t_ns, self.q, self.dq, r, f, self.tau, sines)

    def advance(self, tau: tuple, sines: tuple | None = None) -> None:
        """Integrate one period under tau = (tau1, tau2), N m, saturated at torque_limit and held constant.
        sines, if given, are those of measure() at the present state, for the integrator's first stage.

        Raises PlantDiverged, leaving the state as it was, for a non-finite torque or a step
        whose result is not finite (one run; a batch lets such lanes turn NaN), and its subclass
        OutOfRange for a step whose resulting state is beyond `limits` (|q|, |dq| or the applied
        |tau|): the controllers would refuse that state and every one after it, and a lockstep
        graph would go on only on its watchdog's safe torque, one lockstep_timeout per step.
        """
        ops, sim = self.ops, self.sim
        (u1, u2), (l1, l2) = tau, sim.torque_limit
        t = ns_to_s(self.t_ns)
        scalar = ops is SCALAR
        if scalar and not (isfinite(u1) and isfinite(u2)):
            raise PlantDiverged(f"refusing to integrate a non-finite torque {[float(u1), float(u2)]}", t)
        tau = (clip(ops, u1, -l1, l1), clip(ops, u2, -l2, l2))
        try:
            q, dq = self._dynamics.step(*self.q, *self.dq, *tau, t, self._dt, sim.substeps, sines)
        except (ValueError, OverflowError):  # on floats, math.sin of an RK4 stage that overflowed to inf raises
            q, dq = (math.nan, math.nan), (math.nan, math.nan)
        if scalar and not (isfinite(q[0]) and isfinite(q[1]) and isfinite(dq[0]) and isfinite(dq[1])):
            raise PlantDiverged(f"the plant diverged in the step from t = {t:.6f} s under tau = {list(tau)}", t)
        g = self.limits
        if g is not None:
            lq, lv, lt = g.max_joint_position, g.max_joint_velocity, g.max_joint_torque
            if abs(q[0]) > lq or abs(q[1]) > lq or abs(dq[0]) > lv or abs(dq[1]) > lv or abs(tau[0]) > lt or abs(tau[1]) > lt:
                checks = (("|q|", q, "max_joint_position", "rad"), ("|dq|", dq, "max_joint_velocity", "rad/s"), ("|tau|", tau, "max_joint_torque", "N m"))
                beyond = [f"{name} = {max(map(abs, v)):.6g} {unit} > {key} = {getattr(g, key):g}" for name, v, key, unit in checks if max(map(abs, v)) > getattr(g, key)]
                raise OutOfRange(f"the arm left the controllers' input range in the step from t = {t:.6f} s: {', '.join(beyond)}", t)
        self.q, self.dq = q, dq
        self.tau = tau
        self.k += 1
        self.t_ns = self.k * self.dt_ns


def safe_torque(params: SimNodeParams, dq: tuple) -> tuple:
    """The torque the watchdog applies when no valid command is there, N m."""
    if params.safe_torque == "zero":
        return (0.0, 0.0)
    return (-params.safe_damping * dq[0], -params.safe_damping * dq[1])
