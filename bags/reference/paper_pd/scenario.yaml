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
    contact_transition: none
    controller: pd
    f_d: 5.0
    gravity: 0.0
    joint_names: [joint1, joint2]
    l1: 1.0
    l2: 0.8
    m1: 1.0
    m2: 1.5
    pd_d: 1.3
    pd_p: 57.0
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
