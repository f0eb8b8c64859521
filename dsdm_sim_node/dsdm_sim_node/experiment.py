"""`experiment`: run one scenario as real processes and report it.

    ros2 run dsdm_sim_node experiment --scenario NAME --out DIR [--realtime] [-p driver.KEY:=V]

Starts, in a namespace of its own, the recorder (dsdm_driver record), the driver (dsdm_driver
node), the high-level commander (playing the scenario's `command:` section) and the sim
(dsdm_sim_node node with the scenario), in lockstep by default (sim pacing "lockstep", driver
pacing "feedback", commander on sim time) or at 1 kHz wall clock with --realtime. Start-up is
ordered so that the run is deterministic and the bag complete: the commander waits for the driver
and the recorder to subscribe, the sim waits for the driver and the recorder on its topics, and
the lockstep only starts then. In realtime, the sim's sample 0 also waits for the driver's
first (fail-safe) effort, and the commander's schedule starts at that sample (--start-on-truth),
so the run does not depend on how long discovery took. The sim ends the run after the scenario's duration; the others are
stopped with SIGINT (the recorder finalises its bag), and `report` writes the shift table,
summary.json and plots next to the bag:

    DIR/bag/            rosbag2 bag (bag_0.mcap + metadata.yaml)
    DIR/report/         shifts.txt, summary.json, overview.png, shift_<n>.png
    DIR/experiment.json the figures of this run (also returned by run_experiment)
    DIR/logs/           output of every process
"""
from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import time
from dataclasses import dataclass, field

import yaml

from dsdm_driver.bag.analysis import json_ready
from dsdm_driver.dds_profile import apply_lockstep_profile
from dsdm_driver.params import ParameterError

from . import processes
from .scenario import ScenarioError, list_scenarios, load_scenario
from .sim_params import SCHEMA

RECORDED = ('dsdm/command', 'dsdm/state', 'dsdm/hw/feedback', 'dsdm/hw/effort', 'dsdm/sim/truth')
# [s wall] the driver's feedback_wall_timeout in lockstep runs: longer than the sim's flush at the
# end and than the recorder's stop, shorter than the run's own timeout
LOCKSTEP_WALL_TIMEOUT_S = 30.0
LOCKSTEP_COMMAND_LEAD_S = 1.0   # [s sim] commander --lead in lockstep runs


class ExperimentError(RuntimeError):
    pass


def _exe(package: str, name: str) -> str:
    from ament_index_python.packages import PackageNotFoundError, get_package_prefix
    try:
        path = os.path.join(get_package_prefix(package), 'lib', package, name)
    except PackageNotFoundError:
        raise ExperimentError(f'package {package} is not installed (run make setup and source '
                              '.setup/env.sh)') from None
    if not os.access(path, os.X_OK):
        raise ExperimentError(f'{path}: executable not found')
    return path


def schedule_of(scenario) -> tuple[list[dict], float]:
    """The commander schedule [{t, torque, mode, expected_impulse}] and the duration [s]."""
    c = scenario.command
    if not c:
        raise ExperimentError(f'{scenario.name}: the scenario has no command: section')
    seg = {'t': 0.0, 'torque': float(c['torque']), 'mode': int(c['mode']),
           'expected_impulse': float(c.get('expected_impulse', math.nan))}
    out = [dict(seg)]
    for ch in c.get('changes', []) or []:
        seg = dict(seg)
        seg['t'] = float(ch['time'])
        for k in ('torque', 'mode', 'expected_impulse'):
            if k in ch:
                seg[k] = float(ch[k]) if k != 'mode' else int(ch[k])
        out.append(seg)
    return out, float(c['duration'])


@dataclass
class Proc:
    name: str
    popen: subprocess.Popen
    log: str


@dataclass
class ExperimentResult:
    scenario: str
    out_dir: str
    bag: str
    ok: bool
    wall_time: float
    summary: dict = field(default_factory=dict)   # the report's analysis
    figures: dict = field(default_factory=dict)   # the headline figures of this run
    error: str = ''


class _Group:
    """The processes of one run; always reaped (SIGINT, SIGTERM, SIGKILL of each group)."""

    def __init__(self, log_dir: str, env: dict):
        self.log_dir = log_dir
        self.env = env
        self.procs: list[Proc] = []

    def start(self, name: str, args: list[str]) -> Proc:
        log = os.path.join(self.log_dir, f'{name}.log')
        proc = Proc(name, processes.start(args, log, self.env), log)
        self.procs.append(proc)
        return proc

    @staticmethod
    def stop(proc: Proc, grace: float = 10.0) -> int:
        return processes.reap(proc.popen, grace)

    def stop_all(self):
        for proc in reversed(self.procs):
            if proc.popen.poll() is None:
                self.stop(proc)

    @staticmethod
    def tail(proc: Proc, n: int = 12) -> str:
        try:
            with open(proc.log, 'rb') as f:
                lines = f.read().decode(errors='replace').splitlines()
        except OSError:
            return ''
        return '\n'.join('    ' + ln for ln in lines[-n:])


def _wait_alive(group: _Group, procs, predicate, timeout: float, what: str):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        for p in procs:
            if p.popen.poll() is not None:
                raise ExperimentError(f'{p.name} exited ({p.popen.returncode}) while waiting '
                                      f'for {what}:\n{group.tail(p)}')
        if predicate():
            return
        time.sleep(0.05)
    raise ExperimentError(f'timed out after {timeout:.0f} s waiting for {what}')


def child_environment(realtime: bool) -> dict:
    """The environment of a run's processes: this one's, on loopback unless set otherwise;
    lockstep: with the lockstep Fast DDS profile (writers' heartbeat 100 ms, so that the sim's
    and the driver's exit flush end at once, not up to 3 s later; README, "DDS tuning") unless
    the user chose one. Realtime runs keep Fast DDS's defaults."""
    env = dict(os.environ)
    env.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    if not realtime:
        apply_lockstep_profile(env)
    return env


def run_experiment(scenario_name: str, out_dir: str, realtime: bool = False,
                   driver_overrides: dict | None = None, namespace: str | None = None,
                   report: bool = True, progress=print,
                   duration: float | None = None) -> ExperimentResult:
    """Run one scenario (see module doc); never raises for a failed run, returns ok=False.
    `duration` [s sim] shortens (or lengthens) the scenario's own duration."""
    t_wall = time.monotonic()
    out_dir = os.path.abspath(out_dir)
    bag = os.path.join(out_dir, 'bag')
    res = ExperimentResult(scenario_name, out_dir, bag, False, 0.0)
    try:
        scenario = load_scenario(scenario_name)
        schedule, scenario_duration = schedule_of(scenario)
        if duration is None:
            duration = scenario_duration
        elif not (math.isfinite(duration) and duration > 0.0):
            raise ExperimentError(f'duration: must be > 0 s, got {duration!r}')
        overrides = dict(scenario.command.get('driver', {}) or {})
        overrides.update(driver_overrides or {})
        for k, v in overrides.items():
            SCHEMA.validate_value(k if k.startswith('driver.') else f'driver.{k}', v)
    except (ScenarioError, ParameterError, ExperimentError) as e:
        res.error = str(e)
        return res
    os.makedirs(os.path.join(out_dir, 'logs'), exist_ok=True)
    if os.path.exists(bag):
        import shutil
        shutil.rmtree(bag)
    sched_file = os.path.join(out_dir, 'schedule.yaml')
    with open(sched_file, 'w') as f:
        yaml.safe_dump(schedule, f)
    ns = namespace or f'/exp_{scenario.name}_{os.getpid()}'
    topics = [f'{ns}/{t}' for t in RECORDED]
    group = _Group(os.path.join(out_dir, 'logs'), child_environment(realtime))
    ros_ns = ['--ros-args', '-r', f'__ns:={ns}']

    def param(k, v):
        if isinstance(v, bool):
            v = 'true' if v else 'false'
        return ['-p', f'{k}:={v}']

    try:
        record = group.start('record', [_exe('dsdm_driver', 'record'), '-o', bag, *topics,
                                        '--discovery-period', '0.1'])
        drv_args = [_exe('dsdm_driver', 'node'), *ros_ns,
                    *param('driver.pacing', 'realtime' if realtime else 'feedback')]
        for k, v in overrides.items():
            drv_args += param(k if k.startswith('driver.') else f'driver.{k}', v)
        if not realtime:
            drv_args += param('use_sim_time', True)
            if 'driver.feedback_wall_timeout' not in overrides and \
                    'feedback_wall_timeout' not in overrides:
                # the lockstep sim ends the run and then flushes (seconds, under load): the
                # driver's wall-clock watchdog would fault meanwhile and the bag would end in a
                # FAULT that is not part of the experiment (gaps in sim time are still checked)
                drv_args += param('driver.feedback_wall_timeout', LOCKSTEP_WALL_TIMEOUT_S)
        driver = group.start('driver', drv_args)
        cmd_args = [_exe('dsdm_sim_node', 'commander'), '--schedule', sched_file,
                    '--duration', f'{duration:.6f}', '--wait-subscribers', '2']
        if realtime:
            # wall time: the schedule starts with the sim's sample 0, not when the commander
            # is up (discovery takes seconds here, and differently each run)
            cmd_args += ['--start-on-truth']
        else:
            # lockstep runs ~3x faster than wall time: 1 s sim of lead (~0.3 s wall) keeps every
            # command ahead of the clock even when the commander is descheduled for a while
            cmd_args += ['--lead', f'{LOCKSTEP_COMMAND_LEAD_S:g}']
        cmd_args += ros_ns
        if not realtime:
            cmd_args += param('use_sim_time', True)
        commander = group.start('commander', cmd_args)
        # The commander publishes its first commands (stamped from t = 0, ahead of the clock)
        # once the driver and the recorder listen; only then may the sim start, so the same
        # commands meet the same control steps in every run.
        ready = b'ready: waiting for the first' if realtime else b'commanding from'
        _wait_alive(group, (record, driver, commander),
                    lambda: ready in open(commander.log, 'rb').read(), 60.0,
                    'the commander to reach the driver and the recorder')
        # Realtime: the recorder and the commander read the truth (the commander's t = 0),
        # and sample 0 waits until the driver's efforts arrive: discovery is then done both
        # ways, and no process joins during the run (each join stalls every DDS publish here
        # by ~0.3-0.5 s: README, "Timeouts").
        sim_args = [_exe('dsdm_sim_node', 'node'), '--duration', f'{duration:.6f}',
                    '--wait-for', 'dsdm/hw/feedback=2',
                    '--wait-for', f'dsdm/sim/truth={2 if realtime else 1}',
                    *(['--wait-for-effort'] if realtime else []),
                    '--wait-for', 'dsdm/hw/effort=2', '--wait-for', 'dsdm/state=1',
                    '--wait-for', 'dsdm/command=2',
                    # the driver and the commander follow /clock (lockstep): both must hear it
                    *([] if realtime else ['--wait-for', '/clock=2']), *ros_ns,
                    *param('sim.scenario', scenario.path or scenario.name),
                    *param('sim.pacing', 'realtime' if realtime else 'lockstep')]
        progress(f'  {scenario.name}: {scenario.description} '
                 f'({duration:.2f} s sim, {"1 kHz wall clock" if realtime else "lockstep"})')
        sim = group.start('sim', sim_args)
        # The sim ends the run; the others must stay up until then.
        limit = 60.0 + duration * (3.0 if realtime else 30.0)
        deadline = time.monotonic() + limit
        while sim.popen.poll() is None and not (realtime and sim_done(sim.log)):
            for p in (record, driver, commander):
                if p.popen.poll() is not None and not (p is commander and p.popen.returncode == 0):
                    raise ExperimentError(f'{p.name} exited ({p.popen.returncode}) during the '
                                          f'run:\n{group.tail(p)}')
            if time.monotonic() > deadline:
                raise ExperimentError(f'the run did not finish within {limit:.0f} s')
            time.sleep(0.05)
        # The driver next, at once (in realtime as soon as the sim says it is done; it then
        # flushes its publishers and exits): the driver's feedback watchdog would latch a FAULT
        # feedback_timeout after the sim's last sample, which is the end of the run, not a
        # fault of it. It has answered that sample already.
        group.stop(driver)
        try:
            sim.popen.wait(timeout=30.0)
        except subprocess.TimeoutExpired:
            raise ExperimentError(f'the sim did not exit after its run:\n{group.tail(sim)}') \
                from None
        if sim.popen.returncode != 0:
            raise ExperimentError(f'sim exited with {sim.popen.returncode}:\n{group.tail(sim)}')
        time.sleep(0.3)  # let the last messages reach the recorder
        rc = group.stop(record)     # the bag ends with the run, not with the shutdown
        if rc != 0:
            raise ExperimentError(f'recorder exited with {rc}:\n{group.tail(record)}')
        group.stop(commander)
    except ExperimentError as e:
        res.error = str(e)
        return res
    finally:
        group.stop_all()
        res.wall_time = time.monotonic() - t_wall
    if report:
        try:
            res.summary, res.figures = _report(bag, os.path.join(out_dir, 'report'), ns)
        except Exception as e:  # noqa: BLE001 - any report failure is this run's failure
            res.error = f'report failed: {type(e).__name__}: {e}'
            return res
        problems = completion_problems(scenario, overrides, res.summary,
                                       sim_watchdog_trips(sim.log))
        res.error = '; '.join(problems)
    res.ok = not res.error
    with open(os.path.join(out_dir, 'experiment.json'), 'w') as f:
        json.dump({'scenario': res.scenario, 'bag': bag, 'wall_time': res.wall_time,
                   'realtime': realtime, 'driver_overrides': overrides, 'ok': res.ok,
                   'error': res.error, 'figures': json_ready(res.figures)}, f, indent=2)
    return res


def expects_downshift(scenario, overrides: dict) -> bool:
    """The scenario asks for a down-shift: a HIGH_FORCE command in its schedule, or a contact
    (an environment that touches the output) with the contact-triggered down-shift on."""
    from dsdm_driver.constants import MODE_HIGH_FORCE
    if scenario.command and any(seg['mode'] == MODE_HIGH_FORCE
                                for seg in schedule_of(scenario)[0]):
        return True
    auto = overrides.get('auto_downshift_on_contact',
                         overrides.get('driver.auto_downshift_on_contact'))
    if auto is None:
        from .sim_params import load_defaults
        auto = load_defaults()[1].auto_downshift_on_contact
    return bool(auto) and scenario.environment.get('type') not in ('free', 'external_torque')


def completion_problems(scenario, overrides: dict, summary: dict, watchdog_trips: int) -> list:
    """Why a run that ran to its end did not do what its scenario is for (empty: it did): a
    driver fault or a drive watchdog trip where the scenario injects none, a down-shift asked
    for and not completed."""
    problems = []
    if not scenario.faults:
        for text in (summary.get('driver') or {}).get('faults', []):
            problems.append(f'the driver faulted: {text}')
        if watchdog_trips > 0:
            problems.append(f"the drive's effort watchdog tripped {watchdog_trips} time(s) "
                            '(no effort within sim.effort_timeout)')
    if expects_downshift(scenario, overrides) and \
            not (summary.get('summary') or {}).get('downshifts_engaged'):
        problems.append('no completed down-shift, although the scenario asks for one')
    return problems


def sim_done(sim_log: str) -> bool:
    """The sim has logged the end of its run ('done: N steps ...')."""
    try:
        with open(sim_log, 'rb') as f:
            return b']: done: ' in f.read()
    except OSError:
        return False


def sim_watchdog_trips(sim_log: str) -> int:
    """The watchdog trips of the sim's summary line ('watchdog trips N'); -1 if absent."""
    import re
    try:
        with open(sim_log, 'rb') as f:
            m = re.findall(rb'watchdog trips (\d+)', f.read())
    except OSError:
        return -1
    return int(m[-1]) if m else -1


def _report(bag: str, out_dir: str, ns: str):
    """The report's analysis plus the figures the demo prints (contact torque after the shift)."""
    import numpy as np

    from dsdm_driver.bag.reader import open_bag
    from dsdm_driver.bag.report import load_columns, write_report

    summary, _ = write_report(bag, out_dir, namespace=ns)
    state, truth, _, _, _, _ = load_columns(open_bag(bag), ns)
    figures = {'downshifts': summary['downshifts']}
    down = [e for e in summary['downshifts'] if e.get('outcome') == 'engaged']
    if truth is not None and len(truth.get('t', ())) and down:
        t = np.asarray(truth['t'], dtype=float)
        tau = np.asarray(truth['contact_torque'], dtype=float)
        contact = np.asarray(truth['contact'], dtype=bool)
        t_hf = down[0]['engage_time']
        # static contact torque: the last 20 % of the run after the shift, while in contact
        sel = (t >= t_hf + 0.8 * (t[-1] - t_hf)) & contact
        figures['contact_torque_after_shift'] = float(-np.mean(tau[sel])) if sel.any() \
            else math.nan
        obj = np.asarray(truth['object_position'], dtype=float)
        fin = np.isfinite(obj)
        figures['object_displacement'] = float(obj[fin][-1] - obj[fin][0]) if fin.any() \
            else math.nan
    return summary, figures


def _parser():
    p = argparse.ArgumentParser(
        prog='ros2 run dsdm_sim_node experiment',
        description='Run one DSDM scenario as real sim + driver + commander + recorder '
                    'processes (lockstep by default) and write its bag and report.')
    p.add_argument('--scenario', required=False, help='scenario name (config/scenarios) or path')
    p.add_argument('--out', default=None, help='output directory (default runs/<scenario>)')
    p.add_argument('--realtime', action='store_true', help='1 kHz wall clock instead of lockstep')
    p.add_argument('--duration', type=float, default=None,
                   help="sim time [s] of the run (default: the scenario's duration)")
    p.add_argument('-p', '--driver-param', action='append', default=[], metavar='KEY:=VALUE',
                   help='driver parameter override, e.g. -p driver.preparation_enabled:=false')
    p.add_argument('--list', action='store_true', help='list the scenarios and exit')
    return p


def _parse_override(text: str):
    if ':=' not in text:
        raise ExperimentError(f'-p {text}: expected KEY:=VALUE')
    k, v = text.split(':=', 1)
    k = k if k.startswith('driver.') else f'driver.{k}'
    spec = SCHEMA.by_name.get(k)
    if spec is None:
        raise ExperimentError(f'-p {text}: unknown driver parameter {k}')
    value = yaml.safe_load(v)
    return k, SCHEMA.validate_value(k, value)


def main(argv=None) -> int:
    args = _parser().parse_args(argv if argv is not None else sys.argv[1:])
    if args.list:
        print('\n'.join(list_scenarios()))
        return 0
    if not args.scenario:
        print('experiment: --scenario NAME is required (see --list)', file=sys.stderr)
        return 2
    try:
        overrides = dict(_parse_override(t) for t in args.driver_param)
    except (ExperimentError, ParameterError) as e:
        print(f'experiment: {e}', file=sys.stderr)
        return 2
    out = args.out or os.path.join('runs', args.scenario)
    res = run_experiment(args.scenario, out, realtime=args.realtime, driver_overrides=overrides,
                         duration=args.duration)
    if not res.ok:
        print(f'experiment {args.scenario}: FAILED: {res.error}', file=sys.stderr)
        return 1
    from dsdm_driver.bag.analysis import from_json, shift_table
    print(shift_table(from_json(res.summary)))
    print(f'bag: {res.bag}\nreport: {os.path.join(res.out_dir, "report")}  '
          f'({res.wall_time:.1f} s wall)')
    return 0


if __name__ == '__main__':
    sys.exit(main())
