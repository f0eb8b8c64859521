"""A bare rclpy ping-pong between two processes: the ceiling of any lockstep pair here.

`ping` publishes std_msgs/UInt64 n on <ns>/ping and waits for n back on <ns>/pong; a child
process (`pong`) echoes. Two ways of receiving, both plain rclpy:
  executor  subscription callbacks run by a SingleThreadedExecutor (spin_once in ping, spin in
            pong): the baseline of every lockstep figure of `make bench`;
  waitset   raw subscriptions in a callback group no executor takes from, read through a reusable
            wait set, the bytes echoed as they are: what the sim node and the test responder do.

    python -m bench.pingpong [--mode executor|waitset|both] [--count N]

prints round trips/s and the round-trip p50/p99; `run_pingpong()` returns them as a dict (the
sim benchmark calls it in the same run as its own measurement).
"""
from __future__ import annotations

import argparse
import os
import signal
import struct
import subprocess
import sys
import time

from tools import processes as P

QOS_DEPTH = 10


def _qos():
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=QOS_DEPTH,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)


def _pong(ns: str, mode: str) -> None:

    import rclpy
    from rclpy.executors import ExternalShutdownException
    from std_msgs.msg import UInt64
    rclpy.init()
    node = rclpy.create_node('pong', namespace=ns)
    pub = node.create_publisher(UInt64, 'pong', _qos())
    try:
        if mode == 'executor':
            node.create_subscription(UInt64, 'ping', pub.publish, _qos())
            try:
                rclpy.spin(node)
            except (KeyboardInterrupt, ExternalShutdownException):
                pass
        else:
            from dsdm_driver.ros_io import PolledCallbackGroup, SignalStop, Waiter, take
            sub = node.create_subscription(UInt64, 'ping', lambda m: None, _qos(),
                                           callback_group=PolledCallbackGroup(), raw=True)
            guard = node.create_guard_condition(lambda: None)
            waiter = Waiter(node.context, [sub], guard)
            stop = SignalStop(guard)
            while stop.running:
                got = take(sub)
                if got is None:
                    waiter.wait(200_000_000)
                    continue
                pub.publish(got[0])
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


def _percentile(sorted_v, q):
    if not sorted_v:
        return float('nan')
    return sorted_v[min(len(sorted_v) - 1, max(0, int(round(q * (len(sorted_v) - 1)))))]


def run_pingpong(mode: str = 'executor', count: int = 5000, warmup: int = 500,
                 ns: str | None = None, timeout: float = 60.0) -> dict:
    """Start a pong process, do `warmup` + `count` round trips; return
    {'mode', 'round_trips', 'rate' [1/s], 'p50' [s], 'p99' [s]}."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from std_msgs.msg import UInt64
    ns = ns or f'/pingpong_{os.getpid()}_{mode}'
    child = subprocess.Popen(P.python_module('bench.pingpong', 'pong', '--ns', ns,
                                             '--mode', mode), stdin=subprocess.DEVNULL,
                             start_new_session=True, env=P.env())
    own_init = not rclpy.ok()
    if own_init:
        rclpy.init()
    node = rclpy.create_node('ping', namespace=ns)
    try:
        pub = node.create_publisher(UInt64, 'ping', _qos())
        rtts = []
        pc = time.perf_counter
        if mode == 'executor':
            # event-driven, as a plain rclpy node would do it: the pong callback sends the next
            # ping; the executor's spin does the waiting
            msg = UInt64()
            st = {'n': 0, 't': 0.0, 'left': 0, 'on': False}

            def cb(m):
                if not st['on'] or m.data != st['n']:
                    return
                now = pc()
                if st['left'] <= count:
                    rtts.append(now - st['t'])
                st['left'] -= 1
                if st['left'] <= 0:
                    st['on'] = False
                    return
                st['n'] += 1
                msg.data = st['n']
                st['t'] = pc()
                pub.publish(msg)
            node.create_subscription(UInt64, 'pong', cb, _qos())
            ex = SingleThreadedExecutor(context=node.context)
            ex.add_node(node)
            t_end = time.monotonic() + timeout
            while not rtts:                         # discovery: ping until the first answer
                if time.monotonic() > t_end:
                    raise RuntimeError(f'pingpong ({mode}): no answer from the pong process')
                st.update(n=st['n'] + 1, left=1, on=True)
                msg.data = st['n']
                st['t'] = pc()
                pub.publish(msg)
                end = time.monotonic() + 0.1
                while st['on'] and time.monotonic() < end:
                    ex.spin_once(timeout_sec=0.02)
            rtts.clear()
            st.update(n=st['n'] + 1, left=warmup + count, on=True)
            msg.data = st['n']
            t_start = pc()
            st['t'] = t_start
            pub.publish(msg)
            while st['on']:
                ex.spin_once(timeout_sec=1.0)
                if time.monotonic() > t_end + 60:
                    raise RuntimeError(f'pingpong ({mode}): stalled')
            # the rate over the measured part: the sum of its round trips
            wall_measured = sum(rtts)
        else:
            from dsdm_driver.ros_io import PolledCallbackGroup, Waiter, take
            sub = node.create_subscription(UInt64, 'pong', lambda m: None, _qos(),
                                           callback_group=PolledCallbackGroup(), raw=True)
            waiter = Waiter(node.context, [sub])
            pack = struct.Struct('<4sQ').pack

            def one(n, wait_s):
                pub.publish(pack(b'\x00\x01\x00\x00', n))
                end = time.monotonic() + wait_s
                while True:
                    m = take(sub)
                    if m is not None:
                        if struct.unpack_from('<Q', m[0], 4)[0] == n:
                            return True
                        continue
                    rem = end - time.monotonic()
                    if rem <= 0:
                        return False
                    waiter.wait(int(rem * 1e9))
            t_end = time.monotonic() + timeout
            n = 1
            while not one(n, 0.1):                  # discovery: ping until the first answer
                n += 1
                if time.monotonic() > t_end:
                    raise RuntimeError(f'pingpong ({mode}): no answer from the pong process')
            for _ in range(warmup):
                n += 1
                one(n, 1.0)
            t0 = pc()
            for _ in range(count):
                n += 1
                a = pc()
                if not one(n, 1.0):
                    raise RuntimeError(f'pingpong ({mode}): round trip {n} lost')
                rtts.append(pc() - a)
            wall_measured = pc() - t0
    finally:
        node.destroy_node()
        if own_init:
            rclpy.try_shutdown()
        P.reap(child, first=signal.SIGTERM)
    rtts.sort()
    return {'mode': mode, 'round_trips': len(rtts), 'rate': len(rtts) / wall_measured,
            'p50': _percentile(rtts, 0.50), 'p99': _percentile(rtts, 0.99)}


def format_result(r: dict) -> str:
    return (f"ping-pong {r['mode']:8s}: {r['rate']:7.0f} round trips/s   p50 "
            f"{r['p50'] * 1e6:6.0f} us   p99 {r['p99'] * 1e6:6.0f} us   ({r['round_trips']})")


def main(argv=None):
    ap = argparse.ArgumentParser(prog='python -m bench.pingpong',
                                 description=__doc__.split('\n\n')[0])
    ap.add_argument('role', nargs='?', default='ping', choices=('ping', 'pong'))
    ap.add_argument('--mode', default='both', choices=('executor', 'waitset', 'both'))
    ap.add_argument('--count', type=int, default=5000)
    ap.add_argument('--ns', default=None)
    a = ap.parse_args(argv)
    if a.role == 'pong':
        _pong(a.ns, a.mode)
        return 0
    modes = ('executor', 'waitset') if a.mode == 'both' else (a.mode,)
    for m in modes:
        print(format_result(run_pingpong(m, a.count)), flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
