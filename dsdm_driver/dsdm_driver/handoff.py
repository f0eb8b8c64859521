"""Hand-offs from the executor thread (services, parameters) to the control thread, locked.

The control loop runs in its own thread and owns the controller; services and parameter
changes arrive in the executor's thread. Whatever they ask for is posted here and taken by the
loop at the start of a cycle, so the controller is only ever touched by one thread:
  * parameters: latest wins (a parameter set is complete, so a newer one includes an older
    change); post and take are atomic, so a set posted while the loop takes the previous one is
    kept for the next cycle, never lost;
  * requests (e.g. ~/clear_fault): a FIFO; each is answered by the loop through its Reply, which
    the service thread waits on (bounded).
"""
from __future__ import annotations

import collections
import threading

__all__ = ['Handoff', 'Reply']


class Reply:
    """One request and its answer (set once by the loop)."""

    __slots__ = ('kind', 'args', '_done', 'result')

    def __init__(self, kind: str, args=(), default=None):
        self.kind = kind
        self.args = args
        self.result = default
        self._done = threading.Event()

    def answer(self, result) -> None:
        self.result = result
        self._done.set()

    def wait(self, timeout: float):
        """The answer, or the default if the loop did not answer within `timeout` [s]."""
        self._done.wait(timeout)
        return self.result

    @property
    def answered(self) -> bool:
        return self._done.is_set()


class Handoff:
    """The executor -> control thread mailbox (module doc)."""

    def __init__(self, wake=None):
        self._lock = threading.Lock()
        self._params = None
        self._requests = collections.deque()
        self._wake = wake            # e.g. a guard condition's trigger: wake a waiting loop

    def post_params(self, params) -> None:
        with self._lock:
            self._params = params
        if self._wake is not None:
            self._wake()

    def take_params(self):
        """The newest posted parameters (once), or None."""
        if self._params is None:
            # the loop asks every cycle, and almost always nothing is posted: no lock (one
            # attribute read is atomic; a set posted meanwhile is taken next cycle, and its
            # post wakes the loop)
            return None
        with self._lock:
            params, self._params = self._params, None
        return params

    def request(self, kind: str, args=(), default=None) -> Reply:
        reply = Reply(kind, args, default)
        with self._lock:
            self._requests.append(reply)
        if self._wake is not None:
            self._wake()
        return reply

    def take_requests(self) -> list:
        """Every pending request, oldest first (each to be answered)."""
        if not self._requests:       # as take_params: no lock while nothing is pending
            return []
        with self._lock:
            if not self._requests:
                return []
            out = list(self._requests)
            self._requests.clear()
        return out
