"""ros_io.SignalWake: a signal handled in Python ends a long executor spin at once.

The driver's and the sim's main threads spin with a 1 s timeout (an idle spin_once rebuilds a
wait set of dozens of entities in Python: ~2 ms each, 10-20 times a second before). Python runs
signal handlers in the main thread between bytecodes, so without the wake a SIGINT / SIGTERM
would wait for the spin's timeout, and the driver's fail-safe publish with it. Checked here in
this process's main thread with SIGUSR1 (pytest owns SIGINT), a handler that does not raise
(spin_once itself must return) and a 10 s spin timeout.
"""
from __future__ import annotations

import os
import signal
import threading
import time

import pytest

rclpy = pytest.importorskip('rclpy')

from rclpy.executors import SingleThreadedExecutor  # noqa: E402

from dsdm_driver.ros_io import SignalWake  # noqa: E402

SPIN_S = 10.0
SHORT_SPIN_S = 4.0           # without the wake the spin runs out: a shorter one shows it


def _spin_once_around_a_signal(use_waker: bool, spin_s: float = SPIN_S) -> tuple[float, float]:
    """(seconds from the signal to its handler, seconds the spin_once took), the main thread
    in one spin_once of spin_s while another thread sends SIGUSR1 after 0.3 s."""
    assert threading.current_thread() is threading.main_thread()
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node('signal_wake_probe', context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    got, sent = [], []
    old = signal.signal(signal.SIGUSR1, lambda *_: got.append(time.monotonic()))
    waker = SignalWake(node) if use_waker else None

    def send():
        time.sleep(0.3)
        sent.append(time.monotonic())
        os.kill(os.getpid(), signal.SIGUSR1)
    th = threading.Thread(target=send, daemon=True)
    th.start()
    try:
        t0 = time.monotonic()
        ex.spin_once(timeout_sec=spin_s)
        spun = time.monotonic() - t0
        deadline = time.monotonic() + 2.0
        while not got and time.monotonic() < deadline:
            time.sleep(0.01)                  # the handler runs at the next bytecode
    finally:
        th.join(5.0)
        if waker is not None:
            waker.close()
        signal.signal(signal.SIGUSR1, old)
        ex.remove_node(node)
        node.destroy_node()
        rclpy.shutdown(context=ctx)
    assert got and sent, 'the handler never ran'
    return got[0] - sent[0], spun


def test_a_signal_ends_a_long_spin_at_once():
    latency, spun = _spin_once_around_a_signal(True)
    assert latency < 2.0 and spun < 3.0, (latency, spun)          # not the 10 s timeout


def test_without_the_wake_the_spin_waits_for_its_timeout():
    """What SignalWake is for (and that the check above can fail)."""
    latency, spun = _spin_once_around_a_signal(False, SHORT_SPIN_S)
    # the handler waits for the spin's timeout, 3.7 s after the signal: far beyond the 2 s
    # the test above allows
    assert spun > 0.8 * SHORT_SPIN_S and latency > 2.5, (latency, spun)


def test_close_restores_the_previous_wakeup_fd():
    r, w = os.pipe()
    os.set_blocking(w, False)
    old = signal.set_wakeup_fd(w)
    try:
        ctx = rclpy.Context()
        rclpy.init(context=ctx)
        node = rclpy.create_node('signal_wake_fd', context=ctx)
        waker = SignalWake(node)
        cur = signal.set_wakeup_fd(-1)
        signal.set_wakeup_fd(cur)
        assert cur not in (w, -1)                  # the waker's pipe in place
        waker.close()
        assert signal.set_wakeup_fd(-1) == w       # the previous one back
        node.destroy_node()
        rclpy.shutdown(context=ctx)
    finally:
        signal.set_wakeup_fd(old)
        os.close(r)
        os.close(w)


def test_wake_from_another_thread_ends_a_spin_and_is_harmless_after_close():
    """The sim's run end: its loop thread calls wake(), the main thread's spin returns."""
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node('signal_wake_end', context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    waker = SignalWake(node)
    th = threading.Thread(target=lambda: (time.sleep(0.3), waker.wake()), daemon=True)
    try:
        th.start()
        t0 = time.monotonic()
        ex.spin_once(timeout_sec=SPIN_S)
        assert time.monotonic() - t0 < 3.0
    finally:
        th.join(5.0)
        waker.close()
        waker.wake()                               # its guard gone: nothing, no exception
        ex.remove_node(node)
        node.destroy_node()
        rclpy.shutdown(context=ctx)
