"""Batched offline engine: many scenarios that differ in their plant, stepped together in numpy.

A batch shares the controllers' configuration (the laws, gains and nominal models) and the
time base; the true plant (arm masses, wall, friction, disturbance) may differ per lane, which
is what a robustness sweep varies. Each plant number becomes an array over the lanes, and the
Simulator, PositionController, ForceController and Mixer of the single-run engine step all lanes
at once with the VECTOR ops of hybrid_force_control.lanes. The network is BatchRbfln, the
Rbfln of rbfln.py in arrays: fixed capacity max_units per lane with an active mask; a unit
goes into the lowest free slot.

A lane is the single run of its scenario up to floating-point rounding (the sums run in a
different order); test_batch checks that the metrics agree. A lane that diverges turns NaN
and counts as not converged; the other lanes are not affected.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from types import SimpleNamespace
from typing import Callable, Sequence

import numpy as np

from hybrid_force_control.engine import PROGRESS_EVERY, ClosedLoop, Scenario
from hybrid_force_control.force import ForceController
from hybrid_force_control.lanes import VECTOR
from hybrid_force_control.metrics import Signals, compute
from hybrid_force_control.mixer import Mixer
from hybrid_force_control.params import ConfigError
from hybrid_force_control.position import PositionController
from hybrid_force_control.rbfln import N_INPUTS, PHI_CUTOFF, RanParams
from hybrid_force_control.timebase import ns_to_s
from sim_node.simulator import Simulator


def stack(items: Sequence) -> SimpleNamespace:
    """Dataclass instances of one type as one namespace: a number field that differs between the
    items becomes an array over them, a tuple of numbers a tuple of arrays; a number that is the
    same in all stays a float, and a text or flag field must be the same in all. A float keeps
    the work on floats alone at a float's cost (the constants dynamics() binds, sin(omega t) of
    the scalar time); beside a lane array it costs numpy 2.4 about 0.3 µs more a call than an
    array or a 0-d array would (0-d arrays would save 0.6 % of the instructions of a batched
    step; not taken, as they are mutable where a float is not)."""
    out = {}
    for f in dataclasses.fields(items[0]):
        values = [getattr(item, f.name) for item in items]
        first = values[0]
        if isinstance(first, (str, bool)):
            if any(v != first for v in values):
                raise ConfigError(f"{f.name} must be the same in every scenario of a batch")
            out[f.name] = first
        elif isinstance(first, tuple):
            out[f.name] = tuple(_lanes(column) for column in zip(*values))
        else:
            out[f.name] = _lanes(values)
    return SimpleNamespace(**out)


def _lanes(values: Sequence[float]) -> float | np.ndarray:
    """One float if every value is the same, else the array of them."""
    first = values[0]
    return float(first) if all(v == first for v in values) else np.array(values, dtype=float)


class BatchRbfln:
    """The RBFLN of rbfln.Rbfln for `lanes` runs at once, with the same methods on arrays.

    The per-unit arrays are unit-first, (max_units, lanes), so that the reductions over the units
    of each lane (nearest centre, largest contribution, unit count) run along contiguous rows:
    numpy reduces a (500, 40) array along its short last axis 8x slower than a (40, 500) one
    along its first. centres, widths, W, active and idle_steps are lane-first views of them.
    A free slot has |sC|^2 = inf, so its distance is inf and features() cuts its phi to 0 with
    the far units': no separate mask of active slots is applied per step. The per-step
    arithmetic on (units, lanes) arrays writes into buffers kept here: fresh temporaries of that
    size (160 kB at 40 x 500) cost more than the arithmetic (the figures are in the commit that
    made the change). So the phi that features() returns is valid until its next call. A lane's
    unit count is added - pruned.
    """

    def __init__(self, ran: RanParams, lanes: int) -> None:
        self.configure(ran)
        cap = ran.max_units
        self._centres = np.zeros((cap, lanes, N_INPUTS))
        self._widths = np.ones((cap, lanes))
        self._W = np.zeros((cap, lanes))
        self.V = np.zeros((lanes, N_INPUTS + 1))
        self._active = np.zeros((cap, lanes), dtype=bool)
        self._idle = np.zeros((cap, lanes), dtype=np.int32)  # prune_window <= 1e9 fits; half the cost of int64 counts
        self.added = np.zeros(lanes, dtype=np.int64)
        self.pruned = np.zeros(lanes, dtype=np.int64)
        self.used = 0  # slots [0, used) may be active in some lane; the rest are free everywhere
        self._d2, self._phi, self._tmp = (np.empty((cap, lanes)) for _ in range(3))
        self._sX = np.empty((N_INPUTS, lanes))
        self._scale_centres()

    centres = property(lambda self: self._centres.transpose(1, 0, 2), doc="(lanes, max_units, inputs) view")
    widths = property(lambda self: self._widths.T, doc="(lanes, max_units) view")
    W = property(lambda self: self._W.T, doc="(lanes, max_units) view")
    active = property(lambda self: self._active.T, doc="(lanes, max_units) view")
    idle_steps = property(lambda self: self._idle.T, doc="(lanes, max_units) view")

    def configure(self, ran: RanParams) -> None:
        self.ran = ran
        self.scale = np.asarray(ran.input_scale, dtype=float)
        if hasattr(self, "_centres"):
            self._scale_centres()

    def _scale_centres(self) -> None:
        """What features() uses: -2 sC, the scaled centres times -2 (exact in floating point),
        input-first (inputs, units, lanes); |sC|^2 (inf for a free slot); and -1 / width^2."""
        sc = self._centres * self.scale
        self._m2sc = np.ascontiguousarray(-2.0 * sc.transpose(2, 0, 1))
        self._cc = np.where(self._active, np.einsum("kli,kli->kl", sc, sc), np.inf)
        self._neg_inv_w2 = -1.0 / (self._widths * self._widths)

    @property
    def n_units(self) -> np.ndarray:
        return self.added - self.pruned

    def delta(self, t: float) -> float:
        r = self.ran
        return max(r.delta_min, r.delta_max * float(np.exp(-t / r.delta_tau)))

    def features(self, X: tuple) -> tuple[np.ndarray, np.ndarray]:
        """(phi (used, lanes), nearest (lanes,)): see Rbfln.features.

        The scaled squared distance is expanded, |sX|^2 - 2 sX.sC + |sC|^2, which needs no
        (units, lanes, inputs) temporary: the distances differ from Rbfln's direct sum by
        rounding only (relative 1e-16 of |sX|^2), far below every RAN threshold; so a distance
        may come out as -1e-16, which only the nearest one is clamped for.

        exp runs only on the exponents that are not cut, gathered by their flat indices; the
        rest of phi is 0 (a free slot's exponent is -inf, a diverged lane's NaN, whose output is
        NaN through X anyway). In a sweep of the paper scenario about a third of the 40 x 500
        slots are active. Numpy's exp on all of them, the cut ones clamped to -PHI_CUTOFF, took
        183 µs a step on such a mask (101 µs on as many values none of which is near -700: exp
        is slow there); gathered, 54 µs.
        """
        u = self.used
        lanes = self.V.shape[0]
        if u == 0:
            return np.zeros((0, lanes)), np.full(lanes, np.inf)
        d2, phi = self._d2[:u], self._phi[:u]
        s = self._sX
        for i in range(N_INPUTS):
            np.multiply(X[i], self.scale[i], out=s[i])
        np.einsum("iul,il->ul", self._m2sc[:, :u], s, out=d2)
        d2 += np.einsum("il,il->l", s, s)
        d2 += self._cc[:u]
        nearest = np.sqrt(np.maximum(d2.min(axis=0), 0.0))
        exponent = np.multiply(d2, self._neg_inv_w2[:u], out=d2).ravel()
        kept = np.flatnonzero(exponent >= -PHI_CUTOFF)
        phi.fill(0.0)
        phi.ravel()[kept] = np.exp(exponent[kept])
        return phi, nearest

    def output(self, phi: np.ndarray, X: tuple) -> np.ndarray:
        V = self.V
        return np.einsum("kl,kl->l", phi, self._W[:phi.shape[0]]) + V[:, 0] + V[:, 1] * X[0] + V[:, 2] * X[1] + V[:, 3] * X[2] + V[:, 4] * X[3]

    def learn(self, phi, X, s, gain_w, gain_v, eta, lam, dt, enabled) -> None:
        """A lane that is not enabled keeps its weights: its decay factor is 1 and its gain 0.
        A zero gain's term is left out, as Rbfln.learn leaves out both for the paper's law."""
        u = phi.shape[0]
        on = np.asarray(enabled)
        decay_w, decay_v = np.where(on, 1.0 - dt * eta, 1.0), np.where(on, 1.0 - dt * lam, 1.0)
        W = self._W[:u]
        W *= decay_w
        if gain_w:
            W += np.multiply(phi, np.where(on, dt * gain_w * s, 0.0), out=self._tmp[:u])
        V = self.V * decay_v[:, None]
        if gain_v:
            gv = np.where(on, dt * gain_v * s, 0.0)
            V[:, 0] += gv
            for i in range(N_INPUTS):
                V[:, i + 1] += gv * X[i]
        self.V = V

    def grow(self, X, nearest, error, t, enabled) -> None:
        r = self.ran
        delta = self.delta(t)
        add = enabled & (np.abs(error) > r.e_min) & (nearest > delta) & (self.added - self.pruned < r.max_units)
        lanes = np.flatnonzero(add)
        if not lanes.size:
            return
        # The arrays of the few lanes that add a unit are gathered, not the whole batch's: a grow
        # happens in some lane on most steps of a sweep.
        slots = self._active[:, lanes].argmin(axis=0)  # the lowest free slot
        at = slots * add.size + lanes  # flat index into the (units, lanes) arrays: one index for all of them
        centre = np.stack([x[lanes] for x in X], axis=-1)
        self._centres.reshape(-1, N_INPUTS)[at] = centre
        sc = centre * self.scale
        self._m2sc.reshape(N_INPUTS, -1)[:, at] = -2.0 * sc.T
        self._cc.ravel()[at] = np.einsum("li,li->l", sc, sc)
        d = nearest[lanes]
        width = r.kappa * np.where(np.isfinite(d), d, delta)
        self._widths.ravel()[at] = width
        self._neg_inv_w2.ravel()[at] = -1.0 / (width * width)
        self._W.ravel()[at] = error[lanes]
        self._active.ravel()[at] = True
        self._idle.ravel()[at] = 0
        self.added[lanes] += 1
        self.used = max(self.used, int(slots.max()) + 1)

    def prune(self, phi, enabled) -> None:
        u = self.used
        if u == 0:
            return
        active = self._active[:u]
        if phi.shape[0] < u:  # units added after phi was computed contribute nothing this step
            phi = np.pad(phi, ((0, u - phi.shape[0]), (0, 0)))
        contribution = np.multiply(self._W[:u], phi, out=self._tmp[:u])
        np.abs(contribution, out=contribution)
        counting = contribution <= self.ran.prune_threshold * contribution.max(axis=0)  # with a peak of 0 every unit is idle
        counting &= active
        idle = self._idle[:u]
        if enabled is True or np.all(enabled):
            idle += 1
            idle *= counting  # one more idle step, or 0 for a unit that contributed (and a free slot)
        else:
            np.copyto(idle, (idle + 1) * counting, where=np.asarray(enabled))  # lanes that are off keep their counts
        if idle.max() >= self.ran.prune_window:  # one reduction; the indices only when a unit goes
            # Flat indices of the few units that go, as in grow(): a unit goes in some lane on
            # most steps of a sweep, and a boolean mask would walk all (units, lanes) per array.
            at = np.flatnonzero(idle >= self.ran.prune_window)
            lanes = at % active.shape[1]
            self._active.ravel()[at] = False
            self._W.ravel()[at] = 0.0
            self._cc.ravel()[at] = np.inf
            self._idle.ravel()[at] = 0
            np.add.at(self.pruned, lanes, 1)  # a lane may lose several units at once
            if at[-1] >= (u - 1) * active.shape[1]:  # the top slot lost a unit: it may be free everywhere now
                still = np.flatnonzero(self._active[:u].any(axis=1))
                self.used = int(still[-1]) + 1 if still.size else 0


@dataclass
class BatchRun:
    """What a sweep needs of every lane: the metric signals, one row per step, one column per lane."""

    t: np.ndarray  # (N,) s
    f: np.ndarray  # (N, lanes) N, normal force on the wall
    x: np.ndarray  # (N, lanes) m
    y: np.ndarray  # (N, lanes) m
    y_d: np.ndarray  # (N,) m
    n_units: np.ndarray  # (N, lanes)
    peak_tau: np.ndarray  # (lanes, 2) N m, max |tau| per joint
    f_d: float
    x_d: np.ndarray  # (lanes,) m, where each lane's wall gives f_d

    def metrics(self, lane: int) -> dict:
        """The metrics of hybrid_force_control.metrics for one lane."""
        s = Signals(
            t=self.t, f=self.f[:, lane], r=np.stack((self.x[:, lane], self.y[:, lane]), axis=-1), y_d=self.y_d,
            tau=self.peak_tau[lane][None, :], n_units=self.n_units[:, lane], f_d=self.f_d, x_d=float(self.x_d[lane]),
        )
        return compute(s)


def check_batch(scenarios: Sequence[Scenario]) -> None:
    """A batch needs one time base and one controller configuration."""
    if not scenarios:
        raise ConfigError("a batch needs at least one scenario")
    first = scenarios[0]
    for name in ("sim", "position", "force", "force_arm", "ran", "mixer"):
        if any(getattr(s, name) != getattr(first, name) for s in scenarios):
            raise ConfigError(f"every scenario of a batch needs the same {name} configuration; only the plant may differ")


def run_batch(scenarios: Sequence[Scenario], progress: Callable[[int, int], None] | None = None) -> BatchRun:
    """Run every scenario for sim.duration, all lanes in one numpy loop."""
    check_batch(scenarios)
    first = scenarios[0]
    lanes = len(scenarios)
    plant = SimpleNamespace(**{name: stack([getattr(s.plant, name) for s in scenarios]) for name in ("arm", "contact", "disturbance")})
    loop = ClosedLoop(
        Simulator(plant, first.sim, VECTOR, lanes), PositionController(first.position, VECTOR),
        ForceController(first.force, first.force_arm, first.ran, VECTOR, BatchRbfln(first.ran, lanes)), Mixer(first.mixer, VECTOR),
    )
    n = first.sim.steps
    f, x, y = (np.empty((n, lanes)) for _ in range(3))
    units = np.empty((n, lanes), dtype=np.int16)
    peak = np.zeros((lanes, 2))
    with np.errstate(all="ignore"):  # a diverging lane turns NaN; the others go on
        for k in range(n):
            m, _, _, _, tau, fs = loop.step()
            f[k], x[k], y[k] = m.f[0], m.r[0], m.r[1]
            units[k] = fs.n_units
            np.maximum(peak[:, 0], np.abs(tau[0]), out=peak[:, 0])
            np.maximum(peak[:, 1], np.abs(tau[1]), out=peak[:, 1])
            if progress is not None and ((k + 1) % PROGRESS_EVERY == 0 or k + 1 == n):
                progress(k + 1, n)
    contact = plant.contact
    t = ns_to_s(np.arange(n) * first.sim.dt_ns)
    return BatchRun(
        t=t, f=f, x=x, y=y, y_d=loop.position.desired(t)[0][1], n_units=units, peak_tau=peak,
        f_d=first.force.f_d, x_d=np.broadcast_to(contact.wall_x + first.force.f_d / contact.wall_stiffness, (lanes,)),
    )
