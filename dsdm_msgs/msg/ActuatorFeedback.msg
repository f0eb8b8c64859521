# Sensor feedback of one DSDM actuator: the hardware interface from a motor-drive bridge (or the
# simulator dsdm_sim_node) to dsdm_driver.
#
# Published on `dsdm/hw/feedback` once per control period (1 kHz), by the drive bridge or the sim.

int64 EFFORT_SEQUENCE_NONE = -1   # effort_sequence before the drive applied any effort
# Angles and velocities are motor side (before the gearheads) and come from the encoders (2000
# ticks/turn on the prototype); the output angle is q_o = m1_position/R1 + m2_position/R2.
# In lockstep the driver answers each sample with exactly one ActuatorEffort of the same sequence.

# stamp: time at which the sample was taken (sim time in simulation); frame_id: unused.
std_msgs/Header header
# sequence: increases by one every sample; gaps mean lost samples
uint64 sequence

# m1_position [rad]: M1 rotor angle, encoder-quantised
float64 m1_position
# m1_velocity [rad/s]: M1 rotor velocity as estimated by the drive
float64 m1_velocity
# m2_position [rad]: M2 rotor angle, encoder-quantised
float64 m2_position
# m2_velocity [rad/s]: M2 rotor velocity as estimated by the drive
float64 m2_velocity

# brake_engaged: the brake is closed (M1 locked). Meaningful only when brake_sensed is true.
bool brake_engaged
# brake_sensed: false when the hardware cannot sense the brake; the driver then assumes the
# commanded state after engage_delay / release_delay.
bool brake_sensed

# drive_enabled: the power stage applies torque; false after the drive's own effort watchdog
# tripped or when disabled (torque zero, brake engaged: it is power-off).
bool drive_enabled
# effort_sequence: the feedback_sequence of the last ActuatorEffort the drive applied, or
# EFFORT_SEQUENCE_NONE (-1) before the first one (after power-up or a restart). The driver
# enables the torque only once the drive applies its efforts. A bridge that cannot tell
# should report the feedback_sequence of the last effort it received.
int64 effort_sequence

# m1_current, m2_current [A]: measured motor currents; NaN when not measured
float64 m1_current
float64 m2_current
