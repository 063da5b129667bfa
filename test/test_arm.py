"""Physics invariants of the two-link arm model (hybrid_force_control.arm) and of its integration.

Cross-checks two independent computations of each quantity (closed form against finite
differences, numpy.linalg, or a conserved energy) with explicit tolerances.
"""
import numpy as np
import pytest

from hybrid_force_control.arm import (
    ArmParams,
    cartesian_dynamics,
    clamp_to_reach,
    coriolis,
    coriolis_h,
    elbow_sign,
    forward_kinematics,
    gravity_terms,
    gravity_torque,
    ik,
    ik_jacobian,
    inertia,
    inertia_terms,
    inv2,
    inverse_kinematics,
    jacobian,
    jacobian_dot,
    kinematics,
    normal_rows,
    solve2,
    tool,
    trig,
)
from hybrid_force_control.lanes import SCALAR, VECTOR
from sim_node.plant import ContactParams, DisturbanceParams, Plant, step

SEED = 20240611
N_SAMPLES = 12
G0 = 9.81  # m/s^2

# The paper's arm (Liu 2013) and one with every parameter different, so a swapped m1/m2 or
# l1/l2 in a formula cannot pass by symmetry of the defaults.
ARMS = {
    "liu2013": ArmParams(),
    "asymmetric_gravity": ArmParams(m1=2.3, m2=0.7, l1=0.6, l2=1.1, gravity=G0),
}

_rng = np.random.default_rng(SEED)
# Configurations anywhere, including the stretched (q2 = 0) and folded (q2 = pi) poses.
Q_ANY = np.vstack([_rng.uniform(-np.pi, np.pi, (N_SAMPLES, 2)), [[0.0, 0.0], [0.7, np.pi], [-2.0, -np.pi]]])
# Configurations away from the kinematic singularity sin q2 = 0, where J^-1 exists.
_q_reg = _rng.uniform(-np.pi, np.pi, (4 * N_SAMPLES, 2))
Q_REGULAR = _q_reg[np.abs(np.sin(_q_reg[:, 1])) > 0.3][:N_SAMPLES]
DQ = _rng.uniform(-3.0, 3.0, (N_SAMPLES, 2))  # rad/s

FD_STEP = 1e-6  # rad; central-difference truncation O(1e-12), round-off O(1e-16 / 1e-6) = 1e-10
FD_ATOL = 1e-7  # margin of 1000 over that error for the O(1) entries of M, J, dJ

ZERO_DISTURBANCE = DisturbanceParams(
    joint_viscous=(0.0, 0.0), joint_coulomb=(0.0, 0.0), disturbance_amplitude=(0.0, 0.0), disturbance_frequency=0.0
)
NO_CONTACT = ContactParams(contact_model="unilateral", wall_x=9.0)  # reach l1 + l2 < 9 m: never touched

DT = 1e-3  # s, the simulator's default period
T_ENERGY = 1.0  # s
OMEGA_MAX = 15.0  # rad/s, bound on every joint rate in the energy runs (asserted)
# RK4 is 4th order and not symplectic: over T its relative energy error is about
# T * Omega^5 * h^4 for the fastest rate Omega; 1 s * 15^5 * (1e-3)^4 = 7.6e-7. Allow 2.6x that.
# Measured: <= 6e-10. A 0.1 % error in C alone drifts >= 1e-4, so the tolerance still bites.
ENERGY_RTOL = 2e-6


def central_difference(fn, q, dq, h=FD_STEP):
    """d fn(q(t)) / dt along q(t) = q + t dq, by central difference."""
    return (fn(q + h * dq) - fn(q - h * dq)) / (2.0 * h)


def energy(arm: ArmParams, q: np.ndarray, dq: np.ndarray) -> float:
    """Kinetic 0.5 dq^T M dq plus the point masses' potential m g y, J."""
    y1 = arm.l1 * np.sin(q[0])
    y2 = y1 + arm.l2 * np.sin(q[0] + q[1])
    return 0.5 * dq @ inertia(arm, q) @ dq + arm.gravity * (arm.m1 * y1 + arm.m2 * y2)


@pytest.mark.parametrize("arm", ARMS.values(), ids=ARMS.keys())
@pytest.mark.parametrize("q", Q_ANY)
def test_inertia_symmetric_positive_definite(arm, q):
    """M(q) is symmetric with strictly positive eigenvalues at every configuration."""
    M = inertia(arm, q)
    np.testing.assert_allclose(M, M.T, rtol=0.0, atol=1e-15)
    assert np.linalg.eigvalsh(M).min() > 0.0


@pytest.mark.parametrize("arm", ARMS.values(), ids=ARMS.keys())
@pytest.mark.parametrize("q, dq", list(zip(Q_ANY, np.vstack([DQ, DQ[:3]]))))
def test_inertia_rate_minus_twice_coriolis_is_skew(arm, q, dq):
    """dM/dt - 2C is skew-symmetric (C is the Christoffel form), with dM/dt by finite difference."""
    N = central_difference(lambda x: inertia(arm, x), q, dq) - 2.0 * coriolis(arm, q, dq)
    np.testing.assert_allclose(N + N.T, 0.0, atol=FD_ATOL)


@pytest.mark.parametrize("arm", ARMS.values(), ids=ARMS.keys())
@pytest.mark.parametrize("dq0", [(0.5, 0.5), (2.0, -3.0), (-4.0, 6.0)])
def test_energy_conserved_without_torque_friction_or_contact(arm, dq0):
    """With tau = 0, no friction, no disturbance and no contact, kinetic plus potential energy stays constant."""
    plant = Plant(arm, NO_CONTACT, ZERO_DISTURBANCE)
    q, dq = (0.3, -1.0), tuple(dq0)  # step() takes and returns pairs of floats
    e0 = energy(arm, np.array(q), np.array(dq))
    drift, rate = 0.0, 0.0
    for k in range(int(round(T_ENERGY / DT))):
        q, dq = step(plant, q, dq, (0.0, 0.0), k * DT, DT)
        assert all(isinstance(v, float) for v in q + dq)
        drift = max(drift, abs(energy(arm, np.array(q), np.array(dq)) - e0))
        rate = max(rate, np.abs(dq).max())
    assert rate < OMEGA_MAX  # the tolerance's premise
    assert drift / abs(e0) < ENERGY_RTOL


@pytest.mark.parametrize("arm", ARMS.values(), ids=ARMS.keys())
def test_gravity_torque_is_gradient_of_potential(arm):
    """g(q) = dV/dq for V = g0 (m1 y1 + m2 y2), by finite difference of the potential."""
    for q in Q_ANY:
        for i in range(2):
            e_i = np.eye(2)[i]
            dV = central_difference(lambda x: energy(arm, x, np.zeros(2)), q, e_i)
            assert dV == pytest.approx(gravity_torque(arm, q)[i], abs=FD_ATOL * max(1.0, arm.gravity))


@pytest.mark.parametrize("arm", ARMS.values(), ids=ARMS.keys())
@pytest.mark.parametrize("q", Q_ANY)
def test_jacobian_matches_finite_difference_of_forward_kinematics(arm, q):
    """J = dr/dq: column i equals the central difference of FK along joint i."""
    J_fd = np.column_stack([central_difference(lambda x: forward_kinematics(arm, x), q, np.eye(2)[i]) for i in range(2)])
    np.testing.assert_allclose(jacobian(arm, q), J_fd, atol=FD_ATOL)


@pytest.mark.parametrize("arm", ARMS.values(), ids=ARMS.keys())
@pytest.mark.parametrize("q, dq", list(zip(Q_ANY, np.vstack([DQ, DQ[:3]]))))
def test_jacobian_rate_matches_finite_difference_of_jacobian(arm, q, dq):
    """dJ/dt(q, dq) equals the central difference of J along dq."""
    dJ_fd = central_difference(lambda x: jacobian(arm, x), q, dq)
    np.testing.assert_allclose(jacobian_dot(arm, q, dq), dJ_fd, atol=FD_ATOL)


def reachable_targets(arm: ArmParams, n: int, rng: np.random.Generator) -> np.ndarray:
    """n tool positions strictly inside the annulus |l1 - l2| < |r| < l1 + l2, any direction."""
    lo, hi = abs(arm.l1 - arm.l2), arm.l1 + arm.l2
    radius = rng.uniform(lo + 0.02 * (hi - lo), hi - 0.02 * (hi - lo), n)
    angle = rng.uniform(-np.pi, np.pi, n)
    return np.column_stack([radius * np.cos(angle), radius * np.sin(angle)])


IK_ATOL = 1e-12  # m; closed-form IK, only round-off


@pytest.mark.parametrize("arm", ARMS.values(), ids=ARMS.keys())
@pytest.mark.parametrize("elbow, q2_sign", [("up", -1.0), ("down", 1.0)])
def test_inverse_kinematics_round_trip_and_branch(arm, elbow, q2_sign):
    """FK(IK(r)) = r on both elbow branches; up takes q2 <= 0 with the elbow left of the base-to-tool line, down q2 >= 0."""
    targets = reachable_targets(arm, N_SAMPLES, np.random.default_rng(SEED))
    for r in targets:
        q = inverse_kinematics(arm, r, elbow)
        np.testing.assert_allclose(forward_kinematics(arm, q), r, atol=IK_ATOL)
        assert q2_sign * q[1] > 0.0
        elbow_pos = arm.l1 * np.array([np.cos(q[0]), np.sin(q[0])])
        left_of_line = r[0] * elbow_pos[1] - r[1] * elbow_pos[0]  # z of r x elbow
        assert -q2_sign * left_of_line > 0.0


def test_inverse_kinematics_branches_are_mirror_images():
    """The two branches reach the same point with opposite q2."""
    arm = ArmParams()
    r = np.array([1.5, 0.0])  # the paper's start, r0 = [1.5, 0]
    q_up, q_down = inverse_kinematics(arm, r, "up"), inverse_kinematics(arm, r, "down")
    assert q_up[1] == pytest.approx(-q_down[1], abs=1e-15)
    assert q_up[0] == pytest.approx(-q_down[0], abs=1e-15)  # symmetric about the x axis for y = 0


@pytest.mark.parametrize(
    "r",
    [(1.81, 0.0), (0.0, -2.5), (1.3, 1.3), (0.1, 0.0), (0.0, 0.0), (0.12, -0.12)],
    ids=["just_beyond", "far_down", "diagonal", "inside_inner", "base", "inner_diag"],
)
def test_inverse_kinematics_out_of_reach_raises(r):
    """A target outside |l1 - l2| <= |r| <= l1 + l2 raises ValueError."""
    with pytest.raises(ValueError, match="reach"):
        inverse_kinematics(ArmParams(), np.array(r))


def test_inverse_kinematics_batch_with_one_unreachable_raises():
    """A batch of targets with a single unreachable one raises, rather than returning NaN for it."""
    with pytest.raises(ValueError):
        inverse_kinematics(ArmParams(), np.array([[1.5, 0.0], [2.0, 0.0]]))


def test_inverse_kinematics_rejects_unknown_branch():
    """elbow other than 'up'/'down' is refused."""
    with pytest.raises(ValueError, match="elbow"):
        inverse_kinematics(ArmParams(), np.array([1.5, 0.0]), "sideways")


@pytest.mark.parametrize("arm", ARMS.values(), ids=ARMS.keys())
@pytest.mark.parametrize("q, dq", list(zip(Q_REGULAR, DQ)))
def test_cartesian_dynamics_matches_definition(arm, q, dq):
    """(M_r, C_r, G_r) equal (2.5) evaluated with numpy.linalg.inv."""
    J_inv = np.linalg.inv(jacobian(arm, q))
    M = inertia(arm, q)
    M_r, C_r, G_r = cartesian_dynamics(arm, q, dq)
    np.testing.assert_allclose(M_r, J_inv.T @ M @ J_inv, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(C_r, J_inv.T @ (coriolis(arm, q, dq) - M @ J_inv @ jacobian_dot(arm, q, dq)) @ J_inv, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(G_r, J_inv.T @ gravity_torque(arm, q), rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("arm", ARMS.values(), ids=ARMS.keys())
@pytest.mark.parametrize("q, dq", list(zip(Q_REGULAR, DQ)))
def test_cartesian_inertia_spd_and_normal_axis_passivity(arm, q, dq):
    """M_r is SPD and n^T (dM_r/dt - 2 C_r) n = 0 for n = [1, 0], the property (3.10) uses in force.py."""
    M_r, C_r, _ = cartesian_dynamics(arm, q, dq)
    np.testing.assert_allclose(M_r, M_r.T, rtol=1e-12, atol=1e-12)
    assert np.linalg.eigvalsh(M_r).min() > 0.0
    dM_r = central_difference(lambda x: cartesian_dynamics(arm, x, dq)[0], q, dq)
    N_r = dM_r - 2.0 * C_r
    scale = 1.0 + np.abs(dM_r).max()  # M_r grows like 1 / sin^2 q2; FD error scales with it
    n = np.array([1.0, 0.0])
    assert n @ N_r @ n == pytest.approx(0.0, abs=1e-6 * scale)
    np.testing.assert_allclose(N_r + N_r.T, 0.0, atol=1e-6 * scale)  # the full matrix is skew too


def _rows(fn, *arrays):
    return np.stack([fn(*(a[i] for a in arrays)) for i in range(len(arrays[0]))])


@pytest.mark.parametrize("arm", ARMS.values(), ids=ARMS.keys())
def test_batched_inputs_equal_loop_over_rows(arm):
    """Every arm function on (N, 2) inputs returns the stack of its results on each row."""
    q, dq = Q_REGULAR, DQ[: len(Q_REGULAR)]
    for fn in (inertia, gravity_torque, forward_kinematics, jacobian):
        batched = fn(arm, q)
        assert batched.shape[0] == len(q)
        np.testing.assert_allclose(batched, _rows(lambda x: fn(arm, x), q), rtol=1e-14, atol=1e-14)
    for fn in (coriolis, jacobian_dot):
        np.testing.assert_allclose(fn(arm, q, dq), _rows(lambda x, v: fn(arm, x, v), q, dq), rtol=1e-14, atol=1e-14)
    for i, batched in enumerate(cartesian_dynamics(arm, q, dq)):
        looped = _rows(lambda x, v: cartesian_dynamics(arm, x, v)[i], q, dq)
        np.testing.assert_allclose(batched, looped, rtol=1e-12, atol=1e-12)
    r = reachable_targets(arm, N_SAMPLES, np.random.default_rng(SEED))
    for elbow in ("up", "down"):
        looped = _rows(lambda x: inverse_kinematics(arm, x, elbow), r)
        np.testing.assert_allclose(inverse_kinematics(arm, r, elbow), looped, rtol=1e-14, atol=1e-14)


def test_batched_linear_algebra_helpers():
    """solve2 and inv2 on (N, 2, 2) agree with numpy.linalg row by row."""
    A = jacobian(ArmParams(), Q_REGULAR)
    b = DQ[: len(A)]
    np.testing.assert_allclose(solve2(A, b), np.linalg.solve(A, b[..., None])[..., 0], rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(inv2(A), np.linalg.inv(A), rtol=1e-10, atol=1e-12)


# Component forms: the scalar functions the step functions run on, with SCALAR (floats) or
# VECTOR (arrays over a batch of runs).

COMPONENT_RTOL = 1e-12  # same formulas in another order, or math.* against numpy: a few ulp


@pytest.mark.parametrize("arm", ARMS.values(), ids=ARMS.keys())
@pytest.mark.parametrize("q", Q_ANY)
def test_component_forms_equal_matrix_forms(arm, q):
    """trig, tool, kinematics, inertia_terms, coriolis_h and gravity_terms on floats give the entries of
    sin/cos, FK, J (checked against finite differences above), M, C and g."""
    q1, q2 = float(q[0]), float(q[1])
    s1, c1, s12, c12, s2, c2 = trig(q1, q2)
    np.testing.assert_allclose(
        [s1, c1, s12, c12, s2, c2],
        [np.sin(q1), np.cos(q1), np.sin(q1 + q2), np.cos(q1 + q2), np.sin(q2), np.cos(q2)],
        rtol=0.0, atol=1e-15,
    )
    r, J = forward_kinematics(arm, q), jacobian(arm, q)
    for out in (tool(arm, s1, c1, s12, c12), kinematics(arm, q1, q2)):
        np.testing.assert_allclose(out[:2], r, rtol=0.0, atol=1e-15)
        np.testing.assert_allclose(np.reshape(out[2:], (2, 2)), J, rtol=0.0, atol=1e-15)
    M = inertia(arm, q)
    m11, m12, m22 = inertia_terms(arm, c2)
    np.testing.assert_allclose([[m11, m12], [m12, m22]], M, rtol=1e-15, atol=1e-15)
    h = coriolis_h(arm, s2)
    dq = np.array([0.7, -1.3])
    np.testing.assert_allclose(coriolis(arm, q, dq), [[-h * dq[1], -h * dq.sum()], [h * dq[0], 0.0]], rtol=1e-15, atol=1e-15)
    np.testing.assert_allclose(gravity_terms(arm, c1, c12), gravity_torque(arm, q), rtol=1e-15, atol=1e-14)


@pytest.mark.parametrize("arm", ARMS.values(), ids=ARMS.keys())
@pytest.mark.parametrize("q, dq", list(zip(Q_REGULAR, DQ)))
def test_normal_rows_are_the_normal_rows_of_2_5(arm, q, dq):
    """normal_rows gives n^T M_r, n^T C_r, n^T G_r (n = [1, 0]) of (2.5) evaluated with numpy.linalg.inv, J and J^-1 n."""
    J = jacobian(arm, q)
    J_inv = np.linalg.inv(J)
    M = inertia(arm, q)
    M_r = J_inv.T @ M @ J_inv
    C_r = J_inv.T @ (coriolis(arm, q, dq) - M @ J_inv @ jacobian_dot(arm, q, dq)) @ J_inv
    G_r = J_inv.T @ gravity_torque(arm, q)
    mr0, mr1, cr0, cr1, g_r, J_rows, u = normal_rows(arm, *q.tolist(), *dq.tolist())
    np.testing.assert_allclose([mr0, mr1], M_r[0], rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose([cr0, cr1], C_r[0], rtol=1e-10, atol=1e-12)
    assert g_r == pytest.approx(G_r[0], rel=1e-10, abs=1e-12)
    np.testing.assert_allclose(np.reshape(J_rows, (2, 2)), J, rtol=0.0, atol=1e-15)
    np.testing.assert_allclose(u, J_inv[:, 0], rtol=1e-12)
    assert mr0 > 0.0  # n^T M_r n, the normal axis' inertia


def _flat(values):
    """Nested tuples of floats or arrays as one flat list."""
    out = []
    for v in values:
        out.extend(_flat(v) if isinstance(v, tuple) else [v])
    return out


@pytest.mark.parametrize("arm", ARMS.values(), ids=ARMS.keys())
def test_vector_ops_on_a_batch_equal_scalar_ops_per_lane(arm):
    """With VECTOR on arrays over lanes, each component function returns, lane by lane, what it returns on floats."""
    q, dq = Q_REGULAR, DQ[: len(Q_REGULAR)]
    cases = [
        (trig, (q[:, 0], q[:, 1])),
        (lambda *a, ops: kinematics(arm, *a, ops), (q[:, 0], q[:, 1])),
        (lambda *a, ops: normal_rows(arm, *a, ops), (q[:, 0], q[:, 1], dq[:, 0], dq[:, 1])),
        (lambda *a, ops: ik(arm, *a, -1.0, ops), tuple(reachable_targets(arm, len(q), np.random.default_rng(SEED)).T)),
        (lambda *a, ops: ik(arm, *a, 1.0, ops), tuple(reachable_targets(arm, len(q), np.random.default_rng(SEED)).T)),
        (lambda *a, ops: ik_jacobian(arm, *a, -1.0, ops), tuple(reachable_targets(arm, len(q), np.random.default_rng(SEED)).T)),
        (lambda *a, ops: ik_jacobian(arm, *a, 1.0, ops), tuple(reachable_targets(arm, len(q), np.random.default_rng(SEED)).T)),
    ]
    for fn, args in cases:
        batched = np.array(_flat(fn(*args, ops=VECTOR)))
        assert batched.shape[1] == len(q)
        looped = np.array([_flat(fn(*(float(a[i]) for a in args), ops=SCALAR)) for i in range(len(q))]).T
        for b, l in zip(batched, looped):  # one output at a time; atol for entries that cancel to ~0
            np.testing.assert_allclose(b, l, rtol=COMPONENT_RTOL, atol=COMPONENT_RTOL * np.abs(l).max())


@pytest.mark.parametrize("arm", ARMS.values(), ids=ARMS.keys())
@pytest.mark.parametrize("elbow", ["up", "down"])
def test_component_ik_equals_inverse_kinematics(arm, elbow):
    """ik(p, x, y, elbow_sign(elbow)) on floats is inverse_kinematics(p, r, elbow), and FK of it is r."""
    for r in reachable_targets(arm, N_SAMPLES, np.random.default_rng(SEED + 1)):
        q1, q2 = ik(arm, float(r[0]), float(r[1]), elbow_sign(elbow))
        assert isinstance(q1, float) and isinstance(q2, float)
        np.testing.assert_allclose([q1, q2], inverse_kinematics(arm, r, elbow), rtol=0.0, atol=1e-14)
        np.testing.assert_allclose(kinematics(arm, q1, q2)[:2], r, atol=IK_ATOL)


@pytest.mark.parametrize("arm", ARMS.values(), ids=ARMS.keys())
@pytest.mark.parametrize("elbow", ["up", "down"])
def test_ik_jacobian_is_ik_and_the_jacobian_at_its_joints(arm, elbow):
    """ik_jacobian's joints are ik's, and its Jacobian, found from the point by algebra, is kinematics' at those joints."""
    for r in reachable_targets(arm, N_SAMPLES, np.random.default_rng(SEED + 2)):
        x, y = float(r[0]), float(r[1])
        q1, q2, *J = ik_jacobian(arm, x, y, elbow_sign(elbow))
        assert (q1, q2) == ik(arm, x, y, elbow_sign(elbow))
        np.testing.assert_allclose(J, kinematics(arm, q1, q2)[2:], rtol=0.0, atol=1e-14 * (arm.l1 + arm.l2))


def test_elbow_sign():
    """elbow 'up' is q2 <= 0 (sign -1), 'down' q2 >= 0 (sign +1); anything else is refused."""
    assert elbow_sign("up") == -1.0 and elbow_sign("down") == 1.0
    with pytest.raises(ValueError, match="elbow"):
        elbow_sign("sideways")


@pytest.mark.parametrize("r", [(1.81, 0.0), (0.0, -2.5), (0.1, 0.0), (0.0, 0.0)], ids=["just_beyond", "far_down", "inside_inner", "base"])
def test_component_ik_out_of_reach_raises_on_floats_and_is_nan_in_a_batch(r):
    """On floats ik raises like inverse_kinematics; in a batch only the unreachable lane turns NaN."""
    arm = ArmParams()
    with pytest.raises(ValueError, match="reach"):
        ik(arm, *r, -1.0)
    x, y = np.array([1.5, r[0], 1.2]), np.array([0.0, r[1], 0.4])
    with np.errstate(invalid="ignore"):
        q1, q2 = ik(arm, x, y, -1.0, VECTOR)
    assert np.isnan(q1[1]) and np.isnan(q2[1])
    for lane in (0, 2):
        assert (q1[lane], q2[lane]) == pytest.approx(ik(arm, float(x[lane]), float(y[lane]), -1.0), abs=1e-14)


CLAMP_MARGIN = 1e-3  # m, clamp_to_reach's default


@pytest.mark.parametrize("arm", ARMS.values(), ids=ARMS.keys())
def test_clamp_to_reach_moves_only_points_outside_the_annulus_radially(arm):
    """Inside |l1 - l2| + margin <= |r| <= l1 + l2 - margin a point is returned as it is; outside it moves
    along its own direction onto the nearer boundary; the base goes to (lo, 0). SCALAR and VECTOR agree."""
    lo, hi = abs(arm.l1 - arm.l2) + CLAMP_MARGIN, arm.l1 + arm.l2 - CLAMP_MARGIN
    rng = np.random.default_rng(SEED + 2)
    radius = np.concatenate([rng.uniform(0.0, 1.2 * (arm.l1 + arm.l2), 40), [lo, hi, 0.5 * lo, 2.0 * hi]])
    angle = rng.uniform(-np.pi, np.pi, radius.size)
    x, y = radius * np.cos(angle), radius * np.sin(angle)
    assert (radius < lo).any() and (radius > hi).any() and ((radius > lo) & (radius < hi)).any()
    cx, cy = clamp_to_reach(arm, x, y, VECTOR)
    for i in range(radius.size):
        sx, sy = clamp_to_reach(arm, float(x[i]), float(y[i]))
        assert (sx, sy) == pytest.approx((cx[i], cy[i]), rel=1e-15, abs=1e-15)
        r_in = float(np.hypot(x[i], y[i]))
        if lo <= r_in <= hi:
            assert (sx, sy) == (x[i], y[i])  # untouched, bit for bit
        else:
            assert np.hypot(sx, sy) == pytest.approx(lo if r_in < lo else hi, rel=1e-14)
            assert sx * y[i] - sy * x[i] == pytest.approx(0.0, abs=1e-14)  # same direction...
            assert sx * x[i] + sy * y[i] > 0.0  # ...not the opposite one
    assert clamp_to_reach(arm, 0.0, 0.0) == (lo, 0.0)
    bx, by = clamp_to_reach(arm, np.zeros(2), np.zeros(2), VECTOR)
    np.testing.assert_array_equal(bx, [lo, lo])
    np.testing.assert_array_equal(by, [0.0, 0.0])
    assert clamp_to_reach(arm, 5.0, 0.0, margin=0.1) == pytest.approx((arm.l1 + arm.l2 - 0.1, 0.0), abs=1e-15)
