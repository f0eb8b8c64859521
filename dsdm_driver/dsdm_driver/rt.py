"""Real-time scheduling of a 1 kHz thread, like ros2_control's controller_manager (no ROS).

`apply_to_this_thread(priority, cpus, lock_memory)` gives the calling thread SCHED_FIFO at
`priority` (1..99; 0 = leave it to the normal scheduler), pins it to `cpus` (a set of CPU
numbers; empty = all) and, with `lock_memory`, locks the process's memory (mlockall: no page
fault in the loop). Linux applies sched_setscheduler and sched_setaffinity with pid 0 to the
calling thread only, so the executor's thread and DDS's stay as they are; `pin_process(cpus)`
moves every thread of the process (what `go_realtime` does with its `cpus`). What cannot be done
(no permission: an unprivileged user without CAP_SYS_NICE or an rtprio limit; a CPU that does
not exist) is returned as one sentence per problem, to be logged once; nothing raises.
controller_manager's default priority is 50; `chrt -f 50` does the same from outside.
"""
from __future__ import annotations

import ctypes
import errno
import os
import sys

__all__ = ['go_realtime', 'freeze_heap', 'apply_to_this_thread', 'raise_process_threads',
           'parse_cpus', 'pin_process',
           'current_policy', 'describe_this_thread', 'RECEPTION_THREADS']

# Fast DDS's shared-memory reception threads ('dds.shm.<port>'; not the port watchdog
# 'dds.shm.wdog'): they take each sample from the shared-memory port and wake the wait set, so
# every feedback (driver) and every effort (drive) passes through one of them. Left to the
# normal scheduler, a busy computer delays them by whole time slices (tens of ms; README,
# "Real-time scheduling").
RECEPTION_THREADS = 'dds.shm.'
_NOT_RECEPTION = ('dds.shm.wdog',)
# A real-time thread that wakes while another thread holds the GIL waits until the holder lets
# go: at the latest after Python's switch interval, 5 ms by default, a whole feedback timeout
# on a 1 kHz loop. 0.5 ms bounds that wait (at the cost of more GIL hand-overs, microseconds).
GIL_SWITCH_INTERVAL_S = 0.0005

_MCL_CURRENT, _MCL_FUTURE = 1, 2

# The CPUs this process may run on as it was started (taskset, a cgroup's cpuset): what
# pin_process(set()) goes back to after an earlier pin, and what a requested set must be in.
_STARTED_ON = frozenset(os.sched_getaffinity(0))
_pinned = False


def parse_cpus(text: str) -> set[int]:
    """'' -> set() (all CPUs); '1' / '0,2' / '0-3' -> {1} / {0, 2} / {0, 1, 2, 3}. ValueError
    with the reason on anything else."""
    out: set[int] = set()
    for part in (p.strip() for p in text.split(',') if p.strip()):
        lo, dash, hi = part.partition('-')
        if not lo.isdigit() or (dash and not hi.isdigit()):
            raise ValueError(f'{part!r} is not a CPU number or range (e.g. "1", "0,2", "0-3")')
        a, b = int(lo), int(hi) if hi else int(lo)
        if b < a:
            raise ValueError(f'{part!r}: the range is reversed')
        out.update(range(a, b + 1))
    return out


def current_policy() -> tuple[str, int]:
    """(policy name, priority) of the calling thread."""
    pol = os.sched_getscheduler(0)
    names = {os.SCHED_OTHER: 'SCHED_OTHER', os.SCHED_FIFO: 'SCHED_FIFO',
             os.SCHED_RR: 'SCHED_RR'}
    return names.get(pol, str(pol)), os.sched_getparam(0).sched_priority


def freeze_heap() -> None:
    """Leave every object alive now (modules, the node, the message types: ~34,000 objects)
    out of all later garbage collections (gc.freeze). A full collection scans them otherwise,
    and it holds the GIL while it does: 18.6 ms measured here, every thread of the process
    stopped, a whole feedback timeout. After the freeze it takes well under a millisecond.
    Call once start-up is done, before the 1 kHz loop."""
    import gc
    gc.collect()
    gc.freeze()


def describe_this_thread() -> str:
    """The calling thread's scheduling in words, for /diagnostics, e.g. 'SCHED_FIFO 50, CPUs
    0-1, memory locked'."""
    pol, prio = current_policy()
    cpus = sorted(os.sched_getaffinity(0))
    span = _span(cpus)
    locked = False
    try:
        with open('/proc/self/status') as f:
            for line in f:
                if line.startswith('VmLck:'):
                    locked = int(line.split()[1]) > 0
    except (OSError, ValueError, IndexError):
        pass
    return (f'{pol}{f" {prio}" if prio else ""}, CPUs {span}, memory '
            f'{"locked" if locked else "not locked"}')


OTHER_THREADS_PRIORITY = 1   # SCHED_FIFO of the process's other threads


def go_realtime(priority: int, cpus: set[int], lock_memory: bool) -> list[str]:
    """What a 1 kHz loop's thread does once before its loop (the driver's control thread,
    the realtime sim's): freeze the heap, the whole process onto `cpus`, its own scheduling,
    then the threads it depends on. Returns the problems (empty: all applied), to be logged
    once."""
    freeze_heap()
    problems = pin_process(cpus)
    own = apply_to_this_thread(priority, set(), lock_memory)
    return problems + (own or raise_process_threads(priority))


def pin_process(cpus: set[int]) -> list[str]:
    """Every thread of this process onto `cpus` (sched_setaffinity per thread of
    /proc/self/task, listed again until no new thread shows; a thread started later inherits
    its creator's CPUs, so the middleware's later threads follow). Why the whole process: on
    this 2-vCPU VM a driver whose threads (control loop, sender, Fast DDS reception) wake each
    other on one CPU, with the sim on the other, takes about a fifth less CPU than the same
    processes left to the scheduler, whose cross-CPU wake-ups are inter-processor interrupts,
    VM exits here (README, "Benchmarks").
    Empty `cpus`: nothing, or, after an earlier pin, back to the CPUs the process started on.
    CPUs the process may not use (not on this machine, outside its taskset / cpuset) are left
    out with a problem sentence; none left: nothing pinned. Returns the problems."""
    global _pinned
    if not cpus and not _pinned:
        return []
    problems = []
    target = set(cpus) & _STARTED_ON if cpus else set(_STARTED_ON)
    if cpus and target != set(cpus):
        problems.append(f'CPU affinity {_span(sorted(cpus))}: CPU(s) '
                        f'{_span(sorted(set(cpus) - _STARTED_ON))} not available to this process '
                        f'(it may run on {_span(sorted(_STARTED_ON))})' +
                        ('' if target else '; not pinned'))
        if not target:
            return problems
    # Until a listing shows no thread not yet moved: a thread its creator started while this
    # loop ran (cloned with the old CPUs, listed too late) is only in the next listing; once
    # a listing holds only moved threads, any later one was started by a moved thread and
    # inherits. One pass missed such a thread now and then (CI, test_robot).
    moved = set()
    while True:
        try:
            tids = set(os.listdir('/proc/self/task')) - moved
        except OSError as e:
            return problems + [f'/proc/self/task: {e.strerror}']
        if not tids:
            break
        for tid in tids:
            try:
                os.sched_setaffinity(int(tid), target)
            except ProcessLookupError:
                pass                           # ended meanwhile
            except OSError as e:
                return problems + [f'CPU affinity {_span(sorted(target))}: {e.strerror}']
        moved |= tids
    _pinned = bool(cpus)
    return problems


def _span(cpus: list[int]) -> str:
    """[0, 1, 2, 5] -> '0-2,5'."""
    out, i = [], 0
    while i < len(cpus):
        j = i
        while j + 1 < len(cpus) and cpus[j + 1] == cpus[j] + 1:
            j += 1
        out.append(str(cpus[i]) if i == j else f'{cpus[i]}-{cpus[j]}')
        i = j + 1
    return ','.join(out)


def raise_process_threads(priority: int) -> list[str]:
    """The rest of this process onto SCHED_FIFO, once the loop's own thread has it:

      - the middleware's reception threads (RECEPTION_THREADS) get `priority` (their CPUs
        are the process's: pin_process):
        every sample the loop waits for passes through one of them;
      - every other thread still on the normal scheduler (the executor's, Fast DDS's event,
        discovery and writer threads) gets OTHER_THREADS_PRIORITY: above every normal
        process, below the loop. Each of them at times holds what the loop needs next: the
        GIL, or a DataWriter's mutex (a write waits for it while the event thread sends a
        heartbeat). Preempted by another process while holding it, it stalled the loop by
        5 to 140 ms here while processes started nearby (README, "Real-time scheduling").
    Returns the problems (empty: done)."""
    if priority <= 0:
        return []
    try:
        tids = os.listdir('/proc/self/task')
    except OSError as e:
        return [f'/proc/self/task: {e.strerror}']
    for tid in tids:
        t = int(tid)
        try:
            with open(f'/proc/self/task/{tid}/comm') as f:
                name = f.read().strip()
            if os.sched_getscheduler(t) != os.SCHED_OTHER:
                continue                   # the loop's threads, or already done
            reception = name.startswith(RECEPTION_THREADS) and name not in _NOT_RECEPTION
            os.sched_setscheduler(t, os.SCHED_FIFO, os.sched_param(
                priority if reception else min(priority, OTHER_THREADS_PRIORITY)))
        except PermissionError:
            return ['SCHED_FIFO for the process\'s other threads not permitted']
        except (OSError, ValueError):
            continue                       # ended meanwhile
    return []


def apply_to_this_thread(priority: int, cpus: set[int], lock_memory: bool) -> list[str]:
    """Apply what is asked (module doc); the problems, as sentences (empty: all applied)."""
    problems = []
    if priority > 0:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
            sys.setswitchinterval(min(sys.getswitchinterval(), GIL_SWITCH_INTERVAL_S))
        except PermissionError:
            problems.append(f'SCHED_FIFO priority {priority} not permitted (needs root, '
                            'CAP_SYS_NICE or an rtprio limit: /etc/security/limits.conf); the '
                            'loop runs with the normal scheduler')
        except OSError as e:
            problems.append(f'SCHED_FIFO priority {priority}: {e.strerror}')
    if cpus:
        try:
            os.sched_setaffinity(0, cpus)
        except OSError as e:
            problems.append(f'CPU affinity {sorted(cpus)}: {e.strerror} (this machine has CPUs '
                            f'0-{(os.cpu_count() or 1) - 1})')
    if lock_memory:
        from .pacing import LIBC                # loaded once, by the pacing module
        if LIBC.mlockall(_MCL_CURRENT | _MCL_FUTURE) != 0:
            err = ctypes.get_errno()
            problems.append('mlockall: ' + (os.strerror(err) if err != errno.EPERM else
                                            'not permitted (needs CAP_IPC_LOCK or a memlock '
                                            'limit)'))
    return problems
