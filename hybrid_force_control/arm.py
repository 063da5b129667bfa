"""Planar two-link arm with point masses at the link ends: dynamics and kinematics in closed form.

    M(q) ddq + C(q, dq) dq + g(q) = tau                                   (2.1, left side)

with, for c2 = cos q2, s2 = sin q2, c1 = cos q1, c12 = cos(q1 + q2), h = m2 l1 l2 s2,

    M = [[(m1 + m2) l1^2 + m2 l2^2 + 2 m2 l1 l2 c2,  m2 l2^2 + m2 l1 l2 c2],
         [m2 l2^2 + m2 l1 l2 c2,                     m2 l2^2              ]]
    C = [[-h dq2, -h (dq1 + dq2)],
         [ h dq1,  0            ]]
    g = g0 [(m1 + m2) l1 c1 + m2 l2 c12,  m2 l2 c12]

C is the Christoffel form, so dM/dt - 2C is skew-symmetric. Forward kinematics
r = [l1 c1 + l2 c12, l1 s1 + l2 s12], J = dr/dq, and the Cartesian (operational-space) terms
of (2.5): M_r = J^-T M J^-1, C_r = J^-T (C - M J^-1 dJ) J^-1, G_r = J^-T g.

Every function broadcasts over leading axes: q of shape (..., 2) gives M of shape (..., 2, 2).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hybrid_force_control.params import param


@dataclass(frozen=True)
class ArmParams:
    """Link masses and lengths of the two-link arm.

    Defaults: the two-link arm of Liu, *RBF Neural Network Control for Mechanical Systems*
    (Tsinghua/Springer 2013), the example that the paper's RBF + HJI force law comes from:
    point masses m1 = 1 kg, m2 = 1.5 kg, lengths l1 = 1 m, l2 = 0.8 m. The paper works in the
    horizontal plane (Section 4), so gravity defaults to 0.
    """

    m1: float = param(1.0, "mass at the end of link 1 (Liu 2013), kg", 1e-3, 1e3)
    m2: float = param(1.5, "mass at the end of link 2 (Liu 2013), kg", 1e-3, 1e3)
    l1: float = param(1.0, "length of link 1 (Liu 2013), m", 1e-3, 10.0)
    l2: float = param(0.8, "length of link 2 (Liu 2013), m", 1e-3, 10.0)
    gravity: float = param(0.0, "gravity along -y of the arm plane; 0 for the paper's horizontal plane, m/s^2", 0.0, 20.0)


def vec2(a, b) -> np.ndarray:
    """Two broadcastable entries as (..., 2); single values take a fast path."""
    if np.ndim(a) == 0 and np.ndim(b) == 0:
        return np.array((a, b), dtype=float)
    shape = np.broadcast_shapes(np.shape(a), np.shape(b))
    out = np.empty(shape + (2,))
    out[..., 0], out[..., 1] = a, b
    return out


def mat2(a, b, c, d) -> np.ndarray:
    """Four broadcastable entries as (..., 2, 2) [[a, b], [c, d]]; single values take a fast path."""
    if np.ndim(a) == 0 and np.ndim(b) == 0 and np.ndim(c) == 0 and np.ndim(d) == 0:
        return np.array(((a, b), (c, d)), dtype=float)
    shape = np.broadcast_shapes(np.shape(a), np.shape(b), np.shape(c), np.shape(d))
    out = np.empty(shape + (2, 2))
    out[..., 0, 0], out[..., 0, 1], out[..., 1, 0], out[..., 1, 1] = a, b, c, d
    return out


def inertia(p: ArmParams, q: np.ndarray) -> np.ndarray:
    """M(q) : (..., 2, 2), kg m^2, symmetric positive definite."""
    c2 = np.cos(q[..., 1])
    m12 = p.m2 * p.l2**2 + p.m2 * p.l1 * p.l2 * c2
    m11 = (p.m1 + p.m2) * p.l1**2 + p.m2 * p.l2**2 + 2.0 * p.m2 * p.l1 * p.l2 * c2
    return mat2(m11, m12, m12, p.m2 * p.l2**2)


def coriolis(p: ArmParams, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
    """C(q, dq) : (..., 2, 2), kg m^2/s, such that C dq is the Coriolis/centrifugal torque."""
    h = p.m2 * p.l1 * p.l2 * np.sin(q[..., 1])
    return mat2(-h * dq[..., 1], -h * (dq[..., 0] + dq[..., 1]), h * dq[..., 0], 0.0)


def gravity_torque(p: ArmParams, q: np.ndarray) -> np.ndarray:
    """g(q) : (..., 2), N m."""
    c1 = np.cos(q[..., 0])
    c12 = np.cos(q[..., 0] + q[..., 1])
    g2 = p.gravity * p.m2 * p.l2 * c12
    return vec2(p.gravity * (p.m1 + p.m2) * p.l1 * c1 + g2, g2)


def forward_kinematics(p: ArmParams, q: np.ndarray) -> np.ndarray:
    """End-effector position r : (..., 2), m."""
    q12 = q[..., 0] + q[..., 1]
    return vec2(p.l1 * np.cos(q[..., 0]) + p.l2 * np.cos(q12), p.l1 * np.sin(q[..., 0]) + p.l2 * np.sin(q12))


def jacobian(p: ArmParams, q: np.ndarray) -> np.ndarray:
    """J(q) = dr/dq : (..., 2, 2), m/rad."""
    q12 = q[..., 0] + q[..., 1]
    s1, c1, s12, c12 = np.sin(q[..., 0]), np.cos(q[..., 0]), np.sin(q12), np.cos(q12)
    return mat2(-p.l1 * s1 - p.l2 * s12, -p.l2 * s12, p.l1 * c1 + p.l2 * c12, p.l2 * c12)


def jacobian_dot(p: ArmParams, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
    """dJ/dt(q, dq) : (..., 2, 2), m/(rad s)."""
    q12 = q[..., 0] + q[..., 1]
    dq12 = dq[..., 0] + dq[..., 1]
    s1, c1, s12, c12 = np.sin(q[..., 0]), np.cos(q[..., 0]), np.sin(q12), np.cos(q12)
    return mat2(
        -p.l1 * c1 * dq[..., 0] - p.l2 * c12 * dq12,
        -p.l2 * c12 * dq12,
        -p.l1 * s1 * dq[..., 0] - p.l2 * s12 * dq12,
        -p.l2 * s12 * dq12,
    )


def inverse_kinematics(p: ArmParams, r: np.ndarray, elbow: str = "up") -> np.ndarray:
    """Joint angles q : (..., 2), rad, that put the end effector at r : (..., 2), m.

    elbow "up" takes q2 <= 0 (the elbow lies to the left of the base-to-tool line, above it
    for a tool reaching along +x); "down" takes q2 >= 0.
    Raises ValueError when r is out of reach.
    """
    if elbow not in ("up", "down"):
        raise ValueError(f"elbow must be 'up' or 'down', not {elbow!r}")
    x, y = r[..., 0], r[..., 1]
    c2 = (x * x + y * y - p.l1**2 - p.l2**2) / (2.0 * p.l1 * p.l2)
    if np.any(np.abs(c2) > 1.0):
        raise ValueError(f"target {np.asarray(r).tolist()} is out of the arm's reach")
    q2 = np.arccos(c2) * (-1.0 if elbow == "up" else 1.0)
    q1 = np.arctan2(y, x) - np.arctan2(p.l2 * np.sin(q2), p.l1 + p.l2 * np.cos(q2))
    return vec2(q1, q2)


def clamp_to_reach(p: ArmParams, r: np.ndarray, margin: float = 1e-3) -> np.ndarray:
    """r : (2,), m, moved radially into the annulus |l1 - l2| + margin <= |r| <= l1 + l2 - margin."""
    radius = float(np.hypot(r[0], r[1]))
    lo, hi = abs(p.l1 - p.l2) + margin, p.l1 + p.l2 - margin
    if lo <= radius <= hi:
        return r
    if radius == 0.0:
        return np.array([lo, 0.0])
    return r * (min(max(radius, lo), hi) / radius)


def solve2(A: np.ndarray, b: np.ndarray) -> np.ndarray:
    """x = A^-1 b for A : (..., 2, 2), b : (..., 2), by Cramer's rule (exact, no LAPACK call)."""
    a, bb, c, d = A[..., 0, 0], A[..., 0, 1], A[..., 1, 0], A[..., 1, 1]
    det = a * d - bb * c
    return vec2((d * b[..., 0] - bb * b[..., 1]) / det, (a * b[..., 1] - c * b[..., 0]) / det)


def inv2(A: np.ndarray) -> np.ndarray:
    """A^-1 for A : (..., 2, 2)."""
    a, b, c, d = A[..., 0, 0], A[..., 0, 1], A[..., 1, 0], A[..., 1, 1]
    det = a * d - b * c
    return mat2(d / det, -b / det, -c / det, a / det)


def cartesian_dynamics(p: ArmParams, q: np.ndarray, dq: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(M_r, C_r, G_r) of (2.5): Cartesian inertia (..., 2, 2) kg, C_r (..., 2, 2) kg/s, G_r (..., 2) N."""
    M = inertia(p, q)
    J_inv = inv2(jacobian(p, q))
    J_inv_T = np.swapaxes(J_inv, -1, -2)
    M_r = J_inv_T @ M @ J_inv
    C_r = J_inv_T @ (coriolis(p, q, dq) - M @ J_inv @ jacobian_dot(p, q, dq)) @ J_inv
    G_r = (J_inv_T @ gravity_torque(p, q)[..., None])[..., 0]
    return M_r, C_r, G_r
