"""A robot of N DSDM joints at 1 kHz real time: one driver + one sim process for all joints
(`actuators`) against one process pair per joint, and the physical limit of this stack.

    python -m bench.robot [--joints 1,3,6] [--duration 10] [--json FILE]     (from test/)
                          [--param driver.state_rate:=100.0 --param sim.truth_rate:=0.0]

For each N (issue 13's bench table):
  shared    one realtime driver and one realtime sim hosting N joints (elbow-style: the odd
            joints get their own HS ratio, plant.r1 30), idle commands (tau_d 0); a C
            clock_nanosleep loop runs alongside (driver.py's baseline). Per joint, from the
            driver's own /diagnostics: achieved rate and late-period fraction (> 1.1 periods)
            of the loop; the processes' CPU (fraction of a core); the driver's CPU per joint-
            cycle [us] (its CPU / (cycles x N)).
  pairs     N namespaced driver + sim pairs (`bench.__main__.scaling`): CPU and lowest rate.
  C floor   bench/c_floor.c against the shared sim of N joints: per cycle, take each joint's
            feedback and publish its effort and state as serialized messages with rcl. What
            the same DDS traffic costs without Python: the floor of the driver's CPU.
Absolute figures are noise on these 2-core VMs: read the ratios to the C loop of the same run.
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

from dsdm_sim_node import processes as _processes
from tools import processes as P

from . import c_floor
from .driver import _compile_baseline

__all__ = ['run_shared', 'run_c_floor', 'run_robot_bench', 'joint_names', 'robot_file_params']

ODD_R1 = 30.0          # [-] HS ratio of every second joint: a robot of different joints


def joint_names(n: int) -> list[str]:
    return [f'j{i}' for i in range(n)]


def _ratio_args(joints) -> list[str]:
    out = []
    for i, j in enumerate(joints):
        if i % 2:
            out += ['-p', f'{j}.plant.r1:={ODD_R1}']
    return out


ROBOT_FILE_RATES = ('driver.state_rate', 'sim.truth_rate')
ROBOT_FILE_CPUS = ('driver.cpu_affinity', 'sim.cpu_affinity')


def robot_file_params() -> list[str]:
    """What config/dsdm_robot.yaml gives a robot beyond its joints: its rates
    (driver.state_rate, sim.truth_rate) and the processes' CPUs (driver.cpu_affinity,
    sim.cpu_affinity), as KEY:=VALUE for run_shared: the bench's robot as the shipped file
    runs it."""
    from dsdm_driver import params as P
    flat = P.read_parameter_file(P.config_file('dsdm_robot.yaml'), '/bench/node')
    return ([f'{k}:={float(flat[k])!r}' for k in ROBOT_FILE_RATES] +
            [f"{k}:='{flat[k]}'" for k in ROBOT_FILE_CPUS if k in flat])


def _param_cpus(params, key: str) -> set:
    """The CPU set of `key` (e.g. driver.cpu_affinity) among params (KEY:=VALUE); empty: all."""
    from dsdm_driver.rt import parse_cpus
    for kv in params:
        k, _, v = kv.partition(':=')
        if k == key:
            return parse_cpus(v.strip().strip('\'"'))
    return set()


def _f(kv, key):
    try:
        return float(kv[key])
    except (KeyError, ValueError):
        return math.nan


def node_params(params, node: str) -> list[str]:
    """The -p arguments of `params` (KEY:=VALUE) that concern `node` ('driver' or 'sim'):
    driver.* (also <joint>.driver.*) the driver's, sim.* the sim's, anything else both's."""
    out = []
    for kv in params:
        key = kv.split(':=', 1)[0]
        section = key.split('.')[-2] if '.' in key else ''
        if section in ('driver', 'sim') and section != node:
            continue
        out += ['-p', kv]
    return out


# The single-actuator driver as it was when issue 13 was filed (its "today's 320 us per cycle"):
# `--baseline-rev` runs it beside the robot, same host, same hour (baseline_tree).
BASELINE_REV = 'faa4f98'
_REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def baseline_tree(rev: str, cache_dir: str) -> str:
    """A workspace of this repository at git revision `rev` under cache_dir/<commit>: `git
    archive` of it, set up by its own `make setup` (its own pinned venv and colcon build, ~2
    min once); reused while its stamp is there. RuntimeError with the reason (no git history,
    e.g. a shallow clone; a failed setup, with its log)."""
    repo = _REPO
    try:
        full = subprocess.run(['git', '-C', repo, 'rev-parse', '--verify', f'{rev}^{{commit}}'],
                              capture_output=True, text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError) as e:
        raise RuntimeError(f'revision {rev} not in this clone ({getattr(e, "stderr", e)!s}'
                           .strip() + '): a full clone has it') from None
    tree = os.path.join(cache_dir, full[:12])
    stamp = os.path.join(tree, '.baseline_ready')
    if os.path.exists(stamp):
        return tree
    shutil.rmtree(tree, ignore_errors=True)
    os.makedirs(tree)
    # a colcon build of a workspace holding this repository must not find the old packages
    open(os.path.join(cache_dir, 'COLCON_IGNORE'), 'w').close()
    print(f'[bench.robot] setting up the baseline {rev} in {tree} (once, ~2 min)', flush=True)
    log = os.path.join(cache_dir, f'{full[:12]}_setup.log')
    with open(log, 'wb') as out:
        arch = subprocess.Popen(['git', '-C', repo, 'archive', full], stdout=subprocess.PIPE)
        untar = subprocess.run(['tar', '-x', '-C', tree], stdin=arch.stdout, stderr=out)
        arch.stdout.close()
        if arch.wait() != 0 or untar.returncode != 0:
            raise RuntimeError(f'git archive {rev} failed (log: {log})')
        if subprocess.run(['make', 'setup'], cwd=tree, stdout=out, stderr=subprocess.STDOUT,
                          stdin=subprocess.DEVNULL).returncode != 0:
            raise RuntimeError(f'make setup of {rev} failed (log: {log})')
    open(stamp, 'w').close()
    return tree


def _node_command(tree: str | None, pkg: str, args) -> list[str]:
    """The command line of `pkg`'s node: this workspace's, or the installed one of `tree` in
    that tree's own environment (its .setup/env.sh: its venv, its packages)."""
    if tree is None:
        return [P.executable(pkg, 'node'), *args]
    exe = os.path.join(tree, 'install', pkg, 'lib', pkg, 'node')
    return ['bash', '-c', f'. {tree}/.setup/env.sh && exec "$0" "$@"', exe, *args]


def _tree_env() -> dict:
    """A baseline tree's processes: nothing of this workspace's environment but the run's DDS
    domain and discovery range (its env.sh sets the rest)."""
    keep = ('HOME', 'USER', 'LANG', 'TMPDIR', 'ROS_DOMAIN_ID', 'ROS_AUTOMATIC_DISCOVERY_RANGE')
    return {'PATH': '/usr/local/bin:/usr/bin:/bin',
            **{k: os.environ[k] for k in keep if k in os.environ}}


def run_shared(n: int, duration: float, logdir: str, baseline_exe: str,
               rate: float = 1000.0, params=(), tree: str | None = None,
               process_cpus: dict | None = None) -> dict:
    """N joints in one driver + one sim process (module doc); params: KEY:=VALUE more.
    tree: run that baseline workspace's single-actuator nodes instead (n = 1, no `actuators`:
    they predate it). process_cpus: {'driver': CPUs, 'sim': CPUs}, each process pinned from
    its start, every thread (what driver.cpu_affinity / sim.cpu_affinity do, for nodes
    without them)."""
    joints = joint_names(n)
    ns = f'/bench_robot{os.getpid()}_{n}'
    if tree is not None and n != 1:
        raise ValueError('a baseline tree runs one actuator')
    act = ['-p', f'actuators:=[{", ".join(joints)}]'] if tree is None else []
    ros = ['--ros-args', '-r', f'__ns:={ns}', *act, *_ratio_args(joints)]
    env = _tree_env() if tree else P.env()
    tag = 'baseline' if tree else f'robot{n}'

    def pin(node):
        cpus = (process_cpus or {}).get(node)
        return {'preexec_fn': (lambda: os.sched_setaffinity(0, cpus))} if cpus else {}
    sim = _processes.start(
        _node_command(tree, 'dsdm_sim_node', ['--duration', f'{duration + 8.0}', *ros,
                                              '-p', 'sim.pacing:=realtime',
                                              '-p', 'sim.effort_timeout:=10.0',
                                              *node_params(params, 'sim')]),
        os.path.join(logdir, f'{tag}_sim.log'), env, **pin('sim'))
    drv = _processes.start(
        _node_command(tree, 'dsdm_driver', [*ros, '-p', 'driver.pacing:=realtime',
                                            '-p', 'driver.auto_downshift_on_contact:=false',
                                            *node_params(params, 'driver')]),
        os.path.join(logdir, f'{tag}_driver.log'), env, **pin('driver'))
    from .__main__ import _Diagnostics
    diag = _Diagnostics('bench_robot_diagnostics')
    try:
        diag.spin_for(4.0)                     # start-up, discovery, the drives answering
        diag.values.clear()
        base = subprocess.Popen([baseline_exe, str(rate), str(duration)],
                                stdout=subprocess.PIPE, text=True)
        cpu0 = (P.cpu_seconds(drv.pid), P.cpu_seconds(sim.pid))
        t0 = time.monotonic()
        while base.poll() is None and time.monotonic() - t0 < duration + 30.0:
            diag.spin_for(0.2)
        window = time.monotonic() - t0
        cpu1 = (P.cpu_seconds(drv.pid), P.cpu_seconds(sim.pid))
        out, _ = base.communicate(timeout=30.0)
        baseline = json.loads(out)
        per_joint = {}
        for name, reports in diag.values.items():
            joint = name.rsplit(' ', 1)[-1] if n > 1 else joints[0]
            if joint not in joints or len(reports) < 2:
                continue
            body = reports[1:]                 # the first report's window began before t0
            rates = [_f(kv, 'achieved_rate_hz') for kv in body]
            late = [_f(kv, 'late_fraction') for kv in body]
            per_joint[joint] = {
                'rate_hz_mean': sum(rates) / len(rates),
                'rate_hz_min': min(rates),
                'late_fraction': sum(late) / len(late),
                'faults': int(_f(body[-1], 'faults')),
                'cycles': int(_f(body[-1], 'cycles')) - int(_f(reports[0], 'cycles')),
                'window_s': len(body) * 1.0,
            }
    finally:
        diag.close()
        P.reap(drv, 10.0)
        P.reap(sim, 10.0)
    drv_cpu, sim_cpu = ((b - a) / window for a, b in zip(cpu0, cpu1))
    cycles = [v['cycles'] / v['window_s'] for v in per_joint.values()]
    cyc_rate = sum(cycles) / len(cycles) if cycles else math.nan
    base_late = baseline['late'] / max(1, baseline['periods'])
    lates = [v['late_fraction'] for v in per_joint.values()]
    return {
        'joints': n, 'window_s': window, 'per_joint': per_joint,
        'joints_reporting': len(per_joint),
        'driver_cpu_fraction': drv_cpu, 'sim_cpu_fraction': sim_cpu,
        'total_cpu_fraction': drv_cpu + sim_cpu,
        'driver_cpu_per_joint_cycle_us': 1e6 * drv_cpu / (cyc_rate * n) if cycles else math.nan,
        'sim_cpu_per_joint_cycle_us': 1e6 * sim_cpu / (rate * n),
        'rate_hz_min': min((v['rate_hz_mean'] for v in per_joint.values()), default=math.nan),
        'late_fraction_max': max(lates, default=math.nan),
        'baseline_late_fraction': base_late,
        'late_ratio_to_c': (max(lates) / base_late if lates and base_late > 0 else math.nan),
        'baseline_rate_hz': baseline['rate_hz'],
        'baseline_cpu_per_period_us': baseline.get('cpu_us_per_period', math.nan),
    }


def run_c_floor(n: int, duration: float, logdir: str, rate: float = 1000.0,
                params=()) -> dict:
    """bench/c_floor.c against a realtime sim of N joints: the DDS traffic without Python, on
    the driver's CPUs (driver.cpu_affinity in params) like the driver it stands for."""
    joints = joint_names(n)
    ns = f'/bench_cfloor{os.getpid()}_{n}'
    sim = P.start([P.executable('dsdm_sim_node', 'node'), '--duration', f'{duration + 40.0}',
                   '--ros-args', '-r', f'__ns:={ns}', '-p', f'actuators:=[{", ".join(joints)}]',
                   *_ratio_args(joints), '-p', 'sim.pacing:=realtime',
                   '-p', 'sim.effort_timeout:=10.0', *node_params(params, 'sim')],
                  os.path.join(logdir, f'cfloor{n}_sim.log'))
    try:
        time.sleep(2.0)
        r = c_floor.run(ns, joints, duration, rate, wait=30.0,
                        cpus=_param_cpus(params, 'driver.cpu_affinity'))
    finally:
        P.reap(sim, 10.0)
    return r


def run_robot_bench(counts=(1, 3, 6), duration: float = 10.0, logdir: str | None = None,
                    pairs: bool = True, params=(), baseline: str | None = None) -> dict:
    """The table's runs (module doc). The node logs go to `logdir` (kept), else to a temporary
    directory removed afterwards, like the C loop's build. baseline: a baseline tree
    (baseline_tree): its single-actuator pair first, at its own defaults, as started and, when
    params pin this run's driver and sim (cpu_affinity), pinned the same way."""
    from .__main__ import scaling
    own_logs = logdir is None
    logdir = logdir or tempfile.mkdtemp(prefix='dsdm_robot_')
    tmp = tempfile.mkdtemp(prefix='dsdm_robot_c_')
    try:
        baseline_exe = _compile_baseline(tmp)
        res = {'shared': [], 'pairs': [], 'c_floor': [], 'baseline': []}
        if baseline:
            cpus = {k: _param_cpus(params, f'{k}.cpu_affinity') for k in ('driver', 'sim')}
            for pinned in ((None, cpus) if any(cpus.values()) else (None,)):
                print(f'[bench.robot] baseline: {baseline} single actuator'
                      f'{", pinned" if pinned else ""} ({duration:g} s)', flush=True)
                r = run_shared(1, duration, logdir, baseline_exe, tree=baseline,
                               process_cpus=pinned)
                r['pinned'] = {k: sorted(v) for k, v in (pinned or {}).items()}
                res['baseline'].append(r)
        for n in counts:
            print(f'[bench.robot] {n} joint(s) in one driver + one sim process ({duration:g} s)',
                  flush=True)
            res['shared'].append(run_shared(n, duration, logdir, baseline_exe, params=params))
            print(f'[bench.robot] C floor, {n} joint(s)', flush=True)
            try:
                res['c_floor'].append(run_c_floor(n, duration, logdir, params=params))
            except (RuntimeError, subprocess.SubprocessError) as e:
                res['c_floor'].append({'joints': n, 'error': str(e)})
            if pairs:
                print(f'[bench.robot] {n} driver + sim pair(s) ({duration:g} s)', flush=True)
                res['pairs'].append(scaling(n, duration, logdir))
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
        if own_logs:
            shutil.rmtree(logdir, ignore_errors=True)
    return res


def _fmt(x, spec='{:.1f}'):
    return spec.format(x) if isinstance(x, (int, float)) and math.isfinite(x) else '-'


def table(res: dict) -> str:
    rows = ['| joints | one driver + one sim: CPU (driver + sim) | driver µs per joint-cycle '
            '| lowest joint rate | late periods, worst joint / C loop | C floor µs per '
            'joint-cycle | one pair per joint: CPU, lowest driver rate |',
            '|---|---|---|---|---|---|---|']
    pairs = {p['pairs']: p for p in res.get('pairs', [])}
    floors = {f.get('joints'): f for f in res.get('c_floor', [])}
    for s in res['shared']:
        n = s['joints']
        p, c = pairs.get(n), floors.get(n, {})
        pair = (f"{_fmt(p['cpu_fraction_per_actuator'] * n, '{:.2f}')} core, "
                f"{_fmt(p['driver_rate_hz_min'])} Hz" if p else '-')
        rows.append(
            f"| {n} | {_fmt(s['total_cpu_fraction'], '{:.2f}')} core "
            f"({_fmt(s['driver_cpu_fraction'], '{:.2f}')} + "
            f"{_fmt(s['sim_cpu_fraction'], '{:.2f}')}) "
            f"| {_fmt(s['driver_cpu_per_joint_cycle_us'], '{:.0f}')} "
            f"| {_fmt(s['rate_hz_min'])} Hz "
            f"| {_fmt(100 * s['late_fraction_max'], '{:.2f}')} % / "
            f"{_fmt(100 * s['baseline_late_fraction'], '{:.2f}')} % "
            f"(×{_fmt(s['late_ratio_to_c'], '{:.2f}')}) "
            f"| {_fmt(c.get('cpu_per_joint_cycle_us'), '{:.0f}')} | {pair} |")
    shared = {s['joints']: s for s in res['shared']}
    for b in res.get('baseline', []):
        us = b['driver_cpu_per_joint_cycle_us']
        how = (' pinned like this run (driver CPUs ' +
               ','.join(map(str, b['pinned'].get('driver', []))) + ', sim ' +
               ','.join(map(str, b['pinned'].get('sim', []))) + ')'
               if b.get('pinned') else ' as started (no pinning)')
        ratios = ', '.join(f"{n} joints {_fmt(s['driver_cpu_per_joint_cycle_us'] / us, '{:.2f}')}"
                           for n, s in sorted(shared.items()) if us == us and us > 0)
        rows.append(f"\nBaseline, same run: the single-actuator driver of {BASELINE_REV} (issue "
                    f"13's 320 µs) idle at its defaults{how}: {_fmt(us, '{:.0f}')} µs of driver "
                    f"CPU per cycle ({_fmt(b['rate_hz_min'])} Hz); driver µs per joint-cycle "
                    f"above / it: {ratios or '-'} (goal at 3 joints: <= 0.40).")
    wake = [s.get('baseline_cpu_per_period_us', math.nan) for s in res['shared']]
    wake = [w for w in wake if w == w]
    if wake:
        # every thread that sleeps between periods pays this per wake-up: the driver's control
        # and sender threads and its DDS receive thread(s), the sim's loop and receive threads
        lo, hi = f'{min(wake):.0f}', f'{max(wake):.0f}'
        rows.append(f"\nOne timer wake-up costs {lo if lo == hi else lo + '-' + hi} µs of CPU on "
                    'this host (the C clock_nanosleep loop\'s own CPU per period, same runs; more '
                    'when the machine idles between periods).')
    return '\n'.join(rows)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog='python -m bench.robot', description=__doc__.split('\n\n')[0])
    ap.add_argument('--joints', default='1,3,6', help='joint counts, comma-separated')
    ap.add_argument('--duration', type=float, default=10.0, help='seconds per run')
    ap.add_argument('--no-pairs', action='store_true', help='skip the one-pair-per-joint runs')
    ap.add_argument('--json', help='write the figures to this file')
    ap.add_argument('--logs', help='keep the node logs in this directory')
    ap.add_argument('--baseline-rev', metavar='REV',
                    help=f'also run the single-actuator driver of this git revision (e.g. '
                         f'{BASELINE_REV}, issue 13\'s baseline) in the same run, set up once '
                         'under --baseline-cache')
    ap.add_argument('--baseline-cache', default=os.path.join(_REPO, 'runs', 'bench', 'baseline'),
                    help='where baseline trees are set up (default: %(default)s)')
    ap.add_argument('--param', action='append', default=[], metavar='KEY:=VALUE',
                    help='a parameter of the shared runs (driver.* to the driver, sim.* to the '
                         'sim, others to both), e.g. driver.state_rate:=100.0; repeatable')
    a = ap.parse_args(argv)
    for kv in a.param:
        if ':=' not in kv:
            ap.error(f'--param: expected KEY:=VALUE, got {kv!r}')
    try:
        counts = tuple(int(x) for x in a.joints.split(',') if x)
    except ValueError:
        ap.error(f'--joints: expected numbers like 1,3,6, got {a.joints!r}')
    if a.logs:
        os.makedirs(a.logs, exist_ok=True)
    tree = None
    if a.baseline_rev:
        try:
            tree = baseline_tree(a.baseline_rev, a.baseline_cache)
        except RuntimeError as e:
            print(f'[bench.robot] no baseline: {e}', flush=True)
    res = run_robot_bench(counts, a.duration, a.logs, not a.no_pairs, a.param, tree)
    res['params'] = a.param
    print(table(res))
    if a.json:
        with open(a.json, 'w') as f:
            json.dump(res, f, indent=1)
    return 0


if __name__ == '__main__':
    sys.exit(main())
