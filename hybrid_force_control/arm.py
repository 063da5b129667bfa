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

The step functions of the core use the component forms (`trig`, `tool`, `kinematics`,
`inertia_terms`, `normal_rows`, `ik`, `ik_jacobian`), written on scalars with an Ops of
hybrid_force_control.lanes so that they run on Python floats for one run and on arrays for a
batch. The matrix forms below them (`inertia`, `jacobian`, `cartesian_dynamics`, ...) are built
from the same components and broadcast over leading axes: q of shape (..., 2) gives M of shape
(..., 2, 2).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hybrid_force_control.lanes import SCALAR, VECTOR, Ops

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


# Component forms: scalars (floats or batch arrays) in, scalars out.

def trig(q1, q2, ops: Ops = SCALAR) -> tuple:
    """(s1, c1, s12, c12, s2, c2): sines and cosines of q1, q1 + q2 and q2."""
    q12 = q1 + q2
    return with_q2(ops.sin(q1), ops.cos(q1), ops.sin(q12), ops.cos(q12))


def with_q2(s1, c1, s12, c12) -> tuple:
    """(s1, c1, s12, c12, s2, c2) of `trig`, from the sines and cosines of q1 and q1 + q2."""
    return s1, c1, s12, c12, s12 * c1 - c12 * s1, c12 * c1 + s12 * s1


def tool(p: ArmParams, s1, c1, s12, c12) -> tuple:
    """(x, y, j00, j01, j10, j11): tool position r, m, and the Jacobian J = dr/dq, m/rad."""
    a, b = p.l1 * c1, p.l2 * c12
    c, d = p.l1 * s1, p.l2 * s12
    return a + b, c + d, -c - d, -d, a + b, b


def kinematics(p: ArmParams, q1, q2, ops: Ops = SCALAR) -> tuple:
    """(x, y, j00, j01, j10, j11) of `tool` straight from the joint angles (no q2 terms needed)."""
    q12 = q1 + q2
    return tool(p, ops.sin(q1), ops.cos(q1), ops.sin(q12), ops.cos(q12))


def inertia_terms(p: ArmParams, c2) -> tuple:
    """(m11, m12, m22) of M(q), kg m^2."""
    m2l2 = p.m2 * p.l2 * p.l2
    m12 = m2l2 + p.m2 * p.l1 * p.l2 * c2
    return (p.m1 + p.m2) * p.l1 * p.l1 + m2l2 + 2.0 * p.m2 * p.l1 * p.l2 * c2, m12, m2l2


def coriolis_h(p: ArmParams, s2):
    """h = m2 l1 l2 sin q2 of C(q, dq), kg m^2."""
    return p.m2 * p.l1 * p.l2 * s2


def gravity_terms(p: ArmParams, c1, c12) -> tuple:
    """(g1, g2) of g(q), N m."""
    g2 = p.gravity * p.m2 * p.l2 * c12
    return p.gravity * (p.m1 + p.m2) * p.l1 * c1 + g2, g2


def normal_rows(p: ArmParams, q1, q2, dq1, dq2, ops: Ops = SCALAR, sines: tuple | None = None) -> tuple:
    """The normal (x) rows of (2.5) and the Jacobian, without forming a matrix.

    Returns (mr0, mr1, cr0, cr1, g_r, J, u) with [mr0, mr1] = n^T M_r, [cr0, cr1] = n^T C_r,
    g_r = n^T G_r for n = [1, 0], J = (j00, j01, j10, j11) and u = J^-1 n = (u0, u1), so that
    u . tau = n^T J^-T tau is the normal force of a joint torque tau. With a = M u:
    n^T M_r = a^T J^-1, n^T C_r = (u^T C - n^T M_r dJ) J^-1, g_r = u . g.
    sines, if given, is (s1, c1, s12, c12) of q, already computed (Measurement.sines).
    """
    s1, c1, s12, c12, s2, c2 = trig(q1, q2, ops) if sines is None else with_q2(*sines)
    _, _, j00, j01, j10, j11 = tool(p, s1, c1, s12, c12)
    det = j00 * j11 - j01 * j10
    i00, i01, i10, i11 = j11 / det, -j01 / det, -j10 / det, j00 / det  # J^-1
    m11, m12, m22 = inertia_terms(p, c2)
    a0, a1 = m11 * i00 + m12 * i10, m12 * i00 + m22 * i10
    mr0, mr1 = a0 * i00 + a1 * i10, a0 * i01 + a1 * i11
    h = coriolis_h(p, s2)
    dq12 = dq1 + dq2
    # dJ/dt
    e00 = -p.l1 * c1 * dq1 - p.l2 * c12 * dq12
    e01 = -p.l2 * c12 * dq12
    e10 = -p.l1 * s1 * dq1 - p.l2 * s12 * dq12
    e11 = -p.l2 * s12 * dq12
    # u^T C with C = [[-h dq2, -h dq12], [h dq1, 0]]
    uc0 = -h * dq2 * i00 + h * dq1 * i10
    uc1 = -h * dq12 * i00
    r0 = uc0 - (mr0 * e00 + mr1 * e10)
    r1 = uc1 - (mr0 * e01 + mr1 * e11)
    if p.gravity:
        g1, g2 = gravity_terms(p, c1, c12)
        g_r = i00 * g1 + i10 * g2
    else:  # the paper's horizontal plane; 0 shaped like the other outputs
        g_r = 0.0 * c1
    return mr0, mr1, r0 * i00 + r1 * i10, r0 * i01 + r1 * i11, g_r, (j00, j01, j10, j11), (i00, i10)


def _cos_q2(p: ArmParams, r2):
    """cos q2 that puts the tool at squared distance r2 = x^2 + y^2 (law of cosines); |.| > 1 out of reach."""
    return (r2 - p.l1 * p.l1 - p.l2 * p.l2) / (2.0 * p.l1 * p.l2)


def _ik(p: ArmParams, x, y, elbow_sign: float, ops: Ops) -> tuple:
    """(q1, q2, a, b, r2) of ik, with (a, b) = (l1 + l2 cos q2, l2 sin q2), the tool in the frame
    of link 1, and r2 = x^2 + y^2."""
    r2 = x * x + y * y
    c2 = _cos_q2(p, r2)
    if ops is SCALAR and abs(c2) > 1.0:
        raise ValueError(f"target {[x, y]} is out of the arm's reach")
    a, b = p.l1 + p.l2 * c2, p.l2 * elbow_sign * ops.sqrt((1.0 - c2) * (1.0 + c2))  # sin q2 from cos q2, on q2's branch
    return ops.atan2(y, x) - ops.atan2(b, a), elbow_sign * ops.acos(c2), a, b, r2


def ik(p: ArmParams, x, y, elbow_sign: float, ops: Ops = SCALAR) -> tuple:
    """(q1, q2) that put the tool at (x, y); elbow_sign -1 for "up" (q2 <= 0), +1 for "down".

    On floats, raises ValueError when the point is out of reach; on a batch, those lanes are NaN.
    """
    return _ik(p, x, y, elbow_sign, ops)[:2]


def ik_jacobian(p: ArmParams, x, y, elbow_sign: float, ops: Ops = SCALAR) -> tuple:
    """(q1, q2, j00, j01, j10, j11): ik's joints and the Jacobian there, for a point off the base.

    The Jacobian comes from (x, y) by algebra instead of the sines and cosines of the joints:
    with (a, b) the tool in the frame of link 1 and a^2 + b^2 = x^2 + y^2 = r^2 (law of cosines),
    cos q1 = (x a + y b) / r^2, sin q1 = (y a - x b) / r^2, and link 2 spans
    (l2 cos(q1 + q2), l2 sin(q1 + q2)) = (x - l1 cos q1, y - l1 sin q1); see `tool`.
    """
    q1, q2, a, b, r2 = _ik(p, x, y, elbow_sign, ops)
    c1, s1 = (x * a + y * b) / r2, (y * a - x * b) / r2
    return q1, q2, -y, p.l1 * s1 - y, x, x - p.l1 * c1


ELBOW_SIGN = {"up": -1.0, "down": 1.0}


def elbow_sign(elbow: str) -> float:
    if elbow not in ELBOW_SIGN:
        raise ValueError(f"elbow must be 'up' or 'down', not {elbow!r}")
    return ELBOW_SIGN[elbow]


# Matrix forms, for analysis and tests: (..., 2) and (..., 2, 2) arrays.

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


def _trig(q: np.ndarray) -> tuple:
    return trig(np.asarray(q)[..., 0], np.asarray(q)[..., 1], VECTOR)


def inertia(p: ArmParams, q: np.ndarray) -> np.ndarray:
    """M(q) : (..., 2, 2), kg m^2, symmetric positive definite."""
    m11, m12, m22 = inertia_terms(p, _trig(q)[5])
    return mat2(m11, m12, m12, m22)


def coriolis(p: ArmParams, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
    """C(q, dq) : (..., 2, 2), kg m^2/s, such that C dq is the Coriolis/centrifugal torque."""
    h = coriolis_h(p, _trig(q)[4])
    return mat2(-h * dq[..., 1], -h * (dq[..., 0] + dq[..., 1]), h * dq[..., 0], 0.0)


def gravity_torque(p: ArmParams, q: np.ndarray) -> np.ndarray:
    """g(q) : (..., 2), N m."""
    _, c1, _, c12, _, _ = _trig(q)
    return vec2(*gravity_terms(p, c1, c12))


def forward_kinematics(p: ArmParams, q: np.ndarray) -> np.ndarray:
    """End-effector position r : (..., 2), m."""
    return vec2(*tool(p, *_trig(q)[:4])[:2])


def jacobian(p: ArmParams, q: np.ndarray) -> np.ndarray:
    """J(q) = dr/dq : (..., 2, 2), m/rad."""
    return mat2(*tool(p, *_trig(q)[:4])[2:])


def jacobian_dot(p: ArmParams, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
    """dJ/dt(q, dq) : (..., 2, 2), m/(rad s)."""
    s1, c1, s12, c12, _, _ = _trig(q)
    dq12 = dq[..., 0] + dq[..., 1]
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
    sign = elbow_sign(elbow)
    r = np.asarray(r, dtype=float)
    x, y = r[..., 0], r[..., 1]
    if np.any(np.abs(_cos_q2(p, x * x + y * y)) > 1.0):
        raise ValueError(f"target {r.tolist()} is out of the arm's reach")
    return vec2(*ik(p, x, y, sign, VECTOR))


def clamp_to_reach(p: ArmParams, x, y, ops: Ops = SCALAR, margin: float = 1e-3) -> tuple:
    """(x, y), m, moved radially into the annulus |l1 - l2| + margin <= |r| <= l1 + l2 - margin."""
    radius = ops.hypot(x, y)
    lo, hi = abs(p.l1 - p.l2) + margin, p.l1 + p.l2 - margin
    if ops is SCALAR:  # the common case, without the batch's masks
        if lo <= radius <= hi:
            return x, y
        if radius == 0.0:
            return lo, 0.0
    scale = ops.minimum(ops.maximum(radius, lo), hi) / ops.maximum(radius, 1e-300)
    at_origin = radius == 0.0
    return ops.where(at_origin, lo, x * scale), ops.where(at_origin, 0.0, y * scale)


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
