"""Torque mixer: the hybrid command tau = tau_p + tau_f that (2.1) applies at the joints."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hybrid_force_control.params import param


@dataclass(frozen=True)
class MixerConfig:
    """The mixer's parameters."""

    joint_names: tuple = param(("joint1", "joint2"), "names of the two joints, base first", read_only=True)


def mix(tau_p: np.ndarray, tau_f: np.ndarray) -> np.ndarray:
    """tau : (2,), N m, the sum of the position-loop and force-loop torques."""
    return tau_p + tau_f
