"""Absolute-deadline pacing for the 1 kHz loops (no ROS imports).

`DeadlineLoop.wait()` sleeps until the next deadline with clock_nanosleep(CLOCK_MONOTONIC,
TIMER_ABSTIME) (ctypes releases the GIL while it sleeps), then advances the deadline by one
period: next += period. If the loop is late by whole periods, those periods are skipped (not
run in a burst) and counted as overruns. It also keeps the measured period and the compute time
of the last cycle, and running statistics for diagnostics, without allocating per cycle.
"""
from __future__ import annotations

import ctypes
import ctypes.util
import math
import threading
import time

CLOCK_MONOTONIC = 1
TIMER_ABSTIME = 1


class _Timespec(ctypes.Structure):
    _fields_ = [('tv_sec', ctypes.c_long), ('tv_nsec', ctypes.c_long)]


_libc = ctypes.CDLL(ctypes.util.find_library('c') or 'libc.so.6', use_errno=True)
_clock_nanosleep = _libc.clock_nanosleep
_clock_nanosleep.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.POINTER(_Timespec),
                             ctypes.POINTER(_Timespec)]
_clock_nanosleep.restype = ctypes.c_int


def sleep_until_ns(deadline_ns: int, _ts=_Timespec()) -> None:
    """Sleep until CLOCK_MONOTONIC reaches deadline_ns (time.monotonic_ns() scale)."""
    _ts.tv_sec, _ts.tv_nsec = divmod(deadline_ns, 1_000_000_000)
    while _clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, ctypes.byref(_ts), None) == 4:
        pass  # EINTR: a signal arrived; sleep on until the deadline


class LoopStats:
    """Running period / compute-time statistics over a window, in a preallocated ring.

    The control thread adds; the diagnostics (another thread) take the window's summary and
    start a new window in one locked step (`take_summary`), so no sample is torn or lost."""

    def __init__(self, size: int = 4096):
        self.size = size
        self.periods = [0.0] * size
        self.computes = [0.0] * size
        self.n = 0            # samples written since the last reset()
        self.idx = 0
        self._lock = threading.Lock()

    def add(self, period_s: float, compute_s: float) -> None:
        with self._lock:
            i = self.idx
            self.periods[i] = period_s
            self.computes[i] = compute_s
            self.idx = (i + 1) % self.size
            self.n += 1

    def take_summary(self, late_threshold_s: float) -> dict:
        """summary() of the window so far, and a new window (atomic)."""
        with self._lock:
            k = min(self.n, self.size)
            per, com = self.periods[:k], self.computes[:k]
            self.n = self.idx = 0
        return self._summary(per, com, late_threshold_s)

    def summary(self, late_threshold_s: float) -> dict:
        """Percentiles of the window (called at 1 Hz, may allocate)."""
        with self._lock:
            k = min(self.n, self.size)
            per, com = self.periods[:k], self.computes[:k]
        return self._summary(per, com, late_threshold_s)

    @staticmethod
    def _summary(per, com, late_threshold_s: float) -> dict:
        k = len(per)
        if k == 0:
            return {'samples': 0}
        per = sorted(per)
        com = sorted(com)

        def pct(v, q):
            return v[min(len(v) - 1, int(math.ceil(q * len(v))) - 1)]
        return {
            'samples': k,
            'period_mean': sum(per) / k,
            'period_p50': pct(per, 0.50), 'period_p99': pct(per, 0.99), 'period_max': per[-1],
            'period_std': math.sqrt(max(0.0, sum(x * x for x in per) / k - (sum(per) / k) ** 2)),
            'late_fraction': sum(1 for x in per if x > late_threshold_s) / k,
            'compute_p50': pct(com, 0.50), 'compute_p99': pct(com, 0.99), 'compute_max': com[-1],
        }

    def reset(self) -> None:
        with self._lock:
            self.n = 0
            self.idx = 0


class DeadlineLoop:
    """next += period; sleep until next; skip and count whole missed periods."""

    def __init__(self, rate_hz: float):
        self.period_ns = int(round(1e9 / rate_hz))
        self.next_ns = 0
        self.overruns = 0          # missed periods since start
        self.cycles = 0
        self.last_start_ns = 0
        self.last_period = math.nan  # [s] start-to-start of the last two cycles

    def start(self) -> None:
        self.next_ns = time.monotonic_ns() + self.period_ns

    def wait(self) -> int:
        """Sleep until the next deadline; return the number of periods skipped (0 normally)."""
        now = time.monotonic_ns()
        skipped = 0
        if now > self.next_ns:
            # late: drop every deadline already passed except the one we run now
            skipped = (now - self.next_ns) // self.period_ns
            self.next_ns += skipped * self.period_ns
            self.overruns += skipped
        else:
            sleep_until_ns(self.next_ns)
        start = time.monotonic_ns()
        if self.last_start_ns:
            self.last_period = (start - self.last_start_ns) * 1e-9
        self.last_start_ns = start
        self.next_ns += self.period_ns
        self.cycles += 1
        return skipped
