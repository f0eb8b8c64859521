# Free motion: nothing touches the output. The reference scenario of the benchmarks and of the
# HS/HF top-speed checks. Units: SI (rad, rad/s, N*m, N*m*s, kg*m^2, s).
name: free_motion
description: "Free motion from rest in high-speed mode with a small constant torque"
initial:
  output_position: 0.0        # [rad] q_o
  output_velocity: 0.0        # [rad/s] w_o
  m1_velocity: 0.0            # [rad/s] w1 (w2 = R2*(w_o - w1/R1) follows)
  brake_engaged: false        # [bool] start with M1 locked (HF)
environment:
  type: free
command:                      # for the experiment runner; the sim ignores this section
  torque: 0.01                # [N*m] tau_d at M1 (HS): output torque R1*tau_d = 0.23 N*m
  mode: high_speed            # high_speed | high_force
  expected_impulse: .nan      # [N*m*s] no contact expected
  duration: 0.5               # [s] sim time
