"""The force law (3.7), the force-PD baseline, the guarded contact transition, and the position loop (2.2)."""
import numpy as np
import pytest

from hybrid_force_control.arm import ArmParams, cartesian_dynamics, clamp_to_reach, forward_kinematics, inverse_kinematics, jacobian
from hybrid_force_control.force import ForceConfig, ForceController
from hybrid_force_control.params import ConfigError, build
from hybrid_force_control.position import PositionConfig, PositionController
from hybrid_force_control.rbfln import RanParams

G0 = 9.81  # m/s^2
Q = (0.35, -0.9)  # rad; the controllers take and return pairs of floats
DQ = (0.4, -0.7)  # rad/s
F = (6.3, 0.2)  # N, wrench on the wall
U_RTOL = 1e-12

# The paper's gains (Section 4) and a second set that also meets (3.8): 8.5 - 2 * 2^2 = 0.5.
FORCE_CONFIGS = {
    "paper": ForceConfig(),
    "other": ForceConfig(f_d=3.0, wall_stiffness=500.0, alpha=8.5, c=2.0, beta=0.5, theta=0.3, gamma=0.2),
}
# Nominal models: the paper's horizontal plane, and a vertical one so that G_r enters Delta.
NOMINAL_ARMS = {"horizontal": ArmParams(), "vertical": ArmParams(m1=1.2, m2=0.9, gravity=G0)}


def hand_computed_U(cfg: ForceConfig, arm: ArmParams, q, dq, f) -> float:
    """(3.7) as written in force.py's docstring, with an empty network (P_f W_f + X V_f = 0)."""
    k_e = cfg.wall_stiffness
    q, dq = np.array(q), np.array(dq)
    M_r, C_r, G_r = cartesian_dynamics(arm, q, dq)
    m_r, c_r, g_r = M_r[0, 0], C_r[0, 0], G_r[0]
    dx = (jacobian(arm, q) @ dq)[0]
    x1 = f[0] - cfg.f_d  # e_f (2.6)
    de_f = k_e * dx  # dr = G_e^-1 (de_f + df_d), df_d = 0
    x2 = de_f + cfg.alpha * x1  # (2.8)
    delta = g_r + cfg.f_d  # m_r/k_e ddf_d + c_r/k_e df_d + g_r + f_d, constant f_d
    omega = (m_r / k_e) * cfg.alpha * de_f + (c_r / k_e) * cfg.alpha * x1
    robust = 1.0 / (2.0 * cfg.gamma**2) + cfg.theta
    return -(k_e - 1.0) * x1 + delta - 0.0 - omega - robust * x2 / k_e


@pytest.mark.parametrize("cfg", FORCE_CONFIGS.values(), ids=FORCE_CONFIGS.keys())
@pytest.mark.parametrize("arm", NOMINAL_ARMS.values(), ids=NOMINAL_ARMS.keys())
def test_hji_law_matches_hand_computation(cfg, arm):
    """On the first call (network empty) U is (3.7) computed by hand, and tau_f = J^T [U, 0]."""
    ctrl = ForceController(cfg, arm, RanParams())
    tau_f, state = ctrl.step(0.0, Q, DQ, F)
    U = hand_computed_U(cfg, arm, Q, DQ, F)
    assert isinstance(tau_f, tuple) and all(isinstance(v, float) for v in tau_f)
    assert state.U == pytest.approx(U, rel=U_RTOL)
    np.testing.assert_allclose(tau_f, jacobian(arm, np.array(Q)).T @ np.array([U, 0.0]), rtol=U_RTOL)
    assert state.e_f == pytest.approx(F[0] - cfg.f_d, rel=1e-15)
    assert state.x2 == pytest.approx(state.de_f + cfg.alpha * state.e_f, rel=1e-15)
    assert state.nn_output == 0.0 and state.n_units == 0 and state.in_contact


def test_hji_law_cancels_gravity_through_delta():
    """Switching on gravity in the nominal model changes U by exactly g_r = n^T J^-T g (Delta of (2.7))."""
    cfg = FORCE_CONFIGS["paper"]
    flat, vertical = ArmParams(), ArmParams(gravity=G0)
    U_flat = ForceController(cfg, flat, RanParams()).step(0.0, Q, DQ, F)[1].U
    U_vert = ForceController(cfg, vertical, RanParams()).step(0.0, Q, DQ, F)[1].U
    g_r = cartesian_dynamics(vertical, np.array(Q), np.array(DQ))[2][0]
    assert g_r != 0.0
    assert U_vert - U_flat == pytest.approx(g_r, rel=1e-10)


@pytest.mark.parametrize("f_x", [0.0, 4.0, 5.0, 9.5])
@pytest.mark.parametrize("t", [0.0, 0.001, 0.002])
def test_force_pd_baseline(f_x, t):
    """The baseline is U = f_d - P e_f - D de_f (paper: P = 57, D = 1.3) and never touches the network."""
    cfg = ForceConfig(controller="pd")
    arm = ArmParams()
    ctrl = ForceController(cfg, arm, RanParams())
    f = (f_x, 0.0)
    for t_prev in (0.0, 0.001, 0.002)[: int(round(t / 0.001))]:
        ctrl.step(t_prev, Q, DQ, f)
    tau_f, state = ctrl.step(t, Q, DQ, f)
    e_f = f_x - cfg.f_d
    J = jacobian(arm, np.array(Q))
    de_f = cfg.wall_stiffness * (J @ np.array(DQ))[0]
    U = cfg.f_d - 57.0 * e_f - 1.3 * de_f
    assert state.U == pytest.approx(U, rel=U_RTOL)
    np.testing.assert_allclose(tau_f, J.T @ np.array([U, 0.0]), rtol=U_RTOL)
    assert ctrl.net.n_units == 0 and ctrl.net.added == 0 and not any(ctrl.net.V)


@pytest.mark.parametrize("alpha, c, beta", [(18.0, 3.0, 0.1), (18.1, 2.9, 0.1), (18.1, 3.0, 0.2), (1.0, 0.0, 2.0)])
def test_force_config_enforces_condition_3_8(alpha, c, beta):
    """The HJI law refuses alpha - 2 c^2 != beta with a ConfigError that cites (3.8)."""
    with pytest.raises(ConfigError, match=r"\(3\.8\)"):
        ForceConfig(alpha=alpha, c=c, beta=beta)
    with pytest.raises(ConfigError, match=r"\(3\.8\)"):
        build(ForceConfig, {"alpha": alpha, "c": c, "beta": beta})
    ForceConfig(controller="pd", alpha=alpha, c=c, beta=beta)  # (3.8) binds only the HJI law


def test_force_config_accepts_paper_gains():
    """The paper's alpha = 18.1, c = 3, beta = 0.1 satisfy (3.8): 18.1 - 18 = 0.1."""
    cfg = ForceConfig()
    assert (cfg.alpha, cfg.c, cfg.beta) == (18.1, 3.0, 0.1)


# A varied state sequence, 1 ms apart, so that the network would see novel inputs and large errors.
_rng = np.random.default_rng(5)
SEQ_Q = np.array(Q) + _rng.uniform(-0.6, 0.6, (40, 2))
SEQ_DQ = _rng.uniform(-2.0, 2.0, (40, 2))
SEQ_DT = 1e-3  # s


def run_sequence(cfg: ForceConfig, f_x: float):
    ctrl = ForceController(cfg, ArmParams(), RanParams())
    states = [ctrl.step(k * SEQ_DT, tuple(q.tolist()), tuple(dq.tolist()), (f_x, 0.0))[1] for k, (q, dq) in enumerate(zip(SEQ_Q, SEQ_DQ))]
    return ctrl, states


@pytest.mark.parametrize("f_x", [0.0, 0.3, 0.5])
def test_guarded_transition_approaches_off_the_wall(f_x):
    """Off the wall (f_x <= contact_threshold) the guarded loop commands U = m_r k_a (v_a - dx) and leaves the network empty."""
    cfg = ForceConfig(contact_transition="guarded", contact_threshold=0.5, approach_speed=0.05, approach_gain=20.0)
    ctrl, states = run_sequence(cfg, f_x)
    arm = ArmParams()
    for q, dq, state in zip(SEQ_Q, SEQ_DQ, states):
        m_r = cartesian_dynamics(arm, q, dq)[0][0, 0]
        dx = (jacobian(arm, q) @ dq)[0]
        assert not state.in_contact
        assert state.U == pytest.approx(m_r * 20.0 * (0.05 - dx), rel=U_RTOL)
        assert state.n_units == 0 and state.nn_output == 0.0
    assert ctrl.net.added == 0 and ctrl.net.W == [] and not any(ctrl.net.V)


def test_guarded_approach_compensates_gravity():
    """In a vertical plane the approach law also carries the nominal g_r, so the tool does not sag before contact."""
    # force.py's module docstring writes the approach law without g_r; the code adds it, which
    # is what a velocity loop on m_r ddx = U - g_r needs. This pins the physically right behaviour.
    arm = ArmParams(gravity=G0)
    cfg = ForceConfig(contact_transition="guarded", contact_threshold=0.5, approach_speed=0.05, approach_gain=20.0)
    _, state = ForceController(cfg, arm, RanParams()).step(0.0, Q, DQ, (0.0, 0.0))
    M_r, _, G_r = cartesian_dynamics(arm, np.array(Q), np.array(DQ))
    dx = (jacobian(arm, np.array(Q)) @ np.array(DQ))[0]
    assert G_r[0] != 0.0
    assert state.U == pytest.approx(M_r[0, 0] * 20.0 * (0.05 - dx) + G_r[0], rel=U_RTOL)


def test_same_sequence_grows_the_network_in_contact():
    """Control for the test above: the same inputs in contact do grow the network, so 'no growth' is the guard's doing."""
    _, states = run_sequence(ForceConfig(contact_transition="none"), 0.3)
    assert states[-1].n_units > 0
    _, states = run_sequence(ForceConfig(contact_transition="guarded", contact_threshold=0.5), 6.0)
    assert all(s.in_contact for s in states) and states[-1].n_units > 0


def test_guarded_transition_uses_hji_law_in_contact():
    """Above the threshold the guarded loop is (3.7) itself."""
    cfg = ForceConfig(contact_transition="guarded", contact_threshold=0.5)
    arm = ArmParams()
    _, state = ForceController(cfg, arm, RanParams()).step(0.0, Q, DQ, F)
    assert state.in_contact
    assert state.U == pytest.approx(hand_computed_U(cfg, arm, Q, DQ, F), rel=U_RTOL)


# Position loop.
POSITION_T = [0.0, 1.0, 5.0, 10.0]  # s, the paper's t in [0, 10]
_prng = np.random.default_rng(9)
_q = _prng.uniform(-np.pi, np.pi, (40, 2))
POSITION_STATES = [(tuple(q.tolist()), tuple(dq.tolist())) for q, dq in zip(_q[np.abs(np.sin(_q[:, 1])) > 0.3][:8], _prng.uniform(-2.0, 2.0, (8, 2)))]


def pd_2_2(cfg: PositionConfig, t: float, q, dq, keep_measured_x: bool = False) -> np.ndarray:
    """(2.2)-(2.3) by hand: q_d = IK(r_d), dq_d = J(q_d)^-1 dr_d.

    r_d = [x_d, y_d(t)], or with keep_measured_x the tool's own x and x rate in place of x_d and 0;
    moved into reach, as the controller does, when it lies beyond l1 + l2.
    """
    arm = ArmParams(l1=cfg.l1, l2=cfg.l2)
    r_d = np.array([cfg.wall_x + cfg.f_d / cfg.wall_stiffness, cfg.y_d0 + cfg.y_d_rate * t])
    dr_d = np.array([0.0, cfg.y_d_rate])
    if keep_measured_x:
        r_d[0] = forward_kinematics(arm, np.asarray(q))[0]
        dr_d[0] = (jacobian(arm, np.asarray(q)) @ np.asarray(dq))[0]
    r_d = np.array(clamp_to_reach(arm, float(r_d[0]), float(r_d[1])))
    q_d = inverse_kinematics(arm, r_d, cfg.elbow)
    dq_d = np.linalg.solve(jacobian(arm, q_d), dr_d)
    return -np.asarray(cfg.kp) * (np.asarray(q) - q_d) - np.asarray(cfg.kv) * (np.asarray(dq) - dq_d)


@pytest.mark.parametrize("t", POSITION_T)
@pytest.mark.parametrize("q, dq", POSITION_STATES)
def test_position_selection_leaves_normal_axis_to_force_loop(t, q, dq):
    """With selection on, J^-T tau_p has no x component; its y component is that of (2.2) towards [x, y_d(t)]."""
    cfg = PositionConfig()
    tau_p = PositionController(cfg).step(t, q, dq)
    assert isinstance(tau_p, tuple) and all(isinstance(v, float) for v in tau_p)
    J = jacobian(ArmParams(l1=cfg.l1, l2=cfg.l2), np.array(q))
    F_p = np.linalg.solve(J.T, tau_p)
    F_pd = np.linalg.solve(J.T, pd_2_2(cfg, t, q, dq, keep_measured_x=True))
    assert abs(F_p[0]) <= 1e-9 * max(1.0, np.abs(F_pd).max())
    assert F_p[1] == pytest.approx(F_pd[1], rel=1e-9)


@pytest.mark.parametrize("t", POSITION_T)
@pytest.mark.parametrize("q, dq", POSITION_STATES)
def test_position_without_selection_is_2_2_literally(t, q, dq):
    """With selection off, tau_p = -K_p (q - q_d) - K_v (dq - dq_d), per joint."""
    cfg = PositionConfig(kp=(2500.0, 1800.0), kv=(150.0, 90.0), selection=False)
    np.testing.assert_allclose(PositionController(cfg).step(t, q, dq), pd_2_2(cfg, t, q, dq), rtol=1e-12, atol=1e-9)


@pytest.mark.parametrize("selection", [True, False])
@pytest.mark.parametrize("q, dq", POSITION_STATES[:3])
def test_position_beyond_the_arms_reach_aims_at_its_nearest_reachable_point(selection, q, dq):
    """y_d(t) runs on without end: at t = 40 and 100 s [x_d, y_d] lies beyond l1 + l2 = 1.8 m. The
    PD aims at the nearest point the arm reaches (1 mm inside), with or without selection,
    instead of failing in the inverse kinematics."""
    cfg = PositionConfig(kp=(2500.0, 1800.0), kv=(150.0, 90.0), selection=selection)
    for t in (40.0, 100.0):
        assert np.hypot(*PositionController(cfg).desired(t)[0]) > cfg.l1 + cfg.l2
        tau_p = PositionController(cfg).step(t, q, dq)
        if not selection:
            np.testing.assert_allclose(tau_p, pd_2_2(cfg, t, q, dq), rtol=1e-12, atol=1e-9)
        else:
            J = jacobian(ArmParams(l1=cfg.l1, l2=cfg.l2), np.array(q))
            F_p, F_pd = np.linalg.solve(J.T, tau_p), np.linalg.solve(J.T, pd_2_2(cfg, t, q, dq, keep_measured_x=True))
            assert F_p[1] == pytest.approx(F_pd[1], rel=1e-9)


@pytest.mark.parametrize("t", POSITION_T)
def test_desired_path_is_the_papers(t):
    """r_d(t) = [wall_x + f_d / k_e, 0.5 + 0.007 t] (k_e = 75 N/m, README) and dr_d = [0, 0.007] (paper, Section 4)."""
    r_d, dr_d = PositionController(PositionConfig()).desired(t)
    assert isinstance(r_d, tuple) and isinstance(dr_d, tuple)
    np.testing.assert_allclose(r_d, [1.6 + 5.0 / 75.0, 0.5 + 0.007 * t], rtol=1e-15)
    assert dr_d == (0.0, 0.007)


def test_position_torque_vanishes_on_the_desired_path():
    """On q_d(t) moving at dq_d(t) the PD exerts no torque, with or without selection."""
    t = 3.0
    for selection in (True, False):
        cfg = PositionConfig(selection=selection)
        ctrl = PositionController(cfg)
        arm = ArmParams(l1=cfg.l1, l2=cfg.l2)
        r_d, dr_d = ctrl.desired(t)
        q_d = inverse_kinematics(arm, np.array(r_d), cfg.elbow)
        dq_d = np.linalg.solve(jacobian(arm, q_d), np.array(dr_d))
        np.testing.assert_allclose(ctrl.step(t, tuple(q_d.tolist()), tuple(dq_d.tolist())), 0.0, atol=1e-9)


def test_position_target_out_of_reach_is_clamped_not_fatal():
    """A state whose target [x, y_d] lies beyond l1 + l2 still gets a finite torque with no x force."""
    cfg = PositionConfig()
    arm = ArmParams(l1=cfg.l1, l2=cfg.l2)
    q = inverse_kinematics(arm, np.array([1.75, -0.3]), "up")  # x = 1.75 with y_d = 0.5: |r_d| > 1.8
    tau_p = PositionController(cfg).step(0.0, tuple(q.tolist()), (0.0, 0.0))
    assert np.all(np.isfinite(tau_p))
    assert np.abs(tau_p).max() > 0.0  # the y error of 0.8 m does push
    assert abs(np.linalg.solve(jacobian(arm, q).T, np.array(tau_p))[0]) < 1e-9 * max(1.0, np.abs(tau_p).max())


def test_wrench_low_pass_filter_is_first_order():
    """With wrench_cutoff_hz, a force step reaches the loop as 1 - (1 - a)^k, a = dt / (dt + 1 / (2 pi fc))."""
    dt, fc = 0.001, 20.0
    cfg = ForceConfig(controller="pd", wrench_cutoff_hz=fc)
    ctrl = ForceController(cfg, ArmParams(), RanParams())
    q, dq = (0.45, -1.05), (0.0, 0.0)
    ctrl.step(0.0, q, dq, (0.0, 0.0))
    a = dt / (dt + 1.0 / (2.0 * np.pi * fc))
    for k in range(1, 6):
        _, fs = ctrl.step(k * dt, q, dq, (10.0, 0.0))
        assert fs.e_f + cfg.f_d == pytest.approx(10.0 * (1.0 - (1.0 - a) ** k), rel=1e-12)


def test_no_network_growth_or_learning_on_an_impact():
    """Above learning_max_error the RBFLN neither grows nor learns; below it, it does."""
    cfg = ForceConfig(learning_law="adaptive", learning_max_error=20.0)
    q, dq = np.array([0.45, -1.05]), (0.5, -0.5)
    for f_x, grows in ((100.0, False), (-5.0, True)):
        ctrl = ForceController(cfg, ArmParams(), RanParams())
        for k in range(5):
            ctrl.step(k * 0.001, tuple((q + 0.1 * k).tolist()), dq, (f_x, 0.0))
        assert (ctrl.net.n_units > 0) == grows
        assert any(v != 0.0 for v in ctrl.net.V) == grows


def test_network_error_is_omega_r_from_the_normal_row_of_2_4():
    """The error RAN grows on is omega_r - y_prev, with omega_r = n^T (M_r ddr + C_r dr + G_r) + f_n - U_prev over
    the last period (ddr by backward difference) for a joint state without effort: a new unit's weight is that
    error, its centre X = [q, dq]."""
    arm = NOMINAL_ARMS["vertical"]  # G_r enters too
    cfg = FORCE_CONFIGS["paper"]
    ctrl = ForceController(cfg, arm, RanParams())
    dt = 1e-3
    q0, dq0, f0 = (0.35, -0.9), (0.4, -0.7), (5.2, 0.0)
    q1, dq1, f1 = (0.3504, -0.9007), (0.45, -0.62), (5.3, 0.1)
    _, s0 = ctrl.step(0.0, q0, dq0, f0)
    assert ctrl.net.n_units == 0  # dt = 0 on the first call: nothing to difference yet
    _, s1 = ctrl.step(dt, q1, dq1, f1)
    assert s0.nn_output == 0.0 and s1.nn_output == 0.0  # empty network, V = 0 under the paper's law
    dr0 = jacobian(arm, np.array(q0)) @ np.array(dq0)
    dr1 = jacobian(arm, np.array(q1)) @ np.array(dq1)
    M_r, C_r, G_r = cartesian_dynamics(arm, np.array(q1), np.array(dq1))
    omega_r = M_r[0] @ ((dr1 - dr0) / dt) + C_r[0] @ dr1 + G_r[0] + f1[0] - s0.U
    assert abs(omega_r) > RanParams().e_min and M_r[0, 1] != 0.0 and C_r[0, 1] != 0.0  # the off-diagonal terms count
    assert ctrl.net.n_units == 1
    assert ctrl.net.W[0] == pytest.approx(omega_r, rel=1e-9)
    assert ctrl.net.centres[0] == (*q1, *dq1)


@pytest.mark.parametrize("applied", ["its own", "none", "its own and a tangential force", "another"])
def test_network_error_takes_the_normal_force_of_the_applied_torque(applied):
    """Given the torque the plant applied over the last period (the joint state's effort), omega_r takes its
    normal force, (J^-T tau)_x at the last call's q, in place of the last U. The loop's own torque J^T [U, 0],
    with or without the position loop's tangential one J^T [0, F_y], gives U back; a torque that never reached
    the plant (a restarted controller's first ones) is not learnt as disturbance."""
    arm, cfg = NOMINAL_ARMS["vertical"], FORCE_CONFIGS["paper"]
    ctrl = ForceController(cfg, arm, RanParams())
    dt = 1e-3
    q0, dq0, f0 = (0.35, -0.9), (0.4, -0.7), (5.2, 0.0)
    q1, dq1, f1 = (0.3504, -0.9007), (0.45, -0.62), (5.3, 0.1)
    tau_f, s0 = ctrl.step(0.0, q0, dq0, f0)
    J0 = jacobian(arm, np.array(q0))
    tau = {"its own": np.array(tau_f), "none": np.zeros(2), "its own and a tangential force": tau_f + J0.T @ [0.0, 40.0],
           "another": np.array([30.0, -12.0])}[applied]
    ctrl.step(dt, q1, dq1, f1, tuple(tau.tolist()))
    f_n = np.linalg.solve(J0.T, tau)[0]
    if applied.startswith("its own"):
        assert f_n == pytest.approx(s0.U, rel=1e-12)
    dr0 = jacobian(arm, np.array(q0)) @ np.array(dq0)
    dr1 = jacobian(arm, np.array(q1)) @ np.array(dq1)
    M_r, C_r, G_r = cartesian_dynamics(arm, np.array(q1), np.array(dq1))
    omega_r = M_r[0] @ ((dr1 - dr0) / dt) + C_r[0] @ dr1 + G_r[0] + f1[0] - f_n
    assert ctrl.net.n_units == 1
    assert ctrl.net.W[0] == pytest.approx(omega_r, rel=1e-9)


def test_network_is_frozen_while_out_of_contact():
    """After contact is lost (guarded), the network neither learns, grows nor prunes: what it learnt in contact
    waits for the next contact, however long the tool is off the wall."""
    window = 5  # steps; a short MRAN window, so that pruning would show within the run
    cfg = ForceConfig(contact_transition="guarded", contact_threshold=0.5, learning_law="adaptive")
    ctrl = ForceController(cfg, ArmParams(), RanParams(prune_window=window))
    k = 0
    for q, dq in zip(SEQ_Q[:20], SEQ_DQ[:20]):  # in contact: the network grows
        ctrl.step(k * SEQ_DT, tuple(q.tolist()), tuple(dq.tolist()), (6.0, 0.0))
        k += 1
    net = ctrl.net
    assert net.n_units >= 2 and any(net.V)
    learnt = (list(net.centres), list(net.W), list(net.V), list(net.idle_steps), net.added, net.pruned)
    for q, dq in zip(SEQ_Q[20:], SEQ_DQ[20:]):  # 4 prune windows off the wall, at inputs far from most units
        _, state = ctrl.step(k * SEQ_DT, tuple(q.tolist()), tuple(dq.tolist()), (0.0, 0.0))
        k += 1
        assert not state.in_contact and state.nn_output == 0.0
    assert len(SEQ_Q) - 20 >= 3 * window
    assert (list(net.centres), list(net.W), list(net.V), list(net.idle_steps), net.added, net.pruned) == learnt


@pytest.mark.parametrize("learning_law", ["paper", "adaptive"])
def test_torque_leaves_the_network_to_adapt(learning_law):
    """torque() computes the period's torque without touching the network; adapt() then learns, grows
    and prunes, so that the node can publish the torque first. The two in turn give step()'s torques,
    signals and network, bit for bit, over a sequence in which the network grows and learns."""
    cfg = ForceConfig(learning_law=learning_law)
    split, whole = (ForceController(cfg, ArmParams(), RanParams(prune_window=5)) for _ in range(2))

    def network(c: ForceController) -> tuple:
        n = c.net
        return list(n.centres), list(n.widths), list(n.W), list(n.V), list(n.idle_steps), n.added, n.pruned

    grew = False
    for k, (q, dq) in enumerate(zip(SEQ_Q, SEQ_DQ)):
        args = (k * SEQ_DT, tuple(q.tolist()), tuple(dq.tolist()), (6.0 + 0.1 * k, 0.0))
        before = network(split)
        tau_f = split.torque(*args)
        assert network(split) == before
        state = split.adapt()
        grew |= network(split)[5] > before[5]
        assert (tau_f, state) == whole.step(*args)
        assert network(split) == network(whole)
    assert grew and split.net.pruned > 0
