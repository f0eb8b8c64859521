"""Feedback watchdog in real time: how fast the driver reacts when its drive bridge dies.

    python -m bench.watchdog [--kills 10] [--feedback-timeout S]     (from test/)

A realtime driver runs against the realtime sim (the stand-in for a drive bridge). The sim is
SIGKILLed `--kills` times; each time this measures, from the message stamps (all wall clock on
this machine):

  reaction   first fail-safe effort (enable false, zero torque, brake) - the last feedback
             sample the driver used (the one its last enabled effort answers, by
             feedback_sequence); the goal is feedback_timeout + 5 ms
  unseen     samples the sim sent after that one but the driver never got (a DDS stall on the
             driver's side when the sim died); reaction + unseen = from the sim's last sample
  silence    the driver's own figure: how long its watchdog had seen no feedback when it
             faulted (State.fault "no feedback for X ms")
  stall      the longest gap between two consecutive driver states around the kill (a stalled
             control loop would show here, not as a late reaction of the watchdog)
  recovery   a new sim started: its first feedback seen, then ~/clear_fault (attempts needed;
             1 = accepted at once)
  spurious   faults in the second before a kill, or a fail-safe sent before the kill itself
             (a stall of the host longer than feedback_timeout: such runs are not measured,
             only counted)

The baseline is the same figure's floor, feedback_timeout itself. Prints one line per kill and a
summary; `run_watchdog()` returns the figures as a dict (`make bench` calls it).
"""
from __future__ import annotations

import argparse
import json
import os
import re
import statistics
import subprocess
import sys
import threading
import time

from tools import processes as P
from tools.processes import executable as _exe


def _stamp(msg) -> float:
    return msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec


class _Probe:
    """Feedback, effort and state of one namespace, stamped. 3,000 messages/s: taken from a
    wait set without an executor (ros_io, as the driver and the recorder do), since an rclpy
    executor callback costs ~370 us (DESIGN.md) and a probe that lags behind its three 1 kHz
    topics would see stale states (an old FAULT) and miss the kill. An executor serves only
    the ~/clear_fault client."""

    def __init__(self, ns: str):
        import rclpy
        from rclpy.executors import SingleThreadedExecutor

        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
        from dsdm_driver import ros_io
        from dsdm_msgs.msg import ActuatorEffort, ActuatorFeedback, State
        from std_srvs.srv import Trigger
        self._own = not rclpy.ok()
        if self._own:
            rclpy.init()
        self.node = rclpy.create_node('bench_watchdog', namespace=ns)
        self.lock = threading.Lock()
        self.fb, self.eff, self.state = [], [], []
        # deep: a probe that falls behind must not drop the samples it measures
        deep = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=5000,
                          reliability=ReliabilityPolicy.RELIABLE,
                          durability=DurabilityPolicy.VOLATILE)
        polled = ros_io.PolledCallbackGroup()
        self._subs = [
            (self.node.create_subscription(ActuatorFeedback, 'dsdm/hw/feedback', lambda m: None,
                                           deep, callback_group=polled),
             self.fb, lambda m: (_stamp(m), m.sequence)),
            (self.node.create_subscription(ActuatorEffort, 'dsdm/hw/effort', lambda m: None,
                                           deep, callback_group=polled),
             self.eff, lambda m: (_stamp(m), m.torque_enabled, m.brake_requested, m.m1_torque,
                                  m.m2_torque, m.feedback_sequence)),
            (self.node.create_subscription(State, 'dsdm/state', lambda m: None, deep,
                                           callback_group=polled),
             self.state, lambda m: (_stamp(m), m.phase, m.fault))]
        self._waiter = ros_io.Waiter(self.node.context, [s for s, _, _ in self._subs])
        self.clear = self.node.create_client(Trigger, 'dsdm_driver/clear_fault')
        self._trigger = Trigger
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.node)
        self._run = True
        self._threads = [threading.Thread(target=f, daemon=True) for f in (self._spin, self._take)]
        for t in self._threads:
            t.start()

    def _spin(self):
        while self._run:
            self.executor.spin_once(timeout_sec=0.05)

    def _take(self):
        from dsdm_driver import ros_io
        got = []
        while self._run:
            self._waiter.wait(50_000_000)
            for sub, out, row in self._subs:
                got.clear()
                ros_io.take_all(sub, got)
                if got:
                    with self.lock:
                        out.extend(row(m) for m, _ in got)

    def snapshot(self):
        with self.lock:
            return list(self.fb), list(self.eff), list(self.state)

    def clear_fault(self, timeout: float = 10.0):
        if not self.clear.wait_for_service(timeout_sec=timeout):
            return False, 'no ~/clear_fault service'
        fut = self.clear.call_async(self._trigger.Request())
        end = time.monotonic() + timeout
        while not fut.done() and time.monotonic() < end:
            time.sleep(0.005)
        if not fut.done():
            return False, 'no answer'
        return fut.result().success, fut.result().message

    def close(self):
        import rclpy
        self._run = False
        for t in self._threads:
            t.join(2.0)
        self.executor.remove_node(self.node)
        self.node.destroy_node()
        if self._own:
            rclpy.try_shutdown()


def _wait(pred, timeout, poll=0.005):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(poll)
    return False


def _faults_logged(log: str) -> int:
    """FAULT lines the driver has logged so far (the truth on spurious faults; a probe's
    view of dsdm/state may lag)."""
    try:
        with open(log, errors='replace') as f:
            return sum(1 for line in f if ']: FAULT ' in line)
    except OSError:
        return 0


def _start(args, log):
    return P.start(args, log, append=True)


def _stop(p):
    if p is not None:
        P.reap(p, 10.0)


PHASE_FAULT = 6
PHASE_DISABLED = 0


def run_watchdog(kills: int = 10, feedback_timeout: float | None = None, logdir: str = '.',
                 verbose: bool = True, rt_priority: int | None = None) -> dict:
    """feedback_timeout: None = the parameter file's default (nothing overridden);
    rt_priority: the driver's and the sim's SCHED_FIFO priority (None: the file's)."""
    from dsdm_driver.params import load_defaults
    defaults = load_defaults()[1]
    timeout_args = []
    if feedback_timeout is None:
        feedback_timeout = defaults.feedback_timeout
    else:
        # the wall-clock timeout may not be shorter (params._cross_check)
        timeout_args = ['-p', f'driver.feedback_timeout:={feedback_timeout}', '-p',
                        f'driver.feedback_wall_timeout:='
                        f'{max(feedback_timeout, defaults.feedback_wall_timeout)}']
    rt = ([] if rt_priority is None else ['-p', f'driver.rt_priority:={rt_priority}'])
    timeout_args += rt
    os.makedirs(logdir, exist_ok=True)
    ns = f'/bench_wd_{os.getpid()}'
    ros = ['--ros-args', '-r', f'__ns:={ns}']
    sim_args = [_exe('dsdm_sim_node', 'node'), *ros, '-p', 'sim.pacing:=realtime',
                '-p', 'sim.effort_timeout:=10.0',
                *([] if rt_priority is None else ['-p', f'sim.rt_priority:={rt_priority}'])]
    drv_log = os.path.join(logdir, 'watchdog_driver.log')
    drv = _start([_exe('dsdm_driver', 'node'), *ros, '-p', 'driver.pacing:=realtime',
                  '-p', 'driver.auto_downshift_on_contact:=false', *timeout_args], drv_log)
    probe = _Probe(ns)
    sim = None
    rows = []
    spurious = 0
    try:
        for i in range(kills):
            n_fb = len(probe.snapshot()[0])
            t_start = time.monotonic()
            sim = _start(sim_args, os.path.join(logdir, 'watchdog_sim.log'))
            if not _wait(lambda: len(probe.snapshot()[0]) > n_fb + 50, 30):
                raise RuntimeError('no feedback from the sim (see watchdog_sim.log)')
            t_feedback = time.monotonic() - t_start
            time.sleep(1.5)              # a new process stalls while it warms up and discovers
            # clear the previous kill's fault (the first time: nothing to clear)
            ok, msg, attempts = False, '', 0
            while time.monotonic() - t_start < 30:
                st = probe.snapshot()[2]
                if st and st[-1][1] not in (PHASE_FAULT, PHASE_DISABLED):
                    ok = True
                    break
                attempts += 1
                ok, msg = probe.clear_fault()
                if ok:
                    break
                time.sleep(0.05)
            if not ok:
                raise RuntimeError(f'the driver did not recover: {msg}')
            n_faults = _faults_logged(drv_log)
            time.sleep(1.0)
            if _faults_logged(drv_log) > n_faults:
                spurious += 1               # a stall > feedback_timeout before the kill
                _stop(sim)
                sim = None
                continue
            n_eff, n_st = len(probe.snapshot()[1]), len(probe.snapshot()[2])
            t_before_kill = time.time()
            P.kill(sim)
            sim.wait(5)
            t_kill = time.time()
            sim = None
            if not _wait(lambda: any(p == PHASE_FAULT for _, p, _ in probe.snapshot()[2][-50:]), 10):
                raise RuntimeError('no FAULT within 10 s of the kill')
            # the probe's topics arrive in their own order (it may lag under real-time
            # threads): wait for the fail-safe effort itself
            def failsafe_effort():
                fb, eff, _ = probe.snapshot()
                return next((e for e in eff[n_eff:] if e[0] > fb[-1][0] and not e[1]), None)
            if not _wait(lambda: failsafe_effort() is not None, 5.0, 0.05):
                raise RuntimeError('FAULT without a fail-safe effort (5 s)')
            fb, eff, st = probe.snapshot()     # the sim is dead: no newer feedback comes
            failsafe = failsafe_effort()
            if failsafe[0] < t_before_kill:
                # the driver faulted before the kill (the sim went silent longer than
                # feedback_timeout just after the check above): not a reaction to the kill
                spurious += 1
                if verbose:
                    print(f'[watchdog] kill {i + 1}/{kills}: not measured, the driver faulted '
                          f'{1e3 * (t_before_kill - failsafe[0]):.0f} ms before it (a stall '
                          'longer than feedback_timeout)', flush=True)
                continue
            # the last sample the driver consumed: the one its last enabled effort answers
            # (ActuatorEffort.feedback_sequence). Its stamp, not the last one the sim sent, is
            # where the watchdog's timeout runs from: a DDS stall on the driver's side (332 ms
            # while a peer joins or leaves, README) can hide the sim's last samples from it.
            answered = next((e[5] for e in reversed(eff[:eff.index(failsafe)]) if e[1]), None)
            stamp_of = {seq: t for t, seq in fb}
            if answered not in stamp_of:
                raise RuntimeError('the last enabled effort answers no feedback the probe saw')
            last_used, last_sent = stamp_of[answered], fb[-1][0]
            fault = next(x[2] for x in st[n_st:] if x[1] == PHASE_FAULT)
            m = re.search(r'no feedback for ([0-9.]+) ms', fault)
            if not m:
                raise RuntimeError(f'unexpected fault after the kill: {fault}')
            ok_effort = failsafe[2] and failsafe[3] == 0.0 and failsafe[4] == 0.0
            around = [s[0] for s in st if t_kill - 0.2 <= s[0] <= failsafe[0] + 0.05]
            stall = max((b - a for a, b in zip(around, around[1:])), default=float('nan'))
            row = {'reaction_s': failsafe[0] - last_used, 'stall_s': stall,
                   'silence_s': float(m.group(1)) * 1e-3,
                   'after_last_sent_s': failsafe[0] - last_sent,
                   'unseen_samples_s': last_sent - last_used,
                   'first_feedback_s': t_feedback, 'clear_attempts': attempts,
                   'failsafe_ok': ok_effort,
                   'kill_after_last_feedback_s': t_kill - last_sent}
            rows.append(row)
            if verbose:
                print(f'[watchdog] kill {i + 1}/{kills}: reaction {1e3 * row["reaction_s"]:.1f} ms'
                      f' (driver: fault after {1e3 * row["silence_s"]:.1f} ms of silence;'
                      f' {1e3 * row["after_last_sent_s"]:.1f} ms after the last sample sent, of'
                      f' which {1e3 * row["unseen_samples_s"]:.1f} ms the driver never got)'
                      f' (kill {1e3 * row["kill_after_last_feedback_s"]:.1f} ms after the last '
                      f'feedback), longest state gap {1e3 * stall:.1f} ms (new sim: feedback after '
                      f'{t_feedback:.2f} s, cleared in {attempts} attempt(s))', flush=True)
    finally:
        _stop(sim)
        probe.close()
        _stop(drv)
    if not rows:
        raise RuntimeError(f'no kill measured ({spurious} spurious faults)')
    reaction = sorted(r['reaction_s'] for r in rows)
    within = sum(1 for x in reaction if x <= feedback_timeout + 0.005)
    return {'kills': len(rows), 'feedback_timeout_s': feedback_timeout,
            'reaction_p50_s': statistics.median(reaction), 'reaction_max_s': reaction[-1],
            'reaction_min_s': reaction[0],
            'within_goal': within,
            'silence_p50_s': statistics.median(r['silence_s'] for r in rows),
            'silence_max_s': max(r['silence_s'] for r in rows), 'stall_max_s': max(r['stall_s'] for r in rows),
            'first_feedback_p50_s': statistics.median(r['first_feedback_s'] for r in rows),
            'clear_attempts_max': max(r['clear_attempts'] for r in rows),
            'failsafe_ok': all(r['failsafe_ok'] for r in rows),
            'spurious_faults_before_kill': spurious, 'rows': rows}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog='python -m bench.watchdog',
                                 description=__doc__.split('\n\n')[0])
    ap.add_argument('--kills', type=int, default=10, help='sim kills to measure (default 10)')
    ap.add_argument('--feedback-timeout', type=float, default=None, metavar='S',
                    help="the driver's driver.feedback_timeout [s] (default: the parameter "
                         "file's)")
    ap.add_argument('--rt-priority', type=int, default=None, metavar='P',
                    help="driver.rt_priority and sim.rt_priority (default: the file's; 0 = "
                         "the normal scheduler)")
    ap.add_argument('--logdir', default='.', help='where the node logs go')
    a = ap.parse_args(argv)
    if a.kills < 1 or (a.feedback_timeout is not None and
                           not 0.002 <= a.feedback_timeout <= 10.0):
        ap.error('--kills >= 1 and 0.002 <= --feedback-timeout <= 10 s')
    try:
        r = run_watchdog(a.kills, a.feedback_timeout, a.logdir, rt_priority=a.rt_priority)
    except (RuntimeError, OSError, subprocess.SubprocessError) as e:
        print(f'[watchdog] FAILED: {e}', file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130
    print(json.dumps({k: v for k, v in r.items() if k != 'rows'}))
    return 0


if __name__ == '__main__':
    sys.exit(main())
