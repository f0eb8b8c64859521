"""Digests of recorded closed-loop trajectories: the proof that a refactor changed no behaviour.

Each case runs the real sim core and the real shift controller in lockstep, in-process
(deterministic), and records every output field of every control cycle, plus the status of each
feedback sample. The digest of a case is one SHA-256 (16 hex digits) per field over the whole
run: floats by their IEEE-754 bits (every NaN written as one canonical NaN), ints, bools and
strings by value. `test_trajectories.py` compares a fresh run with `test/data/trajectories.json`.

    python -m tools.trajectory_digest            # compare with the stored digests
    python -m tools.trajectory_digest --write    # store new digests (after a deliberate change
                                                 # of behaviour; say so in the commit)

Run from test/ (or with test/ on sys.path), after `. .setup/env.sh`.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import os
import struct
import sys

from dsdm_driver import controller as C
from dsdm_sim_node.faults import Fault

from . import closed_loop
from .schedules import HF, HS, NAN, random_schedule, scenario_schedule

HERE = os.path.dirname(os.path.abspath(__file__))
STORE = os.path.join(os.path.dirname(HERE), 'data', 'trajectories.json')

# The recorded fields: name -> getter on (controller, output). The names are those of the
# ControllerOutput of the commit the digests were first taken at (97b728f); a field that moved
# or was renamed keeps its key here, with a getter on its new home.
_OUTPUT = (
    'm1_torque', 'm2_torque', 'phase', 'mode', 'mode_commanded', 'brake_engaged',
    'output_position', 'output_velocity', 'm1_velocity', 'm2_velocity', 'm1_velocity_target',
    'output_torque', 'torque_commanded', 'command_stale', 'contact_detected', 'fault',
    'nullspace_scale', 'contact_residual', 'time', 'fault_time', 'torque_residual')
_COUNTERS = (
    'last_shift_duration', 'last_sync_duration', 'last_release_duration', 'shift_count',
    'rejected_commands', 'clamped_commands', 'rejected_feedback', 'duplicate_feedback',
    'nullspace_saturations', 'main_saturations', 'sync_timeouts', 'resyncs', 'aborted_shifts',
    'contacts_detected', 'auto_downshifts', 'downshift_count', 'upshift_count', 'faults',
    'command_queue_overflows', 'shift_duration_max', 'shift_duration_sum', 'feedback_restarts',
    'lost_samples', 'feedback_gaps', 'implausible_samples', 'stuck_samples',
    'nonfinite_samples', 'held_samples', 'illegal_transitions', 'estimator_resets',
    'encoder_rebases')
_REACTION_WAS = {C.REACTION_NONE: '', C.REACTION_FAIL_SAFE: 'failsafe',
                 C.REACTION_M2_HOLDS: 'hold'}
FIELDS = {name: (lambda c, o, n=name: getattr(o, n)) for name in _OUTPUT}
FIELDS.update({name: (lambda c, o, n=name: getattr(c.counters, n)) for name in _COUNTERS})
FIELDS.update({
    'brake_engage': lambda c, o: o.brake_requested,
    'enable': lambda c, o: o.torque_enabled,
    'sequence': lambda c, o: o.feedback_sequence,
    'fault_reaction': lambda c, o: _REACTION_WAS[o.fault_reaction],
})


def _canonical(v) -> bytes:
    if isinstance(v, bool):
        return b'T' if v else b'F'
    if isinstance(v, int):
        return b'i' + str(v).encode()
    if isinstance(v, float):
        return b'd' + (b'NaN' if v != v else struct.pack('<d', v))
    if isinstance(v, str):
        return b's' + v.encode() + b'\x00'
    raise TypeError(f'cannot digest {type(v).__name__}: {v!r}')


def run_case(**kw):
    """One case through the closed loop (tools/closed_loop.run): ({field: digest}, cycles)."""
    hashes = {k: hashlib.sha256() for k in FIELDS}
    status = hashes['_feedback_status'] = hashlib.sha256()
    cycles = [0]

    def on_cycle(t, c, o, core):
        cycles[0] += 1
        for k, get in FIELDS.items():
            hashes[k].update(_canonical(get(c, o)))

    def on_event(kind, value):
        if kind in ('dead', 'silent'):
            status.update(kind.encode())
        else:
            status.update(_canonical(value[0]) + _canonical(value[1]))
    closed_loop.run(on_cycle=on_cycle, on_event=on_event, rows=False, **kw)
    return {k: h.hexdigest()[:16] for k, h in hashes.items()}, cycles[0]


def cases():
    """name -> kwargs of run_case: every scenario, every injected fault, noise, random and bad
    commands, both pacings."""
    css = scenario_schedule('constant_speed_shift')
    out = {}
    for name, secs in (('free_motion', 0.5), ('fixed_ground', 0.6), ('stiff_object', 1.0),
                       ('compliant_object', 0.8), ('constant_speed_shift', 0.8)):
        for pacing in ('feedback', 'realtime'):
            out[f'{name}/{pacing}'] = dict(scenario=name, seconds=secs,
                                           schedule=scenario_schedule(name), pacing=pacing)
    out['constant_speed_shift/prep_off'] = dict(
        scenario='constant_speed_shift', seconds=0.8, schedule=css,
        drv=dict(preparation_enabled=False))
    out['constant_speed_shift/unsensed'] = dict(
        scenario='constant_speed_shift', seconds=0.8, schedule=css, sim=dict(brake_sensed=False))
    out['constant_speed_shift/ahead'] = dict(
        scenario='constant_speed_shift', seconds=0.8, schedule=css, ahead=0.05)
    faults = {
        'brake_no_engage': ([Fault('brake_no_engage', 0.25, duration=0.15)], [0.5]),
        'brake_no_engage_forever': ([Fault('brake_no_engage', 0.25)], []),
        'brake_late_30': ([Fault('brake_late', 0.25, delay=0.03)], []),
        'brake_late_80': ([Fault('brake_late', 0.25, delay=0.08)], [0.45]),
        'encoder_jump_glitch': ([Fault('encoder_jump', 0.2, motor='m1', ticks=500,
                                       duration=0.001)], []),
        'encoder_jump_persist': ([Fault('encoder_jump', 0.2, motor='m2', ticks=-300)], []),
        'encoder_glitches': ([Fault('encoder_jump', 0.2 + 0.01 * i, motor='m1', ticks=500,
                                    duration=0.001) for i in range(3)], [0.45]),
        'encoder_frozen_m1': ([Fault('encoder_frozen', 0.2, motor='m1')], []),
        'encoder_frozen_m2': ([Fault('encoder_frozen', 0.2, motor='m2')], []),
        'dropout_1': ([Fault('feedback_dropout', 0.2, periods=1)], []),
        'dropout_5': ([Fault('feedback_dropout', 0.2, periods=5)], [0.35]),
        'sequence_gap_3': ([Fault('sequence_gap', 0.2, periods=3)], [0.35]),
        'restart': ([Fault('restart', 0.2, periods=20)], [0.3]),
        'torque_loss_m2': ([Fault('torque_loss', 0.3, motor='m2')], []),
        'brake_slip': ([Fault('brake_slip', 0.35, holding_torque=0.2)], [0.6]),
    }
    for name, (fl, clears) in faults.items():
        out[f'fault/{name}'] = dict(scenario='constant_speed_shift', seconds=0.7, schedule=css,
                                    faults=fl, clear_at=clears)
    out['fault/brake_slip_pressed'] = dict(
        scenario='fixed_ground', seconds=0.6, schedule=lambda t: (0.029, HS, NAN),
        faults=[Fault('brake_slip', 0.2, holding_torque=0.2)], clear_at=[0.5])
    out['fault/torque_loss_m1'] = dict(
        scenario='free_motion', seconds=0.3, schedule=lambda t: (0.02, HS, NAN),
        faults=[Fault('torque_loss', 0.05, motor='m1')], drv=dict(preparation_enabled=False))
    out['fault/torque_loss_m2_noprep'] = dict(
        scenario='constant_speed_shift', seconds=0.5, schedule=css,
        faults=[Fault('torque_loss', 0.3, motor='m2')], drv=dict(preparation_enabled=False))
    out['fault/unsensed_no_engage'] = dict(
        scenario='constant_speed_shift', seconds=0.5, schedule=css,
        faults=[Fault('brake_no_engage', 0.25)], sim=dict(brake_sensed=False))
    out['fault/brake_slip_ground'] = dict(
        scenario='fixed_ground', seconds=0.5, schedule=lambda t: (0.02, HS, NAN),
        faults=[Fault('brake_slip', 0.2, holding_torque=0.2)], clear_at=[0.4])
    # the watchdog cases at short timeouts (10 ms feedback, 20 ms effort: the defaults these
    # digests were written with), so that each gap trips within the half-second run
    short = dict(drv=dict(feedback_timeout=0.010), sim=dict(effort_timeout=0.020))
    out['driver_dead'] = dict(scenario='constant_speed_shift', seconds=0.5, schedule=css,
                              mute=(0.2, 0.23), clear_at=[0.4], **short)
    out['feedback_lost_realtime'] = dict(scenario='constant_speed_shift', seconds=0.5,
                                         schedule=css, mute=(0.2, 0.215), pacing='realtime',
                                         clear_at=[0.4], **short)
    out['efforts_lost'] = dict(scenario='constant_speed_shift', seconds=0.5, schedule=css,
                               efforts_lost=(0.2, 0.25), clear_at=[0.4], **short)
    out['driver_restart'] = dict(scenario='constant_speed_shift', seconds=0.5, schedule=css,
                                 restart_driver=(0.2, 0.25, 0.3), **short)
    out['sync_timeout/stay'] = dict(
        scenario='free_motion', seconds=0.8, schedule=lambda t: (0.05 if t < 0.3 else 0.02,
                                                                 HS if t < 0.3 else HF, NAN),
        drv=dict(sync_timeout=0.05))
    out['sync_timeout/fault'] = dict(
        scenario='free_motion', seconds=0.8, schedule=lambda t: (0.05 if t < 0.3 else 0.02,
                                                                 HS if t < 0.3 else HF, NAN),
        drv=dict(sync_timeout=0.05, sync_timeout_policy='fault'), clear_at=[0.6])
    out['enable_toggle'] = dict(
        scenario='constant_speed_shift', seconds=0.8, schedule=css,
        enable=lambda t: not (0.1 <= t < 0.15 or 0.5 <= t < 0.52))
    out['command_timeout'] = dict(
        scenario='free_motion', seconds=0.6, schedule=lambda t: (0.01, HS, NAN) if t < 0.1
        else None)
    for seed in (1, 2, 3):
        out[f'random/{seed}'] = dict(scenario='free_motion', seconds=2.0,
                                     schedule=random_schedule(seed, 2.0, impulses=True))
        out[f'random_bad/{seed}'] = dict(scenario='fixed_ground', seconds=1.0,
                                         schedule=random_schedule(10 + seed, 1.0, bad=True))
        out[f'noise/{seed}'] = dict(
            scenario='stiff_object', seconds=0.6, schedule=scenario_schedule('stiff_object'),
            sim=dict(encoder_noise_ticks=1, velocity_noise=5.0, seed=seed))
        out[f'random_noise/{seed}'] = dict(
            scenario='free_motion', seconds=1.5, schedule=random_schedule(20 + seed, 1.5),
            sim=dict(encoder_noise_ticks=1, velocity_noise=5.0, seed=seed), pacing='realtime')
    return out


def digest_all(only=None) -> dict:
    res = {}
    for name, kw in cases().items():
        if only and name not in only:
            continue
        d, n = run_case(**kw)
        res[name] = {'cycles': n, 'fields': d}
    return res


def compare(stored: dict, fresh: dict) -> list[str]:
    """Lines describing each difference (empty: bit-identical)."""
    problems = []
    for name, want in stored.items():
        got = fresh.get(name)
        if got is None:
            problems.append(f'{name}: case not run')
            continue
        if got['cycles'] != want['cycles']:
            problems.append(f"{name}: {got['cycles']} cycles, stored {want['cycles']}")
        for k, h in want['fields'].items():
            g = got['fields'].get(k)
            if g is None:
                problems.append(f'{name}: field {k} not recorded')
            elif g != h:
                problems.append(f'{name}: field {k} differs')
    return problems


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog='python -m tools.trajectory_digest',
                                 description=__doc__.split('\n\n')[0])
    ap.add_argument('--write', action='store_true', help=f'store the digests in {STORE}')
    args = ap.parse_args(argv)
    fresh = digest_all()
    if args.write:
        os.makedirs(os.path.dirname(STORE), exist_ok=True)
        with open(STORE, 'w') as f:
            json.dump(fresh, f, indent=1, sort_keys=True)
            f.write('\n')
        print(f'wrote {len(fresh)} cases to {STORE}')
        return 0
    with open(STORE) as f:
        stored = json.load(f)
    problems = compare(stored, fresh)
    for p in problems:
        print(p)
    print(f'{len(stored)} cases: ' + ('bit-identical' if not problems else
                                      f'{len(problems)} differences'))
    return 1 if problems else 0


if __name__ == '__main__':
    sys.exit(main())
