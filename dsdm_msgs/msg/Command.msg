# Desired torque and mode for one DSDM actuator, like a semi-automatic gearbox (seed §Control
# Algorithms): the high-level controller says (tau_d, k_d); dsdm_driver manages the shift.
#
# Published by the high-level robot controller on `dsdm/command` (relative to the actuator's
# namespace), at any rate; the driver uses the newest valid message each control cycle. With no
# command for `command_timeout` (default 0.2 s) the driver sets tau_d = 0 and keeps the mode.
#
# A command with a non-finite torque or an unknown mode is rejected as a whole: the previous
# valid command stays in force and the driver's `rejected_commands` counter rises. A finite torque
# beyond the active motor's limit is clamped and counted (`clamped_commands`).

uint8 MODE_HIGH_SPEED = 1   # HS: brake open, 2 DoF, tau_d routed to M1, output ratio R1 (1:23)
uint8 MODE_HIGH_FORCE = 2   # HF: brake closed, M1 locked, tau_d routed to M2, ratio R2 (1:474)

# stamp: time at which the command was computed; frame_id: unused.
std_msgs/Header header

# tau_d [N*m]: motor-side torque of the motor active in `mode` (M1 in HS, M2 in HF). The output
# torque is R_k * torque. Must be finite.
float64 torque

# k_d: desired mode, one of MODE_*; any other value rejects the command.
uint8 mode

# p_o [N*m*s]: impulse of an expected contact at the output, used by the preparation controller to
# pre-set M1's velocity to w1_d = -R1*p_o/(I_o + I1*R1^2) so that w1 = 0 right after the impact.
# NaN = no contact expected (track w1_d = 0).
float64 expected_impulse
