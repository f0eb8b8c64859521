# The seed's first experiment (Fig. contact_exp, Fig. dsdm_demo): the output hits a stiff, heavy
# object resting with friction. In HS the actuator cannot move it (R1*tau_d = 0.46 N*m, and even
# the HS stall torque 2 N*m, stay below the 4 N*m of static friction); after the contact-triggered
# down-shift HF pushes with R2*tau_d = 9.48 N*m and the object slides against 3 N*m of kinetic
# friction.
name: stiff_object
description: "Contact with a stiff heavy object: HS cannot push it, HF can"
initial:
  output_position: 0.0        # [rad] q_o
  output_velocity: 0.0        # [rad/s] w_o
  m1_velocity: 0.0            # [rad/s] w1
  brake_engaged: false        # [bool]
environment:
  type: heavy_object
  position: 0.3               # [rad] output angle of the object's face
  inertia: 0.5                # [kg*m^2] object inertia about the output axis (125x the HS inertia)
  static_friction: 4.0        # [N*m] > HS stall torque 2 N*m, < R2*tau_d = 9.48 N*m
  kinetic_friction: 3.0       # [N*m] while sliding (<= static_friction)
  restitution: 0.0            # [-] stiff but not bouncy
command:                      # for the experiment runner; the sim ignores this section
  torque: 0.02                # [N*m] tau_d (<= m2 limit 0.0295 N*m, it goes to M2 after the shift)
  mode: high_speed
  expected_impulse: .nan      # [N*m*s]
  duration: 1.0               # [s] sim time
  driver:
    auto_downshift_on_contact: true
