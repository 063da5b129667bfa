sim_node:
  ros__parameters:
    clock_period: 0.01
    command_timeout: 0.005
    contact_model: linear
    coulomb_velocity: 0.01
    disturbance_amplitude: [0.5, 0.5]
    disturbance_frequency: 0.5
    dt: 0.001
    duration: 10.0
    elbow: up
    friction_velocity: 0.01
    gravity: 0.0
    joint_coulomb: [0.3, 0.3]
    joint_names: [joint1, joint2]
    joint_viscous: [0.5, 0.5]
    l1: 1.0
    l2: 0.8
    m1: 1.0
    m2: 1.8
    start_x: 1.5
    start_y: 0.0
    substeps: 1
    use_sim_time: true
    wall_damping: 0.0
    wall_friction: 0.0
    wall_stiffness: 75.0
    wall_x: 1.6
position_controller:
  ros__parameters:
    elbow: up
    f_d: 5.0
    joint_names: [joint1, joint2]
    kp: [2500.0, 2500.0]
    kv: [150.0, 150.0]
    l1: 1.0
    l2: 0.8
    selection: true
    use_sim_time: true
    wall_stiffness: 75.0
    wall_x: 1.6
    y_d0: 0.5
    y_d_rate: 0.007
force_controller:
  ros__parameters:
    alpha: 18.1
    beta: 0.1
    c: 3.0
    contact_transition: none
    controller: rbfln_hji
    delta_max: 0.5
    delta_min: 0.1
    delta_tau: 2.0
    e_min: 0.2
    eta_w: 0.1
    f_d: 5.0
    gamma: 0.05
    gravity: 0.0
    input_scale: [3.0, 3.0, 3.0, 3.0]
    joint_names: [joint1, joint2]
    kappa: 0.87
    l1: 1.0
    l2: 0.8
    lambda_v: 0.05
    learning_law: paper
    m1: 1.0
    m2: 1.5
    max_units: 40
    prune_threshold: 0.01
    prune_window: 500
    theta: 0.1
    use_sim_time: true
    wall_stiffness: 75.0
torque_mixer:
  ros__parameters:
    joint_names: [joint1, joint2]
    use_sim_time: true
mcap_recorder:
  ros__parameters: {use_sim_time: true}
bag_player:
  ros__parameters: {use_sim_time: true}
