# Ground truth of the simulated DSDM plant and its environment, for tests, plots and reports.
# A real actuator has no such topic: the driver never subscribes to it.
#
# Published by dsdm_sim_node on `dsdm/sim/truth` once per simulation period (1 kHz), right after
# the feedback of the same sequence. Values are true (not quantised, not filtered), at the end of
# the period whose effort was applied. Times [s] are on the clock of header.stamp: simulation
# time since the start of the run in lockstep; the sim node's ROS clock in realtime pacing.

# stamp: the instant of the state, the same as the matching ActuatorFeedback's stamp
std_msgs/Header header
# feedback_sequence: the `sequence` of the ActuatorFeedback published for the same instant
uint64 feedback_sequence

# output_position [rad] q_o, output_velocity [rad/s] w_o
float64 output_position
float64 output_velocity
# m1_velocity, m2_velocity [rad/s]: true motor velocities (w1 is exactly 0 while locked)
float64 m1_velocity
float64 m2_velocity

# torques applied in the last period after the drive's saturation [N*m], motor side
float64 m1_torque_applied
float64 m2_torque_applied

# brake state: requested by the last effort, engaged (M1 locked or slipping), slipping (locked
# but the torque at M1 exceeds holding_torque; M1 turns against brake friction)
bool brake_requested
bool brake_engaged
bool brake_slipping

# contact: the output touches the environment's object or obstacle
bool contact
# contact_torque [N*m]: torque the environment applies on the output (negative pushes back when
# the obstacle is at larger angles); impulses are spread over the sub-step they occur in
float64 contact_torque
# object_position [rad], object_velocity [rad/s]: object or obstacle surface; NaN in free space
float64 object_position
float64 object_velocity

# event times located within the period [s, the clock of header.stamp]; NaN before the first
# such event
float64 last_contact_time     # onset of the last contact
float64 last_brake_lock_time  # instant the brake last locked M1
float64 last_brake_release_time  # instant the brake last opened

# drive watchdog and bad-input accounting
bool watchdog_tripped        # no effort for effort_timeout: torque zero, brake engaged
uint32 watchdog_trips        # times the watchdog tripped since start
uint32 bad_efforts           # efforts with non-finite torques (applied as zero)
uint32 saturated_efforts     # efforts saturated to the motor envelope
uint32 late_efforts          # lockstep: efforts that answered an older sequence (ignored)

# kinetic energy [J] of actuator and object, for energy checks
float64 kinetic_energy
