"""Waiting for a condition instead of sleeping a fixed time."""
from __future__ import annotations

import time

__all__ = ['wait_for']


def wait_for(predicate, timeout: float, interval: float = 0.02, what: str = 'condition'):
    """The first true value of predicate(), polled every `interval` s; AssertionError naming
    `what` after `timeout` s."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        v = predicate()
        if v:
            return v
        time.sleep(interval)
    raise AssertionError(f'timed out after {timeout} s waiting for {what}')
