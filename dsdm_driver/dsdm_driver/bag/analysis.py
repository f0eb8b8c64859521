"""Shift analysis of a DSDM run from plain arrays (no rclpy; report.py turns a bag into arrays).

Inputs are column dicts of numpy arrays, one entry per message, time `t` in seconds on one time
base (header stamps: sim time in lockstep runs, feedback time on hardware), already shifted so the
first State is at t = 0 (`t0` is subtracted from the SimTruth event times too):

  state:   t, mode, mode_commanded, phase, brake_engaged, brake_requested, output_velocity,
           m1_velocity, m2_velocity, m1_velocity_target, m1_torque, m2_torque, torque_commanded,
           contact_detected, last_shift_duration, last_sync_duration, shift_count, ...
  truth:   t, output_velocity, m1_velocity, m2_velocity, m1_torque_applied, m2_torque_applied,
           brake_engaged, contact, last_contact_time, last_brake_lock_time   (optional)
  command: t, torque, mode                                                      (optional)

Down-shift (HS -> HF) events, one per entry into PHASE_SYNCHRONIZING/PHASE_ENGAGING:
  request_time   first cycle of the shift (the driver accepted the request);
  sync_time      first cycle in PHASE_ENGAGING (|w1| < w_eps, brake requested);
  engage_time    first cycle the driver sees the brake engaged (sensed, or delayed request);
  m1_speed_at_engagement  |w1| when the brake locked: the true value of the last sim sample before
                 the lock when SimTruth is present, else the driver's estimate one cycle before
                 engage_time;
  contact_time   true contact onset (SimTruth.last_contact_time) that precedes the lock, and
  contact_to_hf  true brake lock instant (SimTruth.last_brake_lock_time, or engage_time without
                 truth) minus contact_time;
  detection_time rising edge of State.contact_detected before the request (trigger 'contact').
Up-shift (HF -> HS) events: PHASE_RELEASING entered from PHASE_HIGH_FORCE until PHASE_HIGH_SPEED.
"""
from __future__ import annotations

import math

import numpy as np

from dsdm_msgs.msg import State

PHASE_NAMES = {getattr(State, n): n[len('PHASE_'):].lower() for n in dir(State)
               if n.startswith('PHASE_')}
_SHIFTING = (State.PHASE_SYNCHRONIZING, State.PHASE_ENGAGING)
_NAN = math.nan


def _first(mask: np.ndarray, start: int, stop: int) -> int | None:
    idx = np.flatnonzero(mask[start:stop])
    return int(start + idx[0]) if idx.size else None


def _f(x) -> float:
    return float(x) if x is not None else _NAN


def _contact_onsets(truth: dict | None) -> np.ndarray:
    """Distinct finite values of last_contact_time, sorted (true contact onsets)."""
    if not truth or len(truth.get('t', ())) == 0:
        return np.array([])
    v = np.asarray(truth['last_contact_time'], dtype=float)
    v = v[np.isfinite(v)]
    return np.unique(v)


def _lock_instants(truth: dict | None) -> np.ndarray:
    if not truth or len(truth.get('t', ())) == 0:
        return np.array([])
    v = np.asarray(truth['last_brake_lock_time'], dtype=float)
    return np.unique(v[np.isfinite(v)])


def downshifts(state: dict, truth: dict | None = None) -> list[dict]:
    t = np.asarray(state['t'], dtype=float)
    phase = np.asarray(state['phase'], dtype=int)
    n = len(t)
    if n == 0:
        return []
    shifting = np.isin(phase, _SHIFTING)
    starts = [i for i in range(n) if shifting[i] and (i == 0 or not shifting[i - 1])]
    engaged = np.asarray(state['brake_engaged'], dtype=bool)
    detected = np.asarray(state.get('contact_detected', np.zeros(n)), dtype=bool)
    w1 = np.asarray(state['m1_velocity'], dtype=float)
    onsets = _contact_onsets(truth)
    locks = _lock_instants(truth)
    if truth is not None and len(truth.get('t', ())):
        tt = np.asarray(truth['t'], dtype=float)
        tw1 = np.asarray(truth['m1_velocity'], dtype=float)
        tlocked = np.asarray(truth['brake_engaged'], dtype=bool)
    else:
        tt = None
    events = []
    prev_end_t = -math.inf
    for k, i in enumerate(starts):
        nxt = starts[k + 1] if k + 1 < len(starts) else n
        # the run of shifting phases, then what came after it
        j_end = _first(~shifting, i, nxt)
        end = j_end if j_end is not None else nxt
        after = int(phase[end]) if end < n else None
        j_sync = _first(phase == State.PHASE_ENGAGING, i, end)
        k_eng = _first(engaged, i, min(n, end + 1))
        ok = after == State.PHASE_HIGH_FORCE and k_eng is not None
        ev = {'index': k + 1,
              'request_time': float(t[i]),
              'sync_time': _f(t[j_sync]) if j_sync is not None else _NAN,
              'engage_time': float(t[k_eng]) if ok else _NAN,
              'outcome': 'engaged' if ok else (
                  f'aborted ({PHASE_NAMES.get(after, after)})' if after is not None
                  else 'incomplete (bag ends)')}
        ev['sync_duration'] = ev['sync_time'] - ev['request_time']
        ev['engage_duration'] = ev['engage_time'] - ev['request_time']
        # driver-side |w1| one cycle before the brake was seen engaged
        ev['m1_speed_at_engagement_driver'] = abs(float(w1[k_eng - 1])) \
            if ok and k_eng > 0 else _NAN
        # true lock instant and |w1| just before it
        lock = _NAN
        if ok and locks.size:
            cand = locks[(locks >= ev['request_time'] - 1e-9) &
                         (locks <= ev['engage_time'] + 1e-9)]
            if cand.size:
                lock = float(cand[0])
        ev['true_lock_time'] = lock
        if tt is not None and math.isfinite(lock):
            before = np.flatnonzero((tt <= lock + 1e-12) & ~tlocked)
            ev['m1_speed_at_engagement'] = abs(float(tw1[before[-1]])) if before.size else _NAN
            ev['m1_speed_source'] = 'sim truth'
        else:
            ev['m1_speed_at_engagement'] = ev['m1_speed_at_engagement_driver']
            ev['m1_speed_source'] = 'driver estimate'
        # contact that led to this shift: the last onset after the previous shift, before lock
        hf_instant = lock if math.isfinite(lock) else ev['engage_time']
        ev['contact_time'] = _NAN
        if onsets.size:
            limit = hf_instant if math.isfinite(hf_instant) else ev['request_time'] + 1.0
            cand = onsets[(onsets > prev_end_t) & (onsets <= limit + 1e-9)]
            if cand.size:
                ev['contact_time'] = float(cand[-1])
        ev['contact_to_hf'] = hf_instant - ev['contact_time'] \
            if math.isfinite(ev['contact_time']) else _NAN
        # the driver's own contact detection
        jd = i if detected[i] else (i - 1 if i > 0 and detected[i - 1] else None)
        if jd is not None:
            while jd > 0 and detected[jd - 1]:
                jd -= 1
        ev['detection_time'] = float(t[jd]) if jd is not None else _NAN
        ev['trigger'] = 'contact' if jd is not None else 'command'
        events.append(ev)
        if ok:
            prev_end_t = hf_instant
    return events


def upshifts(state: dict) -> list[dict]:
    t = np.asarray(state['t'], dtype=float)
    phase = np.asarray(state['phase'], dtype=int)
    n = len(t)
    out = []
    for i in range(1, n):
        if phase[i] == State.PHASE_RELEASING and phase[i - 1] != State.PHASE_RELEASING:
            j = _first(phase != State.PHASE_RELEASING, i, n)
            after = int(phase[j]) if j is not None else None
            ok = after == State.PHASE_HIGH_SPEED
            out.append({'index': len(out) + 1, 'request_time': float(t[i]),
                        'done_time': float(t[j]) if ok else _NAN,
                        'duration': float(t[j] - t[i]) if ok else _NAN,
                        'outcome': 'released' if ok else (
                            f'aborted ({PHASE_NAMES.get(after, after)})' if after is not None
                            else 'incomplete (bag ends)')})
    return out


def _stats(values) -> dict:
    v = np.asarray([x for x in values if math.isfinite(x)], dtype=float)
    if v.size == 0:
        return {'count': 0, 'mean': _NAN, 'min': _NAN, 'max': _NAN}
    return {'count': int(v.size), 'mean': float(v.mean()), 'min': float(v.min()),
            'max': float(v.max())}


def analyse_columns(state: dict, truth: dict | None = None,
                    command: dict | None = None) -> dict:
    """The report figures (see module doc) as a JSON-ready dict (NaN where not available)."""
    down = downshifts(state, truth)
    up = upshifts(state)
    t = np.asarray(state['t'], dtype=float)
    last = (lambda k: int(state[k][-1]) if k in state and len(state[k]) else 0)
    faults = sorted({f for f in state.get('fault', []) if f})
    out = {
        'state_samples': int(len(t)),
        'duration': float(t[-1] - t[0]) if len(t) else 0.0,
        'downshifts': down,
        'upshifts': up,
        'summary': {
            'downshifts': len(down),
            'downshifts_engaged': sum(1 for e in down if e['outcome'] == 'engaged'),
            'upshifts': len(up),
            'sync_duration': _stats(e['sync_duration'] for e in down),
            'engage_duration': _stats(e['engage_duration'] for e in down),
            'm1_speed_at_engagement': _stats(e['m1_speed_at_engagement'] for e in down),
            'contact_to_hf': _stats(e['contact_to_hf'] for e in down),
            'upshift_duration': _stats(e['duration'] for e in up),
        },
        'driver': {'shift_count': last('shift_count'),
                   'rejected_commands': last('rejected_commands'),
                   'clamped_commands': last('clamped_commands'),
                   'rejected_feedback': last('rejected_feedback'),
                   'overruns': last('overruns'), 'faults': faults},
    }
    if truth is not None and len(truth.get('t', ())):
        out['truth'] = {'samples': int(len(truth['t'])),
                        'contacts': int(_contact_onsets(truth).size),
                        'brake_locks': int(_lock_instants(truth).size)}
    if command is not None:
        out['commands'] = int(len(command.get('t', ())))
    return out


def shift_table(result: dict) -> str:
    """Aligned text table of the down-shifts (times in s, durations in ms)."""
    def ms(x):
        return f'{x * 1e3:.1f}' if math.isfinite(x) else '-'

    def s(x):
        return f'{x:.4f}' if math.isfinite(x) else '-'

    head = ['#', 'request [s]', 'sync [ms]', 'brake engaged [ms]', '|w1| at lock [rad/s]',
            'contact [s]', 'contact->HF [ms]', 'trigger', 'outcome']
    rows = [[str(e['index']), s(e['request_time']), ms(e['sync_duration']),
             ms(e['engage_duration']),
             f'{e["m1_speed_at_engagement"]:.2f}' if math.isfinite(
                 e['m1_speed_at_engagement']) else '-',
             s(e['contact_time']), ms(e['contact_to_hf']), e['trigger'], e['outcome']]
            for e in result['downshifts']]
    widths = [max(len(r[c]) for r in [head] + rows) for c in range(len(head))]
    line = lambda r: '  '.join(v.rjust(w) for v, w in zip(r, widths))  # noqa: E731
    out = ['Down-shifts (HS -> HF); sync / brake engaged are measured from the request', line(head),
           line(['-' * w for w in widths])] + [line(r) for r in rows]
    if not rows:
        out.append('(none)')
    if result['upshifts']:
        out += ['', 'Up-shifts (HF -> HS)']
        out += [f'  #{e["index"]}: request {s(e["request_time"])} s, released after '
                f'{ms(e["duration"])} ms ({e["outcome"]})' for e in result['upshifts']]
    return '\n'.join(out) + '\n'


def from_json(obj):
    """None -> NaN, recursively: the inverse of json_ready for the float figures (tables,
    plots)."""
    if isinstance(obj, dict):
        return {k: from_json(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [from_json(v) for v in obj]
    return math.nan if obj is None else obj


def json_ready(obj):
    """NaN/inf -> None, numpy scalars -> Python, recursively."""
    if isinstance(obj, dict):
        return {k: json_ready(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_ready(v) for v in obj]
    if isinstance(obj, (np.floating, float)):
        return float(obj) if math.isfinite(obj) else None
    if isinstance(obj, np.integer):
        return int(obj)
    return obj
