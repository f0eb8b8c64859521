"""Benchmark of the driver (not a test): realtime pacing against the sim node for 30 s.

    python -m dsdm_driver.bench_driver [--duration 30] [--json FILE]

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

`Probe` (also used by the integration tests) is a test node that plays a command schedule ahead
of the clock and records topics as raw CDR by polling (an executor would cost ~370 us of CPU per
message, DESIGN.md §6), deserialising only afterwards.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time

__all__ = ['Probe', 'run_benchmark', 'contact_shift_table', 'main']


# ------------------------------------------------------------------------------------------------
class Probe:
    """Command player + raw recorder for one namespace (a thread drains the subscriptions).

    topics: {name: (msg_type, topic, qos)}; recorded as (receive monotonic ns, raw bytes).
    play(schedule): schedule = [(t, torque, mode, expected_impulse)], each held until the next;
    commands are published `lead` seconds ahead of the clock (`clock` = 'sim': the newest stamp
    seen on the `clock_topic` recording; 'wall': the system clock), stamped with the instant they
    take effect, re-sent on a grid of `resend` seconds. Extra raw commands: send_command().
    """

    def __init__(self, namespace: str, topics: dict, clock_topic: str = 'state',
                 node_name: str = 'probe'):
        import rclpy
        from rclpy.qos import QoSProfile
        from dsdm_driver.qos import COMMAND_QOS
        from dsdm_driver.ros_io import PolledCallbackGroup, Waiter
        from dsdm_msgs.msg import Command
        self._rclpy = rclpy
        self.node = rclpy.create_node(node_name, namespace=namespace)
        self.namespace = namespace
        self.Command = Command
        self.cmd_pub = self.node.create_publisher(Command, 'dsdm/command', COMMAND_QOS)
        group = PolledCallbackGroup()
        self.types = {}
        self.subs = {}
        self.raw = {}
        for name, (msg_type, topic, qos) in topics.items():
            deep = QoSProfile(history=qos.history, depth=max(qos.depth, 1000),
                              reliability=qos.reliability, durability=qos.durability)
            self.subs[name] = self.node.create_subscription(msg_type, topic, lambda m: None,
                                                            deep, callback_group=group, raw=True)
            self.types[name] = msg_type
            self.raw[name] = []
        self._guard = self.node.create_guard_condition(lambda: None, callback_group=group)
        self._waiter = Waiter(self.node.context, list(self.subs.values()), self._guard)
        self.clock_topic = clock_topic
        self.clock_mode = 'sim'
        self.sim_now = math.nan          # newest stamp [s] on the clock topic
        self._schedule = []
        self._sched_i = 0
        self._grid_t = math.nan
        self.lead = 0.25
        self.resend = 0.02
        self.sent = []                   # (stamp [s], torque, mode, impulse, send mono ns)
        self._cmd = Command()
        self._clients = {}               # (srv_type, name) -> rclpy Client, kept (see call())
        self.retried_calls = 0           # service requests sent again after no answer
        self._lock = threading.RLock()
        self._running = True
        self._thread = threading.Thread(target=self._run, name='probe', daemon=True)
        self._thread.start()

    # ---- commands ---------------------------------------------------------------------------
    def send_command(self, stamp_s: float, torque: float, mode: int,
                     expected_impulse: float = math.nan) -> None:
        m = self._cmd
        if stamp_s == stamp_s:
            ns = int(round(stamp_s * 1e9))
            m.header.stamp.sec, m.header.stamp.nanosec = divmod(ns, 1_000_000_000)
        else:
            m.header.stamp.sec = m.header.stamp.nanosec = 0
        m.torque = float(torque)
        m.mode = int(mode)
        m.expected_impulse = float(expected_impulse)
        with self._lock:
            self.cmd_pub.publish(m)
            self.sent.append((stamp_s, torque, mode, expected_impulse, time.monotonic_ns()))

    def play(self, schedule, lead: float = 0.25, resend: float = 0.02, clock: str = 'sim'):
        """Start playing `schedule` (see the class doc) from its first time."""
        with self._lock:
            self._schedule = sorted(schedule, key=lambda s: s[0])
            self._sched_i = 0
            self._grid_t = self._schedule[0][0] if self._schedule else math.nan
            self.lead, self.resend, self.clock_mode = lead, resend, clock

    def stop_playing(self) -> None:
        with self._lock:
            self._schedule = []

    def _segment(self, t):
        seg = self._schedule[0]
        for s in self._schedule:
            if s[0] <= t + 1e-12:
                seg = s
            else:
                break
        return seg

    def _play_due(self):
        if not self._schedule:
            return
        now = self.sim_now if self.clock_mode == 'sim' else time.time()
        if now != now:
            if self.clock_mode == 'sim':
                now = -math.inf   # no clock yet: publish the beginning
        horizon = (now if now > -math.inf else self._schedule[0][0]) + self.lead
        end = self._schedule[-1][0]
        while self._grid_t == self._grid_t and self._grid_t <= horizon:
            t = self._grid_t
            seg = self._segment(t)
            self.send_command(t, seg[1], seg[2], seg[3])
            # next instant: the next grid point or the next segment start, whichever first
            nxt = t + self.resend
            for s in self._schedule:
                if t + 1e-9 < s[0] < nxt - 1e-9:
                    nxt = s[0]
                    break
            self._grid_t = nxt if nxt <= end + 1e-9 else math.nan

    # ---- recording ------------------------------------------------------------------------------
    def _run(self):
        from dsdm_driver.ros_io import take_all
        buf = []
        clock_sub = self.subs.get(self.clock_topic)
        while self._running:
            self._waiter.wait(10_000_000)
            now = time.monotonic_ns()
            for name, sub in self.subs.items():
                buf.clear()
                if take_all(sub, buf):
                    self.raw[name].extend((now, b) for b, _info in buf)
                    if sub is clock_sub:
                        self.sim_now = _stamp_of_raw(buf[-1][0])
            try:
                with self._lock:
                    self._play_due()
            except Exception:  # noqa: BLE001 - a closed context at shutdown
                if self._running:
                    raise

    def messages(self, name: str, start: int = 0) -> list:
        """Deserialised messages recorded on `name` so far (from index `start`)."""
        from rclpy.serialization import deserialize_message
        t = self.types[name]
        return [deserialize_message(b, t) for _, b in self.raw[name][start:]]

    def last(self, name: str, n: int = 1) -> list:
        """The newest n messages on `name` (cheap to poll)."""
        return self.messages(name, max(0, len(self.raw[name]) - n))

    def received(self, name: str) -> list:
        """(receive monotonic ns, message) pairs."""
        from rclpy.serialization import deserialize_message
        t = self.types[name]
        return [(r, deserialize_message(b, t)) for r, b in list(self.raw[name])]

    def count(self, name: str) -> int:
        return len(self.raw[name])

    def wait_sim_time(self, t: float, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.sim_now == self.sim_now and self.sim_now >= t:
                return True
            time.sleep(0.01)
        return False

    def call(self, srv_type, name: str, request, timeout: float = 10.0,
             attempt_timeout: float = 5.0):
        """Call a service of the driver (spins only this node, for this call).

        A request can be lost for good when the server has not yet matched this client's
        request writer (the volatile-reader race of handshake(); wait_for_service only sees our
        side). So one client per service is kept, and a request that gets no answer within
        `attempt_timeout` is sent again, until `timeout`. A repeated request must be harmless;
        change_state() below deals with the one that is not."""
        from rclpy.executors import SingleThreadedExecutor
        key = (srv_type, name)
        cli = self._clients.get(key)
        if cli is None:
            cli = self._clients[key] = self.node.create_client(srv_type, name)
        if not cli.wait_for_service(timeout_sec=timeout):
            raise TimeoutError(f'service {name} not available')
        ex = SingleThreadedExecutor(context=self.node.context)
        ex.add_node(self.node)
        deadline = time.monotonic() + timeout
        try:
            while True:
                fut = cli.call_async(request)
                left = deadline - time.monotonic()
                ex.spin_until_future_complete(fut, timeout_sec=max(0.0, min(attempt_timeout,
                                                                           left)))
                if fut.done():
                    return fut.result()
                cli.remove_pending_request(fut)      # a late answer to it is ignored
                if time.monotonic() >= deadline:
                    raise TimeoutError(f'service {name} did not answer within {timeout:g} s')
                self.retried_calls += 1
        finally:
            ex.remove_node(self.node)

    def change_state(self, driver_node: str, transition_id: int, timeout: float = 30.0) -> bool:
        """A lifecycle transition of `driver_node` (fully qualified name); True if it is done.
        A refusal after a repeated request (call()) may only mean that the first request was
        carried out and its answer lost: then the node's state decides."""
        from lifecycle_msgs.msg import State, Transition
        from lifecycle_msgs.srv import ChangeState, GetState
        retried = self.retried_calls
        r = self.call(ChangeState, f'{driver_node}/change_state',
                      ChangeState.Request(transition=Transition(id=transition_id)), timeout)
        if r.success:
            return True
        goal = {Transition.TRANSITION_CONFIGURE: State.PRIMARY_STATE_INACTIVE,
                Transition.TRANSITION_ACTIVATE: State.PRIMARY_STATE_ACTIVE,
                Transition.TRANSITION_DEACTIVATE: State.PRIMARY_STATE_INACTIVE,
                Transition.TRANSITION_CLEANUP: State.PRIMARY_STATE_UNCONFIGURED}.get(
                    transition_id)
        if goal is None or self.retried_calls == retried:
            return False
        now = self.call(GetState, f'{driver_node}/get_state', GetState.Request(), timeout)
        return now.current_state.id == goal

    def handshake(self, driver_node: str, timeout: float = 30.0) -> None:
        """Return once the driver `driver_node` (fully qualified name) is sure to receive what
        cmd_pub publishes from now on.

        cmd_pub.get_subscription_count() > 0 says only that our writer matched the driver's
        reader. With Fast DDS a VOLATILE reader that has not yet matched our writer drops the
        DATA, and on the first heartbeat after matching treats everything written before as
        history it does not want: the first commands of a burst published in that window are
        lost for good (seen once in CI: the T0 command of a lockstep run, so the run accelerated
        20 ms late). A service answered by the driver proves it processed the discovery data of
        our service client, which our participant announced after cmd_pub on the same reliable,
        ordered discovery channel, so the driver's command reader matched cmd_pub before.
        The lifecycle ~/get_state service answers in every lifecycle state."""
        from lifecycle_msgs.srv import GetState
        self.call(GetState, f'{driver_node}/get_state', GetState.Request(), timeout)

    def close(self) -> None:
        self._running = False
        self._guard.trigger()
        self._thread.join(2.0)
        self.node.destroy_node()


def _stamp_of_raw(raw: bytes) -> float:
    """header.stamp [s] of a CDR message that starts with std_msgs/Header (after the 4-byte
    encapsulation: int32 sec, uint32 nanosec, little endian)."""
    sec = int.from_bytes(raw[4:8], 'little', signed=True)
    nsec = int.from_bytes(raw[8:12], 'little')
    return sec + nsec * 1e-9


# ------------------------------------------------------------------------------------------------
C_BASELINE = r'''
#define _GNU_SOURCE
#include <stdio.h>
#include <stdlib.h>
#include <time.h>
/* clock_nanosleep(TIMER_ABSTIME) loop at RATE Hz for SECONDS, the rule of pacing.DeadlineLoop:
   next += period; sleep until next; when late by whole periods, skip (and count) them. */
static long long ns(struct timespec t) { return t.tv_sec * 1000000000LL + t.tv_nsec; }
int main(int argc, char **argv) {
    double rate = atof(argv[1]), seconds = atof(argv[2]);
    long long period = (long long)(1e9 / rate + 0.5), next, now, prev, end, p;
    long late = 0, cycles = 0, skipped = 0; double sum = 0, mx = 0;
    struct timespec ts;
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
           "\"max_ns\": %.1f, \"rate_hz\": %.3f}\n", cycles, late, skipped, sum / cycles, mx,
           cycles / seconds);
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


def _proc_cpu_s(pid: int) -> float:
    """utime + stime [s] of a process and its threads (Linux /proc)."""
    with open(f'/proc/{pid}/stat') as f:
        fields = f.read().rsplit(')', 1)[1].split()
    ticks = os.sysconf('SC_CLK_TCK')
    return (int(fields[11]) + int(fields[12])) / ticks


def _thread_cpu_s(pid: int) -> dict:
    """{thread name: utime + stime [s]} of a process's threads (same names summed)."""
    ticks = os.sysconf('SC_CLK_TCK')
    out = {}
    for tid in os.listdir(f'/proc/{pid}/task'):
        try:
            with open(f'/proc/{pid}/task/{tid}/stat') as f:
                head, rest = f.read().rsplit(')', 1)
            name = head.split('(', 1)[1]
            fields = rest.split()
            out[name] = out.get(name, 0.0) + (int(fields[11]) + int(fields[12])) / ticks
        except (OSError, IndexError, ValueError):
            pass
    return out


def _pct(v, q):
    if not v:
        return math.nan
    v = sorted(v)
    return v[min(len(v) - 1, max(0, int(math.ceil(q * len(v))) - 1))]


def _executable(package: str, exe: str) -> str:
    from ament_index_python.packages import get_package_prefix
    return os.path.join(get_package_prefix(package), 'lib', package, exe)


def run_benchmark(duration: float = 30.0, rate: float = 1000.0, namespace: str | None = None,
                  log_dir: str | None = None) -> dict:
    """Run the benchmark (see module doc); returns the figures as a dict."""
    import rclpy
    from dsdm_driver.qos import HW_QOS, STATE_QOS
    from dsdm_msgs.msg import ActuatorEffort, State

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
        probe = Probe(ns, {'effort': (ActuatorEffort, 'dsdm/hw/effort', HW_QOS),
                           'state': (State, 'dsdm/state', STATE_QOS)}, clock_topic='state')

        def start(args, name):
            log = open(os.path.join(log_dir, f'{name}.log'), 'wb')
            p = subprocess.Popen(args, stdout=log, stderr=subprocess.STDOUT,
                                 stdin=subprocess.DEVNULL, start_new_session=True)
            log.close()
            procs.append(p)
            return p

        sim = start([_executable('dsdm_sim_node', 'node'), '--ros-args', '-r', f'__ns:={ns}',
                     '-p', 'sim.pacing:=realtime', '-p', f'sim.rate:={rate}',
                     # long drive watchdog: no trip while the driver starts up (the sim node
                     # dies when a start-up trip recovers, as of this writing)
                     '-p', 'sim.effort_timeout:=10.0'], 'sim')
        drv = start([_executable('dsdm_driver', 'node'), '--ros-args', '-r', f'__ns:={ns}',
                     '-p', 'driver.pacing:=realtime', '-p', f'driver.control_rate:={rate}',
                     '-p', 'driver.auto_downshift_on_contact:=false',
                     # the benchmark measures the loop; the realtime sim stalls for tens of ms
                     # when it first builds a plant configuration, which the default 10 ms
                     # watchdog would (rightly) call missing feedback
                     '-p', 'driver.feedback_timeout:=1.0',
                     '-p', 'driver.feedback_wall_timeout:=1.0'], 'driver')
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
        cpu0 = _proc_cpu_s(drv.pid)
        sim_cpu0 = _proc_cpu_s(sim.pid)
        th0 = _thread_cpu_s(drv.pid)
        n0 = probe.count('state')
        m0 = time.monotonic()
        i = 0
        while base.poll() is None and time.monotonic() - m0 < duration + 30.0:
            probe.send_command(time.time(), levels[i % len(levels)] * (1.0 + i * 1e-6), 2)
            i += 1
            time.sleep(0.05)
        base_out, _ = base.communicate(timeout=30.0)
        cpu1 = _proc_cpu_s(drv.pid)
        sim_cpu1 = _proc_cpu_s(sim.pid)
        th1 = _thread_cpu_s(drv.pid)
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
            if key in sent and key not in seen and e.enable:
                seen.add(key)
                t_eff = e.header.stamp.sec + e.header.stamp.nanosec * 1e-9
                lat.append(t_eff - sent[key])
        lat = [x for x in lat if x > -0.001]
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
            'baseline_period_max_ms': baseline['max_ns'] * 1e-6,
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
        }
        return result
    finally:
        if probe is not None:
            probe.close()
        for p in reversed(procs):
            if p.poll() is None:
                try:
                    os.killpg(p.pid, signal.SIGINT)
                    p.wait(5.0)
                except (ProcessLookupError, subprocess.TimeoutExpired):
                    try:
                        os.killpg(p.pid, signal.SIGKILL)
                        p.wait(2.0)
                    except (ProcessLookupError, subprocess.TimeoutExpired):
                        pass
        if own_init:
            rclpy.try_shutdown()
        if log_dir == tmp:
            shutil.rmtree(tmp, ignore_errors=True)


def contact_shift_table(scenarios=('fixed_ground', 'stiff_object', 'compliant_object'),
                        preparation_gains=(None, 5.0, 20.0, 50.0, 100.0),
                        sync_gains=(100.0, 300.0, 1000.0), tau_d=0.02, seconds=1.0) -> dict:
    """True contact -> brake locked [s] of the seed's experiments, in-process against the sim's
    plant (deterministic, ~0.1 s each), for preparation gains (None = preparation off) and
    synchronisation gains. {(scenario, 'prep', gain) | (scenario, 'sync', gain): seconds}."""
    from dsdm_driver import params
    from dsdm_driver.controller import ShiftController
    from dsdm_sim_node.scenario import load_scenario
    from dsdm_sim_node.sim_core import SimCore
    pp, dp, sp = params.load_defaults()

    def one(name, **drv):
        sc = load_scenario(name)
        core = SimCore(pp, sp, sc)
        c = ShiftController(pp, dp.replace(**sc.command.get('driver', {})).replace(**drv))
        first = math.nan
        for _ in range(int(seconds * sp.rate)):
            t = core.plant.t
            c.submit_command(t, math.nan, tau_d, 1)
            a1, v1, a2, v2, br = core.sample()
            c.set_feedback(t, a1, v1, a2, v2, br, core.sensors.brake_sensed, core.drive_enabled,
                           core.seq)
            o = c.step(t, True)
            core.step((core.seq, o.m1_torque, o.m2_torque, o.brake_engage, o.enable))
            if first != first and core.plant.env.contact:
                first = core.plant.last_contact_time
        return core.plant.last_brake_lock_time - first

    out = {}
    for name in scenarios:
        for g in preparation_gains:
            out[(name, 'prep', g)] = one(name, preparation_enabled=g is not None,
                                         **({'preparation_gain': g} if g else {}))
        for g in sync_gains:
            out[(name, 'sync', g)] = one(name, sync_gain=g)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog='python -m dsdm_driver.bench_driver',
                                 description=__doc__.split('\n\n')[0])
    ap.add_argument('--duration', type=float, default=30.0, help='seconds (default 30)')
    ap.add_argument('--rate', type=float, default=1000.0, help='control rate [Hz]')
    ap.add_argument('--json', help='also write the figures to this file')
    ap.add_argument('--logs', help='keep the node logs in this directory')
    ap.add_argument('--gains', action='store_true',
                    help='only print the in-process table of contact -> engaged times for '
                         'preparation and synchronisation gains, then exit')
    args = ap.parse_args(argv)
    if args.gains:
        for (name, kind, g), v in contact_shift_table().items():
            label = 'off' if g is None else f'{g:g} 1/s'
            print(f'{name:18s} {kind + " gain":10s} {label:>9s}  contact -> engaged '
                  f'{1e3 * v:6.1f} ms')
        return 0
    if os.environ.get('ROS_AUTOMATIC_DISCOVERY_RANGE') != 'LOCALHOST':
        print('bench_driver: set ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST (source .setup/env.sh)',
              file=sys.stderr)
        return 2
    if args.logs:
        os.makedirs(args.logs, exist_ok=True)
    r = run_benchmark(args.duration, args.rate, log_dir=args.logs)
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
