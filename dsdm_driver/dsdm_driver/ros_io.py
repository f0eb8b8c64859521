"""rclpy plumbing for the 1 kHz paths: subscriptions taken by polling, not by an executor.

An executor spin costs ~370 us of CPU per received message on these machines (DESIGN.md §6);
the hot paths instead put their subscriptions in a `PolledCallbackGroup` (which no executor
ever waits on or runs) and take messages themselves, non-blocking (`take_latest`, `take_all`)
or with a reusable wait set (`Waiter`). Services, parameters and lifecycle transitions still go
through a normal executor in another thread.
"""
from __future__ import annotations

from rclpy.callback_groups import CallbackGroup
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy


class PolledCallbackGroup(CallbackGroup):
    """A callback group no executor takes from: its entities are read by hand."""

    def can_execute(self, entity) -> bool:
        return False

    def beginning_execution(self, entity) -> bool:
        return False

    def ending_execution(self, entity) -> None:
        pass


def take(sub):
    """One message or None: (msg, info) where info has 'source_timestamp' and
    'received_timestamp' [ns]. With a raw subscription msg is the CDR bytes."""
    return sub.handle.take_message(sub.msg_type, sub.raw)


def take_latest(sub):
    """Drain the subscription; return (newest (msg, info) or None, number taken)."""
    handle, msg_type, raw = sub.handle, sub.msg_type, sub.raw
    last = None
    n = 0
    while True:
        got = handle.take_message(msg_type, raw)
        if got is None:
            return last, n
        last = got
        n += 1


def take_all(sub, out: list) -> int:
    """Append every queued (msg, info) to `out`; return how many."""
    handle, msg_type, raw = sub.handle, sub.msg_type, sub.raw
    n = 0
    while True:
        got = handle.take_message(msg_type, raw)
        if got is None:
            return n
        out.append(got)
        n += 1


class Waiter:
    """Block until one of `subs` has data (or a guard condition fires, or the timeout).

    The wait set is built once; each wait() re-adds the handles (rcl requires it) and waits.
    A guard condition lets another thread wake the waiter (e.g. on shutdown).
    """

    def __init__(self, context, subs, guard=None):
        self._subs = list(subs)
        self._guard = guard
        self._ws = _rclpy.WaitSet(len(self._subs), 1 if guard else 0, 0, 0, 0, 0,
                                  context.handle)

    def wait(self, timeout_ns: int) -> bool:
        """True when a subscription is ready; False on timeout or guard trigger."""
        ws = self._ws
        ws.clear_entities()
        for s in self._subs:
            ws.add_subscription(s.handle)
        if self._guard is not None:
            ws.add_guard_condition(self._guard.handle)
        ws.wait(timeout_ns)
        return bool(ws.get_ready_entities('subscription'))
