"""rclpy plumbing for the 1 kHz paths: subscriptions taken by polling, not by an executor.

An executor spin costs ~370 us of CPU per received message on these 2-core machines (a bare
rclpy echo node, measured; `make bench` has the figures);
the hot paths instead put their subscriptions in a `PolledCallbackGroup` (which no executor
ever waits on or runs) and take messages themselves, non-blocking (`take_latest`, `take_all`)
or with a reusable wait set (`Waiter`). Services, parameters and lifecycle transitions still go
through a normal executor in another thread.
"""
from __future__ import annotations

import collections
import ctypes
import os
import signal
import threading
import time

from rclpy.callback_groups import CallbackGroup
from rclpy.exceptions import InvalidHandle
from rclpy.publisher import Publisher
from rclpy.time_source import CLOCK_TOPIC as TIME_SOURCE_CLOCK_TOPIC
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy


class PolledCallbackGroup(CallbackGroup):
    """A callback group no executor takes from: its entities are read by hand."""

    def can_execute(self, entity) -> bool:
        return False

    def beginning_execution(self, entity) -> bool:
        return False

    def ending_execution(self, entity) -> None:
        pass


class PolledSimTime:
    """Mixin for a Node (before the rclpy Node class in the bases): use_sim_time without an
    executor wake-up per /clock message.

    rclpy's TimeSource subscribes to /clock in the node's default callback group, so that with
    use_sim_time the executor wakes, rebuilds its wait set and runs the callback for every
    /clock message: at the lockstep sim's 1 kHz that thread alone took more CPU than the
    control loop and held the GIL from it (the pair ran at 686 steps/s; 2108 with this). Here
    that subscription goes into a PolledCallbackGroup instead, and whoever owns the time polls
    it: `poll_sim_time()` takes what is queued and hands the newest message to the
    TimeSource's callback (the ROS clock then reads it, as with rclpy's own subscription). The
    control loop polls every cycle, the node's spin loop after each spin (the only poller while
    no loop runs); a lock keeps the two from applying messages out of order."""

    def create_subscription(self, msg_type, topic, callback, qos_profile, *,
                            callback_group=None, **kwargs):
        if topic == TIME_SOURCE_CLOCK_TOPIC and callback_group is None:
            sub = super().create_subscription(msg_type, topic, lambda msg: None, qos_profile,
                                              callback_group=PolledCallbackGroup(), **kwargs)
            with self._sim_time_lock():
                self._sim_time = (sub, callback)
            return sub
        return super().create_subscription(msg_type, topic, callback, qos_profile,
                                           callback_group=callback_group, **kwargs)

    def destroy_subscription(self, subscription) -> bool:
        # use_sim_time set to false at run time: the TimeSource destroys its subscription
        with self._sim_time_lock():
            if self._sim_time is not None and self._sim_time[0] is subscription:
                self._sim_time = None
        return super().destroy_subscription(subscription)

    def _sim_time_lock(self):
        lock = self.__dict__.get('_sim_time_guard')
        if lock is None:       # first use: in Node.__init__ (the TimeSource), before ours
            lock = self.__dict__['_sim_time_guard'] = threading.Lock()
            self._sim_time = None
        return lock

    def poll_sim_time(self) -> None:
        """Apply the newest /clock message, if use_sim_time and one came (cheap otherwise)."""
        if self.__dict__.get('_sim_time') is None:
            return
        lock = self._sim_time_lock()
        if not lock.acquire(False):
            return                        # the other poller is at it
        try:
            if self._sim_time is not None:
                sub, callback = self._sim_time
                got, _n = take_latest(sub)
                if got is not None:
                    callback(got[0])
        finally:
            lock.release()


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

    def wait(self, timeout_ns: int, subs=None) -> None:
        """Until a subscription (of `subs`, a subset of the constructor's; None: all) is
        ready, the guard fires or the timeout (the caller takes what is there: no list of
        ready entities is built per wait)."""
        ws = self._ws
        ws.clear_entities()
        for s in (self._subs if subs is None else subs):
            ws.add_subscription(s.handle)
        if self._guard is not None:
            ws.add_guard_condition(self._guard.handle)
        ws.wait(timeout_ns)


class SignalWake:
    """End the main thread's spin_once at once when a signal arrives, so that the spin may wait
    long (an idle spin_once of a node with a few dozen services and publishers rebuilds its wait
    set in Python: ~2 ms each here, 10-20 times a second at a 50-100 ms timeout).

    Python runs a signal's handler in the main thread between bytecodes, so a SIGINT / SIGTERM
    handled in Python waits while that thread sits in rcl_wait (spin_once) until the spin's
    timeout. signal.set_wakeup_fd makes the interpreter's C-level handler write a byte to a pipe
    the moment the signal comes; this thread reads it and triggers a guard condition of `node`
    (a no-op callback: work for the executor, so spin_once returns; Executor.wake() alone would
    let it wait on) and the handler runs. Signals rclpy handles itself (its C++ handler) wake
    its executors themselves. Create and close() in the main thread (set_wakeup_fd's rule),
    close() before the node is destroyed; it restores the previous wakeup fd."""

    def __init__(self, node):
        self._node = node
        self._guard = node.create_guard_condition(lambda: None)
        self._r, self._w = os.pipe()
        os.set_blocking(self._w, False)
        self._old = signal.set_wakeup_fd(self._w, warn_on_full_buffer=False)
        self._thread = threading.Thread(target=self._run, name='signal_wake', daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while True:
            try:
                data = os.read(self._r, 64)
            except OSError:
                return
            if not data:
                return                    # close(): the write end is gone
            self.wake()

    def wake(self) -> None:
        """End the spin now (any thread): e.g. the end of a run that the main thread waits for."""
        try:
            self._guard.trigger()
        except Exception:  # noqa: BLE001 - destroyed meanwhile (shutting down): no spin left
            pass

    def close(self) -> None:
        signal.set_wakeup_fd(self._old)
        os.close(self._w)
        self._thread.join(1.0)
        os.close(self._r)
        try:
            self._node.destroy_guard_condition(self._guard)
        except Exception:  # noqa: BLE001 - the context already shut down (rclpy's Ctrl-C)
            pass


class SignalStop:
    """SIGINT / SIGTERM end a polling loop: `running` turns false and `guard` (a guard
    condition in the loop's wait set) is triggered, so the wait returns at once."""

    def __init__(self, guard=None):
        import signal
        self.running = True
        self._guard = guard
        signal.signal(signal.SIGINT, self.stop)
        signal.signal(signal.SIGTERM, self.stop)

    def stop(self, *_):
        self.running = False
        if self._guard is not None:
            self._guard.trigger()


def flush_publishers(context, pubs, timeout_s: float) -> list[str]:
    """Wait (bounded, `timeout_s` for all together) until every reliable reader, e.g. a
    lagging recorder, has acknowledged what these publishers sent: destroying a publisher or
    exiting drops the rest. Returns the topics not acknowledged in time."""
    if not context.ok():
        return []
    from rclpy.duration import Duration
    deadline = time.monotonic() + timeout_s
    late = []
    for pub in pubs:
        if pub is None:
            continue
        left = deadline - time.monotonic()
        try:
            ok = left > 0.0 and pub.wait_for_all_acked(Duration(seconds=left))
        except Exception:  # noqa: BLE001 - shutting down anyway
            ok = False
        if not ok:
            late.append(pub.topic_name)
    return late


def name_os_thread(name: bytes) -> None:
    """Name the calling OS thread (top -H, /proc/<pid>/task/*/comm; 15 bytes at most)."""
    try:
        ctypes.CDLL(None).prctl(15, ctypes.c_char_p(name[:15]), 0, 0, 0)   # PR_SET_NAME
    except (OSError, AttributeError):
        pass


class _SerializedMessage(ctypes.Structure):
    """rcl_serialized_message_t (rcutils_uint8_array_t): buffer, length, capacity, allocator
    (rcutils_allocator_t: allocate, deallocate, reallocate, zero_allocate, state)."""
    # buffer as char*: a bytes object is assigned as it is (no cast per message; the
    # structure keeps it alive until the next assignment)
    _fields_ = [('buffer', ctypes.c_char_p), ('buffer_length', ctypes.c_size_t),
                ('buffer_capacity', ctypes.c_size_t), ('allocator', ctypes.c_void_p * 5)]


def _make_gil_free_publish():
    """rcl_publish_serialized_message through ctypes, which releases the GIL for the call.

    rclpy's Publisher.publish holds the GIL while the middleware sends, so a publish blocked
    in DDS (see OutputSender) stops every Python thread of the process, the control loop too.
    Called through ctypes, only the calling thread waits. Returns publish(pub, data) -> bool
    (False: not published, use pub.publish), or None where librcl cannot be found."""
    path = None
    try:
        with open('/proc/self/maps') as maps:
            for line in maps:
                if line.rstrip().endswith('/librcl.so'):
                    path = line.split()[-1]
                    break
        rcl = ctypes.CDLL(path or 'librcl.so')
        fn = rcl.rcl_publish_serialized_message
        reset = rcl.rcutils_reset_error if hasattr(rcl, 'rcutils_reset_error') else None
    except (OSError, AttributeError):
        return None
    fn.argtypes = [ctypes.c_void_p, ctypes.POINTER(_SerializedMessage), ctypes.c_void_p]
    fn.restype = ctypes.c_int32
    msg = _SerializedMessage()           # one per sender thread (only that thread calls this)
    msg_ref = ctypes.pointer(msg)
    handles = {}                         # publisher -> its rcl_publisher_t*, looked up once

    def publish(pub, data) -> bool:
        """Under pub.handle's guard (the caller's): the pointer is the live publisher's."""
        if data.__class__ is not bytes:
            return False
        ptr = handles.get(pub)
        if ptr is None:
            ptr = handles[pub] = ctypes.c_void_p(pub.handle.pointer)
        msg.buffer = data
        msg.buffer_length = msg.buffer_capacity = len(data)
        if fn(ptr, msg_ref, None) != 0:
            if reset is not None:
                reset()
            return False
        return True
    return publish


_gil_free_publish = None


class OutputSender:
    """Publishes the control loop's output messages from its own thread (realtime pacing).

    Why: rmw_fastrtps always adds Fast DDS's shared-memory transport under
    ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST. A process SIGKILLed while it holds a port's
    interprocess mutex (its own port, or the port of a reader it was writing to) leaves that
    mutex locked, and every synchronous publish to that port then blocks for 333 ms to 1 s
    (Fast DDS's health check / lock timeout) until the port is dropped. Seen here as
    whole-second stalls of the 1 kHz loop in ~1 of 20 SIGKILLs of the drive bridge (py-spy: the
    control thread in SharedMemManager::Port::try_push -> interprocess_mutex::lock, on the
    effort and on the state publisher). rclpy's publish holds the GIL meanwhile, so a second
    Python thread alone does not help: this one publishes through ctypes (the GIL released,
    `_make_gil_free_publish`). The loop, its watchdog and its fail-safe decision keep their
    timing; only the messages wait.

    The effort is latest-wins per effort publisher (a drive wants the newest, a replaced one is
    counted in `replaced`; one sender serves every actuator of a driver, each with its own
    effort publisher); the other messages (State, JointState, as serialized bytes) are kept in
    order in a bounded queue (`dropped` counts the oldest ones pushed out when it is full). The
    efforts of a cycle go out before that cycle's states.
    """

    SLOW_PUBLISH_S = 0.1   # a publish this long is reported through on_slow(seconds)

    def __init__(self, effort_publisher, max_queued: int = 2000, name: str = 'dsdm_output_tx',
                 on_slow=None, thread_setup=None):
        self._effort_pub = effort_publisher
        self._thread_setup = thread_setup     # called first in the thread (its scheduling)
        self._on_slow = on_slow
        self._cv = threading.Condition(threading.Lock())
        self._efforts = {}           # effort publisher -> the newest effort not yet sent
        self._queue = collections.deque()
        self._max_queued = max_queued
        self._run = True
        self.sent = {}               # publisher -> messages it really published
        self.replaced = 0            # efforts overwritten before they were sent
        self.dropped = 0             # queued messages dropped because the queue was full
        self.max_publish_s = 0.0     # longest single publish call [s]
        global _gil_free_publish
        if _gil_free_publish is None:
            _gil_free_publish = _make_gil_free_publish()
        self._thread = threading.Thread(target=self._loop, name=name, daemon=True)
        self._thread.start()

    def submit(self, effort, others=(), effort_publisher=None) -> None:
        """effort: serialized ActuatorEffort (or None) for `effort_publisher` (None: the one
        given at construction); others: (publisher, data) pairs."""
        pub = self._effort_pub if effort_publisher is None else effort_publisher
        self.submit_many(((pub, effort),) if effort is not None else (), others)

    def submit_many(self, efforts, others) -> None:
        """One cycle of several actuators at once (one wake-up of the thread): efforts
        [(effort publisher, bytes)], others [(publisher, bytes)], sent in that order."""
        with self._cv:
            slots = self._efforts
            for pub, effort in efforts:
                if pub in slots:
                    self.replaced += 1
                slots[pub] = effort
            q = self._queue
            for item in others:
                if len(q) >= self._max_queued:
                    q.popleft()
                    self.dropped += 1
                q.append(item)
            self._cv.notify()

    def _publish(self, pub, data) -> None:
        t0 = time.monotonic()
        if isinstance(pub, Publisher):
            try:
                # under the handle's guard, as rclpy's own publish: a publisher destroyed while
                # this call is blocked in DDS (teardown after a dead peer) is destroyed only
                # when it returns, never under it
                with pub.handle:
                    if _gil_free_publish is None or not _gil_free_publish(pub, data):
                        pub.publish(data)
            except InvalidHandle:
                self.dropped += 1        # destroyed before its turn: nothing to publish on
                return
        else:
            pub.publish(data)            # anything else with a publish() (tests)
        dt = time.monotonic() - t0
        self.sent[pub] = self.sent.get(pub, 0) + 1
        if dt > self.max_publish_s:
            self.max_publish_s = dt
        if dt > self.SLOW_PUBLISH_S and self._on_slow is not None:
            self._on_slow(pub.topic_name, dt)

    def _loop(self) -> None:
        name_os_thread(self._thread.name.encode())
        if self._thread_setup is not None:
            self._thread_setup()
        cv, q = self._cv, self._queue
        items = []
        while True:
            with cv:
                while not self._efforts and not q and self._run:
                    cv.wait()
                if not self._efforts and not q:
                    return                      # stopped and drained
                items.extend(q)          # the whole cycle's messages in one locked step
                q.clear()
            self._send_efforts()
            for pub, data in items:
                self._publish(pub, data)
                if self._efforts:        # a newer cycle's efforts go before older messages
                    self._send_efforts()
            items.clear()

    def _send_efforts(self) -> None:
        """Every effort slot's newest effort (latest-wins per effort publisher)."""
        with self._cv:
            efforts, self._efforts = self._efforts, {}
        for pub, effort in efforts.items():
            self._publish(pub, effort)

    def stop(self, timeout: float = 2.0) -> bool:
        """Send what is pending, then end the thread; False if a publish is still blocked."""
        with self._cv:
            self._run = False
            self._cv.notify()
        self._thread.join(timeout)
        return not self._thread.is_alive()
