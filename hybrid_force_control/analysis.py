"""Linearised force loop along the wall normal, for choosing the wall stiffness k_e.

With the tool on the wall at the operating pose, the normal axis behaves as a mass m_r
(n^T M_r n of the nominal model) against the wall spring k_e. With e = f - f_d, friction and
coupling neglected, and the model terms of (3.7) cancelling exactly:
- force PD, U = f_d - P e - D de:       de'' + (D k_e / m_r) de' + ((1 + P) k_e / m_r) e = 0
- RBFLN-HJI (3.7), k_r = 1/(2 gamma^2) + theta:
      e'' + (alpha + k_r / m_r) e' + ((alpha k_r + k_e^2) / m_r) e = 0
so omega_n^2 and 2 zeta omega_n are read off each line.
"""
from __future__ import annotations

import math

import numpy as np

from hybrid_force_control.arm import ArmParams, cartesian_dynamics, inverse_kinematics
from hybrid_force_control.force import ForceConfig


def normal_mass(arm: ArmParams, r: np.ndarray, elbow: str = "up") -> float:
    """m_r = n^T M_r n at tool position r (2,), m, at rest, kg."""
    q = inverse_kinematics(arm, r, elbow)
    M_r, _, _ = cartesian_dynamics(arm, q, np.zeros(2))
    return float(M_r[0, 0])


def force_loop_poles(config: ForceConfig, k_e: float, m_r: float) -> tuple[float, float]:
    """(omega_n rad/s, zeta) of the linearised force loop of the module docstring."""
    if config.controller == "pd":
        w2 = (1.0 + config.pd_p) * k_e / m_r
        two_zw = config.pd_d * k_e / m_r
    else:
        k_r = 1.0 / (2.0 * config.gamma**2) + config.theta
        w2 = (config.alpha * k_r + k_e**2) / m_r
        two_zw = config.alpha + k_r / m_r
    w = math.sqrt(w2)
    return w, two_zw / (2.0 * w)
