"""The simulated plant (sim_node.plant, sim_node.simulator): contact, friction, disturbance, integration."""
import math
from types import SimpleNamespace

import numpy as np
import pytest

from hybrid_force_control.arm import (
    ArmParams,
    cartesian_dynamics,
    coriolis,
    forward_kinematics,
    gravity_torque,
    inertia,
    inverse_kinematics,
    jacobian,
)
from hybrid_force_control.batch import stack
from hybrid_force_control.config import scenario_from_parameters
from hybrid_force_control.engine import run
from hybrid_force_control.guard import GuardParams
from hybrid_force_control.lanes import VECTOR
from sim_node.plant import (
    ContactParams,
    DisturbanceParams,
    Plant,
    acceleration,
    contact_wrench,
    dynamics,
    disturbance_torque,
    measure,
    step,
)
from sim_node.simulator import Measurement, OutOfRange, PlantDiverged, SimNodeParams, SimParams, Simulator, safe_torque

WALL_X = 1.6  # m, the paper's constraint surface X = 1.6
K_WALL = 100.0  # N/m
B_WALL = 40.0  # N s/m
V_FRICTION = 0.01  # m/s
FORCE_ATOL = 1e-12  # N; closed-form contact law, only round-off

ZERO_DISTURBANCE = DisturbanceParams(
    joint_viscous=(0.0, 0.0), joint_coulomb=(0.0, 0.0), disturbance_amplitude=(0.0, 0.0), disturbance_frequency=0.0
)

PENETRATIONS = [-0.2, -0.01, 0.0, 0.003, 0.05]  # m, x - wall_x
VELOCITIES = [-2.0, -0.1, 0.0, 0.1, 2.0]  # m/s


def tool(d: float, dx: float = 0.0, dy: float = 0.0) -> tuple[float, float, float]:
    """contact_wrench's (x, dx, dy) for a tool at penetration d = x - wall_x moving at (dx, dy)."""
    return WALL_X + d, dx, dy


@pytest.mark.parametrize("k", [1.0, K_WALL, 1e5])
@pytest.mark.parametrize("d", PENETRATIONS)
@pytest.mark.parametrize("dx", VELOCITIES)
def test_linear_contact_is_hookes_law_on_both_sides(k, d, dx):
    """'linear' gives f_x = k (x - wall_x) before and behind the wall, independent of velocity (2.6)."""
    c = ContactParams(contact_model="linear", wall_x=WALL_X, wall_stiffness=k, wall_damping=B_WALL)
    f = contact_wrench(c, *tool(d, dx))
    assert f[0] == pytest.approx(k * d, abs=FORCE_ATOL * max(1.0, k))


@pytest.mark.parametrize("d", [-0.2, -0.01, -1e-9, 0.0])
@pytest.mark.parametrize("dx", VELOCITIES)
def test_unilateral_contact_is_zero_off_the_wall(d, dx):
    """'unilateral' exerts no force while the tool is not behind the wall, whatever its velocity."""
    c = ContactParams(contact_model="unilateral", wall_x=WALL_X, wall_stiffness=K_WALL, wall_damping=B_WALL, wall_friction=0.5)
    np.testing.assert_array_equal(contact_wrench(c, *tool(d, dx, dy=0.3)), [0.0, 0.0])


@pytest.mark.parametrize("d, dx", [(0.01, 0.0), (0.01, 0.5), (0.01, -0.01), (0.05, -0.1)])
def test_unilateral_contact_is_spring_damper_inside(d, dx):
    """Behind the wall, 'unilateral' gives f_x = k d + b dd while that is positive."""
    c = ContactParams(contact_model="unilateral", wall_x=WALL_X, wall_stiffness=K_WALL, wall_damping=B_WALL)
    expected = K_WALL * d + B_WALL * dx
    assert expected > 0.0  # the cases are chosen inside the pushing regime
    assert contact_wrench(c, *tool(d, dx))[0] == pytest.approx(expected, abs=FORCE_ATOL)


def test_unilateral_contact_never_pulls():
    """A wall only pushes: f_x >= 0 everywhere, and exactly 0 while leaving faster than k d / b."""
    c = ContactParams(contact_model="unilateral", wall_x=WALL_X, wall_stiffness=K_WALL, wall_damping=B_WALL)
    d, dx = np.meshgrid(np.linspace(-0.1, 0.1, 41), np.linspace(-3.0, 3.0, 61))
    fx = contact_wrench(c, WALL_X + d, dx, np.zeros_like(dx), VECTOR)[0]  # the whole grid as one batch
    assert fx.shape == d.shape
    assert fx.min() >= 0.0
    leaving_fast = (d > 0.0) & (K_WALL * d + B_WALL * dx < 0.0)
    assert leaving_fast.any()
    np.testing.assert_array_equal(fx[leaving_fast], 0.0)


@pytest.mark.parametrize("model", ["linear", "unilateral"])
@pytest.mark.parametrize("dy", [-0.5, -0.02, -0.001, 0.001, 0.02, 0.5])
def test_wall_friction_follows_sliding_velocity(model, dy):
    """f_y = mu f_x tanh(dy / v_f): on the wall along the sliding velocity, zero at rest."""
    mu, d = 0.4, 0.05
    c = ContactParams(contact_model=model, wall_x=WALL_X, wall_stiffness=K_WALL, wall_friction=mu, friction_velocity=V_FRICTION)
    f = contact_wrench(c, *tool(d, dy=dy))
    assert np.sign(f[1]) == np.sign(dy)
    assert f[1] == pytest.approx(mu * f[0] * math.tanh(dy / V_FRICTION), rel=1e-12)
    assert contact_wrench(c, *tool(d, dy=0.0))[1] == 0.0


def test_wall_friction_scales_with_mu_and_normal_force():
    """Coulomb friction is proportional to mu and to the normal force, and saturates at mu f_x when sliding fast."""
    dy = 100.0 * V_FRICTION  # tanh(100) = 1 to double precision

    def fy(mu, d):
        c = ContactParams(wall_x=WALL_X, wall_stiffness=K_WALL, wall_friction=mu, friction_velocity=V_FRICTION)
        return contact_wrench(c, *tool(d, dy=dy))[1]

    assert fy(0.2, 0.05) == pytest.approx(0.2 * K_WALL * 0.05, rel=1e-12)
    assert fy(0.6, 0.05) == pytest.approx(3.0 * fy(0.2, 0.05), rel=1e-12)
    assert fy(0.2, 0.15) == pytest.approx(3.0 * fy(0.2, 0.05), rel=1e-12)
    assert fy(0.0, 0.05) == 0.0


def test_linear_wall_has_no_friction_when_not_pressing():
    """Under the linear model the normal force is negative before the wall; friction uses max(f_x, 0) and is zero there."""
    c = ContactParams(contact_model="linear", wall_x=WALL_X, wall_stiffness=K_WALL, wall_friction=0.5)
    f = contact_wrench(c, *tool(-0.1, dy=1.0))
    assert f[0] < 0.0
    assert f[1] == 0.0


@pytest.mark.parametrize("t", [0.0, 0.3, 1.7])
@pytest.mark.parametrize("dq", [(0.0, 0.0), (0.02, -0.005), (-1.5, 3.0)])
def test_disturbance_torque_formula(t, dq):
    """omega = -b dq - f_c tanh(dq / v_c) + a sin(2 pi nu t), joint by joint."""
    d = DisturbanceParams(joint_viscous=(0.5, 0.7), joint_coulomb=(0.3, 0.2), coulomb_velocity=0.01,
                          disturbance_amplitude=(0.5, 0.4), disturbance_frequency=0.5)
    expected = [
        -b * v - fc * math.tanh(v / 0.01) + a * math.sin(2.0 * math.pi * 0.5 * t)
        for b, fc, a, v in zip((0.5, 0.7), (0.3, 0.2), (0.5, 0.4), dq)
    ]
    np.testing.assert_allclose(disturbance_torque(d, *dq, t), expected, rtol=1e-14, atol=1e-15)


def test_joint_friction_dissipates():
    """Without the time-varying part, joint friction opposes every motion: dq . omega < 0."""
    d = DisturbanceParams(disturbance_amplitude=(0.0, 0.0))
    for dq in np.random.default_rng(3).normal(size=(20, 2)):
        assert dq @ np.array(disturbance_torque(d, *dq, 0.4)) < 0.0


def test_wall_pushes_the_tool_out():
    """Sign of (2.1) with -J^T f: at rest behind a wall with no torque the tool accelerates out, ddr = -M_r^-1 f."""
    arm = ArmParams()
    plant = Plant(arm, ContactParams(contact_model="unilateral", wall_x=WALL_X, wall_stiffness=K_WALL), ZERO_DISTURBANCE)
    q = inverse_kinematics(arm, np.array([WALL_X + 0.05, 0.4]))
    dq = np.zeros(2)
    _, f = measure(plant, *q, *dq)
    f = np.array(f)
    ddr = jacobian(arm, q) @ np.array(acceleration(plant, tuple(q), tuple(dq), (0.0, 0.0), 0.0))  # dJ dq = 0 at rest
    M_r = cartesian_dynamics(arm, q, dq)[0]
    assert f[0] == pytest.approx(K_WALL * 0.05)
    assert ddr[0] < 0.0
    np.testing.assert_allclose(ddr, -np.linalg.solve(M_r, f), rtol=1e-10)


@pytest.mark.parametrize("start_x, start_y, elbow", [(1.5, 0.0, "up"), (1.2, 0.4, "down"), (0.6, -0.9, "up")])
def test_simulator_starts_at_rest_at_configured_tool_position(start_x, start_y, elbow):
    """At t = 0 the tool is at (start_x, start_y) on the configured elbow branch, at rest, with no torque applied."""
    sim = Simulator(Plant(), SimParams(start_x=start_x, start_y=start_y, elbow=elbow))
    m = sim.measure()
    assert m.t_ns == 0
    np.testing.assert_allclose(m.r, [start_x, start_y], atol=1e-12)
    np.testing.assert_array_equal(m.dq, [0.0, 0.0])
    np.testing.assert_array_equal(m.tau, [0.0, 0.0])
    assert (m.q[1] <= 0.0) if elbow == "up" else (m.q[1] >= 0.0)


def test_simulator_advances_whole_periods():
    """Each advance() moves time by exactly dt in integer nanoseconds and records the torque applied."""
    sim = Simulator(Plant(), SimParams(dt=0.002))
    tau = (0.3, -0.2)
    for _ in range(3):
        sim.advance(tau)
    m = sim.measure()
    assert m.t_ns == 3 * 2_000_000
    assert m.tau == tau
    assert np.abs(m.dq).max() > 0.0


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
@pytest.mark.parametrize("joint", [0, 1])
def test_simulator_refuses_non_finite_torque(bad, joint):
    """advance() raises on a NaN or infinite torque and leaves time and state untouched."""
    sim = Simulator(Plant(), SimParams())
    before = sim.measure()
    tau = [0.0, 0.0]
    tau[joint] = bad
    with pytest.raises(PlantDiverged, match="non-finite"):
        sim.advance(tuple(tau))
    after = sim.measure()
    assert after.t_ns == before.t_ns
    np.testing.assert_array_equal(after.q, before.q)
    np.testing.assert_array_equal(after.dq, before.dq)


# Closed-loop convergence in the integrator. The difference comes mostly from the RAN adding
# units a step earlier or later (the growth test is a threshold); measured 2.4e-5 m between
# substeps 1 and 10 over 1 s, and 1.1e-5 m between 2 and 10. 1e-4 m is 0.2 % of the 5 cm
# travel to the wall; a 1 ms step that were too coarse for the loop would miss it by far more.
CONVERGENCE_DURATION = 1.0  # s
CONVERGENCE_ATOL = 1e-4  # m


def test_closed_loop_converged_in_integrator_substeps():
    """The paper scenario's tool path at 1 RK4 step per period matches 10 sub-steps to 0.1 mm."""
    runs = [
        run(scenario_from_parameters({"sim_node": {"duration": CONVERGENCE_DURATION, "substeps": s}}))
        for s in (1, 10)
    ]
    assert len(runs[0].r) == int(round(CONVERGENCE_DURATION / 1e-3))
    assert runs[0].r[-1, 0] > WALL_X  # the run reached the wall, so contact dynamics are in the comparison
    diff = np.linalg.norm(runs[0].r - runs[1].r, axis=1).max()
    assert diff < CONVERGENCE_ATOL


def steady_penetration(k: float, push: float) -> float:
    """Tool x - wall_x after pushing along +x with force `push` until at rest; y held by a Cartesian PD."""
    arm = ArmParams()
    m_eff = 3.0  # kg, about the arm's Cartesian mass along x near r = (1.6, 0.5)
    contact = ContactParams(contact_model="unilateral", wall_x=WALL_X, wall_stiffness=k, wall_damping=2.0 * math.sqrt(k * m_eff))
    plant = Plant(arm, contact, ZERO_DISTURBANCE)
    y0, ky, by = 0.5, 400.0, 40.0  # m, N/m, N s/m
    q, dq = tuple(inverse_kinematics(arm, np.array([WALL_X, y0])).tolist()), (0.0, 0.0)
    dt = 1e-3
    for k_step in range(2000):
        J = jacobian(arm, q)
        r, dr = forward_kinematics(arm, q), J @ dq
        tau = J.T @ np.array([push, -ky * (r[1] - y0) - by * dr[1]])
        q, dq = step(plant, q, dq, tuple(tau.tolist()), k_step * dt, dt)
    assert np.abs(dq).max() < 1e-2  # at rest
    return float(forward_kinematics(arm, q)[0] - WALL_X)


def test_stiffer_wall_gives_smaller_penetration():
    """Hooke's law at equilibrium: the wall returns the push F, so d = F / k; a 10x stiffer wall is pressed in 10x less."""
    push = 5.0  # N, the paper's f_d
    soft, stiff = 100.0, 1000.0  # N/m
    d_soft, d_stiff = steady_penetration(soft, push), steady_penetration(stiff, push)
    assert d_soft == pytest.approx(push / soft, rel=0.01)
    assert d_stiff == pytest.approx(push / stiff, rel=0.01)
    assert d_stiff < d_soft


# The right-hand side and the integrator, written out in dynamics() for speed, against the
# arm's matrix forms (checked in test_arm) and the contact and disturbance functions above.

_drng = np.random.default_rng(17)
GRAVITY_ARM = ArmParams(m1=1.3, m2=0.9, l1=1.1, l2=0.7, gravity=9.81)  # every number differs from the defaults
FULL_DISTURBANCE = DisturbanceParams(joint_viscous=(0.4, 0.9), joint_coulomb=(0.3, 0.1), coulomb_velocity=0.02,
                                     disturbance_amplitude=(0.6, 0.2), disturbance_frequency=1.3)
DYNAMICS_PLANTS = {
    "linear_friction_gravity": Plant(GRAVITY_ARM, ContactParams(contact_model="linear", wall_x=WALL_X, wall_stiffness=500.0,
                                                                wall_friction=0.4, friction_velocity=V_FRICTION), FULL_DISTURBANCE),
    "unilateral_damped": Plant(ArmParams(), ContactParams(contact_model="unilateral", wall_x=WALL_X, wall_stiffness=2000.0,
                                                          wall_damping=B_WALL, wall_friction=0.3), FULL_DISTURBANCE),
    "frictionless_no_gravity": Plant(ArmParams(), ContactParams(wall_x=WALL_X), FULL_DISTURBANCE),  # the terms dynamics() leaves out
}


def near_wall_states(arm: ArmParams, n: int, rng: np.random.Generator) -> list[tuple[np.ndarray, np.ndarray]]:
    """(q, dq) with the tool within 5 cm of the wall on either side, both elbows, and any joint rates."""
    out = []
    for i in range(n):
        r = np.array([WALL_X + rng.uniform(-0.05, 0.05), rng.uniform(-0.4, 0.4)])
        out.append((inverse_kinematics(arm, r, ("up", "down")[i % 2]), rng.uniform(-2.0, 2.0, 2)))
    return out


def matrix_acceleration(plant: Plant, q: np.ndarray, dq: np.ndarray, tau: np.ndarray, t: float) -> np.ndarray:
    """ddq = M^-1 (tau - J^T f + omega - C dq - g), from the matrix forms and numpy.linalg.solve."""
    arm = plant.arm
    J = jacobian(arm, q)
    r, dr = forward_kinematics(arm, q), J @ dq
    f = np.array(contact_wrench(plant.contact, r[0], dr[0], dr[1]))
    omega = np.array(disturbance_torque(plant.disturbance, dq[0], dq[1], t))
    rhs = tau - J.T @ f + omega - coriolis(arm, q, dq) @ dq - gravity_torque(arm, q)
    return np.linalg.solve(inertia(arm, q), rhs)


@pytest.mark.parametrize("name", DYNAMICS_PLANTS)
def test_acceleration_is_2_1_with_wall_and_disturbance(name):
    """acceleration() solves M ddq = tau - J^T f + omega - C dq - g, as the matrix forms give it, on and off the wall."""
    plant = DYNAMICS_PLANTS[name]
    touching = 0
    for q, dq in near_wall_states(plant.arm, 16, _drng):
        tau, t = _drng.uniform(-20.0, 20.0, 2), float(_drng.uniform(0.0, 10.0))
        expected = matrix_acceleration(plant, q, dq, tau, t)
        got = acceleration(plant, tuple(q), tuple(dq), tuple(tau), t)
        assert all(isinstance(v, float) for v in got)
        np.testing.assert_allclose(got, expected, rtol=1e-10, atol=1e-10 * np.abs(expected).max())
        touching += measure(plant, *q, *dq)[1][0] > 0.0
    assert 0 < touching < 16  # the states cover both sides of the wall


def rk4_reference(plant: Plant, q, dq, tau, t: float, dt: float, substeps: int):
    """Classical RK4 on (q, dq) with matrix_acceleration, written the textbook way."""
    x = np.concatenate([q, dq])
    h = dt / substeps

    def f(ti, xi):
        return np.concatenate([xi[2:], matrix_acceleration(plant, xi[:2], xi[2:], tau, ti)])

    for i in range(substeps):
        ti = t + i * h
        k1 = f(ti, x)
        k2 = f(ti + 0.5 * h, x + 0.5 * h * k1)
        k3 = f(ti + 0.5 * h, x + 0.5 * h * k2)
        k4 = f(ti + h, x + h * k3)
        x = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return x[:2], x[2:]


@pytest.mark.parametrize("name", DYNAMICS_PLANTS)
@pytest.mark.parametrize("substeps", [1, 3])
def test_step_is_classical_rk4(name, substeps):
    """step() is `substeps` classical RK4 steps of acceleration() under constant tau, time advancing inside the step."""
    plant = DYNAMICS_PLANTS[name]
    for q, dq in near_wall_states(plant.arm, 6, _drng):
        tau, t = _drng.uniform(-20.0, 20.0, 2), float(_drng.uniform(0.0, 10.0))
        q_ref, dq_ref = rk4_reference(plant, q, dq, tau, t, 1e-3, substeps)
        q_new, dq_new = step(plant, tuple(q), tuple(dq), tuple(tau), t, 1e-3, substeps)
        np.testing.assert_allclose(q_new, q_ref, rtol=1e-12, atol=1e-13)
        np.testing.assert_allclose(dq_new, dq_ref, rtol=1e-10, atol=1e-10 * max(1.0, np.abs(dq_ref).max()))


@pytest.mark.parametrize("name", DYNAMICS_PLANTS)
@pytest.mark.parametrize("substeps", [1, 3])
def test_step_from_the_sensors_sines_is_the_same_step(name, substeps):
    """step() given measure()'s sines of q (the engine's way) computes the step it computes from q
    alone, bit for bit; and it does use them: the sines of another q give another step."""
    plant = DYNAMICS_PLANTS[name]
    d = dynamics(plant)
    for q, dq in near_wall_states(plant.arm, 6, _drng):
        tau, t = tuple(_drng.uniform(-20.0, 20.0, 2).tolist()), float(_drng.uniform(0.0, 10.0))
        q, dq = tuple(q.tolist()), tuple(dq.tolist())
        sines = d.measure(*q, *dq)[2]
        assert d.step(*q, *dq, *tau, t, 1e-3, substeps, sines) == d.step(*q, *dq, *tau, t, 1e-3, substeps)
        other = d.measure(q[0], q[1] + 0.1, *dq)[2]  # q2 moves M and C in every plant, q1 only with gravity or the wall
        assert d.step(*q, *dq, *tau, t, 1e-3, substeps, other) != d.step(*q, *dq, *tau, t, 1e-3, substeps)


def test_vector_dynamics_steps_each_lane_as_its_own_plant():
    """dynamics(stacked plants, VECTOR) steps every lane as dynamics(plant) does on floats, over a stretch of steps."""
    base = DYNAMICS_PLANTS["unilateral_damped"]
    plants = [
        base,
        Plant(ArmParams(m2=2.1), base.contact, base.disturbance),
        Plant(base.arm, ContactParams(contact_model="unilateral", wall_x=WALL_X, wall_stiffness=300.0, wall_damping=5.0,
                                      wall_friction=0.8), base.disturbance),
        Plant(GRAVITY_ARM, base.contact, DisturbanceParams(disturbance_amplitude=(3.0, 1.0), disturbance_frequency=2.0)),
    ]
    batch = dynamics(SimpleNamespace(**{k: stack([getattr(p, k) for p in plants]) for k in ("arm", "contact", "disturbance")}), VECTOR)
    states = near_wall_states(ArmParams(), len(plants), np.random.default_rng(4))
    q = tuple(np.array([s[0][i] for s in states]) for i in range(2))
    dq = tuple(np.array([s[1][i] for s in states]) for i in range(2))
    single = [(tuple(s[0].tolist()), tuple(s[1].tolist())) for s in states]
    tau = (np.array([5.0, -3.0, 0.0, 12.0]), np.array([-2.0, 4.0, 1.0, 0.5]))
    for k in range(50):
        q, dq = batch.step(*q, *dq, *tau, k * 1e-3, 1e-3, 2)
        single = [dynamics(p).step(*s[0], *s[1], float(tau[0][i]), float(tau[1][i]), k * 1e-3, 1e-3, 2) for i, (p, s) in enumerate(zip(plants, single))]
    for i, (q_i, dq_i) in enumerate(single):
        np.testing.assert_allclose([q[0][i], q[1][i]], q_i, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose([dq[0][i], dq[1][i]], dq_i, rtol=1e-9, atol=1e-10)
    # the lanes did move apart, so a lane reading another lane's numbers would be caught
    assert np.ptp(q[0]) > 1e-3


@pytest.mark.parametrize("name", DYNAMICS_PLANTS)
def test_measure_reads_tool_position_and_wall_wrench(name):
    """measure() gives r = FK(q) and the wall wrench at r with velocity J dq, as pairs of floats."""
    plant = DYNAMICS_PLANTS[name]
    for q, dq in near_wall_states(plant.arm, 8, _drng):
        r, f = measure(plant, *q.tolist(), *dq.tolist())
        assert all(isinstance(v, float) for v in r + f)
        dr = jacobian(plant.arm, q) @ dq
        np.testing.assert_allclose(r, forward_kinematics(plant.arm, q), rtol=0.0, atol=1e-15)
        np.testing.assert_allclose(f, contact_wrench(plant.contact, float(r[0]), float(dr[0]), float(dr[1])), rtol=1e-13, atol=1e-12)


def test_simulator_state_and_measurement_are_pairs_of_floats():
    """The simulator keeps q, dq, tau as pairs of floats, and a Measurement carries them with r and f."""
    sim = Simulator(Plant(), SimParams())
    sim.advance((1.0, -1.0))
    m = sim.measure()
    assert isinstance(m, Measurement)
    for pair in (sim.q, sim.dq, sim.tau, m.q, m.dq, m.r, m.f, m.tau):
        assert isinstance(pair, tuple) and len(pair) == 2 and all(isinstance(v, float) for v in pair)
    assert (m.q, m.dq, m.tau) == (sim.q, sim.dq, sim.tau)
    assert (m.r, m.f) == measure(sim.plant, *sim.q, *sim.dq)


def test_simulator_saturates_the_torque_it_applies():
    """advance() applies tau limited to +-torque_limit per joint and records the limited value."""
    sim = Simulator(Plant(), SimParams(torque_limit=(10.0, 4.0)))
    sim.advance((25.0, -7.0))
    assert sim.tau == (10.0, -4.0)
    ref = Simulator(Plant(), SimParams(torque_limit=(10.0, 4.0)))
    ref.advance((10.0, -4.0))
    assert (sim.q, sim.dq) == (ref.q, ref.dq)


@pytest.mark.parametrize("mode, damping", [("zero", 20.0), ("damping", 20.0), ("damping", 3.5)])
def test_safe_torque(mode, damping):
    """The watchdog's torque is zero, or the joint damping -b dq, as a pair of floats."""
    params = SimNodeParams(safe_torque=mode, safe_damping=damping)
    tau = safe_torque(params, (0.4, -2.0))
    assert isinstance(tau, tuple)
    assert tau == ((0.0, 0.0) if mode == "zero" else (-damping * 0.4, damping * 2.0))


# A light arm against an absurdly stiff linear wall: the wall's 1e6 N at the start makes the
# 1 ms RK4 step unstable within a few steps (omega h >> 2.8, RK4's stability limit). With
# 0.2 kg masses an RK4 stage overflows to inf on the way (math.sin(inf) raises); a joint rate
# of 1e300 rad/s overflows in the first RK4 stage.
DIVERGING = Plant(ArmParams(m1=0.2, m2=0.2), ContactParams(contact_model="linear", wall_x=WALL_X, wall_stiffness=1e7))


@pytest.mark.parametrize("case", ["stiff_wall", "overflowing_rate"])
def test_simulator_reports_a_diverging_plant_as_plant_diverged(case):
    """A step whose result is not finite raises PlantDiverged (the sim node and hfc catch it), not a bare
    math error from an RK4 stage that overflowed, and leaves time and state as they were."""
    sim = Simulator(DIVERGING if case == "stiff_wall" else Plant(), SimParams())
    if case == "overflowing_rate":
        sim.dq = (1e300, 0.0)  # h dq1^2 = inf, so ddq = +-inf (no NaN) and the next stage evaluates sin(inf)
    for _ in range(100):
        before = sim.measure()
        try:
            sim.advance((0.0, 0.0))
        except PlantDiverged as exc:
            assert "diverged" in str(exc)
            assert exc.t == before.t_ns / 1e9
            break
    else:
        pytest.fail("the plant did not diverge")
    after = sim.measure()
    assert after.t_ns == before.t_ns and after.q == before.q and after.dq == before.dq
    assert all(math.isfinite(v) for v in after.q + after.dq)


@pytest.mark.parametrize("key, value, quantity", [("max_joint_velocity", 5.0, "|dq|"), ("max_joint_position", 1.0, "|q|"), ("max_joint_torque", 100.0, "|tau|")])
def test_simulator_ends_a_run_whose_state_leaves_the_guards_range(key, value, quantity):
    """A step whose result the controllers' input guards would reject raises OutOfRange (a PlantDiverged), naming
    the quantity and the parameter, and leaves time and state as they were; within range nothing changes."""
    limits = GuardParams(**{key: value})
    free, guarded = Simulator(Plant(), SimParams()), Simulator(Plant(), SimParams(), limits=limits)
    tau = (300.0, -200.0)  # a hard push from rest: |dq| passes 5 rad/s in a few steps, |q| 1 rad later
    for _ in range(2000):
        before = guarded.measure()
        try:
            guarded.advance(tau)
        except OutOfRange as exc:  # a PlantDiverged, as the sim node and hfc catch it
            assert f"{quantity} = " in str(exc) and f"> {key} = {value:g}" in str(exc) and exc.t == before.t_ns / 1e9
            break
        free.advance(tau)
        assert guarded.measure() == free.measure()  # bit for bit the unguarded plant until then
    else:
        pytest.fail("the state never left the range")
    after = guarded.measure()
    assert after.t_ns == before.t_ns and after.q == before.q and after.dq == before.dq
    free.advance(tau)
    q, dq, applied = free.q, free.dq, free.tau
    values = {"max_joint_velocity": dq, "max_joint_position": q, "max_joint_torque": applied}[key]
    assert max(map(abs, values)) > value  # the unguarded plant's next state is indeed beyond the limit
