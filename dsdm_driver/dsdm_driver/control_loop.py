"""The driver's control loop: one thread that owns the ShiftControllers of every actuator of
the driver (joint_channel.JointChannel each; ROS I/O, no Node).

Pacing (driver.pacing):
  realtime  phase-locked to the drive (pacing.PhaseLock): a cycle runs when the drive's
            sample arrives; a sample that is not there 1.25 periods after it was due
            (pacing.PHASE_SLACK: a period the drive itself lost costs no cycle) is replaced by
            a cycle on the absolute-deadline grid at driver.control_rate (before the drive
            answers, while it is silent), so each cycle consumes exactly one fresh sample when
            the drive streams, and timeouts keep their timing when it does not. The
            controller clock is the monotonic clock; missed periods are counted. The thread
            gets driver.rt_priority (SCHED_FIFO), driver.cpu_affinity, driver.lock_memory
            (rt.py). The messages go out from a sender thread (ros_io.OutputSender), so a dead
            peer's DDS port cannot stall the loop.
  feedback  one control step per feedback message (lockstep with the sim), the controller clock
            is the feedback stamp; no feedback for driver.feedback_wall_timeout (wall) ->
            FAULT. The messages go out in line (the sim waits for them).
Several actuators (issue 13): one loop serves them all. Realtime: a cycle runs when every
joint's drive has sent its sample (one sim process, or drives on one bus, send them together),
or on the fallback deadline with the samples there are, and steps every controller; one sender
thread carries every joint's messages. Feedback pacing: each joint's controller steps on its own
drive's samples (the lockstep sim waits for every joint's answer), each with its own wall-clock
watchdog. A fault stays in its joint unless driver.estop_all_joints is set: then a fault of any
joint faults every other one (its fail-safe reaction), a robot-wide e-stop.
Subscriptions are taken without an executor (ros_io.PolledCallbackGroup). What services and
parameter changes ask for arrives through a Handoff (handoff.py) and is applied at the start of
a cycle, in this thread. Nothing is logged per cycle: rejected input is counted and warned
about at most once per second; a fault is logged once, when it latches.
"""
from __future__ import annotations

import threading
import time

import rclpy

from . import conversions as cv
from .constants import FAULT_NAMES, FAULT_ROBOT_ESTOP, PHASE_DISABLED, PHASE_FAULT
from .controller import FEEDBACK_DUPLICATE, FEEDBACK_REJECTED
from . import rt
from .joint_channel import WARN_PERIOD_S, bad_input_report
from .pacing import LoopStats, PhaseLock
from .ros2_control_io import Ros2ControlIO
from .ros_io import OutputSender, Waiter, name_os_thread, take_latest

__all__ = ['ControlLoop', 'WARN_PERIOD_S', 'TRANSITION_WAIT_S', 'bad_input_report']

TRANSITION_WAIT_S = 0.2    # how long a transition waits for the loop to publish the fail-safe


class ControlLoop:
    """The loop of one configured driver (module doc).

    node: the DriverNode (its context, clock and logger); channels: the JointChannels (their
    controllers used by this thread only once started); drv: the loop-wide driver parameters
    (pacing, rate, scheduling: the same for every joint); guard: wakes the loop for requests;
    active(): lifecycle active."""

    def __init__(self, node, channels, drv, guard, active, estop_all: bool = False,
                 polled=None):
        self.node = node
        self.channels = list(channels)
        self.drv = drv
        self.guard = guard
        self.active = active
        self.estop_all = estop_all and len(self.channels) > 1
        self.use_sim_time = bool(node.get_parameter('use_sim_time').value)
        self.stats = LoopStats(4096)
        self.sender = (OutputSender(self.channels[0].effort_pub, on_slow=self._on_slow_publish,
                                    thread_setup=self._sender_scheduling)
                       if drv.pacing == 'realtime' else None)
        # realtime: every joint's messages of a cycle go to the sender in one hand-over
        self._batch = ([], []) if self.sender is not None else None
        for ch in self.channels:
            ch.output.sender = self.sender
            ch.output.batch = self._batch
        # the ros2_control topics (ros2_control_io.py), when either is configured
        self.ros2c = None
        if drv.ros2_control_commands_topic or drv.ros2_control_states_topic:
            self.ros2c = Ros2ControlIO(node, self.channels, drv, polled)
            self.ros2c.batch = self._batch
        self._faults_seen = 0
        self._running = False
        self._thread = None
        self.phase = None                  # realtime pacing: the PhaseLock (its counters)
        self.scheduling = 'normal (feedback pacing)'   # the control thread's policy, in words

    # ---- the thread -------------------------------------------------------------------------
    def start(self) -> None:
        self._running = True
        target = self._run_realtime if self.drv.pacing == 'realtime' else self._run_feedback
        self._thread = threading.Thread(target=self._guarded, args=(target,),
                                        name='dsdm_control', daemon=True)
        self._thread.start()

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def stop(self, timeout: float = 2.0) -> bool:
        """End the loop and the sender thread; False if a publish is still blocked in DDS
        (its publisher is then destroyed only after that publish returns: ros_io)."""
        self._running = False
        if self.guard is not None:
            self.guard.trigger()
        if self._thread is not None:
            self._thread.join(timeout)
        return self.sender.stop() if self.sender is not None else True

    def _guarded(self, target) -> None:
        name_os_thread(b'dsdm_control')     # visible in top -H, /proc/<pid>/task/*/comm
        try:
            target()
        except Exception as e:  # noqa: BLE001 - never die silently with torque on
            self._running = False
            try:
                self.publish_failsafe()
            except Exception:  # noqa: BLE001
                pass
            if rclpy.ok(context=self.node.context):
                self.node.get_logger().fatal(f'control loop stopped: {type(e).__name__}: {e}')

    def failsafe_now(self) -> None:
        """Make sure a fail-safe effort goes out now (the loop's next cycle does it too)."""
        outs = [ch.output for ch in self.channels]
        for o in outs:
            o.failsafe_sent.clear()
        if self.guard is not None:
            self.guard.trigger()
        for ch, o in zip(self.channels, outs):
            if not o.failsafe_sent.wait(TRANSITION_WAIT_S):
                ch.publish_failsafe(self._ros_now_ns())

    def publish_failsafe(self) -> None:
        now = self._ros_now_ns()
        for ch in self.channels:
            ch.publish_failsafe(now)

    def _ros_now_ns(self) -> int:
        if self.use_sim_time:
            return self.node.get_clock().now().nanoseconds
        return time.time_ns()

    def _on_slow_publish(self, topic: str, seconds: float) -> None:
        # an event (a dead peer's port), not per cycle: the control loop itself kept running
        self.node.get_logger().warn(
            f'{topic}: one publish blocked in DDS for {1e3 * seconds:.0f} ms (a peer that died '
            f'holding a shared-memory port?); the control loop was not held up')

    def _service_requests(self, t: float) -> None:
        for ch in self.channels:
            ch.service_requests(t)

    def _spread_faults(self) -> None:
        """driver.estop_all_joints: a new fault of one joint faults every other joint."""
        n = 0
        for ch in self.channels:
            n += ch.ctrl.counters.faults
        if n == self._faults_seen:
            return
        first = next((ch for ch in self.channels if ch.ctrl.phase == PHASE_FAULT), None)
        if first is not None:
            o = first.ctrl.out
            reason = (f'robot e-stop: joint {first.name} faulted '
                      f'({FAULT_NAMES.get(o.fault_code, o.fault_code)})')
            for ch in self.channels:
                if ch.ctrl.phase not in (PHASE_FAULT, PHASE_DISABLED):
                    ch.ctrl.fault(reason, FAULT_ROBOT_ESTOP)
            n = sum(ch.ctrl.counters.faults for ch in self.channels)
        self._faults_seen = n

    # ---- the two pacings --------------------------------------------------------------------
    def _run_realtime(self) -> None:
        stats, mono_ns, chans, ros2c = self.stats, time.monotonic_ns, self.channels, self.ros2c
        batch, poll_sim_time = self._batch, self.node.poll_sim_time
        self._apply_realtime_scheduling()
        lock = self.phase = PhaseLock(self.drv.control_rate)
        fb_subs = [ch.fb_sub for ch in chans]
        waiter = Waiter(self.node.context, fb_subs, self.guard)
        # what the next wait is on: after a cycle with every sample, only the subscription
        # of the joint whose sample came last (the drives send in the same order each
        # period, so one wake-up per cycle instead of one per arrival); while samples are
        # missing, the subscriptions of those joints
        watch = fb_subs
        alone = [[sub] for sub in fb_subs] if len(chans) > 1 else None   # built once
        lock.start(mono_ns())
        while self._running:
            wait_ns = lock.timeout_ns(mono_ns())
            if wait_ns:
                waiter.wait(wait_ns, watch)
                lock.wakeups += 1
            if not self._running:
                break
            poll_sim_time()
            complete = True
            last = -1
            for i, ch in enumerate(chans):
                got, n = take_latest(ch.fb_sub)
                if got is not None:
                    if ch.pending is None:
                        last = i
                    ch.pending, ch.pending_n = got, ch.pending_n + n
                elif ch.pending is None:
                    complete = False
            start_ns = mono_ns()
            t = start_ns * 1e-9
            if not complete and lock.timeout_ns(start_ns):
                # woken by a service request, a transition or some joints' samples, not every
                # joint's: serve the requests and wait on for the rest
                self._service_requests(t)
                watch = [ch.fb_sub for ch in chans if ch.pending is None]
                continue
            watch = alone[last] if complete and last >= 0 and alone else fb_subs
            fresh = min(ch.pending_n for ch in chans) if complete else 0
            missed = lock.cycle(start_ns, fresh)
            period = lock.last_period if lock.last_period == lock.last_period else 0.0
            wall_ns = self._ros_now_ns()
            offset = wall_ns * 1e-9 - t
            enable = self.active()
            if ros2c is not None:
                ros2c.take(t)
            for ch in chans:
                ch.output.figures.overruns += missed
                k = ch.pending_n
                ch.fresh[2 if k >= 2 else k] += 1
                ch.service_requests(t)
                ch.take_commands(t, offset)
                got, ch.pending, ch.pending_n = ch.pending, None, 0
                if got is not None:
                    fb = cv.unpack_feedback(got[0])
                    if fb is None:
                        ch.ctrl.count_rejected_feedback()
                    else:
                        ch.feedback(t, fb)
                        ch.fb_stamp_ns = fb[0]
                out = ch.ctrl.step(t, ch.enabled(enable))
                ch.publish_cycle(out, wall_ns, ch.fb_stamp_ns or wall_ns, period,
                                 (mono_ns() - start_ns) * 1e-9)
            if self.estop_all:
                self._spread_faults()
            if ros2c is not None:
                ros2c.publish(wall_ns)
            efforts, others = batch
            self.sender.submit_many(efforts, others)
            efforts.clear()
            others.clear()
            stats.add(period, (mono_ns() - start_ns) * 1e-9)

    def _sender_scheduling(self) -> None:
        # the sender thread carries the efforts: the control thread's scheduling, no memory
        # lock of its own (mlockall is per process); its problems are the control thread's
        drv = self.drv
        rt.apply_to_this_thread(drv.rt_priority, rt.parse_cpus(drv.cpu_affinity), False)

    def _apply_realtime_scheduling(self) -> None:
        """driver.rt_priority / cpu_affinity / lock_memory on this thread (rt.py), once; what
        is not permitted is one warning, and the loop runs on as it is."""
        drv = self.drv
        problems = rt.go_realtime(drv.rt_priority, rt.parse_cpus(drv.cpu_affinity),
                                  drv.lock_memory)
        self.scheduling = rt.describe_this_thread()
        if problems:
            self.node.get_logger().warn('real-time scheduling: ' + '; '.join(problems))

    def _run_feedback(self) -> None:
        mono_ns, chans, poll_sim_time = time.monotonic_ns, self.channels, self.node.poll_sim_time
        waiter = Waiter(self.node.context, [ch.fb_sub for ch in chans], self.guard)
        self._samples = [None] * len(chans)
        now = mono_ns()
        for ch in chans:
            ch.last_fb_mono = now
        while self._running:
            wall_timeout = chans[0].drv.feedback_wall_timeout   # runtime: via the handoff
            now = mono_ns()
            remaining = min(wall_timeout - (now - ch.last_fb_mono) * 1e-9 for ch in chans)
            waiter.wait(int(max(remaining, 0.0) * 1e9) + 1_000_000)
            if not self._running:
                break
            poll_sim_time()                # use_sim_time: the sim's /clock (ros_io)
            samples = self._samples
            for i, ch in enumerate(chans):
                samples[i] = take_latest(ch.fb_sub)[0]
            woken_by_samples = any(got is not None for got in samples)
            if self.ros2c is not None and woken_by_samples:
                self.ros2c.take()
            for ch, got in zip(chans, samples):
                now_ns = mono_ns()
                if got is not None:
                    self._feedback_cycle(ch, got, now_ns)
                elif not woken_by_samples or \
                        (now_ns - ch.last_fb_mono) * 1e-9 >= wall_timeout:
                    # woken by the wall-clock watchdog or a service / transition (not by
                    # another joint's sample: this joint's last cycle stands)
                    ch.last_fb_mono = self._idle_wake(ch, now_ns, wall_timeout)
            if self.estop_all:
                self._spread_faults()
            if self.ros2c is not None and samples[0] is not None:
                self.ros2c.publish(chans[0].last_stamp_ns)

    def _feedback_cycle(self, ch, got, now_ns: int) -> None:
        """One control step of joint `ch` on its drive's sample `got` (feedback pacing)."""
        ctrl = ch.ctrl
        fb = cv.unpack_feedback(got[0])
        if fb is None:
            ctrl.count_rejected_feedback()
            return
        stamp_ns = fb[0]
        t = stamp_ns * 1e-9
        ch.service_requests(t)
        ch.take_commands(t, None)
        status = ch.feedback(t, fb)
        if status == FEEDBACK_DUPLICATE:
            # the sim re-published a sample already answered (lockstep start-up, before it
            # heard us): answer it again with the same effort
            ch.output.resend_effort()
            ch.last_fb_mono = now_ns
            return
        if status == FEEDBACK_REJECTED and not ctrl.held_sample:
            ch.warn_bad_input()                # out of order, undecodable: not answered
            return
        # accepted, or in order but implausible (answered with the held estimate: the
        # lockstep sim waits for this sequence)
        ch.last_fb_mono = now_ns
        period = t - ch.last_stamp if ch.last_stamp == ch.last_stamp else 0.0
        ch.last_stamp, ch.last_stamp_ns = t, stamp_ns
        out = ctrl.step(t, ch.enabled(self.active()))
        compute = (time.monotonic_ns() - now_ns) * 1e-9
        ch.publish_cycle(out, stamp_ns, stamp_ns, period, compute)
        if ch is self.channels[0]:
            self.stats.add(period, compute)

    def _idle_wake(self, ch, now_ns: int, wall_timeout: float) -> int:
        """Feedback pacing, joint `ch` without a sample: serve its requests; after
        feedback_wall_timeout of silence, fault (the controller clock, the feedback stamp,
        stands still meanwhile). Returns the new reference of its wall-clock watchdog."""
        ctrl = ch.ctrl
        last_fb_mono = ch.last_fb_mono
        silent = (now_ns - last_fb_mono) * 1e-9
        have_fb = ch.last_stamp == ch.last_stamp
        ch.service_requests(ch.last_stamp if have_fb else 0.0, silent < wall_timeout)
        if not have_fb:
            return last_fb_mono
        enable = ch.enabled(self.active())
        if silent >= wall_timeout and enable and \
                ctrl.phase not in (PHASE_DISABLED, PHASE_FAULT):
            ctrl.fault(f'no feedback for {silent:.3f} s (wall clock; feedback_wall_timeout '
                       f'{wall_timeout:g} s)')
        out = ctrl.step(ch.last_stamp, enable)
        ch.publish_cycle(out, ch.last_stamp_ns, ch.last_stamp_ns, 0.0,
                         (time.monotonic_ns() - now_ns) * 1e-9)
        if silent >= wall_timeout:
            return now_ns - int(wall_timeout * 1e9)      # re-arm: wake again later
        return last_fb_mono
