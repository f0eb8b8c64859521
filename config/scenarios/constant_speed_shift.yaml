# A down-shift in free motion at constant speed, no contact: the output cruises at 0.5 rad/s in
# HS (below the HF top speed 10 RPM = 1.05 rad/s, so HF can keep the speed) with M1 carrying the
# motion (M2 still); at 0.3 s the high-level controller asks for HF: the driver synchronises
# w1 -> 0 through the nullspace (w_o unchanged, M2 takes over the speed), engages the brake and
# routes tau_d to M2.
name: constant_speed_shift
description: "Down-shift HS -> HF at constant speed in free motion, then up-shift"
initial:
  output_position: 0.0        # [rad] q_o
  output_velocity: 0.5        # [rad/s] w_o
  m1_velocity: 11.5           # [rad/s] w1 = R1*w_o: M2 still (w2 = 0)
  brake_engaged: false        # [bool]
environment:
  type: free
command:                      # for the experiment runner; the sim ignores this section
  torque: 0.0001              # [N*m] tau_d at M1: about what the damping takes at 0.5 rad/s
  mode: high_speed
  expected_impulse: .nan      # [N*m*s]
  duration: 0.8               # [s] sim time
  changes:                    # later commands: time [s] and the fields that change
    - {time: 0.3, mode: high_force, torque: 0.0009}   # [N*m] at M2: R2*tau_d ~ b_HF*w_o at 0.5 rad/s
    - {time: 0.6, mode: high_speed, torque: 0.0001}
  driver:
    auto_downshift_on_contact: false
