# The seed's third experiment (Fig. ballon_exp): contact with a compliant object (a balloon),
# modelled as a unilateral spring-damper. In HS R1*tau_d = 0.46 N*m compresses it by ~0.015 rad;
# after the down-shift R2*tau_d = 9.48 N*m squashes it to ~0.32 rad. A balloon is well damped
# (air): damping ratio ~0.7 against the HS inertia 0.004 kg*m^2 (c = 0.5 N*m*s/rad for
# k = 30 N*m/rad). A lightly damped spring (ratio ~0.1) instead bounces the output back, and the
# nullspace synchronisation then needs ~300 ms (measured) to catch w1 between the bounces.
name: compliant_object
description: "Contact with a compliant object (balloon) and down-shift"
initial:
  output_position: 0.0        # [rad] q_o
  output_velocity: 0.0        # [rad/s] w_o
  m1_velocity: 0.0            # [rad/s] w1
  brake_engaged: false        # [bool]
environment:
  type: compliant_object
  position: 0.3               # [rad] output angle of the surface at rest
  stiffness: 30.0             # [N*m/rad] spring
  damping: 0.5                # [N*m*s/rad] damper (the object only pushes, never pulls)
command:                      # for the experiment runner; the sim ignores this section
  torque: 0.02                # [N*m] tau_d
  mode: high_speed
  expected_impulse: .nan      # [N*m*s]
  duration: 1.0               # [s] sim time
  driver:
    auto_downshift_on_contact: true
