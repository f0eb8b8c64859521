"""`Probe`: the test node of the integration tests and benchmarks.

It plays a command schedule ahead of the clock on dsdm/command and records topics as raw CDR by
polling (an executor would cost ~370 us of CPU per message), deserialising only afterwards. It
also calls the driver's services with retries (`call`, `change_state`) and makes sure the
driver hears its commands before a schedule starts (`handshake`).
"""
from __future__ import annotations

import math
import threading
import time

import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import QoSProfile
from rclpy.serialization import deserialize_message

from dsdm_driver.qos import COMMAND_QOS
from dsdm_driver.ros_io import PolledCallbackGroup, Waiter, take_all
from dsdm_msgs.msg import Command
from lifecycle_msgs.msg import State as LifecycleState
from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState, GetState

__all__ = ['Probe', 'stamp_of_raw']


class Probe:
    """Command player + raw recorder for one namespace (a thread drains the subscriptions).

    topics: {name: (msg_type, topic, qos)}; recorded as (receive monotonic ns, raw bytes).
    play(schedule): schedule = [(t, torque, mode, expected_impulse)], each held until the next;
    commands are published `lead` seconds ahead of the clock (`clock` = 'sim': the newest stamp
    seen on the `clock_topic` recording; 'wall': the system clock), stamped with the instant they
    take effect, re-sent on a grid of `resend` seconds. Extra raw commands: send_command().
    """

    def __init__(self, namespace: str, topics: dict, clock_topic: str = 'state',
                 node_name: str = 'probe'):
        self._rclpy = rclpy
        self.node = rclpy.create_node(node_name, namespace=namespace)
        self.namespace = namespace
        self.Command = Command
        self.cmd_pub = self.node.create_publisher(Command, 'dsdm/command', COMMAND_QOS)
        group = PolledCallbackGroup()
        self.types = {}
        self.subs = {}
        self.raw = {}
        self.stamps = {}                 # name -> [(source, received) timestamp [ns, system]]
        for name, (msg_type, topic, qos) in topics.items():
            deep = QoSProfile(history=qos.history, depth=max(qos.depth, 1000),
                              reliability=qos.reliability, durability=qos.durability)
            self.subs[name] = self.node.create_subscription(msg_type, topic, lambda m: None,
                                                            deep, callback_group=group, raw=True)
            self.types[name] = msg_type
            self.raw[name] = []
            self.stamps[name] = []
        self._guard = self.node.create_guard_condition(lambda: None, callback_group=group)
        self._waiter = Waiter(self.node.context, list(self.subs.values()), self._guard)
        self.clock_topic = clock_topic
        self.clock_mode = 'sim'
        self.sim_now = math.nan          # newest stamp [s] on the clock topic
        self._schedule = []
        self._sched_i = 0
        self._grid_t = math.nan
        self.lead = 0.25
        self.resend = 0.02
        self.sent = []                   # (stamp [s], torque, mode, impulse, send mono ns)
        self._cmd = Command()
        self._clients = {}               # (srv_type, name) -> rclpy Client, kept (see call())
        self.retried_calls = 0           # service requests sent again after no answer
        self._lock = threading.RLock()
        self.passes = 0                  # take passes of the recording thread (sync())
        self._running = True
        self._thread = threading.Thread(target=self._run, name='probe', daemon=True)
        self._thread.start()

    # ---- commands ---------------------------------------------------------------------------
    def send_command(self, stamp_s: float, torque: float, mode: int,
                     expected_impulse: float = math.nan) -> None:
        m = self._cmd
        if stamp_s == stamp_s:
            ns = int(round(stamp_s * 1e9))
            m.header.stamp.sec, m.header.stamp.nanosec = divmod(ns, 1_000_000_000)
        else:
            m.header.stamp.sec = m.header.stamp.nanosec = 0
        m.torque = float(torque)
        m.mode = int(mode)
        m.expected_impulse = float(expected_impulse)
        with self._lock:
            self.cmd_pub.publish(m)
            self.sent.append((stamp_s, torque, mode, expected_impulse, time.monotonic_ns()))

    def play(self, schedule, lead: float = 0.25, resend: float = 0.02, clock: str = 'sim'):
        """Start playing `schedule` (see the class doc) from its first time."""
        with self._lock:
            self._schedule = sorted(schedule, key=lambda s: s[0])
            self._sched_i = 0
            self._grid_t = self._schedule[0][0] if self._schedule else math.nan
            self.lead, self.resend, self.clock_mode = lead, resend, clock

    def stop_playing(self) -> None:
        with self._lock:
            self._schedule = []

    def _segment(self, t):
        seg = self._schedule[0]
        for s in self._schedule:
            if s[0] <= t + 1e-12:
                seg = s
            else:
                break
        return seg

    def _play_due(self):
        if not self._schedule:
            return
        now = self.sim_now if self.clock_mode == 'sim' else time.time()
        if now != now:
            if self.clock_mode == 'sim':
                now = -math.inf   # no clock yet: publish the beginning
        horizon = (now if now > -math.inf else self._schedule[0][0]) + self.lead
        end = self._schedule[-1][0]
        while self._grid_t == self._grid_t and self._grid_t <= horizon:
            t = self._grid_t
            seg = self._segment(t)
            self.send_command(t, seg[1], seg[2], seg[3])
            # next instant: the next grid point or the next segment start, whichever first
            nxt = t + self.resend
            for s in self._schedule:
                if t + 1e-9 < s[0] < nxt - 1e-9:
                    nxt = s[0]
                    break
            self._grid_t = nxt if nxt <= end + 1e-9 else math.nan

    # ---- recording ------------------------------------------------------------------------------
    def _run(self):
        buf = []
        clock_sub = self.subs.get(self.clock_topic)
        while self._running:
            self._waiter.wait(10_000_000)
            now = time.monotonic_ns()
            for name, sub in self.subs.items():
                buf.clear()
                if take_all(sub, buf):
                    self.raw[name].extend((now, b) for b, _info in buf)
                    self.stamps[name].extend((i['source_timestamp'], i['received_timestamp'])
                                             for _b, i in buf)
                    if sub is clock_sub:
                        self.sim_now = stamp_of_raw(buf[-1][0])
            try:
                with self._lock:
                    self._play_due()
            except Exception:  # noqa: BLE001 - a closed context at shutdown
                if self._running:
                    raise
            self.passes += 1

    def sync(self, timeout: float = 5.0) -> None:
        """Return once everything in the readers' queues now has been recorded (two full
        take passes of the recording thread)."""
        until = self.passes + 2
        self._guard.trigger()
        deadline = time.monotonic() + timeout
        while self.passes < until:
            if time.monotonic() > deadline:
                raise TimeoutError('the probe did not take its messages')
            time.sleep(0.002)

    def messages(self, name: str, start: int = 0) -> list:
        """Deserialised messages recorded on `name` so far (from index `start`)."""
        t = self.types[name]
        return [deserialize_message(b, t) for _, b in self.raw[name][start:]]

    def last(self, name: str, n: int = 1) -> list:
        """The newest n messages on `name` (cheap to poll)."""
        return self.messages(name, max(0, len(self.raw[name]) - n))

    def received(self, name: str) -> list:
        """(receive monotonic ns, message) pairs."""
        t = self.types[name]
        return [(r, deserialize_message(b, t)) for r, b in list(self.raw[name])]

    def count(self, name: str) -> int:
        return len(self.raw[name])

    def wait_sim_time(self, t: float, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.sim_now == self.sim_now and self.sim_now >= t:
                return True
            time.sleep(0.01)
        return False

    def call(self, srv_type, name: str, request, timeout: float = 10.0,
             attempt_timeout: float = 5.0):
        """Call a service of the driver (spins only this node, for this call).

        A request can be lost for good when the server has not yet matched this client's
        request writer (the volatile-reader race of handshake(); wait_for_service only sees our
        side). So one client per service is kept, and a request that gets no answer within
        `attempt_timeout` is sent again, until `timeout`. A repeated request must be harmless;
        change_state() below deals with the one that is not."""
        key = (srv_type, name)
        cli = self._clients.get(key)
        if cli is None:
            cli = self._clients[key] = self.node.create_client(srv_type, name)
        if not cli.wait_for_service(timeout_sec=timeout):
            raise TimeoutError(f'service {name} not available')
        ex = SingleThreadedExecutor(context=self.node.context)
        ex.add_node(self.node)
        deadline = time.monotonic() + timeout
        try:
            while True:
                fut = cli.call_async(request)
                left = deadline - time.monotonic()
                ex.spin_until_future_complete(fut, timeout_sec=max(0.0, min(attempt_timeout,
                                                                           left)))
                if fut.done():
                    return fut.result()
                cli.remove_pending_request(fut)      # a late answer to it is ignored
                if time.monotonic() >= deadline:
                    raise TimeoutError(f'service {name} did not answer within {timeout:g} s')
                self.retried_calls += 1
        finally:
            ex.remove_node(self.node)

    def change_state(self, driver_node: str, transition_id: int, timeout: float = 30.0) -> bool:
        """A lifecycle transition of `driver_node` (fully qualified name); True if it is done.
        A refusal after a repeated request (call()) may only mean that the first request was
        carried out and its answer lost: then the node's state decides."""
        retried = self.retried_calls
        r = self.call(ChangeState, f'{driver_node}/change_state',
                      ChangeState.Request(transition=Transition(id=transition_id)), timeout)
        if r.success:
            return True
        goal = {Transition.TRANSITION_CONFIGURE: LifecycleState.PRIMARY_STATE_INACTIVE,
                Transition.TRANSITION_ACTIVATE: LifecycleState.PRIMARY_STATE_ACTIVE,
                Transition.TRANSITION_DEACTIVATE: LifecycleState.PRIMARY_STATE_INACTIVE,
                Transition.TRANSITION_CLEANUP: LifecycleState.PRIMARY_STATE_UNCONFIGURED}.get(
                    transition_id)
        if goal is None or self.retried_calls == retried:
            return False
        now = self.call(GetState, f'{driver_node}/get_state', GetState.Request(), timeout)
        return now.current_state.id == goal

    def handshake(self, driver_node: str, timeout: float = 30.0) -> None:
        """Return once the driver `driver_node` (fully qualified name) is sure to receive what
        cmd_pub publishes from now on.

        cmd_pub.get_subscription_count() > 0 says only that our writer matched the driver's
        reader. With Fast DDS a VOLATILE reader that has not yet matched our writer drops the
        DATA, and on the first heartbeat after matching treats everything written before as
        history it does not want: the first commands of a burst published in that window are
        lost for good (seen once in CI: the T0 command of a lockstep run, so the run accelerated
        20 ms late). A service answered by the driver proves it processed the discovery data of
        our service client, which our participant announced after cmd_pub on the same reliable,
        ordered discovery channel, so the driver's command reader matched cmd_pub before.
        The lifecycle ~/get_state service answers in every lifecycle state."""
        self.call(GetState, f'{driver_node}/get_state', GetState.Request(), timeout)

    def close(self) -> None:
        self._running = False
        self._guard.trigger()
        self._thread.join(2.0)
        self.node.destroy_node()


def stamp_of_raw(raw: bytes) -> float:
    """header.stamp [s] of a CDR message that starts with std_msgs/Header (after the 4-byte
    encapsulation: int32 sec, uint32 nanosec, little endian)."""
    sec = int.from_bytes(raw[4:8], 'little', signed=True)
    nsec = int.from_bytes(raw[8:12], 'little')
    return sec + nsec * 1e-9
