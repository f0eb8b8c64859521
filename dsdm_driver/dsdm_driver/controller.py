"""The DSDM shift controller of the seed (§Control Algorithms), pure: no ROS, plain floats.

Per control cycle the node (or a test) calls, in this order:
    submit_command(t, t_effect, torque, mode, expected_impulse)  for each command received
    set_feedback(t, m1_position, m1_velocity, m2_position, m2_velocity,
                 brake_engaged, brake_sensed, drive_enabled, sequence)   for the newest sample
    out = step(t, enable)
`out` is one preallocated ControllerOutput, rewritten in place every cycle (no allocation per
cycle). Times t are seconds on the controller's clock: feedback stamps in "feedback" pacing,
the monotonic clock in "realtime" pacing.

Conventions (DESIGN.md §2): mode MODE_HIGH_SPEED (1) = brake open, tau_d -> M1; MODE_HIGH_FORCE
(2) = brake closed, tau_d -> M2. Down-shift = HS -> HF, up-shift = HF -> HS. Symbols: w1, w2
motor velocities [rad/s], w_o output velocity, tau1/tau2 motor torques [N*m].

What it does (the seed's equations are in model.py, used from here):
* steady routing (eq. torquerooting): HS: [tau1, tau2] = [tau_d, 0]; HF: [0, tau_d].
* HS preparation controller (eq. prep): + nullspace_torques(C_prep*(w1_d - w1)), with
  w1_d = preparation_setpoint(p_o) (0 when the command carries no expected impulse).
* down-shift: SYNCHRONIZING: the same nullspace speed loop with the high gain C_sync and
  w1_d = 0 while the brake is open; the main loop goes on with the command in force on its own
  motor (an HS command, i.e. a contact-triggered shift, keeps pushing with M1 against the
  contact; an HF command's tau_d, an M2 torque, goes to M2: on M1 it would spin M1 up faster
  than the nullspace can slow it). When |w1| < w_eps (measured and extrapolated one period
  ahead) the brake is requested: ENGAGING, synchronisation continuing; if |w1| reaches w_eps
  again the request is withdrawn and it re-synchronises (counted). HIGH_FORCE once the brake is
  engaged (sensed, or brake_engage_delay after the request when the hardware cannot sense it).
  A sync longer than sync_timeout follows sync_timeout_policy; a brake not engaged
  engage_timeout after the request -> FAULT.
* up-shift: RELEASING (brake released at once; an HS command's tau_d already goes to M1, which
  the brake holds meanwhile) -> HIGH_SPEED once released (sensed, or brake_release_delay);
  not released within engage_timeout + brake_release_delay -> FAULT.
* saturation: the main-loop torque is kept (clipped only where the motor cannot give it: the
  limits and the torque-speed envelope at the measured speed, i.e. what the drive would do) and
  the nullspace term is scaled by one factor alpha in [0, 1] so that both motors stay within
  driver.m1/m2_torque_limit and the envelope evaluated ENVELOPE_SPEED_MARGIN faster than
  measured; one factor for both components keeps it in the nullspace (output undisturbed), and
  the drive never clips it.
* contact-triggered automatic down-shift (driver.auto_downshift_on_contact, detector in
  contact.py, steady HIGH_SPEED only). Semantics: a detection latches the target mode
  HIGH_FORCE until the *commanded* mode changes value. A commander that keeps sending
  HIGH_SPEED after the contact therefore stays in HIGH_FORCE (the seed's experiments), its
  tau_d now going to M2 (clipped to M2's limit, counted in main_saturations); to go back to
  HIGH_SPEED it sends HIGH_FORCE (acknowledging) and then HIGH_SPEED.
* sync_timeout_policy "stay_high_speed": the shift is aborted, the brake stays open, the phase
  is HIGH_SPEED, sync_timeouts counts it (State shows mode_commanded HF with mode HS); the
  request is not retried until the commanded mode changes value (an automatic shift: until the
  detector fires again). Meanwhile an HF command's tau_d is not applied (it is an M2 torque and
  the brake is open): the output coasts. "fault": FAULT.
* command filter: non-finite torque or unknown mode -> rejected (previous valid command stays,
  rejected_commands += 1); |torque| beyond the limit of the commanded mode's motor -> clamped
  (clamped_commands += 1). Commands stamped in the future are queued and applied when the clock
  reaches their stamp (the commander publishes ahead for deterministic lockstep runs).
* watchdogs: no valid command applied for command_timeout -> tau_d = 0, mode kept,
  command_stale (before the first command: tau_d = 0 and the mode the actuator is in at the
  first feedback, HF if its brake is engaged, else HS); no feedback for feedback_timeout ->
  FAULT (in "feedback" pacing also a gap of more than feedback_timeout between stamps).
* fail-safe: FAULT (latched until clear_fault) and DISABLED (not enabled, or no feedback yet)
  give zero torque, enable = False and the brake engaged. These are the only phases in which the
  brake may be requested while |w1| >= w_eps (the brake is power-off: it closes anyway). Leaving
  DISABLED (enable, clear_fault) resumes in the phase the brake is in (HF if engaged, else HS).

Velocities (estimator.py): w1, w2 are the driver's estimates from the encoder angles and the
drive's velocities (robust to drive velocity noise and count jitter); they are what State
reports, what every decision and loop uses. The brake is requested only when |w1| and its
one-period prediction are below w_eps - q (q = one M1 count per period, 3.14 rad/s on the
prototype: the estimate's resolution), and withdrawn when |w1| >= w_eps: the hysteresis q and
the smoothed estimate stop the request from chattering while w1 hovers around w_eps.

Faults (FAULTS.md has the table with the times). Every fault latches PHASE_FAULT and `fault`
(why) until clear_fault; `fault_reaction` says which of two reactions runs:
  REACTION_FAILSAFE  zero torque, enable = False, brake requested (power-off brake closes):
                     feedback missing, lost samples (> max_missing_samples in one gap, feedback
                     pacing), feedback sequence restarted (the drive restarted), max_rejected_
                     samples implausible samples in a row (encoder jump, stuck encoder,
                     non-finite), the drive disabled itself, M2 torque lost, sync timeout
                     ("fault" policy), brake not released.
  REACTION_HOLD      "M2 holds": brake request kept; M2 holds the output angle where the fault
                     struck (PD of bandwidth hold_gain on the HF inertia, eq. f1); M1 holds
                     w1 at 0 with the synchronisation loop (nullspace, sync_gain) in place of
                     the brake. For a brake that did not engage within engage_timeout (sensed;
                     unsensed: w1 not held at 0 once it should be locked), a brake that slips
                     (|w1| >= w_eps while engaged) and M1 torque lost. M1 must carry the
                     differential's reaction: with tau1 = 0 and the brake open a unit M2 torque
                     gives only R2 + h12*R2/(R1*h22) ~ 0.7 N*m at the output instead of
                     R2 = 474 (M2 just spins the light M1), so "zero M1 torque" could not hold
                     anything. A late brake then locks on w1 ~ 0 (smoothly).
  Samples that are implausible (angle beyond encoder_jump_ticks of the prediction, a stuck
  reading, non-finite values) are rejected and counted; the cycle is still answered, with the
  last accepted estimate (held), and max_rejected_samples in a row fault. M1-port torque
  residual (torque loss): the generalised momentum of the M1 coordinate, p = I1*w1 - (R2/R1)*I2*w2
  (row 2 of H*w, eq. f2), changes only by tau1 - (R2/R1)*tau2 - b1*w1 + (R2/R1)*b2*w2: an output
  contact or impact (row 1 of B) cannot excite it. Over TORQUE_RESIDUAL_WINDOW in HS and
  SYNCHRONIZING (brake open, not requested) its mismatch / window > torque_fault_threshold means
  a motor does not give the commanded torque: M1 (residual ~ -tau1) -> HOLD, M2 (~ +(R2/R1)*tau2)
  -> FAILSAFE.

Phase machine: every change goes through _goto() and is checked against TRANSITIONS below
(illegal ones are counted in `illegal_transitions`, which must stay 0; test_fuzz_controller.py).
"""
from __future__ import annotations

import math

from .contact import ContactDetector, window_samples
from .estimator import VelocityEstimator, velocity_quantum
from .model import MODE_HIGH_FORCE, MODE_HIGH_SPEED, DsdmModel
from .params import DriverParams, PlantParams

__all__ = [
    'ShiftController', 'ControllerOutput', 'CommandFilter', 'motor_torque_bounds',
    'nullspace_scale', 'contact_drop_floor',
    'PHASE_DISABLED', 'PHASE_HIGH_SPEED', 'PHASE_HIGH_FORCE', 'PHASE_SYNCHRONIZING',
    'PHASE_ENGAGING', 'PHASE_RELEASING', 'PHASE_FAULT', 'PHASE_NAMES',
    'COMMAND_ACCEPTED', 'COMMAND_CLAMPED', 'COMMAND_REJECTED',
    'FEEDBACK_ACCEPTED', 'FEEDBACK_DUPLICATE', 'FEEDBACK_REJECTED',
    'POLICY_STAY_HIGH_SPEED', 'POLICY_FAULT', 'TRANSITIONS', 'REACTION_NONE',
    'REACTION_FAILSAFE', 'REACTION_HOLD',
]

# Phases: the values of dsdm_msgs/msg/State.PHASE_* (test_controller checks they agree).
PHASE_DISABLED = 0
PHASE_HIGH_SPEED = 1
PHASE_HIGH_FORCE = 2
PHASE_SYNCHRONIZING = 3
PHASE_ENGAGING = 4
PHASE_RELEASING = 5
PHASE_FAULT = 6
PHASE_NAMES = {PHASE_DISABLED: 'DISABLED', PHASE_HIGH_SPEED: 'HIGH_SPEED',
               PHASE_HIGH_FORCE: 'HIGH_FORCE', PHASE_SYNCHRONIZING: 'SYNCHRONIZING',
               PHASE_ENGAGING: 'ENGAGING', PHASE_RELEASING: 'RELEASING', PHASE_FAULT: 'FAULT'}
_FAILSAFE_PHASES = (PHASE_DISABLED, PHASE_FAULT)

COMMAND_ACCEPTED = 0
COMMAND_CLAMPED = 1
COMMAND_REJECTED = 2

FEEDBACK_ACCEPTED = 0
FEEDBACK_DUPLICATE = 1   # same sequence as the last sample (lockstep re-publication): re-answer
FEEDBACK_REJECTED = 2

POLICY_STAY_HIGH_SPEED = 'stay_high_speed'
POLICY_FAULT = 'fault'

# The drive evaluates its torque-speed envelope at its own (true) speed, which differs from the
# feedback estimate by the velocity filter's lag and by the change within one period. Near the
# no-load speed, where the envelope binds, accelerations are small (the available torque is), so
# a few rad/s cover it: the envelope is evaluated this much faster than measured, so that what
# the driver commands is what the drive applies (no silent clipping of the nullspace term).
ENVELOPE_SPEED_MARGIN = 3.0       # [rad/s]
# Commands stamped further ahead than this are rejected (a clock mismatch would otherwise queue
# them for ever); the schedule commander publishes at most 10 s ahead.
COMMAND_MAX_LEAD = 10.0           # [s]
# Capacity of the queue of commands stamped in the future (COMMAND_QOS keeps 200).
COMMAND_QUEUE_SIZE = 256
# A feedback sequence that goes back by more than this is a restarted drive (its counter starts
# again from 0), by less a late (reordered) sample, which is dropped.
REORDER_WINDOW = 100
# The "M2 holds" position set-point never lags the output by more than this [rad]: 10 mrad
# at the PD's static stiffness I_HF*hold_gain^2 (198 N*m/rad at 30 1/s) is the 2 N*m the
# actuator can hold without the brake (R1*tau1_max): a late brake then does not make the hold
# drive the joint back further than that.
HOLD_MAX_ERROR = 0.010
# max_rejected_samples implausible samples within this window [s] fault.
REJECT_WINDOW = 1.0
# Half window of the M1-port torque residual [s] (two of them: 20 ms): long enough that encoder
# quantisation stays well below the threshold, short enough to catch a lost motor in ~10 ms.
TORQUE_RESIDUAL_WINDOW = 0.010

# The brake is requested below w_eps minus this many M1 counts per period (the resolution of
# the velocity estimate): the hysteresis between request and withdrawal (at w_eps).
REQUEST_MARGIN_COUNTS = 1.0

REACTION_NONE = ''
REACTION_FAILSAFE = 'failsafe'
REACTION_HOLD = 'hold'

# The documented phase transitions: {from: allowed to}. DISABLED is reachable from every phase
# (torque off, no feedback), FAULT from every phase but itself, and FAULT is left only by
# clear_fault (to DISABLED, which resumes in the phase the brake is in).
TRANSITIONS = {
    PHASE_DISABLED: frozenset({PHASE_HIGH_SPEED, PHASE_HIGH_FORCE, PHASE_FAULT}),
    PHASE_HIGH_SPEED: frozenset({PHASE_SYNCHRONIZING, PHASE_DISABLED, PHASE_FAULT}),
    PHASE_SYNCHRONIZING: frozenset({PHASE_HIGH_SPEED, PHASE_ENGAGING, PHASE_DISABLED,
                                    PHASE_FAULT}),
    PHASE_ENGAGING: frozenset({PHASE_SYNCHRONIZING, PHASE_HIGH_FORCE, PHASE_RELEASING,
                               PHASE_DISABLED, PHASE_FAULT}),
    PHASE_HIGH_FORCE: frozenset({PHASE_RELEASING, PHASE_ENGAGING, PHASE_SYNCHRONIZING,
                                 PHASE_DISABLED, PHASE_FAULT}),
    PHASE_RELEASING: frozenset({PHASE_HIGH_SPEED, PHASE_HIGH_FORCE, PHASE_SYNCHRONIZING,
                                PHASE_DISABLED, PHASE_FAULT}),
    PHASE_FAULT: frozenset({PHASE_DISABLED}),
}


def motor_torque_bounds(limit: float, stall: float, no_load: float, w: float,
                        margin: float = ENVELOPE_SPEED_MARGIN):
    """(low, high) torque a motor may be commanded at speed w: within +-limit and the linear
    torque-speed envelope (driving: stall*(1 - (|w| + margin)/no_load), braking: stall) that
    model.saturate_motor_torque applies in the drive."""
    drive = stall * (1.0 - (abs(w) + margin) / no_load)
    if drive < 0.0:
        drive = 0.0
    if drive > limit:
        drive = limit
    brake = stall if stall < limit else limit
    if w > margin:
        return -brake, drive
    if w < -margin:
        return -drive, brake
    return -drive, drive     # near standstill either sign may end up driving


def contact_drop_floor(plant: PlantParams, drv: DriverParams) -> float:
    """Smallest output-velocity drop [rad/s] the contact detector may use: the largest
    difference two output-velocity estimates w_o = w1/R1 + w2/R2 can show from the encoders
    alone, (1 + 2N) counts per period on each motor (estimator.py), twice:
    2*(1 + 2N)*(q1/R1 + q2/R2)*rate = 0.29 rad/s for ideal 2000-count encoders (N = 0), 0.86
    with +-1 count of jitter (N = 1, the default). The worst residual measured without contact
    over 10 seeds: 0.08 (clean), 0.46 (encoder_noise_ticks 1), 0.43 (velocity_noise 5 rad/s),
    0.66 (both), so driver.contact_velocity_drop (0.5) is raised to this floor when below."""
    n = 1 + 2 * drv.encoder_noise_ticks
    two_pi = 2.0 * math.pi
    return 2.0 * n * drv.control_rate * (two_pi / plant.m1_encoder_ticks / plant.r1 +
                                         two_pi / plant.m2_encoder_ticks / plant.r2)


def _near_envelope(tau: float, w: float, stall: float, no_load: float) -> bool:
    """tau drives (same sign as w) above 90 % of the linear envelope at |w|."""
    return tau * w > 0.0 and abs(tau) > 0.9 * stall * (1.0 - abs(w) / no_load)


def nullspace_scale(m1: float, n1: float, lo1: float, hi1: float,
                    m2: float, n2: float, lo2: float, hi2: float) -> float:
    """Largest alpha in [0, 1] with lo_i <= m_i + alpha*n_i <= hi_i (m_i already inside)."""
    a = 1.0
    if n1 > 0.0:
        a = min(a, (hi1 - m1) / n1)
    elif n1 < 0.0:
        a = min(a, (lo1 - m1) / n1)
    if n2 > 0.0:
        a = min(a, (hi2 - m2) / n2)
    elif n2 < 0.0:
        a = min(a, (lo2 - m2) / n2)
    return a if a > 0.0 else 0.0


class ControllerOutput:
    """Everything one control cycle produces (rewritten in place every cycle)."""

    __slots__ = (
        # to the hardware (ActuatorEffort)
        'm1_torque', 'm2_torque', 'brake_engage', 'enable', 'sequence',
        # state (State)
        'phase', 'mode', 'mode_commanded', 'brake_engaged', 'output_position',
        'output_velocity', 'm1_velocity', 'm2_velocity', 'm1_velocity_target', 'output_torque',
        'torque_commanded', 'command_stale', 'contact_detected', 'last_shift_duration',
        'last_sync_duration', 'last_release_duration', 'shift_count', 'fault',
        # counters (State + diagnostics)
        'rejected_commands', 'clamped_commands', 'rejected_feedback', 'duplicate_feedback',
        'nullspace_saturations', 'main_saturations', 'sync_timeouts', 'resyncs',
        'aborted_shifts', 'contacts_detected', 'auto_downshifts', 'downshift_count',
        'upshift_count', 'faults', 'nullspace_scale', 'command_queue_overflows',
        'shift_duration_max', 'shift_duration_sum', 'contact_residual', 'time',
        # faults and sensor robustness
        'fault_reaction', 'fault_time', 'feedback_restarts', 'lost_samples', 'feedback_gaps',
        'implausible_samples', 'stuck_samples', 'nonfinite_samples', 'held_samples',
        'illegal_transitions', 'torque_residual', 'estimator_resets', 'encoder_rebases',
    )

    def __init__(self):
        nan = math.nan
        self.m1_torque = 0.0
        self.m2_torque = 0.0
        self.brake_engage = True
        self.enable = False
        self.sequence = 0
        self.phase = PHASE_DISABLED
        self.mode = MODE_HIGH_FORCE
        self.mode_commanded = MODE_HIGH_FORCE
        self.brake_engaged = True
        self.output_position = nan
        self.output_velocity = nan
        self.m1_velocity = nan
        self.m2_velocity = nan
        self.m1_velocity_target = nan
        self.output_torque = 0.0
        self.torque_commanded = 0.0
        self.command_stale = True
        self.contact_detected = False
        self.last_shift_duration = nan
        self.last_sync_duration = nan
        self.last_release_duration = nan
        self.shift_count = 0
        self.fault = ''
        self.rejected_commands = 0
        self.clamped_commands = 0
        self.rejected_feedback = 0
        self.duplicate_feedback = 0
        self.nullspace_saturations = 0
        self.main_saturations = 0
        self.sync_timeouts = 0
        self.resyncs = 0
        self.aborted_shifts = 0
        self.contacts_detected = 0
        self.auto_downshifts = 0
        self.downshift_count = 0
        self.upshift_count = 0
        self.faults = 0
        self.nullspace_scale = 1.0
        self.command_queue_overflows = 0
        self.shift_duration_max = nan
        self.shift_duration_sum = 0.0
        self.contact_residual = nan
        self.time = nan
        self.fault_reaction = REACTION_NONE
        self.fault_time = nan
        self.feedback_restarts = 0
        self.lost_samples = 0          # sequence gaps seen (realtime: also samples superseded
        #                                before the loop took them)
        self.feedback_gaps = 0         # gaps (sequence jumps > 1)
        self.implausible_samples = 0   # encoder jump beyond encoder_jump_ticks
        self.stuck_samples = 0         # repeated reading while moving
        self.nonfinite_samples = 0
        self.held_samples = 0          # cycles answered with the held estimate
        self.illegal_transitions = 0   # phase changes outside TRANSITIONS (must stay 0)
        self.torque_residual = nan     # last M1-port torque residual [N*m]
        self.estimator_resets = 0
        self.encoder_rebases = 0       # persistent count offsets taken over (see estimator)


class CommandFilter:
    """Validates (tau_d, k_d, p_o) commands and queues those stamped in the future.

    submit() checks a command as it arrives: non-finite torque or a mode other than
    MODE_HIGH_SPEED / MODE_HIGH_FORCE -> rejected (counted; nothing changes); |torque| above
    the limit of that mode's motor -> clamped (counted); an expected impulse whose set-point
    w1_d would exceed M1's no-load speed -> clamped (counted); non-finite impulse = none (NaN).
    apply_due(t) applies, in stamp order, every queued command whose stamp is <= t; the last
    one applied is the command in force, and its application time feeds the command watchdog.
    """

    __slots__ = ('m1_limit', 'm2_limit', 'max_impulse', 'torque', 'mode', 'expected_impulse',
                 't_applied', 'rejected', 'clamped', 'overflows', 'ever_applied',
                 '_qt', '_qtorque', '_qmode', '_qimp', '_qn')

    def __init__(self, m1_limit: float, m2_limit: float, max_impulse: float):
        self.m1_limit = m1_limit
        self.m2_limit = m2_limit
        self.max_impulse = max_impulse
        self.torque = 0.0
        self.mode = MODE_HIGH_FORCE   # before any command: see ShiftController.set_feedback
        self.expected_impulse = math.nan
        self.t_applied = -math.inf
        self.ever_applied = False
        self.rejected = 0
        self.clamped = 0
        self.overflows = 0
        n = COMMAND_QUEUE_SIZE
        self._qt = [0.0] * n
        self._qtorque = [0.0] * n
        self._qmode = [0] * n
        self._qimp = [0.0] * n
        self._qn = 0

    def set_limits(self, m1_limit: float, m2_limit: float) -> None:
        self.m1_limit = m1_limit
        self.m2_limit = m2_limit

    def clear_queue(self) -> None:
        self._qn = 0

    @property
    def queued(self) -> int:
        return self._qn

    def submit(self, t_now: float, t_effect: float, torque: float, mode: int,
               expected_impulse: float) -> int:
        """Validate one command; queue it for t_effect (NaN or <= t_now: apply at the next
        step). Returns COMMAND_ACCEPTED, COMMAND_CLAMPED or COMMAND_REJECTED."""
        if (mode != MODE_HIGH_SPEED and mode != MODE_HIGH_FORCE) or not math.isfinite(torque):
            self.rejected += 1
            return COMMAND_REJECTED
        if t_effect == t_effect and t_effect - t_now > COMMAND_MAX_LEAD:
            self.rejected += 1
            return COMMAND_REJECTED
        status = COMMAND_ACCEPTED
        limit = self.m1_limit if mode == MODE_HIGH_SPEED else self.m2_limit
        if torque > limit:
            torque = limit
            status = COMMAND_CLAMPED
        elif torque < -limit:
            torque = -limit
            status = COMMAND_CLAMPED
        if not math.isfinite(expected_impulse):
            expected_impulse = math.nan
        elif expected_impulse > self.max_impulse:
            expected_impulse = self.max_impulse
            status = COMMAND_CLAMPED
        elif expected_impulse < -self.max_impulse:
            expected_impulse = -self.max_impulse
            status = COMMAND_CLAMPED
        if status == COMMAND_CLAMPED:
            self.clamped += 1
        if t_effect != t_effect or t_effect < t_now:
            t_effect = t_now
        self._enqueue(t_now, t_effect, torque, mode, expected_impulse)
        return status

    def _enqueue(self, t_now, t_effect, torque, mode, impulse):
        qt = self._qt
        if self._qn == COMMAND_QUEUE_SIZE:
            # full: the earliest command takes effect now to make room (counted)
            self._apply(0, t_now)
            self._pop_front(1)
            self.overflows += 1
        # insertion in stamp order (normally appended at the end)
        i = self._qn
        while i > 0 and qt[i - 1] > t_effect:
            qt[i] = qt[i - 1]
            self._qtorque[i] = self._qtorque[i - 1]
            self._qmode[i] = self._qmode[i - 1]
            self._qimp[i] = self._qimp[i - 1]
            i -= 1
        qt[i] = t_effect
        self._qtorque[i] = torque
        self._qmode[i] = mode
        self._qimp[i] = impulse
        self._qn += 1

    def _apply(self, i, t):
        self.torque = self._qtorque[i]
        self.mode = self._qmode[i]
        self.expected_impulse = self._qimp[i]
        self.t_applied = t
        self.ever_applied = True

    def _pop_front(self, k):
        n = self._qn
        for j in range(k, n):
            self._qt[j - k] = self._qt[j]
            self._qtorque[j - k] = self._qtorque[j]
            self._qmode[j - k] = self._qmode[j]
            self._qimp[j - k] = self._qimp[j]
        self._qn = n - k

    def apply_due(self, t: float) -> bool:
        """Apply every queued command with stamp <= t; True if any was applied."""
        k = 0
        while k < self._qn and self._qt[k] <= t:
            k += 1
        if k == 0:
            return False
        self._apply(k - 1, t)
        self._pop_front(k)
        return True


class ShiftController:
    """The seed's actuator-level controller for one DSDM (see the module docstring)."""

    def __init__(self, plant: PlantParams, drv: DriverParams):
        self.plant = plant
        self.model = DsdmModel(plant)
        self.out = ControllerOutput()
        max_impulse = abs(plant.m1_no_load_speed / self.model.prep_gain)
        self.filter = CommandFilter(drv.m1_torque_limit, drv.m2_torque_limit, max_impulse)
        self.detector = ContactDetector(window_samples(drv.contact_window, drv.control_rate),
                                        drv.contact_velocity_drop, drv.contact_min_speed)
        self.est1 = VelocityEstimator(plant.m1_encoder_ticks)
        self.est2 = VelocityEstimator(plant.m2_encoder_ticks)
        self._res_p = [0.0] * 3
        self._res_f = [0.0] * 3
        self._res_n = 0
        self._res_mom = self._res_int = 0.0
        self.drv = drv
        self.set_params(drv)
        self.phase = PHASE_DISABLED
        self.on_transition = None     # optional hook(t, from_phase, to_phase) (tests)
        self._t_now = math.nan
        # feedback
        self._fb_valid = False
        self._fb_new = False
        self._t_fb = -math.inf
        self._q1 = self._w1 = self._q2 = self._w2 = 0.0
        self._fb_brake = True
        self._fb_sensed = False
        self._fb_drive = False
        self._seq = -1                # last accepted sample
        self._answer_seq = -1         # sample the next effort answers (accepted or held)
        self.held_sample = False      # the last set_feedback() rejected an in-order sample:
        #                               the caller still answers it (step() holds)
        self._rejects_in_row = 0
        self._reject_times = [-math.inf]
        self._reject_i = 0
        self._last_jump_seq = -1      # sequence of the last sample rejected as a jump
        self._fb_estimated = False
        self._w1_pred = 0.0           # w1 predicted one period ahead [rad/s]
        # brake request / belief
        self._request = True
        self._t_request_edge = -math.inf
        self._belief = True
        self._drive_seen_enabled = False
        # shift bookkeeping
        self._t_shift_request = math.nan
        self._t_brake_request = math.nan
        self._t_release_request = math.nan
        self._auto_latched = False
        self._auto_latch_mode = MODE_HIGH_SPEED
        self._inhibit = False          # sync timeout (stay_high_speed): no retry ...
        self._inhibit_mode = MODE_HIGH_FORCE   # ... until the commanded mode changes value
        self._contact_active = False
        self._q1_lock = 0.0            # M1 angle when HIGH_FORCE was entered [rad]
        # fault reaction state
        self._hold = False             # REACTION_HOLD running
        self._q_hold = 0.0             # output angle the hold keeps [rad]
        # torques commanded for the interval that ends at the next sample
        self._tau1_prev = 0.0
        self._tau2_prev = 0.0
        self._torque_on = False
        # detector prediction for the interval that ends at the next sample
        self._a_pred = 0.0

    # ---- parameters -------------------------------------------------------------------------
    def set_params(self, drv: DriverParams) -> None:
        """Apply (runtime-changeable) driver parameters; validation is params.py's job."""
        self.drv = drv
        self.filter.set_limits(drv.m1_torque_limit, drv.m2_torque_limit)
        n = window_samples(drv.contact_window, drv.control_rate)
        if n != self.detector.n:
            self.detector.resize(n)
        p = self.plant
        self.detector.set_thresholds(max(drv.contact_velocity_drop,
                                         contact_drop_floor(p, drv)), drv.contact_min_speed)
        self._m1_limit, self._m2_limit = drv.m1_torque_limit, drv.m2_torque_limit
        self._release_timeout = drv.engage_timeout + p.brake_release_delay
        self._period = 1.0 / drv.control_rate
        # a locked M1 has "moved" when its angle changed by more than twice the count band
        self._slip_angle = 2.0 * (1 + 2 * drv.encoder_noise_ticks) * self.est1.q
        self.est1.set_params(drv.encoder_noise_ticks, drv.encoder_jump_ticks)
        self.est2.set_params(drv.encoder_noise_ticks, drv.encoder_jump_ticks)
        # request below w_eps - REQUEST_MARGIN_COUNTS M1 counts per period: the hysteresis
        # against chatter
        self.w_request = drv.w_eps - REQUEST_MARGIN_COUNTS * velocity_quantum(
            p.m1_encoder_ticks, drv.control_rate)
        n = 2 * max(1, int(round(TORQUE_RESIDUAL_WINDOW * drv.control_rate))) + 1
        if n != len(self._res_p):
            self._res_p = [0.0] * n
            self._res_f = [0.0] * n
        self._res_n = 0

    # ---- inputs -------------------------------------------------------------------------------
    def submit_command(self, t_now: float, t_effect: float, torque: float, mode: int,
                       expected_impulse: float = math.nan) -> int:
        """A command from dsdm/command; t_effect = its stamp on the controller clock (NaN: now)."""
        return self.filter.submit(t_now, t_effect, torque, mode, expected_impulse)

    def set_feedback(self, t: float, m1_position: float, m1_velocity: float,
                     m2_position: float, m2_velocity: float, brake_engaged: bool,
                     brake_sensed: bool, drive_enabled: bool, sequence: int) -> int:
        """One ActuatorFeedback sample taken at time t. Returns FEEDBACK_ACCEPTED,
        FEEDBACK_DUPLICATE (same sequence as the last: the caller re-answers it) or
        FEEDBACK_REJECTED: out of order (older sequence while running: not answered), or
        in order but unusable (non-finite, implausible jump, stuck encoder): counted, and
        `held_sample` is True: the caller runs step() anyway, which answers this sequence
        with the last accepted estimate; max_rejected_samples in a row fault."""
        o = self.out
        drv = self.drv
        self.held_sample = False
        self._t_now = t
        running = self.phase not in _FAILSAFE_PHASES
        restarted = False
        if self._fb_valid:
            if sequence == self._seq:
                o.duplicate_feedback += 1
                return FEEDBACK_DUPLICATE
            if sequence < self._seq:
                if running and self._seq - sequence <= REORDER_WINDOW:
                    o.rejected_feedback += 1       # late (reordered): a newer one is in force
                    return FEEDBACK_REJECTED
                # the counter went back: the drive or its bridge restarted
                restarted = True
                o.feedback_restarts += 1
                if running:
                    self._set_fault(f'feedback sequence restarted ({self._seq} -> {sequence}): '
                                    'the drive or its bridge restarted', REACTION_FAILSAFE)
                self.est1.reset()
                self.est2.reset()
                self._res_n = 0
            else:
                gap = sequence - max(self._seq, self._answer_seq) - 1
                if gap > 0:
                    o.lost_samples += gap
                    o.feedback_gaps += 1
                    self._res_n = 0
                    if drv.pacing == 'feedback' and gap > drv.max_missing_samples and running:
                        self._set_fault(f'lost {gap} feedback sample(s) (sequence '
                                        f'{max(self._seq, self._answer_seq)} -> {sequence}; '
                                        f'max_missing_samples {drv.max_missing_samples})',
                                        REACTION_FAILSAFE)
                        running = False
                if drv.pacing == 'feedback' and t - self._t_fb > drv.feedback_timeout \
                        and running:
                    # "feedback" pacing: t is the sample's stamp, so this is a gap in the
                    # samples. (In "realtime" pacing t is the loop's receive time, and a late
                    # loop is an overrun, not missing feedback; step()'s watchdog covers it.)
                    self._set_fault(f'feedback gap of {1e3 * (t - self._t_fb):.1f} ms '
                                    f'(> feedback_timeout {1e3 * drv.feedback_timeout:.0f} ms)',
                                    REACTION_FAILSAFE)
        # sample period from the sequence numbers (stamps may jitter or be garbage)
        if self._fb_valid and not restarted and sequence > self._seq:
            dt = (sequence - self._seq) * self._period
        else:
            dt = 0.0
        e1, e2 = self.est1, self.est2
        bad = ''
        rebased = False
        jumped = self._last_jump_seq
        self._last_jump_seq = -1
        if not (math.isfinite(m1_position) and math.isfinite(m1_velocity) and
                math.isfinite(m2_position) and math.isfinite(m2_velocity)):
            o.nonfinite_samples += 1
            bad = 'non-finite values'
        else:
            stuck1 = e1.stuck(m1_position, m1_velocity, self._period)
            stuck2 = e2.stuck(m2_position, m2_velocity, self._period)
            if stuck1 or stuck2:
                o.stuck_samples += 1
                bad = ('M1' if stuck1 else 'M2') + ' encoder stuck (a repeated reading while ' \
                    'moving)'
            elif dt > 0.0:
                k = dt / self._period
                # right after a rejected jump: does this sample continue the jumped reading
                # (one period on) rather than come back to the old track?
                after_jump = jumped >= 0 and jumped == sequence - 1
                back = abs(m1_position - (e1.theta + e1.w * dt)) <= e1.jump and \
                    abs(m2_position - (e2.theta + e2.w * dt)) <= e2.jump
                if after_jump and not back and e1.follows_raw(m1_position, self._period) and \
                        e2.follows_raw(m2_position, self._period):
                    # the count offset persists (counts lost or gained for good): re-base,
                    # the velocity stays continuous, the angle takes the offset
                    off1, off2 = e1.rebase(), e2.rebase()
                    self._q_hold += off1 / self.model.r1 + off2 / self.model.r2
                    self._q1 += off1
                    self._q2 += off2
                    self._q1_lock += off1
                    o.encoder_rebases += 1
                    dt = self._period
                    rebased = True
                elif not (e1.plausible(m1_position, dt, k) and
                          e2.plausible(m2_position, dt, k)):
                    o.implausible_samples += 1
                    j1 = (m1_position - (e1.theta + e1.w * dt)) / e1.q
                    j2 = (m2_position - (e2.theta + e2.w * dt)) / e2.q
                    bad = (f'M1 encoder jump of {j1:.0f} counts'
                           if not e1.plausible(m1_position, dt, k)
                           else f'M2 encoder jump of {j2:.0f} counts')
                    self._last_jump_seq = sequence
            e1.note_raw(m1_position, m1_velocity)
            e2.note_raw(m2_position, m2_velocity)
        if bad and self._fb_valid and not restarted:
            o.rejected_feedback += 1
            o.held_samples += 1
            self._rejects_in_row += 1
            self._answer_seq = sequence
            self._t_fb = t          # the link is alive; the data is not usable
            self.held_sample = True
            self._res_n = 0
            # max_rejected_samples within REJECT_WINDOW: the oldest of the last N is recent
            ring = self._reject_times
            n = drv.max_rejected_samples
            if len(ring) != n:
                ring = self._reject_times = [-math.inf] * n
                self._reject_i = 0
            ring[self._reject_i % n] = t
            self._reject_i += 1
            recent = t - ring[self._reject_i % n] <= REJECT_WINDOW
            if recent and self.phase != PHASE_FAULT:
                self._set_fault(f'{n} implausible feedback samples within '
                                f'{REJECT_WINDOW:g} s (last: {bad}; max_rejected_samples '
                                f'{n})', REACTION_FAILSAFE)
            elif recent and self._hold:
                self._hold = False             # no measurement to hold with: fail-safe
                o.fault_reaction = REACTION_FAILSAFE
            return FEEDBACK_REJECTED
        if bad:
            # nothing usable yet (first sample, or right after a restart): not answered
            o.rejected_feedback += 1
            return FEEDBACK_REJECTED
        if rebased:
            self._res_n = 0
        self._rejects_in_row = 0
        w1_prev = self._w1
        had = self._fb_valid and not restarted and dt > 0.0
        r0 = e1.resets + e2.resets
        w1 = e1.update(m1_position, m1_velocity, dt)
        w2 = e2.update(m2_position, m2_velocity, dt)
        o.estimator_resets += e1.resets + e2.resets - r0
        self._fb_estimated = had     # a velocity from the encoders, not only the drive's
        if had:
            # one-period linear extrapolation of w1 (the brake acts between samples)
            self._w1_pred = w1 + (w1 - w1_prev) * (self._period / dt)
            self._residual_update(m1_position, m2_position, m1_position - self._q1,
                                  m2_position - self._q2, dt)
        else:
            self._w1_pred = w1
            self._res_n = 0
        if not self._fb_valid and not self.filter.ever_applied:
            # until the first valid command the driver holds the mode the actuator is in (a
            # disabled drive has its power-off brake closed: HIGH_FORCE)
            self.filter.mode = MODE_HIGH_FORCE if (brake_engaged or not drive_enabled) \
                else MODE_HIGH_SPEED
        self._t_fb = t
        self._q1, self._w1, self._q2, self._w2 = m1_position, w1, m2_position, w2
        self._fb_brake = bool(brake_engaged)
        self._fb_sensed = bool(brake_sensed)
        self._fb_drive = bool(drive_enabled)
        self._seq = sequence
        self._answer_seq = sequence
        self._fb_valid = True
        self._fb_new = True
        return FEEDBACK_ACCEPTED

    def count_rejected_feedback(self) -> None:
        """A feedback sample that could not even be decoded (counted with the others)."""
        self.out.rejected_feedback += 1

    def clear_fault(self, t: float):
        """~/clear_fault: (ok, message). Refused while the feedback is still missing."""
        if self.phase != PHASE_FAULT:
            return True, 'no fault to clear'
        if not self._fb_valid or t - self._t_fb > self.drv.feedback_timeout:
            return False, 'feedback still missing: the fault stays latched'
        if self._rejects_in_row:
            return False, 'the feedback is still implausible: the fault stays latched'
        self._reject_times = [-math.inf] * len(self._reject_times)
        reason = self.out.fault
        self._goto(PHASE_DISABLED, t)   # the next step resumes from the brake state
        self.out.fault = ''
        self.out.fault_reaction = REACTION_NONE
        self._hold = False
        self._auto_latched = False
        self._inhibit = False
        self._contact_active = False
        self._res_n = 0
        self.detector.reset()
        return True, f'cleared: {reason}'

    def fault(self, reason: str) -> None:
        """Latch a fault from outside (e.g. the node's wall-clock feedback watchdog)."""
        self._set_fault(reason, REACTION_FAILSAFE)

    # ---- internals -----------------------------------------------------------------------------
    def _goto(self, phase: int, t: float = math.nan) -> None:
        """Every phase change: checked against TRANSITIONS (illegal ones are counted)."""
        old = self.phase
        if phase == old:
            return
        if phase not in TRANSITIONS[old]:
            self.out.illegal_transitions += 1
        self.phase = phase
        if phase == PHASE_HIGH_FORCE:
            self._q1_lock = self._q1          # M1's angle where the brake holds it
        if self.on_transition is not None:
            self.on_transition(self._t_now if t != t else t, old, phase)

    def _set_fault(self, reason: str, reaction: str = REACTION_FAILSAFE) -> None:
        if self.phase != PHASE_FAULT:
            hold = reaction == REACTION_HOLD and self._fb_valid
            self._goto(PHASE_FAULT)
            self.out.fault = reason
            self.out.fault_reaction = REACTION_HOLD if hold else REACTION_FAILSAFE
            self.out.fault_time = self._t_now
            self.out.faults += 1
            self._contact_active = False
            self._hold = hold
            # hold the output where it is now
            self._q_hold = self._q1 / self.model.r1 + self._q2 / self.model.r2

    def _brake_belief(self, t: float) -> bool:
        if not self._fb_drive:
            return True           # power-off brake: a disabled drive has it closed
        if self._fb_sensed:
            return self._fb_brake
        p = self.plant
        if self._request:
            if t - self._t_request_edge >= p.brake_engage_delay:
                self._belief = True
        elif t - self._t_request_edge >= p.brake_release_delay:
            self._belief = False
        return self._belief

    def _resume_phase(self, engaged: bool) -> int:
        """Phase to continue in after DISABLED (enable, clear_fault, first feedback): the one
        the brake is in; the target mode then shifts as usual (an open brake that the
        fail-safe had requested is simply not requested any more)."""
        self.detector.reset()
        return PHASE_HIGH_FORCE if engaged else PHASE_HIGH_SPEED

    def _enter_sync(self, t):
        self._t_shift_request = t
        return PHASE_SYNCHRONIZING

    def _residual_update(self, q1: float, q2: float, dq1: float, dq2: float,
                         dt: float) -> None:
        """M1-port torque residual at the angle level (module doc), on accepted consecutive
        samples in HS / SYNCHRONIZING. Q = I1*theta1 - (R2/R1)*I2*theta2 is the integral of
        the M1-port momentum p (row 2 of H*w), whose rate is the M1-port torque
        F = tau1 - (R2/R1)*tau2 - b1*w1 + (R2/R1)*b2*w2 (no output contact term: row 2 of B).
        So the second difference of Q over two windows of m samples equals the double integral
        of F, which the driver knows from the torques it commanded (held over each period) and
        the encoder increments (damping): no velocity estimate, hence no lag and no drive
        velocity noise; quantisation gives (R2/R1)*I2*q*few / (mT)^2 ~ 2e-3 N*m for 2000-count
        encoders and m*T = 10 ms."""
        p = self.plant
        if not (self._torque_on and self.phase in (PHASE_HIGH_SPEED, PHASE_SYNCHRONIZING)
                and self.drv.torque_fault_threshold > 0.0 and dt > 0.0) or \
                _near_envelope(self._tau1_prev, self._w1, p.m1_stall_torque,
                               p.m1_no_load_speed) or \
                _near_envelope(self._tau2_prev, self._w2, p.m2_stall_torque,
                               p.m2_no_load_speed):
            # (a drive rightly gives less than commanded where its torque-speed envelope,
            # evaluated at its own speed during the period, binds: not a lost motor)
            self._res_n = 0
            return
        k = p.r2 / p.r1
        q_m = p.i1 * q1 - k * p.i2 * q2
        f = (self._tau1_prev - k * self._tau2_prev) * dt - p.b1 * dq1 + k * p.b2 * dq2
        size = len(self._res_p)            # 2m + 1
        if self._res_n == 0:
            self._res_mom = 0.0            # integral of F since the window origin [N*m*s]
            self._res_int = 0.0            # its integral [N*m*s^2]
        else:
            self._res_int += dt * (self._res_mom + 0.5 * f)
            self._res_mom += f
        i = self._res_n % size
        self._res_p[i] = q_m
        self._res_f[i] = self._res_int
        self._res_n += 1
        if self._res_n < size:
            return
        m = (size - 1) // 2
        i1 = (self._res_n - 1 - m) % size
        i2 = self._res_n % size            # oldest = 2m samples back
        d2q = q_m - 2.0 * self._res_p[i1] + self._res_p[i2]
        d2s = self._res_int - 2.0 * self._res_f[i1] + self._res_f[i2]
        w = m * self._period
        r = (d2q - d2s) / (w * w)
        self.out.torque_residual = r
        thr = self.drv.torque_fault_threshold
        if abs(r) > thr:
            # which motor: a lost tau1 gives r ~ -tau1*x, a lost tau2 r ~ +(R2/R1)*tau2*x with
            # 0 < x <= 1 (the share of the windows since the loss): the motor for which x is
            # in (0, 1.2] (the larger torque if both); neither: unknown -> fail-safe
            t1, t2 = -self._tau1_prev, k * self._tau2_prev
            x1 = r / t1 if t1 != 0.0 else -1.0
            x2 = r / t2 if t2 != 0.0 else -1.0
            ok1, ok2 = 0.0 < x1 <= 1.2, 0.0 < x2 <= 1.2
            if ok1 and ok2:
                ok1 = abs(t1) >= abs(t2)
                ok2 = not ok1
            which = 'M1' if ok1 else ('M2' if ok2 else 'M1 or M2')
            self._set_fault(f'{which} does not give its torque: M1-port torque residual '
                            f'{r:+.4f} N*m over {2e3 * w:.0f} ms (torque_fault_threshold '
                            f'{thr:g} N*m; commanded tau1 {self._tau1_prev:+.4f}, tau2 '
                            f'{self._tau2_prev:+.4f} N*m)',
                            REACTION_HOLD if ok1 else REACTION_FAILSAFE)

    # ---- the cycle --------------------------------------------------------------------------
    def step(self, t: float, enable: bool) -> ControllerOutput:
        o = self.out
        drv = self.drv
        m = self.model
        o.time = t
        self._t_now = t
        f = self.filter
        f.apply_due(t)

        # watchdogs
        if self._fb_valid and t - self._t_fb > drv.feedback_timeout:
            if self.phase not in _FAILSAFE_PHASES:
                self._set_fault(f'no feedback for {1e3 * (t - self._t_fb):.1f} ms '
                                f'(feedback_timeout {1e3 * drv.feedback_timeout:.0f} ms)')
            elif self._hold:
                self._hold = False            # nothing to hold with: fail-safe
                o.fault_reaction = REACTION_FAILSAFE
        stale = not f.ever_applied or (t - f.t_applied) > drv.command_timeout
        tau_d = 0.0 if stale else f.torque
        mode_cmd = f.mode
        if self._auto_latched and mode_cmd != self._auto_latch_mode:
            self._auto_latched = False
        if self._inhibit and mode_cmd != self._inhibit_mode:
            self._inhibit = False

        w1, w2 = self._w1, self._w2
        engaged = self._brake_belief(t)
        new_fb = self._fb_new
        self._fb_new = False

        if not (enable and self._fb_valid) and self.phase != PHASE_FAULT:
            self._goto(PHASE_DISABLED, t)
        if self.phase == PHASE_DISABLED and enable and self._fb_valid:
            self._goto(self._resume_phase(engaged), t)
        if self.phase not in _FAILSAFE_PHASES:
            if self._fb_drive:
                self._drive_seen_enabled = True
            elif self._drive_seen_enabled:
                self._set_fault('the drive disabled itself (its effort watchdog tripped or it '
                                'lost power): brake closed without a synchronised shift')
        else:
            self._drive_seen_enabled = False
        if self._hold and not enable:
            self._hold = False                # ~/enable false / inactive: fail-safe
            o.fault_reaction = REACTION_FAILSAFE

        # target mode: commanded, or HF latched by a contact
        target = MODE_HIGH_FORCE if (mode_cmd == MODE_HIGH_FORCE or self._auto_latched) \
            else MODE_HIGH_SPEED
        if self._inhibit and not self._auto_latched:
            target = MODE_HIGH_SPEED

        # contact detector (steady HS only, on new samples whose velocity the encoders
        # confirm: not on the first sample after a start, which has only the drive's velocity)
        fired = False
        if self.phase == PHASE_HIGH_SPEED and new_fb and self._fb_estimated:
            w_o = m.output_velocity(w1, w2)
            fired = self.detector.update(t, w_o, self._a_pred)
            o.contact_residual = self.detector.residual
            if fired:
                o.contacts_detected += 1
                if drv.auto_downshift_on_contact and target == MODE_HIGH_SPEED:
                    self._auto_latched = True
                    self._auto_latch_mode = mode_cmd
                    self._contact_active = True
                    o.auto_downshifts += 1
                    target = MODE_HIGH_FORCE

        # phase machine (a few passes so that e.g. HS -> SYNC -> ENGAGING can happen at once)
        w_req = self.w_request
        for _ in range(3):
            ph = self.phase
            if ph == PHASE_HIGH_SPEED:
                if target == MODE_HIGH_FORCE:
                    self._goto(self._enter_sync(t), t)
            elif ph == PHASE_SYNCHRONIZING:
                if target == MODE_HIGH_SPEED:
                    self._goto(PHASE_HIGH_SPEED, t)
                    o.aborted_shifts += 1
                    self._contact_active = False
                    self.detector.reset()
                elif abs(w1) < w_req and abs(self._w1_pred) < w_req:
                    self._goto(PHASE_ENGAGING, t)
                    self._t_brake_request = t
                    o.last_sync_duration = t - self._t_shift_request
                elif t - self._t_shift_request > drv.sync_timeout:
                    o.sync_timeouts += 1
                    if drv.sync_timeout_policy == POLICY_FAULT:
                        self._set_fault(f'sync timeout: |w1| = {abs(w1):.1f} rad/s still >= '
                                        f'{w_req:.3g} rad/s (w_eps {drv.w_eps:g} minus one '
                                        f'count per period) after {drv.sync_timeout:g} s')
                    else:
                        self._goto(PHASE_HIGH_SPEED, t)
                        o.aborted_shifts += 1
                        self._auto_latched = False
                        self._contact_active = False
                        self._inhibit = True
                        self._inhibit_mode = mode_cmd
                        target = MODE_HIGH_SPEED
                        self.detector.reset()
            elif ph == PHASE_ENGAGING:
                if target == MODE_HIGH_SPEED:
                    self._goto(PHASE_RELEASING, t)
                    self._t_release_request = t
                    o.aborted_shifts += 1
                    self._contact_active = False
                elif abs(w1) >= drv.w_eps and not engaged:
                    # never keep the brake requested while M1 turns: withdraw, re-synchronise
                    self._goto(PHASE_SYNCHRONIZING, t)
                    o.resyncs += 1
                elif engaged:
                    self._goto(PHASE_HIGH_FORCE, t)
                    d = t - self._t_shift_request
                    o.last_shift_duration = d
                    o.shift_duration_sum += d
                    if not d <= o.shift_duration_max:   # also when NaN
                        o.shift_duration_max = d
                    o.shift_count += 1
                    o.downshift_count += 1
                    self._contact_active = False
                elif t - self._t_brake_request > drv.engage_timeout:
                    self._set_fault(f'brake not engaged {1e3 * drv.engage_timeout:.0f} ms after '
                                    'the request (engage_timeout): M2 holds the output, M1 '
                                    'holds w1 at 0, brake still requested', REACTION_HOLD)
            elif ph == PHASE_HIGH_FORCE:
                if target == MODE_HIGH_SPEED:
                    self._goto(PHASE_RELEASING, t)
                    self._t_release_request = t
                elif not engaged:
                    # the brake opened by itself: request it again (engage_timeout applies)
                    self._t_brake_request = t
                    self._t_shift_request = t
                    self._goto(PHASE_ENGAGING if abs(w1) < w_req else PHASE_SYNCHRONIZING, t)
                elif new_fb and abs(self._q1 - self._q1_lock) > self._slip_angle:
                    # engaged (sensed, or assumed after engage_delay) but M1 has turned by
                    # more than count jitter explains since the brake locked it
                    what = ('slips' if self._fb_sensed else
                            'does not hold M1 (unsensed: w1 not held at 0)')
                    moved = (self._q1 - self._q1_lock) / self.est1.q
                    self._set_fault(f'brake {what}: M1 turned {moved:+.0f} counts (w1 '
                                    f'{w1:+.1f} rad/s) while engaged: M2 holds the output, M1 '
                                    'holds w1 at 0, brake still requested', REACTION_HOLD)
            elif ph == PHASE_RELEASING:
                if target == MODE_HIGH_FORCE:
                    if engaged:
                        self._goto(PHASE_HIGH_FORCE, t)
                    else:
                        self._goto(self._enter_sync(t), t)
                elif not engaged:
                    self._goto(PHASE_HIGH_SPEED, t)
                    o.last_release_duration = t - self._t_release_request
                    o.shift_count += 1
                    o.upshift_count += 1
                    self.detector.reset()
                elif t - self._t_release_request > self._release_timeout:
                    self._set_fault(f'brake not released {1e3 * self._release_timeout:.0f} ms '
                                    'after the request')
            if self.phase == ph:
                break

        # torques of this phase
        ph = self.phase
        nan = math.nan
        p = self.plant
        tau1 = tau2 = 0.0
        w1_target = nan
        gain = 0.0
        hold = ph == PHASE_FAULT and self._hold
        hs_command = mode_cmd == MODE_HIGH_SPEED   # tau_d is an M1 torque (else an M2 torque)
        if ph == PHASE_HIGH_SPEED:
            # eq. torquerooting, k = HS. An HF command held off by a sync timeout
            # (stay_high_speed) gets no main torque: its tau_d is for M2, brake closed.
            if hs_command:
                tau1 = tau_d
            if drv.preparation_enabled:
                w1_target = m.preparation_setpoint(f.expected_impulse)
                gain = drv.preparation_gain
        elif ph == PHASE_SYNCHRONIZING or ph == PHASE_ENGAGING:
            # the main loop goes on with the torque of the command in force, on its motor:
            # an HS command (contact-triggered shift) keeps pushing with M1 (against the
            # contact, which takes it), an HF command's tau_d goes to M2 (in free motion an
            # M2-sized tau_d on M1 would spin M1 up faster than the nullspace can slow it)
            if hs_command:
                tau1 = tau_d
            else:
                tau2 = tau_d
            w1_target = 0.0
            gain = drv.sync_gain
        elif ph == PHASE_HIGH_FORCE:
            tau2 = tau_d
        elif ph == PHASE_RELEASING:
            if hs_command:
                tau1 = tau_d      # ready for the release; the brake still takes it meanwhile
        elif hold:
            # "M2 holds": PD on the output angle through M2 on the HF inertia (eq. f1 with
            # w1 held at 0), critically damped at hold_gain; M1 holds w1 at 0 (nullspace)
            c = drv.hold_gain
            q_o = self._q1 / m.r1 + self._q2 / m.r2
            w_o = m.output_velocity(w1, w2)
            # anti-windup: while the hold cannot stop the output (without the brake M1 must
            # carry the differential's reaction: |tau_o| <= R1*tau1_max, ~9 rad/s^2 on the HF
            # inertia) the set-point slides along, at most HOLD_MAX_ERROR behind
            e = q_o - self._q_hold
            if e > HOLD_MAX_ERROR:
                self._q_hold = q_o - HOLD_MAX_ERROR
                e = HOLD_MAX_ERROR
            elif e < -HOLD_MAX_ERROR:
                self._q_hold = q_o + HOLD_MAX_ERROR
                e = -HOLD_MAX_ERROR
            tau2 = -m.i_hf * (c * c * e + 2.0 * c * w_o) / m.r2
            # M1 holds w1 at 0 (replaces an open brake, helps a slipping one; 0 when locked)
            w1_target = 0.0
            gain = drv.sync_gain
            tau_d = 0.0
        request = ph in (PHASE_ENGAGING, PHASE_HIGH_FORCE) or ph in _FAILSAFE_PHASES
        enable_out = ph not in _FAILSAFE_PHASES or hold

        if enable_out:
            # main loop: kept, clipped only where the motor cannot give it (limit, envelope
            # at the measured speed: what the drive would do anyway)
            lo1, hi1 = motor_torque_bounds(self._m1_limit, p.m1_stall_torque,
                                           p.m1_no_load_speed, w1, 0.0)
            lo2, hi2 = motor_torque_bounds(self._m2_limit, p.m2_stall_torque,
                                           p.m2_no_load_speed, w2, 0.0)
            c1 = hi1 if tau1 > hi1 else (lo1 if tau1 < lo1 else tau1)
            c2 = hi2 if tau2 > hi2 else (lo2 if tau2 < lo2 else tau2)
            if (c1 != tau1 or c2 != tau2) and not hold:
                o.main_saturations += 1
            tau1, tau2 = c1, c2
            main1, main2 = tau1, tau2
            if gain > 0.0:
                # eq. prep: nullspace projection of the speed loop C*(w1_d - w1), scaled into
                # the envelope evaluated with a speed margin (never clipped by the drive)
                b1lo, b1hi = motor_torque_bounds(self._m1_limit, p.m1_stall_torque,
                                                 p.m1_no_load_speed, w1)
                b2lo, b2hi = motor_torque_bounds(self._m2_limit, p.m2_stall_torque,
                                                 p.m2_no_load_speed, w2)
                # a main term between the exact and the margin envelope stays as it is: the
                # nullspace term may then only move that motor's torque inwards
                b1lo, b1hi = min(b1lo, tau1), max(b1hi, tau1)
                b2lo, b2hi = min(b2lo, tau2), max(b2hi, tau2)
                n1, n2 = m.nullspace_torques(gain * (w1_target - w1))
                a = nullspace_scale(tau1, n1, b1lo, b1hi, tau2, n2, b2lo, b2hi)
                if a < 1.0:
                    o.nullspace_saturations += 1
                o.nullspace_scale = a
                tau1 += a * n1
                tau2 += a * n2
                # alpha makes them fit; this only removes floating-point round-off at a bound
                tau1 = b1hi if tau1 > b1hi else (b1lo if tau1 < b1lo else tau1)
                tau2 = b2hi if tau2 > b2hi else (b2lo if tau2 < b2lo else tau2)
            else:
                o.nullspace_scale = 1.0
        else:
            main1 = main2 = 0.0
            tau_d = 0.0 if ph == PHASE_FAULT else tau_d

        # brake request bookkeeping (edges for the unsensed-brake timing)
        if request != self._request:
            self._request = request
            self._t_request_edge = t

        # detector prediction for the next interval (model eq. f2, no contact)
        if ph == PHASE_HIGH_SPEED:
            self._a_pred = m.hs_accel(m.output_velocity(w1, w2), w1, tau1, tau2, 0.0)[0]
        else:
            self._a_pred = 0.0
        self._tau1_prev, self._tau2_prev = tau1, tau2
        self._torque_on = enable_out and self._fb_drive

        # outputs
        o.m1_torque = tau1
        o.m2_torque = tau2
        o.brake_engage = request
        o.enable = enable_out
        o.sequence = self._answer_seq if self._answer_seq >= 0 else 0
        o.phase = ph
        o.brake_engaged = engaged
        o.mode = MODE_HIGH_FORCE if engaged else MODE_HIGH_SPEED
        o.mode_commanded = mode_cmd
        if self._fb_valid:
            o.output_position = self._q1 / m.r1 + self._q2 / m.r2
            o.output_velocity = m.output_velocity(w1, w2)
            o.m1_velocity = w1
            o.m2_velocity = w2
        o.m1_velocity_target = w1_target
        if ph == PHASE_HIGH_FORCE or hold:
            o.output_torque = m.r2 * main2
        elif ph in (PHASE_HIGH_SPEED, PHASE_SYNCHRONIZING, PHASE_ENGAGING):
            # brake open: the output torque equivalent of the main loop, I_HS * dw_o/dt of
            # eq. f2 at rest (= R1*tau1 for [tau1, 0]; ~tau2, not R2*tau2, for [0, tau2])
            o.output_torque = m.hs_accel(0.0, 0.0, main1, main2, 0.0)[0] * \
                m.output_inertia_hs()
        else:
            o.output_torque = 0.0     # fail-safe, or RELEASING (the brake still holds M1)
        o.torque_commanded = tau_d
        o.command_stale = stale
        o.contact_detected = fired or self._contact_active
        o.rejected_commands = f.rejected
        o.clamped_commands = f.clamped
        o.command_queue_overflows = f.overflows
        return o
