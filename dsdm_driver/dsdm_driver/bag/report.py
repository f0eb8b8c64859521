"""report: the analysis a DSDM user wants from a recorded run.

    report BAG [-o DIR] [--namespace NS]

Reads dsdm/state (required) and, when present, dsdm/sim/truth and dsdm/command (found by type,
under NS when given), and writes into DIR (default BAG_report/):
  shifts.txt     table of down-shifts: request time, synchronisation and brake engagement times
                 after the request, |w1| at the lock, contact -> high-force time; and up-shifts;
  summary.json   the same figures (analysis.analyse_columns; null where not available);
  overview.png   output velocity, w1 (+ target), w2, motor torques, mode / phase / brake against
                 time, contacts and shifts marked (like the seed's experiment figures);
  shift_N.png    the same around each down-shift (first 10).
`analyse(bag)` returns the summary dict (for tests). Times are header stamps (sim time in
lockstep) relative to the first State; log_time is used when the stamps are all zero.
"""
from __future__ import annotations

import json
import math
import os
import sys

import numpy as np

from . import cli
from .analysis import PHASE_NAMES, analyse_columns, from_json, json_ready, shift_table
from .reader import Bag, BagError, open_bag

PROG = 'report'
STATE_TYPE = 'dsdm_msgs/msg/State'
TRUTH_TYPE = 'dsdm_msgs/msg/SimTruth'
COMMAND_TYPE = 'dsdm_msgs/msg/Command'

STATE_FIELDS = ('mode', 'mode_commanded', 'phase', 'torque_enabled', 'brake_engaged', 'brake_requested',
                'output_position', 'output_velocity', 'm1_velocity', 'm2_velocity',
                'm1_velocity_target', 'm1_torque', 'm2_torque', 'output_torque',
                'torque_commanded', 'contact_detected', 'last_shift_duration',
                'last_sync_duration', 'shift_count', 'rejected_commands', 'clamped_commands',
                'rejected_feedback', 'overruns', 'feedback_sequence')
TRUTH_FIELDS = ('feedback_sequence', 'output_position', 'output_velocity', 'm1_velocity', 'm2_velocity',
                'm1_torque_applied', 'm2_torque_applied', 'brake_requested', 'brake_engaged',
                'brake_slipping', 'contact', 'contact_torque', 'object_position',
                'object_velocity', 'last_contact_time',
                'last_brake_lock_time', 'last_brake_release_time', 'kinetic_energy')
COMMAND_FIELDS = ('torque', 'mode', 'expected_impulse')


class ReportError(Exception):
    pass


def _pick_topic(bag_topics, type_name, namespace):
    names = sorted(t.name for t in bag_topics if t.type == type_name)
    if namespace:
        ns = '/' + namespace.strip('/')
        names = [n for n in names if n.startswith(ns + '/')]
    return names


def _columns(msgs, fields, msg_type):
    from rclpy.serialization import deserialize_message
    cols = {f: [] for f in fields}
    stamps, logs = [], []
    for m in msgs:
        x = deserialize_message(m.data, msg_type)
        stamps.append(x.header.stamp.sec + x.header.stamp.nanosec * 1e-9)
        logs.append(m.log_time * 1e-9)
        for f in fields:
            cols[f].append(getattr(x, f))
    out = {f: np.asarray(v) for f, v in cols.items() if f != 'fault'}
    if 'fault' in cols:
        out['fault'] = list(cols['fault'])
    out['stamp'] = np.asarray(stamps, dtype=float)
    out['log_time'] = np.asarray(logs, dtype=float)
    return out


def load_columns(bag: Bag, namespace: str | None = None):
    """(state, truth or None, command or None, topics used, time base) from a bag."""
    from dsdm_msgs.msg import Command, SimTruth, State
    d = bag.describe()
    found = {}
    for key, type_name in (('state', STATE_TYPE), ('truth', TRUTH_TYPE),
                           ('command', COMMAND_TYPE)):
        names = _pick_topic(d['topics'], type_name, namespace)
        if len(names) > 1:
            cli.warn(PROG, f'several {type_name} topics ({", ".join(names)}); using {names[0]} '
                           f'(choose with --namespace)')
        if names:
            found[key] = names[0]
    if 'state' not in found:
        raise ReportError(f'{bag.path} has no {STATE_TYPE} topic (dsdm/state) '
                          f'{"under " + namespace + " " if namespace else ""}to analyse')
    msgs = bag.read_all(list(found.values()))
    state = _columns(msgs.get(found['state'], []), STATE_FIELDS + ('fault',), State)
    if len(state['stamp']) == 0:
        raise ReportError(f'{found["state"]} has no messages in {bag.path}')
    truth = _columns(msgs.get(found['truth'], []), TRUTH_FIELDS, SimTruth) \
        if 'truth' in found else None
    command = _columns(msgs.get(found['command'], []), COMMAND_FIELDS, Command) \
        if 'command' in found else None
    base = 'header.stamp' if np.any(state['stamp'] != 0) else 'log_time'
    key = 'stamp' if base == 'header.stamp' else 'log_time'
    t0 = float(state[key][0])
    state['t'] = state[key] - t0
    for cols in (truth, command):
        if cols is not None:
            cols['t'] = cols[key if np.any(cols[key] != 0) else 'log_time'] - t0
    if truth is not None:
        for f in ('last_contact_time', 'last_brake_lock_time', 'last_brake_release_time'):
            truth[f] = truth[f] - t0 if base == 'header.stamp' else np.full_like(truth[f],
                                                                                 np.nan)
    return state, truth, command, found, base, t0


def analyse(bag, namespace: str | None = None) -> dict:
    """The report figures of a bag (path or Bag) as a JSON-ready dict."""
    if not isinstance(bag, Bag):
        bag = open_bag(bag)
    state, truth, command, found, base, t0 = load_columns(bag, namespace)
    result = analyse_columns(state, truth, command)
    result['bag'] = bag.path
    result['topics'] = found
    result['time_base'] = base
    result['t0'] = t0
    result['problems'] = list(bag.problems)
    return json_ready(result)


# ---- plots -----------------------------------------------------------------------------------

def _plot(state, truth, result, path, window=None, title=''):
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    t = state['t']
    sel = slice(None)
    tsel = slice(None)
    if window is not None:
        sel = (t >= window[0]) & (t <= window[1])
        if truth is not None:
            tsel = (truth['t'] >= window[0]) & (truth['t'] <= window[1])
    fig, ax = plt.subplots(5, 1, figsize=(9, 11), sharex=True)
    has_truth = truth is not None and len(truth['t']) > 0
    ax[0].plot(t[sel], state['output_velocity'][sel], label='w_o driver')
    if has_truth:
        ax[0].plot(truth['t'][tsel], truth['output_velocity'][tsel], '--', label='w_o true')
    ax[0].set_ylabel('output velocity\n[rad/s]')
    ax[1].plot(t[sel], state['m1_velocity'][sel], label='w1 driver')
    ax[1].plot(t[sel], state['m1_velocity_target'][sel], ':', label='w1 target')
    if has_truth:
        ax[1].plot(truth['t'][tsel], truth['m1_velocity'][tsel], '--', label='w1 true')
    ax[1].set_ylabel('M1 velocity w1\n[rad/s]')
    ax[2].plot(t[sel], state['m2_velocity'][sel], label='w2 driver')
    if has_truth:
        ax[2].plot(truth['t'][tsel], truth['m2_velocity'][tsel], '--', label='w2 true')
    ax[2].set_ylabel('M2 velocity w2\n[rad/s]')
    ax[3].plot(t[sel], state['m1_torque'][sel], label='tau1 sent')
    ax[3].plot(t[sel], state['m2_torque'][sel], label='tau2 sent')
    if has_truth:
        ax[3].plot(truth['t'][tsel], truth['m1_torque_applied'][tsel], '--', label='tau1 applied')
        ax[3].plot(truth['t'][tsel], truth['m2_torque_applied'][tsel], '--', label='tau2 applied')
    ax[3].set_ylabel('motor torques\n[N m]')
    ax[4].step(t[sel], state['mode'][sel], where='post', label='mode (1 HS, 2 HF)')
    ax[4].step(t[sel], state['phase'][sel], where='post', label='phase')
    ax[4].step(t[sel], state['brake_engaged'][sel].astype(float) * 0.5, where='post',
               label='brake engaged (0.5)')
    ax[4].set_yticks(sorted(PHASE_NAMES))
    ax[4].set_yticklabels([f'{k} {PHASE_NAMES[k]}' for k in sorted(PHASE_NAMES)], fontsize=7)
    ax[4].set_ylabel('mode / phase')
    ax[4].set_xlabel('time [s]')
    lo, hi = (window if window is not None else (t[0], t[-1]))
    first = {'c': True, 'r': True, 'e': True}
    for ev in result['downshifts']:
        for key, color, label, tv in (('c', 'red', 'contact', ev['contact_time']),
                                      ('r', 'grey', 'shift request', ev['request_time']),
                                      ('e', 'green', 'brake engaged', ev['engage_time'])):
            if tv is None or not math.isfinite(tv) or not lo <= tv <= hi:
                continue
            for a in ax:
                a.axvline(tv, color=color, lw=0.8, ls='--',
                          label=label if (a is ax[0] and first[key]) else None)
            first[key] = False
    for a in ax:
        a.grid(True, alpha=0.3)
        a.legend(loc='upper right', fontsize=7)
    ax[0].set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def write_report(bag_path: str, out_dir: str | None = None, namespace: str | None = None,
                 max_shift_plots: int = 10) -> tuple[dict, list[str]]:
    bag = open_bag(bag_path)
    state, truth, command, found, base, t0 = load_columns(bag, namespace)
    result = json_ready(analyse_columns(state, truth, command))
    result.update({'bag': bag.path, 'topics': found, 'time_base': base, 't0': t0,
                   'problems': list(bag.problems)})
    out_dir = out_dir or (os.path.abspath(bag_path).rstrip('/') + '_report')
    os.makedirs(out_dir, exist_ok=True)
    written = []
    table = shift_table(from_json(result))
    with open(os.path.join(out_dir, 'shifts.txt'), 'w') as f:
        f.write(table)
    written.append('shifts.txt')
    with open(os.path.join(out_dir, 'summary.json'), 'w') as f:
        json.dump(result, f, indent=2)
    written.append('summary.json')
    res_nan = from_json(result)
    run = run_name(bag.path)
    _plot(state, truth, res_nan, os.path.join(out_dir, 'overview.png'),
          title=f'{run}: {found["state"]}')
    written.append('overview.png')
    for ev in res_nan['downshifts'][:max_shift_plots]:
        start = ev['contact_time'] if math.isfinite(ev['contact_time']) else ev['request_time']
        end = ev['engage_time'] if math.isfinite(ev['engage_time']) else ev['request_time']
        window = (start - 0.05, end + 0.1)
        name = f'shift_{ev["index"]}.png'
        _plot(state, truth, res_nan, os.path.join(out_dir, name), window=window,
              title=f'{run}: down-shift {ev["index"]} ({ev["trigger"]}, {ev["outcome"]})')
        written.append(name)
    return result, [os.path.join(out_dir, w) for w in written]


def run_name(bag_path: str) -> str:
    """The bag's directory with its parent ('prep_on/bag'): runs of one scenario keep their
    bags under the same name, their plots must still say which run they show."""
    path = os.path.abspath(bag_path.rstrip('/'))
    return os.path.join(os.path.basename(os.path.dirname(path)), os.path.basename(path))


def parse_args(argv):
    p = cli.Parser(prog='report', description='Shift table, summary.json and plots of a run.')
    p.add_argument('bag', metavar='BAG', help='bag directory or .mcap file')
    p.add_argument('-o', '--output', metavar='DIR', help='output directory (default BAG_report)')
    p.add_argument('--namespace', metavar='NS', help='actuator namespace when the bag has '
                   'several (e.g. /arm/j2)')
    return p.parse_args(argv)


@cli.guarded(PROG)
def main(argv=None) -> int:
    args = parse_args(cli.user_args(argv))
    try:
        result, files = write_report(args.bag, args.output, args.namespace)
    except (BagError, ReportError) as e:
        cli.error(PROG, str(e))
        return cli.EXIT_ERROR
    except OSError as e:
        cli.error(PROG, f'cannot write the report: {e}')
        return cli.EXIT_ERROR
    sys.stdout.write(shift_table(from_json(result)))
    s = result['summary']
    cli.say(PROG, f'{s["downshifts"]} down-shifts ({s["downshifts_engaged"]} engaged), '
                  f'{s["upshifts"]} up-shifts; wrote {", ".join(files)}')
    for problem in result['problems']:
        cli.error(PROG, f'{problem} (the report covers the readable part)')
    return cli.EXIT_ERROR if result['problems'] else cli.EXIT_OK


if __name__ == '__main__':
    sys.exit(main())
