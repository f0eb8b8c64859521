"""`make bench`: how close to this machine's own limits the DSDM stack runs.

    make bench [BENCH_ARGS=--quick]        (python -m bench [--quick] [--out DIR] from test/)

Every figure is measured in the same run as its baseline (the machines here are shared, 2-core
and jittery: absolute numbers are noise, ratios are the result):

  1. baseline: a bare rclpy ping-pong between two processes (std_msgs/UInt64, executor)
  2. driver at 1 kHz real time against the realtime sim for 30 s, with a C clock_nanosleep
     loop run concurrently: mean rate, period p50/p99/p99.9/max, fraction > 1.1 ms (ratio to C),
     CPU per cycle of the driver and of the sim, command -> effort latency (vs ping-pong RTT),
     the phase lock (cycles without exactly one fresh feedback sample; feedback -> effort
     latency vs a waitset ping-pong RTT of the same run); at the default SCHED_FIFO priority
     (driver.rt_priority, sim.rt_priority)
     2b. the same with the normal scheduler (rt_priority 0 for both)
     2c. the rclpy I/O floor: the driver's DDS traffic (take feedback, publish effort and
     state) at 1 kHz with no control, the baseline of the driver's CPU per cycle
  3. lockstep throughput of sim + driver (sim steps per second) vs the ping-pong rate
  4. recorder throughput and CPU at 3 x 1 kHz topics vs a take-only process
  5. a robot (robot.py): 1, 3 and 6 joints in one driver + one sim process (CPU, driver CPU
     per joint-cycle, each joint's rate and late periods vs a C loop of the same run) against
     1, 3 and 6 namespaced driver + sim pairs, and the C floor (c_floor.c: the same take +
     publish per cycle in C with rcl); then 3 joints again as config/dsdm_robot.yaml runs a
     robot (robot_file_params: dsdm/state at 100 Hz, no sim truth, the driver on CPU 1 and the
     sim on CPU 0, the C floor on the driver's CPU)
  6. feedback watchdog: the realtime sim SIGKILLed repeatedly (watchdog.py): fail-safe effort
     after the last feedback, vs feedback_timeout + 5 ms (the parameter file's default)
  7. the CDR codec of the 1 kHz messages (cdr.py) vs filling a generated message and
     rclpy.serialization, per message
Prints a table (figure, value, baseline, ratio, goal) and writes runs/bench/results.json.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import re
import subprocess
import sys
import time

from tools import processes as P
from tools.processes import cpu_seconds as _cpu_s
from tools.processes import executable as _exe

from . import bag as bag_bench
from . import driver as driver_bench
from . import robot as robot_bench
from .cdr import run_cdr_bench
from .pingpong import run_pingpong
from .watchdog import run_watchdog


def _start(args, log):
    return P.start(args, log)


def _stop(p):
    P.reap(p, 10.0)


_SIM_LINE = re.compile(r'\[sim\] steps=(\d+) wall=([0-9.]+) rate=([0-9.]+)')


def _sim_result(log):
    text = open(log, errors='replace').read()
    m = _SIM_LINE.search(text)
    if not m:
        raise RuntimeError(f'no result line from the sim in {log}:\n{text[-2000:]}')
    return {'steps': int(m.group(1)), 'wall': float(m.group(2)), 'rate': float(m.group(3))}


def lockstep_sim_driver(steps: int, logdir: str) -> dict:
    """Sim (lockstep) + driver (feedback pacing) for `steps` sim steps: the sim's steps/s."""
    ns = f'/bench_ls_{os.getpid()}'
    ros = ['--ros-args', '-r', f'__ns:={ns}']
    drv = _start([_exe('dsdm_driver', 'node'), *ros, '-p', 'driver.pacing:=feedback',
                  '-p', 'driver.auto_downshift_on_contact:=false'],
                 os.path.join(logdir, 'lockstep_driver.log'))
    try:
        sim_log = os.path.join(logdir, 'lockstep_sim.log')
        sim = _start([_exe('dsdm_sim_node', 'node'), '--max-steps', str(steps),
                      '--wait-for', 'dsdm/hw/feedback=1', *ros, '-p', 'sim.pacing:=lockstep'],
                     sim_log)
        sim.wait(600)
        if sim.returncode != 0:
            raise RuntimeError(f'lockstep sim failed, see {sim_log}')
        return _sim_result(sim_log)
    finally:
        _stop(drv)


def io_floor(duration: float, logdir: str) -> dict:
    """The rclpy I/O floor (io_floor.py) against the realtime sim: CPU per cycle."""
    ns = f'/bench_floor_{os.getpid()}'
    ros = ['--ros-args', '-r', f'__ns:={ns}']
    sim = _start([_exe('dsdm_sim_node', 'node'), *ros, '-p', 'sim.pacing:=realtime',
                  '-p', 'sim.effort_timeout:=10.0'], os.path.join(logdir, 'floor_sim.log'))
    try:
        r = subprocess.run(P.python_module('bench.io_floor', '--ns', ns, '--duration', duration),
                           capture_output=True, text=True, timeout=duration + 90, env=P.env())
        line = [x for x in r.stdout.splitlines() if x.startswith('{')]
        if r.returncode != 0 or not line:
            raise RuntimeError(f'io_floor failed: {r.stdout}{r.stderr}')
        return json.loads(line[-1])
    finally:
        _stop(sim)


class _Diagnostics:
    """The drivers' own figures from their 1 Hz /diagnostics: `rates` {hardware id: the newest
    achieved rate}, `values` {status name: [{key: value} of every report]}."""

    def __init__(self, node_name: str = 'bench_diagnostics'):
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        self._own = not rclpy.ok()
        if self._own:
            rclpy.init()
        self.node = rclpy.create_node(node_name)
        self.rates = {}
        self.values = {}
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self._on, 100)

    def _on(self, msg):
        for st in msg.status:
            kv = {v.key: v.value for v in st.values}
            self.values.setdefault(st.name, []).append(kv)
            if 'achieved_rate_hz' in kv:
                self.rates[st.hardware_id or st.name] = float(kv['achieved_rate_hz'])

    def spin_for(self, seconds):
        import rclpy
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            rclpy.spin_once(self.node, timeout_sec=0.1)

    def close(self):
        import rclpy
        self.node.destroy_node()
        if self._own:
            rclpy.try_shutdown()


def scaling(pairs: int, duration: float, logdir: str) -> dict:
    """`pairs` realtime driver + sim pairs in their own namespaces for `duration` s."""
    procs = []
    diag = _Diagnostics()
    try:
        for i in range(pairs):
            ros = ['--ros-args', '-r', f'__ns:=/bench_scale{os.getpid()}_{pairs}_{i}']
            drv = _start([_exe('dsdm_driver', 'node'), *ros, '-p', 'driver.pacing:=realtime',
                          '-p', 'driver.auto_downshift_on_contact:=false',
                          '-p', 'driver.feedback_timeout:=1.0',
                          '-p', 'driver.feedback_wall_timeout:=1.0'],
                         os.path.join(logdir, f'scale{pairs}_driver{i}.log'))
            sim_log = os.path.join(logdir, f'scale{pairs}_sim{i}.log')
            sim = _start([_exe('dsdm_sim_node', 'node'), '--duration', f'{duration + 3.0}',
                          '--wait-for', 'dsdm/hw/feedback=1', *ros, '-p', 'sim.pacing:=realtime',
                          '-p', 'sim.effort_timeout:=10.0'], sim_log)
            procs.append((drv, sim, sim_log))
        diag.spin_for(3.0)                   # start-up and discovery
        cpu0 = [(_cpu_s(d.pid), _cpu_s(s.pid)) for d, s, _ in procs]
        t0 = time.monotonic()
        diag.rates.clear()
        diag.spin_for(duration)
        cpu1 = [(_cpu_s(d.pid), _cpu_s(s.pid)) for d, s, _ in procs]
        rates = dict(diag.rates)
        window = time.monotonic() - t0
        for _, s, _ in procs:
            s.wait(60)
        sims = [_sim_result(log) for _, _, log in procs]
    finally:
        diag.close()
        for d, s, _ in procs:
            _stop(s)
            _stop(d)
    drv_cpu = [(b[0] - a[0]) / window for a, b in zip(cpu0, cpu1)]
    sim_cpu = [(b[1] - a[1]) / window for a, b in zip(cpu0, cpu1)]
    return {'pairs': pairs, 'window_s': window,
            'driver_cpu_fraction_per_actuator': sum(drv_cpu) / pairs,
            'sim_cpu_fraction_per_actuator': sum(sim_cpu) / pairs,
            'cpu_fraction_per_actuator': (sum(drv_cpu) + sum(sim_cpu)) / pairs,
            'sim_rate_hz_min': min(s['rate'] for s in sims),
            # each driver's own achieved rate (its /diagnostics over the last second)
            'driver_rate_hz_min': min(rates.values()) if len(rates) == pairs else math.nan,
            'driver_rates_hz': rates}


def _f(x, fmt='{:.1f}'):
    return fmt.format(x) if isinstance(x, (int, float)) and math.isfinite(x) else '-'


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog='make bench', description=__doc__.split('\n\n')[0])
    ap.add_argument('--quick', action='store_true', help='short runs (smoke test, ~2 min)')
    ap.add_argument('--out', default=os.path.join('runs', 'bench'))
    args = ap.parse_args(argv)

    os.makedirs(args.out, exist_ok=True)
    logdir = os.path.abspath(os.path.join(args.out, 'logs'))
    os.makedirs(logdir, exist_ok=True)
    q = args.quick
    t_start = time.monotonic()
    res = {'machine': {'cpus': os.cpu_count(), 'load_avg_at_start': os.getloadavg()}}
    step = (lambda text: print(f'[bench] {text}', flush=True))
    step('1/7 bare rclpy ping-pong between two processes (baseline)')
    res['pingpong'] = run_pingpong('executor', 2000 if q else 5000)
    step('2/7 driver at 1 kHz real time against the sim, C clock_nanosleep loop alongside '
         f'({10 if q else 30} s)')
    res['driver'] = driver_bench.run_benchmark(duration=10.0 if q else 30.0, log_dir=logdir)
    step('2b/7 the same with the normal scheduler (rt_priority 0 for driver and sim, '
         f'{10 if q else 30} s)')
    res['driver_no_rt'] = driver_bench.run_benchmark(duration=10.0 if q else 30.0,
                                                     log_dir=logdir, rt_priority=0)
    step('2c/7 rclpy I/O floor: the driver\'s DDS traffic without the driver '
         f'({5 if q else 10} s)')
    res['io_floor'] = io_floor(5.0 if q else 10.0, logdir)
    step('3/7 lockstep sim + driver')
    res['lockstep'] = lockstep_sim_driver(3000 if q else 10000, logdir)
    step(f'4/7 recorder at 3 x 1 kHz topics ({5 if q else 10} s, and a take-only baseline)')
    res['recorder'] = bag_bench.run_benchmark(duration=5.0 if q else 10.0)
    step(f'5/7 a robot of 1 / 3 / 6 joints: one driver + one sim process vs one pair per '
         f'joint, and the C floor ({5 if q else 10} s each)')
    res['robot'] = robot_bench.run_robot_bench((1, 3, 6), 5.0 if q else 10.0, logdir)
    res['scaling'] = res['robot']['pairs']
    # the same 3 joints as config/dsdm_robot.yaml runs a robot (state 100 Hz, no truth, the
    # driver and the sim each on its own CPU)
    # beside the single-actuator driver of issue 13's filing, same run (set up once, ~2 min)
    rates = robot_bench.robot_file_params()
    try:
        tree = robot_bench.baseline_tree(robot_bench.BASELINE_REV,
                                         os.path.join(args.out, 'baseline'))
    except RuntimeError as e:
        step(f'5/7 no baseline driver: {e}')
        tree = None
    res['robot_rates'] = robot_bench.run_robot_bench((3,), 5.0 if q else 10.0, logdir, False,
                                                     rates, tree)
    res['robot_rates']['params'] = rates
    kills = 3 if q else 10
    step(f'6/7 feedback watchdog: the realtime sim killed {kills} times (the default '
         'feedback_timeout)')
    try:
        res['watchdog'] = run_watchdog(kills, None, logdir, verbose=False)
    except RuntimeError as e:       # no kill measured: reported in the table, goal not met
        step(f'6/7 feedback watchdog FAILED: {e} (logs: {logdir})')
        nan = math.nan
        res['watchdog'] = {'error': str(e), 'kills': 0, 'within_goal': 0,
                           'feedback_timeout_s': nan, 'reaction_p50_s': nan,
                           'reaction_max_s': nan, 'silence_p50_s': nan, 'silence_max_s': nan,
                           'spurious_faults_before_kill': nan}
    step('7/7 the CDR codec vs rclpy.serialization, per message')
    res['cdr'] = run_cdr_bench(5000 if q else 20000)
    res['wall_time_s'] = time.monotonic() - t_start

    d, pp, ls, rec = res['driver'], res['pingpong'], res['lockstep'], res['recorder']
    nrt = res['driver_no_rt']
    lat_ratio = d['command_to_effort_latency_p50_ms'] / (1e3 * pp['p50'])
    ls_ratio = ls['rate'] / pp['rate']
    res['ratios'] = {'late_fraction_vs_c': d['late_fraction_ratio_vs_baseline'],
                     'latency_p50_vs_pingpong_rtt_p50': lat_ratio,
                     'lockstep_vs_pingpong_rate': ls_ratio,
                     'recorder_cpu_vs_take_only': rec['recorder_vs_baseline_cpu']}
    goals = {
        'mean rate 1000 Hz +-0.5 %': abs(d['driver_rate_error_pct']) <= 0.5,
        'late fraction <= 2x C baseline': d['driver_late_fraction'] <=
        2.0 * d['baseline_late_fraction'],
        'driver CPU <= 150 us/cycle': d['driver_cpu_per_cycle_us'] <= 150.0,
        'lockstep >= 70 % of ping-pong': ls_ratio >= 0.70,
        'recorder loses nothing': rec['recorder'].get('recorded') == rec['recorder']['sent'],
        'watchdog fail-safe <= feedback_timeout + 5 ms (median)':
        res['watchdog']['reaction_p50_s'] <= res['watchdog']['feedback_timeout_s'] + 0.005,
        'cycles without exactly one fresh sample <= 0.5 %':
        d['cycles_not_one_sample_pct'] <= 0.5,
    }
    res['goals_met'] = goals
    rows = [
        ('driver mean rate [Hz]', _f(d['driver_mean_rate_hz']),
         f"C loop {_f(d['baseline_mean_rate_hz'])}",
         f"{_f(d['driver_rate_vs_baseline_pct'], '{:+.2f}')} % vs C", '1000 +-0.5 %'),
        ('driver period p50 / p99 / p99.9 / max [ms]',
         '/'.join(_f(d[k], '{:.2f}') for k in ('driver_period_p50_ms', 'driver_period_p99_ms',
                                               'driver_period_p999_ms', 'driver_period_max_ms')),
         f"C max {_f(d['baseline_period_max_ms'], '{:.2f}')}", '', ''),
        ('periods > 1.1 ms [%]', _f(100 * d['driver_late_fraction'], '{:.2f}'),
         f"C loop {_f(100 * d['baseline_late_fraction'], '{:.2f}')}",
         f"{_f(d['late_fraction_ratio_vs_baseline'], '{:.2f}')}x", '<= 2x C'),
        ('driver CPU per cycle [us]', _f(d['driver_cpu_per_cycle_us']),
         f"rclpy I/O floor {_f(res['io_floor']['cpu_per_cycle_us'])}",
         f"{_f(d['driver_cpu_per_cycle_us'] / res['io_floor']['cpu_per_cycle_us'], '{:.2f}')}x",
         '<= 150'),
        ('  by thread [us]', ', '.join(f'{k} {v}' for k, v in
                                       d['driver_cpu_per_cycle_by_thread_us'].items()), '', '', ''),
        ('driver compute per cycle p50 / p99 [us]',
         f"{_f(d['compute_time_p50_us'])} / {_f(d['compute_time_p99_us'])}", '', '', ''),
        ('sim CPU per cycle [us]', _f(d['sim_cpu_per_cycle_us']), '', '', ''),
        ('command -> effort latency p50 / p99 [ms]',
         f"{_f(d['command_to_effort_latency_p50_ms'], '{:.2f}')} / "
         f"{_f(d['command_to_effort_latency_p99_ms'], '{:.2f}')}",
         f"ping-pong RTT {_f(1e3 * pp['p50'], '{:.2f}')} / {_f(1e3 * pp['p99'], '{:.2f}')}",
         f"{_f(lat_ratio, '{:.2f}')}x (p50)", ''),
        ('cycles without exactly one fresh sample [%]',
         _f(d['cycles_not_one_sample_pct'], '{:.2f}'),
         f"C loop skipped {_f(d['baseline_skipped_pct'], '{:.2f}')} % of periods, host "
         f"steal {_f(d.get('host_steal_pct'), '{:.2f}')} % of CPU time; normal "
         f"scheduler {_f(nrt['cycles_not_one_sample_pct'], '{:.2f}')}",
         f"{_f(d['cycles_not_one_sample_pct'] / max(d['baseline_skipped_pct'], 1e-9), '{:.1f}')}x"
         ' C skipped', '<= 0.5 %'),
        ('feedback -> effort latency p50 / p99 / max [ms]',
         '/'.join(_f(d[k], '{:.2f}') for k in ('feedback_to_effort_latency_p50_ms',
                                               'feedback_to_effort_latency_p99_ms',
                                               'feedback_to_effort_latency_max_ms')),
         f"waitset RTT {_f(d['pingpong_waitset_rtt_p50_ms'], '{:.2f}')} / "
         f"{_f(d['pingpong_waitset_rtt_p99_ms'], '{:.2f}')}",
         f"{_f(d['feedback_to_effort_latency_p50_ms'] / d['pingpong_waitset_rtt_p50_ms'], '{:.2f}')}x"
         ' (p50)', ''),
        ('  control thread scheduling', str(d['scheduling']), str(nrt['scheduling']), '', ''),
        ('  normal scheduler: period max [ms], latency p99 / max [ms]',
         f"{_f(nrt['driver_period_max_ms'], '{:.2f}')}, "
         f"{_f(nrt['feedback_to_effort_latency_p99_ms'], '{:.2f}')} / "
         f"{_f(nrt['feedback_to_effort_latency_max_ms'], '{:.2f}')}",
         f"C max {_f(nrt['baseline_period_max_ms'], '{:.2f}')}", '', ''),
        ('lockstep sim + driver [steps/s]', _f(ls['rate'], '{:.0f}'),
         f"ping-pong {_f(pp['rate'], '{:.0f}')} RT/s", f"{_f(100 * ls_ratio, '{:.0f}')} %",
         '>= 70 %'),
        ('recorder 3 x 1 kHz: CPU [% core], us/msg',
         f"{_f(rec['recorder']['cpu_percent'])} %, {_f(rec['recorder']['cpu_us_per_message'])}",
         f"take-only {_f(rec['baseline_take_only']['cpu_percent'])} %",
         f"{_f(rec['recorder_vs_baseline_cpu'], '{:.2f}')}x", ''),
        ('recorder bytes/s, recorded / sent', f"{_f(rec['recorder'].get('bytes_per_s'), '{:.0f}')}"
         f", {rec['recorder'].get('recorded')} / {rec['recorder']['sent']}", '', '', 'no loss'),
    ]
    for name, v in res['cdr'].items():
        rows.append((f'CDR {name.replace("_", " ")} [us/msg]', _f(v['codec_us'], '{:.2f}'),
                     f"rclpy {_f(v['rclpy_us'], '{:.2f}')}",
                     f"{_f(v['rclpy_over_codec'], '{:.1f}')}x faster", ''))
    wd = res['watchdog']
    rows.append(('sim killed -> fail-safe effort p50 / max [ms]',
                 f"{_f(1e3 * wd['reaction_p50_s'])} / {_f(1e3 * wd['reaction_max_s'])}",
                 f"feedback_timeout {_f(1e3 * wd['feedback_timeout_s'], '{:.0f}')}",
                 f"{wd['within_goal']}/{wd['kills']} within", '+5 ms'))
    if wd.get('error'):
        rows.append(('  watchdog bench failed', wd['error'][:70], '', '', ''))
    rows.append(('  driver-measured silence p50 / max [ms]; spurious trips',
                 f"{_f(1e3 * wd['silence_p50_s'])} / {_f(1e3 * wd['silence_max_s'])}; "
                 f"{wd['spurious_faults_before_kill']}", '', '', ''))
    robot_runs = [(s, res['robot'], '') for s in res['robot']['shared']]
    robot_runs += [(s, res['robot_rates'], ', robot file') for s in
                   res.get('robot_rates', {}).get('shared', [])]
    for s, run, how in robot_runs:
        n = s['joints']
        floor = next((f for f in run['c_floor'] if f.get('joints') == n), {})
        rows.append((f"{n} joint(s){how} in one driver + one sim: CPU [core], driver us/joint-cycle",
                     f"{_f(s['total_cpu_fraction'], '{:.2f}')} (driver "
                     f"{_f(s['driver_cpu_fraction'], '{:.2f}')}), "
                     f"{_f(s['driver_cpu_per_joint_cycle_us'], '{:.0f}')}",
                     f"C floor {_f(floor.get('cpu_per_joint_cycle_us'), '{:.0f}')} us",
                     f"{_f(s['driver_cpu_per_joint_cycle_us'] / floor['cpu_per_joint_cycle_us'], '{:.2f}')}x"
                     if floor.get('cpu_per_joint_cycle_us') else '', '<= 1 core (3)'))
        rows.append((f"  {n} joint(s){how}: lowest joint rate [Hz], late periods [%]",
                     f"{_f(s['rate_hz_min'])}, {_f(100 * s['late_fraction_max'], '{:.2f}')}",
                     f"C loop {_f(100 * s['baseline_late_fraction'], '{:.2f}')} %",
                     f"{_f(s['late_ratio_to_c'], '{:.2f}')}x", '>= 990, <= 2x C'))
    three = next((s for s in res.get('robot_rates', {}).get('shared', []) if s['joints'] == 3),
                 None)
    for b in res.get('robot_rates', {}).get('baseline', []):
        us = b['driver_cpu_per_joint_cycle_us']
        how = 'pinned like it' if b.get('pinned') else 'as started'
        rows.append((f"  3 joints, robot file: driver us/joint-cycle vs {robot_bench.BASELINE_REV}'s "
                     f"single actuator ({how})",
                     _f(three['driver_cpu_per_joint_cycle_us'], '{:.0f}') if three else '-',
                     f"{_f(us, '{:.0f}')} us per cycle",
                     f"{_f(three['driver_cpu_per_joint_cycle_us'] / us, '{:.2f}')}x"
                     if three and us == us and us > 0 else '', '<= 0.40x'))
    for s in res['scaling']:
        rows.append((f"{s['pairs']} pair(s): CPU per actuator [% core], min rates [Hz]",
                     f"{_f(100 * s['cpu_fraction_per_actuator'])} % "
                     f"(driver {_f(100 * s['driver_cpu_fraction_per_actuator'])}, "
                     f"sim {_f(100 * s['sim_cpu_fraction_per_actuator'])})",
                     f"sim {_f(s['sim_rate_hz_min'], '{:.0f}')}, "
                     f"driver {_f(s['driver_rate_hz_min'], '{:.0f}')}", '', ''))
    widths = [max(len(r[i]) for r in rows) for i in range(5)]
    head = ('figure', 'value', 'baseline (same run)', 'ratio', 'goal')
    widths = [max(w, len(h)) for w, h in zip(widths, head)]
    line = (lambda r: '  '.join(v.ljust(w) for v, w in zip(r, widths)))
    print()
    print(line(head))
    print(line(['-' * w for w in widths]))
    for r in rows:
        print(line(r))
    print()
    for g, ok in goals.items():
        print(f"  goal {'met    ' if ok else 'NOT met'}  {g}")
    print(f"\n(load average at start {res['machine']['load_avg_at_start'][0]:.2f} on "
          f"{res['machine']['cpus']} CPUs; {res['wall_time_s']:.0f} s)")
    path = os.path.join(args.out, 'results.json')
    with open(path, 'w') as f:
        json.dump(res, f, indent=2, default=lambda x: None)
    print(f'results: {path}')
    return 0


def _main_guarded() -> int:
    try:
        return main()
    except (RuntimeError, OSError, subprocess.SubprocessError) as e:
        print(f'[bench] FAILED: {e}', file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print('[bench] interrupted', file=sys.stderr)
        return 130


if __name__ == '__main__':
    sys.exit(_main_guarded())
