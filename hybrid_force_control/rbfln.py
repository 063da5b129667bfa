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

A unit whose exponent |s (X - c_j)|^2 / sigma_j^2 exceeds PHI_CUTOFF = 700 gives phi_j = 0
exactly instead of exp(-700) ~ 1e-304 or less: no sum of the network notices the difference,
and numpy's exp takes a slow path for every element whose result underflows (5 to 50 times
slower than the rest), which the batched network would otherwise pay on most of its slots.
"""
from __future__ import annotations

from dataclasses import dataclass

import math
from operator import mul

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


N_INPUTS = 4  # X = [q1, q2, dq1, dq2]
PHI_CUTOFF = 700.0  # phi_j = 0 above this exponent (module docstring)


class Rbfln:
    """Mutable network state for one run, as plain lists over the active units (a few, mostly).

    centres[j] (the input where unit j was added), widths[j], hidden weights W[j], idle
    counters idle_steps[j]; direct weights V = [bias, V_q1, V_q2, V_dq1, V_dq2]. Units are kept in
    the order they were added. hybrid_force_control.batch.BatchRbfln is the same network over a
    batch of runs, in arrays; a test checks that the two agree.
    """

    def __init__(self, ran: RanParams) -> None:
        self.configure(ran)
        self.centres: list[tuple] = []
        self.widths: list[float] = []
        self.W: list[float] = []
        self.V: list[float] = [0.0] * (N_INPUTS + 1)
        self.idle_steps: list[int] = []
        self.added = 0
        self.pruned = 0

    def configure(self, ran: RanParams) -> None:
        """Take new growth and pruning parameters; the units stay."""
        if len(ran.input_scale) != N_INPUTS:
            raise ConfigError(f"input_scale needs {N_INPUTS} values")
        self.ran = ran
        self.scale = tuple(float(v) for v in ran.input_scale)

    @property
    def n_units(self) -> int:
        return len(self.W)

    def delta(self, t: float) -> float:
        """Novelty distance delta(t), scaled input units."""
        r = self.ran
        return max(r.delta_min, r.delta_max * math.exp(-t / r.delta_tau))

    def features(self, X: tuple) -> tuple[list, float]:
        """(phi, nearest): hidden outputs phi[j], and the scaled distance to the nearest centre (inf if none)."""
        s0, s1, s2, s3 = self.scale
        x0, x1, x2, x3 = X
        phi, nearest2, exp = [], math.inf, math.exp
        append = phi.append
        for (c0, c1, c2, c3), w in zip(self.centres, self.widths):
            d0, d1, d2, d3 = s0 * (x0 - c0), s1 * (x1 - c1), s2 * (x2 - c2), s3 * (x3 - c3)
            d = d0 * d0 + d1 * d1 + d2 * d2 + d3 * d3
            if d < nearest2:  # min() as a comparison, without a call per unit
                nearest2 = d
            e = d / (w * w)
            append(exp(-e) if e <= PHI_CUTOFF else 0.0)
        return phi, math.sqrt(nearest2)

    def output(self, phi: list, X: tuple) -> float:
        """P_f W_f + X V_f."""
        V = self.V
        y = V[0] + V[1] * X[0] + V[2] * X[1] + V[3] * X[2] + V[4] * X[3]
        for p, w in zip(phi, self.W):
            y += p * w
        return y

    def learn(self, phi: list, X: tuple, s: float, gain_w: float, gain_v: float, eta: float, lam: float, dt: float, enabled: bool = True) -> None:
        """One forward-Euler step of dW = gain_w phi s - eta W, dV = gain_v [1, X] s - lam V.

        With gain_w = gain_v = 0 this is the paper's (3.6) exactly; see ForceController.
        """
        if not enabled:
            return
        kw, kv = 1.0 - dt * eta, 1.0 - dt * lam
        v0, v1, v2, v3, v4 = self.V
        if not (gain_w or gain_v):  # the paper's law: decay only (adding the zero terms changes no value)
            self.W = list(map(kw.__mul__, self.W))  # kw * w, without a comprehension's frame
            self.V = [kv * v0, kv * v1, kv * v2, kv * v3, kv * v4]
            return
        gw, gv = dt * gain_w * s, dt * gain_v * s
        self.W = [kw * w + gw * p for p, w in zip(phi, self.W)]
        self.V = [kv * v0 + gv, kv * v1 + gv * X[0], kv * v2 + gv * X[1], kv * v3 + gv * X[2], kv * v4 + gv * X[3]]

    def grow(self, X: tuple, nearest: float, error: float, t: float, enabled: bool = True) -> bool:
        """Add a unit at X when both RAN novelty conditions hold and there is room; True if added."""
        if not enabled or abs(error) <= self.ran.e_min:
            return False
        delta = self.delta(t)
        if nearest <= delta or len(self.W) >= self.ran.max_units:
            return False
        self.centres.append(tuple(float(x) for x in X))
        self.widths.append(self.ran.kappa * (nearest if math.isfinite(nearest) else delta))
        self.W.append(float(error))
        self.idle_steps.append(0)
        self.added += 1
        return True

    def prune(self, phi: list, enabled: bool = True) -> int:
        """MRAN pruning on this step's hidden outputs; returns the number of units removed.

        A unit added after phi was computed counts as contributing nothing this step.
        """
        W = self.W
        if not enabled or not W:
            return 0
        contribution = list(map(abs, map(mul, W, phi)))
        if len(phi) < len(W):
            contribution += [0.0] * (len(W) - len(phi))
        bound = self.ran.prune_threshold * max(contribution)
        # a unit at or below the bound is idle once more (with a peak of 0 every unit is), the others not
        self.idle_steps = idle = [n + 1 if c <= bound else 0 for n, c in zip(self.idle_steps, contribution)]
        window = self.ran.prune_window
        if max(idle) < window:
            return 0
        keep = [n < window for n in idle]
        for name in ("centres", "widths", "W", "idle_steps"):
            setattr(self, name, [v for v, k in zip(getattr(self, name), keep) if k])
        n = keep.count(False)
        self.pruned += n
        return n
