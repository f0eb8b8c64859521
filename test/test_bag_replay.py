"""replay (integration: the `replay` executable publishing to this test process over DDS).

- --rate 2 of a 10 s bag takes 5 s +- 5 %, and the inter-message timing error has p99 <= 2 ms
  (measured on the replayer's send stamps and on the receive stamps, both from rmw);
- --topics, --remap, --start-offset and --clock do what they say;
- --qos-from-bag offers the recorded QoS (a Foxy/Humble-era best-effort, transient-local offer);
- bags written the way rosbag2 writes them (tools/bag_fixtures.py: Humble v6 with integer QoS,
  Iron v8 with zstd chunks, a bare fastwrite .mcap with several rosbag2 records, an unknown type
  and a service event topic) replay, with one warning for the unknown type.
"""
import json
import math
import os
import random
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from conftest import REPO, executable, wait_for
from tools import bag_fixtures as fx

pytestmark = pytest.mark.integration


def _string_bag(path, topics, duration_s, period_s, jitter_s=0.0, seed=1):
    """A bag of std_msgs/String on `topics`; data 'k:i'; returns {(k, i): log_time}."""
    from dsdm_driver.bag import metadata as md
    from dsdm_driver.bag.writer import BagWriter
    rng = random.Random(seed)
    w = BagWriter(str(path))
    q = md.qos_profile()
    for t in topics:
        w.add_topic(t, 'std_msgs/msg/String', [q])
    log = {}
    events = []
    for k, t in enumerate(topics):
        n = int(round(duration_s / period_s)) + 1
        for i in range(n):
            lt = fx.EPOCH + int((i * period_s + k * period_s / len(topics)
                                 + rng.uniform(0, jitter_s)) * 1e9)
            events.append((lt, k, i, t))
    for lt, k, i, t in sorted(events):
        w.write(t, fx.string_cdr(f'{k}:{i}'), lt, lt)
        log[(k, i)] = lt
    w.close()
    return log


class _Listener:
    """Raw subscriptions taken with a Waiter (no executor): (topic, data, info) in order."""

    def __init__(self, namespace, topics, clock=False):
        import rclpy
        from rclpy.qos import QoSProfile
        from rosgraph_msgs.msg import Clock
        from std_msgs.msg import String

        from dsdm_driver.ros_io import PolledCallbackGroup, Waiter
        self.node = rclpy.create_node('bag_listener', namespace=namespace)
        group = PolledCallbackGroup()
        q = QoSProfile(depth=10000)
        self.subs = {t: self.node.create_subscription(String, t, lambda _m: None, q,
                                                      callback_group=group, raw=True)
                     for t in topics}
        if clock:
            self.subs['/clock'] = self.node.create_subscription(
                Clock, '/clock', lambda _m: None, q, callback_group=group, raw=True)
        self.waiter = Waiter(self.node.context, list(self.subs.values()))
        self.got = []
        # [ns, system clock] when this side first saw a publisher on every topic: the player
        # starts when *it* sees the subscriptions, and samples sent before this side matched
        # arrive only when DDS repairs them (seen once: 15 s later)
        self.matched_ns = None

    def collect(self, until, timeout):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and not until(self.got):
            self.waiter.wait(50_000_000)
            if self.matched_ns is None and all(
                    s.get_publisher_count() > 0 for s in self.subs.values()):
                self.matched_ns = time.time_ns()
            for t, s in self.subs.items():
                while True:
                    x = s.handle.take_message(s.msg_type, True)
                    if x is None:
                        break
                    self.got.append((t, x[0], x[1]))
        return self.got

    def close(self):
        self.node.destroy_node()


def _decode_string(data):
    from rclpy.serialization import deserialize_message
    from std_msgs.msg import String
    return deserialize_message(data, String).data


def _p99(x):
    return float(np.percentile(np.abs(np.asarray(x)), 99))


def test_rate_2_of_a_10_s_bag_takes_5_s_with_p99_timing_error_under_2_ms(procs, ros, namespace,
                                                                          tmp_path):
    """10 s of two topics (10 ms apart with 0..4 ms jitter) at --rate 2. The inter-message
    timing error (interval between consecutive messages minus the recorded interval / 2) has
    p99 <= 2 ms plus the same statistic measured at the same time by a bare process sleeping on
    absolute deadlines (tools/bag_wakeup_probe.py): these shared VMs stall every process for
    tens of ms under load, which no player can beat; on a quiet machine that baseline is
    ~0.1 ms and the bound is the issue's 2 ms. That is the player's timing (DDS source
    timestamps). As received here it also holds one DDS hop and a second process subject to
    the same stalls (the listener): 2 ms more and the baseline twice (seen at two hogs on the
    2 cores: received 2.26-2.29 ms p99 with the player at 0.96-1.09 ms, baseline 0.1 ms)."""
    topics = [f'{namespace}/a', f'{namespace}/b']
    log = _string_bag(tmp_path / 'ten', topics, 10.0, 0.01, jitter_s=0.004)
    n = len(log)
    ls = _Listener(namespace, topics)
    try:
        rp = procs.start([executable('dsdm_driver', 'replay'), str(tmp_path / 'ten'), '--rate',
                          '2', '--wait-for-subscribers', '30'], name='replay')
        ls.collect(lambda g: len(g) > 0, 60)
        probe = procs.start([sys.executable, os.path.join(REPO, 'test', 'tools',
                                                          'bag_wakeup_probe.py'), '4.5'],
                            name='probe')
        got = ls.collect(lambda g: len(g) >= n, 60)
        rp.wait(30)
        probe.wait(30)
    finally:
        ls.close()
    out = procs.log(rp)
    assert rp.returncode == 0, out
    assert len(got) == n, (len(got), n, out)
    baseline = json.loads(procs.log(probe).strip().splitlines()[-1])
    keys = [tuple(int(v) for v in _decode_string(d).split(':')) for _, d, _ in got]
    lt = np.array([log[k] for k in keys], dtype=np.int64)
    order = np.argsort(lt, kind='stable')
    lt = lt[order]
    sent = np.array([got[i][2]['source_timestamp'] for i in order], dtype=np.int64)
    recv = np.array([got[i][2]['received_timestamp'] for i in order], dtype=np.int64)
    bag_span = (lt[-1] - lt[0]) / 2.0
    took = sent[-1] - sent[0]                   # the player's own pacing
    assert abs(took - bag_span) <= 0.05 * bag_span, (took / 1e9, bag_span / 1e9)
    want = np.diff(lt) / 2.0
    bound = 2e6 + baseline['interval_p99']
    # as received: the intervals between samples both sent after this side had matched
    matched = ls.matched_ns if ls.matched_ns is not None else int(sent[-1]) + 1
    seen = (sent[:-1] >= matched) & (sent[1:] >= matched)
    recv_err = (np.diff(recv) - want)[seen]
    facts = (f'p99 send {_p99(np.diff(sent) - want) / 1e6:.3f} ms, receive '
             f'{_p99(recv_err) / 1e6 if seen.any() else math.nan:.3f} ms over {seen.sum()} of '
             f'{len(seen)} intervals (the rest sent before the listener had matched); bare '
             f'sleeper on this machine: interval p99 {baseline["interval_p99"] / 1e6:.3f} ms, '
             f'lateness p99 {baseline["p99"] / 1e6:.3f} ms; {out.strip()}')
    assert _p99(np.diff(sent) - want) <= bound, facts
    if seen.sum() >= 100:
        assert _p99(recv_err) <= 4e6 + 2 * baseline['interval_p99'], facts
    else:          # discovery on the listener's side came after the playback: nothing to time
        print(f'  the listener matched {(matched - sent[0]) / 1e9:.1f} s after the first '
              'sample: the reception timing is not measured in this run')
    assert 'timing error p50' in out and 'published %d messages' % n in out
    print(facts)


def test_topics_remap_start_offset_and_clock(procs, ros, namespace, tmp_path):
    a, b, out_topic = f'{namespace}/a', f'{namespace}/b', f'{namespace}/out'
    log = _string_bag(tmp_path / 'one', [a, b], 1.0, 0.01)
    start = min(log.values())
    ls = _Listener(namespace, [b, out_topic], clock=True)
    try:
        rp = procs.start([executable('dsdm_driver', 'replay'), str(tmp_path / 'one'), '--topics',
                          a, '--remap', f'{a}:={out_topic}', '--start-offset', '0.5', '--clock',
                          '100', '--wait-for-subscribers', '30'], name='replay')
        rp.wait(30)
        got = ls.collect(lambda g: False, 1.0)
    finally:
        ls.close()
    assert rp.returncode == 0, procs.log(rp)
    by = {}
    for t, d, info in got:
        by.setdefault(t, []).append(d)
    assert b not in by                            # not selected
    idx = [tuple(int(v) for v in _decode_string(d).split(':')) for d in by[out_topic]]
    expected = sorted(k for k, t in log.items() if k[0] == 0 and t >= start + 500_000_000)
    assert idx == expected                        # /a from 0.5 s on, published on /out
    from rclpy.serialization import deserialize_message
    from rosgraph_msgs.msg import Clock
    clocks = [deserialize_message(d, Clock).clock for d in by.get('/clock', [])]
    ns = [c.sec * 1_000_000_000 + c.nanosec for c in clocks]
    assert len(ns) >= 20, len(ns)                 # ~0.5 s at 100 Hz
    assert ns == sorted(ns)
    assert start + 500_000_000 <= ns[0] and ns[-1] <= max(log.values()) + 20_000_000


def test_qos_from_bag_offers_the_recorded_profile(procs, ros, namespace, tmp_path):
    import rclpy
    from rclpy.qos import DurabilityPolicy, ReliabilityPolicy
    fx.humble_v6(str(tmp_path / 'h'))
    node = rclpy.create_node('bag_qos_probe')
    try:
        seen = {}
        for flag in ([], ['--qos-from-bag']):
            rp = procs.start([executable('dsdm_driver', 'replay'), str(tmp_path / 'h'), '--loop',
                              '--remap', f'/imu:={namespace}/imu', '--topics', '/imu', *flag],
                             name='replay')
            infos = wait_for(lambda: node.get_publishers_info_by_topic(f'{namespace}/imu'), 30,
                             what='the replayer publisher')
            q = infos[0].qos_profile
            seen[bool(flag)] = (q.reliability, q.durability)
            assert procs.stop(rp) == 0, procs.log(rp)
            wait_for(lambda: not node.get_publishers_info_by_topic(f'{namespace}/imu'), 30,
                     what='the replayer to leave')
    finally:
        node.destroy_node()
    assert seen[False] == (ReliabilityPolicy.RELIABLE, DurabilityPolicy.VOLATILE)
    assert seen[True] == (ReliabilityPolicy.BEST_EFFORT, DurabilityPolicy.TRANSIENT_LOCAL)


@pytest.mark.parametrize('kind', ['humble_v6', 'iron_v8_zstd', 'jazzy_bare_fastwrite'])
def test_replays_bags_laid_out_by_rosbag2(kind, tmp_path):
    path = str(tmp_path / ('b.mcap' if kind == 'jazzy_bare_fastwrite' else 'b'))
    exp = getattr(fx, kind)(path)
    r = subprocess.run([executable('dsdm_driver', 'replay'), path, '--rate', '20'],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stdout + r.stderr
    assert 'Traceback' not in r.stdout + r.stderr
    playable = sum(v for k, v in exp['counts'].items()
                   if k not in ('/thing', '/add/_service_event'))
    assert f'published {playable} messages' in r.stdout, r.stdout
    if kind == 'jazzy_bare_fastwrite':
        warnings = [x for x in r.stderr.splitlines() if 'warning' in x]
        assert len(warnings) == 1 and 'nonexistent_msgs/msg/Thing' in warnings[0], r.stderr
        assert 'skipping service event topic /add/_service_event' in r.stdout
    else:
        assert 'warning' not in r.stderr, r.stderr
    info = subprocess.run([executable('dsdm_driver', 'info'), path], capture_output=True,
                          text=True, timeout=60)
    assert info.returncode == 0, info.stderr
    assert f'ROS Distro:        {exp["distro"] or "unknown"}\n' in info.stdout
    for topic, count in exp['counts'].items():
        if topic != '/add/_service_event':
            assert f'Topic: {topic} | ' in info.stdout and f'| Count: {count} |' in info.stdout


def test_sigint_stops_a_looping_replay_cleanly(procs, ros, namespace, tmp_path):
    topic = f'{namespace}/loop_a'
    n = len(_string_bag(tmp_path / 'loop', [topic], 0.2, 0.01))
    ls = _Listener('/', [topic])
    try:
        rp = procs.start([executable('dsdm_driver', 'replay'), str(tmp_path / 'loop'), '--loop'],
                         name='replay')
        got = ls.collect(lambda got: len(got) > 2 * n, 60)     # it has looped
        assert len(got) > 2 * n, (len(got), procs.log(rp))
    finally:
        ls.close()
    rp.send_signal(signal.SIGINT)
    rp.wait(10)
    out = procs.log(rp)
    assert rp.returncode == 0 and 'stopped by SIGINT' in out and 'Traceback' not in out, out


# ---- replay of a recorded command stream into the driver + sim in lockstep -------------------

T0 = 0.8          # [s sim] idle start (tau_d = 0)
SPAN = 0.45       # [s sim] the experiment: HS push into the stiff object, contact, down-shift
STATE_CLOCK_FIELDS = ('compute_time', 'cycle_period')   # wall-clock self-measurement
NOISE = ['-p', 'sim.encoder_noise_ticks:=1']


# [s wall] the sim has finished by then (start-up, 1.25 s of sim time and the flush at its end
# take < 5 s, here and in CI; the flush may take up to 20 s for a lagging recorder)
RUN_S = 45.0


class _SimStuck(Exception):
    """The sim had not finished after RUN_S (the run's processes are stopped)."""


def _lockstep_run(procs, ns, bag, source):
    """driver (feedback pacing, autostart off) + recorder + `source` publishing ns/dsdm/command
    first; once they have found each other the driver is configured and activated, and only
    then the sim starts (lockstep, stiff object, seeded encoder noise), so sample 0 is answered
    by an active driver in every run. Returns the source's log when the sim has finished.
    Raises _SimStuck if the sim is still running after RUN_S, waiting for the driver's
    reader or re-sending sample 0 without an answer (a DDS discovery miss between fresh
    participants on a loaded host, both ways: test_sim_node's _start_responder)."""
    from lifecycle_msgs.msg import Transition

    from tools.probe import Probe
    sim_params = ['-p', 'sim.pacing:=lockstep', '-p', 'sim.scenario:=stiff_object',
                  '-p', 'sim.seed:=7'] + NOISE
    rec = procs.start([executable('dsdm_driver', 'record'), '-o', str(bag), '--discovery-period',
                       '0.05', f'{ns}/dsdm/command', f'{ns}/dsdm/state', f'{ns}/dsdm/sim/truth'],
                      name='record')
    drv = procs.start([executable('dsdm_driver', 'node'), '--ros-args', '-r', f'__ns:={ns}',
                       '-p', 'driver.pacing:=feedback', '-p', 'driver.autostart:=false',
                       '-p', 'use_sim_time:=true', '-p', 'driver.feedback_wall_timeout:=30.0'],
                      name='driver')
    src = procs.start(source, name='source')
    wait_for(lambda: procs.log(rec).count('subscribed to') == 2, 60,
             what='the recorder to subscribe to dsdm/command and dsdm/state')
    probe = Probe(ns, {}, node_name='bag_lockstep_probe')
    try:
        wait_for(lambda: probe.node.count_subscribers(f'{ns}/dsdm/command') >= 2, 60,
                 what='the driver and the recorder on dsdm/command')
        for tid in (Transition.TRANSITION_CONFIGURE, Transition.TRANSITION_ACTIVATE):
            assert probe.change_state(f'{ns}/dsdm_driver', tid), procs.log(drv)
    finally:
        probe.close()
    # --wait-for /clock=2: the driver and the source follow /clock; a source that has not yet
    # discovered the new sim would miss the whole 0.35 s (wall) run. dsdm/sim/truth=1: the
    # recorder subscribes to it only once it sees the sim's publisher (once, in CI, run 1's bag
    # lacked the truth of the contact and the two reports differed)
    sim = procs.start([executable('dsdm_sim_node', 'node'), '--duration', f'{T0 + SPAN:.3f}',
                       '--wait-for', '/clock=2', '--wait-for', 'dsdm/sim/truth=1',
                       '--ros-args', '-r', f'__ns:={ns}', *sim_params],
                      name='sim')
    deadline = time.monotonic() + RUN_S
    while sim.poll() is None and time.monotonic() < deadline:
        time.sleep(0.1)
    if sim.poll() is None:
        for p in (sim, src, drv, rec):    # the sim first: SIGINT, it logs its summary
            procs.stop(p)
        raise _SimStuck(f'sim:\n{procs.log(sim)}\ndriver:\n{procs.log(drv)[-3000:]}')
    assert sim.returncode == 0, procs.log(sim)
    # the sim flushed at exit; the source and the driver flush theirs when they stop: then
    # nothing is in flight to the recorder, which drains its reader on SIGINT
    for p in (src, drv):
        procs.stop(p)
    assert procs.stop(rec) == 0, procs.log(rec)
    return procs.log(src)


def _lockstep_run_once_more(procs, ns, bag, source):
    """_lockstep_run(procs, ns, bag, source(ns)); after a _SimStuck, once more with fresh
    processes in the namespace ns + '_retry' and a fresh bag (a second one fails).
    Returns (the source's log, the namespace, the bag)."""
    try:
        return _lockstep_run(procs, ns, bag, source(ns)), ns, bag
    except _SimStuck as e:
        print(f'WARNING: the sim had not finished after {RUN_S:g} s, once more in a fresh '
              f'namespace:\n{e}', file=sys.stderr)
    ns, bag = ns + '_retry', bag.with_name(bag.name + '_retry')
    try:
        return _lockstep_run(procs, ns, bag, source(ns)), ns, bag
    except _SimStuck as e:
        raise AssertionError(f'the sim had not finished after {RUN_S:g} s, twice:\n{e}') \
            from None


def _states(bag, topic):
    """One State per sample, in order. (The driver stops after the sim, so the recording ends
    with the State it publishes on shutdown: deactivated, stamped like the last sample; it
    answers no sample and is left out.)"""
    from rclpy.serialization import deserialize_message

    from dsdm_driver.bag.reader import open_bag
    from dsdm_msgs.msg import State
    from tools.bag_msgs import plain
    out, seen = [], set()
    for m in open_bag(str(bag)).messages([topic]):
        s = plain(deserialize_message(m.data, State))
        key = (s['header']['stamp']['sec'], s['header']['stamp']['nanosec'])
        if key not in seen:
            seen.add(key)
            out.append(s)
    return out


def test_command_replay_into_driver_and_sim_in_lockstep_reproduces_state(procs, ros, namespace,
                                                                          tmp_path):
    """Run 1: the team's commander drives the pair (tau_d = 0 until T0, then 0.02 N*m in HS
    into the stiff object; the contact triggers the down-shift; seeded encoder noise) and
    everything is recorded. Run 2: a fresh pair in another namespace gets run 1's dsdm/command
    replayed with --follow-clock (and --remap). Tolerance: every dsdm/state sample of the run is
    bit-identical (NaN equals NaN) except the wall-clock self-measurements compute_time and
    cycle_period, and command_stale before T0: when the first command arrives depends on how
    fast the source discovers the new sim's /clock (wall time), the one thing the two runs do
    not share; until T0 the commanded torque is 0 either way."""
    import sys as _sys
    sched = tmp_path / 'schedule.yaml'
    sched.write_text(f'- {{t: 0.0, torque: 0.0, mode: 1}}\n- {{t: {T0}, torque: 0.02, mode: 1}}\n')
    _, a, bag1 = _lockstep_run_once_more(
        procs, f'{namespace}/a', tmp_path / 'run1',
        lambda ns: [_sys.executable, '-m', 'dsdm_sim_node.commander_node', '--schedule',
                    str(sched), '--wait-subscribers', '2', '--lead', '2.0', '--ros-args', '-r',
                    f'__ns:={ns}', '-p', 'use_sim_time:=true'])
    out, b, bag2 = _lockstep_run_once_more(
        procs, f'{namespace}/b', tmp_path / 'run2',
        lambda ns: [executable('dsdm_driver', 'replay'), str(bag1), '--topics',
                    f'{a}/dsdm/command', '--remap', f'{a}/dsdm/command:={ns}/dsdm/command',
                    '--follow-clock', '2.0', '--wait-for-subscribers', '30'])
    assert 'following /clock' in out, out
    s1, s2 = _states(bag1, f'{a}/dsdm/state'), _states(bag2, f'{b}/dsdm/state')
    stamp = (lambda s: s['header']['stamp']['sec'] + s['header']['stamp']['nanosec'] * 1e-9)
    assert stamp(s1[0]) == stamp(s2[0]) == 0.0
    assert len(s1) == len(s2) == int(round((T0 + SPAN) * 1000)) + 1
    assert [stamp(x) for x in s1] == [stamp(y) for y in s2]
    from dsdm_driver.bag.reader import open_bag
    for bag, ns in ((bag1, a), (bag2, b)):   # the whole truth too (the report uses it)
        n = sum(1 for _ in open_bag(str(bag)).messages([f'{ns}/dsdm/sim/truth']))
        assert n == len(s1), (bag.name, n, len(s1))
    same = (lambda x, y: x == y or (x != x and y != y))
    diffs = {}
    for x, y in zip(s1, s2):
        for k in x:
            if k in STATE_CLOCK_FIELDS or (k == 'command_stale' and stamp(x) < T0):
                continue
            if not same(x[k], y[k]):
                diffs.setdefault(k, []).append(stamp(x))
    assert diffs == {}, {k: (len(v), v[:5]) for k, v in diffs.items()}
    after1 = [s for s in s1 if stamp(s) >= T0 - 1e-9]
    # the experiment really happened: a contact-triggered down-shift after T0
    assert any(s['contact_detected'] for s in after1)
    assert all(s['torque_commanded'] == 0.02 and not s['command_stale'] for s in after1)
    assert any(s['phase'] == 2 and s['brake_engaged'] for s in after1[-50:])
    # report on the real bags: the same shift in both runs, and its figures are the ones the
    # bag's own messages give (the independent recomputation of test_bag_report)
    from dsdm_driver.bag.report import analyse
    from test_bag_report import _expected_from_messages
    r1, r2 = analyse(str(bag1)), analyse(str(bag2))
    late = [e for e in r1['downshifts'] if e['request_time'] >= T0]
    assert len(late) == 1 and late == [e for e in r2['downshifts'] if e['request_time'] >= T0]
    assert late[0]['outcome'] == 'engaged' and late[0]['trigger'] == 'contact'
    exp = [e for e in _expected_from_messages(bag1, a)[0]
           if e['request_time'] >= T0]
    for key in ('request_time', 'sync_time', 'engage_time', 'true_lock_time',
                'm1_speed_at_engagement', 'contact_time', 'contact_to_hf'):
        assert abs(late[0][key] - exp[0][key]) <= 1e-9, (key, late[0][key], exp[0][key])
    print(f'lockstep replay reproduced {len(s1)} states; contact -> HF '
          f'{late[0]["contact_to_hf"] * 1e3:.1f} ms')
