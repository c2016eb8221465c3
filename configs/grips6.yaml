# proprio installation config: the reference 6-DoF hydraulic arm (Kraft GRIPS style),
# simulated on python-can's in-process virtual bus, Zenoh on loopback.
# Every key is documented in docs/config.md. Units are in the key names.
robot:
  name: grips6
  urdf: grips6.urdf            # relative to this file
  tip_frame: tool0

joints:
  # j1: azimuth, rotary vane actuator
  - name: j1_azimuth
    frame: J1_State
    signals: {position: J1_Position, pressure_a: J1_PressureA, pressure_b: J1_PressureB, counter: J1_Counter, status: J1_Status}
    setpoint: {frame: J12_Setpoint, position: J1_SetPosition, counter: J12_SetCounter}
    actuator: {kind: rotary_vane, displacement_m3_per_rad: 4.0e-5}
    friction: {coulomb_nm: 8.0, viscous_nm_s_per_rad: 20.0, smooth_velocity_rad_s: 0.01}
    armature_kgm2: 0.2
  # j2: shoulder pitch, double-acting linear cylinder (lever arm depends on q)
  - name: j2_shoulder
    frame: J2_State
    signals: {position: J2_Position, pressure_a: J2_PressureA, pressure_b: J2_PressureB, counter: J2_Counter, status: J2_Status}
    setpoint: {frame: J12_Setpoint, position: J2_SetPosition, counter: J12_SetCounter}
    actuator:
      kind: linear_cylinder
      area_a_m2: 1.963e-3        # 50 mm bore
      area_b_m2: 1.473e-3        # 25 mm rod
      base_anchor_m: 0.30
      rod_anchor_m: 0.10
      angle_offset_rad: 1.5708
    friction: {coulomb_nm: 15.0, viscous_nm_s_per_rad: 30.0, smooth_velocity_rad_s: 0.01}
    armature_kgm2: 0.1
  # j3: elbow pitch, double-acting linear cylinder
  - name: j3_elbow
    frame: J3_State
    signals: {position: J3_Position, pressure_a: J3_PressureA, pressure_b: J3_PressureB, counter: J3_Counter, status: J3_Status}
    setpoint: {frame: J34_Setpoint, position: J3_SetPosition, counter: J34_SetCounter}
    actuator:
      kind: linear_cylinder
      area_a_m2: 1.257e-3        # 40 mm bore
      area_b_m2: 9.42e-4         # 20 mm rod
      base_anchor_m: 0.25
      rod_anchor_m: 0.08
      angle_offset_rad: 1.2
    friction: {coulomb_nm: 10.0, viscous_nm_s_per_rad: 20.0, smooth_velocity_rad_s: 0.01}
    armature_kgm2: 0.1
  - name: j4_wrist_pitch
    frame: J4_State
    signals: {position: J4_Position, pressure_a: J4_PressureA, pressure_b: J4_PressureB, counter: J4_Counter, status: J4_Status}
    setpoint: {frame: J34_Setpoint, position: J4_SetPosition, counter: J34_SetCounter}
    actuator: {kind: rotary_vane, displacement_m3_per_rad: 1.5e-5}
    friction: {coulomb_nm: 2.0, viscous_nm_s_per_rad: 3.0, smooth_velocity_rad_s: 0.01}
    armature_kgm2: 0.05
  - name: j5_wrist_yaw
    frame: J5_State
    signals: {position: J5_Position, pressure_a: J5_PressureA, pressure_b: J5_PressureB, counter: J5_Counter, status: J5_Status}
    setpoint: {frame: J56_Setpoint, position: J5_SetPosition, counter: J56_SetCounter}
    actuator: {kind: rotary_vane, displacement_m3_per_rad: 1.0e-5}
    friction: {coulomb_nm: 1.5, viscous_nm_s_per_rad: 2.0, smooth_velocity_rad_s: 0.01}
    armature_kgm2: 0.05
  - name: j6_wrist_roll
    frame: J6_State
    signals: {position: J6_Position, pressure_a: J6_PressureA, pressure_b: J6_PressureB, counter: J6_Counter, status: J6_Status}
    setpoint: {frame: J56_Setpoint, position: J6_SetPosition, counter: J56_SetCounter}
    actuator: {kind: rotary_vane, displacement_m3_per_rad: 5.0e-6}
    friction: {coulomb_nm: 0.8, viscous_nm_s_per_rad: 1.0, smooth_velocity_rad_s: 0.01}
    armature_kgm2: 0.05

can:
  interface: virtual           # python-can interface: virtual (in-process), socketcan (Linux), ...
  channel: proprio0
  dbc: grips6.dbc
  stale_after_ms: 5.0
  sensor_period_ms: 1.0

estimator:
  kind: momentum               # momentum | direct | luenberger | sliding (see `proprio bench accuracy`)
  momentum: {gain_per_s: 60.0}
  direct: {window: 31, polyorder: 2, lowpass_hz: 30.0}
  luenberger: {bandwidth_hz: 25.0, damping_ratio: 1.0}
  sliding: {bandwidth_hz: 25.0, damping_ratio: 1.0, k3_rad_s: 0.0, k4_rad_s2: 20.0, boundary_layer_rad: 1.0e-3}
  velocity_filter: {window: 7, polyorder: 2}
  # force: point contact at the tip, 3 forces fitted to the 6 joint torques weighted by
  # 1/friction^2 (measured: ~4x less error from unobservable stiction than the 6-D map)
  wrench: {mode: force, max_damping: 0.05, singular_threshold: 0.05, max_condition: 200.0}
  warmup_ms: 100.0
  tare_ms: 100.0

gateway:
  rate_hz: 1000.0
  spin_us: 50.0
  estimator_in_process: true
  status_period_s: 1.0
  zenoh:
    mode: peer                 # multicast scouting is always disabled; endpoints are explicit
    listen: [tcp/127.0.0.1:7447]
    connect: []
    key_prefix: proprio/grips6
    config_file: null          # e.g. zenoh/acl.json5 (usrpwd + access control) or zenoh/tls.json5 (mutual TLS; listen on tls/...)
    allow_tare: false          # P/tare changes the estimate: true needs authentication in config_file
  command:                     # a haptic master's set points on P/command (docs/command-path.md)
    enabled: false             # moves the arm: true needs authentication in zenoh.config_file, as allow_tare
    key: command
    mode: pose                 # pose (tool position through the mapping and the IK) | joint (rad)
    mapping:                   # slave tip = offset_m + scale * R(rpy) * master position
      scale: 4.0               # a desktop master's +-10 cm cover +-40 cm of the slave
      offset_m: [0.80, 0.00, -0.05]
      rotation_rpy_rad: [0.0, 0.0, 0.0]
      force_scale: 0.02        # 150 N on the slave's tool felt as 3 N
    limits:
      workspace_min_m: [0.30, -0.50, -0.20]   # the table top is z = -0.15: at most 5 cm "into" it
      workspace_max_m: [1.20, 0.50, 0.60]
      max_speed_m_s: 0.25
      max_joint_speed_rad_s: 1.0
      max_step_m: 0.05
      max_joint_step_rad: 0.2
      joint_limit_margin_rad: 0.02
      timeout_ms: 100.0
    ik: {damping: 0.02, orientation_weight: 0.3, max_iterations: 30, max_residual_m: 0.002}

simulator:
  enabled: true                # `proprio run` embeds the simulated arm on the same virtual bus
  physics_rate_hz: 2000.0
  frame_rate_hz: 1000.0
  seed: 0
  initial_q_rad: [0.0, 0.0, 1.0, 0.5708, 0.0, 0.0]
  wall:                        # a table top 15 cm below the base mount, +z up
    enabled: true
    point_m: [0.0, 0.0, -0.15]
    normal: [0.0, 0.0, 1.0]
    stiffness_n_per_m: 2.0e5
    damping_n_s_per_m: 500.0
    friction_coefficient: 0.2
  controller:
    stiffness_n_per_m: 12000.0
    damping_n_s_per_m: 500.0
    rot_stiffness_nm_per_rad: 300.0
    rot_damping_nm_s_per_rad: 15.0
    joint_damping_nm_s_per_rad: [20.0, 30.0, 20.0, 2.0, 1.0, 0.3]
  trajectory:                  # tip positions (m, world); 2 cm below the table top = a ~150 N push
    loop: true
    loop_from_index: 0
    waypoints:
      - {t_s: 1.5, position_m: [0.80, 0.00, -0.08]}   # above the table
      - {t_s: 3.0, position_m: [0.80, 0.00, -0.17]}   # press down
      - {t_s: 5.0, position_m: [0.80, 0.00, -0.17]}   # sustained push
      - {t_s: 7.5, position_m: [0.80, 0.20, -0.17]}   # slide along the surface
      - {t_s: 8.5, position_m: [0.80, 0.20, -0.17]}
      - {t_s: 9.5, position_m: [0.80, 0.20, -0.05]}   # lift off
      - {t_s: 11.5, position_m: [0.65, -0.15, 0.05]}  # free motion
      - {t_s: 13.5, position_m: [0.80, 0.00, -0.08]}  # back to the first waypoint: loop
  sensors:
    pressure_noise_pa: 2.0e4
    mean_pressure_pa: 1.0e7
  friction:                    # the plant's true friction (LuGre), richer than the estimator's
    j1_azimuth:     {kind: lugre, coulomb_nm: 8.0,  static_nm: 12.0, viscous_nm_s_per_rad: 20.0, stiffness_nm_per_rad: 6.0e4}
    j2_shoulder:    {kind: lugre, coulomb_nm: 15.0, static_nm: 22.0, viscous_nm_s_per_rad: 30.0, stiffness_nm_per_rad: 1.1e5}
    j3_elbow:       {kind: lugre, coulomb_nm: 10.0, static_nm: 15.0, viscous_nm_s_per_rad: 20.0, stiffness_nm_per_rad: 7.5e4}
    j4_wrist_pitch: {kind: lugre, coulomb_nm: 2.0,  static_nm: 3.0,  viscous_nm_s_per_rad: 3.0,  stiffness_nm_per_rad: 1.5e4}
    j5_wrist_yaw:   {kind: lugre, coulomb_nm: 1.5,  static_nm: 2.2,  viscous_nm_s_per_rad: 2.0,  stiffness_nm_per_rad: 1.1e4}
    j6_wrist_roll:  {kind: lugre, coulomb_nm: 0.8,  static_nm: 1.2,  viscous_nm_s_per_rad: 1.0,  stiffness_nm_per_rad: 6.0e3}
