"""Radial basis functional link network (RBFLN) whose hidden layer a resource allocating network grows.

Output (the paper's P_f W_f + X V_f, Section 3):

    y(X) = sum_j W_j phi_j(X) + [1, X] . V,    phi_j(X) = exp(-|s * (X - c_j)|^2 / sigma_j^2)

The hidden RBF layer P_f W_f is local; the direct input-to-output link X V_f (with a bias)
answers at once everywhere, which is what the paper means by "compensates for the slow
response of RBF". s is a per-input scale, so that angles and rates weigh alike in distances.

Structure by RAN (Platt 1991, "A resource-allocating network for function interpolation"):
at each step, with novelty distance delta(t) = max(delta_min, delta_max exp(-t / tau_delta)),
a unit is added at the current input only when BOTH
    - the scaled distance d to the nearest centre exceeds delta(t), and
    - the error |e| exceeds e_min;
its centre is the input, its width sigma = kappa d (kappa delta(t) for the first unit), and its
weight is the error e. Pruning follows MRAN (Lu, Sundararajan, Saratchandran 1997): a unit whose
normalised contribution |W_j phi_j| / max_i |W_i phi_i| stays below prune_threshold for
prune_window consecutive steps is removed. A hard cap max_units bounds the network; at the cap
no unit is added.

Storage has a fixed capacity (max_units) with an active mask, so the state has a fixed shape.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hybrid_force_control.params import ConfigError, param


@dataclass(frozen=True)
class RanParams:
    """Growth and pruning of the hidden layer."""

    max_units: int = param(40, "hard cap on hidden units", 0, 1000, read_only=True)
    delta_max: float = param(0.5, "initial novelty distance delta_max (scaled input units)", 1e-6, 1e3)
    delta_min: float = param(0.1, "final novelty distance delta_min (scaled input units); > 0 so that no unit has zero width", 1e-6, 1e3)
    delta_tau: float = param(2.0, "time constant of the decay from delta_max to delta_min, s", 1e-6, 1e6)
    e_min: float = param(0.2, "error a new unit needs, N", 0.0, 1e6)
    kappa: float = param(0.87, "overlap factor: width = kappa x distance to the nearest centre (Platt 1991)", 1e-6, 100.0)
    prune_threshold: float = param(0.01, "normalised contribution below which a unit counts as idle", 0.0, 1.0)
    prune_window: int = param(500, "consecutive idle steps before a unit is pruned", 1, 10**9)
    input_scale: tuple = param((3.0, 3.0, 3.0, 3.0), "scale s of the inputs [q1, q2, dq1, dq2] in distances, 1/rad and s/rad", 0.0, 1e6)

    def __post_init__(self) -> None:
        if self.delta_min > self.delta_max:
            raise ConfigError("delta_min must not exceed delta_max")


class Rbfln:
    """Mutable network state: centres, widths, hidden weights W, direct weights V, idle counters."""

    def __init__(self, ran: RanParams, n_inputs: int = 4) -> None:
        self.ran = ran
        self.scale = np.asarray(ran.input_scale, dtype=float)
        if self.scale.shape != (n_inputs,):
            raise ConfigError(f"input_scale needs {n_inputs} values")
        cap = ran.max_units
        self.centres = np.zeros((cap, n_inputs))
        self.widths = np.ones(cap)
        self.W = np.zeros(cap)
        self.V = np.zeros(n_inputs + 1)
        self.active = np.zeros(cap, dtype=bool)
        self.idle_steps = np.zeros(cap, dtype=np.int64)
        self.added = 0
        self.pruned = 0

    @property
    def n_units(self) -> int:
        return int(self.active.sum())

    def delta(self, t: float) -> float:
        """Novelty distance delta(t), scaled input units."""
        r = self.ran
        return max(r.delta_min, r.delta_max * float(np.exp(-t / r.delta_tau)))

    def features(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(phi, X_aug, dist): hidden outputs (cap,) (0 for free slots), [1, X] (n+1,), scaled distances (cap,)."""
        dist = np.sqrt((((X - self.centres) * self.scale) ** 2).sum(-1))
        phi = np.where(self.active, np.exp(-((dist / self.widths) ** 2)), 0.0)
        return phi, np.concatenate(([1.0], X)), dist

    def output(self, phi: np.ndarray, X_aug: np.ndarray) -> float:
        """P_f W_f + X V_f."""
        return float(phi @ self.W + X_aug @ self.V)

    def learn(self, phi: np.ndarray, X_aug: np.ndarray, s: float, gain_w: float, gain_v: float, eta: float, lam: float, dt: float) -> None:
        """One forward-Euler step of dW = gain_w phi s - eta W, dV = gain_v X s - lam V.

        With gain_w = gain_v = 0 this is the paper's (3.6) exactly; see ForceController.
        """
        self.W = self.W + dt * (gain_w * phi * s - eta * self.W)
        self.V = self.V + dt * (gain_v * X_aug * s - lam * self.V)

    def grow(self, X: np.ndarray, dist: np.ndarray, error: float, t: float) -> bool:
        """Add a unit at X when both RAN novelty conditions hold and there is room; True if added."""
        if abs(error) <= self.ran.e_min:
            return False
        delta = self.delta(t)
        d = float(dist[self.active].min()) if self.active.any() else np.inf
        if d <= delta:
            return False
        free = np.flatnonzero(~self.active)
        if free.size == 0:
            return False
        j = free[0]
        self.centres[j] = X
        self.widths[j] = self.ran.kappa * (d if np.isfinite(d) else delta)
        self.W[j] = error
        self.active[j] = True
        self.idle_steps[j] = 0
        self.added += 1
        return True

    def prune(self, phi: np.ndarray) -> int:
        """MRAN pruning on this step's hidden outputs; returns the number of units removed."""
        if not self.active.any():
            return 0
        contribution = np.abs(self.W * phi)
        peak = contribution.max()
        idle = self.active & (contribution <= self.ran.prune_threshold * peak if peak > 0.0 else self.active)
        self.idle_steps = np.where(idle, self.idle_steps + 1, 0)
        drop = self.active & (self.idle_steps >= self.ran.prune_window)
        n = int(drop.sum())
        if n:
            self.active &= ~drop
            self.W[drop] = 0.0
            self.idle_steps[drop] = 0
            self.pruned += n
        return n
