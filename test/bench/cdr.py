"""Benchmark of the CDR codec of the 1 kHz path (dsdm_driver/cdr.py) against rclpy.

    python -m bench.cdr [--n 20000]          (from test/, after env.sh)

Per message, in this process, the same content both ways:
  State out     codec: conversions.pack_state (the values by name from a real controller's
                output and counters, one struct.pack) vs rclpy: filling a generated State
                message field by field from the same output and serialize_message;
  Effort out    codec: pack_effort vs rclpy: filling ActuatorEffort and serialize_message;
  Feedback in   codec: conversions.unpack_feedback vs rclpy: deserialize_message (and reading
                the fields the controller takes).
Each figure is the median of 5 rounds of --n messages, in microseconds per message; the ratio
rclpy / codec is the result (absolute numbers on these shared VMs are noise).
"""
from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
import time

from rclpy.serialization import deserialize_message, serialize_message

from dsdm_driver import conversions as cv
from dsdm_driver.controller import ShiftController
from dsdm_msgs.msg import ActuatorEffort, ActuatorFeedback, State
from dsdm_sim_node.sim_params import load_defaults


def _controller():
    pp, dp, _ = load_defaults()
    c = ShiftController(pp, dp)
    for i in range(20):
        c.set_feedback(i * 1e-3, 0.01 * i, 10.0, 0.0, 0.0, False, True, True, i)
        c.submit_command(i * 1e-3, math.nan, 0.01, 1)
        c.step(i * 1e-3, True)
    return c


def _fill_state(msg, src):
    for name in cv.STATE.fields:
        setattr(msg, name, getattr(src.out, name) if hasattr(src.out, name) else
                getattr(src.counters, name) if name in src.counters.__slots__ else
                getattr(src.loop, name))
    msg.fault = src.out.fault


def _rate(fn, n: int, rounds: int = 5) -> float:
    """Median over `rounds` of the time per call [us]."""
    per = []
    for _ in range(rounds):
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        per.append((time.perf_counter() - t0) / n * 1e6)
    return statistics.median(per)


def run_cdr_bench(n: int = 20000) -> dict:
    c = _controller()
    loop = cv.LoopFigures()
    src = cv.StateSource(c, loop)
    out = c.out
    state, effort = State(), ActuatorEffort()
    fb_bytes = serialize_message(ActuatorFeedback(sequence=7, m1_position=0.1, m1_velocity=2.0))

    def rclpy_state():
        _fill_state(state, src)
        state.header.stamp.sec, state.header.stamp.nanosec = 1, 2
        return serialize_message(state)

    def rclpy_effort():
        for name in cv.EFFORT.fields:
            setattr(effort, name, getattr(out, name))
        effort.header.stamp.sec, effort.header.stamp.nanosec = 1, 2
        return serialize_message(effort)

    def rclpy_feedback():
        m = deserialize_message(fb_bytes, ActuatorFeedback)
        return (m.sequence, m.m1_position, m.m1_velocity, m.m2_position, m.m2_velocity,
                m.brake_engaged, m.brake_sensed, m.drive_enabled)

    res = {}
    for name, ours, theirs in (
            ('state_out', lambda: cv.pack_state(src, 1_000_000_002), rclpy_state),
            ('effort_out', lambda: cv.pack_effort(out, 1_000_000_002), rclpy_effort),
            ('feedback_in', lambda: cv.unpack_feedback(fb_bytes), rclpy_feedback)):
        a, b = _rate(ours, n), _rate(theirs, n)
        res[name] = {'codec_us': a, 'rclpy_us': b, 'rclpy_over_codec': b / a}
    # the same bytes either way (what the test checks too, here on the benchmark's message)
    assert deserialize_message(cv.pack_state(src, 5), State).phase == out.phase
    return res


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog='python -m bench.cdr', description=__doc__.split('\n\n')[0])
    ap.add_argument('--n', type=int, default=20000, help='messages per round (default 20000)')
    a = ap.parse_args(argv)
    r = run_cdr_bench(a.n)
    for name, v in r.items():
        print(f'{name:12s} codec {v["codec_us"]:6.2f} us   rclpy {v["rclpy_us"]:6.2f} us   '
              f'rclpy / codec {v["rclpy_over_codec"]:5.1f}x')
    print(json.dumps(r))
    return 0


if __name__ == '__main__':
    sys.exit(main())
