"""The realtime pair on a busy computer: do the default timeouts hold? (a benchmark, not a test)

    python -m bench.session [--minutes 10] [--churn 50] [--record-every 120] [--out DIR]
                                                                            (from test/)
    make bench-session [BENCH_ARGS="--minutes 2"]

For `--minutes`, the realtime sim and the realtime driver run at the parameter file's defaults
(feedback_timeout, sim.effort_timeout, rt_priority; nothing overridden) while this process
commands the driver (a small torque whose sign flips every second, HIGH_FORCE and HIGH_SPEED
in turns: the brake engages and releases) and the computer is kept busy the way a developer's
is:
  - `--churn` other ROS processes (tools/echo_node.py, 10 topics each, in the same domain)
    start and stop at random times (fixed seed), a few at once: discovery traffic and the CPU
    of a Python start-up, the cases that tripped 10 ms watchdogs before;
  - a recorder (`record`) of the pair's 1 kHz topics starts every `--record-every` s and stops
    after `--record-for` s, and `report` then runs on its bag;
  - the C clock_nanosleep loop of bench.driver runs throughout: the baseline of what this
    machine's scheduler allows (its longest period is the host's longest stall).
Reports: spurious faults (the driver's `faults` counter and fault texts on /diagnostics, the
sim's watchdog trips from its summary), the driver's longest feedback gap per 1 s window
(p50 / p99 / max; what feedback_timeout must cover), cycles without exactly one fresh sample,
missed periods; then the watchdog check: the realtime sim SIGKILLed `--kills` times at the
default feedback_timeout (bench.watchdog), reaction vs feedback_timeout + 5 ms.
Exit status 0 when there was no spurious fault and every watchdog reaction was within the goal.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import random
import subprocess
import sys
import tempfile
import threading
import time

from dsdm_driver.conversions import set_stamp_ns
from dsdm_sim_node.experiment import sim_watchdog_trips
from tools import processes as P
from tools.processes import executable as _exe

import yaml

from .driver import _compile_baseline, _pct
from .watchdog import run_watchdog

__all__ = ['run_session', 'main']

COMMAND_PERIOD_S = 0.02      # the commander's rate (50 Hz)
MODE_CYCLE_S = (8.0, 4.0)    # HIGH_FORCE for 8 s, then HIGH_SPEED for 4 s
TORQUES = {2: 0.004, 1: 0.002}   # [N*m] |tau_d| per mode: slow motion, brake cycles


class _Monitor:
    """The driver's /diagnostics (1 Hz) and a commander, in one node spun by one thread."""

    def __init__(self, ns: str):
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from dsdm_driver.qos import COMMAND_QOS
        from dsdm_msgs.msg import Command
        self.node = rclpy.create_node('bench_session', namespace=ns)
        self.ns = ns
        self.windows = []            # the driver's diagnostics values, one dict per second
        self.faults = set()
        self.fault_events = []       # (session time [s], fault text), one per latched fault
        from std_srvs.srv import Trigger
        # a spurious fault is cleared (like an operator would), so that the session goes on
        # measuring; every one is counted (the driver's `faults` counter) and listed
        self.clear = self.node.create_client(Trigger, 'dsdm_driver/clear_fault')
        self._trigger = Trigger.Request()
        self._clearing = None
        self._was_faulted = False
        self.cmd = Command()
        self.pub = self.node.create_publisher(Command, 'dsdm/command', COMMAND_QOS)
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diag, 50)
        self.node.create_timer(COMMAND_PERIOD_S, self._command)
        self.t0 = time.monotonic()
        self._run = True
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self):
        import rclpy
        while self._run and rclpy.ok():
            rclpy.spin_once(self.node, timeout_sec=0.1)

    def _on_diag(self, msg):
        for st in msg.status:
            if not st.hardware_id.startswith(self.ns):
                continue
            kv = {v.key: v.value for v in st.values}
            self.windows.append(kv)
            if kv.get('fault'):
                if not self._was_faulted:       # a new fault latched since the last window
                    self.fault_events.append((round(time.monotonic() - self.t0, 1),
                                              kv['fault']))
                self.faults.add(kv['fault'])
                if (self._clearing is None or self._clearing.done()) and \
                        self.clear.service_is_ready():
                    self._clearing = self.clear.call_async(self._trigger)
            self._was_faulted = bool(kv.get('fault'))

    def _command(self):
        t = time.monotonic() - self.t0
        hf, hs = MODE_CYCLE_S
        mode = 2 if t % (hf + hs) < hf else 1
        set_stamp_ns(self.cmd.header.stamp, time.time_ns())
        self.cmd.mode = mode
        self.cmd.torque = TORQUES[mode] * (1.0 if int(t) % 2 == 0 else -1.0)
        self.pub.publish(self.cmd)

    def close(self):
        self._run = False
        self._thread.join(2.0)
        self.node.destroy_node()


def _churn_plan(n: int, seconds: float, seed: int) -> list[tuple[float, float]]:
    """(start, lifetime) [s] of n processes spread over the session (fixed seed)."""
    rnd = random.Random(seed)
    span = max(1.0, seconds - 15.0)
    return sorted((rnd.uniform(2.0, span), rnd.uniform(3.0, 12.0)) for _ in range(n))


def _num(kv, key, default=math.nan):
    try:
        return float(kv.get(key, default))
    except (TypeError, ValueError):
        return default


def run_session(minutes: float = 10.0, churn: int = 50, record_every: float = 120.0,
                record_for: float = 30.0, kills: int = 5, out: str | None = None,
                seed: int = 20261215, verbose: bool = True, overrides=()) -> dict:
    """Run the session (module doc); the figures as a dict. overrides: 'driver.x=v' /
    'sim.x=v' strings given to the node of their section instead of the file's value."""
    import rclpy
    from dsdm_driver import params as PRM
    seconds = 60.0 * minutes
    out = out or tempfile.mkdtemp(prefix='dsdm_session_')
    logs = os.path.join(out, 'logs')
    os.makedirs(logs, exist_ok=True)
    say = (lambda text: print(f'[session] {text}', flush=True)) if verbose else (lambda t: None)
    from dsdm_sim_node.sim_params import SCHEMA
    from dsdm_sim_node.sim_params import load_defaults as sim_defaults
    _plant, defaults, simp = sim_defaults()
    set_args = {'driver': [], 'sim': []}
    views = {'driver': defaults, 'sim': simp}
    for o in overrides:
        name, _, text = o.partition('=')
        section, _, key = name.partition('.')
        if section not in views or not text or name not in SCHEMA.by_name:
            raise ValueError(f'--param {o!r}: expected driver.NAME=VALUE or sim.NAME=VALUE '
                             'with a parameter of config/dsdm_prototype.yaml')
        try:
            views[section] = views[section].replace(**{key: yaml.safe_load(text)})
        except PRM.ParameterError as e:
            raise ValueError(f'--param {o!r}: {e}') from None
        set_args[section] += ['-p', f'{name}:={text}']
    defaults, simp = views['driver'], views['sim']
    sim_timeout = simp.effort_timeout
    ns = f'/session_{os.getpid()}'
    ros = ['--ros-args', '-r', f'__ns:={ns}']
    own_init = not rclpy.ok()
    if own_init:
        rclpy.init()
    procs, churned, records, reports = [], [], [], []
    mon = None
    base = None
    try:
        base_exe = _compile_baseline(out)
        sim = P.start([_exe('dsdm_sim_node', 'node'), *ros, '-p', 'sim.pacing:=realtime',
                       *set_args['sim']], os.path.join(logs, 'sim.log'))
        procs.append(sim)
        drv = P.start([_exe('dsdm_driver', 'node'), *ros, '-p', 'driver.pacing:=realtime',
                       *set_args['driver']], os.path.join(logs, 'driver.log'))
        procs.append(drv)
        mon = _Monitor(ns)
        deadline = time.monotonic() + 60.0
        while not any(w.get('drive_connected') == 'true' for w in mon.windows):
            if time.monotonic() > deadline or sim.poll() is not None or drv.poll() is not None:
                raise RuntimeError(f'the pair did not come up (logs in {logs})')
            time.sleep(0.1)
        start_windows = len(mon.windows)
        say(f'pair up in {ns}; {minutes:g} min, {churn} churned processes, a recorder every '
            f'{record_every:g} s for {record_for:g} s; feedback_timeout '
            f'{1e3 * defaults.feedback_timeout:g} ms, sim.effort_timeout '
            f'{1e3 * sim_timeout:g} ms, rt_priority {defaults.rt_priority}')
        base = subprocess.Popen([base_exe, '1000', str(seconds)], stdout=subprocess.PIPE,
                                text=True)
        plan = _churn_plan(churn, seconds, seed)
        live = []                                   # (process, stop at)
        t0 = time.monotonic()
        next_rec = min(20.0, record_every)
        rec = None
        while (now := time.monotonic() - t0) < seconds:
            while plan and plan[0][0] <= now:
                _s, life = plan.pop(0)
                i = len(churned)
                p = P.start([sys.executable, os.path.join(P.TEST_DIR, 'tools', 'echo_node.py'),
                             f'/session_churn_{os.getpid()}_{i}'],
                            os.path.join(logs, f'churn_{i}.log'))
                churned.append(p)
                live.append((p, now + life))
            for item in [x for x in live if x[1] <= now]:
                live.remove(item)
                P.reap(item[0], 3.0)
            if rec is None and record_every > 0 and now >= next_rec and \
                    now + record_for < seconds:
                bag = os.path.join(out, f'bag_{len(records)}')
                rec = P.start([_exe('dsdm_driver', 'record'), '-o', bag, 'dsdm/state',
                               'dsdm/hw/feedback', 'dsdm/hw/effort', 'dsdm/command', *ros],
                              os.path.join(logs, f'record_{len(records)}.log'))
                records.append({'bag': bag, 'start_s': now})
            elif rec is not None and now >= records[-1]['start_s'] + record_for:
                P.reap(rec, 10.0)
                records[-1]['exit'] = rec.returncode
                rec = None
                next_rec = records[-1]['start_s'] + record_every
                r = subprocess.run([_exe('dsdm_driver', 'report'), records[-1]['bag'], '-o',
                                    records[-1]['bag'] + '_report'], capture_output=True,
                                   text=True, timeout=300, env=P.env())
                reports.append(r.returncode)
                say(f't={now:5.0f} s: recorded {record_for:g} s (exit {records[-1]["exit"]}), '
                    f'report exit {r.returncode}; faults so far {sorted(mon.faults) or "none"}')
            time.sleep(0.05)
        for p, _ in live:
            P.reap(p, 3.0)
        if rec is not None:
            P.reap(rec, 10.0)
        base_out, _ = base.communicate(timeout=60.0)
        windows = mon.windows[start_windows:]
        last = windows[-1] if windows else {}
        gaps = [_num(w, 'feedback_gap_max') for w in windows]
        gaps = [g for g in gaps if math.isfinite(g)]
        cycles = [_num(last, k, 0.0) for k in ('cycles_without_sample', 'cycles_with_one_sample',
                                               'cycles_with_several_samples')]
        first = windows[0] if windows else {}
        c0 = [_num(first, k, 0.0) for k in ('cycles_without_sample', 'cycles_with_one_sample',
                                            'cycles_with_several_samples')]
        dc = [b - a for a, b in zip(c0, cycles)]
        baseline = json.loads(base_out)
        faults = int(_num(last, 'faults', 0.0))
    finally:
        if mon is not None:
            mon.close()
        for p in churned:
            P.reap(p, 3.0)
        for p in reversed(procs):
            P.reap(p, 10.0)
        if base is not None and base.poll() is None:
            base.kill()
        if own_init:
            rclpy.try_shutdown()
    trips = sim_watchdog_trips(os.path.join(logs, 'sim.log'))
    say(f'watchdog check: the realtime sim SIGKILLed {kills} times (feedback_timeout '
        f'{1e3 * defaults.feedback_timeout:g} ms)')
    try:
        overridden = any(o.startswith('driver.feedback_timeout=') for o in overrides)
        wd = run_watchdog(kills, defaults.feedback_timeout if overridden else None, logs,
                          verbose=False)
    except RuntimeError as e:          # no kill measured: the reason is the result
        say(f'watchdog check: {e}')
        wd = {'reaction_p50_s': math.nan, 'reaction_max_s': math.nan, 'within_goal': 0,
              'kills': 0, 'spurious_faults_before_kill': math.nan, 'error': str(e)}
    n = max(1.0, sum(dc))
    res = {
        'minutes': minutes, 'churned_processes': len(churned), 'recordings': len(records),
        'recorder_exits': [r.get('exit') for r in records], 'report_exits': reports,
        'feedback_timeout_s': defaults.feedback_timeout, 'effort_timeout_s': sim_timeout,
        'rt_priority': defaults.rt_priority, 'scheduling': last.get('scheduling', '?'),
        'driver_faults': faults, 'driver_fault_texts': sorted(mon.faults),
        'driver_fault_events': mon.fault_events,
        'sim_watchdog_trips': trips,
        'downshifts': _num(last, 'downshift_count', 0.0) - _num(first, 'downshift_count', 0.0),
        'upshifts': _num(last, 'upshift_count', 0.0) - _num(first, 'upshift_count', 0.0),
        'deferred_shifts': _num(last, 'deferred_shifts', 0.0) - _num(first, 'deferred_shifts',
                                                                     0.0),
        'feedback_gap_p50_ms': 1e3 * _pct(gaps, 0.5), 'feedback_gap_p99_ms': 1e3 * _pct(gaps, 0.99),
        'feedback_gap_max_ms': 1e3 * max(gaps) if gaps else math.nan,
        'cycles': n, 'cycles_not_one_sample_pct': 100.0 * (dc[0] + dc[2]) / n,
        'driver_overruns': _num(last, 'overruns', 0.0) - _num(first, 'overruns', 0.0),
        'baseline_period_max_ms': baseline['max_ns'] * 1e-6,
        'baseline_late_pct': 100.0 * baseline['late'] / max(1, baseline['periods']),
        'watchdog_reaction_p50_ms': 1e3 * wd['reaction_p50_s'],
        'watchdog_reaction_max_ms': 1e3 * wd['reaction_max_s'],
        'watchdog_within_goal': f"{wd['within_goal']}/{wd['kills']}",
        'watchdog_spurious_before_kill': wd['spurious_faults_before_kill'],
        'watchdog_error': wd.get('error', ''),
        'out': out,
    }
    # a recorder that failed (e.g. it refused its output folder) did not load the pair
    res['ok'] = (faults == 0 and trips == 0 and wd['within_goal'] == kills and
                 all(x == 0 for x in reports) and
                 all(r.get('exit') == 0 for r in records))
    return res


def _clear_previous_outputs(out: str) -> int:
    """Remove the bag_N / bag_N_report folders an earlier session left in `out` (the recorder
    refuses an existing output folder, and report would read the old bag); returns how many."""
    import re
    import shutil
    n = 0
    for name in os.listdir(out):
        path = os.path.join(out, name)
        if re.fullmatch(r'bag_\d+(_report)?', name) and os.path.isdir(path):
            shutil.rmtree(path)
            n += 1
    return n


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog='python -m bench.session',
                                 description=__doc__.split('\n\n')[0])
    ap.add_argument('--minutes', type=float, default=10.0, help='session length (default 10)')
    ap.add_argument('--churn', type=int, default=50,
                    help='other ROS processes started and stopped (default 50)')
    ap.add_argument('--record-every', type=float, default=120.0, metavar='S',
                    help='start a recorder every S seconds (default 120; 0 = none)')
    ap.add_argument('--record-for', type=float, default=30.0, metavar='S',
                    help='each recording lasts S seconds (default 30)')
    ap.add_argument('--kills', type=int, default=5, help='watchdog check: sim kills (default 5)')
    ap.add_argument('--param', action='append', default=[], metavar='SECTION.NAME=VALUE',
                    help='run the pair with this value instead of the file\'s (e.g. '
                         'driver.feedback_timeout=0.05; repeatable): to measure a choice')
    ap.add_argument('--out', default=os.path.join('runs', 'bench_session'),
                    help='bags, reports, logs and results.json (default runs/bench_session)')
    args = ap.parse_args(argv)
    if os.environ.get('ROS_AUTOMATIC_DISCOVERY_RANGE') != 'LOCALHOST':
        print('bench.session: set ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST (source '
              '.setup/env.sh)', file=sys.stderr)
        return 2
    if args.minutes <= 0 or args.churn < 0 or args.kills < 1 or args.record_for <= 0 or \
            args.record_every < 0:
        print('bench.session: --minutes and --record-for must be > 0, --churn and '
              '--record-every >= 0, --kills >= 1', file=sys.stderr)
        return 2
    os.makedirs(args.out, exist_ok=True)
    stale = _clear_previous_outputs(args.out)
    if stale:
        print(f'[session] removed {stale} bag(s) and report(s) of an earlier session in '
              f'{args.out}', flush=True)
    try:
        r = run_session(args.minutes, args.churn, args.record_every, args.record_for,
                        args.kills, os.path.abspath(args.out), overrides=args.param)
    except ValueError as e:
        print(f'bench.session: {e}', file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print('bench.session: interrupted (every process it started was stopped; no '
              'results.json written)', file=sys.stderr)
        return 130
    with open(os.path.join(args.out, 'results.json'), 'w') as f:
        json.dump(r, f, indent=2)
    for k, v in r.items():
        print(f'{k:32s} {v:.4g}' if isinstance(v, float) else f'{k:32s} {v}')
    return 0 if r['ok'] else 1


if __name__ == '__main__':
    sys.exit(main())
