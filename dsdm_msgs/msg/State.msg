# State of one DSDM actuator as seen and controlled by dsdm_driver.
#
# Published by dsdm_driver on `dsdm/state` once per control cycle (1 kHz by default), after the
# effort for that cycle was sent. Velocities and positions are the driver's estimates from the
# hardware feedback; torques are what the driver commanded (after saturation).
# A NaN in a float field means "not available" (e.g. before the first feedback or the first shift).

uint8 PHASE_DISABLED = 0        # torque off (not enabled / not active); brake engaged (fail-safe)
uint8 PHASE_HIGH_SPEED = 1      # steady HS: tau_d -> M1, preparation controller on the nullspace
uint8 PHASE_HIGH_FORCE = 2      # steady HF: brake engaged, tau_d -> M2
uint8 PHASE_SYNCHRONIZING = 3   # down-shift: high-gain synchronisation drives w1 -> 0, brake open
uint8 PHASE_ENGAGING = 4        # down-shift: |w1| < w_eps, brake requested, waiting for it to lock
uint8 PHASE_RELEASING = 5       # up-shift: brake release requested, waiting for it to open
uint8 PHASE_FAULT = 6           # latched fault (fault_code, fault_reaction), until ~/clear_fault

# fault_code: the kind of the latched fault (the fault table of dsdm_driver/doc/FAULTS.md)
uint8 FAULT_NONE = 0
uint8 FAULT_FEEDBACK_TIMEOUT = 1      # no feedback for driver.feedback_timeout (or _wall_timeout)
uint8 FAULT_FEEDBACK_LOST = 2         # samples lost: a sequence gap > max_missing_samples, or a
#                                       gap > feedback_timeout between stamps (feedback pacing)
uint8 FAULT_DRIVE_RESTARTED = 3       # the feedback sequence went back: the drive restarted
uint8 FAULT_FEEDBACK_IMPLAUSIBLE = 4  # max_rejected_samples implausible samples within 1 s
#                                       (encoder jump, stuck encoder, non-finite values)
uint8 FAULT_DRIVE_DISABLED = 5        # the drive disabled itself (its effort watchdog, power)
uint8 FAULT_BRAKE_NOT_ENGAGED = 6     # not engaged engage_timeout after the request
uint8 FAULT_BRAKE_SLIP = 7            # M1 turned while the brake was engaged (sensed: it slips;
#                                       unsensed: it never closed)
uint8 FAULT_BRAKE_NOT_RELEASED = 8    # not released engage_timeout + release delay after it
uint8 FAULT_M1_TORQUE_LOST = 9        # M1 does not give its torque (M1-port residual)
uint8 FAULT_M2_TORQUE_LOST = 10       # M2 does not give its torque (M1-port residual)
uint8 FAULT_TORQUE_LOST = 11          # M1 or M2 does not give its torque (which one unclear)
uint8 FAULT_SYNC_TIMEOUT = 12         # down-shift not synchronised in sync_timeout (policy fault)
uint8 FAULT_ROBOT_ESTOP = 13          # another joint of this driver faulted (driver.estop_all_joints)

# fault_reaction: what the driver does while faulted
uint8 REACTION_NONE = 0        # no fault
uint8 REACTION_FAIL_SAFE = 1   # zero torque, drive disabled, brake requested (it is power-off)
uint8 REACTION_M2_HOLDS = 2    # brake still requested, M2 holds the output angle, M1 holds w1 at
#                                0 (a brake or M1 fault, where zero torque would leave it unheld)

# stamp: sample time of the feedback this state was computed from; frame_id: unused.
std_msgs/Header header
# sequence of the ActuatorFeedback this cycle answered
uint64 feedback_sequence

# actual mode (Command.MODE_*): HIGH_FORCE while the brake is engaged, HIGH_SPEED otherwise
uint8 mode
# mode of the last accepted command (Command.MODE_*)
uint8 mode_commanded
# controller phase (PHASE_*)
uint8 phase
# torque_enabled: the effort of this cycle lets the drive apply torque (ActuatorEffort's bit)
bool torque_enabled

# brake state used by the controller: sensed when the hardware senses it, else the request
# delayed by engage_delay / release_delay
bool brake_engaged
# brake engage request sent to the hardware this cycle
bool brake_requested

# output_position [rad] q_o = theta1/R1 + theta2/R2 (encoder-derived)
float64 output_position
# output_velocity [rad/s] w_o = w1/R1 + w2/R2
float64 output_velocity
# m1_velocity [rad/s] w1, motor side of M1
float64 m1_velocity
# m2_velocity [rad/s] w2, motor side of M2
float64 m2_velocity
# m1_velocity_target [rad/s] w1_d tracked by the preparation/synchronisation controller;
# NaN when no speed loop runs (HF, releasing, disabled, fault)
float64 m1_velocity_target

# m1_torque, m2_torque [N*m]: motor torques sent this cycle (within the motor limits)
float64 m1_torque
float64 m2_torque
# output_torque [N*m]: estimated torque delivered at the output by the main loop,
# R1*tau_1 (main loop part) in HS, R2*tau_2 in HF; the nullspace term adds none by construction
float64 output_torque
# torque_commanded [N*m]: tau_d in force (after validation, clamping and the command watchdog)
float64 torque_commanded

# contact_detected: the encoder-based contact detector fired this cycle (or is latched while
# the contact-triggered down-shift runs)
bool contact_detected

# last_shift_duration [s]: last down-shift, from request to brake engaged; NaN before the first
float64 last_shift_duration
# last_sync_duration [s]: last down-shift, from request to |w1| < w_eps (brake requested)
float64 last_sync_duration
# shift_count: completed shifts, down and up
uint32 shift_count

# bad-input counters since start (never reset except by restart)
uint32 rejected_commands    # commands with a non-finite torque or an unknown mode
uint32 clamped_commands     # commands whose torque was clamped into the motor limit
uint32 superseded_commands  # stamped commands older than the one in force (dropped)
uint32 rejected_feedback    # feedback samples rejected (non-finite, implausible, out of order)
# command_stale: no valid command for command_timeout; tau_d is held at 0
bool command_stale

# self-measurement of the control loop
float64 cycle_period   # [s] time since the previous control cycle started
float64 compute_time   # [s] time spent computing and publishing this cycle
uint32 overruns        # missed periods (realtime pacing) since start

# the latched fault (PHASE_FAULT): its kind (FAULT_*), the reaction running (REACTION_*), and
# for people a sentence saying why, with the figures (empty when none)
uint8 fault_code
uint8 fault_reaction
string fault
