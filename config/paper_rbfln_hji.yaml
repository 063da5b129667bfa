# The paper's experiment (Section 4) with the RBFLN-HJI force loop (3.7) and the learning law (3.6)
# as printed. "paper" marks values from Section 4; every other value is this project's choice,
# explained in README.md, "Where the paper is silent". Run: hfc run config/paper_rbfln_hji.yaml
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
    contact_model: linear    # (2.6) taken literally
    wall_damping: 0.0
    wall_friction: 0.0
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
    controller: rbfln_hji
    learning_law: paper      # (3.6): dW = -eta W, dV = -lambda V
    alpha: 18.1              # paper
    beta: 0.1                # paper
    theta: 0.1               # paper
    gamma: 0.05              # paper
    c: 3.0                   # paper; alpha - 2 c^2 = beta (3.8)
    eta_w: 0.1               # paper
    lambda_v: 0.05           # paper
    contact_transition: none
    # Nominal model: Liu (2013), without the payload.
    m1: 1.0
    m2: 1.5
    l1: 1.0
    l2: 0.8
    gravity: 0.0
    # RAN structure (Platt 1991) and MRAN pruning, README "Network".
    max_units: 40
    delta_max: 0.5
    delta_min: 0.1
    delta_tau: 2.0
    e_min: 0.2
    kappa: 0.87
    prune_threshold: 0.01
    prune_window: 500
    input_scale: [3.0, 3.0, 3.0, 3.0]
