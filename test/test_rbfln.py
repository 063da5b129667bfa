"""The RBFLN with RAN growth and MRAN pruning (hybrid_force_control.rbfln)."""
import dataclasses
import math

import numpy as np
import pytest

from hybrid_force_control.params import ConfigError, build
from hybrid_force_control.rbfln import PHI_CUTOFF, RanParams, Rbfln

DELTA_MAX = 1.0
DELTA_MIN = 0.1
DELTA_TAU = 2.0  # s
E_MIN = 0.2  # N
KAPPA = 0.5
UNIT_SCALE = (1.0, 1.0, 1.0, 1.0)
ORIGIN = (0.0, 0.0, 0.0, 0.0)  # X = (q1, q2, dq1, dq2), a tuple of floats as the force loop passes it


def ran(**overrides) -> RanParams:
    values = dict(delta_max=DELTA_MAX, delta_min=DELTA_MIN, delta_tau=DELTA_TAU, e_min=E_MIN, kappa=KAPPA, input_scale=UNIT_SCALE)
    values.update(overrides)
    return RanParams(**values)


def along_q1(distance: float) -> tuple:
    """An input at `distance` (unit scale) from the origin along q1."""
    return (distance, 0.0, 0.0, 0.0)


def grow_at(net: Rbfln, X, error: float, t: float = 0.0) -> bool:
    X = tuple(float(x) for x in X)
    _, nearest = net.features(X)
    return net.grow(X, nearest, error, t)


def assert_aligned(net: Rbfln) -> None:
    """The per-unit lists describe the same units."""
    assert len(net.centres) == len(net.widths) == len(net.W) == len(net.idle_steps) == net.n_units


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
    X = (0.2, -0.4, 1.0, -2.0)
    assert grow_at(net, X, -0.7, t)
    assert net.n_units == 1 and net.added == 1
    assert_aligned(net)
    assert net.centres[0] == X
    assert net.widths[0] == pytest.approx(KAPPA * net.delta(t), rel=1e-15)
    assert net.W[0] == -0.7 and net.idle_steps[0] == 0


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
    far = (10.0, 0.0, 0.0, 0.0)
    assert grow_at(net, ORIGIN, 1.0)
    assert grow_at(net, far, 1.0)
    X = (0.0, 1.5, 5.0, 0.0)  # scaled offset from the origin: (0, 3, 1, 0)
    d_nearest = math.sqrt(3.0**2 + 1.0**2)
    assert net.features(X)[1] == pytest.approx(d_nearest, rel=1e-15)
    assert grow_at(net, X, -0.9)
    assert_aligned(net)
    assert net.centres == [ORIGIN, far, X]  # kept in the order of addition
    assert net.widths[-1] == pytest.approx(KAPPA * d_nearest, rel=1e-14)
    assert net.W[-1] == -0.9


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


def two_distant_units(**overrides) -> tuple[Rbfln, tuple, tuple]:
    """A network with unit a at the origin and unit b far away; at either centre the other unit is idle."""
    net = Rbfln(ran(kappa=0.1, prune_window=PRUNE_WINDOW, prune_threshold=0.01, **overrides))
    a, b = ORIGIN, along_q1(10.0)
    assert grow_at(net, a, 1.0) and grow_at(net, b, 2.0)
    return net, a, b


def prune_at(net: Rbfln, X) -> int:
    phi, _ = net.features(X)
    return net.prune(phi)


def test_pruning_removes_unit_idle_for_window_and_keeps_active_one():
    """MRAN: a unit whose contribution stays negligible for prune_window consecutive steps is removed; the active one stays."""
    net, a, b = two_distant_units()
    for k in range(PRUNE_WINDOW - 1):
        assert prune_at(net, a) == 0
        assert net.idle_steps == [0, k + 1]
    assert net.n_units == 2
    assert prune_at(net, a) == 1
    assert_aligned(net)
    assert net.centres == [a] and net.W == [1.0]  # b and everything of it is gone, a is untouched
    assert net.pruned == 1
    for _ in range(3 * PRUNE_WINDOW):
        prune_at(net, a)
    assert net.centres == [a] and net.n_units == 1  # a lone unit that is used is never idle


def test_pruning_needs_consecutive_idle_steps():
    """One step in which the unit contributes resets its idle count."""
    net, a, b = two_distant_units()
    for _ in range(PRUNE_WINDOW - 1):
        prune_at(net, a)
    prune_at(net, b)  # b active; a idle once
    assert net.idle_steps == [1, 0]
    for _ in range(PRUNE_WINDOW - 1):
        prune_at(net, a)
    assert net.n_units == 2
    prune_at(net, a)
    assert net.centres == [a]


def test_pruning_frees_room_under_the_cap():
    """At max_units no unit is added; after pruning a new one is, so a capped network keeps adapting."""
    net, a, b = two_distant_units(max_units=2)
    new = along_q1(-10.0)
    assert not grow_at(net, new, 2.0)  # full
    for _ in range(PRUNE_WINDOW):
        prune_at(net, a)
    assert net.n_units == 1
    assert grow_at(net, new, 2.0)
    assert net.n_units == 2 and net.added == 3 and net.pruned == 1
    assert net.centres == [a, new]


def test_pruning_a_middle_unit_keeps_the_others_in_order():
    """Removing one unit leaves the others' centres, widths, weights and idle counts with them, in order."""
    net = Rbfln(ran(kappa=0.1, prune_window=PRUNE_WINDOW, prune_threshold=0.01))
    units = [along_q1(0.0), along_q1(10.0), along_q1(-10.0)]
    for i, X in enumerate(units):
        assert grow_at(net, X, 1.0 + i)
    widths = list(net.widths)
    assert len(set(widths)) == 2 and widths[1] == widths[2]
    for k in range(PRUNE_WINDOW):
        prune_at(net, units[2 * (k % 2)])  # at units 0 and 2 in turn; unit 1 is idle throughout
    assert_aligned(net)
    assert net.centres == [units[0], units[2]]
    assert net.widths == [widths[0], widths[2]] and net.W == [1.0, 3.0]
    assert net.idle_steps == [0, 1]  # the last step was at unit 0, so unit 2 was idle once


def test_unit_added_after_the_features_counts_as_idle_that_step():
    """prune() on a phi computed before a unit was added treats the new unit as contributing nothing."""
    net = Rbfln(ran(prune_window=2, prune_threshold=0.01))
    assert grow_at(net, ORIGIN, 1.0)
    X = along_q1(1.5)  # novel (delta = 1), where the origin unit still gives phi = exp(-9)
    phi, nearest = net.features(X)
    assert net.grow(X, nearest, 1.0, 0.0)
    assert len(phi) == 1 and net.n_units == 2
    assert net.prune(phi) == 0
    # Had the new unit counted with its phi = 1 at X, the origin unit would be the idle one.
    assert net.idle_steps == [0, 1]


ETA = 0.1  # 1/s, (3.6), paper Section 4
LAMBDA = 0.05  # 1/s, (3.6), paper Section 4
DT = 1e-3  # s


def net_with_weights(seed: int = 7) -> Rbfln:
    rng = np.random.default_rng(seed)
    net = Rbfln(ran())
    for i in range(3):
        assert grow_at(net, along_q1(3.0 * i), 1.0)
    net.W = rng.normal(size=3).tolist()
    net.V = rng.normal(size=5).tolist()
    return net


def test_paper_learning_law_is_forward_euler_decay():
    """learn() with zero gains is (3.6) by forward Euler: W <- W (1 - eta dt), V <- V (1 - lambda dt), whatever the error."""
    net = net_with_weights()
    W0, V0 = np.array(net.W), np.array(net.V)
    X = along_q1(1.0)
    phi, _ = net.features(X)
    n_steps = 100
    for _ in range(n_steps):
        net.learn(phi, X, 1e3, 0.0, 0.0, ETA, LAMBDA, DT)
    np.testing.assert_allclose(net.W, W0 * (1.0 - ETA * DT) ** n_steps, rtol=1e-13, atol=0.0)
    np.testing.assert_allclose(net.V, V0 * (1.0 - LAMBDA * DT) ** n_steps, rtol=1e-13, atol=0.0)


def test_adaptive_learning_law_step():
    """With gains, one step is W += dt (Gamma_w phi s - eta W), V += dt (Gamma_v [1, X] s - lambda V)."""
    net = net_with_weights()
    W0, V0 = np.array(net.W), np.array(net.V)
    X = along_q1(1.0)
    phi, _ = net.features(X)
    X_aug = np.array((1.0, *X))
    s, gain_w, gain_v = 0.3, 50.0, 5.0
    net.learn(phi, X, s, gain_w, gain_v, ETA, LAMBDA, DT)
    np.testing.assert_allclose(net.W, W0 + DT * (gain_w * np.array(phi) * s - ETA * W0), rtol=1e-14, atol=1e-16)
    np.testing.assert_allclose(net.V, V0 + DT * (gain_v * X_aug * s - LAMBDA * V0), rtol=1e-14, atol=1e-16)
    assert not np.allclose(net.W, W0 * (1.0 - ETA * DT))  # the error term did act


@pytest.mark.parametrize("X", [ORIGIN, along_q1(1.3), (2.0, -1.0, 4.0, 3.0)])
def test_output_is_hidden_plus_direct_link(X):
    """y = sum_j W_j exp(-|s (X - c_j)|^2 / sigma_j^2) + [1, X] . V, the paper's P_f W_f + X V_f."""
    scale = np.array([1.0, 1.0, 0.2, 0.2])
    net = Rbfln(ran(input_scale=tuple(scale)))
    for i in range(3):
        assert grow_at(net, (1.5 * i, 0.5, -1.0, 2.0 * i), 1.0)
    rng = np.random.default_rng(11)
    net.W = rng.normal(size=3).tolist()
    net.V = rng.normal(size=5).tolist()
    Xa = np.array(X)
    dist = [float(np.linalg.norm(scale * (Xa - np.array(c)))) for c in net.centres]
    hidden = sum(w * math.exp(-(d / sigma) ** 2) for w, d, sigma in zip(net.W, dist, net.widths))
    direct = net.V[0] + float(Xa @ np.array(net.V[1:]))
    phi, nearest = net.features(X)
    assert len(phi) == net.n_units == 3
    np.testing.assert_allclose(phi, [math.exp(-(d / sigma) ** 2) for d, sigma in zip(dist, net.widths)], rtol=1e-13, atol=1e-300)
    assert nearest == pytest.approx(min(dist), rel=1e-14)
    assert net.output(phi, X) == pytest.approx(hidden + direct, rel=1e-13, abs=1e-15)


def test_output_finite_for_every_accepted_novelty_distance():
    """The smallest novelty distance the bounds accept still gives a finite output at a unit's centre; zero is refused."""
    low = {f.name: f.metadata["low"] for f in dataclasses.fields(RanParams)}
    with pytest.raises(ConfigError, match="delta_max"):
        build(RanParams, {"delta_max": 0.0, "delta_min": 0.0})
    params = build(RanParams, {"delta_max": low["delta_max"], "delta_min": low["delta_min"]})
    net = Rbfln(params)
    X = (0.1, -0.2, 0.0, 0.0)
    assert grow_at(net, X, 1.0)
    phi, _ = net.features(X)
    assert phi == [1.0]
    assert np.isfinite(net.output(phi, X))



def test_unit_beyond_the_cutoff_gives_exactly_zero():
    """phi = exp(-|s (X - c)|^2 / sigma^2) up to an exponent of PHI_CUTOFF, exactly 0 beyond it."""
    net = Rbfln(ran())
    assert grow_at(net, ORIGIN, 1.0)
    sigma = net.widths[0]
    inside, beyond = along_q1(sigma * math.sqrt(PHI_CUTOFF * (1 - 1e-9))), along_q1(sigma * math.sqrt(PHI_CUTOFF * (1 + 1e-9)))
    assert net.features(inside)[0][0] == pytest.approx(math.exp(-PHI_CUTOFF), rel=1e-6)
    assert net.features(inside)[0][0] > 0.0
    assert net.features(beyond)[0] == [0.0]
    assert net.features(along_q1(1e6))[0] == [0.0]


def test_empty_network_has_no_features_and_every_input_is_novel():
    """With no unit, phi is empty, the nearest centre is infinitely far, and the output is the direct link alone."""
    net = Rbfln(ran())
    net.V = [0.5, 1.0, -2.0, 0.25, 3.0]
    X = (0.2, 0.1, -0.4, 1.0)
    phi, nearest = net.features(X)
    assert phi == [] and nearest == math.inf
    assert net.output(phi, X) == pytest.approx(0.5 + 0.2 - 0.2 - 0.1 + 3.0, rel=1e-15)


def test_disabled_steps_leave_the_network_as_it_is():
    """learn, grow and prune with enabled=False change nothing: the force loop's guard and impact pause."""
    net, a, b = two_distant_units()
    net.V = [0.1, 0.2, 0.3, 0.4, 0.5]
    before = (list(net.centres), list(net.widths), list(net.W), list(net.V), list(net.idle_steps), net.added, net.pruned)
    far = along_q1(-30.0)
    phi, nearest = net.features(a)
    for _ in range(2 * PRUNE_WINDOW):
        net.learn(phi, a, 5.0, 50.0, 5.0, ETA, LAMBDA, DT, enabled=False)
        assert net.grow(far, net.features(far)[1], 10.0, 0.0, enabled=False) is False
        assert net.prune(phi, enabled=False) == 0
    assert (net.centres, net.widths, net.W, net.V, net.idle_steps, net.added, net.pruned) == before
    # control: enabled, the same calls do act
    net.learn(phi, a, 5.0, 50.0, 5.0, ETA, LAMBDA, DT)
    assert net.W != before[2] and net.V != before[3]
    assert net.grow(far, net.features(far)[1], 10.0, 0.0)


def test_configure_takes_new_parameters_and_keeps_the_units():
    """configure(ran) swaps growth/pruning parameters and the input scale; the learnt units stay."""
    net, a, b = two_distant_units()
    units = (list(net.centres), list(net.widths), list(net.W))
    net.configure(ran(input_scale=(2.0, 1.0, 1.0, 1.0), e_min=5.0))
    assert (net.centres, net.widths, net.W) == units
    assert net.scale == (2.0, 1.0, 1.0, 1.0) and net.ran.e_min == 5.0
    assert net.features(along_q1(1.0))[1] == pytest.approx(2.0, rel=1e-15)  # the new scale is used
    assert not grow_at(net, along_q1(-30.0), 4.0)  # the new e_min is used
    with pytest.raises(ConfigError, match="input_scale"):
        net.configure(RanParams(input_scale=(1.0, 1.0)))
