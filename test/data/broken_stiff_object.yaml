# A deliberately broken scenario (test_demo.py): the stiff-object contact of
# config/scenarios/stiff_object.yaml, with a driver that cannot synchronise in time and treats
# that as a fault (sync_timeout 1 ms < the ~2 ms the contact down-shift needs). `make demo
# SCENARIO=test/data/broken_stiff_object.yaml` must exit non-zero and say why.
name: broken_stiff_object
description: "Stiff object, with a sync timeout no down-shift can meet (must fail)"
initial:
  output_position: 0.0        # [rad]
  output_velocity: 0.0        # [rad/s]
  m1_velocity: 0.0            # [rad/s]
  brake_engaged: false        # [bool]
environment:
  type: heavy_object
  position: 0.3               # [rad]
  inertia: 0.5                # [kg*m^2]
  static_friction: 4.0        # [N*m]
  kinetic_friction: 3.0       # [N*m]
  restitution: 0.0            # [-]
command:
  torque: 0.02                # [N*m]
  mode: high_speed
  expected_impulse: .nan      # [N*m*s]
  duration: 0.5               # [s] sim time
  driver:
    auto_downshift_on_contact: true
    sync_timeout: 0.001       # [s] far too short
    sync_timeout_policy: "fault"
