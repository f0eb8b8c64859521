# Motor torques and brake request for one DSDM actuator: the hardware interface from dsdm_driver
# to a motor-drive bridge (or the simulator dsdm_sim_node).
#
# Published by dsdm_driver on `dsdm/hw/effort` once per control cycle, in answer to a feedback.
# The driver guarantees finite torques within the motor limits. A drive must still defend itself:
# the sim (like a real drive) zeroes the torque and engages the brake after `effort_timeout`
# (default 20 ms) without an effort, treats non-finite torques as zero and saturates the rest.

# stamp: time at which the effort was computed; frame_id: unused.
std_msgs/Header header
# feedback_sequence: the `sequence` of the ActuatorFeedback this effort answers
uint64 feedback_sequence

# m1_torque [N*m]: electromagnetic torque requested from M1 (motor side)
float64 m1_torque
# m2_torque [N*m]: electromagnetic torque requested from M2 (motor side)
float64 m2_torque

# brake_requested: true = close the brake (lock M1); false = open it. The brake is power-off:
# it closes whenever power or the effort stream is lost.
bool brake_requested
# torque_enabled: true = apply the torques; false = zero torque (the brake state follows
# brake_requested)
bool torque_enabled
