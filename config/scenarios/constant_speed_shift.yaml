# A down-shift in free motion at constant speed, no contact (the seed's preparation-controller
# argument, §Synchronization and preparation controller). The output cruises at 1.0 rad/s
# (9.5 RPM, below the HF top speed, so HF can keep it) in HS with M1 carrying the motion and M2
# still; at 0.3 s the high-level controller asks for HF. The driver synchronises w1 -> 0 through
# the nullspace (w_o unchanged, M2 takes over the speed), engages the brake and routes tau_d to
# M2, which keeps the speed. With the preparation controller on, M2 already carries the speed
# before the request (|w1| ~ 0 < w_eps): the brake is asked for at once and the shift lasts the
# brake's engage delay (15 ms). Without it, M2 must first spin up to ~270 rad/s (|w1| < w_eps):
# its torque-speed envelope makes that take ~13 ms, then the brake needs its 15 ms.
name: constant_speed_shift
description: "Down-shift HS -> HF at constant speed (1.0 rad/s) in free motion, then up-shift"
initial:
  output_position: 0.0        # [rad] q_o
  output_velocity: 1.0        # [rad/s] w_o
  m1_velocity: 23.0           # [rad/s] w1 = R1*w_o: M2 still (w2 = 0)
  brake_engaged: false        # [bool]
environment:
  type: free
command:                      # for the experiment runner; the sim ignores this section
  torque: 0.0002              # [N*m] tau_d at M1: about what the damping takes at 1.0 rad/s
  mode: high_speed
  expected_impulse: .nan      # [N*m*s]
  duration: 0.8               # [s] sim time
  changes:                    # later commands: time [s] and the fields that change
    - {time: 0.3, mode: high_force, torque: 0.0018}   # [N*m] at M2: R2*tau_d = b_HF*w_o at 1 rad/s
    - {time: 0.6, mode: high_speed, torque: 0.0002}
  driver:
    auto_downshift_on_contact: false
