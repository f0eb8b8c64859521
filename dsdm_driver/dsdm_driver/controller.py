"""The DSDM shift controller of the seed (§Control Algorithms), pure: no ROS, plain floats.

Per control cycle the node (or a test) calls, in this order:
    submit_command(t, t_effect, torque, mode, expected_impulse)  for each command received
    set_feedback(t, m1_position, m1_velocity, m2_position, m2_velocity,
                 brake_engaged, brake_sensed, drive_enabled, sequence)   for the newest sample
    out = step(t, enable)
`out` is one preallocated ControllerOutput, rewritten in place every cycle (no allocation per
cycle); `counters` is the Counters record (counters.py). Times t are seconds on the controller's
clock: feedback stamps in "feedback" pacing, the monotonic clock in "realtime" pacing.

Conventions (README, "Topics and messages"): mode MODE_HIGH_SPEED (1) = brake open,
tau_d -> M1; MODE_HIGH_FORCE (2) = brake closed, tau_d -> M2. Down-shift = HS -> HF, up-shift =
HF -> HS. Symbols: w1, w2 motor velocities [rad/s], w_o output velocity, tau1/tau2 motor
torques [N*m]. The seed's equations are in model.py.

ShiftController is the coordinator of parts that each have one job and their own tests:
  CommandFilter   (command_filter.py)    validation, clamping, the queue of stamped commands
  FeedbackMonitor (feedback_monitor.py)  sequence, gaps, plausibility, re-basing, estimates
  TorqueResidual  (residual.py)          the M1-port torque residual (a motor lost its torque)
  ShiftRequest, PhaseMachine (phase_machine.py)   the target mode and the shift phases
  TorqueAllocator, OutputHold (allocator.py)      routing, nullspace, saturation, "M2 holds"
  ContactDetector (contact.py)           the encoder-based contact detector
What it adds itself: the watchdogs, the brake belief, enable/disable, the fault latch, and the
outputs.
* watchdogs: no valid command applied for command_timeout -> tau_d = 0, mode kept,
  command_stale (before the first command: tau_d = 0 and the mode the actuator is in at the
  first feedback, HF if its brake is engaged, else HS); no feedback for feedback_timeout ->
  FAULT (in "feedback" pacing also a gap of more than feedback_timeout between stamps).
* fail-safe: FAULT (latched until clear_fault) and DISABLED (not enabled, or no feedback yet)
  give zero torque, torque disabled and the brake requested. These are the only phases in which
  the brake may be requested while |w1| >= w_eps (the brake is power-off: it closes anyway).
  Leaving DISABLED (enable, clear_fault) resumes in the phase the brake is in.
* faults (FAULTS.md has the table with the times): every fault latches PHASE_FAULT, `fault`
  (why, for people), `fault_code` (State.FAULT_*) and `fault_reaction`: REACTION_FAIL_SAFE
  (zero torque, drive disabled, brake requested) or REACTION_M2_HOLDS for a brake or M1 fault,
  where zero torque would leave the output unheld: with tau1 = 0 and the brake open a unit M2
  torque gives only R2 + h12*R2/(R1*h22) ~ 0.7 N*m at the output instead of R2 = 474 (M2 just
  spins the light M1). A late brake then locks on w1 ~ 0 (smoothly).
* velocities (estimator.py): w1, w2 are the driver's estimates from the encoder angles and the
  drive's velocities; the brake is requested only when |w1| and its one-period prediction are
  below w_eps - q (q = one M1 count per period, the estimate's resolution), and withdrawn when
  |w1| >= w_eps: the hysteresis stops the request from chattering while w1 hovers at w_eps.
* shift law (driver.shift_law, chosen once, at construction = configure): "dsdm" is all of the
  above. "prototype" (issue 12: the authors' law as a baseline on the same plant) keeps
  everything protective (command filter and its counters, feedback monitor, watchdogs, faults
  and their reactions, fail-safe, enable/disable, the brake belief and the State fields, the
  torque limits, the brake supervision) and replaces only the shift logic and the torque
  allocation: step() and set_feedback() are then the bound _step_prototype() and
  _set_feedback_prototype() (no per-cycle test of the law), the machine a
  PrototypePhaseMachine (phase_machine.py: phases, statistics, brake timeouts) running
  prototype_law.PrototypeLaw once per accepted sample on the sample's m1_velocity and dt
  (stamp difference), and the allocator a PrototypeAllocator (allocator.py: tau_d -> the feed-
  forward currents, the law's currents -> kt*i within the limits). With this law the brake may
  be requested while |w1| >= w_eps (it decides on its filtered w1f, as on the prototype); the
  contact detector still reports (State.contact_detected, contacts_detected) but never shifts
  (auto_downshift_on_contact is ignored: the authors' high-level loop commanded the mode); the
  torque residual runs only while the brake is neither requested nor believed engaged (HS is
  entered at the release request, before the brake has opened).
"""
from __future__ import annotations

import collections
import math

from .allocator import (ENVELOPE_SPEED_MARGIN, HOLD_MAX_ERROR, OutputHold, PrototypeAllocator,
                        TorqueAllocator, motor_torque_bounds, nullspace_scale)
from .command_filter import (COMMAND_ACCEPTED, COMMAND_CLAMPED, COMMAND_MAX_LEAD,
                             COMMAND_QUEUE_SIZE, COMMAND_REJECTED, COMMAND_SUPERSEDED,
                             CommandFilter)
from .constants import (FAULT_DRIVE_DISABLED, FAULT_FEEDBACK_TIMEOUT, FAULT_NONE,
                        MODE_HIGH_FORCE, MODE_HIGH_SPEED, PHASE_DISABLED, PHASE_ENGAGING,
                        PHASE_FAULT, PHASE_HIGH_FORCE, PHASE_HIGH_SPEED, PHASE_NAMES,
                        PHASE_RELEASING, PHASE_SYNCHRONIZING, REACTION_FAIL_SAFE,
                        REACTION_M2_HOLDS, REACTION_NONE)
from .contact import ContactDetector, window_samples
from .counters import Counters
from .estimator import velocity_quantum
from .feedback_monitor import (FEEDBACK_ACCEPTED, FEEDBACK_DUPLICATE, FEEDBACK_REJECTED,
                               REJECT_WINDOW, REORDER_WINDOW, FeedbackMonitor)
from .model import DsdmModel
from .params import DriverParams, ParameterError, PlantParams
from .phase_machine import (FAILSAFE_PHASES, POLICY_FAULT, POLICY_STAY_HIGH_SPEED,
                            PROTOTYPE_TRANSITIONS, TRANSITIONS, DriveClock, DriveTimer,
                            PhaseMachine, PrototypePhaseMachine, ShiftRequest)
from .prototype_law import SHIFT_LAW_DSDM, SHIFT_LAW_PROTOTYPE, PrototypeLaw, law_params
from .residual import TORQUE_RESIDUAL_WINDOW, TorqueResidual

__all__ = [
    'ShiftController', 'ControllerOutput', 'CommandFilter', 'Counters', 'motor_torque_bounds',
    'nullspace_scale', 'contact_drop_floor',
    'PHASE_DISABLED', 'PHASE_HIGH_SPEED', 'PHASE_HIGH_FORCE', 'PHASE_SYNCHRONIZING',
    'PHASE_ENGAGING', 'PHASE_RELEASING', 'PHASE_FAULT', 'PHASE_NAMES',
    'COMMAND_ACCEPTED', 'COMMAND_CLAMPED', 'COMMAND_REJECTED', 'COMMAND_SUPERSEDED',
    'COMMAND_MAX_LEAD', 'COMMAND_QUEUE_SIZE',
    'FEEDBACK_ACCEPTED', 'FEEDBACK_DUPLICATE', 'FEEDBACK_REJECTED', 'REORDER_WINDOW',
    'REJECT_WINDOW', 'POLICY_STAY_HIGH_SPEED', 'POLICY_FAULT', 'TRANSITIONS',
    'REACTION_NONE', 'REACTION_FAIL_SAFE', 'REACTION_M2_HOLDS', 'HOLD_MAX_ERROR',
    'ENVELOPE_SPEED_MARGIN', 'TORQUE_RESIDUAL_WINDOW', 'REQUEST_MARGIN_COUNTS',
    'SHIFT_LAW_DSDM', 'SHIFT_LAW_PROTOTYPE', 'PROTOTYPE_TRANSITIONS',
]

# The brake is requested below w_eps minus this many M1 counts per period (the resolution of
# the velocity estimate): the hysteresis between request and withdrawal (at w_eps).
REQUEST_MARGIN_COUNTS = 1.0
# Notes (aborted, deferred shifts) kept for the node between two cycles.
NOTES_KEPT = 32
_NO_NOTES: list = []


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


class ControllerOutput:
    """What one control cycle produces for ActuatorEffort and State (rewritten in place)."""

    __slots__ = (
        # to the hardware (ActuatorEffort)
        'm1_torque', 'm2_torque', 'brake_requested', 'torque_enabled', 'feedback_sequence',
        # state (State; its counters come from Counters)
        'phase', 'mode', 'mode_commanded', 'brake_engaged', 'output_position',
        'output_velocity', 'm1_velocity', 'm2_velocity', 'm1_velocity_target', 'output_torque',
        'torque_commanded', 'command_stale', 'contact_detected', 'fault', 'fault_code',
        'fault_reaction', 'fault_time', 'time',
        # per-cycle signals of the parts (diagnostics)
        'nullspace_scale', 'contact_residual', 'torque_residual',
    )

    def __init__(self):
        nan = math.nan
        self.m1_torque = 0.0
        self.m2_torque = 0.0
        self.brake_requested = True
        self.torque_enabled = False
        self.feedback_sequence = 0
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
        self.fault = ''
        self.fault_code = FAULT_NONE
        self.fault_reaction = REACTION_NONE
        self.fault_time = nan
        self.time = nan
        self.nullspace_scale = 1.0
        self.contact_residual = nan
        self.torque_residual = nan


# [samples] how far the drive's applied effort (ActuatorFeedback.effort_sequence) may lag the
# sample it reports: lockstep answers sample k before k+1 (lag 1), realtime by k+2
EFFORT_LAG_MAX = 2


class ShiftController:
    """The seed's actuator-level controller for one DSDM (see the module docstring)."""

    def __init__(self, plant: PlantParams, drv: DriverParams):
        self.plant = plant
        self.model = DsdmModel(plant)
        self.out = ControllerOutput()
        self.counters = cnt = Counters()
        max_impulse = abs(plant.m1_no_load_speed / self.model.prep_gain)
        self.filter = CommandFilter(drv.m1_torque_limit, drv.m2_torque_limit, max_impulse, cnt)
        self.detector = ContactDetector(window_samples(drv.contact_window, drv.control_rate),
                                        drv.contact_velocity_drop, drv.contact_min_speed)
        self.request = ShiftRequest(self.detector)
        # what the node should log (aborted and deferred shifts: rare events, with the reason)
        self.notes: collections.deque = collections.deque(maxlen=NOTES_KEPT)
        # the drive's clock of the brake timers, updated by set_feedback (phase_machine doc)
        self.drive_clock = DriveClock(math.nan)      # its period: set_params
        note = lambda t, text: self.notes.append((t, text))   # noqa: E731
        self.shift_law = drv.shift_law                # fixed for this controller's life
        self.hold = OutputHold(self.model)
        if drv.shift_law == SHIFT_LAW_PROTOTYPE:
            self.law = self._prototype_law(plant, drv)
            self.machine = PrototypePhaseMachine(cnt, self.request, self._set_fault, note,
                                                 self.drive_clock, self.law, law_params)
            self.allocator = PrototypeAllocator(plant, self.model, cnt, self.hold, self.law)
            # the strategy, bound once: no per-cycle test of the law
            self.step = self._step_prototype
            self.set_feedback = self._set_feedback_prototype
            self._fb_w1 = 0.0             # m1_velocity [rad/s] of the last accepted sample
            self._fb_dt = math.nan        # [s] since the accepted sample before it
            self._fb_stamp = math.nan     # its stamp on the drive's clock [s]
        else:
            self.law = None
            self.machine = PhaseMachine(cnt, self.request, self._set_fault, note,
                                        self.drive_clock)
            self.allocator = TorqueAllocator(plant, self.model, cnt, self.hold)
        self.residual = TorqueResidual(plant, self._set_fault)
        self.monitor = FeedbackMonitor(plant, cnt, self.residual, self._set_fault,
                                       self._rebase, self._hold_lost)
        self.set_params(drv)
        self._t_now = math.nan
        # brake request / belief
        self._request = True
        # an unsensed brake is believed from the request's delay on the drive's clock, like
        # the brake timers: counted from the period in which the drive applied the request
        self._belief_timer = DriveTimer(self.drive_clock)
        self._belief = True
        self._drive_seen_enabled = False
        # detector prediction for the interval that ends at the next sample: was it HS with
        # the brake free, and the velocities of the cycle that commanded it
        self._pred_hs = False
        self._pred_w_o = self._pred_w1 = 0.0

    # ---- parameters -------------------------------------------------------------------------
    def set_params(self, drv: DriverParams) -> None:
        """Apply (runtime-changeable) driver parameters; validation is params.py's job."""
        self.drv = drv
        p = self.plant
        self.filter.set_limits(drv.m1_torque_limit, drv.m2_torque_limit)
        n = window_samples(drv.contact_window, drv.control_rate)
        if n != self.detector.n:
            self.detector.resize(n)
        self.detector.set_thresholds(max(drv.contact_velocity_drop,
                                         contact_drop_floor(p, drv)), drv.contact_min_speed)
        self.monitor.set_params(drv)
        self.drive_clock.period = 1.0 / drv.control_rate   # as the monitor's sample period
        # request below w_eps - REQUEST_MARGIN_COUNTS M1 counts per period: the hysteresis
        # against chatter; a locked M1 has "moved" when its angle changed by more than twice
        # the count band
        w_request = drv.w_eps - REQUEST_MARGIN_COUNTS * velocity_quantum(
            p.m1_encoder_ticks, drv.control_rate)
        slip_angle = 2.0 * (1 + 2 * drv.encoder_noise_ticks) * self.monitor.est1.q
        # HIGH_FORCE top speed (w1 = 0: w_o = w2 / R2 <= M2's no-load speed / R2), plus what
        # encoder noise alone puts on the w_o estimate (half the contact detector's floor)
        hf_top = p.m2_no_load_speed / p.r2 + 0.5 * contact_drop_floor(p, drv)
        self.machine.set_params(drv, w_request, slip_angle,
                                drv.engage_timeout + p.brake_release_delay, hf_top)
        self.allocator.set_params(drv)
        self.residual.set_params(drv)

    @property
    def phase(self) -> int:
        return self.machine.phase

    @property
    def w_request(self) -> float:
        return self.machine.w_request

    @property
    def held_sample(self) -> bool:
        """The last set_feedback() rejected an in-order sample; step() answers it (held)."""
        return self.monitor.held_sample

    @property
    def on_transition(self):
        return self.machine.on_transition

    @on_transition.setter
    def on_transition(self, hook) -> None:
        """hook(t, from_phase, to_phase), called on every phase change (tests)."""
        self.machine.on_transition = hook

    # ---- inputs -------------------------------------------------------------------------------
    def submit_command(self, t_now: float, t_effect: float, torque: float, mode: int,
                       expected_impulse: float = math.nan) -> int:
        """A command from dsdm/command; t_effect = its stamp on the controller clock (NaN: now)."""
        return self.filter.submit(t_now, t_effect, torque, mode, expected_impulse)

    def set_feedback(self, t: float, m1_position: float, m1_velocity: float,
                     m2_position: float, m2_velocity: float, brake_engaged: bool,
                     brake_sensed: bool, drive_enabled: bool, sequence: int,
                     stamp: float = math.nan, effort_sequence: int | None = None) -> int:
        """One ActuatorFeedback sample taken at time t. Returns FEEDBACK_ACCEPTED,
        FEEDBACK_DUPLICATE (same sequence as the last: the caller re-answers it) or
        FEEDBACK_REJECTED: out of order (older sequence while running: not answered), or
        in order but unusable (non-finite, implausible jump, stuck encoder): counted, and
        `held_sample` is True: the caller runs step() anyway, which answers this sequence
        with the last accepted estimate; max_rejected_samples in a row fault.
        stamp [s]: the sample's own stamp on the drive's clock (NaN: t); effort_sequence: the
        ActuatorFeedback field, the last effort the drive applied (None: not reported). Both
        feed the brake timers (phase_machine.DriveClock)."""
        self._set_now(t)
        mon = self.monitor
        if effort_sequence is not None and sequence - effort_sequence > EFFORT_LAG_MAX:
            # the drive is not applying what this controller commanded (an effort stalled in
            # DDS, or none yet): the torque residual would compare the wrong torques
            self.residual.reset()
        # the torques the drive applied over the interval this sample closes (residual.py)
        self.residual.applied(effort_sequence)
        status = mon.accept(self.machine.phase, t, m1_position, m1_velocity, m2_position,
                            m2_velocity, brake_engaged, brake_sensed, drive_enabled, sequence)
        if status == FEEDBACK_ACCEPTED or mon.held_sample:
            clock = self.drive_clock
            clock.now = t if stamp != stamp else stamp
            clock.sequence = sequence
            clock.applied = effort_sequence
        if self.monitor.first and not self.filter.ever_applied:
            # until the first valid command the driver holds the mode the actuator is in (a
            # disabled drive has its power-off brake closed: HIGH_FORCE)
            self.filter.mode = MODE_HIGH_FORCE if (brake_engaged or not drive_enabled) \
                else MODE_HIGH_SPEED
        return status

    def take_notes(self) -> list:
        """The (t, text) notes since the last call: aborted and deferred shifts, with their
        reason (empty almost always: no allocation then)."""
        if not self.notes:
            return _NO_NOTES
        out = list(self.notes)
        self.notes.clear()
        return out

    def count_rejected_feedback(self) -> None:
        """A feedback sample that could not even be decoded (counted with the others)."""
        self.counters.rejected_feedback += 1

    def clear_fault(self, t: float):
        """~/clear_fault: (ok, message). Refused while the feedback is still missing."""
        mon = self.monitor
        if self.machine.phase != PHASE_FAULT:
            return True, 'no fault to clear'
        if not mon.valid or t - mon.t > self.drv.feedback_timeout:
            return False, 'feedback still missing: the fault stays latched'
        if mon.rejects_in_row:
            return False, 'the feedback is still implausible: the fault stays latched'
        mon.clear_rejects()
        o = self.out
        reason = o.fault
        self.machine.goto(PHASE_DISABLED, t)   # the next step resumes from the brake state
        o.fault = ''
        o.fault_code = FAULT_NONE
        o.fault_reaction = REACTION_NONE
        self.hold.active = False
        self.request.clear()
        self.residual.reset()
        return True, f'cleared: {reason}'

    def fault(self, reason: str, code: int = FAULT_FEEDBACK_TIMEOUT) -> None:
        """Latch a fault from outside (e.g. the node's wall-clock feedback watchdog)."""
        self._set_fault(reason, REACTION_FAIL_SAFE, code)

    # ---- what the parts report ----------------------------------------------------------------
    def _set_now(self, t: float) -> None:
        self._t_now = t
        self.machine.t_now = t

    def _set_fault(self, reason: str, reaction: int, code: int) -> None:
        if self.machine.phase == PHASE_FAULT:
            return
        mon, o = self.monitor, self.out
        hold = reaction == REACTION_M2_HOLDS and mon.valid
        self.machine.goto(PHASE_FAULT)
        o.fault = reason
        o.fault_code = code
        o.fault_reaction = REACTION_M2_HOLDS if hold else REACTION_FAIL_SAFE
        o.fault_time = self._t_now
        self.counters.faults += 1
        self.request.contact_active = False
        self.hold.start(hold, mon.q1, mon.q2)     # hold the output where it is now

    def _hold_lost(self) -> None:
        """No measurement (or no torque) to hold with any more: "M2 holds" -> fail-safe."""
        if self.hold.active:
            self.hold.active = False
            self.out.fault_reaction = REACTION_FAIL_SAFE

    def _rebase(self, off1: float, off2: float) -> None:
        self.hold.rebase(off1, off2)
        self.machine.q1_lock += off1

    def _brake_belief(self) -> bool:
        mon = self.monitor
        elapsed = self._belief_timer.elapsed()    # every cycle: it notes when the drive applied
        if not mon.drive:
            return True           # power-off brake: a disabled drive has it closed
        if mon.sensed:
            return mon.brake
        p = self.plant
        if self._request:
            if elapsed >= p.brake_engage_delay:
                self._belief = True
        elif elapsed >= p.brake_release_delay:
            self._belief = False
        return self._belief

    # ---- the cycle --------------------------------------------------------------------------
    def _begin_cycle(self, t: float, enable: bool):
        """What every cycle does first, whatever the law: commands due, watchdogs, brake
        belief, the fresh-sample flag, enable. Returns (stale, tau_d, mode_cmd, engaged,
        new_fb, w_o)."""
        f, mon = self.filter, self.monitor
        self.out.time = t
        self._set_now(t)
        f.apply_due(t)
        stale = self._watchdogs(t)
        engaged = self._brake_belief()
        new_fb = mon.fresh
        mon.fresh = False
        self.machine.q1 = mon.q1
        w_o = self.model.output_velocity(mon.w1, mon.w2)    # once per cycle: w1, w2 stay
        self._enable(t, enable, engaged)
        return stale, 0.0 if stale else f.torque, f.mode, engaged, new_fb, w_o

    def step(self, t: float, enable: bool) -> ControllerOutput:
        o, f, mon, machine = self.out, self.filter, self.monitor, self.machine
        stale, tau_d, mode_cmd, engaged, new_fb, w_o = self._begin_cycle(t, enable)
        target = self.request.target(mode_cmd)
        fired, target = self._detect_contact(t, new_fb, mode_cmd, target)
        machine.advance(t, target, mode_cmd, mon.w1, mon.w1_pred, engaged, new_fb, mon.sensed,
                        mon.est1.q, w_o)
        a = self.allocator
        a.allocate(machine.phase, mode_cmd, tau_d, f.expected_impulse, mon.w1, mon.w2, mon.q1,
                   mon.q2)
        # brake request bookkeeping (edges for the unsensed-brake timing)
        if a.request != self._request:
            self._request = a.request
            self._belief_timer.start()
        # detector prediction for the next interval (_predicted_accel)
        self._hold_prediction(machine.phase == PHASE_HIGH_SPEED, w_o)
        self.residual.commanded(a.tau1, a.tau2, a.enable and mon.drive, mon.answer_seq)
        self._fill(engaged, mode_cmd, stale, fired, w_o)
        return o

    def _watchdogs(self, t: float) -> bool:
        """Feedback watchdog (fault); command watchdog: True when the command is stale."""
        mon, drv, f = self.monitor, self.drv, self.filter
        if mon.valid and t - mon.t > drv.feedback_timeout:
            if self.machine.phase not in FAILSAFE_PHASES:
                self._set_fault(f'no feedback for {1e3 * (t - mon.t):.1f} ms '
                                f'(feedback_timeout {1e3 * drv.feedback_timeout:.0f} ms)',
                                REACTION_FAIL_SAFE, FAULT_FEEDBACK_TIMEOUT)
            else:
                self._hold_lost()                 # nothing to hold with: fail-safe
        return not f.ever_applied or (t - f.t_applied) > drv.command_timeout

    def _enable(self, t: float, enable: bool, engaged: bool) -> None:
        """DISABLED without enable or feedback, resumed when both are there; a drive that
        disables itself while running faults."""
        machine, mon = self.machine, self.monitor
        if not (enable and mon.valid) and machine.phase != PHASE_FAULT:
            machine.goto(PHASE_DISABLED, t)
        if machine.phase == PHASE_DISABLED and enable and mon.valid:
            machine.resume(engaged, t)
        if machine.phase not in FAILSAFE_PHASES:
            if mon.drive:
                self._drive_seen_enabled = True
            elif self._drive_seen_enabled:
                self._set_fault('the drive disabled itself (its effort watchdog tripped or it '
                                'lost power): brake closed without a synchronised shift',
                                REACTION_FAIL_SAFE, FAULT_DRIVE_DISABLED)
        else:
            self._drive_seen_enabled = False
        if not enable:
            self._hold_lost()                     # ~/enable false / inactive: fail-safe

    def _detector_velocity(self) -> float:
        """[rad/s] the output velocity the contact detector tests: from the estimators'
        velocities before their smoothing (estimator.py: no lag, within the band its
        threshold covers). The detector takes it at the sample's stamp (drive_clock.now):
        the loop's own time jitters with the arrival, and the prediction is integrated over
        the detector's time."""
        mon = self.monitor
        return self.model.output_velocity(mon.est1.v, mon.est2.v)

    def _predicted_accel(self) -> float:
        """[rad/s^2] the model's output acceleration in free motion (eq. f2, no contact) over
        the interval this sample closes: the velocities of the cycle that commanded it and
        the torques the drive applied over it (residual.applied: the effort of the sample's
        effort_sequence; the newest command when the drive does not report it). A realtime
        drive applies an effort 1-3 periods late at times: predicting from the newest command
        made every abrupt torque change a residual of the step, i.e. false contacts under
        torque reversals. In lockstep the applied effort is the newest: nothing changes."""
        if not self._pred_hs:
            return 0.0
        r = self.residual
        return self.model.hs_accel(self._pred_w_o, self._pred_w1, r.tau1, r.tau2, 0.0)[0]

    def _run_detector(self) -> bool:
        """The detector on this sample (both laws): its residual into the output, a contact
        counted. True when it fired."""
        fired = self.detector.update(self.drive_clock.now, self._detector_velocity(),
                                     self._predicted_accel())
        self.out.contact_residual = self.detector.residual
        if fired:
            self.counters.contacts_detected += 1
        return fired

    def _hold_prediction(self, free_hs: bool, w_o: float) -> None:
        """What _predicted_accel needs at the next sample: whether this cycle commanded HS with
        the brake free, and its velocities."""
        self._pred_hs = free_hs
        self._pred_w_o, self._pred_w1 = w_o, self.monitor.w1

    def _detect_contact(self, t: float, new_fb: bool, mode_cmd: int, target: int):
        """The contact detector (steady HS only, on new samples whose velocity the encoders
        confirm: not on the first sample after a start, which has only the drive's velocity).
        Returns (fired, target)."""
        mon = self.monitor
        if not (self.machine.phase == PHASE_HIGH_SPEED and new_fb and mon.estimated):
            return False, target
        fired = self._run_detector()
        if fired:
            if self.drv.auto_downshift_on_contact and target == MODE_HIGH_SPEED:
                self.request.latch_contact(mode_cmd)
                self.counters.auto_downshifts += 1
                target = MODE_HIGH_FORCE
        return fired, target

    def _fill(self, engaged: bool, mode_cmd: int, stale: bool, fired: bool,
              w_o: float) -> None:
        o, a, m, mon = self.out, self.allocator, self.model, self.monitor
        ph = self.machine.phase
        o.m1_torque = a.tau1
        o.m2_torque = a.tau2
        o.brake_requested = a.request
        o.torque_enabled = a.enable
        o.feedback_sequence = mon.answer_seq if mon.answer_seq >= 0 else 0
        o.phase = ph
        o.brake_engaged = engaged
        o.mode = MODE_HIGH_FORCE if engaged else MODE_HIGH_SPEED
        o.mode_commanded = mode_cmd
        if mon.valid:
            o.output_position = mon.q1 / m.r1 + mon.q2 / m.r2
            o.output_velocity = w_o
            o.m1_velocity = mon.w1
            o.m2_velocity = mon.w2
        o.m1_velocity_target = a.w1_target
        hold = ph == PHASE_FAULT and self.hold.active
        if ph == PHASE_HIGH_FORCE or hold:
            o.output_torque = m.r2 * a.main2
        elif ph in (PHASE_HIGH_SPEED, PHASE_SYNCHRONIZING, PHASE_ENGAGING):
            # brake open: the output torque equivalent of the main loop, I_HS * dw_o/dt of
            # eq. f2 at rest (= R1*tau1 for [tau1, 0]; ~tau2, not R2*tau2, for [0, tau2])
            o.output_torque = m.hs_accel(0.0, 0.0, a.main1, a.main2, 0.0)[0] * \
                m.output_inertia_hs()
        else:
            o.output_torque = 0.0     # fail-safe, or RELEASING (the brake still holds M1)
        o.torque_commanded = a.tau_d
        o.command_stale = stale
        o.contact_detected = fired or self.request.contact_active
        o.nullspace_scale = a.nullspace_scale
        o.torque_residual = self.residual.value

    # ---- driver.shift_law "prototype" (module doc) ----------------------------------------------
    @staticmethod
    def _prototype_law(plant: PlantParams, drv: DriverParams) -> PrototypeLaw:
        """The authors' law with the driver's parameters; its currents need the motors' torque
        constants (plant.m1/m2_torque_constant), which the seed table does not give (0 =
        unknown): refused by name."""
        for k in ('1', '2'):
            name = f'm{k}_torque_constant'
            if not getattr(plant, name) > 0.0:
                raise ParameterError(f'plant.{name}: driver.shift_law "{SHIFT_LAW_PROTOTYPE}" '
                                     f'needs it > 0 (the law commands currents [A]: torque = '
                                     f'kt * i), got {getattr(plant, name)!r}')
        try:
            return PrototypeLaw(law_params(drv))
        except ValueError as e:
            raise ParameterError(f'driver.shift_law "{SHIFT_LAW_PROTOTYPE}": {e}') from None

    def _set_feedback_prototype(self, t: float, m1_position: float, m1_velocity: float,
                                m2_position: float, m2_velocity: float, brake_engaged: bool,
                                brake_sensed: bool, drive_enabled: bool, sequence: int,
                                stamp: float = math.nan,
                                effort_sequence: int | None = None) -> int:
        """set_feedback(), and what the law takes from an accepted sample: its m1_velocity
        (the drive's velocity, which the law filters itself) and its dt, the difference of
        the sample stamps (t without a stamp; one control period when that is not > 0)."""
        status = ShiftController.set_feedback(self, t, m1_position, m1_velocity, m2_position,
                                              m2_velocity, brake_engaged, brake_sensed,
                                              drive_enabled, sequence, stamp, effort_sequence)
        if status == FEEDBACK_ACCEPTED:
            now = t if stamp != stamp else stamp
            dt = now - self._fb_stamp
            self._fb_dt = dt if 0.0 < dt < math.inf else self.drive_clock.period
            self._fb_stamp = now
            self._fb_w1 = m1_velocity
        return status

    def _step_prototype(self, t: float, enable: bool) -> ControllerOutput:
        """step() with the prototype's law: the same watchdogs, enable and fault handling,
        brake belief and outputs; the law's phases and torques (module doc)."""
        o, f, mon, machine, a = self.out, self.filter, self.monitor, self.machine, \
            self.allocator
        stale, tau_d, mode_cmd, engaged, new_fb, w_o = self._begin_cycle(t, enable)
        fired = False
        if machine.phase not in FAILSAFE_PHASES:
            if machine.phase == PHASE_HIGH_SPEED and not engaged and new_fb and mon.estimated:
                # the detector reports a contact; the commander decides on the shift
                fired = self._run_detector()
            a.feed_forward(tau_d, mode_cmd, f.expected_impulse)
            machine.follow(t, new_fb, self._fb_dt, self._fb_w1, mode_cmd, a.i_ff, a.i_ff_hf,
                           a.w1_desired, engaged, mon.sensed, mon.w1, mon.est1.q)
        a.allocate(machine.phase, mode_cmd, tau_d, f.expected_impulse, mon.w1, mon.w2, mon.q1,
                   mon.q2)
        if a.request != self._request:
            self._request = a.request
            self._belief_timer.start()
        free = not (a.request or engaged)        # brake open and not requested
        self._hold_prediction(machine.phase == PHASE_HIGH_SPEED and free, w_o)
        self.residual.commanded(a.tau1, a.tau2, a.enable and mon.drive and free,
                                mon.answer_seq)
        self._fill(engaged, mode_cmd, stale, fired, w_o)
        return o
