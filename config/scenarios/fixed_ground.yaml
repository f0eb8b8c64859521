# The seed's second experiment (Fig. dsdm_fixed_down): the output hits the ground, a rigid
# immovable obstacle, in high-speed mode; contact detection triggers the down-shift, and the
# actuator then presses on the ground with R2*tau_d in high-force mode.
name: fixed_ground
description: "Contact with the ground (rigid fixed obstacle) and down-shift under load"
initial:
  output_position: 0.0        # [rad] q_o
  output_velocity: 0.0        # [rad/s] w_o
  m1_velocity: 0.0            # [rad/s] w1
  brake_engaged: false        # [bool]
environment:
  type: fixed_obstacle
  position: 0.3               # [rad] output angle of the ground
  restitution: 0.0            # [-] plastic impact (0 = no bounce, 1 = elastic)
command:                      # for the experiment runner; the sim ignores this section
  torque: 0.02                # [N*m] tau_d: R1*tau_d = 0.46 N*m in HS, R2*tau_d = 9.48 N*m in HF
  mode: high_speed            # start in HS; the contact detector requests HF
  expected_impulse: .nan      # [N*m*s] contact not predicted (set e.g. 0.004 to prepare M1)
  duration: 1.0               # [s] sim time
  driver:                     # driver.* overrides for this run
    auto_downshift_on_contact: true
