"""Benchmark of the recorder at DSDM rates (not a test): `python -m bench.bag` (from test/).

A load process publishes 3 topics at 1 kHz each (dsdm/state State, dsdm/hw/feedback
ActuatorFeedback, dsdm/hw/effort ActuatorEffort, with the project QoS) on absolute deadlines.
Two runs, same load, same machine, one after the other:
  baseline  a process that only takes the same subscriptions raw (PolledCallbackGroup + Waiter +
            take, exactly the recorder's receive path) and drops the bytes;
  record    the `record` program writing the bag.
For each: CPU time of the receiving process over the publishing window (from /proc), messages,
and for the recorder the bag bytes. Reported: bytes/s, CPU % of one core, CPU µs per message,
and the recorder/baseline CPU ratio (absolute numbers on these shared 2-core VMs are noise; the
ratio is what to compare between versions).

    python -m bench.bag [--duration S] [--rate HZ] [--json]
`run_benchmark(duration, rate) -> dict` does the same for scripts.
The sub-commands `publish` and `take` are the two helper processes (also used by the tests).
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time

from tools import processes as P
from tools.processes import cpu_seconds as _cpu_seconds

TOPICS = ('dsdm/state', 'dsdm/hw/feedback', 'dsdm/hw/effort')


# ---- helper process: the load -------------------------------------------------------------

def _helper_node(name: str, ns: str):
    """(rclpy, a node, {'now': stopped}) for a helper process: rclpy without its signal
    handlers (our loops end on SIGINT / SIGTERM themselves)."""
    import rclpy
    from rclpy.signals import SignalHandlerOptions
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    stop = {'now': False}
    signal.signal(signal.SIGINT, lambda *_: stop.__setitem__('now', True))
    signal.signal(signal.SIGTERM, lambda *_: stop.__setitem__('now', True))
    return rclpy, rclpy.create_node(name, namespace=ns or '/'), stop


def publish_main(argv) -> int:
    p = argparse.ArgumentParser(prog='bench publish')
    p.add_argument('--ns', default='')
    p.add_argument('--rate', type=float, default=1000.0)
    p.add_argument('--duration', type=float, default=10.0)
    p.add_argument('--topics', type=int, default=3, choices=(1, 2, 3))
    p.add_argument('--wait-subscribers', type=float, default=30.0)
    a = p.parse_args(argv)
    from dsdm_msgs.msg import ActuatorEffort, ActuatorFeedback, State
    from dsdm_driver.pacing import DeadlineLoop
    from dsdm_driver.qos import HW_QOS, STATE_QOS
    rclpy, node, stop = _helper_node('dsdm_bag_load', a.ns)
    specs = [(State, TOPICS[0], STATE_QOS, 'feedback_sequence'),
             (ActuatorFeedback, TOPICS[1], HW_QOS, 'sequence'),
             (ActuatorEffort, TOPICS[2], HW_QOS, 'feedback_sequence')][:a.topics]
    pubs = [(node.create_publisher(t, name, q), t(), field, node.resolve_topic_name(name))
            for t, name, q, field in specs]
    deadline = time.monotonic() + a.wait_subscribers
    while time.monotonic() < deadline and not stop['now'] and not all(
            pub.get_subscription_count() > 0 for pub, *_ in pubs):
        time.sleep(0.01)
    time.sleep(0.2)   # let the discovery settle on the subscriber side too
    sent = {name: 0 for *_, name in pubs}
    loop = DeadlineLoop(a.rate)
    print('publishing', flush=True)
    t0 = time.monotonic()
    t_end = t0 + a.duration        # wall time: periods missed under load are skipped, not added
    loop.start()
    k = 0
    while time.monotonic() < t_end and not stop['now']:
        loop.wait()
        stamp_ns = time.time_ns()
        for pub, msg, field, name in pubs:
            setattr(msg, field, k)
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp_ns, 1_000_000_000)
            pub.publish(msg)
            sent[name] += 1
        k += 1
    elapsed = time.monotonic() - t0
    print(json.dumps({'sent': sent, 'cycles': k, 'overruns': loop.overruns,
                      'elapsed': elapsed}), flush=True)
    if not stop['now']:      # finished: let the reliable subscribers acknowledge the tail
        from rclpy.duration import Duration
        for pub, *_ in pubs:
            try:
                pub.wait_for_all_acked(Duration(seconds=5))
            except Exception:  # noqa: BLE001
                pass
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


# ---- helper process: the baseline receiver ------------------------------------------------

def take_main(argv) -> int:
    p = argparse.ArgumentParser(prog='bench take')
    p.add_argument('--ns', default='')
    p.add_argument('--topics', type=int, default=3)
    a = p.parse_args(argv)
    from dsdm_msgs.msg import ActuatorEffort, ActuatorFeedback, State
    from dsdm_driver.qos import reliable
    from dsdm_driver.ros_io import PolledCallbackGroup, Waiter
    rclpy, node, stop = _helper_node('dsdm_bag_take', a.ns)
    group = PolledCallbackGroup()
    qos = reliable(1000)
    subs = [node.create_subscription(t, name, lambda _m: None, qos, callback_group=group,
                                     raw=True)
            for t, name in zip((State, ActuatorFeedback, ActuatorEffort), TOPICS[:a.topics])]
    waiter = Waiter(node.context, subs)
    n = 0
    while not stop['now']:
        waiter.wait(100_000_000)
        for s in subs:
            h, t = s.handle, s.msg_type
            while True:
                got = h.take_message(t, True)
                if got is None:
                    break
                n += 1
    print(json.dumps({'taken': n}), flush=True)
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


# ---- the benchmark ------------------------------------------------------------------------

def _one_run(kind: str, duration: float, rate: float, workdir: str) -> dict:
    ns = f'/bench_{os.getpid()}_{kind}'
    bag = os.path.join(workdir, f'bench_{kind}')
    if kind == 'record':
        cmd = [P.executable('dsdm_driver', 'record'), '-o', bag] + [f'{ns}/{t}' for t in TOPICS]
    else:
        cmd = P.python_module('bench.bag', 'take', '--ns', ns)
    rx = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                          start_new_session=True, env=P.env())
    load = subprocess.Popen(P.python_module('bench.bag', 'publish', '--ns', ns, '--rate', rate,
                                            '--duration', duration),
                            stdout=subprocess.PIPE, text=True, start_new_session=True,
                            env=P.env())
    try:
        line = load.stdout.readline()
        if line.strip() != 'publishing':
            raise RuntimeError(f'load process did not start: {line!r}')
        c0, t0 = _cpu_seconds(rx.pid), time.monotonic()
        result = json.loads(load.stdout.readline())
        c1, t1 = _cpu_seconds(rx.pid), time.monotonic()   # the publishing window
        load.wait(30)                                      # (then the tail is acknowledged)
        time.sleep(0.5)
        os.killpg(rx.pid, signal.SIGINT)
        out, _ = rx.communicate(timeout=30)
    finally:
        for pr in (rx, load):
            P.kill(pr)
            pr.wait()
    sent = sum(result['sent'].values())
    run = {'sent': sent, 'publisher_overruns': result['overruns'],
           'window_s': t1 - t0, 'cpu_s': c1 - c0,
           'cpu_percent': 100.0 * (c1 - c0) / (t1 - t0),
           'cpu_us_per_message': 1e6 * (c1 - c0) / max(1, sent)}
    if kind == 'record':
        from dsdm_driver.bag.reader import open_bag
        d = open_bag(bag).describe()
        size = d['bag_size']
        run.update({'recorded': d['message_count'], 'bag_bytes': size,
                    'bytes_per_s': size / (t1 - t0), 'lost_reported': 'LOST' in out or
                    'were lost' in out})
    else:
        taken = [json.loads(x) for x in out.splitlines() if x.startswith('{')]
        run['taken'] = taken[-1]['taken'] if taken else None
    return run


def run_benchmark(duration: float = 10.0, rate: float = 1000.0) -> dict:
    """Baseline and recorder runs (see module doc); returns the figures as a dict."""
    workdir = tempfile.mkdtemp(prefix='dsdm_bag_bench_')
    try:
        base = _one_run('take', duration, rate, workdir)
        rec = _one_run('record', duration, rate, workdir)
    finally:
        shutil.rmtree(workdir, ignore_errors=True)
    return {'topics': len(TOPICS), 'rate_hz': rate, 'duration_s': duration,
            'baseline_take_only': base, 'recorder': rec,
            'recorder_vs_baseline_cpu': rec['cpu_s'] / base['cpu_s'] if base['cpu_s'] else None}


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] == 'publish':
        return publish_main(argv[1:])
    if argv and argv[0] == 'take':
        return take_main(argv[1:])
    p = argparse.ArgumentParser(prog='python -m bench.bag',
                                description='Recorder throughput and CPU at 3 x 1 kHz topics.')
    p.add_argument('--duration', type=float, default=10.0)
    p.add_argument('--rate', type=float, default=1000.0)
    p.add_argument('--json', action='store_true', help='print only the JSON result')
    a = p.parse_args(argv)
    r = run_benchmark(a.duration, a.rate)
    if a.json:
        print(json.dumps(r, indent=2))
        return 0
    b, c = r['baseline_take_only'], r['recorder']
    print(f'load: {r["topics"]} topics x {r["rate_hz"]:g} Hz for {r["duration_s"]:g} s '
          f'({c["sent"]} messages sent to the recorder, {b["sent"]} to the baseline)')
    print(f'baseline (raw take only): CPU {b["cpu_percent"]:.1f} % of a core, '
          f'{b["cpu_us_per_message"]:.1f} us/message, taken {b["taken"]}')
    print(f'recorder: CPU {c["cpu_percent"]:.1f} % of a core, {c["cpu_us_per_message"]:.1f} '
          f'us/message, {c["bytes_per_s"] / 1e3:.1f} kB/s, recorded {c["recorded"]} of '
          f'{c["sent"]}{" (LOSS REPORTED)" if c["lost_reported"] else ""}')
    print(f'recorder / baseline CPU: {r["recorder_vs_baseline_cpu"]:.2f}')
    print(json.dumps(r))
    return 0


if __name__ == '__main__':
    sys.exit(main())
