"""Benchmark of the driver (not a test): realtime pacing against the sim node for 30 s.

    python -m bench.driver [--duration 30] [--json FILE]      (from test/, after env.sh)

Starts `dsdm_sim_node node` (sim.pacing realtime) and `dsdm_driver node` (driver.pacing
realtime) in one namespace, and at the same time a C loop on clock_nanosleep(TIMER_ABSTIME) at the
same rate (written to a temporary directory and compiled with gcc at run time) as the baseline of
what this machine's scheduler allows. A probe in this process sends commands (a new torque every
50 ms, HIGH_FORCE so that the effort carries tau_d unchanged) and records the driver's efforts and
states without an executor. Reports (and returns from `run_benchmark()` as a dict):
  - achieved mean rate of the driver [Hz] (goal 1000 +- 0.5 %), from the State stream;
  - fraction of periods > 1.1 ms, driver vs the C baseline in the same run (goal <= 2x);
  - driver CPU per cycle [us]: the process's CPU time (utime+stime) / cycles (goal <= 150 us);
  - command -> effort latency p50 / p99 [ms]: effort stamp (when computed) minus command stamp
    (when sent), both on the system clock, for the first effort carrying each new torque.
Absolute timings are noise on a shared 2-core VM: read the ratios against the baseline.
The probe is tools/probe.py (the integration tests' harness).
"""
from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import subprocess
import sys
import tempfile
import time

from tools import processes as P
from tools.probe import Probe

__all__ = ['run_benchmark', 'shift_gain_table', 'constant_speed_shift', 'main']


# ------------------------------------------------------------------------------------------------
C_BASELINE = r'''
#define _GNU_SOURCE
#include <stdio.h>
#include <stdlib.h>
#include <time.h>
#include <sys/resource.h>
/* clock_nanosleep(TIMER_ABSTIME) loop at RATE Hz for SECONDS, the rule of pacing.DeadlineLoop:
   next += period; sleep until next; when late by whole periods, skip (and count) them.
   cpu_us_per_period: its own CPU (user + system) per period: what one timer wake-up costs on
   this host, the floor of any loop that sleeps between periods. */
static double cpu_us(void) {
    struct rusage r; getrusage(RUSAGE_SELF, &r);
    return (r.ru_utime.tv_sec + r.ru_stime.tv_sec) * 1e6 + r.ru_utime.tv_usec + r.ru_stime.tv_usec;
}
static long long ns(struct timespec t) { return t.tv_sec * 1000000000LL + t.tv_nsec; }
int main(int argc, char **argv) {
    double rate = atof(argv[1]), seconds = atof(argv[2]);
    long long period = (long long)(1e9 / rate + 0.5), next, now, prev, end, p;
    long late = 0, cycles = 0, skipped = 0; double sum = 0, mx = 0;
    struct timespec ts;
    double cpu0 = cpu_us();
    clock_gettime(CLOCK_MONOTONIC, &ts); prev = ns(ts);
    next = prev + period; end = prev + (long long)(seconds * 1e9);
    while (1) {
        clock_gettime(CLOCK_MONOTONIC, &ts); now = ns(ts);
        if (now > next) { long long k = (now - next) / period; skipped += k; next += k * period; }
        else {
            ts.tv_sec = next / 1000000000LL; ts.tv_nsec = next % 1000000000LL;
            while (clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &ts, NULL)) {}
        }
        clock_gettime(CLOCK_MONOTONIC, &ts); now = ns(ts);
        p = now - prev; prev = now; next += period;
        if (now >= end) break;
        cycles++; sum += p; if (p > mx) mx = p;
        if (p > 1.1e9 / rate) late++;
    }
    printf("{\"periods\": %ld, \"late\": %ld, \"skipped\": %ld, \"mean_ns\": %.1f, "
           "\"max_ns\": %.1f, \"rate_hz\": %.3f, \"cpu_us_per_period\": %.2f}\n", cycles,
           late, skipped, sum / cycles, mx, cycles / seconds,
           (cpu_us() - cpu0) / (cycles + skipped + 1));
    return 0;
}
'''


def _compile_baseline(tmp: str) -> str:
    gcc = shutil.which('gcc') or shutil.which('cc')
    if gcc is None:
        raise RuntimeError('gcc not found: the C clock_nanosleep baseline cannot be built')
    src = os.path.join(tmp, 'baseline.c')
    exe = os.path.join(tmp, 'baseline')
    with open(src, 'w') as f:
        f.write(C_BASELINE)
    subprocess.run([gcc, '-O2', '-o', exe, src], check=True, capture_output=True)
    return exe


def _pct(v, q):
    if not v:
        return math.nan
    v = sorted(v)
    return v[min(len(v) - 1, max(0, int(math.ceil(q * len(v))) - 1))]


def _fresh_samples(states) -> dict:
    """Cycles by the fresh feedback samples they consumed, from consecutive States'
    feedback_sequence (every cycle publishes one State): 0 = a sample used again (or none),
    1 = exactly one, >= 2 = samples skipped. Independent of the driver's own count."""
    seqs = [m.feedback_sequence for m in states]
    d = [b - a for a, b in zip(seqs, seqs[1:])]
    n = max(1, len(d))
    none, several = sum(1 for x in d if x == 0), sum(1 for x in d if x >= 2)
    return {'cycles_counted': len(d), 'cycles_without_fresh_sample': none,
            'cycles_with_several_samples': several,
            'samples_skipped': sum(x - 1 for x in d if x >= 2),
            'cycles_not_one_sample_pct': 100.0 * (none + several) / n}


def _feedback_to_effort(probe, lo_ns: float, hi_ns: float) -> list:
    """[s] per feedback sample k received by the probe in [lo_ns, hi_ns] (monotonic): from the
    drive's publication of k (its DDS source timestamp) to the probe's reception of the first
    effort answering k (feedback_sequence k), both on the system clock. The probe receives
    both like the drive and the driver do, so this is the drive's sample -> answer time."""
    from dsdm_msgs.msg import ActuatorEffort, ActuatorFeedback
    from rclpy.serialization import deserialize_message
    sent = {}
    for (r, b), (src, _rcv) in zip(list(probe.raw['feedback']), list(probe.stamps['feedback'])):
        if lo_ns <= r <= hi_ns:
            sent.setdefault(deserialize_message(b, ActuatorFeedback).sequence, src)
    out = []
    for (_r, b), (_src, rcv) in zip(list(probe.raw['effort']), list(probe.stamps['effort'])):
        k = deserialize_message(b, ActuatorEffort).feedback_sequence
        src = sent.pop(k, None)
        if src is not None:
            out.append((rcv - src) * 1e-9)
    return out


def _scheduling(log_dir: str) -> str:
    """What the driver says of its real-time scheduling (a warning when not permitted)."""
    try:
        text = open(os.path.join(log_dir, 'driver.log'), errors='replace').read()
    except OSError:
        return '?'
    for line in text.splitlines():
        if 'real-time scheduling' in line:
            return line.split('real-time scheduling: ', 1)[-1][:200]
    return 'applied as configured'


def run_benchmark(duration: float = 30.0, rate: float = 1000.0, namespace: str | None = None,
                  log_dir: str | None = None, rt_priority: int | None = None) -> dict:
    """Run the benchmark (see module doc); returns the figures as a dict. rt_priority: the
    driver's and the sim's SCHED_FIFO priority (None: the parameter file's, 0: none)."""
    import rclpy
    from dsdm_driver.qos import HW_QOS, STATE_QOS
    from dsdm_msgs.msg import ActuatorEffort, ActuatorFeedback, State
    from .pingpong import run_pingpong

    ns = namespace or f'/bench{os.getpid()}'
    tmp = tempfile.mkdtemp(prefix='dsdm_bench_')
    log_dir = log_dir or tmp
    procs = []
    own_init = not rclpy.ok()
    if own_init:
        rclpy.init()
    probe = None
    try:
        baseline_exe = _compile_baseline(tmp)
        # the baseline of the feedback -> effort latency: a round trip between two processes
        # that read the way the driver and the sim do (wait set, raw), in the same run
        rtt = run_pingpong('waitset', 2000, 200)
        probe = Probe(ns, {'effort': (ActuatorEffort, 'dsdm/hw/effort', HW_QOS),
                           'feedback': (ActuatorFeedback, 'dsdm/hw/feedback', HW_QOS),
                           'state': (State, 'dsdm/state', STATE_QOS)}, clock_topic='state')
        rt_args = ([] if rt_priority is None else
                   [['-p', f'driver.rt_priority:={rt_priority}'],
                    ['-p', f'sim.rt_priority:={rt_priority}']])

        def start(args, name):
            p = P.start(args, os.path.join(log_dir, f'{name}.log'))
            procs.append(p)
            return p

        sim = start([P.executable('dsdm_sim_node', 'node'), '--ros-args', '-r', f'__ns:={ns}',
                     '-p', 'sim.pacing:=realtime', '-p', f'sim.rate:={rate}',
                     *(rt_args[1] if rt_args else [])], 'sim')
        # the default timeouts: a spurious fault shows in driver_faults
        drv = start([P.executable('dsdm_driver', 'node'), '--ros-args', '-r', f'__ns:={ns}',
                     '-p', 'driver.pacing:=realtime', '-p', f'driver.control_rate:={rate}',
                     '-p', 'driver.auto_downshift_on_contact:=false',
                     *(rt_args[0] if rt_args else [])], 'driver')
        deadline = time.monotonic() + 60.0
        while probe.cmd_pub.get_subscription_count() == 0 or probe.count('state') == 0:
            if time.monotonic() > deadline:
                raise RuntimeError('driver did not come up (see logs in ' + log_dir + ')')
            if drv.poll() is not None or sim.poll() is not None:
                raise RuntimeError('a node exited at start-up (see logs in ' + log_dir + ')')
            time.sleep(0.05)
        probe.handshake(f'{ns}/dsdm_driver')
        time.sleep(1.0)   # let discovery settle
        # HIGH_FORCE: the effort's m2_torque is tau_d itself, which identifies each command
        # each command stamped when sent, with a torque value of its own
        levels = [0.001, 0.002, 0.003, 0.004]
        base = subprocess.Popen([baseline_exe, str(rate), str(duration)], stdout=subprocess.PIPE,
                                text=True)
        steal0 = P.host_cpu_ticks()
        cpu0 = P.cpu_seconds(drv.pid)
        sim_cpu0 = P.cpu_seconds(sim.pid)
        th0 = P.thread_cpu_seconds(drv.pid)
        n0 = probe.count('state')
        m0 = time.monotonic()
        i = 0
        while base.poll() is None and time.monotonic() - m0 < duration + 30.0:
            probe.send_command(time.time(), levels[i % len(levels)] * (1.0 + i * 1e-6), 2)
            i += 1
            time.sleep(0.05)
        base_out, _ = base.communicate(timeout=30.0)
        cpu1 = P.cpu_seconds(drv.pid)
        steal1 = P.host_cpu_ticks()
        sim_cpu1 = P.cpu_seconds(sim.pid)
        th1 = P.thread_cpu_seconds(drv.pid)
        n1 = probe.count('state')
        m1 = time.monotonic()
        time.sleep(0.2)
        baseline = json.loads(base_out)
        # ---- driver figures from the State stream (cycle_period measured by the driver) ----
        states = probe.received('state')
        window = [m for r, m in states if m0 * 1e9 <= r <= m1 * 1e9]
        periods = [m.cycle_period for m in window if m.cycle_period > 0.0]
        late = sum(1 for p in periods if p > 1.1 / rate)
        cycles = n1 - n0
        wall = m1 - m0
        overruns = window[-1].overruns - window[0].overruns if window else 0
        # ---- command -> effort latency ----
        sent = {round(tq, 9): stamp for stamp, tq, _m, _i, _ns in probe.sent}
        seen = set()
        lat = []
        for _r, e in probe.received('effort'):
            key = round(e.m2_torque, 9)
            if key in sent and key not in seen and e.torque_enabled:
                seen.add(key)
                t_eff = e.header.stamp.sec + e.header.stamp.nanosec * 1e-9
                lat.append(t_eff - sent[key])
        lat = [x for x in lat if x > -0.001]
        fresh = _fresh_samples(window)
        fb_lat = _feedback_to_effort(probe, m0 * 1e9, m1 * 1e9)
        result = {
            'driver_faults': sorted({m.fault for m in window if m.fault}),
            'duration_s': wall,
            'driver_cycles': cycles,
            'driver_mean_rate_hz': cycles / wall if wall > 0 else math.nan,
            'driver_rate_error_pct': 100.0 * (cycles / wall / rate - 1.0) if wall > 0 else
            math.nan,
            'driver_overruns': overruns,
            'driver_late_fraction': late / len(periods) if periods else math.nan,
            'driver_period_p50_ms': 1e3 * _pct(periods, 0.50),
            'driver_period_p99_ms': 1e3 * _pct(periods, 0.99),
            'driver_period_p999_ms': 1e3 * _pct(periods, 0.999),
            'driver_period_max_ms': 1e3 * max(periods) if periods else math.nan,
            'baseline_late_fraction': baseline['late'] / max(1, baseline['periods']),
            'baseline_mean_rate_hz': baseline['rate_hz'],
            'baseline_skipped_periods': baseline['skipped'],
            # the host's own floor for the fresh-sample figure: a period the C loop lost is one
            # the sim and the driver lose too (two samples in one cycle, or none)
            'baseline_skipped_pct': 100.0 * baseline['skipped'] / max(1, baseline['periods']),
            'baseline_period_max_ms': baseline['max_ns'] * 1e-6,
            # the other floor: CPU time the hypervisor took from this VM during the run
            'host_steal_pct': 100.0 * (steal1[0] - steal0[0]) / max(1, steal1[1] - steal0[1]),
            'driver_cpu_per_cycle_us': 1e6 * (cpu1 - cpu0) / cycles if cycles else math.nan,
            'driver_cpu_fraction_of_a_core': (cpu1 - cpu0) / wall if wall > 0 else math.nan,
            # the sim's cycles are its elapsed periods (its loop runs on its own deadlines)
            'sim_cpu_per_cycle_us': 1e6 * (sim_cpu1 - sim_cpu0) / (wall * rate) if wall > 0
            else math.nan,
            'driver_cpu_per_cycle_by_thread_us': {
                k: round(1e6 * (v - th0.get(k, 0.0)) / cycles, 1) for k, v in th1.items()
                if cycles and v - th0.get(k, 0.0) > 0.0},
            'command_to_effort_latency_p50_ms': 1e3 * _pct(lat, 0.5),
            'command_to_effort_latency_p99_ms': 1e3 * _pct(lat, 0.99),
            'latency_samples': len(lat),
            **fresh,
            'feedback_to_effort_latency_p50_ms': 1e3 * _pct(fb_lat, 0.5),
            'feedback_to_effort_latency_p99_ms': 1e3 * _pct(fb_lat, 0.99),
            'feedback_to_effort_latency_max_ms': 1e3 * max(fb_lat) if fb_lat else math.nan,
            'feedback_to_effort_samples': len(fb_lat),
            'pingpong_waitset_rtt_p50_ms': 1e3 * rtt['p50'],
            'pingpong_waitset_rtt_p99_ms': 1e3 * rtt['p99'],
            'scheduling': _scheduling(log_dir),
            'compute_time_p50_us': 1e6 * _pct([m.compute_time for m in window], 0.5),
            'compute_time_p99_us': 1e6 * _pct([m.compute_time for m in window], 0.99),
        }
        bl = result['baseline_late_fraction']
        result['late_fraction_ratio_vs_baseline'] = (result['driver_late_fraction'] / bl
                                                     if bl > 0 else math.inf)
        result['driver_rate_vs_baseline_pct'] = 100.0 * (result['driver_mean_rate_hz'] /
                                                         baseline['rate_hz'] - 1.0)
        result['goals'] = {
            'rate_within_0.5pct': abs(result['driver_rate_error_pct']) <= 0.5,
            'rate_within_0.5pct_of_baseline': abs(result['driver_rate_vs_baseline_pct']) <= 0.5,
            'late_fraction_le_2x_baseline': result['driver_late_fraction'] <= 2.0 * bl,
            'cpu_per_cycle_le_150us': result['driver_cpu_per_cycle_us'] <= 150.0,
            'not_exactly_one_sample_le_0.5pct': fresh['cycles_not_one_sample_pct'] <= 0.5,
            'no_fault': not result['driver_faults'],
        }
        return result
    finally:
        if probe is not None:
            probe.close()
        for p in reversed(procs):
            P.reap(p)
        if own_init:
            rclpy.try_shutdown()
        if log_dir == tmp:
            shutil.rmtree(tmp, ignore_errors=True)


CONSTANT_SPEED = 1.0       # [rad/s] output speed of the constant-speed shift (the scenario's)
CONSTANT_SPEED_SHIFT_AT = 0.3   # [s] HF asked for at this time


def constant_speed_shift(pp, dp, sp, seconds=0.6, **drv) -> tuple[float, float]:
    """(HF command -> brake commanded, -> brake locked) [s] of a down-shift in free motion at
    CONSTANT_SPEED (config/scenarios/constant_speed_shift.yaml, the seed's preparation
    argument) on the plant of (pp, dp, sp): the output cruises in HS with M2 still, each
    mode's torque the profile's friction + damping at that speed (so that the speed holds on
    any profile), HF asked for at CONSTANT_SPEED_SHIFT_AT; in-process lockstep."""
    from dsdm_driver.constants import MODE_HIGH_FORCE, MODE_HIGH_SPEED
    from dsdm_sim_node.scenario import load_scenario
    from dataclasses import replace
    from tools import closed_loop
    w_o = CONSTANT_SPEED
    w1, w2 = pp.r1 * w_o, pp.r2 * w_o
    hold_hs = pp.m1_coulomb_friction + (pp.b1 + pp.bo / pp.r1 ** 2) * w1
    hold_hf = pp.m2_coulomb_friction + (pp.b2 + pp.bo / pp.r2 ** 2) * w2
    sc = load_scenario('constant_speed_shift')
    sc = replace(sc, initial=dict(sc.initial, output_velocity=w_o, m1_velocity=w1))

    def schedule(t):
        if t < CONSTANT_SPEED_SHIFT_AT:
            return hold_hs, MODE_HIGH_SPEED, math.nan
        return hold_hf, MODE_HIGH_FORCE, math.nan
    r = closed_loop.run(sc, seconds, schedule, drv=dict(drv, auto_downshift_on_contact=False),
                        pp=pp, dp=dp, sp=sp, pacing=closed_loop.DP.pacing)
    req = r.first(lambda x: x.brake_request, after=CONSTANT_SPEED_SHIFT_AT)
    eng = r.first(lambda x: x.brake_engaged, after=CONSTANT_SPEED_SHIFT_AT)
    return ((req.t - CONSTANT_SPEED_SHIFT_AT) if req else math.nan,
            (eng.t - CONSTANT_SPEED_SHIFT_AT) if eng else math.nan)


def shift_gain_table(params=None, scenarios=('fixed_ground', 'stiff_object', 'compliant_object'),
                     preparation_gains=(None, 5.0, 20.0, 50.0, 100.0),
                     sync_gains=(10.0, 30.0, 100.0, 300.0), tau_d=None, seconds=1.0) -> dict:
    """The seed's shift experiments in-process against the sim's plant (deterministic,
    ~0.1 s each) on the profile `params` (a parameter file; None: the installed one), for
    preparation gains (None = preparation off) and synchronisation gains:
      (scenario, 'prep' | 'sync', gain): true contact -> brake locked [s], from rest at
          tau_d in HS (None: 0.02 N*m on the installed profile, the driver's M1 torque
          limit on another, the authors' full torque);
      ('constant_speed', 'prep' | 'sync', gain): (command -> brake commanded, -> locked) [s]
          (the 'sync' rows with the preparation off: with it, w1 is already ~0 at the command).
    """
    from dsdm_sim_node.sim_params import load_defaults
    from tools import closed_loop
    pp, dp, sp = (closed_loop.PP, closed_loop.DP, closed_loop.SP) if params is None else \
        load_defaults(params)
    if tau_d is None:
        tau_d = 0.02 if params is None else dp.m1_torque_limit

    def one(name, **drv):
        first = []

        def on_cycle(t, c, o, core):
            if not first and core.plant.env.contact:
                first.append(core.plant.last_contact_time)
        r = closed_loop.run(name, seconds, lambda t: (tau_d, 1, math.nan), drv=drv,
                            pacing=closed_loop.DP.pacing, rows=False, on_cycle=on_cycle,
                            pp=pp, dp=dp, sp=sp)
        return r.core.plant.last_brake_lock_time - (first[0] if first else math.nan)

    def gains():
        for g in preparation_gains:
            yield 'prep', g, dict(preparation_enabled=g is not None,
                                  **({'preparation_gain': g} if g else {}))
        for g in sync_gains:
            yield 'sync', g, dict(sync_gain=g)
    out = {}
    for name in scenarios:
        for kind, g, drv in gains():
            out[(name, kind, g)] = one(name, **drv)
    for kind, g, drv in gains():
        # the synchronisation gain only acts on a constant-speed shift without preparation
        if kind == 'sync':
            drv = dict(drv, preparation_enabled=False)
        out[('constant_speed', kind, g)] = constant_speed_shift(pp, dp, sp, **drv)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog='python -m bench.driver',
                                 description=__doc__.split('\n\n')[0])
    ap.add_argument('--duration', type=float, default=30.0, help='seconds (default 30)')
    ap.add_argument('--rate', type=float, default=1000.0, help='control rate [Hz]')
    ap.add_argument('--rt-priority', type=int, default=None, metavar='P',
                    help="driver.rt_priority and sim.rt_priority (default: the parameter "
                         "file's; 0 = the normal scheduler)")
    ap.add_argument('--json', help='also write the figures to this file')
    ap.add_argument('--logs', help='keep the node logs in this directory')
    ap.add_argument('--gains', action='store_true',
                    help='only print the in-process table of shift times (contacts: contact '
                         '-> brake locked; constant speed: HF command -> brake commanded / '
                         'locked) for preparation and synchronisation gains, then exit')
    ap.add_argument('--params', metavar='FILE',
                    help='--gains: the profile to run them on (default: the installed one), '
                         'e.g. config/dsdm_prototype_hw.yaml')
    args = ap.parse_args(argv)
    if args.gains:
        from dsdm_driver.params import ParameterError
        try:
            table = shift_gain_table(args.params)
        except (OSError, ParameterError) as e:
            print(f'bench.driver: {args.params}: {e}', file=sys.stderr)
            return 2
        print(f'profile: {args.params or "installed (seed table)"}')
        for (name, kind, g), v in table.items():
            label = 'off' if g is None else f'{g:g} 1/s'
            if name == 'constant_speed':
                text = (f'command -> brake commanded {1e3 * v[0]:6.1f} ms, -> locked '
                        f'{1e3 * v[1]:6.1f} ms' + (' (preparation off)' if kind == 'sync'
                                                   else ''))
            else:
                text = f'contact -> brake locked {1e3 * v:6.1f} ms'
            print(f'{name:18s} {kind + " gain":10s} {label:>9s}  {text}')
        return 0
    if os.environ.get('ROS_AUTOMATIC_DISCOVERY_RANGE') != 'LOCALHOST':
        print('bench.driver: set ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST (source .setup/env.sh)',
              file=sys.stderr)
        return 2
    if args.logs:
        os.makedirs(args.logs, exist_ok=True)
    if args.rt_priority is not None and not 0 <= args.rt_priority <= 99:
        ap.error('--rt-priority: 0..99')
    r = run_benchmark(args.duration, args.rate, log_dir=args.logs, rt_priority=args.rt_priority)
    for k, v in r.items():
        if isinstance(v, float):
            print(f'{k:36s} {v:.4g}')
        else:
            print(f'{k:36s} {v}')
    if args.json:
        with open(args.json, 'w') as f:
            json.dump(r, f, indent=2)
    return 0


if __name__ == '__main__':
    sys.exit(main())
