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
from typing import Callable, NamedTuple

import math

import numpy as np

from hybrid_force_control.arm import ArmParams
from hybrid_force_control.lanes import SCALAR, Ops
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


def contact_wrench(c: ContactParams, x, dx, dy, ops: Ops = SCALAR) -> tuple:
    """(f_x, f_y): force of the end effector on the wall, N, for tool x, m, and velocity (dx, dy), m/s."""
    d = x - c.wall_x
    if c.contact_model == "linear":
        fx = c.wall_stiffness * d
    else:
        fx = ops.where(d > 0.0, ops.maximum(c.wall_stiffness * d + c.wall_damping * dx, 0.0), 0.0 * d)
    return fx, c.wall_friction * ops.maximum(fx, 0.0) * ops.tanh(dy / c.friction_velocity)


def disturbance_torque(d: DisturbanceParams, dq1, dq2, t: float, ops: Ops = SCALAR) -> tuple:
    """omega(q, dq, t) = (w1, w2), N m."""
    (b1, b2), (f1, f2), (a1, a2) = d.joint_viscous, d.joint_coulomb, d.disturbance_amplitude
    wave = ops.sin(2.0 * math.pi * d.disturbance_frequency * t)
    v = d.coulomb_velocity
    return -b1 * dq1 - f1 * ops.tanh(dq1 / v) + a1 * wave, -b2 * dq2 - f2 * ops.tanh(dq2 / v) + a2 * wave


class Dynamics(NamedTuple):
    """The plant's sensors, right-hand side and integrator, with its numbers bound (see dynamics())."""

    measure: Callable  # (q1, q2, dq1, dq2) -> ((x, y), (f_x, f_y), (s1, c1, s12, c12)): tool position, m, the wrench on the wall, N, and the sines and cosines of q1 and q1 + q2 that gave them
    acceleration: Callable  # (q1, q2, dq1, dq2, tau1, tau2, t) -> (ddq1, ddq2)
    step: Callable  # (q1, q2, dq1, dq2, tau1, tau2, t, dt, substeps, sines=None) -> ((q1, q2), (dq1, dq2)); sines as measure() returns them


def dynamics(plant: Plant, ops: Ops = SCALAR) -> Dynamics:
    """What the sensors read, M ddq = tau - J^T f + omega - C dq - g, and its RK4 integrator, for one plant.

    The formulas are those of arm.py, contact_wrench and disturbance_torque, written out in one
    function body each with the plant's numbers bound once: on floats a call is then a few
    microseconds, several times less than through the separate functions. Terms that are zero
    in this plant (gravity in the paper's horizontal plane, the friction of a frictionless wall,
    and the tool velocity, which only that friction and the unilateral model's damping use) are
    left out, not computed as zeros: every operation left out saves its cost on floats and on a
    batch alike, and changes no result.
    """
    arm, c, d = plant.arm, plant.contact, plant.disturbance
    l1, l2, m1, m2, g0 = arm.l1, arm.l2, arm.m1, arm.m2, arm.gravity
    m2l2l2, m2l1l2 = m2 * l2 * l2, m2 * l1 * l2
    two_m2l1l2 = 2.0 * m2l1l2
    m11_0 = (m1 + m2) * l1 * l1 + m2l2l2
    g1_0, g2_0 = g0 * (m1 + m2) * l1, g0 * m2 * l2
    linear = c.contact_model == "linear"
    wall_x, k_e, b_e, mu, v_f = c.wall_x, c.wall_stiffness, c.wall_damping, c.wall_friction, c.friction_velocity
    (b1, b2), (fc1, fc2), (a1, a2) = d.joint_viscous, d.joint_coulomb, d.disturbance_amplitude
    neg_l1, neg_l2, neg_b1, neg_b2 = -l1, -l2, -b1, -b2
    v_c, omega_t = d.coulomb_velocity, 2.0 * math.pi * d.disturbance_frequency
    sin, cos, tanh, where, maximum = ops.sin, ops.cos, ops.tanh, ops.where, ops.maximum
    gravity = bool(np.any(g0 != 0.0))
    friction = bool(np.any(mu != 0.0))

    def measure(q1, q2, dq1, dq2):
        s1, c1 = sin(q1), cos(q1)
        q12 = q1 + q2
        s12, c12 = sin(q12), cos(q12)
        # tool and Jacobian (arm.kinematics)
        a, b = l1 * c1, l2 * c12
        c, d = l1 * s1, l2 * s12
        x = a + b
        dy = x * dq1 + b * dq2
        # wall (contact_wrench); a frictionless wall's f_y is a zero, signed as the friction term's would be
        pen = x - wall_x
        if linear:
            fx = k_e * pen
        else:  # the damping takes dx = J00 dq1 + J01 dq2, J00 = -c - d, J01 = -d
            fx = where(pen > 0.0, maximum(k_e * pen + b_e * ((-c - d) * dq1 + (-d) * dq2), 0.0), 0.0 * pen)
        fy = mu * maximum(fx, 0.0) * tanh(dy / v_f) if friction else 0.0 * dy
        return (x, c + d), (fx, fy), (s1, c1, s12, c12)

    def rhs(s1, c1, s12, c12, dq1, dq2, tau1, tau2, wave):
        """(ddq1, ddq2) from the sines and cosines of q1 and q1 + q2 (q enters through them only)
        and wave = sin(omega_t t), the disturbance's phase at the stage's time."""
        s2, c2 = s12 * c1 - c12 * s1, c12 * c1 + s12 * s1
        # tool and Jacobian (arm.tool)
        a, b = l1 * c1, l2 * c12
        j01 = neg_l2 * s12
        j00 = neg_l1 * s1 + j01
        j10 = a + b
        # wall (contact_wrench), as the joint torques J^T f
        pen = j10 - wall_x
        if linear:
            fx = k_e * pen
        else:
            fx = where(pen > 0.0, maximum(k_e * pen + b_e * (j00 * dq1 + j01 * dq2), 0.0), 0.0 * pen)
        if friction:
            fy = mu * maximum(fx, 0.0) * tanh((j10 * dq1 + b * dq2) / v_f)
            jf1, jf2 = j00 * fx + j10 * fy, j01 * fx + b * fy
        else:
            jf1, jf2 = j00 * fx, j01 * fx
        # omega (disturbance_torque)
        w1 = neg_b1 * dq1 - fc1 * tanh(dq1 / v_c) + a1 * wave
        w2 = neg_b2 * dq2 - fc2 * tanh(dq2 / v_c) + a2 * wave
        # C dq, g (arm.coriolis_h, arm.gravity_terms)
        h = m2l1l2 * s2
        rhs1 = tau1 - jf1 + w1 - (-h * dq2 * dq1 - h * (dq1 + dq2) * dq2)
        rhs2 = tau2 - jf2 + w2 - h * dq1 * dq1
        if gravity:
            g2 = g2_0 * c12
            rhs1, rhs2 = rhs1 - (g1_0 * c1 + g2), rhs2 - g2
        # M (arm.inertia_terms), solved by Cramer's rule
        m12 = m2l2l2 + m2l1l2 * c2
        m11 = m11_0 + two_m2l1l2 * c2
        det = m11 * m2l2l2 - m12 * m12
        return (m2l2l2 * rhs1 - m12 * rhs2) / det, (m11 * rhs2 - m12 * rhs1) / det

    def acceleration(q1, q2, dq1, dq2, tau1, tau2, t):
        q12 = q1 + q2
        return rhs(sin(q1), cos(q1), sin(q12), cos(q12), dq1, dq2, tau1, tau2, sin(omega_t * t))

    def step(q1, q2, v1, v2, u1, u2, t, dt, substeps=1, sines=None):
        """substeps classical RK4 steps; sines, if given, is measure()'s of (q1, q2), for the
        first stage. Each stage's sines are taken where it is called, not in a function of its
        own: on floats a call costs as much as a few of the operations."""
        h = dt / substeps
        hh, h6 = 0.5 * h, h / 6.0
        for i in range(substeps):
            ti = t + i * h
            wave = sin(omega_t * ti)
            if i or sines is None:
                p12 = q1 + q2
                a1, a2 = rhs(sin(q1), cos(q1), sin(p12), cos(p12), v1, v2, u1, u2, wave)
            else:
                a1, a2 = rhs(*sines, v1, v2, u1, u2, wave)
            wave = sin(omega_t * (ti + hh))  # the second and third stages' time
            bv1, bv2 = v1 + hh * a1, v2 + hh * a2
            p1, p2 = q1 + hh * v1, q2 + hh * v2
            p12 = p1 + p2
            b1, b2 = rhs(sin(p1), cos(p1), sin(p12), cos(p12), bv1, bv2, u1, u2, wave)
            cv1, cv2 = v1 + hh * b1, v2 + hh * b2
            p1, p2 = q1 + hh * bv1, q2 + hh * bv2
            p12 = p1 + p2
            c1, c2 = rhs(sin(p1), cos(p1), sin(p12), cos(p12), cv1, cv2, u1, u2, wave)
            dv1, dv2 = v1 + h * c1, v2 + h * c2
            p1, p2 = q1 + h * cv1, q2 + h * cv2
            p12 = p1 + p2
            d1, d2 = rhs(sin(p1), cos(p1), sin(p12), cos(p12), dv1, dv2, u1, u2, sin(omega_t * (ti + h)))
            q1, q2 = q1 + h6 * (v1 + 2.0 * bv1 + 2.0 * cv1 + dv1), q2 + h6 * (v2 + 2.0 * bv2 + 2.0 * cv2 + dv2)
            v1, v2 = v1 + h6 * (a1 + 2.0 * b1 + 2.0 * c1 + d1), v2 + h6 * (a2 + 2.0 * b2 + 2.0 * c2 + d2)
        return (q1, q2), (v1, v2)

    return Dynamics(measure, acceleration, step)


def measure(plant: Plant, q1, q2, dq1, dq2, ops: Ops = SCALAR) -> tuple:
    """((x, y), (f_x, f_y)): tool position, m, and the wrench on the wall, N, as a sensor reads them."""
    return dynamics(plant, ops).measure(q1, q2, dq1, dq2)[:2]


def acceleration(plant: Plant, q: tuple, dq: tuple, tau: tuple, t: float) -> tuple:
    """(ddq1, ddq2), rad/s^2, for q, dq, tau given as pairs (floats)."""
    return dynamics(plant).acceleration(*q, *dq, *tau, t)


def step(plant: Plant, q: tuple, dq: tuple, tau: tuple, t: float, dt: float, substeps: int = 1) -> tuple:
    """Advance (q, dq), pairs of floats, from t to t + dt under torque tau held constant, by
    `substeps` classical RK4 steps."""
    return dynamics(plant).step(*q, *dq, *tau, t, dt, substeps)
