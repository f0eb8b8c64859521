"""The feedback monitor of the shift controller (pure): is this sample usable, and what does it
say?

One ActuatorFeedback sample at a time (`accept`): its sequence (duplicate, late/reordered,
restarted drive, lost samples), its plausibility (non-finite values, a stuck encoder, an angle
beyond encoder_jump_ticks of the prediction), a persistent count offset (re-based: the velocity
stays continuous, the angle takes the offset), and the velocity estimates (estimator.py) of an
accepted one, which also feed the torque residual (residual.py). Rejected in-order samples are
answered with the held estimate (`held_sample`), and max_rejected_samples of them within
REJECT_WINDOW fault. Faults go to on_fault(reason, reaction, fault_code) at the moment they are
found, so the fault reaction starts from the last accepted sample.
"""
from __future__ import annotations

import math

from .constants import (FAILSAFE_PHASES, FAULT_DRIVE_RESTARTED, FAULT_FEEDBACK_IMPLAUSIBLE,
                        FAULT_FEEDBACK_LOST, PHASE_FAULT, REACTION_FAIL_SAFE)
from .counters import Counters
from .estimator import VelocityEstimator

__all__ = ['FeedbackMonitor', 'FEEDBACK_ACCEPTED', 'FEEDBACK_DUPLICATE', 'FEEDBACK_REJECTED',
           'REORDER_WINDOW', 'REJECT_WINDOW', 'drive_lost_its_driver']

FEEDBACK_ACCEPTED = 0
FEEDBACK_DUPLICATE = 1   # same sequence as the last sample (lockstep re-publication): re-answer
FEEDBACK_REJECTED = 2

# A feedback sequence that goes back by more than this is a restarted drive (its counter starts
# again from 0), by less a late (reordered) sample, which is dropped.
REORDER_WINDOW = 100
# max_rejected_samples implausible samples within this window [s] fault.
REJECT_WINDOW = 1.0



class FeedbackMonitor:
    """Sequence, plausibility and velocity estimates of the feedback (module doc).

    After accept(): `valid` (a sample was accepted since start or restart), q1, q2 [rad] and
    w1, w2 [rad/s] of the last accepted sample, `fresh` (a new accepted sample not yet used by a
    control step: the caller clears it), `estimated` (its velocity came from the encoders, not
    only from the drive), w1_pred (w1 one period ahead), the brake and drive flags, `t` (time
    of the last sample heard, accepted or held), `answer_seq` (the sequence to answer).
    on_rebase(off1, off2) tells the owner of angle set-points about a re-based count offset;
    on_hold_lost() that the "M2 holds" reaction has no measurement any more.
    """

    def __init__(self, plant, counters: Counters, residual, on_fault, on_rebase, on_hold_lost):
        self.counters = counters
        self.residual = residual
        self._on_fault = on_fault
        self._on_rebase = on_rebase
        self._on_hold_lost = on_hold_lost
        self.est1 = VelocityEstimator(plant.m1_encoder_ticks)
        self.est2 = VelocityEstimator(plant.m2_encoder_ticks)
        self.valid = False
        self.fresh = False
        self.t = -math.inf
        self.q1 = self.w1 = self.q2 = self.w2 = 0.0
        self.brake = True
        self.sensed = False
        self.drive = False
        self.seq = -1                 # last accepted sample
        self.answer_seq = -1          # sample the next effort answers (accepted or held)
        self.held_sample = False      # the last accept() rejected an in-order sample: the
        #                               caller still answers it (step() holds)
        self.rejects_in_row = 0
        self._reject_times = [-math.inf]
        self._reject_i = 0
        self._last_jump_seq = -1      # sequence of the last sample rejected as a jump
        self.estimated = False
        self.w1_pred = 0.0            # w1 predicted one period ahead [rad/s]
        self.first = False            # the last accept() was the first accepted sample

    def set_params(self, drv) -> None:
        self.drv = drv
        self._period = 1.0 / drv.control_rate
        self.est1.set_params(drv.encoder_noise_ticks, drv.encoder_jump_ticks)
        self.est2.set_params(drv.encoder_noise_ticks, drv.encoder_jump_ticks)

    def clear_rejects(self) -> None:
        self._reject_times = [-math.inf] * len(self._reject_times)

    # ---- one sample ------------------------------------------------------------------------
    def accept(self, phase: int, t: float, m1_position: float, m1_velocity: float,
               m2_position: float, m2_velocity: float, brake_engaged: bool,
               brake_sensed: bool, drive_enabled: bool, sequence: int) -> int:
        """One sample taken at time t, in controller phase `phase`: FEEDBACK_ACCEPTED,
        FEEDBACK_DUPLICATE or FEEDBACK_REJECTED (see ShiftController.set_feedback)."""
        self.held_sample = False
        self.first = False
        self._faulted = phase == PHASE_FAULT
        running = phase not in FAILSAFE_PHASES
        restarted = False
        if self.valid:
            status = self._sequence(t, sequence, running)
            if status is not None:
                return status
            restarted = self._restarted
        # sample period from the sequence numbers (stamps may jitter or be garbage)
        if self.valid and not restarted and sequence > self.seq:
            dt = (sequence - self.seq) * self._period
        else:
            dt = 0.0
        bad, rebased = self._plausibility(sequence, m1_position, m1_velocity, m2_position,
                                          m2_velocity, dt)
        if rebased:
            dt = self._period
        if bad and self.valid and not restarted:
            self._hold_sample(t, sequence, bad)
            return FEEDBACK_REJECTED
        if bad:
            # nothing usable yet (first sample, or right after a restart): not answered
            self.counters.rejected_feedback += 1
            return FEEDBACK_REJECTED
        if rebased:
            self.residual.reset()
        self._estimate(phase, restarted, m1_position, m1_velocity, m2_position, m2_velocity, dt)
        self.first = not self.valid
        self.t = t
        self.brake = bool(brake_engaged)
        self.sensed = bool(brake_sensed)
        self.drive = bool(drive_enabled)
        self.seq = sequence
        self.answer_seq = sequence
        self.valid = True
        self.fresh = True
        return FEEDBACK_ACCEPTED

    def _fault(self, reason: str, code: int) -> None:
        self._on_fault(reason, REACTION_FAIL_SAFE, code)
        self._faulted = True

    def _sequence(self, t: float, sequence: int, running: bool):
        """Duplicate, late, restarted or gap: a status to return at once, or None."""
        cnt, drv = self.counters, self.drv
        self._restarted = False
        if sequence == self.seq:
            cnt.duplicate_feedback += 1
            return FEEDBACK_DUPLICATE
        if sequence < self.seq:
            if running and self.seq - sequence <= REORDER_WINDOW:
                cnt.rejected_feedback += 1         # late (reordered): a newer one is in force
                return FEEDBACK_REJECTED
            # the counter went back: the drive or its bridge restarted
            self._restarted = True
            cnt.feedback_restarts += 1
            if running:
                self._fault(f'feedback sequence restarted ({self.seq} -> {sequence}): the drive '
                            'or its bridge restarted', FAULT_DRIVE_RESTARTED)
            self.est1.reset()
            self.est2.reset()
            self.residual.reset()
            return None
        last = max(self.seq, self.answer_seq)
        gap = sequence - last - 1
        if gap > 0:
            cnt.lost_samples += gap
            cnt.feedback_gaps += 1
            self.residual.reset()
            if drv.pacing == 'feedback' and gap > drv.max_missing_samples and running:
                self._fault(f'lost {gap} feedback sample(s) (sequence {last} -> {sequence}; '
                            f'max_missing_samples {drv.max_missing_samples})',
                            FAULT_FEEDBACK_LOST)
                running = False
        if drv.pacing == 'feedback' and t - self.t > drv.feedback_timeout and running:
            # "feedback" pacing: t is the sample's stamp, so this is a gap in the samples. (In
            # "realtime" pacing t is the loop's receive time, and a late loop is an overrun,
            # not missing feedback; the controller's watchdog covers it.)
            self._fault(f'feedback gap of {1e3 * (t - self.t):.1f} ms (> feedback_timeout '
                        f'{1e3 * drv.feedback_timeout:.0f} ms)', FAULT_FEEDBACK_LOST)
        return None

    def _plausibility(self, sequence, m1_position, m1_velocity, m2_position, m2_velocity, dt):
        """(why the sample is unusable or '', whether it re-based the encoders)."""
        e1, e2, cnt = self.est1, self.est2, self.counters
        bad = ''
        rebased = False
        jumped = self._last_jump_seq
        self._last_jump_seq = -1
        if not (math.isfinite(m1_position) and math.isfinite(m1_velocity) and
                math.isfinite(m2_position) and math.isfinite(m2_velocity)):
            cnt.nonfinite_samples += 1
            return 'non-finite values', False
        stuck1 = e1.stuck(m1_position, m1_velocity, self._period)
        stuck2 = e2.stuck(m2_position, m2_velocity, self._period)
        if stuck1 or stuck2:
            cnt.stuck_samples += 1
            bad = ('M1' if stuck1 else 'M2') + ' encoder stuck (a repeated reading while moving)'
        elif dt > 0.0:
            k = dt / self._period
            # right after a rejected jump: does this sample continue the jumped reading (one
            # period on) rather than come back to the old track?
            after_jump = jumped >= 0 and jumped == sequence - 1
            back = abs(m1_position - (e1.theta + e1.w * dt)) <= e1.jump and \
                abs(m2_position - (e2.theta + e2.w * dt)) <= e2.jump
            if after_jump and not back and e1.follows_raw(m1_position, self._period) and \
                    e2.follows_raw(m2_position, self._period):
                # the count offset persists (counts lost or gained for good): re-base, the
                # velocity stays continuous, the angle takes the offset
                off1, off2 = e1.rebase(), e2.rebase()
                self._on_rebase(off1, off2)
                self.q1 += off1
                self.q2 += off2
                cnt.encoder_rebases += 1
                rebased = True
            elif not (e1.plausible(m1_position, dt, k, m1_velocity) and
                      e2.plausible(m2_position, dt, k, m2_velocity)):
                cnt.implausible_samples += 1
                bad = (f'M1 encoder jump of '
                       f'{e1.deviation(m1_position, dt, k, m1_velocity) / e1.q:.0f} counts'
                       if not e1.plausible(m1_position, dt, k, m1_velocity) else
                       f'M2 encoder jump of '
                       f'{e2.deviation(m2_position, dt, k, m2_velocity) / e2.q:.0f} counts')
                self._last_jump_seq = sequence
        e1.note_raw(m1_position, m1_velocity)
        e2.note_raw(m2_position, m2_velocity)
        return bad, rebased

    def _hold_sample(self, t: float, sequence: int, bad: str) -> None:
        """An in-order sample that cannot be used: counted, answered with the held estimate;
        max_rejected_samples within REJECT_WINDOW fault."""
        cnt = self.counters
        cnt.rejected_feedback += 1
        cnt.held_samples += 1
        self.rejects_in_row += 1
        self.answer_seq = sequence
        self.t = t                  # the link is alive; the data is not usable
        self.held_sample = True
        self.residual.reset()
        # max_rejected_samples within REJECT_WINDOW: the oldest of the last N is recent
        ring = self._reject_times
        n = self.drv.max_rejected_samples
        if len(ring) != n:
            ring = self._reject_times = [-math.inf] * n
            self._reject_i = 0
        ring[self._reject_i % n] = t
        self._reject_i += 1
        recent = t - ring[self._reject_i % n] <= REJECT_WINDOW
        if recent and not self._faulted:
            self._fault(f'{n} implausible feedback samples within {REJECT_WINDOW:g} s (last: '
                        f'{bad}; max_rejected_samples {n})', FAULT_FEEDBACK_IMPLAUSIBLE)
        elif recent:
            self._on_hold_lost()             # no measurement to hold with: fail-safe

    def _estimate(self, phase, restarted, m1_position, m1_velocity, m2_position, m2_velocity,
                  dt) -> None:
        """Velocity estimates of an accepted sample, w1 one period ahead, the residual."""
        e1, e2 = self.est1, self.est2
        self.rejects_in_row = 0
        w1_prev = self.w1
        had = self.valid and not restarted and dt > 0.0
        r0 = e1.resets + e2.resets
        w1 = e1.update(m1_position, m1_velocity, dt)
        w2 = e2.update(m2_position, m2_velocity, dt)
        self.counters.estimator_resets += e1.resets + e2.resets - r0
        self.estimated = had         # a velocity from the encoders, not only the drive's
        if had:
            # one-period linear extrapolation of w1 (the brake acts between samples)
            self.w1_pred = w1 + (w1 - w1_prev) * (self._period / dt)
            self.residual.update(phase, m1_position, m2_position, m1_position - self.q1,
                                 m2_position - self.q2, dt, self.w1, self.w2)
        else:
            self.w1_pred = w1
            self.residual.reset()
        self.q1, self.w1, self.q2, self.w2 = m1_position, w1, m2_position, w2


def drive_lost_its_driver(model, drv, w1: float, w2: float, drive_enabled: bool,
                          effort_sequence: int):
    """(lost, w_o): the first feedback sample shows the drive disabled while the plant moves
    after it had applied another driver's answers (effort_sequence > 0: its effort watchdog
    tripped, a previous driver stopped answering under way). Disabled at rest, e.g. a cold
    start, is taken over as usual; so is a drive that never applied an answer to one of its
    samples (effort_sequence -1, or 0: the efforts a starting driver sends before its first
    sample carry feedback_sequence 0, and a realtime drive applies them with the torque off)."""
    w_o = model.output_velocity(w1, w2) if math.isfinite(w1) and math.isfinite(w2) else 0.0
    moving = abs(w_o) >= max(drv.contact_min_speed, 0.05) or \
        (math.isfinite(w1) and abs(w1) >= drv.w_eps)
    return (not drive_enabled and moving and effort_sequence > 0), w_o
