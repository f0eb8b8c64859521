"""The controller's counters and shift statistics: one record, one table (pure, no ROS).

`COUNTERS` lists every counter and figure once, with its unit and meaning; the `Counters` record
is generated from it, and so are the driver's /diagnostics values (`Counters.items()`) and the
counters of dsdm_msgs/State (its fields take the record's values by name, conversions.py).
Adding a counter is one line here (and a field in State.msg if State should carry it).
`warn=True` marks the bad-input and shift-failure counters: a rise within a diagnostics window
makes /diagnostics WARN and says so.
"""
from __future__ import annotations

import math
from typing import NamedTuple

__all__ = ['Entry', 'COUNTERS', 'Counters']


class Entry(NamedTuple):
    name: str
    unit: str            # 'count' for counters
    description: str
    warn: bool = False   # a rise in a diagnostics window is a warning


def _c(name, description, warn=False):
    return Entry(name, 'count', description, warn)


def _f(name, unit, description):
    return Entry(name, unit, description)


COUNTERS: tuple[Entry, ...] = (
    # commands
    _c('rejected_commands', 'commands rejected: non-finite torque, unknown mode, or stamped '
       'more than COMMAND_MAX_LEAD ahead (or undecodable)', warn=True),
    _c('clamped_commands', 'commands whose torque or expected impulse was clamped'),
    _c('superseded_commands', 'stamped commands older than the one in force (dropped)',
       warn=True),
    _c('command_queue_overflows', 'future-stamped commands applied early: queue full'),
    # feedback
    _c('rejected_feedback', 'feedback samples rejected: undecodable, out of order, '
       'non-finite, encoder jump or stuck encoder', warn=True),
    _c('duplicate_feedback', 'feedback samples with the sequence already answered'),
    _c('lost_samples', 'feedback samples missing from the sequence (realtime: also samples '
       'superseded before the loop took them)'),
    _c('feedback_gaps', 'sequence jumps > 1'),
    _c('feedback_restarts', 'feedback sequences that went back (the drive restarted)'),
    _c('implausible_samples', 'samples whose angle jumped beyond encoder_jump_ticks'),
    _c('stuck_samples', 'samples with a repeated reading while moving'),
    _c('nonfinite_samples', 'samples with non-finite values'),
    _c('held_samples', 'cycles answered with the held estimate (sample rejected)'),
    _c('encoder_rebases', 'persistent encoder count offsets taken over'),
    _c('estimator_resets', 'velocity estimator resets (large changes passed at once)'),
    # torques
    _c('main_saturations', 'cycles whose main-loop torque was clipped to the motor envelope'),
    _c('nullspace_saturations', 'cycles whose nullspace term was scaled down (alpha < 1)'),
    # shifts
    _c('shift_count', 'completed shifts, down and up'),
    _c('downshift_count', 'completed down-shifts (HS -> HF)'),
    _c('upshift_count', 'completed up-shifts (HF -> HS)'),
    _c('sync_timeouts', 'down-shifts not synchronised within sync_timeout', warn=True),
    _c('resyncs', 'brake requests withdrawn because |w1| reached w_eps again'),
    _c('aborted_shifts', 'shifts given up (the target mode changed back, sync timeout)'),
    _c('deferred_shifts', 'commanded down-shifts deferred: the output faster than HF can hold'),
    _c('contacts_detected', 'contacts the encoder-based detector reported'),
    _c('auto_downshifts', 'down-shifts requested by a detected contact'),
    _f('last_shift_duration', 's', 'last down-shift, request to brake engaged (NaN: none)'),
    _f('last_sync_duration', 's', 'last down-shift, request to |w1| < w_eps (NaN: none)'),
    _f('last_release_duration', 's', 'last up-shift, request to brake released (NaN: none)'),
    _f('shift_duration_max', 's', 'longest down-shift (NaN: none)'),
    _f('shift_duration_sum', 's', 'sum of the down-shift durations'),
    # faults
    _c('faults', 'faults latched'),
    _c('illegal_transitions', 'phase changes outside the transition table (must stay 0)'),
)


class Counters:
    """The record of COUNTERS (counters start at 0, figures at NaN, except sums at 0)."""

    __slots__ = tuple(e.name for e in COUNTERS)

    def __init__(self):
        for e in COUNTERS:
            setattr(self, e.name, 0 if e.unit == 'count' else
                    (0.0 if e.name.endswith('_sum') else math.nan))

    @property
    def mean_shift_duration(self) -> float:
        """Mean down-shift duration [s] (NaN: none yet)."""
        return self.shift_duration_sum / self.downshift_count if self.downshift_count \
            else math.nan

    def items(self):
        """(name, value) of every entry, then the derived mean_shift_duration."""
        for e in COUNTERS:
            yield e.name, getattr(self, e.name)
        yield 'mean_shift_duration', self.mean_shift_duration

    def warn_values(self) -> dict:
        return {e.name: getattr(self, e.name) for e in COUNTERS if e.warn}
