"""Position loop: the paper's joint-space PD (2.2) acting only along the wall (hybrid split).

    tau_p = J^T S_p J^-T (-K_p e_p - K_v de_p),    e_p = q - q_d,  de_p = dq - dq_d    (2.2), (2.3)

with q_d = IK(r_d), dq_d = J(q_d)^-1 dr_d and the paper's path along the wall

    y_d(t) = y_d0 + v_y t          (paper: y_d = 0.007 t + 0.5)

Why the split. (2.2) alone is a joint-space spring towards q_d; along the wall normal it
would fight the force loop, which wants the tool wherever the wall force equals f_d. Two
things keep them apart (README, "Hybrid split"):
- The desired point keeps the tool's measured normal coordinate: r_d = [x, y_d(t)],
  dr_d = [dx, dy_d], so the joint error e_p carries no normal-axis error at all.
- S_p = diag(0, 1) is the Raibert-Craig selection matrix in Cartesian space: the PD torque is
  mapped to the Cartesian force it exerts, J^-T tau, its normal (x) component is dropped, and
  the rest is mapped back with J^T. A y error would otherwise push along x too, since
  J^-T K_p J^-1 is not diagonal.
The normal axis belongs to the force loop alone. With `selection: false` the node applies
(2.2) literally towards r_d = [x_d, y_d(t)], x_d = wall_x + f_d / k_e being where the nominal
wall gives f_d, for comparison. Either way, a desired point beyond the arm's reach (y_d(t) runs
on without end) is moved radially to the nearest point the arm reaches (arm.clamp_to_reach,
1 mm inside the annulus, where the desired joint rates J^-1 dr_d stay finite).
"""
from __future__ import annotations

from dataclasses import dataclass

from hybrid_force_control.arm import ArmParams, clamp_to_reach, elbow_sign, ik_jacobian, kinematics, tool
from hybrid_force_control.lanes import SCALAR, Ops
from hybrid_force_control.params import ConfigError, param


@dataclass(frozen=True)
class PositionConfig:
    """Gains, desired path and the kinematic model of the position loop."""

    joint_names: tuple = param(("joint1", "joint2"), "names of the two joints, base first", read_only=True)
    kp: tuple = param((2500.0, 2500.0), "joint stiffness K_p of (2.2) (not in the paper; README 'Position gains'), N m/rad", 0.0, 1e6)
    kv: tuple = param((150.0, 150.0), "joint damping K_v of (2.2) (not in the paper; README 'Position gains'), N m s/rad", 0.0, 1e5)
    y_d0: float = param(0.5, "desired y at t = 0 (paper, Section 4), m", -10.0, 10.0)
    y_d_rate: float = param(0.007, "desired speed along the wall (paper, Section 4), m/s", -10.0, 10.0)
    f_d: float = param(5.0, "desired contact force (paper, Section 4), N", 0.0, 1e4)
    wall_x: float = param(1.6, "wall position along x (paper, Section 4), m", 0.0, 10.0, read_only=True)
    wall_stiffness: float = param(75.0, "nominal environment stiffness k_e used for x_d, N/m", 1.0, 1e7)
    l1: float = param(1.0, "nominal length of link 1 (Liu 2013), m", 1e-3, 10.0, read_only=True)
    l2: float = param(0.8, "nominal length of link 2 (Liu 2013), m", 1e-3, 10.0, read_only=True)
    elbow: str = param("up", "inverse-kinematics branch: up (q2 <= 0) or down", choices=("up", "down"), read_only=True)
    selection: bool = param(True, "drop the normal-axis part of the PD torque (Raibert-Craig S_p)")

    def __post_init__(self) -> None:
        if self.wall_x + self.f_d / self.wall_stiffness >= self.l1 + self.l2:
            raise ConfigError("x_d = wall_x + f_d / wall_stiffness lies outside the arm's reach")


SINGULAR_DET = 1e-6  # m^2, |det J| below which the arm counts as singular (det J = l1 l2 sin q2)


class PositionController:
    """Stateless joint-space PD of (2.2) with the hybrid split described in the module docstring.

    step() runs on floats, or with ops = VECTOR on arrays over a batch of runs.
    """

    def __init__(self, config: PositionConfig, ops: Ops = SCALAR) -> None:
        self.config = config
        self.ops = ops
        self.arm = ArmParams(l1=config.l1, l2=config.l2)
        self.kp = tuple(float(v) for v in config.kp)
        self.kv = tuple(float(v) for v in config.kv)
        self.sign = elbow_sign(config.elbow)
        self.x_d = config.wall_x + config.f_d / config.wall_stiffness

    def desired(self, t: float) -> tuple[tuple, tuple]:
        """r_d(t) = (x, y), m and dr_d(t), m/s."""
        c = self.config
        return (self.x_d, c.y_d0 + c.y_d_rate * t), (0.0, c.y_d_rate)

    def step(self, t: float, q: tuple, dq: tuple, sines: tuple | None = None) -> tuple:
        """tau_p = (tau1, tau2), N m, for time t (s), joint angles q = (q1, q2), rad and rates dq, rad/s;
        sines, if given, is (sin q1, cos q1, sin(q1 + q2), cos(q1 + q2)), already computed (Measurement.sines)."""
        ops, arm = self.ops, self.arm
        (q1, q2), (v1, v2) = q, dq
        (x_d, y_d), (dx_d, dy_d) = self.desired(t)
        x, _, j00, j01, j10, j11 = kinematics(arm, q1, q2, ops) if sines is None else tool(arm, *sines)
        if self.config.selection:  # the normal axis is the force loop's: no x error for the PD
            x_d, dx_d = x, j00 * v1 + j01 * v2
        x_d, y_d = clamp_to_reach(arm, x_d, y_d, ops)  # a path beyond the arm's reach: its nearest reachable point
        qd1, qd2, k00, k01, k10, k11 = ik_jacobian(arm, x_d, y_d, self.sign, ops)
        det_d = k00 * k11 - k01 * k10
        dqd1, dqd2 = (k11 * dx_d - k01 * dy_d) / det_d, (k00 * dy_d - k10 * dx_d) / det_d
        tau1 = -self.kp[0] * (q1 - qd1) - self.kv[0] * (v1 - dqd1)  # (2.2)
        tau2 = -self.kp[1] * (q2 - qd2) - self.kv[1] * (v2 - dqd2)
        if not self.config.selection:
            return tau1, tau2
        det = j00 * j11 - j01 * j10
        singular = ops.abs(det) < SINGULAR_DET  # stretched or folded arm: no Cartesian split, (2.2) as it is
        if ops is SCALAR:  # one run: a branch, where a batch needs its masks
            if singular:
                return tau1, tau2
            F_y = (j00 * tau2 - j01 * tau1) / det  # y of the Cartesian force that tau exerts, J^-T tau
            return j10 * F_y, j11 * F_y
        F_y = (j00 * tau2 - j01 * tau1) / ops.where(singular, 1.0, det)
        return ops.where(singular, tau1, j10 * F_y), ops.where(singular, tau2, j11 * F_y)
