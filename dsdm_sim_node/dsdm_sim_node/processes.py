"""Processes that the experiment runner (and the tests and benchmarks) start: one way to start
and stop them (no ROS imports).

Every process runs in its own session (process group), its output goes to a log file, and
`reap()` stops it and everything in its group: SIGINT (a node publishes its fail-safe and
flushes), then SIGTERM, then SIGKILL, each after a grace period. Only processes started here
are signalled, by the PID of their group leader.
"""
from __future__ import annotations

import os
import signal
import subprocess

__all__ = ['start', 'reap']


def start(args, log_path: str, env: dict | None = None, append: bool = False,
          **kw) -> subprocess.Popen:
    """Start `args` in a new session, stdout and stderr to `log_path` (appended to with
    `append`), stdin from /dev/null."""
    with open(log_path, 'ab' if append else 'wb') as out:
        return subprocess.Popen([str(a) for a in args], stdout=out, stderr=subprocess.STDOUT,
                                stdin=subprocess.DEVNULL, env=env, start_new_session=True,
                                **kw)


def reap(p: subprocess.Popen, grace: float = 5.0, first=signal.SIGINT):
    """Stop a process started here and its process group; returns its exit status."""
    for sig, wait in ((first, grace), (signal.SIGTERM, 3.0), (signal.SIGKILL, 3.0)):
        if p.poll() is not None:
            break
        try:
            os.killpg(p.pid, sig)
        except ProcessLookupError:
            break
        try:
            p.wait(wait)
        except subprocess.TimeoutExpired:
            continue
    # the group may still hold children of the leader
    try:
        os.killpg(p.pid, signal.SIGKILL)
    except (ProcessLookupError, PermissionError):
        pass
    if p.poll() is None:
        p.wait(3.0)
    return p.returncode
