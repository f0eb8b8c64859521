"""The executor -> control-thread hand-offs (dsdm_driver/handoff.py), under every interleaving.

The control loop takes what services and parameter changes posted; the executor thread posts
while the loop may be taking. Each test runs the take in this thread with opcode tracing and, at
its k-th bytecode, lets the executor thread post again (waiting briefly for it: a locked take
makes it wait instead), for every k. Property: nothing posted is ever lost, each request is
answered once. `OldHandoff` is the driver's hand-off before issue 10 (its two attributes and
the statements that used them, verbatim); its cases are expected to fail: they show that the
test can fail, and how the old code lost a parameter change or a ~/clear_fault.
"""
from __future__ import annotations

import sys
import threading

import pytest

from dsdm_driver.handoff import Handoff, Reply


class OldHandoff:
    """driver_node.py before issue 10: `_pending_driver` and `_clear_request` swapped between
    the threads without a lock (`_on_parameters_changed` / `_service_requests`)."""

    def __init__(self):
        self._pending_driver = None
        self._clear_request = None

    def post_params(self, drv):
        self._pending_driver = drv

    def take_params(self):
        drv, self._pending_driver = self._pending_driver, None
        return drv

    def request(self, kind, args=(), default=None):
        request = Reply(kind, args, default)
        self._clear_request = request
        return request

    def take_requests(self):
        req = self._clear_request
        if req is not None:
            self._clear_request = None
            return [req]
        return []


def _interleaved(take, code, k, post):
    """Run take() in this thread; at its k-th opcode (in `code`), run post() in another thread
    and give it 50 ms. Returns (what take returned, whether post ran inside the window)."""
    seen = [0]
    started = []

    def local(frame, event, arg):
        if event == 'opcode' and frame.f_code is code:
            seen[0] += 1
            if seen[0] == k and not started:
                t = threading.Thread(target=post)
                started.append(t)
                t.start()
                t.join(0.05)              # a lock held here makes the post wait
        return local

    def global_trace(frame, event, arg):
        if frame.f_code is code:
            frame.f_trace_opcodes = True
            return local
        return None
    sys.settrace(global_trace)
    try:
        got = take()
    finally:
        sys.settrace(None)
    for t in started:
        t.join(5.0)
    return got, seen[0]


def _code(obj, name):
    return getattr(type(obj), name).__code__


IMPLEMENTATIONS = [Handoff, pytest.param(OldHandoff, marks=pytest.mark.xfail(
    strict=True, reason='the pre-issue-10 hand-off loses a post made while the loop takes'))]


@pytest.mark.parametrize('impl', IMPLEMENTATIONS)
def test_a_parameter_change_posted_while_the_loop_takes_is_never_lost(impl):
    k, n = 1, None
    while n is None or k <= n:
        h = impl()
        h.post_params('A')
        first, n = _interleaved(h.take_params, _code(h, 'take_params'), k,
                                lambda: h.post_params('B'))
        second = h.take_params()
        # B is the newest: in force now (first) or waiting for the next cycle (second)
        assert 'B' in (first, second), f'B lost when posted at opcode {k}: {first}, {second}'
        k += 1


@pytest.mark.parametrize('impl', IMPLEMENTATIONS)
def test_a_request_posted_while_the_loop_takes_is_answered_once(impl):
    k, n = 1, None
    while n is None or k <= n:
        h = impl()
        r1 = h.request('clear_fault', default=(False, 'not answered'))
        box = []
        got, n = _interleaved(h.take_requests, _code(h, 'take_requests'), k,
                              lambda: box.append(h.request('clear_fault')))
        taken = list(got) + list(h.take_requests())
        assert [r for r in taken if r is r1] == [r1]
        assert [r for r in taken if box and r is box[0]] == box, \
            f'the second request was lost when posted at opcode {k}'
        k += 1


def test_reply_waits_for_the_answer_or_gives_the_default():
    h = Handoff()
    r = h.request('clear_fault', default=(False, 'the control loop did not answer'))
    assert r.wait(0.01) == (False, 'the control loop did not answer') and not r.answered
    threading.Timer(0.05, lambda: [q.answer((True, 'cleared')) for q in h.take_requests()]).start()
    assert r.wait(5.0) == (True, 'cleared') and r.answered


def test_posting_wakes_the_loop():
    woken = []
    h = Handoff(wake=lambda: woken.append(1))
    h.post_params(object())
    h.request('enable', (True,))
    assert len(woken) == 2
    assert h.take_params() is not None and h.take_params() is None
    assert [r.kind for r in h.take_requests()] == ['enable'] and h.take_requests() == []
