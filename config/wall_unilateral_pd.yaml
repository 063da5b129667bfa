# The paper's experiment (Section 4) against a real wall: one-sided spring-damper with friction
# instead of (2.6) taken literally, reached by a guarded approach; its baseline, a force PD (P = 57, D = 1.3).
# "paper" marks values from Section 4; every other value is this project's choice, explained in
# README.md, "Where the paper is silent". Run: hfc run config/wall_unilateral_pd.yaml
/**:
  ros__parameters:
    use_sim_time: true
    joint_names: [joint1, joint2]
    f_d: 5.0                 # N, paper
    wall_x: 1.6              # m, paper
    wall_stiffness: 75.0     # N/m, README "Stiffness"; the sim's true value and the controllers' nominal one

sim_node:
  ros__parameters:
    dt: 0.001                # s, README "Integrator"
    substeps: 1
    duration: 10.0           # s, paper: t in [0, 10]
    start_x: 1.5             # m, paper: r0 = [1.5, 0], at rest
    start_y: 0.0
    elbow: up
    clock_period: 0.01       # s, /clock at 100 Hz of sim time, README "Sim time"
    command_timeout: 0.005   # s, real time: 5 periods, README "Real-time mode" (at least 2 dt for another dt)
    # True arm: Liu (2013) link masses and lengths, with an unmodelled 0.3 kg payload on link 2.
    m1: 1.0
    m2: 1.8
    l1: 1.0
    l2: 0.8
    gravity: 0.0             # paper: horizontal plane
    contact_model: unilateral  # a real wall: no force off it
    wall_damping: 2.0        # N s/m
    wall_friction: 0.1       # tangential Coulomb friction on the wall
    friction_velocity: 0.01
    # omega(q, dq, t) of (2.1): joint friction plus a bounded time-varying torque.
    joint_viscous: [0.5, 0.5]          # N m s/rad
    joint_coulomb: [0.3, 0.3]          # N m
    coulomb_velocity: 0.01             # rad/s
    disturbance_amplitude: [0.5, 0.5]  # N m
    disturbance_frequency: 0.5         # Hz

position_controller:
  ros__parameters:
    kp: [2500.0, 2500.0]     # N m/rad, README "Position gains"
    kv: [150.0, 150.0]       # N m s/rad
    y_d0: 0.5                # m, paper: y_d = 0.007 t + 0.5
    y_d_rate: 0.007          # m/s, paper
    l1: 1.0
    l2: 0.8
    elbow: up
    selection: true          # README "Hybrid split"

force_controller:
  ros__parameters:
    controller: pd
    pd_p: 57.0               # paper
    pd_d: 1.3                # s, paper
    contact_transition: guarded
    contact_threshold: 0.5   # N
    approach_speed: 0.1      # m/s
    approach_gain: 20.0      # 1/s
    # Nominal model (only its kinematics is used by the PD: tau_f = J^T U).
    m1: 1.0
    m2: 1.5
    l1: 1.0
    l2: 0.8
    gravity: 0.0
