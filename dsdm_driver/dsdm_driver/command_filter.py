"""The command filter of the shift controller (pure): validation, and the queue of commands
stamped in the future.

submit() checks a (tau_d, k_d, p_o) command as it arrives: a non-finite torque or a mode other
than MODE_HIGH_SPEED / MODE_HIGH_FORCE -> rejected (counted; nothing changes); stamped further
ahead than COMMAND_MAX_LEAD -> rejected; stamped before the command in force -> superseded
(dropped, counted: a late or reordered command must not undo a newer one); |torque| above the
limit of that mode's motor -> clamped (counted); an expected impulse whose set-point w1_d would
exceed M1's no-load speed -> clamped; a non-finite impulse = none (NaN). apply_due(t) applies, in
stamp order, every queued command whose stamp is <= t; the last one applied is the command in
force, and its application time feeds the command watchdog.
"""
from __future__ import annotations

import math

from .constants import MODE_HIGH_FORCE, MODE_HIGH_SPEED
from .counters import Counters

__all__ = ['CommandFilter', 'COMMAND_ACCEPTED', 'COMMAND_CLAMPED', 'COMMAND_REJECTED',
           'COMMAND_SUPERSEDED', 'COMMAND_MAX_LEAD', 'COMMAND_QUEUE_SIZE']

COMMAND_ACCEPTED = 0
COMMAND_CLAMPED = 1
COMMAND_REJECTED = 2
COMMAND_SUPERSEDED = 3

# Commands stamped further ahead than this are rejected (a clock mismatch would otherwise queue
# them for ever); the schedule commander publishes at most 10 s ahead.
COMMAND_MAX_LEAD = 10.0           # [s]
# Capacity of the queue of commands stamped in the future (COMMAND_QOS keeps 200).
COMMAND_QUEUE_SIZE = 256


class CommandFilter:
    """Validates commands and queues those stamped in the future (module doc)."""

    __slots__ = ('m1_limit', 'm2_limit', 'max_impulse', 'torque', 'mode', 'expected_impulse',
                 't_applied', 'stamp_in_force', 'ever_applied', 'counters',
                 '_qt', '_qstamp', '_qtorque', '_qmode', '_qimp', '_qn')

    def __init__(self, m1_limit: float, m2_limit: float, max_impulse: float,
                 counters: Counters):
        self.m1_limit = m1_limit
        self.m2_limit = m2_limit
        self.max_impulse = max_impulse
        self.counters = counters
        self.torque = 0.0
        self.mode = MODE_HIGH_FORCE   # before any command: see ShiftController.set_feedback
        self.expected_impulse = math.nan
        self.t_applied = -math.inf
        self.stamp_in_force = -math.inf   # effect time of the command in force
        self.ever_applied = False
        n = COMMAND_QUEUE_SIZE
        self._qt = [0.0] * n          # when it takes effect
        self._qstamp = [0.0] * n      # its stamp (earlier than _qt for a late command)
        self._qtorque = [0.0] * n
        self._qmode = [0] * n
        self._qimp = [0.0] * n
        self._qn = 0

    def set_limits(self, m1_limit: float, m2_limit: float) -> None:
        self.m1_limit = m1_limit
        self.m2_limit = m2_limit

    @property
    def queued(self) -> int:
        return self._qn

    def submit(self, t_now: float, t_effect: float, torque: float, mode: int,
               expected_impulse: float) -> int:
        """Validate one command; queue it for t_effect (NaN or <= t_now: apply at the next
        step). Returns COMMAND_ACCEPTED, _CLAMPED, _REJECTED or _SUPERSEDED."""
        cnt = self.counters
        if (mode != MODE_HIGH_SPEED and mode != MODE_HIGH_FORCE) or not math.isfinite(torque):
            cnt.rejected_commands += 1
            return COMMAND_REJECTED
        if t_effect == t_effect:
            if t_effect - t_now > COMMAND_MAX_LEAD:
                cnt.rejected_commands += 1
                return COMMAND_REJECTED
            if t_effect < self.stamp_in_force:
                cnt.superseded_commands += 1
                return COMMAND_SUPERSEDED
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
            cnt.clamped_commands += 1
        stamp = t_effect if t_effect == t_effect else t_now
        if t_effect != t_effect or t_effect < t_now:
            t_effect = t_now
        self._enqueue(t_now, t_effect, stamp, torque, mode, expected_impulse)
        return status

    def _enqueue(self, t_now, t_effect, stamp, torque, mode, impulse):
        qt = self._qt
        if self._qn == COMMAND_QUEUE_SIZE:
            # full: the earliest command takes effect now to make room (counted)
            self._apply(0, t_now)
            self._pop_front(1)
            self.counters.command_queue_overflows += 1
        # insertion in stamp order (normally appended at the end)
        i = self._qn
        while i > 0 and qt[i - 1] > t_effect:
            qt[i] = qt[i - 1]
            self._qstamp[i] = self._qstamp[i - 1]
            self._qtorque[i] = self._qtorque[i - 1]
            self._qmode[i] = self._qmode[i - 1]
            self._qimp[i] = self._qimp[i - 1]
            i -= 1
        qt[i] = t_effect
        self._qstamp[i] = stamp
        self._qtorque[i] = torque
        self._qmode[i] = mode
        self._qimp[i] = impulse
        self._qn += 1

    def _apply(self, i, t):
        self.torque = self._qtorque[i]
        self.mode = self._qmode[i]
        self.expected_impulse = self._qimp[i]
        self.stamp_in_force = self._qstamp[i]
        self.t_applied = t
        self.ever_applied = True

    def _pop_front(self, k):
        n = self._qn
        for j in range(k, n):
            self._qt[j - k] = self._qt[j]
            self._qstamp[j - k] = self._qstamp[j]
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
