"""Test helper: how late does a sleeping process on this machine wake up? (the baseline for
timing assertions; these VMs stall every process for tens of ms under load).

Usage: bag_wakeup_probe.py SECONDS [PERIOD_MS]  -> one JSON line [ns]: lateness p50, p99, max
and interval_p99 (p99 of |lateness[i] - lateness[i-1]|, the error of the interval between two
consecutive wake-ups, i.e. the statistic the replay timing test bounds).
Same sleep as the replayer: clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME) via pacing.py.
"""
import json
import sys
import time

from dsdm_driver.pacing import sleep_until_ns


def main():
    seconds = float(sys.argv[1])
    period = int(float(sys.argv[2]) * 1e6) if len(sys.argv) > 2 else 2_500_000
    late = []
    t0 = time.monotonic_ns()
    for i in range(int(seconds * 1e9 / period)):
        target = t0 + (i + 1) * period
        sleep_until_ns(target)
        late.append(time.monotonic_ns() - target)
    steps = sorted(abs(b - a) for a, b in zip(late, late[1:]))
    late.sort()
    n = len(late)
    print(json.dumps({'p50': late[n // 2], 'p99': late[min(n - 1, int(0.99 * n))],
                      'max': late[-1], 'n': n,
                      'interval_p99': steps[min(len(steps) - 1, int(0.99 * len(steps)))]}),
          flush=True)


if __name__ == '__main__':
    main()
