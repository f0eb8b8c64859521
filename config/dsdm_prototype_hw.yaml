# Identified by `identify` (mode-wise regression) from dsdm_a2_ballon_no2, dsdm_a2_compliant_no1,
# dsdm_a2_compliant_no5, dsdm_a2_cstspd_shifts_no1, dsdm_a2_manual_no1, dsdm_a2_nullspace_no1,
# dsdm_a2_position_no2, dsdm_a2_speed_no1, dsdm_a2_stiff_no1, dsdm_a2_stiff_no3,
# dsdm_a2_stiff_no5, dsdm_a2_stiff_no6 on 2026-12-21.
# Written: plant.r1, plant.m1_torque_constant, plant.m2_torque_constant, plant.m1_current_limit,
# plant.m2_current_limit, plant.m1_stall_torque, plant.m2_stall_torque, plant.m1_no_load_speed,
# plant.m2_no_load_speed, plant.brake_holding_torque, plant.brake_slip_torque,
# driver.m1_torque_limit, driver.m2_torque_limit, plant.i1, plant.i2, plant.b1, plant.b2,
# plant.m1_coulomb_friction, plant.m2_coulomb_friction, plant.m2_static_friction,
# plant.m1_static_friction, plant.brake_engage_delay, plant.brake_release_delay; the rest as in
# dsdm_prototype.yaml.
# DSDM prototype parameters: the seed's Table I (1:23 / 1:474, 2 / 14 N*m, 220 / 10 RPM,
# 0.004 / 0.22 kg*m^2, the README's "Parameters" derives the rest), in SI units. One file for all
#   nodes: dsdm_driver uses plant.* (its model) and driver.*; dsdm_sim_node uses plant.* (the
#   "true" plant) and sim.*. Validated by the schemas (dsdm_driver/params.py for plant.* and
#   driver.*, dsdm_sim_node/sim_params.py for sim.*): every key of a section a node uses must be
#   present, with the right type and a physically possible value.
# It is also a valid ROS 2 parameter file (ros2 run ... --ros-args --params-file THIS).
/**:
  ros__parameters:
    plant:
      # --- gearing (seed eq. kinematic: w1/R1 + w2/R2 = w_o) ---
      r1: 23.2           # [-] set (--set) (base file: 23.0)
      r2: 474.0                 # [-] overall reduction M2 -> output (HF ratio; 474 = 123*52/18*4/3)
      # --- inertias, motor side for M1/M2 (I1, I2) and output side (I_o) ---
      i1: 3.358e-05      # [kg*m^2] identified ± 9e-06 (base file: 9.64e-7)
      i2: 1.558e-05      # [kg*m^2] identified ± 4.1e-06 (base file: 9.64e-7)
      io: 3.49e-3               # [kg*m^2] output; HS inertia I_o + series(R1^2 I1, R2^2 I2) = 0.004
      # --- viscous damping (not in the seed; chosen so the table's top speeds hold) ---
      b1: 0.0001552      # [N*m*s/rad] identified ± 0.0001 (base file: 5.0e-6)
      b2: 0.000203       # [N*m*s/rad] identified ± 3e-05 (base file: 3.8e-6)
      bo: 2.04e-3               # [N*m*s/rad] output port
      # --- motors: linear torque-speed envelope |tau| <= stall*(1 - |w|/no_load) when driving ---
      m1_stall_torque: 0.2416         # [N*m] set (--set) (base file: 0.0869565)
      m1_no_load_speed: 2000.0         # [rad/s] set (--set) (base file: 560.0)
      m2_stall_torque: 0.1872         # [N*m] set (--set) (base file: 0.0295359)
      m2_no_load_speed: 5000.0         # [rad/s] set (--set) (base file: 530.0)
      # --- dry friction at the rotors, motor side (stick-slip; 0 = none, the seed table) ---
      m1_coulomb_friction: 0.02518        # [N*m] identified ± 0.0022 (base file: 0.0)
      m2_coulomb_friction: 0.02785        # [N*m] identified ± 0.00076 (base file: 0.0)
      m1_static_friction: 0.02518        # [N*m] identified ± 0.0022 (base file: 0.0)
      m2_static_friction: 0.02785        # [N*m] identified ± 0.00076 (base file: 0.0)
      # --- drive electrics (sim plant): torque-speed line from V, kt, R instead of the stall /
      #     no-load keys when supply_voltage > 0; current limit |tau| <= kt*i_max when > 0 ---
      m1_supply_voltage: 0.0         # [V] M1 drive supply (0 = line from m1_stall_torque/no_load)
      m1_torque_constant: 0.0302         # [N*m/A] set (--set) (base file: 0.0)
      m1_terminal_resistance: 0.0    # [ohm] M1 terminal resistance (with supply_voltage > 0)
      m1_current_limit: 8.0            # [A] set (--set) (base file: 0.0)
      m2_supply_voltage: 0.0         # [V] M2 drive supply (0 = line from m2_stall_torque/no_load)
      m2_torque_constant: 0.0234         # [N*m/A] set (--set) (base file: 0.0)
      m2_terminal_resistance: 0.0    # [ohm] M2 terminal resistance (with supply_voltage > 0)
      m2_current_limit: 8.0            # [A] set (--set) (base file: 0.0)
      # --- brake on M1 (power-off, spring-applied: closes without power) ---
      brake_engage_delay: 0.001          # [s] identified (base file: 0.015)
                                     # release delay; the hardware logs suggest a few ms)
      brake_release_delay: 0.02304        # [s] identified (base file: 0.020)
                                     # moves 20-70 ms after the release request)
      brake_holding_torque: 5.0            # [N*m] set (--set) (base file: 1.0)
      brake_slip_torque: 4.0            # [N*m] set (--set) (base file: 0.8)
      # --- encoders ---
      m1_encoder_ticks: 2000         # [ticks/turn] M1 (quadrature counts)
      m2_encoder_ticks: 2000         # [ticks/turn] M2

    driver:
      control_rate: 1000.0           # [Hz] control loop rate (realtime pacing)
      pacing: "realtime"             # "realtime": own 1 kHz loop on absolute deadlines;
                                     # "feedback": one control step per feedback (lockstep sim)
      autostart: true                # [bool] configure and activate at start-up
      m1_torque_limit: 0.2416         # [N*m] set (--set) (base file: 0.0869565)
      m2_torque_limit: 0.1872         # [N*m] set (--set) (base file: 0.0295359)
      w_eps: 10.0                    # [rad/s] |w1| below which the brake may be engaged (sync done)
      preparation_enabled: true      # [bool] low-gain w1 -> w1_d speed loop in HS (seed eq. prep)
      preparation_gain: 20.0         # [1/s] bandwidth C of the preparation loop on w1
      sync_gain: 300.0               # [1/s] bandwidth C of the synchronisation loop on w1
      sync_timeout: 0.5              # [s] down-shift request -> |w1| < w_eps, else the policy below
      sync_timeout_policy: "stay_high_speed"  # "stay_high_speed": abort the shift, stay in HS,
                                     # report it; "fault": latch a fault (zero torque, brake engaged)
      engage_timeout: 0.060          # [s] brake request -> engaged (sensed, or w1 held at 0)
      command_timeout: 0.2           # [s] no valid command for this long -> tau_d = 0, mode kept
      feedback_timeout: 0.5          # [s] no feedback for this long -> FAULT (realtime: wall
                                     # clock; lockstep: a gap between feedback stamps). 0.5 s
                                     # covers the ~0.34-0.47 s DDS stalls measured when any
                                     # process joins the domain (README, Timeouts)
      feedback_wall_timeout: 0.5     # [s wall] feedback pacing: no feedback at all for this long
                                     # -> FAULT (lockstep sim time stands still while it waits)
      auto_downshift_on_contact: true    # [bool] the contact detector requests HF by itself
      contact_velocity_drop: 0.5     # [rad/s] output velocity drop within the window => contact
      contact_window: 0.004          # [s] window of the output velocity drop test
      contact_min_speed: 0.3         # [rad/s] detector armed only above this output speed
      encoder_noise_ticks: 1         # [ticks] count jitter the velocity estimator smooths
                                     # (a quadrature count toggling at an edge: +-1)
      encoder_jump_ticks: 200        # [ticks] deviation from the predicted angle => implausible
                                     # (> 178 = M1 at no-load speed for one 1 ms period)
      max_rejected_samples: 3        # [-] implausible samples (jump, stuck, non-finite) held;
                                     # this many within 1 s -> FAULT
      max_missing_samples: 1         # [-] feedback pacing: lost samples held (last effort),
                                     # more in one gap -> FAULT
      hold_gain: 30.0                # [1/s] brake fault: M2 holds the output angle (PD at this
                                     # bandwidth), M1 holds w1 at 0, brake request kept
      torque_fault_threshold: 0.015  # [N*m] M1-port torque residual => motor torque lost
                                     # (0 = off; quantisation noise <= 0.004 on the prototype)
      # --- shift law (issue 12): "dsdm" = ours; "prototype" = the authors' ROS 1 law as a
      #     baseline (prototype_law.py), its currents -> torques through plant.m*_torque_constant
      #     (must be > 0 then); the protections (filters, watchdogs, faults, limits) stay ours ---
      shift_law: "dsdm"              # [-] "dsdm" | "prototype" (read at configure only)
      prototype_kp: 0.001            # [A*s/rad] sync gain on w1f (authors' default config 1 mA
                                     # per rad/s; fitted in their stiff runs ~0.0097)
      prototype_ki: 0.0001           # [A*s/rad per sample] sync integral gain (sum per sample)
      prototype_kp_hs: 0.001         # [A*s/rad] HS internal-speed gain on w1f - w1_d (0 = off)
      prototype_ki_hs: 0.0           # [A*s/rad per sample] HS internal-speed integral gain
      prototype_filter_rc: 0.05      # [s] first-order filter of m1_velocity (0 = off; fitted 10-52 ms)
      prototype_g1: -1.0             # [A/A] nullspace direction in current, M1 part
      prototype_g2: 20.0             # [A/A] nullspace direction in current, M2 part
      prototype_current_limit: 8.0   # [A] saturation of each commanded current (8 A drives)
      joint_name: "dsdm_joint"       # sensor_msgs/JointState name of the output joint
      joint_state_rate: 100.0        # [Hz] joint_states publication rate (<= control_rate)
      state_rate: 1000.0             # [Hz] dsdm/state publication rate (>= control_rate: every cycle)
      # the ros2_control path (README, "ros2_control"): JointStateTopicSystem's topics
      ros2_control_commands_topic: "robot_joint_commands"   # [topic] "" = off
      ros2_control_states_topic: "robot_joint_states"       # [topic] "" = off
      ros2_control_states_rate: 1000.0   # [Hz] (>= control_rate: every cycle)
      estop_all_joints: false        # [bool] several actuators: one joint's fault faults all
      # real-time scheduling, realtime pacing only (README, "Real-time scheduling"):
      rt_priority: 50                # [-] SCHED_FIFO priority of the control + sender threads,
                                     # 0 = normal scheduler (ros2_control's default is 50)
      cpu_affinity: ""               # [CPU list] CPUs of the whole driver process (every thread):
                                     # "" = as started; "1", "0,2" or "2-3" to pin it
      lock_memory: false             # [bool] mlockall (no page faults; needs CAP_IPC_LOCK)

    sim:
      pacing: "lockstep"             # "realtime": 1 kHz on absolute deadlines; "lockstep": feedback
                                     # k, wait for the effort answering k, integrate one period
      rate: 1000.0                   # [Hz] simulation / feedback rate
      substeps: 20                   # [-] integration sub-steps per period (>= 10)
      truth_rate: 1000.0             # [Hz] dsdm/sim/truth rate (>= rate: every step; 0 = none;
                                     # a realtime robot needs little of it)
      effort_timeout: 0.5            # [s] drive watchdog: no effort -> zero torque, brake engaged
                                     # (armed by the first enabling effort; README, Timeouts)
      lockstep_timeout: 0.5          # [s wall] lockstep: wait this long for an answer, then step
      brake_sensed: true             # [bool] feedback reports the brake state (a sensor exists)
      velocity_filter_cutoff: 300.0  # [Hz] first-order filter on finite-difference velocity (0 = raw)
      velocity_filter_tau: 0.0       # [s] drive-side first-order velocity filter after it, time
                                     # constant (0 = off; hardware filter_rc: 10-52 ms)
      velocity_noise: 0.0            # [rad/s] std of white noise added to velocity estimates
      encoder_noise_ticks: 0         # [ticks] uniform +-N tick noise on encoder angles (0 = none)
      latency_periods: 0             # [-] feedback delayed by this many whole periods
      seed: 1                        # [-] noise seed (runs are bit-identical for equal seeds)
      scenario: ""                   # scenario name in config/scenarios or a path; "" = free motion
      publish_clock: true            # [bool] publish /clock (lockstep) so use_sim_time nodes follow
      rt_priority: 50                # [-] SCHED_FIFO priority of the realtime loop thread
                                     # (0 = normal scheduler); applied when permitted
      cpu_affinity: ""               # [CPU list] realtime: CPUs of the whole sim process (every
                                     # thread): "" = as started; "0", "0,2" or "2-3" to pin it
      # --- injected fault (dsdm_sim_node/faults.py; a scenario's faults: list gives several) ---
      fault: ""                      # "" = none | brake_no_engage | brake_late | brake_slip |
                                     # encoder_jump | encoder_frozen | feedback_dropout |
                                     # sequence_gap | torque_loss | restart
      fault_time: 0.0                # [s] onset, sim time
      fault_duration: 0.0            # [s] how long it lasts (0 = until the end of the run)
      fault_motor: "m1"              # [-] m1 | m2: motor of encoder_* and torque_loss
      fault_ticks: 0                 # [counts] encoder_jump: size of the jump
      fault_periods: 1               # [-] feedback_dropout: missing samples; sequence_gap: jump
                                     # of the sequence; restart: samples without feedback
      fault_delay: 0.0               # [s] brake_late: extra engage delay
      fault_holding_torque: 0.0      # [N*m] brake_slip: holding torque at M1 while it lasts
