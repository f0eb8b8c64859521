"""Processes that tests and benchmarks start: one way to start, stop and measure them.

Starting and stopping is dsdm_sim_node.processes (what the experiment runner uses): its own
process group, output to a log file, SIGINT -> SIGTERM -> SIGKILL of the group; only processes
we started are signalled. Here: the test/ path for `python -m bench.x` / `tools.x`, the
executables as `ros2 run` finds them, and CPU figures from /proc.
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys

from dsdm_sim_node import processes as _processes

TEST_DIR = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
REPO = os.path.dirname(TEST_DIR)


def executable(package: str, exe: str) -> str:
    """Resolve an executable exactly as `ros2 run` does: <package prefix>/lib/<package>/<exe>."""
    from ament_index_python.packages import get_package_prefix
    return os.path.join(get_package_prefix(package), 'lib', package, exe)


def python_module(module: str, *args) -> list[str]:
    """The command line of `python -m module args` for a module under test/ (bench.*, tools.*);
    start it with `env()` so that test/ is on its path."""
    return [sys.executable, '-m', module, *[str(a) for a in args]]


def env(extra: dict | None = None) -> dict:
    """os.environ with test/ on PYTHONPATH (for python_module) and `extra`."""
    e = dict(os.environ)
    e['PYTHONPATH'] = TEST_DIR + (os.pathsep + e['PYTHONPATH'] if e.get('PYTHONPATH') else '')
    if extra:
        e.update(extra)
    return e


def start(args, log_path: str, extra_env: dict | None = None, append: bool = False,
          **kw) -> subprocess.Popen:
    """Start `args` in its own process group with test/ on PYTHONPATH (env()); output to
    `log_path` (dsdm_sim_node.processes.start)."""
    return _processes.start(args, log_path, env(extra_env), append, **kw)


def reap(p: subprocess.Popen, grace: float = 5.0, first=signal.SIGINT):
    """Stop a process we started and its process group (dsdm_sim_node.processes.reap)."""
    return _processes.reap(p, grace, first)


def kill(p: subprocess.Popen) -> None:
    """SIGKILL the group of a process we started (a crash, on purpose)."""
    try:
        os.killpg(p.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass


def cpu_seconds(pid: int) -> float:
    """User + system CPU of a process and its threads [s] (Linux /proc)."""
    with open(f'/proc/{pid}/stat') as f:
        fields = f.read().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


def host_cpu_ticks() -> tuple[int, int]:
    """(steal, total) CPU ticks of the whole machine so far (/proc/stat's first line): the time
    the hypervisor gave this VM's CPUs to someone else, and all of it; (0, 0) if unreadable."""
    try:
        with open('/proc/stat') as f:
            v = [int(x) for x in f.readline().split()[1:]]
    except (OSError, ValueError):
        return 0, 0
    return (v[7] if len(v) > 7 else 0), sum(v[:8])


def thread_cpu_seconds(pid: int) -> dict:
    """{thread name: user + system CPU [s]} of a process's threads (same names summed)."""
    ticks = os.sysconf('SC_CLK_TCK')
    out = {}
    for tid in os.listdir(f'/proc/{pid}/task'):
        try:
            with open(f'/proc/{pid}/task/{tid}/stat') as f:
                head, rest = f.read().rsplit(')', 1)
            name = head.split('(', 1)[1]
            fields = rest.split()
            out[name] = out.get(name, 0.0) + (int(fields[11]) + int(fields[12])) / ticks
        except (OSError, IndexError, ValueError):
            pass
    return out
