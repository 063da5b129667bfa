"""The RBFLN with RAN growth and MRAN pruning (hybrid_force_control.rbfln)."""
import dataclasses
import math

import numpy as np
import pytest

from hybrid_force_control.params import ConfigError, build
from hybrid_force_control.rbfln import RanParams, Rbfln

DELTA_MAX = 1.0
DELTA_MIN = 0.1
DELTA_TAU = 2.0  # s
E_MIN = 0.2  # N
KAPPA = 0.5
UNIT_SCALE = (1.0, 1.0, 1.0, 1.0)
ORIGIN = np.zeros(4)


def ran(**overrides) -> RanParams:
    values = dict(delta_max=DELTA_MAX, delta_min=DELTA_MIN, delta_tau=DELTA_TAU, e_min=E_MIN, kappa=KAPPA, input_scale=UNIT_SCALE)
    values.update(overrides)
    return RanParams(**values)


def along_q1(distance: float) -> np.ndarray:
    """An input at `distance` (unit scale) from the origin along q1."""
    return np.array([distance, 0.0, 0.0, 0.0])


def grow_at(net: Rbfln, X: np.ndarray, error: float, t: float = 0.0) -> bool:
    _, _, dist = net.features(X)
    return net.grow(X, dist, error, t)


@pytest.mark.parametrize("error, added", [(0.0, False), (0.5 * E_MIN, False), (E_MIN, False), (-E_MIN, False),
                                          (1.01 * E_MIN, True), (-3.0, True)])
def test_first_unit_needs_only_the_error_condition(error, added):
    """With no unit yet every input is novel, so the first unit is added iff |error| > e_min."""
    net = Rbfln(ran())
    assert grow_at(net, along_q1(0.3), error) is added
    assert net.n_units == int(added)


@pytest.mark.parametrize("t", [0.0, 1.0, 10.0])
def test_first_unit_centre_width_and_weight(t):
    """The first unit sits at the input, has width kappa delta(t) and weight equal to the error."""
    net = Rbfln(ran())
    X = np.array([0.2, -0.4, 1.0, -2.0])
    assert grow_at(net, X, -0.7, t)
    j = int(np.flatnonzero(net.active)[0])
    np.testing.assert_array_equal(net.centres[j], X)
    assert net.widths[j] == pytest.approx(KAPPA * net.delta(t), rel=1e-15)
    assert net.W[j] == -0.7


# With one unit at the origin and t = 0, delta = delta_max = 1.
@pytest.mark.parametrize(
    "distance, error, added",
    [
        (0.5 * DELTA_MAX, 0.1 * E_MIN, False),  # neither condition
        (0.5 * DELTA_MAX, 10.0 * E_MIN, False),  # large error alone
        (DELTA_MAX, 10.0 * E_MIN, False),  # at delta exactly: not beyond it
        (2.0 * DELTA_MAX, 0.5 * E_MIN, False),  # novel input alone
        (2.0 * DELTA_MAX, E_MIN, False),  # error at e_min exactly: not beyond it
        (2.0 * DELTA_MAX, 10.0 * E_MIN, True),  # both
        (2.0 * DELTA_MAX, -10.0 * E_MIN, True),  # both, negative error
    ],
)
def test_unit_added_only_when_both_novelty_conditions_hold(distance, error, added):
    """RAN adds a unit only when the distance to the nearest centre exceeds delta AND |error| exceeds e_min."""
    net = Rbfln(ran())
    assert grow_at(net, ORIGIN, 1.0)
    assert grow_at(net, along_q1(distance), error, t=0.0) is added
    assert net.n_units == 1 + int(added)


def test_novelty_distance_is_compared_at_the_current_time():
    """An input too close for delta_max becomes novel once delta(t) has decayed below its distance."""
    net = Rbfln(ran())
    assert grow_at(net, ORIGIN, 1.0)
    X = along_q1(0.5)
    assert not grow_at(net, X, 1.0, t=0.0)
    t_late = DELTA_TAU * math.log(DELTA_MAX / 0.4)  # delta(t_late) = 0.4 < 0.5
    assert grow_at(net, X, 1.0, t=t_late)


def test_new_unit_width_is_kappa_times_scaled_distance_to_nearest_centre():
    """A later unit gets width kappa d, d the input-scaled distance to the nearest existing centre, and weight = error."""
    scale = (1.0, 2.0, 0.2, 0.2)
    net = Rbfln(ran(input_scale=scale))
    far = np.array([10.0, 0.0, 0.0, 0.0])
    assert grow_at(net, ORIGIN, 1.0)
    assert grow_at(net, far, 1.0)
    X = np.array([0.0, 1.5, 5.0, 0.0])  # scaled offset from the origin: (0, 3, 1, 0)
    d_nearest = math.sqrt(3.0**2 + 1.0**2)
    assert grow_at(net, X, -0.9)
    j = int(np.flatnonzero(net.active)[-1])
    np.testing.assert_array_equal(net.centres[j], X)
    assert net.widths[j] == pytest.approx(KAPPA * d_nearest, rel=1e-14)
    assert net.W[j] == -0.9


def test_novelty_distance_decays_from_delta_max_to_delta_min():
    """delta(t) = max(delta_min, delta_max exp(-t / tau)): delta_max at 0, non-increasing, delta_min for large t."""
    net = Rbfln(ran())
    assert net.delta(0.0) == DELTA_MAX
    assert net.delta(DELTA_TAU) == pytest.approx(DELTA_MAX / math.e, rel=1e-15)
    assert net.delta(100.0 * DELTA_TAU) == DELTA_MIN
    values = [net.delta(t) for t in np.linspace(0.0, 20.0 * DELTA_TAU, 201)]
    assert all(b <= a for a, b in zip(values, values[1:]))
    assert min(values) == DELTA_MIN


@pytest.mark.parametrize("cap", [0, 1, 3])
def test_max_units_cap(cap):
    """No unit is added beyond max_units, however novel the input and large the error."""
    net = Rbfln(ran(max_units=cap))
    results = [grow_at(net, along_q1(10.0 * i), 5.0) for i in range(cap + 3)]
    assert results == [True] * cap + [False] * 3
    assert net.n_units == cap == net.added


PRUNE_WINDOW = 5


def two_distant_units() -> tuple[Rbfln, np.ndarray, np.ndarray]:
    """A network with unit a at the origin and unit b far away; at either centre the other unit is idle."""
    net = Rbfln(ran(kappa=0.1, prune_window=PRUNE_WINDOW, prune_threshold=0.01))
    a, b = ORIGIN, along_q1(10.0)
    assert grow_at(net, a, 1.0) and grow_at(net, b, 1.0)
    return net, a, b


def prune_at(net: Rbfln, X: np.ndarray) -> int:
    phi, _, _ = net.features(X)
    return net.prune(phi)


def test_pruning_removes_unit_idle_for_window_and_keeps_active_one():
    """MRAN: a unit whose contribution stays negligible for prune_window consecutive steps is removed; the active one stays."""
    net, a, b = two_distant_units()
    j_a, j_b = np.flatnonzero(net.active)
    for _ in range(PRUNE_WINDOW - 1):
        assert prune_at(net, a) == 0
    assert net.n_units == 2
    assert prune_at(net, a) == 1
    assert not net.active[j_b] and net.active[j_a]
    assert net.W[j_b] == 0.0 and net.pruned == 1
    for _ in range(3 * PRUNE_WINDOW):
        prune_at(net, a)
    assert net.active[j_a] and net.n_units == 1  # a lone unit that is used is never idle


def test_pruning_needs_consecutive_idle_steps():
    """One step in which the unit contributes resets its idle count."""
    net, a, b = two_distant_units()
    j_a, j_b = np.flatnonzero(net.active)
    for _ in range(PRUNE_WINDOW - 1):
        prune_at(net, a)
    prune_at(net, b)  # b active; a idle once
    for _ in range(PRUNE_WINDOW - 1):
        prune_at(net, a)
    assert net.n_units == 2
    prune_at(net, a)
    assert net.active[j_a] and not net.active[j_b]


def test_pruned_slot_is_reused():
    """After pruning, a new unit can take the freed slot, so a capped network keeps adapting."""
    net, a, b = two_distant_units()
    for _ in range(PRUNE_WINDOW):
        prune_at(net, a)
    assert net.n_units == 1
    assert grow_at(net, along_q1(-10.0), 2.0)
    assert net.n_units == 2 and net.added == 3


ETA = 0.1  # 1/s, (3.6), paper Section 4
LAMBDA = 0.05  # 1/s, (3.6), paper Section 4
DT = 1e-3  # s


def net_with_weights(seed: int = 7) -> Rbfln:
    rng = np.random.default_rng(seed)
    net = Rbfln(ran())
    for i in range(3):
        assert grow_at(net, along_q1(3.0 * i), 1.0)
    net.W[net.active] = rng.normal(size=3)
    net.V = rng.normal(size=5)
    return net


def test_paper_learning_law_is_forward_euler_decay():
    """learn() with zero gains is (3.6) by forward Euler: W <- W (1 - eta dt), V <- V (1 - lambda dt), whatever the error."""
    net = net_with_weights()
    W0, V0 = net.W.copy(), net.V.copy()
    phi, X_aug, _ = net.features(along_q1(1.0))
    n_steps = 100
    for _ in range(n_steps):
        net.learn(phi, X_aug, 1e3, 0.0, 0.0, ETA, LAMBDA, DT)
    np.testing.assert_allclose(net.W, W0 * (1.0 - ETA * DT) ** n_steps, rtol=1e-13, atol=0.0)
    np.testing.assert_allclose(net.V, V0 * (1.0 - LAMBDA * DT) ** n_steps, rtol=1e-13, atol=0.0)


def test_adaptive_learning_law_step():
    """With gains, one step is W += dt (Gamma_w phi s - eta W), V += dt (Gamma_v [1, X] s - lambda V)."""
    net = net_with_weights()
    W0, V0 = net.W.copy(), net.V.copy()
    phi, X_aug, _ = net.features(along_q1(1.0))
    s, gain_w, gain_v = 0.3, 50.0, 5.0
    net.learn(phi, X_aug, s, gain_w, gain_v, ETA, LAMBDA, DT)
    np.testing.assert_allclose(net.W, W0 + DT * (gain_w * phi * s - ETA * W0), rtol=1e-14, atol=1e-16)
    np.testing.assert_allclose(net.V, V0 + DT * (gain_v * X_aug * s - LAMBDA * V0), rtol=1e-14, atol=1e-16)


@pytest.mark.parametrize("X", [ORIGIN, along_q1(1.3), np.array([2.0, -1.0, 4.0, 3.0])])
def test_output_is_hidden_plus_direct_link(X):
    """y = sum_j W_j exp(-|s (X - c_j)|^2 / sigma_j^2) + [1, X] . V, the paper's P_f W_f + X V_f."""
    scale = np.array([1.0, 1.0, 0.2, 0.2])
    net = Rbfln(ran(input_scale=tuple(scale)))
    for i in range(3):
        assert grow_at(net, np.array([1.5 * i, 0.5, -1.0, 2.0 * i]), 1.0)
    rng = np.random.default_rng(11)
    net.W[net.active] = rng.normal(size=3)
    net.V = rng.normal(size=5)
    hidden = sum(
        net.W[j] * math.exp(-float(np.sum((scale * (X - net.centres[j])) ** 2)) / net.widths[j] ** 2)
        for j in np.flatnonzero(net.active)
    )
    direct = net.V[0] + float(X @ net.V[1:])
    phi, X_aug, _ = net.features(X)
    np.testing.assert_array_equal(X_aug, np.concatenate(([1.0], X)))
    assert np.all(phi[~net.active] == 0.0)
    assert net.output(phi, X_aug) == pytest.approx(hidden + direct, rel=1e-13, abs=1e-15)


def test_output_finite_for_every_accepted_novelty_distance():
    """The smallest novelty distance the bounds accept still gives a finite output at a unit's centre; zero is refused."""
    low = {f.name: f.metadata["low"] for f in dataclasses.fields(RanParams)}
    with pytest.raises(ConfigError, match="delta_max"):
        build(RanParams, {"delta_max": 0.0, "delta_min": 0.0})
    params = build(RanParams, {"delta_max": low["delta_max"], "delta_min": low["delta_min"]})
    net = Rbfln(params)
    X = np.array([0.1, -0.2, 0.0, 0.0])
    assert grow_at(net, X, 1.0)
    phi, X_aug, _ = net.features(X)
    assert np.isfinite(net.output(phi, X_aug))
