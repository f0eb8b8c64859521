"""The driver's 1 Hz diagnostics: figures from the Counters record, the controller output and
the loop's self-measurement (plain dicts, DiagnosticsWindow), their level and the message
(diagnostic_status).

Level: ERROR in a fault or when the control loop does not run; WARN when a `warn` counter of
counters.COUNTERS (rejected, superseded commands and feedback, sync timeouts) or the missed
periods rose in the last window; else OK. An idle driver (torque enabled, no command: tau_d = 0)
is OK: the message says it is idle.
"""
from __future__ import annotations

import math

from diagnostic_msgs.msg import DiagnosticStatus, KeyValue

from .constants import FAULT_NAMES, PHASE_FAULT, PHASE_NAMES, REACTION_NAMES

__all__ = ['DiagnosticsWindow', 'diagnostic_status', 'loop_window']

_PERIOD_KEYS = ('period_mean', 'period_p50', 'period_p99', 'period_max', 'period_std',
                'late_fraction', 'compute_p50', 'compute_p99', 'compute_max')


class DiagnosticsWindow:
    """Builds one diagnostics report per call, with the counters' rises since the last one."""

    def __init__(self, now: float):
        self._t = now
        self._cycles = 0
        self._prev = {}

    def values(self, now: float, loop, ctrl, head: dict, extra: dict, output=None,
               window_figures=None) -> dict:
        """loop: the ControlLoop (or None when not configured); ctrl and output: the joint's
        ShiftController and CycleOutput (joint_channel.JointChannel); head: identity figures
        first (pacing, lifecycle); extra: figures of other parts (the sender thread);
        window_figures: the loop's (summary, feedback gap) of this window, taken once for
        every joint of the loop (loop_window); None: taken here."""
        window, self._t = now - self._t, now
        cycles = output.cycles if output is not None else 0
        new_cycles, self._cycles = cycles - self._cycles, cycles
        o, cnt = ctrl.out, ctrl.counters
        v = dict(head)
        v.update({
            'loop_running': bool(loop is not None and loop.running),
            'enabled': o.torque_enabled,
            'phase': o.phase,
            'phase_name': PHASE_NAMES.get(o.phase, str(o.phase)),
            'fault': o.fault,
            'fault_code': o.fault_code,
            'fault_name': FAULT_NAMES.get(o.fault_code, str(o.fault_code)),
            'fault_reaction': REACTION_NAMES.get(o.fault_reaction, str(o.fault_reaction)),
            'achieved_rate_hz': new_cycles / window if window > 0 else 0.0,
            'target_rate_hz': ctrl.drv.control_rate,
            'cycles': cycles,
        })
        if window_figures is None:
            window_figures = loop_window(loop, ctrl.drv.control_rate)
        summary, gap = window_figures
        for k in _PERIOD_KEYS:
            v[k] = summary.get(k, math.nan)
        v['period_jitter_std'] = v.pop('period_std')
        overruns = output.figures.overruns if output is not None else 0
        v['overruns'] = overruns
        phase = loop.phase if loop is not None else None
        if phase is not None:      # realtime pacing: cycles by fresh samples consumed (PhaseLock)
            v.update({'cycles_without_sample': phase.fresh[0],
                      'cycles_with_one_sample': phase.fresh[1],
                      'cycles_with_several_samples': phase.fresh[2],
                      # waits for samples since start: ~1 per cycle (one wake-up per
                      # period, every joint's sample there), more when they come apart
                      'loop_wakeups': phase.wakeups,
                      # [s] the longest wait for the drive's next sample: what feedback_timeout
                      # must cover on this machine (README, "Timeouts")
                      'feedback_gap_max': gap,
                      'feedback_gap_max_since_start': phase.gap_max_ns * 1e-9})
        if loop is not None:
            v['scheduling'] = loop.scheduling
        v.update({'command_stale': o.command_stale, 'mode': o.mode,
                  'mode_commanded': o.mode_commanded, 'torque_commanded': o.torque_commanded,
                  'nullspace_scale': o.nullspace_scale, 'torque_residual': o.torque_residual,
                  'contact_residual': o.contact_residual})
        v.update(cnt.items())
        v.update(extra)
        cur = dict(cnt.warn_values(), overruns=overruns)
        for k, c in cur.items():
            v['new_' + k] = c - self._prev.get(k, 0)
        self._prev = cur
        return v


def loop_window(loop, control_rate: float):
    """(period summary, longest feedback gap [s]) of the loop since the last call, and a new
    window: one loop serves every joint, so this is taken once per report."""
    if loop is None:
        return {}, math.nan
    summary = loop.stats.take_summary(1.1 / control_rate)
    gap = loop.phase.take_window_gap_max() if loop.phase is not None else math.nan
    return summary, gap


def _fmt(v) -> str:
    if isinstance(v, bool):
        return 'true' if v else 'false'
    if isinstance(v, float):
        return 'nan' if math.isnan(v) else f'{v:.6g}'
    return str(v)


_WARN_TEXT = {'new_rejected_commands': 'rejected commands',
              'new_superseded_commands': 'superseded commands',
              'new_rejected_feedback': 'rejected feedback',
              'new_overruns': 'missed periods', 'new_sync_timeouts': 'sync timeouts'}


def diagnostic_status(name: str, hardware_id: str, values: dict) -> DiagnosticStatus:
    """The values of DiagnosticsWindow.values() -> diagnostic_msgs/DiagnosticStatus (module doc
    for the level)."""
    phase = values.get('phase', 0)
    problems = []
    level = DiagnosticStatus.OK
    if phase == PHASE_FAULT:
        level = DiagnosticStatus.ERROR
        problems.append(f"fault {values.get('fault_name', '')}: {values.get('fault', '')}")
    elif not values.get('loop_running', False):
        level = DiagnosticStatus.ERROR
        problems.append('control loop not running')
    if values.get('effort_publishers', 0) > 1:
        level = DiagnosticStatus.ERROR
        problems.append(f"{values['effort_publishers'] - 1} other publisher(s) on "
                        'dsdm/hw/effort: another driver commands this drive')
    for key, value in values.items():
        if key.startswith('new_') and value:
            problems.append(f'{value} {_WARN_TEXT.get(key, key[4:])} in the last window')
            if level == DiagnosticStatus.OK:
                level = DiagnosticStatus.WARN
    if values.get('command_stale') and values.get('enabled'):
        problems.append('idle: no valid command, tau_d = 0')
    st = DiagnosticStatus()
    st.level = level
    st.name = name
    st.hardware_id = hardware_id
    st.message = (PHASE_NAMES.get(phase, str(phase)) + (': ' + '; '.join(problems)
                                                         if problems else ''))
    st.values = [KeyValue(key=k, value=_fmt(v)) for k, v in values.items()]
    return st
