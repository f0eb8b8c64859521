"""Unit tests of the realtime pacing (pacing.PhaseLock) and of the real-time scheduling helpers
(rt.py): pure logic on integers, no rclpy; pin_process in a child Python process (it moves
every thread of the process it runs in)."""
import json
import os
import subprocess
import sys
import threading

import pytest

from dsdm_driver import params as P
from dsdm_driver import rt
from dsdm_driver.pacing import PHASE_SLACK, PhaseLock, periods_per_publish

MS = 1_000_000   # ns


def _drive(lock, arrivals, end_ns):
    """Run the lock's decisions against sample arrival instants [ns] (the way the control
    loop does: wait for a sample until the fallback deadline). Returns the cycle instants and
    the samples each consumed."""
    cycles = []
    pending = sorted(arrivals)
    now = 0
    lock.start(now)
    while now < end_ns:
        deadline = now + lock.timeout_ns(now)
        due = [a for a in pending if a <= deadline]
        if due:
            now = max(now, due[0])
            taken = [a for a in pending if a <= now]
            pending = pending[len(taken):]
        else:
            now, taken = deadline, []
        lock.cycle(now, len(taken))
        cycles.append((now, len(taken)))
    return cycles


def test_a_steady_stream_gives_one_cycle_per_sample_at_its_arrival():
    lock = PhaseLock(1000.0)
    arrivals = [k * MS + 300_000 for k in range(1000)]   # 0.3 ms into each period
    cycles = _drive(lock, arrivals, 999 * MS)
    assert lock.fresh == [0, 1000, 0]
    assert [t for t, _ in cycles] == arrivals                 # each cycle on its sample
    assert lock.overruns == 0
    assert lock.gap_max_ns == MS


def test_without_a_drive_the_fallback_keeps_the_control_rate():
    lock = PhaseLock(1000.0)
    cycles = _drive(lock, [], 100 * MS)
    assert [t for t, _ in cycles] == [k * MS for k in range(1, 101)]
    assert lock.fresh == [100, 0, 0] and lock.overruns == 0


def test_a_sample_late_by_less_than_the_slack_is_waited_for():
    """Jitter of most of a period: still exactly one fresh sample per cycle."""
    lock = PhaseLock(1000.0)
    late = int(0.9 * MS)
    assert late < PHASE_SLACK * MS
    arrivals = [k * MS + (late if k % 7 == 0 else 0) for k in range(1, 201)]
    _drive(lock, arrivals, 200 * MS)
    assert lock.fresh[0] == 0 and lock.fresh[2] == 0


def test_a_period_the_drive_did_not_send_costs_no_cycle():
    """The drive's own loop lost a period (sample 50 never sent, 51 on time): the loop waits
    for the next sample instead of running a cycle without one just before it."""
    assert 1.0 < PHASE_SLACK < 2.0
    lock = PhaseLock(1000.0)
    arrivals = [k * MS for k in range(100) if k != 50]
    cycles = _drive(lock, arrivals, 99 * MS)
    assert [t for t, n in cycles if n == 0] == []
    assert [t for t, _ in cycles] == arrivals              # each cycle on its sample
    assert lock.fresh == [0, 99, 0]
    assert lock.gap_max_ns == 2 * MS


def test_a_drive_late_by_a_period_and_a_bit_is_still_waited_for():
    """A sample 1.2 periods late (the drive's loop ran late and skipped): one cycle, on it."""
    lock = PhaseLock(1000.0)
    arrivals = [k * MS for k in range(1, 50)] + [int(51.2 * MS)] + \
        [k * MS for k in range(52, 100)]
    cycles = _drive(lock, arrivals, 99 * MS)
    assert lock.fresh == [0, len(arrivals), 0]
    assert (int(51.2 * MS), 1) in cycles


def test_a_silent_drive_gets_fallback_cycles_within_the_slack_then_every_period():
    lock = PhaseLock(1000.0)
    arrivals = [k * MS for k in range(1, 11)]
    cycles = _drive(lock, arrivals, 15 * MS)
    fallback = [t for t, n in cycles if n == 0]
    first = 10 * MS + MS + int(PHASE_SLACK * MS)
    assert fallback[:3] == [first, first + MS, first + 2 * MS]
    assert lock.fresh[1] == 10 and lock.fresh[2] == 0


def test_a_burst_after_a_stall_is_one_cycle_and_counted():
    """The loop was held up for 5 periods: the samples that queued meanwhile are taken in one
    cycle (the newest used), counted as several, their periods as missed."""
    lock = PhaseLock(1000.0)
    lock.start(0)
    lock.cycle(1 * MS, 1)
    assert lock.cycle(7 * MS, 6) == 5
    assert lock.fresh == [0, 1, 1] and lock.overruns == 5
    assert lock.take_window_gap_max() == pytest.approx(6e-3)
    assert lock.take_window_gap_max() == 0.0          # a new window
    assert lock.gap_max_ns == 6 * MS


def test_a_late_fallback_skips_whole_periods():
    lock = PhaseLock(1000.0)
    lock.start(0)
    assert lock.cycle(int(4.5 * MS), 0) == 3      # due at 1 ms, ran at 4.5 ms
    assert lock.timeout_ns(int(4.5 * MS)) == int(0.5 * MS)   # back on the 1 ms grid


def test_parse_cpus():
    assert rt.parse_cpus('') == set()
    assert rt.parse_cpus('1') == {1}
    assert rt.parse_cpus('0, 2') == {0, 2}
    assert rt.parse_cpus('0-3') == {0, 1, 2, 3}
    for bad in ('x', '3-1', '1-', '-1', '1.5'):
        with pytest.raises(ValueError):
            rt.parse_cpus(bad)


def test_cpu_affinity_parameter_is_validated_by_the_schema():
    values = P.SCHEMA.load_file(P.default_parameter_file(), ('plant', 'driver'))
    values['driver.cpu_affinity'] = '1-0'
    with pytest.raises(P.ParameterError, match='driver.cpu_affinity.*reversed'):
        P.SCHEMA.validate_set(values, ('plant', 'driver'))
    values['driver.cpu_affinity'] = '0-1'
    assert P.SCHEMA.validate_set(values, ('plant', 'driver'))['driver.cpu_affinity'] == '0-1'


def test_cpu_lists_of_the_driver_and_the_sim_are_validated_and_a_number_gets_a_hint():
    from dsdm_sim_node import sim_params as S
    values = S.SCHEMA.load_file(P.default_parameter_file(), ('plant', 'driver', 'sim'))
    values['sim.cpu_affinity'] = '2-'
    with pytest.raises(P.ParameterError, match='sim.cpu_affinity.*not a CPU number'):
        S.SCHEMA.validate_set(values, ('plant', 'driver', 'sim'))
    values['sim.cpu_affinity'] = '0'
    assert S.SCHEMA.validate_set(values, ('sim',))['sim.cpu_affinity'] == '0'
    # `-p driver.cpu_affinity:=1` reaches the node as an integer: say how to quote it
    with pytest.raises(P.ParameterError, match='expected a string, got 1 .*:=\'1\''):
        P.check_value(P.SCHEMA.by_name['driver.cpu_affinity'], 1)


_PIN_CHILD = r"""
import json, os, sys, threading
from dsdm_driver import rt
def cpus():
    out = set()
    for tid in os.listdir('/proc/self/task'):
        try:
            out.add(tuple(sorted(os.sched_getaffinity(int(tid)))))
        except ProcessLookupError:
            pass
    return sorted(out)
stop = threading.Event()
before = [threading.Thread(target=stop.wait, daemon=True) for _ in range(3)]
for t in before:
    t.start()
target = int(sys.argv[1])
res = {'started': cpus()}
res['pin'] = rt.pin_process({target})
late = threading.Thread(target=stop.wait, daemon=True)
late.start()
res['pinned'] = cpus()
res['missing'] = rt.pin_process({4096})
res['after_missing'] = cpus()
res['partly'] = rt.pin_process({target, 4096})
res['after_partly'] = cpus()
res['unpin'] = rt.pin_process(set())
res['unpinned'] = cpus()
res['threads'] = len(os.listdir('/proc/self/task'))
stop.set()
print(json.dumps(res))
"""


def test_pin_process_moves_every_thread_and_back():
    """All threads of the process (three started before, one after the pin) on the CPU asked
    for; a CPU the process may not use is a sentence and changes nothing (or is left out of a
    set that has others); pin_process(set()) after a pin: back to the CPUs it started on."""
    allowed = sorted(os.sched_getaffinity(0))
    target = allowed[-1]
    out = subprocess.run([sys.executable, '-c', _PIN_CHILD, str(target)], capture_output=True,
                         text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    r = json.loads(out.stdout)
    assert r['started'] == [allowed] and r['threads'] == 5
    assert r['pin'] == [] and r['pinned'] == [[target]]
    assert len(r['missing']) == 1 and 'CPU(s) 4096 not available' in r['missing'][0] and \
        r['missing'][0].endswith('not pinned') and r['after_missing'] == [[target]]
    assert len(r['partly']) == 1 and 'not pinned' not in r['partly'][0] and \
        r['after_partly'] == [[target]]
    assert r['unpin'] == [] and r['unpinned'] == [allowed]


_PIN_RACE_CHILD = r"""
import json, os, sys, threading
from dsdm_driver import rt
target, stop, make, made = int(sys.argv[1]), threading.Event(), threading.Event(), []
def creator():          # starts one thread when told: after the listing, before it is moved
    make.wait()
    t = threading.Thread(target=stop.wait)
    t.start()
    made.append(t.native_id)
c = threading.Thread(target=creator)
c.start()
setaffinity = os.sched_setaffinity
def first_move_starts_a_thread(tid, cpus):
    if not make.is_set():
        make.set()
        c.join()
    setaffinity(tid, cpus)
os.sched_setaffinity = first_move_starts_a_thread
problems = rt.pin_process({target})
os.sched_setaffinity = setaffinity
left = sorted(os.sched_getaffinity(made[0]))
stop.set()
print(json.dumps([problems, left]))
"""


def test_pin_process_catches_a_thread_started_while_it_runs():
    """A thread that another, not yet moved, thread starts while pin_process moves the others
    is cloned with the old CPUs and is not in the listing being worked through; the pin lists
    again until nothing new shows (one pass left such a thread behind now and then: CI, in
    test_robot). Made certain here: the first move waits until such a thread has started."""
    allowed = sorted(os.sched_getaffinity(0))
    if len(allowed) < 2:
        pytest.skip('needs two CPUs to tell a moved thread from one left behind')
    out = subprocess.run([sys.executable, '-c', _PIN_RACE_CHILD, str(allowed[-1])],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout) == [[], [allowed[-1]]]


def test_pin_process_leaves_an_unpinned_process_alone():
    """'' (the default) never touches the affinity the process was started with (taskset)."""
    child = 'import json, os; from dsdm_driver import rt; ' \
            'print(json.dumps([rt.pin_process(set()), sorted(os.sched_getaffinity(0))]))'
    allowed = sorted(os.sched_getaffinity(0))
    one = {allowed[0]}
    out = subprocess.run([sys.executable, '-c', child], capture_output=True, text=True,
                         timeout=60, preexec_fn=lambda: os.sched_setaffinity(0, one))
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout) == [[], [allowed[0]]]


def _in_thread(fn):
    out = {}
    th = threading.Thread(target=lambda: out.setdefault('r', fn()))
    th.start()
    th.join()
    return out['r']


def test_scheduling_is_applied_or_refused_in_one_sentence():
    """SCHED_FIFO on a fresh thread of this process (root here, an rtprio limit elsewhere), or
    the reason it is not permitted; a CPU that does not exist is a sentence, not an
    exception. The test's own thread is left alone."""
    before = os.sched_getscheduler(0)

    def apply():
        problems = rt.apply_to_this_thread(10, set(), False)
        return problems, rt.current_policy()
    problems, (policy, prio) = _in_thread(apply)
    if problems:
        assert 'not permitted' in problems[0] and policy == 'SCHED_OTHER'
    else:
        assert (policy, prio) == ('SCHED_FIFO', 10)
    bad = _in_thread(lambda: rt.apply_to_this_thread(0, {4096}, False))
    assert len(bad) == 1 and 'CPU affinity [4096]' in bad[0]
    assert _in_thread(lambda: rt.apply_to_this_thread(0, set(), False)) == []
    assert os.sched_getscheduler(0) == before
    assert rt.describe_this_thread().startswith(('SCHED_OTHER', 'SCHED_FIFO'))


def test_periods_per_publish():
    assert periods_per_publish(1000.0, 1000.0) == 1
    assert periods_per_publish(1000.0, 5000.0) == 1       # above the loop's rate: every period
    assert periods_per_publish(1000.0, 100.0) == 10
    assert periods_per_publish(1000.0, 300.0) == 3        # the nearest whole number of periods
    assert periods_per_publish(1000.0, 0.0) == 0          # never
