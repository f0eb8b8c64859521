"""DDS-level fuzzing of the driver node (issue 7), integration tier.

A real driver process (feedback pacing, autostart) is fed, from this process, with
  - random bytes published as raw CDR on dsdm/command and on dsdm/hw/feedback;
  - valid Command messages with random field values (NaN / inf / huge / tiny torques, any mode
    0..255, any impulse, stamps in the past, now, the future and far beyond COMMAND_MAX_LEAD);
  - malformed ActuatorFeedback sequences (raw CDR built with struct): gaps, repeats, reordered
    and restarted sequence numbers, NaN / inf / 1e300 angles and velocities, encoder jumps,
    stuck readings, random brake / drive flags, garbage stamps;
and every effort it publishes is decoded and checked: finite torques within the limits, a
disabled effort has zero torque. At the end the process is alive, its control loop still
answers a clean sample, and nothing was logged as a traceback or a stopped loop.
Inputs are seeded (random.Random(7)); only the DDS timing varies between runs.
"""
from __future__ import annotations

import math
import random
import time

import pytest

from conftest import executable, wait_for

rclpy = pytest.importorskip('rclpy')

pytestmark = pytest.mark.integration

N_RAW_COMMANDS = 400
N_COMMANDS = 600
N_FEEDBACK = 1200
ANSWER_WAIT = 0.010          # [s wall] how long one feedback sample waits for its answer


def _weird_float(rng):
    return rng.choice([math.nan, math.inf, -math.inf, 1e300, -1e300, 0.0, -0.0, 5e-324,
                       rng.uniform(-0.05, 0.05), rng.uniform(-1e6, 1e6)])


def test_driver_survives_garbage_and_keeps_its_efforts_within_limits(procs, namespace, ros):
    from dsdm_msgs.msg import ActuatorEffort, ActuatorFeedback, Command
    from tools.probe import Probe
    from dsdm_sim_node.sim_params import load_defaults
    from dsdm_driver.qos import HW_QOS
    from dsdm_driver.cdr import EFFORT, FEEDBACK

    def unpack_effort(b):
        got = EFFORT.unpack(b)
        return None if got is None else got[1]

    def pack_feedback(sec, nsec, seq, p1, w1, p2, w2, brake, sensed, drive):
        # a drive that has applied the driver's efforts (effort_sequence >= 0)
        return FEEDBACK.pack(sec * 1_000_000_000 + nsec, FEEDBACK.ordered(
            sequence=seq, m1_position=p1, m1_velocity=w1, m2_position=p2, m2_velocity=w2,
            brake_engaged=brake, brake_sensed=sensed, drive_enabled=drive, effort_sequence=0,
            m1_current=math.nan, m2_current=math.nan))
    _, dp, _ = load_defaults()
    rng = random.Random(7)
    driver = procs.start([executable('dsdm_driver', 'node'), '--ros-args', '-r',
                          f'__ns:={namespace}', '-p', 'driver.pacing:=feedback',
                          '-p', 'driver.feedback_wall_timeout:=60.0'], name='driver')
    pr = Probe(namespace, {'effort': (ActuatorEffort, 'dsdm/hw/effort', HW_QOS)},
               clock_topic='effort')
    fb_pub = pr.node.create_publisher(ActuatorFeedback, 'dsdm/hw/feedback', HW_QOS)
    try:
        wait_for(lambda: fb_pub.get_subscription_count() > 0 and
                 pr.cmd_pub.get_subscription_count() > 0 and
                 pr.subs['effort'].get_publisher_count() > 0, 60, what='the driver')
        answered = {}

        def efforts_for(seq):
            return [b for _, b in pr.raw['effort'] if unpack_effort(b) and
                    unpack_effort(b)[0] == seq]

        def send_feedback(seq, stamp, values, flags, wait=True):
            sec, nsec = stamp
            data = pack_feedback(sec, nsec, seq, *values, *flags)
            n0 = pr.count('effort')
            fb_pub.publish(data)
            if wait:
                deadline = time.monotonic() + ANSWER_WAIT
                while time.monotonic() < deadline and pr.count('effort') == n0:
                    time.sleep(0.0005)
            answered[seq] = pr.count('effort') > n0

        # a clean start: the driver activates on a plant at rest
        q1 = q2 = 0.0
        seq = 0
        deadline = time.monotonic() + 60.0
        while pr.count('effort') < 20 and time.monotonic() < deadline:
            send_feedback(seq, (0, seq * 1_000_000), (q1, 0.0, q2, 0.0), (False, True, True))
            seq += 1
        assert pr.count('effort') >= 20, procs.log(driver)[-2000:]
        # garbage commands, raw
        for _ in range(N_RAW_COMMANDS):
            n = rng.choice([0, 1, 3, 4, 8, 12, 16, 24, 36, 40, 64, 300])
            b = bytes(rng.randrange(256) for _ in range(n))
            if n >= 4 and rng.random() < 0.6:
                b = b'\x00\x01\x00\x00' + b[4:]                 # a valid encapsulation
            pr.cmd_pub.publish(b)
        # commands with random field values, and feedback sequences
        m = Command()
        kinds = ['next'] * 6 + ['gap', 'repeat', 'reorder', 'restart', 'huge_seq', 'garbage']
        for i in range(N_FEEDBACK):
            if i % 2 == 0 and i // 2 < N_COMMANDS:
                m.torque = _weird_float(rng) if rng.random() < 0.5 else rng.uniform(-0.03, 0.03)
                m.mode = rng.choice([1, 2, 1, 2, 0, 3, 255, rng.randrange(256)])
                m.expected_impulse = _weird_float(rng)
                m.header.stamp.sec = rng.choice([0, 0, 1, seq // 1000, 2**31 - 1,
                                                 rng.randrange(2**31)])
                m.header.stamp.nanosec = rng.randrange(10**9)
                pr.cmd_pub.publish(m)
            kind = rng.choice(kinds)
            if kind == 'garbage':
                fb_pub.publish(bytes(rng.randrange(256) for _ in range(rng.randrange(80))))
                continue
            if kind == 'next':
                seq += 1
            elif kind == 'gap':
                seq += rng.randrange(2, 50)
            elif kind == 'reorder':
                seq = max(0, seq - rng.randrange(1, 5))
            elif kind == 'restart':
                seq = rng.randrange(3)
            elif kind == 'huge_seq':
                seq = rng.choice([2**63, 2**64 - 1, seq + 10**9])
            w1 = rng.choice([0.0, rng.uniform(-30, 30), rng.uniform(-600, 600),
                             _weird_float(rng)])
            w2 = rng.choice([0.0, rng.uniform(-30, 30), rng.uniform(-600, 600),
                             _weird_float(rng)])
            if math.isfinite(w1):
                q1 += w1 * 1e-3
            if math.isfinite(w2):
                q2 += w2 * 1e-3
            p1 = rng.choice([q1] * 6 + [q1 + 2.0, math.nan, 1e300, -math.inf])
            p2 = rng.choice([q2] * 6 + [q2 - 3.0, math.nan, 1e300, math.inf])
            stamp = rng.choice([(0, (seq % 1000) * 10**6), (rng.randrange(2**31),
                                                            rng.randrange(10**9)), (0, 0)])
            flags = (rng.random() < 0.3, rng.random() < 0.8, rng.random() < 0.9)
            send_feedback(seq if seq < 2**64 else 2**64 - 1, stamp, (p1, w1, p2, w2), flags,
                          wait=rng.random() < 0.7)
            if seq >= 2**63:
                seq = rng.randrange(10**6)
        # the driver is alive and its loop still answers a clean sample
        assert driver.poll() is None, procs.log(driver)
        last_seq = 2**62 + 12345
        deadline = time.monotonic() + 10.0
        while not efforts_for(last_seq) and time.monotonic() < deadline:
            fb_pub.publish(pack_feedback(5, 0, last_seq, 0.0, 0.0, 0.0, 0.0, True, True,
                                             True))
            time.sleep(0.05)
            last_seq += 1
            if efforts_for(last_seq - 1):
                break
        assert any(efforts_for(s) for s in range(2**62 + 12345, last_seq + 1)), \
            procs.log(driver)[-3000:]
        # every effort ever published: finite, within limits, zero torque when disabled
        checked = 0
        for _, b in pr.raw['effort']:
            e = unpack_effort(b)
            assert e is not None
            _seq, t1, t2, brake, enable = e
            assert math.isfinite(t1) and math.isfinite(t2), e
            assert abs(t1) <= dp.m1_torque_limit * (1 + 1e-12), e
            assert abs(t2) <= dp.m2_torque_limit * (1 + 1e-12), e
            if not enable:
                assert t1 == 0.0 and t2 == 0.0 and brake, e
            checked += 1
        n_answered = sum(1 for v in answered.values() if v)
        print(f'  {N_RAW_COMMANDS} raw + {N_COMMANDS} random commands, {N_FEEDBACK} feedback '
              f'samples ({n_answered} answered); {checked} efforts checked')
        assert checked > 300
    finally:
        pr.close()
    assert procs.stop(driver) == 0
    log = procs.log(driver)
    assert 'Traceback' not in log and 'control loop stopped' not in log, log[-3000:]
    assert 'rejected input' in log                 # it counted and warned (throttled)
