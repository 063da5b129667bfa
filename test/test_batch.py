"""The batched engine (hybrid_force_control.batch): each lane is the single run of its scenario.

Cross-checks the batch against the single-run engine (metrics and signals of every lane), the
batch network BatchRbfln against one Rbfln per lane, a diverging lane against its neighbours,
and the configuration checks that keep a batch to one controller configuration.
"""
from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from hybrid_force_control import engine
from hybrid_force_control.batch import BatchRbfln, BatchRun, check_batch, run_batch, stack
from hybrid_force_control.config import load_scenario
from hybrid_force_control.engine import Scenario
from hybrid_force_control.metrics import compute
from hybrid_force_control.params import ConfigError
from hybrid_force_control.rbfln import PHI_CUTOFF, RanParams, Rbfln
from sim_node.plant import ContactParams, DisturbanceParams
from sim_node.simulator import PlantDiverged

CONFIG = Path(__file__).resolve().parents[1] / "config"
DURATION = 2.0  # s; long enough for contact, settling, RAN growth to the cap and MRAN pruning
# A lane runs the single run's formulas with numpy in place of math and its sums in another
# order, so the two differ by rounding only; measured <= 1e-12 on every metric and signal.
METRIC_RTOL = 1e-9
SIGNAL_RTOL = 1e-9  # relative to each signal's largest magnitude


def scenario(name: str, duration: float = DURATION) -> Scenario:
    sc = load_scenario(CONFIG / f"{name}.yaml")
    return dataclasses.replace(sc, sim=dataclasses.replace(sc.sim, duration=duration))


def with_plant(sc: Scenario, **parts) -> Scenario:
    """sc with fields of its true plant replaced: arm=dict(...), contact=dict(...), disturbance=dict(...)."""
    plant = sc.plant
    for part, changes in parts.items():
        plant = dataclasses.replace(plant, **{part: dataclasses.replace(getattr(plant, part), **changes)})
    return dataclasses.replace(sc, plant=plant)


def plant_variants(sc: Scenario) -> dict[str, Scenario]:
    """One scenario per lane, differing only in the true plant (what a robustness sweep varies)."""
    return {
        "nominal": sc,
        "stiffer_wall": with_plant(sc, contact=dict(wall_stiffness=2.0 * sc.plant.contact.wall_stiffness)),
        "heavier_link2": with_plant(sc, arm=dict(m2=2.2)),
        "larger_disturbance": with_plant(sc, disturbance=dict(disturbance_amplitude=(2.0, 1.0), disturbance_frequency=1.5)),
        "more_friction": with_plant(sc, disturbance=dict(joint_viscous=(1.5, 0.2), joint_coulomb=(0.8, 0.1)),
                                    contact=dict(wall_friction=0.3)),
    }


def assert_metrics_equal(got: dict, expected: dict, rtol: float = METRIC_RTOL) -> None:
    assert got.keys() == expected.keys()
    for key, want in expected.items():
        have = got[key]
        if want is None or isinstance(want, int):
            assert have == want, key
        else:
            assert have == pytest.approx(want, rel=rtol, abs=0.0), key


def assert_lane_is_single_run(batch: BatchRun, lane: int, single: engine.Run) -> None:
    """The lane's signals equal the single run's, and so do its metrics."""
    for got, want in ((batch.f[:, lane], single.f[:, 0]), (batch.x[:, lane], single.r[:, 0]), (batch.y[:, lane], single.r[:, 1])):
        np.testing.assert_allclose(got, want, rtol=SIGNAL_RTOL, atol=SIGNAL_RTOL * np.abs(want).max())
    np.testing.assert_array_equal(batch.n_units[:, lane], single.n_units)
    np.testing.assert_allclose(batch.peak_tau[lane], np.abs(single.tau).max(axis=0), rtol=SIGNAL_RTOL)


CONFIGS = ["paper_pd", "paper_rbfln_hji", "paper_rbfln_hji_adaptive", "wall_unilateral_rbfln_hji"]


@pytest.fixture(scope="module", params=CONFIGS)
def lanes_and_runs(request):
    variants = plant_variants(scenario(request.param))
    scenarios = list(variants.values())
    singles = [engine.run(sc) for sc in scenarios]
    return request.param, list(variants), scenarios, run_batch(scenarios), singles


def test_every_lane_equals_its_single_run(lanes_and_runs):
    """Each lane of a batch of plants gives the metrics (and signals) of engine.run on its own scenario."""
    name, labels, scenarios, batch, singles = lanes_and_runs
    n = scenarios[0].sim.steps
    assert batch.f.shape == (n, len(scenarios)) and batch.t.shape == (n,)
    np.testing.assert_array_equal(batch.t, singles[0].t)
    for lane, (sc, single) in enumerate(zip(scenarios, singles)):
        expected = compute(engine.signals(single, sc))
        assert_metrics_equal(batch.metrics(lane), expected)
        assert_lane_is_single_run(batch, lane, single)
        assert expected["settling_time_s"] is not None, labels[lane]  # a converged run, not two NaNs alike


def test_lanes_are_different_runs(lanes_and_runs):
    """Control for the test above: the plants do change the closed loop, so a lane that read another
    lane's plant (or the nominal one) would be caught; and the network does grow and prune."""
    name, labels, scenarios, batch, singles = lanes_and_runs
    iae = [batch.metrics(lane)["iae"] for lane in range(len(scenarios))]
    assert min(abs(a - b) for i, a in enumerate(iae) for b in iae[i + 1:]) > 1e-6 * max(iae)
    if "rbfln" in name:
        m = [batch.metrics(lane) for lane in range(len(scenarios))]
        assert all(x["units_max"] > 0 for x in m)
        assert any(x["units_final"] < x["units_max"] for x in m)  # MRAN pruned in some lane
        assert len({tuple(batch.n_units[:, lane]) for lane in range(len(scenarios))}) > 1


def test_x_d_is_each_lanes_own_wall():
    """x_d of a lane, where its true wall gives f_d, uses that lane's wall stiffness."""
    scenarios = list(plant_variants(scenario("paper_pd", 0.01)).values())
    batch = run_batch(scenarios)
    f_d = scenarios[0].force.f_d
    np.testing.assert_allclose(batch.x_d, [s.plant.contact.wall_x + f_d / s.plant.contact.wall_stiffness for s in scenarios], rtol=1e-15)
    assert batch.f_d == f_d


# BatchRbfln against one Rbfln per lane, on random inputs, errors and enable masks.
NET_LANES = 4
NET_STEPS = 400
NET_DT = 1e-3  # s
NET_RAN = RanParams(max_units=6, delta_max=1.0, delta_min=0.3, delta_tau=0.05, e_min=0.2, kappa=0.87,
                    prune_threshold=0.05, prune_window=4, input_scale=(1.0, 1.5, 0.5, 0.5))
GAIN_W, GAIN_V, ETA, LAMBDA = 50.0, 5.0, 0.1, 0.05  # the adaptive law's gains, (3.6)'s decays
NET_RTOL = 1e-12  # phi and the output's sum in another order


def test_batch_network_cuts_phi_where_one_network_does():
    """At exponents just inside and just beyond PHI_CUTOFF, and for a free slot, BatchRbfln's phi is Rbfln's:
    exp(-exponent) inside, exactly 0 beyond (and at a free slot)."""
    ran = dataclasses.replace(NET_RAN, input_scale=(1.0, 1.0, 1.0, 1.0))
    single, batch = Rbfln(ran), BatchRbfln(ran, 3)
    origin = tuple(np.zeros(3) for _ in range(4))
    batch.grow(origin, batch.features(origin)[1], np.ones(3), 0.0, np.array([True, True, False]))  # lane 2 stays empty
    single.grow((0.0,) * 4, single.features((0.0,) * 4)[1], 1.0, 0.0)
    sigma = single.widths[0]
    distances = [sigma * math.sqrt(PHI_CUTOFF * (1 - 1e-9)), sigma * math.sqrt(PHI_CUTOFF * (1 + 1e-9)), 0.5]
    X = (np.array(distances), np.zeros(3), np.zeros(3), np.zeros(3))
    phi, _ = batch.features(X)
    expected = [single.features((d, 0.0, 0.0, 0.0))[0][0] for d in distances[:2]]
    assert expected[0] > 0.0 and expected[1] == 0.0
    assert phi[0, 0] == pytest.approx(expected[0], rel=1e-6)
    assert phi[0, 1] == 0.0 and phi[0, 2] == 0.0  # beyond the cutoff; a free slot


def test_batch_network_equals_one_network_per_lane():
    """BatchRbfln on a (lanes,) batch gives, lane by lane, the outputs, nearest distances, unit counts, added and
    pruned counts, and finally the units and weights of an Rbfln driven with that lane's inputs."""
    rng = np.random.default_rng(2024)
    clusters = rng.normal(scale=1.5, size=(NET_LANES, 5, 4))  # inputs come back near a few points, so units get used
    singles = [Rbfln(NET_RAN) for _ in range(NET_LANES)]
    batch = BatchRbfln(NET_RAN, NET_LANES)
    at_cap = np.zeros(NET_LANES, dtype=bool)
    counts_differ = False
    for k in range(NET_STEPS):
        t = k * NET_DT
        X = clusters[np.arange(NET_LANES), rng.integers(0, 5, NET_LANES)] + rng.normal(scale=0.3, size=(NET_LANES, 4))
        error = rng.normal(scale=1.0, size=NET_LANES)
        s = rng.normal(scale=0.5, size=NET_LANES)
        learning = rng.random(NET_LANES) < 0.8  # the force loop's impact pause, per lane
        in_contact = rng.random(NET_LANES) < 0.9  # gates pruning in the force loop

        Xb = tuple(X[:, i] for i in range(4))
        phi_b, nearest_b = batch.features(Xb)
        y_b = batch.output(phi_b, Xb)
        batch.learn(phi_b, Xb, s, GAIN_W, GAIN_V, ETA, LAMBDA, NET_DT, learning)
        batch.grow(Xb, nearest_b, error, t, learning)
        batch.prune(phi_b, in_contact)

        for lane, net in enumerate(singles):
            Xl = tuple(X[lane].tolist())
            phi, nearest = net.features(Xl)
            y = net.output(phi, Xl)
            net.learn(phi, Xl, float(s[lane]), GAIN_W, GAIN_V, ETA, LAMBDA, NET_DT, bool(learning[lane]))
            net.grow(Xl, nearest, float(error[lane]), t, bool(learning[lane]))
            net.prune(phi, bool(in_contact[lane]))
            assert y_b[lane] == pytest.approx(y, rel=NET_RTOL, abs=NET_RTOL), (k, lane)
            assert nearest_b[lane] == (math.inf if math.isinf(nearest) else pytest.approx(nearest, rel=NET_RTOL)), (k, lane)
        units = [net.n_units for net in singles]
        np.testing.assert_array_equal(batch.n_units, units)
        np.testing.assert_array_equal(batch.added, [net.added for net in singles])
        np.testing.assert_array_equal(batch.pruned, [net.pruned for net in singles])
        at_cap |= np.array(units) == NET_RAN.max_units
        counts_differ |= len(set(units)) > 1

    # The sequence exercised what the batch does differently: a cap, pruning, slots freed and reused.
    assert at_cap.all() and counts_differ
    assert (batch.pruned > 0).all() and (batch.added > NET_RAN.max_units).all()
    for lane, net in enumerate(singles):
        slots = np.flatnonzero(batch.active[lane])
        assert len(slots) == net.n_units
        by_centre = {tuple(batch.centres[lane, j].tolist()): j for j in slots}
        for centre, width, w, idle in zip(net.centres, net.widths, net.W, net.idle_steps):
            j = by_centre[centre]  # the same unit, in whatever slot
            assert batch.widths[lane, j] == pytest.approx(width, rel=NET_RTOL)
            assert batch.W[lane, j] == pytest.approx(w, rel=NET_RTOL, abs=NET_RTOL)
            assert batch.idle_steps[lane, j] == idle
        np.testing.assert_allclose(batch.V[lane], net.V, rtol=NET_RTOL, atol=NET_RTOL)
    assert not batch.W[~batch.active].any()  # a free slot holds no weight


def test_batch_network_puts_a_new_unit_in_the_lowest_free_slot():
    """After a prune frees slot 0 in one lane, that lane's next unit goes there; other lanes are untouched."""
    ran = RanParams(max_units=3, delta_max=1.0, delta_min=1.0, e_min=0.1, prune_window=1, prune_threshold=0.01,
                    input_scale=(1.0, 1.0, 1.0, 1.0))
    net = BatchRbfln(ran, 2)

    def X(*q1):
        return (np.array(q1, dtype=float), np.zeros(2), np.zeros(2), np.zeros(2))

    on = np.array([True, True])
    for x in (0.0, 10.0):
        net.grow(X(x, x), net.features(X(x, x))[1], np.ones(2), 0.0, on)
    np.testing.assert_array_equal(net.active, [[True, True, False], [True, True, False]])
    phi, _ = net.features(X(10.0, 0.0))  # lane 0 at unit 1 (unit 0 idle); lane 1 at unit 0
    net.prune(phi, np.array([True, False]))  # pruning on in lane 0 only
    np.testing.assert_array_equal(net.active, [[False, True, False], [True, True, False]])
    np.testing.assert_array_equal(net.pruned, [1, 0])
    net.grow(X(-10.0, -10.0), net.features(X(-10.0, -10.0))[1], np.ones(2), 0.0, on)
    np.testing.assert_array_equal(net.active, [[True, True, False], [True, True, True]])
    assert net.centres[0, 0, 0] == -10.0 and net.centres[1, 2, 0] == -10.0


# A diverging lane: an absurdly stiff linear wall (1e7 N/m) pulls a light arm (0.5 kg masses)
# with 1e6 N from the start; the 1 ms RK4 step is far outside its stability region.
def diverging(sc: Scenario) -> Scenario:
    return with_plant(sc, arm=dict(m1=0.5, m2=0.5), contact=dict(wall_stiffness=1e7))


@pytest.mark.parametrize("name", ["paper_pd", "paper_rbfln_hji"])
def test_a_diverging_lane_turns_nan_and_leaves_the_others_alone(name):
    """The lane whose single run raises PlantDiverged turns NaN and stays NaN; the lanes beside it still
    equal their single runs."""
    sc = scenario(name)
    good = [sc, with_plant(sc, arm=dict(m2=2.2))]
    bad = diverging(sc)
    with pytest.raises(PlantDiverged):
        engine.run(bad)  # the premise: on its own, this plant cannot be integrated
    batch = run_batch([good[0], bad, good[1]])
    f = batch.f[:, 1]
    assert np.isfinite(f[0])
    first_nan = int(np.argmax(np.isnan(f)))
    assert 0 < first_nan < 100 and np.isnan(f[first_nan:]).all()
    assert np.isnan(batch.x[-1, 1]) and np.isnan(batch.y[-1, 1])
    assert not math.isfinite(batch.metrics(1)["iae"])  # counts as not converged in a sweep
    for lane, sc_good in zip((0, 2), good):
        single = engine.run(sc_good)
        assert_metrics_equal(batch.metrics(lane), compute(engine.signals(single, sc_good)))
        assert_lane_is_single_run(batch, lane, single)
        assert np.isfinite(batch.f[:, lane]).all()


# What a batch refuses.

@pytest.mark.parametrize("part, change", [
    ("force", dict(pd_p=60.0)),
    ("force", dict(learning_law="adaptive")),
    ("position", dict(kp=(2000.0, 2500.0))),
    ("ran", dict(max_units=20)),
    ("force_arm", dict(m2=1.8)),
    ("mixer", dict(torque_limit=(1000.0, 1000.0))),
    ("sim", dict(dt=0.002)),
])
def test_check_batch_refuses_different_controller_configs(part, change):
    """Only the plant may differ between the scenarios of a batch; anything else is a ConfigError naming it."""
    sc = scenario("paper_rbfln_hji")
    other = dataclasses.replace(sc, **{part: dataclasses.replace(getattr(sc, part), **change)})
    check_batch([sc, with_plant(sc, arm=dict(m2=2.2))])  # a plant change is fine
    for scenarios in ([sc, other], [sc, with_plant(sc, arm=dict(m2=2.2)), other]):
        with pytest.raises(ConfigError, match=rf"same {part} configuration.*only the plant may differ"):
            check_batch(scenarios)
        with pytest.raises(ConfigError, match=rf"same {part} configuration"):
            run_batch(scenarios)


def test_check_batch_refuses_an_empty_batch():
    with pytest.raises(ConfigError, match="at least one scenario"):
        check_batch([])


def test_batch_refuses_plants_with_different_contact_models():
    """A text field of the plant (the contact model) cannot become an array: the batch refuses it by name."""
    sc = scenario("paper_pd", 0.01)
    with pytest.raises(ConfigError, match="contact_model"):
        run_batch([sc, with_plant(sc, contact=dict(contact_model="unilateral"))])


def test_stack_turns_fields_into_arrays_over_the_items():
    """stack(): a number field that differs becomes an array, a tuple of numbers a tuple of arrays,
    a number that is the same everywhere stays a float, a text field stays one value."""
    items = [ContactParams(wall_stiffness=75.0), ContactParams(wall_stiffness=150.0, wall_friction=0.3)]
    c = stack(items)
    np.testing.assert_array_equal(c.wall_stiffness, [75.0, 150.0])
    np.testing.assert_array_equal(c.wall_friction, [0.0, 0.3])
    assert c.contact_model == "linear"
    assert type(c.wall_x) is float and c.wall_x == ContactParams().wall_x
    d = stack([DisturbanceParams(), DisturbanceParams(joint_viscous=(1.0, 2.0))])
    assert isinstance(d.joint_viscous, tuple) and len(d.joint_viscous) == 2
    np.testing.assert_array_equal(d.joint_viscous[0], [0.5, 1.0])
    np.testing.assert_array_equal(d.joint_viscous[1], [0.5, 2.0])
    assert d.joint_coulomb == DisturbanceParams().joint_coulomb
