# proprio installation config: the second reference robot, a 4-axis palletizer with a
# parallelogram linkage and brushless AC drives behind non-backdrivable gearboxes
# (configs/pallet4.urdf is its spanning tree; tools/make_pallet4_urdf.py says where the
# numbers come from). Simulated on python-can's in-process virtual bus, Zenoh on loopback.
robot:
  name: pallet4
  urdf: pallet4.urdf
  tip_frame: tool0
  closed_chain:
    # q_tree = G · q: the parallelogram keeps the coupler parallel to the upper arm and the
    # crank (driven by j3_drive) parallel to the forearm; a second linkage keeps the flange level
    tree:
      j1_base: {j1_base: 1}
      j2_shoulder: {j2_shoulder: 1}
      j3_elbow: {j3_drive: 1, j2_shoulder: -1}
      j_wrist: {j3_drive: -1}
      j4_flange: {j4_flange: 1}
      j3_drive: {j3_drive: 1}
      j_coupler: {j2_shoulder: 1, j3_drive: -1}
    loops: [[coupler_end, forearm_rear]]

joints:
  # tau = Kt * i * N * efficiency; motor + gearbox rotor inertia reflected to the joint as armature
  - name: j1_base
    frame: J1_State
    signals: {position: J1_Position, current: J1_Current, counter: J1_Counter, status: J1_Status}
    setpoint: {frame: J12_Setpoint, position: J1_SetPosition, counter: J12_SetCounter}
    actuator: {kind: electric, torque_constant_nm_per_a: 1.2, gear_ratio: 160.0, efficiency: 0.85}
    friction: {coulomb_nm: 80.0, viscous_nm_s_per_rad: 300.0, smooth_velocity_rad_s: 0.01}
    armature_kgm2: 25.0
  - name: j2_shoulder
    frame: J2_State
    signals: {position: J2_Position, current: J2_Current, counter: J2_Counter, status: J2_Status}
    setpoint: {frame: J12_Setpoint, position: J2_SetPosition, counter: J12_SetCounter}
    actuator: {kind: electric, torque_constant_nm_per_a: 1.2, gear_ratio: 200.0, efficiency: 0.85}
    friction: {coulomb_nm: 150.0, viscous_nm_s_per_rad: 400.0, smooth_velocity_rad_s: 0.01}
    armature_kgm2: 40.0
  - name: j3_drive
    frame: J3_State
    signals: {position: J3_Position, current: J3_Current, counter: J3_Counter, status: J3_Status}
    setpoint: {frame: J34_Setpoint, position: J3_SetPosition, counter: J34_SetCounter}
    actuator: {kind: electric, torque_constant_nm_per_a: 1.2, gear_ratio: 200.0, efficiency: 0.85}
    friction: {coulomb_nm: 150.0, viscous_nm_s_per_rad: 400.0, smooth_velocity_rad_s: 0.01}
    armature_kgm2: 40.0
  - name: j4_flange
    frame: J4_State
    signals: {position: J4_Position, current: J4_Current, counter: J4_Counter, status: J4_Status}
    setpoint: {frame: J34_Setpoint, position: J4_SetPosition, counter: J34_SetCounter}
    actuator: {kind: electric, torque_constant_nm_per_a: 0.8, gear_ratio: 100.0, efficiency: 0.85}
    friction: {coulomb_nm: 20.0, viscous_nm_s_per_rad: 40.0, smooth_velocity_rad_s: 0.01}
    armature_kgm2: 4.0

can:
  interface: virtual
  channel: proprio-pallet4
  dbc: pallet4.dbc
  stale_after_ms: 5.0
  sensor_period_ms: 1.0

estimator:
  kind: momentum
  momentum: {gain_per_s: 60.0}
  direct: {window: 31, polyorder: 2, lowpass_hz: 30.0}
  luenberger: {bandwidth_hz: 25.0, damping_ratio: 1.0}
  sliding: {bandwidth_hz: 25.0, damping_ratio: 1.0, k3_rad_s: 0.0, k4_rad_s2: 20.0, boundary_layer_rad: 1.0e-3}
  velocity_filter: {window: 7, polyorder: 2}
  wrench: {mode: force, max_damping: 0.05, singular_threshold: 0.05, max_condition: 200.0}
  warmup_ms: 100.0
  tare_ms: 100.0

gateway:
  rate_hz: 1000.0
  spin_us: 50.0
  estimator_in_process: true
  status_period_s: 1.0
  zenoh:
    mode: peer
    listen: [tcp/127.0.0.1:7448]
    connect: []
    key_prefix: proprio/pallet4
  command:                     # docs/command-path.md; off: true needs authentication (zenoh.config_file)
    enabled: false
    mode: pose
    mapping: {scale: 4.0, offset_m: [1.60, 0.00, 0.75], rotation_rpy_rad: [0.0, 0.0, 0.0], force_scale: 0.02}
    limits: {workspace_min_m: [0.8, -0.8, 0.55], workspace_max_m: [2.2, 0.8, 1.6], max_speed_m_s: 0.25, timeout_ms: 100.0}
    ik: {damping: 0.02, max_residual_m: 0.002}   # 4 joints: position only

simulator:
  enabled: true
  physics_rate_hz: 2000.0
  frame_rate_hz: 1000.0
  seed: 0
  initial_q_rad: [0.0, 0.3, 0.5, 0.0]
  wall:                        # the top of a pallet stack
    enabled: true
    point_m: [0.0, 0.0, 0.65]
    normal: [0.0, 0.0, 1.0]
    stiffness_n_per_m: 2.0e5
    damping_n_s_per_m: 2000.0
    friction_coefficient: 0.2
  controller:                  # stiff, as industrial position control: the gearboxes' stiction needs it
    stiffness_n_per_m: 40000.0
    damping_n_s_per_m: 6000.0
    rot_stiffness_nm_per_rad: 300.0
    rot_damping_nm_s_per_rad: 30.0
    joint_damping_nm_s_per_rad: [300.0, 400.0, 400.0, 40.0]
  trajectory:                  # tool positions (m, world); 2.5 cm below the stack top
    loop: true
    loop_from_index: 0
    waypoints:
      - {t_s: 1.5, position_m: [1.60, 0.00, 0.75]}
      - {t_s: 3.0, position_m: [1.60, 0.00, 0.625]}
      - {t_s: 5.0, position_m: [1.60, 0.00, 0.625]}
      - {t_s: 7.5, position_m: [1.60, 0.25, 0.625]}
      - {t_s: 8.5, position_m: [1.60, 0.25, 0.625]}
      - {t_s: 9.5, position_m: [1.60, 0.25, 0.80]}
      - {t_s: 11.5, position_m: [1.40, -0.20, 0.90]}
      - {t_s: 13.5, position_m: [1.60, 0.00, 0.75]}
  sensors:
    current_noise_a: 0.02
  friction:                    # the plant's true friction (LuGre): non-backdrivable gearboxes
    j1_base:     {kind: lugre, coulomb_nm: 80.0,  static_nm: 120.0, viscous_nm_s_per_rad: 300.0, stiffness_nm_per_rad: 5.0e5}
    j2_shoulder: {kind: lugre, coulomb_nm: 150.0, static_nm: 225.0, viscous_nm_s_per_rad: 400.0, stiffness_nm_per_rad: 8.0e5}
    j3_drive:    {kind: lugre, coulomb_nm: 150.0, static_nm: 225.0, viscous_nm_s_per_rad: 400.0, stiffness_nm_per_rad: 8.0e5}
    j4_flange:   {kind: lugre, coulomb_nm: 20.0,  static_nm: 30.0,  viscous_nm_s_per_rad: 40.0,  stiffness_nm_per_rad: 1.0e5}
