"""The 3-joint robot soaked in real time with random valid commands (a benchmark, not a test)

    python -m bench.soak [--minutes 10] [--joints shoulder,elbow,wrist] [--out DIR] [--seed 1]
                         [--robot-file]                                     (from test/)
Issue 13's "Done when": one realtime sim process and one realtime driver process host the
joints (`-p "actuators:=[...]"`; elbow with its own HS ratio, `-p elbow.plant.r1:=30.0` on both,
so that the plant and the driver's model agree; every joint free_motion; the parameter file's
timeouts and rt_priority; with --robot-file also the rates and CPUs of config/dsdm_robot.yaml),
and for `--minutes` this process commands every joint with random
valid commands (fixed `--seed`, one random stream per joint):
  - every 20 ms a Command on <joint>/dsdm/command, stamped now, with a torque uniform in +-60 %
    of the motor limit of its mode (driver.m1_torque_limit in HIGH_SPEED, driver.m2_torque_limit
    in HIGH_FORCE, from config/dsdm_prototype.yaml), its sign reversed when the joint's newest
    State shows the output faster than 5 rad/s (HS) or 0.5 rad/s (HF) in that direction: the
    plant never runs away;
  - the mode toggled after a random 2-6 s; before a down-shift the joint is first slowed in
    HIGH_SPEED (a proportional brake, time constant 0.15 s, at most 2 s) below 0.5 rad/s, so
    that the down-shift is not deferred (the driver defers a down-shift while the output turns
    faster than HIGH_FORCE can hold, ~1.1 rad/s; a deferred HS command gives no main torque);
  - the C clock_nanosleep loop of bench.driver runs for the same window: the late (> 1.1 ms)
    and skipped periods this machine's scheduler gives a bare loop.
This process stays cheap: the States are read from polled, keep-last-1 raw subscriptions (the
newest one every 20 ms, decoded with the driver's CDR codec; the steady phases last seconds, so
no shift is missed), /diagnostics likewise (1 Hz); no executor.
Every 10 s (and at the end of the warm-up) the resident memory (VmRSS) and the CPU time of the
sim, the driver and this process are sampled. Warm-up: the first 60 s, or 10 % of a shorter
run. Reported per process: RSS at the end of the warm-up and at the end, the growth in MB
(2^20 bytes; goal <= 2 MB) and its slope after the warm-up, the CPU fraction of a core.
Reported per joint: faults (the driver log's FAULT lines, `]: FAULT ` or `]: <joint>: FAULT `,
by kind; States entering PHASE_FAULT; the diagnostics' `faults` counter; all since start-up).
A latched fault is cleared through ~/<joint>/clear_fault 1 s after it showed (like
bench.session), so that the soak goes on measuring; each one counts. Then the lost periods
(State.overruns at the end minus at the start of the window) against the C loop's skipped
periods, the mean rate (the driver's `cycles` over its diagnostics stamps), the completed
shifts (State.phase into HIGH_FORCE from HIGH_SPEED, and back, not through a fault; beside them
the driver's down/up-shift counters, which also count the up-shift out of a cleared fault),
deferred shifts, sync timeouts, contact-triggered down-shifts. For the one control loop of all
joints: its late fraction (> 1.1 ms) and longest period, from the first joint's diagnostics
(the driver takes the loop's period window once per status, so the other joints' statuses
cover only the few cycles between two statuses; listed too).
Prints the figures (`key value`, like bench.session) and writes DIR/soak.json (default
runs/bench_soak; node logs in DIR/logs).
The sim's per-joint summary (feedback sent, efforts taken, inputs its plant saturated, drive
watchdog trips) is added to each joint's figures.
Exit status 0 when no joint faulted, the sim's watchdog never tripped, and every joint lost at
most max(2 * C, C + 10) periods, C = the C loop's skipped periods in the same window (the
host's stalls cost both; the margin covers the driver's own few); else 1, with the reasons; 2
for a bad argument. The RSS goal is reported (rss_goal_met), not part of the exit status.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import random
import re
import subprocess
import sys
import tempfile
import time

from tools import processes as P
from tools.processes import cpu_seconds as _cpu_s
from tools.processes import executable as _exe

from .driver import _compile_baseline
from .session import _num

__all__ = ['run_soak', 'main', 'allowed_lost_periods']

COMMAND_PERIOD_S = 0.02          # each joint's command rate (50 Hz)
POLL_PERIOD_S = 0.02             # the States' and /diagnostics' poll (with the commands)
CLEAR_AFTER_S = 1.0              # a latched fault is cleared this long after it showed
SAMPLE_PERIOD_S = 10.0           # RSS / CPU samples
TORQUE_FRACTION = 0.6            # |tau_d| <= 60 % of the mode's motor limit
SPEED_CAP = {1: 5.0, 2: 0.5}     # [rad/s] |w_o| above which the torque opposes the motion
SLOW_BELOW = 0.5                 # [rad/s] a down-shift is commanded once |w_o| is below this
SLOW_TAU_S = 0.15                # [s] time constant of the brake before a down-shift
SLOW_MAX_S = 2.0                 # [s] ... given up after this (the down-shift then defers)
TOGGLE_S = (2.0, 6.0)            # [s] time in a mode, uniform
JOINT_OVERRIDES = {'elbow': {'plant.r1': 30.0}}   # on both processes (plant and model agree)
RSS_GOAL_MB = 2.0
_FAULT_LINE = re.compile(r'\]: (?:([A-Za-z0-9_]+): )?FAULT ([A-Z0-9_]*)')
_WARN_LINE = re.compile(r'\[(WARN|ERROR|FATAL)\]')


def allowed_lost_periods(c_skipped: int) -> int:
    """The goal for a joint's lost periods: max(2 * C, C + 10) (module doc)."""
    return max(2 * c_skipped, c_skipped + 10)


def _rss_kb(pid: int) -> float:
    """VmRSS [kB] of a process (NaN when gone)."""
    try:
        with open(f'/proc/{pid}/status') as f:
            for line in f:
                if line.startswith('VmRSS:'):
                    return float(line.split()[1])
    except OSError:
        pass
    return math.nan


def _cpu(pid: int) -> float:
    try:
        return _cpu_s(pid)
    except (OSError, IndexError, ValueError):
        return math.nan


def _log_faults(path: str, joints, by_kind: bool = False) -> dict:
    """FAULT lines of the driver log per joint ('' = an unprefixed one); by_kind: per joint
    {FAULT name: lines}."""
    out = {j: ({} if by_kind else 0) for j in joints}
    try:
        with open(path, errors='replace') as f:
            for line in f:
                m = _FAULT_LINE.search(line)
                if m:
                    key = m.group(1) or ''
                    if by_kind:
                        kinds = out.setdefault(key, {})
                        kinds[m.group(2)] = kinds.get(m.group(2), 0) + 1
                    else:
                        out[key] = out.get(key, 0) + 1
    except OSError:
        pass
    return out


def _sim_summary(path: str) -> dict:
    """The sim's per-joint summary at exit: {joint: {sent_feedback, efforts, watchdog_trips,
    saturated, ...}} from its `[sim:<joint>] key=value ...` and `<joint>: efforts N, ...,
    saturated N, ...` lines (empty when it printed none)."""
    out = {}
    try:
        text = open(path, errors='replace').read()
    except OSError:
        return out
    for m in re.finditer(r'^\[sim:([A-Za-z0-9_]+)\] (.*)$', text, re.M):
        out.setdefault(m.group(1), {}).update(
            {k: int(v) for k, v in re.findall(r'(\w+)=(\d+)', m.group(2))})
    for m in re.finditer(r'\]\s+([A-Za-z0-9_]+): efforts \d+.*?saturated (\d+)', text):
        if m.group(1) in out:
            out[m.group(1)]['saturated'] = int(m.group(2))
    return out


def _log_warnings(path: str, limit: int = 8) -> dict:
    """WARN / ERROR lines of a node log: their count and the first few distinct texts."""
    n, seen = 0, []
    try:
        with open(path, errors='replace') as f:
            for line in f:
                if _WARN_LINE.search(line):
                    n += 1
                    text = re.sub(r'\[\d+\.\d+\]', '', line.strip())
                    text = re.sub(r'[-+]?\d+(\.\d+)?', '#', text)[:160]
                    if text not in seen and len(seen) < limit:
                        seen.append(text)
    except OSError:
        pass
    return {'lines': n, 'kinds': seen}


class _Joint:
    """One joint's commander (its own random stream) and what its States showed."""

    def __init__(self, name: str, seed: int, limits: dict, inertia_hs: float, r1: float):
        from dsdm_msgs.msg import Command
        self.name = name
        self.rnd = random.Random(f'{seed}:{name}')
        self.limits = limits                 # mode -> motor torque limit [N*m]
        self.brake_gain = inertia_hs / (r1 * SLOW_TAU_S)   # [N*m per rad/s] at M1
        self.cmd = Command()
        self.cmd.expected_impulse = math.nan
        self.mode = 1
        self.next_toggle = math.nan
        self.slowing_since = math.nan
        self.slow_downs, self.slow_given_up = 0, 0
        self.sent = 0
        # from the States
        self.w = math.nan                     # newest output_velocity
        self.phase = None
        self.last_steady = None               # PHASE_HIGH_SPEED / PHASE_HIGH_FORCE
        self.downshifts = self.upshifts = 0   # phase into HF from HS, into HS from HF (not
        #                                       through DISABLED / FAULT)
        self.fault_entries = 0                # States entering PHASE_FAULT, since start
        self.fault_texts = []
        self.fault_since = math.nan           # monotonic time the current fault showed
        self.clearing = None                  # the pending ~/<joint>/clear_fault call
        self.clears = 0
        self.first = self.last = None         # decoded State values (dict) of the window
        self.states_seen = 0

    def command(self, rel_t: float, pub) -> None:
        from dsdm_driver.conversions import set_stamp_ns
        w = self.w if self.w == self.w else 0.0
        if self.next_toggle != self.next_toggle:
            self.next_toggle = rel_t + self.rnd.uniform(*TOGGLE_S)
        mode, torque = self.mode, None
        if rel_t >= self.next_toggle:
            if self.mode == 1:                # HS -> HF: slow down first
                if self.slowing_since != self.slowing_since:
                    self.slowing_since = rel_t
                    self.slow_downs += 1
                if abs(w) < SLOW_BELOW or rel_t - self.slowing_since > SLOW_MAX_S:
                    if abs(w) >= SLOW_BELOW:
                        self.slow_given_up += 1
                    self.mode = mode = 2
                    self.slowing_since = math.nan
                    self.next_toggle = rel_t + self.rnd.uniform(*TOGGLE_S)
                else:
                    lim = TORQUE_FRACTION * self.limits[1]
                    torque = max(-lim, min(lim, -self.brake_gain * w))
            else:
                self.mode = mode = 1
                self.next_toggle = rel_t + self.rnd.uniform(*TOGGLE_S)
        if torque is None:
            torque = self.rnd.uniform(-TORQUE_FRACTION, TORQUE_FRACTION) * self.limits[mode]
            if abs(w) > SPEED_CAP[mode] and torque * w > 0.0:
                torque = -torque
        self.cmd.mode = mode
        self.cmd.torque = torque
        set_stamp_ns(self.cmd.header.stamp, time.time_ns())
        pub.publish(self.cmd)
        self.sent += 1

    def lost(self) -> int:
        """Periods the driver lost in the window so far (State.overruns)."""
        return (self.last['overruns'] - self.first['overruns']) if self.first else 0

    def on_state(self, v: dict, in_window: bool, rel_t: float = math.nan) -> None:
        from dsdm_driver import constants as K
        self.states_seen += 1
        self.w = v['output_velocity']
        ph = v['phase']
        if ph == K.PHASE_FAULT and self.phase != K.PHASE_FAULT:
            self.fault_entries += 1
            self.fault_since = time.monotonic()
            if len(self.fault_texts) < 10:
                self.fault_texts.append((round(rel_t, 2), v.get('fault', '')))
        elif ph != K.PHASE_FAULT:
            self.fault_since = math.nan
        if ph in K.FAILSAFE_PHASES:           # a recovery after it is no shift
            self.last_steady = None
        elif ph == K.PHASE_HIGH_FORCE:
            if self.last_steady == K.PHASE_HIGH_SPEED and in_window:
                self.downshifts += 1
            self.last_steady = ph
        elif ph == K.PHASE_HIGH_SPEED:
            if self.last_steady == K.PHASE_HIGH_FORCE and in_window:
                self.upshifts += 1
            self.last_steady = ph
        self.phase = ph
        if in_window:
            if self.first is None:
                self.first = v
            self.last = v


class _DiagWindow:
    """One joint's /diagnostics over the window, kept in constant memory: the first and the
    newest values, the late fraction weighted by the cycles of each report, the longest
    period."""

    def __init__(self):
        self.seen = False
        self.first = self.last = None            # (driver stamp [s], values) in the window
        self.late_n = self.late_w = 0.0
        self.period_max = math.nan
        self._cycles = math.nan

    def add(self, t: float, kv: dict, in_window: bool) -> None:
        self.seen = True
        c = _num(kv, 'cycles')
        if in_window:
            if self.first is None:
                self.first = (t, kv)
            else:
                lf = _num(kv, 'late_fraction')
                if math.isfinite(c) and math.isfinite(self._cycles) and math.isfinite(lf):
                    self.late_n += lf * (c - self._cycles)
                    self.late_w += c - self._cycles
                pm = _num(kv, 'period_max')
                if math.isfinite(pm) and not pm <= self.period_max:
                    self.period_max = pm
            self.last = (t, kv)
        self._cycles = c


class _Soak:
    """The commanders and the polled readers, in one node of this process (no executor)."""

    def __init__(self, ns: str, joints: list, seed: int, limits: dict, inertia: dict,
                 r1: dict):
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
        from dsdm_driver.cdr import STATE
        from dsdm_driver.qos import COMMAND_QOS
        from dsdm_driver.ros_io import PolledCallbackGroup
        from dsdm_msgs.msg import Command, State
        self.node = rclpy.create_node('bench_soak', namespace=ns)
        self.ns = ns
        self.codec = STATE
        self.fields = STATE.fields
        group = PolledCallbackGroup()
        newest = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                            reliability=ReliabilityPolicy.RELIABLE,
                            durability=DurabilityPolicy.VOLATILE)
        self.joints = [_Joint(j, seed, limits, inertia[j], r1[j]) for j in joints]
        self.pubs = [self.node.create_publisher(Command, f'{j}/dsdm/command', COMMAND_QOS)
                     for j in joints]
        self.subs = [self.node.create_subscription(State, f'{j}/dsdm/state', lambda m: None,
                                                   newest, callback_group=group, raw=True)
                     for j in joints]
        self.DiagnosticArray = DiagnosticArray
        self.diag_sub = self.node.create_subscription(DiagnosticArray, '/diagnostics',
                                                      lambda m: None, 50,
                                                      callback_group=group, raw=True)
        from std_srvs.srv import Trigger
        # a fault is cleared (like an operator would, bench.session), so that the soak goes on
        # measuring; every one is counted
        self.clients = [self.node.create_client(Trigger, f'dsdm_driver/{j}/clear_fault')
                        for j in joints]
        self._trigger = Trigger.Request()
        self.diag = {j: _DiagWindow() for j in joints}
        self.in_window = False
        self.t0 = math.nan                       # monotonic start of the window

    def poll(self) -> None:
        from rclpy.serialization import deserialize_message
        from dsdm_driver.ros_io import take_latest
        for jt, sub in zip(self.joints, self.subs):
            got, _n = take_latest(sub)
            if got is None:
                continue
            dec = self.codec.unpack(got[0])
            if dec is None:
                continue
            v = dict(zip(self.fields, dec[1]))
            v['fault'] = dec[2] or ''
            jt.on_state(v, self.in_window, time.monotonic() - self.t0)
        while True:
            got = self.diag_sub.handle.take_message(self.diag_sub.msg_type, True)
            if got is None:
                break
            arr = deserialize_message(got[0], self.DiagnosticArray)
            t = arr.header.stamp.sec + arr.header.stamp.nanosec * 1e-9
            for st in arr.status:
                hw = st.hardware_id
                if not hw.startswith(self.ns + '/'):
                    continue
                j = hw[len(self.ns) + 1:]
                if j in self.diag:
                    self.diag[j].add(t, {k.key: k.value for k in st.values}, self.in_window)
        self._clear_faults()

    def _clear_faults(self) -> None:
        import rclpy
        pending = False
        now = time.monotonic()
        for jt, cli in zip(self.joints, self.clients):
            if jt.clearing is not None and jt.clearing.done():
                jt.clearing = None
            if jt.clearing is None and now - jt.fault_since >= CLEAR_AFTER_S and \
                    cli.service_is_ready():
                jt.clearing = cli.call_async(self._trigger)
                jt.clears += 1
                jt.fault_since = now             # again in a while if it stays latched
            pending = pending or jt.clearing is not None
        if pending:                              # only the service answers are waited on
            rclpy.spin_once(self.node, timeout_sec=0.0)

    def command(self, rel_t: float) -> None:
        for jt, pub in zip(self.joints, self.pubs):
            jt.command(rel_t, pub)

    def up(self) -> bool:
        """Every joint's State flows with the torque enabled, and its diagnostics too."""
        from dsdm_driver import constants as K
        return all(j.phase in (K.PHASE_HIGH_SPEED, K.PHASE_HIGH_FORCE) and
                   self.diag[j.name].seen for j in self.joints)

    def close(self) -> None:
        self.node.destroy_node()


def _growth(samples, proc: str, warm: float) -> dict:
    """RSS at the end of the warm-up and at the end, growth [MB] and slope [MB/min] after it."""
    pts = [(t, s[proc]) for t, s in samples if proc in s and math.isfinite(s[proc])]
    if not pts:
        return {'rss_warm_mb': math.nan, 'rss_end_mb': math.nan, 'growth_mb': math.nan,
                'slope_mb_per_min': math.nan, 'rss_start_mb': math.nan, 'rss_max_mb': math.nan}
    after = [p for p in pts if p[0] >= warm - 1e-6] or pts[-1:]
    t_w, r_w = after[0]
    r_end = pts[-1][1]
    slope = math.nan
    if len(after) >= 3:
        mt = sum(t for t, _ in after) / len(after)
        mr = sum(r for _, r in after) / len(after)
        den = sum((t - mt) ** 2 for t, _ in after)
        if den > 0:
            slope = sum((t - mt) * (r - mr) for t, r in after) / den * 60.0 / 1024.0
    return {'rss_start_mb': pts[0][1] / 1024.0, 'rss_warm_mb': r_w / 1024.0,
            'rss_end_mb': r_end / 1024.0, 'rss_max_mb': max(r for _, r in pts) / 1024.0,
            'growth_mb': (r_end - r_w) / 1024.0, 'slope_mb_per_min': slope,
            'warm_sample_s': t_w}


def _joint_figures(jt: _Joint, dw: _DiagWindow, log_faults: int) -> dict:
    """One joint's figures over the window, from its States and its diagnostics."""
    first = dw.first[1] if dw.first else {}
    last = dw.last[1] if dw.last else {}
    dt = dw.last[0] - dw.first[0] if dw.first and dw.last else math.nan
    cycles = _num(last, 'cycles') - _num(first, 'cycles')

    def d(key):
        return _num(last, key, 0.0) - _num(first, key, 0.0)
    f, la = jt.first or {}, jt.last or {}
    lost = jt.lost() if jt.first else math.nan
    return {
        'faults_logged': log_faults,
        'fault_phases': jt.fault_entries,
        'fault_texts': jt.fault_texts,
        'diag_faults': _num(last, 'faults', 0.0),        # since the driver started
        'faults_cleared': jt.clears,
        'diag_fault_now': last.get('fault', ''),
        'lost_periods': lost,
        'diag_overruns': d('overruns'),
        'mean_rate_hz': cycles / dt if dt > 0 else math.nan,
        'downshifts': jt.downshifts, 'upshifts': jt.upshifts,
        'diag_downshifts': d('downshift_count'), 'diag_upshifts': d('upshift_count'),
        'state_shift_count': (la.get('shift_count', 0) - f.get('shift_count', 0))
        if jt.first else math.nan,
        'deferred_shifts': d('deferred_shifts'), 'sync_timeouts': d('sync_timeouts'),
        'aborted_shifts': d('aborted_shifts'), 'auto_downshifts': d('auto_downshifts'),
        'contacts_detected': d('contacts_detected'),
        'resyncs': d('resyncs'),
        'mean_shift_ms': 1e3 * _num(last, 'mean_shift_duration'),
        'shift_max_ms': 1e3 * _num(last, 'shift_duration_max'),
        'rejected_commands': d('rejected_commands'), 'clamped_commands': d('clamped_commands'),
        'superseded_commands': d('superseded_commands'),
        'lost_samples': d('lost_samples'), 'rejected_feedback': d('rejected_feedback'),
        'nullspace_saturations': d('nullspace_saturations'),
        'commands_sent': jt.sent, 'slow_downs': jt.slow_downs,
        'slow_downs_given_up': jt.slow_given_up, 'states_polled': jt.states_seen,
    }


def run_soak(minutes: float = 10.0, joints=('shoulder', 'elbow', 'wrist'),
             out: str | None = None, seed: int = 1, verbose: bool = True,
             params=()) -> dict:
    """Run the soak (module doc); the figures as a dict (its 'ok' and 'why' the verdict).
    params: KEY:=VALUE more for the nodes (robot.node_params: driver.* the driver's, sim.*
    the sim's), e.g. robot.robot_file_params(), the shipped robot file's rates and CPUs."""
    from .robot import node_params
    import rclpy
    from dsdm_driver import params as PRM
    from dsdm_driver.model import DsdmModel
    seconds = 60.0 * minutes
    warm = min(60.0, 0.1 * seconds)
    out = out or tempfile.mkdtemp(prefix='dsdm_soak_')
    logs = os.path.join(out, 'logs')
    os.makedirs(logs, exist_ok=True)
    say = (lambda text: print(f'[soak] {text}', flush=True)) if verbose else (lambda t: None)
    plant, drvp = PRM.load_defaults()
    limits = {1: drvp.m1_torque_limit, 2: drvp.m2_torque_limit}
    r1, inertia, per_joint = {}, {}, []
    for j in joints:
        over = JOINT_OVERRIDES.get(j, {})
        pj = plant.replace(**{k.split('.', 1)[1]: v for k, v in over.items()
                              if k.startswith('plant.')})
        r1[j], inertia[j] = pj.r1, DsdmModel(pj).output_inertia_hs()
        for k, v in over.items():
            per_joint += ['-p', f'{j}.{k}:={v}']
    ns = f'/soak_{os.getpid()}'
    ros = ['--ros-args', '-r', f'__ns:={ns}', '-p', f'actuators:=[{", ".join(joints)}]',
           *per_joint]
    own_init = not rclpy.ok()
    if own_init:
        rclpy.init()
    procs, soak, base = [], None, None
    samples = []                 # (t [s] in the window, {process: RSS kB})
    cpu = {}                     # process -> (cpu at t0, cpu at the end)
    try:
        base_exe = _compile_baseline(out)
        sim = P.start([_exe('dsdm_sim_node', 'node'), *ros, '-p', 'sim.pacing:=realtime',
                       '-p', 'sim.scenario:=free_motion', *node_params(params, 'sim')],
                      os.path.join(logs, 'sim.log'))
        procs.append(sim)
        # free motion: no contact to detect; the random torque reversals still fire the
        # detector now and then (contacts_detected is reported: README, automatic down-shift)
        drv = P.start([_exe('dsdm_driver', 'node'), *ros, '-p', 'driver.pacing:=realtime',
                       '-p', 'driver.auto_downshift_on_contact:=false',
                       *node_params(params, 'driver')], os.path.join(logs, 'driver.log'))
        procs.append(drv)
        soak = _Soak(ns, list(joints), seed, limits, inertia, r1)
        t_up = time.monotonic()
        deadline = t_up + 60.0
        last_cmd = -1.0
        while not soak.up():
            if time.monotonic() > deadline or sim.poll() is not None or drv.poll() is not None:
                raise RuntimeError(f'the robot did not come up (logs in {logs})')
            soak.poll()
            if time.monotonic() - last_cmd >= COMMAND_PERIOD_S:   # idle commands meanwhile
                last_cmd = time.monotonic()
                for jt, pub in zip(soak.joints, soak.pubs):
                    jt.cmd.mode, jt.cmd.torque = 1, 0.0
                    pub.publish(jt.cmd)
            time.sleep(POLL_PERIOD_S)
        say(f'robot up in {ns} in {time.monotonic() - t_up:.1f} s: {", ".join(joints)} '
            f'(one sim, one driver, realtime); {minutes:g} min, warm-up {warm:g} s, seed {seed}')
        pids = {'driver': drv.pid, 'sim': sim.pid, 'soak': os.getpid()}
        base = subprocess.Popen([base_exe, '1000', str(seconds)], stdout=subprocess.PIPE,
                                text=True)
        t0 = soak.t0 = time.monotonic()
        pids['c_loop'] = base.pid
        cpu = {k: [_cpu(p), math.nan] for k, p in pids.items()}
        soak.in_window = True
        samples.append((0.0, {k: _rss_kb(p) for k, p in pids.items() if k != 'c_loop'}))
        sample_at = sorted({warm, *[SAMPLE_PERIOD_S * i for i in
                                    range(1, int(seconds / SAMPLE_PERIOD_S) + 1)]})
        sample_at = [s for s in sample_at if s < seconds - 0.5]
        next_cmd = t0
        next_report = 60.0
        while (now := time.monotonic()) - t0 < seconds:
            rel = now - t0
            soak.poll()
            if now >= next_cmd:
                soak.command(rel)
                next_cmd += COMMAND_PERIOD_S
                if next_cmd < now:               # this process stalled: no burst
                    next_cmd = now + COMMAND_PERIOD_S
            if sample_at and rel >= sample_at[0]:
                sample_at.pop(0)
                samples.append((rel, {k: _rss_kb(p) for k, p in pids.items() if k != 'c_loop'}))
            if rel >= next_report:
                next_report += 60.0
                rss = samples[-1][1]
                say(f't={rel:4.0f} s: ' + '; '.join(
                    f'{j.name} shifts {j.downshifts}/{j.upshifts}, faults {j.fault_entries}, '
                    f'lost {j.lost()}' for j in soak.joints) +
                    f'; RSS driver / sim {rss["driver"] / 1024:.1f} / {rss["sim"] / 1024:.1f} MB')
            if sim.poll() is not None or drv.poll() is not None:
                raise RuntimeError(f'a node exited during the soak (sim {sim.returncode}, '
                                   f'driver {drv.returncode}; logs in {logs})')
            time.sleep(max(0.0, min(next_cmd, now + POLL_PERIOD_S) - time.monotonic()))
        rel = time.monotonic() - t0
        samples.append((rel, {k: _rss_kb(p) for k, p in pids.items() if k != 'c_loop'}))
        for k, p in pids.items():
            cpu[k][1] = _cpu(p)          # the C loop: a zombie until waited for, still readable
        window = rel
        base_out, _ = base.communicate(timeout=60.0)
        soak.in_window = False
        # the log's faults before anything stops
        log_faults = _log_faults(os.path.join(logs, 'driver.log'), joints)
        log_kinds = _log_faults(os.path.join(logs, 'driver.log'), joints, by_kind=True)
        baseline = json.loads(base_out)
        jfig = {jt.name: _joint_figures(jt, soak.diag[jt.name], log_faults.get(jt.name, 0))
                for jt in soak.joints}
        for j, f in jfig.items():
            f['faults_logged_by_kind'] = log_kinds.get(j, {})
        # the loop's period figures: one loop for every joint, and only the first joint's
        # status covers the whole second (the driver takes the loop's period window once per
        # status: the later joints' late_fraction / period_* cover the few cycles in between)
        dw = soak.diag[joints[0]]
        last0 = dw.last[1] if dw.last else {}
        loop_fig = {
            'late_pct': 100.0 * dw.late_n / dw.late_w if dw.late_w > 0 else math.nan,
            'period_max_ms': 1e3 * dw.period_max,
            'late_pct_in_the_other_joints_status': {
                j: 100.0 * soak.diag[j].late_n / soak.diag[j].late_w
                if soak.diag[j].late_w > 0 else math.nan for j in joints[1:]},
            'scheduling': last0.get('scheduling', '?'),
        }
    finally:
        if soak is not None:
            soak.close()
        for p in reversed(procs):        # the driver first: the sim's silence faults nothing
            P.reap(p, 10.0)
        if base is not None and base.poll() is None:
            base.kill()
            base.wait(5.0)
        if own_init:
            rclpy.try_shutdown()
    after_stop = _log_faults(os.path.join(logs, 'driver.log'), joints)
    from dsdm_sim_node.experiment import sim_watchdog_trips
    sim_joints = _sim_summary(os.path.join(logs, 'sim.log'))
    for j, f in jfig.items():
        f['sim'] = sim_joints.get(j, {})     # over the sim's whole run, start-up included
    trips = (sum(v.get('watchdog_trips', 0) for v in sim_joints.values()) if sim_joints
             else sim_watchdog_trips(os.path.join(logs, 'sim.log')))
    c_skipped = int(baseline['skipped'])
    allowed = allowed_lost_periods(c_skipped)
    procs_fig = {}
    for k in ('driver', 'sim', 'soak'):
        procs_fig[k] = _growth(samples, k, warm)
    for k in ('driver', 'sim', 'soak', 'c_loop'):
        c0, c1 = cpu.get(k, (math.nan, math.nan))
        procs_fig.setdefault(k, {})['cpu_fraction'] = (c1 - c0) / window
    why = []
    for j, f in jfig.items():
        if f['faults_logged'] or f['fault_phases'] or f['diag_faults']:
            why.append(f'{j}: fault ({f["faults_logged"]} logged, {f["fault_phases"]} in its '
                       f'States, {f["diag_faults"]:g} counted): {f["fault_texts"][:2]}')
        if not f['lost_periods'] <= allowed:
            why.append(f'{j}: lost {f["lost_periods"]} periods, more than {allowed} '
                       f'(C loop skipped {c_skipped}: max(2 C, C + 10))')
    if trips:
        why.append(f'the sim\'s drive watchdog tripped {trips} times (no effort for '
                   'sim.effort_timeout)')
    extra = {k: v for k, v in log_faults.items() if k not in jfig and v}
    if extra:
        why.append(f'FAULT lines of no joint of this soak in the driver log: {extra}')
    res = {
        'minutes': minutes, 'window_s': window, 'warm_up_s': warm, 'seed': seed,
        'joints': list(joints), 'joint_overrides': {j: JOINT_OVERRIDES[j] for j in joints
                                                    if j in JOINT_OVERRIDES},
        'torque_limits': {'high_speed': limits[1], 'high_force': limits[2]},
        'c_loop': {'periods': baseline['periods'], 'late': baseline['late'],
                   'late_pct': 100.0 * baseline['late'] / max(1, baseline['periods']),
                   'skipped': c_skipped, 'mean_rate_hz': baseline['rate_hz'],
                   'period_max_ms': baseline['max_ns'] * 1e-6},
        'allowed_lost_periods': allowed,
        'driver_loop': loop_fig,
        'per_joint': jfig,
        'per_process': procs_fig,
        'rss_goal_mb': RSS_GOAL_MB,
        'rss_goal_met': all(procs_fig[k]['growth_mb'] <= RSS_GOAL_MB for k in ('driver', 'sim')),
        'rss_samples': [(round(t, 1), s) for t, s in samples],
        'driver_fault_lines_after_stop': after_stop,
        'sim_watchdog_trips': trips,
        'driver_log_warnings': _log_warnings(os.path.join(logs, 'driver.log')),
        'sim_log_warnings': _log_warnings(os.path.join(logs, 'sim.log')),
        'load_avg_at_end': os.getloadavg(),
        'out': out,
    }
    res['ok'] = not why
    res['why'] = why
    return res


def _flat(d: dict, prefix: str = ''):
    for k, v in d.items():
        if k == 'rss_samples':
            continue
        if isinstance(v, dict) and k not in ('torque_limits', 'joint_overrides'):
            yield from _flat(v, f'{prefix}{k}.')
        else:
            yield f'{prefix}{k}', v


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog='python -m bench.soak',
                                 description=__doc__.split('\n\n')[0])
    ap.add_argument('--minutes', type=float, default=10.0, help='soak length (default 10)')
    ap.add_argument('--joints', default='shoulder,elbow,wrist',
                    help='the actuators, comma-separated (default shoulder,elbow,wrist)')
    ap.add_argument('--out', default=os.path.join('runs', 'bench_soak'),
                    help='logs and soak.json (default runs/bench_soak)')
    ap.add_argument('--seed', type=int, default=1, help='the commands\' seed (default 1)')
    ap.add_argument('--robot-file', action='store_true',
                    help='the rates and CPUs config/dsdm_robot.yaml gives a robot (dsdm/state '
                         'at 100 Hz, no sim truth, the driver on CPU 1, the sim on CPU 0) '
                         'instead of the single actuator\'s defaults')
    args = ap.parse_args(argv)
    if os.environ.get('ROS_AUTOMATIC_DISCOVERY_RANGE') != 'LOCALHOST':
        print('bench.soak: set ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST (source .setup/env.sh)',
              file=sys.stderr)
        return 2
    joints = [j.strip() for j in args.joints.split(',') if j.strip()]
    if args.minutes <= 0 or not joints or len(set(joints)) != len(joints) or \
            not all(re.fullmatch(r'[A-Za-z][A-Za-z0-9_]*', j) for j in joints):
        print('bench.soak: --minutes must be > 0, --joints distinct names '
              '([A-Za-z][A-Za-z0-9_]*)', file=sys.stderr)
        return 2
    os.makedirs(args.out, exist_ok=True)
    try:
        from .robot import robot_file_params
        params = robot_file_params() if args.robot_file else []
        r = run_soak(args.minutes, joints, os.path.abspath(args.out), args.seed, params=params)
        r['params'] = params
    except RuntimeError as e:
        print(f'bench.soak: FAILED: {e}', file=sys.stderr)
        return 1
    with open(os.path.join(args.out, 'soak.json'), 'w') as f:
        json.dump(r, f, indent=2, default=lambda x: None)
    for k, v in _flat(r):
        if k == 'why':
            continue
        print(f'{k:44s} {v:.4g}' if isinstance(v, float) else f'{k:44s} {v}')
    for text in r['why']:
        print(f'NOT OK: {text}')
    print(f'soak {"OK" if r["ok"] else "NOT OK"}: results in '
          f'{os.path.join(args.out, "soak.json")}')
    return 0 if r['ok'] else 1


if __name__ == '__main__':
    sys.exit(main())
