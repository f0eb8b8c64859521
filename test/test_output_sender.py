"""ros_io.OutputSender: the realtime driver's publishing thread.

Why it exists: a publish blocked in Fast DDS (a peer SIGKILLed while holding a shared-memory
port mutex blocks writers for 333 ms to 1 s, see the class docstring) must not stall the
control loop. Checked here: submit() never waits for a blocked publish; the effort is
latest-wins and counted when replaced; the other messages keep their order and are all sent;
with a real rclpy publisher the messages arrive through the GIL-free (ctypes) path.
"""
from __future__ import annotations

import threading
import time

import pytest

rclpy = pytest.importorskip('rclpy')

from dsdm_driver.ros_io import OutputSender  # noqa: E402


class _BlockingPublisher:
    """Stands in for a writer whose reader's port is dead: publish() blocks until released."""

    topic_name = '/blocked'

    def __init__(self):
        self.release = threading.Event()
        self.entered = threading.Event()
        self.got = []

    def publish(self, data):
        self.entered.set()
        self.release.wait(10.0)
        self.got.append(data)


class _ListPublisher:
    topic_name = '/list'

    def __init__(self):
        self.got = []

    def publish(self, data):
        self.got.append(data)


def test_submit_does_not_wait_for_a_blocked_publish_and_the_newest_effort_wins():
    eff, other = _BlockingPublisher(), _ListPublisher()
    slow = []
    tx = OutputSender(eff, on_slow=lambda topic, s: slow.append((topic, s)))
    try:
        tx.submit(b'e0', [(other, b's0')])
        assert eff.entered.wait(5.0)
        t0 = time.monotonic()
        for i in range(1, 1001):           # one second of a 1 kHz loop while DDS is stuck
            tx.submit(b'e%d' % i, [(other, b's%d' % i)])
        submit_s = time.monotonic() - t0
        assert submit_s < 0.5, f'submit waited for the blocked publish: {submit_s:.3f} s'
        time.sleep(0.15)
        eff.release.set()
    finally:
        assert tx.stop(5.0)
    # the blocked effort, then only the newest one: 999 replaced, counted
    assert eff.got == [b'e0', b'e1000']
    assert tx.replaced == 999
    # every state went out, in order (s0 went with e0; the rest after the block)
    assert other.got == [b's%d' % i for i in range(1001)]
    assert tx.dropped == 0
    assert tx.sent == {eff: 2, other: 1001}
    assert slow and slow[0][0] == '/blocked' and slow[0][1] >= 0.1
    assert tx.max_publish_s >= 0.1


def test_a_full_queue_drops_the_oldest_and_counts_them():
    eff, other = _BlockingPublisher(), _ListPublisher()
    tx = OutputSender(eff, max_queued=10)
    try:
        tx.submit(b'e0')
        assert eff.entered.wait(5.0)
        for i in range(25):
            tx.submit(None, [(other, b's%d' % i)])
        eff.release.set()
    finally:
        assert tx.stop(5.0)
    assert other.got == [b's%d' % i for i in range(15, 25)]
    assert tx.dropped == 15


def test_real_publisher_messages_arrive_in_order():
    from rclpy.serialization import serialize_message
    from std_msgs.msg import UInt32
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node('output_sender_test', context=ctx)
    try:
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        qos = QoSProfile(depth=5000, reliability=ReliabilityPolicy.RELIABLE)
        pub_e = node.create_publisher(UInt32, 'sender_test/effort', qos)
        pub_s = node.create_publisher(UInt32, 'sender_test/state', qos)
        got_e, got_s = [], []
        node.create_subscription(UInt32, 'sender_test/effort', lambda m: got_e.append(m.data), qos)
        node.create_subscription(UInt32, 'sender_test/state', lambda m: got_s.append(m.data), qos)
        ex = rclpy.executors.SingleThreadedExecutor(context=ctx)
        ex.add_node(node)
        end = time.monotonic() + 10.0
        while (pub_e.get_subscription_count() < 1 or pub_s.get_subscription_count() < 1) \
                and time.monotonic() < end:
            ex.spin_once(timeout_sec=0.05)
        tx = OutputSender(pub_e)
        from dsdm_driver import ros_io
        assert ros_io._gil_free_publish is not None, 'librcl not found: publishing holds the GIL'
        for i in range(500):
            tx.submit(serialize_message(UInt32(data=i)),
                      [(pub_s, serialize_message(UInt32(data=i)))])
            time.sleep(0.001)
        assert tx.stop(5.0)
        end = time.monotonic() + 10.0
        while len(got_s) < 500 and time.monotonic() < end:
            ex.spin_once(timeout_sec=0.05)
        assert got_s == list(range(500))
        # every effort not replaced arrived, in order, ending with the last one
        assert len(got_e) == 500 - tx.replaced and got_e == sorted(got_e) and got_e[-1] == 499
        assert tx.sent[pub_e] == len(got_e) and tx.sent[pub_s] == 500
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)


def test_a_publisher_destroyed_while_its_publish_is_blocked_goes_only_after_it(monkeypatch):
    """The teardown hazard: the sender thread is inside a publish blocked in DDS (here: held
    before the real ctypes call) when teardown destroys the publisher. The publish holds the
    publisher's handle, so the destruction waits for it: the publish still succeeds on a live
    rcl publisher (before the guard, the handle was destroyed under it: the rcl call got a
    dead publisher, the fallback raised InvalidHandle in the sender thread)."""
    from rclpy.serialization import serialize_message
    from std_msgs.msg import UInt32

    from dsdm_driver import ros_io
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node('output_sender_destroy_test', context=ctx)
    errors = []
    monkeypatch.setattr(threading, 'excepthook', lambda args: errors.append(args.exc_value))
    try:
        pub = node.create_publisher(UInt32, 'sender_test/destroyed', 10)
        OutputSender(pub).stop()                   # makes sure the ctypes path exists
        real = ros_io._gil_free_publish
        assert real is not None, 'librcl not found: nothing to test'
        entered, release, results = threading.Event(), threading.Event(), []

        def blocked_in_dds(p, data):
            entered.set()
            release.wait(10.0)
            results.append(real(p, data))
            return results[-1]
        monkeypatch.setattr(ros_io, '_gil_free_publish', blocked_in_dds)
        tx = OutputSender(pub)
        tx.submit(serialize_message(UInt32(data=7)))
        assert entered.wait(5.0)
        node.destroy_publisher(pub)                # teardown, while the publish is blocked
        release.set()
        assert tx.stop(5.0)
        assert results == [True], 'the publish ran on a destroyed publisher'
        assert tx.sent == {pub: 1} and tx.dropped == 0 and not errors, errors
        with pytest.raises(rclpy.exceptions.InvalidHandle):
            with pub.handle:                       # and it is gone now
                pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
