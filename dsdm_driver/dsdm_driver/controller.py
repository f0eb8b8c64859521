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
"""
from __future__ import annotations

import math

from .contact import ContactDetector, window_samples
from .model import MODE_HIGH_FORCE, MODE_HIGH_SPEED, DsdmModel
from .params import DriverParams, PlantParams

__all__ = [
    'ShiftController', 'ControllerOutput', 'CommandFilter', 'motor_torque_bounds',
    'nullspace_scale',
    'PHASE_DISABLED', 'PHASE_HIGH_SPEED', 'PHASE_HIGH_FORCE', 'PHASE_SYNCHRONIZING',
    'PHASE_ENGAGING', 'PHASE_RELEASING', 'PHASE_FAULT', 'PHASE_NAMES',
    'COMMAND_ACCEPTED', 'COMMAND_CLAMPED', 'COMMAND_REJECTED',
    'FEEDBACK_ACCEPTED', 'FEEDBACK_DUPLICATE', 'FEEDBACK_REJECTED',
    'POLICY_STAY_HIGH_SPEED', 'POLICY_FAULT',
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
        self.drv = drv
        self.set_params(drv)
        self.phase = PHASE_DISABLED
        # feedback
        self._fb_valid = False
        self._fb_new = False
        self._t_fb = -math.inf
        self._q1 = self._w1 = self._q2 = self._w2 = 0.0
        self._fb_brake = True
        self._fb_sensed = False
        self._fb_drive = False
        self._seq = -1
        self._w1_prev = 0.0           # previous sample's w1, for the one-period prediction
        self._w1_pred = 0.0           # w1 extrapolated one period ahead [rad/s]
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
        # detector prediction for the interval that ends at the next sample
        self._a_pred = 0.0
        self._detector_armed_phase = False

    # ---- parameters -------------------------------------------------------------------------
    def set_params(self, drv: DriverParams) -> None:
        """Apply (runtime-changeable) driver parameters; validation is params.py's job."""
        self.drv = drv
        self.filter.set_limits(drv.m1_torque_limit, drv.m2_torque_limit)
        n = window_samples(drv.contact_window, drv.control_rate)
        if n != self.detector.n:
            self.detector.resize(n)
        self.detector.set_thresholds(drv.contact_velocity_drop, drv.contact_min_speed)
        p = self.plant
        self._m1_limit, self._m2_limit = drv.m1_torque_limit, drv.m2_torque_limit
        self._release_timeout = drv.engage_timeout + p.brake_release_delay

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
        FEEDBACK_REJECTED (non-finite values, or an older sequence while running)."""
        o = self.out
        if not (math.isfinite(m1_position) and math.isfinite(m1_velocity) and
                math.isfinite(m2_position) and math.isfinite(m2_velocity)):
            o.rejected_feedback += 1
            return FEEDBACK_REJECTED
        if self._fb_valid:
            if sequence == self._seq:
                o.duplicate_feedback += 1
                return FEEDBACK_DUPLICATE
            if sequence < self._seq and self.phase not in _FAILSAFE_PHASES:
                # out of order while running; in DISABLED/FAULT a restarted plant is accepted
                o.rejected_feedback += 1
                return FEEDBACK_REJECTED
            if self.drv.pacing == 'feedback' and t - self._t_fb > self.drv.feedback_timeout \
                    and self.phase not in _FAILSAFE_PHASES:
                # "feedback" pacing: t is the sample's stamp, so this is a gap in the samples.
                # (In "realtime" pacing t is the loop's receive time, and a late loop is an
                # overrun, not missing feedback; the watchdog in step() covers silence.)
                self._set_fault(f'feedback gap of {1e3 * (t - self._t_fb):.1f} ms '
                                f'(> feedback_timeout {1e3 * self.drv.feedback_timeout:.0f} ms)')
        if self._fb_valid and t > self._t_fb:
            # one-period linear extrapolation of w1 (the brake acts between samples)
            period = 1.0 / self.drv.control_rate
            self._w1_pred = m1_velocity + (m1_velocity - self._w1) * (period / (t - self._t_fb))
        else:
            self._w1_pred = m1_velocity
        if not self._fb_valid and not self.filter.ever_applied:
            # until the first valid command the driver holds the mode the actuator is in (a
            # disabled drive has its power-off brake closed: HIGH_FORCE)
            self.filter.mode = MODE_HIGH_FORCE if (brake_engaged or not drive_enabled) \
                else MODE_HIGH_SPEED
        self._t_fb = t
        self._q1, self._w1, self._q2, self._w2 = m1_position, m1_velocity, m2_position, m2_velocity
        self._fb_brake = bool(brake_engaged)
        self._fb_sensed = bool(brake_sensed)
        self._fb_drive = bool(drive_enabled)
        self._seq = sequence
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
        reason = self.out.fault
        self.phase = PHASE_DISABLED     # the next step resumes from the brake state
        self.out.fault = ''
        self._auto_latched = False
        self._inhibit = False
        self._contact_active = False
        self.detector.reset()
        return True, f'cleared: {reason}'

    def fault(self, reason: str) -> None:
        """Latch a fault from outside (e.g. the node's wall-clock feedback watchdog)."""
        self._set_fault(reason)

    # ---- internals -----------------------------------------------------------------------------
    def _set_fault(self, reason: str) -> None:
        if self.phase != PHASE_FAULT:
            self.phase = PHASE_FAULT
            self.out.fault = reason
            self.out.faults += 1
            self._contact_active = False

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

    # ---- the cycle --------------------------------------------------------------------------
    def step(self, t: float, enable: bool) -> ControllerOutput:
        o = self.out
        drv = self.drv
        m = self.model
        o.time = t
        f = self.filter
        f.apply_due(t)

        # watchdogs
        if self._fb_valid and self.phase not in _FAILSAFE_PHASES and \
                t - self._t_fb > drv.feedback_timeout:
            self._set_fault(f'no feedback for {1e3 * (t - self._t_fb):.1f} ms '
                            f'(feedback_timeout {1e3 * drv.feedback_timeout:.0f} ms)')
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
            self.phase = PHASE_DISABLED
        if self.phase == PHASE_DISABLED and enable and self._fb_valid:
            self.phase = self._resume_phase(engaged)
        if self.phase not in _FAILSAFE_PHASES:
            if self._fb_drive:
                self._drive_seen_enabled = True
            elif self._drive_seen_enabled:
                self._set_fault('the drive disabled itself (its effort watchdog tripped or it '
                                'lost power): brake closed without a synchronised shift')
        else:
            self._drive_seen_enabled = False

        # target mode: commanded, or HF latched by a contact
        target = MODE_HIGH_FORCE if (mode_cmd == MODE_HIGH_FORCE or self._auto_latched) \
            else MODE_HIGH_SPEED
        if self._inhibit and not self._auto_latched:
            target = MODE_HIGH_SPEED

        # contact detector (steady HS only, on new samples)
        fired = False
        if self.phase == PHASE_HIGH_SPEED and new_fb:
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
        for _ in range(3):
            ph = self.phase
            if ph == PHASE_HIGH_SPEED:
                if target == MODE_HIGH_FORCE:
                    self.phase = self._enter_sync(t)
            elif ph == PHASE_SYNCHRONIZING:
                if target == MODE_HIGH_SPEED:
                    self.phase = PHASE_HIGH_SPEED
                    o.aborted_shifts += 1
                    self._contact_active = False
                    self.detector.reset()
                elif abs(w1) < drv.w_eps and abs(self._w1_pred) < drv.w_eps:
                    self.phase = PHASE_ENGAGING
                    self._t_brake_request = t
                    o.last_sync_duration = t - self._t_shift_request
                elif t - self._t_shift_request > drv.sync_timeout:
                    o.sync_timeouts += 1
                    if drv.sync_timeout_policy == POLICY_FAULT:
                        self._set_fault(f'sync timeout: |w1| = {abs(w1):.1f} rad/s still >= '
                                        f'w_eps {drv.w_eps:g} rad/s after '
                                        f'{drv.sync_timeout:g} s')
                    else:
                        self.phase = PHASE_HIGH_SPEED
                        o.aborted_shifts += 1
                        self._auto_latched = False
                        self._contact_active = False
                        self._inhibit = True
                        self._inhibit_mode = mode_cmd
                        target = MODE_HIGH_SPEED
                        self.detector.reset()
            elif ph == PHASE_ENGAGING:
                if target == MODE_HIGH_SPEED:
                    self.phase = PHASE_RELEASING
                    self._t_release_request = t
                    o.aborted_shifts += 1
                    self._contact_active = False
                elif (abs(w1) >= drv.w_eps or abs(self._w1_pred) >= drv.w_eps) and \
                        not engaged:
                    # never keep the brake requested while M1 turns: withdraw, re-synchronise
                    self.phase = PHASE_SYNCHRONIZING
                    o.resyncs += 1
                elif engaged:
                    self.phase = PHASE_HIGH_FORCE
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
                                    'the request (engage_timeout)')
            elif ph == PHASE_HIGH_FORCE:
                if target == MODE_HIGH_SPEED:
                    self.phase = PHASE_RELEASING
                    self._t_release_request = t
                elif not engaged:
                    # the brake opened by itself: request it again (engage_timeout applies)
                    self._t_brake_request = t
                    self._t_shift_request = t
                    self.phase = PHASE_ENGAGING if abs(w1) < drv.w_eps else PHASE_SYNCHRONIZING
            elif ph == PHASE_RELEASING:
                if target == MODE_HIGH_FORCE:
                    if engaged:
                        self.phase = PHASE_HIGH_FORCE
                    else:
                        self.phase = self._enter_sync(t)
                elif not engaged:
                    self.phase = PHASE_HIGH_SPEED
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
        request = ph in (PHASE_ENGAGING, PHASE_HIGH_FORCE) or ph in _FAILSAFE_PHASES
        enable_out = ph not in _FAILSAFE_PHASES

        if enable_out:
            # main loop: kept, clipped only where the motor cannot give it (limit, envelope
            # at the measured speed: what the drive would do anyway)
            lo1, hi1 = motor_torque_bounds(self._m1_limit, p.m1_stall_torque,
                                           p.m1_no_load_speed, w1, 0.0)
            lo2, hi2 = motor_torque_bounds(self._m2_limit, p.m2_stall_torque,
                                           p.m2_no_load_speed, w2, 0.0)
            c1 = hi1 if tau1 > hi1 else (lo1 if tau1 < lo1 else tau1)
            c2 = hi2 if tau2 > hi2 else (lo2 if tau2 < lo2 else tau2)
            if c1 != tau1 or c2 != tau2:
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

        # outputs
        o.m1_torque = tau1
        o.m2_torque = tau2
        o.brake_engage = request
        o.enable = enable_out
        o.sequence = self._seq if self._seq >= 0 else 0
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
        if ph == PHASE_HIGH_FORCE:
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
