"""Force loop along the wall normal: the paper's RBFLN-HJI law (3.7) and the force-PD baseline.

Reduction to the normal axis. The wall constrains x only, so G_e = k_e is a scalar and the
force loop of (2.4)-(3.7) lives on n = [1, 0]: m_r = n^T M_r n, c_r = n^T C_r n, g_r = n^T G_r,
with M_r, C_r, G_r of (2.5) from the controller's nominal model. n^T (dM_r/dt - 2 C_r) n = 0
because the matrix is skew-symmetric, so the Lyapunov argument (3.10) holds on the axis. The
coupling to the position-controlled axis (n^T M_r t ddy, n^T C_r t dy) is part of the
uncertainty omega_r that the network approximates. The command is tau_f = J^T [U, 0].

Sign. With the force on the robot written -J^T f (see sim_node.plant), (2.7) becomes

    (m_r / k_e) dde_f + (c_r / k_e) de_f + e_f + Delta = U + omega_r,
    Delta = (m_r / k_e) ddf_d + (c_r / k_e) df_d + g_r + f_d,

i.e. +e_f and +f_d where the paper prints -e_f and -f_d. With x1 = e_f, x2 = de_f + alpha e_f
(2.8), the terms of (3.10)-(3.11) that U must cancel are x2 / k_e ((k_e - 1) x1 + ...), so

    U = -(k_e - 1) x1 + Delta - P_f W_f - X V_f - omega - (1 / (2 gamma^2) + theta) x2 / k_e    (3.7)

with omega = (m_r / k_e) alpha de_f + (c_r / k_e) alpha e_f. The paper's -(G_e + I) x1 is the
same term under its sign of f; the HJI bound (3.16) and the L2 gain < gamma are unchanged.
de_f is taken from the paper's own relation dr = G_e^-1 (de_f + df_d): de_f = k_e dx - df_d.

Learning laws for the network (3.6):
- paper:    dW = -eta W, dV = -lambda V. As printed it has no error term: the weights only
            decay, and the network's output is whatever RAN puts in when it adds a unit.
- adaptive: dW = Gamma_w phi s - eta W, dV = Gamma_v [1, X] s - lambda V, s = x2 / k_e.
            Derivation: write omega_r = phi^T W* + X^T V* + eps_f and W~ = W* - W. Add
            (1 / (2 Gamma_w)) |W~|^2 + (1 / (2 Gamma_v)) |V~|^2 to (3.9) in place of the paper's
            (1/2)|W|^2 + (1/2)|V|^2. Under (3.7), dV/dt then contains s (phi^T W~ + X^T V~),
            which the law's first terms cancel, and (eta / Gamma_w) W~^T W + (lambda /
            Gamma_v) V~^T V <= -(eta / 2 Gamma_w)|W~|^2 + (eta / 2 Gamma_w)|W*|^2 + (same for V),
            the sigma-modification terms that keep the weights bounded. The rest of the proof,
            (3.12)-(3.16) with eps_f as the disturbance, is the paper's, so the L2 gain from
            eps_f to z = 2 c x1 stays below gamma up to the bounded sigma-modification residual.

The network's error (the paper does not say which; README "Network"): omega_r over the last
period from the normal row of (2.4), with the tool acceleration by backward difference, minus
the network's last prediction. The force in that row is the normal force of the joint torque
the plant applied over the period, u . tau = (J^-T tau)_x with u = J^-1 n at the last call's
q, tau being the effort of the joint state. The position loop's torque J^T S_p F has no normal
part, so with the loop's own torque applied this is its last U; a torque that never reached
the plant (the first ones of a controller restarted mid-run, which the mixer had declared
silent; a command that came late in real time; the watchdog's safe torque; the part of a
command clipped at the torque limit) is not learnt as disturbance. With the last U in its
place, a restarted controller whose first 3-10 torques went unheard was more than 0.3 N off f_d
(up to 2.7 N) or beyond 1.77 m 2 s later in 26 of 162 offline restarts, 17 of them with 39-40
units (README "Known limits"; test_engine). A joint state without effort leaves the last U in
its place.

Force PD baseline (paper, Section 4: P = 57, D = 1.3) with the same feedforward of f_d:
    U = f_d - P e_f - D de_f

Contact transition (`contact_transition: guarded`, for the unilateral wall): until the
measured normal force exceeds contact_threshold, the loop commands U = m_r k_approach
(v_approach - dx) + g_r instead, a bounded-speed approach, and the network neither learns nor grows,
so nothing winds up before contact. After contact, an impact (|e_f| above learning_max_error)
likewise pauses learning and growth; the robust term has no state to wind up. An optional
first-order low-pass filter (wrench_cutoff_hz) smooths the measured normal force.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import math

from hybrid_force_control.arm import ArmParams, kinematics, normal_rows, tool
from hybrid_force_control.lanes import SCALAR, Ops
from hybrid_force_control.params import ConfigError, param
from hybrid_force_control.rbfln import RanParams, Rbfln


@dataclass(frozen=True)
class ForceConfig:
    """Force-loop law, its gains and its task."""

    joint_names: tuple = param(("joint1", "joint2"), "names of the two joints, base first", read_only=True)
    controller: str = param("rbfln_hji", "force law: pd (baseline) or rbfln_hji (3.7)", choices=("pd", "rbfln_hji"), read_only=True)
    learning_law: str = param("paper", "paper: (3.6) as printed; adaptive: error-driven with sigma-modification", choices=("paper", "adaptive"), read_only=True)
    f_d: float = param(5.0, "desired contact force (paper, Section 4), N", 0.0, 1e4)
    wall_stiffness: float = param(75.0, "nominal environment stiffness k_e = G_e, N/m", 1.0, 1e7)
    pd_p: float = param(57.0, "force PD proportional gain P (paper, Section 4)", 0.0, 1e6)
    pd_d: float = param(1.3, "force PD derivative gain D (paper, Section 4), s", 0.0, 1e6)
    alpha: float = param(18.1, "alpha in x2 = de_f + alpha e_f (paper, Section 4), 1/s", 1e-9, 1e6)
    beta: float = param(0.1, "beta of (3.8) (paper, Section 4)", 1e-9, 1e6)
    theta: float = param(0.1, "theta of (3.7) (paper, Section 4)", 1e-9, 1e6)
    gamma: float = param(0.05, "L2-gain bound gamma of (3.7) (paper, Section 4)", 1e-6, 1e6)
    c: float = param(3.0, "c in z = 2 c x1, with alpha - 2 c^2 = beta (3.8) (paper, Section 4)", 0.0, 1e6)
    eta_w: float = param(0.1, "eta of (3.6), decay of the hidden weights W (paper, Section 4), 1/s", 0.0, 1e6)
    lambda_v: float = param(0.05, "lambda of (3.6), decay of the direct weights V (paper, Section 4), 1/s", 0.0, 1e6)
    gain_w: float = param(50.0, "adaptive law only: Gamma_w, learning rate of W", 0.0, 1e9)
    gain_v: float = param(5.0, "adaptive law only: Gamma_v, learning rate of V", 0.0, 1e9)
    contact_transition: str = param("none", "none: force law at all times; guarded: bounded-speed approach until contact", choices=("none", "guarded"), read_only=True)
    contact_threshold: float = param(0.5, "guarded only: normal force that counts as contact, N", 0.0, 1e4)
    approach_speed: float = param(0.05, "guarded only: approach speed towards the wall, m/s", 0.0, 10.0)
    approach_gain: float = param(20.0, "guarded only: velocity-loop bandwidth of the approach, 1/s", 0.0, 1e5)
    learning_max_error: float = param(50.0, "above this |e_f| (an impact) the network neither learns nor grows, N", 0.0, 1e9)
    wrench_cutoff_hz: float = param(0.0, "first-order low-pass filter on the measured normal force; 0 turns it off, Hz", 0.0, 1e6)

    def __post_init__(self) -> None:
        if self.controller == "rbfln_hji" and abs(self.alpha - 2.0 * self.c**2 - self.beta) > 1e-9 * max(1.0, self.alpha):
            raise ConfigError(
                f"(3.8) needs alpha - 2 c^2 = beta: {self.alpha} - 2*{self.c}^2 = "
                f"{self.alpha - 2.0 * self.c**2:.6g}, not beta = {self.beta}"
            )


class ForceState(NamedTuple):
    """Internal signals of one force-loop step, for plots and the state topic."""

    e_f: float  # N
    de_f: float  # N/s
    x2: float  # N/s
    nn_output: float  # N
    n_units: int
    in_contact: bool
    U: float  # N, commanded normal force


class ForceController:
    """The force loop of the module docstring. Holds the network; step(), that is torque() then
    adapt(), advances it by dt.

    step() runs on floats, or with ops = VECTOR and a batch network (hybrid_force_control.batch)
    on arrays over a batch of runs; the state-dependent branches are `where`s and lane masks.
    """

    def __init__(self, config: ForceConfig, arm: ArmParams, ran: RanParams, ops: Ops = SCALAR, net=None) -> None:
        self.ops = ops
        self.net = Rbfln(ran) if net is None else net
        self.reconfigure(config, arm, ran)
        self.t_prev: float | None = None  # s; the learning step is the time since the last call
        self.dr_prev = (0.0, 0.0)  # m/s, tool velocity at the last call
        self.U_prev = 0.0  # N, normal force commanded at the last call
        self.nn_prev = 0.0  # N, network output at the last call
        self.u_prev = None  # J^-1 n at the last call's q: u . tau is the normal force of a joint torque tau
        self.f_filtered = None  # N, the (filtered) normal force of the last call
        self.pending = None  # what adapt() needs of the last torque() call, for the network
        self.signals = None  # (e_f, de_f, x2, nn, in_contact, U) of the last torque() call

    def reconfigure(self, config: ForceConfig, arm: ArmParams, ran: RanParams) -> None:
        """Take new parameters between two steps; the network keeps what it has learnt."""
        if ran.max_units != self.net.ran.max_units:
            raise ValueError("max_units cannot change while the network runs")
        self.config = config
        self.arm = arm
        self.net.configure(ran)
        self.robust_gain = 1.0 / (2.0 * config.gamma**2) + config.theta  # (3.7)
        self.pd = config.controller == "pd"
        self.guarded = config.contact_transition == "guarded"
        adaptive = config.learning_law == "adaptive"
        self.gain_w = config.gain_w if adaptive else 0.0
        self.gain_v = config.gain_v if adaptive else 0.0

    def step(self, t: float, q: tuple, dq: tuple, f: tuple, tau: tuple | None = None, sines: tuple | None = None) -> tuple[tuple, ForceState]:
        """torque(), then adapt(): tau_f and the loop's signals for one period (arguments as torque())."""
        return self.torque(t, q, dq, f, tau, sines), self.adapt()

    def torque(self, t: float, q: tuple, dq: tuple, f: tuple, tau: tuple | None = None, sines: tuple | None = None) -> tuple:
        """tau_f = (tau1, tau2), N m, for time t (s), q = (q1, q2), rad, dq, rad/s, the measured
        wrench on the wall f = (f_x, f_y), N, and the joint torque the plant applied over the
        last period, tau, N m (the effort of /joint_states; None where the state carries none,
        and the network's error then takes this loop's last U as applied); sines, if given, is
        (sin q1, cos q1, sin(q1 + q2), cos(q1 + q2)), already computed (Measurement.sines).

        adapt() must follow before the next call: it runs the network's learning, growth and
        pruning for this period, which do not change this period's torque, so that a node can
        publish the torque first."""
        c, ops, net = self.config, self.ops, self.net
        k_e = c.wall_stiffness
        dt = 0.0 if self.t_prev is None else max(t - self.t_prev, 0.0)
        self.t_prev = t
        (q1, q2), (v1, v2) = q, dq
        pd, guarded = self.pd, self.guarded
        if pd and not guarded:  # the law needs J only, not the normal rows of (2.5)
            _, _, j00, j01, j10, j11 = kinematics(self.arm, q1, q2, ops) if sines is None else tool(self.arm, *sines)
        else:
            mr0, mr1, cr0, cr1, g_r, (j00, j01, j10, j11), u = normal_rows(self.arm, q1, q2, v1, v2, ops, sines)
        dx, dy = j00 * v1 + j01 * v2, j10 * v1 + j11 * v2
        f_n = f[0]
        if c.wrench_cutoff_hz > 0.0 and self.f_filtered is not None:
            f_n = self.f_filtered + dt / (dt + 1.0 / (2.0 * math.pi * c.wrench_cutoff_hz)) * (f_n - self.f_filtered)
        self.f_filtered = f_n
        e_f = f_n - c.f_d  # (2.6); f_d is constant, so df_d = ddf_d = 0
        de_f = k_e * dx
        x2 = de_f + c.alpha * e_f  # (2.8)
        in_contact = f_n > c.contact_threshold if guarded else True
        nn = 0.0 * e_f
        if pd:
            U = c.f_d - c.pd_p * e_f - c.pd_d * de_f
            self.pending = None
        else:
            X = (q1, q2, v1, v2)
            phi, nearest = net.features(X)
            nn = net.output(phi, X)
            delta = g_r + c.f_d  # Delta of (2.7) with constant f_d
            omega = (mr0 / k_e) * c.alpha * de_f + (cr0 / k_e) * c.alpha * e_f
            U = -(k_e - 1.0) * e_f + delta - nn - omega - self.robust_gain * x2 / k_e  # (3.7)
            learning = in_contact & (ops.abs(e_f) <= c.learning_max_error)  # no wind-up on an impact
            error = None
            if dt > 0.0:
                # The network's error (module docstring), with the normal force that was applied.
                applied = self.U_prev if tau is None else self.u_prev[0] * tau[0] + self.u_prev[1] * tau[1]
                omega_r = mr0 * (dx - self.dr_prev[0]) / dt + mr1 * (dy - self.dr_prev[1]) / dt + cr0 * dx + cr1 * dy + g_r + f_n - applied
                error = omega_r - self.nn_prev
            self.u_prev = u
            self.pending = (phi, X, x2 / k_e, dt, learning, nearest, error, t, in_contact)
            if guarded:  # in contact at all times otherwise
                nn = ops.where(in_contact, nn, 0.0)
        if guarded:
            U = ops.where(in_contact, U, mr0 * c.approach_gain * (c.approach_speed - dx) + g_r)  # bounded-speed approach
        self.dr_prev, self.U_prev, self.nn_prev = (dx, dy), U, nn
        self.signals = (e_f, de_f, x2, nn, in_contact, U)
        return j00 * U, j01 * U

    def adapt(self) -> ForceState:
        """The network's learning (3.6), growth and pruning for the period of the last torque(),
        and the loop's signals of that period (n_units after them)."""
        if self.pending is not None:
            phi, X, s, dt, learning, nearest, error, t, in_contact = self.pending
            net, c = self.net, self.config
            net.learn(phi, X, s, self.gain_w, self.gain_v, c.eta_w, c.lambda_v, dt, learning)  # (3.6)
            if error is not None:
                net.grow(X, nearest, error, t, learning)
            net.prune(phi, in_contact)
            self.pending = None
        e_f, de_f, x2, nn, in_contact, U = self.signals
        return ForceState(e_f, de_f, x2, nn, self.net.n_units, in_contact, U)
