"""The simulated plant (sim_node.plant, sim_node.simulator): contact, friction, disturbance, integration."""
import math

import numpy as np
import pytest

from hybrid_force_control.arm import ArmParams, cartesian_dynamics, forward_kinematics, inverse_kinematics, jacobian
from hybrid_force_control.config import scenario_from_parameters
from hybrid_force_control.engine import run
from sim_node.plant import (
    ContactParams,
    DisturbanceParams,
    Plant,
    acceleration,
    contact_wrench,
    disturbance_torque,
    measure,
    step,
)
from sim_node.simulator import SimParams, Simulator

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


def tool(d: float, dx: float = 0.0, y: float = 0.3, dy: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    return np.array([WALL_X + d, y]), np.array([dx, dy])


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
    r = np.stack([WALL_X + d, np.full_like(d, 0.3)], axis=-1)
    dr = np.stack([dx, np.zeros_like(dx)], axis=-1)
    fx = contact_wrench(c, r, dr)[..., 0]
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
    np.testing.assert_allclose(disturbance_torque(d, np.array(dq), t), expected, rtol=1e-14, atol=1e-15)


def test_joint_friction_dissipates():
    """Without the time-varying part, joint friction opposes every motion: dq . omega < 0."""
    d = DisturbanceParams(disturbance_amplitude=(0.0, 0.0))
    for dq in np.random.default_rng(3).normal(size=(20, 2)):
        assert dq @ disturbance_torque(d, dq, 0.4) < 0.0


def test_wall_pushes_the_tool_out():
    """Sign of (2.1) with -J^T f: at rest behind a wall with no torque the tool accelerates out, ddr = -M_r^-1 f."""
    arm = ArmParams()
    plant = Plant(arm, ContactParams(contact_model="unilateral", wall_x=WALL_X, wall_stiffness=K_WALL), ZERO_DISTURBANCE)
    q = inverse_kinematics(arm, np.array([WALL_X + 0.05, 0.4]))
    dq = np.zeros(2)
    _, f = measure(plant, q, dq)
    ddr = jacobian(arm, q) @ acceleration(plant, q, dq, np.zeros(2), 0.0)  # dJ dq = 0 at rest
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
    tau = np.array([0.3, -0.2])
    for _ in range(3):
        sim.advance(tau)
    m = sim.measure()
    assert m.t_ns == 3 * 2_000_000
    np.testing.assert_array_equal(m.tau, tau)
    assert np.abs(m.dq).max() > 0.0


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
@pytest.mark.parametrize("joint", [0, 1])
def test_simulator_refuses_non_finite_torque(bad, joint):
    """advance() raises on a NaN or infinite torque and leaves time and state untouched."""
    sim = Simulator(Plant(), SimParams())
    before = sim.measure()
    tau = np.zeros(2)
    tau[joint] = bad
    with pytest.raises(ValueError, match="non-finite"):
        sim.advance(tau)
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
    q, dq = inverse_kinematics(arm, np.array([WALL_X, y0])), np.zeros(2)
    dt = 1e-3
    for k_step in range(2000):
        J = jacobian(arm, q)
        r, dr = forward_kinematics(arm, q), J @ dq
        tau = J.T @ np.array([push, -ky * (r[1] - y0) - by * dr[1]])
        q, dq = step(plant, q, dq, tau, k_step * dt, dt)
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
