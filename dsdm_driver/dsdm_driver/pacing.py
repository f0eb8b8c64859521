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


LIBC = ctypes.CDLL(ctypes.util.find_library('c') or 'libc.so.6', use_errno=True)
_clock_nanosleep = LIBC.clock_nanosleep
_clock_nanosleep.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.POINTER(_Timespec),
                             ctypes.POINTER(_Timespec)]
_clock_nanosleep.restype = ctypes.c_int


def periods_per_publish(rate_hz: float, publish_hz: float) -> int:
    """A topic published at publish_hz from a loop at rate_hz: every N-th period (1 at or
    above the loop's rate); 0 = never (publish_hz <= 0)."""
    return 0 if publish_hz <= 0.0 else max(1, int(round(rate_hz / publish_hz)))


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
        """Percentiles of the window so far (at 1 Hz, may allocate), and a new window
        (atomic)."""
        with self._lock:
            k = min(self.n, self.size)
            per, com = self.periods[:k], self.computes[:k]
            self.n = self.idx = 0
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


# [periods] how late past its expected arrival a sample may be before a cycle runs without it:
# more than one, so that a drive whose own loop ran a period late (a sim on a busy host skips
# that period's sample and sends the next one) or a sample lost on the way costs no cycle of
# its own (a fallback then would be followed a fraction of a period later by the sample's
# cycle: two cycles for one sample, then one with two); and well under two, so that a silent
# drive is noticed within ~2 periods and the fallback grid keeps the control rate from there
PHASE_SLACK = 1.25


class PhaseLock:
    """Realtime pacing of the driver, locked to the drive's sample stream (README, "Pacing").

    A cycle runs when the drive's sample arrives: the next one is then expected one period
    later, and if it is not there by `slack` periods after that, a fallback cycle runs without
    it on the absolute-deadline grid (next += period, whole missed periods skipped and counted
    as in DeadlineLoop): before the drive answers, and while it is silent, the loop still runs
    at the control rate, so command and feedback timeouts keep their timing. Each cycle is
    counted by the number of fresh samples it consumed (`fresh`: 0, exactly 1, 2 or more);
    exactly one is the goal. No allocation per cycle.
    """

    def __init__(self, rate_hz: float, slack: float = PHASE_SLACK):
        self.period_ns = int(round(1e9 / rate_hz))
        self.slack_ns = int(round(slack * self.period_ns))
        self.deadline_ns = 0          # fallback: a cycle runs at this instant without a sample
        self.fresh = [0, 0, 0]        # cycles that consumed 0, 1, >= 2 fresh samples
        self.overruns = 0             # periods missed: skipped deadlines, samples not answered
        self.last_start_ns = 0
        self.last_period = math.nan   # [s] start-to-start of the last two cycles
        self.last_sample_ns = 0       # the last cycle that had a fresh sample
        self.gap_max_ns = 0           # longest time between cycles with a fresh sample
        self.window_gap_max_ns = 0    # the same since take_window_gap_max()
        self.wakeups = 0              # waits the loop made (several joints: ~1 per cycle)

    def start(self, now_ns: int) -> None:
        self.deadline_ns = now_ns + self.period_ns

    def take_window_gap_max(self) -> float:
        """[s] the longest feedback gap since the last call (diagnostics), and a new window."""
        g, self.window_gap_max_ns = self.window_gap_max_ns, 0
        return g * 1e-9

    def timeout_ns(self, now_ns: int) -> int:
        """How long to wait for a sample before the fallback cycle is due (0: due now)."""
        return max(0, self.deadline_ns - now_ns)

    def cycle(self, now_ns: int, samples: int) -> int:
        """A cycle starts at now_ns having taken `samples` fresh samples (0: the fallback);
        returns the periods missed since the last cycle."""
        period = self.period_ns
        if samples:
            missed = samples - 1                 # samples that arrived while we were busy
            self.deadline_ns = now_ns + period + self.slack_ns
            if self.last_sample_ns:
                gap = now_ns - self.last_sample_ns
                if gap > self.window_gap_max_ns:
                    self.window_gap_max_ns = gap
                    if gap > self.gap_max_ns:
                        self.gap_max_ns = gap
            self.last_sample_ns = now_ns
        else:
            late = now_ns - self.deadline_ns
            missed = late // period if late >= period else 0
            self.deadline_ns += (missed + 1) * period
        self.overruns += missed
        self.fresh[2 if samples >= 2 else samples] += 1
        if self.last_start_ns:
            self.last_period = (now_ns - self.last_start_ns) * 1e-9
        self.last_start_ns = now_ns
        return missed
