"""The simulated plant: the two-link arm against a wall, with friction and disturbance, under RK4.

Sign convention. The wrench f is the force that the end effector applies on the environment,
+x when it presses on the wall at x = wall_x. The force on the robot is -f, so the plant is

    M(q) ddq + C(q, dq) dq + g(q) = tau - J^T f + omega(q, dq, t)

The paper's (2.1) writes +J^T f while its (2.6) defines f = G_e (r - r_e), which is positive
when pressing, i.e. the force on the environment; with +J^T f the wall would pull the arm in.
Here (2.6) is kept and the sign in (2.1) is fixed.

Contact models (normal along +x, tangent along y):
- linear:     f_x = k_e (x - wall_x) at all times, (2.6) taken literally: a compliant
              environment that the tool is already engaged with, so f_x < 0 before wall_x.
- unilateral: f_x = max(0, k_e d + b_e dd) for penetration d = x - wall_x > 0, else 0; a
              real wall that only pushes.
Both add tangential Coulomb friction f_y = mu max(f_x, 0) tanh(dy / v_f) (the force on the
wall points along the sliding velocity).

The disturbance omega (joint torque) is viscous plus smoothed Coulomb friction plus a bounded
time-varying torque:  omega = -b dq - f_c tanh(dq / v_c) + a sin(2 pi nu t).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from hybrid_force_control.arm import ArmParams, vec2, coriolis, forward_kinematics, gravity_torque, inertia, jacobian, solve2
from hybrid_force_control.params import param


@dataclass(frozen=True)
class ContactParams:
    """The wall x = wall_x and its contact model."""

    contact_model: str = param("linear", "linear: (2.6) at all times; unilateral: one-sided spring-damper", choices=("linear", "unilateral"), read_only=True)
    wall_x: float = param(1.6, "wall position along x (paper, Section 4), m", 0.0, 10.0, read_only=True)
    wall_stiffness: float = param(75.0, "environment stiffness k_e (not in the paper; chosen in README 'Stiffness'), N/m", 1.0, 1e7)
    wall_damping: float = param(0.0, "contact damping b_e, unilateral model only, N s/m", 0.0, 1e5)
    wall_friction: float = param(0.0, "tangential Coulomb friction coefficient mu on the wall", 0.0, 2.0)
    friction_velocity: float = param(0.01, "velocity that smooths the wall's Coulomb friction, m/s", 1e-6, 1.0)


@dataclass(frozen=True)
class DisturbanceParams:
    """Joint friction and the bounded time-varying torque that together form omega(q, dq, t)."""

    joint_viscous: tuple = param((0.5, 0.5), "viscous joint friction b, N m s/rad", 0.0, 1e3)
    joint_coulomb: tuple = param((0.3, 0.3), "Coulomb joint friction f_c, N m", 0.0, 1e3)
    coulomb_velocity: float = param(0.01, "velocity that smooths joint Coulomb friction, rad/s", 1e-6, 1.0)
    disturbance_amplitude: tuple = param((0.5, 0.5), "amplitude a of the time-varying joint torque, N m", 0.0, 1e4)
    disturbance_frequency: float = param(0.5, "frequency nu of the time-varying joint torque, Hz", 0.0, 1e3)


@dataclass(frozen=True)
class Plant:
    """True physical parameters: the controllers never see these, only their own nominal model."""

    arm: ArmParams = field(default_factory=ArmParams)
    contact: ContactParams = field(default_factory=ContactParams)
    disturbance: DisturbanceParams = field(default_factory=DisturbanceParams)


def contact_wrench(c: ContactParams, r: np.ndarray, dr: np.ndarray) -> np.ndarray:
    """Force of the end effector on the wall, f : (..., 2), N, for position r and velocity dr (..., 2)."""
    d = r[..., 0] - c.wall_x
    if c.contact_model == "linear":
        fx = c.wall_stiffness * d
    else:
        fx = np.where(d > 0.0, np.maximum(c.wall_stiffness * d + c.wall_damping * dr[..., 0], 0.0), 0.0)
    fy = c.wall_friction * np.maximum(fx, 0.0) * np.tanh(dr[..., 1] / c.friction_velocity)
    return vec2(fx, fy)


def disturbance_torque(d: DisturbanceParams, dq: np.ndarray, t: float) -> np.ndarray:
    """omega(q, dq, t) : (..., 2), N m."""
    b = np.asarray(d.joint_viscous)
    fc = np.asarray(d.joint_coulomb)
    a = np.asarray(d.disturbance_amplitude)
    return -b * dq - fc * np.tanh(dq / d.coulomb_velocity) + a * np.sin(2.0 * np.pi * d.disturbance_frequency * t)


def measure(plant: Plant, q: np.ndarray, dq: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(r, f): tool position (..., 2) m and the wrench on the wall (..., 2) N, as a sensor reads them."""
    J = jacobian(plant.arm, q)
    r = forward_kinematics(plant.arm, q)
    dr = (J @ dq[..., None])[..., 0]
    return r, contact_wrench(plant.contact, r, dr)


def acceleration(plant: Plant, q: np.ndarray, dq: np.ndarray, tau: np.ndarray, t: float) -> np.ndarray:
    """ddq : (..., 2), rad/s^2, from M ddq = tau - J^T f + omega - C dq - g."""
    J = jacobian(plant.arm, q)
    r = forward_kinematics(plant.arm, q)
    dr = (J @ dq[..., None])[..., 0]
    f = contact_wrench(plant.contact, r, dr)
    rhs = (
        tau
        - (np.swapaxes(J, -1, -2) @ f[..., None])[..., 0]
        + disturbance_torque(plant.disturbance, dq, t)
        - (coriolis(plant.arm, q, dq) @ dq[..., None])[..., 0]
        - gravity_torque(plant.arm, q)
    )
    return solve2(inertia(plant.arm, q), rhs)


def step(plant: Plant, q: np.ndarray, dq: np.ndarray, tau: np.ndarray, t: float, dt: float, substeps: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Advance (q, dq) from t to t + dt under torque tau held constant, by `substeps` classical RK4 steps."""
    h = dt / substeps
    for i in range(substeps):
        ti = t + i * h
        k1q, k1v = dq, acceleration(plant, q, dq, tau, ti)
        k2q = dq + 0.5 * h * k1v
        k2v = acceleration(plant, q + 0.5 * h * k1q, k2q, tau, ti + 0.5 * h)
        k3q = dq + 0.5 * h * k2v
        k3v = acceleration(plant, q + 0.5 * h * k2q, k3q, tau, ti + 0.5 * h)
        k4q = dq + h * k3v
        k4v = acceleration(plant, q + h * k3q, k4q, tau, ti + h)
        q = q + (h / 6.0) * (k1q + 2.0 * k2q + 2.0 * k3q + k4q)
        dq = dq + (h / 6.0) * (k1v + 2.0 * k2v + 2.0 * k3v + k4v)
    return q, dq
